//! Relative transforms and the weighted rigid fit: the analytic Jacobians against central
//! differences (property tests), the propagated covariances against seeded Monte Carlo, exact
//! recovery without noise, and every typed error.
//!
//! Monte Carlo bounds: with `N` independent samples the relative standard error of a sample
//! variance is `√(2/N)`; each variance must lie within 5 of those of its prediction (a correct
//! propagation fails with probability ~1e-6 per entry), plus the non-linearity, which at the
//! sizes used (≤ 0.2 mm, ≤ 20 arcsec) is below 1e-3 relative.

use acv_core::math::{Mat3, Vec3};
use acv_core::pose::Pose;
use acv_core::relative::*;
use acv_core::rotation::{euler_xyz, exp_so3, from_euler_xyz, log_so3};
use acv_core::uncertainty::Cov6;
use nalgebra::SVector;
use proptest::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

fn seeded(cases: u32) -> ProptestConfig {
    ProptestConfig {
        cases,
        rng_seed: proptest::test_runner::RngSeed::Fixed(0xAC51_0005),
        failure_persistence: None,
        ..ProptestConfig::default()
    }
}

fn arb_pose() -> impl Strategy<Value = Pose> {
    (
        prop::array::uniform3(-1.2..1.2f64),
        prop::array::uniform3(-500.0..500.0f64),
        2000.0..6000.0f64,
    )
        .prop_map(|(w, t, z)| Pose::from_rotation_vector(&Vec3::from(w), &Vec3::new(t[0], t[1], z)))
}

/// The left perturbation `(dt, δ)` that takes `a` to `b`.
fn delta(a: &Pose, b: &Pose) -> SVector<f64, 6> {
    let d = log_so3(&(b.r * a.r.transpose()));
    let t = b.t_mm - a.t_mm;
    SVector::<f64, 6>::from_column_slice(&[t.x, t.y, t.z, d.x, d.y, d.z])
}

fn perturb(p: &Pose, e: &SVector<f64, 6>) -> Pose {
    p.perturbed(&Vec3::new(e[0], e[1], e[2]), &Vec3::new(e[3], e[4], e[5]))
}

fn rel(p0: &Pose, pk: &Pose) -> Pose {
    relative_pose(p0, &Cov6::zeros(), pk, &Cov6::zeros()).unwrap().pose
}

proptest! {
    #![proptest_config(seeded(200))]

    /// Both Jacobians of `D = P0⁻¹ ∘ Pk`, column by column, against central differences.
    #[test]
    fn relative_jacobians_match_central_differences(p0 in arb_pose(), pk in arb_pose()) {
        let (j0, jk) = relative_jacobians(&p0, &pk);
        let d = rel(&p0, &pk);
        for (which, j) in [(0, j0), (1, jk)] {
            for c in 0..6 {
                let h = if c < 3 { 1e-4 } else { 1e-7 };
                let mut e = SVector::<f64, 6>::zeros();
                e[c] = h;
                let f = |s: f64| {
                    let e = e * s;
                    let dd = if which == 0 { rel(&perturb(&p0, &e), &pk) } else { rel(&p0, &perturb(&pk, &e)) };
                    delta(&d, &dd)
                };
                let num = (f(1.0) - f(-1.0)) / (2.0 * h);
                for r in 0..6 {
                    // Rows: mm per unit and rad per unit; the translation rows of δ columns scale
                    // with the 5 m lever arm.
                    let scale = if c >= 3 && r < 3 { 1e4 } else { 1.0 };
                    prop_assert!((j[(r, c)] - num[r]).abs() <= 1e-6 * scale,
                        "J{which}[{r},{c}] = {} vs {}", j[(r, c)], num[r]);
                }
            }
        }
    }

    /// The Euler-angle Jacobian against central differences, away from the gimbal lock.
    #[test]
    fn euler_jacobian_matches_central_differences(
        rx in -3.0..3.0f64, ry in -1.4..1.4f64, rz in -3.0..3.0f64
    ) {
        let r = from_euler_xyz(rx, ry, rz);
        let j = euler_jacobian(&r).unwrap();
        for c in 0..3 {
            let h = 1e-7;
            let mut d = Vec3::zeros();
            d[c] = h;
            let a = euler_xyz(&(exp_so3(&d) * r));
            let b = euler_xyz(&(exp_so3(&(-d)) * r));
            let wrap = |x: f64| (x + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI) - std::f64::consts::PI;
            let num = [wrap(a.0 - b.0) / (2.0 * h), wrap(a.1 - b.1) / (2.0 * h), wrap(a.2 - b.2) / (2.0 * h)];
            for k in 0..3 {
                let scale = 1.0 / libm::cos(ry).abs();
                prop_assert!((j[(k, c)] - num[k]).abs() <= 1e-6 * scale, "[{k},{c}] {} vs {}", j[(k, c)], num[k]);
            }
        }
    }

    /// The rigid fit recovers any pose exactly from noise-free nests, also with unequal weights.
    #[test]
    fn rigid_fit_is_exact_without_noise(p in arb_pose(), s in prop::array::uniform4(0.005..0.05f64)) {
        let x = nests();
        let y: Vec<[f64; 3]> = x.iter().map(|a| { let v = p.transform(&Vec3::from(*a)); [v.x, v.y, v.z] }).collect();
        let f = fit_rigid(&x, &y, &s).unwrap();
        prop_assert!((f.pose.r - p.r).amax() < 1e-12);
        prop_assert!((f.pose.t_mm - p.t_mm).amax() < 1e-9);
        prop_assert!(f.chi2 < 1e-12 && f.rms_mm < 1e-9);
    }
}

/// Four nests on the artefact plate, one of them off the plane (mm).
fn nests() -> Vec<[f64; 3]> {
    vec![
        [-170.0, -120.0, -12.7],
        [170.0, -120.0, -12.7],
        [150.0, 130.0, -12.7],
        [-160.0, 110.0, 25.0],
    ]
}

fn normal6(rng: &mut ChaCha8Rng) -> SVector<f64, 6> {
    SVector::<f64, 6>::from_fn(|_, _| StandardNormal.sample(rng))
}

/// A symmetric positive-definite covariance with correlations: `L Lᵀ` of a random lower
/// triangle, scaled to `sd` per entry.
fn random_cov(rng: &mut ChaCha8Rng, sd: [f64; 6]) -> Cov6 {
    let mut l = Cov6::zeros();
    for i in 0..6 {
        for j in 0..=i {
            let x: f64 = StandardNormal.sample(rng);
            l[(i, j)] = if i == j { 1.0 + 0.3 * x.abs() } else { 0.4 * x };
        }
    }
    let c = l * l.transpose();
    let d = Cov6::from_fn(|i, j| if i == j { sd[i] / c[(i, i)].sqrt() } else { 0.0 });
    d * c * d
}

fn check_variances(what: &str, samples: &[SVector<f64, 6>], predicted: &Cov6) {
    let n = samples.len() as f64;
    let mean: SVector<f64, 6> = samples.iter().sum::<SVector<f64, 6>>() / n;
    let mut c = Cov6::zeros();
    for s in samples {
        let d = s - mean;
        c += d * d.transpose();
    }
    c /= n - 1.0;
    let se = (2.0 / n).sqrt();
    for i in 0..6 {
        let ratio = c[(i, i)] / predicted[(i, i)];
        println!("{what}[{i}]: MC/predicted variance = {ratio:.4}");
        assert!((ratio - 1.0).abs() < 5.0 * se + 1e-3, "{what}[{i}]: ratio {ratio}");
    }
    // Correlations (where the prediction has a real one): within 5 standard errors
    // (1 − ρ²)/√N of the prediction.
    for i in 0..6 {
        for j in 0..i {
            let rp = predicted[(i, j)] / (predicted[(i, i)] * predicted[(j, j)]).sqrt();
            let rm = c[(i, j)] / (c[(i, i)] * c[(j, j)]).sqrt();
            assert!(
                (rm - rp).abs() < 5.0 * (1.0 - rp * rp).max(0.05) / n.sqrt() + 1e-3,
                "{what}[{i},{j}]: MC rho {rm} vs {rp}"
            );
        }
    }
}

#[test]
fn relative_covariance_matches_monte_carlo() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let p0 = Pose::from_rotation_vector(&Vec3::new(0.02, -0.03, 0.035), &Vec3::new(12.0, -8.0, 5000.0));
    // Position k turned by about 45° so that the Euler Jacobian is far from the identity.
    let pk = Pose::from_rotation_vector(&Vec3::new(0.3, -0.5, 0.6), &Vec3::new(-2.0, -7.0, 5004.0));
    // Sizes of a 4-DOF measurement at 5 m: ~2 µm lateral, 0.11 mm depth, 7.5 arcsec tilts, 4.6 roll.
    let arc = 1.0 / acv_core::conventions::ARCSEC_PER_RAD;
    let c0 = random_cov(&mut rng, [0.01, 0.012, 0.11, 7.5 * arc, 7.5 * arc, 4.6 * arc]);
    let ck = random_cov(&mut rng, [0.02, 0.01, 0.15, 9.0 * arc, 6.0 * arc, 5.0 * arc]);
    let r = relative_pose(&p0, &c0, &pk, &ck).unwrap();
    let rep = r.report().unwrap();
    let (l0, lk) = (c0.cholesky().unwrap().l(), ck.cholesky().unwrap().l());
    let n = 20_000;
    let mut s_pert = Vec::with_capacity(n);
    let mut s_rep = Vec::with_capacity(n);
    for _ in 0..n {
        let a = perturb(&p0, &(l0 * normal6(&mut rng)));
        let b = perturb(&pk, &(lk * normal6(&mut rng)));
        let d = rel(&a, &b);
        s_pert.push(delta(&r.pose, &d));
        let (rx, ry, rz) = euler_xyz(&d.r);
        s_rep.push(SVector::<f64, 6>::from_column_slice(&[
            d.t_mm.x, d.t_mm.y, d.t_mm.z, rx, ry, rz,
        ]));
    }
    check_variances("relative (dt, δ)", &s_pert, &r.cov);
    check_variances("relative (t, euler)", &s_rep, &rep.cov);
    // The report's values are D's.
    let (rx, ry, rz) = euler_xyz(&r.pose.r);
    assert_eq!(rep.euler_rad, [rx, ry, rz]);
    assert_eq!(rep.t_mm, [r.pose.t_mm.x, r.pose.t_mm.y, r.pose.t_mm.z]);
    // D = P0⁻¹ Pk by its definition.
    assert!((r.pose.r - p0.r.transpose() * pk.r).amax() < 1e-15);
    assert!((r.pose.t_mm - p0.r.transpose() * (pk.t_mm - p0.t_mm)).amax() < 1e-12);
}

#[test]
fn rigid_fit_covariance_matches_monte_carlo() {
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    // The tracker about 1 m from the artefact, turned.
    let truth = Pose::from_rotation_vector(&Vec3::new(0.3, -1.1, 0.4), &Vec3::new(200.0, -150.0, 1000.0));
    let x = nests();
    let sigma = [0.015, 0.015, 0.02, 0.01];
    let n = 20_000;
    let mut samples = Vec::with_capacity(n);
    let mut chi2 = 0.0;
    let mut first_cov = None;
    for _ in 0..n {
        let y: Vec<[f64; 3]> = x
            .iter()
            .zip(&sigma)
            .map(|(a, s)| {
                let v = truth.transform(&Vec3::from(*a));
                let e = |rng: &mut ChaCha8Rng| -> f64 { StandardNormal.sample(rng) };
                [v.x + s * e(&mut rng), v.y + s * e(&mut rng), v.z + s * e(&mut rng)]
            })
            .collect();
        let f = fit_rigid(&x, &y, &sigma).unwrap();
        chi2 += f.chi2;
        // The covariance depends on the pose only through R x_i: the same for every trial to
        // first order.
        first_cov.get_or_insert(f.cov);
        samples.push(delta(&truth, &f.pose));
    }
    // The covariance at the true pose.
    let y: Vec<[f64; 3]> = x
        .iter()
        .map(|a| {
            let v = truth.transform(&Vec3::from(*a));
            [v.x, v.y, v.z]
        })
        .collect();
    let at_truth = fit_rigid(&x, &y, &sigma).unwrap().cov;
    assert!((first_cov.unwrap() - at_truth).amax() < 1e-3 * at_truth.amax());
    check_variances("rigid fit", &samples, &at_truth);
    // Mean χ² = 3N − 6 = 6 degrees of freedom, standard error √(2·6/n).
    let mean = chi2 / n as f64;
    println!("rigid fit mean chi2 = {mean:.4} (expected 6)");
    assert!((mean - 6.0).abs() < 5.0 * (12.0 / n as f64).sqrt(), "{mean}");
}

#[test]
fn typed_errors() {
    let x = nests();
    let s = [0.01; 4];
    assert_eq!(fit_rigid(&x[..2], &x[..2], &s[..2]), Err(RelativeError::TooFewPoints));
    assert_eq!(fit_rigid(&x, &x[..3], &s), Err(RelativeError::LengthMismatch));
    assert_eq!(
        fit_rigid(&x, &x, &[0.01, 0.0, 0.01, 0.01]),
        Err(RelativeError::InvalidSigma)
    );
    assert_eq!(
        fit_rigid(&x, &x, &[0.01, f64::NAN, 0.01, 0.01]),
        Err(RelativeError::InvalidSigma)
    );
    let mut bad = x.clone();
    bad[1][2] = f64::INFINITY;
    assert_eq!(fit_rigid(&bad, &x, &s), Err(RelativeError::NonFinite));
    let line: Vec<[f64; 3]> = (0..4).map(|k| [k as f64 * 10.0, k as f64 * 5.0, 1.0]).collect();
    assert_eq!(fit_rigid(&line, &line, &s), Err(RelativeError::Degenerate));
    let same = vec![[1.0, 2.0, 3.0]; 4];
    assert_eq!(fit_rigid(&same, &same, &s), Err(RelativeError::Degenerate));
    assert_eq!(spread_rank(&line), 1);
    assert_eq!(spread_rank(&same), 0);
    assert_eq!(spread_rank(&x[..3]), 2);
    assert_eq!(spread_rank(&x), 3);
    // A reflected point set is fitted by the best rotation, never by a reflection.
    let mirrored: Vec<[f64; 3]> = x.iter().map(|p| [p[0], p[1], -p[2]]).collect();
    let f = fit_rigid(&x, &mirrored, &s).unwrap();
    assert!((f.pose.r.determinant() - 1.0).abs() < 1e-12);
    assert!(f.rms_mm > 1.0);

    let p = Pose::identity();
    let mut c = Cov6::zeros();
    c[(2, 2)] = f64::NAN;
    assert_eq!(relative_pose(&p, &c, &p, &Cov6::zeros()), Err(RelativeError::NonFinite));
    let lock = Relative {
        pose: Pose {
            r: from_euler_xyz(0.1, std::f64::consts::FRAC_PI_2, 0.2),
            t_mm: Vec3::zeros(),
        },
        cov: Cov6::identity(),
    };
    assert_eq!(lock.report(), Err(RelativeError::GimbalLock));
    assert_eq!(euler_jacobian(&Mat3::identity()).unwrap(), Mat3::identity());
}
