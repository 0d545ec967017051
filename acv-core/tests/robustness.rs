//! The estimators never panic and never report a pose that is not a fit, whatever the input:
//! random, extreme and non-finite numbers, any lengths, degenerate sets.

use acv_core::camera::Intrinsics;
use acv_core::math::Vec3;
use acv_core::resection::*;
use proptest::prelude::*;

fn seeded(cases: u32) -> ProptestConfig {
    ProptestConfig {
        cases,
        rng_seed: proptest::test_runner::RngSeed::Fixed(0xAC51_0003),
        failure_persistence: None,
        ..ProptestConfig::default()
    }
}

/// Any f64, weighted towards the nasty ones.
fn nasty() -> impl Strategy<Value = f64> {
    prop_oneof![
        4 => -1e4..1e4f64,
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(f64::NEG_INFINITY),
        1 => Just(0.0),
        1 => Just(1e300),
        1 => Just(-1e-300),
        1 => any::<f64>(),
    ]
}

fn check(r: Result<Resection, ResectError>, opts: &ResectOptions) -> Result<(), TestCaseError> {
    if let Ok(r) = r {
        prop_assert!(r.pose.is_finite());
        prop_assert!(r.rms_px <= opts.max_rms_px);
        prop_assert!(r.termination.converged());
    }
    Ok(())
}

proptest! {
    #![proptest_config(seeded(512))]

    #[test]
    fn arbitrary_input_never_panics(
        pts in prop::collection::vec([nasty(), nasty(), nasty()], 0..12),
        pxs in prop::collection::vec([nasty(), nasty()], 0..12),
        cam in [nasty(), nasty(), nasty(), nasty(), nasty()],
        normal in [nasty(), nasty(), nasty()],
        sigma in nasty(),
        tilt in nasty(),
    ) {
        let intr = Intrinsics { fx: cam[0], fy: cam[0].abs() + 1.0, cx: cam[1], cy: cam[2], k1: cam[3], k2: cam[4], p1: 0.0, p2: 0.0, k3: 0.0 };
        let c = Correspondences::new(&pts, &pxs);
        let opts = ResectOptions { sigma_px: sigma, ..ResectOptions::with_sigma(0.05) };
        let k = MirrorConstraint { normal_artefact: Vec3::new(0.0, 0.0, -1.0), normal_camera: Vec3::from(normal), sigma_tilt_rad: tilt };
        check(resect(&intr, &c, Estimator::SixDof, Start::ClosedForm, &opts), &opts)?;
        check(resect(&intr, &c, Estimator::FourDof(k), Start::ClosedForm, &opts), &opts)?;
        check(resect(&intr, &c, Estimator::Soft(k), Start::ClosedForm, &opts), &opts)?;
        let start = acv_core::pose::Pose::from_rotation_vector(&Vec3::from(normal), &Vec3::new(cam[1], cam[2], cam[3]));
        check(resect(&intr, &c, Estimator::SixDof, Start::From(start), &opts), &opts)?;
        check(resect(&intr, &c, Estimator::FourDof(k), Start::From(start), &opts), &opts)?;
    }

    /// Plausible geometry with wild pixels: either a typed error or a fit within the RMS limit.
    #[test]
    fn wild_pixels_on_a_real_board(
        pxs in prop::collection::vec([-5000.0..5000.0f64, -5000.0..5000.0f64], 63),
    ) {
        let mut pts = Vec::new();
        for j in 0..7 { for i in 0..9 { pts.push([(i as f64 - 4.0) * 30.0, (j as f64 - 3.0) * 30.0, 0.0]); } }
        let mut cam = Intrinsics::pinhole(14492.75, 1223.5, 1023.5);
        cam.k1 = -0.08;
        let c = Correspondences::new(&pts, &pxs);
        let opts = ResectOptions::with_sigma(0.05);
        let k = MirrorConstraint { normal_artefact: Vec3::new(0.0, 0.0, -1.0), normal_camera: Vec3::new(0.01, 0.0, -1.0), sigma_tilt_rad: 1e-4 };
        check(resect(&cam, &c, Estimator::SixDof, Start::ClosedForm, &opts), &opts)?;
        check(resect(&cam, &c, Estimator::FourDof(k), Start::ClosedForm, &opts), &opts)?;
        check(resect(&cam, &c, Estimator::Soft(k), Start::ClosedForm, &opts), &opts)?;
    }
}

#[test]
fn typed_errors_for_named_bad_inputs() {
    let cam = Intrinsics::pinhole(1000.0, 500.0, 500.0);
    let opts = ResectOptions::with_sigma(0.1);
    let pts = [[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [0.0, 10.0, 0.0], [10.0, 10.0, 0.0]];
    let pxs = [[500.0, 500.0], [510.0, 500.0], [500.0, 510.0], [510.0, 510.0]];
    let k = MirrorConstraint {
        normal_artefact: Vec3::new(0.0, 0.0, -1.0),
        normal_camera: Vec3::new(0.0, 0.0, -1.0),
        sigma_tilt_rad: 1e-5,
    };
    let e = |r: Result<Resection, ResectError>| r.expect_err("must fail");
    assert_eq!(
        e(resect(
            &cam,
            &Correspondences::new(&pts, &pxs[..3]),
            Estimator::SixDof,
            Start::ClosedForm,
            &opts
        )),
        ResectError::LengthMismatch { points: 4, pixels: 3 }
    );
    assert_eq!(
        e(resect(
            &cam,
            &Correspondences::new(&pts[..3], &pxs[..3]),
            Estimator::SixDof,
            Start::ClosedForm,
            &opts
        )),
        ResectError::TooFewPoints { needed: 4, got: 3 }
    );
    let mut nan = pxs;
    nan[2][1] = f64::NAN;
    assert_eq!(
        e(resect(
            &cam,
            &Correspondences::new(&pts, &nan),
            Estimator::SixDof,
            Start::ClosedForm,
            &opts
        )),
        ResectError::NonFinite
    );
    let line = [[0.0, 0.0, 0.0], [1.0, 1.0, 0.0], [2.0, 2.0, 0.0], [3.0, 3.0, 0.0]];
    assert_eq!(
        e(resect(
            &cam,
            &Correspondences::new(&line, &pxs),
            Estimator::SixDof,
            Start::ClosedForm,
            &opts
        )),
        ResectError::CollinearPoints
    );
    let same = [[1.0, 2.0, 3.0]; 4];
    assert_eq!(
        e(resect(
            &cam,
            &Correspondences::new(&same, &pxs),
            Estimator::SixDof,
            Start::ClosedForm,
            &opts
        )),
        ResectError::CoincidentPoints
    );
    let px_same = [[500.0, 500.0]; 4];
    assert!(matches!(
        e(resect(
            &cam,
            &Correspondences::new(&pts, &px_same),
            Estimator::SixDof,
            Start::ClosedForm,
            &opts
        )),
        ResectError::DegenerateImage | ResectError::DegenerateGeometry | ResectError::BadFit { .. }
    ));
    let away = MirrorConstraint {
        normal_camera: Vec3::new(0.0, 0.1, 1.0),
        ..k
    };
    assert_eq!(
        e(resect(
            &cam,
            &Correspondences::new(&pts, &pxs),
            Estimator::FourDof(away),
            Start::ClosedForm,
            &opts
        )),
        ResectError::MirrorFacesAway
    );
    let zero = MirrorConstraint {
        normal_artefact: Vec3::zeros(),
        ..k
    };
    assert_eq!(
        e(resect(
            &cam,
            &Correspondences::new(&pts, &pxs),
            Estimator::FourDof(zero),
            Start::ClosedForm,
            &opts
        )),
        ResectError::ZeroNormal
    );
    let neg = MirrorConstraint {
        sigma_tilt_rad: -1.0,
        ..k
    };
    assert_eq!(
        e(resect(
            &cam,
            &Correspondences::new(&pts, &pxs),
            Estimator::Soft(neg),
            Start::ClosedForm,
            &opts
        )),
        ResectError::InvalidSigma
    );
    let bad_cam = Intrinsics { fx: -1.0, ..cam };
    assert_eq!(
        e(resect(
            &bad_cam,
            &Correspondences::new(&pts, &pxs),
            Estimator::SixDof,
            Start::ClosedForm,
            &opts
        )),
        ResectError::InvalidIntrinsics
    );
    // A mirror image of the board is what its back would show: with the measured normal facing
    // the camera no rigid pose produces it, so the fit must fail rather than return a pose.
    let mirrored = [[510.0, 500.0], [500.0, 500.0], [510.0, 510.0], [500.0, 510.0]];
    let r = resect(
        &cam,
        &Correspondences::new(&pts, &mirrored),
        Estimator::FourDof(k),
        Start::ClosedForm,
        &opts,
    );
    assert!(
        r.is_err(),
        "a mirrored image cannot be fitted with the mirror facing the camera: {r:?}"
    );
}
