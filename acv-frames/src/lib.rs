//! # acv-frames — ACVISION's frame files
//!
//! One owned frame type, [`Frame`] (grey samples of 1 to 16 significant bits, row-major), and
//! the two file formats the project reads and writes: binary PGM ([`pgm`], `P5`, 8 bit or
//! 16 bit with maxval `2^bits − 1`) and greyscale PNG ([`png`], 8 or 16 bit with an `sBIT`
//! chunk for the significant bits), and reads JPEG ([`jpeg`]) and TIFF ([`tiff`]) photographs
//! (8- or 16-bit grey; colour reduced to Rec. 601 luma by [`luma::rec601`]). Files are told apart by their magic bytes when read
//! ([`read_frame`]) and by their extension when written ([`save_frame`]); every failure is one
//! [`FrameError`].
//!
//! Why a crate of its own: the simulator writes frames, the host tool reads them, and the HAL's
//! replay sensor loads recorded ones. Living in the simulator, the reader pulled the renderer,
//! rayon and plotters into everything that only wanted to open a file; here it needs only
//! `acv-core` (for [`acv_core::image::ImageView`]) and the `png`, `jpeg-decoder` and `tiff`
//! decoders.
#![forbid(unsafe_code)]

mod error;
mod file;
mod frame;
pub mod jpeg;
pub mod luma;
pub mod pgm;
pub mod png;
pub mod size;
pub mod tiff;

pub use error::FrameError;
pub use file::{
    decode_frame, encode_frame_for, read_frame, read_pgm, read_png, save_frame, temp_path, write_atomic, write_pgm,
    write_png,
};
pub use frame::Frame;
pub use jpeg::decode_jpeg;
pub use pgm::{decode_pgm, encode_pgm};
pub use png::{decode_png, encode_png};
pub use tiff::decode_tiff;
