//! `acv simulate`: the Monte Carlo digital twin (acv-sim's `mc` module) on a TOML config.
//! The table (or with `--json` the JSON document) goes to stdout, the progress bar to stderr
//! (only when stderr is a terminal), figures to `--plots DIR`.
//!
//! The config is the instrument's `system.toml` with a `[simulate]` section (see
//! `crate::config::SimulateSection`), or, as a documented import, the twin's own sim TOML
//! (`fixtures/sim/*.toml`, `acv_sim::mc::config`). They are told apart by content: a file
//! with an `[autocollimator]`, `[noise]` or `[simulate]` table is a `system.toml`; anything
//! else is read as a sim TOML (with that format's messages).

use std::path::{Path, PathBuf};

use crate::config::SystemFile;
use acv_sim::mc::config::{Level, SimConfig, SweepParameter};
use acv_sim::mc::{McError, plots, report, sweep};
use indicatif::{ProgressBar, ProgressStyle};

/// Arguments of `acv simulate`.
#[derive(clap::Args)]
pub struct Args {
    /// The study: the instrument's system.toml with a simulate section, or a sim TOML (see
    /// docs/simulate.md and fixtures/sim/).
    #[arg(long, value_name = "FILE")]
    config: PathBuf,
    /// A fixed number of trials instead of the adaptive JCGM 101 procedure.
    #[arg(long, value_name = "N")]
    trials: Option<usize>,
    /// Print the JSON document instead of the table.
    #[arg(long)]
    json: bool,
    /// Write the figures (SVG and PNG) into this folder.
    #[arg(long, value_name = "DIR")]
    plots: Option<PathBuf>,
    /// Seed of all random streams (overrides mc.seed).
    #[arg(long, value_name = "S")]
    seed: Option<u64>,
    /// Sampling level (overrides mc.level).
    #[arg(long, value_enum)]
    level: Option<LevelArg>,
    /// Run a sweep of this parameter instead (values and trials from the config's [sweep]
    /// table when it names the same parameter, else the defaults).
    #[arg(long, value_enum)]
    sweep: Option<SweepArg>,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum LevelArg {
    Point,
    Image,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum SweepArg {
    Distance,
    Focal,
    Board,
    Ac,
}

fn bar(total: Option<u64>) -> ProgressBar {
    let pb = match total {
        Some(n) => ProgressBar::new(n),
        None => ProgressBar::no_length(),
    };
    let style = if total.is_some() {
        "{elapsed_precise} [{bar:40}] {pos}/{len} trials ({per_sec})"
    } else {
        "{elapsed_precise} {pos} trials ({per_sec}), adaptive"
    };
    if let Ok(s) = ProgressStyle::with_template(style) {
        pb.set_style(s.progress_chars("=> "));
    }
    pb
}

/// True when the text is a `system.toml` (it has one of the tables a sim TOML never has).
fn is_system_toml(text: &str) -> bool {
    text.parse::<toml::Table>().is_ok_and(|t| {
        ["autocollimator", "noise", "simulate"]
            .iter()
            .any(|k| t.contains_key(*k))
    })
}

/// The study of a config file in either form (see the module docs).
pub fn load(path: &Path) -> Result<SimConfig, McError> {
    let text =
        crate::limits::read_to_string(path).map_err(|e| McError::Io(format!("cannot read {}: {e}", path.display())))?;
    if !is_system_toml(&text) {
        return SimConfig::from_toml(&text);
    }
    let base = path.parent().unwrap_or(Path::new("."));
    let cfg = SystemFile::parse(&text)
        .and_then(|f| f.sim_config(base))
        .map_err(|e| McError::Config(e.to_string()))?;
    cfg.validate()?;
    Ok(cfg)
}

/// Run the command; the text for stdout.
pub fn run(a: &Args) -> Result<String, McError> {
    let cfg = load(&a.config)?;
    let cfg = report::apply(
        &cfg,
        &report::Overrides {
            trials: a.trials,
            seed: a.seed,
            level: a.level.map(|l| match l {
                LevelArg::Point => Level::Point,
                LevelArg::Image => Level::Image,
            }),
        },
    );
    cfg.validate()?;
    if let Some(s) = a.sweep {
        let p = match s {
            SweepArg::Distance => SweepParameter::Distance,
            SweepArg::Focal => SweepParameter::Focal,
            SweepArg::Board => SweepParameter::Board,
            SweepArg::Ac => SweepParameter::Ac,
        };
        let table = cfg.sweep.as_ref().filter(|t| t.parameter == p);
        let values = table
            .and_then(|t| t.values.clone())
            .unwrap_or_else(|| p.default_values());
        let trials = a.trials.or(table.map(|t| t.trials)).unwrap_or(20_000);
        crate::limits::simulate_plan(&cfg, Some(trials)).map_err(|e| McError::Config(e.to_string()))?;
        let pb = bar(Some((values.len() * trials) as u64));
        let sw = sweep::sweep(&cfg, p, &values, trials, &|n| pb.inc(n))?;
        pb.finish_and_clear();
        if let Some(dir) = &a.plots {
            plots::plot_sweep(&sw, dir)?;
        }
        return Ok(if a.json { sw.to_json().to_string() } else { sw.table() });
    }
    crate::limits::simulate_plan(&cfg, None).map_err(|e| McError::Config(e.to_string()))?;
    let pb = bar(cfg.mc.trials.map(|n| n as u64));
    let rep = report::simulate(&cfg, &|n| pb.inc(n))?;
    pb.finish_and_clear();
    if let Some(dir) = &a.plots {
        plots::plot_report(&rep, dir)?;
    }
    Ok(if a.json { rep.to_json().to_string() } else { rep.table() })
}
