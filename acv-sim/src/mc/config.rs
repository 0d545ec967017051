//! The simulation config (TOML): camera, artefact, nominal pose, input uncertainties, Monte Carlo
//! settings, the image level and an optional sweep. Every table refuses unknown keys (a typo must
//! not silently drop an input), and [`SimConfig::validate`] refuses NaN, infinities, negative
//! uncertainties and geometry the instrument cannot see, each with the key it is about.
//!
//! Uncertainties are standard (one sigma) unless the key says `U_k2`: the paper states the
//! autocollimator and the CMM calibration of the artefact as expanded uncertainties (k = 2), so
//! those two keys take them the way they are quoted.

use acv_core::camera::{Camera, Intrinsics};
use serde::{Deserialize, Serialize};

use super::McError;

/// The whole config file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimConfig {
    /// The camera: size and the nominal (true) intrinsics.
    pub camera: CameraConfig,
    /// The artefact: chessboard corners and the mirror.
    pub artefact: ArtefactConfig,
    /// The nominal (true) pose of the artefact.
    pub pose: PoseConfig,
    /// The input uncertainties (all zero by default).
    #[serde(default)]
    pub uncertainty: UncertaintyConfig,
    /// Monte Carlo settings.
    #[serde(default)]
    pub mc: McConfig,
    /// Rendering settings of the image level.
    #[serde(default)]
    pub image: ImageConfig,
    /// The autocollimation channel and its spot frame (the image level renders and measures
    /// it; the point level uses the channel's geometry).
    #[serde(default)]
    pub spot: SpotTableConfig,
    /// An optional sweep (run with `acv simulate --sweep` or when `[sweep]` is present and
    /// `--sweep` names the same parameter).
    #[serde(default)]
    pub sweep: Option<SweepConfig>,
}

/// Camera geometry and nominal intrinsics (OpenCV names, px) as the sim TOML writes them: the
/// converter between its `[camera]` keys (`width_px`, `height_px`, `pixel_um` beside the
/// intrinsics) and the core's [`Camera`] ([`CameraConfig::camera`], [`CameraConfig::from_camera`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    /// Image width, px.
    pub width_px: u32,
    /// Image height, px.
    pub height_px: u32,
    /// Pixel pitch, µm (only needed by the focal-length sweep, which sets `fx = fy = f / pitch`).
    #[serde(default)]
    pub pixel_um: Option<f64>,
    /// Focal length along u, px.
    pub fx: f64,
    /// Focal length along v, px.
    pub fy: f64,
    /// Principal point u, px.
    pub cx: f64,
    /// Principal point v, px.
    pub cy: f64,
    /// Radial `k1`.
    #[serde(default)]
    pub k1: f64,
    /// Radial `k2`.
    #[serde(default)]
    pub k2: f64,
    /// Tangential `p1`.
    #[serde(default)]
    pub p1: f64,
    /// Tangential `p2`.
    #[serde(default)]
    pub p2: f64,
    /// Radial `k3`.
    #[serde(default)]
    pub k3: f64,
}

impl CameraConfig {
    /// The core's camera.
    pub fn camera(&self) -> Camera {
        Camera::new(
            self.width_px,
            self.height_px,
            Intrinsics {
                fx: self.fx,
                fy: self.fy,
                cx: self.cx,
                cy: self.cy,
                k1: self.k1,
                k2: self.k2,
                p1: self.p1,
                p2: self.p2,
                k3: self.k3,
            },
        )
    }

    /// The section of a core camera and an optional pixel pitch, µm (the system.toml form of a
    /// study reads its camera this way).
    pub fn from_camera(c: &Camera, pixel_um: Option<f64>) -> Self {
        let k = &c.intrinsics;
        CameraConfig {
            width_px: c.width,
            height_px: c.height,
            pixel_um,
            fx: k.fx,
            fy: k.fy,
            cx: k.cx,
            cy: k.cy,
            k1: k.k1,
            k2: k.k2,
            p1: k.p1,
            p2: k.p2,
            k3: k.k3,
        }
    }
}

/// The artefact: a chessboard of `cols × rows` inner corners in the pinned board frame
/// (`acv_core::conventions`), origin at the centre of the corner grid, and the mirror.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArtefactConfig {
    /// Inner corners along x.
    pub cols: usize,
    /// Inner corners along y.
    pub rows: usize,
    /// Square size, mm.
    pub square_mm: f64,
    /// True mirror normal in the artefact frame (need not be unit; default the board normal
    /// facing the camera, `(0, 0, -1)`).
    #[serde(default = "default_normal")]
    pub mirror_normal: [f64; 3],
}

fn default_normal() -> [f64; 3] {
    [0.0, 0.0, -1.0]
}

/// The nominal pose `X_c = R X_a + t` with `R = Rz(rz) Ry(ry) Rx(rx)` (the report convention).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseConfig {
    /// Artefact origin in the camera frame, mm.
    pub t_mm: [f64; 3],
    /// Euler angles `(rx, ry, rz)`, arc-seconds.
    pub euler_xyz_arcsec: [f64; 3],
}

/// The input uncertainties. Zero switches an input off.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UncertaintyConfig {
    /// Corner position noise per coordinate, px (standard).
    #[serde(default)]
    pub corner_sigma_px: f64,
    /// Autocollimation: expanded uncertainty (k = 2) of each of the two tilts, arcsec.
    #[serde(default, rename = "autocollimation_U_k2_arcsec")]
    pub autocollimation_u_k2_arcsec: f64,
    /// Calibration of the mirror normal in the artefact frame: standard uncertainty of each of its
    /// two tilts, arcsec.
    #[serde(default)]
    pub mirror_normal_sigma_arcsec: f64,
    /// Artefact point coordinates (CMM calibration): expanded uncertainty (k = 2) per coordinate,
    /// µm.
    #[serde(default, rename = "point_U_k2_um")]
    pub point_u_k2_um: f64,
    /// Relative focal-length error common to `fx` and `fy` (standard, e.g. 0.0005 = 0.05 %).
    #[serde(default)]
    pub focal_rel_sigma: f64,
    /// Principal point, per coordinate, px (standard).
    #[serde(default)]
    pub principal_point_sigma_px: f64,
    /// `k1` (standard).
    #[serde(default)]
    pub k1_sigma: f64,
    /// `k2` (standard).
    #[serde(default)]
    pub k2_sigma: f64,
    /// `p1` (standard).
    #[serde(default)]
    pub p1_sigma: f64,
    /// `p2` (standard).
    #[serde(default)]
    pub p2_sigma: f64,
    /// `k3` (standard).
    #[serde(default)]
    pub k3_sigma: f64,
    /// Autocollimator calibration: zero position (the spot of a square mirror) of the true
    /// channel, per coordinate, px (standard). A zero error `d` tilts the measured normal by
    /// `d / (2 f)` rad.
    #[serde(default)]
    pub autocollimator_zero_sigma_px: f64,
    /// Autocollimator calibration: relative error of the channel's focal length (scale), standard
    /// (0.001 = 0.1 %). It scales the measured tilt: `Δθ = ε θ`.
    #[serde(default)]
    pub autocollimator_focal_rel_sigma: f64,
    /// Autocollimator calibration: each off-diagonal element of the channel's 2×2 coupling
    /// matrix (cross-talk between the two spot axes), standard, dimensionless.
    #[serde(default)]
    pub autocollimator_coupling_sigma: f64,
    /// Autocollimator calibration: boresight rotation of the channel about its own optical axis
    /// (`z`) against the photogrammetry camera, arcsec (standard). The boresight's per-measurement
    /// error about `x` and `y` is what `autocollimation_U_k2_arcsec` describes, its calibration
    /// `autocollimator_boresight_sigma_arcsec`.
    #[serde(default)]
    pub autocollimator_roll_sigma_arcsec: f64,
    /// Autocollimator calibration: zero position per coordinate `[x, y]`, px (standard), when the
    /// two differ (`acv calibrate autocollimator` states them apart). Exclusive with
    /// `autocollimator_zero_sigma_px` (two descriptions of one error).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub autocollimator_zero_sigma_xy_px: Option<[f64; 2]>,
    /// Autocollimator calibration: the boresight (channel → camera) rotation's standard
    /// uncertainty about the camera's `x, y, z` axes, arcsec (what `acv calibrate mirror`
    /// states). The true channel's boresight is turned by the drawn rotation vector; its `z`
    /// part and `autocollimator_roll_sigma_arcsec` describe one rotation (give one).
    #[serde(default, skip_serializing_if = "is_zero3")]
    pub autocollimator_boresight_sigma_arcsec: [f64; 3],
    /// Relative standard uncertainty of the board's scale (every believed point scaled about
    /// the board origin by `1 + ε`, one `ε` per trial: the square size, thermal expansion).
    #[serde(default)]
    pub square_scale_rel_sigma: f64,
    /// Camera calibration as a full covariance of `fx, fy, cx, cy, k1, k2, p1, p2, k3` (px² and
    /// unitless, the order of `acv calibrate camera` and `[camera.uncertainty]`), drawn
    /// correlated. Exclusive with `focal_rel_sigma`, `principal_point_sigma_px` and the
    /// distortion sigmas (two descriptions of one error).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub intrinsics_covariance: Option<[[f64; 9]; 9]>,
    /// Autocollimator calibration as a full covariance of the channel's `focal_px, zero_x_px,
    /// zero_y_px, coupling_00, coupling_01, coupling_10` (px², px², px², unitless; the order and
    /// units of `[autocollimator.uncertainty] covariance` and `acv calibrate autocollimator`),
    /// drawn correlated; `coupling_11` follows so that the coupling's determinant stays what it
    /// was (the coupling carries the channel's roll). Exclusive with the scalar channel sigmas
    /// (`autocollimator_zero_sigma_px` / `_xy_px`, `_focal_rel_sigma`, `_coupling_sigma`,
    /// `_roll_sigma_arcsec`) and with the boresight sigma's `z`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub autocollimator_covariance: Option<[[f64; 6]; 6]>,
}

fn is_zero3(v: &[f64; 3]) -> bool {
    v.iter().all(|x| *x == 0.0)
}

impl UncertaintyConfig {
    /// The autocollimator zero's standard uncertainty per coordinate, px.
    pub fn autocollimator_zero_xy_px(&self) -> [f64; 2] {
        self.autocollimator_zero_sigma_xy_px
            .unwrap_or([self.autocollimator_zero_sigma_px; 2])
    }

    /// A factor `L` with `L Lᵀ = intrinsics_covariance` (the symmetric square root
    /// `V √Λ Vᵀ`, defined for a positive semi-definite covariance with the zero rows of fixed
    /// parameters, where a Cholesky factor is not), or `None` without a covariance.
    pub fn intrinsics_sqrt(&self) -> Option<[[f64; 9]; 9]> {
        let c = self.intrinsics_covariance?;
        let m = nalgebra::SMatrix::<f64, 9, 9>::from_fn(|i, j| 0.5 * (c[i][j] + c[j][i]));
        let e = m.symmetric_eigen();
        let d = nalgebra::SMatrix::<f64, 9, 9>::from_diagonal(&e.eigenvalues.map(|l| l.max(0.0).sqrt()));
        let l = e.eigenvectors * d * e.eigenvectors.transpose();
        Some(core::array::from_fn(|i| core::array::from_fn(|j| l[(i, j)])))
    }

    /// A factor `L` with `L Lᵀ = autocollimator_covariance` (the symmetric square root, as
    /// [`UncertaintyConfig::intrinsics_sqrt`]), or `None` without a covariance.
    pub fn autocollimator_sqrt(&self) -> Option<[[f64; 6]; 6]> {
        let c = self.autocollimator_covariance?;
        let m = nalgebra::SMatrix::<f64, 6, 6>::from_fn(|i, j| 0.5 * (c[i][j] + c[j][i]));
        let e = m.symmetric_eigen();
        let d = nalgebra::SMatrix::<f64, 6, 6>::from_diagonal(&e.eigenvalues.map(|l| l.max(0.0).sqrt()));
        let l = e.eigenvectors * d * e.eigenvectors.transpose();
        Some(core::array::from_fn(|i| core::array::from_fn(|j| l[(i, j)])))
    }
}

/// Sampling level.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Level {
    /// Perturb the ideal projected corners (fast).
    Point,
    /// Render every trial with acv-sim's renderer and detect the corners with the core's
    /// chessboard detector (end to end, about a second per trial).
    Image,
}

/// Where the estimators start.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Start {
    /// `resect` with `Start::From` the nominal pose (what a tracking instrument does; the fast
    /// path).
    Nominal,
    /// `resect` with `Start::ClosedForm`: the full pipelines from scratch (homography/IPPE or the
    /// linear 4-DOF start).
    Scratch,
}

/// Monte Carlo settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct McConfig {
    /// Seed of every random stream.
    #[serde(default = "default_seed")]
    pub seed: u64,
    /// Significant digits of `u(y)` regarded as meaningful (JCGM 101 §7.9.2).
    #[serde(default = "default_n_dig")]
    pub n_dig: u32,
    /// Trials per block of the adaptive procedure (JCGM 101: `max(J, 10^4)`, `J = 2000` at 95 %).
    #[serde(default = "default_block")]
    pub block_trials: usize,
    /// Upper bound on the adaptive procedure's trials (it reports whether it stabilised).
    #[serde(default = "default_max_trials")]
    pub max_trials: usize,
    /// A fixed number of trials instead of the adaptive procedure.
    #[serde(default)]
    pub trials: Option<usize>,
    /// Sampling level.
    #[serde(default = "default_level")]
    pub level: Level,
    /// Estimator start.
    #[serde(default = "default_start")]
    pub start: Start,
    /// Trials of each one-group-at-a-time run of the Monte Carlo uncertainty budget (0: off).
    #[serde(default = "default_budget")]
    pub budget_trials: usize,
}

fn default_seed() -> u64 {
    1
}
fn default_n_dig() -> u32 {
    2
}
fn default_block() -> usize {
    10_000
}
fn default_max_trials() -> usize {
    2_000_000
}
fn default_level() -> Level {
    Level::Point
}
fn default_start() -> Start {
    Start::Nominal
}
fn default_budget() -> usize {
    10_000
}

impl Default for McConfig {
    fn default() -> Self {
        McConfig {
            seed: default_seed(),
            n_dig: default_n_dig(),
            block_trials: default_block(),
            max_trials: default_max_trials(),
            trials: None,
            level: default_level(),
            start: default_start(),
            budget_trials: default_budget(),
        }
    }
}

/// Rendering of the image level (the rest of the scene is `acv_sim::BoardScene::new`'s default:
/// 12-bit typical sensor, white at 85 % of full well, background 0.25).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImageConfig {
    /// Gaussian PSF, px.
    #[serde(default = "default_blur")]
    pub blur_sigma_px: f64,
    /// Read noise, electrons.
    #[serde(default = "default_read")]
    pub read_noise_e: f64,
    /// Photon shot noise on or off.
    #[serde(default = "default_true")]
    pub shot_noise: bool,
}

fn default_blur() -> f64 {
    0.8
}
fn default_read() -> f64 {
    2.5
}
fn default_true() -> bool {
    true
}

impl Default for ImageConfig {
    fn default() -> Self {
        ImageConfig {
            blur_sigma_px: default_blur(),
            read_noise_e: default_read(),
            shot_noise: true,
        }
    }
}

/// The autocollimation channel and the rendering of its spot frame. The channel's nominal
/// (believed, and on average true) parameters are a focal length, a zero and no coupling nor
/// boresight; the true channel of a trial differs by the `[uncertainty]` calibration errors.
/// Defaults are the paper's instrument: the channel shares the camera's lens at infinity focus
/// (f = 50 mm on 3.45 µm pixels: `focal_px = camera.fx` = 14 492.75 px), zero at the principal
/// point, a Gaussian spot of 1.5 px with 10⁵ e⁻ on 50 e⁻ of background, the typical 12-bit
/// sensor (10 500 e⁻ full well, 2.5 e⁻ read noise, shot noise on), and the core's default spot
/// finder (Gaussian fit, gain estimated from the frame).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SpotTableConfig {
    /// Focal length of the infinity-focus channel, px (default `camera.fx`).
    #[serde(default)]
    pub focal_px: Option<f64>,
    /// Spot position for a mirror square to the beam, px (default `[camera.cx, camera.cy]`).
    #[serde(default)]
    pub zero_px: Option<[f64; 2]>,
    /// The channel's 2×2 coupling, row-major (default identity; the instrument's
    /// `autocollimator.coupling`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub coupling: Option<[[f64; 2]; 2]>,
    /// The channel's boresight (channel → camera) as a rotation vector, rad (default none; the
    /// instrument's `autocollimator.boresight_rotation_vector_rad`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub boresight_rotation_vector_rad: Option<[f64; 3]>,
    /// Gaussian spot standard deviation, px (default 1.5); with `airy_first_zero_radius_px` the
    /// Gaussian blur the Airy pattern is convolved with (default 0).
    #[serde(default)]
    pub sigma_px: Option<f64>,
    /// A diffraction-limited (Airy) spot with this first dark ring radius, px, instead of the
    /// Gaussian; the spot finder then fits the Airy model.
    #[serde(default)]
    pub airy_first_zero_radius_px: Option<f64>,
    /// Electrons in the spot (default 10⁵).
    #[serde(default)]
    pub spot_e: Option<f64>,
    /// Background, electrons per pixel (default 50).
    #[serde(default)]
    pub background_e: Option<f64>,
    /// Sensor bit depth of the spot frame, 8..=16 (default 12).
    #[serde(default)]
    pub bits: Option<u8>,
    /// Read noise, electrons (default 2.5).
    #[serde(default)]
    pub read_noise_e: Option<f64>,
    /// Photon shot noise (default true).
    #[serde(default)]
    pub shot_noise: Option<bool>,
}

impl SpotTableConfig {
    /// Gaussian σ (or the Airy pattern's extra blur), px.
    pub fn sigma_px(&self) -> f64 {
        self.sigma_px.unwrap_or(if self.airy_first_zero_radius_px.is_some() {
            0.0
        } else {
            1.5
        })
    }
    /// Electrons in the spot.
    pub fn spot_e(&self) -> f64 {
        self.spot_e.unwrap_or(1e5)
    }
    /// Background, e⁻ per pixel.
    pub fn background_e(&self) -> f64 {
        self.background_e.unwrap_or(50.0)
    }
    /// Bit depth.
    pub fn bits(&self) -> u8 {
        self.bits.unwrap_or(12)
    }
    /// Read noise, e⁻.
    pub fn read_noise_e(&self) -> f64 {
        self.read_noise_e.unwrap_or(2.5)
    }
    /// Shot noise on or off.
    pub fn shot_noise(&self) -> bool {
        self.shot_noise.unwrap_or(true)
    }
}

/// What a sweep varies.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SweepParameter {
    /// `t_z`, mm (the lateral offset is kept).
    Distance,
    /// Focal length, mm (`fx = fy = f / pixel pitch`; needs `camera.pixel_um`).
    Focal,
    /// Square size of the board, mm (corner count kept: the board's extent scales).
    Board,
    /// Autocollimation expanded uncertainty (k = 2), arcsec.
    Ac,
}

impl SweepParameter {
    /// Name and unit for tables and plots.
    pub fn label(self) -> &'static str {
        match self {
            SweepParameter::Distance => "distance (mm)",
            SweepParameter::Focal => "focal length (mm)",
            SweepParameter::Board => "square size (mm)",
            SweepParameter::Ac => "autocollimation U(k=2) (arcsec)",
        }
    }

    /// The default values (the ranges of issue 4).
    pub fn default_values(self) -> Vec<f64> {
        match self {
            SweepParameter::Distance => vec![1000.0, 1500.0, 2000.0, 3000.0, 4000.0, 5000.0, 6000.0, 8000.0, 10000.0],
            SweepParameter::Focal => vec![25.0, 35.0, 50.0, 75.0, 100.0],
            SweepParameter::Board => vec![10.0, 15.0, 20.0, 30.0, 40.0, 50.0],
            SweepParameter::Ac => vec![1.0, 2.0, 5.0, 10.0, 15.0, 20.0, 30.0, 45.0, 60.0],
        }
    }
}

/// A sweep: one fixed-size Monte Carlo run (and the GUM result) per value.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SweepConfig {
    /// The parameter.
    pub parameter: SweepParameter,
    /// Its values (default: [`SweepParameter::default_values`]).
    #[serde(default)]
    pub values: Option<Vec<f64>>,
    /// Trials per value.
    #[serde(default = "default_sweep_trials")]
    pub trials: usize,
}

fn default_sweep_trials() -> usize {
    20_000
}

fn invalid(key: &str, why: &str) -> McError {
    McError::Invalid(format!("{key}: {why}"))
}

fn finite(key: &str, x: f64) -> Result<(), McError> {
    if x.is_finite() {
        Ok(())
    } else {
        Err(invalid(key, "must be a finite number"))
    }
}

fn non_negative(key: &str, x: f64) -> Result<(), McError> {
    finite(key, x)?;
    if x >= 0.0 {
        Ok(())
    } else {
        Err(invalid(key, "must be >= 0"))
    }
}

fn positive(key: &str, x: f64) -> Result<(), McError> {
    finite(key, x)?;
    if x > 0.0 {
        Ok(())
    } else {
        Err(invalid(key, "must be > 0"))
    }
}

impl SimConfig {
    /// Parse TOML text and validate it. Parse errors carry the line and column and the parser's
    /// message on one line (unknown keys included: `unknown field ...`).
    pub fn from_toml(text: &str) -> Result<Self, McError> {
        let cfg: SimConfig = toml::from_str(text).map_err(|e| {
            let at = e
                .span()
                .map(|s| {
                    let before = &text[..s.start.min(text.len())];
                    let line = before.matches('\n').count() + 1;
                    let col = before.len() - before.rfind('\n').map(|i| i + 1).unwrap_or(0) + 1;
                    format!("line {line}, column {col}: ")
                })
                .unwrap_or_default();
            McError::Config(format!("{at}{}", e.message().trim()))
        })?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Read and validate a config file.
    pub fn load(path: &std::path::Path) -> Result<Self, McError> {
        let text =
            std::fs::read_to_string(path).map_err(|e| McError::Io(format!("cannot read {}: {e}", path.display())))?;
        Self::from_toml(&text)
    }

    /// Check every number; the geometric checks (points in front of the camera and inside the
    /// image, the mirror facing the camera) are made when the model is built.
    pub fn validate(&self) -> Result<(), McError> {
        let c = &self.camera;
        if c.width_px == 0 || c.height_px == 0 || c.width_px > 65_536 || c.height_px > 65_536 {
            return Err(invalid("camera.width_px/height_px", "must be 1..=65536"));
        }
        positive("camera.fx", c.fx)?;
        positive("camera.fy", c.fy)?;
        finite("camera.cx", c.cx)?;
        finite("camera.cy", c.cy)?;
        for (k, v) in [
            ("camera.k1", c.k1),
            ("camera.k2", c.k2),
            ("camera.p1", c.p1),
            ("camera.p2", c.p2),
            ("camera.k3", c.k3),
        ] {
            finite(k, v)?;
        }
        if let Some(p) = c.pixel_um {
            positive("camera.pixel_um", p)?;
        }
        let a = &self.artefact;
        if !(2..=64).contains(&a.cols) || !(2..=64).contains(&a.rows) {
            return Err(invalid("artefact.cols/rows", "must be 2..=64 inner corners"));
        }
        positive("artefact.square_mm", a.square_mm)?;
        for v in a.mirror_normal {
            finite("artefact.mirror_normal", v)?;
        }
        if a.mirror_normal.iter().all(|v| *v == 0.0) {
            return Err(invalid("artefact.mirror_normal", "must not be zero"));
        }
        for v in self.pose.t_mm {
            finite("pose.t_mm", v)?;
        }
        for v in self.pose.euler_xyz_arcsec {
            finite("pose.euler_xyz_arcsec", v)?;
        }
        let u = &self.uncertainty;
        for (k, v) in [
            ("uncertainty.corner_sigma_px", u.corner_sigma_px),
            ("uncertainty.autocollimation_U_k2_arcsec", u.autocollimation_u_k2_arcsec),
            ("uncertainty.mirror_normal_sigma_arcsec", u.mirror_normal_sigma_arcsec),
            ("uncertainty.point_U_k2_um", u.point_u_k2_um),
            ("uncertainty.focal_rel_sigma", u.focal_rel_sigma),
            ("uncertainty.principal_point_sigma_px", u.principal_point_sigma_px),
            ("uncertainty.k1_sigma", u.k1_sigma),
            ("uncertainty.k2_sigma", u.k2_sigma),
            ("uncertainty.p1_sigma", u.p1_sigma),
            ("uncertainty.p2_sigma", u.p2_sigma),
            ("uncertainty.k3_sigma", u.k3_sigma),
            (
                "uncertainty.autocollimator_zero_sigma_px",
                u.autocollimator_zero_sigma_px,
            ),
            (
                "uncertainty.autocollimator_focal_rel_sigma",
                u.autocollimator_focal_rel_sigma,
            ),
            (
                "uncertainty.autocollimator_coupling_sigma",
                u.autocollimator_coupling_sigma,
            ),
            (
                "uncertainty.autocollimator_roll_sigma_arcsec",
                u.autocollimator_roll_sigma_arcsec,
            ),
            ("uncertainty.square_scale_rel_sigma", u.square_scale_rel_sigma),
        ] {
            non_negative(k, v)?;
        }
        if let Some(z) = u.autocollimator_zero_sigma_xy_px {
            for v in z {
                non_negative("uncertainty.autocollimator_zero_sigma_xy_px", v)?;
            }
            if u.autocollimator_zero_sigma_px != 0.0 {
                return Err(invalid(
                    "uncertainty.autocollimator_zero_sigma_xy_px",
                    "give either it or autocollimator_zero_sigma_px, not both",
                ));
            }
        }
        for v in u.autocollimator_boresight_sigma_arcsec {
            non_negative("uncertainty.autocollimator_boresight_sigma_arcsec", v)?;
            if v > 36_000.0 {
                return Err(invalid(
                    "uncertainty.autocollimator_boresight_sigma_arcsec",
                    "must be <= 36000 (10 degrees)",
                ));
            }
        }
        if u.autocollimator_boresight_sigma_arcsec[2] != 0.0 && u.autocollimator_roll_sigma_arcsec != 0.0 {
            return Err(invalid(
                "uncertainty.autocollimator_boresight_sigma_arcsec",
                "its z and autocollimator_roll_sigma_arcsec describe one rotation (the channel's roll against the camera): give one",
            ));
        }
        if u.square_scale_rel_sigma >= 0.1 {
            return Err(invalid(
                "uncertainty.square_scale_rel_sigma",
                "must be < 0.1 (a relative error)",
            ));
        }
        if let Some(c) = &u.intrinsics_covariance {
            let key = "uncertainty.intrinsics_covariance";
            let scalars = [
                u.focal_rel_sigma,
                u.principal_point_sigma_px,
                u.k1_sigma,
                u.k2_sigma,
                u.p1_sigma,
                u.p2_sigma,
                u.k3_sigma,
            ];
            if scalars.iter().any(|v| *v != 0.0) {
                return Err(invalid(
                    key,
                    "give either the covariance or focal_rel_sigma / principal_point_sigma_px / k1..k3 sigmas, not both",
                ));
            }
            let amax = c.iter().flatten().fold(0.0f64, |a, v| a.max(v.abs()));
            for (i, row) in c.iter().enumerate() {
                for (j, v) in row.iter().enumerate() {
                    finite(key, *v)?;
                    if (v - c[j][i]).abs() > 1e-9 * amax {
                        return Err(invalid(key, "must be symmetric"));
                    }
                }
                if row[i] < 0.0 {
                    return Err(invalid(key, "variances must be >= 0"));
                }
            }
            let m = nalgebra::SMatrix::<f64, 9, 9>::from_fn(|i, j| c[i][j]);
            let min = m.symmetric_eigenvalues().iter().fold(f64::INFINITY, |a, v| a.min(*v));
            if min < -1e-9 * amax {
                return Err(invalid(key, "must be positive semi-definite"));
            }
            if (c[0][0].sqrt() / self.camera.fx).max(c[1][1].sqrt() / self.camera.fy) >= 0.1 {
                return Err(invalid(key, "fx, fy standard uncertainties must be < 10 % of fx, fy"));
            }
        }
        if let Some(c) = &u.autocollimator_covariance {
            let key = "uncertainty.autocollimator_covariance";
            let scalars = [
                u.autocollimator_zero_sigma_px,
                u.autocollimator_focal_rel_sigma,
                u.autocollimator_coupling_sigma,
                u.autocollimator_roll_sigma_arcsec,
                u.autocollimator_boresight_sigma_arcsec[2],
            ];
            if scalars.iter().any(|v| *v != 0.0) || u.autocollimator_zero_sigma_xy_px.is_some() {
                return Err(invalid(
                    key,
                    "give either the covariance or autocollimator_zero_sigma_px (_xy_px) / _focal_rel_sigma / _coupling_sigma / _roll_sigma_arcsec / boresight z, not both (the coupling carries the roll)",
                ));
            }
            let amax = c.iter().flatten().fold(0.0f64, |a, v| a.max(v.abs()));
            for (i, row) in c.iter().enumerate() {
                for (j, v) in row.iter().enumerate() {
                    finite(key, *v)?;
                    if (v - c[j][i]).abs() > 1e-9 * amax {
                        return Err(invalid(key, "must be symmetric"));
                    }
                }
                if row[i] < 0.0 {
                    return Err(invalid(key, "variances must be >= 0"));
                }
            }
            let m = nalgebra::SMatrix::<f64, 6, 6>::from_fn(|i, j| c[i][j]);
            let min = m.symmetric_eigenvalues().iter().fold(f64::INFINITY, |a, v| a.min(*v));
            if min < -1e-9 * amax {
                return Err(invalid(key, "must be positive semi-definite"));
            }
            let focal = self.spot.focal_px.unwrap_or(self.camera.fx);
            if c[0][0].sqrt() >= 0.1 * focal {
                return Err(invalid(
                    key,
                    "the focal length's standard uncertainty must be < 10 % of it",
                ));
            }
            if c[1][1].sqrt().max(c[2][2].sqrt()) > 1e3 {
                return Err(invalid(key, "the zero's standard uncertainties must be <= 1000 px"));
            }
            if (3..6).any(|i| c[i][i].sqrt() >= 0.1) {
                return Err(invalid(key, "the coupling's standard uncertainties must be < 0.1"));
            }
        }
        if u.focal_rel_sigma >= 0.1 {
            return Err(invalid(
                "uncertainty.focal_rel_sigma",
                "must be < 0.1 (a relative error)",
            ));
        }
        let m = &self.mc;
        if !(1..=6).contains(&m.n_dig) {
            return Err(invalid("mc.n_dig", "must be 1..=6"));
        }
        if m.block_trials < 100 {
            return Err(invalid("mc.block_trials", "must be >= 100 (JCGM 101 recommends 10^4)"));
        }
        if m.max_trials < m.block_trials.saturating_mul(2) {
            return Err(invalid("mc.max_trials", "must be at least two blocks"));
        }
        if let Some(n) = m.trials
            && n < 2
        {
            return Err(invalid("mc.trials", "must be >= 2"));
        }
        if m.level == Level::Image && (a.cols > 32 || a.rows > 32) {
            return Err(invalid(
                "artefact.cols/rows",
                "the image level's detector handles up to 32 per side",
            ));
        }
        for (k, v) in [
            (
                "uncertainty.autocollimator_focal_rel_sigma",
                u.autocollimator_focal_rel_sigma,
            ),
            (
                "uncertainty.autocollimator_coupling_sigma",
                u.autocollimator_coupling_sigma,
            ),
        ] {
            if v >= 0.1 {
                return Err(invalid(k, "must be < 0.1 (a relative error)"));
            }
        }
        let sp = &self.spot;
        if let Some(f) = sp.focal_px {
            positive("spot.focal_px", f)?;
        }
        if let Some(z) = sp.zero_px {
            for v in z {
                finite("spot.zero_px", v)?;
            }
        }
        if let Some(c) = sp.coupling {
            for v in c.iter().flatten() {
                finite("spot.coupling", *v)?;
            }
        }
        if let Some(b) = sp.boresight_rotation_vector_rad {
            for v in b {
                finite("spot.boresight_rotation_vector_rad", v)?;
            }
        }
        if let Some(s) = sp.sigma_px {
            non_negative("spot.sigma_px", s)?;
            if s > 100.0 {
                return Err(invalid("spot.sigma_px", "must be <= 100"));
            }
        }
        match sp.airy_first_zero_radius_px {
            Some(r) => {
                positive("spot.airy_first_zero_radius_px", r)?;
                if r > 50.0 {
                    return Err(invalid("spot.airy_first_zero_radius_px", "must be <= 50"));
                }
            }
            None => {
                if sp.sigma_px() <= 0.0 {
                    return Err(invalid("spot.sigma_px", "must be > 0 for a Gaussian spot"));
                }
            }
        }
        positive("spot.spot_e", sp.spot_e())?;
        non_negative("spot.background_e", sp.background_e())?;
        non_negative("spot.read_noise_e", sp.read_noise_e())?;
        if !(8..=16).contains(&sp.bits()) {
            return Err(invalid("spot.bits", "must be 8..=16"));
        }
        let im = &self.image;
        non_negative("image.blur_sigma_px", im.blur_sigma_px)?;
        non_negative("image.read_noise_e", im.read_noise_e)?;
        if let Some(s) = &self.sweep {
            if let Some(vs) = &s.values {
                if vs.is_empty() {
                    return Err(invalid("sweep.values", "must not be empty"));
                }
                for v in vs {
                    positive("sweep.values", *v)?;
                }
            }
            if s.trials < 2 {
                return Err(invalid("sweep.trials", "must be >= 2"));
            }
            if s.parameter == SweepParameter::Focal && c.pixel_um.is_none() {
                return Err(invalid("camera.pixel_um", "the focal sweep needs the pixel pitch"));
            }
        }
        Ok(())
    }
}
