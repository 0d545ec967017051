//! Recording and replaying `acv run`: the taps that sit between the instrument driver and the
//! hardware, and the reader of a recording.
//!
//! A recording is a directory:
//!
//! | file | what |
//! | --- | --- |
//! | `log.jsonl` | one JSON object per line: a `header` (format, pixel container, mode), then every answer the driver received in order, each with its time `t_us` on the instrument's clock: `now` (a clock reading), `led`, `focus_move`, `focus_settled`, `exposure`, `capture` (frame file, timestamp, sequence number, or the error), and an `end` line (measurements, why the run ended) |
//! | `frames/NNNNNN.pgm` | every captured frame, lossless (PGM, or PNG), packed |
//! | `measurements.jsonl` | the measurement lines `acv run` printed |
//! | `system.toml` | the configuration the run used |
//!
//! The driver and the sequence are deterministic given those answers, so [`load_session`] turns
//! the log into an `acv_hal::doubles::session::Session` whose parts answer the same questions
//! the same way: the replay gives the same measurements bit for bit (`tests/run_replay.rs`).
//!
//! The taps ([`TapSensor`], [`TapLed`], [`TapFocus`], [`TapClock`]) also keep what the status
//! line and the measurement lines need: the frame sequence numbers by timestamp, the dropped
//! frames and timeouts, the LED state (which tells the channel for per-channel gains).

use std::cell::RefCell;
use std::collections::VecDeque;
use std::fs::File;
use std::io::{BufRead, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::rc::Rc;

use acv_core::image::Pixel;
use acv_core::sequence::FocusTarget;
use acv_core::time::Instant;
use acv_frames::Frame;
use acv_hal::doubles::session::{Answer, Captured, FrameSource};
use acv_hal::focus::{self, FocusActuator};
use acv_hal::sensor::{self, FrameFormat, FrameInfo, ImageSensor};
use acv_hal::{Monotonic, focus::Error as _, sensor::Error as _};
use embedded_hal::digital::{self, OutputPin};
use serde_json::{Value, json};

/// The recording format's version (the header's `version`).
pub const LOG_VERSION: u32 = 1;

/// Why a recording could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// A file could not be written or read.
    #[error("Io: {path}: {message}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        message: String,
    },
    /// A log line is malformed.
    #[error("Log: {path} line {line}: {message}")]
    Log {
        /// The log.
        path: PathBuf,
        /// 1-based line.
        line: usize,
        /// What is wrong.
        message: String,
    },
}

fn io(path: &Path) -> impl Fn(std::io::Error) -> RecordError + '_ {
    move |e| RecordError::Io {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}

/// Frame file format of a recording.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum FrameFormatFile {
    /// Binary PGM (fast to write; 16-bit for depths above 8).
    #[default]
    Pgm,
    /// PNG (smaller; slower to write).
    Png,
}

struct Recorder {
    dir: PathBuf,
    log: BufWriter<File>,
    ext: &'static str,
    frames: u64,
    error: Option<String>,
}

impl Recorder {
    fn line(&mut self, v: Value) {
        if self.error.is_some() {
            return;
        }
        if let Err(e) = writeln!(self.log, "{v}") {
            self.error = Some(format!("{}: {e}", self.dir.join("log.jsonl").display()));
        }
    }
}

/// What the taps keep (shared by the four taps of one run).
#[derive(Default)]
struct TapState {
    last_now: Option<Instant>,
    first_now: Option<Instant>,
    led_on: bool,
    captures: u64,
    dropped: u64,
    timeouts: u64,
    capture_errors: u64,
    skipped: u64,
    last_sequence: Option<u32>,
    history: VecDeque<(Instant, u32)>,
    rec: Option<Recorder>,
}

/// The shared state of the taps of one run.
#[derive(Clone, Default)]
pub struct Tap(Rc<RefCell<TapState>>);

/// Counters for the status line.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct TapCounts {
    /// Frames delivered.
    pub captures: u64,
    /// Captures that failed with a dropped frame.
    pub dropped: u64,
    /// Captures that timed out.
    pub timeouts: u64,
    /// Other capture failures.
    pub capture_errors: u64,
    /// Sensor frames between two delivered ones that were not delivered (sequence gaps: stale
    /// frames skipped by the adapter, or lost).
    pub skipped: u64,
    /// Instrument time from the first to the last clock reading, µs.
    pub elapsed_us: u64,
}

impl Tap {
    /// Taps that only count.
    pub fn new() -> Self {
        Tap::default()
    }

    /// Taps that also record into `dir` (created; must not hold a recording already), with the
    /// configuration text, the sensor format, the pixel container bits and the mode name in the
    /// header.
    pub fn recording(
        dir: &Path,
        config_text: &str,
        format: FrameFormat,
        pixel_bits: u8,
        mode: &str,
        frames: FrameFormatFile,
    ) -> Result<Self, RecordError> {
        std::fs::create_dir_all(dir.join("frames")).map_err(io(dir))?;
        let log_path = dir.join("log.jsonl");
        if log_path.exists() {
            return Err(RecordError::Io {
                path: log_path,
                message: "a recording is already there; choose an empty directory".into(),
            });
        }
        let cfg = dir.join("system.toml");
        std::fs::write(&cfg, config_text).map_err(io(&cfg))?;
        let log = BufWriter::new(File::create(&log_path).map_err(io(&log_path))?);
        let mut rec = Recorder {
            dir: dir.to_path_buf(),
            log,
            ext: match frames {
                FrameFormatFile::Pgm => "pgm",
                FrameFormatFile::Png => "png",
            },
            frames: 0,
            error: None,
        };
        rec.line(
            json!({"op": "header", "version": LOG_VERSION, "mode": mode, "pixel_bits": pixel_bits,
            "format": {"width": format.width, "height": format.height, "stride": format.stride, "bits": format.bits}}),
        );
        Ok(Tap(Rc::new(RefCell::new(TapState {
            rec: Some(rec),
            ..TapState::default()
        }))))
    }

    /// The counters.
    pub fn counts(&self) -> TapCounts {
        let s = self.0.borrow();
        TapCounts {
            captures: s.captures,
            dropped: s.dropped,
            timeouts: s.timeouts,
            capture_errors: s.capture_errors,
            skipped: s.skipped,
            elapsed_us: match (s.first_now, s.last_now) {
                (Some(a), Some(b)) => b.micros_since(a),
                _ => 0,
            },
        }
    }

    /// Whether the LED was last commanded on (the autocollimation channel).
    pub fn led_on(&self) -> bool {
        self.0.borrow().led_on
    }

    /// The sensor sequence number of the frame stamped `t` (among the last few).
    pub fn sequence_at(&self, t: Instant) -> Option<u32> {
        self.0
            .borrow()
            .history
            .iter()
            .rev()
            .find(|(s, _)| *s == t)
            .map(|&(_, q)| q)
    }

    /// The first recording error, if any (the run stops on it).
    pub fn record_error(&self) -> Option<String> {
        self.0.borrow().rec.as_ref().and_then(|r| r.error.clone())
    }

    /// Write the `end` line and flush the log.
    pub fn finish(&self, measurements: u64, reason: &str) -> Result<(), String> {
        let mut s = self.0.borrow_mut();
        let t = s.last_now.map(|t| t.as_micros());
        if let Some(r) = s.rec.as_mut() {
            r.line(json!({"op": "end", "t_us": t, "measurements": measurements, "reason": reason}));
            if let Err(e) = r.log.flush() {
                r.error.get_or_insert(e.to_string());
            }
            if let Some(e) = &r.error {
                return Err(e.clone());
            }
        }
        Ok(())
    }

    fn log(&self, mut v: Value) {
        let mut s = self.0.borrow_mut();
        let t = s.last_now.map(|t| t.as_micros());
        if let Some(r) = s.rec.as_mut() {
            v["t_us"] = json!(t);
            r.line(v);
        }
    }
}

fn target_name(t: FocusTarget) -> &'static str {
    match t {
        FocusTarget::Infinity => "infinity",
        FocusTarget::Working => "working",
    }
}

fn sensor_kind_name(k: sensor::ErrorKind) -> &'static str {
    match k {
        sensor::ErrorKind::Timeout => "Timeout",
        sensor::ErrorKind::Dropped => "Dropped",
        sensor::ErrorKind::Unsupported => "Unsupported",
        sensor::ErrorKind::BufferTooSmall => "BufferTooSmall",
        _ => "Other",
    }
}

fn sensor_kind(name: &str) -> sensor::ErrorKind {
    match name {
        "Timeout" => sensor::ErrorKind::Timeout,
        "Dropped" => sensor::ErrorKind::Dropped,
        "Unsupported" => sensor::ErrorKind::Unsupported,
        "BufferTooSmall" => sensor::ErrorKind::BufferTooSmall,
        _ => sensor::ErrorKind::Other,
    }
}

fn focus_kind_name(k: focus::ErrorKind) -> &'static str {
    match k {
        focus::ErrorKind::Fault => "Fault",
        focus::ErrorKind::OutOfRange => "OutOfRange",
        _ => "Other",
    }
}

fn focus_kind(name: &str) -> focus::ErrorKind {
    match name {
        "Fault" => focus::ErrorKind::Fault,
        "OutOfRange" => focus::ErrorKind::OutOfRange,
        _ => focus::ErrorKind::Other,
    }
}

/// The clock tap: every reading is logged (the replay hands them back in order).
pub struct TapClock<C>(pub C, pub Tap);

impl<C: Monotonic> Monotonic for TapClock<C> {
    fn now(&mut self) -> Instant {
        let t = self.0.now();
        {
            let mut s = self.1.0.borrow_mut();
            s.last_now = Some(t);
            s.first_now.get_or_insert(t);
        }
        self.1.log(json!({"op": "now"}));
        t
    }
}

/// The LED tap.
pub struct TapLed<L>(pub L, pub Tap);

impl<L: digital::ErrorType> digital::ErrorType for TapLed<L> {
    type Error = L::Error;
}

impl<L: OutputPin> TapLed<L> {
    fn switch(&mut self, on: bool) -> Result<(), L::Error> {
        let r = if on { self.0.set_high() } else { self.0.set_low() };
        self.1.0.borrow_mut().led_on = on;
        self.1.log(json!({"op": "led", "on": on, "ok": r.is_ok()}));
        r
    }
}

impl<L: OutputPin> OutputPin for TapLed<L> {
    fn set_low(&mut self) -> Result<(), L::Error> {
        self.switch(false)
    }

    fn set_high(&mut self) -> Result<(), L::Error> {
        self.switch(true)
    }
}

/// The focus tap.
pub struct TapFocus<F>(pub F, pub Tap);

impl<F: focus::ErrorType> focus::ErrorType for TapFocus<F> {
    type Error = F::Error;
}

impl<F: FocusActuator> FocusActuator for TapFocus<F> {
    fn move_to(&mut self, target: FocusTarget) -> Result<(), F::Error> {
        let r = self.0.move_to(target);
        let err = r.as_ref().err().map(|e| focus_kind_name(e.kind()));
        self.1
            .log(json!({"op": "focus_move", "target": target_name(target), "error": err}));
        r
    }

    fn is_settled(&mut self) -> Result<bool, F::Error> {
        let r = self.0.is_settled();
        match &r {
            Ok(b) => self.1.log(json!({"op": "focus_settled", "settled": b})),
            Err(e) => self
                .1
                .log(json!({"op": "focus_settled", "error": focus_kind_name(e.kind())})),
        }
        r
    }
}

/// The sensor tap: counts, keeps the sequence numbers and records every frame.
pub struct TapSensor<S>(pub S, pub Tap);

impl<S: sensor::ErrorType> sensor::ErrorType for TapSensor<S> {
    type Error = S::Error;
}

impl<S: ImageSensor> ImageSensor for TapSensor<S> {
    type Pixel = S::Pixel;

    fn set_format(&mut self, format: FrameFormat) -> Result<(), S::Error> {
        self.0.set_format(format)
    }

    fn format(&self) -> FrameFormat {
        self.0.format()
    }

    fn set_exposure_us(&mut self, exposure_us: u32) -> Result<(), S::Error> {
        let r = self.0.set_exposure_us(exposure_us);
        let err = r.as_ref().err().map(|e| sensor_kind_name(e.kind()));
        self.1.log(json!({"op": "exposure", "us": exposure_us, "error": err}));
        r
    }

    fn capture(&mut self, buf: &mut [S::Pixel], timeout_us: u64) -> Result<FrameInfo, S::Error> {
        let r = self.0.capture(buf, timeout_us);
        let mut s = self.1.0.borrow_mut();
        match &r {
            Err(e) => {
                match e.kind() {
                    sensor::ErrorKind::Dropped => s.dropped += 1,
                    sensor::ErrorKind::Timeout => s.timeouts += 1,
                    _ => s.capture_errors += 1,
                }
                drop(s);
                self.1
                    .log(json!({"op": "capture", "timeout_us": timeout_us, "error": sensor_kind_name(e.kind())}));
            }
            Ok(info) => {
                s.captures += 1;
                if let Some(q) = s.last_sequence
                    && info.sequence > q.wrapping_add(1)
                {
                    s.skipped += (info.sequence - q - 1) as u64;
                }
                s.last_sequence = Some(info.sequence);
                s.history.push_back((info.timestamp, info.sequence));
                if s.history.len() > 16 {
                    s.history.pop_front();
                }
                let file = match s.rec.as_mut() {
                    Some(rec) if rec.error.is_none() => {
                        let name = format!("frames/{:06}.{}", rec.frames, rec.ext);
                        rec.frames += 1;
                        let f = packed(buf, &info.format);
                        if let Err(e) = acv_frames::save_frame(rec.dir.join(&name), &f) {
                            rec.error = Some(format!("{name}: {e}"));
                        }
                        Some(name)
                    }
                    _ => None,
                };
                drop(s);
                let f = info.format;
                self.1
                    .log(json!({"op": "capture", "timeout_us": timeout_us, "frame": file,
                    "timestamp_us": info.timestamp.as_micros(), "sequence": info.sequence,
                    "width": f.width, "height": f.height, "stride": f.stride, "bits": f.bits}));
            }
        }
        r
    }
}

/// The frame in `buf` (rows `format.stride` apart) as a packed owned frame.
fn packed<P: Pixel>(buf: &[P], format: &FrameFormat) -> Frame {
    let (w, h, st) = (format.width as usize, format.height as usize, format.stride as usize);
    let mut data = Vec::with_capacity(w * h);
    for y in 0..h {
        data.extend(buf[y * st..y * st + w].iter().map(|p| p.to_u32() as u16));
    }
    Frame {
        width: format.width,
        height: format.height,
        bits: format.bits,
        data,
    }
}

/// A recording read back.
#[derive(Debug)]
pub struct Recording {
    /// The recorded answers, in order.
    pub answers: Vec<Answer>,
    /// The sensor format.
    pub format: FrameFormat,
    /// The pixel container: 8 or 16 bits.
    pub pixel_bits: u8,
    /// The mode's name.
    pub mode: String,
    /// The measurements of the run (from the `end` line; `None` if the run did not end cleanly).
    pub measurements: Option<u64>,
}

/// Read the recording in `dir` (its `log.jsonl`; frames are read when replayed).
pub fn load_session(dir: &Path) -> Result<Recording, RecordError> {
    let path = dir.join("log.jsonl");
    let f = File::open(&path).map_err(io(&path))?;
    let mut answers = Vec::new();
    let mut header = None;
    let mut measurements = None;
    for (k, line) in std::io::BufReader::new(f).lines().enumerate() {
        let line = line.map_err(io(&path))?;
        if line.trim().is_empty() {
            continue;
        }
        let bad = |message: &str| RecordError::Log {
            path: path.clone(),
            line: k + 1,
            message: message.to_owned(),
        };
        let v: Value = serde_json::from_str(&line).map_err(|e| bad(&e.to_string()))?;
        let u = |key: &str| {
            v[key]
                .as_u64()
                .ok_or_else(|| bad(&format!("{key} missing or not a number")))
        };
        let b = |key: &str| {
            v[key]
                .as_bool()
                .ok_or_else(|| bad(&format!("{key} missing or not a boolean")))
        };
        let err = |key: &str| v[key].as_str().map(str::to_owned);
        let fmt_of = |v: &Value| -> Result<FrameFormat, RecordError> {
            let g = |k: &str| {
                v[k].as_u64()
                    .and_then(|x| u32::try_from(x).ok())
                    .ok_or_else(|| bad(&format!("{k} missing or out of range")))
            };
            Ok(FrameFormat {
                width: g("width")?,
                height: g("height")?,
                stride: g("stride")?,
                bits: u8::try_from(g("bits")?).map_err(|_| bad("bits out of range"))?,
            })
        };
        match v["op"].as_str().unwrap_or("") {
            "header" => {
                if u("version")? != LOG_VERSION as u64 {
                    return Err(bad("unknown recording version"));
                }
                header = Some((
                    fmt_of(&v["format"])?,
                    u("pixel_bits")? as u8,
                    v["mode"].as_str().unwrap_or("4dof").to_owned(),
                ));
            }
            "now" => answers.push(Answer::Now(Instant::from_micros(u("t_us")?))),
            "led" => answers.push(Answer::Led {
                on: b("on")?,
                ok: b("ok")?,
            }),
            "focus_move" => {
                let target = match v["target"].as_str() {
                    Some("infinity") => FocusTarget::Infinity,
                    Some("working") => FocusTarget::Working,
                    _ => return Err(bad("target must be infinity or working")),
                };
                let result = match err("error") {
                    None => Ok(()),
                    Some(e) => Err(focus_kind(&e)),
                };
                answers.push(Answer::FocusMove { target, result });
            }
            "focus_settled" => answers.push(Answer::FocusSettled(match err("error") {
                Some(e) => Err(focus_kind(&e)),
                None => Ok(b("settled")?),
            })),
            "exposure" => answers.push(Answer::Exposure {
                us: u32::try_from(u("us")?).map_err(|_| bad("us out of range"))?,
                result: match err("error") {
                    None => Ok(()),
                    Some(e) => Err(sensor_kind(&e)),
                },
            }),
            "capture" => answers.push(Answer::Capture(match err("error") {
                Some(e) => Err(sensor_kind(&e)),
                None => {
                    let frame = v["frame"].as_str().ok_or_else(|| bad("frame missing"))?;
                    if frame.contains("..") || Path::new(frame).is_absolute() {
                        return Err(bad("frame must be a path inside the recording"));
                    }
                    Ok(Captured {
                        frame: FrameSource::File(dir.join(frame)),
                        info: FrameInfo {
                            timestamp: Instant::from_micros(u("timestamp_us")?),
                            format: fmt_of(&v)?,
                            sequence: u32::try_from(u("sequence")?).map_err(|_| bad("sequence out of range"))?,
                        },
                    })
                }
            })),
            "end" => measurements = Some(u("measurements")?),
            _ => return Err(bad("unknown op")),
        }
    }
    let (format, pixel_bits, mode) = header.ok_or_else(|| RecordError::Log {
        path: path.clone(),
        line: 1,
        message: "no header line".into(),
    })?;
    Ok(Recording {
        answers,
        format,
        pixel_bits,
        mode,
        measurements,
    })
}
