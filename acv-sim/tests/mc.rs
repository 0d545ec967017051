//! The Monte Carlo digital twin against answers known independently of it.
//!
//! - The adaptive stopping rule (JCGM 101 §7.9) on a linear model with a Gaussian input, where
//!   `u` and the 95 % interval are exact.
//! - Monte Carlo against the GUM result (law of propagation through the same estimators) in the
//!   linear regime, within 2 % in `u` for every output; with 20 000 trials the Monte Carlo `u`
//!   has a relative standard error of `1/√(2N)` = 0.5 %, so 2 % is a 4σ band.
//! - The GUM result against the core's own analytical covariance, and seeded small runs against
//!   the values that follow from the inputs alone (the 4-DOF tilts are the autocollimator's).
//! - Bit-identical results for 1 and 2 rayon threads; config errors.

use acv_sim::mc::adaptive::{self, AdaptiveOptions, K_P95_NORMAL, numerical_tolerance, stability};
use acv_sim::mc::config::{SimConfig, Start};
use acv_sim::mc::gum::gum;
use acv_sim::mc::inputs::{Group, Model};
use acv_sim::mc::{McError, output_index};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

mod common;
use common::{fixture, run};

/// Linear model `y_k = a_k x`, `x ~ N(0, 1)`: `u_k = |a_k|`, interval `±1.96 |a_k|`, mean 0.
/// The procedure must stop at the first block where its rule holds (checked by re-evaluating
/// the rule on every shorter prefix), and the results must then be within the tolerance: the
/// rule makes the standard deviation of each estimate at most δ/2, so each lies within 2δ (4σ)
/// of the exact value.
#[test]
fn adaptive_rule_on_a_linear_gaussian_model() {
    let a = [1.0, 37.0, 0.0042];
    let block = 10_000;
    let opts = AdaptiveOptions {
        n_dig: 2,
        block_trials: block,
        max_trials: 5_000_000,
        fixed_trials: None,
    };
    let draw = |start: usize, len: usize| -> Vec<Vec<f64>> {
        let x: Vec<f64> = (start..start + len)
            .map(|i| {
                let mut r = ChaCha8Rng::seed_from_u64(7);
                r.set_stream(i as u64);
                StandardNormal.sample(&mut r)
            })
            .collect();
        a.iter().map(|ak| x.iter().map(|xi| ak * xi).collect()).collect()
    };
    let out = adaptive::run(a.len(), &opts, draw);
    assert!(out.stabilised, "did not stabilise within {} trials", out.trials);
    assert_eq!(out.trials, out.blocks * block);
    // Quantile estimates dominate: s ≈ 0.0267 u / √h must reach δ/2 = u / (4 c) for the largest
    // c = 42 here, so the run needs about (0.0267 · 4 · 42)² = 20 blocks; it cannot stop early.
    assert!(out.blocks >= 8, "stopped after only {} blocks", out.blocks);
    let u_prefix = |h: usize| -> Vec<f64> {
        out.values
            .iter()
            .map(|v| adaptive::mean_std(&v[..h * block].iter().map(|x| *x as f64).collect::<Vec<_>>()).1)
            .collect()
    };
    for h in 2..out.blocks {
        let st = stability(&out.block_summaries[..h], &u_prefix(h), 2);
        assert!(!st.iter().all(|s| s.stable()), "rule already held after {h} blocks");
    }
    let st = stability(&out.block_summaries, &u_prefix(out.blocks), 2);
    assert!(st.iter().all(|s| s.stable()));
    let all: Vec<Vec<f64>> = out
        .values
        .iter()
        .map(|v| v.iter().map(|x| *x as f64).collect())
        .collect();
    let s = adaptive::Summary::of(&all);
    for (k, ak) in a.iter().enumerate() {
        let delta = numerical_tolerance(*ak, 2);
        let (u, lo, hi) = (s.u[k], s.low[k], s.high[k]);
        println!(
            "a = {ak}: u {u} low {lo} high {hi} mean {} delta {delta} blocks {}",
            s.mean[k], out.blocks
        );
        assert!((u - ak).abs() <= 2.0 * delta, "u {u} vs {ak}");
        assert!(s.mean[k].abs() <= 2.0 * delta);
        assert!((lo + K_P95_NORMAL * ak).abs() <= 2.0 * delta, "low {lo}");
        assert!((hi - K_P95_NORMAL * ak).abs() <= 2.0 * delta, "high {hi}");
    }
}

/// A fixed run never applies the rule and runs exactly N trials, the last block partial.
#[test]
fn fixed_runs_have_exactly_n_trials() {
    let opts = AdaptiveOptions {
        n_dig: 2,
        block_trials: 1000,
        max_trials: 10_000,
        fixed_trials: Some(2500),
    };
    let out = adaptive::run(1, &opts, |s, n| vec![(s..s + n).map(|i| i as f64).collect()]);
    assert_eq!((out.trials, out.blocks, out.values[0].len()), (2500, 3, 2500));
    assert!(!out.stabilised);
}

/// The paper's scenario with 0.01 px corner noise: small enough that the 6-DOF rotations
/// (about 80 arcsec) leave the estimators linear, so the GUM and the Monte Carlo `u` must agree
/// within 2 % for all 36 outputs (3 solvers × 2 frames × 6 DOF). The GUM result itself must
/// equal the core's analytical covariance (pixel noise and autocollimator) within 1 %: the
/// central differences of the real estimators reproduce its Jacobian algebra.
#[test]
fn monte_carlo_agrees_with_gum_in_the_linear_regime() {
    let mut cfg = fixture("paper-5m.toml");
    cfg.uncertainty.corner_sigma_px = 0.01;
    let model = Model::new(&cfg).unwrap();
    let g = gum(&model, Start::Nominal, &Group::ALL).unwrap();
    let mc = run(&cfg, &Group::ALL, 20_000);
    assert_eq!(mc.converged, 20_000);
    for s in 0..3 {
        for f in 0..2 {
            for d in 0..6 {
                let (um, ug) = (mc.stats[s][f].u[d], g.u(s, f, d));
                let uc = g.core[s][f][d][d].sqrt();
                assert!(
                    (um / ug - 1.0).abs() < 0.02,
                    "solver {s} frame {f} dof {d}: MC {um} GUM {ug}"
                );
                assert!(
                    (ug / uc - 1.0).abs() < 0.01,
                    "solver {s} frame {f} dof {d}: GUM {ug} core {uc}"
                );
                // The budget's groups add up to the total (independent inputs).
                let k = output_index(s, f, d);
                assert!((g.budget_total(k) / ug - 1.0).abs() < 1e-9);
            }
        }
    }
}

/// Seeded run of the paper's scenario (4000 trials, relative standard error of u 1.1 %):
/// the 4-DOF and soft tilts are the autocollimator's, U = 15 arcsec exactly; every other U
/// matches 2 × the core's analytical standard uncertainty within 4.5 % (4σ); the 6-DOF
/// frame-B Tx–Ry and Ty–Rx correlations are −1 and +1 to 1e-3 (the core's covariance gives
/// −0.99998 and +0.99999). The same seed gives the same numbers, another seed other ones.
#[test]
fn seeded_runs_reproduce_known_uncertainties() {
    let cfg = fixture("paper-5m.toml");
    let model = Model::new(&cfg).unwrap();
    let g = gum(&model, Start::Nominal, &Group::ALL).unwrap();
    let n = 4000;
    let mc = run(&cfg, &Group::ALL, n);
    let tol = 4.0 / (2.0 * n as f64).sqrt();
    for s in 1..3 {
        for f in 0..2 {
            for d in 3..5 {
                let u_k2 = mc.stats[s][f].u_k2()[d];
                assert!(
                    (u_k2 / 15.0 - 1.0).abs() < tol,
                    "solver {s} frame {f} tilt {d}: U {u_k2}"
                );
            }
        }
    }
    for s in 0..3 {
        for f in 0..2 {
            for d in 0..6 {
                let core_u_k2 = 2.0 * g.core[s][f][d][d].sqrt();
                let u_k2 = mc.stats[s][f].u_k2()[d];
                // Frame B tz of the 6-DOF fit carries a second-order term 5 m · θ²/2 of its
                // 400-arcsec rotations (+2.3 % in 1.4 M trials): that one is checked at 6 %.
                let t = if s == 0 && f == 1 && d == 2 { 0.06 } else { tol };
                assert!(
                    (u_k2 / core_u_k2 - 1.0).abs() < t,
                    "solver {s} frame {f} dof {d}: U {u_k2} core {core_u_k2}"
                );
            }
        }
    }
    let c = mc.correlation(0, 1);
    assert!((c[0][4] + 1.0).abs() < 1e-3 && (c[1][3] - 1.0).abs() < 1e-3, "{c:?}");
    let again = run(&cfg, &Group::ALL, n);
    assert_eq!(again.outcome.values, mc.outcome.values);
    let mut other = cfg.clone();
    other.mc.seed = 2;
    assert_ne!(run(&other, &Group::ALL, n).outcome.values, mc.outcome.values);
}

/// The per-trial streams make the result independent of the thread count, to the bit.
#[test]
fn results_do_not_depend_on_the_thread_count() {
    let cfg = fixture("paper-5m-intrinsics.toml");
    let go = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| run(&cfg, &Group::ALL, 3000))
    };
    let (a, b) = (go(1), go(2));
    assert_eq!(a.outcome.values, b.outcome.values);
    assert_eq!(a.stats, b.stats);
    assert_eq!(a.cov, b.cov);
}

/// With intrinsic errors the 4-DOF lateral translation in frame A is dominated by the
/// principal point (0.5 px at 5 m is 0.17 mm), which the budget must show, and the
/// one-group-at-a-time Monte Carlo budget must match the GUM one where the model is linear.
#[test]
fn budget_names_the_dominant_input() {
    let cfg = fixture("paper-5m-intrinsics.toml");
    let model = Model::new(&cfg).unwrap();
    let g = gum(&model, Start::Nominal, &Group::ALL).unwrap();
    let k = output_index(1, 0, 0);
    let gi = |grp: Group| Group::ALL.iter().position(|x| *x == grp).unwrap();
    let intr = g.budget[gi(Group::Intrinsics)][k];
    let corners = g.budget[gi(Group::Corners)][k];
    // 0.5 px · 5000 mm / 14492.75 px = 0.1725 mm.
    assert!((intr / 172.5 - 1.0).abs() < 0.02, "intrinsics part {intr} um");
    assert!(intr > 10.0 * corners);
    let only = run(&cfg, &[Group::Intrinsics], 4000);
    let u = only.stats[1][0].u[0];
    assert!((u / intr - 1.0).abs() < 4.0 / (8000f64).sqrt(), "MC {u} vs GUM {intr}");
}

#[test]
fn config_errors_are_typed_and_name_the_key() {
    let base =
        std::fs::read_to_string(format!("{}/../fixtures/sim/paper-5m.toml", env!("CARGO_MANIFEST_DIR"))).unwrap();
    let cases = [
        (
            "corner_sigma_px = 0.05",
            "corner_sigma_px = -0.05",
            "corner_sigma_px: must be >= 0",
        ),
        (
            "corner_sigma_px = 0.05",
            "corner_sigma_px = nan",
            "corner_sigma_px: must be a finite number",
        ),
        (
            "corner_sigma_px = 0.05",
            "corner_sigma_pix = 0.05",
            "unknown field `corner_sigma_pix`",
        ),
        ("fx = 14492.75", "fx = -1.0", "camera.fx: must be > 0"),
        ("n_dig = 2", "n_dig = 0", "mc.n_dig"),
        (
            "t_mm = [0.0, 0.0, 5000.0]",
            "t_mm = [0.0, 0.0, inf]",
            "pose.t_mm: must be a finite number",
        ),
        ("[mc]", "[mcc]", "unknown field `mcc`"),
        ("square_mm = 30.0", "square_mm = \"30\"", "line 18"),
    ];
    for (from, to, want) in cases {
        assert!(base.contains(from));
        let e = SimConfig::from_toml(&base.replacen(from, to, 1)).unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains(want), "{to}: {msg}");
        assert!(!msg.contains('\n'), "multi-line: {msg}");
    }
    // Geometry: a mirror facing away and a board outside the image are refused by the model.
    let mut cfg = fixture("paper-5m.toml");
    cfg.artefact.mirror_normal = [0.0, 0.0, 1.0];
    assert!(matches!(Model::new(&cfg), Err(McError::Invalid(m)) if m.contains("mirror")));
    let mut cfg = fixture("paper-5m.toml");
    cfg.pose.t_mm = [2000.0, 0.0, 5000.0];
    assert!(matches!(Model::new(&cfg), Err(McError::Invalid(m)) if m.contains("outside")));
    assert!(matches!(
        SimConfig::load(std::path::Path::new("/nonexistent/sim.toml")),
        Err(McError::Io(_))
    ));
}

/// The image level on a small camera (800×600, f = 1600 px, the 9×7 board at 1.2 m, 40 px
/// squares): the detected corners lie on the ideal ones within 3× their own reported
/// uncertainty (RMS), every trial converges, and the 4-DOF pose errors stay within 5 standard
/// uncertainties of the core's covariance for the detector's noise (a miss would mean the
/// labelling or the pixel order is wrong, which moves the pose by whole squares).
#[test]
fn image_level_renders_detects_and_solves() {
    let text = r#"
[camera]
width_px = 800
height_px = 600
fx = 1600.0
fy = 1600.0
cx = 399.5
cy = 299.5
k1 = -0.05
[artefact]
cols = 9
rows = 7
square_mm = 30.0
[pose]
t_mm = [10.0, -5.0, 1200.0]
euler_xyz_arcsec = [1800.0, -1200.0, 7200.0]
[uncertainty]
autocollimation_U_k2_arcsec = 15.0
[mc]
level = "image"
trials = 3
budget_trials = 0
"#;
    let cfg = SimConfig::from_toml(text).unwrap();
    let model = Model::new(&cfg).unwrap();
    for t in 0..2 {
        let (px, sigma) = acv_sim::mc::image::detect_corners(&model, &cfg.image, 1, t).expect("board found");
        let rms = (px
            .iter()
            .zip(&model.ideal_px)
            .map(|(a, b)| (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2))
            .sum::<f64>()
            / (2 * px.len()) as f64)
            .sqrt();
        println!("trial {t}: corner RMS error {rms:.5} px, reported sigma {sigma:.5} px");
        assert!(sigma > 0.0 && rms <= 3.0 * sigma, "rms {rms} sigma {sigma}");
    }
    let mc = run(&cfg, &Group::ALL, 3);
    assert_eq!((mc.converged, mc.failures), (3, [0, 0, 0]));
    let (px, sigma) = acv_sim::mc::image::detect_corners(&model, &cfg.image, 1, 0).unwrap();
    let cam = model.cam;
    let c = acv_core::resection::Correspondences::new(&model.points_mm, &px);
    let r = acv_core::resection::resect(
        &cam,
        &c,
        acv_core::resection::Estimator::SixDof,
        acv_core::resection::Start::From(model.pose),
        &acv_core::resection::ResectOptions::with_sigma(sigma),
    )
    .unwrap();
    let cov = acv_sim::mc::gum::to_report_units(&r.covariance.frame_a);
    let e = acv_sim::mc::trial::pose_errors(&r.pose, &model.pose);
    for d in 0..6 {
        assert!(
            e[d].abs() < 5.0 * cov[d][d].sqrt(),
            "dof {d}: error {} u {}",
            e[d],
            cov[d][d].sqrt()
        );
        // The Monte Carlo's own 6-DOF outputs of the three trials, against the same bound.
        for t in 0..3 {
            let y = mc.outcome.values[output_index(0, 0, d)][t] as f64;
            assert!(y.abs() < 5.0 * cov[d][d].sqrt(), "trial {t} dof {d}: error {y}");
        }
    }
}

/// The mirror-normal calibration and the artefact points (CMM, the paper's U = 3 µm): a mirror
/// normal known to 10 arcsec per tilt adds in quadrature to the autocollimator's 7.5 arcsec in
/// the 4-DOF tilts, `u = √(7.5² + 10²) = 12.5` arcsec (the constraint fixes `R m_a` to the
/// measured normal, so an error in `m_a` is an error in `R`); the GUM result says so too, and
/// the Monte Carlo agrees within 4σ (4000 trials). The point calibration shows up in the budget.
#[test]
fn mirror_and_artefact_calibration_propagate() {
    let mut cfg = fixture("paper-5m.toml");
    cfg.uncertainty.mirror_normal_sigma_arcsec = 10.0;
    cfg.uncertainty.point_u_k2_um = 3.0;
    let model = Model::new(&cfg).unwrap();
    let g = gum(&model, Start::Nominal, &Group::ALL).unwrap();
    let mc = run(&cfg, &Group::ALL, 4000);
    let tol = 4.0 / (8000f64).sqrt();
    let gi = |grp: Group| Group::ALL.iter().position(|x| *x == grp).unwrap();
    for s in 1..3 {
        for d in 3..5 {
            let ug = g.u(s, 0, d);
            assert!((ug / 12.5 - 1.0).abs() < 0.01, "solver {s} dof {d}: GUM {ug}");
            let um = mc.stats[s][0].u[d];
            assert!((um / 12.5 - 1.0).abs() < tol, "solver {s} dof {d}: MC {um}");
            assert!((g.budget[gi(Group::Mirror)][output_index(s, 0, d)] / 10.0 - 1.0).abs() < 0.01);
        }
    }
    // 1.5 µm per coordinate on 63 points moves the 5 m depth by a scale error of about
    // 1.5 µm / 104 mm (RMS radius) / √63 · 5000 mm ≈ 9 µm: present, well below the corners' 111 µm.
    let art = g.budget[gi(Group::Artefact)][output_index(1, 0, 2)];
    assert!(art > 3.0 && art < 20.0, "artefact part of 4-DOF tz: {art} um");
}
