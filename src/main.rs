//! `acv` — the ACVISION host tool. Thin: argument parsing here, the work in the library.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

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
}

fn run(cli: Cli) -> Result<String, String> {
    match cli.command {
        Command::Resect { case } => {
            let text = std::fs::read_to_string(&case).map_err(|e| format!("cannot read {}: {e}", case.display()))?;
            let c = acvision::resect::parse_case(&text).map_err(|e| e.to_string())?;
            let r = acvision::resect::solve(&c).map_err(|e| e.to_string())?;
            Ok(acvision::resect::result_json(&r).to_string())
        }
    }
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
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
