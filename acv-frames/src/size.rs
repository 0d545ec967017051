//! The size check every decoder makes from the header, before it decodes a pixel.

use acv_core::image::MAX_DIMENSION;

use crate::FrameError;

/// Largest number of pixels a frame file may declare (2^28, 512 MiB of `u16` samples): past
/// it the allocation, not the core, is the limit (fuzz finding: a 41-byte PNG asked for 30 GB).
pub const MAX_PIXELS: u64 = 1 << 28;

/// Refuse a declared size the core's views cannot take (zero, a side over
/// [`MAX_DIMENSION`], more than [`MAX_PIXELS`]), naming it in the error.
pub fn check(width: u32, height: u32) -> Result<(), FrameError> {
    let side = MAX_DIMENSION as u64;
    let (w, h) = (u64::from(width), u64::from(height));
    if w == 0 || h == 0 || w > side || h > side || w * h > MAX_PIXELS {
        return Err(FrameError::Size {
            path: String::new(),
            width,
            height,
        });
    }
    Ok(())
}
