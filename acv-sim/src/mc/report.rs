//! The whole study for one config ([`simulate`]) and its two presentations: the JSON document
//! of `acv simulate --json` ([`Report::to_json`]) and the human-readable table
//! ([`Report::table`]).

use serde_json::{Map, Value, json};

use super::budget::{McBudget, mc_budget};
use super::config::{Level, SimConfig, Start};
use super::gum::{GumResult, gum};
use super::inputs::{Group, Model};
use super::trial::{DOF_KEYS, output_index};
use super::validate::{Validation, validate};
use super::{McError, McResult, RunOptions, adaptive_options, correlation, monte_carlo};
use acv_core::resection::Mode;

/// What to run besides the config.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Overrides {
    /// Fixed trial count (instead of the adaptive procedure).
    pub trials: Option<usize>,
    /// Seed.
    pub seed: Option<u64>,
    /// Level.
    pub level: Option<Level>,
}

/// Everything one study gives.
#[derive(Clone, Debug)]
pub struct Report {
    /// The config as run (overrides applied).
    pub config: SimConfig,
    /// The Monte Carlo result (all groups).
    pub mc: McResult,
    /// The GUM result (all groups).
    pub gum: GumResult,
    /// §8 validation `[solver][frame][dof]`.
    pub validation: [[[Validation; 6]; 2]; 3],
    /// One-group-at-a-time Monte Carlo budget (`None` when `mc.budget_trials = 0`).
    pub mc_budget: Option<McBudget>,
}

/// Apply the overrides to a config.
pub fn apply(cfg: &SimConfig, o: &Overrides) -> SimConfig {
    let mut c = cfg.clone();
    if let Some(t) = o.trials {
        c.mc.trials = Some(t);
    }
    if let Some(s) = o.seed {
        c.mc.seed = s;
    }
    if let Some(l) = o.level {
        c.mc.level = l;
    }
    c
}

/// Run the study: Monte Carlo, GUM, §8 validation and the budget.
pub fn simulate(cfg: &SimConfig, progress: &(dyn Fn(u64) + Sync)) -> Result<Report, McError> {
    cfg.validate()?;
    let model = Model::new(cfg)?;
    let all = Group::ALL;
    let opts = RunOptions {
        seed: cfg.mc.seed,
        level: cfg.mc.level,
        start: cfg.mc.start,
        adaptive: adaptive_options(cfg, None),
        active: &all,
        image: &cfg.image,
    };
    // At the image level the corners' noise is the detector's, not the config's: the GUM
    // result uses the detector's own RMS uncertainty of the first trial's frame. Likewise the
    // autocollimation group's uncertainty becomes the characterisation one combined with the
    // spot's statistical one (the larger tilt) of the first trial's nominal spot frame.
    let gum_model = match cfg.mc.level {
        Level::Point => model.clone(),
        Level::Image => {
            let (_, sigma) = super::image::detect_corners(&model, &cfg.image, cfg.mc.seed, 0)
                .ok_or_else(|| McError::Nominal("the board is not detected in the first rendered frame".into()))?;
            let zero = super::inputs::Perturbation::zero(model.n_points());
            let r = super::image::measure_spot(&model, &zero, cfg.mc.seed, 0)
                .ok_or_else(|| McError::Nominal("the spot is not found in the first rendered frame".into()))?;
            let stat = r.sigma_stat_rad[0].max(r.sigma_stat_rad[1]);
            let mut m = model.clone();
            m.sigmas.corner_px = sigma;
            m.solver_sigma_px = sigma;
            m.sigmas.ac_rad = m.sigmas.ac_rad.hypot(if stat.is_finite() { stat } else { 0.0 });
            m.solver_sigma_tilt_rad = r.ac.sigma_tilt_rad;
            m
        }
    };
    let g = gum(&gum_model, cfg.mc.start, &all)?;
    let mc = monte_carlo(&model, &opts, progress)?;
    let validation = validate(&g, &mc, cfg.mc.n_dig);
    let mc_budget = if cfg.mc.budget_trials >= 2 && cfg.mc.level == Level::Point {
        Some(mc_budget(&model, &opts, cfg.mc.budget_trials, progress)?)
    } else {
        None
    };
    Ok(Report {
        config: cfg.clone(),
        mc,
        gum: g,
        validation,
        mc_budget,
    })
}

/// A JSON number, `null` when not finite.
pub fn num(x: f64) -> Value {
    if x.is_finite() { json!(x) } else { Value::Null }
}

/// `{"tx_um": .., ..., "rz_arcsec": ..}`.
pub fn dof_json(v: &[f64; 6]) -> Value {
    let mut m = Map::new();
    for (k, x) in DOF_KEYS.iter().zip(v) {
        m.insert((*k).into(), num(*x));
    }
    Value::Object(m)
}

/// A 6×6 matrix as nested arrays (`null` for undefined entries).
pub fn matrix_json(c: &[[f64; 6]; 6]) -> Value {
    Value::Array(
        c.iter()
            .map(|r| Value::Array(r.iter().map(|x| num(*x)).collect()))
            .collect(),
    )
}

const FRAMES: [&str; 2] = ["a", "b"];

fn start_key(s: Start) -> &'static str {
    match s {
        Start::Nominal => "nominal",
        Start::Scratch => "scratch",
    }
}

fn diag_sqrt(c: &[[f64; 6]; 6]) -> [f64; 6] {
    std::array::from_fn(|i| c[i][i].sqrt())
}

impl Report {
    /// The `--json` document (docs/simulate.md lists every key).
    pub fn to_json(&self) -> Value {
        let mc = &self.mc;
        let per_solver = |f: &dyn Fn(usize) -> Value| {
            let mut m = Map::new();
            for (s, solver) in Mode::ALL.iter().enumerate() {
                m.insert(solver.name().into(), f(s));
            }
            Value::Object(m)
        };
        let per_frame = |f: &dyn Fn(usize) -> Value| {
            let mut m = Map::new();
            for (fi, k) in FRAMES.iter().enumerate() {
                m.insert((*k).into(), f(fi));
            }
            Value::Object(m)
        };
        let frames = per_frame(&|f| {
            per_solver(&|s| {
                let st = &mc.stats[s][f];
                json!({
                    "mean": dof_json(&st.mean),
                    "u": dof_json(&st.u),
                    "U_k2": dof_json(&st.u_k2()),
                    "interval95": {"low": dof_json(&st.low), "high": dof_json(&st.high)},
                })
            })
        });
        let corr = per_frame(&|f| per_solver(&|s| matrix_json(&mc.correlation(s, f))));
        let g = &self.gum;
        let gum_frames = per_frame(&|f| {
            per_solver(&|s| {
                let u = diag_sqrt(&g.cov[s][f]);
                let y: [f64; 6] = std::array::from_fn(|d| g.y[output_index(s, f, d)]);
                let mut val = Map::new();
                for (d, k) in DOF_KEYS.iter().enumerate() {
                    let v = &self.validation[s][f][d];
                    val.insert(
                        (*k).into(),
                        json!({"d_low": num(v.d_low), "d_high": num(v.d_high), "delta": num(v.delta), "passed": v.passed()}),
                    );
                }
                json!({
                    "y": dof_json(&y),
                    "u": dof_json(&u),
                    "U_k2": dof_json(&u.map(|x| 2.0 * x)),
                    "correlation": matrix_json(&correlation(&g.cov[s][f])),
                    "validation": Value::Object(val),
                })
            })
        });
        let core = per_frame(&|f| per_solver(&|s| json!({"u": dof_json(&diag_sqrt(&g.core[s][f]))})));
        let gum_budget = per_frame(&|f| {
            per_solver(&|s| {
                let mut m = Map::new();
                for (d, k) in DOF_KEYS.iter().enumerate() {
                    let mut gm = Map::new();
                    for (gi, grp) in Group::ALL.iter().enumerate() {
                        gm.insert(grp.key().into(), num(g.budget[gi][output_index(s, f, d)]));
                    }
                    m.insert((*k).into(), Value::Object(gm));
                }
                Value::Object(m)
            })
        });
        let mc_budget = match &self.mc_budget {
            None => Value::Null,
            Some(b) => per_frame(&|f| {
                per_solver(&|s| {
                    let mut m = Map::new();
                    for (d, k) in DOF_KEYS.iter().enumerate() {
                        let mut gm = Map::new();
                        for grp in Group::ALL {
                            let u = b
                                .groups
                                .iter()
                                .find(|(x, _)| *x == grp)
                                .map(|(_, r)| r.stats[s][f].u[d])
                                .unwrap_or(0.0);
                            gm.insert(grp.key().into(), num(u));
                        }
                        m.insert((*k).into(), Value::Object(gm));
                    }
                    Value::Object(m)
                })
            }),
        };
        let ratio = per_frame(&|f| {
            let r: [f64; 6] = std::array::from_fn(|d| mc.stats[0][f].u[d] / mc.stats[1][f].u[d]);
            dof_json(&r)
        });
        let failures = per_solver(&|s| json!(mc.failures[s]));
        let first = per_solver(&|s| mc.first_failure[s].clone().map(Value::String).unwrap_or(Value::Null));
        let cfg = &self.config;
        json!({
            "trials": mc.trials,
            "converged": mc.converged,
            "failures": failures,
            "first_failure": first,
            "level": match cfg.mc.level { Level::Point => "point", Level::Image => "image" },
            "start": start_key(cfg.mc.start),
            "seed": cfg.mc.seed,
            "adaptive": {
                "n_dig": cfg.mc.n_dig,
                "block_trials": cfg.mc.block_trials,
                "blocks": mc.outcome.blocks,
                "fixed_trials": cfg.mc.trials,
                "stabilised": mc.outcome.stabilised,
            },
            "frames": frames,
            "correlation": corr,
            "ratio_6dof_over_4dof": ratio,
            "gum": {"inputs": g.inputs, "frames": gum_frames, "core": core},
            "budget": {"gum": gum_budget, "mc": mc_budget,
                        "mc_trials_per_group": self.mc_budget.as_ref().map(|_| cfg.mc.budget_trials)},
        })
    }

    /// The human-readable table.
    pub fn table(&self) -> String {
        use std::fmt::Write;
        let mc = &self.mc;
        let cfg = &self.config;
        let mut s = String::new();
        let _ = writeln!(
            s,
            "ACVISION Monte Carlo (JCGM 101): {} trials, {} converged in all three solvers (failures 6dof {}, 4dof {}, soft {}), level {}, start {}, seed {}",
            mc.trials,
            mc.converged,
            mc.failures[0],
            mc.failures[1],
            mc.failures[2],
            match cfg.mc.level {
                Level::Point => "point",
                Level::Image => "image",
            },
            start_key(cfg.mc.start),
            cfg.mc.seed
        );
        let _ = writeln!(
            s,
            "{}",
            match (cfg.mc.trials, mc.outcome.stabilised) {
                (Some(_), _) => "fixed trial count (no adaptive stopping)".to_string(),
                (None, true) => format!(
                    "adaptive: stabilised after {} blocks at n_dig = {}",
                    mc.outcome.blocks, cfg.mc.n_dig
                ),
                (None, false) => format!(
                    "adaptive: NOT stabilised within mc.max_trials = {} (n_dig = {})",
                    cfg.mc.max_trials, cfg.mc.n_dig
                ),
            }
        );
        let head = ["tx um", "ty um", "tz um", "rx \"", "ry \"", "rz \""];
        for (f, fname) in ["A (artefact in camera frame)", "B (camera centre in artefact frame)"]
            .iter()
            .enumerate()
        {
            let _ = writeln!(s, "\nframe {fname}: U (k = 2), Monte Carlo | GUM");
            let _ = write!(s, "{:<6}", "");
            for h in head {
                let _ = write!(s, "{h:>21}");
            }
            let _ = writeln!(s);
            for (si, solver) in Mode::ALL.iter().enumerate() {
                let _ = write!(s, "{:<6}", solver.name());
                for d in 0..6 {
                    let um = 2.0 * mc.stats[si][f].u[d];
                    let ug = 2.0 * self.gum.u(si, f, d);
                    let mark = if self.validation[si][f][d].passed() { ' ' } else { '*' };
                    let _ = write!(s, "{:>10} |{:>8}{mark} ", fmt(um), fmt(ug));
                }
                let _ = writeln!(s);
            }
            let _ = write!(s, "{:<6}", "6/4");
            for d in 0..6 {
                let _ = write!(
                    s,
                    "{:>21}",
                    format!("{:.1}x", mc.stats[0][f].u[d] / mc.stats[1][f].u[d])
                );
            }
            let _ = writeln!(s);
            let c = mc.correlation(0, f);
            let _ = writeln!(s, "6dof correlations: tx-ry {:+.4}, ty-rx {:+.4}", c[0][4], c[1][3]);
        }
        let _ = writeln!(
            s,
            "\n* GUM not validated by the Monte Carlo result (JCGM 101 §8: |d_low| or |d_high| > delta)"
        );
        s
    }
}

/// Three significant digits, no exponent for the usual ranges.
pub fn fmt(x: f64) -> String {
    if !x.is_finite() {
        return "-".into();
    }
    let a = x.abs();
    if x == 0.0 {
        "0".into()
    } else if a >= 100.0 {
        format!("{x:.0}")
    } else if a >= 10.0 {
        format!("{x:.1}")
    } else if a >= 1.0 {
        format!("{x:.2}")
    } else {
        format!("{x:.3}")
    }
}
