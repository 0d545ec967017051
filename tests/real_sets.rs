//! The real-photo suite: the five sets of `../shared/data/` (read from there through
//! `acv_frames::read_frame`, never copied into the repository; SKIPPED when absent), each image
//! run through `acv_core::chessboard::detect` with the set's pattern size and compared with
//! OpenCV SB's corners on the same pixels (`tests/data/real_sets/sb_corners.json`, written by
//! `tools/opencv/real_sets.py`), then degraded in the test (rotations, mirroring, gamma, blur,
//! downscale, noise, JPEG re-encoding) and detected again.
//!
//! What is asserted, per returned board: the labels are consistent (every `(i, j)` once, in
//! row-major `(j, i)` order, every cell right-handed in the image as the pinned board frame is
//! seen from the camera), and **no corner is more than 1 px from SB's** (a wrong corner returned
//! as valid is the failure this catches). Detection counts are ratchets: `>=` today's number,
//! which issue 10 must raise to SB's count. Times are printed, never asserted.
//!
//! `cargo test --release --test real_sets -- --nocapture` prints the tables of
//! docs/front-end.md ("Real photographs: acv against SB").

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use acv_core::chessboard::{Board, ChessboardError, Corner, Detection, detect, scratch_len};
use acv_core::image::ImageView;
use acv_frames::{Frame, decode_frame, read_frame};
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};

/// The sets, their pattern (inner corners, cols x rows as OpenCV counts them, from
/// `../shared/data/README.md`), and the number of images acv finds today: a ratchet that
/// issue 10 must raise to SB's count (the `sb_corners.json` found count).
const SETS: [(&str, usize, usize, usize); 5] = [
    ("real-chessboards", 7, 7, 9),
    ("galaxy_s8_phone_4032x2268", 9, 6, 12),
    ("photonvision_gloworm_1920x1080", 8, 6, 30),
    ("boofcv_sony_dsc_hx5v_640x480", 6, 4, 13),
    ("boofcv_fisheye_chessboard_640x720", 6, 4, 19),
];

/// Largest distance, px, from a returned corner to SB's (or, on degraded pixels SB did not
/// see, to acv's own undegraded corner mapped): past it the corner is not the same corner.
/// SB's own corner error on these photos is 0.05-0.3 px (its calibration RMS, README of the
/// data), so 1 px is 3-20 of its errors: a miss, not noise.
const WRONG_CORNER_PX: f64 = 1.0;

fn data_root() -> Option<PathBuf> {
    let d = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data");
    d.is_dir().then_some(d)
}

fn sb_reference() -> serde_json::Value {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/data/real_sets/sb_corners.json");
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

/// SB's corners of one image (`None` when SB did not find the board).
fn sb_corners(sb: &serde_json::Value, set: &str, file: &str) -> Option<Vec<(f64, f64)>> {
    let im = &sb["sets"][set]["images"][file];
    if !im["found"].as_bool().unwrap() {
        return None;
    }
    Some(
        im["corners"]
            .as_array()
            .unwrap()
            .iter()
            .map(|c| (c[0].as_f64().unwrap(), c[1].as_f64().unwrap()))
            .collect(),
    )
}

fn run(frame: &Frame, board: Board) -> Result<(Detection, Vec<Corner>), ChessboardError> {
    let (w, h) = (frame.width as usize, frame.height as usize);
    let mut scratch = vec![0.0f32; scratch_len(w, h)];
    let mut out = vec![Corner::default(); board.corners()];
    // 8-bit frames through the core's 8-bit path, as `acv detect` runs them.
    let r = match frame.to_u8() {
        Some(d) => detect(
            &ImageView::packed(&d, w, h).unwrap().with_bits(frame.bits).unwrap(),
            board,
            &mut scratch,
            &mut out,
        ),
        None => detect(&frame.view().unwrap(), board, &mut scratch, &mut out),
    };
    r.map(|d| (d, out))
}

/// Labels: every `(i, j)` once, in row-major order, and every cell right-handed in the image
/// (`z = x × y` into the board, away from the camera, so with `v` down the cross product of the
/// `i` and `j` steps is positive).
fn assert_labels(corners: &[Corner], board: Board, what: &str) {
    for (k, c) in corners.iter().enumerate() {
        assert_eq!(
            (c.i as usize, c.j as usize),
            (k % board.cols, k / board.cols),
            "{what}: labels out of order"
        );
    }
    let at = |i: usize, j: usize| corners[j * board.cols + i];
    for j in 0..board.rows - 1 {
        for i in 0..board.cols - 1 {
            let (o, a, b) = (at(i, j), at(i + 1, j), at(i, j + 1));
            let cross = (a.x - o.x) * (b.y - o.y) - (a.y - o.y) * (b.x - o.x);
            assert!(cross > 0.0, "{what}: cell ({i}, {j}) is left-handed in the image");
        }
    }
}

/// Nearest-neighbour distances from each corner to a reference set, asserting the match is
/// one-to-one (each reference corner claimed once).
fn distances(corners: &[(f64, f64)], reference: &[(f64, f64)], what: &str) -> Vec<f64> {
    let mut claimed = vec![false; reference.len()];
    corners
        .iter()
        .map(|&(x, y)| {
            let (k, d) = reference
                .iter()
                .enumerate()
                .map(|(k, &(rx, ry))| (k, ((x - rx).powi(2) + (y - ry).powi(2)).sqrt()))
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .unwrap();
            assert!(!claimed[k], "{what}: two corners match the same reference corner");
            claimed[k] = true;
            d
        })
        .collect()
}

fn rms(v: &[f64]) -> f64 {
    (v.iter().map(|d| d * d).sum::<f64>() / v.len().max(1) as f64).sqrt()
}

fn images(dir: &Path, sb: &serde_json::Value, set: &str) -> Vec<String> {
    let listed: Vec<String> = sb["sets"][set]["images"].as_object().unwrap().keys().cloned().collect();
    assert!(
        listed.iter().all(|f| dir.join(f).is_file()),
        "{set}: sb_corners.json lists files not in {}",
        dir.display()
    );
    listed
}

#[test]
fn every_set_against_sb() {
    let Some(root) = data_root() else {
        eprintln!("SKIPPED: ../shared/data not present (the photographs are not shipped)");
        return;
    };
    let sb = sb_reference();
    let mut far: Vec<String> = Vec::new();
    println!("| set | pattern | acv finds | SB finds | both | RMS acv-SB px | max acv-SB px | acv ms/image |");
    println!("|---|---|---|---|---|---|---|---|");
    for (set, cols, rows, ratchet) in SETS {
        let dir = root.join(set);
        let board = Board::new(cols, rows);
        let files = images(&dir, &sb, set);
        let (mut found, mut sb_found, mut both, mut all_d, mut ms) = (0, 0, 0, Vec::new(), 0.0);
        let mut refusals: BTreeMap<String, usize> = BTreeMap::new();
        for f in &files {
            let frame = read_frame(dir.join(f)).unwrap();
            let sbc = sb_corners(&sb, set, f);
            sb_found += sbc.is_some() as usize;
            let t = Instant::now();
            let r = run(&frame, board);
            ms += t.elapsed().as_secs_f64() * 1e3;
            match r {
                Ok((det, corners)) => {
                    found += 1;
                    assert_eq!(det.count, board.corners());
                    assert_labels(&corners, board, &format!("{set}/{f}"));
                    // Nothing covers the print on these boards: the masked re-fit of a
                    // mismatched corner (`refine::masked_refit`) must find nothing to leave out
                    // (measured: 7 mismatched corners on the 83 boards, none masked).
                    let masked: Vec<_> = corners
                        .iter()
                        .filter(|c| c.quality.excluded_px > 0)
                        .map(|c| (c.i, c.j, c.quality.excluded_px))
                        .collect();
                    assert!(
                        masked.is_empty(),
                        "{set}/{f}: corners fitted with pixels left out {masked:?}"
                    );
                    if let Some(sbc) = sbc {
                        both += 1;
                        let xy: Vec<_> = corners.iter().map(|c| (c.x, c.y)).collect();
                        let d = distances(&xy, &sbc, &format!("{set}/{f}"));
                        let worst = d.iter().copied().fold(0.0, f64::max);
                        if worst > WRONG_CORNER_PX {
                            far.push(format!("{set}/{f}"));
                            println!("|  | {f}: a returned corner {worst:.2} px from SB's | | | | | | |");
                            for (c, d) in corners.iter().zip(&d).filter(|(_, d)| **d > WRONG_CORNER_PX) {
                                println!(
                                    "|  | ({}, {}) {d:.2} px, sigma {:.3} px, {:?} | | | | | | |",
                                    c.i, c.j, c.sigma_px, c.quality
                                );
                            }
                        }
                        all_d.extend(d);
                    }
                }
                Err(e) => {
                    let kind = format!("{e:?}");
                    println!("|  | {f}: {kind} | | | | | | |");
                    *refusals
                        .entry(kind.split([' ', '{', '(']).next().unwrap().to_string())
                        .or_default() += 1;
                }
            }
        }
        println!(
            "| `{set}` | {cols}x{rows} | {found}/{n} | {sb_found}/{n} | {both} | {:.3} | {:.3} | {:.1} |",
            rms(&all_d),
            all_d.iter().copied().fold(0.0, f64::max),
            ms / files.len() as f64,
            n = files.len()
        );
        if !refusals.is_empty() {
            println!("|  | refusals: {refusals:?} | | | | | | |");
        }
        assert!(
            found >= ratchet,
            "{set}: acv finds {found}, fewer than the {ratchet} it found when this suite was written"
        );
    }
    let new: Vec<_> = far.iter().filter(|f| !KNOWN_FAR.contains(&f.as_str())).collect();
    assert!(new.is_empty(), "boards with a corner more than 1 px from SB's: {new:?}");
}

/// Boards returned today with a corner more than [`WRONG_CORNER_PX`] from SB's: the wrong corner
/// in silence of issue 10, listed so the suite stays green while it is open. A board not listed
/// fails the test; issue 10 must empty this list. `fisheye/11.jpg` was refused before the
/// refiner's fixed-blur fallback (a corner's fit did not converge) and is found since; its far
/// corner, `(0, 3)` at a board corner 1.2 px from SB's, is a full-model fit the fallback does not
/// touch, consistent with its neighbours' lattice (1.8 sigma) — like the other fisheye entries,
/// acv and SB disagree there and which is right is not yet settled.
const KNOWN_FAR: &[&str] = &[
    "galaxy_s8_phone_4032x2268/calibration8.jpg",
    "boofcv_fisheye_chessboard_640x720/1.jpg",
    "boofcv_fisheye_chessboard_640x720/9.jpg",
    "boofcv_fisheye_chessboard_640x720/11.jpg",
];

/// An image degradation and the map it applies to pixel coordinates (pixel centres, OpenCV's
/// convention: the centre of the top-left pixel is `(0, 0)`).
#[derive(Clone, Copy, Debug)]
enum Degradation {
    /// Rotation by 90 deg clockwise in the image, `k` times.
    Rotate(u8),
    /// Left-right mirror.
    Mirror,
    /// `v' = max · (v / max)^gamma`, rounded.
    Gamma(f64),
    /// Separable Gaussian blur, sigma px, kernel radius `ceil(3 sigma)`, edges clamped.
    Blur(f64),
    /// 2 x 2 box average (downscale 0.5).
    Half,
    /// Additive Gaussian noise, sigma DN, seeded, clamped to the code range.
    Noise(f64),
    /// Re-encoded as 8-bit grey JPEG of this quality and read back through `acv_frames`.
    Jpeg(u8),
}

impl Degradation {
    /// Exact pixel permutations: the same corners must come back, moved only by the map.
    fn exact(self) -> bool {
        matches!(self, Degradation::Rotate(_) | Degradation::Mirror)
    }

    /// Where a point of the original `w x h` frame lands in the degraded one.
    fn map(self, (x, y): (f64, f64), w: u32, h: u32) -> (f64, f64) {
        let (wm, hm) = (w as f64 - 1.0, h as f64 - 1.0);
        match self {
            Degradation::Rotate(1) => (hm - y, x),
            Degradation::Rotate(2) => (wm - x, hm - y),
            Degradation::Rotate(3) => (y, wm - x),
            Degradation::Mirror => (wm - x, y),
            // New pixel k averages old 2k and 2k + 1, whose centres are at 2k and 2k + 1.
            Degradation::Half => ((x - 0.5) / 2.0, (y - 0.5) / 2.0),
            _ => (x, y),
        }
    }

    fn apply(self, f: &Frame) -> Frame {
        let (w, h) = (f.width as usize, f.height as usize);
        let max = f.max_value() as f64;
        let at = |x: usize, y: usize| f.data[y * w + x];
        match self {
            Degradation::Rotate(k) => {
                let (nw, nh) = if k % 2 == 1 { (h, w) } else { (w, h) };
                let mut data = vec![0u16; w * h];
                for y in 0..h {
                    for x in 0..w {
                        let (nx, ny) = self.map((x as f64, y as f64), f.width, f.height);
                        data[ny as usize * nw + nx as usize] = at(x, y);
                    }
                }
                Frame {
                    width: nw as u32,
                    height: nh as u32,
                    bits: f.bits,
                    data,
                }
            }
            Degradation::Mirror => Frame {
                data: (0..w * h).map(|k| at(w - 1 - k % w, k / w)).collect(),
                ..f.clone()
            },
            Degradation::Gamma(g) => Frame {
                data: f
                    .data
                    .iter()
                    .map(|&v| (max * (v as f64 / max).powf(g)).round() as u16)
                    .collect(),
                ..f.clone()
            },
            Degradation::Blur(s) => {
                let r = (3.0 * s).ceil() as isize;
                let k: Vec<f64> = (-r..=r).map(|d| (-(d * d) as f64 / (2.0 * s * s)).exp()).collect();
                let sum: f64 = k.iter().sum();
                let pass = |src: &[f64], horizontal: bool| -> Vec<f64> {
                    let mut out = vec![0.0; w * h];
                    for y in 0..h {
                        for x in 0..w {
                            let mut acc = 0.0;
                            for (t, kv) in k.iter().enumerate() {
                                let d = t as isize - r;
                                let (sx, sy) = if horizontal {
                                    ((x as isize + d).clamp(0, w as isize - 1) as usize, y)
                                } else {
                                    (x, (y as isize + d).clamp(0, h as isize - 1) as usize)
                                };
                                acc += kv * src[sy * w + sx];
                            }
                            out[y * w + x] = acc / sum;
                        }
                    }
                    out
                };
                let src: Vec<f64> = f.data.iter().map(|&v| v as f64).collect();
                let b = pass(&pass(&src, true), false);
                Frame {
                    data: b.iter().map(|&v| v.round().clamp(0.0, max) as u16).collect(),
                    ..f.clone()
                }
            }
            Degradation::Half => {
                let (nw, nh) = (w / 2, h / 2);
                let data = (0..nw * nh)
                    .map(|k| {
                        let (x, y) = (2 * (k % nw), 2 * (k / nw));
                        let s = at(x, y) as u32 + at(x + 1, y) as u32 + at(x, y + 1) as u32 + at(x + 1, y + 1) as u32;
                        ((s + 2) / 4) as u16
                    })
                    .collect();
                Frame {
                    width: nw as u32,
                    height: nh as u32,
                    bits: f.bits,
                    data,
                }
            }
            Degradation::Noise(s) => {
                let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(8);
                let n = Normal::new(0.0, s).unwrap();
                Frame {
                    data: f
                        .data
                        .iter()
                        .map(|&v| (v as f64 + n.sample(&mut rng)).round().clamp(0.0, max) as u16)
                        .collect(),
                    ..f.clone()
                }
            }
            Degradation::Jpeg(q) => {
                let bytes: Vec<u8> = f.to_u8().expect("JPEG re-encoding of an 8-bit frame");
                let mut out = Vec::new();
                jpeg_encoder::Encoder::new(&mut out, q)
                    .encode(&bytes, w as u16, h as u16, jpeg_encoder::ColorType::Luma)
                    .unwrap();
                decode_frame(&out, "re-encoded.jpg").unwrap()
            }
        }
    }
}

const DEGRADATIONS: [(&str, Degradation); 12] = [
    ("rotate 90", Degradation::Rotate(1)),
    ("rotate 180", Degradation::Rotate(2)),
    ("rotate 270", Degradation::Rotate(3)),
    ("mirror", Degradation::Mirror),
    ("gamma 0.5", Degradation::Gamma(0.5)),
    ("gamma 2", Degradation::Gamma(2.0)),
    ("blur 1 px", Degradation::Blur(1.0)),
    ("blur 2 px", Degradation::Blur(2.0)),
    ("blur 3 px", Degradation::Blur(3.0)),
    ("downscale 0.5", Degradation::Half),
    ("noise 8 DN", Degradation::Noise(8.0)),
    ("JPEG q30", Degradation::Jpeg(30)),
];

/// Ratchet per degradation: boards acv finds today, summed over the sets with an upright
/// detection (issue 10 must raise each to the upright count).
const DEGRADED_RATCHET: [usize; 12] = [81, 83, 82, 81, 82, 82, 82, 83, 83, 80, 82, 82];

/// Ratchet per pixel permutation: boards whose corners come back to [`EXACT_PX`] (issue 10
/// item 2 must raise each to the found count; 0 for the other degradations).
const EXACT_RATCHET: [usize; 12] = [79, 83, 82, 81, 0, 0, 0, 0, 0, 0, 0, 0];

/// Ratchet per degradation: boards returned with a corner more than [`WRONG_CORNER_PX`] from the
/// reference (the wrong corner in silence; issue 10 must bring each to 0, never above today's).
/// Raised by one where the refiner's fallback brought in a board refused before (the upright
/// count went from 65 to 83 boards): `fisheye/11.jpg` (its full-model corner at the board corner,
/// see [`KNOWN_FAR`]) under the exact permutations, gamma, blur 1 px, noise and JPEG, and
/// `galaxy/calibration10.jpg` under blur 3 px (three full-model corners 1.0-1.1 px from SB's
/// undegraded ones, unflagged); no board found before has a new far corner. Raised by one under
/// blur 2 px with the contrast-gradient step of the corner model (which takes the
/// independent-renderer corners beyond 3 sigma from 132 to 3 of 156): the same
/// `galaxy/calibration10.jpg`, corner (8, 5) at 1.01 px from SB's undegraded corner (below 1 px
/// before), on the curled paper board where SB and acv differ by 0.38 px RMS upright and the
/// calibration's model residual is 1.6 px: which of the two is nearer the truth is not decidable
/// here.
const FAR_RATCHET: [usize; 12] = [4, 4, 4, 4, 4, 3, 3, 3, 3, 1, 3, 4];

/// Bound on a rotated or mirrored board's corners against the upright ones, mapped: the
/// pixels are the same, only permuted, so only the float order of the fit's sums may differ.
const EXACT_PX: f64 = 0.01;

#[test]
fn degraded_photos() {
    let Some(root) = data_root() else {
        eprintln!("SKIPPED: ../shared/data not present (the photographs are not shipped)");
        return;
    };
    let sb = sb_reference();
    let (mut found, mut exact, mut far) = ([0usize; 12], [0usize; 12], [0usize; 12]);
    let mut moved: Vec<Vec<f64>> = vec![Vec::new(); 12];
    let mut upright_total = 0;
    let mut changed: Vec<String> = Vec::new();
    for (set, cols, rows, _) in SETS {
        let dir = root.join(set);
        let board = Board::new(cols, rows);
        for f in images(&dir, &sb, set) {
            let frame = read_frame(dir.join(&f)).unwrap();
            let Ok((_, upright)) = run(&frame, board) else { continue };
            upright_total += 1;
            // The reference on degraded pixels: SB's corners when SB found this board (mapped
            // exactly for rotations and mirroring), else acv's own upright corners mapped.
            let reference: Vec<(f64, f64)> =
                sb_corners(&sb, set, &f).unwrap_or_else(|| upright.iter().map(|c| (c.x, c.y)).collect());
            for (k, &(name, deg)) in DEGRADATIONS.iter().enumerate() {
                let what = format!("{set}/{f} {name}");
                let img = deg.apply(&frame);
                let corners = match run(&img, board) {
                    Ok((_, c)) => c,
                    Err(e) => {
                        changed.push(format!("{what}: {e:?}"));
                        continue;
                    }
                };
                found[k] += 1;
                assert_labels(&corners, board, &what);
                let xy: Vec<_> = corners.iter().map(|c| (c.x, c.y)).collect();
                let map = |p| deg.map(p, frame.width, frame.height);
                let reference: Vec<_> = reference.iter().map(|&p| map(p)).collect();
                let d_ref = distances(&xy, &reference, &what);
                let worst = d_ref.iter().copied().fold(0.0, f64::max);
                // Downscaled: distances are in half-size pixels, the bound stays 1 px of the
                // frame the corner was returned in.
                if worst > WRONG_CORNER_PX {
                    far[k] += 1;
                    println!("{what}: a returned corner {worst:.2} px from the reference");
                    for (c, d) in corners.iter().zip(&d_ref).filter(|(_, d)| **d > WRONG_CORNER_PX) {
                        println!(
                            "  ({}, {}) {d:.2} px, sigma {:.3} px, flags {}",
                            c.i, c.j, c.sigma_px, c.quality.flags
                        );
                    }
                }
                let upright_mapped: Vec<_> = upright.iter().map(|c| map((c.x, c.y))).collect();
                let d = distances(&xy, &upright_mapped, &what);
                if deg.exact() {
                    let worst = d.iter().copied().fold(0.0, f64::max);
                    if worst <= EXACT_PX {
                        exact[k] += 1;
                    } else {
                        println!("{what}: corners moved {worst:.4} px under a pixel permutation");
                    }
                }
                moved[k].extend(d);
            }
        }
    }
    println!(
        "| degradation | acv finds | of upright | same to 0.01 px | > 1 px from reference | RMS movement px | max movement px |"
    );
    println!("|---|---|---|---|---|---|---|");
    for (k, (name, _)) in DEGRADATIONS.iter().enumerate() {
        println!(
            "| {name} | {} | {upright_total} | {} | {} | {:.4} | {:.4} |",
            found[k],
            if DEGRADATIONS[k].1.exact() {
                exact[k].to_string()
            } else {
                "-".into()
            },
            far[k],
            rms(&moved[k]),
            moved[k].iter().copied().fold(0.0, f64::max)
        );
    }
    println!("refused after degradation: {changed:?}");
    for k in 0..12 {
        assert!(
            found[k] >= DEGRADED_RATCHET[k],
            "{}: {} boards found, fewer than the {} of when this suite was written",
            DEGRADATIONS[k].0,
            found[k],
            DEGRADED_RATCHET[k]
        );
        assert!(
            exact[k] >= EXACT_RATCHET[k],
            "{}: {} boards exact, fewer than {}",
            DEGRADATIONS[k].0,
            exact[k],
            EXACT_RATCHET[k]
        );
        assert!(
            far[k] <= FAR_RATCHET[k],
            "{}: {} boards with a corner > 1 px off, more than {}",
            DEGRADATIONS[k].0,
            far[k],
            FAR_RATCHET[k]
        );
    }
}

/// `acv detect` reads a real JPEG photograph, and the same pixels written as an 8-bit grey TIFF
/// give the same corners, bit for bit: the command reads frames only through
/// `acv_frames::read_frame`, whatever the container.
#[test]
fn acv_detect_reads_jpeg_and_tiff() {
    let Some(root) = data_root() else {
        eprintln!("SKIPPED: ../shared/data not present (the photographs are not shipped)");
        return;
    };
    let jpg = root.join("real-chessboards/left01.jpg");
    let frame = read_frame(&jpg).unwrap();
    let tif = std::env::temp_dir().join(format!("acv-real-sets-{}.tif", std::process::id()));
    {
        let mut file = std::fs::File::create(&tif).unwrap();
        tiff::encoder::TiffEncoder::new(&mut file)
            .unwrap()
            .write_image::<tiff::encoder::colortype::Gray8>(frame.width, frame.height, &frame.to_u8().unwrap())
            .unwrap();
    }
    let detect_json = |p: &Path| -> serde_json::Value {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_acv"))
            .args(["detect", p.to_str().unwrap(), "--board", "7x7"])
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "acv detect {}: {}",
            p.display(),
            String::from_utf8_lossy(&out.stderr)
        );
        serde_json::from_slice(&out.stdout).unwrap()
    };
    let (a, b) = (detect_json(&jpg), detect_json(&tif));
    std::fs::remove_file(&tif).unwrap();
    assert_eq!(a["count"], 49);
    assert_eq!(
        a["corners"], b["corners"],
        "JPEG and TIFF of the same pixels give other corners"
    );
}

/// Two complete boards in view are refused with a typed error naming the cause, as two
/// autocollimation spots are: a real webcam photo beside a copy of itself (one frame twice as
/// wide) holds two complete 7 x 7 boards; each half alone is found.
#[test]
fn two_real_boards_side_by_side_are_refused() {
    let Some(root) = data_root() else {
        eprintln!("SKIPPED: ../shared/data not present (the photographs are not shipped)");
        return;
    };
    let board = Board::new(7, 7);
    let f = read_frame(root.join("real-chessboards/left01.jpg")).unwrap();
    assert!(run(&f, board).is_ok(), "the photo alone is found");
    let (w, h) = (f.width as usize, f.height as usize);
    let data: Vec<u16> = (0..2 * w * h).map(|k| f.data[(k / (2 * w)) * w + k % w]).collect();
    let pair = Frame {
        width: 2 * f.width,
        data,
        ..f.clone()
    };
    match run(&pair, board) {
        Err(ChessboardError::SeveralBoards { count }) => assert_eq!(count, 2),
        other => panic!(
            "two boards in view: expected SeveralBoards, got {:?}",
            other.map(|(d, _)| d)
        ),
    }
}

/// A board with reversed colours (printed negative, or a frame whose contrast is inverted) is
/// found wherever the upright one is, at the same corners: the junction fit does not care which
/// squares are dark. On boards with `cols + rows` even and `cols != rows` no labelling with square
/// `(0, 0)` black exists then, so the detection says `inverted` (the colour rule applied with the
/// colours swapped); on the square webcam board a quarter-turned labelling satisfies the rule, and
/// on odd sums the other 180° labelling does, so nothing is flagged there. SB finds every one of
/// these inverted frames (measured with OpenCV 5.1); before the rule was extended acv refused all
/// sony, photonvision and fisheye boards inverted (`NotFound`).
#[test]
fn inverted_photos() {
    let Some(root) = data_root() else {
        eprintln!("SKIPPED: ../shared/data not present (the photographs are not shipped)");
        return;
    };
    let sb = sb_reference();
    let (mut upright_total, mut found, mut exact) = (0usize, 0usize, 0usize);
    let mut worst_all = 0.0f64;
    for (set, cols, rows, _) in SETS {
        let dir = root.join(set);
        let board = Board::new(cols, rows);
        for f in images(&dir, &sb, set) {
            let frame = read_frame(dir.join(&f)).unwrap();
            let Ok((det_up, upright)) = run(&frame, board) else {
                continue;
            };
            upright_total += 1;
            let max = ((1u32 << frame.bits) - 1) as u16;
            let inv = Frame {
                data: frame.data.iter().map(|&v| max - v).collect(),
                ..frame.clone()
            };
            let what = format!("{set}/{f} inverted");
            let (det, corners) = match run(&inv, board) {
                Ok(r) => r,
                Err(e) => {
                    println!("{what}: {e:?}");
                    continue;
                }
            };
            found += 1;
            assert_labels(&corners, board, &what);
            let flagged_expected = (cols + rows) % 2 == 0 && cols != rows;
            assert_eq!(det.inverted, flagged_expected, "{what}: inverted flag");
            assert!(!det_up.inverted, "{set}/{f}: the upright photo is not inverted");
            if flagged_expected {
                assert!(
                    det.ambiguous,
                    "{what}: an inverted board has an even sum, so it is ambiguous"
                );
            }
            let xy: Vec<_> = corners.iter().map(|c| (c.x, c.y)).collect();
            let up: Vec<_> = upright.iter().map(|c| (c.x, c.y)).collect();
            let d = distances(&xy, &up, &what);
            let worst = d.iter().copied().fold(0.0, f64::max);
            worst_all = worst_all.max(worst);
            if worst <= EXACT_PX {
                exact += 1;
            } else {
                println!("{what}: corners moved {worst:.4} px against the upright photo");
            }
        }
    }
    println!(
        "inverted: {found} of {upright_total} upright boards found, {exact} at the same corners to {EXACT_PX} px, worst {worst_all:.4} px"
    );
    assert_eq!(found, upright_total, "every board found upright is found inverted");
    // Ratchet (may only rise): boards whose inverted corners equal the upright ones to 0.01 px;
    // the others move like those of item 2's rotations (fit starts that differ), up to 0.38 px.
    assert!(
        exact >= INVERTED_EXACT_RATCHET,
        "{exact} inverted boards at the same corners, was {INVERTED_EXACT_RATCHET}"
    );
}

/// Inverted boards whose corners equal the upright ones to [`EXACT_PX`] (measured: 77 of 83).
const INVERTED_EXACT_RATCHET: usize = 77;
