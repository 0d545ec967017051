//! The classic estimator: all six degrees of freedom free, no autocollimation.
//!
//! Planar artefacts start from both IPPE solutions of the planar two-fold ambiguity; both are
//! refined and the worse one's cost is reported as the [`Resection::ambiguity_ratio`]. General
//! point sets start from the DLT. The same problem, with the soft estimator's [`Prior`] on the
//! mirror normal, is the second stage of [`super::soft`].

use nalgebra::{SMatrix, SVector, Vector2};

use super::covariance::invert_spd;
use super::linearity::{self, Linearisation, OtherSolution};
use super::soft::Prior;
use super::sums::{Blocks, Columns};
use super::{
    Correspondences, Mode, ResectError, ResectOptions, Resection, check_fit, init, lm_options, pixel_sums,
    relative_step, validate_common, with_camera_model,
};
use crate::camera::{Intrinsics, Lanes};
use crate::lm::{self, Accumulator, InvalidState, Problem};
use crate::math::{Vec3, norm3};
use crate::pose::Pose;
use crate::rotation::angle_between;
use crate::uncertainty::PoseCovariance;

/// 6-DOF reprojection problem (optionally with the normal prior). State: the pose; step
/// `(dt, δ)` applied as `t + dt`, `exp([δ]×) R`.
pub(super) struct SixDof<'a> {
    pub(super) cam: &'a Intrinsics,
    pub(super) c: Correspondences<'a>,
    pub(super) inv_sigma: f64,
    pub(super) prior: Option<Prior>,
}

impl Problem<6> for SixDof<'_> {
    type State = Pose;

    fn evaluate(&self, pose: &Pose, acc: &mut Accumulator<6>) -> Result<(), InvalidState> {
        let w = self.inv_sigma;
        let (points, pixels) = (self.c.points_mm, self.c.pixels);
        let n = points.len().min(pixels.len());
        if acc.want_jacobian() {
            with_camera_model(self.cam, |cam| {
                pixel_sums(&SixDofBlocks { cam, pose, w }, &self.c, acc, w)
            })?;
        } else {
            for (i, (p, q)) in points[..n].iter().zip(&pixels[..n]).enumerate() {
                let uv = self
                    .cam
                    .project(&pose.transform(&Vec3::new(p[0], p[1], p[2])))
                    .map_err(|_| InvalidState)?;
                let r = Vector2::new(uv.x - q[0], uv.y - q[1]) * w;
                acc.push_residual(&match self.c.weights {
                    None => r,
                    Some(_) => r * self.c.weight(i),
                });
            }
        }
        if let Some(pr) = &self.prior {
            let v = pose.r * pr.m_a;
            let r = Vector2::new(pr.b1.dot(&v), pr.b2.dot(&v)) * pr.inv_sigma;
            if acc.want_jacobian() {
                let mut j = SMatrix::<f64, 2, 6>::zeros();
                let g1 = v.cross(&pr.b1) * pr.inv_sigma;
                let g2 = v.cross(&pr.b2) * pr.inv_sigma;
                for k in 0..3 {
                    j[(0, 3 + k)] = g1[k];
                    j[(1, 3 + k)] = g2[k];
                }
                acc.push(&r, &j);
            } else {
                acc.push_residual(&r);
            }
        }
        Ok(())
    }

    fn retract(&self, pose: &Pose, d: &SVector<f64, 6>) -> Pose {
        pose.perturbed(&Vec3::new(d[0], d[1], d[2]), &Vec3::new(d[3], d[4], d[5]))
    }

    fn step_size(&self, pose: &Pose, d: &SVector<f64, 6>) -> f64 {
        relative_step(&pose.t_mm, d.fixed_rows::<3>(0).amax(), d.fixed_rows::<3>(3).amax())
    }

    fn jacobian_in_trials(&self) -> bool {
        true
    }
}

/// The pixel blocks of the 6-DOF problem at one pose.
struct SixDofBlocks<'a> {
    cam: &'a Intrinsics,
    pose: &'a Pose,
    w: f64,
}

impl Blocks<6> for SixDofBlocks<'_> {
    #[inline(always)]
    fn block<L: Lanes>(&self, x: [L; 3], q: [L; 2]) -> Option<([L; 2], Columns<L, 6>)> {
        let p = self.cam.project_lanes(&self.pose.r, &self.pose.t_mm, x)?;
        let w = L::splat(self.w);
        let [g0, g1, g2] = p.g;
        let [x0, x1, x2] = p.w;
        // ∂X_c/∂δ = -[R X_a]×: the rotation part of each row is (R X_a) × (its g row).
        let rot = |k: usize| {
            [
                x1 * g2[k] - x2 * g1[k],
                x2 * g0[k] - x0 * g2[k],
                x0 * g1[k] - x1 * g0[k],
            ]
        };
        let (ru, rv) = (rot(0), rot(1));
        let j = [g0, g1, g2, [ru[0], rv[0]], [ru[1], rv[1]], [ru[2], rv[2]]];
        Some(([(p.uv[0] - q[0]) * w, (p.uv[1] - q[1]) * w], j))
    }
}

/// Refine a 6-DOF pose (or soft, with `prior`) from `start` and package the result.
pub(super) fn finish(
    cam: &Intrinsics,
    c: Correspondences<'_>,
    start: Pose,
    opts: &ResectOptions,
    prior: Option<Prior>,
) -> Result<Resection, ResectError> {
    let problem = SixDof {
        cam,
        c,
        inv_sigma: 1.0 / opts.sigma_px,
        prior,
    };
    let lmo = lm_options(opts);
    let rep = lm::solve(&problem, start, &lmo);
    let used = c.used();
    let mut dof = (2 * used).saturating_sub(6);
    let mut prior_chi2 = 0.0;
    if let Some(pr) = &prior {
        let v = rep.state.r * pr.m_a;
        let r = Vector2::new(pr.b1.dot(&v), pr.b2.dot(&v)) * pr.inv_sigma;
        prior_chi2 = r.norm_squared();
        dof += 2;
    }
    let (rms, chi2, normal) = check_fit(&rep, &rep.state, used, prior_chi2, opts)?;
    // The solver's normal equations are those at the final state.
    let cov = invert_spd(normal.jtj())?;
    // The curvature probe of `linearity` (least squares only: a robust fit is never reported).
    let (cov_used, lin) = if opts.huber_sigmas.is_none() {
        let p = linearity::probe(&problem, &rep.state, chi2, &cov);
        (
            p.cov,
            Linearisation {
                curved: p.curved,
                sigma_growth: p.growth,
                curvature_ratio: p.ratio,
                ..Linearisation::unprobed(cov)
            },
        )
    } else {
        (cov, Linearisation::unprobed(cov))
    };
    Ok(Resection {
        pose: rep.state,
        mode: if prior.is_some() { Mode::Soft } else { Mode::SixDof },
        rms_px: rms,
        chi2,
        dof,
        iterations: rep.iterations,
        termination: rep.termination,
        ambiguity_ratio: None,
        covariance: PoseCovariance::from_frame_a(cov_used, &rep.state),
        linearisation: lin,
    })
}

/// Classic 6-DOF space resection (no autocollimation) from the closed-form starts. Needs 4
/// points on a plane or 6 in space.
pub(super) fn resect(
    cam: &Intrinsics,
    c: &Correspondences<'_>,
    opts: &ResectOptions,
) -> Result<Resection, ResectError> {
    validate_common(cam, c, opts)?;
    if c.used() < 4 {
        return Err(ResectError::TooFewPoints {
            needed: 4,
            got: c.used(),
        });
    }
    match init::analyse(c)? {
        init::Shape::Collinear => Err(ResectError::CollinearPoints),
        init::Shape::General => {
            if c.used() < 6 {
                return Err(ResectError::TooFewPoints {
                    needed: 6,
                    got: c.used(),
                });
            }
            let start = init::dlt_pose(cam, c)?;
            finish(cam, *c, start, opts, None)
        }
        init::Shape::Planar { centroid, basis } => {
            let starts = init::planar_candidates(cam, c, &centroid, &basis)?;
            let a = finish(cam, *c, starts[0], opts, None);
            let b = finish(cam, *c, starts[1], opts, None);
            let (mut best, other) = match (a, b) {
                (Ok(a), Ok(b)) => {
                    if a.chi2 <= b.chi2 {
                        (a, Some(b))
                    } else {
                        (b, Some(a))
                    }
                }
                (Ok(a), Err(_)) => (a, None),
                (Err(_), Ok(b)) => (b, None),
                (Err(e), Err(_)) => return Err(e),
            };
            if let Some(o) = other {
                let distinct = angle_between(&best.pose.r, &o.pose.r) > 1e-6
                    || norm3(&(best.pose.t_mm - o.pose.t_mm)) > 1e-6 * norm3(&best.pose.t_mm);
                if distinct {
                    best.ambiguity_ratio = Some(o.chi2 / best.chi2.max(f64::MIN_POSITIVE));
                    let delta = o.chi2 - best.chi2;
                    best.linearisation.delta_chi2 = Some(delta);
                    // The other minimum is not excluded by the data (and is another minimum,
                    // not the same one to within the solver's tolerance): U covers both.
                    if delta < linearity::AMBIGUITY_DELTA_CHI2
                        && opts.huber_sigmas.is_none()
                        && linearity::separated(&best.pose, &o.pose, &best.linearisation.local_frame_a)
                    {
                        best.linearisation.ambiguous = true;
                        best.linearisation.other = Some(OtherSolution {
                            pose: o.pose,
                            chi2: o.chi2,
                            covariance: o.covariance,
                        });
                        best.covariance = linearity::mixture(&best.pose, &best.covariance, &o.pose, &o.covariance);
                    }
                }
            }
            Ok(best)
        }
    }
}

/// Refine a 6-DOF pose from a given start (no initialisation; for tracking and benchmarks).
pub(super) fn refine(
    cam: &Intrinsics,
    c: &Correspondences<'_>,
    start: &Pose,
    opts: &ResectOptions,
) -> Result<Resection, ResectError> {
    validate_common(cam, c, opts)?;
    if c.used() < 4 {
        return Err(ResectError::TooFewPoints {
            needed: 4,
            got: c.used(),
        });
    }
    if !start.is_finite() {
        return Err(ResectError::NonFinite);
    }
    finish(cam, *c, *start, opts, None)
}
