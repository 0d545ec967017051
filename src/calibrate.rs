//! `acv calibrate camera`: the camera's intrinsics and distortion from chessboard photographs,
//! with their covariance, through the chessboard detector of the core and the bundle of
//! `acv-calib` (docs/calibrate.md).

use std::path::{Path, PathBuf};

use acv_calib::{CalibError, Calibration, Free, Options, View, calibrate, cross_validate, projection_uncertainty};
use acv_core::camera::{Camera, N_INTRINSICS};
use acv_core::chessboard::Board;
use serde_json::{Value, json};

use crate::camera_files::write_opencv;
use crate::config::camera_section_toml;
use crate::detect::{DetectCommandError, detect_file, parse_board};

/// Command-line arguments of `acv calibrate camera`.
#[derive(clap::Args, Debug)]
pub struct CameraArgs {
    /// Inner corners of the board, COLSxROWS (for example 9x6).
    #[arg(long, value_name = "COLSxROWS")]
    pub board: String,
    /// Side of one square, mm.
    #[arg(long, value_name = "MM")]
    pub square_mm: f64,
    /// Fix k3 at 0 (narrow lenses, where it is not determined).
    #[arg(long)]
    pub fix_k3: bool,
    /// Fix the tangential terms p1, p2 at 0.
    #[arg(long)]
    pub fix_tangential: bool,
    /// Also fit the board's deformation, common to all views: a paraboloid
    /// z = a ((x - x0)/Lx)^2 + b ((y - y0)/Ly)^2 over the board points' bounding box (centre x0,
    /// y0, half-sizes Lx, Ly), so a and b (mm) are the sag of the edges' middles (a printed or
    /// paper board is never flat).
    #[arg(long)]
    pub board_deformation: bool,
    /// Working distance for the projection-uncertainty map and the cross-validation, mm
    /// (default: the median distance of the calibration views).
    #[arg(long, value_name = "MM")]
    pub distance_mm: Option<f64>,
    /// Per-corner false-alarm probability of the outlier test (0 keeps every corner).
    #[arg(long, value_name = "P", default_value_t = 1e-5)]
    pub reject_p: f64,
    /// One JSON object instead of the text report.
    #[arg(long)]
    pub json: bool,
    /// Also write the calibration: `.toml` gives the `[camera]` section of system.toml with its
    /// `[camera.uncertainty]`, `.yaml`/`.yml` OpenCV FileStorage YAML.
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
    /// Also write the figures (residual vectors, residual histogram, view coverage, the
    /// uncertainty map; SVG) into this directory.
    #[arg(long, value_name = "DIR")]
    pub plots: Option<PathBuf>,
    /// The photographs (PGM, PNG, JPEG or TIFF), all of one camera at one focus.
    #[arg(required = true, value_name = "IMAGES")]
    pub images: Vec<PathBuf>,
}

/// Why `acv calibrate camera` produced no calibration.
#[derive(Debug, thiserror::Error)]
pub enum CalibrateError {
    /// A bad argument.
    #[error("InvalidArgument: {0}")]
    Argument(String),
    /// The board argument.
    #[error("{0}")]
    Board(#[from] DetectCommandError),
    /// The photographs are not all the same size.
    #[error("ImageSize: {file} is {w}x{h}, the first image is {w0}x{h0}")]
    ImageSize {
        /// The offending file.
        file: String,
        /// Its width.
        w: u32,
        /// Its height.
        h: u32,
        /// The first image's width.
        w0: u32,
        /// The first image's height.
        h0: u32,
    },
    /// No image gave a board.
    #[error("NoBoards: the board was found in none of the {n} images (first refusal: {first})")]
    NoBoards {
        /// Images given.
        n: usize,
        /// The first image's refusal.
        first: String,
    },
    /// The bundle refused.
    #[error("Calibration: {0}")]
    Calib(#[from] CalibError),
    /// The output could not be written.
    #[error("Output: cannot write {path}: {source}")]
    Output {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// A figure could not be drawn or written.
    #[error("Plots: {0}")]
    Plots(String),
}

/// The detections of a set of photographs: the views and the refused images.
pub struct Detected {
    /// Image width, px.
    pub width: u32,
    /// Image height, px.
    pub height: u32,
    /// One view per image with a board, in the order given.
    pub views: Vec<View>,
    /// `(file, the detector's error)` of every image without a board.
    pub refused: Vec<(String, String)>,
}

/// Detect the board in every image.
pub fn detect_views(images: &[PathBuf], board: Board, square_mm: f64) -> Result<Detected, CalibrateError> {
    let mut size: Option<(u32, u32)> = None;
    let mut views = Vec::new();
    let mut refused = Vec::new();
    for path in images {
        let name = path.display().to_string();
        match detect_file(path, board) {
            Ok((w, h, det, corners)) => {
                if let Some((w0, h0)) = size
                    && (w, h) != (w0, h0)
                {
                    return Err(CalibrateError::ImageSize {
                        file: name,
                        w,
                        h,
                        w0,
                        h0,
                    });
                }
                size = Some((w, h));
                let _ = det;
                views.push(View {
                    name,
                    points_mm: corners
                        .iter()
                        .map(|c| board.corner_mm(c.i as usize, c.j as usize, square_mm))
                        .collect(),
                    pixels: corners.iter().map(|c| [c.x, c.y]).collect(),
                    sigma_px: corners.iter().map(|c| c.sigma_px).collect(),
                });
            }
            Err(DetectCommandError::Chessboard(e)) => refused.push((name, format!("{e:?}: {e}"))),
            Err(e) => refused.push((name, e.to_string())),
        }
    }
    let Some((width, height)) = size else {
        return Err(CalibrateError::NoBoards {
            n: images.len(),
            first: refused.first().map(|r| r.1.clone()).unwrap_or_default(),
        });
    };
    Ok(Detected {
        width,
        height,
        views,
        refused,
    })
}

/// Everything `acv calibrate camera` computed.
pub struct CameraReport {
    /// The detections.
    pub detected: Detected,
    /// The calibration.
    pub calibration: Calibration,
    /// The working distance used for the map and the cross-validation, mm.
    pub distance_mm: f64,
    /// The projection-uncertainty map at that distance.
    pub map: acv_calib::UncertaintyMap,
    /// The split-half cross-validation (`Err` with the reason when a half cannot be calibrated).
    pub cross_validation: Result<acv_calib::CrossValidation, CalibError>,
}

/// Run the calibration of `acv calibrate camera`.
pub fn calibrate_camera(args: &CameraArgs) -> Result<CameraReport, CalibrateError> {
    let board = parse_board(&args.board)?;
    if !(args.square_mm.is_finite() && args.square_mm > 0.0 && args.square_mm < 1e6) {
        return Err(CalibrateError::Argument(format!(
            "--square-mm must be in (0, 1e6) mm, got {}",
            args.square_mm
        )));
    }
    if !(args.reject_p >= 0.0 && args.reject_p < 0.5) {
        return Err(CalibrateError::Argument(format!(
            "--reject-p must be in [0, 0.5), got {}",
            args.reject_p
        )));
    }
    if let Some(d) = args.distance_mm
        && !(d.is_finite() && d > 0.0)
    {
        return Err(CalibrateError::Argument(format!(
            "--distance-mm must be positive, got {d}"
        )));
    }
    let detected = detect_views(&args.images, board, args.square_mm)?;
    let mut free = Free::ALL;
    if args.fix_k3 {
        free = free.fix_k3();
    }
    if args.fix_tangential {
        free = free.fix_tangential();
    }
    let options = Options {
        free,
        reject_p: args.reject_p,
        board_deformation: args.board_deformation,
        ..Options::default()
    };
    let calibration = calibrate(&detected.views, detected.width, detected.height, &options)?;
    let distance_mm = args.distance_mm.unwrap_or_else(|| {
        let mut d: Vec<f64> = calibration.poses.iter().flatten().map(|p| p.t_mm.norm()).collect();
        d.sort_by(f64::total_cmp);
        d[d.len() / 2]
    });
    let map = projection_uncertainty(&calibration, detected.width, detected.height, distance_mm, 16, 12);
    let cross_validation = cross_validate(
        &detected.views,
        &calibration,
        detected.width,
        detected.height,
        &options,
        distance_mm,
    );
    Ok(CameraReport {
        detected,
        calibration,
        distance_mm,
        map,
        cross_validation,
    })
}

/// Normalised cross-validation value above which the text report warns that the covariance
/// understates the calibration's repeatability. The statistic is a mean of `χ²₂/2` over
/// strongly correlated grid nodes, so its spread is that of a `χ²` with few degrees of
/// freedom: for 4 effective degrees of freedom its 99th percentile is χ²₄(0.99)/4 = 3.3.
pub const CV_WARN: f64 = 3.0;

fn keyed(v: &[f64; N_INTRINSICS]) -> Value {
    Value::Object(
        Free::NAMES
            .iter()
            .zip(v)
            .map(|(k, x)| (k.to_string(), json!(x)))
            .collect(),
    )
}

/// The JSON report (docs/calibrate.md lists every key).
pub fn report_json(r: &CameraReport) -> Value {
    let c = &r.calibration;
    let k = c.intrinsics.to_array();
    let names: Vec<&str> = r.detected.views.iter().map(|v| v.name.as_str()).collect();
    let used: Vec<&str> = names
        .iter()
        .zip(&c.poses)
        .filter(|(_, p)| p.is_some())
        .map(|(n, _)| *n)
        .collect();
    let mut rejected: Vec<Value> = r
        .detected
        .refused
        .iter()
        .map(|(f, why)| json!({"file": f, "reason": why}))
        .collect();
    rejected.extend(
        c.rejected_views
            .iter()
            .map(|v| json!({"file": names[v.view], "reason": v.reason})),
    );
    let per_view: serde_json::Map<String, Value> = names
        .iter()
        .zip(&c.per_view_rms_px)
        .filter_map(|(n, r)| r.map(|r| (n.to_string(), json!(r))))
        .collect();
    let corner_list: Vec<Value> = c
        .rejected_corners
        .iter()
        .map(|cr| {
            let acv_calib::RejectReason::Outlier { residual_px, z } = cr.reason;
            json!({"file": names[cr.view], "corner": cr.corner, "residual_px": residual_px,
                   "normalised_chi2": z})
        })
        .collect();
    let mut out = serde_json::Map::new();
    for (name, v) in Free::NAMES.iter().zip(k) {
        out.insert(name.to_string(), json!(v));
    }
    out.insert("rms_px".into(), json!(c.rms_px));
    out.insert("std".into(), keyed(&c.std()));
    let cov: Vec<Vec<f64>> = (0..N_INTRINSICS)
        .map(|a| (0..N_INTRINSICS).map(|b| c.covariance[(a, b)]).collect())
        .collect();
    out.insert("covariance".into(), json!(cov));
    let cor = c.correlation();
    let cor: Vec<Vec<f64>> = (0..N_INTRINSICS)
        .map(|a| (0..N_INTRINSICS).map(|b| cor[(a, b)]).collect())
        .collect();
    out.insert("correlation".into(), json!(cor));
    out.insert(
        "fixed".into(),
        json!(
            Free::NAMES
                .iter()
                .zip(c.free.0)
                .filter(|(_, f)| !f)
                .map(|(n, _)| *n)
                .collect::<Vec<_>>()
        ),
    );
    out.insert(
        "image".into(),
        json!({"width": r.detected.width, "height": r.detected.height}),
    );
    out.insert("sigma0".into(), json!(c.sigma0));
    out.insert("floor_px".into(), json!(c.floor_px));
    if let Some(cd) = &c.board_deformation_covariance {
        out.insert("board_deformation_mm".into(), json!(c.board.deformation_mm));
        out.insert(
            "board_deformation_std_mm".into(),
            json!([cd[0][0].sqrt(), cd[1][1].sqrt()]),
        );
        out.insert(
            "board_deformation_correlation".into(),
            json!(cd[0][1] / (cd[0][0] * cd[1][1]).sqrt()),
        );
        out.insert(
            "board_shape".into(),
            json!({"centre_mm": c.board.centre_mm, "half_size_mm": c.board.half_size_mm}),
        );
    }
    out.insert("dof".into(), json!(c.dof));
    out.insert("views_used".into(), json!(used));
    out.insert("views_rejected".into(), Value::Array(rejected));
    out.insert("per_view_rms_px".into(), Value::Object(per_view));
    out.insert("corners_used".into(), json!(c.corners_used));
    out.insert("corners_rejected".into(), json!(c.rejected_corners.len()));
    out.insert("corners_rejected_list".into(), Value::Array(corner_list));
    out.insert("rejection_capped".into(), json!(c.rejection_capped));
    out.insert(
        "uncertainty_map".into(),
        json!({"distance_mm": r.distance_mm, "worst_px": r.map.worst_px, "centre_px": r.map.centre_px,
               "nx": r.map.nx, "ny": r.map.ny, "sigma_px": r.map.sigma_px}),
    );
    out.insert(
        "cross_validation".into(),
        match &r.cross_validation {
            Ok(cv) => json!({"views": cv.views, "rms_difference_px": cv.rms_difference_px,
                "max_difference_px": cv.max_difference_px, "predicted_rms_px": cv.predicted_rms_px,
                "normalised": cv.normalised,
                "halves": cv.intrinsics.iter().map(|k| keyed(&k.to_array())).collect::<Vec<_>>()}),
            Err(e) => json!({"error": e.to_string()}),
        },
    );
    Value::Object(out)
}

/// The `[camera]` section with its `[camera.uncertainty]` covariance (TOML text).
pub fn camera_toml(r: &CameraReport) -> String {
    let c = &r.calibration;
    let cam = Camera::new(r.detected.width, r.detected.height, c.intrinsics);
    let mut s = camera_section_toml(&cam);
    s.push_str("\n# Covariance of fx, fy, cx, cy, k1, k2, p1, p2, k3 (px^2, unitless), from `acv calibrate camera`\n");
    s.push_str(&format!(
        "# ({} views, {} corners, RMS {:.4} px, error floor {:.4} px, sigma0 {:.3}; fixed: {}).\n",
        c.poses.iter().flatten().count(),
        c.corners_used,
        c.rms_px,
        c.floor_px,
        c.sigma0,
        Free::NAMES
            .iter()
            .zip(c.free.0)
            .filter(|(_, f)| !f)
            .map(|(n, _)| *n)
            .collect::<Vec<_>>()
            .join(", ")
    ));
    s.push_str("[camera.uncertainty]\ncovariance = [\n");
    for a in 0..N_INTRINSICS {
        let row: Vec<String> = (0..N_INTRINSICS)
            .map(|b| format!("{:e}", c.covariance[(a, b)]))
            .collect();
        s.push_str(&format!("  [{}],\n", row.join(", ")));
    }
    s.push_str("]\n");
    s
}

/// The text report.
pub fn report_text(r: &CameraReport) -> String {
    let c = &r.calibration;
    let k = c.intrinsics.to_array();
    let std = c.std();
    let mut s = String::new();
    let n_used = c.poses.iter().flatten().count();
    s.push_str(&format!(
        "camera calibration: {}x{} px, {} of {} images used, {} corners ({} rejected)\n",
        r.detected.width,
        r.detected.height,
        n_used,
        r.detected.views.len() + r.detected.refused.len(),
        c.corners_used,
        c.rejected_corners.len()
    ));
    for (a, name) in Free::NAMES.iter().enumerate() {
        if c.free.0[a] {
            s.push_str(&format!("  {name:<3} = {:>14.6} ± {:.6}\n", k[a], std[a]));
        } else {
            s.push_str(&format!("  {name:<3} = {:>14.6} (fixed)\n", k[a]));
        }
    }
    s.push_str(&format!(
        "  RMS reprojection {:.4} px; corner error beyond the detector's sigmas {:.4} px (each corner weighted by both); sigma0 {:.3}\n",
        c.rms_px, c.floor_px, c.sigma0
    ));
    if let Some(cd) = &c.board_deformation_covariance {
        s.push_str(&format!(
            "  board deformation a = {:.4} ± {:.4} mm, b = {:.4} ± {:.4} mm (sag of the edges' middles over half-sizes {:.1} x {:.1} mm)\n",
            c.board.deformation_mm[0],
            cd[0][0].sqrt(),
            c.board.deformation_mm[1],
            cd[1][1].sqrt(),
            c.board.half_size_mm[0],
            c.board.half_size_mm[1]
        ));
    }
    s.push_str(&format!(
        "  projection uncertainty at {:.0} mm: {:.4} px at the centre, {:.4} px worst (1 sigma)\n",
        r.distance_mm, r.map.centre_px, r.map.worst_px
    ));
    match &r.cross_validation {
        Ok(cv) => s.push_str(&format!(
            "  cross-validation ({} + {} views): the halves differ by {:.4} px RMS ({:.4} max), their covariances predict {:.4} px (normalised {:.2})\n",
            cv.views[0], cv.views[1], cv.rms_difference_px, cv.max_difference_px, cv.predicted_rms_px, cv.normalised
        )),
        Err(e) => s.push_str(&format!("  cross-validation not possible: {e}\n")),
    }
    if let Ok(cv) = &r.cross_validation
        && cv.normalised > CV_WARN
    {
        s.push_str(&format!(
                "  warning: the two halves disagree {:.1}x more than their covariances predict: the covariance is optimistic (lens model, board flatness or corner errors not in it)\n",
                cv.normalised.sqrt()
            ));
    }
    if c.rejection_capped {
        s.push_str("  warning: more than 10 % of the corners failed the residual test; none was rejected (the lens model may not fit)\n");
    }
    for (f, why) in &r.detected.refused {
        s.push_str(&format!("  refused {f}: {why}\n"));
    }
    for v in &c.rejected_views {
        s.push_str(&format!("  dropped {}: {}\n", r.detected.views[v.view].name, v.reason));
    }
    s.push_str("\n[camera] for system.toml:\n");
    s.push_str(&camera_toml(r));
    s.trim_end().to_string()
}

/// Write the `--out` file.
fn write_out(path: &Path, r: &CameraReport) -> Result<(), CalibrateError> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    let text = match ext.as_str() {
        "yaml" | "yml" => write_opencv(&Camera::new(
            r.detected.width,
            r.detected.height,
            r.calibration.intrinsics,
        )),
        "toml" => camera_toml(r),
        _ => {
            return Err(CalibrateError::Argument(format!(
                "--out {} must end in .toml or .yaml/.yml",
                path.display()
            )));
        }
    };
    std::fs::write(path, text).map_err(|source| CalibrateError::Output {
        path: path.display().to_string(),
        source,
    })
}

/// Run `acv calibrate camera` and return its output.
pub fn run_camera(args: &CameraArgs) -> Result<String, CalibrateError> {
    let r = calibrate_camera(args)?;
    if let Some(out) = &args.out {
        write_out(out, &r)?;
    }
    if let Some(dir) = &args.plots {
        crate::calibrate_plots::write_plots(&r, dir).map_err(CalibrateError::Plots)?;
    }
    Ok(if args.json {
        report_json(&r).to_string()
    } else {
        report_text(&r)
    })
}

/// Command-line arguments of `acv calibrate autocollimator`.
#[derive(clap::Args, Debug)]
pub struct AutocollimatorArgs {
    /// The run against the angle reference (CSV with a header: theta_ref_arcsec,
    /// psi_ref_arcsec, u_ref_arcsec and either x_px, y_px or frame).
    pub run: PathBuf,
    /// The system.toml whose [spot] settings find the spot in frames, and whose
    /// [autocollimator] section --out replaces.
    #[arg(long, value_name = "FILE")]
    pub config: PathBuf,
    /// A hold-out run (same columns): its residuals against the calibrated channel.
    #[arg(long, value_name = "VALID.csv")]
    pub validate: Option<PathBuf>,
    /// Write the --config system.toml with its [autocollimator] section (and its uncertainty)
    /// replaced by the calibration.
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
    /// One JSON object instead of the text report.
    #[arg(long)]
    pub json: bool,
    /// Also fit the channel's radial cubic non-linearity and report it (system.toml has no key
    /// for it: --out writes the linear model).
    #[arg(long)]
    pub cubic: bool,
}

/// Why `acv calibrate autocollimator` produced no calibration.
#[derive(Debug, thiserror::Error)]
pub enum AcCalibrateError {
    /// The run file.
    #[error("RunFile: {0}")]
    Run(String),
    /// The configuration.
    #[error("{0}")]
    Config(#[from] crate::config::ConfigError),
    /// A frame of the run.
    #[error("Spot: {file}: {message}")]
    Spot {
        /// The frame.
        file: String,
        /// The spot finder's error.
        message: String,
    },
    /// The fit refused.
    #[error("Calibration: {0}")]
    Calib(String),
    /// The output could not be written.
    #[error("Output: cannot write {path}: {source}")]
    Output {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
}

/// Largest run file read, bytes (a run is a few hundred rows).
pub const MAX_RUN_BYTES: u64 = 16 << 20;

/// Read a run CSV: one [`acv_calib::AcPoint`] per row (frames' spots found with `spot`).
pub fn read_run(path: &Path, spot: &acv_core::spot::SpotConfig) -> Result<Vec<acv_calib::AcPoint>, AcCalibrateError> {
    use std::io::Read;
    let name = path.display().to_string();
    let bad = |m: String| AcCalibrateError::Run(format!("{name}: {m}"));
    let mut text = String::new();
    std::fs::File::open(path)
        .map_err(|e| bad(e.to_string()))?
        .take(MAX_RUN_BYTES + 1)
        .read_to_string(&mut text)
        .map_err(|e| bad(e.to_string()))?;
    if text.len() as u64 > MAX_RUN_BYTES {
        return Err(bad(format!("larger than {MAX_RUN_BYTES} bytes")));
    }
    let mut rdr = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .from_reader(text.as_bytes());
    let headers = rdr.headers().map_err(|e| bad(e.to_string()))?.clone();
    let col = |n: &str| headers.iter().position(|h| h == n);
    let need = |n: &str| col(n).ok_or_else(|| bad(format!("no column {n}")));
    let (th, ps, u) = (
        need("theta_ref_arcsec")?,
        need("psi_ref_arcsec")?,
        need("u_ref_arcsec")?,
    );
    let (x, y, frame) = (col("x_px"), col("y_px"), col("frame"));
    let by_pixels = match (x, y, frame) {
        (Some(_), Some(_), None) => true,
        (None, None, Some(_)) => false,
        _ => return Err(bad("give either the columns x_px and y_px or the column frame".into())),
    };
    let base = path.parent().unwrap_or(Path::new("."));
    let mut out = Vec::new();
    for (k, rec) in rdr.records().enumerate() {
        let row = k + 2;
        let rec = rec.map_err(|e| bad(format!("row {row}: {e}")))?;
        let num = |c: usize, key: &str| -> Result<f64, AcCalibrateError> {
            let v: f64 = rec
                .get(c)
                .unwrap_or("")
                .parse()
                .map_err(|_| bad(format!("row {row}: {key} is not a number")))?;
            if !v.is_finite() {
                return Err(bad(format!("row {row}: {key} is not finite")));
            }
            Ok(v)
        };
        let a = acv_core::conventions::ARCSEC_PER_RAD;
        let u_ref = num(u, "u_ref_arcsec")?;
        if !(u_ref > 0.0) {
            return Err(bad(format!("row {row}: u_ref_arcsec must be > 0 (got {u_ref})")));
        }
        let spot_px = if by_pixels {
            [num(x.unwrap_or(0), "x_px")?, num(y.unwrap_or(0), "y_px")?]
        } else {
            let f = base.join(rec.get(frame.unwrap_or(0)).unwrap_or(""));
            let s = crate::spot::spot_in_file(&f, spot).map_err(|e| AcCalibrateError::Spot {
                file: f.display().to_string(),
                message: e.to_string(),
            })?;
            [s.x_px, s.y_px]
        };
        out.push(acv_calib::AcPoint {
            theta_ref_rad: num(th, "theta_ref_arcsec")? / a,
            psi_ref_rad: num(ps, "psi_ref_arcsec")? / a,
            u_ref_rad: u_ref / a,
            spot_px,
        });
    }
    Ok(out)
}

/// Run `acv calibrate autocollimator` and return its output.
pub fn run_autocollimator(args: &AutocollimatorArgs) -> Result<String, AcCalibrateError> {
    use crate::config::{AutocollimatorUncertaintySection, SystemConfig, SystemFile};
    let text = std::fs::read_to_string(&args.config).map_err(|e| crate::config::ConfigError::Io {
        path: args.config.clone(),
        message: e.to_string(),
    })?;
    let base = args.config.parent().unwrap_or(Path::new("."));
    let file = SystemFile::parse(&text)?;
    let sys: SystemConfig = file.resolve(base)?;
    let points = read_run(&args.run, &sys.spot)?;
    let c = acv_calib::calibrate_autocollimator(&points).map_err(|e| AcCalibrateError::Calib(e.to_string()))?;
    let validation = match &args.validate {
        Some(v) => {
            let pts = read_run(v, &sys.spot)?;
            Some(
                acv_calib::validate_autocollimator(&c.autocollimator, &pts)
                    .ok_or_else(|| AcCalibrateError::Calib(format!("{}: no usable point", v.display())))?,
            )
        }
        None => None,
    };
    let cubic = if args.cubic {
        Some(acv_calib::calibrate_autocollimator_cubic(&points).map_err(|e| AcCalibrateError::Calib(e.to_string()))?)
    } else {
        None
    };
    let a = acv_core::conventions::ARCSEC_PER_RAD;
    let ac = &c.autocollimator;
    let coupling = [
        [ac.coupling[(0, 0)], ac.coupling[(0, 1)]],
        [ac.coupling[(1, 0)], ac.coupling[(1, 1)]],
    ];
    if let Some(out) = &args.out {
        let mut f = file.clone();
        f.autocollimator.focal_px = ac.focal_px;
        f.autocollimator.zero_px = [ac.zero_px.x, ac.zero_px.y];
        f.autocollimator.coupling = Some(coupling);
        f.autocollimator.uncertainty = Some(AutocollimatorUncertaintySection {
            tilt_arcsec: Some(c.tilt_sigma_from_calibration_rad * a),
            range_arcsec: Some(c.range_rad * a),
            residual_rms_arcsec: Some(c.residual_rms_rad * a),
            focal_px: Some(c.std[0]),
            zero_px: Some([c.std[1], c.std[2]]),
            roll_arcsec: Some(c.std[3] * a),
            coupling: None,
            // The boresight's x, y uncertainty (acv calibrate mirror's) is kept; its roll is now
            // the characterisation's roll_arcsec (one rotation, stated once).
            boresight_sigma_arcsec: file
                .autocollimator
                .uncertainty
                .as_ref()
                .and_then(|u| u.boresight_sigma_arcsec)
                .map(|b| [b[0], b[1], 0.0]),
            covariance: Some(
                (0..6)
                    .map(|i| (0..6).map(|j| c.channel_covariance[(i, j)]).collect())
                    .collect(),
            ),
        });
        std::fs::write(out, f.to_toml()).map_err(|source| AcCalibrateError::Output {
            path: out.display().to_string(),
            source,
        })?;
    }
    let max_res = c.residuals_rad.iter().flatten().fold(0.0f64, |m, r| m.max(r.abs())) * a;
    if args.json {
        let mut j = json!({
            "focal_px": ac.focal_px,
            "zero_px": [ac.zero_px.x, ac.zero_px.y],
            "coupling": coupling,
            "roll_arcsec": c.roll_rad * a,
            "residual_rms_arcsec": c.residual_rms_rad * a,
            "residual_max_arcsec": max_res,
            "sigma0": c.sigma0,
            "points": points.len(),
            "range_arcsec": c.range_rad * a,
            "tilt_sigma_from_calibration_arcsec": c.tilt_sigma_from_calibration_rad * a,
            "std": {"focal_px": c.std[0], "zero_x_px": c.std[1], "zero_y_px": c.std[2], "roll_arcsec": c.std[3] * a},
            "covariance_order": acv_calib::CHANNEL_PARAMETERS,
            "covariance": (0..6)
                .map(|i| (0..6).map(|k| c.channel_covariance[(i, k)]).collect::<Vec<f64>>())
                .collect::<Vec<_>>(),
        });
        if let Some((rms, max, n)) = validation {
            j["validation"] = json!({"rms_arcsec": rms * a, "max_arcsec": max * a, "n": n});
        }
        if let Some(cf) = &cubic {
            j["nonlinearity"] = json!({"kappa": cf.kappa, "kappa_std": cf.kappa_std,
                "at_range_arcsec": cf.at_range_rad.0 * a, "at_range_std_arcsec": cf.at_range_rad.1 * a,
                "residual_rms_arcsec": cf.residual_rms_rad * a, "sigma0": cf.sigma0,
                "focal_px": cf.autocollimator.focal_px,
                "zero_px": [cf.autocollimator.zero_px.x, cf.autocollimator.zero_px.y]});
        }
        return Ok(j.to_string());
    }
    let mut s = format!(
        "autocollimator characterisation: {} points over ±{:.1} arcsec\n  focal_px = {:.3} ± {:.3}\n  zero_px  = ({:.4}, {:.4}) ± ({:.4}, {:.4})\n  roll     = {:.2} ± {:.2} arcsec\n  coupling = [[{:.6}, {:.6}], [{:.6}, {:.6}]]\n  residuals: RMS {:.3} arcsec, max {:.3} arcsec; sigma0 {:.2} against the reference's u\n  a measured tilt within the range carries at most {:.3} arcsec (1 sigma) from this calibration\n",
        points.len(),
        c.range_rad * a,
        ac.focal_px,
        c.std[0],
        ac.zero_px.x,
        ac.zero_px.y,
        c.std[1],
        c.std[2],
        c.roll_rad * a,
        c.std[3] * a,
        coupling[0][0],
        coupling[0][1],
        coupling[1][0],
        coupling[1][1],
        c.residual_rms_rad * a,
        max_res,
        c.sigma0,
        c.tilt_sigma_from_calibration_rad * a
    );
    if let Some((rms, max, n)) = validation {
        s.push_str(&format!(
            "  hold-out ({n} points): RMS {:.3} arcsec, max {:.3} arcsec\n",
            rms * a,
            max * a
        ));
    }
    if let Some(cf) = &cubic {
        s.push_str(&format!(
            "  radial cubic non-linearity: kappa {:.4} ± {:.4}, {:.3} ± {:.3} arcsec at the range edge ({}); residual RMS with it {:.3} arcsec (not in system.toml: the core's channel is linear)\n",
            cf.kappa,
            cf.kappa_std,
            cf.at_range_rad.0 * a,
            cf.at_range_rad.1 * a,
            if (cf.kappa / cf.kappa_std).abs() > 3.0 { "significant" } else { "not significant" },
            cf.residual_rms_rad * a
        ));
    }
    Ok(s.trim_end().to_string())
}

/// Which standard uncertainty of the channel's tilts weights a view in `acv calibrate mirror`.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum TiltSigma {
    /// The spot's statistics (`sigma_theta_arcsec`, `sigma_psi_arcsec`): the per-view random
    /// error. A common zero error of the channel is absorbed by the boresight.
    Statistics,
    /// What the fusion used (`sigma_tilt_used_arcsec`: the characterisation ⊕ the statistics),
    /// conservative.
    Used,
}

/// Command-line arguments of `acv calibrate mirror`.
#[derive(clap::Args, Debug)]
pub struct MirrorArgs {
    /// A JSON array of `acv measure --mode 6dof --json` outputs (one per view), or a CMM result
    /// `{"cmm": {...}}` (docs/calibrate.md).
    pub views: PathBuf,
    /// The system.toml: the boresight to start from (or to keep), the board's nominal corners
    /// for a CMM result, and the file --out rewrites.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Write the --config system.toml with mirror_normal, boresight_rotation_vector_rad and
    /// [artefact.uncertainty] mirror_normal_sigma_arcsec replaced.
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
    /// One JSON object instead of the text report.
    #[arg(long)]
    pub json: bool,
    /// Keep the boresight of --config (identity without it): estimate the normal only.
    #[arg(long)]
    pub fix_boresight: bool,
    /// Keep the boresight's roll about the channel axis (its rotation vector's z).
    #[arg(long)]
    pub fix_boresight_roll: bool,
    /// Which tilt uncertainty weights the views.
    #[arg(long, value_enum, default_value_t = TiltSigma::Statistics)]
    pub tilt_sigma: TiltSigma,
    /// Report an inconsistent fit (chi2 test failed) with its uncertainties scaled by the Birge
    /// ratio, instead of refusing it.
    #[arg(long)]
    pub keep_inconsistent: bool,
}

/// Why `acv calibrate mirror` produced no estimate.
#[derive(Debug, thiserror::Error)]
pub enum MirrorCalibrateError {
    /// A bad argument.
    #[error("InvalidArgument: {0}")]
    Argument(String),
    /// The views (or CMM) file.
    #[error("ViewsFile: {0}")]
    Views(String),
    /// The configuration.
    #[error("{0}")]
    Config(#[from] crate::config::ConfigError),
    /// The estimator refused.
    #[error("Calibration: {0}")]
    Calib(#[from] acv_calib::MirrorError),
    /// The residuals are not explained by the input covariances.
    #[error(
        "Inconsistent: chi2 {chi2:.3} on {dof} dof, p = {p:.3e} < {alpha} (Birge ratio {birge:.3}): the views' covariances do not explain the residuals (--keep-inconsistent reports it with scaled uncertainties)"
    )]
    Inconsistent {
        /// The statistic.
        chi2: f64,
        /// Its degrees of freedom.
        dof: usize,
        /// Its p-value.
        p: f64,
        /// The test's level.
        alpha: f64,
        /// `√(χ²/dof)`.
        birge: f64,
    },
    /// The output could not be written.
    #[error("Output: cannot write {path}: {source}")]
    Output {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
}

/// Level of the χ² consistency test of `acv calibrate mirror` (the instrument's, as in
/// `acv measure`).
pub const MIRROR_ALPHA: f64 = 1e-3;

fn json_num(v: Option<&Value>, key: &str) -> Result<f64, String> {
    let x = v
        .and_then(Value::as_f64)
        .ok_or_else(|| format!("{key}: missing or not a number"))?;
    if !x.is_finite() {
        return Err(format!("{key}: not finite"));
    }
    Ok(x)
}

fn json_vec3(v: Option<&Value>, key: &str) -> Result<[f64; 3], String> {
    let a = v
        .and_then(Value::as_array)
        .filter(|a| a.len() == 3)
        .ok_or_else(|| format!("{key}: expected 3 numbers"))?;
    Ok([
        json_num(a.first(), key)?,
        json_num(a.get(1), key)?,
        json_num(a.get(2), key)?,
    ])
}

/// One view from an `acv measure --mode 6dof --json` object.
pub fn mirror_view_from_json(v: &Value, what: &str, tilt_sigma: TiltSigma) -> Result<acv_calib::MirrorView, String> {
    use acv_core::conventions::ARCSEC_PER_RAD;
    use acv_core::math::Mat3;
    let obj = v.as_object().ok_or_else(|| format!("{what}: not an object"))?;
    match obj.get("mode").and_then(Value::as_str) {
        Some("6dof") => {}
        Some(m) => {
            return Err(format!(
                "{what}: mode {m:?}: the attitude must come from the image alone (acv measure --mode 6dof); a {m} attitude already assumes the mirror normal"
            ));
        }
        None => return Err(format!("{what}: \"mode\" missing (expected \"6dof\")")),
    }
    let rows = obj
        .get("R")
        .and_then(Value::as_array)
        .filter(|a| a.len() == 3)
        .ok_or_else(|| format!("{what}.R: expected 3 rows"))?;
    let mut r = Mat3::zeros();
    for (i, row) in rows.iter().enumerate() {
        let x = json_vec3(Some(row), &format!("{what}.R[{i}]"))?;
        for j in 0..3 {
            r[(i, j)] = x[j];
        }
    }
    let std = obj.get("std_a").ok_or_else(|| format!("{what}.std_a missing"))?;
    let keys = ["rx_arcsec", "ry_arcsec", "rz_arcsec"];
    let mut sd = [0.0; 3];
    for (k, key) in keys.iter().enumerate() {
        sd[k] = json_num(std.get(key), &format!("{what}.std_a.{key}"))?;
        if sd[k] < 0.0 {
            return Err(format!("{what}.std_a.{key} is negative"));
        }
        sd[k] /= ARCSEC_PER_RAD;
    }
    let corr = obj
        .get("correlation_a")
        .and_then(Value::as_array)
        .filter(|a| a.len() == 6)
        .ok_or_else(|| format!("{what}.correlation_a: expected 6 rows"))?;
    let mut cov = Mat3::zeros();
    for a in 0..3 {
        let row = corr[a + 3]
            .as_array()
            .filter(|r| r.len() == 6)
            .ok_or_else(|| format!("{what}.correlation_a[{}]: expected 6 values", a + 3))?;
        for b in 0..3 {
            let rho = match &row[b + 3] {
                Value::Null => 0.0,
                x => {
                    let key = format!("{what}.correlation_a[{}][{}]", a + 3, b + 3);
                    crate::validate::correlation(json_num(Some(x), &key)?, &key)?
                }
            };
            cov[(a, b)] = if a == b { sd[a] * sd[a] } else { rho * sd[a] * sd[b] };
        }
    }
    if cov.cholesky().is_none() {
        return Err(format!(
            "{what}: the rotations' covariance (std_a, correlation_a) is not positive definite"
        ));
    }
    let th = json_num(obj.get("theta_arcsec"), &format!("{what}.theta_arcsec"))?;
    let ps = json_num(obj.get("psi_arcsec"), &format!("{what}.psi_arcsec"))?;
    let (st, sp) = match tilt_sigma {
        TiltSigma::Statistics => (
            json_num(obj.get("sigma_theta_arcsec"), &format!("{what}.sigma_theta_arcsec"))?,
            json_num(obj.get("sigma_psi_arcsec"), &format!("{what}.sigma_psi_arcsec"))?,
        ),
        TiltSigma::Used => {
            let s = json_num(
                obj.get("sigma_tilt_used_arcsec"),
                &format!("{what}.sigma_tilt_used_arcsec"),
            )?;
            (s, s)
        }
    };
    if !(st > 0.0 && sp > 0.0) {
        return Err(format!("{what}: the tilts' standard uncertainties must be > 0"));
    }
    Ok(acv_calib::MirrorView {
        r,
        rotation_cov_rad2: cov,
        tilts_rad: [th / ARCSEC_PER_RAD, ps / ARCSEC_PER_RAD],
        // measure's JSON has no theta-psi covariance: the tilts are taken as uncorrelated.
        tilt_cov_rad2: acv_core::nalgebra::Matrix2::new(st * st, 0.0, 0.0, sp * sp) / (ARCSEC_PER_RAD * ARCSEC_PER_RAD),
    })
}

/// A CMM result `{"cmm": {...}}` with the board's nominal corners from `sys`.
pub fn cmm_from_json(v: &Value, sys: Option<&crate::config::SystemConfig>) -> Result<acv_calib::CmmInput, String> {
    let c = v.get("cmm").and_then(Value::as_object).ok_or("cmm: not an object")?;
    let sys = sys.ok_or("cmm: the board's nominal corners come from --config: give it")?;
    let known = ["mirror_points_mm", "mirror_u_k2_um", "board_points", "board_u_k2_um"];
    if let Some(k) = c.keys().find(|k| !known.contains(&k.as_str())) {
        return Err(format!("cmm.{k}: unknown key (expected {})", known.join(", ")));
    }
    let pts = |key: &str| -> Result<&Vec<Value>, String> {
        c.get(key)
            .and_then(Value::as_array)
            .ok_or_else(|| format!("cmm.{key}: expected an array"))
    };
    let mirror = pts("mirror_points_mm")?
        .iter()
        .enumerate()
        .map(|(k, p)| json_vec3(Some(p), &format!("cmm.mirror_points_mm[{k}]")))
        .collect::<Result<Vec<_>, _>>()?;
    let u = |key: &str| -> Result<f64, String> {
        let x = json_num(c.get(key), &format!("cmm.{key}"))?;
        if !(x > 0.0) {
            return Err(format!("cmm.{key} must be > 0 (got {x})"));
        }
        Ok(x)
    };
    let (um, ub) = (u("mirror_u_k2_um")?, u("board_u_k2_um")?);
    let (mut cmm, mut art) = (Vec::new(), Vec::new());
    let mut seen = std::collections::HashSet::new();
    for (k, p) in pts("board_points")?.iter().enumerate() {
        let what = format!("cmm.board_points[{k}]");
        let idx = |key: &str| -> Result<usize, String> {
            p.get(key)
                .and_then(Value::as_u64)
                .map(|x| x as usize)
                .ok_or_else(|| format!("{what}.{key}: expected a non-negative integer"))
        };
        let (i, j) = (idx("i")?, idx("j")?);
        if i >= sys.board.cols || j >= sys.board.rows {
            return Err(format!(
                "{what}: corner ({i}, {j}) is not on the {}x{} board",
                sys.board.cols, sys.board.rows
            ));
        }
        if !seen.insert((i, j)) {
            return Err(format!("{what}: corner ({i}, {j}) twice"));
        }
        cmm.push(json_vec3(p.get("xyz_mm"), &format!("{what}.xyz_mm"))?);
        art.push(sys.points_mm[j * sys.board.cols + i]);
    }
    Ok(acv_calib::CmmInput {
        mirror_points_mm: mirror,
        mirror_sigma_mm: um / 2.0 / 1000.0,
        board_cmm_mm: cmm,
        board_artefact_mm: art,
        board_sigma_mm: ub / 2.0 / 1000.0,
    })
}

/// What `acv calibrate mirror` estimated, from either source.
pub struct MirrorReport {
    /// Views used (0 for a CMM result).
    pub views: usize,
    /// Unit normal, artefact frame.
    pub normal: acv_core::math::Vec3,
    /// Standard uncertainties of its two tilts, arcsec (scaled by `u_scale`).
    pub normal_std_arcsec: [f64; 2],
    /// The boresight's rotation vector and its standard uncertainties (arcsec, scaled), when
    /// the source determines it.
    pub boresight: Option<([f64; 3], [f64; 3])>,
    /// The boresight components kept fixed.
    pub boresight_fixed: Vec<&'static str>,
    /// The estimate from views (for the JSON's details).
    pub views_fit: Option<acv_calib::MirrorCalibration>,
    /// The estimate from a CMM.
    pub cmm_fit: Option<acv_calib::CmmNormal>,
    /// The χ² test.
    pub chi2: f64,
    /// Its degrees of freedom.
    pub dof: usize,
    /// Its p-value.
    pub p_value: f64,
    /// The factor applied to the uncertainties (1, or the Birge ratio of a kept inconsistent fit).
    pub u_scale: f64,
    /// Which tilt sigma weighted the views.
    pub tilt_sigma: TiltSigma,
}

impl MirrorReport {
    fn verdict(&self) -> &'static str {
        if self.p_value < MIRROR_ALPHA {
            "inconsistent"
        } else {
            "ok"
        }
    }
}

/// Estimate the normal (and boresight) of `acv calibrate mirror`.
pub fn calibrate_mirror_cmd(args: &MirrorArgs) -> Result<MirrorReport, MirrorCalibrateError> {
    use crate::config::{SystemConfig, SystemFile};
    use acv_core::conventions::ARCSEC_PER_RAD as A;
    if args.out.is_some() && args.config.is_none() {
        return Err(MirrorCalibrateError::Argument(
            "--out rewrites the --config system.toml: give --config".into(),
        ));
    }
    let sys = match &args.config {
        Some(p) => {
            let text = crate::limits::read_to_string(p).map_err(|e| crate::config::ConfigError::Io {
                path: p.clone(),
                message: e.to_string(),
            })?;
            let base = p.parent().unwrap_or(Path::new("."));
            Some(SystemFile::parse(&text)?.resolve(base)?) as Option<SystemConfig>
        }
        None => None,
    };
    let name = args.views.display().to_string();
    let bad = |m: String| MirrorCalibrateError::Views(format!("{name}: {m}"));
    let text = crate::limits::read_to_string(&args.views).map_err(|e| bad(e.to_string()))?;
    let v: Value = serde_json::from_str(&text).map_err(|e| bad(e.to_string()))?;
    let birge = |chi2: f64, dof: usize| (chi2 / dof as f64).sqrt();
    let check = |chi2: f64, dof: usize, p: f64| -> Result<f64, MirrorCalibrateError> {
        if p < MIRROR_ALPHA {
            if !args.keep_inconsistent {
                return Err(MirrorCalibrateError::Inconsistent {
                    chi2,
                    dof,
                    p,
                    alpha: MIRROR_ALPHA,
                    birge: birge(chi2, dof),
                });
            }
            return Ok(birge(chi2, dof).max(1.0));
        }
        Ok(1.0)
    };
    if let Some(arr) = v.as_array() {
        let views = arr
            .iter()
            .enumerate()
            .map(|(k, e)| mirror_view_from_json(e, &format!("views[{k}]"), args.tilt_sigma))
            .collect::<Result<Vec<_>, _>>()
            .map_err(bad)?;
        let options = acv_calib::MirrorOptions {
            boresight_start: sys
                .as_ref()
                .map_or(acv_core::math::Mat3::identity(), |s| s.autocollimator.boresight),
            fix_boresight: args.fix_boresight,
            fix_boresight_roll: args.fix_boresight_roll,
            ..acv_calib::MirrorOptions::default()
        };
        let c = acv_calib::calibrate_mirror(&views, &options)?;
        let u_scale = check(c.chi2, c.dof, c.p_value)?;
        let s = |i: usize| c.std_rad[i] * A * u_scale;
        let b = c.boresight_rotation_vector_rad;
        let fixed: Vec<&'static str> = ["x", "y", "z"]
            .into_iter()
            .enumerate()
            .filter(|(i, _)| !c.free[i + 2])
            .map(|(_, n)| n)
            .collect();
        Ok(MirrorReport {
            views: views.len(),
            normal: c.normal_artefact,
            normal_std_arcsec: [s(0), s(1)],
            boresight: Some(([b.x, b.y, b.z], [s(2), s(3), s(4)])),
            boresight_fixed: fixed,
            chi2: c.chi2,
            dof: c.dof,
            p_value: c.p_value,
            views_fit: Some(c),
            cmm_fit: None,
            u_scale,
            tilt_sigma: args.tilt_sigma,
        })
    } else if v.get("cmm").is_some() {
        if args.fix_boresight || args.fix_boresight_roll {
            return Err(MirrorCalibrateError::Argument(
                "a CMM result gives the normal only: --fix-boresight and --fix-boresight-roll do not apply".into(),
            ));
        }
        let input = cmm_from_json(&v, sys.as_ref()).map_err(bad)?;
        let c = acv_calib::mirror_from_cmm(&input)?;
        let u_scale = check(c.chi2, c.dof, c.p_value)?;
        Ok(MirrorReport {
            views: 0,
            normal: c.normal_artefact,
            normal_std_arcsec: [c.std_rad[0] * A * u_scale, c.std_rad[1] * A * u_scale],
            boresight: None,
            boresight_fixed: Vec::new(),
            chi2: c.chi2,
            dof: c.dof,
            p_value: c.p_value,
            views_fit: None,
            cmm_fit: Some(c),
            u_scale,
            tilt_sigma: args.tilt_sigma,
        })
    } else {
        Err(bad(
            "expected a JSON array of acv measure --mode 6dof --json outputs, or {\"cmm\": {...}}".into(),
        ))
    }
}

/// The JSON report of `acv calibrate mirror` (docs/calibrate.md lists every key).
pub fn mirror_json(r: &MirrorReport) -> Value {
    use acv_core::conventions::ARCSEC_PER_RAD as A;
    let n = r.normal;
    let mut j = json!({
        "source": if r.cmm_fit.is_some() { "cmm" } else { "views" },
        "mirror_normal": [n.x, n.y, n.z],
        "mirror_normal_std_arcsec": r.normal_std_arcsec,
        "boresight_rotation_vector_rad": r.boresight.map(|b| json!(b.0)).unwrap_or(Value::Null),
        "boresight_std_arcsec": r.boresight.map(|b| json!(b.1)).unwrap_or(Value::Null),
        "boresight_fixed": r.boresight_fixed,
        "views": r.views,
        "chi2": r.chi2,
        "dof": r.dof,
        "p_value": r.p_value,
        "alpha": MIRROR_ALPHA,
        "verdict": r.verdict(),
        "u_scale": r.u_scale,
    });
    if let Some(c) = &r.views_fit {
        j["residual_rms_arcsec"] = json!(c.residual_rms_rad * A);
        j["residuals_arcsec"] = json!(c.residuals_rad.iter().map(|x| [x[0] * A, x[1] * A]).collect::<Vec<_>>());
        let cov: Vec<Vec<f64>> = (0..5)
            .map(|a| {
                (0..5)
                    .map(|b| c.covariance[(a, b)] * A * A * r.u_scale * r.u_scale)
                    .collect()
            })
            .collect();
        j["covariance_arcsec2"] = json!(cov);
        j["parameters"] = json!(acv_calib::mirror::PARAMETER_NAMES);
        j["tilt_sigma"] = json!(match r.tilt_sigma {
            TiltSigma::Statistics => "statistics",
            TiltSigma::Used => "used",
        });
        j["iterations"] = json!(c.iterations);
    } else if let Some(c) = &r.cmm_fit {
        j["residual_rms_arcsec"] = Value::Null;
        j["plane_rms_um"] = json!(c.plane_rms_mm * 1000.0);
        j["board_rms_um"] = json!(c.board_rms_mm * 1000.0);
        let cov: Vec<Vec<f64>> = (0..2)
            .map(|a| {
                (0..2)
                    .map(|b| c.covariance[(a, b)] * A * A * r.u_scale * r.u_scale)
                    .collect()
            })
            .collect();
        j["covariance_arcsec2"] = json!(cov);
    }
    j
}

/// The text report of `acv calibrate mirror`.
pub fn mirror_text(r: &MirrorReport) -> String {
    use acv_core::conventions::ARCSEC_PER_RAD as A;
    let n = r.normal;
    let (t, p) = acv_core::autocollimation::tilts_from_normal(&n);
    let mut s = match (&r.views_fit, &r.cmm_fit) {
        (Some(_), _) => format!("mirror calibration from {} views\n", r.views),
        _ => "mirror normal from a CMM measurement\n".to_string(),
    };
    s.push_str(&format!(
        "  mirror_normal = [{:.9}, {:.9}, {:.9}]   (artefact tilts {:.2} / {:.2} arcsec ± {:.3} / {:.3} arcsec)\n",
        n.x,
        n.y,
        n.z,
        t * A,
        p * A,
        r.normal_std_arcsec[0],
        r.normal_std_arcsec[1]
    ));
    if let Some((b, sd)) = r.boresight {
        s.push_str(&format!(
            "  boresight_rotation_vector_rad = [{:.4e}, {:.4e}, {:.4e}]   ({:.2}, {:.2}, {:.2} arcsec ± {:.3}, {:.3}, {:.3} arcsec)\n",
            b[0], b[1], b[2], b[0] * A, b[1] * A, b[2] * A, sd[0], sd[1], sd[2]
        ));
        if !r.boresight_fixed.is_empty() {
            s.push_str(&format!("  boresight fixed: {}\n", r.boresight_fixed.join(", ")));
        }
    }
    if let Some(c) = &r.views_fit {
        s.push_str(&format!(
            "  residuals: RMS {:.3} arcsec over {} tilts\n",
            c.residual_rms_rad * A,
            2 * r.views
        ));
    }
    if let Some(c) = &r.cmm_fit {
        s.push_str(&format!(
            "  plane RMS {:.3} um, board fit RMS {:.3} um\n",
            c.plane_rms_mm * 1000.0,
            c.board_rms_mm * 1000.0
        ));
    }
    s.push_str(&format!(
        "consistency: {} (chi2 {:.3}/{} p {:.3}; alpha {})",
        r.verdict(),
        r.chi2,
        r.dof,
        r.p_value,
        MIRROR_ALPHA
    ));
    if r.u_scale != 1.0 {
        s.push_str(&format!("; uncertainties scaled by the Birge ratio {:.3}", r.u_scale));
    }
    s
}

/// Run `acv calibrate mirror` and return its output.
pub fn run_mirror(args: &MirrorArgs) -> Result<String, MirrorCalibrateError> {
    let r = calibrate_mirror_cmd(args)?;
    if let (Some(out), Some(cfg)) = (&args.out, &args.config) {
        use crate::config::{ArtefactUncertaintySection, SystemFile};
        let text = crate::limits::read_to_string(cfg).map_err(|e| crate::config::ConfigError::Io {
            path: cfg.clone(),
            message: e.to_string(),
        })?;
        let mut f = SystemFile::parse(&text)?;
        f.artefact.mirror_normal = [r.normal.x, r.normal.y, r.normal.z];
        if let Some((b, sd)) = r.boresight
            && r.boresight_fixed.len() < 3
        {
            f.autocollimator.boresight_rotation_vector_rad = Some(b);
            // The boresight's uncertainty (fixed components 0). Its roll, when estimated here,
            // is the channel's roll against the camera as the channel is calibrated: it
            // supersedes the characterisation's `roll_arcsec` (one rotation, stated once).
            let mut au = f.autocollimator.uncertainty.clone().unwrap_or_default();
            au.boresight_sigma_arcsec = Some(sd);
            if sd[2] > 0.0 {
                au.roll_arcsec = None;
            }
            f.autocollimator.uncertainty = Some(au);
        }
        let mut u = f
            .artefact
            .uncertainty
            .clone()
            .unwrap_or(ArtefactUncertaintySection::default());
        u.mirror_normal_sigma_arcsec = Some(r.normal_std_arcsec[0].max(r.normal_std_arcsec[1]));
        f.artefact.uncertainty = Some(u);
        crate::atomic::write(out, f.to_toml().as_bytes()).map_err(|source| MirrorCalibrateError::Output {
            path: out.display().to_string(),
            source,
        })?;
    }
    Ok(if args.json {
        mirror_json(&r).to_string()
    } else {
        mirror_text(&r)
    })
}
