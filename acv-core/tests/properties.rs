//! Property tests of the core: analytic Jacobians against central differences, SO(3) round trips,
//! and noise-free resection round trips over the whole working range.

use acv_core::autocollimation::{Autocollimator, normal_from_tilts, tilts_from_normal};
use acv_core::camera::Intrinsics;
use acv_core::math::{Mat3, Vec3};
use acv_core::pose::Pose;
use acv_core::resection::*;
use acv_core::rotation::{angle_between, euler_xyz, exp_so3, from_euler_xyz, log_so3};
use nalgebra::Vector2;
use proptest::prelude::*;

/// Seeded, reproducible proptest runs (no failure files: a failure prints its minimal input).
fn seeded(cases: u32) -> ProptestConfig {
    ProptestConfig {
        cases,
        rng_seed: proptest::test_runner::RngSeed::Fixed(0xAC51_0002),
        failure_persistence: None,
        ..ProptestConfig::default()
    }
}

fn camera(k1: f64, k2: f64, p1: f64, p2: f64, k3: f64) -> Intrinsics {
    Intrinsics {
        fx: 14492.75,
        fy: 14480.0,
        cx: 1223.5,
        cy: 1023.5,
        k1,
        k2,
        p1,
        p2,
        k3,
    }
}

fn arb_camera() -> impl Strategy<Value = Intrinsics> {
    (
        -0.2..0.2f64,
        -0.1..0.1f64,
        -1e-3..1e-3f64,
        -1e-3..1e-3f64,
        -0.05..0.05f64,
    )
        .prop_map(|(k1, k2, p1, p2, k3)| camera(k1, k2, p1, p2, k3))
}

fn arb_rotvec(max_angle: f64) -> impl Strategy<Value = Vec3> {
    (-1.0..1.0f64, -1.0..1.0f64, -1.0..1.0f64, 0.0..max_angle).prop_filter_map("zero axis", |(x, y, z, a)| {
        let v = Vec3::new(x, y, z);
        let n = v.norm();
        (n > 1e-3).then(|| v / n * a)
    })
}

/// Relative agreement of an analytic and a numeric derivative: the central difference has
/// truncation error O(h²) and rounding error O(ε/h); with h chosen near ε^(1/3) both are ~1e-10
/// relative, so 1e-6 relative to the row scale leaves a wide margin yet catches any wrong term.
fn close(a: f64, n: f64, scale: f64) -> bool {
    (a - n).abs() <= 1e-6 * scale.max(1e-12)
}

proptest! {
    #![proptest_config(seeded(256))]

    #[test]
    fn projection_jacobians_match_central_differences(
        cam in arb_camera(), w in arb_rotvec(1.0), tx in -300.0..300.0f64, ty in -300.0..300.0f64,
        tz in 1000.0..6000.0f64, px in -200.0..200.0f64, py in -200.0..200.0f64, pz in -50.0..50.0f64,
    ) {
        let pose = Pose::from_rotation_vector(&w, &Vec3::new(tx, ty, tz));
        let xa = Vec3::new(px, py, pz);
        let p = cam.project_point(&pose, &xa).unwrap();
        // Pose (left perturbation).
        for k in 0..6 {
            let h = if k < 3 { 1e-4 } else { 1e-7 };
            let mut d = [0.0; 6];
            d[k] = h;
            let f = |s: f64| {
                let q = pose.perturbed(&(Vec3::new(d[0], d[1], d[2]) * s), &(Vec3::new(d[3], d[4], d[5]) * s));
                cam.project(&q.transform(&xa)).unwrap()
            };
            let num = (f(1.0) - f(-1.0)) / (2.0 * h);
            let scale = p.d_pose.row(0).amax().max(p.d_pose.row(1).amax());
            prop_assert!(close(p.d_pose[(0, k)], num.x, scale) && close(p.d_pose[(1, k)], num.y, scale),
                "pose col {k}: {:?} vs {:?}", p.d_pose.column(k), num);
        }
        // Point.
        for k in 0..3 {
            let h = 1e-4;
            let mut e = Vec3::zeros();
            e[k] = h;
            let num = (cam.project(&pose.transform(&(xa + e))).unwrap() - cam.project(&pose.transform(&(xa - e))).unwrap()) / (2.0 * h);
            let scale = p.d_point.amax();
            prop_assert!(close(p.d_point[(0, k)], num.x, scale) && close(p.d_point[(1, k)], num.y, scale));
        }
        // Intrinsics.
        let xc = pose.transform(&xa);
        let ji = cam.jacobian_intrinsics(&xc).unwrap();
        let base = cam.to_array();
        for k in 0..9 {
            // The projection is linear in every intrinsic, so a large step is exact up to rounding.
            let h = 1e-2;
            let mut a = base;
            let mut b = base;
            a[k] += h;
            b[k] -= h;
            let num = (Intrinsics::from_array(&a).project(&xc).unwrap() - Intrinsics::from_array(&b).project(&xc).unwrap()) / (2.0 * h);
            let scale = ji.column(k).amax().max(1.0);
            prop_assert!(close(ji[(0, k)], num.x, scale) && close(ji[(1, k)], num.y, scale), "intrinsic {k}");
        }
    }

    #[test]
    fn undistort_inverts_distort(cam in arb_camera(), a in -0.15..0.15f64, b in -0.15..0.15f64) {
        let uv = cam.project(&Vec3::new(a, b, 1.0)).unwrap();
        let n = cam.undistort(uv.x, uv.y).unwrap();
        prop_assert!((n.x - a).abs() < 1e-13 && (n.y - b).abs() < 1e-13, "{n:?} vs ({a}, {b})");
    }

    #[test]
    fn exp_log_round_trip(w in arb_rotvec(std::f64::consts::PI - 1e-9)) {
        let r = exp_so3(&w);
        prop_assert!((r.transpose() * r - Mat3::identity()).amax() < 1e-14);
        prop_assert!((r.determinant() - 1.0).abs() < 1e-14);
        let w2 = log_so3(&r);
        prop_assert!((w2 - w).norm() < 1e-12 * w.norm().max(1.0), "{w:?} -> {w2:?}");
    }

    #[test]
    fn exp_log_near_zero(w in arb_rotvec(1e-6)) {
        let w2 = log_so3(&exp_so3(&w));
        prop_assert!((w2 - w).norm() <= 1e-15 * w.norm().max(1e-300) + 1e-22);
    }

    #[test]
    fn log_near_pi(axis in arb_rotvec(1.0), eps in 0.0..1e-6f64) {
        let n = axis / axis.norm();
        let th = std::f64::consts::PI - eps;
        let r = exp_so3(&(n * th));
        let w = log_so3(&r);
        // The same rotation (the vector itself flips sign at exactly π).
        prop_assert!(angle_between(&exp_so3(&w), &r) < 1e-12);
        prop_assert!((w.norm() - th).abs() < 1e-12);
    }

    #[test]
    fn euler_round_trip(rx in -3.1..3.1f64, ry in -1.5..1.5f64, rz in -3.1..3.1f64) {
        let (a, b, c) = euler_xyz(&from_euler_xyz(rx, ry, rz));
        prop_assert!((a - rx).abs() < 1e-12 && (b - ry).abs() < 1e-12 && (c - rz).abs() < 1e-12);
    }

    #[test]
    fn autocollimation_round_trip_and_jacobian(theta in -0.05..0.05f64, psi in -0.05..0.05f64, f in 5000.0..30000.0f64) {
        let ac = Autocollimator::new(f, Vector2::new(1200.0, 1000.0));
        let n = normal_from_tilts(theta, psi);
        let spot = ac.spot_from_normal(&n).unwrap();
        let (n2, j) = ac.normal_from_spot(&spot).unwrap();
        prop_assert!((n2 - n).norm() < 1e-14);
        let (t2, p2) = tilts_from_normal(&n2);
        prop_assert!((t2 - theta).abs() < 1e-14 && (p2 - psi).abs() < 1e-14);
        for k in 0..2 {
            let h = 1e-3;
            let mut d = Vector2::zeros();
            d[k] = h;
            let num = (ac.normal_from_spot(&(spot + d)).unwrap().0 - ac.normal_from_spot(&(spot - d)).unwrap().0) / (2.0 * h);
            for i in 0..3 {
                prop_assert!(close(j[(k, i)], num[i], 1.0 / f), "d n{i}/d{k}");
            }
        }
        // The paper's small-angle form agrees to the cubic terms: expanding
        // θ = atan(a / (|q| + 1)) with a = dx/f gives dx/2f - θ ≈ (4/3)θ³ + θψ² (and symmetrically),
        // so 1.2 times that bounds the difference over this range.
        let off = spot - ac.zero_px;
        let (ts, ps) = acv_core::autocollimation::small_angle_tilts(&off, f);
        let bound = |x: f64, y: f64| 1.2 * (4.0 / 3.0 * x.abs().powi(3) + x.abs() * y * y) + 1e-15;
        prop_assert!((ts - theta).abs() <= bound(theta, psi), "theta {} vs {}", ts, theta);
        prop_assert!((ps - psi).abs() <= bound(psi, theta), "psi {} vs {}", ps, psi);
    }
}

fn board(cols: usize, rows: usize, s: f64) -> Vec<[f64; 3]> {
    // The pinned board frame, from the one place that defines it.
    let b = acv_core::chessboard::Board::new(cols, rows);
    (0..rows)
        .flat_map(|j| (0..cols).map(move |i| b.corner_mm(i, j, s)))
        .collect()
}

fn nonplanar(s: f64) -> Vec<[f64; 3]> {
    let mut v = board(5, 4, s);
    for (k, p) in board(3, 2, s).iter().enumerate() {
        v.push([p[0] + 0.3 * s, p[1] - 0.2 * s, -(0.4 + 0.15 * k as f64) * s]);
    }
    v
}

/// A pose looking at the artefact from `dist_mm` along a direction up to ~11° off axis, with the
/// artefact tilted by `tilt` (about an axis in its plane) and rolled by `roll`.
fn scene_pose(dist_mm: f64, off_x: f64, off_y: f64, tilt_axis: f64, tilt: f64, roll: f64) -> Pose {
    let axis = Vec3::new(tilt_axis.cos(), tilt_axis.sin(), 0.0);
    let r = exp_so3(&(axis * tilt)) * exp_so3(&(Vec3::z() * roll));
    Pose {
        r,
        t_mm: Vec3::new(off_x * dist_mm, off_y * dist_mm, dist_mm),
    }
}

fn project_all(cam: &Intrinsics, pose: &Pose, pts: &[[f64; 3]]) -> Vec<[f64; 2]> {
    pts.iter()
        .map(|p| {
            let uv = cam.project(&pose.transform(&Vec3::from(*p))).unwrap();
            [uv.x, uv.y]
        })
        .collect()
}

fn assert_same_pose(est: &Pose, truth: &Pose, tol_rel: f64, what: &str) -> Result<(), TestCaseError> {
    let dt = (est.t_mm - truth.t_mm).norm() / truth.t_mm.norm();
    let da = angle_between(&est.r, &truth.r);
    prop_assert!(
        dt < tol_rel && da < tol_rel,
        "{what}: |dt|/|t| = {dt:e}, angle {da:e} rad"
    );
    Ok(())
}

proptest! {
    #![proptest_config(seeded(128))]

    /// Noise-free 6-DOF round trips at 0.3–20 m, tilts to 60°, any roll, planar and not.
    #[test]
    fn six_dof_noise_free_round_trip(
        logd in (300.0f64).ln()..(20000.0f64).ln(), ox in -0.1..0.1f64, oy in -0.1..0.1f64,
        ta in 0.0..6.3f64, tilt in 0.0..(60.0f64).to_radians(), roll in -std::f64::consts::PI..std::f64::consts::PI,
        planar in any::<bool>(), k1 in -0.1..0.05f64,
    ) {
        let d = logd.exp();
        let cam = camera(k1, 0.0, 0.0, 0.0, 0.0);
        // Artefact scaled with distance so it covers a useful part of the image (0.05 d).
        let s = 0.05 * d / 8.0;
        let pts = if planar { board(9, 7, s) } else { nonplanar(s) };
        let pose = scene_pose(d, ox, oy, ta, tilt, roll);
        let pixels = project_all(&cam, &pose, &pts);
        let c = Correspondences::new(&pts, &pixels);
        let r = resect(&cam, &c, Estimator::SixDof, Start::ClosedForm, &ResectOptions::with_sigma(0.05)).map_err(|e| TestCaseError::fail(format!("{e}")))?;
        assert_same_pose(&r.pose, &pose, 1e-9, "6-DOF")?;
    }

    /// Noise-free 4-DOF (exact normal) and soft round trips: tilts to 10°, any roll.
    #[test]
    fn four_dof_and_soft_noise_free_round_trip(
        logd in (300.0f64).ln()..(20000.0f64).ln(), ox in -0.1..0.1f64, oy in -0.1..0.1f64,
        ta in 0.0..6.3f64, tilt in 0.0..(10.0f64).to_radians(), roll in -std::f64::consts::PI..std::f64::consts::PI,
        planar in any::<bool>(), mx in -0.1..0.1f64, my in -0.1..0.1f64,
    ) {
        let d = logd.exp();
        let cam = camera(-0.08, 0.0, 0.0, 0.0, 0.0);
        let s = 0.05 * d / 8.0;
        let pts = if planar { board(9, 7, s) } else { nonplanar(s) };
        let pose = scene_pose(d, ox, oy, ta, tilt, roll);
        let pixels = project_all(&cam, &pose, &pts);
        let c = Correspondences::new(&pts, &pixels);
        // A mirror normal slightly off the board normal, as a real artefact has.
        let m_a = Vec3::new(mx, my, -1.0).normalize();
        let k = MirrorConstraint { normal_artefact: m_a, normal_camera: pose.r * m_a, sigma_tilt_rad: 5e-5 };
        let opts = ResectOptions::with_sigma(0.05);
        let r4 = resect(&cam, &c, Estimator::FourDof(k), Start::ClosedForm, &opts).map_err(|e| TestCaseError::fail(format!("{e}")))?;
        assert_same_pose(&r4.pose, &pose, 1e-9, "4-DOF")?;
        let rs = resect(&cam, &c, Estimator::Soft(k), Start::ClosedForm, &opts).map_err(|e| TestCaseError::fail(format!("{e}")))?;
        assert_same_pose(&rs.pose, &pose, 1e-9, "soft")?;
    }
}

/// Soft fusion tends to the hard 4-DOF solution as the autocollimator's uncertainty vanishes
/// and to the free 6-DOF solution as it grows (noisy data, so the three differ).
#[test]
fn soft_interpolates_between_hard_and_free() {
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};
    let cam = camera(-0.08, 0.0, 0.0, 0.0, 0.0);
    let pts = board(9, 7, 30.0);
    let pose = scene_pose(5000.0, 0.01, -0.02, 0.3, 0.01, 0.5);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let nz = Normal::new(0.0, 0.05).unwrap();
    let pixels: Vec<[f64; 2]> = project_all(&cam, &pose, &pts)
        .iter()
        .map(|p| [p[0] + nz.sample(&mut rng), p[1] + nz.sample(&mut rng)])
        .collect();
    let c = Correspondences::new(&pts, &pixels);
    let m_a = Vec3::new(0.0, 0.0, -1.0);
    let n_c = exp_so3(&Vec3::new(2e-5, -1e-5, 0.0)) * (pose.r * m_a);
    let opts = ResectOptions::with_sigma(0.05);
    let mk = |s: f64| MirrorConstraint {
        normal_artefact: m_a,
        normal_camera: n_c,
        sigma_tilt_rad: s,
    };
    let hard = resect(&cam, &c, Estimator::FourDof(mk(0.0)), Start::ClosedForm, &opts).unwrap();
    let free = resect(&cam, &c, Estimator::SixDof, Start::ClosedForm, &opts).unwrap();
    let gap = angle_between(&hard.pose.r, &free.pose.r);
    assert!(
        gap > 1e-4,
        "hard and free must differ for this test to mean anything ({gap})"
    );
    let mut last = 0.0;
    for s in [1e-9, 1e-7, 1e-5, 1e-3, 1e-1] {
        let soft = resect(&cam, &c, Estimator::Soft(mk(s)), Start::ClosedForm, &opts)
            .unwrap_or_else(|e| panic!("sigma {s}: {e}"));
        let to_hard = angle_between(&soft.pose.r, &hard.pose.r);
        assert!(to_hard >= last - 1e-12, "distance to hard grows with sigma");
        last = to_hard;
        if s <= 1e-7 {
            // The prior's pull shrinks as σ²: at 1e-7 rad the offset is ≪ 1e-9 rad.
            assert!(to_hard < 1e-9 * (s / 1e-7).max(1.0) + 1e-10, "sigma {s}: {to_hard}");
        }
    }
    let soft_loose = resect(&cam, &c, Estimator::Soft(mk(0.1)), Start::ClosedForm, &opts).unwrap();
    assert!(angle_between(&soft_loose.pose.r, &free.pose.r) < 0.01 * gap);
}
