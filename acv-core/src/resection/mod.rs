//! Space resection: the pose of the artefact from the pixels of its calibrated points.
//!
//! One entry point, [`resect`], runs one of three estimators (the [`Estimator`], data rather
//! than a choice of function) from a closed-form start or from a given pose ([`Start`]). They
//! share one residual model (reprojection error through the full camera model, whitened by
//! `sigma_px`), one file each:
//!
//! - `six_dof.rs` ([`Estimator::SixDof`]) — classic resection, all six DOF free. Planar
//!   artefacts start from both IPPE solutions of the planar two-fold ambiguity; both are refined
//!   and the worse one's cost is reported as the [`Resection::ambiguity_ratio`]. General point
//!   sets start from the DLT.
//! - `four_dof.rs` ([`Estimator::FourDof`]) — the ACVISION method: the autocollimator measures
//!   the mirror normal `n_c` in the camera frame, the artefact calibration gives it as `m_a` in
//!   the artefact frame, so `R = R0 · Rot(m_a, φ)` with `R0 m_a = n_c`; only `φ` (the roll about
//!   the mirror normal) and `t` are fitted. The linear start of `init.rs` needs no planar
//!   disambiguation — the measured normal has already chosen the solution.
//! - `soft.rs` ([`Estimator::Soft`]) — all six DOF with a prior residual that pulls the predicted
//!   normal `R m_a` towards `n_c`, weighted by the autocollimator's standard uncertainty; it
//!   tends to the 4-DOF solution as that uncertainty goes to zero and to the 6-DOF one as it
//!   grows.
//!
//! Every estimator reports the pose covariance (`covariance.rs`, see also
//! [`crate::uncertainty`]): `(JᵀJ)⁻¹` of the whitened problem, and for the 4-DOF solve also the
//! part of the autocollimator's uncertainty that propagates through the fit, `S Σ_n Sᵀ` with
//! `S = ∂pose/∂n_c` from the implicit-function theorem at the optimum. The measured tilt enters
//! as a [`MirrorConstraint`], built from the autocollimation reading by [`crate::fusion`].
//!
//! Success is never reported for a fit that is not one: the solver must meet a convergence test,
//! every point must stay in front of the camera, and the RMS reprojection error must be within
//! [`ResectOptions::max_rms_px`].
//!
//! The short names of the estimators (`"6dof"`, `"4dof"`, `"soft"`: [`Mode::name`],
//! [`Mode::from_name`]) are the one table every report and command line uses.

mod covariance;
mod four_dof;
mod init;
pub mod linearity;
pub mod robust;
mod six_dof;
mod soft;
mod sums;

use crate::camera::Intrinsics;
use crate::lm::{self, Accumulator, InvalidState, LmOptions, Loss, Termination};
use crate::math::{Mat3, Vec3, all_finite, norm3, sqrt, tangent_basis};
use crate::pose::Pose;
use crate::rotation::rotation_between;
use crate::uncertainty::PoseCovariance;
use sums::Blocks;

pub use four_dof::constrained_rotation;
pub use linearity::{Linearisation, OtherSolution};
pub use robust::{CornerStatus, Rejection, RobustOptions, RobustResection, RobustStorage, Screening, resect_robust};

/// Point correspondences: calibrated artefact points (mm) and their observed pixels, in the same
/// order, optionally with a weight per point.
#[derive(Clone, Copy, Debug)]
pub struct Correspondences<'a> {
    /// Artefact-frame coordinates, mm.
    pub points_mm: &'a [[f64; 3]],
    /// Observed pixel positions (OpenCV convention), px.
    pub pixels: &'a [[f64; 2]],
    /// Per-point weights relative to [`ResectOptions::sigma_px`]: point `i`'s residual is
    /// whitened by `weights[i] / sigma_px`, i.e. its standard uncertainty is
    /// `sigma_px / weights[i]`; a weight of 0 leaves the point out of the fit (it must still be in
    /// front of the camera). `None`: every point has weight 1 (the unweighted loops, whose
    /// results are the same bits as before weights existed). Set by [`robust::resect_robust`]
    /// from the corners' own sigmas and its rejections.
    pub weights: Option<&'a [f64]>,
}

impl<'a> Correspondences<'a> {
    /// Pair up points and pixels (lengths are checked by the estimators), unweighted.
    pub fn new(points_mm: &'a [[f64; 3]], pixels: &'a [[f64; 2]]) -> Self {
        Correspondences {
            points_mm,
            pixels,
            weights: None,
        }
    }
    /// The same correspondences with per-point `weights` (see [`Correspondences::weights`]).
    pub fn with_weights(self, weights: &'a [f64]) -> Self {
        Correspondences {
            weights: Some(weights),
            ..self
        }
    }
    /// Number of correspondences.
    pub fn len(&self) -> usize {
        self.points_mm.len()
    }
    /// True when there are none.
    pub fn is_empty(&self) -> bool {
        self.points_mm.is_empty()
    }
    /// Number of correspondences in the fit: those with a non-zero weight (all without weights).
    /// The point counts the estimators need and the degrees of freedom count these.
    pub fn used(&self) -> usize {
        match self.weights {
            None => self.len(),
            Some(w) => w.iter().take(self.len()).filter(|&&x| x > 0.0).count(),
        }
    }
    /// The relative weight of point `i` (1 without weights).
    pub fn weight(&self, i: usize) -> f64 {
        match self.weights {
            None => 1.0,
            Some(w) => w.get(i).copied().unwrap_or(0.0),
        }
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

/// Which estimator, without its data: what a [`Resection`] reports, what a configuration or a
/// command line chooses (by [`name`](Mode::name)).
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

impl Mode {
    /// The three estimators in report order (6-DOF, 4-DOF, soft).
    pub const ALL: [Mode; 3] = [Mode::SixDof, Mode::FourDof, Mode::Soft];

    /// The short name used in every report, configuration and command line: `"6dof"`,
    /// `"4dof"` or `"soft"`. The one table of these names, so that a parser and a printer
    /// cannot disagree.
    pub const fn name(self) -> &'static str {
        match self {
            Mode::SixDof => "6dof",
            Mode::FourDof => "4dof",
            Mode::Soft => "soft",
        }
    }

    /// The mode of a [`name`](Mode::name) (exact, lower case), `None` for anything else.
    pub fn from_name(name: &str) -> Option<Mode> {
        Mode::ALL.into_iter().find(|m| m.name() == name)
    }

    /// The estimator of this mode with the autocollimation constraint `k` (ignored by
    /// [`Mode::SixDof`]): lets a caller that runs several modes on one reading build each.
    pub const fn estimator(self, k: MirrorConstraint) -> Estimator {
        match self {
            Mode::SixDof => Estimator::SixDof,
            Mode::FourDof => Estimator::FourDof(k),
            Mode::Soft => Estimator::Soft(k),
        }
    }
}

impl core::fmt::Display for Mode {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.name())
    }
}

/// The estimator [`resect`] runs, with the data it needs: the mode as a value, so that callers
/// choose it by configuration instead of by calling one of several functions.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Estimator {
    /// Classic 6-DOF resection (no autocollimation). Needs 4 points on a plane or 6 in space.
    SixDof,
    /// The 4-DOF resection of ACVISION: the tilt comes from the measured mirror normal, `φ` and
    /// `t` from the pixels. Needs 3 points.
    FourDof(MirrorConstraint),
    /// 6-DOF resection with a prior on the mirror normal weighted by `sigma_tilt_rad`. With
    /// `sigma_tilt_rad == 0` the prior is a hard constraint and the 4-DOF estimator is used
    /// (the result still says [`Mode::Soft`]).
    Soft(MirrorConstraint),
}

impl Estimator {
    /// The mode (what the [`Resection`] will report).
    pub const fn mode(&self) -> Mode {
        match self {
            Estimator::SixDof => Mode::SixDof,
            Estimator::FourDof(_) => Mode::FourDof,
            Estimator::Soft(_) => Mode::Soft,
        }
    }
}

/// Where the iteration of [`resect`] starts.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Start {
    /// From the closed-form starts (`init.rs`: IPPE or DLT for 6-DOF, the linear 4-DOF start for
    /// the constrained estimators): a measurement from scratch.
    ClosedForm,
    /// From a given pose, no initialisation (tracking, benchmarks, Monte Carlo from the nominal
    /// pose). The constrained estimators replace its tilt by the constraint's.
    From(Pose),
}

/// Resect: the pose of the artefact from `c` through `camera`, by `estimator` from `start`.
///
/// The one entry point of the estimators; the inputs are validated (lengths, finiteness,
/// sigmas, the constraint's normals, point count for the estimator and point set) and every
/// failure is a [`ResectError`].
pub fn resect(
    camera: &Intrinsics,
    c: &Correspondences<'_>,
    estimator: Estimator,
    start: Start,
    opts: &ResectOptions,
) -> Result<Resection, ResectError> {
    match (estimator, start) {
        (Estimator::SixDof, Start::ClosedForm) => six_dof::resect(camera, c, opts),
        (Estimator::SixDof, Start::From(p)) => six_dof::refine(camera, c, &p, opts),
        (Estimator::FourDof(k), Start::ClosedForm) => four_dof::resect(camera, c, &k, opts),
        (Estimator::FourDof(k), Start::From(p)) => four_dof::refine(camera, c, &k, &p, opts),
        (Estimator::Soft(k), Start::ClosedForm) => soft::resect(camera, c, &k, opts),
        (Estimator::Soft(k), Start::From(p)) => soft::refine(camera, c, &k, &p, opts),
    }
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
    /// Pose covariance in both reporting frames: the first-order one when
    /// [`Linearisation::valid`], else the one that covers what the linearisation misses (the
    /// grown axes of a curved cost, the mixture with the other planar minimum; see
    /// [`linearity`]).
    pub covariance: PoseCovariance,
    /// The linearisation test: whether the first-order covariance is honest, and if not why.
    pub linearisation: Linearisation,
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
    /// The robust screening ([`resect_robust`]) left fewer corners than it must keep: `good`
    /// corners pass its test, `needed` are required (see [`RobustOptions::min_used_fraction`]).
    TooFewGoodCorners {
        /// Corners that pass the test (or, before any fit, that the caller did not exclude).
        good: usize,
        /// Corners required.
        needed: usize,
    },
    /// The caller's storage for the screening holds fewer entries than there are
    /// correspondences.
    StorageTooSmall {
        /// Entries needed.
        needed: usize,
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
            TooFewGoodCorners { good, needed } => {
                write!(f, "too few good corners: {good} pass the outlier test, {needed} needed")
            }
            StorageTooSmall { needed } => write!(f, "the screening storage must hold {needed} entries"),
            BadFit { rms_px, max_rms_px } => {
                write!(f, "bad fit: rms {rms_px:.4} px exceeds the limit {max_rms_px:.4} px")
            }
        }
    }
}

impl core::error::Error for ResectError {}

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
        Loss::Squared => sums::sum_blocks::<B, N, false>(blocks, c.points_mm, c.pixels, c.weights, loss)
            .ok_or(InvalidState)?
            .add_to(acc, w, false),
        _ => sums::sum_blocks::<B, N, true>(blocks, c.points_mm, c.pixels, c.weights, loss)
            .ok_or(InvalidState)?
            .add_to(acc, w, true),
    }
    Ok(())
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
    if let Some(w) = c.weights {
        if w.len() != c.len() {
            return Err(ResectError::LengthMismatch {
                points: c.len(),
                pixels: w.len(),
            });
        }
        if !w.iter().all(|x| x.is_finite() && *x >= 0.0) {
            return Err(ResectError::InvalidSigma);
        }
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
/// including `prior_chi2`, the prior's share, which the RMS leaves out. `n_points` counts the
/// points in the fit ([`Correspondences::used`]); the RMS is that of their weighted residuals.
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

fn validate_constrained(
    cam: &Intrinsics,
    c: &Correspondences<'_>,
    k: &MirrorConstraint,
    opts: &ResectOptions,
) -> Result<Constraint, ResectError> {
    validate_common(cam, c, opts)?;
    let kk = prepare_constraint(k)?;
    if c.used() < 3 {
        return Err(ResectError::TooFewPoints {
            needed: 3,
            got: c.used(),
        });
    }
    Ok(kk)
}

#[cfg(test)]
mod tests {
    extern crate std;

    use super::four_dof::FourDof;
    use super::six_dof::SixDof;
    use super::*;
    use crate::lm::Problem;
    use crate::rotation::from_euler_xyz;
    use nalgebra::{SMatrix, Vector2};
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
