//! Frame files: read by magic bytes, written by extension, errors naming the file.

use std::path::Path;

use crate::{Frame, FrameError, decode_jpeg, decode_pgm, decode_png, decode_tiff, encode_pgm, encode_png};

/// The PNG signature.
const PNG_MAGIC: &[u8; 8] = b"\x89PNG\r\n\x1a\n";
/// The JPEG start-of-image marker followed by the first marker's `FF`.
const JPEG_MAGIC: &[u8; 3] = b"\xff\xd8\xff";
/// TIFF headers, little- and big-endian (classic TIFF; BigTIFF uses 43 instead of 42).
const TIFF_MAGICS: [&[u8; 4]; 4] = [b"II*\0", b"MM\0*", b"II+\0", b"MM\0+"];

fn name(path: &Path) -> String {
    path.display().to_string()
}

fn read(path: &Path) -> Result<Vec<u8>, FrameError> {
    std::fs::read(path).map_err(|source| FrameError::Read {
        path: name(path),
        source,
    })
}

fn write(path: &Path, bytes: &[u8]) -> Result<(), FrameError> {
    std::fs::write(path, bytes).map_err(|source| FrameError::Write {
        path: name(path),
        source,
    })
}

/// Decode PGM, PNG, JPEG or TIFF bytes by their magic number, never by a file name; `name` only labels
/// the errors. The frame is checked against the core's views, so that every later
/// [`Frame::view`] succeeds.
pub fn decode_frame(bytes: &[u8], name: &str) -> Result<Frame, FrameError> {
    let path = name.to_string();
    let decoded = if bytes.starts_with(b"P5") {
        decode_pgm(bytes)
    } else if bytes.starts_with(PNG_MAGIC) {
        decode_png(bytes)
    } else if bytes.starts_with(JPEG_MAGIC) {
        decode_jpeg(bytes)
    } else if TIFF_MAGICS.iter().any(|m| bytes.starts_with(*m)) {
        decode_tiff(bytes)
    } else {
        return Err(FrameError::UnknownFormat { path });
    };
    let reason = |e| match e {
        FrameError::Format(m) => m,
        _ => "unexpected decoder error",
    };
    let frame = decoded.map_err(|e| match e {
        FrameError::Size { width, height, .. } => FrameError::Size {
            path: path.clone(),
            width,
            height,
        },
        e => FrameError::Decode {
            path: path.clone(),
            reason: reason(e),
        },
    })?;
    // A frame whose data does not match its header would be a decoder bug; refuse it anyway.
    frame.validate().map_err(|e| FrameError::Decode {
        path: path.clone(),
        reason: reason(e),
    })?;
    frame.view().map_err(|source| FrameError::Image { path, source })?;
    Ok(frame)
}

/// Read a PGM, PNG, JPEG or TIFF file (told apart by its magic bytes, never by its name).
pub fn read_frame(path: impl AsRef<Path>) -> Result<Frame, FrameError> {
    let p = path.as_ref();
    decode_frame(&read(p)?, &name(p))
}

/// Write a frame as PGM.
pub fn write_pgm(path: impl AsRef<Path>, frame: &Frame) -> Result<(), FrameError> {
    write(path.as_ref(), &encode_pgm(frame)?)
}

/// Read a PGM file.
pub fn read_pgm(path: impl AsRef<Path>) -> Result<Frame, FrameError> {
    decode_pgm(&read(path.as_ref())?)
}

/// Write a frame as PNG.
pub fn write_png(path: impl AsRef<Path>, frame: &Frame) -> Result<(), FrameError> {
    write(path.as_ref(), &encode_png(frame)?)
}

/// Read a PNG file.
pub fn read_png(path: impl AsRef<Path>) -> Result<Frame, FrameError> {
    decode_png(&read(path.as_ref())?)
}

/// Write a frame as PGM (`.pgm`) or PNG (`.png`), chosen by the file extension.
pub fn save_frame(path: impl AsRef<Path>, frame: &Frame) -> Result<(), FrameError> {
    let p = path.as_ref();
    match p.extension().and_then(|e| e.to_str()).map(|e| e.to_ascii_lowercase()) {
        Some(e) if e == "pgm" => write_pgm(p, frame),
        Some(e) if e == "png" => write_png(p, frame),
        _ => Err(FrameError::Format("file extension must be .pgm or .png")),
    }
}
