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

/// Refuse a header whose `width × height` pixels the file's `file_bytes` cannot encode at
/// `max_px_per_byte` (the format's best possible compression), before the decoder allocates
/// the frame: an allowed but large size declared by a file of a few bytes is a lie.
pub fn check_data(width: u32, height: u32, file_bytes: usize, max_px_per_byte: u64) -> Result<(), FrameError> {
    let px = u64::from(width) * u64::from(height);
    if px > (file_bytes as u64).saturating_mul(max_px_per_byte) + (1 << 16) {
        return Err(FrameError::Format(
            "the header declares more pixels than the file's data can encode",
        ));
    }
    Ok(())
}

/// Default largest frame file, bytes (1 GiB): the largest frame the core takes, 2^28 16-bit
/// samples as an uncompressed PGM, is 512 MiB plus its header.
pub const DEFAULT_MAX_FILE_BYTES: u64 = 1 << 30;

/// The environment variable that sets the largest input file of every `acv` command, bytes
/// (frames and text files alike); unset, frames may be [`DEFAULT_MAX_FILE_BYTES`].
pub const MAX_INPUT_BYTES_ENV: &str = "ACV_MAX_INPUT_BYTES";

/// The limit from [`MAX_INPUT_BYTES_ENV`] if it is set to a positive integer, else `default`.
/// A value that does not parse is ignored rather than turned into "no limit".
pub fn input_limit_bytes(default: u64) -> u64 {
    std::env::var(MAX_INPUT_BYTES_ENV)
        .ok()
        .and_then(|v| v.trim().parse::<u64>().ok())
        .filter(|&v| v > 0)
        .unwrap_or(default)
}

/// Why a bounded read failed: the operating system's error, or the file is over the limit.
#[derive(Debug)]
pub enum ReadError {
    /// The OS refused (missing file, permission, ...).
    Io(std::io::Error),
    /// More than `limit` bytes: `size` is the file's length when it is a regular file, `None`
    /// for a stream (a pipe, `/dev/zero`), of which only `limit + 1` bytes were read.
    TooLarge {
        /// The file's size, bytes, when known.
        size: Option<u64>,
        /// The limit, bytes.
        limit: u64,
    },
    /// Not a file that can be read without waiting: a named pipe (FIFO) or a socket. Opening a
    /// FIFO for reading waits for a writer, forever if there is none (`acv spot some.fifo`).
    NotRegular {
        /// What it is: `"a FIFO (named pipe)"` or `"a socket"`.
        kind: &'static str,
    },
}

/// `Some(kind)` when `path` is a FIFO or a socket (see [`ReadError::NotRegular`]), from its
/// metadata (which never blocks; symbolic links are followed, as `open` would).
#[cfg(unix)]
fn would_block(path: &std::path::Path) -> Option<&'static str> {
    use std::os::unix::fs::FileTypeExt;
    let t = std::fs::metadata(path).ok()?.file_type();
    if t.is_fifo() {
        Some("a FIFO (named pipe)")
    } else if t.is_socket() {
        Some("a socket")
    } else {
        None
    }
}

#[cfg(not(unix))]
fn would_block(_: &std::path::Path) -> Option<&'static str> {
    None
}

/// Read at most `limit` bytes of a file: the whole file, or [`ReadError::TooLarge`] after
/// reading `limit + 1` bytes. Works on pipes and devices (`/dev/zero`), whose size the metadata
/// does not tell; never allocates more than the limit allows. A FIFO or a socket is refused
/// before it is opened ([`ReadError::NotRegular`]): opening a FIFO waits for a writer.
pub fn read_bounded(path: &std::path::Path, limit: u64) -> Result<Vec<u8>, ReadError> {
    use std::io::Read;
    if let Some(kind) = would_block(path) {
        return Err(ReadError::NotRegular { kind });
    }
    let f = std::fs::File::open(path).map_err(ReadError::Io)?;
    let meta_len = f.metadata().ok().filter(|m| m.is_file()).map(|m| m.len());
    if let Some(n) = meta_len
        && n > limit
    {
        return Err(ReadError::TooLarge { size: Some(n), limit });
    }
    // Grow the buffer by hand: `read_to_end` doubles its capacity, which near the limit would
    // ask for twice the limit. Here the capacity never exceeds the limit.
    let mut f = f;
    let cap = meta_len.unwrap_or(0).min(limit).min(1 << 26) as usize;
    let mut buf: Vec<u8> = Vec::with_capacity(cap);
    let mut chunk = vec![0u8; 1 << 16];
    loop {
        let n = match f.read(&mut chunk) {
            Ok(0) => break,
            Ok(n) => n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            Err(e) => return Err(ReadError::Io(e)),
        };
        if (buf.len() + n) as u64 > limit {
            return Err(ReadError::TooLarge { size: meta_len, limit });
        }
        if buf.len() + n > buf.capacity() {
            let want = (buf.capacity().saturating_mul(2))
                .max(buf.len() + n)
                .min(limit as usize);
            buf.reserve_exact(want - buf.len());
        }
        buf.extend_from_slice(&chunk[..n]);
    }
    Ok(buf)
}
