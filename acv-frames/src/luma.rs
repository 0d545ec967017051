//! Colour to grey: the one formula every colour frame file goes through.
//!
//! Rec. 601 luma on the decoded values, `Y = 0.299 R + 0.587 G + 0.114 B`, rounded to the
//! nearest code, the same for 8- and 16-bit samples (no gamma linearisation: the detector and
//! the spot finder want the image a grey sensor of the same response would give, and OpenCV's
//! `IMREAD_GRAYSCALE` uses these weights too, so both see nearly the same pixels).

/// Rec. 601 luma of one pixel, in the samples' own code range (8 or 16 bit), rounded half up.
/// Integer weights in thousandths, so the result is exact and the same on every platform.
pub fn rec601(r: u16, g: u16, b: u16) -> u16 {
    ((u32::from(r) * 299 + u32::from(g) * 587 + u32::from(b) * 114 + 500) / 1000) as u16
}

#[cfg(test)]
mod tests {
    use super::rec601;

    #[test]
    fn weights_sum_to_one_and_round() {
        assert_eq!(rec601(255, 255, 255), 255);
        assert_eq!(rec601(65535, 65535, 65535), 65535);
        assert_eq!(rec601(0, 0, 0), 0);
        // 0.299 * 100 = 29.9 -> 30; 0.587 * 100 = 58.7 -> 59; 0.114 * 100 = 11.4 -> 11.
        assert_eq!((rec601(100, 0, 0), rec601(0, 100, 0), rec601(0, 0, 100)), (30, 59, 11));
    }
}
