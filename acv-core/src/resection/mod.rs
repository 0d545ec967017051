//! Space resection: the pose of the artefact from the pixels of its calibrated points.
//!
//! Three estimators share one residual model (reprojection error through the full camera
//! model, whitened by `sigma_px`):
//!
//! - [`resect_6dof`] — classic resection, all six DOF free. Planar artefacts start from both
//!   IPPE solutions of the planar two-fold ambiguity; both are refined and the worse one's cost
//!   is reported as the [`Resection::ambiguity_ratio`]. General point sets start from the DLT.
//! - [`resect_4dof`] — the ACVISION method: the autocollimator measures the mirror normal
//!   `n_c` in the camera frame, the artefact calibration gives it as `m_a` in the artefact frame,
//!   so `R = R0 · Rot(m_a, φ)` with `R0 m_a = n_c`; only `φ` (the roll about the mirror normal)
//!   and `t` are fitted. The linear start of [`init`] needs no planar disambiguation — the
//!   measured normal has already chosen the solution.
//! - [`resect_soft`] — all six DOF with a prior residual that pulls the predicted normal
//!   `R m_a` towards `n_c`, weighted by the autocollimator's standard uncertainty; it tends to
//!   the 4-DOF solution as that uncertainty goes to zero and to the 6-DOF one as it grows.
//!
//! Every estimator reports the pose covariance (see [`crate::uncertainty`]): `(JᵀJ)⁻¹` of the
//! whitened problem, and for the 4-DOF solve also the part of the autocollimator's uncertainty
//! that propagates through the fit, `S Σ_n Sᵀ` with `S = ∂pose/∂n_c` from the implicit-function
//! theorem at the optimum.
//!
//! Success is never reported for a fit that is not one: the solver must meet a convergence test,
//! every point must stay in front of the camera, and the RMS reprojection error must be within
//! [`ResectOptions::max_rms_px`].

mod init;
mod sums;

use nalgebra::{SMatrix, SVector, Vector2};

use crate::camera::{Intrinsics, Lanes};
use crate::lm::{self, Accumulator, InvalidState, LmOptions, Loss, Problem, Termination};
use crate::math::{Mat3, Vec3, all_finite, norm3, sqrt, tangent_basis};
use crate::pose::Pose;
use crate::rotation::{angle_between, axis_angle, exp_so3, rotation_between};
use crate::uncertainty::{Cov6, PoseCovariance};
use sums::{Blocks, Columns, SplitBlocks};

/// Point correspondences: calibrated artefact points (mm) and their observed pixels, in the same
/// order.
#[derive(Clone, Copy, Debug)]
pub struct Correspondences<'a> {
    /// Artefact-frame coordinates, mm.
    pub points_mm: &'a [[f64; 3]],
    /// Observed pixel positions (OpenCV convention), px.
    pub pixels: &'a [[f64; 2]],
}

impl<'a> Correspondences<'a> {
    /// Pair up points and pixels (lengths are checked by the estimators).
    pub fn new(points_mm: &'a [[f64; 3]], pixels: &'a [[f64; 2]]) -> Self {
        Correspondences { points_mm, pixels }
    }
    /// Number of correspondences.
    pub fn len(&self) -> usize {
        self.points_mm.len()
    }
    /// True when there are none.
    pub fn is_empty(&self) -> bool {
        self.points_mm.is_empty()
    }
}

/// The autocollimation measurement that constrains the tilt.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MirrorConstraint {
    /// Calibrated mirror normal in the artefact frame (unit; normalised on use).
    pub normal_artefact: Vec3,
    /// Measured mirror normal in the camera frame (unit; normalised on use). Must face the
    /// camera (`z < 0`).
    pub normal_camera: Vec3,
    /// Standard uncertainty of each of the two tilts of the measured normal, rad.
    pub sigma_tilt_rad: f64,
}

/// Settings shared by the estimators.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ResectOptions {
    /// Standard uncertainty of each pixel coordinate, px (weights and covariance).
    pub sigma_px: f64,
    /// Largest acceptable RMS reprojection error, px; a worse fit is an error.
    pub max_rms_px: f64,
    /// Huber threshold in units of `sigma` (per point), or `None` for least squares.
    pub huber_sigmas: Option<f64>,
    /// Levenberg–Marquardt settings (the loss field is set from `huber_sigmas`).
    pub lm: LmOptions,
}

impl ResectOptions {
    /// Options for a given pixel noise: RMS limit `max(1 px, 10 σ)`, least squares.
    pub fn with_sigma(sigma_px: f64) -> Self {
        ResectOptions {
            sigma_px,
            max_rms_px: if 10.0 * sigma_px > 1.0 { 10.0 * sigma_px } else { 1.0 },
            huber_sigmas: None,
            lm: LmOptions::default(),
        }
    }
}

/// Which estimator produced a [`Resection`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Mode {
    /// Unconstrained 6-DOF.
    SixDof,
    /// Tilt fixed by the autocollimator; `φ, t` fitted (the paper's method).
    FourDof,
    /// 6-DOF with a weighted prior on the mirror normal.
    Soft,
}

/// A successful resection.
#[derive(Clone, Copy, Debug)]
pub struct Resection {
    /// The estimated pose (artefact → camera).
    pub pose: Pose,
    /// The estimator.
    pub mode: Mode,
    /// RMS reprojection error over all coordinates, px: `√(Σ r² / 2N)`.
    pub rms_px: f64,
    /// `χ² = Σ (r / σ)²` (including the prior residuals in soft mode).
    pub chi2: f64,
    /// Degrees of freedom of `χ²` (residuals minus parameters).
    pub dof: usize,
    /// Accepted LM iterations.
    pub iterations: u32,
    /// Why the solver stopped (always a convergence test here).
    pub termination: Termination,
    /// 6-DOF planar only: cost of the other local minimum of the planar ambiguity divided by the
    /// cost of the chosen one. Close to 1 means the image hardly tells the two apart. `None`
    /// when there is no distinct second minimum (non-planar set, both starts converged to the
    /// same pose, or the other start failed) and in the constrained modes.
    pub ambiguity_ratio: Option<f64>,
    /// Pose covariance in both reporting frames.
    pub covariance: PoseCovariance,
}

/// Why a resection failed.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum ResectError {
    /// An input number (point, pixel, intrinsic, normal, sigma) is NaN or infinite.
    NonFinite,
    /// `points_mm` and `pixels` differ in length.
    LengthMismatch {
        /// Number of points.
        points: usize,
        /// Number of pixels.
        pixels: usize,
    },
    /// Fewer correspondences than the estimator needs.
    TooFewPoints {
        /// Minimum for this estimator and point set.
        needed: usize,
        /// Given.
        got: usize,
    },
    /// The points (nearly) coincide.
    CoincidentPoints,
    /// The points lie on one line: rotation about it is unobservable.
    CollinearPoints,
    /// The pixels are degenerate (coincident, or no homography / pose explains them).
    DegenerateImage,
    /// The geometry leaves a combination of parameters unobservable (singular normal equations).
    DegenerateGeometry,
    /// A focal length is not positive.
    InvalidIntrinsics,
    /// A pixel could not be undistorted (outside the valid region of the distortion model).
    UndistortFailed,
    /// `sigma_px`, `sigma_tilt_rad` or `max_rms_px` is not a valid positive number.
    InvalidSigma,
    /// A mirror normal has zero length.
    ZeroNormal,
    /// The measured mirror normal faces away from the camera (`n_z >= 0`): no autocollimation
    /// return is possible.
    MirrorFacesAway,
    /// The solution puts points on or behind the camera.
    PointBehindCamera,
    /// The solver did not converge.
    NotConverged {
        /// Why it stopped.
        termination: Termination,
    },
    /// The fit converged but does not explain the pixels.
    BadFit {
        /// Achieved RMS reprojection error, px.
        rms_px: f64,
        /// Allowed, px.
        max_rms_px: f64,
    },
}

impl core::fmt::Display for ResectError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        use ResectError::*;
        match self {
            NonFinite => write!(f, "an input value is NaN or infinite"),
            LengthMismatch { points, pixels } => write!(f, "{points} points but {pixels} pixels"),
            TooFewPoints { needed, got } => {
                write!(f, "too few points: {got} given, {needed} needed")
            }
            CoincidentPoints => write!(f, "the artefact points coincide"),
            CollinearPoints => write!(f, "the artefact points are collinear"),
            DegenerateImage => write!(f, "the pixels are degenerate (no pose explains them)"),
            DegenerateGeometry => write!(f, "degenerate geometry: the pose is not observable"),
            InvalidIntrinsics => write!(f, "invalid camera intrinsics (focal length must be > 0)"),
            UndistortFailed => write!(f, "a pixel lies outside the valid region of the distortion model"),
            InvalidSigma => write!(f, "sigma and rms limits must be finite and positive"),
            ZeroNormal => write!(f, "a mirror normal has zero length"),
            MirrorFacesAway => write!(f, "the measured mirror normal faces away from the camera"),
            PointBehindCamera => write!(f, "the solution puts points behind the camera"),
            NotConverged { termination } => write!(f, "the fit did not converge ({termination:?})"),
            BadFit { rms_px, max_rms_px } => {
                write!(f, "bad fit: rms {rms_px:.4} px exceeds the limit {max_rms_px:.4} px")
            }
        }
    }
}

/// The prior of the soft estimator: `r = (b1·(R m_a), b2·(R m_a)) / σ`.
#[derive(Clone, Copy, Debug)]
struct Prior {
    m_a: Vec3,
    b1: Vec3,
    b2: Vec3,
    inv_sigma: f64,
}

/// 6-DOF reprojection problem (optionally with the normal prior). State: the pose; step
/// `(dt, δ)` applied as `t + dt`, `exp([δ]×) R`.
struct SixDof<'a> {
    cam: &'a Intrinsics,
    c: Correspondences<'a>,
    inv_sigma: f64,
    prior: Option<Prior>,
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
            for (p, q) in points[..n].iter().zip(&pixels[..n]) {
                let uv = self
                    .cam
                    .project(&pose.transform(&Vec3::new(p[0], p[1], p[2])))
                    .map_err(|_| InvalidState)?;
                acc.push_residual(&(Vector2::new(uv.x - q[0], uv.y - q[1]) * w));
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

/// Call `f` with the camera, or (where [`sums::SPECIALISE`]) with a copy in which the compiler
/// sees that there is no tangential distortion (the same numbers), so that the loops in `f` are
/// compiled without the per-point test of the distortion model.
#[inline(always)]
fn with_camera_model<T>(cam: &Intrinsics, mut f: impl FnMut(&Intrinsics) -> T) -> T {
    if sums::SPECIALISE && cam.p1 == 0.0 && cam.p2 == 0.0 {
        f(&Intrinsics {
            p1: 0.0,
            p2: 0.0,
            ..*cam
        })
    } else {
        f(cam)
    }
}

/// Add the normal equations of all pixel blocks to `acc` (Jacobian whitened by `blocks`' `w`).
#[inline(always)]
fn pixel_sums<B: Blocks<N>, const N: usize>(
    blocks: &B,
    c: &Correspondences<'_>,
    acc: &mut Accumulator<N>,
    w: f64,
) -> Result<(), InvalidState> {
    let loss = acc.loss();
    match loss {
        Loss::Squared => sums::sum_blocks::<B, N, false>(blocks, c.points_mm, c.pixels, loss)
            .ok_or(InvalidState)?
            .add_to(acc, w, false),
        _ => sums::sum_blocks::<B, N, true>(blocks, c.points_mm, c.pixels, loss)
            .ok_or(InvalidState)?
            .add_to(acc, w, true),
    }
    Ok(())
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

/// 4-DOF problem: state `(φ, t)`, `R = R0 · Rot(m_a, φ)`; parameter order `tx, ty, tz, φ`.
struct FourDof<'a> {
    cam: &'a Intrinsics,
    c: Correspondences<'a>,
    inv_sigma: f64,
    r0: Mat3,
    m_a: Vec3,
    n_c: Vec3,
}

impl FourDof<'_> {
    fn pose(&self, s: &(f64, Vec3)) -> Pose {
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

/// `a × w` for a constant `a` and lanes `w`.
#[inline(always)]
fn cross_lanes<L: Lanes>(a: &Vec3, w: &[L; 3]) -> [L; 3] {
    let s = L::splat;
    [
        s(a.y) * w[2] - s(a.z) * w[1],
        s(a.z) * w[0] - s(a.x) * w[2],
        s(a.x) * w[1] - s(a.y) * w[0],
    ]
}

/// `g · c` for the columns `g` of `∂(u, v)/∂X_c`: the derivative of `[u, v]` along `c`.
#[inline(always)]
fn along<L: Lanes>(g: &[[L; 2]; 3], c: &[L; 3]) -> [L; 2] {
    [
        g[0][0] * c[0] + g[1][0] * c[1] + g[2][0] * c[2],
        g[0][1] * c[0] + g[1][1] * c[1] + g[2][1] * c[2],
    ]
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
            for (p, q) in points[..len].iter().zip(&pixels[..len]) {
                let uv = self
                    .cam
                    .project(&pose.transform(&Vec3::new(p[0], p[1], p[2])))
                    .map_err(|_| InvalidState)?;
                acc.push_residual(&(Vector2::new(uv.x - q[0], uv.y - q[1]) * w));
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

/// Step size for the LM step test: translation relative to the distance, rotation in rad.
fn relative_step(t_mm: &Vec3, dt_max_mm: f64, drot_max_rad: f64) -> f64 {
    let rel_t = dt_max_mm / (1.0 + norm3(t_mm));
    if rel_t > drot_max_rad { rel_t } else { drot_max_rad }
}

fn lm_options(opts: &ResectOptions) -> LmOptions {
    let mut lm = opts.lm;
    lm.loss = match opts.huber_sigmas {
        Some(d) => Loss::Huber { delta: d },
        None => Loss::Squared,
    };
    lm
}

fn validate_common(cam: &Intrinsics, c: &Correspondences<'_>, opts: &ResectOptions) -> Result<(), ResectError> {
    if c.points_mm.len() != c.pixels.len() {
        return Err(ResectError::LengthMismatch {
            points: c.points_mm.len(),
            pixels: c.pixels.len(),
        });
    }
    if !all_finite(&cam.to_array()) {
        return Err(ResectError::NonFinite);
    }
    if cam.validate().is_err() {
        return Err(ResectError::InvalidIntrinsics);
    }
    // Branch-free over all coordinates (vectorisable), unlike a short-circuiting search.
    let finite = |xs: &[f64]| xs.iter().fold(true, |ok, x| ok & x.is_finite());
    if !(finite(c.points_mm.as_flattened()) && finite(c.pixels.as_flattened())) {
        return Err(ResectError::NonFinite);
    }
    let pos = |x: f64| x.is_finite() && x > 0.0;
    if !pos(opts.sigma_px) || !pos(opts.max_rms_px) {
        return Err(ResectError::InvalidSigma);
    }
    if let Some(h) = opts.huber_sigmas
        && !pos(h)
    {
        return Err(ResectError::InvalidSigma);
    }
    Ok(())
}

/// Normalised constraint: unit normals, faces-camera check, tangent basis, `R0`.
struct Constraint {
    m_a: Vec3,
    n_c: Vec3,
    b1: Vec3,
    b2: Vec3,
    r0: Mat3,
    sigma: f64,
}

fn prepare_constraint(k: &MirrorConstraint) -> Result<Constraint, ResectError> {
    if !(all_finite(k.normal_artefact.as_slice())
        && all_finite(k.normal_camera.as_slice())
        && k.sigma_tilt_rad.is_finite())
    {
        return Err(ResectError::NonFinite);
    }
    if !(k.sigma_tilt_rad >= 0.0) {
        return Err(ResectError::InvalidSigma);
    }
    let na = norm3(&k.normal_artefact);
    let nc = norm3(&k.normal_camera);
    if na == 0.0 || nc == 0.0 {
        return Err(ResectError::ZeroNormal);
    }
    let m_a = k.normal_artefact / na;
    let n_c = k.normal_camera / nc;
    if !(n_c.z < 0.0) {
        return Err(ResectError::MirrorFacesAway);
    }
    let r0 = rotation_between(&m_a, &n_c).ok_or(ResectError::ZeroNormal)?;
    let (b1, b2) = tangent_basis(&n_c);
    Ok(Constraint {
        m_a,
        n_c,
        b1,
        b2,
        r0,
        sigma: k.sigma_tilt_rad,
    })
}

/// Accept or reject a finished solve. The fit statistics come from the solver's normal
/// equations at the final state (every point was in front of the camera there, or the
/// evaluation would have failed): `chi2` is their plain sum of squared whitened residuals,
/// including `prior_chi2`, the prior's share, which the RMS leaves out.
fn check_fit<S, const N: usize>(
    rep: &lm::Report<S, N>,
    pose: &Pose,
    n_points: usize,
    prior_chi2: f64,
    opts: &ResectOptions,
) -> Result<(f64, f64, Accumulator<N>), ResectError> {
    let termination = rep.termination;
    if !termination.converged() {
        return Err(ResectError::NotConverged { termination });
    }
    let normal = match rep.normal {
        Some(n) if pose.is_finite() => n,
        _ => {
            return Err(ResectError::NotConverged {
                termination: Termination::NonFinite,
            });
        }
    };
    let chi2 = normal.sum_squares();
    let pixels_chi2 = chi2 - prior_chi2;
    let pixels_chi2 = if pixels_chi2 > 0.0 { pixels_chi2 } else { 0.0 };
    let rms = sqrt(pixels_chi2 / (2 * n_points) as f64) * opts.sigma_px;
    if !(rms <= opts.max_rms_px) {
        return Err(ResectError::BadFit {
            rms_px: rms,
            max_rms_px: opts.max_rms_px,
        });
    }
    Ok((rms, chi2, normal))
}

fn invert_spd<const N: usize>(m: &SMatrix<f64, N, N>) -> Result<SMatrix<f64, N, N>, ResectError> {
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

/// Refine a 6-DOF pose (or soft, with `prior`) from `start` and package the result.
fn finish_6dof(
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
    let mut dof = 2 * c.len() - 6;
    let mut prior_chi2 = 0.0;
    if let Some(pr) = &prior {
        let v = rep.state.r * pr.m_a;
        let r = Vector2::new(pr.b1.dot(&v), pr.b2.dot(&v)) * pr.inv_sigma;
        prior_chi2 = r.norm_squared();
        dof += 2;
    }
    let (rms, chi2, normal) = check_fit(&rep, &rep.state, c.len(), prior_chi2, opts)?;
    // The solver's normal equations are those at the final state.
    let cov = invert_spd(normal.jtj())?;
    Ok(Resection {
        pose: rep.state,
        mode: if prior.is_some() { Mode::Soft } else { Mode::SixDof },
        rms_px: rms,
        chi2,
        dof,
        iterations: rep.iterations,
        termination: rep.termination,
        ambiguity_ratio: None,
        covariance: PoseCovariance::from_frame_a(cov, &rep.state),
    })
}

/// Classic 6-DOF space resection (no autocollimation). Needs 4 points on a plane or 6 in space.
pub fn resect_6dof(cam: &Intrinsics, c: &Correspondences<'_>, opts: &ResectOptions) -> Result<Resection, ResectError> {
    validate_common(cam, c, opts)?;
    if c.len() < 4 {
        return Err(ResectError::TooFewPoints {
            needed: 4,
            got: c.len(),
        });
    }
    match init::analyse(c)? {
        init::Shape::Collinear => Err(ResectError::CollinearPoints),
        init::Shape::General => {
            if c.len() < 6 {
                return Err(ResectError::TooFewPoints {
                    needed: 6,
                    got: c.len(),
                });
            }
            let start = init::dlt_pose(cam, c)?;
            finish_6dof(cam, *c, start, opts, None)
        }
        init::Shape::Planar { centroid, basis } => {
            let starts = init::planar_candidates(cam, c, &centroid, &basis)?;
            let a = finish_6dof(cam, *c, starts[0], opts, None);
            let b = finish_6dof(cam, *c, starts[1], opts, None);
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
                }
            }
            Ok(best)
        }
    }
}

/// Refine a 6-DOF pose from a given start (no initialisation; for tracking and benchmarks).
pub fn refine_6dof(
    cam: &Intrinsics,
    c: &Correspondences<'_>,
    start: &Pose,
    opts: &ResectOptions,
) -> Result<Resection, ResectError> {
    validate_common(cam, c, opts)?;
    if c.len() < 4 {
        return Err(ResectError::TooFewPoints {
            needed: 4,
            got: c.len(),
        });
    }
    if !start.is_finite() {
        return Err(ResectError::NonFinite);
    }
    finish_6dof(cam, *c, *start, opts, None)
}

fn finish_4dof(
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
    let (rms, chi2, normal) = check_fit(&rep, &pose, c.len(), 0.0, opts)?;
    // Normal equations of the 4-DOF fit and the cross term with the two tilt directions
    // (δ = b1 ε1 + b2 ε2), both whitened and least squares, in one pass.
    let w = 1.0 / opts.sigma_px;
    // Least squares: the solver's JᵀJ at the final pose is the one. A robust fit's is weighted;
    // the covariance uses the unweighted one.
    let least_squares = lmo.loss == Loss::Squared;
    let tilt = TiltBlocks {
        cam,
        pose: &pose,
        axes: [k.n_c, k.b1, k.b2],
    };
    let sums = if least_squares {
        sums::sum_split::<_, 4, 2, false>(&tilt, c.points_mm, w).map(|(x, _)| (x, *normal.jtj()))
    } else {
        sums::sum_split::<_, 4, 2, true>(&tilt, c.points_mm, w)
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
    Ok(Resection {
        pose,
        mode: Mode::FourDof,
        rms_px: rms,
        chi2,
        dof: 2 * c.len() - 4,
        iterations: rep.iterations,
        termination: rep.termination,
        ambiguity_ratio: None,
        covariance: PoseCovariance::from_frame_a(cov, &pose),
    })
}

fn validate_constrained(
    cam: &Intrinsics,
    c: &Correspondences<'_>,
    k: &MirrorConstraint,
    opts: &ResectOptions,
) -> Result<Constraint, ResectError> {
    validate_common(cam, c, opts)?;
    let kk = prepare_constraint(k)?;
    if c.len() < 3 {
        return Err(ResectError::TooFewPoints {
            needed: 3,
            got: c.len(),
        });
    }
    Ok(kk)
}

/// The 4-DOF resection of ACVISION: the tilt comes from the measured mirror normal, `φ` and
/// `t` from the pixels. Needs 3 points.
pub fn resect_4dof(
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
    finish_4dof(cam, *c, &kk, start, opts)
}

/// The `φ` of the constrained pose closest to `start`: `R0ᵀ R_start` is projected on rotations
/// about `m_a`.
fn phi_from_pose(k: &Constraint, start: &Pose) -> f64 {
    let q = k.r0.transpose() * start.r;
    // For Rot(m, φ): the component of the rotation about m. Use a vector ⊥ m and see where it goes.
    let (p1, p2) = tangent_basis(&k.m_a);
    let img = q * p1;
    crate::math::atan2(img.dot(&p2), img.dot(&p1))
}

/// Refine a 4-DOF pose from a start (its tilt is replaced by the constraint's).
pub fn refine_4dof(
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
    finish_4dof(cam, *c, &kk, (phi_from_pose(&kk, start), start.t_mm), opts)
}

/// 6-DOF resection with a prior on the mirror normal weighted by `sigma_tilt_rad`. With
/// `sigma_tilt_rad == 0` the prior is a hard constraint and the 4-DOF estimator is used.
pub fn resect_soft(
    cam: &Intrinsics,
    c: &Correspondences<'_>,
    k: &MirrorConstraint,
    opts: &ResectOptions,
) -> Result<Resection, ResectError> {
    let kk = validate_constrained(cam, c, k, opts)?;
    let start = init::fourdof_start(cam, c, &kk.r0, &kk.m_a)?;
    let hard = finish_4dof(cam, *c, &kk, start, opts)?;
    if kk.sigma == 0.0 {
        return Ok(Resection {
            mode: Mode::Soft,
            ..hard
        });
    }
    let prior = Prior {
        m_a: kk.m_a,
        b1: kk.b1,
        b2: kk.b2,
        inv_sigma: 1.0 / kk.sigma,
    };
    finish_6dof(cam, *c, hard.pose, opts, Some(prior))
}

/// Refine a soft-constrained pose from a start.
pub fn refine_soft(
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
        let r = finish_4dof(cam, *c, &kk, (phi_from_pose(&kk, start), start.t_mm), opts)?;
        return Ok(Resection { mode: Mode::Soft, ..r });
    }
    let prior = Prior {
        m_a: kk.m_a,
        b1: kk.b1,
        b2: kk.b2,
        inv_sigma: 1.0 / kk.sigma,
    };
    finish_6dof(cam, *c, *start, opts, Some(prior))
}

/// Rotation taking `m_a` to `n_c` composed with a roll `φ` about `m_a` — the constrained
/// rotation of the 4-DOF model, exposed for simulations and tests.
pub fn constrained_rotation(m_a: &Vec3, n_c: &Vec3, phi_rad: f64) -> Option<Mat3> {
    let r0 = rotation_between(m_a, n_c)?;
    Some(r0 * exp_so3(&(m_a / norm3(m_a) * phi_rad)))
}

#[cfg(test)]
mod tests {
    extern crate std;

    use super::*;
    use crate::rotation::from_euler_xyz;
    use std::vec::Vec;

    fn setup(n: usize) -> (Intrinsics, Vec<[f64; 3]>, Vec<[f64; 2]>, Pose) {
        let cam = Intrinsics {
            k1: -0.08,
            k2: 0.02,
            ..Intrinsics::pinhole(14492.75, 1223.5, 1023.5)
        };
        let pose = Pose {
            r: from_euler_xyz(0.01, -0.02, 0.4),
            t_mm: Vec3::new(3.0, -4.0, 5000.0),
        };
        let points: Vec<[f64; 3]> = (0..n)
            .map(|i| {
                [
                    (i % 9) as f64 * 30.0 - 120.0,
                    (i / 9) as f64 * 30.0 - 90.0,
                    (i % 4) as f64,
                ]
            })
            .collect();
        let pixels = points
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let uv = cam.project(&pose.transform(&Vec3::new(p[0], p[1], p[2]))).unwrap();
                // A few outliers for the robust loss.
                let e = if i % 7 == 3 { 2.0 } else { 0.03 * ((i % 5) as f64 - 2.0) };
                [uv.x + e, uv.y - 0.5 * e]
            })
            .collect();
        (cam, points, pixels, pose)
    }

    /// The reference: every block pushed one by one through `project_point`.
    fn reference<const N: usize>(
        cam: &Intrinsics,
        points: &[[f64; 3]],
        pixels: &[[f64; 2]],
        pose: &Pose,
        w: f64,
        loss: Loss,
        jac: impl Fn(&SMatrix<f64, 2, 6>) -> SMatrix<f64, 2, N>,
    ) -> Accumulator<N> {
        let mut acc = Accumulator::<N>::new(true, loss);
        for (p, q) in points.iter().zip(pixels) {
            let pr = cam.project_point(pose, &Vec3::new(p[0], p[1], p[2])).unwrap();
            let r = (pr.uv - Vector2::new(q[0], q[1])) * w;
            acc.push(&r, &(jac(&pr.d_pose) * w));
        }
        acc
    }

    fn assert_close<const N: usize>(a: &Accumulator<N>, b: &Accumulator<N>) {
        let upper = |m: &SMatrix<f64, N, N>| SMatrix::<f64, N, N>::from_fn(|i, j| m[(i.min(j), i.max(j))]);
        let (ha, hb) = (upper(a.jtj()), upper(b.jtj()));
        assert!((ha - hb).amax() <= 1e-12 * hb.amax(), "{ha} vs {hb}");
        assert!((a.jtr() - b.jtr()).amax() <= 1e-10 * b.jtr().amax().max(1e-300));
        assert!((a.cost() - b.cost()).abs() <= 1e-12 * b.cost());
        assert!((a.sum_squares() - b.sum_squares()).abs() <= 1e-12 * b.sum_squares());
        assert_eq!(a.residual_count(), b.residual_count());
        assert_eq!(a.block_count(), b.block_count());
    }

    /// The paired, chunked sums equal block-by-block accumulation for every point count (odd
    /// and even, partial chunks), with and without the robust loss and tangential distortion.
    #[test]
    fn fused_sums_match_block_by_block_accumulation() {
        for n in 1..40 {
            let (cam0, points, pixels, pose) = setup(n);
            let cam_t = Intrinsics {
                p1: 2e-4,
                p2: -1e-4,
                ..cam0
            };
            for cam in [cam0, cam_t] {
                let c = Correspondences::new(&points, &pixels);
                let w = 1.0 / 0.05;
                for loss in [Loss::Squared, Loss::Huber { delta: 3.0 }] {
                    let six = SixDof {
                        cam: &cam,
                        c,
                        inv_sigma: w,
                        prior: None,
                    };
                    let mut acc = Accumulator::<6>::new(true, loss);
                    six.evaluate(&pose, &mut acc).unwrap();
                    assert_close(&acc, &reference(&cam, &points, &pixels, &pose, w, loss, |d| *d));

                    let n_c = Vec3::new(0.1, -0.2, -1.0).normalize();
                    let m_a = Vec3::new(0.0, 0.0, -1.0);
                    let r0 = rotation_between(&m_a, &n_c).unwrap();
                    let four = FourDof {
                        cam: &cam,
                        c,
                        inv_sigma: w,
                        r0,
                        m_a,
                        n_c,
                    };
                    let s = (0.3, pose.t_mm);
                    let mut acc = Accumulator::<4>::new(true, loss);
                    four.evaluate(&s, &mut acc).unwrap();
                    let jac4 = |d: &SMatrix<f64, 2, 6>| {
                        let rot = d.fixed_view::<2, 3>(0, 3) * n_c;
                        SMatrix::<f64, 2, 4>::from_fn(|r, k| if k < 3 { d[(r, k)] } else { rot[r] })
                    };
                    assert_close(&acc, &reference(&cam, &points, &pixels, &four.pose(&s), w, loss, jac4));
                }
            }
        }
    }

    /// A point behind the camera anywhere in the set (paired or the odd one) refuses the state.
    #[test]
    fn fused_sums_refuse_points_behind_the_camera() {
        for n in [1, 2, 5, 8, 9, 17] {
            for bad in 0..n {
                let (cam, mut points, pixels, pose) = setup(n);
                points[bad][2] = -1e5;
                let c = Correspondences::new(&points, &pixels);
                let six = SixDof {
                    cam: &cam,
                    c,
                    inv_sigma: 1.0,
                    prior: None,
                };
                let mut acc = Accumulator::<6>::new(true, Loss::Squared);
                assert_eq!(six.evaluate(&pose, &mut acc), Err(InvalidState));
            }
        }
    }
}
