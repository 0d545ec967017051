//! The image fixtures of `fixtures/frames/`: they equal their generator's output, the renderer
//! reproduces every frame bit for bit from its committed scene, and the front end (chessboard
//! detector and spot finder of `acv-core`) gives the truth or the right typed error on each.
//!
//! Accuracy bounds (from the noise, not tuned to pass):
//! - noisy board frames: the corners' RMS error against the truth (per coordinate) must not
//!   exceed 3× the RMS of their own reported standard uncertainties `sigma_px`. If the reported
//!   uncertainty is right the ratio is 1 ± 0.1 for 54 corners (108 coordinates), so 3× can only
//!   fail for a biased detector or an uncertainty that is understated by a factor of 3;
//! - the noise-free frame (quantisation only): RMS error below 0.05 px, the model error alone
//!   (0.05 px is 17 µm on the artefact at 5 m with the instrument's f = 14 493 px);
//! - spots: each coordinate of the centre within 5 reported standard uncertainties of the truth
//!   (a 5σ miss has probability 6e-7 for a correct estimator), and the tilts within 5 of theirs.

use std::path::{Path, PathBuf};

use acv_core::autocollimation::Autocollimator;
use acv_core::chessboard::{self, ChessboardError, Corner, Detection};
use acv_core::image::ImageView;
use acv_core::nalgebra::{Matrix2, Vector2};
use acv_core::spot::{Spot, SpotConfig, SpotError, find_spot};
use acv_frames::Frame;
use acv_sim::{BoardScene, BoardTruth, SpotScene, SpotTruth};
use serde_json::Value;

#[allow(dead_code)]
#[path = "../tools/gen/gen_frames.rs"]
mod generator;

use generator::{Case, Expect, Scene};

fn dir() -> PathBuf {
    generator::fixture_dir()
}

fn read(name: &str) -> String {
    let p = dir().join(name);
    std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

fn load_frame(p: &Path) -> Frame {
    let r = match p.extension().and_then(|e| e.to_str()) {
        Some("png") => acv_frames::read_png(p),
        Some("pgm") => acv_frames::read_pgm(p),
        _ => panic!("{}: unknown extension", p.display()),
    };
    r.unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

/// The scene as committed, parsed from its tagged JSON.
enum Committed {
    Board(BoardScene),
    Spot(SpotScene),
}

fn committed_scene(c: &Case) -> Committed {
    let v: Value = serde_json::from_str(&read(&format!("{}.scene.json", c.name))).unwrap();
    if let Some(b) = v.get("board") {
        Committed::Board(serde_json::from_value(b.clone()).unwrap())
    } else {
        Committed::Spot(serde_json::from_value(v["spot"].clone()).unwrap())
    }
}

#[test]
fn fixtures_match_their_generator() {
    let cases = generator::cases();
    for c in &cases {
        assert_eq!(
            read(&format!("{}.scene.json", c.name)),
            generator::pretty(&c.scene),
            "{}.scene.json drifted",
            c.name
        );
        assert_eq!(
            read(&format!("{}.truth.json", c.name)),
            generator::truth_text(c),
            "{}.truth.json drifted",
            c.name
        );
        if let Scene::Spot(s) = &c.scene {
            assert_eq!(
                read(&format!("{}.config.json", c.name)),
                generator::pretty(&generator::spot_config(s)),
                "{}.config.json drifted",
                c.name
            );
        }
    }
    assert_eq!(read("cases.json"), generator::pretty(&generator::index(&cases)));
}

/// Rendering each committed scene gives exactly the committed pixels (size, depth and every
/// sample). This is what makes the fixtures reproducible: any change to the renderer or the
/// sensor model that moves one DN anywhere shows up here.
#[test]
fn renderer_reproduces_every_fixture_bit_for_bit() {
    for c in generator::cases() {
        let t0 = std::time::Instant::now();
        let rendered = match committed_scene(&c) {
            Committed::Board(s) => acv_sim::render_board(&s).unwrap(),
            Committed::Spot(s) => acv_sim::render_spot(&s).unwrap(),
        };
        let file = load_frame(&dir().join(c.image()));
        assert_eq!(
            (rendered.width, rendered.height, rendered.bits),
            (file.width, file.height, file.bits),
            "{}: size or depth differs",
            c.name
        );
        let diff = rendered.data.iter().zip(&file.data).filter(|(a, b)| a != b).count();
        assert_eq!(diff, 0, "{}: {diff} pixels differ from the committed frame", c.name);
        println!(
            "{:<22} {}x{} {:>2} bit  reproduced bit for bit ({:.1} s)",
            c.image(),
            file.width,
            file.height,
            file.bits,
            t0.elapsed().as_secs_f64()
        );
    }
}

fn run_detector(f: &Frame, board: chessboard::Board) -> (Result<Detection, ChessboardError>, Vec<Corner>) {
    let (w, h) = (f.width as usize, f.height as usize);
    let mut scratch = vec![0.0f32; chessboard::scratch_len(w, h)];
    let mut out = vec![Corner::default(); board.corners()];
    let r = if f.bits <= 8 {
        let px: Vec<u8> = f.data.iter().map(|&v| v as u8).collect();
        let img = ImageView::packed(&px, w, h).unwrap().with_bits(f.bits).unwrap();
        chessboard::detect(&img, board, &mut scratch, &mut out)
    } else {
        let img = ImageView::packed(&f.data, w, h).unwrap().with_bits(f.bits).unwrap();
        chessboard::detect(&img, board, &mut scratch, &mut out)
    };
    (r, out)
}

fn board_of(c: &Case) -> (chessboard::Board, BoardTruth) {
    let truth: BoardTruth = serde_json::from_str(&read(&format!("{}.truth.json", c.name))).unwrap();
    let b = &truth.scene.board;
    (chessboard::Board::new(b.cols as usize, b.rows as usize), truth)
}

/// Every board frame that shows the whole board: all corners found, each with the right
/// `(i, j)`, positions within the bound of the module documentation.
#[test]
fn detector_finds_and_labels_every_corner() {
    let mut failures = Vec::new();
    println!(
        "{:<20} {:>6} {:>9} {:>9} {:>9} {:>9} {:>9} {:>7}",
        "case", "found", "rms_px", "bias_x", "bias_y", "max_px", "rms_sig", "ratio"
    );
    for c in generator::cases().iter().filter(|c| c.expect == Expect::Corners) {
        let (board, truth) = board_of(c);
        let frame = load_frame(&dir().join(c.image()));
        let (r, out) = run_detector(&frame, board);
        let det = match r {
            Ok(d) => d,
            Err(e) => {
                println!("{:<20} FAILED: {e:?} ({e})", c.name);
                failures.push(format!("{}: {e:?}", c.name));
                continue;
            }
        };
        assert_eq!(det.count, board.corners(), "{}", c.name);
        assert!(!det.ambiguous, "{}: a 9x6 board is uniquely identifiable", c.name);
        let mut seen = vec![false; board.corners()];
        let (mut se2, mut sig2, mut bx, mut by, mut emax) = (0.0, 0.0, 0.0, 0.0, 0.0f64);
        for k in &out[..det.count] {
            let idx = k.j as usize * board.cols + k.i as usize;
            assert!(!seen[idx], "{}: corner ({}, {}) reported twice", c.name, k.i, k.j);
            seen[idx] = true;
            let t = &truth.corners[idx];
            assert_eq!((t.i, t.j), (k.i as u32, k.j as u32));
            // The label is the nearest truth corner's (a mislabelling moves a corner by a square).
            let nearest = truth
                .corners
                .iter()
                .min_by(|a, b| {
                    let da = (a.x - k.x).powi(2) + (a.y - k.y).powi(2);
                    let db = (b.x - k.x).powi(2) + (b.y - k.y).powi(2);
                    da.total_cmp(&db)
                })
                .unwrap();
            assert_eq!(
                (nearest.i, nearest.j),
                (k.i as u32, k.j as u32),
                "{}: corner at ({:.2}, {:.2}) mislabelled",
                c.name,
                k.x,
                k.y
            );
            let (dx, dy) = (k.x - t.x, k.y - t.y);
            se2 += dx * dx + dy * dy;
            sig2 += k.sigma_px * k.sigma_px;
            bx += dx;
            by += dy;
            emax = emax.max((dx * dx + dy * dy).sqrt());
        }
        let n = det.count as f64;
        let rms = (se2 / (2.0 * n)).sqrt(); // per coordinate
        let rms_sigma = (sig2 / n).sqrt();
        println!(
            "{:<20} {:>6} {:>9.5} {:>9.5} {:>9.5} {:>9.5} {:>9.5} {:>7.2}",
            c.name,
            det.count,
            rms,
            bx / n,
            by / n,
            emax,
            rms_sigma,
            rms / rms_sigma
        );
        let s = &truth.scene.sensor;
        let noiseless = !s.shot_noise && s.read_noise_e == 0.0;
        if noiseless {
            if !(rms < 0.05) {
                failures.push(format!("{}: RMS {rms:.4} px >= 0.05 px on a noise-free frame", c.name));
            }
        } else if !(rms <= 3.0 * rms_sigma) {
            failures.push(format!(
                "{}: RMS {rms:.5} px > 3 x the reported sigma {rms_sigma:.5} px",
                c.name
            ));
        }
    }
    assert!(failures.is_empty(), "detector failures:\n{}", failures.join("\n"));
}

/// A board that is partly hidden is reported as such: never a full, mislabelled set.
#[test]
fn occluded_boards_are_partially_visible() {
    let mut failures = Vec::new();
    for c in generator::cases()
        .iter()
        .filter(|c| c.expect == Expect::PartiallyVisible)
    {
        let (board, truth) = board_of(c);
        let hidden = truth.corners.iter().filter(|k| k.occluded).count();
        assert!(hidden > 0, "{}: the fixture must hide corners", c.name);
        let frame = load_frame(&dir().join(c.image()));
        match run_detector(&frame, board).0 {
            Err(ChessboardError::PartiallyVisible { found, expected }) => {
                println!("{}: PartiallyVisible {found} of {expected} ({hidden} hidden)", c.name);
                assert_eq!(expected, board.corners());
                assert!(found < expected);
            }
            Ok(d) => panic!(
                "{}: {} corners reported although {hidden} are hidden (mislabelled)",
                c.name, d.count
            ),
            Err(e) => {
                println!(
                    "{}: {e:?} instead of PartiallyVisible ({hidden} corners hidden)",
                    c.name
                );
                failures.push(format!("{}: {e:?}", c.name));
            }
        }
    }
    assert!(
        failures.is_empty(),
        "expected PartiallyVisible:\n{}",
        failures.join("\n")
    );
}

/// The channel and finder settings of a spot fixture, from its committed config.
fn spot_settings(c: &Case) -> (Autocollimator, SpotConfig) {
    let v: Value = serde_json::from_str(&read(&format!("{}.config.json", c.name))).unwrap();
    let f = |x: &Value| x.as_f64().unwrap();
    let mut ac = Autocollimator::new(
        f(&v["focal_px"]),
        Vector2::new(f(&v["zero_px"][0]), f(&v["zero_px"][1])),
    );
    let m = &v["coupling"];
    ac.coupling = Matrix2::new(f(&m[0][0]), f(&m[0][1]), f(&m[1][0]), f(&m[1][1]));
    let r = &v["boresight_rotation_vector_rad"];
    ac.boresight = acv_core::rotation::exp_so3(&acv_core::math::Vec3::new(f(&r[0]), f(&r[1]), f(&r[2])));
    let cfg = SpotConfig {
        gain_dn_per_e: Some(f(&v["gain_dn_per_e"])),
        ..SpotConfig::default()
    };
    (ac, cfg)
}

fn run_spot(f: &Frame, cfg: &SpotConfig) -> Result<Spot, SpotError> {
    let (w, h) = (f.width as usize, f.height as usize);
    if f.bits <= 8 {
        let px: Vec<u8> = f.data.iter().map(|&v| v as u8).collect();
        find_spot(&ImageView::packed(&px, w, h).unwrap().with_bits(f.bits).unwrap(), cfg)
    } else {
        find_spot(
            &ImageView::packed(&f.data, w, h).unwrap().with_bits(f.bits).unwrap(),
            cfg,
        )
    }
}

#[test]
fn spot_fixtures_give_the_centre_or_the_typed_error() {
    for c in generator::cases().iter().filter(|c| matches!(c.scene, Scene::Spot(_))) {
        let truth: SpotTruth = serde_json::from_str(&read(&format!("{}.truth.json", c.name))).unwrap();
        let (ac, cfg) = spot_settings(c);
        let frame = load_frame(&dir().join(c.image()));
        let r = run_spot(&frame, &cfg);
        match c.expect {
            Expect::Spot => {
                let s = r.unwrap_or_else(|e| panic!("{}: {e:?}", c.name));
                let t = truth.spot_px.expect("a spot case has a spot");
                let (ux, uy) = s.uncertainty_px();
                let (zx, zy) = ((s.x_px - t[0]) / ux, (s.y_px - t[1]) / uy);
                let m = ac.reading(&s.centre(), &s.covariance()).unwrap();
                let k = acv_core::conventions::ARCSEC_PER_RAD;
                let (dt, dp) = (
                    m.theta_rad * k - truth.tilts_arcsec[0],
                    m.psi_rad * k - truth.tilts_arcsec[1],
                );
                let (st, sp) = (m.sigma_theta_rad * k, m.sigma_psi_rad * k);
                println!(
                    "{}: centre error ({:+.5}, {:+.5}) px = ({zx:+.2}, {zy:+.2}) sigma, sigma ({ux:.5}, {uy:.5}) px; \
                     tilt error ({dt:+.4}, {dp:+.4}) arcsec, sigma ({st:.4}, {sp:.4}) arcsec; snr {:.0}",
                    c.name,
                    s.x_px - t[0],
                    s.y_px - t[1],
                    s.snr
                );
                assert!(
                    zx.abs() < 5.0 && zy.abs() < 5.0,
                    "{}: centre off by ({zx}, {zy}) sigma",
                    c.name
                );
                assert!(
                    dt.abs() < 5.0 * st && dp.abs() < 5.0 * sp,
                    "{}: tilts off by ({dt}, {dp}) arcsec",
                    c.name
                );
            }
            Expect::NoSpot => {
                assert!(truth.spot_px.is_none());
                assert_eq!(r, Err(SpotError::NoSpot), "{}", c.name);
            }
            Expect::SeveralSpots => {
                assert!(
                    matches!(r, Err(SpotError::SeveralSpots { count: 2 })),
                    "{}: {r:?}",
                    c.name
                );
            }
            Expect::Saturated => {
                assert!(matches!(r, Err(SpotError::Saturated { .. })), "{}: {r:?}", c.name);
            }
            _ => unreachable!("{}: not a spot expectation", c.name),
        }
    }
}
