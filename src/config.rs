//! The instrument's system configuration, `system.toml`: camera, autocollimation channel,
//! artefact and noise, validated on load and converted into the core's types.
//!
//! ```toml
//! [camera]                       # the photogrammetry (working-focus) camera, OpenCV model
//! width = 2448
//! height = 2048
//! fx = 14492.75
//! fy = 14492.75
//! cx = 1223.5
//! cy = 1023.5
//! dist = [-0.08, 0.0, 0.0, 0.0, 0.0]   # k1, k2, p1, p2[, k3]
//! # or instead of the six values and dist: file = "cam.yaml" (OpenCV or ROS YAML, path
//! # relative to this file), with optional format = "opencv" | "ros" (default: detected)
//!
//! [autocollimator]               # the infinity-focus channel
//! focal_px = 14492.75
//! zero_px = [1223.5, 1023.5]
//! coupling = [[1.0, 0.0], [0.0, 1.0]]          # optional, row-major
//! boresight_rotation_vector_rad = [0.0, 0.0, 0.0]   # optional, channel -> camera
//! sigma_arcsec = 7.5             # standard uncertainty of each tilt
//!
//! [artefact]
//! cols = 9                       # inner corners along the board's x (i)
//! rows = 6                       # inner corners along y (j)
//! square_mm = 30.0               # nominal board, or: points_file = "points.csv"
//! mirror_normal = [0.0, 0.0, -1.0]
//! [[artefact.nests]]             # optional laser-tracker nests (artefact frame)
//! name = "N1"
//! xyz_mm = [-170.0, -120.0, -12.7]
//!
//! [noise]
//! sigma_px = 0.05                # or "estimate" (from the resection residuals)
//!
//! [spot]                         # optional: the spot finder (acv_core::spot::SpotConfig)
//! gain_dn_per_e = 0.378          # every key optional, omitted ones keep the core's default:
//! # saturation_dn, threshold_sigmas, min_contrast_dn, ambiguity_ratio, min_pixels,
//! # window_sigmas, row_step, max_reduced_chi2, model = "gaussian" | "airy"
//!
//! [simulate.pose]                # optional: a Monte Carlo study (acv simulate), see
//! t_mm = [0.0, 0.0, 5000.0]      # SimulateSection; also [simulate.uncertainty], .mc, .image,
//! euler_xyz_arcsec = [0.0, 0.0, 0.0]   # .spot, .sweep (the sim TOML's tables)
//! ```
//!
//! This is the one configuration of the instrument: `acv measure`, `compare`, `camera export`,
//! `config`, `spot --config` and `simulate --config` all read it. The camera is the core's one
//! [`Camera`] type; [`CameraSection`] is the converter from the `[camera]` keys, and the camera
//! files are read by [`crate::camera_files`], on which this module builds.
//!
//! Every key is checked: unknown keys are refused (a typo must not silently change a
//! measurement), and every value is validated with a typed [`ConfigError`]:
//! - numbers must be finite; focal lengths, sizes, `square_mm`, `sigma_arcsec`, `sigma_px` > 0;
//! - `dist` has 4 or 5 entries (`k3 = 0` for 4); OpenCV's longer vectors (8, 12, 14) are accepted
//!   only when every coefficient past `k3` is exactly 0 (the core has no rational or thin-prism
//!   model, and dropping a non-zero term would silently change every pixel);
//! - the coupling matrix must be invertible, which [`Autocollimator::validate`] decides;
//! - the mirror normal may be off unit length by at most [`NORMAL_TOLERANCE`] (rounded decimals of
//!   a calibrated normal) and is then normalised; anything further from unit is refused, since a
//!   vector like `[0, 0, -2]` or `[0.1, 0, -1]` is more likely a typing error than a normal. It must
//!   point out of the printed face (`z < 0`): the camera sees the board and the mirror at once;
//! - `cols`, `rows` between 2 and [`acv_core::chessboard::MAX_SIDE`];
//! - exactly one of `square_mm` and `points_file`, and either inline camera values or `file`
//!   (two definitions of the same thing are an error, never a silent choice);
//! - nests: unique names, at least 3, not collinear (a best fit needs three).
//!
//! ## The points file (`points_file`)
//! CSV with a header, `#` comments allowed, one calibrated corner per row in the pinned board
//! frame (mm), keyed either by `i,j,x_mm,y_mm,z_mm` or by `index,x_mm,y_mm,z_mm` with
//! `index = j · cols + i` (the detector's row-major order). Every corner must appear exactly once.

use std::path::{Path, PathBuf};

use acv_core::autocollimation::{AutocollimationError, Autocollimator};
use acv_core::chessboard::{Board, MAX_SIDE};
use acv_core::conventions::ARCSEC_PER_RAD;
use acv_core::math::Vec3;
use acv_core::nalgebra::{Matrix2, Vector2};
use acv_core::rotation::exp_so3;
use acv_core::spot::{SpotConfig, SpotModel};
use acv_sim::mc::config::{
    ArtefactConfig, CameraConfig, ImageConfig, McConfig, PoseConfig, SimConfig, SpotTableConfig, SweepConfig,
    UncertaintyConfig,
};
use serde::{Deserialize, Serialize};

pub use crate::camera_files::Camera;
use crate::camera_files::{
    self, CameraFileError, CameraFormat, CameraValueError, camera_from_parts, distortion_from_opencv,
};

/// Largest accepted deviation of `|mirror_normal|` from 1 before it is normalised.
pub const NORMAL_TOLERANCE: f64 = 1e-3;

/// Why a system configuration was refused. The message names the key.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("Io: {path}: {message}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        message: String,
    },
    /// Not valid TOML, an unknown or duplicate key, a missing key or a wrong type.
    #[error("Syntax: {0}")]
    Syntax(String),
    /// A number is NaN or infinite.
    #[error("NonFinite: {key} is NaN or infinite")]
    NonFinite {
        /// The key.
        key: &'static str,
    },
    /// A value that must be strictly positive is not.
    #[error("NotPositive: {key} must be > 0 (got {value})")]
    NotPositive {
        /// The key.
        key: &'static str,
        /// The value.
        value: f64,
    },
    /// The distortion vector has an unsupported length or non-zero terms the core cannot model.
    #[error("Distortion: {0}")]
    Distortion(String),
    /// The autocollimation channel is invalid (singular coupling, ...).
    #[error("Autocollimator: {0:?}")]
    Autocollimator(AutocollimationError),
    /// The mirror normal is zero, far from unit length or faces away from the camera.
    #[error("MirrorNormal: {0}")]
    MirrorNormal(String),
    /// Board dimensions out of range.
    #[error("Board: {0}")]
    Board(String),
    /// The same quantity is given twice, or neither way.
    #[error("Definition: {0}")]
    Definition(String),
    /// The points file is missing or malformed.
    #[error("PointsFile: {path}: {message}")]
    PointsFile {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// The nests are not usable for a best fit.
    #[error("Nests: {0}")]
    Nests(String),
    /// A spot finder setting (`[spot]`) is out of its documented range.
    #[error("Spot: {0}")]
    Spot(String),
    /// The camera file could not be imported.
    #[error("CameraFile: {0}")]
    CameraFile(#[from] CameraFileError),
    /// A finite value outside what the instrument can use (the message names the key and the
    /// allowed range; see [`crate::validate`]).
    #[error("Range: {0}")]
    Range(String),
    /// A `[devices]` value is refused (see [`crate::devices`]).
    #[error("Devices: {0}")]
    Devices(#[from] crate::devices::DevicesError),
}

/// The `[camera]` section as written: the converter between `system.toml`'s camera keys (all
/// optional, the distortion as OpenCV's `dist = [...]` vector, or a `file` reference) and the
/// core's [`Camera`] ([`CameraSection::from_camera`], [`CameraSection::inline_camera`]).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraSection {
    /// Image width, px.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub width: Option<u32>,
    /// Image height, px.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub height: Option<u32>,
    /// Focal length along u, px.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fx: Option<f64>,
    /// Focal length along v, px.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fy: Option<f64>,
    /// Principal point u, px.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cx: Option<f64>,
    /// Principal point v, px.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cy: Option<f64>,
    /// `[k1, k2, p1, p2]` or `[k1, k2, p1, p2, k3]` (longer OpenCV vectors with zero tails).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub dist: Option<Vec<f64>>,
    /// A camera file (OpenCV FileStorage YAML or ROS camera_info), relative to the config file.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub file: Option<PathBuf>,
    /// The camera file's format (detected from its keys when omitted).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub format: Option<CameraFormat>,
    /// Pixel pitch, µm (optional, also beside `file`: only the focal-length sweep of
    /// `acv simulate` needs it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pixel_um: Option<f64>,
    /// What the calibration leaves uncertain (`[camera.uncertainty]`, written by
    /// `acv calibrate camera`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub uncertainty: Option<CameraUncertaintySection>,
}

/// `[camera.uncertainty]`: either the full `covariance` (9×9 in the order fx, fy, cx, cy, k1,
/// k2, p1, p2, k3; px² and unitless), or standard uncertainties per parameter (uncorrelated;
/// the ones not given are taken as exact). Not both.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraUncertaintySection {
    /// The 9×9 covariance.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub covariance: Option<Vec<Vec<f64>>>,
    /// Standard uncertainty of fx, px.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fx: Option<f64>,
    /// Of fy, px.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fy: Option<f64>,
    /// Of cx, px.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cx: Option<f64>,
    /// Of cy, px.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cy: Option<f64>,
    /// Of k1.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub k1: Option<f64>,
    /// Of k2.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub k2: Option<f64>,
    /// Of p1.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub p1: Option<f64>,
    /// Of p2.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub p2: Option<f64>,
    /// Of k3.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub k3: Option<f64>,
}

/// The covariance of the nine intrinsics (order of [`acv_core::camera::N_INTRINSICS`]).
pub type IntrinsicsCovariance = [[f64; 9]; 9];

impl CameraUncertaintySection {
    /// Validate into a covariance: finite, symmetric to 1e-9 relative, positive semi-definite
    /// (a Cholesky factorisation of the matrix plus 1e-12 of its trace succeeds), standard
    /// uncertainties non-negative.
    pub fn covariance(&self) -> Result<IntrinsicsCovariance, ConfigError> {
        let stds = [
            self.fx, self.fy, self.cx, self.cy, self.k1, self.k2, self.p1, self.p2, self.k3,
        ];
        let mut c = [[0.0; 9]; 9];
        match &self.covariance {
            Some(rows) => {
                if stds.iter().any(Option::is_some) {
                    return Err(ConfigError::Definition(
                        "camera.uncertainty: give covariance or per-parameter standard uncertainties, not both".into(),
                    ));
                }
                if rows.len() != 9 || rows.iter().any(|r| r.len() != 9) {
                    return Err(ConfigError::Definition(
                        "camera.uncertainty.covariance must be 9x9 (fx, fy, cx, cy, k1, k2, p1, p2, k3)".into(),
                    ));
                }
                for (a, r) in rows.iter().enumerate() {
                    for (b, v) in r.iter().enumerate() {
                        c[a][b] = finite("camera.uncertainty.covariance", *v)?;
                    }
                }
                for a in 0..9 {
                    for b in 0..a {
                        let scale = (c[a][a].abs() * c[b][b].abs()).sqrt().max(f64::MIN_POSITIVE);
                        if (c[a][b] - c[b][a]).abs() > 1e-9 * scale {
                            return Err(ConfigError::Definition(format!(
                                "camera.uncertainty.covariance is not symmetric at ({a}, {b})"
                            )));
                        }
                    }
                }
                let m = nalgebra::SMatrix::<f64, 9, 9>::from_fn(|a, b| c[a][b]);
                let tr = m.trace();
                if (0..9).any(|a| c[a][a] < 0.0)
                    || (m + nalgebra::SMatrix::<f64, 9, 9>::identity() * (1e-12 * tr.max(f64::MIN_POSITIVE)))
                        .cholesky()
                        .is_none()
                {
                    return Err(ConfigError::Definition(
                        "camera.uncertainty.covariance is not positive semi-definite".into(),
                    ));
                }
            }
            None => {
                const KEYS: [&str; 9] = [
                    "camera.uncertainty.fx",
                    "camera.uncertainty.fy",
                    "camera.uncertainty.cx",
                    "camera.uncertainty.cy",
                    "camera.uncertainty.k1",
                    "camera.uncertainty.k2",
                    "camera.uncertainty.p1",
                    "camera.uncertainty.p2",
                    "camera.uncertainty.k3",
                ];
                for (a, s) in stds.iter().enumerate() {
                    if let Some(s) = s {
                        let s = finite(KEYS[a], *s)?;
                        if s < 0.0 {
                            return Err(ConfigError::Definition(format!("{} must be >= 0 (got {s})", KEYS[a])));
                        }
                        c[a][a] = s * s;
                    }
                }
            }
        }
        Ok(c)
    }
}

/// The `[autocollimator]` section as written.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AutocollimatorSection {
    /// Focal length of the infinity-focus channel, px.
    pub focal_px: f64,
    /// Spot position for a mirror square to the beam, px.
    pub zero_px: [f64; 2],
    /// 2×2 coupling / scale matrix, row-major (identity when omitted).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub coupling: Option<[[f64; 2]; 2]>,
    /// Boresight rotation channel → camera as a rotation vector, rad (none when omitted).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub boresight_rotation_vector_rad: Option<[f64; 3]>,
    /// Standard uncertainty of each tilt, arcsec.
    pub sigma_arcsec: f64,
    /// What the characterisation left uncertain (`[autocollimator.uncertainty]`, written by
    /// `acv calibrate autocollimator`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub uncertainty: Option<AutocollimatorUncertaintySection>,
}

/// `[autocollimator.uncertainty]`: standard uncertainties from the characterisation against an
/// angle reference (all optional, each finite and >= 0).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AutocollimatorUncertaintySection {
    /// Of a measured tilt from the calibration's parameters, worst over the range, arcsec.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tilt_arcsec: Option<f64>,
    /// The calibrated range (largest reference tilt), arcsec: outside it the characterisation
    /// is an extrapolation.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub range_arcsec: Option<f64>,
    /// RMS residual of the characterisation run, arcsec.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub residual_rms_arcsec: Option<f64>,
    /// Of `focal_px`, px.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub focal_px: Option<f64>,
    /// Of `zero_px`, px.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub zero_px: Option<[f64; 2]>,
    /// Of the channel's roll about its own optical axis against the camera, arcsec (what the
    /// coupling's rotation part leaves uncertain; propagated as a boresight rotation about `z`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub roll_arcsec: Option<f64>,
    /// Of each off-diagonal element of the 2×2 coupling (cross-talk of the spot axes),
    /// dimensionless.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub coupling: Option<f64>,
    /// Of the boresight's rotation vector (`boresight_rotation_vector_rad`), per component
    /// `[x, y, z]` about the camera axes, arcsec: what `acv calibrate mirror` reports as
    /// `boresight_std_arcsec` (and `--out` writes). Its `z` and `roll_arcsec` describe one
    /// rotation, the channel's roll against the camera: give one of them.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub boresight_sigma_arcsec: Option<[f64; 3]>,
    /// The full 6×6 covariance of the channel's parameters in the order `focal_px, zero_x_px,
    /// zero_y_px, coupling_00, coupling_01, coupling_10` (px², px², px², unitless;
    /// `coupling_11` follows from the coupling's unit determinant), as `acv calibrate
    /// autocollimator` estimates it. When given, the budget propagates it (correlations
    /// included; the coupling carries the channel's roll) and `focal_px`, `zero_px`,
    /// `roll_arcsec`, `coupling` are summaries, not propagated again.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub covariance: Option<Vec<Vec<f64>>>,
}

impl AutocollimatorUncertaintySection {
    /// The 6×6 `covariance`, checked: 6 rows of 6 finite values, symmetric, positive
    /// semi-definite, each standard uncertainty within a first-order budget's range (1000 px for
    /// the focal length and the zero, 0.1 for a coupling element); `None` when not given.
    pub fn channel_covariance(&self) -> Result<Option<[[f64; 6]; 6]>, ConfigError> {
        const KEY: &str = "autocollimator.uncertainty.covariance";
        let Some(rows) = &self.covariance else {
            return Ok(None);
        };
        if rows.len() != 6 || rows.iter().any(|r| r.len() != 6) {
            return Err(ConfigError::Definition(format!(
                "{KEY} must be 6x6 (focal_px, zero_x_px, zero_y_px, coupling_00, coupling_01, coupling_10)"
            )));
        }
        let mut c = [[0.0; 6]; 6];
        for (a, r) in rows.iter().enumerate() {
            for (b, v) in r.iter().enumerate() {
                c[a][b] = finite(KEY, *v)?;
            }
        }
        for a in 0..6 {
            for b in 0..a {
                let scale = (c[a][a].abs() * c[b][b].abs()).sqrt().max(f64::MIN_POSITIVE);
                if (c[a][b] - c[b][a]).abs() > 1e-9 * scale {
                    return Err(ConfigError::Definition(format!("{KEY} is not symmetric at ({a}, {b})")));
                }
            }
        }
        let m = nalgebra::SMatrix::<f64, 6, 6>::from_fn(|a, b| c[a][b]);
        let tr = m.trace();
        if (0..6).any(|a| c[a][a] < 0.0)
            || (m + nalgebra::SMatrix::<f64, 6, 6>::identity() * (1e-12 * tr.max(f64::MIN_POSITIVE)))
                .cholesky()
                .is_none()
        {
            return Err(ConfigError::Definition(format!("{KEY} is not positive semi-definite")));
        }
        for (a, max) in [1e3, 1e3, 1e3, 0.1, 0.1, 0.1].into_iter().enumerate() {
            let sd = c[a][a].sqrt();
            if sd > max {
                return Err(ConfigError::Range(format!(
                    "{KEY}: the standard uncertainty of parameter {a} is {sd}; must be <= {max} for a first-order budget"
                )));
            }
        }
        Ok(Some(c))
    }

    /// Every value finite and non-negative.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.channel_covariance()?.is_some() && self.boresight_sigma_arcsec.is_some_and(|b| b[2] > 0.0) {
            return Err(ConfigError::Definition(
                "autocollimator.uncertainty: covariance carries the channel's roll (in its coupling) and boresight_sigma_arcsec's z is that roll too: give it as 0".into(),
            ));
        }
        let z = self.zero_px.unwrap_or([0.0; 2]);
        for (key, v) in [
            ("autocollimator.uncertainty.tilt_arcsec", self.tilt_arcsec),
            ("autocollimator.uncertainty.range_arcsec", self.range_arcsec),
            (
                "autocollimator.uncertainty.residual_rms_arcsec",
                self.residual_rms_arcsec,
            ),
            ("autocollimator.uncertainty.focal_px", self.focal_px),
            ("autocollimator.uncertainty.zero_px", Some(z[0])),
            ("autocollimator.uncertainty.zero_px", Some(z[1])),
            ("autocollimator.uncertainty.roll_arcsec", self.roll_arcsec),
            ("autocollimator.uncertainty.coupling", self.coupling),
            (
                "autocollimator.uncertainty.boresight_sigma_arcsec",
                self.boresight_sigma_arcsec.map(|b| b[0]),
            ),
            (
                "autocollimator.uncertainty.boresight_sigma_arcsec",
                self.boresight_sigma_arcsec.map(|b| b[1]),
            ),
            (
                "autocollimator.uncertainty.boresight_sigma_arcsec",
                self.boresight_sigma_arcsec.map(|b| b[2]),
            ),
        ] {
            if let Some(v) = v {
                finite(key, v)?;
                if v < 0.0 {
                    return Err(ConfigError::Definition(format!("{key} must be >= 0 (got {v})")));
                }
            }
        }
        // First order only: a parameter whose uncertainty is this large makes the linear
        // propagation meaningless, and is more likely a unit error (arcsec for px, ...).
        for (key, v, max) in [
            ("autocollimator.uncertainty.zero_px", Some(z[0].max(z[1])), 1e3),
            ("autocollimator.uncertainty.roll_arcsec", self.roll_arcsec, 36_000.0),
            ("autocollimator.uncertainty.coupling", self.coupling, 0.1),
            (
                "autocollimator.uncertainty.boresight_sigma_arcsec",
                self.boresight_sigma_arcsec.map(|b| b[0].max(b[1]).max(b[2])),
                36_000.0,
            ),
        ] {
            if let Some(v) = v
                && v > max
            {
                return Err(ConfigError::Range(format!(
                    "{key} = {v}; must be <= {max} for a first-order budget"
                )));
            }
        }
        if let Some(b) = self.boresight_sigma_arcsec
            && b[2] > 0.0
            && self.roll_arcsec.is_some_and(|r| r > 0.0)
        {
            return Err(ConfigError::Definition(
                "autocollimator.uncertainty: boresight_sigma_arcsec's z and roll_arcsec describe one rotation (the channel's roll against the camera): give one of them (0 for the other)".into(),
            ));
        }
        Ok(())
    }

    /// True when a parameter of the channel is given an uncertainty that the budget propagates
    /// (`focal_px`, `zero_px`, `roll_arcsec`, `coupling`; `tilt_arcsec` and the others are
    /// summaries of the same characterisation, reported but not propagated again).
    pub fn propagates(&self) -> bool {
        self.covariance.is_some()
            || self.focal_px.is_some()
            || self.zero_px.is_some()
            || self.roll_arcsec.is_some()
            || self.coupling.is_some()
    }
}

/// `[artefact.uncertainty]`: what the artefact's calibration leaves uncertain (all optional,
/// each finite and >= 0; an omitted one is taken as exact, and the reports say so).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArtefactUncertaintySection {
    /// Standard uncertainty of each coordinate of each corner point, µm (independent between
    /// points and coordinates: the CMM's or the printer's placement error).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub points_sigma_um: Option<f64>,
    /// Standard uncertainty of each of the two tilts of the mirror normal in the artefact frame,
    /// arcsec.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mirror_normal_sigma_arcsec: Option<f64>,
    /// Relative standard uncertainty of the board's scale (all points scaled about the origin
    /// together: the square size, thermal expansion), dimensionless.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub square_scale_rel_sigma: Option<f64>,
}

impl ArtefactUncertaintySection {
    /// Every value finite, >= 0, and small enough for a first-order budget (points <= 10 mm,
    /// normal <= 10 degrees, scale <= 10 %): beyond, the linear propagation is meaningless and
    /// the value is more likely a unit error.
    pub fn validate(&self) -> Result<(), ConfigError> {
        for (key, v, max) in [
            ("artefact.uncertainty.points_sigma_um", self.points_sigma_um, 10_000.0),
            (
                "artefact.uncertainty.mirror_normal_sigma_arcsec",
                self.mirror_normal_sigma_arcsec,
                36_000.0,
            ),
            (
                "artefact.uncertainty.square_scale_rel_sigma",
                self.square_scale_rel_sigma,
                0.1,
            ),
        ] {
            if let Some(v) = v {
                finite(key, v)?;
                if v < 0.0 {
                    return Err(ConfigError::Definition(format!("{key} must be >= 0 (got {v})")));
                }
                if v > max {
                    return Err(ConfigError::Range(format!(
                        "{key} = {v}; must be <= {max} for a first-order budget"
                    )));
                }
            }
        }
        Ok(())
    }
}

/// One laser-tracker nest as written.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NestSection {
    /// Name, unique.
    pub name: String,
    /// Calibrated centre in the artefact frame, mm.
    pub xyz_mm: [f64; 3],
}

/// The `[artefact]` section as written.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArtefactSection {
    /// Inner corners along i (x).
    pub cols: u32,
    /// Inner corners along j (y).
    pub rows: u32,
    /// Nominal square size, mm (exclusive with `points_file`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub square_mm: Option<f64>,
    /// Calibrated corner coordinates (CSV), relative to the config file.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub points_file: Option<PathBuf>,
    /// Outward mirror normal in the artefact frame (unit within [`NORMAL_TOLERANCE`]).
    pub mirror_normal: [f64; 3],
    /// Reference nests for a laser tracker.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub nests: Vec<NestSection>,
    /// What the artefact's calibration leaves uncertain (`[artefact.uncertainty]`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub uncertainty: Option<ArtefactUncertaintySection>,
}

/// `sigma_px` as written: a number or `"estimate"`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum SigmaPxSection {
    /// A fixed standard uncertainty, px.
    Value(f64),
    /// The word `"estimate"`.
    Word(String),
}

/// The `[noise]` section as written.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NoiseSection {
    /// Corner standard uncertainty, px, or `"estimate"`.
    pub sigma_px: SigmaPxSection,
}

/// The spot model named in a config file.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ModelName {
    /// [`acv_core::spot::SpotModel::Gaussian`].
    Gaussian,
    /// [`acv_core::spot::SpotModel::Airy`].
    Airy,
}

impl From<ModelName> for SpotModel {
    fn from(m: ModelName) -> Self {
        match m {
            ModelName::Gaussian => SpotModel::Gaussian,
            ModelName::Airy => SpotModel::Airy,
        }
    }
}

/// The optional `[spot]` section as written: the spot finder's settings
/// ([`acv_core::spot::SpotConfig`]); every omitted key keeps the core's default, so a file
/// without the section uses [`SpotConfig::default`].
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SpotSection {
    /// Conversion gain, DN per electron (omitted: estimated from the spot).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gain_dn_per_e: Option<f64>,
    /// Saturation level, DN (omitted: `2^bits − 1` of the frame).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub saturation_dn: Option<u32>,
    /// Detection threshold in units of the measured background noise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub threshold_sigmas: Option<f64>,
    /// Minimum threshold above the background, DN.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min_contrast_dn: Option<f64>,
    /// Fraction of the spot's flux that makes a second region a rival.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ambiguity_ratio: Option<f64>,
    /// Minimum above-threshold pixels of a spot.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min_pixels: Option<u32>,
    /// Half-width of the fit window in spot widths.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub window_sigmas: Option<f64>,
    /// Row step of the coarse search.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub row_step: Option<usize>,
    /// Largest accepted reduced χ² of the fit (omitted: any).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_reduced_chi2: Option<f64>,
    /// Spot model of the final fit: `"gaussian"` (default) or `"airy"`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model: Option<ModelName>,
}

impl SpotSection {
    /// The finder settings: the given values over [`SpotConfig::default`] (not yet validated).
    pub fn spot_config(&self) -> SpotConfig {
        let d = SpotConfig::default();
        SpotConfig {
            threshold_sigmas: self.threshold_sigmas.unwrap_or(d.threshold_sigmas),
            min_contrast_dn: self.min_contrast_dn.unwrap_or(d.min_contrast_dn),
            row_step: self.row_step.unwrap_or(d.row_step),
            ambiguity_ratio: self.ambiguity_ratio.unwrap_or(d.ambiguity_ratio),
            min_pixels: self.min_pixels.unwrap_or(d.min_pixels),
            window_sigmas: self.window_sigmas.unwrap_or(d.window_sigmas),
            saturation_dn: self.saturation_dn.or(d.saturation_dn),
            gain_dn_per_e: self.gain_dn_per_e.or(d.gain_dn_per_e),
            max_reduced_chi2: self.max_reduced_chi2.unwrap_or(d.max_reduced_chi2),
            model: self.model.map_or(d.model, SpotModel::from),
        }
    }
}

/// The optional `[simulate]` section as written: the settings of a Monte Carlo study of this
/// instrument (`acv simulate --config system.toml`), the sub-tables of the sim TOML
/// (`acv_sim::mc::config`, same keys and defaults) under `simulate.`. What the instrument
/// already states is taken from its own sections and may not be repeated here: the camera from
/// `[camera]` (plus its `pixel_um`), the board and mirror from `[artefact]`, the channel's focal
/// length and zero from `[autocollimator]`, the corner noise from `[noise]` and the
/// autocollimation uncertainty from `autocollimator.sigma_arcsec` (the study's
/// `autocollimation_U_k2_arcsec` is twice it). [`SystemFile::sim_config`] is the converter.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimulateSection {
    /// The nominal (true) pose of the artefact.
    pub pose: PoseConfig,
    /// The input uncertainties besides the corner noise and the autocollimation uncertainty.
    #[serde(default)]
    pub uncertainty: UncertaintyConfig,
    /// Monte Carlo settings.
    #[serde(default)]
    pub mc: McConfig,
    /// Rendering settings of the image level.
    #[serde(default)]
    pub image: ImageConfig,
    /// The spot frame of the image level (without the channel's focal length and zero).
    #[serde(default)]
    pub spot: SpotTableConfig,
    /// An optional sweep.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sweep: Option<SweepConfig>,
}

/// The whole file as written (what [`SystemFile::to_toml`] writes back).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SystemFile {
    /// The photogrammetry camera.
    pub camera: CameraSection,
    /// The autocollimation channel.
    pub autocollimator: AutocollimatorSection,
    /// The artefact.
    pub artefact: ArtefactSection,
    /// Corner noise.
    pub noise: NoiseSection,
    /// The spot finder's settings (optional: the core's defaults).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub spot: Option<SpotSection>,
    /// A Monte Carlo study of this instrument (optional; only `acv simulate` reads it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub simulate: Option<SimulateSection>,
    /// The camera, LED and focus actuator `acv run` drives (optional; see [`crate::devices`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub devices: Option<crate::devices::DevicesSection>,
}

/// How the corner noise is known.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum CornerNoise {
    /// A fixed standard uncertainty per pixel coordinate, px.
    SigmaPx(f64),
    /// Estimate it from the resection residuals (`rms_px` with the fit's degrees of freedom).
    Estimate,
}

/// A reference nest in the artefact frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Nest {
    /// Its name (the key in a tracker's nest file).
    pub name: String,
    /// Centre, artefact frame, mm.
    pub xyz_mm: [f64; 3],
}

/// A validated system configuration in the core's types.
#[derive(Clone, Debug, PartialEq)]
pub struct SystemConfig {
    /// The photogrammetry camera.
    pub camera: Camera,
    /// The autocollimation channel (coupling and boresight applied as configured).
    pub autocollimator: Autocollimator,
    /// Standard uncertainty of each tilt, rad.
    pub sigma_tilt_rad: f64,
    /// The board the detector looks for.
    pub board: Board,
    /// The artefact-frame points of the corners, mm, in the detector's row-major `(j, i)` order.
    pub points_mm: Vec<[f64; 3]>,
    /// Unit outward mirror normal, artefact frame.
    pub mirror_normal_artefact: Vec3,
    /// Reference nests (empty when none).
    pub nests: Vec<Nest>,
    /// Corner noise.
    pub noise: CornerNoise,
    /// The spot finder's settings (validated).
    pub spot: SpotConfig,
    /// The covariance of the camera's intrinsics from `[camera.uncertainty]` (`None`: the
    /// configuration treats the intrinsics as exact, and reports say so).
    pub camera_covariance: Option<IntrinsicsCovariance>,
    /// `[autocollimator.uncertainty]` as validated (`None`: the channel's calibration is taken
    /// as exact beyond `sigma_arcsec`, and reports say so).
    pub autocollimator_uncertainty: Option<AutocollimatorUncertaintySection>,
    /// `[artefact.uncertainty]` as validated (`None`: points, mirror normal and scale exact).
    pub artefact_uncertainty: Option<ArtefactUncertaintySection>,
}

fn finite(key: &'static str, v: f64) -> Result<f64, ConfigError> {
    if v.is_finite() {
        Ok(v)
    } else {
        Err(ConfigError::NonFinite { key })
    }
}

fn positive(key: &'static str, v: f64) -> Result<f64, ConfigError> {
    finite(key, v)?;
    if v > 0.0 {
        Ok(v)
    } else {
        Err(ConfigError::NotPositive { key, value: v })
    }
}

impl From<CameraValueError> for ConfigError {
    fn from(e: CameraValueError) -> Self {
        match e {
            CameraValueError::NonFinite { key } => ConfigError::NonFinite { key },
            CameraValueError::NotPositive { key, value } => ConfigError::NotPositive { key, value },
            CameraValueError::Distortion(m) => ConfigError::Distortion(m),
            CameraValueError::Range { key, value, range } => {
                ConfigError::Range(format!("{key} = {value}; must be {range}"))
            }
        }
    }
}

impl CameraSection {
    /// The section of a camera (`dist` with all five coefficients).
    pub fn from_camera(c: &Camera) -> Self {
        let k = &c.intrinsics;
        CameraSection {
            width: Some(c.width),
            height: Some(c.height),
            fx: Some(k.fx),
            fy: Some(k.fy),
            cx: Some(k.cx),
            cy: Some(k.cy),
            dist: Some(vec![k.k1, k.k2, k.p1, k.p2, k.k3]),
            file: None,
            format: None,
            pixel_um: None,
            uncertainty: None,
        }
    }

    /// Validate inline values into a [`Camera`] (no `file`).
    pub fn inline_camera(&self) -> Result<Camera, ConfigError> {
        let need = |v: Option<f64>, key: &'static str| {
            v.ok_or_else(|| ConfigError::Definition(format!("camera.{key} is missing (or give camera.file)")))
        };
        let width = self
            .width
            .ok_or_else(|| ConfigError::Definition("camera.width is missing (or give camera.file)".into()))?;
        let height = self
            .height
            .ok_or_else(|| ConfigError::Definition("camera.height is missing (or give camera.file)".into()))?;
        let fx = positive("camera.fx", need(self.fx, "fx")?)?;
        let fy = positive("camera.fy", need(self.fy, "fy")?)?;
        let cx = finite("camera.cx", need(self.cx, "cx")?)?;
        let cy = finite("camera.cy", need(self.cy, "cy")?)?;
        let d = distortion_from_opencv(
            self.dist
                .as_deref()
                .ok_or_else(|| ConfigError::Definition("camera.dist is missing (or give camera.file)".into()))?,
        )?;
        Ok(camera_from_parts(width, height, [fx, fy, cx, cy], d)?)
    }

    fn resolve(&self, base: &Path) -> Result<Camera, ConfigError> {
        match &self.file {
            None => {
                if self.format.is_some() {
                    return Err(ConfigError::Definition("camera.format without camera.file".into()));
                }
                self.inline_camera()
            }
            Some(f) => {
                let inline = self.width.is_some()
                    || self.height.is_some()
                    || self.fx.is_some()
                    || self.fy.is_some()
                    || self.cx.is_some()
                    || self.cy.is_some()
                    || self.dist.is_some();
                if inline {
                    return Err(ConfigError::Definition(
                        "camera.file and inline camera values both given: use one".into(),
                    ));
                }
                let path = base.join(f);
                Ok(camera_files::read_camera_file(&path, self.format)?)
            }
        }
    }
}

/// The `[camera]` section of `system.toml` for a camera, as TOML text (what `acv camera import`
/// prints).
pub fn camera_section_toml(c: &Camera) -> String {
    #[derive(Serialize)]
    struct Wrap {
        camera: CameraSection,
    }
    toml::to_string(&Wrap {
        camera: CameraSection::from_camera(c),
    })
    .expect("a camera section always serialises")
}

/// Read a points file for a `cols × rows` board (see the module docs for the format).
pub fn read_points_file(path: &Path, board: Board) -> Result<Vec<[f64; 3]>, ConfigError> {
    let err = |message: String| ConfigError::PointsFile {
        path: path.to_path_buf(),
        message,
    };
    let text = crate::limits::read_to_string(path).map_err(|e| err(e.to_string()))?;
    let mut rdr = csv::ReaderBuilder::new()
        .comment(Some(b'#'))
        .trim(csv::Trim::All)
        .from_reader(text.as_bytes());
    let header: Vec<String> = rdr
        .headers()
        .map_err(|e| err(e.to_string()))?
        .iter()
        .map(str::to_string)
        .collect();
    let by_ij = match header.iter().map(String::as_str).collect::<Vec<_>>().as_slice() {
        ["i", "j", "x_mm", "y_mm", "z_mm"] => true,
        ["index", "x_mm", "y_mm", "z_mm"] => false,
        _ => {
            return Err(err(format!(
                "header {header:?}; expected i,j,x_mm,y_mm,z_mm or index,x_mm,y_mm,z_mm"
            )));
        }
    };
    let n = board.corners();
    let mut pts: Vec<Option<[f64; 3]>> = vec![None; n];
    for (row, rec) in rdr.records().enumerate() {
        let line = row + 2;
        let rec = rec.map_err(|e| err(format!("line {line}: {e}")))?;
        if rec.len() != header.len() {
            return Err(err(format!(
                "line {line}: {} fields, expected {}",
                rec.len(),
                header.len()
            )));
        }
        let int = |k: usize| {
            rec[k]
                .parse::<usize>()
                .map_err(|_| err(format!("line {line}: {:?} is not a non-negative integer", &rec[k])))
        };
        let num = |k: usize| {
            let v = rec[k]
                .parse::<f64>()
                .map_err(|_| err(format!("line {line}: {:?} is not a number", &rec[k])))?;
            if v.is_finite() {
                Ok(v)
            } else {
                Err(err(format!("line {line}: {v} is not finite")))
            }
        };
        let (idx, first) = if by_ij {
            let (i, j) = (int(0)?, int(1)?);
            if i >= board.cols || j >= board.rows {
                return Err(err(format!(
                    "line {line}: corner ({i}, {j}) outside the {}x{} board",
                    board.cols, board.rows
                )));
            }
            (j * board.cols + i, 2)
        } else {
            let k = int(0)?;
            if k >= n {
                return Err(err(format!("line {line}: index {k} outside 0..{n}")));
            }
            (k, 1)
        };
        if pts[idx].is_some() {
            return Err(err(format!(
                "line {line}: corner ({}, {}) given twice",
                idx % board.cols,
                idx / board.cols
            )));
        }
        pts[idx] = Some([num(first)?, num(first + 1)?, num(first + 2)?]);
    }
    let missing: Vec<String> = pts
        .iter()
        .enumerate()
        .filter(|(_, p)| p.is_none())
        .take(5)
        .map(|(k, _)| format!("({}, {})", k % board.cols, k / board.cols))
        .collect();
    if !missing.is_empty() {
        return Err(err(format!("corners missing, e.g. {}", missing.join(", "))));
    }
    Ok(pts.into_iter().flatten().collect())
}

/// Write points in the `i,j,x_mm,y_mm,z_mm` form (floats round-trip exactly).
pub fn points_csv(board: Board, points_mm: &[[f64; 3]]) -> String {
    let mut s = String::from("i,j,x_mm,y_mm,z_mm\n");
    for (k, p) in points_mm.iter().enumerate() {
        s += &format!(
            "{},{},{:?},{:?},{:?}\n",
            k % board.cols,
            k / board.cols,
            p[0],
            p[1],
            p[2]
        );
    }
    s
}

fn unit_normal(m: [f64; 3]) -> Result<Vec3, ConfigError> {
    if !m.iter().all(|v| v.is_finite()) {
        return Err(ConfigError::NonFinite {
            key: "artefact.mirror_normal",
        });
    }
    let v = Vec3::from(m);
    let n = v.norm();
    if n == 0.0 {
        return Err(ConfigError::MirrorNormal("the normal is zero".into()));
    }
    if (n - 1.0).abs() > NORMAL_TOLERANCE {
        return Err(ConfigError::MirrorNormal(format!(
            "length {n:.6} differs from 1 by more than {NORMAL_TOLERANCE}: give a unit vector"
        )));
    }
    let u = v / n;
    if !(u.z < 0.0) {
        return Err(ConfigError::MirrorNormal(
            "z must be < 0: the normal points out of the mirror towards the camera, which sees the printed face".into(),
        ));
    }
    Ok(u)
}

fn nests(ns: &[NestSection]) -> Result<Vec<Nest>, ConfigError> {
    if ns.is_empty() {
        return Ok(Vec::new());
    }
    if ns.len() < 3 {
        return Err(ConfigError::Nests(format!(
            "{} nests; a best fit needs at least 3",
            ns.len()
        )));
    }
    let mut out: Vec<Nest> = Vec::with_capacity(ns.len());
    for n in ns {
        if !n.xyz_mm.iter().all(|v| v.is_finite()) {
            return Err(ConfigError::NonFinite {
                key: "artefact.nests.xyz_mm",
            });
        }
        if out.iter().any(|o| o.name == n.name) {
            return Err(ConfigError::Nests(format!("nest {:?} defined twice", n.name)));
        }
        out.push(Nest {
            name: n.name.clone(),
            xyz_mm: n.xyz_mm,
        });
    }
    let pts: Vec<[f64; 3]> = out.iter().map(|n| n.xyz_mm).collect();
    if acv_core::relative::spread_rank(&pts) < 2 {
        return Err(ConfigError::Nests(
            "the nests are (nearly) collinear or coincide".into(),
        ));
    }
    Ok(out)
}

impl SystemFile {
    /// Parse TOML text (unknown keys refused).
    pub fn parse(text: &str) -> Result<Self, ConfigError> {
        toml::from_str(text).map_err(|e: toml::de::Error| {
            let at = e.span().map(|sp| {
                let before = &text[..sp.start.min(text.len())];
                let line = before.matches('\n').count() + 1;
                let col = before.len() - before.rfind('\n').map_or(0, |k| k + 1) + 1;
                format!("line {line}, column {col}: ")
            });
            ConfigError::Syntax(format!(
                "{}{}",
                at.unwrap_or_default(),
                e.message().trim().replace('\n', " ")
            ))
        })
    }

    /// TOML text of this file.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("a SystemFile always serialises")
    }

    /// Validate and convert; relative paths (camera file, points file) are taken from `base`.
    pub fn resolve(&self, base: &Path) -> Result<SystemConfig, ConfigError> {
        let camera = self.camera.resolve(base)?;

        let a = &self.autocollimator;
        let mut ac = Autocollimator::new(
            positive("autocollimator.focal_px", a.focal_px)?,
            Vector2::new(
                finite("autocollimator.zero_px", a.zero_px[0])?,
                finite("autocollimator.zero_px", a.zero_px[1])?,
            ),
        );
        if let Some(m) = a.coupling {
            for v in m.iter().flatten() {
                finite("autocollimator.coupling", *v)?;
            }
            ac.coupling = Matrix2::new(m[0][0], m[0][1], m[1][0], m[1][1]);
        }
        if let Some(r) = a.boresight_rotation_vector_rad {
            for v in r {
                finite("autocollimator.boresight_rotation_vector_rad", v)?;
            }
            ac.boresight = exp_so3(&Vec3::from(r));
        }
        ac.validate().map_err(ConfigError::Autocollimator)?;
        crate::validate::autocollimator_geometry(&ac, "autocollimator.").map_err(ConfigError::Range)?;
        if let Some(u) = &a.uncertainty {
            u.validate()?;
            if let Some(s) = u.focal_px
                && s > 0.1 * a.focal_px
            {
                return Err(ConfigError::Range(format!(
                    "autocollimator.uncertainty.focal_px = {s}; must be <= 10 % of focal_px for a first-order budget"
                )));
            }
        }
        let sigma_tilt_rad = positive("autocollimator.sigma_arcsec", a.sigma_arcsec)? / ARCSEC_PER_RAD;

        let art = &self.artefact;
        for (key, v) in [("artefact.cols", art.cols), ("artefact.rows", art.rows)] {
            if !(2..=MAX_SIDE as u32).contains(&v) {
                return Err(ConfigError::Board(format!(
                    "{key} = {v}; must be 2..={MAX_SIDE} inner corners"
                )));
            }
        }
        if let Some(u) = &art.uncertainty {
            u.validate()?;
        }
        let board = Board::new(art.cols as usize, art.rows as usize);
        let points_mm = match (&art.square_mm, &art.points_file) {
            (Some(_), Some(_)) => {
                return Err(ConfigError::Definition(
                    "artefact.square_mm and artefact.points_file both given: use one".into(),
                ));
            }
            (None, None) => {
                return Err(ConfigError::Definition(
                    "artefact needs square_mm (nominal board) or points_file (calibrated points)".into(),
                ));
            }
            (Some(s), None) => {
                let s = positive("artefact.square_mm", *s)?;
                (0..board.rows)
                    .flat_map(|j| (0..board.cols).map(move |i| board.corner_mm(i, j, s)))
                    .collect()
            }
            (None, Some(f)) => read_points_file(&base.join(f), board)?,
        };
        let source = if art.square_mm.is_some() {
            "artefact.square_mm"
        } else {
            "artefact.points_file"
        };
        crate::validate::board_points(&points_mm, board.cols, source).map_err(ConfigError::Range)?;
        let mirror_normal_artefact = unit_normal(art.mirror_normal)?;
        let nests = nests(&art.nests)?;
        if let Some(u) = &art.uncertainty {
            u.validate()?;
        }

        let noise = match &self.noise.sigma_px {
            SigmaPxSection::Value(v) => CornerNoise::SigmaPx(positive("noise.sigma_px", *v)?),
            SigmaPxSection::Word(w) if w == "estimate" => CornerNoise::Estimate,
            SigmaPxSection::Word(w) => {
                return Err(ConfigError::Syntax(format!(
                    "noise.sigma_px = {w:?}; expected a number or \"estimate\""
                )));
            }
        };
        if let Some(d) = &self.devices {
            d.validate()?;
        }
        let spot = self.spot.as_ref().map(SpotSection::spot_config).unwrap_or_default();
        crate::validate::spot_settings(&spot, "spot.")
            .map_err(|m| ConfigError::Spot(format!("a finder setting is out of its documented range: {m}")))?;
        Ok(SystemConfig {
            camera,
            autocollimator: ac,
            sigma_tilt_rad,
            board,
            points_mm,
            mirror_normal_artefact,
            nests,
            noise,
            spot,
            camera_covariance: self.camera.uncertainty.as_ref().map(|u| u.covariance()).transpose()?,
            autocollimator_uncertainty: a.uncertainty.clone(),
            artefact_uncertainty: art.uncertainty.clone(),
        })
    }
}

impl SystemFile {
    /// The Monte Carlo study of the `[simulate]` section in the twin's terms: the instrument's
    /// parameters from their own sections (validated by [`SystemFile::resolve`] first), the
    /// study's settings from `[simulate.*]`. The result is what the sim TOML with the same
    /// values parses to, so both forms run the identical study.
    pub fn sim_config(&self, base: &Path) -> Result<SimConfig, ConfigError> {
        let sys = self.resolve(base)?;
        let Some(sim) = &self.simulate else {
            return Err(ConfigError::Definition(
                "acv simulate needs a [simulate] section (at least [simulate.pose])".into(),
            ));
        };
        let given_elsewhere = |key: &str, from: &str| {
            ConfigError::Definition(format!("simulate.{key} is given by {from}: leave it out here"))
        };
        if sim.uncertainty.corner_sigma_px != 0.0 {
            return Err(given_elsewhere("uncertainty.corner_sigma_px", "noise.sigma_px"));
        }
        if sim.uncertainty.autocollimation_u_k2_arcsec != 0.0 {
            return Err(given_elsewhere(
                "uncertainty.autocollimation_U_k2_arcsec",
                "autocollimator.sigma_arcsec",
            ));
        }
        if sim.spot.focal_px.is_some() {
            return Err(given_elsewhere("spot.focal_px", "autocollimator.focal_px"));
        }
        if sim.spot.zero_px.is_some() {
            return Err(given_elsewhere("spot.zero_px", "autocollimator.zero_px"));
        }
        let ac = &sys.autocollimator;
        if sim.spot.coupling.is_some() {
            return Err(given_elsewhere("spot.coupling", "autocollimator.coupling"));
        }
        if sim.spot.boresight_rotation_vector_rad.is_some() {
            return Err(given_elsewhere(
                "spot.boresight_rotation_vector_rad",
                "autocollimator.boresight_rotation_vector_rad",
            ));
        }
        let corner_sigma_px = match sys.noise {
            CornerNoise::SigmaPx(s) => s,
            CornerNoise::Estimate => {
                return Err(ConfigError::Definition(
                    "acv simulate needs a number for noise.sigma_px, not \"estimate\"".into(),
                ));
            }
        };
        let art = &self.artefact;
        let Some(square_mm) = art.square_mm else {
            return Err(ConfigError::Definition(
                "acv simulate needs artefact.square_mm: the twin simulates a nominal board".into(),
            ));
        };
        if let Some(p) = self.camera.pixel_um {
            positive("camera.pixel_um", p)?;
        }
        let mut uncertainty = sim.uncertainty.clone();
        uncertainty.corner_sigma_px = corner_sigma_px;
        uncertainty.autocollimation_u_k2_arcsec = 2.0 * self.autocollimator.sigma_arcsec;
        // The calibration uncertainties the instrument states are the twin's calibration-error
        // inputs; [simulate.uncertainty] may add only what they do not state (docs/simulate.md).
        let u = &sim.uncertainty;
        if let Some(c) = sys.camera_covariance {
            for (key, v) in [
                ("focal_rel_sigma", u.focal_rel_sigma),
                ("principal_point_sigma_px", u.principal_point_sigma_px),
                ("k1_sigma", u.k1_sigma),
                ("k2_sigma", u.k2_sigma),
                ("p1_sigma", u.p1_sigma),
                ("p2_sigma", u.p2_sigma),
                ("k3_sigma", u.k3_sigma),
            ] {
                if v != 0.0 {
                    return Err(given_elsewhere(&format!("uncertainty.{key}"), "camera.uncertainty"));
                }
            }
            if u.intrinsics_covariance.is_some() {
                return Err(given_elsewhere(
                    "uncertainty.intrinsics_covariance",
                    "camera.uncertainty",
                ));
            }
            uncertainty.intrinsics_covariance = Some(c);
        }
        if let Some(acu) = &self.autocollimator.uncertainty {
            // The full covariance is what the budget propagates; focal_px, zero_px, roll_arcsec
            // and coupling are then its summaries and are not drawn again.
            let channel_cov = acu.channel_covariance()?;
            if let Some(c) = channel_cov {
                for (key, v) in [
                    ("autocollimator_zero_sigma_px", u.autocollimator_zero_sigma_px),
                    ("autocollimator_focal_rel_sigma", u.autocollimator_focal_rel_sigma),
                    ("autocollimator_coupling_sigma", u.autocollimator_coupling_sigma),
                    ("autocollimator_roll_sigma_arcsec", u.autocollimator_roll_sigma_arcsec),
                ] {
                    if v != 0.0 {
                        return Err(given_elsewhere(
                            &format!("uncertainty.{key}"),
                            "autocollimator.uncertainty.covariance",
                        ));
                    }
                }
                if u.autocollimator_zero_sigma_xy_px.is_some() || u.autocollimator_covariance.is_some() {
                    return Err(given_elsewhere(
                        "uncertainty.autocollimator_zero_sigma_xy_px (or _covariance)",
                        "autocollimator.uncertainty.covariance",
                    ));
                }
                uncertainty.autocollimator_covariance = Some(c);
            }
            if let Some(f) = acu.focal_px.filter(|_| channel_cov.is_none()) {
                if u.autocollimator_focal_rel_sigma != 0.0 {
                    return Err(given_elsewhere(
                        "uncertainty.autocollimator_focal_rel_sigma",
                        "autocollimator.uncertainty.focal_px",
                    ));
                }
                uncertainty.autocollimator_focal_rel_sigma = f / ac.focal_px;
            }
            if let Some(z) = acu.zero_px.filter(|_| channel_cov.is_none()) {
                if u.autocollimator_zero_sigma_px != 0.0 || u.autocollimator_zero_sigma_xy_px.is_some() {
                    return Err(given_elsewhere(
                        "uncertainty.autocollimator_zero_sigma_px (or _xy_px)",
                        "autocollimator.uncertainty.zero_px",
                    ));
                }
                // Per coordinate; one sigma for both when they are equal (the sim TOML's
                // scalar key, so such a study converts to what its sim TOML form parses to).
                if z[0] == z[1] {
                    uncertainty.autocollimator_zero_sigma_px = z[0];
                } else {
                    uncertainty.autocollimator_zero_sigma_xy_px = Some(z);
                }
            }
            if let Some(r) = acu.roll_arcsec.filter(|_| channel_cov.is_none()) {
                if u.autocollimator_roll_sigma_arcsec != 0.0 {
                    return Err(given_elsewhere(
                        "uncertainty.autocollimator_roll_sigma_arcsec",
                        "autocollimator.uncertainty.roll_arcsec",
                    ));
                }
                uncertainty.autocollimator_roll_sigma_arcsec = r;
            }
            if let Some(c) = acu.coupling.filter(|_| channel_cov.is_none()) {
                if u.autocollimator_coupling_sigma != 0.0 {
                    return Err(given_elsewhere(
                        "uncertainty.autocollimator_coupling_sigma",
                        "autocollimator.uncertainty.coupling",
                    ));
                }
                uncertainty.autocollimator_coupling_sigma = c;
            }
            if let Some(b) = acu.boresight_sigma_arcsec {
                if u.autocollimator_boresight_sigma_arcsec.iter().any(|v| *v != 0.0) {
                    return Err(given_elsewhere(
                        "uncertainty.autocollimator_boresight_sigma_arcsec",
                        "autocollimator.uncertainty.boresight_sigma_arcsec",
                    ));
                }
                uncertainty.autocollimator_boresight_sigma_arcsec = b;
            }
        }
        if let Some(au) = &self.artefact.uncertainty {
            if let Some(m) = au.mirror_normal_sigma_arcsec {
                if u.mirror_normal_sigma_arcsec != 0.0 {
                    return Err(given_elsewhere(
                        "uncertainty.mirror_normal_sigma_arcsec",
                        "artefact.uncertainty.mirror_normal_sigma_arcsec",
                    ));
                }
                uncertainty.mirror_normal_sigma_arcsec = m;
            }
            if let Some(p) = au.points_sigma_um {
                if u.point_u_k2_um != 0.0 {
                    return Err(given_elsewhere(
                        "uncertainty.point_U_k2_um",
                        "artefact.uncertainty.points_sigma_um",
                    ));
                }
                uncertainty.point_u_k2_um = 2.0 * p;
            }
            if let Some(v) = au.square_scale_rel_sigma {
                if u.square_scale_rel_sigma != 0.0 {
                    return Err(given_elsewhere(
                        "uncertainty.square_scale_rel_sigma",
                        "artefact.uncertainty.square_scale_rel_sigma",
                    ));
                }
                uncertainty.square_scale_rel_sigma = v;
            }
        }
        let mut spot = sim.spot.clone();
        spot.focal_px = Some(ac.focal_px);
        spot.zero_px = Some([ac.zero_px.x, ac.zero_px.y]);
        // The channel's coupling and boresight are the twin's true (and believed) channel; at
        // identity they are left at the twin's default (the same study as its sim TOML form).
        if ac.coupling != Matrix2::identity() {
            let c = ac.coupling;
            spot.coupling = Some([[c[(0, 0)], c[(0, 1)]], [c[(1, 0)], c[(1, 1)]]]);
        }
        if let Some(b) = self.autocollimator.boresight_rotation_vector_rad
            && b.iter().any(|v| *v != 0.0)
        {
            spot.boresight_rotation_vector_rad = Some(b);
        }
        Ok(SimConfig {
            camera: CameraConfig::from_camera(&sys.camera, self.camera.pixel_um),
            artefact: ArtefactConfig {
                cols: art.cols as usize,
                rows: art.rows as usize,
                square_mm,
                mirror_normal: art.mirror_normal,
            },
            pose: sim.pose.clone(),
            uncertainty,
            mc: sim.mc.clone(),
            image: sim.image.clone(),
            spot,
            sweep: sim.sweep.clone(),
        })
    }
}

impl SystemConfig {
    /// Read, parse and validate a `system.toml`.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = crate::limits::read_to_string(path).map_err(|e| ConfigError::Io {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        let base = path.parent().unwrap_or(Path::new("."));
        SystemFile::parse(&text)?.resolve(base)
    }

    /// Parse and validate TOML text; relative paths are taken from `base`.
    pub fn from_toml(text: &str, base: &Path) -> Result<Self, ConfigError> {
        SystemFile::parse(text)?.resolve(base)
    }

    /// The tilt standard uncertainty in arcsec.
    pub fn sigma_tilt_arcsec(&self) -> f64 {
        self.sigma_tilt_rad * ARCSEC_PER_RAD
    }

    /// A JSON summary of the validated configuration in the core's terms (what `acv config`
    /// prints): every value as the instrument will use it.
    pub fn summary_json(&self) -> serde_json::Value {
        let k = &self.camera.intrinsics;
        let a = &self.autocollimator;
        let b = acv_core::rotation::log_so3(&a.boresight);
        let m = &self.mirror_normal_artefact;
        let mut v = serde_json::json!({
            "camera": {"width": self.camera.width, "height": self.camera.height,
                       "fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy,
                       "k1": k.k1, "k2": k.k2, "p1": k.p1, "p2": k.p2, "k3": k.k3},
            "autocollimator": {"focal_px": a.focal_px, "zero_px": [a.zero_px.x, a.zero_px.y],
                               "coupling": [[a.coupling[(0, 0)], a.coupling[(0, 1)]],
                                            [a.coupling[(1, 0)], a.coupling[(1, 1)]]],
                               "boresight_rotation_vector_rad": [b.x, b.y, b.z],
                               "sigma_arcsec": self.sigma_tilt_arcsec()},
            "board": {"cols": self.board.cols, "rows": self.board.rows,
                      "uniquely_identifiable": self.board.uniquely_identifiable()},
            "points_mm": self.points_mm,
            "mirror_normal_artefact": [m.x, m.y, m.z],
            "nests": self.nests.iter().map(|n| serde_json::json!({"name": n.name, "xyz_mm": n.xyz_mm})).collect::<Vec<_>>(),
            "noise": match self.noise {
                CornerNoise::SigmaPx(s) => serde_json::json!({"sigma_px": s}),
                CornerNoise::Estimate => serde_json::json!({"sigma_px": "estimate"}),
            },
        });
        // Only when configured, so that the summary of a configuration without it is unchanged.
        if let Some(c) = &self.camera_covariance {
            v["camera_covariance"] = serde_json::json!(c);
        }
        v
    }

    /// The nests' artefact-frame coordinates, in file order.
    pub fn nest_points_mm(&self) -> Vec<[f64; 3]> {
        self.nests.iter().map(|n| n.xyz_mm).collect()
    }
}
