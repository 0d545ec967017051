//! Relative motion of the artefact between positions, with propagated uncertainty, and the
//! weighted rigid best fit that turns a laser tracker's nest coordinates into a pose.
//!
//! ## Relative transform
//! Two poses `P0 = (R0, t0)` and `Pk = (Rk, tk)` of the artefact in one observer's frame (the
//! camera, or the tracker), `X_obs = R X_a + t` as everywhere ([`crate::conventions`]). The
//! motion from position 0 to position k is the pose of the artefact at k in the artefact frame
//! at 0:
//!
//! ```text
//! D = P0⁻¹ ∘ Pk:   R_D = R0ᵀ Rk,   t_D = R0ᵀ (tk − t0)
//! ```
//!
//! `D` no longer depends on where the observer stands, which is what lets an instrument at 5 m
//! and a tracker at 1 m be compared. Its uncertainty is a left perturbation in the artefact-0
//! frame, `R_D' = exp([δ_D]×) R_D`, `t_D' = t_D + dt_D` (order `tx, ty, tz, rx, ry, rz`), and the
//! inputs' covariances are frame A of each pose (left perturbations about the observer's axes,
//! [`crate::uncertainty`]). The exact first-order Jacobians are
//!
//! ```text
//! ∂(dt_D, δ_D)/∂(dt0, δ0) = [ −R0ᵀ   R0ᵀ [tk − t0]× ]      ∂(dt_D, δ_D)/∂(dtk, δk) = [ R0ᵀ  0  ]
//!                           [  0     −R0ᵀ           ]                                 [ 0   R0ᵀ ]
//! ```
//!
//! and [`relative_pose`] takes the two positions as independent measurements. Errors common to
//! both (the camera calibration, the scale of the artefact) partly cancel in `D`: a caller that
//! has their cross-covariance `C0k` adds `J0 C0k Jkᵀ + (J0 C0k Jkᵀ)ᵀ` with
//! [`relative_jacobians`] (the host's `acv compare` does, from `acv measure`'s calibration
//! Jacobian).
//!
//! For reports `R_D` is given as the Euler angles of [`crate::rotation::euler_xyz`]
//! (`R = Rz Ry Rx`); a left perturbation `δ` moves them by `E⁻¹ δ` with
//! `E = [Rz Ry e_x, Rz e_y, e_z]` (the space-frame angular velocity of each angle's rate).
//!
//! ## Weighted rigid fit (Kabsch / Umeyama without scale)
//! Nests with calibrated centres `x_i` (artefact frame) measured at `y_i` (tracker frame) with
//! isotropic standard uncertainty `σ_i` give the pose `y = R x + t` minimising
//! `Σ w_i |y_i − R x_i − t|²`, `w_i = 1/σ_i²`: weighted centroids, `H = Σ w_i x̃_i ỹ_iᵀ`,
//! `R = V diag(1, 1, det(V Uᵀ)) Uᵀ` from `H = U S Vᵀ`. Its covariance (frame A of the tracker:
//! left perturbations about the tracker axes) is the Gauss–Markov `(Σ w_i J_iᵀ J_i)⁻¹` with
//! `J_i = [I, −[R x_i]×]`, exact to first order in the nest noise. The calibrated nest positions
//! are taken as exact.

use nalgebra::{SMatrix, SymmetricEigen};

use crate::math::{Mat3, Vec3, all_finite, cos, sin, skew, sqrt};
use crate::pose::Pose;
use crate::rotation::euler_xyz;
use crate::uncertainty::Cov6;

/// Why a relative transform or a rigid fit could not be computed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum RelativeError {
    /// An input is NaN or infinite.
    NonFinite,
    /// Point lists differ in length.
    LengthMismatch,
    /// Fewer than 3 points.
    TooFewPoints,
    /// The points are (nearly) collinear or coincide: the rotation about their line is free.
    Degenerate,
    /// A standard uncertainty is not a positive finite number.
    InvalidSigma,
    /// The rotation is at the Euler gimbal lock (`|ry| = 90°`): the angles' uncertainty is
    /// undefined.
    GimbalLock,
}

impl core::fmt::Display for RelativeError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(match self {
            RelativeError::NonFinite => "an input is NaN or infinite",
            RelativeError::LengthMismatch => "the point lists differ in length",
            RelativeError::TooFewPoints => "fewer than 3 points",
            RelativeError::Degenerate => "the points are collinear or coincide",
            RelativeError::InvalidSigma => "a standard uncertainty is not a positive finite number",
            RelativeError::GimbalLock => "the rotation is at the Euler gimbal lock (|ry| = 90°)",
        })
    }
}

impl core::error::Error for RelativeError {}

/// A relative transform `D = P0⁻¹ ∘ Pk` with its covariance.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Relative {
    /// The transform: artefact at k → artefact at 0.
    pub pose: Pose,
    /// Covariance of the left perturbation `(dt_D, δ_D)` (artefact-0 axes), mm² / rad².
    pub cov: Cov6,
}

/// A relative transform in report form: translation and Euler angles with their covariance.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RelativeReport {
    /// `t_D`, mm.
    pub t_mm: [f64; 3],
    /// Euler angles `(rx, ry, rz)` of `R_D` ([`crate::rotation::euler_xyz`]), rad.
    pub euler_rad: [f64; 3],
    /// Covariance of `(tx, ty, tz, rx, ry, rz)`, mm² / rad².
    pub cov: Cov6,
}

/// The Jacobians `(J0, Jk)` of `D = P0⁻¹ ∘ Pk` with respect to the frame-A perturbations of
/// `P0` and `Pk` (see the module docs).
pub fn relative_jacobians(p0: &Pose, pk: &Pose) -> (Cov6, Cov6) {
    let r0t: Mat3 = p0.r.transpose();
    let mut j0 = Cov6::zeros();
    j0.fixed_view_mut::<3, 3>(0, 0).copy_from(&(-r0t));
    j0.fixed_view_mut::<3, 3>(0, 3)
        .copy_from(&(r0t * skew(&(pk.t_mm - p0.t_mm))));
    j0.fixed_view_mut::<3, 3>(3, 3).copy_from(&(-r0t));
    let mut jk = Cov6::zeros();
    jk.fixed_view_mut::<3, 3>(0, 0).copy_from(&r0t);
    jk.fixed_view_mut::<3, 3>(3, 3).copy_from(&r0t);
    (j0, jk)
}

fn symmetrise(m: &Cov6) -> Cov6 {
    (m + m.transpose()) * 0.5
}

/// `D = P0⁻¹ ∘ Pk` and its covariance from the two poses' frame-A covariances (independent).
pub fn relative_pose(p0: &Pose, cov0: &Cov6, pk: &Pose, covk: &Cov6) -> Result<Relative, RelativeError> {
    if !(p0.is_finite() && pk.is_finite() && all_finite(cov0.as_slice()) && all_finite(covk.as_slice())) {
        return Err(RelativeError::NonFinite);
    }
    let pose = p0.inverse().compose(pk);
    let (j0, jk) = relative_jacobians(p0, pk);
    let cov = j0 * cov0 * j0.transpose() + jk * covk * jk.transpose();
    Ok(Relative {
        pose,
        cov: symmetrise(&cov),
    })
}

/// `∂(rx, ry, rz)/∂δ` of [`euler_xyz`] at `r` for a left perturbation `exp([δ]×) r`.
pub fn euler_jacobian(r: &Mat3) -> Result<Mat3, RelativeError> {
    let (_, ry, rz) = euler_xyz(r);
    let (sy, cy) = (sin(ry), cos(ry));
    let (sz, cz) = (sin(rz), cos(rz));
    // Columns: Rz Ry e_x, Rz e_y, e_z.
    let e = Mat3::new(cz * cy, -sz, 0.0, sz * cy, cz, 0.0, -sy, 0.0, 1.0);
    if !(cy.abs() > 1e-9) {
        return Err(RelativeError::GimbalLock);
    }
    e.try_inverse().ok_or(RelativeError::GimbalLock)
}

impl Relative {
    /// The report form: translation and Euler angles with the covariance carried over.
    pub fn report(&self) -> Result<RelativeReport, RelativeError> {
        let (rx, ry, rz) = euler_xyz(&self.pose.r);
        let je = euler_jacobian(&self.pose.r)?;
        let mut j = Cov6::identity();
        j.fixed_view_mut::<3, 3>(3, 3).copy_from(&je);
        let t = self.pose.t_mm;
        Ok(RelativeReport {
            t_mm: [t.x, t.y, t.z],
            euler_rad: [rx, ry, rz],
            cov: symmetrise(&(j * self.cov * j.transpose())),
        })
    }
}

/// How many independent directions a point set spans: 0 (coincident), 1 (collinear), 2
/// (planar) or 3. A direction counts when its RMS spread exceeds `1e-6` of the largest one.
pub fn spread_rank(points_mm: &[[f64; 3]]) -> usize {
    if points_mm.is_empty() || !points_mm.iter().all(|p| all_finite(p)) {
        return 0;
    }
    let n = points_mm.len() as f64;
    let mut c = Vec3::zeros();
    for p in points_mm {
        c += Vec3::from(*p);
    }
    c /= n;
    let mut s = Mat3::zeros();
    for p in points_mm {
        let d = Vec3::from(*p) - c;
        s += d * d.transpose();
    }
    let ev = SymmetricEigen::new(s / n).eigenvalues;
    let max = ev.max();
    if !(max > 0.0) {
        return 0;
    }
    // Scale-free threshold, and an absolute one well below any real artefact (1 nm RMS).
    ev.iter()
        .filter(|&&l| l > 1e-12 * max && sqrt(l.max(0.0)) > 1e-6)
        .count()
}

/// A weighted rigid best fit `y ≈ R x + t` and its covariance.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RigidFit {
    /// The pose `x` frame (artefact) → `y` frame (tracker).
    pub pose: Pose,
    /// Covariance of the left perturbation about the `y` frame's axes (frame A convention).
    pub cov: Cov6,
    /// `χ² = Σ |y_i − R x_i − t|² / σ_i²` at the fit (`3N − 6` degrees of freedom).
    pub chi2: f64,
    /// RMS of the residual vectors' lengths, mm.
    pub rms_mm: f64,
}

/// Weighted rigid fit of `y_mm[i] ≈ R x_mm[i] + t` with isotropic per-point standard
/// uncertainties `sigma_mm[i]` (see the module docs). Needs 3 non-collinear points.
pub fn fit_rigid(x_mm: &[[f64; 3]], y_mm: &[[f64; 3]], sigma_mm: &[f64]) -> Result<RigidFit, RelativeError> {
    let n = x_mm.len();
    if y_mm.len() != n || sigma_mm.len() != n {
        return Err(RelativeError::LengthMismatch);
    }
    if n < 3 {
        return Err(RelativeError::TooFewPoints);
    }
    if !(x_mm.iter().all(|p| all_finite(p)) && y_mm.iter().all(|p| all_finite(p))) {
        return Err(RelativeError::NonFinite);
    }
    if !sigma_mm.iter().all(|s| s.is_finite() && *s > 0.0) {
        return Err(RelativeError::InvalidSigma);
    }
    if spread_rank(x_mm) < 2 || spread_rank(y_mm) < 2 {
        return Err(RelativeError::Degenerate);
    }
    let mut wsum = 0.0;
    let mut cx = Vec3::zeros();
    let mut cy = Vec3::zeros();
    for k in 0..n {
        let w = 1.0 / (sigma_mm[k] * sigma_mm[k]);
        wsum += w;
        cx += Vec3::from(x_mm[k]) * w;
        cy += Vec3::from(y_mm[k]) * w;
    }
    cx /= wsum;
    cy /= wsum;
    let mut h = Mat3::zeros();
    for k in 0..n {
        let w = 1.0 / (sigma_mm[k] * sigma_mm[k]);
        h += (Vec3::from(x_mm[k]) - cx) * (Vec3::from(y_mm[k]) - cy).transpose() * w;
    }
    let svd = h.svd(true, true);
    let (Some(u), Some(vt)) = (svd.u, svd.v_t) else {
        return Err(RelativeError::Degenerate);
    };
    let v = vt.transpose();
    let d = (v * u.transpose()).determinant();
    let mut s = Mat3::identity();
    s[(2, 2)] = if d < 0.0 { -1.0 } else { 1.0 };
    let r = v * s * u.transpose();
    let t = cy - r * cx;
    let pose = Pose { r, t_mm: t };
    let mut info = Cov6::zeros();
    let mut chi2 = 0.0;
    let mut ss = 0.0;
    for k in 0..n {
        let w = 1.0 / (sigma_mm[k] * sigma_mm[k]);
        let rx = r * Vec3::from(x_mm[k]);
        let mut jk = SMatrix::<f64, 3, 6>::zeros();
        jk.fixed_view_mut::<3, 3>(0, 0).copy_from(&Mat3::identity());
        jk.fixed_view_mut::<3, 3>(0, 3).copy_from(&(-skew(&rx)));
        info += jk.transpose() * jk * w;
        let res = Vec3::from(y_mm[k]) - rx - t;
        let r2 = res.norm_squared();
        chi2 += r2 * w;
        ss += r2;
    }
    let cov = info.try_inverse().ok_or(RelativeError::Degenerate)?;
    if !all_finite(cov.as_slice()) {
        return Err(RelativeError::Degenerate);
    }
    Ok(RigidFit {
        pose,
        cov: symmetrise(&cov),
        chi2,
        rms_mm: sqrt(ss / n as f64),
    })
}
