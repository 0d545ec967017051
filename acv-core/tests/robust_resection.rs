//! The robust screening of the resection and the consistency tests, on seeded synthetic
//! correspondences with exact truth (the paper's scenario: 9x7 corners of 30 mm at 5 m,
//! f = 14493 px, 0.05 px corner noise, 7.5 arcsec per measured tilt).
//!
//! - With 1-3 gross corners (1-5 px, 20-100 sigma) every gross corner is rejected and the pose
//!   is within its U (k = 2) as often as a clean fit is, while the plain fit on the same data
//!   is not: the test can fail.
//! - On clean boards corners are rejected at the nominal false-alarm rate (binomial test).
//! - The fit's chi-square test and the autocollimation-photogrammetry agreement fail at their
//!   nominal rate on consistent data (binomial test), and always on the inconsistencies of
//!   issue 11: true noise 10x the declared one, a mirror normal 0.2 deg off.

use acv_core::camera::Intrinsics;
use acv_core::consistency::{Chi2Test, DEFAULT_ALPHA, image_scale, tilt_agreement};
use acv_core::math::Vec3;
use acv_core::pose::Pose;
use acv_core::resection::*;
use acv_core::rotation::{exp_so3, from_euler_xyz, log_so3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

const SIGMA_PX: f64 = 0.05;
const SIGMA_TILT_RAD: f64 = 7.5 / 206264.806;

fn camera() -> Intrinsics {
    let mut cam = Intrinsics::pinhole(14492.75, 1223.5, 1023.5);
    cam.k1 = -0.08;
    cam
}

fn truth() -> Pose {
    let arcmin = 1.0f64.to_radians() / 60.0;
    Pose {
        r: from_euler_xyz(3.0 * arcmin, -2.0 * arcmin, 2.0f64.to_radians()),
        t_mm: Vec3::new(10.0, -5.0, 5000.0),
    }
}

fn board() -> Vec<[f64; 3]> {
    let b = acv_core::chessboard::Board::new(9, 7);
    (0..7)
        .flat_map(|j| (0..9).map(move |i| b.corner_mm(i, j, 30.0)))
        .collect()
}

const M_A: Vec3 = Vec3::new(0.0, 0.0, -1.0);

/// One noisy board: pixels with `sigma` noise per coordinate and the measured normal with
/// `SIGMA_TILT_RAD` per tilt, rotated by `normal_error_rad` about the camera's y axis.
struct Trial {
    pixels: Vec<[f64; 2]>,
    constraint: MirrorConstraint,
}

fn trial(rng: &mut ChaCha8Rng, pts: &[[f64; 3]], sigma: f64, normal_error_rad: f64) -> Trial {
    let cam = camera();
    let pose = truth();
    let g = Normal::new(0.0, 1.0).unwrap();
    let pixels = pts
        .iter()
        .map(|p| {
            let uv = cam.project(&pose.transform(&Vec3::from(*p))).unwrap();
            [uv.x + sigma * g.sample(rng), uv.y + sigma * g.sample(rng)]
        })
        .collect();
    let n_true = pose.r * M_A;
    let tilt = Vec3::new(g.sample(rng), g.sample(rng), 0.0) * SIGMA_TILT_RAD + Vec3::new(0.0, normal_error_rad, 0.0);
    Trial {
        pixels,
        constraint: MirrorConstraint {
            normal_artefact: M_A,
            normal_camera: exp_so3(&tilt) * n_true,
            sigma_tilt_rad: SIGMA_TILT_RAD,
        },
    }
}

/// Frame-A errors (t in mm, rotation in rad) over the frame-A standard uncertainties.
fn error_over_std(r: &Resection) -> [f64; 6] {
    let t = truth();
    let da = log_so3(&(r.pose.r * t.r.transpose()));
    let dt = r.pose.t_mm - t.t_mm;
    let e = [dt.x, dt.y, dt.z, da.x, da.y, da.z];
    core::array::from_fn(|k| e[k] / r.covariance.frame_a[(k, k)].sqrt())
}

fn estimators(k: MirrorConstraint) -> [Estimator; 3] {
    [Estimator::SixDof, Estimator::FourDof(k), Estimator::Soft(k)]
}

fn screened(
    pts: &[[f64; 3]],
    pixels: &[[f64; 2]],
    own_sigma: &[f64],
    est: Estimator,
    robust: &RobustOptions,
) -> (Result<RobustResection, ResectError>, Vec<CornerStatus>) {
    let n = pts.len();
    let mut w = vec![0.0; n];
    let mut st: Vec<CornerStatus> = own_sigma.iter().map(|&s| CornerStatus::with_sigma(s)).collect();
    let c = Correspondences::new(pts, pixels);
    let r = resect_robust(
        &camera(),
        &c,
        est,
        Start::ClosedForm,
        &ResectOptions::with_sigma(SIGMA_PX),
        robust,
        RobustStorage {
            weights: &mut w,
            status: &mut st,
        },
    );
    (r, st)
}

/// 1-3 gross corners of 1-5 px (20-100 sigma): all rejected, the pose within its U as often as
/// a clean fit (k = 2 coverage per DOF >= 0.9 over all trials, no error beyond 4.5 sigma), while
/// the plain fit on the same pixels is outside its U in most trials.
#[test]
fn gross_corners_are_rejected_and_the_pose_stays_within_its_u() {
    let pts = board();
    let n = pts.len();
    let mut rng = ChaCha8Rng::seed_from_u64(0xAC10_0004);
    let trials = 30;
    for e in 0..3 {
        let (mut inside, mut total, mut worst, mut extra) = (0, 0, 0.0f64, 0);
        let mut plain_outside = 0;
        for t in 0..trials {
            let mut tr = trial(&mut rng, &pts, SIGMA_PX, 0.0);
            let est = estimators(tr.constraint)[e];
            let k = 1 + t % 3;
            let mut gross = Vec::new();
            while gross.len() < k {
                let i = rng.random_range(0..n);
                if !gross.contains(&i) {
                    gross.push(i);
                }
            }
            for &i in &gross {
                let (mag, ang) = (rng.random_range(1.0..5.0), rng.random_range(0.0..std::f64::consts::TAU));
                tr.pixels[i][0] += mag * f64::cos(ang);
                tr.pixels[i][1] += mag * f64::sin(ang);
            }
            let (r, st) = screened(&pts, &tr.pixels, &vec![0.0; n], est, &RobustOptions::default());
            let r = r.unwrap_or_else(|err| panic!("{est:?} trial {t}: {err}"));
            for &i in &gross {
                assert_eq!(
                    st[i].rejected,
                    Some(Rejection::Residual),
                    "{est:?} trial {t}: corner {i} kept"
                );
            }
            extra += st.iter().filter(|s| !s.used()).count() - gross.len();
            assert_eq!(r.screening.rejected, st.iter().filter(|s| !s.used()).count());
            for z in error_over_std(&r.resection) {
                total += 1;
                inside += (z.abs() <= 2.0) as usize;
                worst = worst.max(z.abs());
            }
            let plain = resect(
                &camera(),
                &Correspondences::new(&pts, &tr.pixels),
                est,
                Start::ClosedForm,
                &ResectOptions::with_sigma(SIGMA_PX),
            )
            .unwrap();
            if error_over_std(&plain).iter().any(|z| z.abs() > 2.0) {
                plain_outside += 1;
            }
        }
        let coverage = inside as f64 / total as f64;
        eprintln!(
            "estimator {e}: coverage {coverage:.3}, worst {worst:.2} sigma, extra rejections {extra}, plain fit outside U in {plain_outside}/{trials}"
        );
        assert!(coverage >= 0.9, "coverage {coverage}");
        assert!(worst <= 4.5, "worst error {worst} sigma");
        // Clean corners lost at 1 % per board: at most 3 in 30 boards (P < 0.004).
        assert!(extra <= 3, "{extra} clean corners rejected");
        assert!(
            plain_outside * 2 > trials,
            "the plain fit is outside U in only {plain_outside} of {trials}"
        );
    }
}

/// The family-wise false-alarm rate on clean boards is the nominal one: at `false_alarm = 0.1`
/// the count of boards losing a corner in 400 is Binomial(400, 0.1) (mean 40, sd 6); the band
/// [22, 60] has a two-sided probability of about 1e-3 under it. At the default 1 % the count is
/// at most 11 in 400 (P(X >= 12) < 1e-3).
#[test]
fn clean_boards_lose_corners_at_the_nominal_rate() {
    let pts = board();
    let n = pts.len();
    let mut rng = ChaCha8Rng::seed_from_u64(0xAC10_0005);
    for e in 0..3 {
        for (alpha, lo, hi) in [(0.1, 22, 60), (0.01, 0, 11)] {
            let robust = RobustOptions {
                false_alarm: alpha,
                ..RobustOptions::default()
            };
            let mut boards = 0;
            for _ in 0..400 {
                let tr = trial(&mut rng, &pts, SIGMA_PX, 0.0);
                let (r, _) = screened(&pts, &tr.pixels, &vec![0.0; n], estimators(tr.constraint)[e], &robust);
                let r = r.unwrap();
                boards += (r.screening.rejected > 0) as usize;
            }
            eprintln!("estimator {e}, alpha {alpha}: {boards} of 400 boards lost a corner");
            assert!(
                (lo..=hi).contains(&boards),
                "estimator {e}, alpha {alpha}: {boards} of 400"
            );
        }
    }
}

/// Without a rejection and with every weight 1 the screened fit is the plain one, bit for bit.
#[test]
fn clean_fit_is_bit_identical_to_the_plain_one() {
    let pts = board();
    let n = pts.len();
    let mut rng = ChaCha8Rng::seed_from_u64(0xAC10_0006);
    let tr = trial(&mut rng, &pts, SIGMA_PX, 0.0);
    for est in estimators(tr.constraint) {
        let (r, st) = screened(&pts, &tr.pixels, &vec![0.0; n], est, &RobustOptions::default());
        let r = r.unwrap();
        assert_eq!(r.screening.rejected, 0);
        assert!(st.iter().all(|s| s.used() && s.weight == 1.0));
        let plain = resect(
            &camera(),
            &Correspondences::new(&pts, &tr.pixels),
            est,
            Start::ClosedForm,
            &ResectOptions::with_sigma(SIGMA_PX),
        )
        .unwrap();
        assert_eq!(r.resection.pose, plain.pose);
        assert_eq!(r.resection.chi2.to_bits(), plain.chi2.to_bits());
        assert_eq!(r.resection.covariance.frame_a, plain.covariance.frame_a);
    }
}

/// A corner whose own sigma covers its error enters down-weighted and is kept; the pose does
/// not move by more than its uncertainty; a corner with an infinite sigma is left out.
#[test]
fn a_flagged_corner_enters_with_its_own_sigma() {
    let pts = board();
    let n = pts.len();
    let mut rng = ChaCha8Rng::seed_from_u64(0xAC10_0007);
    let mut tr = trial(&mut rng, &pts, SIGMA_PX, 0.0);
    tr.pixels[10][0] += 2.0;
    let mut own = vec![0.0; n];
    own[10] = 1.5;
    own[20] = f64::INFINITY;
    for est in estimators(tr.constraint) {
        let (r, st) = screened(&pts, &tr.pixels, &own, est, &RobustOptions::default());
        let r = r.unwrap();
        assert!(st[10].used(), "{est:?}: {:?}", st[10]);
        assert!((st[10].weight - SIGMA_PX / 1.5).abs() < 1e-15);
        assert!((st[10].sigma_px - 1.5).abs() < 1e-15);
        assert_eq!(st[20].rejected, Some(Rejection::Excluded));
        assert_eq!(
            (r.screening.used, r.screening.excluded, r.screening.down_weighted),
            (n - 1, 1, 1)
        );
        assert_eq!(
            r.resection.dof,
            2 * (n - 1) - if matches!(est, Estimator::SixDof) { 6 } else { 4 }
        );
        let z = error_over_std(&r.resection);
        assert!(z.iter().all(|z| z.abs() < 4.0), "{est:?}: {z:?}");
    }
}

/// A board with too few good corners is refused, naming the counts; short storage and bad
/// options are typed errors.
#[test]
fn too_few_good_corners_is_refused_naming_the_count() {
    let pts = board();
    let n = pts.len();
    let mut rng = ChaCha8Rng::seed_from_u64(0xAC10_0008);
    let mut tr = trial(&mut rng, &pts, SIGMA_PX, 0.0);
    // 12 corners 3 px off; keep at least 85 % (54 of 63).
    for i in 0..12 {
        tr.pixels[i * 5][1] += 3.0;
    }
    let robust = RobustOptions {
        min_used_fraction: 0.85,
        ..RobustOptions::default()
    };
    for est in estimators(tr.constraint) {
        let (r, _) = screened(&pts, &tr.pixels, &vec![0.0; n], est, &robust);
        match r {
            Err(ResectError::TooFewGoodCorners { good, needed }) => {
                assert_eq!(needed, 54);
                assert_eq!(good, n - 12, "{est:?}");
            }
            other => panic!("{est:?}: {other:?}"),
        }
        // With the default (half kept) the same board is measured, the 12 rejected.
        let (r, _) = screened(&pts, &tr.pixels, &vec![0.0; n], est, &RobustOptions::default());
        assert_eq!(r.unwrap().screening.rejected, 12);
    }
    let mut own = vec![f64::INFINITY; n];
    own[..20].fill(0.0);
    let (r, _) = screened(&pts, &tr.pixels, &own, Estimator::SixDof, &RobustOptions::default());
    assert_eq!(r.unwrap_err(), ResectError::TooFewGoodCorners { good: 20, needed: 32 });
    let mut w = vec![0.0; n - 1];
    let mut st = vec![CornerStatus::default(); n];
    let c = Correspondences::new(&pts, &tr.pixels);
    let opts = ResectOptions::with_sigma(SIGMA_PX);
    let storage = RobustStorage {
        weights: &mut w,
        status: &mut st,
    };
    let r = resect_robust(
        &camera(),
        &c,
        Estimator::SixDof,
        Start::ClosedForm,
        &opts,
        &RobustOptions::default(),
        storage,
    );
    assert_eq!(r.unwrap_err(), ResectError::StorageTooSmall { needed: n });
    let (r, _) = screened(
        &pts,
        &tr.pixels,
        &vec![-1.0; n],
        Estimator::SixDof,
        &RobustOptions::default(),
    );
    assert_eq!(r.unwrap_err(), ResectError::InvalidSigma);
}

/// The fit test and the tilt agreement of one trial: the estimator's fit, and a 6-DOF fit from
/// its pose for the image's own tilt.
fn tests_of(pts: &[[f64; 3]], tr: &Trial, est: Estimator, declared_px: f64) -> (Chi2Test, Option<Chi2Test>) {
    let cam = camera();
    let c = Correspondences::new(pts, &tr.pixels);
    let opts = ResectOptions::with_sigma(declared_px);
    let r = resect(&cam, &c, est, Start::ClosedForm, &opts).unwrap();
    let k = tr.constraint;
    let a = resect(&cam, &c, Estimator::SixDof, Start::From(r.pose), &opts)
        .ok()
        .map(|six| {
            tilt_agreement(
                &six.pose,
                &six.covariance.frame_a,
                image_scale(six.chi2, six.dof),
                &k.normal_artefact,
                &k.normal_camera,
                k.sigma_tilt_rad,
            )
            .unwrap()
            .test
        });
    (Chi2Test::new(r.chi2, r.dof), a)
}

/// On consistent data each test fails at its nominal rate: at alpha = 0.05 the failures in 400
/// trials are Binomial(400, 0.05) (mean 20, sd 4.4); [7, 35] has a two-sided probability of
/// about 1e-3.
#[test]
fn consistency_tests_fail_at_their_nominal_rate_on_consistent_data() {
    let pts = board();
    let mut rng = ChaCha8Rng::seed_from_u64(0xAC11_0001);
    for e in 0..3 {
        let (mut fit_fail, mut agree_fail) = (0, 0);
        for _ in 0..400 {
            let tr = trial(&mut rng, &pts, SIGMA_PX, 0.0);
            let (fit, agree) = tests_of(&pts, &tr, estimators(tr.constraint)[e], SIGMA_PX);
            fit_fail += !fit.passes(0.05) as usize;
            agree_fail += !agree.expect("the 6-DOF fit converges on consistent data").passes(0.05) as usize;
        }
        eprintln!("estimator {e}: fit test failed {fit_fail}/400, agreement {agree_fail}/400");
        assert!((7..=35).contains(&fit_fail), "estimator {e}: fit {fit_fail}");
        assert!((7..=35).contains(&agree_fail), "estimator {e}: agreement {agree_fail}");
    }
}

/// The inconsistencies of issue 11 are caught in every trial at the default significance: the
/// true noise 10x the declared one (the fit test), a mirror normal 0.2 deg off (the agreement
/// test in every mode, the fit test of the 4-DOF fit) at the demo's corner noise of 0.002 px,
/// where the image's own tilt is known to about 20 arcsec (at 0.05 px it is known to about
/// 400 arcsec, and 0.2 deg = 720 arcsec is not significant: the test's power is the image's).
#[test]
fn the_inconsistencies_of_issue_11_are_caught_every_time() {
    let pts = board();
    let mut rng = ChaCha8Rng::seed_from_u64(0xAC11_0002);
    for e in 0..3 {
        for _ in 0..50 {
            let tr = trial(&mut rng, &pts, 10.0 * SIGMA_PX, 0.0);
            let est = estimators(tr.constraint)[e];
            let (fit, _) = tests_of(&pts, &tr, est, SIGMA_PX);
            assert!(!fit.passes(DEFAULT_ALPHA), "{est:?}: 10x noise passed: {fit:?}");
            // The screening does not explain the excess away: nothing is rejected.
            let (r, _) = screened(&pts, &tr.pixels, &vec![0.0; pts.len()], est, &RobustOptions::default());
            let r = r.unwrap();
            assert!(!r.screening.screened && r.screening.rejected == 0, "{:?}", r.screening);
            let tr = trial(&mut rng, &pts, 0.002, 0.2f64.to_radians());
            let est = estimators(tr.constraint)[e];
            let (fit, agree) = tests_of(&pts, &tr, est, 0.002);
            let agree = agree.expect("the 6-DOF fit converges");
            assert!(!agree.passes(DEFAULT_ALPHA), "{est:?}: 0.2 deg passed: {agree:?}");
            if matches!(est, Estimator::FourDof(_)) {
                assert!(!fit.passes(DEFAULT_ALPHA), "{est:?}: 0.2 deg fit passed: {fit:?}");
            }
        }
    }
}
