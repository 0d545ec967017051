//! TIFF frames (read only): one page of 8- or 16-bit grey (black- or white-is-zero, the
//! decoder inverts the latter), or 8- or 16-bit RGB reduced to luma ([`crate::luma`]), any
//! compression the `tiff` crate decodes. Multi-page files, palettes, alpha, CMYK, YCbCr,
//! floating-point and other depths are refused with a typed error: a frame is one exposure of
//! one grey sensor, and guessing which page or channel was meant could measure the wrong one.

use ::tiff::ColorType;
use ::tiff::decoder::{Decoder, DecodingResult, Limits};

use crate::{Frame, FrameError, luma, size};

/// Decode TIFF bytes. The dimensions are read from the first directory and checked against
/// the core's limits ([`size::check`]) before any strip is decoded.
pub fn decode_tiff(bytes: &[u8]) -> Result<Frame, FrameError> {
    let bad = |_| FrameError::Format("TIFF decoding failed");
    let mut dec = Decoder::new(std::io::Cursor::new(bytes)).map_err(bad)?;
    let (w, h) = dec.dimensions().map_err(bad)?;
    size::check(w, h)?;
    // No TIFF compression (Deflate 1032:1, LZW about 2730:1, PackBits 64:1) holds more than
    // 4096 pixels per byte: a larger declared size is refused before the strips are allocated.
    size::check_data(w, h, bytes.len(), 4096)?;
    // The whole image is decoded at once; allow what the size check admits (u16 samples, up
    // to three channels) and no more.
    let mut limits = Limits::default();
    limits.decoding_buffer_size = (w as usize) * (h as usize) * 6;
    dec = dec.with_limits(limits);
    if dec.more_images() {
        return Err(FrameError::Format("TIFF has more than one page (not supported)"));
    }
    let channels = match dec.colortype().map_err(bad)? {
        ColorType::Gray(8 | 16) => 1,
        ColorType::RGB(8 | 16) => 3,
        ColorType::Gray(_) | ColorType::RGB(_) => return Err(FrameError::Format("TIFF bit depth must be 8 or 16")),
        ColorType::CMYK(_) | ColorType::CMYKA(_) => return Err(FrameError::Format("TIFF is CMYK (not supported)")),
        _ => {
            return Err(FrameError::Format(
                "TIFF colour type not supported (palette, alpha, ...)",
            ));
        }
    };
    let (bits, samples): (u8, Vec<u16>) = match dec.read_image().map_err(bad)? {
        DecodingResult::U8(v) => (8, v.into_iter().map(u16::from).collect()),
        DecodingResult::U16(v) => (16, v),
        _ => {
            return Err(FrameError::Format(
                "TIFF sample format not supported (float, signed, ...)",
            ));
        }
    };
    let n = w as usize * h as usize;
    if samples.len() != n * channels {
        return Err(FrameError::Format("TIFF is truncated"));
    }
    let data = if channels == 1 {
        samples
    } else {
        samples
            .chunks_exact(3)
            .map(|c| luma::rec601(c[0], c[1], c[2]))
            .collect()
    };
    Ok(Frame {
        width: w,
        height: h,
        bits,
        data,
    })
}
