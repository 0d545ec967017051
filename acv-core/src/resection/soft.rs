//! The soft estimator: all six DOF with a prior residual that pulls the predicted normal
//! `R m_a` towards the measured `n_c`, weighted by the autocollimator's standard uncertainty.
//!
//! It tends to the 4-DOF solution as that uncertainty goes to zero and to the 6-DOF one as it
//! grows; it starts from the 4-DOF solution and runs the 6-DOF problem of [`super::six_dof`]
//! with the [`Prior`].

use super::{
    Constraint, Correspondences, MirrorConstraint, Mode, ResectError, ResectOptions, Resection, four_dof, init,
    six_dof, validate_constrained,
};
use crate::camera::Intrinsics;
use crate::math::Vec3;
use crate::pose::Pose;

/// The prior of the soft estimator: `r = (b1·(R m_a), b2·(R m_a)) / σ`.
#[derive(Clone, Copy, Debug)]
pub(super) struct Prior {
    pub(super) m_a: Vec3,
    pub(super) b1: Vec3,
    pub(super) b2: Vec3,
    pub(super) inv_sigma: f64,
}

impl Prior {
    /// The prior of a prepared constraint with `sigma > 0`.
    fn of(kk: &Constraint) -> Prior {
        Prior {
            m_a: kk.m_a,
            b1: kk.b1,
            b2: kk.b2,
            inv_sigma: 1.0 / kk.sigma,
        }
    }
}

/// 6-DOF resection with a prior on the mirror normal weighted by `sigma_tilt_rad`, started from
/// the 4-DOF solution. With `sigma_tilt_rad == 0` the prior is a hard constraint and the 4-DOF
/// estimator is used.
pub(super) fn resect(
    cam: &Intrinsics,
    c: &Correspondences<'_>,
    k: &MirrorConstraint,
    opts: &ResectOptions,
) -> Result<Resection, ResectError> {
    let kk = validate_constrained(cam, c, k, opts)?;
    let start = init::fourdof_start(cam, c, &kk.r0, &kk.m_a)?;
    let hard = four_dof::finish(cam, *c, &kk, start, opts)?;
    if kk.sigma == 0.0 {
        return Ok(Resection {
            mode: Mode::Soft,
            ..hard
        });
    }
    let prior = Prior::of(&kk);
    six_dof::finish(cam, *c, hard.pose, opts, Some(prior))
}

/// Refine a soft-constrained pose from a start.
pub(super) fn refine(
    cam: &Intrinsics,
    c: &Correspondences<'_>,
    k: &MirrorConstraint,
    start: &Pose,
    opts: &ResectOptions,
) -> Result<Resection, ResectError> {
    let kk = validate_constrained(cam, c, k, opts)?;
    if !start.is_finite() {
        return Err(ResectError::NonFinite);
    }
    if kk.sigma == 0.0 {
        let r = four_dof::finish(cam, *c, &kk, (four_dof::phi_from_pose(&kk, start), start.t_mm), opts)?;
        return Ok(Resection { mode: Mode::Soft, ..r });
    }
    let prior = Prior::of(&kk);
    six_dof::finish(cam, *c, *start, opts, Some(prior))
}
