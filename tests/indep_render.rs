//! The detector on frames from a renderer that is not acv-sim (`tools/opencv/indep_render.py`:
//! numpy and OpenCV, 8× supersampling, exact truth from the homography and the k1 model), two of
//! its scenes committed in `tests/data/indep_render/` with their truth and OpenCV SB's result:
//!
//! - `roll-170-k1-0.2-13x12`: 13×12 board, roll −170°, k1 = −0.20, Gaussian PSF 2 px (the scene
//!   issue 10 lists as refused with `RefinementFailed (7, 5) IterationLimit`);
//! - `lowcontrast-mirror`: reflectances 0.30 / 0.60, a bright disc (2.5× white) inside square
//!   (4, 3), squares of 29 px (the scene where two corners beside the mirror were 5.2 and 18 px
//!   off with sigma 0.19 / 0.37 px, and later the square's four corners 2.1–2.3 px off, flagged
//!   with sigma 1.6 px; now fitted without the mirror's pixels, `refine::masked_refit`: RMS
//!   0.022 px);
//! - `blur3`: 9×6 board tilted 30°, Gaussian PSF 3 px, the default light ramp (0.25 / 0.15)
//!   and vignetting (0.25): before the refiner modelled the contrast's gradient (see
//!   `refine::contrast_gradient`), 52 of its 54 corners were beyond 3 sigma (up to 16.7 sigma,
//!   0.19 px), now none.
//!
//! Asserted, per scene: the board is found with every corner; every label equals its nearest
//! truth corner's (the pinned convention holds on another renderer's frame); the RMS distance to
//! the truth is below SB's on the same frame (SB: `findChessboardCornersSB` EXHAUSTIVE |
//! ACCURACY, committed in the truth file); no corner is a gross wrong corner in silence (more than
//! 3 of its reported sigma *and* more than 0.3 px from the truth); and, as a ratchet that may only
//! go down, the number of corners further than 3 sigma from the truth (for a 2-D Gaussian error
//! with the reported per-coordinate sigma, `P(d > 3 σ) = e^{-4.5}` = 1.1 %: 1.7 of 156 and 0.6 of
//! 54 corners expected; docs/front-end.md, "Independent renderer"), and the RMS at most 1.5 times
//! today's (a mirror scene as accurate as the clean ones, 0.006–0.02 px).

use std::path::PathBuf;

use acv_core::chessboard::Board;
use acvision::detect::detect_file;

/// Scene, board, today's count of corners beyond 3 sigma (ratchet: `<=`, lower it when it falls)
/// and today's RMS, px (the bound is 1.5 times it).
const SCENES: &[(&str, (usize, usize), usize, f64)] = &[
    ("roll-170-k1-0.2-13x12", (13, 12), 3, 0.013),
    ("lowcontrast-mirror", (9, 6), 1, 0.022),
    ("blur3", (9, 6), 0, 0.013),
];

#[test]
fn independent_renderer_scenes_against_truth_and_sb() {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/data/indep_render");
    for &(name, (cols, rows), ratchet, rms_today) in SCENES {
        let truth: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join(format!("{name}.truth.json"))).unwrap()).unwrap();
        let labels: Vec<(u16, u16)> = truth["labels"]
            .as_array()
            .unwrap()
            .iter()
            .map(|l| (l[0].as_u64().unwrap() as u16, l[1].as_u64().unwrap() as u16))
            .collect();
        let xy: Vec<(f64, f64)> = truth["xy"]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| (p[0].as_f64().unwrap(), p[1].as_f64().unwrap()))
            .collect();
        let sb_rms = truth["sb"]["rms"].as_f64().expect("SB found this board");
        let (_, _, det, corners) = detect_file(&dir.join(format!("{name}.png")), Board::new(cols, rows))
            .unwrap_or_else(|e| panic!("{name}: refused: {e}"));
        assert_eq!(det.count, cols * rows, "{name}: corners returned");
        let mut sum2 = 0.0;
        let mut over3 = 0;
        for c in &corners {
            let (k, d) = xy
                .iter()
                .enumerate()
                .map(|(k, &(x, y))| (k, (c.x - x).hypot(c.y - y)))
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .unwrap();
            assert_eq!(
                (c.i, c.j),
                labels[k],
                "{name}: label of the corner at ({:.2}, {:.2})",
                c.x,
                c.y
            );
            sum2 += d * d;
            if d > 3.0 * c.sigma_px {
                over3 += 1;
                assert!(
                    d <= 0.3,
                    "{name}: corner ({}, {}) is {d:.3} px from the truth with sigma {:.3} px (flags {:?})",
                    c.i,
                    c.j,
                    c.sigma_px,
                    c.quality.flags
                );
            }
        }
        let rms = (sum2 / corners.len() as f64).sqrt();
        eprintln!("{name}: RMS {rms:.4} px (SB {sb_rms:.4}), {over3} corners beyond 3 sigma (ratchet {ratchet})");
        assert!(rms < sb_rms, "{name}: RMS {rms:.4} px is not below SB's {sb_rms:.4} px");
        assert!(
            rms <= 1.5 * rms_today,
            "{name}: RMS {rms:.4} px, more than 1.5 x today's {rms_today} px"
        );
        assert!(
            over3 <= ratchet,
            "{name}: {over3} corners beyond 3 sigma, ratchet {ratchet}"
        );
    }
}
