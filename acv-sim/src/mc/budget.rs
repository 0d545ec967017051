//! The uncertainty budget per input group: which input dominates each DOF.
//!
//! Two views: the GUM one (`GumResult::budget`, the root sum of squares of `c_k u_k` over a
//! group's inputs) and a Monte Carlo one, one group at a time: a fixed-size run with only that
//! group drawn (the same per-trial streams as the full run, so the group's draws are the very
//! ones of the full run). Their squares add up to the total variance when the groups do not
//! interact, which the report shows as a check.

use super::inputs::{Group, Model};
use super::{McError, McResult, RunOptions, adaptive, monte_carlo};

/// The Monte Carlo budget: for each group with a non-zero uncertainty, its run.
#[derive(Clone, Debug)]
pub struct McBudget {
    /// `(group, result)` in [`Group::ALL`] order.
    pub groups: Vec<(Group, McResult)>,
}

/// One fixed run of `trials` per active group.
pub fn mc_budget(
    model: &Model,
    opts: &RunOptions<'_>,
    trials: usize,
    progress: &(dyn Fn(u64) + Sync),
) -> Result<McBudget, McError> {
    let mut groups = Vec::new();
    for g in Group::ALL {
        if !model.sigmas.active(g) || !opts.active.contains(&g) {
            continue;
        }
        let one = [g];
        let o = RunOptions {
            active: &one,
            adaptive: adaptive::AdaptiveOptions {
                fixed_trials: Some(trials),
                ..opts.adaptive
            },
            ..*opts
        };
        groups.push((g, monte_carlo(model, &o, progress)?));
    }
    Ok(McBudget { groups })
}
