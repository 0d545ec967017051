//! `acv spot IMAGE [--config FILE]`: find the autocollimation spot, measure its centre and turn
//! it into the mirror normal and tilts (see docs/front-end.md for the formats).
//!
//! The configuration is the instrument's `system.toml` (its `[autocollimator]` channel and the
//! optional `[spot]` finder settings; the file is validated whole, as every command does). A
//! file whose name ends in `.json` is read as the older spot-only JSON instead
//! ([`SpotFileConfig`]), a documented import that gives the same settings and output.

use std::path::Path;

use crate::config::{ModelName, SpotSection, SystemConfig};
use acv_core::autocollimation::Autocollimator;
use acv_core::conventions::ARCSEC_PER_RAD;
use acv_core::image::{ImageView, Pixel};
use acv_core::math::Vec3;
use acv_core::nalgebra::{Matrix2, Vector2};
use acv_core::rotation::exp_so3;
use acv_core::spot::{Spot, SpotConfig, find_spot};
use serde::Deserialize;
use serde_json::{Value, json};

use acv_frames::{FrameError, read_frame};

/// The default focal length of the autocollimation channel: the instrument's 50 mm lens over
/// 3.45 µm pixels, px.
pub const DEFAULT_FOCAL_PX: f64 = 50.0 / 3.45e-3;

/// The spot-only JSON `--config` file, a documented import (unknown keys are rejected):
/// `system.toml`'s `[autocollimator]` channel keys and `[spot]` finder keys in one object.
/// `focal_px` and `zero_px` are required; everything else defaults to the core's
/// [`SpotConfig::default`] and an uncharacterised channel (identity coupling, no boresight
/// rotation). The converter into the core's types is [`SpotFileConfig::settings`].
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SpotFileConfig {
    /// Focal length of the infinity-focus channel, px.
    pub focal_px: f64,
    /// Spot position for a mirror square to the beam, px (full-frame, OpenCV convention).
    pub zero_px: [f64; 2],
    /// 2×2 coupling matrix, row-major.
    #[serde(default)]
    pub coupling: Option<[[f64; 2]; 2]>,
    /// Boresight rotation (channel → camera) as a rotation vector, rad.
    #[serde(default)]
    pub boresight_rotation_vector_rad: Option<[f64; 3]>,
    /// Conversion gain, DN per electron (omitted: estimated from the spot).
    #[serde(default)]
    pub gain_dn_per_e: Option<f64>,
    /// Saturation level, DN (omitted: `2^bits − 1` of the file).
    #[serde(default)]
    pub saturation_dn: Option<u32>,
    /// Detection threshold in units of the measured background noise.
    #[serde(default)]
    pub threshold_sigmas: Option<f64>,
    /// Minimum threshold above the background, DN.
    #[serde(default)]
    pub min_contrast_dn: Option<f64>,
    /// Fraction of the spot's flux that makes a second region a rival.
    #[serde(default)]
    pub ambiguity_ratio: Option<f64>,
    /// Minimum above-threshold pixels of a spot.
    #[serde(default)]
    pub min_pixels: Option<u32>,
    /// Half-width of the fit window in spot widths.
    #[serde(default)]
    pub window_sigmas: Option<f64>,
    /// Row step of the coarse search.
    #[serde(default)]
    pub row_step: Option<usize>,
    /// Largest accepted reduced χ² of the fit (omitted: any).
    #[serde(default)]
    pub max_reduced_chi2: Option<f64>,
    /// Spot model of the final fit: `"gaussian"` (default) or `"airy"`.
    #[serde(default)]
    pub model: Option<ModelName>,
}

impl SpotFileConfig {
    /// The channel (not yet validated) and the finder settings, the finder keys read exactly as
    /// `system.toml`'s `[spot]` section.
    pub fn settings(&self) -> (Autocollimator, SpotConfig) {
        let mut ac = Autocollimator::new(self.focal_px, Vector2::new(self.zero_px[0], self.zero_px[1]));
        if let Some(m) = self.coupling {
            ac.coupling = Matrix2::new(m[0][0], m[0][1], m[1][0], m[1][1]);
        }
        if let Some(r) = self.boresight_rotation_vector_rad {
            ac.boresight = exp_so3(&Vec3::from(r));
        }
        let finder = SpotSection {
            gain_dn_per_e: self.gain_dn_per_e,
            saturation_dn: self.saturation_dn,
            threshold_sigmas: self.threshold_sigmas,
            min_contrast_dn: self.min_contrast_dn,
            ambiguity_ratio: self.ambiguity_ratio,
            min_pixels: self.min_pixels,
            window_sigmas: self.window_sigmas,
            row_step: self.row_step,
            max_reduced_chi2: self.max_reduced_chi2,
            model: self.model,
        };
        (ac, finder.spot_config())
    }
}

/// Why `acv spot` produced no reading. Each message starts with the typed error's name.
#[derive(Debug, thiserror::Error)]
pub enum SpotCommandError {
    /// The frame could not be read.
    #[error("{0}")]
    Frame(#[from] FrameError),
    /// The config file could not be read or parsed.
    #[error("Config: {0}")]
    Config(String),
    /// The autocollimator parameters are invalid.
    #[error("InvalidAutocollimator: {0:?}")]
    Autocollimator(acv_core::autocollimation::AutocollimationError),
    /// The spot finder refused the frame.
    #[error("{0:?}: {0}")]
    Spot(acv_core::spot::SpotError),
    /// The spot was measured but gives no mirror normal.
    #[error("Mirror{0:?}: the spot gives no mirror normal")]
    Mirror(acv_core::autocollimation::AutocollimationError),
}

/// The channel and finder settings with where they came from.
struct Settings {
    ac: Autocollimator,
    cfg: SpotConfig,
    source: &'static str,
}

fn settings(config: Option<&Path>, width: usize, height: usize) -> Result<Settings, SpotCommandError> {
    let Some(path) = config else {
        return Ok(Settings {
            ac: Autocollimator::new(
                DEFAULT_FOCAL_PX,
                Vector2::new((width as f64 - 1.0) / 2.0, (height as f64 - 1.0) / 2.0),
            ),
            cfg: SpotConfig::default(),
            source: "default",
        });
    };
    if path.extension().is_some_and(|e| e.eq_ignore_ascii_case("json")) {
        let text = crate::limits::read_to_string(path)
            .map_err(|e| SpotCommandError::Config(format!("cannot read {}: {e}", path.display())))?;
        let c: SpotFileConfig =
            serde_json::from_str(&text).map_err(|e| SpotCommandError::Config(format!("{}: {e}", path.display())))?;
        let (ac, cfg) = c.settings();
        return Ok(Settings {
            ac,
            cfg,
            source: "config",
        });
    }
    let sys = SystemConfig::load(path).map_err(|e| SpotCommandError::Config(format!("{}: {e}", path.display())))?;
    Ok(Settings {
        ac: sys.autocollimator,
        cfg: sys.spot,
        source: "config",
    })
}

fn find<P: Pixel>(img: &ImageView<'_, P>, cfg: &SpotConfig) -> Result<Spot, acv_core::spot::SpotError> {
    find_spot(img, cfg)
}

/// Find the spot in a frame file with validated finder settings.
pub fn spot_in_file(image: &Path, cfg: &SpotConfig) -> Result<Spot, SpotCommandError> {
    read_frame(image)?
        .with_view(|v| find(v, cfg), |v| find(v, cfg))
        .map_err(|source| FrameError::Image {
            path: image.display().to_string(),
            source,
        })?
        .map_err(SpotCommandError::Spot)
}

/// Run `acv spot` and return its JSON output.
pub fn run(image: &Path, config: Option<&Path>) -> Result<Value, SpotCommandError> {
    let frame = read_frame(image)?;
    let s = settings(config, frame.width as usize, frame.height as usize)?;
    s.ac.validate().map_err(SpotCommandError::Autocollimator)?;
    crate::validate::autocollimator_geometry(&s.ac, "").map_err(|m| SpotCommandError::Config(format!("Range: {m}")))?;
    crate::validate::spot_settings(&s.cfg, "")
        .map_err(|m| SpotCommandError::Config(format!("a finder setting is out of its documented range: {m}")))?;
    let spot = frame
        .with_view(|v| find(v, &s.cfg), |v| find(v, &s.cfg))
        .map_err(|source| FrameError::Image {
            path: image.display().to_string(),
            source,
        })?
        .map_err(SpotCommandError::Spot)?;
    let m =
        s.ac.reading(&spot.centre(), &spot.covariance())
            .map_err(SpotCommandError::Mirror)?;
    let (ux, uy) = spot.uncertainty_px();
    let k = ARCSEC_PER_RAD;
    let n = m.normal_camera;
    Ok(json!({
        "x_px": spot.x_px,
        "y_px": spot.y_px,
        "sigma_px": (0.5 * (spot.var_x_px2 + spot.var_y_px2)).sqrt(),
        "sigma_x_px": ux,
        "sigma_y_px": uy,
        "normal_camera": [n.x, n.y, n.z],
        "theta_arcsec": m.theta_rad * k,
        "psi_arcsec": m.psi_rad * k,
        "sigma_theta_arcsec": m.sigma_theta_rad * k,
        "sigma_psi_arcsec": m.sigma_psi_rad * k,
        "snr": spot.snr,
        "width_px": spot.width_px,
        "flux_dn": spot.flux_dn,
        "peak_dn": spot.peak_dn,
        "background_dn": spot.background_dn,
        "noise_dn": spot.noise_dn,
        "gain_dn_per_e": spot.gain_dn_per_e,
        "gain_estimated": spot.gain_estimated,
        "sigma_gain_dn_per_e": spot.gain_sigma_dn_per_e,
        "model": match spot.model {
            acv_core::spot::SpotModel::Gaussian => "gaussian",
            acv_core::spot::SpotModel::Airy => "airy",
        },
        "reduced_chi2": spot.reduced_chi2,
        "pixels_fitted": spot.pixels_fitted,
        "autocollimator": {
            "focal_px": s.ac.focal_px,
            "zero_px": [s.ac.zero_px.x, s.ac.zero_px.y],
            "source": s.source,
        },
    }))
}
