//! The GUM uncertainty framework (JCGM 100, law of propagation of uncertainty) for the same
//! measurement model as the Monte Carlo run: the sensitivity of every output to every input is
//! the central difference of the **real estimators** (`trial::solve`, i.e. acv-core's
//! `resection::resect`) with a step of one standard uncertainty of that input,
//! `c_k = (y(x + u_k e_k) − y(x − u_k e_k)) / (2 u_k)`, and `Σ_y = Σ_k c_k c_kᵀ u_k²` (the inputs
//! are independent). For a model linear over ±u_k the difference is exact; the estimators
//! converge to about 1e-4 of their own noise, which bounds the error of each sensitivity.
//!
//! Besides, the core's own covariance at the nominal inputs (`Resection::covariance`: pixel noise
//! and, for the constrained modes, the autocollimator) is reported for comparison: it must
//! equal the GUM result restricted to the corner and autocollimation groups.

use acv_core::conventions::{ARCSEC_PER_RAD, UM_PER_MM};
use acv_core::uncertainty::Cov6;

use super::McError;
use super::config::Start;
use super::inputs::N_GROUPS;
use super::inputs::{Group, Model, Perturbation};
use super::trial::{OUTPUTS, OUTPUTS_PER_SOLVER, point_ac, run_solvers, solve};

/// The GUM result.
#[derive(Clone, Debug)]
pub struct GumResult {
    /// Outputs at the nominal inputs (the GUM estimate `y`; zero up to the solvers' tolerance).
    pub y: [f64; OUTPUTS],
    /// `cov[solver][frame]`, report units, all active groups.
    pub cov: [[[[f64; 6]; 6]; 2]; 3],
    /// Standard uncertainty contribution of each group (in [`Group::ALL`] order) to each output.
    pub budget: [[f64; OUTPUTS]; N_GROUPS],
    /// Number of scalar inputs differentiated.
    pub inputs: usize,
    /// The core's covariance at the nominal inputs, `core[solver][frame]`, report units.
    pub core: [[[[f64; 6]; 6]; 2]; 3],
}

impl GumResult {
    /// Standard uncertainty of `(solver, frame, dof)`.
    pub fn u(&self, solver: usize, frame: usize, dof: usize) -> f64 {
        self.cov[solver][frame][dof][dof].sqrt()
    }

    /// Root sum of squares of the group contributions to output `k`: equal to `u` because the
    /// inputs are independent (a consistency check of the budget).
    pub fn budget_total(&self, k: usize) -> f64 {
        self.budget.iter().map(|b| b[k] * b[k]).sum::<f64>().sqrt()
    }
}

/// Law of propagation over the inputs of the `active` groups.
pub fn gum(model: &Model, start: Start, active: &[Group]) -> Result<GumResult, McError> {
    let n = model.n_points();
    let mut pixels = Vec::new();
    let mut points = Vec::new();
    let zero = Perturbation::zero(n);
    let y0 = solve(model, &zero, start, None, None, None, &mut pixels, &mut points);
    if let Some(e) = y0.failure.iter().flatten().next() {
        return Err(McError::Nominal(super::describe(e)));
    }
    let mut cov = [[[[0.0; 6]; 6]; 2]; 3];
    let mut budget = [[0.0; OUTPUTS]; N_GROUPS];
    let mut inputs = 0;
    let mut p = zero.clone();
    for k in 0..Perturbation::len(n) {
        let Some((g, u)) = model.input(k) else { break };
        if !(u > 0.0) || !active.contains(&g) {
            continue;
        }
        inputs += 1;
        let mut eval = |h: f64| {
            *p.component_mut(k).expect("index in range") = h;
            let o = solve(model, &p, start, None, None, None, &mut pixels, &mut points);
            *p.component_mut(k).expect("index in range") = 0.0;
            match o.failure.iter().flatten().next() {
                Some(e) => Err(McError::Nominal(format!("at input {k} ± u: {}", super::describe(e)))),
                None => Ok(o.y),
            }
        };
        let yp = eval(u)?;
        let ym = eval(-u)?;
        // c_k u_k, the output's change per standard uncertainty of the input.
        let cu: Vec<f64> = (0..OUTPUTS).map(|i| 0.5 * (yp[i] - ym[i])).collect();
        let gi = Group::ALL.iter().position(|x| *x == g).unwrap_or(0);
        for i in 0..OUTPUTS {
            budget[gi][i] += cu[i] * cu[i];
        }
        for s in 0..3 {
            for f in 0..2 {
                let o = s * OUTPUTS_PER_SOLVER + f * 6;
                for a in 0..6 {
                    for b in 0..6 {
                        cov[s][f][a][b] += cu[o + a] * cu[o + b];
                    }
                }
            }
        }
    }
    for b in budget.iter_mut() {
        for v in b.iter_mut() {
            *v = v.sqrt();
        }
    }
    // The core's covariance at the nominal inputs.
    let mut core = [[[[f64::NAN; 6]; 6]; 2]; 3];
    let ac0 = point_ac(model, &zero).ok_or_else(|| McError::Nominal("no autocollimation spot".into()))?;
    let rs = run_solvers(model, &zero, start, None, &ac0, &model.ideal_px, &model.points_mm);
    for (s, r) in rs.iter().enumerate() {
        if let Ok(r) = r {
            core[s][0] = to_report_units(&r.covariance.frame_a);
            core[s][1] = to_report_units(&r.covariance.frame_b);
        }
    }
    Ok(GumResult {
        y: y0.y,
        cov,
        budget,
        inputs,
        core,
    })
}

/// A covariance in mm and rad to µm and arcsec.
pub fn to_report_units(c: &Cov6) -> [[f64; 6]; 6] {
    let s = |i: usize| if i < 3 { UM_PER_MM } else { ARCSEC_PER_RAD };
    let mut out = [[0.0; 6]; 6];
    for i in 0..6 {
        for j in 0..6 {
            out[i][j] = c[(i, j)] * s(i) * s(j);
        }
    }
    out
}
