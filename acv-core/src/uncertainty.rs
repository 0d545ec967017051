//! Pose uncertainty: covariance matrices in the two reporting frames of
//! [`crate::conventions`], standard uncertainties in report units, correlation matrices.
//!
//! A resection's covariance is computed in **frame A** (artefact origin in the camera frame,
//! small rotations about the camera axes), the frame the solver works in. **Frame B** (camera
//! centre `C = -Rᵀ t` in the artefact frame, small rotations of the camera about the artefact
//! axes) follows by first-order propagation with the exact Jacobian
//!
//! ```text
//! ∂(C, ω)/∂(t, δ) = [ -Rᵀ   -Rᵀ [t]× ]
//!                   [  0     -Rᵀ      ]
//! ```
//!
//! The two frames tell different stories: at 5 m a tilt error of the artefact barely moves its
//! origin in frame A, but swings the camera centre through `5 m × angle` in frame B — the strong
//! Tx–Ry and Ty–Rx correlations of photogrammetric resection live there.

use nalgebra::{SMatrix, SVector};

use crate::conventions::{ARCSEC_PER_RAD, UM_PER_MM};
use crate::math::{Mat3, skew, sqrt};
use crate::pose::Pose;
use crate::rotation::log_so3;

/// 6×6 covariance, order `tx, ty, tz` (mm²) then `rx, ry, rz` (rad²).
pub type Cov6 = SMatrix<f64, 6, 6>;

/// Standard uncertainties of a pose in report units.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct PoseStd {
    /// `tx, ty, tz`, µm.
    pub t_um: [f64; 3],
    /// `rx, ry, rz`, arc-seconds.
    pub r_arcsec: [f64; 3],
}

impl PoseStd {
    /// The six values in report order `tx, ty, tz, rx, ry, rz` (µm, arc-seconds), the order of
    /// every six-DOF report row.
    pub fn to_array(&self) -> [f64; 6] {
        [
            self.t_um[0],
            self.t_um[1],
            self.t_um[2],
            self.r_arcsec[0],
            self.r_arcsec[1],
            self.r_arcsec[2],
        ]
    }
}

/// The expanded uncertainty `U = k·u` per degree of freedom (GUM 6.2; the reports use `k = 2`).
/// One definition, so that the host's reports and the Monte Carlo twin expand alike.
pub fn expanded(u: [f64; 6], k: f64) -> [f64; 6] {
    u.map(|x| k * x)
}

/// An estimate − reference pose difference in the two reporting frames of
/// [`crate::conventions`], in report units, each in the order `tx, ty, tz` (µm), `rx, ry, rz`
/// (arc-seconds): the quantity whose spread the covariances of this module describe.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct PoseDifference {
    /// Frame A: `t − t_ref` and the small rotation `δ = log(R R_refᵀ)` about the camera axes.
    pub frame_a: [f64; 6],
    /// Frame B: `C − C_ref` of the camera centres and `ω = −R_refᵀ δ` about the artefact axes.
    pub frame_b: [f64; 6],
}

/// Estimate − reference in frames A and B (see [`PoseDifference`]). The one definition used by
/// `acv measure` (difference to the truth) and the Monte Carlo twin (the error of every trial),
/// so that the differences and the uncertainties they are judged against share their frames.
pub fn pose_difference(est: &Pose, reference: &Pose) -> PoseDifference {
    let d = log_so3(&(est.r * reference.r.transpose()));
    let w = -(reference.r.transpose() * d);
    let dt = est.t_mm - reference.t_mm;
    let dc = est.camera_centre_mm() - reference.camera_centre_mm();
    let mut a = [0.0; 6];
    let mut b = [0.0; 6];
    for k in 0..3 {
        a[k] = dt[k] * UM_PER_MM;
        a[k + 3] = d[k] * ARCSEC_PER_RAD;
        b[k] = dc[k] * UM_PER_MM;
        b[k + 3] = w[k] * ARCSEC_PER_RAD;
    }
    PoseDifference { frame_a: a, frame_b: b }
}

/// The Jacobian `∂(C, ω)/∂(t, δ)` taking a frame-A perturbation to frame B at `pose`.
pub fn frame_b_jacobian(pose: &Pose) -> Cov6 {
    let rt: Mat3 = pose.r.transpose();
    let mut j = Cov6::zeros();
    j.fixed_view_mut::<3, 3>(0, 0).copy_from(&(-rt));
    j.fixed_view_mut::<3, 3>(0, 3).copy_from(&(-(rt * skew(&pose.t_mm))));
    j.fixed_view_mut::<3, 3>(3, 3).copy_from(&(-rt));
    j
}

/// The covariance of a pose in frame A together with the pose it belongs to.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PoseCovariance {
    /// Covariance in frame A.
    pub frame_a: Cov6,
    /// Covariance in frame B (propagated from `frame_a`).
    pub frame_b: Cov6,
}

impl PoseCovariance {
    /// Build from a frame-A covariance at `pose` (frame B is derived).
    pub fn from_frame_a(frame_a: Cov6, pose: &Pose) -> Self {
        let j = frame_b_jacobian(pose);
        let frame_b = j * frame_a * j.transpose();
        PoseCovariance {
            frame_a,
            frame_b: symmetrise(&frame_b),
        }
    }
}

fn symmetrise(m: &Cov6) -> Cov6 {
    (m + m.transpose()) * 0.5
}

/// Standard uncertainties (square roots of the diagonal) in µm and arc-seconds. A negative
/// variance (impossible unless the input is broken) gives NaN rather than a plausible number.
pub fn standard_uncertainties(cov: &Cov6) -> PoseStd {
    let s = |i: usize| {
        let v = cov[(i, i)];
        if v >= 0.0 { sqrt(v) } else { f64::NAN }
    };
    PoseStd {
        t_um: [s(0) * UM_PER_MM, s(1) * UM_PER_MM, s(2) * UM_PER_MM],
        r_arcsec: [s(3) * ARCSEC_PER_RAD, s(4) * ARCSEC_PER_RAD, s(5) * ARCSEC_PER_RAD],
    }
}

/// The correlation matrix `ρ_ij = Σ_ij / √(Σ_ii Σ_jj)`. Entries that involve a zero variance
/// (a degree of freedom fixed exactly, e.g. the tilts of a 4-DOF solve with a perfect
/// autocollimator) are undefined and returned as NaN; the diagonal is then NaN too.
pub fn correlation(cov: &Cov6) -> Cov6 {
    let mut sd = SVector::<f64, 6>::zeros();
    for i in 0..6 {
        let v = cov[(i, i)];
        sd[i] = if v > 0.0 { sqrt(v) } else { f64::NAN };
    }
    let mut c = Cov6::zeros();
    for i in 0..6 {
        for j in 0..6 {
            c[(i, j)] = if i == j && sd[i].is_finite() {
                1.0
            } else {
                cov[(i, j)] / (sd[i] * sd[j])
            };
        }
    }
    c
}
