//! The mirror normal and boresight estimated from simulated combined views (a 6-DOF attitude
//! from the image and the channel's tilts, both with their noise) and the normal from simulated
//! CMM points: recovered within the reported uncertainty over many seeded data sets, and the
//! sets that cannot determine a parameter refused with the parameter named.

use acv_calib::mirror::{CmmInput, MirrorError, MirrorOptions, MirrorView, calibrate_mirror, mirror_from_cmm};
use acv_core::autocollimation::{normal_from_tilts, tilts_from_normal};
use acv_core::math::{Mat3, Vec3};
use acv_core::nalgebra::Matrix2;
use acv_core::rotation::exp_so3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

const ARCSEC: f64 = std::f64::consts::PI / 180.0 / 3600.0;

/// The truth: a normal 200 / -150 arcsec off the board's, a boresight of (40, -60, 300) arcsec.
fn truth() -> (Vec3, Mat3, Vec3) {
    let m = normal_from_tilts(200.0 * ARCSEC, -150.0 * ARCSEC);
    let beta = Vec3::new(40.0, -60.0, 300.0) * ARCSEC;
    (m, exp_so3(&beta), beta)
}

/// The attitude's covariance of a close-range 6-DOF resection: 4 / 5 arcsec about x / y
/// (correlated 0.3), 1 arcsec about the line of sight.
fn rotation_cov() -> Mat3 {
    let s = Vec3::new(4.0, 5.0, 1.0) * ARCSEC;
    let mut c = Mat3::from_diagonal(&s.component_mul(&s));
    c[(0, 1)] = 0.3 * s.x * s.y;
    c[(1, 0)] = c[(0, 1)];
    c
}

const SIGMA_TILT_ARCSEC: f64 = 0.3;

fn gauss3(rng: &mut ChaCha8Rng) -> Vec3 {
    Vec3::new(
        StandardNormal.sample(rng),
        StandardNormal.sample(rng),
        StandardNormal.sample(rng),
    )
}

/// One measured view of the true attitude `r_true`.
fn view(rng: &mut ChaCha8Rng, r_true: &Mat3, m: &Vec3, b: &Mat3) -> MirrorView {
    let cov = rotation_cov();
    let l = cov.cholesky().unwrap().l();
    let r = exp_so3(&(l * gauss3(rng))) * r_true;
    let (th, ps) = tilts_from_normal(&(b.transpose() * (r_true * m)));
    let st = SIGMA_TILT_ARCSEC * ARCSEC;
    let n1: f64 = StandardNormal.sample(rng);
    let n2: f64 = StandardNormal.sample(rng);
    MirrorView {
        r,
        rotation_cov_rad2: cov,
        tilts_rad: [th + st * n1, ps + st * n2],
        tilt_cov_rad2: Matrix2::identity() * (st * st),
    }
}

fn rz(deg: f64) -> Mat3 {
    exp_so3(&(Vec3::z() * deg.to_radians()))
}

/// 16 views: the artefact rolled about the line of sight to 0, 90, 180, 270 deg, at each roll
/// four attitudes tilted within +-0.25 deg about the camera's x and y (the channel's range).
fn good_set(rng: &mut ChaCha8Rng) -> Vec<MirrorView> {
    let (m, b, _) = truth();
    let mut out = Vec::new();
    for roll in [0.0, 90.0, 180.0, 270.0] {
        for _ in 0..4 {
            let tilt = Vec3::new(rng.random_range(-0.25..0.25), rng.random_range(-0.25..0.25), 0.0);
            let r_true = exp_so3(&(tilt * 1f64.to_radians())) * rz(roll);
            out.push(view(rng, &r_true, &m, &b));
        }
    }
    out
}

fn options(b0: Mat3) -> MirrorOptions {
    MirrorOptions {
        boresight_start: b0,
        ..MirrorOptions::default()
    }
}

#[test]
fn normal_and_boresight_within_their_uncertainty() {
    // 300 data sets. Each error over its reported sigma must have unit variance: from 300 sets
    // the variance's spread is sqrt(2/300) = 0.08, so 20 % is 2.5 of those. The Mahalanobis
    // distance of the whole 5-vector over 5 has mean 1 with spread sqrt(2/1500) = 0.037 (the
    // bound 0.12 is 3 of those); chi2/dof of the fit has mean 1 (spread sqrt(2/27)/sqrt(300)).
    let (m, _, beta) = truth();
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let n = 300;
    let mut s2 = [0.0; 5];
    let mut mean = [0.0; 5];
    let (mut maha, mut chi2dof) = (0.0, 0.0);
    let (t_m, p_m) = tilts_from_normal(&m);
    let truth_p = [t_m, p_m, beta.x, beta.y, beta.z];
    let mut std_mean = [0.0; 5];
    for _ in 0..n {
        let views = good_set(&mut rng);
        // Start from a boresight of identity, 300 arcsec off in roll.
        let c = calibrate_mirror(&views, &options(Mat3::identity())).unwrap();
        let got = [
            c.normal_tilts_rad[0],
            c.normal_tilts_rad[1],
            c.boresight_rotation_vector_rad.x,
            c.boresight_rotation_vector_rad.y,
            c.boresight_rotation_vector_rad.z,
        ];
        let e = acv_core::nalgebra::SVector::<f64, 5>::from_fn(|i, _| got[i] - truth_p[i]);
        for i in 0..5 {
            let z = e[i] / c.std_rad[i];
            s2[i] += z * z / n as f64;
            mean[i] += z / n as f64;
            std_mean[i] += c.std_rad[i] / ARCSEC / n as f64;
        }
        maha += (e.transpose() * c.covariance.try_inverse().unwrap() * e)[(0, 0)] / 5.0 / n as f64;
        chi2dof += c.chi2 / c.dof as f64 / n as f64;
        assert_eq!(c.dof, 27);
    }
    println!("normalised variances {s2:?}, means {mean:?}, mahalanobis/5 {maha:.3}, chi2/dof {chi2dof:.3}");
    println!("mean std arcsec {std_mean:?}");
    for i in 0..5 {
        assert!(
            (s2[i] - 1.0).abs() < 0.2,
            "parameter {i}: normalised variance {}",
            s2[i]
        );
        // The mean of 300 unit normals: spread 0.058, 4 of those.
        assert!(mean[i].abs() < 0.23, "parameter {i}: bias {} sigma", mean[i]);
    }
    assert!((maha - 1.0).abs() < 0.12, "mahalanobis {maha}");
    assert!((chi2dof - 1.0).abs() < 0.06, "chi2/dof {chi2dof}");
    // The geometry determines the normal to about an arc-second and the roll to arc-minutes.
    assert!(std_mean[0] < 3.0 && std_mean[1] < 3.0, "{std_mean:?}");
}

#[test]
fn one_attitude_is_refused_unless_the_boresight_is_known() {
    let (m, b, _) = truth();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let r0 = exp_so3(&Vec3::new(0.002, -0.001, 0.3));
    let views: Vec<MirrorView> = (0..10).map(|_| view(&mut rng, &r0, &m, &b)).collect();
    let err = calibrate_mirror(&views, &options(Mat3::identity())).unwrap_err();
    let MirrorError::Undetermined { directions, .. } = &err else {
        panic!("expected Undetermined, got {err:?}");
    };
    // Five parameters, two numbers per attitude: three combinations undetermined.
    assert_eq!(directions.len(), 3, "{err}");
    assert!(err.to_string().contains("boresight"), "{err}");
    // With the boresight known (here: the truth), one attitude determines the normal.
    let opt = MirrorOptions {
        boresight_start: b,
        fix_boresight: true,
        ..MirrorOptions::default()
    };
    let c = calibrate_mirror(&views, &opt).unwrap();
    let (t_m, p_m) = tilts_from_normal(&m);
    for (k, t) in [t_m, p_m].iter().enumerate() {
        let z = (c.normal_tilts_rad[k] - t) / c.std_rad[k];
        assert!(z.abs() < 4.0, "normal tilt {k}: {z} sigma");
    }
    assert_eq!(c.std_rad[2..], [0.0; 3]);
    assert_eq!(c.dof, 18);
}

#[test]
fn rolls_about_one_axis_leave_the_boresight_roll_undetermined() {
    // Rolled about the line of sight only, never tilted: a rotation of the boresight about that
    // axis is invisible. Fixing that roll makes the rest determined.
    let (m, b, beta) = truth();
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let views: Vec<MirrorView> = [0.0, 60.0, 120.0, 180.0, 240.0, 300.0]
        .iter()
        .map(|&d| view(&mut rng, &rz(d), &m, &b))
        .collect();
    let err = calibrate_mirror(&views, &options(Mat3::identity())).unwrap_err();
    let MirrorError::Undetermined { directions, .. } = &err else {
        panic!("expected Undetermined, got {err:?}");
    };
    assert_eq!(directions.len(), 1, "{err}");
    let (name, w) = directions[0]
        .combination
        .iter()
        .fold(("", 0.0f64), |a, &(n, w)| if w.abs() > a.1.abs() { (n, w) } else { a });
    assert_eq!(name, "boresight_z", "{err}");
    assert!(w.abs() > 0.99);
    let opt = MirrorOptions {
        boresight_start: exp_so3(&Vec3::new(0.0, 0.0, beta.z)),
        fix_boresight_roll: true,
        ..MirrorOptions::default()
    };
    let c = calibrate_mirror(&views, &opt).unwrap();
    let (t_m, p_m) = tilts_from_normal(&m);
    let truth_p = [t_m, p_m, beta.x, beta.y];
    let got = [
        c.normal_tilts_rad[0],
        c.normal_tilts_rad[1],
        c.boresight_rotation_vector_rad.x,
        c.boresight_rotation_vector_rad.y,
    ];
    for k in 0..4 {
        let z = (got[k] - truth_p[k]) / c.std_rad[k];
        assert!(z.abs() < 4.0, "parameter {k}: {z} sigma");
    }
    assert_eq!(c.std_rad[4], 0.0);
}

#[test]
fn bad_inputs_are_refused() {
    let (m, b, _) = truth();
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let v = view(&mut rng, &Mat3::identity(), &m, &b);
    assert_eq!(
        calibrate_mirror(&[v, v], &MirrorOptions::default()).unwrap_err(),
        MirrorError::TooFewViews { usable: 2, needed: 3 }
    );
    let mut w = v;
    w.tilts_rad[0] = f64::NAN;
    assert!(matches!(
        calibrate_mirror(&[v, w, v], &MirrorOptions::default()),
        Err(MirrorError::BadView { view: 1, .. })
    ));
    let mut w = v;
    w.r[(0, 0)] = 2.0;
    assert!(matches!(
        calibrate_mirror(&[w, v, v], &MirrorOptions::default()),
        Err(MirrorError::BadView { view: 0, .. })
    ));
}

/// A CMM measurement: 9 x 6 corners of 30 mm squares probed with sigma_b, 25 points on a
/// 40 mm mirror patch 6 mm behind the board's centre probed with sigma_m.
fn cmm_set(rng: &mut ChaCha8Rng, m: &Vec3, sigma_m: f64, sigma_b: f64) -> CmmInput {
    let q = exp_so3(&Vec3::new(0.4, -1.1, 2.0));
    let s = Vec3::new(310.0, -120.0, 55.0);
    let mut art = Vec::new();
    for j in 0..6 {
        for i in 0..9 {
            art.push([(i as f64 - 4.0) * 30.0, (j as f64 - 2.5) * 30.0, 0.0]);
        }
    }
    let e1 = m.cross(&Vec3::x()).normalize();
    let e2 = m.cross(&e1);
    let c = Vec3::new(0.0, 0.0, 6.0);
    let mut mirror = Vec::new();
    for a in -2..=2 {
        for bb in -2..=2 {
            let p = c + e1 * (a as f64 * 10.0) + e2 * (bb as f64 * 10.0);
            mirror.push((q * p + s + gauss3(rng) * sigma_m).into());
        }
    }
    let board = art
        .iter()
        .map(|p| (q * Vec3::from(*p) + s + gauss3(rng) * sigma_b).into())
        .collect();
    CmmInput {
        mirror_points_mm: mirror,
        mirror_sigma_mm: sigma_m,
        board_cmm_mm: board,
        board_artefact_mm: art,
        board_sigma_mm: sigma_b,
    }
}

#[test]
fn cmm_normal_within_its_uncertainty() {
    // 300 sets: 1 um on the mirror, 2 um on the board; unit variance within 20 % as above.
    let m = normal_from_tilts(120.0 * ARCSEC, -80.0 * ARCSEC);
    let (t_m, p_m) = tilts_from_normal(&m);
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let n = 300;
    let mut s2 = [0.0; 2];
    let mut chi2dof = 0.0;
    let mut std = 0.0;
    for _ in 0..n {
        let c = mirror_from_cmm(&cmm_set(&mut rng, &m, 0.001, 0.002)).unwrap();
        for (k, t) in [t_m, p_m].iter().enumerate() {
            let z = (c.normal_tilts_rad[k] - t) / c.std_rad[k];
            s2[k] += z * z / n as f64;
        }
        chi2dof += c.chi2 / c.dof as f64 / n as f64;
        std += c.std_rad[0] / ARCSEC / n as f64;
    }
    println!("cmm normalised variances {s2:?}, chi2/dof {chi2dof:.3}, std {std:.3} arcsec");
    for v in s2 {
        assert!((v - 1.0).abs() < 0.2, "normalised variance {v}");
    }
    assert!((chi2dof - 1.0).abs() < 0.03, "chi2/dof {chi2dof}");
    // Collinear mirror points are refused.
    let mut bad = cmm_set(&mut rng, &m, 0.001, 0.002);
    bad.mirror_points_mm = (0..5).map(|k| [k as f64, 2.0 * k as f64, 0.5]).collect();
    assert!(matches!(
        mirror_from_cmm(&bad),
        Err(MirrorError::BadView { view: 0, .. })
    ));
}
