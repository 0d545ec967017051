//! The one error of frame files.

use std::fmt;

use acv_core::image::ImageError;

/// Why a frame could not be encoded, decoded, read or written. The variants that name a file
/// print as `Kind: file: why`, the form the host's one-line errors use.
#[derive(Debug)]
#[non_exhaustive]
pub enum FrameError {
    /// Bytes or a frame not in the expected format (the message says how): what the encoders
    /// and decoders say, before any file is involved.
    Format(&'static str),
    /// A file could not be read.
    Read {
        /// The file.
        path: String,
        /// The operating system's error.
        source: std::io::Error,
    },
    /// A file could not be written.
    Write {
        /// The file.
        path: String,
        /// The operating system's error.
        source: std::io::Error,
    },
    /// The file is larger than the input limit ([`crate::size::input_limit_bytes`]): refused
    /// after reading at most `limit + 1` bytes.
    TooLarge {
        /// The file.
        path: String,
        /// Its size, bytes, when it is a regular file (`None`: a stream).
        size: Option<u64>,
        /// The limit, bytes.
        limit: u64,
    },
    /// The path is a FIFO or a socket: opening it would wait (for a FIFO's writer, forever if
    /// there is none), so it is refused unopened ([`crate::size::ReadError::NotRegular`]).
    NotRegular {
        /// The file.
        path: String,
        /// What it is.
        kind: &'static str,
    },
    /// None of the formats read: binary PGM (`P5`), PNG, JPEG, TIFF.
    UnknownFormat {
        /// The file.
        path: String,
    },
    /// The file is a PGM, PNG, JPEG or TIFF but not a valid or supported one (truncated, not greyscale, …).
    Decode {
        /// The file.
        path: String,
        /// What the decoder said.
        reason: &'static str,
    },
    /// The header declares a size the core cannot take (zero, a side over
    /// [`acv_core::image::MAX_DIMENSION`], or more than [`crate::size::MAX_PIXELS`] pixels):
    /// refused before decoding, naming the size. `path` is empty when no file is involved.
    Size {
        /// The file (empty from the byte decoders).
        path: String,
        /// Declared width, px.
        width: u32,
        /// Declared height, px.
        height: u32,
    },
    /// The decoded frame does not fit the core's image view (for example wider than 32768 px).
    Image {
        /// The file.
        path: String,
        /// The core's error.
        source: ImageError,
    },
}

impl fmt::Display for FrameError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            FrameError::Format(m) => write!(f, "format error: {m}"),
            FrameError::Read { path, source } => write!(f, "Io: cannot read {path}: {source}"),
            FrameError::Write { path, source } => write!(f, "Io: cannot write {path}: {source}"),
            FrameError::TooLarge { path, size, limit } => write!(
                f,
                "TooLarge: {path} is {} bytes, over the input limit of {limit} bytes (set {} to change it)",
                size.map_or_else(|| format!("more than {limit}"), |s| s.to_string()),
                crate::size::MAX_INPUT_BYTES_ENV
            ),
            FrameError::NotRegular { path, kind } => write!(
                f,
                "NotRegular: {path} is {kind}: opening it would wait for a writer; give a regular file"
            ),
            FrameError::UnknownFormat { path } => {
                write!(f, "UnknownFormat: {path} is not a binary PGM (P5), PNG, JPEG or TIFF")
            }
            FrameError::Size { path, width, height } => write!(
                f,
                "Size: {path}: {width}x{height} px is outside the core's limits (1..={} px a side, at most {} px)",
                acv_core::image::MAX_DIMENSION,
                crate::size::MAX_PIXELS
            ),
            FrameError::Decode { path, reason } => write!(f, "Decode: {path}: {reason}"),
            FrameError::Image { path, source } => write!(f, "Image: {path}: {source}"),
        }
    }
}

impl std::error::Error for FrameError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            FrameError::Read { source, .. } | FrameError::Write { source, .. } => Some(source),
            FrameError::Image { source, .. } => Some(source),
            _ => None,
        }
    }
}
