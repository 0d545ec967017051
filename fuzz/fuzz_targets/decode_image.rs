//! Arbitrary bytes as an image file for the PGM, PNG, JPEG and TIFF readers of `acv-frames` (what
//! every command that reads a frame uses). Checks: no panic; an accepted file is a valid frame (size matches the
//! samples, every sample below `2^bits`) that makes a valid `acv-core` view with its bit depth
//! (or is refused as too large), and survives encoding and decoding again, in both formats,
//! unchanged.
#![no_main]

mod common;

use acv_core::image::{ImageError, ImageView, MAX_DIMENSION};
use acv_frames::{Frame, decode_jpeg, decode_pgm, decode_png, decode_tiff, encode_pgm, encode_png};
use libfuzzer_sys::fuzz_target;

/// Frames up to this many pixels are re-encoded (the round trip of a larger one costs more than
/// it finds).
const ROUND_TRIP_MAX_PX: usize = 1 << 20;

fn check(f: &Frame) {
    f.validate().expect("a decoded frame is valid");
    let (w, h) = (f.width as usize, f.height as usize);
    match ImageView::packed(&f.data, w, h) {
        Ok(v) => {
            let v = v.with_bits(f.bits).expect("a decoded bit depth is a valid view depth");
            assert_eq!((v.width(), v.height(), v.max_value()), (w, h, f.max_value() as u32));
        }
        Err(e) => {
            assert_eq!(e, ImageError::TooLarge);
            assert!(w > MAX_DIMENSION || h > MAX_DIMENSION);
        }
    }
    if f.data.len() <= ROUND_TRIP_MAX_PX {
        let pgm = encode_pgm(f).expect("a valid frame encodes as PGM");
        assert_eq!(&decode_pgm(&pgm).expect("our PGM decodes"), f, "PGM round trip");
        let png = encode_png(f).expect("a valid frame encodes as PNG");
        assert_eq!(&decode_png(&png).expect("our PNG decodes"), f, "PNG round trip");
    }
}

/// Known finding `regressions/decode_image/png_huge_height`: `decode_png` allocates the whole
/// output buffer the header claims (a 41-byte file asks for 30 GB). True when the `IHDR` asks
/// for more than 64 MiB of samples.
fn png_claims_huge(data: &[u8]) -> bool {
    let be = |k: usize| u32::from_be_bytes([data[k], data[k + 1], data[k + 2], data[k + 3]]) as u64;
    data.len() >= 25
        && &data[12..16] == b"IHDR"
        && (be(16) * be(20)).saturating_mul(data[24].clamp(8, 16) as u64 / 8) > 64 << 20
}

fuzz_target!(|data: &[u8]| {
    if let Ok(f) = decode_pgm(data) {
        check(&f);
    }
    if !common::check_known() && png_claims_huge(data) {
        return;
    }
    if let Ok(f) = decode_png(data) {
        check(&f);
    }
    // JPEG and TIFF: sizes are checked from the header before decoding (at most 2^28 px, within
    // libFuzzer's default memory limit), so every input is fuzzed.
    if let Ok(f) = decode_jpeg(data) {
        check(&f);
    }
    if let Ok(f) = decode_tiff(data) {
        check(&f);
    }
});
