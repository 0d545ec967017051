//! Sweeps: one fixed-size Monte Carlo run and the GUM result per value of a parameter, to see
//! how the 6-DOF / 4-DOF ratio of `U (k = 2)` depends on distance, focal length, board size and
//! the autocollimator's uncertainty. A value whose geometry the instrument cannot see (corners
//! outside the image) is reported with its reason instead of a number.

use acv_core::resection::Mode;
use serde_json::{Value, json};

use super::config::{SimConfig, SweepParameter};
use super::gum::gum;
use super::inputs::{Group, Model};
use super::report::{dof_json, num};
use super::{McError, RunOptions, adaptive, monte_carlo};

/// One value of a sweep.
#[derive(Clone, Debug)]
pub struct SweepPoint {
    /// The parameter value.
    pub value: f64,
    /// `u_k2[solver][frame][dof]` from the Monte Carlo run (`None`: skipped, see `skipped`).
    pub u_k2: Option<[[[f64; 6]; 2]; 3]>,
    /// The same from the GUM result.
    pub gum_u_k2: Option<[[[f64; 6]; 2]; 3]>,
    /// Trials in which all three solvers converged.
    pub converged: usize,
    /// Why the value was skipped.
    pub skipped: Option<String>,
}

impl SweepPoint {
    /// `U(6-DOF) / U(4-DOF)` per frame and DOF.
    pub fn ratio(&self) -> Option<[[f64; 6]; 2]> {
        self.u_k2
            .map(|u| std::array::from_fn(|f| std::array::from_fn(|d| u[0][f][d] / u[1][f][d])))
    }
}

/// A finished sweep.
#[derive(Clone, Debug)]
pub struct Sweep {
    /// The parameter.
    pub parameter: SweepParameter,
    /// Trials per value.
    pub trials: usize,
    /// The points.
    pub points: Vec<SweepPoint>,
}

/// The config with the parameter set to `v`.
pub fn with_value(cfg: &SimConfig, p: SweepParameter, v: f64) -> Result<SimConfig, McError> {
    let mut c = cfg.clone();
    match p {
        SweepParameter::Distance => c.pose.t_mm[2] = v,
        SweepParameter::Focal => {
            let pitch_um = c
                .camera
                .pixel_um
                .ok_or_else(|| McError::Invalid("camera.pixel_um: the focal sweep needs the pixel pitch".into()))?;
            let f_px = v * 1000.0 / pitch_um;
            c.camera.fx = f_px;
            c.camera.fy = f_px;
        }
        SweepParameter::Board => c.artefact.square_mm = v,
        SweepParameter::Ac => c.uncertainty.autocollimation_u_k2_arcsec = v,
    }
    c.validate()?;
    Ok(c)
}

/// Run the sweep over `values` with `trials` per value.
pub fn sweep(
    cfg: &SimConfig,
    parameter: SweepParameter,
    values: &[f64],
    trials: usize,
    progress: &(dyn Fn(u64) + Sync),
) -> Result<Sweep, McError> {
    let mut points = Vec::new();
    for &v in values {
        let c = with_value(cfg, parameter, v)?;
        let model = match Model::new(&c) {
            Ok(m) => m,
            Err(McError::Invalid(why)) => {
                points.push(SweepPoint {
                    value: v,
                    u_k2: None,
                    gum_u_k2: None,
                    converged: 0,
                    skipped: Some(why),
                });
                continue;
            }
            Err(e) => return Err(e),
        };
        let all = Group::ALL;
        let opts = RunOptions {
            seed: c.mc.seed,
            level: c.mc.level,
            start: c.mc.start,
            adaptive: adaptive::AdaptiveOptions {
                n_dig: c.mc.n_dig,
                block_trials: c.mc.block_trials,
                max_trials: trials.max(2 * c.mc.block_trials),
                fixed_trials: Some(trials),
            },
            active: &all,
            image: &c.image,
        };
        let mc = monte_carlo(&model, &opts, progress)?;
        let g = gum(&model, c.mc.start, &all)?;
        points.push(SweepPoint {
            value: v,
            u_k2: Some(std::array::from_fn(|s| std::array::from_fn(|f| mc.stats[s][f].u_k2()))),
            gum_u_k2: Some(std::array::from_fn(|s| {
                std::array::from_fn(|f| std::array::from_fn(|d| 2.0 * g.u(s, f, d)))
            })),
            converged: mc.converged,
            skipped: None,
        });
    }
    Ok(Sweep {
        parameter,
        trials,
        points,
    })
}

fn key(p: SweepParameter) -> &'static str {
    match p {
        SweepParameter::Distance => "distance_mm",
        SweepParameter::Focal => "focal_mm",
        SweepParameter::Board => "square_mm",
        SweepParameter::Ac => "autocollimation_U_k2_arcsec",
    }
}

impl Sweep {
    /// `{"sweep": {"parameter", "trials", "points": [{"value", "converged", "U_k2": {"a": {"6dof":
    /// ..}}, "gum_U_k2", "ratio_6dof_over_4dof": {"a": .., "b": ..}, "skipped"}]}}`.
    pub fn to_json(&self) -> Value {
        let frames = |u: &[[[f64; 6]; 2]; 3]| {
            let frame = |f: usize| {
                let by_mode = Mode::ALL.iter().enumerate();
                Value::Object(
                    by_mode
                        .map(|(s, m)| (m.name().to_string(), dof_json(&u[s][f])))
                        .collect(),
                )
            };
            json!({"a": frame(0), "b": frame(1)})
        };
        let pts: Vec<Value> = self
            .points
            .iter()
            .map(|p| {
                json!({
                    "value": num(p.value),
                    "converged": p.converged,
                    "U_k2": p.u_k2.as_ref().map(frames),
                    "gum_U_k2": p.gum_u_k2.as_ref().map(frames),
                    "ratio_6dof_over_4dof": p.ratio().map(|r| json!({"a": dof_json(&r[0]), "b": dof_json(&r[1])})),
                    "skipped": p.skipped,
                })
            })
            .collect();
        json!({"sweep": {"parameter": key(self.parameter), "trials": self.trials, "points": pts}})
    }

    /// The table: the ratio per DOF and frame at every value.
    pub fn table(&self) -> String {
        use std::fmt::Write;
        let mut s = String::new();
        let _ = writeln!(
            s,
            "sweep of {} ({} trials per value): U(6-DOF) / U(4-DOF), Monte Carlo",
            self.parameter.label(),
            self.trials
        );
        let _ = writeln!(
            s,
            "{:>10} | {:>7}{:>7}{:>7}{:>7}{:>7}{:>7} | {:>7}{:>7}{:>7}{:>7}{:>7}{:>7}",
            "value", "A tx", "ty", "tz", "rx", "ry", "rz", "B tx", "ty", "tz", "rx", "ry", "rz"
        );
        for p in &self.points {
            let _ = write!(s, "{:>10} |", super::report::fmt(p.value));
            match p.ratio() {
                Some(r) => {
                    for f in 0..2 {
                        for d in 0..6 {
                            let _ = write!(s, "{:>7.1}", r[f][d]);
                        }
                        if f == 0 {
                            let _ = write!(s, " |");
                        }
                    }
                    let _ = writeln!(s);
                }
                None => {
                    let _ = writeln!(s, " skipped: {}", p.skipped.as_deref().unwrap_or(""));
                }
            }
        }
        s
    }
}
