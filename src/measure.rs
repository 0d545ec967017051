//! `acv measure`: one 6-DOF measurement from an autocollimation frame and a photogrammetry
//! frame, the README's main job.
//!
//! A thin loop: `system.toml` ([`crate::config::SystemConfig`]) → the core's types → the
//! Sans-IO sequence ([`acv_core::sequence::measure_frames`]) → a report. The two files
//! go through the very state machine the instrument runs (`acv_hal::Instrument` drives the
//! same `Sequence` through the same `handle_frame` calls: spot → tilts → detection → fusion, the
//! same error mapping); `measure_frames` answers the LED, focus and wait actions at once on a
//! virtual clock, which is all a replay sensor would add here. Driving the `Instrument` over
//! `acv_hal`'s replay sensor would pull the test doubles into the host tool for no extra code
//! path (and needs one pixel type for both frames, which `measure_frames` needs too; see
//! [`Frames`]).
//!
//! Without arguments the bundled demo scene is measured (`fixtures/measure/demo/demo.json`,
//! found relative to the current directory, else to the crate's source directory as compiled)
//! and compared with its truth.

use std::path::{Path, PathBuf};

use acv_core::chessboard::{self, Corner, MAX_SIDE};
use acv_core::conventions::ARCSEC_PER_RAD;
use acv_core::image::ImageView;
use acv_core::math::{Mat3, Vec3};
use acv_core::pose::Pose;
use acv_core::resection::{CornerStatus, Mode};
use acv_core::rotation::euler_xyz;
use acv_core::sequence::{self, Artefact, CornerStore, Instant, Measurement, Sequence, SequenceConfig, SequenceError};
use acv_core::uncertainty::{PoseCovariance, PoseDifference, pose_difference};
use acv_frames::{Frame, FrameError, read_frame};
use serde_json::{Value, json};

use crate::budget::{self, Budget, BudgetError, Observation};
use crate::config::{ConfigError, CornerNoise, SystemConfig};
use crate::report::{Verdict, corner_status_json, correlation_json, keyed, screening_json, std_json, u_k2};

/// The demo's index file, relative to the repository root.
pub const DEMO_INDEX: &str = "fixtures/measure/demo/demo.json";

/// Command-line arguments of `acv measure`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The system configuration (system.toml). Without --config, --ac and --pg the bundled demo
    /// scene is measured.
    #[arg(long, value_name = "FILE", requires_all = ["ac", "pg"])]
    pub config: Option<PathBuf>,
    /// The autocollimation frame (LED on, focus at infinity): PGM, PNG, JPEG or TIFF.
    #[arg(long, value_name = "FILE", requires_all = ["config", "pg"])]
    pub ac: Option<PathBuf>,
    /// The photogrammetry frame (LED off, working focus): PGM, PNG, JPEG or TIFF.
    #[arg(long, value_name = "FILE", requires_all = ["config", "ac"])]
    pub pg: Option<PathBuf>,
    /// Fusion: 4dof (the paper's: tilts fixed by the autocollimator), 6dof (tilts reported but
    /// not used) or soft (tilts as a prior).
    #[arg(long, value_enum, default_value_t = ModeArg::FOUR_DOF)]
    pub mode: ModeArg,
    /// One JSON object (the `acv resect` key conventions; usable in `acv compare`'s poses JSON).
    #[arg(long, conflicts_with = "csv")]
    pub json: bool,
    /// One CSV header line and one row.
    #[arg(long)]
    pub csv: bool,
    /// A position label, written as "position" (JSON) or the first column (CSV), so that the
    /// outputs of several positions form `acv compare`'s poses JSON.
    #[arg(long, value_name = "LABEL")]
    pub position: Option<String>,
    /// Report a result that fails its consistency tests (with its "consistency" and U scaled by
    /// the Birge ratio where that is honest) instead of failing.
    #[arg(long)]
    pub keep_inconsistent: bool,
    /// Refuse (exit 1, LinearisationInvalid) a result whose first-order covariance is not valid
    /// (6-DOF planar ambiguity, curved cost) instead of reporting it with the covering U.
    #[arg(long)]
    pub refuse_nonlinear: bool,
}

/// `--mode`: the core's [`Mode`] on the command line, with its names from [`Mode::name`] (the
/// one name table), listed in the order the help has always shown them.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ModeArg(pub Mode);

impl ModeArg {
    /// The paper's 4-DOF resection (the default).
    pub const FOUR_DOF: ModeArg = ModeArg(Mode::FourDof);

    fn core(self) -> Mode {
        self.0
    }
}

impl clap::ValueEnum for ModeArg {
    fn value_variants<'a>() -> &'a [Self] {
        &[ModeArg(Mode::FourDof), ModeArg(Mode::SixDof), ModeArg(Mode::Soft)]
    }

    fn to_possible_value(&self) -> Option<clap::builder::PossibleValue> {
        let help = match self.0 {
            Mode::FourDof => "The paper's 4-DOF resection",
            Mode::SixDof => "Plain 6-DOF resection",
            Mode::Soft => "6-DOF with the tilt prior",
        };
        Some(clap::builder::PossibleValue::new(self.0.name()).help(help))
    }
}

/// Why `acv measure` gave no pose. Each message starts with the error's name.
#[derive(Debug, thiserror::Error)]
pub enum MeasureError {
    /// The demo's index file or its truth could not be found or read.
    #[error("Demo: {0}")]
    Demo(String),
    /// The system configuration was refused.
    #[error("Config: {0}")]
    Config(#[from] ConfigError),
    /// A frame could not be read or decoded.
    #[error("{0}")]
    Frame(#[from] FrameError),
    /// A frame's size differs from `[camera]`.
    #[error("SizeMismatch: {name}: {width}x{height} px, [camera] says {expected_width}x{expected_height}")]
    SizeMismatch {
        /// The file.
        name: String,
        /// Its width, px.
        width: usize,
        /// Its height, px.
        height: usize,
        /// `[camera] width`.
        expected_width: u32,
        /// `[camera] height`.
        expected_height: u32,
    },
    /// The sequence refused the configuration (points, sigma, buffers).
    #[error("SequenceConfig: {0:?}: {0}")]
    SequenceConfig(sequence::ConfigError),
    /// The measurement failed: no spot, several spots, saturated, board not found, ambiguous or
    /// partly visible, resection failure, …
    #[error("{0:?}: {0}")]
    Sequence(SequenceError),
    /// The noise estimate from the residuals is not usable (no degrees of freedom, or zero).
    #[error("NoiseEstimate: {0}")]
    NoiseEstimate(String),
    /// A calibration uncertainty could not be propagated (a re-solve with a calibration moved
    /// by 1σ failed): no U is reported rather than one without it.
    #[error("{0}")]
    Budget(#[from] BudgetError),
    /// The result contradicts its model: the message names the failing test and its numbers
    /// ([`Verdict::message`]); `--keep-inconsistent` reports it instead.
    #[error("{0}")]
    Inconsistent(String),
    /// The first-order covariance is not valid and `--refuse-nonlinear` asked for a refusal
    /// ([`crate::report::linearisation_message`]).
    #[error("{0}")]
    LinearisationInvalid(String),
}

/// The two frames with one pixel type (the sequence takes one). An 8-bit frame beside a deeper
/// one stays `u16` keeping its 8 significant bits (so its saturation level stays 255).
enum Frames {
    U8(Vec<u8>, Vec<u8>),
    U16(Vec<u16>, Vec<u16>),
}

/// The files of one measurement: `--config`/`--ac`/`--pg`, or the demo's.
pub struct Inputs {
    /// The system configuration.
    pub config: PathBuf,
    /// The autocollimation frame.
    pub ac: PathBuf,
    /// The photogrammetry frame.
    pub pg: PathBuf,
    /// The demo's truth file (demo only).
    pub truth: Option<PathBuf>,
}

/// The truth of the demo scene (`truth.json`).
pub struct Truth {
    /// The true pose.
    pub pose: Pose,
    /// The true tilt theta, arcsec.
    pub theta_arcsec: f64,
    /// The true tilt psi, arcsec.
    pub psi_arcsec: f64,
}

/// Locate the demo: `fixtures/measure/demo/demo.json` relative to the current directory (a
/// fresh clone, `cargo run` from the repository root), else relative to this crate's source
/// directory as it was compiled (`cargo run` from a subdirectory of the clone).
pub fn demo_index() -> Result<PathBuf, MeasureError> {
    let here = PathBuf::from(DEMO_INDEX);
    if here.is_file() {
        return Ok(here);
    }
    let built = Path::new(env!("CARGO_MANIFEST_DIR")).join(DEMO_INDEX);
    if built.is_file() {
        return Ok(built);
    }
    Err(MeasureError::Demo(format!(
        "{DEMO_INDEX} not found in the current directory nor in the source tree: run from the repository root, or give --config, --ac and --pg"
    )))
}

/// `base/rel` with `..` after a normal component removed lexically (`a/b/../c` → `a/c`), so the
/// report names the demo's frames as `fixtures/frames/…`. Only the demo's own relative paths go
/// through here; no link is resolved.
fn lexical_join(base: &Path, rel: &str) -> PathBuf {
    use std::path::Component;
    let mut out: Vec<Component<'_>> = Vec::new();
    let joined = base.join(rel);
    for c in joined.components() {
        match (c, out.last()) {
            (Component::ParentDir, Some(Component::Normal(_))) => {
                out.pop();
            }
            (Component::CurDir, _) => {}
            _ => out.push(c),
        }
    }
    out.iter().collect()
}

/// The bundled demo's files, named by its index ([`demo_index`]): the frames and the truth
/// are given relative to the index file.
pub fn demo_inputs() -> Result<Inputs, MeasureError> {
    let index = demo_index()?;
    let text =
        crate::limits::read_to_string(&index).map_err(|e| MeasureError::Demo(format!("{}: {e}", index.display())))?;
    let v: Value = serde_json::from_str(&text).map_err(|e| MeasureError::Demo(format!("{}: {e}", index.display())))?;
    let base = index.parent().unwrap_or(Path::new("."));
    let path = |key: &str| {
        v.get(key)
            .and_then(Value::as_str)
            .map(|s| lexical_join(base, s))
            .ok_or_else(|| MeasureError::Demo(format!("{}: \"{key}\" (a path) missing", index.display())))
    };
    Ok(Inputs {
        config: path("config")?,
        ac: path("ac")?,
        pg: path("pg")?,
        truth: Some(path("truth")?),
    })
}

/// Read a truth file (`R`, `t_mm`, `theta_arcsec`, `psi_arcsec`; acv-sim's truth keys).
pub fn read_truth(path: &Path) -> Result<Truth, MeasureError> {
    let bad = |m: String| MeasureError::Demo(format!("{}: {m}", path.display()));
    let text = crate::limits::read_to_string(path).map_err(|e| bad(e.to_string()))?;
    let v: Value = serde_json::from_str(&text).map_err(|e| bad(e.to_string()))?;
    let f = |x: &Value| x.as_f64().filter(|x| x.is_finite());
    let r = v
        .get("R")
        .and_then(Value::as_array)
        .filter(|a| a.len() == 3)
        .ok_or_else(|| bad("\"R\" (3x3) missing".into()))?;
    let mut m = Mat3::zeros();
    for (i, row) in r.iter().enumerate() {
        let row = row
            .as_array()
            .filter(|a| a.len() == 3)
            .ok_or_else(|| bad("\"R\" (3x3) malformed".into()))?;
        for (j, x) in row.iter().enumerate() {
            m[(i, j)] = f(x).ok_or_else(|| bad("\"R\" not finite".into()))?;
        }
    }
    let t = v
        .get("t_mm")
        .and_then(Value::as_array)
        .filter(|a| a.len() == 3)
        .and_then(|a| Some([f(&a[0])?, f(&a[1])?, f(&a[2])?]))
        .ok_or_else(|| bad("\"t_mm\" (3 numbers) missing".into()))?;
    let num = |k: &str| v.get(k).and_then(f).ok_or_else(|| bad(format!("\"{k}\" missing")));
    Ok(Truth {
        pose: Pose {
            r: m,
            t_mm: Vec3::from(t),
        },
        theta_arcsec: num("theta_arcsec")?,
        psi_arcsec: num("psi_arcsec")?,
    })
}

fn load_frame(path: &Path, cfg: &SystemConfig) -> Result<Frame, MeasureError> {
    let f = read_frame(path)?;
    if f.width != cfg.camera.width || f.height != cfg.camera.height {
        return Err(MeasureError::SizeMismatch {
            name: path.display().to_string(),
            width: f.width as usize,
            height: f.height as usize,
            expected_width: cfg.camera.width,
            expected_height: cfg.camera.height,
        });
    }
    Ok(f)
}

/// How the corner noise of the result was obtained.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum NoiseSource {
    /// `[noise] sigma_px` as configured.
    Config,
    /// `sigma_px = "estimate"`: from the residuals of a first fit.
    Estimate,
}

/// One measurement with what the report needs.
pub struct Outcome {
    /// The sequence's measurement.
    pub m: Measurement,
    /// How `m.sigma_px` was obtained.
    pub noise: NoiseSource,
    /// Tilt characterisation, arcsec.
    pub sigma_tilt_arcsec: f64,
    /// The detected corners (row-major `(j, i)`), with the detector's quality.
    pub corners: Vec<Corner>,
    /// The resection's screening outcome per corner, in the same order.
    pub status: Vec<CornerStatus>,
    /// The consistency tests of the result (of its statistical part: see [`crate::budget`]).
    pub verdict: Verdict,
    /// The uncertainty budget: the statistical part and every configured calibration
    /// uncertainty, with their total (what U reports).
    pub budget: Budget,
}

impl Outcome {
    /// A measurement without its per-corner records (`acv run` prints none) with its budget:
    /// its verdict from `m`.
    pub fn without_corners(m: &Measurement, noise: NoiseSource, sigma_tilt_arcsec: f64, budget: Budget) -> Outcome {
        let verdict = Verdict::with_tilt(m.fit_test, m.agreement);
        Outcome {
            m: *m,
            noise,
            sigma_tilt_arcsec,
            corners: Vec::new(),
            status: Vec::new(),
            verdict,
            budget,
        }
    }
}

/// One run of the sequence: the measurement and the per-corner records.
struct Run {
    m: Measurement,
    corners: Vec<Corner>,
    status: Vec<CornerStatus>,
}

/// Run the sequence once on the two frames with corner noise `sigma_px` (`None`: the
/// detector's RMS corner sigma).
fn run_sequence<P: acv_core::image::Pixel>(
    cfg: &SystemConfig,
    mode: Mode,
    sigma_px: Option<f64>,
    ac: &ImageView<'_, P>,
    pg: &ImageView<'_, P>,
) -> Result<Run, MeasureError> {
    let artefact = Artefact {
        board: cfg.board,
        points_mm: &cfg.points_mm,
        normal_artefact: cfg.mirror_normal_artefact,
    };
    let mut sc = SequenceConfig::new(cfg.camera.intrinsics, cfg.autocollimator, cfg.sigma_tilt_rad);
    sc.mode = mode;
    sc.sigma_px = sigma_px;
    sc.spot = cfg.spot;
    let mut scratch = vec![0.0f32; chessboard::scratch_len(pg.width(), pg.height())];
    let mut store = Box::<CornerStore<{ MAX_SIDE * MAX_SIDE }>>::default();
    let mut seq = Sequence::new(sc, artefact, store.buffers(&mut scratch)).map_err(MeasureError::SequenceConfig)?;
    let m = sequence::measure_frames(&mut seq, Instant::from_micros(0), ac, pg)
        .map_err(|e| MeasureError::Sequence(e.sequence_error()))?;
    let n = cfg.board.corners();
    Ok(Run {
        m,
        corners: store.corners()[..n].to_vec(),
        status: store.status()[..n].to_vec(),
    })
}

/// The corner noise from the residuals of a fit: `σ² = Σ r² / dof`, with `Σ r² = 2N · rms²`
/// and the fit's degrees of freedom (`2N − 6`, `2N − 4`; soft: `2N + 2 − 6`, its two prior
/// residuals counted).
pub fn sigma_from_residuals(m: &Measurement) -> Result<f64, MeasureError> {
    let n2 = 2.0 * m.screening.used as f64;
    let dof = m.resection.dof as f64;
    let s = (n2 * m.resection.rms_px * m.resection.rms_px / dof).sqrt();
    if dof < 1.0 || !s.is_finite() || s <= 0.0 {
        return Err(MeasureError::NoiseEstimate(format!(
            "no usable estimate from {} residuals with {} degrees of freedom (rms {} px)",
            n2, dof, m.resection.rms_px
        )));
    }
    Ok(s)
}

fn measure_views<P: acv_core::image::Pixel>(
    cfg: &SystemConfig,
    mode: Mode,
    ac: &ImageView<'_, P>,
    pg: &ImageView<'_, P>,
) -> Result<(Run, NoiseSource), MeasureError> {
    match cfg.noise {
        CornerNoise::SigmaPx(s) => Ok((run_sequence(cfg, mode, Some(s), ac, pg)?, NoiseSource::Config)),
        CornerNoise::Estimate => {
            // Two passes: the pose of 6-DOF and 4-DOF does not depend on the weight, but the
            // covariance's image part and the soft fusion's balance do.
            let first = run_sequence(cfg, mode, None, ac, pg)?;
            let s = sigma_from_residuals(&first.m)?;
            Ok((run_sequence(cfg, mode, Some(s), ac, pg)?, NoiseSource::Estimate))
        }
    }
}

/// Measure a pair of frames with a loaded configuration.
pub fn measure(cfg: &SystemConfig, mode: Mode, ac_path: &Path, pg_path: &Path) -> Result<Outcome, MeasureError> {
    let ac = load_frame(ac_path, cfg)?;
    let pg = load_frame(pg_path, cfg)?;
    let (w, h) = (ac.width as usize, ac.height as usize);
    let (ac_bits, pg_bits) = (ac.bits, pg.bits);
    let frames = match (ac.to_u8(), pg.to_u8()) {
        (Some(a), Some(p)) => Frames::U8(a, p),
        _ => Frames::U16(ac.data, pg.data),
    };
    let (ac_name, pg_name) = (ac_path.display().to_string(), pg_path.display().to_string());
    let view_err = |name: &str| {
        let name = name.to_string();
        move |source| FrameError::Image {
            path: name.clone(),
            source,
        }
    };
    let (run, noise) = match &frames {
        Frames::U8(a, p) => {
            let av = ImageView::packed(a, w, h)
                .and_then(|v| v.with_bits(ac_bits))
                .map_err(view_err(&ac_name))?;
            let pv = ImageView::packed(p, w, h)
                .and_then(|v| v.with_bits(pg_bits))
                .map_err(view_err(&pg_name))?;
            measure_views(cfg, mode, &av, &pv)?
        }
        Frames::U16(a, p) => {
            let av = ImageView::packed(a, w, h)
                .and_then(|v| v.with_bits(ac_bits))
                .map_err(view_err(&ac_name))?;
            let pv = ImageView::packed(p, w, h)
                .and_then(|v| v.with_bits(pg_bits))
                .map_err(view_err(&pg_name))?;
            measure_views(cfg, mode, &av, &pv)?
        }
    };
    let m = run.m;
    let verdict = Verdict::with_tilt(m.fit_test, m.agreement);
    let obs = observation(&m, &run.corners, &run.status);
    let budget = budget::budget(cfg, &obs, statistical_covariance(&m, &verdict))?;
    Ok(Outcome {
        m,
        noise,
        sigma_tilt_arcsec: cfg.sigma_tilt_arcsec(),
        corners: run.corners,
        status: run.status,
        verdict,
        budget,
    })
}

/// What the estimator saw in a measurement, for re-solving it with a moved calibration
/// ([`crate::budget`]): the corners with the screening's weights, the spot, the tilts and sigmas
/// used, the pose.
pub fn observation(m: &Measurement, corners: &[Corner], status: &[CornerStatus]) -> Observation {
    Observation {
        mode: m.mode(),
        pixels: corners.iter().map(|c| [c.x, c.y]).collect(),
        weights: status.iter().map(|s| if s.used() { s.weight } else { 0.0 }).collect(),
        sigma_px: m.sigma_px,
        spot_px: m.spot.centre(),
        spot_cov_px2: m.spot.covariance(),
        tilts_rad: [m.tilts.theta_rad, m.tilts.psi_rad],
        sigma_tilt_used_rad: m.tilts.sigma_used_rad,
        pose: *m.pose(),
    }
}

/// The statistical part of U: the resection's covariance scaled by the verdict's factor
/// ([`Verdict::u_scale`]; 1 unless the result is inconsistent and kept).
pub fn statistical_covariance(m: &Measurement, verdict: &Verdict) -> PoseCovariance {
    let (k, _) = verdict.u_scale();
    let c = m.covariance();
    PoseCovariance {
        frame_a: c.frame_a * (k * k),
        frame_b: c.frame_b * (k * k),
    }
}

/// Measure the bundled demo scene in `mode`: the library form of `acv measure` without
/// arguments, with the truth to compare against.
pub fn measure_demo(mode: ModeArg) -> Result<(Outcome, Truth), MeasureError> {
    let inputs = demo_inputs()?;
    let cfg = SystemConfig::load(&inputs.config)?;
    let truth = inputs.truth.as_deref().map(read_truth).transpose()?;
    let truth = truth.ok_or_else(|| MeasureError::Demo("the demo index names no truth".into()))?;
    Ok((measure(&cfg, mode.core(), &inputs.ac, &inputs.pg)?, truth))
}

fn euler_deg(r: &Mat3) -> [f64; 3] {
    let (rx, ry, rz) = euler_xyz(r);
    [rx.to_degrees(), ry.to_degrees(), rz.to_degrees()]
}

/// The `--json` object.
pub fn result_json(o: &Outcome, position: Option<&str>, truth: Option<&Truth>) -> Value {
    let m = &o.m;
    let r = &m.resection;
    let cov = scaled_covariance(o);
    let cov = &cov;
    let s = &m.spot;
    let pose = m.pose();
    let mut v = json!({
        "R": (0..3).map(|i| (0..3).map(|j| pose.r[(i, j)]).collect::<Vec<_>>()).collect::<Vec<_>>(),
        "t_mm": [pose.t_mm.x, pose.t_mm.y, pose.t_mm.z],
        "euler_deg": euler_deg(&pose.r),
        "mode": r.mode.name(),
        "std_a": std_json(&cov.frame_a),
        "std_b": std_json(&cov.frame_b),
        "u_k2_a": keyed(&u_k2(&cov.frame_a)),
        "u_k2_b": keyed(&u_k2(&cov.frame_b)),
        "correlation_a": correlation_json(&cov.frame_a),
        "correlation_b": correlation_json(&cov.frame_b),
        "theta_arcsec": m.tilts.theta_rad * ARCSEC_PER_RAD,
        "psi_arcsec": m.tilts.psi_rad * ARCSEC_PER_RAD,
        "sigma_theta_arcsec": m.tilts.sigma_theta_rad * ARCSEC_PER_RAD,
        "sigma_psi_arcsec": m.tilts.sigma_psi_rad * ARCSEC_PER_RAD,
        "sigma_tilt_used_arcsec": m.tilts.sigma_used_rad * ARCSEC_PER_RAD,
        "u_covers": o.budget.covers(),
        "u_excludes": o.budget.excludes(),
        "sigma_tilt_config_arcsec": o.sigma_tilt_arcsec,
        "normal_camera": [m.tilts.normal_camera.x, m.tilts.normal_camera.y, m.tilts.normal_camera.z],
        "rms_px": r.rms_px,
        "chi2": r.chi2,
        "dof": r.dof,
        "iterations": r.iterations,
        "termination": format!("{:?}", r.termination),
        "ambiguity_ratio": r.ambiguity_ratio.filter(|x| x.is_finite()).map(|x| json!(x)).unwrap_or(Value::Null),
        "sigma_px": m.sigma_px,
        "sigma_px_source": match o.noise { NoiseSource::Config => "config", NoiseSource::Estimate => "estimate" },
        "quality": {
            "spot": {
                "x_px": s.x_px, "y_px": s.y_px,
                "sigma_x_px": s.var_x_px2.max(0.0).sqrt(), "sigma_y_px": s.var_y_px2.max(0.0).sqrt(),
                "snr": s.snr, "width_px": s.width_px, "flux_dn": s.flux_dn, "peak_dn": s.peak_dn,
                "background_dn": s.background_dn, "noise_dn": s.noise_dn, "reduced_chi2": s.reduced_chi2,
                "pixels_fitted": s.pixels_fitted,
            },
            "board": {
                "corners": m.board.count, "square_px": m.board.square_px,
                "rms_sigma_px": m.board.rms_sigma_px, "decimation": m.board.decimation,
                "flagged": m.board.flagged,
            },
        },
        "screening": screening_json(&m.screening),
        "corners": corners_json(o),
        "consistency": o.verdict.json(),
    });
    v["budget"] = budget_json(&o.budget);
    if !o.budget.source_names.is_empty() {
        v["calibration_jacobian"] = calibration_jacobian_json(&o.budget);
    }
    v["linearisation"] = json!(crate::report::linearisation_status(r));
    v["linearisation_test"] = crate::report::linearisation_json(r);
    if let Some(p) = position {
        v["position"] = json!(p);
    }
    if let Some(t) = truth {
        let PoseDifference {
            frame_a: da,
            frame_b: db,
        } = pose_difference(pose, &t.pose);
        let ua = u_k2(&cov.frame_a);
        let ub = u_k2(&cov.frame_b);
        let ratio = |d: &[f64; 6], u: &[f64; 6]| -> [f64; 6] { std::array::from_fn(|k| d[k] / u[k]) };
        v["truth"] = json!({
            "R": (0..3).map(|i| (0..3).map(|j| t.pose.r[(i, j)]).collect::<Vec<_>>()).collect::<Vec<_>>(),
            "t_mm": [t.pose.t_mm.x, t.pose.t_mm.y, t.pose.t_mm.z],
            "theta_arcsec": t.theta_arcsec, "psi_arcsec": t.psi_arcsec,
            "diff_a": keyed(&da), "diff_b": keyed(&db),
            "diff_over_u_a": keyed(&ratio(&da, &ua)), "diff_over_u_b": keyed(&ratio(&db, &ub)),
            "diff_theta_arcsec": m.tilts.theta_rad * ARCSEC_PER_RAD - t.theta_arcsec,
            "diff_psi_arcsec": m.tilts.psi_rad * ARCSEC_PER_RAD - t.psi_arcsec,
        });
    }
    v
}

/// The pose covariance as reported: the budget's total (the statistical part scaled by the
/// verdict's factor, [`Verdict::u_scale`], plus every configured calibration component).
pub fn scaled_covariance(o: &Outcome) -> PoseCovariance {
    o.budget.total
}

/// `{"statistical": {"a": {six keys}, "b": {six keys}}, "camera_intrinsics": ..., ...}`: the
/// standard uncertainty (k = 1, µm and arcsec) each configured component contributes; the
/// total's are `std_a` / `std_b` (their root sum of squares per DOF).
pub fn budget_json(b: &Budget) -> Value {
    let mut o = serde_json::Map::new();
    for (c, cov) in &b.components {
        o.insert(
            c.key().to_string(),
            json!({"a": std_json(&cov.frame_a), "b": std_json(&cov.frame_b)}),
        );
    }
    Value::Object(o)
}

/// `{"sources": [name...], "a": [[six values]...], "b": [...]}`: per independent unit source of
/// the calibration, the pose change (µm, arcsec; report order) for +1σ of it. Two measurements
/// with the same `system.toml` share these sources, so the covariance between their poses is
/// `G_k G_lᵀ` (what `acv compare` uses for relative motions).
pub fn calibration_jacobian_json(b: &Budget) -> Value {
    json!({
        "sources": b.source_names,
        "a": b.sensitivity_a,
        "b": b.sensitivity_b,
    })
}

/// Every corner: its label, position, the detector's sigma and flags, and the screening's
/// outcome (residual, sigma used, weight, used, rejected with the reason).
pub fn corners_json(o: &Outcome) -> Vec<Value> {
    o.corners
        .iter()
        .zip(&o.status)
        .map(|(c, s)| {
            let mut v = corner_status_json(s, c.quality.flags);
            v["i"] = json!(c.i);
            v["j"] = json!(c.j);
            v["x"] = json!(c.x);
            v["y"] = json!(c.y);
            v["sigma_px"] = json!(c.sigma_px);
            v
        })
        .collect()
}

/// The `--csv` header.
pub const CSV_HEADER: &str = "position,mode,tx_mm,ty_mm,tz_mm,rx_deg,ry_deg,rz_deg,\
u_a_tx_um,u_a_ty_um,u_a_tz_um,u_a_rx_arcsec,u_a_ry_arcsec,u_a_rz_arcsec,\
u_b_tx_um,u_b_ty_um,u_b_tz_um,u_b_rx_arcsec,u_b_ry_arcsec,u_b_rz_arcsec,\
theta_arcsec,psi_arcsec,rms_px,sigma_px,corners,spot_snr,rejected,verdict,linearisation";

/// The `--csv` output: the header and one row (U at k = 2; floats round-trip exactly).
pub fn result_csv(o: &Outcome, position: Option<&str>) -> String {
    let m = &o.m;
    let p = m.pose();
    let e = euler_deg(&p.r);
    let mut f: Vec<f64> = vec![p.t_mm.x, p.t_mm.y, p.t_mm.z, e[0], e[1], e[2]];
    let cov = scaled_covariance(o);
    f.extend(u_k2(&cov.frame_a));
    f.extend(u_k2(&cov.frame_b));
    f.extend([
        m.tilts.theta_rad * ARCSEC_PER_RAD,
        m.tilts.psi_rad * ARCSEC_PER_RAD,
        m.resection.rms_px,
        m.sigma_px,
    ]);
    let nums: Vec<String> = f.iter().map(|x| format!("{x:?}")).collect();
    format!(
        "{CSV_HEADER}\n{},{},{},{},{:?},{},{},{}",
        crate::csv_out::field(position.unwrap_or("")),
        m.mode().name(),
        nums.join(","),
        m.board.count,
        m.spot.snr,
        m.screening.rejected,
        if o.verdict.ok() { "ok" } else { "inconsistent" },
        crate::report::linearisation_status(&m.resection)
    )
}

/// The budget per DOF in the text report: each component's U (k = 2) in both frames, and what
/// U covers and leaves out.
pub fn budget_text(b: &Budget) -> String {
    let mut s = String::new();
    if b.components.len() > 1 {
        s += "budget, U (k = 2) per component (the total is their root sum of squares)\n";
        for (name, pick) in [("frame A", 0usize), ("frame B", 1)] {
            s += &format!("  {name}\n");
            for (c, cov) in &b.components {
                let cv = if pick == 0 { &cov.frame_a } else { &cov.frame_b };
                s += &row(&format!("  {}", c.label()), &u_k2(cv), [2, 2]);
                s += "\n";
            }
        }
    }
    let missing: Vec<String> = b
        .missing
        .iter()
        .map(|c| format!("{} ({})", c.covers().join(", "), c.config_key()))
        .collect();
    s += &if missing.is_empty() {
        format!(
            "  U covers: {}; no component of the budget is missing\n\n",
            b.covers().join(", ")
        )
    } else {
        format!(
            "  U covers: {}; not in it: {}\n\n",
            b.covers().join(", "),
            missing.join(", ")
        )
    };
    s
}

fn row(label: &str, v: &[f64; 6], prec: [usize; 2]) -> String {
    let mut s = format!("  {label:<22}");
    for (k, x) in v.iter().enumerate() {
        let p = if k < 3 { prec[0] } else { prec[1] };
        s += &format!("{x:>11.p$}");
    }
    s
}

/// The human-readable report.
pub fn result_text(o: &Outcome, what: &str, truth: Option<&Truth>) -> String {
    let m = &o.m;
    let p = m.pose();
    let cov = scaled_covariance(o);
    let e = euler_deg(&p.r);
    let ua = u_k2(&cov.frame_a);
    let ub = u_k2(&cov.frame_b);
    let arc = ARCSEC_PER_RAD;
    let mut s = String::new();
    s += &format!("acv measure: {what}\n");
    s += &format!(
        "mode {}   corners {}   sigma_px {:.5} ({})   rms_px {:.5}   chi2/dof {:.2}/{}\n\n",
        m.mode().name(),
        m.board.count,
        m.sigma_px,
        match o.noise {
            NoiseSource::Config => "config",
            NoiseSource::Estimate => "estimated from the residuals",
        },
        m.resection.rms_px,
        m.resection.chi2,
        m.resection.dof
    );
    s += "pose (artefact -> camera, X_c = R X_a + t; Euler R = Rz(rz) Ry(ry) Rx(rx))\n";
    s += &format!("  t_mm   {:>14.6} {:>14.6} {:>14.6}\n", p.t_mm.x, p.t_mm.y, p.t_mm.z);
    s += &format!(
        "  euler  rx {:.6} deg   ry {:.6} deg   rz {:.6} deg\n\n",
        e[0], e[1], e[2]
    );
    // 6-DOF fits the image alone: the tilt sigma is not used there, so it is not printed as if.
    let used = if m.mode() == acv_core::resection::Mode::SixDof {
        "not used by the 6-DOF fit".to_string()
    } else {
        format!("used in the fit {:.3} arcsec per tilt", m.tilts.sigma_used_rad * arc)
    };
    s += &format!(
        "tilts    theta {:+.3} arcsec   psi {:+.3} arcsec   (spot statistics {:.3} / {:.3} arcsec; {used})\n\n",
        m.tilts.theta_rad * arc,
        m.tilts.psi_rad * arc,
        m.tilts.sigma_theta_rad * arc,
        m.tilts.sigma_psi_rad * arc,
    );
    s += "U (k = 2)                    tx um      ty um      tz um  rx arcsec  ry arcsec  rz arcsec\n";
    s += &row("frame A (artefact)", &ua, [2, 2]);
    s += "\n";
    s += &row("frame B (camera centre)", &ub, [2, 2]);
    s += "\n";
    s += &budget_text(&o.budget);
    s += &format!(
        "quality  spot: SNR {:.0}, width {:.2} px, peak {:.0} DN, reduced chi2 {:.2}, at ({:.3}, {:.3}) px\n",
        m.spot.snr, m.spot.width_px, m.spot.peak_dn, m.spot.reduced_chi2, m.spot.x_px, m.spot.y_px
    );
    s += &format!(
        "         board: {} corners, square {:.1} px, RMS corner sigma {:.5} px, decimation {}\n",
        m.board.count, m.board.square_px, m.board.rms_sigma_px, m.board.decimation
    );
    let sc = &m.screening;
    s += &format!(
        "         corners: {} used, {} rejected (limit {:.2} sigma, worst kept {:.2} sigma), {} flagged by the detector, {} down-weighted, robust scale {:.2}{}\n",
        sc.used,
        sc.rejected,
        sc.limit_sigmas,
        sc.worst_sigmas,
        m.board.flagged,
        sc.down_weighted,
        sc.robust_scale,
        if sc.screened {
            ""
        } else {
            " (no rejection tried: the bulk disagrees with the noise model)"
        }
    );
    for (c, st) in o.corners.iter().zip(&o.status).filter(|(_, st)| !st.used()) {
        s += &format!(
            "         rejected ({}, {}): residual ({:+.3}, {:+.3}) px = {:.1} sigma ({})\n",
            c.i,
            c.j,
            st.residual_px[0],
            st.residual_px[1],
            st.normalised,
            st.rejected.map(|r| r.name()).unwrap_or("")
        );
    }
    s += &o.verdict.text();
    s += "\n";
    s += &crate::report::linearisation_text(&m.resection);
    s += "\n";
    if let Some(t) = truth {
        let PoseDifference {
            frame_a: da,
            frame_b: db,
        } = pose_difference(p, &t.pose);
        s += "\ndifference to the truth (estimate - truth)\n";
        s += "                             tx um      ty um      tz um  rx arcsec  ry arcsec  rz arcsec\n";
        s += &row("frame A", &da, [2, 3]);
        s += "\n";
        s += &row("  / U", &std::array::from_fn(|k| da[k] / ua[k]), [3, 3]);
        s += "\n";
        s += &row("frame B", &db, [2, 3]);
        s += "\n";
        s += &row("  / U", &std::array::from_fn(|k| db[k] / ub[k]), [3, 3]);
        s += "\n";
        s += &format!(
            "  tilts                  theta {:+.4} arcsec   psi {:+.4} arcsec\n",
            m.tilts.theta_rad * arc - t.theta_arcsec,
            m.tilts.psi_rad * arc - t.psi_arcsec
        );
    }
    s.trim_end().to_string()
}

/// `acv measure`.
pub fn run(args: &Args) -> Result<String, MeasureError> {
    let inputs = match (&args.config, &args.ac, &args.pg) {
        (Some(c), Some(a), Some(p)) => Inputs {
            config: c.clone(),
            ac: a.clone(),
            pg: p.clone(),
            truth: None,
        },
        _ => demo_inputs()?,
    };
    let cfg = SystemConfig::load(&inputs.config)?;
    let truth = inputs.truth.as_deref().map(read_truth).transpose()?;
    let o = measure(&cfg, args.mode.core(), &inputs.ac, &inputs.pg)?;
    o.verdict
        .enforce(args.keep_inconsistent)
        .map_err(MeasureError::Inconsistent)?;
    crate::report::enforce_linearisation(&o.m.resection, args.refuse_nonlinear)
        .map_err(MeasureError::LinearisationInvalid)?;
    let position = args.position.as_deref();
    Ok(if args.json {
        result_json(&o, position, truth.as_ref()).to_string()
    } else if args.csv {
        result_csv(&o, position)
    } else {
        let what = match &truth {
            Some(_) => format!(
                "the bundled demo scene ({}; AC {}, PG {})",
                inputs.config.display(),
                inputs.ac.display(),
                inputs.pg.display()
            ),
            None => format!("AC {}, PG {}", inputs.ac.display(), inputs.pg.display()),
        };
        result_text(&o, &what, truth.as_ref())
    })
}
