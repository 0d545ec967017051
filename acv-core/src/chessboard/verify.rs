//! Verification of the refined corners: every corner is checked against its own fit, against
//! the lattice of its neighbours and against its neighbours' labels, and a corner that fails is
//! flagged with the reason in [`CornerQuality`] and its `sigma_px` raised to say how far it can be
//! off. Nothing here moves a corner that passes. [`CornerQuality::FALLBACK`] marks a corner
//! measured by the refiner's fallback model (the blur held fixed) because the full model did not
//! converge; it is verified like every other corner and, being flagged, its sigma covers its
//! distance from the lattice prediction. [`CornerQuality::PREDICTED`] marks a corner whose every
//! fit failed and that was placed at its neighbours' lattice prediction; the refinement stage
//! refuses such a detection today instead (the prediction's sigma does not cover the curvature
//! of a real board), so that flag is not set.
//!
//! The three tests, each at the false-alarm rate [`FALSE_ALARM`] per corner:
//!
//! 1. **Fit** — the fit's residual variance against the board's noise model. The noise model is
//!    the board median of the fits' residual variances (the same sensor, the same print: a window
//!    the X-junction model describes leaves only noise). For `ν = n − 9` degrees of freedom the
//!    log of the reduced chi-square `ln(s²_k / s²_board)` has standard deviation `√(2/ν)`; the
//!    spread used is the larger of that and the board's robust spread (1.4826 × MAD of the log
//!    variances: real prints and shot noise vary from window to window), and a corner more than
//!    `z(α)` spreads above the median fails ([`CornerQuality::FIT_MISMATCH`]: a mirror, highlight,
//!    dust or an occluder inside the window). Its `sigma_px` already scales with its own residuals,
//!    so it is already inflated by `√(reduced chi-square)`.
//! 2. **Lattice** — the position predicted by the local homography of the up to 8 neighbours in
//!    the 3 × 3 block of the board around the corner (the block is kept inside the board, so a
//!    border corner has 5 and a board corner 8, extrapolated), against the fitted position: the
//!    squared residual over the combined variance `σ²_k + σ²_pred` (the prediction's variance from
//!    the linearised homography fit) is chi-square with 2 degrees of freedom. Lens distortion and
//!    model error the homography does not describe scale all of them alike, so the statistic is
//!    divided by `max(1, median / median(χ²₂))` (a robust scale from the board, one for each class of
//!    extrapolation: inside, on an edge, at a corner of the board) before it is
//!    compared with the `1 − α` quantile `−2 ln α`. The worst failing corner is flagged
//!    ([`CornerQuality::OFF_LATTICE`]) and left out of its neighbours' predictions (as a corner
//!    flagged [`CornerQuality::FIT_MISMATCH`] by the fit test is from the start), and the test is
//!    repeated (at most [`MAX_ROUNDS`] rounds); a corner flagged while a worse neighbour still
//!    spoiled its prediction is then cleared if it passes against the verified neighbours, so that
//!    one bad corner does not condemn its neighbours. A flagged corner's `sigma_px` (whichever test flagged it) becomes
//!    `√(σ² + r²/2 + σ²_pred)`: its distance `r` from the prediction is then within 2.1 of its
//!    sigma. The fitted edge directions are
//!    compared with the homography's lattice lines through the corner in the same way (two
//!    angles, chi-square with 2 degrees of freedom, robust board scale:
//!    [`CornerQuality::EDGE_DIRECTION`]).
//! 3. **Labels** — the X-junction's polarity (which diagonal pair of quadrants is bright, relative
//!    to the `i` and `j` lattice directions) alternates with `i + j` on a chessboard; a corner
//!    whose polarity disagrees with the board's majority is not the junction its label says
//!    ([`CornerQuality::LABEL`]).
//!
//! No heap: medians are taken over at most [`SAMPLES`] corners sampled evenly from the board.

use nalgebra::{SMatrix, SVector};

use super::model::Disc;
use super::refine::RefineFailure;
use super::{Board, Corner};
use crate::math::{atan2, cos, sin, sqrt};

/// Per-corner false-alarm rate of each test: on a clean 7 × 7 board the three tests together
/// flag `49 · 3 · 1e-3 ≈ 0.15` corners per board on average.
pub const FALSE_ALARM: f64 = 1e-3;
/// One-sided standard normal quantile at [`FALSE_ALARM`]: `z(1 − 1e-3) = 3.0902`.
const Z_ALPHA: f64 = 3.090_232;
/// `1 − α` quantile of chi-square with 2 degrees of freedom: `−2 ln α`.
const CHI2_2_ALPHA: f64 = 13.815_511;
/// Median of chi-square with 2 degrees of freedom: `2 ln 2`.
const CHI2_2_MEDIAN: f64 = 1.386_294;
/// Corners sampled for the board medians.
pub const SAMPLES: usize = 64;
/// Rounds of the lattice test (each flags the worst failing corner and repeats without it).
pub const MAX_ROUNDS: usize = 8;

/// What the verification found about one corner: a bit set of reasons (no bit set: the corner
/// passed every test) and the two test statistics, so a caller can apply its own threshold.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct CornerQuality {
    /// Bit set of the `CornerQuality::*` flags.
    pub flags: u8,
    /// The fit's residual variance over the board's noise model (the reduced chi-square of the
    /// fit when the board's noise is the model; about 1 for a clean corner).
    pub reduced_chi2: f32,
    /// Distance from the neighbours' lattice prediction in combined standard deviations (after
    /// the board's robust scale; `0` when there were too few neighbours to predict).
    pub lattice_sigmas: f32,
    // What the refiner passes to the verification.
    pub(crate) noise2: f32,
    pub(crate) dof: u32,
    pub(crate) theta: [f32; 2],
    // The fitted blur, px (a re-fit starts from it).
    pub(crate) blur: f32,
    // The band half-width of the final fit, px (a tracked re-fit uses the same pixels).
    pub(crate) band: f32,
    // The final fit's levels (m, a, gx, gy) and the window centre (full-frame px) they refer to.
    pub(crate) levels: [f32; 4],
    pub(crate) centre: [i32; 2],
    // The final fit's contrast gradient h (per px, about `centre`; a tracked re-fit starts from it).
    pub(crate) contrast: [f32; 2],
    pub(crate) sigma_theta: [f32; 2],
    pub(crate) polarity: i8,
    pub(crate) edge_stat: f32,
    // Squared distance from the lattice prediction and the prediction's scaled variance, px².
    pub(crate) resid2: f32,
    pub(crate) pred_var: f32,
    pub(crate) failure: Option<RefineFailure>,
    /// Pixels of the fit's band left out because something covered the print there (a
    /// mirror, a highlight, dust: pixels of a flat part of the window far off the board's
    /// noise, see `refine::masked_refit`); 0 for an ordinary corner.
    pub excluded_px: u16,
    // The disc they were in (full-frame px; a tracked re-fit leaves it out too).
    pub(crate) exclude: Option<Disc>,
}

impl CornerQuality {
    /// The fit's residuals are far above the board's noise: the X-junction model does not
    /// describe the window (a mirror, highlight, dust or an occluder in it).
    pub const FIT_MISMATCH: u8 = 1;
    /// The corner is not where the local homography of its neighbours puts it.
    pub const OFF_LATTICE: u8 = 2;
    /// The fitted edge directions disagree with the lattice lines through the corner.
    pub const EDGE_DIRECTION: u8 = 4;
    /// The junction's polarity disagrees with its label's parity.
    pub const LABEL: u8 = 8;
    /// The full model (free blur) did not converge and the corner is the fallback fit with the
    /// blur held fixed (the refiner's fallback, `refine_corner_from`): a measured position, tested like any
    /// other, whose sigma is raised like every flagged corner's to cover its distance from the
    /// lattice prediction.
    pub const FALLBACK: u8 = 16;
    /// Every fit failed and the corner is its neighbours' lattice prediction. Not set by
    /// [`super::detect`] today (a corner no fit can measure refuses the detection: the
    /// prediction's sigma does not cover the curvature of a real board).
    pub const PREDICTED: u8 = 32;

    /// True when no test failed.
    pub const fn is_clean(&self) -> bool {
        self.flags == 0
    }

    /// True when `flag` (one of the `CornerQuality::*` constants) is set.
    pub const fn has(&self, flag: u8) -> bool {
        self.flags & flag != 0
    }
}

/// The board median of `f` over up to [`SAMPLES`] corners for which `f` is `Some`.
pub(super) fn median(corners: &[Corner], f: impl Fn(&Corner) -> Option<f64>) -> Option<f64> {
    let mut buf = [0.0f64; SAMPLES];
    let mut n = 0usize;
    let stride = corners.len().div_ceil(SAMPLES).max(1);
    for c in corners.iter().step_by(stride) {
        if let (Some(v), Some(slot)) = (f(c), buf.get_mut(n)) {
            *slot = v;
            n += 1;
        }
    }
    let used = buf.get_mut(..n)?;
    if used.is_empty() {
        return None;
    }
    used.sort_unstable_by(|a, b| a.total_cmp(b));
    used.get(n / 2).copied()
}

/// The local homography prediction of a corner from its neighbours.
pub(super) struct Prediction {
    /// Predicted position, px.
    pub(super) x: f64,
    pub(super) y: f64,
    /// Variance of each predicted coordinate, px².
    var: f64,
    /// Directions of the lattice lines through the prediction (along `i`, along `j`), rad.
    pub(super) dir: [f64; 2],
}

/// Fit a homography from board offsets `(u, v)` to the neighbours' positions around corner
/// `(i, j)` (leaving out corners with any flag in `exclude`) and predict the corner. `None` with
/// fewer than 4 neighbours or a degenerate configuration.
pub(super) fn predict(corners: &[Corner], board: Board, i: usize, j: usize, exclude: u8) -> Option<Prediction> {
    let start = |k: usize, n: usize| if n < 3 { 0 } else { k.saturating_sub(1).min(n - 3) };
    let (i0, j0) = (start(i, board.cols), start(j, board.rows));
    let me = corners.get(j * board.cols + i)?;
    // Coordinates relative to the corner's own position, scaled by a lattice step, so the
    // normal equations are well conditioned.
    let mut pts = [(0.0f64, 0.0f64, 0.0f64, 0.0f64); 8];
    let mut n = 0usize;
    let mut var_sum = 0.0;
    for jj in j0..(j0 + 3).min(board.rows) {
        for ii in i0..(i0 + 3).min(board.cols) {
            if ii == i && jj == j {
                continue;
            }
            let Some(c) = corners.get(jj * board.cols + ii) else {
                continue;
            };
            if c.quality.flags & exclude != 0 {
                continue;
            }
            if let Some(p) = pts.get_mut(n) {
                *p = (ii as f64 - i as f64, jj as f64 - j as f64, c.x - me.x, c.y - me.y);
                n += 1;
                var_sum += c.sigma_px * c.sigma_px;
            }
        }
    }
    if n < 4 {
        return None;
    }
    let used = pts.get(..n)?;
    let mut scale = 0.0;
    for p in used {
        scale += sqrt(p.2 * p.2 + p.3 * p.3) / sqrt(p.0 * p.0 + p.1 * p.1);
    }
    let scale = scale / n as f64;
    if !(scale > 0.0) {
        return None;
    }
    // Linear DLT with h₃₃ = 1: x (h₆u + h₇v + 1) = h₀u + h₁v + h₂, the same for y.
    let mut ata = Gram::default();
    let mut atb = SVector::<f64, 8>::zeros();
    for &(u, v, x, y) in used {
        let (x, y) = (x / scale, y / scale);
        let rx = [u, v, 1.0, 0.0, 0.0, 0.0, -u * x, -v * x];
        let ry = [0.0, 0.0, 0.0, u, v, 1.0, -u * y, -v * y];
        ata.add(&rx, &ry);
        for k in 0..8 {
            atb[k] += rx[k] * x + ry[k] * y;
        }
    }
    let h = ata.matrix().cholesky()?.solve(&atb);
    // Gauss–Newton information of the fitted homography (the mapping's Jacobian at each point).
    let mut info = Gram::default();
    for &(u, v, _, _) in used {
        let w = h[6] * u + h[7] * v + 1.0;
        if !(libm::fabs(w) > 1e-6) {
            return None;
        }
        let fx = (h[0] * u + h[1] * v + h[2]) / w;
        let fy = (h[3] * u + h[4] * v + h[5]) / w;
        let jx = [u / w, v / w, 1.0 / w, 0.0, 0.0, 0.0, -u * fx / w, -v * fx / w];
        let jy = [0.0, 0.0, 0.0, u / w, v / w, 1.0 / w, -u * fy / w, -v * fy / w];
        info.add(&jx, &jy);
    }
    // At (u, v) = (0, 0): the prediction is (h₂, h₅) and its Jacobian picks those two entries of
    // the inverse information.
    let (_, [c22, c55]) = crate::math::spd_solve_diag(info.matrix(), &SVector::zeros(), [2, 5])?;
    let var_nb = var_sum / n as f64;
    let var = 0.5 * (c22 + c55) * var_nb;
    // Lattice line directions: ∂f/∂u and ∂f/∂v at the origin.
    let du = (h[0] - h[6] * h[2], h[3] - h[6] * h[5]);
    let dv = (h[1] - h[7] * h[2], h[4] - h[7] * h[5]);
    Some(Prediction {
        x: me.x + h[2] * scale,
        y: me.y + h[5] * scale,
        var: var.max(0.0),
        dir: [atan2(du.1, du.0), atan2(dv.1, dv.0)],
    })
}

/// `Σ (x xᵀ + y yᵀ)` over the point pairs of a homography fit, 8 × 8: an `x` is zero in 3..6
/// and a `y` in 0..3, so a pair adds 3 blocks of products instead of two whole outer products
/// (the verification predicts every corner about twice a frame).
#[derive(Default)]
struct Gram {
    m: [[f64; 8]; 8],
}

impl Gram {
    fn add(&mut self, x: &[f64; 8], y: &[f64; 8]) {
        // Lower triangle: rows 0..3 see x only, rows 3..6 y only, rows 6..8 both.
        for r in 0..3 {
            for c in 0..=r {
                self.m[r][c] += x[r] * x[c];
            }
        }
        for r in 3..6 {
            for c in 3..=r {
                self.m[r][c] += y[r] * y[c];
            }
        }
        for r in 6..8 {
            for c in 0..3 {
                self.m[r][c] += x[r] * x[c];
            }
            for c in 3..6 {
                self.m[r][c] += y[r] * y[c];
            }
            for c in 6..=r {
                self.m[r][c] += x[r] * x[c] + y[r] * y[c];
            }
        }
    }

    fn matrix(&self) -> SMatrix<f64, 8, 8> {
        SMatrix::<f64, 8, 8>::from_fn(|r, c| if c <= r { self.m[r][c] } else { self.m[c][r] })
    }
}

/// How far the corner's 3 × 3 prediction block extrapolates: 0 inside, 1 on an edge of the
/// board, 2 at a board corner.
fn extrapolation(board: Board, c: &Corner) -> usize {
    let edge = |k: u16, n: usize| usize::from(n >= 3 && (k == 0 || k as usize + 1 == n));
    edge(c.i, board.cols) + edge(c.j, board.rows)
}

/// Angle difference modulo π, in `(−π/2, π/2]`.
fn line_angle_diff(a: f64, b: f64) -> f64 {
    let d = a - b;
    atan2(sin(2.0 * d), cos(2.0 * d)) / 2.0
}

/// The lattice statistic of corner `k` (squared residual over the combined variance) and the
/// prediction, or `None` without one.
fn lattice_stat(corners: &[Corner], board: Board, k: usize, exclude: u8) -> Option<(f64, Prediction)> {
    let c = corners.get(k)?;
    let p = predict(corners, board, k % board.cols, k / board.cols, exclude)?;
    let (dx, dy) = (c.x - p.x, c.y - p.y);
    let var = c.sigma_px * c.sigma_px + p.var;
    if !(var > 0.0) {
        return None;
    }
    Some(((dx * dx + dy * dy) / var, p))
}

/// The board's noise model, against which each corner's fit is tested: the median of the
/// corners' residual variances and their spread (the median absolute deviation of the logs).
pub(super) struct NoiseModel {
    med_ln: f64,
    mad: f64,
}

impl NoiseModel {
    /// The model from the measured corners of a board, `None` without any.
    pub(super) fn of(corners: &[Corner]) -> Option<Self> {
        let med_ln = median(corners, |c| Self::tested(c).then(|| libm::log(c.quality.noise2 as f64)))?;
        let mad = median(corners, |c| {
            Self::tested(c).then(|| libm::fabs(libm::log(c.quality.noise2 as f64) - med_ln))
        })
        .unwrap_or(0.0);
        Some(NoiseModel { med_ln, mad })
    }

    /// A corner whose fit is tested (a measured one).
    pub(super) fn tested(c: &Corner) -> bool {
        !c.quality.has(CornerQuality::PREDICTED) && c.quality.noise2 > 0.0
    }

    /// The board's pixel noise, grey levels (the square root of the median residual variance).
    pub(super) fn noise(&self) -> f64 {
        libm::exp(0.5 * self.med_ln)
    }

    /// The corner's residual variance over the board's.
    pub(super) fn reduced_chi2(&self, c: &Corner) -> f64 {
        libm::exp(libm::log(c.quality.noise2 as f64) - self.med_ln)
    }

    /// The one-sided test at [`FALSE_ALARM`]: the corner's residual variance is above the
    /// board's by more than the chi-square spread of its degrees of freedom (or the board's own
    /// spread, when that is larger).
    pub(super) fn mismatched(&self, c: &Corner) -> bool {
        let dev = libm::log(c.quality.noise2 as f64) - self.med_ln;
        let spread = sqrt(2.0 / c.quality.dof.max(1) as f64).max(1.4826 * self.mad);
        Self::tested(c) && dev > Z_ALPHA * spread
    }
}

/// Verify the refined corners of `board` in `corners` (row-major, `cols · rows`), setting their
/// [`CornerQuality`] and raising the sigma of failing corners. Returns the number of flagged
/// corners, or the refinement failure of a fallback corner that cannot be predicted from its
/// neighbours (`(i, j, reason)`).
pub fn verify(corners: &mut [Corner], board: Board) -> Result<usize, (u16, u16, RefineFailure)> {
    let n = board.corners().min(corners.len());
    let corners = corners.get_mut(..n).unwrap_or_default();

    // 1. The fit against the board's noise model.
    if let Some(noise) = NoiseModel::of(corners) {
        for c in corners.iter_mut().filter(|c| NoiseModel::tested(c)) {
            c.quality.reduced_chi2 = noise.reduced_chi2(c) as f32;
            if noise.mismatched(c) {
                c.quality.flags |= CornerQuality::FIT_MISMATCH;
            }
        }
    }

    // 2. The lattice: the robust scale from the first round over all measured corners, one per
    //    class of prediction (interpolated, extrapolated along one axis, along both): what a
    //    homography leaves of lens distortion grows with the extrapolation.
    // A corner whose fit does not match the noise model (a mirror, a highlight or dust in its
    // window) is not used to predict its neighbours: its position and edge directions would
    // spoil theirs (measured: a mirror patch's corner at reduced chi2 270 flagged good corners
    // two rows away by their edge directions).
    let exclude_base = CornerQuality::PREDICTED | CornerQuality::FIT_MISMATCH;
    let mut scales = [1.0f64; 3];
    for (class, sc) in scales.iter_mut().enumerate() {
        let snapshot: &[Corner] = corners;
        *sc = median(snapshot, |c| {
            let k = (c.j as usize) * board.cols + c.i as usize;
            (!c.quality.has(CornerQuality::PREDICTED) && extrapolation(board, c) == class)
                .then(|| lattice_stat(snapshot, board, k, exclude_base).map(|s| s.0))
                .flatten()
        })
        .map(|m| (m / CHI2_2_MEDIAN).max(1.0))
        .unwrap_or(1.0);
    }
    let scale_of = |c: &Corner| scales.get(extrapolation(board, c)).copied().unwrap_or(1.0);
    let exclude = exclude_base | CornerQuality::OFF_LATTICE;
    for _ in 0..MAX_ROUNDS {
        let mut worst: Option<(usize, f64)> = None;
        for k in 0..n {
            let Some(c) = corners.get(k) else { continue };
            if c.quality.flags & exclude != 0 {
                continue;
            }
            if let Some((t, _)) = lattice_stat(corners, board, k, exclude) {
                let t = t / scale_of(c);
                if t > CHI2_2_ALPHA && worst.is_none_or(|w| t > w.1) {
                    worst = Some((k, t));
                }
            }
        }
        match worst.and_then(|(k, _)| corners.get_mut(k)) {
            Some(c) => c.quality.flags |= CornerQuality::OFF_LATTICE,
            None => break,
        }
    }
    // A corner flagged while a worse neighbour still spoiled its prediction (extrapolation
    // amplifies a bad neighbour) is cleared when it passes against the verified neighbours.
    for _ in 0..MAX_ROUNDS {
        let mut cleared = false;
        for k in 0..n {
            let Some(c) = corners.get(k) else { continue };
            if !c.quality.has(CornerQuality::OFF_LATTICE) {
                continue;
            }
            let pass = lattice_stat(corners, board, k, exclude).is_some_and(|(t, _)| t / scale_of(c) <= CHI2_2_ALPHA);
            if pass && let Some(c) = corners.get_mut(k) {
                c.quality.flags &= !CornerQuality::OFF_LATTICE;
                cleared = true;
            }
        }
        if !cleared {
            break;
        }
    }
    // Final statistics against the verified neighbours; sigma of flagged corners; fallbacks
    // placed at their prediction.
    let mut dir_stats = [0.0f64; SAMPLES];
    let mut nd = 0usize;
    for k in 0..n {
        let Some((t, p)) = lattice_stat(corners, board, k, exclude) else {
            if let Some(c) = corners.get(k)
                && c.quality.has(CornerQuality::PREDICTED)
            {
                return Err((c.i, c.j, c.quality.failure.unwrap_or(RefineFailure::Singular)));
            }
            // Without a prediction the polarity cannot be referred to the lattice: not tested.
            if let Some(c) = corners.get_mut(k) {
                c.quality.polarity = 0;
            }
            continue;
        };
        let Some(c) = corners.get_mut(k) else { continue };
        let scale = scale_of(c);
        c.quality.lattice_sigmas = sqrt(t / scale) as f32;
        if c.quality.has(CornerQuality::PREDICTED) {
            c.x = p.x;
            c.y = p.y;
            c.sigma_px = sqrt(scale * p.var);
            c.quality.lattice_sigmas = 0.0;
            continue;
        }
        if t / scale > CHI2_2_ALPHA {
            c.quality.flags |= CornerQuality::OFF_LATTICE;
        }
        let (dx, dy) = (c.x - p.x, c.y - p.y);
        c.quality.resid2 = (dx * dx + dy * dy) as f32;
        c.quality.pred_var = (scale * p.var) as f32;
        // Edge directions against the lattice lines (θ₁ follows `i`, θ₂ follows `j`).
        let q = &c.quality;
        let mut e = 0.0;
        for (a, (&th, &st)) in q.theta.iter().zip(q.sigma_theta.iter()).enumerate() {
            let d = line_angle_diff(th as f64, p.dir.get(a).copied().unwrap_or(0.0));
            let st = st as f64;
            e += if st > 0.0 { d * d / (st * st) } else { 0.0 };
        }
        c.quality.edge_stat = e as f32;
        if let Some(s) = dir_stats.get_mut(nd)
            && k % n.div_ceil(SAMPLES).max(1) == 0
        {
            *s = e;
            nd += 1;
        }
        // Polarity relative to the lattice directions, times the parity of the label.
        let flip = |th: f32, dir: f64| if cos(th as f64 - dir) < 0.0 { -1i8 } else { 1 };
        let pol = c.quality.polarity
            * flip(c.quality.theta[0], p.dir[0])
            * flip(c.quality.theta[1], p.dir[1])
            * if (c.i + c.j) % 2 == 0 { 1 } else { -1 };
        c.quality.polarity = pol;
    }
    let used = dir_stats.get_mut(..nd).unwrap_or_default();
    used.sort_unstable_by(|a, b| a.total_cmp(b));
    let dir_scale = used.get(nd / 2).map(|m| (m / CHI2_2_MEDIAN).max(1.0)).unwrap_or(1.0);
    let mut votes = 0i32;
    for c in corners.iter().filter(|c| !c.quality.has(CornerQuality::PREDICTED)) {
        votes += c.quality.polarity as i32;
    }
    let majority = if votes >= 0 { 1 } else { -1 };
    let mut flagged = 0usize;
    for c in corners.iter_mut() {
        if !c.quality.has(CornerQuality::PREDICTED) {
            if (c.quality.edge_stat as f64) / dir_scale > CHI2_2_ALPHA {
                c.quality.flags |= CornerQuality::EDGE_DIRECTION;
            }
            if c.quality.polarity != 0 && c.quality.polarity != majority {
                c.quality.flags |= CornerQuality::LABEL;
            }
        }
        if !c.quality.is_clean() {
            flagged += 1;
            if !c.quality.has(CornerQuality::PREDICTED) {
                // Whatever the reason, a flagged corner's sigma covers its distance from the
                // lattice prediction (a disturbed fit's error is a bias its residuals do not show).
                let q = &c.quality;
                c.sigma_px = sqrt(c.sigma_px * c.sigma_px + 0.5 * q.resid2 as f64 + q.pred_var as f64);
            }
        }
    }
    Ok(flagged)
}
