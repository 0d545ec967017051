//! The statistics of JCGM 101: probabilistically symmetric coverage intervals (§7.7), the
//! numerical tolerance of a standard uncertainty (§7.9.2) and the adaptive Monte Carlo procedure
//! (§7.9.4), written for any number of outputs and independent of the measurement model, so
//! that the stopping rule can be tested on a model whose answer is known exactly.
//!
//! The procedure: blocks of `M` trials; after each block `h ≥ 2`, for every output the standard
//! deviations of the *average* of the `h` block estimates of `y`, `u(y)`, `y_low` and `y_high`,
//! `s_z² = Σ (z_r − z̄)² / (h (h − 1))`; the run is stable when `2 s_z ≤ δ` for all four and every
//! output, with `δ` the numerical tolerance of `u(y)` computed from all `h·M` values. The final
//! results use all `h·M` values.

/// Coverage probability of every interval reported.
pub const P95: f64 = 0.95;

/// Coverage factor of a 95 % interval of a normal distribution (GUM, §8 validation).
pub const K_P95_NORMAL: f64 = 1.959_963_984_540_054;

/// The probabilistically symmetric `p` coverage interval of a **sorted** sample (JCGM 101 §7.7):
/// `q = pM` (rounded to the nearest integer when not one), `r = (M − q)/2` (the integer part of
/// `(M − q + 1)/2` when not an integer), interval `[y_(r), y_(r+q)]` in 1-based order
/// statistics. Empty input gives NaN.
pub fn symmetric_interval(sorted: &[f64], p: f64) -> (f64, f64) {
    let m = sorted.len();
    if m == 0 {
        return (f64::NAN, f64::NAN);
    }
    let pm = p * m as f64;
    let q = if pm.fract() == 0.0 {
        pm as usize
    } else {
        (pm + 0.5).floor() as usize
    };
    let q = q.min(m - 1);
    // (M − q)/2 when even, else the integer part of (M − q + 1)/2: both are ⌈(M − q)/2⌉.
    let r = (m - q).div_ceil(2);
    let r = r.max(1);
    let hi = (r + q).min(m);
    (sorted[r - 1], sorted[hi - 1])
}

/// The numerical tolerance of a standard uncertainty `u` with `n_dig` meaningful significant
/// digits (JCGM 101 §7.9.2): write `u = c × 10^l` with `c` an `n_dig`-digit integer; `δ = ½ 10^l`.
/// Zero (or a non-finite `u`) gives 0: an output that does not vary is only stable if its
/// estimates do not vary either.
pub fn numerical_tolerance(u: f64, n_dig: u32) -> f64 {
    if !(u > 0.0) || !u.is_finite() {
        return 0.0;
    }
    let mut l = u.log10().floor() as i32 - (n_dig as i32 - 1);
    // Guard the decade against rounding of log10 (c must have exactly n_dig digits).
    let c = (u / 10f64.powi(l)).round();
    if c >= 10f64.powi(n_dig as i32) {
        l += 1;
    }
    0.5 * 10f64.powi(l)
}

/// The four estimates of one block (or of all values) for every output.
#[derive(Clone, Debug, PartialEq)]
pub struct Summary {
    /// Mean.
    pub mean: Vec<f64>,
    /// Standard deviation (`n − 1`).
    pub u: Vec<f64>,
    /// Lower end of the probabilistically symmetric 95 % interval.
    pub low: Vec<f64>,
    /// Upper end.
    pub high: Vec<f64>,
}

impl Summary {
    /// The estimates from `values[k]`, the sample of output `k`.
    pub fn of<T: Copy + Into<f64> + Sync>(values: &[Vec<T>]) -> Self {
        use rayon::prelude::*;
        let per: Vec<(f64, f64, f64, f64)> = values
            .par_iter()
            .map(|v| {
                let mut sorted: Vec<f64> = v.iter().map(|x| (*x).into()).collect();
                let (mean, u) = mean_std(&sorted);
                sorted.sort_unstable_by(f64::total_cmp);
                let (lo, hi) = symmetric_interval(&sorted, P95);
                (mean, u, lo, hi)
            })
            .collect();
        Summary {
            mean: per.iter().map(|p| p.0).collect(),
            u: per.iter().map(|p| p.1).collect(),
            low: per.iter().map(|p| p.2).collect(),
            high: per.iter().map(|p| p.3).collect(),
        }
    }
}

/// Mean and standard deviation (`n − 1`) by two passes.
pub fn mean_std(x: &[f64]) -> (f64, f64) {
    let n = x.len();
    if n == 0 {
        return (f64::NAN, f64::NAN);
    }
    let mean = x.iter().sum::<f64>() / n as f64;
    if n == 1 {
        return (mean, f64::NAN);
    }
    let ss: f64 = x.iter().map(|v| (v - mean) * (v - mean)).sum();
    (mean, (ss / (n - 1) as f64).sqrt())
}

/// The stability test of one output after `h` blocks.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OutputStability {
    /// Standard deviation of the average of the block means.
    pub s_mean: f64,
    /// ... of the block standard uncertainties.
    pub s_u: f64,
    /// ... of the block lower interval ends.
    pub s_low: f64,
    /// ... of the block upper interval ends.
    pub s_high: f64,
    /// Numerical tolerance of `u(y)` from all values.
    pub delta: f64,
}

impl OutputStability {
    /// `2 s ≤ δ` for all four estimates.
    pub fn stable(&self) -> bool {
        let ok = |s: f64| s.is_finite() && !(2.0 * s > self.delta);
        ok(self.s_mean) && ok(self.s_u) && ok(self.s_low) && ok(self.s_high)
    }
}

fn sd_of_average(z: &[f64]) -> f64 {
    let h = z.len();
    if h < 2 {
        return f64::INFINITY;
    }
    let m = z.iter().sum::<f64>() / h as f64;
    let ss: f64 = z.iter().map(|v| (v - m) * (v - m)).sum();
    (ss / (h * (h - 1)) as f64).sqrt()
}

/// The §7.9.4 test for every output from the block summaries and the standard uncertainties
/// `u_all` of all values so far.
pub fn stability(blocks: &[Summary], u_all: &[f64], n_dig: u32) -> Vec<OutputStability> {
    (0..u_all.len())
        .map(|k| {
            let col = |f: fn(&Summary) -> &Vec<f64>| blocks.iter().map(|b| f(b)[k]).collect::<Vec<_>>();
            OutputStability {
                s_mean: sd_of_average(&col(|b| &b.mean)),
                s_u: sd_of_average(&col(|b| &b.u)),
                s_low: sd_of_average(&col(|b| &b.low)),
                s_high: sd_of_average(&col(|b| &b.high)),
                delta: numerical_tolerance(u_all[k], n_dig),
            }
        })
        .collect()
}

/// Settings of a run.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdaptiveOptions {
    /// Meaningful significant digits of `u(y)`.
    pub n_dig: u32,
    /// Trials per block.
    pub block_trials: usize,
    /// Upper bound on the trials of an adaptive run.
    pub max_trials: usize,
    /// `Some(N)`: exactly `N` trials, no stopping rule.
    pub fixed_trials: Option<usize>,
}

/// The values of a finished run and how it ended.
#[derive(Clone, Debug)]
pub struct Outcome {
    /// All accepted values per output (f32: the outputs are deviations from the truth, so the
    /// relative rounding of 6e-8 is far below any statistic reported).
    pub values: Vec<Vec<f32>>,
    /// Trials run (accepted or not).
    pub trials: usize,
    /// Blocks run.
    pub blocks: usize,
    /// The block summaries.
    pub block_summaries: Vec<Summary>,
    /// The stability test after the last block (for a fixed run, for information).
    pub stability: Vec<OutputStability>,
    /// True when the adaptive rule was met (false for fixed runs and for adaptive runs cut by
    /// `max_trials`).
    pub stabilised: bool,
}

/// Run blocks until stable (or the fixed count is reached). `next_block(start, len)` runs
/// trials `start .. start + len` and returns the accepted values per output (the same number
/// for every output). `n_out` is the number of outputs.
pub fn run<F>(n_out: usize, opts: &AdaptiveOptions, mut next_block: F) -> Outcome
where
    F: FnMut(usize, usize) -> Vec<Vec<f64>>,
{
    let mut values: Vec<Vec<f32>> = vec![Vec::new(); n_out];
    let mut blocks = Vec::new();
    let mut trials = 0usize;
    let mut stab = Vec::new();
    let mut stabilised = false;
    // Running count, mean and sum of squared deviations per output (Chan et al.'s combination
    // of block moments), so the test after each block costs O(outputs), not O(values).
    let mut n_all = vec![0.0f64; n_out];
    let mut mean_all = vec![0.0f64; n_out];
    let mut m2_all = vec![0.0f64; n_out];
    let limit = opts.fixed_trials.unwrap_or(opts.max_trials);
    while trials < limit {
        let len = opts.block_trials.min(limit - trials);
        let b = next_block(trials, len);
        trials += len;
        let summary = Summary::of(&b);
        for k in 0..n_out {
            let nb = b[k].len() as f64;
            if nb == 0.0 {
                continue;
            }
            let mb = summary.mean[k];
            let m2b: f64 = b[k].iter().map(|v| (v - mb) * (v - mb)).sum();
            let n = n_all[k] + nb;
            let d = mb - mean_all[k];
            mean_all[k] += d * nb / n;
            m2_all[k] += m2b + d * d * n_all[k] * nb / n;
            n_all[k] = n;
        }
        blocks.push(summary);
        for (dst, src) in values.iter_mut().zip(&b) {
            dst.extend(src.iter().map(|v| *v as f32));
        }
        if blocks.len() >= 2 {
            let u_all: Vec<f64> = (0..n_out)
                .map(|k| {
                    if n_all[k] > 1.0 {
                        (m2_all[k] / (n_all[k] - 1.0)).sqrt()
                    } else {
                        f64::NAN
                    }
                })
                .collect();
            stab = stability(&blocks, &u_all, opts.n_dig);
            if opts.fixed_trials.is_none() && stab.iter().all(|s| s.stable()) {
                stabilised = true;
                break;
            }
        }
    }
    Outcome {
        values,
        trials,
        blocks: blocks.len(),
        block_summaries: blocks,
        stability: stab,
        stabilised,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interval_indices_follow_section_7_7() {
        // M = 10^4, p = 0.95: q = 9500, r = 250, interval [y_(250), y_(9750)].
        let y: Vec<f64> = (1..=10_000).map(|i| i as f64).collect();
        assert_eq!(symmetric_interval(&y, 0.95), (250.0, 9750.0));
        // M = 101: pM = 95.95 -> q = 96, M - q = 5 -> r = 3, [y_3, y_99].
        let y: Vec<f64> = (1..=101).map(|i| i as f64).collect();
        assert_eq!(symmetric_interval(&y, 0.95), (3.0, 99.0));
    }

    #[test]
    fn tolerance_follows_section_7_9_2() {
        assert_eq!(numerical_tolerance(0.028, 2), 0.0005);
        assert!((numerical_tolerance(7.5, 2) - 0.05).abs() < 1e-15);
        assert!((numerical_tolerance(398.0, 2) - 5.0).abs() < 1e-12);
        assert!((numerical_tolerance(398.0, 1) - 50.0).abs() < 1e-12);
        assert!((numerical_tolerance(99.96, 2) - 5.0).abs() < 1e-12); // 1.0 × 10^2
        assert!((numerical_tolerance(1000.0, 2) - 50.0).abs() < 1e-12); // 10 × 10^2
        assert_eq!(numerical_tolerance(0.0, 2), 0.0);
    }
}
