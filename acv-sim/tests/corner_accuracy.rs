//! Accuracy of the chessboard corner refiner against the renderer's exact truth.
//!
//! 1. **Systematic error** (noise-free frames): over sub-pixel phases, tilts up to 50° and blurs
//!    from 0.5 to 2.5 px the largest corner error must stay below 0.003 px — the bound
//!    for the phase-periodic (pixel-locking) error, which a gradient-based refiner exceeds
//!    several-fold.
//! 2. **Efficiency** (Gaussian read noise, many seeded frames of one scene): the RMS error must
//!    lie within 1.3× of the Cramér–Rao bound of the corner model for the same window and noise
//!    (and not below 0.8×, which would mean the bound or the test is wrong), and the standard
//!    uncertainty each corner reports must match the observed scatter within 20 %.

use acv_core::chessboard::{Board as DBoard, Corner, detect, scratch_len};
use acv_core::chessboard::{CornerModel, corner_crb_for_window, refine_corner};
use acv_core::image::ImageView;
use acv_frames::*;
use acv_sim::*;

fn scene(tilt_deg: f64, blur: f64, shift_px: f64) -> BoardScene {
    let cam = CameraSpec::pinhole(1024, 768, 1200.0);
    let t = tilt_deg.to_radians();
    let shift = shift_px * 700.0 / 1200.0;
    let pose = PoseSpec {
        rotation_vector_rad: [t * 0.8, t * 0.6, 0.17],
        translation_mm: [shift, 0.37 * shift, 700.0],
    };
    let mut sc = BoardScene::new(cam, pose, Board::new(9, 6, 30.0));
    sc.blur = Blur::Gaussian { sigma_px: blur };
    sc.sensor = Sensor::noiseless(16);
    sc.exposure_e = 0.85 * sc.sensor.full_well_e;
    sc
}

fn detect_frame(f: &Frame) -> Vec<Corner> {
    let img = ImageView::packed(&f.data, f.width as usize, f.height as usize)
        .unwrap()
        .with_bits(f.bits)
        .unwrap();
    let mut scratch = vec![0.0f32; scratch_len(f.width as usize, f.height as usize)];
    let mut out = vec![Corner::default(); 54];
    detect(&img, DBoard::new(9, 6), &mut scratch, &mut out).expect("board found");
    out
}

fn truth_of(t: &BoardTruth, c: &Corner) -> (f64, f64) {
    let tr = t
        .corners
        .iter()
        .find(|t| t.i == c.i as u32 && t.j == c.j as u32)
        .expect("labelled corner exists");
    (tr.x, tr.y)
}

#[test]
fn systematic_error_is_below_three_thousandths_of_a_pixel() {
    let mut worst = 0.0f64;
    for &(tilt, blur) in &[(0.0, 0.8), (30.0, 0.5), (30.0, 1.5), (50.0, 1.0), (30.0, 2.5)] {
        for k in 0..4 {
            let sc = scene(tilt, blur, k as f64 * 0.25 + 0.1);
            let f = render_board(&sc).unwrap();
            let t = board_truth(&sc).unwrap();
            for c in detect_frame(&f) {
                let (x, y) = truth_of(&t, &c);
                let e = (c.x - x).abs().max((c.y - y).abs());
                assert!(
                    e < 0.003,
                    "tilt {tilt} blur {blur} shift {k}: corner ({}, {}) off by {e:.5} px",
                    c.i,
                    c.j
                );
                worst = worst.max(e);
            }
        }
    }
    println!("largest noise-free corner error: {worst:.5} px");
}

#[test]
fn noisy_error_is_within_1_3_of_the_cramer_rao_bound() {
    let mut sc = scene(30.0, 1.0, 0.3);
    // Gaussian read noise only, so that least squares is the maximum-likelihood estimator and the
    // bound applies as computed; 16 bits keep the quantisation noise (1/12 DN²) negligible.
    sc.sensor = Sensor {
        bits: 16,
        full_well_e: 60000.0,
        gain_dn_per_e: 1.0,
        black_level_dn: 500.0,
        read_noise_e: 300.0,
        shot_noise: false,
    };
    sc.exposure_e = 50000.0;
    let noise_dn = (300.0f64 * 300.0 + 1.0 / 12.0).sqrt();
    let truth = board_truth(&sc).unwrap();
    let electrons = render_board_electrons(&sc).unwrap();
    // The bound for each corner: the model fitted on the noise-free frame, moved to the truth.
    let clean = expose(
        &Sensor {
            read_noise_e: 0.0,
            ..sc.sensor.clone()
        },
        &electrons,
        1,
        0,
    )
    .unwrap();
    let clean_img = ImageView::packed(&clean.data, 1024, 768)
        .unwrap()
        .with_bits(16)
        .unwrap();
    let reference = detect_frame(&clean);
    let mut crb2 = 0.0;
    let mut models = Vec::new();
    for c in &reference {
        let (x, y) = truth_of(&truth, c);
        let step = (c.half_window_px as f64 + 0.5) / 0.45;
        // θ start from the neighbours in the truth.
        let nb = |di: i64, dj: i64| {
            truth
                .corners
                .iter()
                .find(|t| t.i as i64 == c.i as i64 + di && t.j as i64 == c.j as i64 + dj)
                .map(|t| (t.x, t.y))
        };
        let pi = nb(1, 0).or(nb(-1, 0).map(|p| (2.0 * x - p.0, 2.0 * y - p.1))).unwrap();
        let pj = nb(0, 1).or(nb(0, -1).map(|p| (2.0 * x - p.0, 2.0 * y - p.1))).unwrap();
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
        let fit = refine_corner(&clean_img, start, step).expect("noise-free fit");
        assert_eq!(fit.half_window_px, c.half_window_px);
        let at_truth = CornerModel {
            cx: x,
            cy: y,
            ..fit.model
        };
        let b = corner_crb_for_window(&clean_img, at_truth, c.half_window_px, noise_dn).expect("bound");
        crb2 += b[0] * b[0] + b[1] * b[1];
        models.push(at_truth);
    }
    let n_corners = reference.len() as f64;
    let crb_rms = (crb2 / (2.0 * n_corners)).sqrt();
    let (mut err2, mut sig2, mut n) = (0.0, 0.0, 0.0);
    const FRAMES: u64 = 40;
    for seed in 0..FRAMES {
        let f = expose(&sc.sensor, &electrons, 100 + seed, 0).unwrap();
        for c in detect_frame(&f) {
            let (x, y) = truth_of(&truth, &c);
            err2 += (c.x - x) * (c.x - x) + (c.y - y) * (c.y - y);
            sig2 += 2.0 * c.sigma_px * c.sigma_px;
            n += 2.0;
        }
    }
    let rms = (err2 / n).sqrt();
    let reported = (sig2 / n).sqrt();
    println!(
        "corner RMS {rms:.5} px, CRB {crb_rms:.5} px (ratio {:.3}), reported sigma {reported:.5} px (ratio {:.3}), {} samples",
        rms / crb_rms,
        reported / rms,
        n
    );
    // The RMS over 4320 coordinates has a relative standard error of ~1 %: the bands are wide.
    assert!(rms <= 1.3 * crb_rms, "RMS {rms} exceeds 1.3 x CRB {crb_rms}");
    assert!(
        rms >= 0.8 * crb_rms,
        "RMS {rms} below 0.8 x CRB {crb_rms}: bound or test broken"
    );
    assert!(
        (reported / rms - 1.0).abs() < 0.2,
        "reported {reported} vs observed {rms}"
    );
}

/// A region of interest gives the same corners, in full-frame coordinates, as the whole frame
/// (the lattice works in the view's coordinates, the fit in the frame's).
#[test]
fn roi_gives_full_frame_coordinates() {
    let sc = scene(20.0, 1.0, 0.3);
    let f = render_board(&sc).unwrap();
    let full = detect_frame(&f);
    let img = ImageView::packed(&f.data, 1024, 768)
        .unwrap()
        .with_bits(f.bits)
        .unwrap();
    // A region that still holds the whole board with its margin.
    let (minx, miny) = full
        .iter()
        .fold((f64::MAX, f64::MAX), |(a, b), c| (a.min(c.x), b.min(c.y)));
    let (maxx, maxy) = full
        .iter()
        .fold((f64::MIN, f64::MIN), |(a, b), c| (a.max(c.x), b.max(c.y)));
    let x0 = (minx - 120.0).max(0.0) as usize;
    let y0 = (miny - 120.0).max(0.0) as usize;
    let x1 = ((maxx + 120.0) as usize).min(1023);
    let y1 = ((maxy + 120.0) as usize).min(767);
    assert!(x0 > 0 || y0 > 0, "the region must actually be offset");
    let roi = img.roi(acv_core::image::Roi::new(x0, y0, x1 - x0, y1 - y0)).unwrap();
    let mut scratch = vec![0.0f32; scratch_len(roi.width(), roi.height())];
    let mut out = vec![Corner::default(); 54];
    detect(&roi, DBoard::new(9, 6), &mut scratch, &mut out).expect("board in the region");
    for (a, b) in full.iter().zip(&out) {
        assert_eq!((a.i, a.j), (b.i, b.j));
        assert!((a.x - b.x).abs() < 0.01 && (a.y - b.y).abs() < 0.01, "{a:?} vs {b:?}");
    }
}
