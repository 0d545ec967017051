//! Reading frames for `acv spot` and `acv detect`: binary PGM (8 or 16 bit, any maxval) and
//! greyscale PNG (8 or 16 bit, `sBIT` honoured), told apart by their magic bytes, never by the
//! file name. Decoding is acv-sim's ([`acv_sim::decode_pgm`], [`acv_sim::decode_png`]); this
//! module adds the typed errors and the core's image views.

use std::path::Path;

use acv_core::image::{ImageError, ImageView};
use acv_sim::{Frame, SimError};

/// The PNG signature.
const PNG_MAGIC: &[u8; 8] = b"\x89PNG\r\n\x1a\n";

/// Why a frame could not be read.
#[derive(Debug, thiserror::Error)]
pub enum FrameError {
    /// The file could not be read.
    #[error("Io: cannot read {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The operating system's error.
        source: std::io::Error,
    },
    /// Neither a binary PGM (`P5`) nor a PNG.
    #[error("UnknownFormat: {path} is neither a binary PGM (P5) nor a PNG")]
    UnknownFormat {
        /// The file.
        path: String,
    },
    /// The file is a PGM or PNG but not a valid or supported one (truncated, not greyscale, …).
    #[error("Decode: {path}: {reason}")]
    Decode {
        /// The file.
        path: String,
        /// What the decoder said.
        reason: String,
    },
    /// The decoded frame does not fit the core's image view (for example wider than 32768 px).
    #[error("Image: {path}: {source}")]
    Image {
        /// The file.
        path: String,
        /// The core's error.
        source: ImageError,
    },
}

/// Decode PGM or PNG bytes by their magic number. `name` only labels the errors.
pub fn decode_frame(bytes: &[u8], name: &str) -> Result<Frame, FrameError> {
    let path = name.to_string();
    let decoded = if bytes.starts_with(b"P5") {
        acv_sim::decode_pgm(bytes)
    } else if bytes.starts_with(PNG_MAGIC) {
        acv_sim::decode_png(bytes)
    } else {
        return Err(FrameError::UnknownFormat { path });
    };
    let frame = decoded.map_err(|e| FrameError::Decode {
        path: path.clone(),
        reason: match e {
            SimError::Format(m) => m.to_string(),
            other => other.to_string(),
        },
    })?;
    // A frame whose data does not match its header would be a decoder bug; refuse it anyway.
    frame.validate().map_err(|e| FrameError::Decode {
        path,
        reason: e.to_string(),
    })?;
    Ok(frame)
}

/// Read a PGM or PNG file.
pub fn read_frame(path: &Path) -> Result<Frame, FrameError> {
    let name = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|source| FrameError::Io {
        path: name.clone(),
        source,
    })?;
    decode_frame(&bytes, &name)
}

/// A frame's samples as the core sees them: 8-bit frames as `u8`, deeper ones as `u16` with
/// their significant bit depth (the saturation level is `2^bits − 1`).
pub enum Pixels {
    /// Up to 8 significant bits.
    U8(Vec<u8>),
    /// 9 to 16 significant bits.
    U16(Vec<u16>),
}

/// A decoded frame ready for the core's algorithms.
pub struct LoadedFrame {
    /// Width, px.
    pub width: usize,
    /// Height, px.
    pub height: usize,
    /// Significant bits.
    pub bits: u8,
    /// The samples.
    pub pixels: Pixels,
    /// The file, for error messages.
    pub name: String,
}

impl LoadedFrame {
    /// Convert a decoded frame; checks that the core's views accept its size.
    pub fn new(frame: Frame, name: &str) -> Result<Self, FrameError> {
        let (width, height, bits) = (frame.width as usize, frame.height as usize, frame.bits);
        let pixels = if bits <= 8 {
            Pixels::U8(frame.data.iter().map(|&v| v as u8).collect())
        } else {
            Pixels::U16(frame.data)
        };
        let f = LoadedFrame {
            width,
            height,
            bits,
            pixels,
            name: name.to_string(),
        };
        f.with_view(|_| Ok(()), |_| Ok(()))?;
        Ok(f)
    }

    /// Read a file.
    pub fn read(path: &Path) -> Result<Self, FrameError> {
        Self::new(read_frame(path)?, &path.display().to_string())
    }

    /// Run `f8` or `f16` on the frame's view, whichever its depth calls for.
    pub fn with_view<T>(
        &self,
        f8: impl FnOnce(&ImageView<'_, u8>) -> Result<T, FrameError>,
        f16: impl FnOnce(&ImageView<'_, u16>) -> Result<T, FrameError>,
    ) -> Result<T, FrameError> {
        let err = |source| FrameError::Image {
            path: self.name.clone(),
            source,
        };
        match &self.pixels {
            Pixels::U8(d) => {
                let v = ImageView::packed(d, self.width, self.height)
                    .and_then(|v| v.with_bits(self.bits))
                    .map_err(err)?;
                f8(&v)
            }
            Pixels::U16(d) => {
                let v = ImageView::packed(d, self.width, self.height)
                    .and_then(|v| v.with_bits(self.bits))
                    .map_err(err)?;
                f16(&v)
            }
        }
    }
}
