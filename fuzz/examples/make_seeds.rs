//! Writes the committed seed corpora of the image fuzz targets (small hand-made files and
//! frames rendered with `acv-sim`), deterministically:
//!
//! `cargo run --manifest-path fuzz/Cargo.toml --example make_seeds`
//!
//! Each seed is the target's parameter bytes, the frame header of `fuzz_targets/common` and the
//! pixels. The rendered frames are checked to be found (spot) or detected (chessboard) through
//! the same view the target builds, so the seeds start the fuzzer deep inside the algorithms.

#[path = "../fuzz_targets/common/mod.rs"]
mod common;

use std::path::Path;

use acv_core::chessboard::{self, Board as CoreBoard, Corner};
use acv_core::image::{Pixel, Roi};
use acv_core::spot::{SpotConfig, find_spot};
use acv_frames::{Frame, encode_pgm, encode_png};
use acv_sim::{Blur, Board, BoardScene, CameraSpec, PoseSpec, Sensor, SpotScene, render_board, render_spot};
use common::{Fill, FrameSpec, Sample};

fn write(dir: &Path, name: &str, bytes: &[u8]) {
    std::fs::create_dir_all(dir).unwrap();
    std::fs::write(dir.join(name), bytes).unwrap();
    println!("{}/{name}: {} bytes", dir.display(), bytes.len());
}

/// Header and pixels of `frame` laid out as `spec` says (rows padded to the stride).
fn frame_bytes(spec: &FrameSpec, frame: &Frame) -> Vec<u8> {
    assert_eq!((spec.width, spec.height), (frame.width as usize, frame.height as usize));
    let mut out = spec.encode();
    for y in 0..spec.height {
        for x in 0..spec.stride {
            let v = if x < spec.width {
                frame.data[y * spec.width + x]
            } else {
                0
            };
            if spec.wide {
                out.extend_from_slice(&v.to_le_bytes());
            } else {
                out.push(v as u8);
            }
        }
    }
    // The last row's padding is not needed: drop it, as some drivers do.
    let bpp = if spec.wide { 2 } else { 1 };
    out.truncate(out.len() - (spec.stride - spec.width) * bpp);
    out
}

/// Parse `bytes` (after `skip` parameter bytes) the way the targets do and return the view's
/// pixels, so that the caller can check what the target will see.
fn with_view<P: Sample, R>(bytes: &[u8], skip: usize, f: impl FnOnce(&acv_core::image::ImageView<'_, P>) -> R) -> R {
    let mut r = common::Reader::new(&bytes[skip..]);
    let spec = FrameSpec::parse(&mut r);
    let mut buf = Vec::new();
    common::pixels::<P>(&spec, r.rest(), &mut buf);
    let v = common::view(&spec, &buf).expect("the seed's view is valid");
    f(&v)
}

fn decode_seeds(dir: &Path) {
    // Hand-made: a ramp, 8 bit with a header comment, and 12 bit in a 16-bit PGM.
    let ramp = |w: u32, h: u32, bits: u8| Frame {
        width: w,
        height: h,
        bits,
        data: (0..w * h).map(|k| ((k * 37) % (1 << bits)) as u16).collect(),
    };
    let mut pgm = b"P5\n# acv\n".to_vec();
    pgm.extend_from_slice(&encode_pgm(&ramp(8, 6, 8)).unwrap()[3..]);
    write(dir, "ramp8.pgm", &pgm);
    write(dir, "ramp12.pgm", &encode_pgm(&ramp(6, 4, 12)).unwrap());
    write(dir, "ramp8.png", &encode_png(&ramp(8, 6, 8)).unwrap());
    write(dir, "ramp12.png", &encode_png(&ramp(6, 4, 12)).unwrap());
}

fn spot_scene(w: u32, h: u32, bits: u8, centre: [f64; 2]) -> SpotScene {
    let mut s = SpotScene::instrument([0.0, 0.0, -1.0]);
    s.camera = CameraSpec::pinhole(w, h, 5000.0);
    s.autocollimator.focal_px = 5000.0;
    s.autocollimator.zero_px = centre;
    s.sensor = Sensor::typical(bits);
    s.spot_e = 60_000.0;
    s.seed = 3;
    s
}

fn spot_seeds(dir: &Path) {
    let cfg_default = [0u8; 12];
    // Configured explicitly (flags: bit 0 own fields, bit 2 gain given), close to the defaults.
    let cfg_own = [5u8, 64, 12, 1, 50, 3, 0, 64, 0, 0, 2, 0];

    // 8 bit, packed, default configuration.
    let f = render_spot(&spot_scene(48, 40, 8, [23.3, 19.7])).unwrap();
    let mut seed = cfg_default.to_vec();
    seed.extend(frame_bytes(&FrameSpec::packed(48, 40, false, 0), &f));
    let s = with_view::<u8, _>(&seed, 12, |v| find_spot(v, &SpotConfig::default())).expect("spot found");
    println!("  spot at ({:.3}, {:.3})", s.x_px, s.y_px);
    write(dir, "spot_u8.bin", &seed);

    // 12 bit in u16, stride in bytes with padding, a region of interest, own configuration.
    let f = render_spot(&spot_scene(48, 40, 12, [26.6, 17.2])).unwrap();
    let spec = FrameSpec {
        stride: 52,
        stride_bytes: Some(0),
        roi: Some(Roi::new(5, 3, 40, 34)),
        ..FrameSpec::packed(48, 40, true, 12)
    };
    let mut seed = cfg_own.to_vec();
    seed.extend(frame_bytes(&spec, &f));
    let s = with_view::<u16, _>(&seed, 12, |v| find_spot(v, &SpotConfig::default())).expect("spot found");
    println!("  spot at ({:.3}, {:.3})", s.x_px, s.y_px);
    write(dir, "spot_u16_roi.bin", &seed);

    // A 12×10 tile of the 8-bit frame around the spot, repeated over 300×200: many spots.
    let f = render_spot(&spot_scene(12, 10, 8, [5.5, 4.5])).unwrap();
    let spec = FrameSpec {
        fill: Fill::Repeat,
        ..FrameSpec::packed(300, 200, false, 0)
    };
    let mut seed = cfg_default.to_vec();
    seed.extend(spec.encode());
    seed.extend(f.data.iter().map(|&v| v as u8));
    write(dir, "spots_tiled.bin", &seed);
}

fn board_scene(w: u32, h: u32, bits: u8, cols: u32, rows: u32) -> BoardScene {
    let mut s = BoardScene::new(
        CameraSpec::pinhole(w, h, 600.0),
        PoseSpec {
            rotation_vector_rad: [0.15, -0.1, 0.2],
            translation_mm: [0.0, 0.0, 400.0],
        },
        Board::new(cols, rows, 7.5),
    );
    s.sensor = Sensor::typical(bits);
    s.exposure_e = 0.85 * s.sensor.full_well_e / s.board.white;
    s.blur = Blur::Gaussian { sigma_px: 0.7 };
    s.seed = 5;
    s
}

fn detect<P: Pixel>(v: &acv_core::image::ImageView<'_, P>, cols: usize, rows: usize) -> Vec<Corner> {
    let mut scratch = vec![0.0; chessboard::scratch_len(v.width(), v.height())];
    let mut out = vec![Corner::default(); cols * rows];
    let det = chessboard::detect(v, CoreBoard::new(cols, rows), &mut scratch, &mut out).expect("board detected");
    println!("  {} corners, square {:.1} px", det.count, det.square_px);
    out
}

fn board_seeds(dir: &Path) {
    // 4×3 inner corners (5×4 squares: unique labelling), 8 bit, packed.
    let f = render_board(&board_scene(64, 48, 8, 4, 3)).unwrap();
    let mut seed = vec![4, 3, 0];
    seed.extend(frame_bytes(&FrameSpec::packed(64, 48, false, 0), &f));
    with_view::<u8, _>(&seed, 3, |v| detect(v, 4, 3));
    write(dir, "board4x3_u8.bin", &seed);

    // 3×3 (ambiguous), 12 bit in u16, stride in bytes with padding.
    let f = render_board(&board_scene(56, 48, 12, 3, 3)).unwrap();
    let spec = FrameSpec {
        stride: 60,
        stride_bytes: Some(0),
        ..FrameSpec::packed(56, 48, true, 12)
    };
    let mut seed = vec![3, 3, 0];
    seed.extend(frame_bytes(&spec, &f));
    with_view::<u16, _>(&seed, 3, |v| detect(v, 3, 3));
    write(dir, "board3x3_u16.bin", &seed);
    // The same through a region of interest at the origin (one at another origin is a finding,
    // see `regressions`).
    let spec = FrameSpec {
        roi: Some(Roi::new(0, 0, 53, 46)),
        ..spec
    };
    let mut seed = vec![3, 3, 0];
    seed.extend(frame_bytes(&spec, &f));
    with_view::<u16, _>(&seed, 3, |v| detect(v, 3, 3));
    write(dir, "board3x3_u16_roi.bin", &seed);
}

/// Reproducers of findings (not seeds: they fail until the finding is fixed).
fn regressions(dir: &Path) {
    // The 4×3 board of the seed, seen through a region of interest at (3, 2): the detector
    // finds it in the packed copy of the region but refuses it in the region itself.
    let f = render_board(&board_scene(64, 48, 8, 4, 3)).unwrap();
    let spec = FrameSpec {
        roi: Some(Roi::new(3, 2, 58, 44)),
        ..FrameSpec::packed(64, 48, false, 0)
    };
    let mut seed = vec![4, 3, 0];
    seed.extend(frame_bytes(&spec, &f));
    write(&dir.join("chessboard"), "roi_origin_board4x3_u8", &seed);
}

fn main() {
    let corpus = Path::new(env!("CARGO_MANIFEST_DIR")).join("corpus");
    decode_seeds(&corpus.join("decode_image"));
    spot_seeds(&corpus.join("spot_finder"));
    board_seeds(&corpus.join("chessboard"));
    regressions(&Path::new(env!("CARGO_MANIFEST_DIR")).join("regressions"));
}
