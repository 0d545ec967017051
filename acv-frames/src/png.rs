//! Greyscale PNG, 8 or 16 bit; the `sBIT` chunk records the significant bits of a 10- or 12-bit
//! frame stored in 16.

use crate::{Frame, FrameError, size};

/// Encode a frame as greyscale PNG: 8-bit for `bits <= 8` (samples scaled up to the 8-bit range
/// when fewer bits), 16-bit otherwise with samples left-shifted to the full range and an `sBIT`
/// chunk recording `bits` (as the PNG specification asks); [`decode_png`] undoes both.
pub fn encode_png(frame: &Frame) -> Result<Vec<u8>, FrameError> {
    frame.validate()?;
    let mut out = Vec::new();
    {
        let mut enc = ::png::Encoder::new(&mut out, frame.width, frame.height);
        enc.set_color(::png::ColorType::Grayscale);
        let depth8 = frame.bits <= 8;
        enc.set_depth(if depth8 {
            ::png::BitDepth::Eight
        } else {
            ::png::BitDepth::Sixteen
        });
        let mut wr = enc
            .write_header()
            .map_err(|_| FrameError::Format("PNG encoding failed"))?;
        let container = if depth8 { 8 } else { 16 };
        let shift = container - frame.bits as u32;
        if shift > 0 {
            wr.write_chunk(::png::chunk::sBIT, &[frame.bits])
                .map_err(|_| FrameError::Format("PNG encoding failed"))?;
        }
        let bytes: Vec<u8> = if depth8 {
            frame.data.iter().map(|&v| (v << shift) as u8).collect()
        } else {
            frame.data.iter().flat_map(|&v| (v << shift).to_be_bytes()).collect()
        };
        wr.write_image_data(&bytes)
            .map_err(|_| FrameError::Format("PNG encoding failed"))?;
        wr.finish().map_err(|_| FrameError::Format("PNG encoding failed"))?;
    }
    Ok(out)
}

/// The most bytes `compressed` bytes of zlib data can inflate to (deflate's 1032:1 bound), plus
/// one filter byte per row of the largest frame the core takes: what a PNG of that file size
/// can honestly declare.
pub fn max_inflated_bytes(compressed: usize) -> u64 {
    (compressed as u64).saturating_mul(1032) + acv_core::image::MAX_DIMENSION as u64
}

/// Decode a greyscale PNG (8 or 16 bit; an `sBIT` chunk reduces the samples to that many bits).
pub fn decode_png(bytes: &[u8]) -> Result<Frame, FrameError> {
    let bad = |_| FrameError::Format("PNG decoding failed");
    let dec = ::png::Decoder::new(std::io::Cursor::new(bytes));
    let mut rd = dec.read_info().map_err(bad)?;
    let info = rd.info();
    if info.color_type != ::png::ColorType::Grayscale {
        return Err(FrameError::Format("PNG is not greyscale"));
    }
    let container: u8 = match info.bit_depth {
        ::png::BitDepth::Eight => 8,
        ::png::BitDepth::Sixteen => 16,
        _ => return Err(FrameError::Format("PNG bit depth must be 8 or 16")),
    };
    let sbit = info.sbit.as_ref().and_then(|s| s.first().copied());
    let bits = match sbit {
        Some(b) if b >= 1 && b <= container => b,
        _ => container,
    };
    let (w, h) = (info.width, info.height);
    // Refuse absurd headers before allocating (the buffer size comes from the header alone):
    // the core's side limit and at most 2^28 pixels (fuzz finding: a 41-byte file asked for
    // 30 GB; a 65536 x 4096 header used to be decoded in full before its width was refused).
    size::check(w, h)?;
    let need = rd.output_buffer_size().ok_or(FrameError::Format("PNG too large"))?;
    // Deflate expands at most 1032:1, so a header declaring more pixel bytes than the file's
    // compressed data can hold is a lie: refuse it before allocating the buffer it asks for.
    if need as u64 > max_inflated_bytes(bytes.len()) {
        return Err(FrameError::Format(
            "PNG declares more pixel data than its compressed size can hold",
        ));
    }
    let mut buf = vec![0u8; need];
    let fi = rd.next_frame(&mut buf).map_err(bad)?;
    let buf = &buf[..fi.buffer_size()];
    let shift = container - bits;
    let data: Vec<u16> = if container == 8 {
        buf.iter().map(|&b| (b as u16) >> shift).collect()
    } else {
        buf.chunks_exact(2)
            .map(|c| u16::from_be_bytes([c[0], c[1]]) >> shift)
            .collect()
    };
    Ok(Frame {
        width: w,
        height: h,
        bits,
        data,
    })
}
