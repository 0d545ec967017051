//! JPEG frames (read only): 8-bit grey, 8-bit colour reduced to luma ([`crate::luma`]), and
//! lossless grey of 9 to 16 bits. 12-bit DCT, arithmetic-coded, hierarchical and CMYK files are
//! refused with a typed error rather than decoded approximately. EXIF orientation is ignored:
//! the frame is the pixels in stored order, as the sensor delivered them, which is what
//! OpenCV's `IMREAD_IGNORE_ORIENTATION` also reads (a rotation would change which corner is
//! which without changing the camera).

use crate::{Frame, FrameError, luma, size};

/// Decode JPEG bytes. The dimensions are read from the frame header and checked against the
/// core's limits ([`size::check`]) before any pixel is decoded, so a hostile header cannot
/// make the decoder allocate.
pub fn decode_jpeg(bytes: &[u8]) -> Result<Frame, FrameError> {
    let mut dec = jpeg_decoder::Decoder::new(std::io::Cursor::new(bytes));
    dec.read_info().map_err(why)?;
    let info = dec.info().ok_or(FrameError::Format("JPEG has no frame header"))?;
    let (w, h) = (u32::from(info.width), u32::from(info.height));
    size::check(w, h)?;
    // A DCT block of 64 pixels takes at least one bit (a 1-bit DC code, an end-of-band run),
    // a lossless sample at least one bit: past that the header lies about the data.
    let per_byte = if info.coding_process == jpeg_decoder::CodingProcess::Lossless {
        8
    } else {
        512
    };
    size::check_data(w, h, bytes.len(), per_byte)?;
    let px = dec.decode().map_err(why)?;
    let n = w as usize * h as usize;
    let (bits, data): (u8, Vec<u16>) = match info.pixel_format {
        jpeg_decoder::PixelFormat::L8 => (8, px.iter().map(|&v| u16::from(v)).collect()),
        jpeg_decoder::PixelFormat::L16 => (
            16,
            // The decoder hands 16-bit samples out in native byte order.
            px.chunks_exact(2).map(|c| u16::from_ne_bytes([c[0], c[1]])).collect(),
        ),
        jpeg_decoder::PixelFormat::RGB24 => (
            8,
            px.chunks_exact(3)
                .map(|c| luma::rec601(u16::from(c[0]), u16::from(c[1]), u16::from(c[2])))
                .collect(),
        ),
        jpeg_decoder::PixelFormat::CMYK32 => return Err(FrameError::Format("JPEG is CMYK (not supported)")),
    };
    if data.len() != n {
        return Err(FrameError::Format("JPEG is truncated"));
    }
    Ok(Frame {
        width: w,
        height: h,
        bits,
        data,
    })
}

/// The decoder's error as one of ours (its messages are owned strings; ours are static).
fn why(e: jpeg_decoder::Error) -> FrameError {
    use jpeg_decoder::{Error, UnsupportedFeature as U};
    FrameError::Format(match e {
        Error::Unsupported(U::SamplePrecision(_)) => "JPEG sample precision not supported (12-bit DCT)",
        Error::Unsupported(U::ComponentCount(_)) => "JPEG component count not supported",
        Error::Unsupported(_) => "JPEG coding not supported (arithmetic, hierarchical, ...)",
        Error::Io(_) => "JPEG is truncated",
        _ => "JPEG decoding failed",
    })
}
