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

/// Read a frame file whole, at most [`crate::size::input_limit_bytes`] bytes (default
/// [`crate::size::DEFAULT_MAX_FILE_BYTES`]): `/dev/zero` or a pipe is refused once past it.
fn read(path: &Path) -> Result<Vec<u8>, FrameError> {
    let limit = crate::size::input_limit_bytes(crate::size::DEFAULT_MAX_FILE_BYTES);
    crate::size::read_bounded(path, limit).map_err(|e| match e {
        crate::size::ReadError::Io(source) => FrameError::Read {
            path: name(path),
            source,
        },
        crate::size::ReadError::TooLarge { size, limit } => FrameError::TooLarge {
            path: name(path),
            size,
            limit,
        },
        crate::size::ReadError::NotRegular { kind } => FrameError::NotRegular { path: name(path), kind },
    })
}

/// The temporary sibling of `path` that [`write_atomic`] writes first (same folder, so the
/// rename cannot cross file systems; the process id keeps two writers apart).
pub fn temp_path(path: &Path) -> std::path::PathBuf {
    let mut name = std::ffi::OsString::from(".");
    name.push(path.file_name().unwrap_or_default());
    name.push(format!(".{}.tmp", std::process::id()));
    path.with_file_name(name)
}

/// Write `bytes` to `path` atomically: into [`temp_path`] first, then renamed over `path`, so
/// a reader (or a failure half-way: a full disk, a missing folder) never sees a half-written
/// file. On failure the temporary file is removed and `path` is untouched.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    use std::io::Write;
    let tmp = temp_path(path);
    let result = std::fs::File::create(&tmp)
        .and_then(|mut f| {
            f.write_all(bytes)?;
            f.sync_all()
        })
        .and_then(|()| std::fs::rename(&tmp, path));
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

fn write(path: &Path, bytes: &[u8]) -> Result<(), FrameError> {
    write_atomic(path, bytes).map_err(|source| FrameError::Write {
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

/// Write a frame as PGM (`.pgm`) or PNG (`.png`), chosen by the file extension (atomically,
/// see [`write_atomic`]).
pub fn save_frame(path: impl AsRef<Path>, frame: &Frame) -> Result<(), FrameError> {
    let p = path.as_ref();
    write(p, &encode_frame_for(p, frame)?)
}

/// The bytes [`save_frame`] would write to `path`: PGM for `.pgm`, PNG for `.png`.
pub fn encode_frame_for(path: &Path, frame: &Frame) -> Result<Vec<u8>, FrameError> {
    match path
        .extension()
        .and_then(|e| e.to_str())
        .map(|e| e.to_ascii_lowercase())
    {
        Some(e) if e == "pgm" => encode_pgm(frame),
        Some(e) if e == "png" => encode_png(frame),
        _ => Err(FrameError::Format("file extension must be .pgm or .png")),
    }
}
