//! The detector's failure classes of issue 10 as rendered scenes with exact truth: a steeply
//! tilted board, blur of 3 px and defocus, a low-contrast board far away with a round mirror or
//! a specular highlight inside a square, and a 13 × 12 board rolled near 180° through a strongly
//! distorting lens.
//!
//! Asserted for each: the board is found (no `RefinementFailed`), and **no returned corner lies
//! beyond 3 of its reported sigma from the truth** more often than an honest Gaussian sigma
//! allows (0.27 % of coordinates, a binomial bound at 1e-3, counted separately for the corners
//! whose window a disturbance reaches and for the others), and none of the disturbed corners
//! beyond [`HARD_SIGMAS`] (where a Gaussian coordinate lies with probability 7e-6: a corner
//! there is moved by the disturbance, not by the noise). A hard 3-sigma bound on every disturbed
//! corner would fail by chance: even a perfect estimator puts 0.27 % of its coordinates there. Where the noise is Gaussian read noise only (so least
//! squares is the maximum-likelihood estimate and the bound applies as computed), the RMS error
//! over seeded frames must lie within 1.5× the Cramér–Rao bound of the corner model (and not
//! below 0.8×, which would mean the bound or the test is wrong).

use acv_core::chessboard::{Board as DBoard, ChessboardError, Corner, detect, scratch_len};
use acv_core::chessboard::{CornerModel, CornerQuality, corner_crb_for_window, refine_corner};
use acv_core::image::ImageView;
use acv_frames::Frame;
use acv_sim::*;

/// Gaussian read noise only, 16 bits (the quantisation noise 1/12 DN² is negligible).
fn gaussian_sensor(read_noise_e: f64) -> Sensor {
    Sensor {
        bits: 16,
        full_well_e: 60000.0,
        gain_dn_per_e: 1.0,
        black_level_dn: 500.0,
        read_noise_e,
        shot_noise: false,
    }
}

fn noise_dn(sc: &BoardScene) -> f64 {
    (sc.sensor.read_noise_e * sc.sensor.read_noise_e + 1.0 / 12.0).sqrt()
}

fn detect_frame(f: &Frame, board: DBoard) -> Result<Vec<Corner>, ChessboardError> {
    let img = view(f);
    let mut scratch = vec![0.0f32; scratch_len(f.width as usize, f.height as usize)];
    let mut out = vec![Corner::default(); board.corners()];
    detect(&img, board, &mut scratch, &mut out).map(|_| out)
}

fn view(f: &Frame) -> ImageView<'_, u16> {
    ImageView::packed(&f.data, f.width as usize, f.height as usize)
        .unwrap()
        .with_bits(f.bits)
        .unwrap()
}

fn truth_of(t: &BoardTruth, i: i64, j: i64) -> Option<(f64, f64)> {
    t.corners
        .iter()
        .find(|c| c.i as i64 == i && c.j as i64 == j)
        .map(|c| (c.x, c.y))
}

/// Upper bound on the coordinates beyond 3 sigma among `n`: Binomial(n, 0.0027) exceeds it with
/// probability below 1e-3 (Poisson tail of the mean, computed).
fn binomial_bound(n: usize) -> usize {
    let mean = 0.0027 * n as f64;
    let (mut k, mut term, mut cdf) = (0usize, (-mean).exp(), (-mean).exp());
    while 1.0 - cdf > 1e-3 {
        k += 1;
        term *= mean / k as f64;
        cdf += term;
    }
    k + 1
}

/// No disturbed corner may be further from the truth than this many of its sigmas (in a
/// coordinate).
const HARD_SIGMAS: f64 = 4.5;

/// Tally of corner errors against the truth over several frames.
#[derive(Default)]
struct Tally {
    err2: f64,
    coords: usize,
    beyond: usize,
    touched_coords: usize,
    touched_beyond: usize,
    worst_sigmas: f64,
}

impl Tally {
    /// Add a frame's corners; `touched(i, j)` marks the corners a disturbance reaches, which
    /// must never be beyond [`HARD_SIGMAS`] and are counted apart.
    fn add(&mut self, name: &str, corners: &[Corner], truth: &BoardTruth, touched: impl Fn(i64, i64) -> bool) {
        for c in corners {
            let (x, y) = truth_of(truth, c.i as i64, c.j as i64).expect("labelled corner has a truth");
            let (ex, ey) = (c.x - x, c.y - y);
            let z = ex.abs().max(ey.abs()) / c.sigma_px;
            self.worst_sigmas = self.worst_sigmas.max(z);
            let beyond = usize::from(ex.abs() > 3.0 * c.sigma_px) + usize::from(ey.abs() > 3.0 * c.sigma_px);
            if touched(c.i as i64, c.j as i64) {
                self.touched_coords += 2;
                self.touched_beyond += beyond;
                assert!(
                    z <= HARD_SIGMAS,
                    "{name}: corner ({}, {}) off by ({ex:.4}, {ey:.4}) px = {z:.1} sigma (sigma {:.4} px, {:?})",
                    c.i,
                    c.j,
                    c.sigma_px,
                    c.quality
                );
            } else {
                self.err2 += ex * ex + ey * ey;
                self.coords += 2;
                self.beyond += beyond;
            }
        }
    }

    fn rms(&self) -> f64 {
        (self.err2 / self.coords.max(1) as f64).sqrt()
    }

    fn assert_honest(&self, name: &str) {
        println!(
            "{name}: {} of {} coordinates beyond 3 sigma, worst {:.2} sigma, RMS {:.5} px",
            self.beyond,
            self.coords,
            self.worst_sigmas,
            self.rms()
        );
        assert!(
            self.beyond < binomial_bound(self.coords),
            "{name}: {} of {} coordinates beyond 3 sigma",
            self.beyond,
            self.coords
        );
        println!(
            "{name}: disturbed corners: {} of {} coordinates beyond 3 sigma",
            self.touched_beyond, self.touched_coords
        );
        assert!(
            self.touched_beyond < binomial_bound(self.touched_coords),
            "{name}: {} of {} disturbed coordinates beyond 3 sigma",
            self.touched_beyond,
            self.touched_coords
        );
    }
}

/// RMS Cramér–Rao bound (per coordinate) of the corners detected on the noise-free `clean` frame:
/// for each, the model fitted there from the truth, moved to the truth, and the bound for the
/// window the detector used (see `corner_accuracy.rs`).
fn crb_rms(clean: &Frame, board: DBoard, truth: &BoardTruth, noise_dn: f64) -> f64 {
    let img = view(clean);
    let reference = detect_frame(clean, board).expect("noise-free board found");
    let mut crb2 = 0.0;
    for c in &reference {
        let (x, y) = truth_of(truth, c.i as i64, c.j as i64).unwrap();
        let step = (c.half_window_px as f64 + 0.5) / 0.45;
        let nb = |di: i64, dj: i64| {
            truth_of(truth, c.i as i64 + di, c.j as i64 + dj)
                .or(truth_of(truth, c.i as i64 - di, c.j as i64 - dj).map(|p| (2.0 * x - p.0, 2.0 * y - p.1)))
                .unwrap()
        };
        let (pi, pj) = (nb(1, 0), nb(0, 1));
        let start = CornerModel {
            cx: x,
            cy: y,
            theta1: (pi.1 - y).atan2(pi.0 - x),
            theta2: (pj.1 - y).atan2(pj.0 - x),
            s: 1.0,
            m: 0.0,
            a: 0.0,
            gx: 0.0,
            gy: 0.0,
        };
        let fit = refine_corner(&img, start, step).expect("noise-free fit");
        let at_truth = CornerModel {
            cx: x,
            cy: y,
            ..fit.model
        };
        let b = corner_crb_for_window(&img, at_truth, c.half_window_px, noise_dn).expect("bound");
        crb2 += b[0] * b[0] + b[1] * b[1];
    }
    (crb2 / (2.0 * reference.len() as f64)).sqrt()
}

/// Render once, expose `frames` seeded frames, detect each: the board must be found every time;
/// returns the tally of the corners.
fn run_frames(name: &str, sc: &BoardScene, board: DBoard, frames: u64, touched: impl Fn(i64, i64) -> bool) -> Tally {
    let truth = board_truth(sc).unwrap();
    let electrons = render_board_electrons(sc).unwrap();
    let mut tally = Tally::default();
    for seed in 0..frames {
        let f = expose(&sc.sensor, &electrons, 1000 + seed, 0).unwrap();
        let corners = detect_frame(&f, board).unwrap_or_else(|e| panic!("{name}, seed {seed}: {e}"));
        for c in corners.iter().filter(|c| !c.quality.is_clean()) {
            println!(
                "{name} seed {seed}: flagged ({}, {}) flags {} sigma {:.4}",
                c.i, c.j, c.quality.flags, c.sigma_px
            );
        }
        tally.add(name, &corners, &truth, &touched);
    }
    tally
}

/// The RMS over the frames against the bound of the noise-free frame.
fn assert_near_crb(name: &str, sc: &BoardScene, board: DBoard, tally: &Tally) {
    let truth = board_truth(sc).unwrap();
    let electrons = render_board_electrons(sc).unwrap();
    let clean_sensor = Sensor {
        read_noise_e: 0.0,
        ..sc.sensor.clone()
    };
    let clean = expose(&clean_sensor, &electrons, 1, 0).unwrap();
    let crb = crb_rms(&clean, board, &truth, noise_dn(sc));
    let ratio = tally.rms() / crb;
    println!("{name}: RMS {:.5} px, CRB {crb:.5} px, ratio {ratio:.3}", tally.rms());
    assert!(
        ratio <= 1.5,
        "{name}: RMS {:.5} px is {ratio:.2} x the CRB {crb:.5} px",
        tally.rms()
    );
    assert!(ratio >= 0.8, "{name}: RMS {ratio:.2} x the CRB: bound or test broken");
}

fn tilted(tilt_deg: f64, blur: Blur) -> BoardScene {
    let cam = CameraSpec::pinhole(1024, 768, 1200.0);
    let t = tilt_deg.to_radians();
    let pose = PoseSpec {
        rotation_vector_rad: [t * 0.8, t * 0.6, 0.17],
        translation_mm: [6.0, 3.0, 700.0],
    };
    let mut sc = BoardScene::new(cam, pose, Board::new(9, 6, 30.0));
    sc.blur = blur;
    sc.sensor = gaussian_sensor(300.0);
    sc.exposure_e = 50000.0;
    sc
}

#[test]
fn steep_tilt_is_within_1_5_of_the_cramer_rao_bound() {
    for tilt in [45.0, 60.0] {
        let sc = tilted(tilt, Blur::Gaussian { sigma_px: 1.5 });
        let name = format!("tilt {tilt} deg, PSF 1.5 px");
        let tally = run_frames(&name, &sc, DBoard::new(9, 6), 12, |_, _| false);
        tally.assert_honest(&name);
        assert_near_crb(&name, &sc, DBoard::new(9, 6), &tally);
    }
}

#[test]
fn blur_of_3_px_and_defocus_are_within_1_5_of_the_cramer_rao_bound() {
    let cases = [
        ("Gaussian PSF 3 px", Blur::Gaussian { sigma_px: 3.0 }),
        (
            "defocus disc 3 px + PSF 0.5 px",
            Blur::Defocus {
                radius_px: 3.0,
                sigma_px: 0.5,
                supersampling: 8,
            },
        ),
    ];
    for (name, blur) in cases {
        let sc = tilted(30.0, blur);
        let tally = run_frames(name, &sc, DBoard::new(9, 6), 8, |_, _| false);
        tally.assert_honest(name);
        assert_near_crb(name, &sc, DBoard::new(9, 6), &tally);
    }
}

/// A low-contrast board (reflectances 0.30 / 0.60) 8 m away (a long lens: squares of ~50 px)
/// with a disc of other reflectance inside one square next to corner (4, 2): a round mirror
/// showing the dark room, or a specular highlight that saturates the sensor.
#[test]
fn a_mirror_or_a_highlight_in_a_low_contrast_square_never_moves_a_corner_beyond_three_sigma() {
    let f_px = 1200.0 * 8000.0 / 700.0;
    let cam = CameraSpec::pinhole(1024, 768, f_px);
    let t = 25.0f64.to_radians();
    let pose = PoseSpec {
        rotation_vector_rad: [t * 0.6, -t * 0.8, 0.3],
        translation_mm: [20.0, -10.0, 8000.0],
    };
    let mut board = Board::new(9, 6, 30.0);
    board.white = 0.60;
    board.black = 0.30;
    // (name, offset from the corner along the square's diagonal, radius, reflectance), in
    // squares; the highlight's reflectance saturates (exposure 50 000 e of a 60 000 e well).
    let cases: [(&str, f64, f64, f64); 4] = [
        ("mirror disc filling the square", 0.5, 0.42, 0.02),
        ("mirror disc near the corner", 0.3, 0.2, 0.02),
        ("highlight near the corner", 0.25, 0.12, 3.0),
        ("highlight in the square", 0.5, 0.3, 3.0),
    ];
    let mut clean = Tally::default();
    for (name, offset, radius, refl) in cases {
        for side in [1.0, -1.0] {
            let mut sc = BoardScene::new(cam, pose.clone(), board.clone());
            sc.blur = Blur::Gaussian { sigma_px: 1.2 };
            sc.sensor = gaussian_sensor(150.0);
            sc.exposure_e = 50000.0;
            let c = sc.board.corner_mm(4, 2);
            let s = sc.board.square_mm;
            sc.occluders = Patch::disc([c[0] + side * offset * s, c[1] + offset * s], radius * s, refl, 32);
            let name = format!("{name} ({side:+})");
            let tally = run_frames(&name, &sc, DBoard::new(9, 6), 2, |i, j| {
                (i - 4).abs() <= 1 && (j - 2).abs() <= 1
            });
            clean.err2 += tally.err2;
            clean.coords += tally.coords;
            clean.beyond += tally.beyond;
            clean.touched_coords += tally.touched_coords;
            clean.touched_beyond += tally.touched_beyond;
            clean.worst_sigmas = clean.worst_sigmas.max(tally.worst_sigmas);
        }
    }
    clean.assert_honest("low contrast with a disc");
}

/// A bright round mirror (2.5 times the white, clipping) centred in one white square of a
/// low-contrast board, its rim a third of a square from the edges (the independent renderer's
/// `lowcontrast-mirror` scene, which left the square's four corners 2.1–2.3 px off with their
/// sigma raised to 1.6 px): the corners around it are measured, not only flagged. Each of the
/// four is fitted without the mirror's pixels (`excluded_px` > 0, `refine::masked_refit`),
/// passes the verification, and is within 3 of its sigma of the truth, that sigma within twice
/// the board's median; no other corner of the board, nor any corner of the same board without
/// the mirror, leaves a pixel out.
#[test]
fn a_mirror_inside_a_square_is_left_out_of_the_fits_around_it() {
    let cam = CameraSpec::pinhole(1024, 768, 1400.0);
    let t = 20.0f64.to_radians();
    let pose = PoseSpec {
        rotation_vector_rad: [t * 0.6, -t * 0.8, 0.05],
        translation_mm: [20.0, -10.0, 1500.0],
    };
    let mut board = Board::new(9, 6, 30.0);
    board.white = 0.60;
    board.black = 0.30;
    let around = |i: i64, j: i64| (i == 3 || i == 4) && (j == 2 || j == 3);
    for mirror in [true, false] {
        let mut sc = BoardScene::new(cam, pose.clone(), board.clone());
        sc.blur = Blur::Gaussian { sigma_px: 1.0 };
        sc.sensor = gaussian_sensor(150.0);
        sc.exposure_e = 30000.0;
        // The square between corners (3, 2) and (4, 3) is square (4, 3) of the pinned convention
        // (square (0, 0) black): white.
        let c = sc.board.corner_mm(3, 2);
        let s = sc.board.square_mm;
        if mirror {
            sc.occluders = Patch::disc([c[0] + 0.5 * s, c[1] + 0.5 * s], 0.3 * s, 2.5, 32);
        }
        let truth = board_truth(&sc).unwrap();
        let electrons = render_board_electrons(&sc).unwrap();
        let f = expose(&sc.sensor, &electrons, 77, 0).unwrap();
        let mut scratch = vec![0.0f32; scratch_len(f.width as usize, f.height as usize)];
        let mut corners = vec![Corner::default(); 54];
        let det = detect(&view(&f), DBoard::new(9, 6), &mut scratch, &mut corners).expect("board found");
        // The tracked detector on the next frame (same scene, other noise) from these corners
        // leaves the same pixels out: its corners around the mirror within 3 sigma of the truth
        // too, with pixels excluded.
        let g = expose(&sc.sensor, &electrons, 78, 0).unwrap();
        let mut tracked = corners.clone();
        acv_core::chessboard::track(&view(&g), DBoard::new(9, 6), &det, (0.0, 0.0), &mut tracked).expect("tracked");
        for c in tracked.iter().filter(|c| mirror && around(c.i as i64, c.j as i64)) {
            let (x, y) = truth_of(&truth, c.i as i64, c.j as i64).unwrap();
            let e = (c.x - x).hypot(c.y - y);
            println!(
                "tracked ({}, {}): error {e:.4} px, sigma {:.4} px, excluded {} px",
                c.i, c.j, c.sigma_px, c.quality.excluded_px
            );
            assert!(
                c.quality.excluded_px > 0,
                "tracked ({}, {}) fitted with the mirror",
                c.i,
                c.j
            );
            assert!(
                e < 3.0 * c.sigma_px,
                "tracked ({}, {}): {e:.4} px, sigma {:.4}",
                c.i,
                c.j,
                c.sigma_px
            );
        }
        let mut sigmas: Vec<f64> = corners.iter().map(|c| c.sigma_px).collect();
        sigmas.sort_by(f64::total_cmp);
        let median = sigmas[sigmas.len() / 2];
        for c in &corners {
            let (x, y) = truth_of(&truth, c.i as i64, c.j as i64).unwrap();
            let e = (c.x - x).hypot(c.y - y);
            let masked = c.quality.excluded_px;
            println!(
                "mirror {mirror} ({}, {}): error {e:.4} px, sigma {:.4} px, excluded {masked} px, flags {}",
                c.i, c.j, c.sigma_px, c.quality.flags
            );
            if mirror && around(c.i as i64, c.j as i64) {
                assert!(masked > 0, "({}, {}) fitted with the mirror in its window", c.i, c.j);
                assert!(
                    !c.quality.has(CornerQuality::FIT_MISMATCH),
                    "({}, {}) still mismatched",
                    c.i,
                    c.j
                );
                assert!(
                    e < 3.0 * c.sigma_px,
                    "({}, {}): {e:.4} px, sigma {:.4}",
                    c.i,
                    c.j,
                    c.sigma_px
                );
                assert!(
                    c.sigma_px < 2.0 * median,
                    "({}, {}): sigma {:.4} against {median:.4}",
                    c.i,
                    c.j,
                    c.sigma_px
                );
            } else {
                assert_eq!(masked, 0, "mirror {mirror}: ({}, {}) left pixels out", c.i, c.j);
            }
        }
    }
}

/// A 13 × 12 board 1.2 m away, rolled −170°, through a lens with k1 = −0.20 (barrel), PSF 2 px:
/// the refused case (`RefinementFailed (7, 5) IterationLimit` on an independent renderer).
#[test]
fn a_board_rolled_near_180_deg_through_strong_distortion_is_found_and_honest() {
    let mut cam = CameraSpec::pinhole(1024, 768, 1000.0);
    cam.intrinsics.k1 = -0.20;
    let roll = (-170.0f64).to_radians();
    let pose = PoseSpec {
        rotation_vector_rad: [0.25, -0.15, roll],
        translation_mm: [15.0, -10.0, 1200.0],
    };
    let mut sc = BoardScene::new(cam, pose, Board::new(13, 12, 40.0));
    sc.blur = Blur::Gaussian { sigma_px: 2.0 };
    sc.sensor = gaussian_sensor(300.0);
    sc.exposure_e = 50000.0;
    let board = DBoard::new(13, 12);
    let name = "13x12, roll -170 deg, k1 -0.20, PSF 2 px";
    let tally = run_frames(name, &sc, board, 4, |_, _| false);
    tally.assert_honest(name);
    assert_near_crb(name, &sc, board, &tally);
}
