//! Robust screening of the corners: fit, test every corner's normalised residual, reject the
//! worst beyond the test's limit, refit; never spread a gross corner error over the pose.
//!
//! [`resect_robust`] wraps [`resect`]: the same estimators, the same start, with every corner
//! weighted by its own standard uncertainty and outlying corners removed one at a time.
//!
//! - **Weights.** Corner `i` has the standard uncertainty `σ_i = max(sigma_px, s_i)` per
//!   coordinate, `s_i` being what the caller says of it (the detector's raised sigma of a flagged
//!   corner; `0` for "the declared noise"), and enters the fit with the relative weight
//!   `sigma_px / σ_i` ([`Correspondences::weights`]). An infinite `s_i` leaves the corner out
//!   ([`Rejection::Excluded`]). When every weight is 1 the fit is the plain one, bit for bit.
//! - **Test.** After each fit, `d_i² = |r_i|² / (σ_i² (1 − h))` for every corner in the fit,
//!   with `r_i` its reprojection residual and `1 − h = dof / 2N` the mean share of a residual's
//!   variance that the fit leaves (leverage). For a clean corner `d_i²` is χ² with 2 degrees of
//!   freedom, whose tail is `P(d² > x) = e^(−x/2)`; the limit `x = 2 ln(N / α)` makes the
//!   probability that the largest of `N` clean corners exceeds it at most `α`
//!   ([`RobustOptions::false_alarm`], per board: Bonferroni).
//! - **Rejection.** When a corner of the least-squares fit is beyond the limit, the corners are
//!   tested once more at the pose of an M-estimator (Huber at 2 sigma, which bounds each
//!   corner's pull, so that several gross corners cannot drag the pose and inflate every
//!   residual), and all beyond the limit there are rejected ([`Rejection::Residual`]). Then the
//!   least-squares fit is repeated on the rest, rejecting its worst corner beyond the limit one
//!   at a time (a gross corner inflates its neighbours' residuals) until none is. A rejected
//!   corner is not readmitted. The reported fit is always least squares on the corners kept.
//! - **Bounds.** At most `N − ⌈f N⌉` rejections ([`RobustOptions::min_used_fraction`]): a board
//!   that would need more is refused with [`ResectError::TooFewGoodCorners`], naming how many
//!   corners pass the test and how many are needed.
//! - **Model, not corners.** Rejection is only tried while the bulk of the corners agrees with
//!   the noise model: the robust scale `median(d²) / (2 ln 2)` (1 for clean corners; `2 ln 2`
//!   is the median of χ²₂) must be at most [`RobustOptions::max_bulk_scale`]². A fit whose
//!   typical corner is far off (a wrong mirror normal, noise far above the declared one) has no
//!   outlier to reject: it is inconsistent as a whole, and [`crate::consistency`] says so.
//!
//! The per-corner outcome (residual, sigma, weight, test value, rejection) is written to the
//! caller's [`RobustStorage`]; no allocation.

use super::{Correspondences, Estimator, ResectError, ResectOptions, Resection, Start, resect};
use crate::camera::Intrinsics;
use crate::math::{Vec3, sqrt};

/// The Huber threshold of the M-estimator that locates gross corners, sigmas: 95 % efficiency
/// at Gaussian noise for 1.345; 2 keeps more (about 99 %) while bounding a gross corner's pull.
const HUBER_SIGMAS: f64 = 2.0;

/// Settings of the screening.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RobustOptions {
    /// Probability that a board of clean corners loses one (or more) to the test: the
    /// family-wise false-alarm rate, per board. In `(0, 1)`.
    pub false_alarm: f64,
    /// Fewest corners kept, as a fraction of all given (the board is refused below it). In
    /// `(0, 1]`.
    pub min_used_fraction: f64,
    /// Largest robust scale (median-based noise over the declared noise) at which rejection is
    /// tried; above it nothing is rejected (the model, not a corner, is wrong). `>= 1`.
    pub max_bulk_scale: f64,
}

impl Default for RobustOptions {
    /// 1 % per board, at least half the corners kept, rejection while the bulk's noise is
    /// within twice the declared one.
    fn default() -> Self {
        RobustOptions {
            false_alarm: 0.01,
            min_used_fraction: 0.5,
            max_bulk_scale: 2.0,
        }
    }
}

/// Why a corner is not in the fit.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Rejection {
    /// Its normalised residual was beyond the test's limit (see the module docs).
    Residual,
    /// The caller gave it an infinite sigma.
    Excluded,
}

impl Rejection {
    /// The short name used in reports: `"residual"`, `"excluded"`.
    pub const fn name(self) -> &'static str {
        match self {
            Rejection::Residual => "residual",
            Rejection::Excluded => "excluded",
        }
    }
}

/// One corner's outcome.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct CornerStatus {
    /// Observed minus reprojected pixel at the final pose, px (also for rejected corners).
    pub residual_px: [f64; 2],
    /// Standard uncertainty of each coordinate used, px: `max(sigma_px, s_i)`. **On entry** the
    /// caller's `s_i` (`0`: the declared noise; `+inf`: leave the corner out).
    pub sigma_px: f64,
    /// Relative weight in the final fit, `sigma_px / σ_i` (0 when not in the fit).
    pub weight: f64,
    /// The test value `d_i = √(d_i²)` at the final pose (see the module docs), in sigmas.
    pub normalised: f64,
    /// Why the corner is not in the fit; `None` when it is.
    pub rejected: Option<Rejection>,
}

impl CornerStatus {
    /// A status carrying the caller's sigma `s_i` for [`resect_robust`].
    pub const fn with_sigma(sigma_px: f64) -> Self {
        CornerStatus {
            residual_px: [0.0; 2],
            sigma_px,
            weight: 0.0,
            normalised: 0.0,
            rejected: None,
        }
    }

    /// True when the corner is in the fit.
    pub const fn used(&self) -> bool {
        self.rejected.is_none()
    }
}

/// The caller's storage for the screening: at least one entry per correspondence in each.
#[derive(Debug)]
pub struct RobustStorage<'s> {
    /// The relative weights handed to the fit.
    pub weights: &'s mut [f64],
    /// Per corner: the caller's sigma on entry, the outcome on return.
    pub status: &'s mut [CornerStatus],
}

/// What the screening did, in numbers.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Screening {
    /// Corners in the final fit.
    pub used: usize,
    /// Corners rejected by the test.
    pub rejected: usize,
    /// Corners the caller left out (infinite sigma).
    pub excluded: usize,
    /// Corners in the fit with a weight below 1 (their own sigma above the declared one).
    pub down_weighted: usize,
    /// The test's limit at the final fit, in sigmas (`√(2 ln(N/α))`).
    pub limit_sigmas: f64,
    /// The largest test value among the corners in the final fit, sigmas.
    pub worst_sigmas: f64,
    /// The robust scale at the final fit (1 for corners that follow the declared noise).
    pub robust_scale: f64,
    /// False when rejection was not tried because the robust scale exceeded
    /// [`RobustOptions::max_bulk_scale`] (the fit is inconsistent as a whole).
    pub screened: bool,
}

/// A screened resection: the fit on the corners kept, and what the screening did.
#[derive(Clone, Copy, Debug)]
pub struct RobustResection {
    /// The final fit.
    pub resection: Resection,
    /// The screening's summary (the per-corner outcome is in the caller's storage).
    pub screening: Screening,
}

/// The smallest `x` among `values[i]` (for `keep(i)`) with at least `rank` of them `<= x`, by
/// bisection on the value (no sorting buffer: no allocation). `None` when fewer than `rank`.
fn order_statistic(values: impl Fn(usize) -> Option<f64>, n: usize, rank: usize) -> Option<f64> {
    let count_le = |x: f64| (0..n).filter(|&i| values(i).is_some_and(|v| v <= x)).count();
    let (mut lo, mut hi) = (0.0f64, 0.0f64);
    for i in 0..n {
        if let Some(v) = values(i) {
            hi = hi.max(v);
        }
    }
    if rank == 0 || count_le(hi) < rank {
        return None;
    }
    for _ in 0..80 {
        let mid = 0.5 * (lo + hi);
        if !(mid > lo && mid < hi) {
            break;
        }
        if count_le(mid) >= rank { hi = mid } else { lo = mid }
    }
    Some(hi)
}

/// [`resect`] with the robust screening of the module docs: per-corner weights from the
/// corners' own sigmas (in `storage.status[i].sigma_px` on entry), rejection of outlying
/// corners, refusal of a board with too few good ones. `c.weights` is ignored (the screening
/// sets them). On success `storage.status[..n]` holds every corner's outcome.
pub fn resect_robust(
    camera: &Intrinsics,
    c: &Correspondences<'_>,
    estimator: Estimator,
    start: Start,
    opts: &ResectOptions,
    robust: &RobustOptions,
    storage: RobustStorage<'_>,
) -> Result<RobustResection, ResectError> {
    let n = c.len();
    if c.pixels.len() != n {
        return Err(ResectError::LengthMismatch {
            points: n,
            pixels: c.pixels.len(),
        });
    }
    if storage.weights.len() < n || storage.status.len() < n {
        return Err(ResectError::StorageTooSmall { needed: n });
    }
    let ok = |x: f64, lo: f64, hi: f64| x.is_finite() && x > lo && x <= hi;
    let valid = ok(robust.false_alarm, 0.0, 1.0)
        && robust.false_alarm < 1.0
        && ok(robust.min_used_fraction, 0.0, 1.0)
        && robust.max_bulk_scale.is_finite()
        && robust.max_bulk_scale >= 1.0
        && opts.sigma_px.is_finite()
        && opts.sigma_px > 0.0;
    if !valid {
        return Err(ResectError::InvalidSigma);
    }
    let (w, st) = (&mut storage.weights[..n], &mut storage.status[..n]);
    let mut excluded = 0;
    for (wi, si) in w.iter_mut().zip(st.iter_mut()) {
        let own = si.sigma_px;
        if own.is_nan() || own < 0.0 {
            return Err(ResectError::InvalidSigma);
        }
        let sigma = if own > opts.sigma_px { own } else { opts.sigma_px };
        let (weight, rejected) = if sigma.is_finite() {
            (opts.sigma_px / sigma, None)
        } else {
            excluded += 1;
            (0.0, Some(Rejection::Excluded))
        };
        *wi = weight;
        *si = CornerStatus {
            residual_px: [0.0; 2],
            sigma_px: sigma,
            weight,
            normalised: 0.0,
            rejected,
        };
    }
    let needed = {
        let f = libm::ceil(robust.min_used_fraction * n as f64) as usize;
        f.clamp(1, n.max(1))
    };
    let mut used = n - excluded;
    if used < needed {
        return Err(ResectError::TooFewGoodCorners { good: used, needed });
    }
    let mut rejected = 0;
    // The corners' test values at `pose` (`dof`: of the fit it came from).
    let evaluate = |pose: &crate::pose::Pose, dof: usize, used: usize, st: &mut [CornerStatus]| {
        let shrink = dof as f64 / (2 * used) as f64;
        let shrink = if shrink > 0.0 { shrink } else { f64::MIN_POSITIVE };
        for (i, s) in st.iter_mut().enumerate() {
            let p = c.points_mm[i];
            let uv = camera
                .project(&pose.transform(&Vec3::new(p[0], p[1], p[2])))
                .map_err(|_| ResectError::PointBehindCamera)?;
            let r = [c.pixels[i][0] - uv.x, c.pixels[i][1] - uv.y];
            let d2 = (r[0] * r[0] + r[1] * r[1]) / (s.sigma_px * s.sigma_px) / shrink;
            s.residual_px = r;
            s.normalised = if s.sigma_px.is_finite() { sqrt(d2) } else { f64::NAN };
        }
        Ok::<(), ResectError>(())
    };
    let d2_of = |s: &CornerStatus| s.used().then_some(s.normalised * s.normalised);
    // (worst index, worst d², robust scale², limit²) of the corners in the fit.
    let stats = |st: &[CornerStatus], used: usize| {
        let median = order_statistic(|i| d2_of(&st[i]), n, used.div_ceil(2)).unwrap_or(0.0);
        let scale2 = median / (2.0 * core::f64::consts::LN_2);
        let limit2 = 2.0 * libm::log(used as f64 / robust.false_alarm);
        let mut worst: Option<(usize, f64)> = None;
        for (i, s) in st.iter().enumerate() {
            if let Some(v) = d2_of(s)
                && worst.is_none_or(|(_, b)| v > b)
            {
                worst = Some((i, v));
            }
        }
        let (wi, w2) = worst.unwrap_or((0, 0.0));
        (wi, w2, scale2, limit2)
    };
    let max_scale2 = robust.max_bulk_scale * robust.max_bulk_scale;
    let mut robust_done = false;
    loop {
        let unweighted = w.iter().all(|&x| x == 1.0);
        let cw = if unweighted {
            Correspondences::new(c.points_mm, c.pixels)
        } else {
            Correspondences::new(c.points_mm, c.pixels).with_weights(w)
        };
        let fit = resect(camera, &cw, estimator, start, opts)?;
        evaluate(&fit.pose, fit.dof, used, st)?;
        let (mut wi, mut worst2, mut scale2, limit2) = stats(st, used);
        let mut screened = scale2 <= max_scale2;
        if worst2 > limit2 && !robust_done {
            // A corner is beyond the limit. Several gross corners pull a least-squares fit
            // towards them, inflating every residual: find them at an M-estimator's pose
            // (Huber, which bounds each corner's pull) and reject all that are beyond the
            // limit there, then continue with least squares on the rest.
            robust_done = true;
            let hopts = ResectOptions {
                huber_sigmas: Some(HUBER_SIGMAS),
                ..*opts
            };
            if let Ok(h) = resect(camera, &cw, estimator, start, &hopts) {
                evaluate(&h.pose, fit.dof, used, st)?;
                let (_, _, hscale2, _) = stats(st, used);
                if hscale2 <= max_scale2 {
                    let beyond = st.iter().filter(|s| d2_of(s).is_some_and(|v| v > limit2)).count();
                    if used - beyond < needed {
                        return Err(ResectError::TooFewGoodCorners {
                            good: used - beyond,
                            needed,
                        });
                    }
                    if beyond > 0 {
                        for (s, wi) in st.iter_mut().zip(w.iter_mut()) {
                            if d2_of(s).is_some_and(|v| v > limit2) {
                                *wi = 0.0;
                                s.weight = 0.0;
                                s.rejected = Some(Rejection::Residual);
                            }
                        }
                        used -= beyond;
                        rejected += beyond;
                        continue;
                    }
                }
            }
            // No consistent robust fit: judge the least-squares one.
            evaluate(&fit.pose, fit.dof, used, st)?;
            (wi, worst2, scale2, _) = stats(st, used);
            screened = scale2 <= max_scale2;
        }
        if !screened || !(worst2 > limit2) {
            let screening = Screening {
                used,
                rejected,
                excluded,
                down_weighted: st.iter().filter(|s| s.used() && s.weight < 1.0).count(),
                limit_sigmas: sqrt(limit2),
                worst_sigmas: sqrt(worst2),
                robust_scale: sqrt(scale2),
                screened,
            };
            return Ok(RobustResection {
                resection: fit,
                screening,
            });
        }
        if used <= needed {
            let good = st.iter().filter(|s| d2_of(s).is_some_and(|v| v <= limit2)).count();
            return Err(ResectError::TooFewGoodCorners { good, needed });
        }
        w[wi] = 0.0;
        st[wi].weight = 0.0;
        st[wi].rejected = Some(Rejection::Residual);
        used -= 1;
        rejected += 1;
    }
}
