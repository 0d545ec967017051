//! JPEG and TIFF frames: small files encoded here with the same crates' encoders, read back
//! through `decode_frame` (magic bytes), and the hostile cases refused with typed errors.

use acv_frames::{FrameError, decode_frame};
use tiff::encoder::{TiffEncoder, colortype};

/// A 37 x 23 grey ramp (odd sizes, so no row or block alignment hides a stride bug).
const W: u32 = 37;
const H: u32 = 23;

fn ramp8() -> Vec<u8> {
    (0..W * H).map(|k| ((k % W) * 6 + (k / W) * 3) as u8).collect()
}

fn ramp16() -> Vec<u16> {
    (0..W * H).map(|k| ((k % W) * 1700 + (k / W) * 97) as u16).collect()
}

fn rgb8() -> Vec<u8> {
    (0..W * H)
        .flat_map(|k| [(k * 7 % 256) as u8, (k * 13 % 256) as u8, (k * 29 % 256) as u8])
        .collect()
}

fn tiff_of<C: colortype::ColorType>(data: &[C::Inner], pages: usize) -> Vec<u8>
where
    [C::Inner]: tiff::encoder::TiffValue,
{
    let mut out = std::io::Cursor::new(Vec::new());
    let mut enc = TiffEncoder::new(&mut out).unwrap();
    for _ in 0..pages {
        enc.write_image::<C>(W, H, data).unwrap();
    }
    out.into_inner()
}

fn jpeg_of(data: &[u8], ct: jpeg_encoder::ColorType, quality: u8) -> Vec<u8> {
    let mut out = Vec::new();
    jpeg_encoder::Encoder::new(&mut out, quality)
        .encode(data, W as u16, H as u16, ct)
        .unwrap();
    out
}

fn luma(c: &[u8]) -> u16 {
    ((c[0] as u32 * 299 + c[1] as u32 * 587 + c[2] as u32 * 114 + 500) / 1000) as u16
}

fn decode_reason(e: FrameError) -> &'static str {
    match e {
        FrameError::Decode { reason, .. } => reason,
        e => panic!("expected a Decode error, got {e}"),
    }
}

#[test]
fn tiff_grey_8_and_16_bit_read_exactly() {
    let f = decode_frame(&tiff_of::<colortype::Gray8>(&ramp8(), 1), "g8.tif").unwrap();
    assert_eq!((f.width, f.height, f.bits), (W, H, 8));
    assert!(f.data.iter().zip(ramp8()).all(|(&a, b)| a == b as u16));
    let f = decode_frame(&tiff_of::<colortype::Gray16>(&ramp16(), 1), "g16.tif").unwrap();
    assert_eq!((f.width, f.height, f.bits), (W, H, 16));
    assert_eq!(f.data, ramp16());
}

#[test]
fn tiff_rgb_becomes_rec601_luma() {
    let rgb = rgb8();
    let f = decode_frame(&tiff_of::<colortype::RGB8>(&rgb, 1), "c.tif").unwrap();
    assert_eq!(f.bits, 8);
    let want: Vec<u16> = rgb.chunks_exact(3).map(luma).collect();
    assert_eq!(f.data, want);
    // 16 bit: the same weights on the 16-bit values.
    let rgb16: Vec<u16> = rgb.iter().map(|&v| v as u16 * 257).collect();
    let f = decode_frame(&tiff_of::<colortype::RGB16>(&rgb16, 1), "c16.tif").unwrap();
    assert_eq!(f.bits, 16);
    let want16: Vec<u16> = rgb16
        .chunks_exact(3)
        .map(|c| ((c[0] as u32 * 299 + c[1] as u32 * 587 + c[2] as u32 * 114 + 500) / 1000) as u16)
        .collect();
    assert_eq!(f.data, want16);
}

#[test]
fn jpeg_grey_and_colour_read_within_the_codec_error() {
    // Quality 100: the DCT round trip is within a few codes of the original.
    let g = ramp8();
    let f = decode_frame(&jpeg_of(&g, jpeg_encoder::ColorType::Luma, 100), "g.jpg").unwrap();
    assert_eq!((f.width, f.height, f.bits), (W, H, 8));
    let worst = f
        .data
        .iter()
        .zip(&g)
        .map(|(&a, &b)| (a as i32 - b as i32).abs())
        .max()
        .unwrap();
    assert!(worst <= 3, "grey JPEG q100 differs by {worst} codes");
    // Colour: a uniform colour so chroma subsampling cannot blur it; luma per Rec. 601.
    let c: Vec<u8> = (0..W * H).flat_map(|_| [200u8, 40, 90]).collect();
    let f = decode_frame(&jpeg_of(&c, jpeg_encoder::ColorType::Rgb, 100), "c.jpg").unwrap();
    let want = luma(&[200, 40, 90]) as i32;
    assert!(
        f.data.iter().all(|&v| (v as i32 - want).abs() <= 2),
        "luma {} want {want}",
        f.data[0]
    );
}

#[test]
fn hostile_files_are_refused_with_typed_errors() {
    let jpg = jpeg_of(&ramp8(), jpeg_encoder::ColorType::Luma, 90);
    // Truncated, both formats.
    let e = decode_frame(&jpg[..jpg.len() / 2], "t.jpg").unwrap_err();
    assert!(matches!(e, FrameError::Decode { .. }), "{e}");
    let tif = tiff_of::<colortype::Gray8>(&ramp8(), 1);
    let e = decode_frame(&tif[..tif.len() / 2], "t.tif").unwrap_err();
    assert!(matches!(e, FrameError::Decode { .. }), "{e}");
    // Wrong magic.
    let mut bad = jpg.clone();
    bad[1] = 0x00;
    assert!(matches!(
        decode_frame(&bad, "m.jpg").unwrap_err(),
        FrameError::UnknownFormat { .. }
    ));
    assert!(matches!(
        decode_frame(b"II*", "m.tif").unwrap_err(),
        FrameError::UnknownFormat { .. }
    ));
    // 12-bit JPEG: the frame header's precision byte set to 12 (baseline SOF0, then extended SOF1).
    let sof = jpg.windows(2).position(|w| w == [0xff, 0xc0]).unwrap();
    let mut p12 = jpg.clone();
    p12[sof + 4] = 12;
    let r = decode_reason(decode_frame(&p12, "p12.jpg").unwrap_err());
    assert!(r.contains("JPEG"), "{r}");
    p12[sof + 1] = 0xc1;
    let r = decode_reason(decode_frame(&p12, "p12.jpg").unwrap_err());
    assert!(r.contains("precision"), "{r}");
    // Huge declared size: 65000 x 65000 in the frame header, refused before decoding, naming it.
    let mut huge = jpg.clone();
    huge[sof + 5..sof + 9].copy_from_slice(&[0xfd, 0xe8, 0xfd, 0xe8]);
    let e = decode_frame(&huge, "huge.jpg").unwrap_err();
    assert!(
        matches!(
            e,
            FrameError::Size {
                width: 65000,
                height: 65000,
                ..
            }
        ),
        "{e}"
    );
    assert!(e.to_string().contains("huge.jpg: 65000x65000 px"), "{e}");
    // CMYK, both formats.
    let cmyk: Vec<u8> = (0..W * H * 4).map(|k| (k % 251) as u8).collect();
    let r = decode_reason(decode_frame(&jpeg_of(&cmyk, jpeg_encoder::ColorType::Cmyk, 90), "k.jpg").unwrap_err());
    assert!(r.contains("CMYK"), "{r}");
    let r = decode_reason(decode_frame(&tiff_of::<colortype::CMYK8>(&cmyk, 1), "k.tif").unwrap_err());
    assert!(r.contains("CMYK"), "{r}");
    // Multi-page TIFF.
    let r = decode_reason(decode_frame(&tiff_of::<colortype::Gray8>(&ramp8(), 2), "2p.tif").unwrap_err());
    assert!(r.contains("page"), "{r}");
    // Huge declared TIFF size.
    let e = decode_frame(&huge_tiff(), "huge.tif").unwrap_err();
    assert!(
        matches!(
            e,
            FrameError::Size {
                width: 100_000,
                height: 3,
                ..
            }
        ),
        "{e}"
    );
}

/// A hand-made little-endian TIFF whose first directory declares 100000 x 3 px of 8-bit grey
/// and holds 3 bytes.
fn huge_tiff() -> Vec<u8> {
    let entries: [(u16, u16, u32); 9] = [
        (256, 4, 100_000),            // ImageWidth, LONG
        (257, 4, 3),                  // ImageLength
        (258, 3, 8),                  // BitsPerSample, SHORT
        (259, 3, 1),                  // Compression: none
        (262, 3, 1),                  // Photometric: black is zero
        (273, 4, 8 + 2 + 9 * 12 + 4), // StripOffsets: just past the directory
        (277, 3, 1),                  // SamplesPerPixel
        (278, 4, 3),                  // RowsPerStrip
        (279, 4, 3),                  // StripByteCounts
    ];
    let mut t = b"II*\0".to_vec();
    t.extend(8u32.to_le_bytes());
    t.extend((entries.len() as u16).to_le_bytes());
    for (tag, ty, v) in entries {
        t.extend(tag.to_le_bytes());
        t.extend(ty.to_le_bytes());
        t.extend(1u32.to_le_bytes());
        if ty == 3 {
            t.extend((v as u16).to_le_bytes());
            t.extend([0, 0]);
        } else {
            t.extend(v.to_le_bytes());
        }
    }
    t.extend(0u32.to_le_bytes());
    t.extend([1, 2, 3]);
    t
}
