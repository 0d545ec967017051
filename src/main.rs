//! `acv` — the ACVISION host tool. Thin: argument parsing here, the work in the library.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod detect;
mod frame_io;
mod render;
mod simulate;
mod spot;

#[derive(Parser)]
#[command(
    name = "acv",
    version,
    about = "ACVISION: 6-DOF measurement by autocollimation-constrained space resection"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Space resection of one case file (JSON; see the README for the contract).
    Resect {
        /// The case file.
        case: PathBuf,
    },
    /// Render an acv-sim scene ({"board": ...} or {"spot": ...}) to a PGM or PNG frame.
    Render {
        /// The scene file (JSON).
        scene: PathBuf,
        /// The frame to write; the format follows the extension (.pgm or .png).
        out: PathBuf,
        /// Also write the exact truth (JSON) here.
        #[arg(long, value_name = "TRUTH.json")]
        truth: Option<PathBuf>,
    },
    /// Find the autocollimation spot in a frame (PGM or PNG) and give the mirror normal and tilts.
    Spot {
        /// The frame.
        image: PathBuf,
        /// Autocollimator and finder settings (JSON); without it the instrument's defaults
        /// (f = 50 mm / 3.45 µm, zero at the image centre, gain estimated).
        #[arg(long, value_name = "FILE")]
        config: Option<PathBuf>,
    },
    /// Find, label and refine the inner corners of a chessboard in a frame (PGM or PNG).
    Detect {
        /// The frame.
        image: PathBuf,
        /// Inner corners, COLSxROWS (for example 9x6).
        #[arg(long, value_name = "COLSxROWS")]
        board: String,
    },
    /// Monte Carlo uncertainty study (JCGM 101) of 6-DOF, 4-DOF and soft resection for a config.
    Simulate(simulate::Args),
}

fn run(cli: Cli) -> Result<String, String> {
    match cli.command {
        Command::Resect { case } => {
            let text = std::fs::read_to_string(&case).map_err(|e| format!("cannot read {}: {e}", case.display()))?;
            let c = acvision::resect::parse_case(&text).map_err(|e| e.to_string())?;
            let r = acvision::resect::solve(&c).map_err(|e| e.to_string())?;
            Ok(acvision::resect::result_json(&r).to_string())
        }
        Command::Render { scene, out, truth } => render::run(&scene, &out, truth.as_deref())
            .map(|v| v.to_string())
            .map_err(|e| format!("render: {e}")),
        Command::Spot { image, config } => spot::run(&image, config.as_deref())
            .map(|v| v.to_string())
            .map_err(|e| format!("spot: {e}")),
        Command::Detect { image, board } => detect::run(&image, &board)
            .map(|v| v.to_string())
            .map_err(|e| format!("detect: {e}")),
        Command::Simulate(args) => simulate::run(&args).map_err(|e| format!("simulate: {e}")),
    }
}

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) if !e.use_stderr() => e.exit(), // --help, --version
        Err(e) => {
            // A usage error in one line too: clap's message up to its usage block, without
            // its "error: " prefix.
            let text = e.to_string();
            let msg = text.split("\n\nUsage").next().unwrap_or_default();
            let msg = msg.split_whitespace().collect::<Vec<_>>().join(" ");
            eprintln!("acv: {} (try --help)", msg.trim_start_matches("error: "));
            return ExitCode::from(2);
        }
    };
    match run(cli) {
        Ok(out) => {
            println!("{out}");
            ExitCode::SUCCESS
        }
        Err(msg) => {
            // One line, as the contract promises.
            eprintln!("acv: {}", msg.replace('\n', " "));
            ExitCode::FAILURE
        }
    }
}
