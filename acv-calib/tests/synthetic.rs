//! The calibration bundle on synthetic views with exact truth: the intrinsics are recovered
//! within their reported uncertainty over many seeded data sets, outliers are rejected and
//! reported, the variance factor tracks a wrong declared sigma, and degenerate view sets are
//! refused with a typed error.

use acv_calib::{CalibError, Free, Options, View, calibrate, cross_validate, projection_uncertainty};
use acv_core::camera::{Intrinsics, N_INTRINSICS};
use acv_core::math::Vec3;
use acv_core::pose::Pose;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use common::{H, W, truth};

mod common;

/// Views of the flat board.
fn views(rng: &mut ChaCha8Rng, k: &Intrinsics, n: usize, sigma: f64) -> (Vec<View>, Vec<Pose>) {
    common::views(rng, k, n, sigma, |p| Vec3::new(p[0], p[1], p[2]))
}

fn options() -> Options {
    Options {
        free: Free::ALL.fix_k3(),
        ..Options::default()
    }
}

#[test]
fn recovers_intrinsics_within_their_uncertainty() {
    // 100 data sets of 12 views, sigma 0.1 px: the errors over the reported standard
    // uncertainty must have unit variance. Pooled over the 8 free parameters (800 values, not
    // independent within a set), the sampling spread of the variance is about 5-10 %; the issue
    // asks for unit variance within 20 %.
    let k = truth();
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let (mut s, mut n) = ([0.0; N_INTRINSICS], 0usize);
    let mut sigma0 = 0.0;
    for _ in 0..100 {
        let (v, _) = views(&mut rng, &k, 12, 0.1);
        let c = calibrate(&v, W, H, &options()).unwrap();
        assert!(c.rejected_corners.len() <= 1, "{:?}", c.rejected_corners);
        let std = c.std();
        for a in 0..N_INTRINSICS {
            if c.free.0[a] {
                let e = (c.intrinsics.to_array()[a] - k.to_array()[a]) / std[a];
                s[a] += e * e;
            }
        }
        sigma0 += c.sigma0;
        n += 1;
    }
    let per: Vec<f64> = s.iter().map(|x| x / n as f64).collect();
    let pooled = per.iter().sum::<f64>() / 8.0;
    eprintln!(
        "variance of error/std per parameter: {per:?}, pooled {pooled:.3}, mean sigma0 {:.3}",
        sigma0 / n as f64
    );
    assert!((pooled - 1.0).abs() < 0.2, "pooled normalised variance {pooled}");
    for (a, v) in per.iter().enumerate().take(8) {
        // One parameter from 100 sets: the variance estimate's spread is sqrt(2/100) = 0.14;
        // 3 of those is 0.42.
        assert!((v - 1.0).abs() < 0.42, "{}: normalised variance {v}", Free::NAMES[a]);
    }
    // The variance factor: chi2/dof with the true sigma is 1 to within sqrt(2/dof) (dof ~1200).
    assert!((sigma0 / n as f64 - 1.0).abs() < 0.02);
}

#[test]
fn gross_outliers_are_rejected_and_reported() {
    let k = truth();
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let (mut v, truth_poses) = views(&mut rng, &k, 12, 0.1);
    // The true noise of a corner over its sigma, squared (the chi-square the test estimates).
    let true_z = |v: &[View], i: usize, j: usize| {
        let p = v[i].points_mm[j];
        let uv = k
            .project(&truth_poses[i].transform(&Vec3::new(p[0], p[1], p[2])))
            .unwrap();
        ((v[i].pixels[j][0] - uv.x).powi(2) + (v[i].pixels[j][1] - uv.y).powi(2)) / 0.01
    };
    v[3].pixels[10][0] += 3.0;
    v[7].pixels[40][1] -= 2.0;
    v[9].pixels[0][0] += 1.5;
    let c = calibrate(&v, W, H, &options()).unwrap();
    let got: Vec<(usize, usize)> = c.rejected_corners.iter().map(|r| (r.view, r.corner)).collect();
    for injected in [(3, 10), (7, 40), (9, 0)] {
        assert!(got.contains(&injected), "{injected:?} not rejected: {got:?}");
    }
    // Any other rejection must be a corner whose own noise is that far out (this seed has one
    // 5-sigma noise draw, at (7, 12)): the test's quantile is -2 ln(1e-5) = 23.
    for &(i, j) in &got {
        if ![(3, 10), (7, 40), (9, 0)].contains(&(i, j)) {
            assert!(
                true_z(&v, i, j) > 20.0,
                "({i}, {j}) rejected with true z {}",
                true_z(&v, i, j)
            );
        }
    }
    assert!(got.len() <= 4, "{got:?}");
    assert!(c.rejected_views.is_empty());
    let std = c.std();
    for a in 0..8 {
        let e = (c.intrinsics.to_array()[a] - k.to_array()[a]) / std[a];
        assert!(e.abs() < 4.0, "{}: {e} sigma", Free::NAMES[a]);
    }
    // Without rejection the outliers stay in: their (3² + 2² + 1.5²)/0.1² = 1525 of chi-square
    // over about 1216 dof give sigma0 = sqrt(1 + 1525/1216) = 1.50 without a floor, and with
    // one a floor of 0.1 · sqrt(1525/1216) = 0.11 px.
    let plain = calibrate(
        &v,
        W,
        H,
        &Options {
            reject_p: 0.0,
            estimate_floor: false,
            ..options()
        },
    )
    .unwrap();
    assert!(plain.sigma0 > 1.4, "sigma0 with outliers kept {}", plain.sigma0);
    let plain = calibrate(
        &v,
        W,
        H,
        &Options {
            reject_p: 0.0,
            ..options()
        },
    )
    .unwrap();
    assert!(plain.floor_px > 0.09, "floor with outliers kept {}", plain.floor_px);
    // After rejection the residuals are the noise: a floor of at most a fraction of sigma.
    assert!(c.floor_px < 0.03, "floor after rejection {}", c.floor_px);
}

#[test]
fn variance_factor_scales_the_covariance_when_sigma_is_understated() {
    let k = truth();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let (mut v, _) = views(&mut rng, &k, 12, 0.3);
    let honest = calibrate(&v, W, H, &options()).unwrap();
    for view in &mut v {
        view.sigma_px.iter_mut().for_each(|s| *s = 0.1);
    }
    let fixed = calibrate(
        &v,
        W,
        H,
        &Options {
            estimate_floor: false,
            ..options()
        },
    )
    .unwrap();
    // Declared 3x too small, no floor: sigma0 = 3 (to sqrt(2/dof), dof ~1200) and the scaled
    // covariance is the same as the honest one.
    assert!((fixed.sigma0 - 3.0).abs() < 0.15, "{}", fixed.sigma0);
    assert!((honest.sigma0 - 1.0).abs() < 0.05, "{}", honest.sigma0);
    let (a, b) = (honest.std(), fixed.std());
    for p in 0..8 {
        assert!(
            (a[p] / b[p] - 1.0).abs() < 1e-6,
            "{}: {} vs {}",
            Free::NAMES[p],
            a[p],
            b[p]
        );
    }
    // With the floor: the missing sqrt(0.3² − 0.1²) = 0.283 px is found (to ~2 %, the spread
    // of a variance from ~1200 dof) and the fit is the same (every corner had the same sigma).
    let floor = calibrate(&v, W, H, &options()).unwrap();
    assert!((floor.floor_px / 0.2828 - 1.0).abs() < 0.05, "floor {}", floor.floor_px);
    assert!((floor.sigma0 - 1.0).abs() < 1e-3, "{}", floor.sigma0);
    let c = floor.std();
    for p in 0..8 {
        assert!(
            (a[p] / c[p] - 1.0).abs() < 0.05,
            "{}: {} vs {}",
            Free::NAMES[p],
            a[p],
            c[p]
        );
    }
}

#[test]
fn degenerate_views_are_refused() {
    let k = truth();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let (v, _) = views(&mut rng, &k, 2, 0.1);
    assert_eq!(
        calibrate(&v, W, H, &options()).unwrap_err(),
        CalibError::TooFewViews { usable: 2, needed: 3 }
    );
    // Twelve copies of one view of a distortion-free camera, distortion fixed: one homography
    // (8 numbers) cannot give four intrinsics and a pose (10): refused, not a covariance.
    let pinhole = Intrinsics {
        k1: 0.0,
        k2: 0.0,
        p1: 0.0,
        p2: 0.0,
        ..k
    };
    let (v1, _) = views(&mut rng, &pinhole, 1, 0.1);
    let same: Vec<View> = (0..12).map(|_| v1[0].clone()).collect();
    let free = Free([true, true, true, true, false, false, false, false, false]);
    let r = calibrate(&same, W, H, &Options { free, ..options() });
    assert!(
        matches!(
            r,
            Err(CalibError::Singular | CalibError::DegenerateStart | CalibError::NotConverged { .. })
        ),
        "{:?}",
        r.map(|c| c.std())
    );
    // Bad data is named.
    let mut bad = views(&mut rng, &k, 4, 0.1).0;
    bad[2].pixels[5][0] = f64::NAN;
    assert_eq!(
        calibrate(&bad, W, H, &options()).unwrap_err(),
        CalibError::BadView {
            view: 2,
            reason: "non-finite point or pixel"
        }
    );
}

#[test]
fn uncertainty_map_and_cross_validation_agree_with_the_truth() {
    let k = truth();
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let mut norm = Vec::new();
    let mut truth_ratio = Vec::new();
    for _ in 0..20 {
        let (v, _) = views(&mut rng, &k, 16, 0.1);
        let c = calibrate(&v, W, H, &options()).unwrap();
        let map = projection_uncertainty(&c, W, H, 600.0, 12, 9);
        assert!(map.worst_px >= map.centre_px && map.centre_px > 0.0);
        // The map against the actual error of this calibration at the same nodes: the true
        // camera point imaged at a node, projected by the estimate.
        let mut s = 0.0;
        let mut n = 0;
        for (node, sig) in map.nodes_px.iter().zip(&map.sigma_px) {
            let ray = k.undistort(node[0], node[1]).unwrap();
            let x = Vec3::new(ray.x, ray.y, 1.0) * 600.0;
            let uv = c.intrinsics.project(&x).unwrap();
            let d = (uv.x - node[0]).hypot(uv.y - node[1]);
            s += (d / sig).powi(2);
            n += 1;
        }
        truth_ratio.push(s / n as f64);
        let cv = cross_validate(&v, &c, W, H, &options(), 600.0).unwrap();
        norm.push(cv.normalised);
    }
    let mean = |x: &[f64]| x.iter().sum::<f64>() / x.len() as f64;
    eprintln!(
        "cross-validation normalised mean {:.3}, truth/map mean {:.3}",
        mean(&norm),
        mean(&truth_ratio)
    );
    // d^T C^-1 d / 2 has mean 1 per node; over 20 sets (nodes within a set are strongly
    // correlated, so about 20 x 2 effective degrees of freedom) the mean's spread is ~0.16.
    assert!((mean(&norm) - 1.0).abs() < 0.5, "{}", mean(&norm));
    // (error / sigma_max)^2 is at most the 2-dof chi-square's value, mean <= 2 and >= 1/2 of
    // ... its 1-dof share: between 0.5 and 2 on average.
    let m = mean(&truth_ratio);
    assert!(m > 0.3 && m < 2.0, "{m}");
}
