//! `acv measure`'s main job through the library, without a process: the bundled demo measured
//! by `acvision::measure::measure_demo`, checked against `fixtures/measure/demo/truth.json`
//! with the bounds of `tests/measure_cli.rs` (every DOF within its U at k = 2 in both frames,
//! the tilts within 5 of the spot's own statistical σ; see there for why).

use std::path::Path;

use acv_core::conventions::ARCSEC_PER_RAD;
use acv_core::math::{Mat3, Vec3};
use acv_core::pose::Pose;
use acv_core::uncertainty::pose_difference;
use acvision::measure::{ModeArg, measure_demo};
use acvision::report::{STD_KEYS, u_k2};
use serde_json::Value;

mod common;
use common::pose_errors as errors;

/// The truth file read here, not by the library's reader.
fn truth_file() -> (Pose, f64, f64) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/measure/demo/truth.json");
    let t: Value = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    let mut r = Mat3::zeros();
    for i in 0..3 {
        for j in 0..3 {
            r[(i, j)] = t["R"][i][j].as_f64().unwrap();
        }
    }
    let v = |k: usize| t["t_mm"][k].as_f64().unwrap();
    let pose = Pose {
        r,
        t_mm: Vec3::new(v(0), v(1), v(2)),
    };
    (
        pose,
        t["theta_arcsec"].as_f64().unwrap(),
        t["psi_arcsec"].as_f64().unwrap(),
    )
}

#[test]
fn demo_measured_by_the_library_is_within_u() {
    let (o, truth) = measure_demo(ModeArg::FOUR_DOF).expect("the demo measures");
    let (t_pose, theta, psi) = truth_file();
    assert_eq!(truth.pose, t_pose, "the library reads the truth file as written");
    let m = &o.m;
    assert_eq!(m.board.count, 54);
    let cov = m.covariance();
    let (ua, ub) = (u_k2(&cov.frame_a), u_k2(&cov.frame_b));
    let (ea, eb) = errors(m.pose(), &t_pose);
    let d = pose_difference(m.pose(), &t_pose);
    let (da, db) = (d.frame_a, d.frame_b);
    for k in 0..6 {
        assert!(
            ea[k].abs() <= ua[k],
            "frame A {}: error {} > U {}",
            STD_KEYS[k],
            ea[k],
            ua[k]
        );
        assert!(
            eb[k].abs() <= ub[k],
            "frame B {}: error {} > U {}",
            STD_KEYS[k],
            eb[k],
            ub[k]
        );
        assert!(
            (da[k] - ea[k]).abs() <= 1e-6 * (1.0 + ea[k].abs()),
            "diff_a {}",
            STD_KEYS[k]
        );
        assert!(
            (db[k] - eb[k]).abs() <= 1e-6 * (1.0 + eb[k].abs()),
            "diff_b {}",
            STD_KEYS[k]
        );
    }
    let dth = m.tilts.theta_rad * ARCSEC_PER_RAD - theta;
    let dps = m.tilts.psi_rad * ARCSEC_PER_RAD - psi;
    let (st, sp) = (
        m.tilts.sigma_theta_rad * ARCSEC_PER_RAD,
        m.tilts.sigma_psi_rad * ARCSEC_PER_RAD,
    );
    assert!(
        dth.abs() <= 5.0 * st && dps.abs() <= 5.0 * sp,
        "tilts {dth}, {dps} vs sigma {st}, {sp}"
    );
}

/// The GUM budget of every calibration component against a brute-force Monte Carlo over that
/// component alone: the demo measured once, then `M` trials each drawing the component's
/// parameters from its covariance (drawn here, by an eigen factor of the covariance itself, not
/// by the budget's sources) and re-solving the measurement's estimator on the same corners
/// ([`acvision::budget::solve`], which is checked first to be the estimator that made the
/// measurement: it reproduces the measured pose, and a full re-measurement with a moved focal
/// length). The sample standard deviation of `M` normal draws has a relative standard error of
/// `1 / √(2 (M − 1))` (2.2 % for M = 1000); the tolerance is 4.5 of those (a false failure
/// over the 180 comparisons below, three modes, has probability about 1e-3 before seeding;
/// seeded, the outcome is fixed). First-order error of the budget is far below that at these sigmas (0.05 % focal).
#[test]
fn gum_budget_agrees_with_monte_carlo_per_component() {
    for mode in acv_core::resection::Mode::ALL {
        budget_against_monte_carlo(mode);
    }
}

/// [`gum_budget_agrees_with_monte_carlo_per_component`] in one mode (6-DOF: the channel and the
/// mirror normal do not enter, and the Monte Carlo must see no effect of them either).
fn budget_against_monte_carlo(mode: acv_core::resection::Mode) {
    use acv_core::math::Vec3;
    use acv_core::nalgebra::SMatrix;
    use acv_core::rotation::exp_so3;
    use acvision::budget::{Calibration, Component, solve};
    use acvision::config::SystemConfig;
    use acvision::measure::{measure, observation};
    use rand::SeedableRng;
    use rand_distr::{Distribution, StandardNormal};

    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let cfg = SystemConfig::load(&root.join("fixtures/measure/demo/system.toml")).unwrap();
    let (ac, pg) = (
        root.join("fixtures/frames/spot-5m-full.png"),
        root.join("fixtures/frames/board-5m-full.png"),
    );
    let o = measure(&cfg, mode, &ac, &pg).expect("the demo measures");
    let b = &o.budget;
    for c in Component::ALL {
        assert!(b.component(c).is_some(), "the demo configures {}", c.key());
    }
    let obs = observation(&o.m, &o.corners, &o.status);
    let nominal = Calibration::of(&cfg);

    // The re-solve is the measurement's estimator: it reproduces the measured pose, and moving
    // fx by 3 sigma gives the pose a full re-measurement (detection, screening, fit) gives.
    let again = solve(&obs, &nominal, &cfg.autocollimator).unwrap();
    let d = pose_difference(&again, o.m.pose());
    for k in 0..6 {
        assert!(
            d.frame_a[k].abs() < 1e-6,
            "nominal re-solve {}: {}",
            STD_KEYS[k],
            d.frame_a[k]
        );
    }
    let cov = cfg.camera_covariance.unwrap();
    let mut moved = cfg.clone();
    moved.camera.intrinsics.fx += 3.0 * cov[0][0].sqrt();
    let full = measure(&moved, mode, &ac, &pg).unwrap();
    let mut cal = nominal.clone();
    cal.intrinsics.fx = moved.camera.intrinsics.fx;
    let re = solve(&obs, &cal, &cfg.autocollimator).unwrap();
    let d = pose_difference(&re, full.m.pose());
    let moved_by = pose_difference(&re, o.m.pose());
    assert!(
        moved_by.frame_a[2].abs() > 1000.0,
        "3 sigma of fx moves tz by mm: {}",
        moved_by.frame_a[2]
    );
    // Agreement within 5 % of the statistical standard uncertainty per DOF: the two solves
    // start from different poses (closed form / the measured pose) and stop at the LM's
    // convergence tests, which leave differences far below the noise (0.03 µm of tz in 6-DOF,
    // against a 7.5 mm move); a re-solve that were another estimator would differ by its bias.
    let u_stat = acvision::report::std6(&o.budget.component(Component::Statistical).unwrap().frame_a);
    eprintln!("{mode}: re-solve vs re-measure {:?} (u_stat {u_stat:?})", d.frame_a);
    for k in 0..6 {
        assert!(
            d.frame_a[k].abs() < 0.05 * u_stat[k],
            "re-solve vs re-measure {}: {}",
            STD_KEYS[k],
            d.frame_a[k]
        );
    }

    const M: usize = 1000;
    let tol = 4.5 / (2.0 * (M as f64 - 1.0)).sqrt();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1212);
    let mut n = move || -> f64 { StandardNormal.sample(&mut rng) };
    let au = cfg.autocollimator_uncertainty.clone().unwrap();
    let art = cfg.artefact_uncertainty.clone().unwrap();
    // The camera covariance's own square root (eigen factor of Σ, not of its correlation).
    let sig = SMatrix::<f64, 9, 9>::from_fn(|i, j| cov[i][j]);
    let e = acv_core::nalgebra::SymmetricEigen::new(sig);
    let root9 = e.eigenvectors * SMatrix::<f64, 9, 9>::from_diagonal(&e.eigenvalues.map(|l| l.max(0.0).sqrt()));
    let normal = cfg.mirror_normal_artefact;
    let t1 = normal.cross(&Vec3::x()).normalize();
    let t2 = normal.cross(&t1);
    let arc = ARCSEC_PER_RAD;
    for c in &Component::ALL[1..] {
        let mut draws: Vec<([f64; 6], [f64; 6])> = Vec::with_capacity(M);
        for _ in 0..M {
            let mut cal = nominal.clone();
            match c {
                Component::CameraIntrinsics => {
                    let xi = acv_core::nalgebra::SVector::<f64, 9>::from_fn(|_, _| n());
                    let dp = root9 * xi;
                    let k = &mut cal.intrinsics;
                    k.fx += dp[0];
                    k.fy += dp[1];
                    k.cx += dp[2];
                    k.cy += dp[3];
                    k.k1 += dp[4];
                    k.k2 += dp[5];
                    k.p1 += dp[6];
                    k.p2 += dp[7];
                    k.k3 += dp[8];
                }
                Component::AutocollimatorCalibration => {
                    let a = &mut cal.autocollimator;
                    a.focal_px += au.focal_px.unwrap() * n();
                    let z = au.zero_px.unwrap();
                    a.zero_px.x += z[0] * n();
                    a.zero_px.y += z[1] * n();
                    let roll = au.roll_arcsec.unwrap() / arc * n();
                    a.boresight *= exp_so3(&Vec3::new(0.0, 0.0, roll));
                    a.coupling[(0, 1)] += au.coupling.unwrap() * n();
                    a.coupling[(1, 0)] += au.coupling.unwrap() * n();
                }
                Component::MirrorNormal => {
                    let s = art.mirror_normal_sigma_arcsec.unwrap() / arc;
                    let w = t1 * (s * n()) + t2 * (s * n());
                    cal.mirror_normal_artefact = exp_so3(&w) * normal;
                }
                Component::ArtefactPoints => {
                    let s = art.points_sigma_um.unwrap() / 1000.0;
                    for p in &mut cal.points_mm {
                        for v in p.iter_mut() {
                            *v += s * n();
                        }
                    }
                }
                Component::SquareScale => {
                    let f = 1.0 + art.square_scale_rel_sigma.unwrap() * n();
                    for p in &mut cal.points_mm {
                        for v in p.iter_mut() {
                            *v *= f;
                        }
                    }
                }
                Component::Boresight => {
                    let b = au.boresight_sigma_arcsec.unwrap();
                    let beta = acv_core::rotation::log_so3(&cal.autocollimator.boresight);
                    let d = Vec3::new(b[0] * n(), b[1] * n(), b[2] * n()) / arc;
                    cal.autocollimator.boresight = exp_so3(&(beta + d));
                }
                Component::Statistical => unreachable!(),
            }
            let p = solve(&obs, &cal, &cfg.autocollimator).unwrap();
            let d = pose_difference(&p, &again);
            draws.push((d.frame_a, d.frame_b));
        }
        let gum = b.component(*c).unwrap();
        let ug = [
            acvision::report::std6(&gum.frame_a),
            acvision::report::std6(&gum.frame_b),
        ];
        let mut worst = 0.0f64;
        for (f, u) in ug.iter().enumerate() {
            for k in 0..6 {
                let x: Vec<f64> = draws.iter().map(|d| if f == 0 { d.0[k] } else { d.1[k] }).collect();
                let mean = x.iter().sum::<f64>() / M as f64;
                let s = (x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (M as f64 - 1.0)).sqrt();
                if u[k] < 1e-4 {
                    // No first-order effect: the Monte Carlo sees none either.
                    assert!(
                        s < 1e-3,
                        "{} frame {f} {}: MC {s} with GUM {}",
                        c.key(),
                        STD_KEYS[k],
                        u[k]
                    );
                    continue;
                }
                worst = worst.max((s / u[k] - 1.0).abs());
                assert!(
                    (s / u[k] - 1.0).abs() <= tol,
                    "{mode} {} frame {} {}: MC std {s} vs GUM {} (ratio {}, tolerance {tol})",
                    c.key(),
                    ["a", "b"][f],
                    STD_KEYS[k],
                    u[k],
                    s / u[k]
                );
            }
        }
        eprintln!(
            "{mode}: {}: worst |MC / GUM - 1| = {worst:.4} (tolerance {tol:.4})",
            c.key()
        );
    }
}

/// `[artefact.uncertainty]` is parsed and validated with typed errors naming the key.
#[test]
fn artefact_uncertainty_is_validated() {
    use acvision::config::SystemConfig;
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/measure/demo");
    let demo = std::fs::read_to_string(root.join("system.toml")).unwrap();
    let cfg = SystemConfig::from_toml(&demo, &root).unwrap();
    let a = cfg.artefact_uncertainty.expect("the demo has [artefact.uncertainty]");
    assert_eq!(a.points_sigma_um, Some(2.0));
    assert_eq!(a.mirror_normal_sigma_arcsec, Some(1.0));
    assert_eq!(a.square_scale_rel_sigma, Some(1e-5));
    let with = |line: &str, by: &str| demo.replace(line, by);
    for (line, by, want) in [
        (
            "points_sigma_um = 2.0",
            "points_sigma_um = -1.0",
            "Definition: artefact.uncertainty.points_sigma_um must be >= 0",
        ),
        (
            "points_sigma_um = 2.0",
            "points_sigma_um = nan",
            "NonFinite: artefact.uncertainty.points_sigma_um",
        ),
        (
            "points_sigma_um = 2.0",
            "points_sigma_um = 2e4",
            "Range: artefact.uncertainty.points_sigma_um = 20000",
        ),
        (
            "mirror_normal_sigma_arcsec = 1.0",
            "mirror_normal_sigma_arcsec = 1e5",
            "Range: artefact.uncertainty.mirror_normal_sigma_arcsec",
        ),
        (
            "square_scale_rel_sigma = 0.00001",
            "square_scale_rel_sigma = 0.5",
            "Range: artefact.uncertainty.square_scale_rel_sigma",
        ),
        (
            "points_sigma_um = 2.0",
            "points_sigma_mm = 2.0",
            "unknown field `points_sigma_mm`",
        ),
        (
            "roll_arcsec = 30.0",
            "roll_arcsec = -3.0",
            "autocollimator.uncertainty.roll_arcsec must be >= 0",
        ),
        (
            "coupling = 0.0001",
            "coupling = 0.5",
            "Range: autocollimator.uncertainty.coupling",
        ),
        (
            "boresight_sigma_arcsec = [1.0, 1.0, 0.0]",
            "boresight_sigma_arcsec = [1.0, -1.0, 0.0]",
            "autocollimator.uncertainty.boresight_sigma_arcsec must be >= 0",
        ),
        (
            "boresight_sigma_arcsec = [1.0, 1.0, 0.0]",
            "boresight_sigma_arcsec = [1.0, inf, 0.0]",
            "NonFinite: autocollimator.uncertainty.boresight_sigma_arcsec",
        ),
        (
            "boresight_sigma_arcsec = [1.0, 1.0, 0.0]",
            "boresight_sigma_arcsec = [1.0, 1.0, 4e4]",
            "Range: autocollimator.uncertainty.boresight_sigma_arcsec",
        ),
        (
            "boresight_sigma_arcsec = [1.0, 1.0, 0.0]",
            "boresight_sigma_arcsec = [1.0, 1.0, 30.0]",
            "Definition: autocollimator.uncertainty: boresight_sigma_arcsec's z and roll_arcsec describe one rotation",
        ),
        (
            "boresight_sigma_arcsec = [1.0, 1.0, 0.0]",
            "boresight_sigma_arcsec = [1.0, 1.0]",
            "invalid length 2, expected an array of length 3",
        ),
    ] {
        let text = with(line, by);
        assert_ne!(text, demo, "{line} is in the demo");
        let e = SystemConfig::from_toml(&text, &root).unwrap_err().to_string();
        assert!(e.contains(want), "{by}: {e}");
    }
}
