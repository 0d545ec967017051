//! The `acv resect` contract: one JSON case in, one JSON result out (see the README).
//!
//! Input keys: `camera` (`fx, fy, cx, cy` required; `k1, k2, p1, p2, k3` default 0),
//! `points_mm`, `pixels`, `sigma_px`, and `constraint` (`null` or
//! `{"mode": "hard" | "soft", "mirror_normal_artefact", "mirror_normal_camera", "sigma_arcsec"}`).
//! Unknown keys are rejected so that a typo cannot silently change a measurement.

use acv_core::camera::Intrinsics;
use acv_core::conventions::ARCSEC_PER_RAD;
use acv_core::math::Vec3;
use acv_core::resection::{
    Correspondences, MirrorConstraint, Mode, ResectError, ResectOptions, Resection, resect_4dof, resect_6dof,
    resect_soft,
};
use acv_core::uncertainty::{Cov6, correlation, standard_uncertainties};
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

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
    let r = match &case.constraint {
        None => resect_6dof(&cam, &c, &opts),
        Some(k) => {
            let mc = MirrorConstraint {
                normal_artefact: Vec3::from(k.mirror_normal_artefact),
                normal_camera: Vec3::from(k.mirror_normal_camera),
                sigma_tilt_rad: k.sigma_arcsec / ARCSEC_PER_RAD,
            };
            match k.mode {
                ConstraintMode::Hard => resect_4dof(&cam, &c, &mc, &opts),
                ConstraintMode::Soft => resect_soft(&cam, &c, &mc, &opts),
            }
        }
    };
    r.map_err(ResectCliError::Resect)
}

fn num(x: f64) -> Value {
    if x.is_finite() { json!(x) } else { Value::Null }
}

/// `{"tx_um", "ty_um", "tz_um", "rx_arcsec", "ry_arcsec", "rz_arcsec"}` of a covariance.
pub fn std_json(cov: &Cov6) -> Value {
    let s = standard_uncertainties(cov);
    json!({
        "tx_um": num(s.t_um[0]), "ty_um": num(s.t_um[1]), "tz_um": num(s.t_um[2]),
        "rx_arcsec": num(s.r_arcsec[0]), "ry_arcsec": num(s.r_arcsec[1]), "rz_arcsec": num(s.r_arcsec[2]),
    })
}

/// A 6×6 correlation matrix as nested arrays (undefined entries as `null`).
pub fn correlation_json(cov: &Cov6) -> Value {
    let c = correlation(cov);
    Value::Array(
        (0..6)
            .map(|i| Value::Array((0..6).map(|j| num(c[(i, j)])).collect()))
            .collect(),
    )
}

/// The result object of the contract.
pub fn result_json(r: &Resection) -> Value {
    let rm = &r.pose.r;
    let mode = match r.mode {
        Mode::SixDof => "6dof",
        Mode::FourDof => "4dof",
        Mode::Soft => "soft",
    };
    json!({
        "R": (0..3).map(|i| (0..3).map(|j| rm[(i, j)]).collect::<Vec<_>>()).collect::<Vec<_>>(),
        "t_mm": [r.pose.t_mm.x, r.pose.t_mm.y, r.pose.t_mm.z],
        "mode": mode,
        "rms_px": r.rms_px,
        "chi2": r.chi2,
        "dof": r.dof,
        "iterations": r.iterations,
        "termination": format!("{:?}", r.termination),
        "ambiguity_ratio": r.ambiguity_ratio.map(num).unwrap_or(Value::Null),
        "std_a": std_json(&r.covariance.frame_a),
        "std_b": std_json(&r.covariance.frame_b),
        "correlation_a": correlation_json(&r.covariance.frame_a),
        "correlation_b": correlation_json(&r.covariance.frame_b),
    })
}
