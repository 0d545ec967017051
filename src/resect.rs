//! The `acv resect` contract: one JSON case in, one JSON result out (see the README).
//!
//! Input keys: `camera` (`fx, fy, cx, cy` required; `k1, k2, p1, p2, k3` default 0),
//! `points_mm`, `pixels`, `sigma_px`, and `constraint` (`null` or
//! `{"mode": "hard" | "soft", "mirror_normal_artefact", "mirror_normal_camera", "sigma_arcsec"}`);
//! optionally `pixel_sigmas_px` (each corner's own standard uncertainty, px: the corner enters
//! with `max(sigma_px, it)`; `null` or 0 for the declared noise) and `pixel_flags` (the
//! detector's quality bits, reported back per corner). Unknown keys are rejected so that a typo
//! cannot silently change a measurement. The resection screens outlying corners
//! ([`acv_core::resection::robust`]) and every result gets a consistency verdict
//! ([`crate::report::Verdict`]). The result object is [`crate::report::resection_json`].

use acv_core::camera::Intrinsics;
use acv_core::consistency::{Chi2Test, TiltAgreement, image_scale, tilt_agreement};
use acv_core::conventions::ARCSEC_PER_RAD;
use acv_core::fusion;
use acv_core::math::Vec3;
use acv_core::resection::{
    CornerStatus, Correspondences, Estimator, ResectError, ResectOptions, Resection, RobustOptions, RobustStorage,
    Screening, Start, resect, resect_robust,
};
use serde::{Deserialize, Serialize};

use crate::report::Verdict;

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
    /// Each pixel's own standard uncertainty, px (`null` entries or 0: the declared
    /// `sigma_px`); a pixel enters the fit with `max(sigma_px, it)`.
    #[serde(default)]
    pub pixel_sigmas_px: Option<Vec<Option<f64>>>,
    /// The detector's quality bits per pixel (`acv detect`'s `quality_flags`), reported back.
    #[serde(default)]
    pub pixel_flags: Option<Vec<u8>>,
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
    /// A per-pixel list has the wrong length or a bad value.
    #[error("invalid case file: {0}")]
    PixelList(String),
    /// The result contradicts its model (see [`crate::report::Verdict`]); `--keep-inconsistent`
    /// reports it instead.
    #[error("{0}")]
    Inconsistent(String),
    /// The first-order covariance is not valid (planar ambiguity or a curved cost) and
    /// `--refuse-nonlinear` asked for a refusal ([`crate::report::linearisation_message`]).
    #[error("{0}")]
    LinearisationInvalid(String),
}

/// A solved case: the screened fit, every corner's outcome and the consistency tests.
#[derive(Clone, Debug)]
pub struct Solved {
    /// The fit on the corners kept.
    pub resection: Resection,
    /// What the screening did.
    pub screening: Screening,
    /// Per pixel, in the case's order.
    pub status: Vec<CornerStatus>,
    /// The case's `pixel_flags` (0 where not given).
    pub flags: Vec<u8>,
    /// The fit's χ² test and, with a constraint, the image's own tilt against it.
    pub verdict: Verdict,
}

/// Parse a case from JSON text.
pub fn parse_case(text: &str) -> Result<Case, ResectCliError> {
    Ok(serde_json::from_str(text)?)
}

/// Run the estimator the case asks for, with the screening of outlying corners and the
/// consistency tests (the verdict is not enforced here: see [`Verdict::enforce`]).
pub fn solve(case: &Case) -> Result<Solved, ResectCliError> {
    let cam = case.camera;
    let n = case.pixels.len();
    let c = Correspondences::new(&case.points_mm, &case.pixels);
    let opts = ResectOptions::with_sigma(case.sigma_px);
    let mut constraint = None;
    let estimator = match &case.constraint {
        None => Estimator::SixDof,
        Some(k) => {
            let mc = fusion::constraint(
                Vec3::from(k.mirror_normal_artefact),
                Vec3::from(k.mirror_normal_camera),
                k.sigma_arcsec / ARCSEC_PER_RAD,
            );
            constraint = Some(mc);
            match k.mode {
                ConstraintMode::Hard => Estimator::FourDof(mc),
                ConstraintMode::Soft => Estimator::Soft(mc),
            }
        }
    };
    let own: Vec<f64> = match &case.pixel_sigmas_px {
        None => vec![0.0; n],
        Some(v) if v.len() == n => v.iter().map(|s| s.unwrap_or(0.0)).collect(),
        Some(v) => {
            return Err(ResectCliError::PixelList(format!(
                "pixel_sigmas_px has {} entries for {n} pixels",
                v.len()
            )));
        }
    };
    if let Some(bad) = own.iter().find(|s| !(s.is_finite() && **s >= 0.0)) {
        return Err(ResectCliError::PixelList(format!(
            "pixel_sigmas_px: {bad} is not a finite non-negative number"
        )));
    }
    let flags = match &case.pixel_flags {
        None => vec![0; n],
        Some(f) if f.len() == n => f.clone(),
        Some(f) => {
            return Err(ResectCliError::PixelList(format!(
                "pixel_flags has {} entries for {n} pixels",
                f.len()
            )));
        }
    };
    let mut weights = vec![0.0; n];
    let mut status: Vec<CornerStatus> = own.iter().map(|&s| CornerStatus::with_sigma(s)).collect();
    let storage = RobustStorage {
        weights: &mut weights,
        status: &mut status,
    };
    let rr = resect_robust(
        &cam,
        &c,
        estimator,
        Start::ClosedForm,
        &opts,
        &RobustOptions::default(),
        storage,
    )
    .map_err(ResectCliError::Resect)?;
    let r = rr.resection;
    // The image's own tilt against the constraint: a 6-DOF fit on the same corners and
    // weights, from the constrained pose.
    let agreement: Option<TiltAgreement> = constraint.and_then(|k| {
        let cw = if weights.iter().all(|&w| w == 1.0) {
            c
        } else {
            c.with_weights(&weights)
        };
        let six = resect(&cam, &cw, Estimator::SixDof, Start::From(r.pose), &opts).ok()?;
        tilt_agreement(
            &six.pose,
            &six.covariance.frame_a,
            image_scale(six.chi2, six.dof),
            &k.normal_artefact,
            &k.normal_camera,
            k.sigma_tilt_rad,
        )
    });
    let fit = Chi2Test::new(r.chi2, r.dof);
    let verdict = match constraint {
        Some(_) => Verdict::with_tilt(fit, agreement),
        None => Verdict::new(fit, None),
    };
    Ok(Solved {
        resection: r,
        screening: rr.screening,
        status,
        flags,
        verdict,
    })
}
