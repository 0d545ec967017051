//! The linearisation test of the resection (issue 11 item 2), on seeded synthetic
//! correspondences with exact truth: the paper's board (9x7 corners of 30 mm, f = 14493 px,
//! tilts 3' and -2', roll 2 deg), measured tilt 7.5 arcsec per axis.
//!
//! - Weak geometry, 6-DOF (the board at 50 m with 0.05 px, and at 5 m with 5 px): the
//!   first-order covariance is not honest there (k = 2 coverage of the tilts about 0.65, the
//!   reported std shrinking as the error grows); the result is flagged and its U covers the
//!   error: k = 2 coverage >= 0.9 per DOF in both frames. The first-order U on the same trials
//!   is refused by the same test, so the test can fail.
//! - 4-DOF and soft in the same weak geometry: never flagged, U the first-order one (same bits),
//!   and it covers.
//! - Good geometry (5 m, 0.05 px), all modes: never flagged, U the first-order one (same bits).
//!
//! The coverage test: `TRIALS` = 200 boards per case; a count inside U is refused when
//! `P(X <= count | n = 200, p = 0.9) < ALPHA` = 0.01, i.e. below 171 of 200 (H0: coverage >=
//! 0.9). An honest U (coverage 0.95) fails it with probability about 1e-6 per check; the
//! first-order U of weak geometry (coverage about 0.65) passes it with probability below 1e-20.

use acv_core::camera::Intrinsics;
use acv_core::math::Vec3;
use acv_core::pose::Pose;
use acv_core::resection::linearity::MAX_SIGMA_GROWTH;
use acv_core::resection::*;
use acv_core::rotation::{exp_so3, from_euler_xyz, log_so3};
use acv_core::uncertainty::PoseCovariance;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

const SIGMA_TILT_RAD: f64 = 7.5 / 206264.806;
const M_A: Vec3 = Vec3::new(0.0, 0.0, -1.0);
const TRIALS: usize = 200;
const ALPHA: f64 = 0.01;
const NAMES: [&str; 6] = ["tx", "ty", "tz", "rx", "ry", "rz"];

fn camera() -> Intrinsics {
    let mut cam = Intrinsics::pinhole(14492.75, 1223.5, 1023.5);
    cam.k1 = -0.08;
    cam
}

fn truth(z_mm: f64) -> Pose {
    let arcmin = 1.0f64.to_radians() / 60.0;
    Pose {
        r: from_euler_xyz(3.0 * arcmin, -2.0 * arcmin, 2.0f64.to_radians()),
        t_mm: Vec3::new(10.0, -5.0, z_mm),
    }
}

fn board() -> Vec<[f64; 3]> {
    let b = acv_core::chessboard::Board::new(9, 7);
    (0..7)
        .flat_map(|j| (0..9).map(move |i| b.corner_mm(i, j, 30.0)))
        .collect()
}

/// `P(X <= k)` for `X ~ Bin(n, p)`.
fn binom_cdf(k: usize, n: usize, p: f64) -> f64 {
    let mut sum = 0.0;
    let mut ln_c = 0.0f64;
    for i in 0..=k {
        if i > 0 {
            ln_c += ((n - i + 1) as f64).ln() - (i as f64).ln();
        }
        sum += (ln_c + i as f64 * p.ln() + (n - i) as f64 * (1.0 - p).ln()).exp();
    }
    sum
}

/// Estimate − truth in frames A and B (mm, rad), the convention of the covariances.
fn errors(r: &Resection, t: &Pose) -> [[f64; 6]; 2] {
    let da = log_so3(&(r.pose.r * t.r.transpose()));
    let dt = r.pose.t_mm - t.t_mm;
    let dc = r.pose.camera_centre_mm() - t.camera_centre_mm();
    let w = -(t.r.transpose() * da);
    [[dt.x, dt.y, dt.z, da.x, da.y, da.z], [dc.x, dc.y, dc.z, w.x, w.y, w.z]]
}

/// Per frame and DOF, how many of the trials lie within `K σ`.
type Counts = [[usize; 6]; 2];

fn count(c: &mut Counts, e: &[[f64; 6]; 2], cov: &PoseCovariance) {
    for (f, m) in [&cov.frame_a, &cov.frame_b].into_iter().enumerate() {
        for i in 0..6 {
            if e[f][i].abs() <= 2.0 * m[(i, i)].sqrt() {
                c[f][i] += 1;
            }
        }
    }
}

/// The counts that the coverage test refuses, as `"A rx 131"`.
fn refused(c: &Counts) -> Vec<String> {
    let mut out = Vec::new();
    for (f, frame) in ["A", "B"].into_iter().enumerate() {
        for i in 0..6 {
            if binom_cdf(c[f][i], TRIALS, 0.9) < ALPHA {
                out.push(format!("{frame} {} {}", NAMES[i], c[f][i]));
            }
        }
    }
    out
}

struct Outcome {
    reported: Counts,
    first_order: Counts,
    flagged: usize,
    ambiguous: usize,
    max_growth: f64,
}

/// `TRIALS` seeded boards at `z_mm` with `sigma_px` noise through `mode` from the closed-form
/// start (what `acv resect` runs).
fn run(z_mm: f64, sigma_px: f64, mode: Mode, seed: u64) -> Outcome {
    let (cam, pose, pts) = (camera(), truth(z_mm), board());
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let g = Normal::new(0.0, 1.0).unwrap();
    let mut o = Outcome {
        reported: [[0; 6]; 2],
        first_order: [[0; 6]; 2],
        flagged: 0,
        ambiguous: 0,
        max_growth: 0.0,
    };
    for _ in 0..TRIALS {
        let pixels: Vec<[f64; 2]> = pts
            .iter()
            .map(|p| {
                let uv = cam.project(&pose.transform(&Vec3::from(*p))).unwrap();
                [
                    uv.x + sigma_px * g.sample(&mut rng),
                    uv.y + sigma_px * g.sample(&mut rng),
                ]
            })
            .collect();
        let tilt = Vec3::new(g.sample(&mut rng), g.sample(&mut rng), 0.0) * SIGMA_TILT_RAD;
        let k = MirrorConstraint {
            normal_artefact: M_A,
            normal_camera: exp_so3(&tilt) * (pose.r * M_A),
            sigma_tilt_rad: SIGMA_TILT_RAD,
        };
        let c = Correspondences::new(&pts, &pixels);
        let r = resect(
            &cam,
            &c,
            mode.estimator(k),
            Start::ClosedForm,
            &ResectOptions::with_sigma(sigma_px),
        )
        .expect("every board resects");
        let l = &r.linearisation;
        if !l.valid() {
            o.flagged += 1;
        }
        if l.ambiguous {
            o.ambiguous += 1;
            assert!(l.other.is_some(), "an ambiguous result carries the other solution");
        }
        if l.sigma_growth.is_finite() {
            o.max_growth = o.max_growth.max(l.sigma_growth);
        }
        let e = errors(&r, &pose);
        count(&mut o.reported, &e, &r.covariance);
        count(
            &mut o.first_order,
            &e,
            &PoseCovariance::from_frame_a(l.local_frame_a, &r.pose),
        );
        if l.valid() {
            assert_eq!(
                r.covariance,
                PoseCovariance::from_frame_a(l.local_frame_a, &r.pose),
                "an unflagged result reports the first-order covariance, bit for bit"
            );
        }
    }
    o
}

/// `TRIALS` 6-DOF boards at `z_mm` with `sigma_px`: U covers (>= 0.9 per DOF, both frames), the
/// first-order U of the same trials is refused by the same test (so the check can fail), and at
/// least 80 % of the results are flagged (measured 95-100 % in every weak case below).
fn six_dof_is_flagged_and_covers(name: &str, z_mm: f64, sigma_px: f64, seed: u64) {
    let o = run(z_mm, sigma_px, Mode::SixDof, seed);
    println!(
        "{name} 6dof: flagged {} ambiguous {} of {TRIALS}; inside U: A {:?} B {:?}; first-order U: A {:?} B {:?}",
        o.flagged, o.ambiguous, o.reported[0], o.reported[1], o.first_order[0], o.first_order[1]
    );
    assert!(
        refused(&o.reported).is_empty(),
        "{name}: U too small: {:?}",
        refused(&o.reported)
    );
    assert!(
        !refused(&o.first_order).is_empty(),
        "{name}: the first-order U should fail the coverage test here"
    );
    assert!(
        o.flagged >= TRIALS * 8 / 10,
        "{name}: only {} of {TRIALS} flagged",
        o.flagged
    );
}

/// 6-DOF at 50 m (0.05 px) and at 5 m with 5 px: flagged, and U covers (>= 0.9 per DOF, both
/// frames); the first-order U of the same trials is refused.
#[test]
fn weak_geometry_six_dof_is_flagged_and_its_u_covers() {
    for (name, z, sigma, seed) in [("50 m", 50_000.0, 0.05, 11), ("5 px", 5000.0, 5.0, 12)] {
        six_dof_is_flagged_and_covers(name, z, sigma, seed);
    }
}

/// Intermediate weak geometry, 6-DOF, where the cost has a single minimum in a curved valley
/// (the tilt trading against the lateral translation): the board at 5 m with 1 px, and at 20 m
/// with 0.05 px. The straight-line probe saw growths of 1.06-1.20 there and left the
/// first-order U (tilt coverage 0.79-0.82); the profile probe follows the valley. U covers
/// (>= 0.9 per DOF, both frames); the first-order U of the same trials is refused.
#[test]
fn intermediate_geometry_six_dof_u_covers() {
    for (name, z, sigma, seed) in [("5 m 1 px", 5000.0, 1.0, 21), ("20 m", 20_000.0, 0.05, 22)] {
        six_dof_is_flagged_and_covers(name, z, sigma, seed);
    }
}

/// 4-DOF and soft in the same weak geometry: honest already, so never flagged, U unchanged.
#[test]
fn weak_geometry_constrained_modes_are_unchanged() {
    for (name, z, sigma, seed) in [("50 m", 50_000.0, 0.05, 11), ("5 px", 5000.0, 5.0, 12)] {
        for mode in [Mode::FourDof, Mode::Soft] {
            let o = run(z, sigma, mode, seed);
            println!(
                "{name} {mode}: flagged {}, largest sigma growth {:.4}; inside U: A {:?} B {:?}",
                o.flagged, o.max_growth, o.reported[0], o.reported[1]
            );
            assert_eq!(o.flagged, 0, "{name} {mode}");
            assert_eq!(o.reported, o.first_order, "{name} {mode}");
            assert!(
                refused(&o.reported).is_empty(),
                "{name} {mode}: {:?}",
                refused(&o.reported)
            );
        }
    }
}

/// The paper's scenario (5 m, 0.05 px): nothing changes in any mode (no flag, the first-order U
/// bit for bit), and the probe stays inside its limit with a margin.
#[test]
fn good_geometry_nothing_changes() {
    for mode in Mode::ALL {
        let o = run(5000.0, 0.05, mode, 13);
        println!(
            "5 m {mode}: flagged {}, largest sigma growth {:.4} (limit {MAX_SIGMA_GROWTH}); inside U: A {:?} B {:?}",
            o.flagged, o.max_growth, o.reported[0], o.reported[1]
        );
        assert_eq!(o.flagged, 0, "{mode}");
        assert_eq!(o.ambiguous, 0, "{mode}");
        assert_eq!(o.reported, o.first_order, "{mode}");
        // Measured: 1.14 at most here in 6-DOF with the profile probe (1.13 on the straight
        // line over 3000 boards: the cost is 13 % flatter than quadratic on one side of the
        // tilt axis even here), 1.00 in the constrained modes.
        assert!(
            o.max_growth < 1.2,
            "{mode}: growth {} (limit {MAX_SIGMA_GROWTH})",
            o.max_growth
        );
        assert!(refused(&o.reported).is_empty(), "{mode}: {:?}", refused(&o.reported));
    }
}
