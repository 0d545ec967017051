//! `acv` — the ACVISION host tool. Thin: argument parsing and printing here, every command in
//! the `acvision` library.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

use acvision::{calibrate, commands, detect, devices, measure, render, run as run_cmd, simulate, spot};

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
        /// Report an inconsistent result (its "consistency" says which test failed) instead of
        /// failing.
        #[arg(long)]
        keep_inconsistent: bool,
        /// Refuse (exit 1, LinearisationInvalid) a result whose first-order covariance is not
        /// valid (planar ambiguity, curved cost) instead of reporting it with the covering U.
        #[arg(long)]
        refuse_nonlinear: bool,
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
    /// Find the autocollimation spot in a frame (PGM, PNG, JPEG or TIFF) and give the mirror normal and tilts.
    Spot {
        /// The frame.
        image: PathBuf,
        /// Autocollimator and finder settings (JSON); without it the instrument's defaults
        /// (f = 50 mm / 3.45 µm, zero at the image centre, gain estimated).
        #[arg(long, value_name = "FILE")]
        config: Option<PathBuf>,
    },
    /// Find, label and refine the inner corners of a chessboard in a frame (PGM, PNG, JPEG or TIFF).
    Detect {
        /// The frame.
        image: PathBuf,
        /// Inner corners, COLSxROWS (for example 9x6).
        #[arg(long, value_name = "COLSxROWS")]
        board: String,
    },
    /// Validate a system.toml and print it as the instrument will use it (JSON).
    Config {
        /// The system configuration.
        file: PathBuf,
    },
    /// Import or export the [camera] section of system.toml as OpenCV or ROS camera YAML.
    Camera {
        #[command(subcommand)]
        action: CameraAction,
    },
    /// Compare relative motions between artefact positions (first = reference) with a reference
    /// (laser tracker): differences and E_n per DOF, CSV (or --json).
    Compare {
        /// ACVISION side: relative CSV, or poses JSON (.json) of every position.
        #[arg(long, value_name = "FILE")]
        acv: PathBuf,
        /// Reference relative transforms (CSV with U at k = 2).
        #[arg(
            long = "ref",
            value_name = "FILE",
            conflicts_with = "ref_nests",
            required_unless_present = "ref_nests"
        )]
        reference: Option<PathBuf>,
        /// Reference as tracker nest readings per position (CSV); needs --config for the nests.
        #[arg(long, value_name = "FILE", requires = "config")]
        ref_nests: Option<PathBuf>,
        /// system.toml with the artefact's [[artefact.nests]].
        #[arg(long, value_name = "FILE")]
        config: Option<PathBuf>,
        /// JSON instead of CSV.
        #[arg(long)]
        json: bool,
        /// Report (in the JSON's "consistency") a tracker nest fit that fails its test instead
        /// of failing.
        #[arg(long)]
        keep_inconsistent: bool,
    },
    /// Measure the 6-DOF pose from an autocollimation and a photogrammetry frame (no arguments:
    /// the bundled demo scene, compared with its truth).
    Measure(measure::Args),
    /// Monte Carlo uncertainty study (JCGM 101) of 6-DOF, 4-DOF and soft resection for a config.
    Simulate(simulate::Args),
    /// List the cameras (formats, sizes, controls), GPIO chips (lines) and I2C buses, to write
    /// [devices].
    Devices {
        /// One JSON object instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Continuous measurement on the [devices] of a system.toml (or over a recording): one JSON
    /// line or CSV row per measurement, status on stderr, Ctrl-C stops cleanly.
    Run(run_cmd::Args),
    /// Offline characterisation: the camera, the autocollimation channel, the mirror normal and
    /// the boresight.
    Calibrate {
        #[command(subcommand)]
        what: CalibrateWhat,
    },
}

#[derive(Subcommand)]
enum CalibrateWhat {
    /// Intrinsics and distortion with their covariance from photographs of a chessboard.
    Camera(calibrate::CameraArgs),
    /// Zero, focal length and coupling of the autocollimation channel from a run against an
    /// angle reference.
    Autocollimator(calibrate::AutocollimatorArgs),
    /// The mirror normal in the artefact frame and the boresight channel -> camera from
    /// combined 6-DOF views (or the normal from a CMM result).
    Mirror(calibrate::MirrorArgs),
}

#[derive(Subcommand)]
enum CameraAction {
    /// Read an OpenCV or ROS camera YAML file and print the [camera] section (TOML).
    Import {
        /// The camera file.
        file: PathBuf,
        /// Its format (detected from the keys when omitted).
        #[arg(long, value_enum)]
        format: Option<acvision::camera_files::CameraFormat>,
    },
    /// Print the camera of a system.toml as OpenCV or ROS camera YAML.
    Export {
        /// The system configuration.
        #[arg(long, value_name = "FILE")]
        config: PathBuf,
        /// Output format.
        #[arg(long, value_enum)]
        format: acvision::camera_files::CameraFormat,
        /// camera_name for ROS files.
        #[arg(long, default_value = "acvision")]
        name: String,
    },
}

/// Dispatch to the library; each command's error gets its one-line prefix.
fn run(cli: Cli) -> Result<String, String> {
    match cli.command {
        Command::Resect {
            case,
            keep_inconsistent,
            refuse_nonlinear,
        } => commands::resect(&case, keep_inconsistent, refuse_nonlinear),
        Command::Render { scene, out, truth } => render::run(&scene, &out, truth.as_deref())
            .map(|v| v.to_string())
            .map_err(|e| format!("render: {e}")),
        Command::Spot { image, config } => spot::run(&image, config.as_deref())
            .map(|v| v.to_string())
            .map_err(|e| format!("spot: {e}")),
        Command::Detect { image, board } => detect::run(&image, &board)
            .map(|v| v.to_string())
            .map_err(|e| format!("detect: {e}")),
        Command::Config { file } => commands::config(&file),
        Command::Camera { action } => match action {
            CameraAction::Import { file, format } => commands::camera_import(&file, format),
            CameraAction::Export { config, format, name } => commands::camera_export(&config, format, &name),
        },
        Command::Compare {
            acv,
            reference,
            ref_nests,
            config,
            json,
            keep_inconsistent,
        } => commands::compare(
            &acv,
            reference.as_deref(),
            ref_nests.as_deref(),
            config.as_deref(),
            json,
            keep_inconsistent,
        ),
        Command::Measure(args) => measure::run(&args).map_err(|e| format!("measure: {e}")),
        Command::Simulate(args) => simulate::run(&args).map_err(|e| format!("simulate: {e}")),
        Command::Calibrate { what } => match what {
            CalibrateWhat::Camera(args) => calibrate::run_camera(&args).map_err(|e| format!("calibrate camera: {e}")),
            CalibrateWhat::Autocollimator(args) => {
                calibrate::run_autocollimator(&args).map_err(|e| format!("calibrate autocollimator: {e}"))
            }
            CalibrateWhat::Mirror(args) => calibrate::run_mirror(&args).map_err(|e| format!("calibrate mirror: {e}")),
        },
        Command::Devices { json } => Ok(devices::run(json)),
        // Streams its lines itself; nothing is left to print.
        Command::Run(args) => run_cmd::run(&args)
            .map(|()| String::new())
            .map_err(|e| format!("run: {e}")),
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
        Ok(out) if out.is_empty() => ExitCode::SUCCESS,
        Ok(out) => {
            use std::io::Write;
            // A reader that stops early (`acv measure | head`) is no failure, and no panic.
            match writeln!(std::io::stdout(), "{out}") {
                Ok(()) => ExitCode::SUCCESS,
                Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => ExitCode::SUCCESS,
                Err(e) => {
                    eprintln!("acv: cannot write the output: {e}");
                    ExitCode::FAILURE
                }
            }
        }
        Err(msg) => {
            // One line, as the contract promises.
            eprintln!("acv: {}", msg.replace('\n', " "));
            ExitCode::FAILURE
        }
    }
}
