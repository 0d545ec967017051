//! Binary PGM (`P5`): one byte per sample up to maxval 255, two bytes (big-endian) above.

use crate::{Frame, FrameError};

/// Encode a frame as binary PGM (`P5`). The maxval is `2^bits − 1`: one byte per sample up to
/// 8 bits, two bytes (big-endian) above — a 12-bit frame is a 16-bit PGM with maxval 4095, its
/// samples unscaled.
pub fn encode_pgm(frame: &Frame) -> Result<Vec<u8>, FrameError> {
    frame.validate()?;
    let maxval = (1u32 << frame.bits) - 1;
    let mut out = format!("P5\n{} {}\n{}\n", frame.width, frame.height, maxval).into_bytes();
    if maxval <= 255 {
        out.extend(frame.data.iter().map(|&v| v as u8));
    } else {
        out.reserve(frame.data.len() * 2);
        for &v in &frame.data {
            out.extend_from_slice(&v.to_be_bytes());
        }
    }
    Ok(out)
}

/// Decode a binary PGM (`P5`, maxval 1..=65535, comments allowed in the header). The frame's
/// `bits` is the smallest depth that holds maxval (255 → 8, 4095 → 12, 65535 → 16).
pub fn decode_pgm(bytes: &[u8]) -> Result<Frame, FrameError> {
    let bad = |m: &'static str| FrameError::Format(m);
    if bytes.len() < 2 || &bytes[..2] != b"P5" {
        return Err(bad("not a binary PGM (P5)"));
    }
    let mut pos = 2;
    let mut fields = [0u64; 3];
    for f in fields.iter_mut() {
        // Skip whitespace and comments.
        loop {
            match bytes.get(pos) {
                Some(b) if b.is_ascii_whitespace() => pos += 1,
                Some(b'#') => {
                    while let Some(&b) = bytes.get(pos) {
                        pos += 1;
                        if b == b'\n' || b == b'\r' {
                            break;
                        }
                    }
                }
                Some(_) => break,
                None => return Err(bad("truncated PGM header")),
            }
        }
        let start = pos;
        while let Some(b) = bytes.get(pos) {
            if !b.is_ascii_digit() {
                break;
            }
            pos += 1;
            if pos - start > 10 {
                return Err(bad("PGM header number too long"));
            }
        }
        if pos == start {
            return Err(bad("PGM header field is not a number"));
        }
        *f = std::str::from_utf8(&bytes[start..pos])
            .ok()
            .and_then(|s| s.parse().ok())
            .ok_or(bad("PGM header field is not a number"))?;
    }
    match bytes.get(pos) {
        Some(b) if b.is_ascii_whitespace() => pos += 1,
        _ => return Err(bad("PGM header must end in one whitespace byte")),
    }
    let [w, h, maxval] = fields;
    if w > u64::from(u32::MAX) || h > u64::from(u32::MAX) {
        return Err(bad("PGM size out of range"));
    }
    // The core's limits from the header, before the data is looked at or allocated.
    crate::size::check(w as u32, h as u32)?;
    if maxval == 0 || maxval > 65_535 {
        return Err(bad("PGM maxval out of range"));
    }
    let n = (w * h) as usize;
    let bps = if maxval <= 255 { 1 } else { 2 };
    let body = &bytes[pos..];
    if body.len() < n * bps {
        return Err(bad("PGM pixel data truncated"));
    }
    let data: Vec<u16> = if bps == 1 {
        body[..n].iter().map(|&b| b as u16).collect()
    } else {
        body[..2 * n]
            .chunks_exact(2)
            .map(|c| u16::from_be_bytes([c[0], c[1]]))
            .collect()
    };
    if data.iter().any(|&v| v as u64 > maxval) {
        return Err(bad("PGM sample exceeds maxval"));
    }
    let bits = (64 - maxval.leading_zeros()) as u8;
    Ok(Frame {
        width: w as u32,
        height: h as u32,
        bits,
        data,
    })
}
