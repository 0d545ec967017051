//! # The Monte Carlo digital twin (JCGM 101)
//!
//! Propagates the distributions of the instrument's inputs — corner noise, camera calibration
//! errors, the autocollimator's tilt error and its calibration (zero, scale, coupling, roll),
//! the boresight's calibration, the calibration of the mirror normal, of the artefact points
//! and of the board's scale — every component of `acv measure`'s budget — through acv-core's **real** estimators (`resect` of
//! `acv_core::resection`; no second implementation), and reports the pose uncertainty of the
//! plain 6-DOF resection, the paper's 4-DOF resection and the soft fusion side by side in both
//! reporting frames of `acv_core::conventions`.
//!
//! - [`config`]: the TOML config ([`SimConfig`]), validated on load.
//! - [`inputs`]: the nominal world ([`Model`]), the input groups, one trial's draw
//!   ([`Perturbation`]) from per-trial seeded streams.
//! - [`trial`]: one trial — the three estimators on the same inputs — and its outputs.
//! - [`image`]: the image level: render the trial's photogrammetry frame with acv-sim's
//!   renderer and detect its corners with `acv_core::chessboard::detect`, and render its
//!   autocollimation spot frame through the trial's true channel and measure it with
//!   `acv_core::spot::find_spot` and `Autocollimator::reading` (as `acv_core::sequence` does).
//! - [`adaptive`]: JCGM 101 §7.7 intervals, §7.9 adaptive procedure.
//! - [`gum`]: the GUM law of propagation with sensitivities of the same estimators (central
//!   differences with respect to every input), and the core's own covariance.
//! - [`validate`]: JCGM 101 §8 validation of the GUM result by the Monte Carlo one.
//! - [`budget`]: uncertainty budget per input group (GUM and one-group-at-a-time Monte Carlo).
//! - [`sweep`]: the 6-DOF / 4-DOF ratio against distance, focal length, board size and the
//!   autocollimator's uncertainty.
//! - [`report`]: the JSON document and the table.
//! - [`plots`]: SVG and PNG figures with the font shipped in `assets/fonts/`.
//!
//! Determinism: a trial's inputs depend only on `(seed, trial index)`, every trial's outputs
//! are stored at its index and all reductions run in index order, so results are bit-identical
//! for any number of rayon threads.

pub mod adaptive;
pub mod budget;
pub mod config;
pub mod gum;
pub mod image;
pub mod inputs;
pub mod plots;
pub mod report;
pub mod sweep;
pub mod trial;
pub mod validate;

use acv_core::resection::ResectError;
use acv_core::uncertainty::expanded;
use rayon::prelude::*;

pub use config::{Level, SimConfig, Start, SweepParameter};
pub use inputs::{Group, Model, Perturbation};
pub use trial::{DOF_KEYS, OUTPUTS, output_index};

/// Why a simulation could not be run. Every message is one line.
#[derive(Debug, Clone, PartialEq)]
pub enum McError {
    /// The config file is not valid TOML for the format (unknown key, wrong type, ...).
    Config(String),
    /// A config value is out of range or the geometry is impossible (names the key).
    Invalid(String),
    /// A file could not be read or written.
    Io(String),
    /// The estimators fail at the nominal inputs (no GUM result, nothing to simulate).
    Nominal(String),
    /// Every trial failed.
    NoConvergedTrials,
    /// A figure could not be drawn.
    Plot(String),
}

impl std::fmt::Display for McError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            McError::Config(m) => write!(f, "Config: {m}"),
            McError::Invalid(m) => write!(f, "Invalid: {m}"),
            McError::Io(m) => write!(f, "Io: {m}"),
            McError::Nominal(m) => write!(f, "Nominal: the estimators fail at the nominal inputs: {m}"),
            McError::NoConvergedTrials => write!(f, "NoConvergedTrials: no trial converged in all three solvers"),
            McError::Plot(m) => write!(f, "Plot: {m}"),
        }
    }
}

impl std::error::Error for McError {}

/// Per-DOF results of one solver in one frame (report units: µm, arcsec).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DofStats {
    /// Mean error (the bias of the estimate against the truth).
    pub mean: [f64; 6],
    /// Standard uncertainty.
    pub u: [f64; 6],
    /// Lower end of the probabilistically symmetric 95 % interval.
    pub low: [f64; 6],
    /// Upper end.
    pub high: [f64; 6],
}

impl DofStats {
    /// Expanded uncertainty `U = 2 u` (the core's [`expanded`], as the host reports it).
    pub fn u_k2(&self) -> [f64; 6] {
        expanded(self.u, 2.0)
    }
}

/// A finished Monte Carlo run.
#[derive(Clone, Debug)]
pub struct McResult {
    /// Trials run.
    pub trials: usize,
    /// Trials in which all three solvers converged (the only ones used, so every solver's
    /// statistics rest on the same inputs).
    pub converged: usize,
    /// Failures per solver.
    pub failures: [usize; 3],
    /// The first failure of each solver, for the report.
    pub first_failure: [Option<String>; 3],
    /// `stats[solver][frame]`.
    pub stats: [[DofStats; 2]; 3],
    /// `cov[solver][frame]`: 6×6 covariance in report units, row-major.
    pub cov: [[[[f64; 6]; 6]; 2]; 3],
    /// The run (values, blocks, stability).
    pub outcome: adaptive::Outcome,
}

impl McResult {
    /// The correlation matrix of `cov[solver][frame]` (NaN where a variance is zero).
    pub fn correlation(&self, solver: usize, frame: usize) -> [[f64; 6]; 6] {
        correlation(&self.cov[solver][frame])
    }
}

/// Correlation of a covariance (NaN where a variance is zero).
pub fn correlation(c: &[[f64; 6]; 6]) -> [[f64; 6]; 6] {
    let mut r = [[f64::NAN; 6]; 6];
    for i in 0..6 {
        for j in 0..6 {
            let d = (c[i][i] * c[j][j]).sqrt();
            if d > 0.0 {
                r[i][j] = c[i][j] / d;
            }
        }
    }
    r
}

/// How a run samples and solves.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RunOptions<'a> {
    /// Seed of all streams.
    pub seed: u64,
    /// Sampling level.
    pub level: Level,
    /// Estimator start.
    pub start: Start,
    /// JCGM 101 settings.
    pub adaptive: adaptive::AdaptiveOptions,
    /// The input groups drawn (the others stay at their nominal values).
    pub active: &'a [Group],
    /// Rendering of the image level.
    pub image: &'a config::ImageConfig,
}

/// Run the Monte Carlo study. `progress(n)` is called with the number of trials just finished
/// (from worker threads).
pub fn monte_carlo(model: &Model, opts: &RunOptions<'_>, progress: &(dyn Fn(u64) + Sync)) -> Result<McResult, McError> {
    let mut failures = [0usize; 3];
    let mut first_failure: [Option<String>; 3] = [None, None, None];
    let mut converged = 0usize;
    let mut block = |start: usize, len: usize| -> Vec<Vec<f64>> {
        let outs: Vec<trial::TrialOutput> = match opts.level {
            Level::Point => {
                let o: Vec<_> = (start..start + len)
                    .into_par_iter()
                    .map_init(
                        || trial::Scratch::new(model),
                        |s, i| trial::point_trial(model, opts.seed, i as u64, opts.active, opts.start, s),
                    )
                    .collect();
                progress(len as u64);
                o
            }
            Level::Image => (start..start + len)
                .into_par_iter()
                .map_init(
                    || trial::Scratch::new(model),
                    |s, i| {
                        let o = image::image_trial(model, opts.image, opts.seed, i as u64, opts.active, opts.start, s);
                        progress(1);
                        o
                    },
                )
                .collect(),
        };
        let mut cols: Vec<Vec<f64>> = (0..OUTPUTS).map(|_| Vec::with_capacity(len)).collect();
        for o in &outs {
            for (s, f) in o.failure.iter().enumerate() {
                if let Some(e) = f {
                    failures[s] += 1;
                    if first_failure[s].is_none() {
                        first_failure[s] = Some(describe(e));
                    }
                }
            }
            if o.all_converged() {
                converged += 1;
                for (c, v) in cols.iter_mut().zip(o.y.iter()) {
                    c.push(*v);
                }
            }
        }
        cols
    };
    let outcome = adaptive::run(OUTPUTS, &opts.adaptive, &mut block);
    if converged < 2 {
        return Err(McError::NoConvergedTrials);
    }
    let mut stats = [[DofStats {
        mean: [0.0; 6],
        u: [0.0; 6],
        low: [0.0; 6],
        high: [0.0; 6],
    }; 2]; 3];
    let mut cov = [[[[0.0; 6]; 6]; 2]; 3];
    let all = &outcome.values;
    let summary = adaptive::Summary::of(all);
    let n = converged as f64;
    for s in 0..3 {
        for f in 0..2 {
            for d in 0..6 {
                let k = output_index(s, f, d);
                let st = &mut stats[s][f];
                st.mean[d] = summary.mean[k];
                st.u[d] = summary.u[k];
                st.low[d] = summary.low[k];
                st.high[d] = summary.high[k];
            }
            let pairs: Vec<(usize, usize)> = (0..6).flat_map(|a| (a..6).map(move |b| (a, b))).collect();
            let cs: Vec<f64> = pairs
                .par_iter()
                .map(|&(a, b)| {
                    let (ka, kb) = (output_index(s, f, a), output_index(s, f, b));
                    let (ma, mb) = (summary.mean[ka], summary.mean[kb]);
                    all[ka]
                        .iter()
                        .zip(&all[kb])
                        .map(|(x, y)| (*x as f64 - ma) * (*y as f64 - mb))
                        .sum::<f64>()
                        / (n - 1.0)
                })
                .collect();
            for (&(a, b), c) in pairs.iter().zip(cs) {
                cov[s][f][a][b] = c;
                cov[s][f][b][a] = c;
            }
        }
    }
    Ok(McResult {
        trials: outcome.trials,
        converged,
        failures,
        first_failure,
        stats,
        cov,
        outcome,
    })
}

/// A one-line description of an estimator error.
pub fn describe(e: &ResectError) -> String {
    format!("{e:?}: {e}")
}

/// The adaptive settings of a config, with an optional fixed trial count.
pub fn adaptive_options(cfg: &SimConfig, trials: Option<usize>) -> adaptive::AdaptiveOptions {
    adaptive::AdaptiveOptions {
        n_dig: cfg.mc.n_dig,
        block_trials: cfg.mc.block_trials,
        max_trials: cfg.mc.max_trials,
        fixed_trials: trials.or(cfg.mc.trials),
    }
}
