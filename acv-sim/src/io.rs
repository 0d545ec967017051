//! Image files (binary PGM 8/16 bit, PNG 8/16 bit) and the truth JSON.

use std::io::Write;
use std::path::Path;

use serde::Serialize;

use crate::{Frame, SimError};

/// Encode a frame as binary PGM (`P5`). The maxval is `2^bits − 1`: one byte per sample up to
/// 8 bits, two bytes (big-endian) above — a 12-bit frame is a 16-bit PGM with maxval 4095, its
/// samples unscaled.
pub fn encode_pgm(frame: &Frame) -> Result<Vec<u8>, SimError> {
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
pub fn decode_pgm(bytes: &[u8]) -> Result<Frame, SimError> {
    let bad = |m: &'static str| SimError::Format(m);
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
    if w == 0 || h == 0 || w > 65_536 || h > 65_536 {
        return Err(bad("PGM size out of range"));
    }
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

/// Encode a frame as greyscale PNG: 8-bit for `bits <= 8` (samples scaled up to the 8-bit range
/// when fewer bits), 16-bit otherwise with samples left-shifted to the full range and an `sBIT`
/// chunk recording `bits` (as the PNG specification asks); [`decode_png`] undoes both.
pub fn encode_png(frame: &Frame) -> Result<Vec<u8>, SimError> {
    frame.validate()?;
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, frame.width, frame.height);
        enc.set_color(png::ColorType::Grayscale);
        let depth8 = frame.bits <= 8;
        enc.set_depth(if depth8 {
            png::BitDepth::Eight
        } else {
            png::BitDepth::Sixteen
        });
        let mut wr = enc
            .write_header()
            .map_err(|_| SimError::Format("PNG encoding failed"))?;
        let container = if depth8 { 8 } else { 16 };
        let shift = container - frame.bits as u32;
        if shift > 0 {
            wr.write_chunk(png::chunk::sBIT, &[frame.bits])
                .map_err(|_| SimError::Format("PNG encoding failed"))?;
        }
        let bytes: Vec<u8> = if depth8 {
            frame.data.iter().map(|&v| (v << shift) as u8).collect()
        } else {
            frame.data.iter().flat_map(|&v| (v << shift).to_be_bytes()).collect()
        };
        wr.write_image_data(&bytes)
            .map_err(|_| SimError::Format("PNG encoding failed"))?;
        wr.finish().map_err(|_| SimError::Format("PNG encoding failed"))?;
    }
    Ok(out)
}

/// Decode a greyscale PNG (8 or 16 bit; an `sBIT` chunk reduces the samples to that many bits).
pub fn decode_png(bytes: &[u8]) -> Result<Frame, SimError> {
    let bad = |_| SimError::Format("PNG decoding failed");
    let dec = png::Decoder::new(std::io::Cursor::new(bytes));
    let mut rd = dec.read_info().map_err(bad)?;
    let info = rd.info();
    if info.color_type != png::ColorType::Grayscale {
        return Err(SimError::Format("PNG is not greyscale"));
    }
    let container: u8 = match info.bit_depth {
        png::BitDepth::Eight => 8,
        png::BitDepth::Sixteen => 16,
        _ => return Err(SimError::Format("PNG bit depth must be 8 or 16")),
    };
    let sbit = info.sbit.as_ref().and_then(|s| s.first().copied());
    let bits = match sbit {
        Some(b) if b >= 1 && b <= container => b,
        _ => container,
    };
    let (w, h) = (info.width, info.height);
    // Refuse absurd headers before allocating (the buffer size comes from the header alone):
    // the same side limit as the PGM reader and at most 2^28 pixels (fuzz finding: a 41-byte
    // file asked for 30 GB).
    if w == 0 || h == 0 || w > 65_536 || h > 65_536 || (w as u64) * (h as u64) > 1 << 28 {
        return Err(SimError::Format("PNG dimensions out of range"));
    }
    let mut buf = vec![0u8; rd.output_buffer_size().ok_or(SimError::Format("PNG too large"))?];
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

/// Write a frame as PGM.
pub fn write_pgm(path: impl AsRef<Path>, frame: &Frame) -> Result<(), SimError> {
    std::fs::write(path, encode_pgm(frame)?).map_err(SimError::Io)
}

/// Read a PGM file.
pub fn read_pgm(path: impl AsRef<Path>) -> Result<Frame, SimError> {
    decode_pgm(&std::fs::read(path).map_err(SimError::Io)?)
}

/// Write a frame as PNG.
pub fn write_png(path: impl AsRef<Path>, frame: &Frame) -> Result<(), SimError> {
    std::fs::write(path, encode_png(frame)?).map_err(SimError::Io)
}

/// Read a PNG file.
pub fn read_png(path: impl AsRef<Path>) -> Result<Frame, SimError> {
    decode_png(&std::fs::read(path).map_err(SimError::Io)?)
}

/// Write a frame as PGM (`.pgm`) or PNG (`.png`), chosen by the file extension.
pub fn save_frame(path: impl AsRef<Path>, frame: &Frame) -> Result<(), SimError> {
    let p = path.as_ref();
    match p.extension().and_then(|e| e.to_str()).map(|e| e.to_ascii_lowercase()) {
        Some(e) if e == "pgm" => write_pgm(p, frame),
        Some(e) if e == "png" => write_png(p, frame),
        _ => Err(SimError::Format("file extension must be .pgm or .png")),
    }
}

/// Serialise a truth record (or any serde value) as pretty JSON. `f64` values are written with
/// the shortest representation that reads back to the same bits.
pub fn to_json<T: Serialize>(value: &T) -> Result<String, SimError> {
    serde_json::to_string_pretty(value).map_err(|_| SimError::Format("JSON encoding failed"))
}

/// Write a truth record as pretty JSON (with a trailing newline).
pub fn write_json<T: Serialize>(path: impl AsRef<Path>, value: &T) -> Result<(), SimError> {
    let mut f = std::fs::File::create(path).map_err(SimError::Io)?;
    f.write_all(to_json(value)?.as_bytes()).map_err(SimError::Io)?;
    f.write_all(b"\n").map_err(SimError::Io)
}
