//! JCGM 101 §8: validation of the GUM uncertainty framework by the Monte Carlo result. For each
//! output the GUM 95 % interval `y ± U_p` (`U_p = 1.96 u(y)`, a normal output) is compared with
//! the probabilistically symmetric Monte Carlo interval `[y_low, y_high]`:
//! `d_low = |y − U_p − y_low|`, `d_high = |y + U_p − y_high|`; the GUM result is validated when
//! both are at most the numerical tolerance `δ` of the Monte Carlo `u(y)` (§7.9.2, `n_dig`
//! digits). Failures are reported, not hidden: large calibration errors make the estimators'
//! response non-linear or biased, and then the GUM interval is not good enough.

use super::McResult;
use super::adaptive::{K_P95_NORMAL, numerical_tolerance};
use super::gum::GumResult;
use super::trial::output_index;

/// The §8 comparison of one output.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Validation {
    /// `|y − U_p − y_low|`.
    pub d_low: f64,
    /// `|y + U_p − y_high|`.
    pub d_high: f64,
    /// Numerical tolerance of the Monte Carlo `u(y)`.
    pub delta: f64,
}

impl Validation {
    /// Both differences within the tolerance.
    pub fn passed(&self) -> bool {
        self.d_low <= self.delta && self.d_high <= self.delta
    }
}

/// `[solver][frame][dof]`.
pub fn validate(gum: &GumResult, mc: &McResult, n_dig: u32) -> [[[Validation; 6]; 2]; 3] {
    let mut out = [[[Validation {
        d_low: 0.0,
        d_high: 0.0,
        delta: 0.0,
    }; 6]; 2]; 3];
    for s in 0..3 {
        for f in 0..2 {
            for d in 0..6 {
                let y = gum.y[output_index(s, f, d)];
                let up = K_P95_NORMAL * gum.u(s, f, d);
                let st = &mc.stats[s][f];
                out[s][f][d] = Validation {
                    d_low: (y - up - st.low[d]).abs(),
                    d_high: (y + up - st.high[d]).abs(),
                    delta: numerical_tolerance(st.u[d], n_dig),
                };
            }
        }
    }
    out
}
