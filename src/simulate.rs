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
    if let Some(dir) = &a.plots {
        check_plot_dir(dir)?;
    }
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
            figures(dir, |tmp| plots::plot_sweep(&sw, tmp));
        }
        return Ok(if a.json { sw.to_json().to_string() } else { sw.table() });
    }
    crate::limits::simulate_plan(&cfg, None).map_err(|e| McError::Config(e.to_string()))?;
    let pb = bar(cfg.mc.trials.map(|n| n as u64));
    let rep = report::simulate(&cfg, &|n| pb.inc(n))?;
    pb.finish_and_clear();
    if let Some(dir) = &a.plots {
        figures(dir, |tmp| plots::plot_report(&rep, tmp));
    }
    let notes = notes(&cfg, rep.mc.converged);
    Ok(if a.json {
        let mut v = rep.to_json();
        v["notes"] = serde_json::json!(notes);
        v.to_string()
    } else {
        let mut t = rep.table();
        for n in &notes {
            t += &format!("\n{n}");
        }
        t
    })
}

/// Trials below which U is printed with a warning: JCGM 101 §7.2 asks for `M >= 10^4` at
/// 95 % coverage (the relative standard uncertainty of U from M trials is about
/// `1/sqrt(2(M - 1))`: 0.7 % at 10^4, 32 % at 6).
pub const FEW_TRIALS: usize = 10_000;

/// What the reader must know about how far the result can be trusted: a fixed-trial run cannot
/// take the JCGM 101 §8 validation (that needs the adaptive run's stabilised numerical
/// tolerance), and U from few trials is itself uncertain.
pub fn notes(cfg: &SimConfig, converged: usize) -> Vec<String> {
    let mut v = Vec::new();
    if let Some(n) = cfg.mc.trials {
        v.push(format!(
            "note: a fixed run of {n} trials; the JCGM 101 §8 validation of the GUM values (the * marks) needs the adaptive run (omit --trials and mc.trials)"
        ));
    }
    if converged < FEW_TRIALS {
        v.push(format!(
            "warning: U from only {converged} converged trials (JCGM 101 §7.2 asks for at least {FEW_TRIALS}): U itself is uncertain by about {:.0} %",
            100.0 / (2.0 * (converged.max(2) as f64 - 1.0)).sqrt()
        ));
    }
    v
}

/// Check before the study that `dir` takes files (created if missing), so that a folder that
/// cannot be written fails in a second, not after the study.
fn check_plot_dir(dir: &Path) -> Result<(), McError> {
    let io = |e: std::io::Error| McError::Io(format!("cannot write figures into {}: {e}", dir.display()));
    std::fs::create_dir_all(dir).map_err(io)?;
    let probe = acv_frames::temp_path(&dir.join("probe"));
    std::fs::write(&probe, b"").map_err(io)?;
    std::fs::remove_file(&probe).map_err(io)
}

/// Draw the figures into a temporary folder inside `dir`, then move them in: all of them or
/// none. A failure after the study is a warning on stderr; the computed result is still
/// printed (it is never lost to a failed figure).
fn figures(dir: &Path, draw: impl FnOnce(&Path) -> Result<Vec<PathBuf>, McError>) {
    let tmp = acv_frames::temp_path(&dir.join("figures"));
    let result = draw(&tmp).and_then(|files| {
        for f in &files {
            let name = f.file_name().unwrap_or_default();
            std::fs::rename(f, dir.join(name))
                .map_err(|e| McError::Io(format!("cannot move {} into {}: {e}", f.display(), dir.display())))?;
        }
        Ok(())
    });
    let _ = std::fs::remove_dir_all(&tmp);
    if let Err(e) = result {
        eprintln!("acv: warning: simulate: {e}; no figure was written, the result is complete");
    }
}
