//! The pose covariance of the estimators: `(JᵀJ)⁻¹` of the whitened problem, and for the 4-DOF
//! solve also the part of the autocollimator's uncertainty that propagates through the fit,
//! `S Σ_n Sᵀ` with `S = ∂pose/∂n_c` from the implicit-function theorem at the optimum.
//!
//! Both are in frame A (see [`crate::uncertainty`]); the estimators turn them into a
//! [`crate::uncertainty::PoseCovariance`].

use nalgebra::{SMatrix, SVector};

use super::sums::{self, Columns, SplitBlocks, along, cross_lanes};
use super::{Constraint, Correspondences, ResectError};
use crate::camera::{Intrinsics, Lanes};
use crate::lm::Accumulator;
use crate::math::{Vec3, sqrt};
use crate::pose::Pose;
use crate::uncertainty::Cov6;

/// The 4-DOF Jacobian and the derivatives along the two tilt directions (rotations about `b1`,
/// `b2`), for the covariance.
struct TiltBlocks<'a> {
    cam: &'a Intrinsics,
    pose: &'a Pose,
    axes: [Vec3; 3],
}

impl SplitBlocks<4, 2> for TiltBlocks<'_> {
    #[inline(always)]
    fn columns<L: Lanes>(&self, x: [L; 3]) -> Option<(Columns<L, 4>, Columns<L, 2>)> {
        let p = self.cam.project_lanes(&self.pose.r, &self.pose.t_mm, x)?;
        let [n, b1, b2] = &self.axes;
        let j = [p.g[0], p.g[1], p.g[2], along(&p.g, &cross_lanes(n, &p.w))];
        let je = [along(&p.g, &cross_lanes(b1, &p.w)), along(&p.g, &cross_lanes(b2, &p.w))];
        Some((j, je))
    }
}

/// The frame-A covariance of a converged 4-DOF fit at `pose`: the fitted part `M N⁻¹ Mᵀ` plus
/// the propagated tilt uncertainty `S Sᵀ σ²` of the constraint `k`. `normal` holds the solver's
/// normal equations at the final pose; with `least_squares` (the squared loss) its `JᵀJ` is the
/// one, while a robust fit's is weighted and the unweighted one is recomputed. `c` gives the points
/// and the per-point weights of the fit ([`Correspondences::weights`]).
pub(super) fn four_dof(
    cam: &Intrinsics,
    c: &Correspondences<'_>,
    k: &Constraint,
    pose: &Pose,
    normal: &Accumulator<4>,
    least_squares: bool,
    sigma_px: f64,
) -> Result<Cov6, ResectError> {
    // Normal equations of the 4-DOF fit and the cross term with the two tilt directions
    // (δ = b1 ε1 + b2 ε2), both whitened and least squares, in one pass.
    let w = 1.0 / sigma_px;
    let tilt = TiltBlocks {
        cam,
        pose,
        axes: [k.n_c, k.b1, k.b2],
    };
    let sums = if least_squares {
        sums::sum_split::<_, 4, 2, false>(&tilt, c.points_mm, c.weights, w).map(|(x, _)| (x, *normal.jtj()))
    } else {
        sums::sum_split::<_, 4, 2, true>(&tilt, c.points_mm, c.weights, w)
    };
    let (cross, n4) = sums.ok_or(ResectError::PointBehindCamera)?;
    let s4 = invert_spd(&n4)?;
    // Implicit function theorem: d(t, φ)/dε = -N⁻¹ Jᵀ J_ε.
    let dx = -(s4 * cross);
    // Map to the 6-DOF frame A: M (6×4) for the fitted part, S (6×2) for the tilt part.
    let mut m = SMatrix::<f64, 6, 4>::zeros();
    for a in 0..3 {
        m[(a, a)] = 1.0;
        m[(3 + a, 3)] = k.n_c[a];
    }
    let mut s = SMatrix::<f64, 6, 2>::zeros();
    for col in 0..2 {
        let b = if col == 0 { k.b1 } else { k.b2 };
        for a in 0..3 {
            s[(a, col)] = dx[(a, col)];
            s[(3 + a, col)] = b[a] + k.n_c[a] * dx[(3, col)];
        }
    }
    let cov: Cov6 = m * s4 * m.transpose() + (s * s.transpose()) * (k.sigma * k.sigma);
    let cov = (cov + cov.transpose()) * 0.5;
    Ok(cov)
}

/// Inverse of a symmetric positive definite matrix, or [`ResectError::DegenerateGeometry`] when
/// it is (numerically) singular.
pub(super) fn invert_spd<const N: usize>(m: &SMatrix<f64, N, N>) -> Result<SMatrix<f64, N, N>, ResectError> {
    // Jacobi-scaled inverse: robust to the mm/rad scale difference.
    let mut d = SVector::<f64, N>::zeros();
    for i in 0..N {
        let v = m[(i, i)];
        if !(v > 0.0) || !v.is_finite() {
            return Err(ResectError::DegenerateGeometry);
        }
        d[i] = 1.0 / sqrt(v);
    }
    let s = SMatrix::<f64, N, N>::from_fn(|i, j| m[(i, j)] * d[i] * d[j]);
    let ch = s.cholesky().ok_or(ResectError::DegenerateGeometry)?;
    // Reject numerically singular systems: reciprocal condition of the scaled matrix.
    let l = ch.l();
    let mut lmin = f64::INFINITY;
    let mut lmax = 0.0f64;
    for i in 0..N {
        let v = l[(i, i)];
        lmin = lmin.min(v);
        lmax = lmax.max(v);
    }
    if !(lmin > 1e-7 * lmax) {
        return Err(ResectError::DegenerateGeometry);
    }
    let inv = ch.inverse();
    Ok(SMatrix::<f64, N, N>::from_fn(|i, j| inv[(i, j)] * d[i] * d[j]))
}
