//! `acv simulate` draws `[autocollimator.uncertainty] covariance` (issue 12 §4): the twin's
//! Monte Carlo and its GUM of the channel's calibration agree with `acv measure`'s budget
//! component `autocollimator_calibration` from the same `system.toml`, and a diagonal
//! covariance gives what the independent standard uncertainties give.
//!
//! The instrument is the paper's (`fixtures/sim/paper-5m.system.toml`); the budget is evaluated
//! on the twin's ideal corners and spot (as `measure_vs_simulate`'s channel test), so the two
//! first-order propagations run through the same estimators at the same point.
//!
//! Tolerances: the twin's GUM and the measurement's budget are two central differences through
//! the same estimators with the same columns of the covariance's square root, up to the sign of
//! the step (the twin moves the true channel, the budget the believed one): 1 % per DOF, as in
//! `measure_vs_simulate`. The Monte Carlo standard deviation of `M` trials has a relative
//! standard error of `1/√(2(M − 1))` (1.6 % at `M = 2000`); it must agree within 4 such errors
//! plus the 1 % of the first-order comparison.

mod common;
use common::covariance_rows as rows;

use std::path::Path;

use acv_sim::mc::config::{SimConfig, Start};
use acv_sim::mc::gum::gum;
use acv_sim::mc::inputs::{Group, Model};
use acv_sim::mc::output_index;
use acv_sim::mc::trial::{Scratch, point_trial};
use acvision::budget::Component;
use acvision::config::{SystemConfig, SystemFile};
use acvision::report::std6;

const ANCHOR: &str = "sigma_arcsec = 7.5       # per tilt, standard: the paper's U(k = 2) = 15 arcsec";

fn base() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/sim")
}

fn with_uncertainty(section: &str) -> String {
    let text = std::fs::read_to_string(base().join("paper-5m.system.toml")).unwrap();
    assert!(text.contains(ANCHOR), "the fixture's [autocollimator] changed");
    text.replace(
        ANCHOR,
        &format!("sigma_arcsec = 7.5\n\n[autocollimator.uncertainty]\n{section}"),
    )
}

/// A covariance from standard uncertainties and correlations `(a, b, r)`.
fn cov(sd: [f64; 6], corr: &[(usize, usize, f64)]) -> [[f64; 6]; 6] {
    let mut c: [[f64; 6]; 6] =
        std::array::from_fn(|a| std::array::from_fn(|b| if a == b { sd[a] * sd[a] } else { 0.0 }));
    for &(a, b, r) in corr {
        c[a][b] = r * sd[a] * sd[b];
        c[b][a] = c[a][b];
    }
    c
}

fn load(text: &str) -> (SystemConfig, SimConfig) {
    let cfg = SystemConfig::from_toml(text, &base()).expect("the configuration loads");
    let sim = SystemFile::parse(text)
        .unwrap()
        .sim_config(&base())
        .expect("the twin reads it");
    (cfg, sim)
}

/// The measurement's `autocollimator_calibration` component at the twin's nominal observation,
/// per mode (6-DOF, 4-DOF, soft) and frame.
fn measure_component(cfg: &SystemConfig, model: &Model) -> [[[f64; 6]; 2]; 3] {
    let mut out = [[[0.0; 6]; 2]; 3];
    for (s, b) in common::ideal_budgets(cfg, model).into_iter().enumerate() {
        let c = b.component(Component::AutocollimatorCalibration).expect("configured");
        out[s] = [std6(&c.frame_a), std6(&c.frame_b)];
    }
    out
}

fn group_index() -> usize {
    Group::ALL
        .iter()
        .position(|g| *g == Group::AutocollimatorCalibration)
        .unwrap()
}

#[test]
fn the_twin_draws_the_channel_covariance_as_measure_propagates_it() {
    // Focal length and zero x strongly correlated (0.95), zero x and y (0.9), focal and zero y
    // (0.86), the coupling's off-diagonal elements anticorrelated (-0.9, a roll).
    let c = cov(
        [14.0, 0.8, 0.5, 3e-4, 5e-4, 5e-4],
        &[(0, 1, 0.95), (1, 2, 0.9), (0, 2, 0.86), (4, 5, -0.9)],
    );
    let text = with_uncertainty(&format!("{}\nboresight_sigma_arcsec = [0.0, 0.0, 0.0]", rows(&c)));
    let (cfg, sim) = load(&text);
    let u = &sim.uncertainty;
    let got = u.autocollimator_covariance.expect("the covariance is mapped");
    for a in 0..6 {
        for b in 0..6 {
            assert!(
                (got[a][b] - c[a][b]).abs() <= 1e-12 * c[a][a].max(c[b][b]),
                "({a}, {b})"
            );
        }
    }
    assert_eq!(u.autocollimator_focal_rel_sigma, 0.0);
    assert_eq!(u.autocollimator_zero_sigma_px, 0.0);
    assert_eq!(u.autocollimator_zero_sigma_xy_px, None);
    assert_eq!(u.autocollimator_coupling_sigma, 0.0);
    assert_eq!(u.autocollimator_roll_sigma_arcsec, 0.0);
    let model = Model::new(&sim).unwrap();
    let meas = measure_component(&cfg, &model);
    let active = [Group::AutocollimatorCalibration];
    let g = gum(&model, Start::Nominal, &active).unwrap();
    assert_eq!(g.inputs, 6, "the six columns of L");
    let gi = group_index();

    const M: usize = 2000;
    let mut scratch = Scratch::new(&model);
    let mut sum = vec![0.0f64; acv_sim::mc::trial::OUTPUTS];
    let mut sum2 = vec![0.0f64; acv_sim::mc::trial::OUTPUTS];
    for t in 0..M as u64 {
        let o = point_trial(&model, 7, t, &active, Start::Nominal, &mut scratch);
        assert!(o.all_converged(), "trial {t}");
        for (k, y) in o.y.iter().enumerate() {
            sum[k] += y;
            sum2[k] += y * y;
        }
    }
    let mc_u = |k: usize| {
        let m = sum[k] / M as f64;
        ((sum2[k] - M as f64 * m * m) / (M as f64 - 1.0)).max(0.0).sqrt()
    };
    let se = 1.0 / (2.0 * (M as f64 - 1.0)).sqrt();
    let mut compared = 0;
    for s in 0..3 {
        for f in 0..2 {
            let scale = meas[s][f].iter().fold(0.0f64, |a, v| a.max(*v));
            for d in 0..6 {
                let k = output_index(s, f, d);
                let (m, t, mc) = (meas[s][f][d], g.budget[gi][k], mc_u(k));
                assert!(
                    (m - t).abs() <= 0.01 * m.max(t) + 1e-3,
                    "solver {s} frame {f} dof {d}: measure {m} twin GUM {t}"
                );
                if m < 0.02 * scale || m < 1e-3 {
                    assert!(
                        mc <= 0.05 * scale + 1e-3,
                        "solver {s} frame {f} dof {d}: measure {m} (negligible) MC {mc}"
                    );
                    continue;
                }
                compared += 1;
                let r = mc / m;
                eprintln!(
                    "solver {s} frame {f} dof {d}: u measure {m:.4} twin GUM {t:.4} MC {mc:.4} ({:+.1} %)",
                    100.0 * (r - 1.0)
                );
                assert!(
                    (r - 1.0).abs() <= 4.0 * se + 0.01,
                    "solver {s} frame {f} dof {d}: measure {m} MC {mc} (ratio {r})"
                );
            }
        }
    }
    assert!(
        compared >= 8,
        "the channel's calibration matters in the constrained modes ({compared})"
    );

    // The correlation matters: without it (the same standard uncertainties, diagonal) the
    // largest contribution changes by more than the MC's bound.
    let d = cov([14.0, 0.8, 0.5, 3e-4, 5e-4, 5e-4], &[]);
    let (_, sim_d) = load(&with_uncertainty(&rows(&d)));
    let gd = gum(&Model::new(&sim_d).unwrap(), Start::Nominal, &active).unwrap();
    let worst = (0..acv_sim::mc::trial::OUTPUTS)
        .filter(|k| g.budget[gi][*k] > 1e-3)
        .map(|k| (gd.budget[gi][k] / g.budget[gi][k] - 1.0).abs())
        .fold(0.0f64, f64::max);
    eprintln!(
        "the correlations change the largest change of a contribution by {:.1} %",
        100.0 * worst
    );
    assert!(worst > 4.0 * se + 0.01, "correlation changes the budget by {worst}");
}

#[test]
fn a_diagonal_covariance_is_the_independent_sigmas() {
    let (f, zx, zy, c) = (14.0, 0.8, 0.5, 5e-4);
    let diag = cov([f, zx, zy, 0.0, c, c], &[]);
    let (_, sim_cov) = load(&with_uncertainty(&rows(&diag)));
    let (_, sim_ind) = load(&with_uncertainty(&format!(
        "focal_px = {f}\nzero_px = [{zx}, {zy}]\ncoupling = {c}"
    )));
    assert!(sim_ind.uncertainty.autocollimator_covariance.is_none());
    let active = [Group::AutocollimatorCalibration];
    let (mc, mi) = (Model::new(&sim_cov).unwrap(), Model::new(&sim_ind).unwrap());
    assert!((mc.solver_sigma_tilt_rad / mi.solver_sigma_tilt_rad - 1.0).abs() < 1e-9);
    let gc = gum(&mc, Start::Nominal, &active).unwrap();
    let gind = gum(&mi, Start::Nominal, &active).unwrap();
    let gi = group_index();
    for k in 0..acv_sim::mc::trial::OUTPUTS {
        let (a, b) = (gc.budget[gi][k], gind.budget[gi][k]);
        assert!(
            (a - b).abs() <= 1e-3 * a.max(b) + 1e-6,
            "output {k}: covariance {a} independent {b}"
        );
    }
}

#[test]
fn the_sim_toml_key_is_exclusive_with_the_scalar_channel_sigmas() {
    let sim = std::fs::read_to_string(base().join("paper-5m.toml")).unwrap();
    let c = rows(&cov([14.0, 0.8, 0.5, 3e-4, 5e-4, 5e-4], &[(0, 1, 0.95)]))
        .replace("covariance =", "autocollimator_covariance =");
    let add = |extra: &str| sim.replacen("[uncertainty]", &format!("[uncertainty]\n{extra}"), 1);
    assert!(sim.contains("[uncertainty]"));
    let strip = |t: String| -> String {
        t.lines()
            .filter(|l| !l.trim_start().starts_with("autocollimator_"))
            .collect::<Vec<_>>()
            .join("\n")
    };
    let ok = SimConfig::from_toml(&strip(add("")).replacen("[uncertainty]", &format!("[uncertainty]\n{c}"), 1))
        .expect("the covariance alone parses");
    assert!(ok.uncertainty.autocollimator_covariance.is_some());
    for bad in [
        format!("{c}\nautocollimator_zero_sigma_px = 0.5"),
        format!("{c}\nautocollimator_focal_rel_sigma = 0.001"),
        format!("{c}\nautocollimator_roll_sigma_arcsec = 30.0"),
    ] {
        let t = strip(sim.clone()).replacen("[uncertainty]", &format!("[uncertainty]\n{bad}"), 1);
        let e = SimConfig::from_toml(&t).expect_err("exclusive");
        assert!(format!("{e}").contains("autocollimator_covariance"), "{e}");
    }
    let mut asym = cov([14.0, 0.8, 0.5, 3e-4, 5e-4, 5e-4], &[]);
    asym[0][1] = 1.0;
    let t = strip(sim.clone()).replacen(
        "[uncertainty]",
        &format!(
            "[uncertainty]\n{}",
            rows(&asym).replace("covariance =", "autocollimator_covariance =")
        ),
        1,
    );
    assert!(format!("{}", SimConfig::from_toml(&t).unwrap_err()).contains("symmetric"));
}
