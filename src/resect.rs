//! The `acv resect` contract: one JSON case in, one JSON result out (see the README).
//!
//! Input keys: `camera` (`fx, fy, cx, cy` required; `k1, k2, p1, p2, k3` default 0),
//! `points_mm`, `pixels`, `sigma_px`, and `constraint` (`null` or
//! `{"mode": "hard" | "soft", "mirror_normal_artefact", "mirror_normal_camera", "sigma_arcsec"}`).
//! Unknown keys are rejected so that a typo cannot silently change a measurement. The result
//! object is [`crate::report::resection_json`].

use acv_core::camera::Intrinsics;
use acv_core::conventions::ARCSEC_PER_RAD;
use acv_core::fusion;
use acv_core::math::Vec3;
use acv_core::resection::{Correspondences, Estimator, ResectError, ResectOptions, Resection, Start, resect};
use serde::{Deserialize, Serialize};

/// Hard (4-DOF) or soft (weighted prior) use of the autocollimation normal.
#[derive(Clone, Copy, Debug, Deserialize, Serialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum ConstraintMode {
    /// Tilt fixed: the paper's 4-DOF resection.
    Hard,
    /// Tilt as a prior weighted by `sigma_arcsec`.
    Soft,
}

/// The autocollimation constraint of a case.
#[derive(Clone, Copy, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ConstraintJson {
    /// Hard or soft.
    pub mode: ConstraintMode,
    /// Calibrated mirror normal, artefact frame.
    pub mirror_normal_artefact: [f64; 3],
    /// Measured mirror normal, camera frame.
    pub mirror_normal_camera: [f64; 3],
    /// Standard uncertainty of each tilt of the measured normal, arcsec.
    pub sigma_arcsec: f64,
}

/// One resection case.
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Case {
    /// Camera intrinsics: the core's [`Intrinsics`] in its `serde` form (OpenCV names; `fx, fy,
    /// cx, cy` required, the distortion terms default to 0, unknown keys refused).
    pub camera: Intrinsics,
    /// Artefact points, mm.
    pub points_mm: Vec<[f64; 3]>,
    /// Observed pixels, px.
    pub pixels: Vec<[f64; 2]>,
    /// Pixel noise (standard uncertainty per coordinate), px.
    pub sigma_px: f64,
    /// `null` for plain 6-DOF.
    #[serde(default)]
    pub constraint: Option<ConstraintJson>,
}

/// Errors of the `resect` command, each with a one-line message.
#[derive(Debug, thiserror::Error)]
pub enum ResectCliError {
    /// The case could not be parsed.
    #[error("invalid case file: {0}")]
    Parse(#[from] serde_json::Error),
    /// The estimator refused the input or the fit.
    #[error("resection failed: {0}")]
    Resect(ResectError),
}

/// Parse a case from JSON text.
pub fn parse_case(text: &str) -> Result<Case, ResectCliError> {
    Ok(serde_json::from_str(text)?)
}

/// Run the estimator the case asks for.
pub fn solve(case: &Case) -> Result<Resection, ResectCliError> {
    let cam = case.camera;
    let c = Correspondences::new(&case.points_mm, &case.pixels);
    let opts = ResectOptions::with_sigma(case.sigma_px);
    let estimator = match &case.constraint {
        None => Estimator::SixDof,
        Some(k) => {
            let mc = fusion::constraint(
                Vec3::from(k.mirror_normal_artefact),
                Vec3::from(k.mirror_normal_camera),
                k.sigma_arcsec / ARCSEC_PER_RAD,
            );
            match k.mode {
                ConstraintMode::Hard => Estimator::FourDof(mc),
                ConstraintMode::Soft => Estimator::Soft(mc),
            }
        }
    };
    resect(&cam, &c, estimator, Start::ClosedForm, &opts).map_err(ResectCliError::Resect)
}
