//! `acv run`: continuous measurement on the instrument's devices (or over a recording).
//!
//! The loop is the core's Sans-IO sequence in continuous mode (`AC PG AC PG …`, each
//! photogrammetry frame fused with the tilt interpolated between its two autocollimation frames)
//! driven by `acv_hal::Instrument` over the devices of `[devices]` (`acv-linux`: V4L2 sensor,
//! GPIO LED, V4L2 or DW9714 focus). The core's sequence ends at its first failure; here a failed
//! measurement is reported on stderr and a new sequence starts (the next measurement then needs
//! one autocollimation frame more), until `[devices.run] max_consecutive_failures` failures in a
//! row end the run with an error.
//!
//! Output: one JSON line (or CSV row) per measurement, flushed as it is made: the index, the
//! capture timestamps (µs, instrument clock) and sensor sequence numbers of the two bracketing
//! autocollimation frames and of the photogrammetry frame, then what `acv measure --json` gives
//! (pose, U at k = 2 in both frames, tilts, quality). A status line goes to stderr about once a
//! second of instrument time and at the end (rate, frames, dropped, skipped, failures).
//!
//! Stopping: `--count N`, Ctrl-C or SIGTERM (`signal-hook` sets a flag that the loop reads at each
//! measurement and between sequences), or a closed stdout. Every stop goes through the
//! sequence's ending, which switches the LED off; then the devices are dropped (stream off, LED
//! line released dark) and the output is complete up to its last line.
//!
//! `--record DIR` writes every frame and every answer ([`crate::record`]); `--replay DIR` runs
//! the same loop over the recording through `acv_hal::doubles::session` and prints the same lines.

use std::io::Write;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use acv_core::chessboard::{self, MAX_SIDE};
use acv_core::image::Pixel;
use acv_core::resection::Mode;
use acv_core::sequence::{
    Artefact, CornerStore, Duration, Ending, Measurement, RunMode, Sequence, SequenceConfig, SequenceError,
};
use acv_hal::doubles::session::Session;
use acv_hal::focus::FocusActuator;
use acv_hal::sensor::ImageSensor;
use acv_hal::{Instrument, Monotonic};
use embedded_hal::delay::DelayNs;
use embedded_hal::digital::OutputPin;
use serde_json::{Value, json};

use crate::budget::{self, Budget};
use crate::config::{ConfigError, CornerNoise, SystemConfig, SystemFile};
use crate::devices::{DevicesError, DevicesSection};
use crate::measure::{ModeArg, NoiseSource, Outcome, observation, result_csv, result_json, statistical_covariance};
use crate::record::{FrameFormatFile, RecordError, Tap, TapClock, TapFocus, TapLed, TapSensor, load_session};
use crate::report::Verdict;

/// Command-line arguments of `acv run`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The system configuration with its [devices] (with --replay: the recording's by default).
    #[arg(long, value_name = "FILE", required_unless_present = "replay")]
    pub config: Option<PathBuf>,
    /// Fusion: 4dof (default), 6dof or soft (with --replay: the recording's by default).
    #[arg(long, value_enum)]
    pub mode: Option<ModeArg>,
    /// Stop after N measurements (default: until Ctrl-C; with --replay: the recording's count).
    #[arg(long, value_name = "N")]
    pub count: Option<u64>,
    /// JSON lines (the default).
    #[arg(long, conflicts_with = "csv")]
    pub json: bool,
    /// CSV: a header, then one row per measurement.
    #[arg(long)]
    pub csv: bool,
    /// Record every frame and every answer into DIR (created).
    #[arg(long, value_name = "DIR", conflicts_with = "replay")]
    pub record: Option<PathBuf>,
    /// Record the frames as PNG instead of PGM (smaller, slower).
    #[arg(long, requires = "record")]
    pub record_png: bool,
    /// Run over a recording instead of the devices.
    #[arg(long, value_name = "DIR")]
    pub replay: Option<PathBuf>,
}

/// Why `acv run` stopped with an error. Each message starts with the error's name.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// The configuration was refused.
    #[error("Config: {0}")]
    Config(#[from] ConfigError),
    /// `[devices]` lacks what the run needs.
    #[error("Devices: {0}")]
    Devices(#[from] DevicesError),
    /// A device could not be opened or set up.
    #[error("Device: {0}")]
    Device(String),
    /// The sequence refused the configuration.
    #[error("SequenceConfig: {0}")]
    SequenceConfig(acv_core::sequence::ConfigError),
    /// Writing or reading a recording failed.
    #[error("Record: {0}")]
    Record(#[from] RecordError),
    /// Too many failed measurements in a row.
    #[error("Failures: {count} measurements in a row failed, the last: {last:?}: {last}")]
    Failures {
        /// Failures in a row.
        count: u32,
        /// The last one.
        last: SequenceError,
    },
    /// The replay asked what the recording did not answer (another configuration or core).
    #[error("ReplayDiverged: {mismatches} answers did not match the recording")]
    ReplayDiverged {
        /// Mismatched questions.
        mismatches: u32,
    },
    /// The platform has no device support.
    #[error("Unsupported: {0}")]
    Unsupported(&'static str),
}

/// How the run loop ended (without an error).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StopReason {
    /// `--count` reached.
    Count,
    /// Ctrl-C or SIGTERM.
    Signal,
    /// Nothing reads the output any more.
    OutputClosed,
    /// The recording is replayed to its end.
    ReplayEnd,
}

impl StopReason {
    fn name(self) -> &'static str {
        match self {
            StopReason::Count => "count",
            StopReason::Signal => "signal",
            StopReason::OutputClosed => "output closed",
            StopReason::ReplayEnd => "replay end",
        }
    }
}

/// One measurement with the frames it came from.
#[derive(Clone, Debug)]
pub struct RunMeasurement {
    /// Running number over the whole run (0 for the first).
    pub index: u64,
    /// The sequence's measurement.
    pub m: Measurement,
    /// Sensor sequence numbers of the two autocollimation frames and the photogrammetry frame.
    pub sequences: [Option<u32>; 3],
    /// Its uncertainty budget (the statistical part and every calibration component of
    /// `system.toml`, re-solved on this measurement's corners as `acv measure` does).
    pub budget: Budget,
}

/// What the loop needs besides the instrument.
#[derive(Clone, Copy, Debug)]
pub struct LoopConfig {
    /// The sequence configuration (continuous).
    pub seq: SequenceConfig,
    /// Failures in a row that end the run.
    pub max_consecutive_failures: u32,
    /// Stop after this many measurements.
    pub count: Option<u64>,
}

/// The sequence configuration of a run: the system's camera, channel and finder, the devices'
/// exposures and timing, continuous mode.
pub fn sequence_config(sys: &SystemConfig, dev: &DevicesSection, mode: Mode) -> Result<SequenceConfig, RunError> {
    let cam = dev.camera.as_ref().ok_or(DevicesError::Missing("camera"))?;
    let r = dev.run_settings();
    let mut sc = SequenceConfig::new(sys.camera.intrinsics, sys.autocollimator, sys.sigma_tilt_rad);
    sc.mode = mode;
    sc.run = RunMode::Continuous;
    sc.spot = sys.spot;
    sc.sigma_px = match sys.noise {
        CornerNoise::SigmaPx(s) => Some(s),
        // No second pass in a continuous run: the detector's RMS corner uncertainty.
        CornerNoise::Estimate => None,
    };
    sc.exposure_ac = Duration::from_micros(cam.exposure_ac_us as u64);
    sc.exposure_pg = Duration::from_micros(cam.exposure_pg_us as u64);
    sc.capture_timeout = Duration::from_micros(r.capture_timeout_us);
    sc.settle_timeout = Duration::from_micros(r.settle_timeout_us);
    sc.led_settle = Duration::from_micros(r.led_settle_us);
    sc.period = Duration::from_micros(r.period_us);
    sc.tracking.enabled = r.tracking;
    sc.tracking.full_frame_every = r.tracking_full_frame_every;
    sc.max_interpolation_gap = Duration::from_micros(r.max_interpolation_gap_us);
    Ok(sc)
}

/// The loop over any instrument: sequences one after the other until a stop, each measurement
/// handed to `emit` (which returns `false` when the output is closed), each failure to
/// `failed`. `stop` is asked at every measurement and between sequences; `replay` ends the run
/// when its answers are used up. Returns the reason and the number of measurements.
#[allow(clippy::too_many_arguments)]
pub fn measure_loop<S, L, F, C, D>(
    inst: &mut Instrument<S, L, F, C, D>,
    sys: &SystemConfig,
    lc: &LoopConfig,
    tap: &Tap,
    stop: &dyn Fn() -> bool,
    replay: Option<&Session>,
    emit: &mut dyn FnMut(&RunMeasurement) -> bool,
    failed: &mut dyn FnMut(&SequenceError, u32),
) -> Result<(StopReason, u64), RunError>
where
    S: ImageSensor,
    L: OutputPin,
    F: FocusActuator,
    C: Monotonic,
    D: DelayNs,
{
    let fmt = inst.sensor.format();
    let mut frame = vec![S::Pixel::default(); fmt.buffer_len()];
    let mut scratch = vec![0.0f32; chessboard::scratch_len(fmt.width as usize, fmt.height as usize)];
    let mut store = Box::<CornerStore<{ MAX_SIDE * MAX_SIDE }>>::default();
    let artefact = Artefact {
        board: sys.board,
        points_mm: &sys.points_mm,
        normal_artefact: sys.mirror_normal_artefact,
    };
    let mut index = 0u64;
    let mut in_a_row = 0u32;
    loop {
        let mut seq = Sequence::new(lc.seq, artefact, store.buffers(&mut scratch)).map_err(RunError::SequenceConfig)?;
        let mut reason = None;
        let ending = inst.run_with_sequence(&mut seq, &mut frame, |m, sq| {
            in_a_row = 0;
            // The budget of `acv measure` on this measurement's own corners and screening.
            let verdict = Verdict::with_tilt(m.fit_test, m.agreement);
            let obs = observation(m, sq.corners(), sq.corner_status());
            let budget = match budget::budget(sys, &obs, statistical_covariance(m, &verdict)) {
                Ok(b) => b,
                Err(e) => {
                    // No line without its U: the measurement is reported as failed.
                    eprintln!("acv run: measurement {index} has no uncertainty budget: {e}");
                    return ControlFlow::Continue(());
                }
            };
            let rm = RunMeasurement {
                index,
                m: *m,
                sequences: [
                    tap.sequence_at(m.ac_times[0]),
                    tap.sequence_at(m.ac_times[1]),
                    tap.sequence_at(m.pg_time),
                ],
                budget,
            };
            index += 1;
            reason = if !emit(&rm) {
                Some(StopReason::OutputClosed)
            } else if lc.count.is_some_and(|n| index >= n) {
                Some(StopReason::Count)
            } else if stop() {
                Some(StopReason::Signal)
            } else {
                None
            };
            if reason.is_some() || tap.record_error().is_some() {
                ControlFlow::Break(())
            } else {
                ControlFlow::Continue(())
            }
        });
        if let Some(e) = tap.record_error() {
            return Err(RunError::Record(RecordError::Io {
                path: PathBuf::from("recording"),
                message: e,
            }));
        }
        // A stop asked for by the user (an earlier count, Ctrl-C, a closed output) leaves the
        // recording's rest unanswered; only a replay that runs its own course must match it.
        if let Some(s) = replay
            && reason.is_none()
            && (s.mismatches() > 0 || s.frame_errors() > 0)
        {
            return Err(RunError::ReplayDiverged {
                mismatches: s.mismatches() + s.frame_errors(),
            });
        }
        if let Some(r) = reason {
            return Ok((r, index));
        }
        if let Ending::Failed(e) = ending {
            in_a_row += 1;
            failed(&e, in_a_row);
            if in_a_row >= lc.max_consecutive_failures {
                return Err(RunError::Failures {
                    count: in_a_row,
                    last: e,
                });
            }
        }
        if stop() {
            return Ok((StopReason::Signal, index));
        }
        if replay.is_some_and(|s| s.remaining() == 0) {
            return Ok((StopReason::ReplayEnd, index));
        }
    }
}

/// The output line of a measurement: the index, capture timestamps and sequence numbers, and
/// `acv measure --json`'s object.
pub fn measurement_json(rm: &RunMeasurement, sys: &SystemConfig) -> Value {
    let m = &rm.m;
    // The consistency verdict is the measurement's own (its fit and tilt-agreement tests);
    // U is the budget's total, as in `acv measure` (the per-corner records are not printed).
    let o = Outcome::without_corners(m, NoiseSource::Config, sys.sigma_tilt_arcsec(), rm.budget.clone());
    let mut v = result_json(&o, None, None);
    if matches!(sys.noise, CornerNoise::Estimate) {
        v["sigma_px_source"] = json!("detector");
    }
    v["index"] = json!(rm.index);
    v["ac_timestamps_us"] = json!([m.ac_times[0].as_micros(), m.ac_times[1].as_micros()]);
    v["pg_timestamp_us"] = json!(m.pg_time.as_micros());
    v["frame_sequences"] = json!({"ac": [rm.sequences[0], rm.sequences[1]], "pg": rm.sequences[2]});
    // Which search found the spot and the board (see docs/run.md, "Tracking").
    v["search"] = json!({"ac": m.search.spot.name(), "pg": m.search.board.name()});
    v
}

/// The CSV header of `acv run --csv`.
pub fn csv_header() -> String {
    let base = crate::measure::CSV_HEADER;
    let rest = base.split_once(',').map_or(base, |(_, r)| r);
    format!("index,ac0_us,ac1_us,pg_us,ac0_seq,ac1_seq,pg_seq,ac_search,pg_search,{rest}")
}

/// The CSV row of a measurement.
pub fn measurement_csv(rm: &RunMeasurement, sys: &SystemConfig) -> String {
    let m = &rm.m;
    // U is the budget's total, as in `acv measure` and the JSON line.
    let o = Outcome::without_corners(m, NoiseSource::Config, sys.sigma_tilt_arcsec(), rm.budget.clone());
    let full = result_csv(&o, None);
    let row = full.lines().nth(1).unwrap_or("");
    let rest = row.split_once(',').map_or(row, |(_, r)| r);
    let q = |s: Option<u32>| s.map(|x| x.to_string()).unwrap_or_default();
    format!(
        "{},{},{},{},{},{},{},{},{},{rest}",
        rm.index,
        m.ac_times[0].as_micros(),
        m.ac_times[1].as_micros(),
        m.pg_time.as_micros(),
        q(rm.sequences[0]),
        q(rm.sequences[1]),
        q(rm.sequences[2]),
        m.search.spot.name(),
        m.search.board.name()
    )
}

fn status_line(tap: &Tap, measurements: u64, failures: u64) -> String {
    let c = tap.counts();
    let s = c.elapsed_us as f64 * 1e-6;
    let rate = if s > 0.0 { measurements as f64 / s } else { 0.0 };
    format!(
        "acv run: {measurements} measurements in {s:.1} s ({rate:.2}/s); {} frames, {} dropped, {} timed out, {} skipped by the sensor; {failures} failed measurements",
        c.captures, c.dropped, c.timeouts, c.skipped
    )
}

/// Where the output goes.
struct Output<'a> {
    csv: bool,
    out: &'a mut dyn Write,
    measurements_log: Option<std::io::BufWriter<std::fs::File>>,
    header_done: bool,
}

impl Output<'_> {
    fn emit(&mut self, rm: &RunMeasurement, sys: &SystemConfig) -> bool {
        let j = measurement_json(rm, sys);
        if let Some(f) = self.measurements_log.as_mut() {
            let _ = writeln!(f, "{j}");
        }
        let line = if self.csv {
            let mut s = String::new();
            if !self.header_done {
                s = csv_header() + "\n";
                self.header_done = true;
            }
            s + &measurement_csv(rm, sys)
        } else {
            j.to_string()
        };
        writeln!(self.out, "{line}").and_then(|_| self.out.flush()).is_ok()
    }
}

/// Run the loop over an instrument whose parts are wrapped in `tap`, printing as `acv run` does.
#[allow(clippy::too_many_arguments)]
fn drive<S, L, F, C, D>(
    inst: &mut Instrument<S, L, F, C, D>,
    sys: &SystemConfig,
    lc: &LoopConfig,
    tap: &Tap,
    stop: &dyn Fn() -> bool,
    replay: Option<&Session>,
    out: &mut Output<'_>,
    status: bool,
) -> Result<(StopReason, u64), RunError>
where
    S: ImageSensor,
    L: OutputPin,
    F: FocusActuator,
    C: Monotonic,
    D: DelayNs,
{
    let failures = std::cell::Cell::new(0u64);
    let mut last_status_us = 0u64;
    let r = measure_loop(
        inst,
        sys,
        lc,
        tap,
        stop,
        replay,
        &mut |rm| {
            let ok = out.emit(rm, sys);
            let now = tap.counts().elapsed_us;
            if status && now >= last_status_us + 1_000_000 {
                last_status_us = now;
                eprintln!("{}", status_line(tap, rm.index + 1, failures.get()));
            }
            ok
        },
        &mut |e, in_a_row| {
            failures.set(failures.get() + 1);
            eprintln!("acv run: measurement failed ({in_a_row} in a row): {e:?}: {e}");
        },
    );
    if let Some(f) = out.measurements_log.as_mut() {
        let _ = f.flush();
    }
    let n = r.as_ref().map_or(0, |x| x.1);
    let reason = match &r {
        Ok((s, _)) => s.name(),
        Err(_) => "error",
    };
    if status {
        eprintln!("{} (stopped: {reason})", status_line(tap, n, failures.get()));
    }
    tap.finish(n, reason).map_err(|message| {
        RunError::Record(RecordError::Io {
            path: PathBuf::from("log.jsonl"),
            message,
        })
    })?;
    r
}

/// Replay the recording in `dir` with `config` (default: the recording's `system.toml`) and
/// `mode` (default: the recording's); returns the measurement lines.
pub fn replay_lines(dir: &Path, config: Option<&Path>, mode: Option<Mode>) -> Result<Vec<Value>, RunError> {
    let mut lines = Vec::new();
    let cfg = config.map_or_else(|| dir.join("system.toml"), Path::to_path_buf);
    let (file, sys) = load(&cfg)?;
    let rec = load_session(dir)?;
    let mode = mode.unwrap_or_else(|| mode_named(&rec.mode));
    let dev = file.devices.clone().unwrap_or_default();
    let lc = LoopConfig {
        seq: sequence_config(&sys, &dev, mode)?,
        max_consecutive_failures: dev.run_settings().max_consecutive_failures,
        count: rec.measurements,
    };
    let session = Session::new(rec.answers);
    let tap = Tap::new();
    let r = if rec.pixel_bits == 8 {
        let mut inst = session_instrument::<u8>(&session, &tap, rec.format);
        measure_loop(
            &mut inst,
            &sys,
            &lc,
            &tap,
            &|| false,
            Some(&session),
            &mut |rm| {
                lines.push(measurement_json(rm, &sys));
                true
            },
            &mut |_, _| {},
        )
    } else {
        let mut inst = session_instrument::<u16>(&session, &tap, rec.format);
        measure_loop(
            &mut inst,
            &sys,
            &lc,
            &tap,
            &|| false,
            Some(&session),
            &mut |rm| {
                lines.push(measurement_json(rm, &sys));
                true
            },
            &mut |_, _| {},
        )
    };
    let (reason, _) = r?;
    let own_course = reason == StopReason::ReplayEnd || (reason == StopReason::Count && lc.count == rec.measurements);
    if own_course && (session.mismatches() > 0 || session.frame_errors() > 0) {
        return Err(RunError::ReplayDiverged {
            mismatches: session.mismatches() + session.frame_errors(),
        });
    }
    Ok(lines)
}

type SessionInstrument<P> = Instrument<
    TapSensor<acv_hal::doubles::session::SessionSensor<P>>,
    TapLed<acv_hal::doubles::session::SessionLed>,
    TapFocus<acv_hal::doubles::session::SessionFocus>,
    TapClock<acv_hal::doubles::session::SessionClock>,
    acv_hal::doubles::session::SessionClock,
>;

fn session_instrument<P>(session: &Session, tap: &Tap, format: acv_hal::sensor::FrameFormat) -> SessionInstrument<P>
where
    P: Pixel + TryFrom<u16>,
{
    Instrument::new(
        TapSensor(session.sensor::<P>(format), tap.clone()),
        TapLed(session.led(), tap.clone()),
        TapFocus(session.focus(), tap.clone()),
        TapClock(session.clock(), tap.clone()),
        session.clock(),
    )
}

fn mode_named(name: &str) -> Mode {
    match name {
        "6dof" => Mode::SixDof,
        "soft" => Mode::Soft,
        _ => Mode::FourDof,
    }
}

/// Read and validate a `system.toml`, keeping the file form for its `[devices]`.
pub fn load(path: &Path) -> Result<(SystemFile, SystemConfig), RunError> {
    let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Io {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    let file = SystemFile::parse(&text)?;
    let sys = file.resolve(path.parent().unwrap_or(Path::new(".")))?;
    Ok((file, sys))
}

/// Run a recording-or-counting loop over any instrument (the simulated one, in the fixture
/// generator and the soak): `record` writes a recording like `--record`, with the configuration
/// text `config_text`. Returns the measurement lines.
#[allow(clippy::too_many_arguments)]
pub fn run_parts<S, L, F, C, D>(
    parts: (S, L, F, C, D),
    sys: &SystemConfig,
    lc: &LoopConfig,
    record: Option<(&Path, &str, FrameFormatFile)>,
) -> Result<Vec<Value>, RunError>
where
    S: ImageSensor,
    L: OutputPin,
    F: FocusActuator,
    C: Monotonic,
    D: DelayNs,
{
    let (s, l, f, c, d) = parts;
    let tap = match record {
        Some((dir, text, ff)) => Tap::recording(dir, text, s.format(), S::Pixel::BITS, lc.seq.mode.name(), ff)?,
        None => Tap::new(),
    };
    let mut inst = Instrument::new(
        TapSensor(s, tap.clone()),
        TapLed(l, tap.clone()),
        TapFocus(f, tap.clone()),
        TapClock(c, tap.clone()),
        d,
    );
    let mut sink: Vec<u8> = Vec::new();
    let mut out = Output {
        csv: false,
        out: &mut sink,
        measurements_log: match record {
            Some((dir, _, _)) => Some(std::io::BufWriter::new(
                std::fs::File::create(dir.join("measurements.jsonl")).map_err(|e| RecordError::Io {
                    path: dir.join("measurements.jsonl"),
                    message: e.to_string(),
                })?,
            )),
            None => None,
        },
        header_done: false,
    };
    drive(&mut inst, sys, lc, &tap, &|| false, None, &mut out, false)?;
    drop(out);
    Ok(String::from_utf8_lossy(&sink)
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect())
}

/// `acv run`.
pub fn run(args: &Args) -> Result<(), RunError> {
    let stop_flag = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&stop_flag))
            .map_err(|e| RunError::Device(format!("cannot handle signal {sig}: {e}")))?;
    }
    let stop = || stop_flag.load(Ordering::Relaxed);
    let stdout = std::io::stdout();
    let mut lock = stdout.lock();
    if let Some(dir) = &args.replay {
        let cfg = args.config.clone().unwrap_or_else(|| dir.join("system.toml"));
        let (file, sys) = load(&cfg)?;
        let rec = load_session(dir)?;
        let mode = args.mode.map_or_else(|| mode_named(&rec.mode), |m| m.0);
        let dev = file.devices.clone().unwrap_or_default();
        let lc = LoopConfig {
            seq: sequence_config(&sys, &dev, mode)?,
            max_consecutive_failures: dev.run_settings().max_consecutive_failures,
            count: args.count.or(rec.measurements),
        };
        let session = Session::new(rec.answers);
        let tap = Tap::new();
        let mut out = Output {
            csv: args.csv,
            out: &mut lock,
            measurements_log: None,
            header_done: false,
        };
        let (reason, _) = if rec.pixel_bits == 8 {
            let mut inst = session_instrument::<u8>(&session, &tap, rec.format);
            drive(&mut inst, &sys, &lc, &tap, &stop, Some(&session), &mut out, true)?
        } else {
            let mut inst = session_instrument::<u16>(&session, &tap, rec.format);
            drive(&mut inst, &sys, &lc, &tap, &stop, Some(&session), &mut out, true)?
        };
        let own_course =
            reason == StopReason::ReplayEnd || (reason == StopReason::Count && lc.count == rec.measurements);
        if own_course && (session.mismatches() > 0 || session.frame_errors() > 0) {
            return Err(RunError::ReplayDiverged {
                mismatches: session.mismatches() + session.frame_errors(),
            });
        }
        return Ok(());
    }
    let cfg = args.config.clone().ok_or(DevicesError::Missing("camera"))?;
    let text = std::fs::read_to_string(&cfg).map_err(|e| ConfigError::Io {
        path: cfg.clone(),
        message: e.to_string(),
    })?;
    let (file, sys) = load(&cfg)?;
    let dev = file.devices.clone().ok_or(DevicesError::Missing("camera"))?;
    let mode = args.mode.map_or(Mode::FourDof, |m| m.0);
    let lc = LoopConfig {
        seq: sequence_config(&sys, &dev, mode)?,
        max_consecutive_failures: dev.run_settings().max_consecutive_failures,
        count: args.count,
    };
    let mut out = Output {
        csv: args.csv,
        out: &mut lock,
        measurements_log: None,
        header_done: false,
    };
    live(args, &text, &sys, &dev, &lc, &stop, &mut out)
}

#[cfg(not(target_os = "linux"))]
fn live(
    _: &Args,
    _: &str,
    _: &SystemConfig,
    _: &DevicesSection,
    _: &LoopConfig,
    _: &dyn Fn() -> bool,
    _: &mut Output<'_>,
) -> Result<(), RunError> {
    Err(RunError::Unsupported(
        "acv run drives devices on Linux only (--replay works everywhere)",
    ))
}

#[cfg(target_os = "linux")]
fn live(
    args: &Args,
    text: &str,
    sys: &SystemConfig,
    dev: &DevicesSection,
    lc: &LoopConfig,
    stop: &dyn Fn() -> bool,
    out: &mut Output<'_>,
) -> Result<(), RunError> {
    let cam = dev.camera.as_ref().ok_or(DevicesError::Missing("camera"))?;
    if cam.bits == 8 {
        live_with::<u8>(args, text, sys, dev, lc, stop, out)
    } else {
        live_with::<u16>(args, text, sys, dev, lc, stop, out)
    }
}

#[cfg(target_os = "linux")]
fn live_with<P: acv_linux::sensor::MonoPixel>(
    args: &Args,
    text: &str,
    sys: &SystemConfig,
    dev: &DevicesSection,
    lc: &LoopConfig,
    stop: &dyn Fn() -> bool,
    out: &mut Output<'_>,
) -> Result<(), RunError> {
    use linux::*;
    let cam = dev.camera.as_ref().ok_or(DevicesError::Missing("camera"))?;
    let (sensor, cam_path) = open_sensor::<P>(cam, sys)?;
    let led = open_led(dev.led.as_ref().ok_or(DevicesError::Missing("led"))?)?;
    let focus = open_focus(dev.focus.as_ref().ok_or(DevicesError::Missing("focus"))?, &cam_path)?;
    let format = ImageSensor::format(&sensor);
    let tap = match &args.record {
        Some(dir) => {
            let ff = if args.record_png {
                FrameFormatFile::Png
            } else {
                FrameFormatFile::Pgm
            };
            Tap::recording(dir, text, format, P::BITS, lc.seq.mode.name(), ff)?
        }
        None => Tap::new(),
    };
    if let Some(dir) = &args.record {
        let p = dir.join("measurements.jsonl");
        out.measurements_log = Some(std::io::BufWriter::new(std::fs::File::create(&p).map_err(|e| {
            RecordError::Io {
                path: p.clone(),
                message: e.to_string(),
            }
        })?));
    }
    let gains = (cam.gain_ac, cam.gain_pg);
    let sensor = GainSensor {
        inner: sensor,
        tap: tap.clone(),
        gains,
        applied: None,
    };
    let mut inst = Instrument::new(
        TapSensor(sensor, tap.clone()),
        TapLed(led, tap.clone()),
        TapFocus(focus, tap.clone()),
        TapClock(acv_linux::clock::LinuxClock, tap.clone()),
        acv_linux::clock::LinuxDelay,
    );
    let r = drive(&mut inst, sys, lc, &tap, stop, None, out, true);
    // Stream off and LED line released dark (the sequence has already switched it off).
    drop(inst);
    r.map(|_| ())
}

#[cfg(target_os = "linux")]
mod linux {
    //! Opening the devices of `[devices]` on Linux.
    use std::path::PathBuf;

    use acv_hal::focus::{self, FocusActuator, FocusTarget};
    use acv_hal::sensor::{self, FrameFormat, FrameInfo, ImageSensor};
    use acv_linux::focus::{FocusPositions, SettleModel, V4l2Focus};
    use acv_linux::led::{GpioLed, Polarity};
    use acv_linux::sensor::{MonoPixel, V4l2Sensor};
    use acv_linux::v4l2::{Camera, ControlNode, ExposureControl};

    use super::RunError;
    use crate::config::SystemConfig;
    use crate::devices::{CameraDevice, FocusDevice, LedDevice};
    use crate::record::Tap;

    fn dev_err(what: &str) -> impl Fn(String) -> RunError + '_ {
        move |e| RunError::Device(format!("{what}: {e}"))
    }

    pub fn open_sensor<P: MonoPixel>(
        c: &CameraDevice,
        sys: &SystemConfig,
    ) -> Result<(V4l2Sensor<P>, PathBuf), RunError> {
        let path = match (&c.path, &c.name, &c.bus_info) {
            (Some(p), _, _) => PathBuf::from(p),
            (_, Some(n), _) => acv_linux::v4l2::find_node(n).map_err(|e| dev_err("camera")(e.to_string()))?,
            (_, _, Some(b)) => acv_linux::discover::find_camera_by_bus_info(b)
                .ok_or_else(|| RunError::Device(format!("camera: no capture node with bus_info {b:?}")))?,
            _ => return Err(RunError::Device("camera: no path, name or bus_info".into())),
        };
        let mut cam = Camera::open(&path).map_err(|e| dev_err("camera")(e.to_string()))?;
        if let Some(id) = c.exposure_control_id() {
            cam.set_exposure_control(ExposureControl::Control {
                id,
                us_per_unit: c.exposure_unit_us.unwrap_or(1.0),
            })
            .map_err(|e| dev_err("camera exposure control")(e.to_string()))?;
        }
        let mut s = V4l2Sensor::<P>::new(cam);
        s.set_readout_us(c.readout_us);
        let (w, h) = (
            c.width.unwrap_or(sys.camera.width),
            c.height.unwrap_or(sys.camera.height),
        );
        s.set_format(FrameFormat::packed(w, h, c.bits))
            .map_err(|e| dev_err("camera format")(e.to_string()))?;
        let f = s.format();
        if f.width != sys.camera.width || f.height != sys.camera.height {
            return Err(RunError::Device(format!(
                "camera: the device gives {}x{} px, [camera] is calibrated for {}x{}",
                f.width, f.height, sys.camera.width, sys.camera.height
            )));
        }
        Ok((s, path))
    }

    pub fn open_led(l: &LedDevice) -> Result<GpioLed, RunError> {
        let pol = if l.active_low {
            Polarity::ActiveLow
        } else {
            Polarity::ActiveHigh
        };
        let r = match (&l.chip, l.offset, &l.line) {
            (Some(chip), Some(o), _) if chip.starts_with('/') => GpioLed::open(chip, o, pol),
            (Some(label), Some(o), _) => GpioLed::by_chip_label(label, o, pol),
            (_, _, Some(name)) => GpioLed::by_line_name(name, pol),
            _ => return Err(RunError::Device("led: no chip and offset, or line".into())),
        };
        r.map_err(|e| dev_err("led")(e.to_string()))
    }

    /// The configured focus actuator (errors as their kind: the sequence needs no more).
    pub enum LiveFocus {
        /// A V4L2 control.
        V4l2(V4l2Focus),
        /// A DW9714 on I²C.
        Dw9714(acv_linux::i2c::LinuxDw9714),
    }

    impl focus::ErrorType for LiveFocus {
        type Error = focus::ErrorKind;
    }

    impl FocusActuator for LiveFocus {
        fn move_to(&mut self, target: FocusTarget) -> Result<(), focus::ErrorKind> {
            use acv_hal::focus::Error as _;
            match self {
                LiveFocus::V4l2(f) => f.move_to(target).map_err(|e| e.kind()),
                LiveFocus::Dw9714(f) => f.move_to(target).map_err(|e| e.kind()),
            }
        }

        fn is_settled(&mut self) -> Result<bool, focus::ErrorKind> {
            use acv_hal::focus::Error as _;
            match self {
                LiveFocus::V4l2(f) => f.is_settled().map_err(|e| e.kind()),
                LiveFocus::Dw9714(f) => f.is_settled().map_err(|e| e.kind()),
            }
        }
    }

    pub fn open_focus(f: &FocusDevice, camera: &std::path::Path) -> Result<LiveFocus, RunError> {
        match f.kind.as_str() {
            "dw9714" => {
                let bus = f.bus.as_deref().unwrap_or("");
                let path = if bus.starts_with('/') {
                    PathBuf::from(bus)
                } else {
                    acv_linux::discover::find_i2c_bus(bus)
                        .ok_or_else(|| RunError::Device(format!("focus: no I2C adapter named {bus:?}")))?
                };
                let pos = acv_hal::dw9714::Dw9714Positions {
                    infinity: f.infinity as u16,
                    working: f.working as u16,
                };
                acv_linux::i2c::open_dw9714(
                    &path,
                    f.address.unwrap_or(acv_hal::dw9714::DEFAULT_ADDRESS),
                    pos,
                    f.slew.unwrap_or(0),
                    f.settle_us,
                )
                .map(LiveFocus::Dw9714)
                .map_err(|e| dev_err("focus")(e.to_string()))
            }
            _ => {
                let node_path = f.node.as_ref().map_or_else(|| camera.to_path_buf(), PathBuf::from);
                let node = ControlNode::open(&node_path).map_err(|e| dev_err("focus")(e.to_string()))?;
                let pos = FocusPositions {
                    infinity: f.infinity,
                    working: f.working,
                };
                let model = SettleModel {
                    base_us: f.settle_us,
                    per_unit_us: 0.0,
                    max_us: f.settle_us,
                };
                let r = match f.control {
                    None => V4l2Focus::new(node, pos, model),
                    Some(id) => V4l2Focus::with_control(node, id, pos, model),
                };
                r.map(LiveFocus::V4l2).map_err(|e| dev_err("focus")(e.to_string()))
            }
        }
    }

    /// The V4L2 sensor with a gain per channel: the LED state (on: autocollimation) picks the
    /// gain when the exposure of the next capture is set.
    pub struct GainSensor<P: MonoPixel> {
        pub inner: V4l2Sensor<P>,
        pub tap: Tap,
        pub gains: (Option<i64>, Option<i64>),
        pub applied: Option<i64>,
    }

    impl<P: MonoPixel> sensor::ErrorType for GainSensor<P> {
        type Error = acv_linux::sensor::SensorError;
    }

    impl<P: MonoPixel> ImageSensor for GainSensor<P> {
        type Pixel = P;

        fn set_format(&mut self, format: FrameFormat) -> Result<(), Self::Error> {
            self.inner.set_format(format)
        }

        fn format(&self) -> FrameFormat {
            self.inner.format()
        }

        fn set_exposure_us(&mut self, exposure_us: u32) -> Result<(), Self::Error> {
            let g = if self.tap.led_on() { self.gains.0 } else { self.gains.1 };
            if let Some(g) = g
                && self.applied != Some(g)
            {
                self.inner.camera().set_gain(g)?;
                self.applied = Some(g);
            }
            self.inner.set_exposure_us(exposure_us)
        }

        fn capture(&mut self, buf: &mut [P], timeout_us: u64) -> Result<FrameInfo, Self::Error> {
            self.inner.capture(buf, timeout_us)
        }
    }
}
