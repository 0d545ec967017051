//! The ACVISION estimator (the paper's method): the tilt is fixed by the autocollimator.
//!
//! The autocollimator measures the mirror normal `n_c` in the camera frame, the artefact
//! calibration gives it as `m_a` in the artefact frame, so `R = R0 · Rot(m_a, φ)` with
//! `R0 m_a = n_c`; only `φ` (the roll about the mirror normal) and `t` are fitted. The linear
//! start of [`super::init`] needs no planar disambiguation — the measured normal has already
//! chosen the solution. The covariance (including the propagated tilt uncertainty) is
//! [`super::covariance::four_dof`].

use nalgebra::{SVector, Vector2};

use super::covariance;
use super::linearity::{self, Linearisation};
use super::sums::{Blocks, Columns, along, cross_lanes};
use super::{
    Constraint, Correspondences, MirrorConstraint, Mode, ResectError, ResectOptions, Resection, check_fit, init,
    lm_options, pixel_sums, relative_step, validate_constrained, with_camera_model,
};
use crate::camera::{Intrinsics, Lanes};
use crate::lm::{self, Accumulator, InvalidState, Loss, Problem};
use crate::math::{Mat3, Vec3, norm3, tangent_basis};
use crate::pose::Pose;
use crate::rotation::{axis_angle, exp_so3, rotation_between};
use crate::uncertainty::PoseCovariance;

/// 4-DOF problem: state `(φ, t)`, `R = R0 · Rot(m_a, φ)`; parameter order `tx, ty, tz, φ`.
pub(super) struct FourDof<'a> {
    pub(super) cam: &'a Intrinsics,
    pub(super) c: Correspondences<'a>,
    pub(super) inv_sigma: f64,
    pub(super) r0: Mat3,
    pub(super) m_a: Vec3,
    pub(super) n_c: Vec3,
}

impl FourDof<'_> {
    /// The pose of state `s`.
    pub(super) fn pose(&self, s: &(f64, Vec3)) -> Pose {
        Pose {
            r: self.r0 * axis_angle(&self.m_a, s.0),
            t_mm: s.1,
        }
    }
}

/// The pixel blocks of the 4-DOF problem at one pose (`n_c`: the roll axis in the camera
/// frame).
struct FourDofBlocks<'a> {
    cam: &'a Intrinsics,
    pose: &'a Pose,
    n_c: Vec3,
    w: f64,
}

impl Blocks<4> for FourDofBlocks<'_> {
    #[inline(always)]
    fn block<L: Lanes>(&self, x: [L; 3], q: [L; 2]) -> Option<([L; 2], Columns<L, 4>)> {
        let p = self.cam.project_lanes(&self.pose.r, &self.pose.t_mm, x)?;
        let w = L::splat(self.w);
        // ∂/∂φ: a rotation about n_c in the camera frame moves X_c by n_c × R X_a.
        let jphi = along(&p.g, &cross_lanes(&self.n_c, &p.w));
        let j = [p.g[0], p.g[1], p.g[2], jphi];
        Some(([(p.uv[0] - q[0]) * w, (p.uv[1] - q[1]) * w], j))
    }
}

impl Problem<4> for FourDof<'_> {
    type State = (f64, Vec3);

    fn evaluate(&self, s: &(f64, Vec3), acc: &mut Accumulator<4>) -> Result<(), InvalidState> {
        let pose = self.pose(s);
        let w = self.inv_sigma;
        let (points, pixels) = (self.c.points_mm, self.c.pixels);
        let len = points.len().min(pixels.len());
        if acc.want_jacobian() {
            with_camera_model(self.cam, |cam| {
                let blocks = FourDofBlocks {
                    cam,
                    pose: &pose,
                    n_c: self.n_c,
                    w,
                };
                pixel_sums(&blocks, &self.c, acc, w)
            })?;
        } else {
            for (i, (p, q)) in points[..len].iter().zip(&pixels[..len]).enumerate() {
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
        Ok(())
    }

    fn jacobian_in_trials(&self) -> bool {
        true
    }

    fn retract(&self, s: &(f64, Vec3), d: &SVector<f64, 4>) -> (f64, Vec3) {
        (s.0 + d[3], s.1 + Vec3::new(d[0], d[1], d[2]))
    }

    fn step_size(&self, s: &(f64, Vec3), d: &SVector<f64, 4>) -> f64 {
        relative_step(&s.1, d.fixed_rows::<3>(0).amax(), crate::math::abs(d[3]))
    }
}

/// Refine a 4-DOF state from `start` and package the result with its covariance.
pub(super) fn finish(
    cam: &Intrinsics,
    c: Correspondences<'_>,
    k: &Constraint,
    start: (f64, Vec3),
    opts: &ResectOptions,
) -> Result<Resection, ResectError> {
    let problem = FourDof {
        cam,
        c,
        inv_sigma: 1.0 / opts.sigma_px,
        r0: k.r0,
        m_a: k.m_a,
        n_c: k.n_c,
    };
    let lmo = lm_options(opts);
    let rep = lm::solve(&problem, start, &lmo);
    let pose = problem.pose(&rep.state);
    let used = c.used();
    let (rms, chi2, normal) = check_fit(&rep, &pose, used, 0.0, opts)?;
    let cov = covariance::four_dof(cam, &c, k, &pose, &normal, lmo.loss == Loss::Squared, opts.sigma_px)?;
    let (cov, lin) = four_dof_linearisation(&problem, &rep.state, chi2, &normal, &cov, opts);
    Ok(Resection {
        pose,
        mode: Mode::FourDof,
        rms_px: rms,
        chi2,
        dof: (2 * used).saturating_sub(4),
        iterations: rep.iterations,
        termination: rep.termination,
        ambiguity_ratio: None,
        covariance: PoseCovariance::from_frame_a(cov, &pose),
        linearisation: lin,
    })
}

/// The curvature probe of [`super::linearity`] on the 4-parameter fit (`φ`, `t`). The tilt part
/// of the covariance is the autocollimator's, linear by construction; when the probe grows the
/// fitted part (`N⁻¹` → `N'`), the six-DOF covariance gets `M (N' − N⁻¹) Mᵀ` added, `M` the map
/// of `(t, φ)` into frame A. Returns the covariance to report and the test.
fn four_dof_linearisation(
    problem: &FourDof<'_>,
    state: &(f64, Vec3),
    chi2: f64,
    normal: &lm::Accumulator<4>,
    cov: &crate::uncertainty::Cov6,
    opts: &ResectOptions,
) -> (crate::uncertainty::Cov6, Linearisation) {
    let unprobed = (*cov, Linearisation::unprobed(*cov));
    if opts.huber_sigmas.is_some() {
        return unprobed;
    }
    let Ok(c4) = covariance::invert_spd(normal.jtj()) else {
        return unprobed;
    };
    let p = linearity::probe(problem, state, chi2, &c4);
    let lin = Linearisation {
        curved: p.curved,
        sigma_growth: p.growth,
        curvature_ratio: p.ratio,
        ..Linearisation::unprobed(*cov)
    };
    if !p.curved {
        return (*cov, lin);
    }
    let mut m = nalgebra::SMatrix::<f64, 6, 4>::zeros();
    for a in 0..3 {
        m[(a, a)] = 1.0;
        m[(3 + a, 3)] = problem.n_c[a];
    }
    let grown = cov + m * (p.cov - c4) * m.transpose();
    ((grown + grown.transpose()) * 0.5, lin)
}

/// The 4-DOF resection of ACVISION from the linear start: the tilt comes from the measured
/// mirror normal, `φ` and `t` from the pixels. Needs 3 points.
pub(super) fn resect(
    cam: &Intrinsics,
    c: &Correspondences<'_>,
    k: &MirrorConstraint,
    opts: &ResectOptions,
) -> Result<Resection, ResectError> {
    let kk = validate_constrained(cam, c, k, opts)?;
    // Coincident points are rejected here; a line of points still fixes φ unless it is
    // parallel to the normal, which the covariance test of `finish_4dof` catches.
    init::analyse(c)?;
    let start = init::fourdof_start(cam, c, &kk.r0, &kk.m_a)?;
    finish(cam, *c, &kk, start, opts)
}

/// The `φ` of the constrained pose closest to `start`: `R0ᵀ R_start` is projected on rotations
/// about `m_a`.
pub(super) fn phi_from_pose(k: &Constraint, start: &Pose) -> f64 {
    let q = k.r0.transpose() * start.r;
    // For Rot(m, φ): the component of the rotation about m. Use a vector ⊥ m and see where it goes.
    let (p1, p2) = tangent_basis(&k.m_a);
    let img = q * p1;
    crate::math::atan2(img.dot(&p2), img.dot(&p1))
}

/// Refine a 4-DOF pose from a start (its tilt is replaced by the constraint's).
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
    finish(cam, *c, &kk, (phi_from_pose(&kk, start), start.t_mm), opts)
}

/// Rotation taking `m_a` to `n_c` composed with a roll `φ` about `m_a` — the constrained
/// rotation of the 4-DOF model, exposed for simulations and tests.
pub fn constrained_rotation(m_a: &Vec3, n_c: &Vec3, phi_rad: f64) -> Option<Mat3> {
    let r0 = rotation_between(m_a, n_c)?;
    Some(r0 * exp_so3(&(m_a / norm3(m_a) * phi_rad)))
}
