//! Is the first-order covariance honest? The linearisation test of every resection.
//!
//! The covariance `(JᵀJ)⁻¹` describes the uncertainty only while the cost is quadratic over the
//! region it claims. In weak geometry (a planar board far away, or large pixel noise) it is not:
//! the tilt is then carried by the foreshortening, which is quadratic in the tilt, so the cost
//! has two nearly equal minima (the planar two-fold ambiguity), the truth lies between them, and
//! the curvature at either minimum grows with its distance from the truth — the reported U
//! *shrinks* as the error grows (measured: k = 2 coverage of the tilts 0.64–0.67, errors of
//! 7 sigma, at 50 m and at 5 px).
//!
//! Two tests, both on the cost itself (no extra fit):
//!
//! - **Curvature** ([`probe`]): the cost is evaluated at `±K σ` along each principal axis of the
//!   covariance (Jacobi-scaled), minimised over the other axes there (the profile: it follows a
//!   curved valley, which the straight line leaves), where the quadratic model predicts
//!   `Δχ² = K²`. Where it is
//!   flatter, the step is doubled (at most [`MAX_DOUBLINGS`] times) until the cost has risen by
//!   `K²`, and the axis gets the secant standard uncertainty `s / √Δχ²(s)` of the widest step
//!   tried (the σ of the parabola through the origin and that point; equal to σ for a quadratic
//!   cost). The fit is flagged when an axis's σ grows by more than [`MAX_SIGMA_GROWTH`]; the
//!   covariance is then re-assembled from the grown axes. A cost steeper than quadratic is never
//!   used to shrink U.
//! - **Ambiguity** (6-DOF, planar points): both minima of the planar ambiguity are refined; when
//!   the other's `Δχ²` over the chosen one is below [`AMBIGUITY_DELTA_CHI2`] the data do not
//!   exclude it, and the covariance reported is the second moment *about the reported pose* of
//!   the equal-weight mixture of the two solutions, `½ (Σ₁ + Σ₂ + Δ Δᵀ)`, `Δ` the difference of
//!   the two poses (in each frame exactly, not through the first-order frame map), so that
//!   `U = 2 u` reaches beyond the other solution (by the factor `2/√2`) in every DOF.
//!
//! Everything is fixed-size (no allocation); the probe costs `2N` profile minimisations (a few
//! Gauss–Newton iterations each, `N` = 6 or 4 parameters), more only along an axis that is
//! flatter than quadratic.

use nalgebra::{SMatrix, SVector};

use crate::lm::{Accumulator, Loss, Problem};
use crate::math::sqrt;
use crate::pose::Pose;
use crate::rotation::{exp_so3, log_so3};
use crate::uncertainty::{Cov6, PoseCovariance};

/// The coverage factor the probe steps are taken at: that of every reported U (`k = 2`).
pub const PROBE_K: f64 = 2.0;

/// The largest factor by which the curvature probe may grow an axis's standard uncertainty
/// before the linearisation is called invalid: 1.25, i.e. the quadratic model understates the
/// k = 2 interval along some axis by more than 25 %. (On the paper's scenario, 5 m and 0.05 px,
/// the largest growth measured over 400 seeded boards is far below it; see
/// `acv-core/tests/linearisation.rs`.)
pub const MAX_SIGMA_GROWTH: f64 = 1.25;

/// How often the probe step may be doubled along a flat axis (up to `2⁶ K σ`): beyond that the
/// axis is treated as unbounded within the probe and gets the secant σ of the last step.
pub const MAX_DOUBLINGS: u32 = 6;

/// Below this `Δχ²` (the other planar minimum's χ² minus the chosen one's) the other solution is
/// not excluded by the data: 25, a likelihood ratio of `e^12.5` — the "5 sigma" of a one-dof
/// likelihood-ratio test. Above it the other minimum is noted but does not enter U.
pub const AMBIGUITY_DELTA_CHI2: f64 = 25.0;

/// The second minimum of the planar ambiguity.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OtherSolution {
    /// Its pose.
    pub pose: Pose,
    /// Its χ² (the reported fit's is [`super::Resection::chi2`]).
    pub chi2: f64,
    /// Its own (linear, curvature-checked) covariance.
    pub covariance: PoseCovariance,
}

/// Whether the first-order covariance describes a resection's uncertainty, and what was done
/// when it does not.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Linearisation {
    /// The curvature probe grew an axis's σ beyond [`MAX_SIGMA_GROWTH`].
    pub curved: bool,
    /// A second planar minimum is not excluded by the data (`Δχ²` below
    /// [`AMBIGUITY_DELTA_CHI2`]); its pose is in [`Linearisation::other`].
    pub ambiguous: bool,
    /// The largest growth factor of an axis's σ found by the probe (1 for a quadratic cost;
    /// `NaN` when not probed: a robust-loss fit, whose result is never reported).
    pub sigma_growth: f64,
    /// The smallest `Δχ²(±K σ) / K²` over the probe's first steps (1 for a quadratic cost).
    pub curvature_ratio: f64,
    /// The other planar minimum's `Δχ²` over the chosen one (6-DOF planar with a distinct second
    /// minimum).
    pub delta_chi2: Option<f64>,
    /// The other planar minimum when [`Linearisation::ambiguous`].
    pub other: Option<OtherSolution>,
    /// The first-order covariance at the reported pose in frame A, `(JᵀJ)⁻¹` (plus the
    /// autocollimation part in 4-DOF): what [`super::Resection::covariance`] would be without
    /// this test.
    pub local_frame_a: Cov6,
}

impl Linearisation {
    /// True when the first-order covariance is the reported one (neither flag).
    pub const fn valid(&self) -> bool {
        !(self.curved || self.ambiguous)
    }

    /// Not probed (robust loss): valid, with the local covariance.
    pub(super) fn unprobed(local_frame_a: Cov6) -> Self {
        Linearisation {
            curved: false,
            ambiguous: false,
            sigma_growth: f64::NAN,
            curvature_ratio: f64::NAN,
            delta_chi2: None,
            other: None,
            local_frame_a,
        }
    }
}

/// The result of [`probe`]: the growth and ratio statistics and the (possibly grown) covariance.
pub(super) struct Probe<const N: usize> {
    pub(super) growth: f64,
    pub(super) ratio: f64,
    pub(super) curved: bool,
    pub(super) cov: SMatrix<f64, N, N>,
}

/// Eigenvalues and eigenvectors (columns) of a symmetric matrix by cyclic Jacobi rotations
/// (any fixed size, no allocation; converges quadratically, a 6×6 in a few sweeps). `None` for a
/// non-finite matrix or no convergence in 50 sweeps.
fn jacobi_eigen<const N: usize>(mut a: SMatrix<f64, N, N>) -> Option<(SVector<f64, N>, SMatrix<f64, N, N>)> {
    if !a.iter().all(|x| x.is_finite()) {
        return None;
    }
    let mut v = SMatrix::<f64, N, N>::identity();
    let scale = a.amax();
    for _ in 0..50 {
        let mut off = 0.0;
        for p in 0..N {
            for q in p + 1..N {
                off += a[(p, q)] * a[(p, q)];
            }
        }
        if !(sqrt(off) > 1e-15 * scale) {
            return Some((SVector::<f64, N>::from_fn(|i, _| a[(i, i)]), v));
        }
        for p in 0..N {
            for q in p + 1..N {
                let apq = a[(p, q)];
                if apq == 0.0 {
                    continue;
                }
                let theta = (a[(q, q)] - a[(p, p)]) / (2.0 * apq);
                let t = {
                    let t = 1.0 / (crate::math::abs(theta) + sqrt(theta * theta + 1.0));
                    if theta < 0.0 { -t } else { t }
                };
                let c = 1.0 / sqrt(t * t + 1.0);
                let sn = t * c;
                for k in 0..N {
                    let (akp, akq) = (a[(k, p)], a[(k, q)]);
                    a[(k, p)] = c * akp - sn * akq;
                    a[(k, q)] = sn * akp + c * akq;
                }
                for k in 0..N {
                    let (apk, aqk) = (a[(p, k)], a[(q, k)]);
                    a[(p, k)] = c * apk - sn * aqk;
                    a[(q, k)] = sn * apk + c * aqk;
                }
                for k in 0..N {
                    let (vkp, vkq) = (v[(k, p)], v[(k, q)]);
                    v[(k, p)] = c * vkp - sn * vkq;
                    v[(k, q)] = sn * vkp + c * vkq;
                }
            }
        }
    }
    None
}

/// Gauss–Newton iterations of the profile minimisation at one probe step, and the step (σ units)
/// below which it has converged. The profile only ever lowers `Δχ²` from the straight-line value
/// (its first evaluation), so a non-converged profile errs towards a smaller U growth, never a
/// larger one than the data support.
const PROFILE_ITERATIONS: usize = 6;
const PROFILE_TOL_SIGMA: f64 = 1e-3;

/// The profile `Δχ²` at coordinate `t` (σ units) along principal axis `a` (a column of `axes`,
/// one standard uncertainty each): the cost minimised over the other axes' coordinates
/// (`others`, updated in place: the warm start of the next step), minus the optimum's `chi2`.
///
/// Why a profile and not the cost on the straight line: in intermediate weak geometry the
/// valley of the cost is curved (the tilt trades against the lateral translation through a
/// rotation, not a linear map), so the straight line along an axis leaves the valley and the
/// cost rises as if the axis were well determined, while the estimator wanders along the valley
/// (measured at 5 m with 1 px: straight-line growth 1.06–1.20, unflagged, tilt errors of 3–5
/// first-order sigma). The profile follows the valley: the likelihood interval of the axis.
/// Gauss–Newton in the base chart (`retract(state, axes · z)` with the Jacobian of the retracted
/// state standing in for the chart's, exact to first order in the step), the axis's own
/// coordinate held at `t`; a step that does not lower the cost is halved (three times at most).
fn profile<P: Problem<N>, const N: usize>(
    problem: &P,
    state: &P::State,
    chi2: f64,
    axes: &SMatrix<f64, N, N>,
    a: usize,
    t: f64,
    others: &mut SVector<f64, N>,
) -> Option<f64> {
    let mut z = *others;
    z[a] = t;
    let eval = |z: &SVector<f64, N>, jac: bool| -> Option<(f64, SMatrix<f64, N, N>, SVector<f64, N>)> {
        let x = problem.retract(state, &(axes * z));
        let mut acc = Accumulator::<N>::new(jac, Loss::Squared);
        problem.evaluate(&x, &mut acc).ok()?;
        let c = acc.sum_squares();
        c.is_finite().then(|| (c, *acc.jtj(), *acc.jtr()))
    };
    let (mut cost, mut jtj, mut jtr) = match eval(&z, true) {
        Some(v) => v,
        None => {
            // The warm start is refused: start from the straight line.
            let mut z0 = SVector::<f64, N>::zeros();
            z0[a] = t;
            z = z0;
            eval(&z, true)?
        }
    };
    for _ in 0..PROFILE_ITERATIONS {
        // Normal equations in the axes' coordinates, the held coordinate decoupled.
        let mut h = axes.transpose() * jtj * axes;
        let mut g = axes.transpose() * jtr;
        for i in 0..N {
            h[(a, i)] = 0.0;
            h[(i, a)] = 0.0;
        }
        h[(a, a)] = 1.0;
        g[a] = 0.0;
        let Some(step) = h.cholesky().map(|c| c.solve(&(-g))) else {
            break;
        };
        if !step.iter().all(|v| v.is_finite()) {
            break;
        }
        let mut scale = 1.0;
        let mut accepted = None;
        for _ in 0..4 {
            let trial = z + step * scale;
            if let Some(v) = eval(&trial, true)
                && v.0 < cost
            {
                accepted = Some((trial, v));
                break;
            }
            scale *= 0.5;
        }
        let Some((trial, v)) = accepted else {
            break;
        };
        z = trial;
        (cost, jtj, jtr) = v;
        if (step * scale).amax() < PROFILE_TOL_SIGMA {
            break;
        }
    }
    *others = z;
    others[a] = 0.0;
    Some(cost - chi2)
}

/// The curvature probe of the module docs on `problem` at its least-squares optimum `state`
/// (χ² `chi2`) with the covariance `cov` in the problem's step parametrisation. The covariance
/// returned is `cov` itself (the same bits) unless the fit is flagged.
pub(super) fn probe<P: Problem<N>, const N: usize>(
    problem: &P,
    state: &P::State,
    chi2: f64,
    cov: &SMatrix<f64, N, N>,
) -> Probe<N> {
    let unchanged = |growth, ratio| Probe {
        growth,
        ratio,
        curved: false,
        cov: *cov,
    };
    // Jacobi scaling so that the axes do not depend on the mm / rad units.
    let mut d = SVector::<f64, N>::zeros();
    for i in 0..N {
        let v = cov[(i, i)];
        if !(v > 0.0 && v.is_finite()) {
            return unchanged(f64::NAN, f64::NAN);
        }
        d[i] = sqrt(v);
    }
    let scaled = SMatrix::<f64, N, N>::from_fn(|i, j| cov[(i, j)] / (d[i] * d[j]));
    let Some((values, vectors)) = jacobi_eigen(scaled) else {
        return unchanged(f64::NAN, f64::NAN);
    };
    // One standard uncertainty along each principal axis (columns), in the problem's
    // parametrisation.
    let mut axes = SMatrix::<f64, N, N>::zeros();
    for a in 0..N {
        if !(values[a] > 0.0) {
            return unchanged(f64::NAN, f64::NAN);
        }
        for i in 0..N {
            axes[(i, a)] = d[i] * vectors[(i, a)] * sqrt(values[a]);
        }
    }
    let k2 = PROBE_K * PROBE_K;
    let mut growth_max = 1.0f64;
    let mut ratio_min = f64::INFINITY;
    let mut grown = values;
    for a in 0..N {
        let lambda = values[a];
        let mut axis_growth = 1.0f64;
        for sign in [1.0, -1.0] {
            let mut s = PROBE_K;
            // The other axes' coordinates (σ units) of the profile minimum at the last step,
            // the warm start of the next (scaled with the step: the valley is followed).
            let mut others = SVector::<f64, N>::zeros();
            for j in 0..=MAX_DOUBLINGS {
                let dchi2 = match profile(problem, state, chi2, &axes, a, sign * s, &mut others) {
                    Some(c) => c,
                    // A refused state (a point behind the camera) is a wall: the cost is
                    // bounded there, treat it as reached.
                    None => k2,
                };
                if j == 0 {
                    ratio_min = ratio_min.min(dchi2 / k2);
                }
                // Secant σ (in units of the axis σ), Δχ² floored so that a flat or falling
                // cost gives a large but finite growth.
                let floor = k2 * 1e-4;
                let secant = s / sqrt(if dchi2 > floor { dchi2 } else { floor });
                axis_growth = axis_growth.max(secant);
                if dchi2 >= k2 {
                    break;
                }
                s *= 2.0;
                others *= 2.0;
            }
        }
        growth_max = growth_max.max(axis_growth);
        grown[a] = lambda * axis_growth * axis_growth;
    }
    if !(growth_max > MAX_SIGMA_GROWTH) {
        return unchanged(growth_max, ratio_min);
    }
    let v = vectors;
    let scaled_grown = v * SMatrix::<f64, N, N>::from_diagonal(&grown) * v.transpose();
    let cov = SMatrix::<f64, N, N>::from_fn(|i, j| 0.5 * (scaled_grown[(i, j)] + scaled_grown[(j, i)]) * d[i] * d[j]);
    Probe {
        growth: growth_max,
        ratio: ratio_min,
        curved: true,
        cov,
    }
}

/// The Mahalanobis distance² below which two minima are the same one (to within the solver's
/// tolerance): `0.01`, a tenth of a standard uncertainty.
pub const SAME_MINIMUM_D2: f64 = 0.01;

/// True when `other` is more than a tenth of a standard uncertainty (of the local frame-A
/// covariance `cov` at `best`) from `best`: a second minimum, not the same one found twice.
pub(super) fn separated(best: &Pose, other: &Pose, cov: &Cov6) -> bool {
    let (da, _) = differences(best, other);
    match super::covariance::invert_spd(cov) {
        Ok(inv) => (da.transpose() * inv * da)[(0, 0)] > SAME_MINIMUM_D2,
        Err(_) => true,
    }
}

/// The pose half-way between `a` and `b` (on the geodesic of the rotations, the mean of the
/// translations).
fn midpoint(a: &Pose, b: &Pose) -> Pose {
    let dr = log_so3(&(b.r * a.r.transpose()));
    Pose {
        r: exp_so3(&(dr * 0.5)) * a.r,
        t_mm: (a.t_mm + b.t_mm) * 0.5,
    }
}

/// `other − best` in frame A (`t`, `δ = log(R_other R_bestᵀ)`) and frame B (camera centres,
/// `ω = −R_bestᵀ δ`), exactly (mm, rad).
fn differences(best: &Pose, other: &Pose) -> (SVector<f64, 6>, SVector<f64, 6>) {
    let dr = log_so3(&(other.r * best.r.transpose()));
    let dt = other.t_mm - best.t_mm;
    let dc = other.camera_centre_mm() - best.camera_centre_mm();
    let w = -(best.r.transpose() * dr);
    (
        SVector::<f64, 6>::from_column_slice(&[dt.x, dt.y, dt.z, dr.x, dr.y, dr.z]),
        SVector::<f64, 6>::from_column_slice(&[dc.x, dc.y, dc.z, w.x, w.y, w.z]),
    )
}

/// The covariance that covers both minima of the planar ambiguity, about the reported one
/// (`best`): the second moment of the equal-weight mixture of three components — the two
/// minima and the pose half-way between them (where the truth lies when the tilt is carried by
/// the foreshortening, whose two minima sit either side of it), that one with the mean of the
/// two covariances: `⅓ (Σ_b + Σ_o + Σ_m + Δ_o Δ_oᵀ + Δ_m Δ_mᵀ)`, `Δ` the exact differences to
/// `best` in each frame (in frame B the camera centre moves on a circle of radius `|t|` between
/// the two: the mid-point is off the chord, which a first-order map would miss).
pub(super) fn mixture(
    best: &Pose,
    cov_best: &PoseCovariance,
    other: &Pose,
    cov_other: &PoseCovariance,
) -> PoseCovariance {
    let (oa, ob) = differences(best, other);
    let (ma, mb) = differences(best, &midpoint(best, other));
    let mix = |b: &Cov6, o: &Cov6, d_o: &SVector<f64, 6>, d_m: &SVector<f64, 6>| {
        let mid = (b + o) * 0.5;
        let m: Cov6 = (b + o + mid + d_o * d_o.transpose() + d_m * d_m.transpose()) * (1.0 / 3.0);
        (m + m.transpose()) * 0.5
    };
    PoseCovariance {
        frame_a: mix(&cov_best.frame_a, &cov_other.frame_a, &oa, &ma),
        frame_b: mix(&cov_best.frame_b, &cov_other.frame_b, &ob, &mb),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The Jacobi eigen-decomposition reproduces a symmetric matrix with orthonormal vectors.
    #[test]
    fn jacobi_eigen_decomposes() {
        let b =
            SMatrix::<f64, 6, 6>::from_fn(|i, j| ((i * 7 + j * 3) % 5) as f64 - 1.7 + if i == j { 9.0 } else { 0.0 });
        let a = (b + b.transpose()) * 0.5;
        let (l, v) = jacobi_eigen(a).unwrap();
        let back = v * SMatrix::<f64, 6, 6>::from_diagonal(&l) * v.transpose();
        assert!((back - a).amax() < 1e-12 * a.amax(), "{back} vs {a}");
        assert!((v.transpose() * v - SMatrix::<f64, 6, 6>::identity()).amax() < 1e-12);
    }
}
