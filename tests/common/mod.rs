//! Helpers shared by the end-to-end tests of `acv` (each test file is its own crate and uses
//! only some of them).
#![allow(dead_code)]

use std::process::Command;

use acv_core::conventions::{ARCSEC_PER_RAD, UM_PER_MM};
use acv_core::pose::Pose;
use acv_core::rotation::log_so3;

/// Run the `acv` binary built for this test: (success, stdout, stderr).
pub fn acv(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_acv"))
        .args(args)
        .output()
        .expect("run acv");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into(),
        String::from_utf8_lossy(&out.stderr).into(),
    )
}

/// Estimate − truth in frame A (µm, arcsec about the camera axes) and frame B (camera centre
/// µm, arcsec about the artefact axes), written out here from docs/conventions.md, independently
/// of `acv_core::uncertainty::pose_difference`, so that the tests check the tool against the
/// conventions rather than against itself.
pub fn pose_errors(est: &Pose, truth: &Pose) -> ([f64; 6], [f64; 6]) {
    let d = log_so3(&(est.r * truth.r.transpose()));
    let w = -(truth.r.transpose() * d);
    let dt = (est.t_mm - truth.t_mm) * UM_PER_MM;
    let dc = (est.camera_centre_mm() - truth.camera_centre_mm()) * UM_PER_MM;
    let a = [
        dt.x,
        dt.y,
        dt.z,
        d.x * ARCSEC_PER_RAD,
        d.y * ARCSEC_PER_RAD,
        d.z * ARCSEC_PER_RAD,
    ];
    let b = [
        dc.x,
        dc.y,
        dc.z,
        w.x * ARCSEC_PER_RAD,
        w.y * ARCSEC_PER_RAD,
        w.z * ARCSEC_PER_RAD,
    ];
    (a, b)
}

/// `acv measure`'s calibration budget (no statistical part) at the twin's ideal observation of
/// `model` (its noise-free pixels, the spot its true normal makes, a negligible spot covariance),
/// in the modes 6-DOF, 4-DOF and soft, in that order: what the twin's GUM and Monte Carlo are
/// compared with.
pub fn ideal_budgets(
    cfg: &acvision::config::SystemConfig,
    model: &acv_sim::mc::inputs::Model,
) -> Vec<acvision::budget::Budget> {
    use acv_core::nalgebra::{Matrix2, Vector2};
    use acv_core::resection::Mode;
    use acv_core::uncertainty::{Cov6, PoseCovariance};
    let spot = model.channel.spot_from_normal(&model.n_c).unwrap();
    let cov = Matrix2::identity() * 1e-6;
    let r = model.channel.reading(&Vector2::new(spot.x, spot.y), &cov).unwrap();
    [Mode::SixDof, Mode::FourDof, Mode::Soft]
        .into_iter()
        .map(|mode| {
            let obs = acvision::budget::Observation {
                mode,
                pixels: model.ideal_px.clone(),
                weights: vec![1.0; model.n_points()],
                sigma_px: model.solver_sigma_px,
                spot_px: spot,
                spot_cov_px2: cov,
                tilts_rad: [r.theta_rad, r.psi_rad],
                sigma_tilt_used_rad: model.solver_sigma_tilt_rad,
                pose: model.pose,
            };
            let zero = PoseCovariance {
                frame_a: Cov6::zeros(),
                frame_b: Cov6::zeros(),
            };
            acvision::budget::budget(cfg, &obs, zero).unwrap()
        })
        .collect()
}

/// The `covariance = [[...], ...]` line of an `[autocollimator.uncertainty]` section for the
/// 6 × 6 matrix `c` (every entry in exponent notation, exactly as parsed back).
pub fn covariance_rows(c: &[[f64; 6]; 6]) -> String {
    let r: Vec<String> = c
        .iter()
        .map(|r| {
            format!(
                "[{}]",
                r.iter().map(|v| format!("{v:e}")).collect::<Vec<_>>().join(", ")
            )
        })
        .collect();
    format!("covariance = [{}]", r.join(", "))
}
