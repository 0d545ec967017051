//! Tracked detection: the board of the previous frame refined again on this frame, corner by
//! corner, from its own fitted junction models moved by a predicted image shift.
//!
//! What the whole-frame detector does and this does not: no working image (no downsampling), no
//! X-junction response, no candidate search, no lattice growth or window choice, no labelling,
//! and no first fit pass on the working image. What is left is the part of the detector that
//! measures: each corner's full-resolution maximum-likelihood fit of the X-junction model with
//! the contrast's gradient (`refine`'s eleven-parameter model), warm-started from the previous
//! fit (its edge directions, blur, levels and contrast gradient, its position moved by the
//! shift; each corner after the first starts at the shift its predecessor in row-major order
//! was found at, so a motion the prediction missed is followed once, not 54 times). From a
//! start that close, one Gauss–Newton step of the eleven-parameter model is the fit (see
//! [`single_step`]: one evaluation of the model per corner); a corner whose step is too large
//! for that takes the refiner's path, the nine-parameter fit stopped as soon as its step moves
//! the geometry by less than [`TRACK_TOL_PX`], then the contrast step. The window is the
//! previous fit's (half-width from the corners' own lattice step, as the detector's last window
//! round sets it, and the same band half-width) and is placed again from the fit when the fit
//! moved its centre pixel or its blur moved the band by 0.5 px or more, as the detector's final
//! pass does.
//!
//! The same checks make a tracked corner trustworthy as a detected one:
//! - every fit passes the refiner's own checks (the corner stayed within half its half-width of
//!   the start, plausible blur, contrast above 10 of its standard uncertainties), else the whole
//!   tracked detection fails at that corner;
//! - neighbours stay more than a quarter of the local step apart (no fit slid onto its
//!   neighbour's junction);
//! - each corner is the junction of its label: its fit has the previous fit's polarity (the
//!   sign of the contrast) and edges turned by less than 45° from the previous fit's (a jump by
//!   one square puts every corner on a junction of the other polarity);
//! - the verification of the detector (`verify`) runs unchanged: fit chi-square against the
//!   board's noise, local homography of the neighbours (position and edge directions), label
//!   polarity against the board's majority. Its flags are what the whole-frame detector would
//!   give for the same fits, so a newly flagged corner is reported flagged with its sigma
//!   raised, as there; but a new polarity flag, or more than [`MAX_NEW_FLAGS`] newly flagged
//!   corners (each test flags 1e-3 of the corners by chance), refuses the tracked detection;
//! - the labels are those of the previous detection, which must be a complete, unambiguous
//!   detection of this board in row-major order;
//! - the square size (median local step of the refined corners) within 20 % of the previous.
//!
//! Any failure is a [`TrackFailure`] and the caller searches the whole frame
//! ([`crate::tracking`] does, and keeps its periodic whole-frame check: a second board or an
//! occluder that does not touch a corner's window is not seen here).
//!
//! No heap: the corners are refined in place in the caller's slice (the previous detection in,
//! this frame's out; after a failure its contents are unspecified), with about 7 KB of stack per
//! call (per-corner steps and flags of up to 32 × 32 corners) and the eleven-parameter kernels'
//! buffers ([`ExtWorkspace`], about 12 KB, reused by every corner) beyond the fit's own 11 KB.

use super::fastfit::ExtWorkspace;
use super::model::{CornerModel, Disc};
use super::refine::{
    BAND_SETTLE_PX, CornerFit, EXT_SIGMA_RATIO, RefineFailure, check_pass, contrast_gradient, corner_of, extended_step,
    fit_once, norm2, refined_step, window_half_width, window_without,
};
use super::verify::{self, CornerQuality};
use super::{Board, Corner, Detection, MAX_SIDE};
use crate::image::{ImageView, Pixel};
use crate::math::sqrt;
use core::f64::consts::FRAC_1_SQRT_2;

/// A tracked fit stops when the Gauss–Newton step moves the geometry (corner, edge ends, blur)
/// by less than this, px. The step is applied when the fit stops, so what remains is of the
/// order of its square over the blur scale (about 1e-6 px), far below the smallest corner sigma
/// the detector reports (0.0018 px on the instrument's 12-bit frames at 5 m): measured with
/// this stop and with the whole-frame detector's 1e-5 px, `acv-sim/tests/tracking.rs` prints
/// the same differences from the whole-frame corners to three digits (3.66e-4 and 4.81e-4 px).
pub const TRACK_TOL_PX: f64 = 1e-3;

/// Most window placements per corner (the first, and re-fits when the fit moved its window).
const MAX_PLACEMENTS: usize = 3;

/// A tracked corner is one Gauss–Newton step of the eleven-parameter model (see
/// [`single_step`]) when what that step leaves, of the order of its square over the blur
/// (`δ²/s`), is at most this share of the corner's own standard uncertainty.
const ONE_STEP_SHARE: f64 = 0.1;

/// Most corners the verification may flag anew (see [`track`]) before the tracked detection is
/// refused.
pub const MAX_NEW_FLAGS: usize = 2;

/// Largest relative change of the square size between the previous detection and this one.
pub const MAX_SCALE_CHANGE: f64 = 0.2;

/// Why a tracked detection was not made (the caller then searches the whole frame).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum TrackFailure {
    /// The previous detection cannot be tracked: not a complete, unambiguous detection of this
    /// board (count, labels out of row-major order), or the output slice is too short.
    InvalidPrevious,
    /// The fit of corner `(i, j)` failed (see [`RefineFailure`]).
    Fit {
        /// `i` of the corner.
        i: u16,
        /// `j` of the corner.
        j: u16,
        /// What was wrong with the fit.
        reason: RefineFailure,
    },
    /// The fit of corner `(i, j)` converged with the other polarity or with an edge turned by
    /// 45° or more from the previous fit: not the junction of the previous label.
    Label {
        /// `i` of the corner.
        i: u16,
        /// `j` of the corner.
        j: u16,
    },
    /// The verification flagged corner `(i, j)` with `flags` ([`CornerQuality`]) that the
    /// previous detection did not have: a polarity flag, or more than [`MAX_NEW_FLAGS`] newly
    /// flagged corners (the first of them).
    Flagged {
        /// `i` of the corner.
        i: u16,
        /// `j` of the corner.
        j: u16,
        /// The new flags.
        flags: u8,
    },
    /// The square size changed by more than [`MAX_SCALE_CHANGE`].
    Scale,
}

impl core::fmt::Display for TrackFailure {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            TrackFailure::InvalidPrevious => write!(f, "the previous detection cannot be tracked"),
            TrackFailure::Fit { i, j, reason } => write!(f, "tracked fit of corner ({i}, {j}) failed: {reason}"),
            TrackFailure::Flagged { i, j, flags } => {
                write!(f, "tracked corner ({i}, {j}) newly flagged ({flags:#04x})")
            }
            TrackFailure::Label { i, j } => write!(f, "tracked corner ({i}, {j}) is not the previous junction"),
            TrackFailure::Scale => write!(f, "the square size changed by more than 20 %"),
        }
    }
}

impl core::error::Error for TrackFailure {}

/// Median over up to 64 evenly sampled corners of the shorter local lattice step of the refined
/// corners, px (`None` when no corner has neighbours).
fn median_step(corners: &[Corner], board: Board) -> Option<f64> {
    const SAMPLES: usize = 64;
    let mut steps = [0.0f64; SAMPLES];
    let n = board.corners();
    let mut ns = 0usize;
    for k in 0..n {
        if k * SAMPLES / n >= ns
            && let Some(step) = refined_step(corners, board, k % board.cols, k / board.cols)
            && let Some(s) = steps.get_mut(ns)
        {
            *s = step;
            ns += 1;
        }
    }
    let used = steps.get_mut(..ns)?;
    used.sort_unstable_by(|a, b| a.total_cmp(b));
    used.get(ns / 2).copied()
}

/// One corner fitted from `from` in windows of half-width `half`, placed first around the
/// start and then around the fit until the fit stays in its window.
fn fit_corner<P: Pixel>(
    img: &ImageView<'_, P>,
    from: &Start,
    half: i64,
    band_px: f64,
    fixed: bool,
    ws: &mut ExtWorkspace,
) -> Result<CornerFit, RefineFailure> {
    let s_limit = if fixed { f64::INFINITY } else { half as f64 };
    let start = &from.model;
    let mut win = window_without(img, start, half, start.s, from.exclude);
    if band_px > 0.0 {
        win.band = band_px.min(half as f64);
    }
    if start.a != 0.0
        && let Some(f) = single_step(img, from, win, half, s_limit, fixed, ws)
    {
        return Ok(f);
    }
    // The levels are the previous fit's (solved for again when there are none).
    let levels = start.a == 0.0;
    let mut f = fit_once(img, *start, win, levels, TRACK_TOL_PX, fixed)?;
    check_pass(&f, start, half as f64, s_limit)?;
    for _ in 1..MAX_PLACEMENTS {
        let next = window_without(img, &f.model, half, f.model.s, from.exclude);
        if next.x0 == win.x0 && next.y0 == win.y0 && crate::math::abs(next.band - win.band) < BAND_SETTLE_PX {
            break;
        }
        let mut model = f.model;
        // The levels refer to the window centre, which moved.
        model.m += model.gx * (next.x0 - win.x0) as f64 + model.gy * (next.y0 - win.y0) as f64;
        f = fit_once(img, model, next, false, TRACK_TOL_PX, fixed)?;
        check_pass(&f, start, half as f64, s_limit)?;
        win = next;
    }
    // The whole-frame refiner's last step (the contrast's gradient across the window), so that
    // a tracked corner is the same estimate as the whole frame's.
    Ok(contrast_gradient(img, f, &win, fixed))
}

/// The corner as one Gauss–Newton step of the eleven-parameter model (the nine of the junction
/// and the contrast gradient, as the whole-frame refiner's last step, [`contrast_gradient`]) from
/// the start, which is the previous frame's eleven-parameter fit moved by the prediction: one
/// evaluation of the model per corner instead of the nine-parameter fit's one or two and the
/// contrast step's one. The step is the result when what it leaves is negligible: of the order
/// of `δ²/s` for a step `δ` (px of geometry) at blur `s` (the Jacobian changes on the scale of
/// `s`; measured 0.4–0.9 of it, `tests::one_step_leaves_less_than_the_square_of_the_step_over_the_blur`),
/// at most [`ONE_STEP_SHARE`] of the corner's sigma (`δ` ≤ 0.017 px for σ = 0.003 px at
/// `s` = 1 px: a still board's noise, a prediction off by a hundredth of a pixel); the
/// estimate is then the eleven-parameter fit's to a few hundredths of its sigma, as the whole
/// frame's is. The window is placed
/// again from the step when it moved the centre pixel or the band, as the full path does. A
/// larger step, a sigma more than [`EXT_SIGMA_RATIO`] times the previous corner's (a window
/// that does not determine the gradient, where the whole frame keeps the nine-parameter fit), a
/// failed check or singular normal equations return `None`, and the corner takes the full path
/// (nine-parameter fit, then the contrast step).
fn single_step<P: Pixel>(
    img: &ImageView<'_, P>,
    from: &Start,
    win: crate::chessboard::model::Window,
    half: i64,
    s_limit: f64,
    fixed: bool,
    ws: &mut ExtWorkspace,
) -> Option<CornerFit> {
    let (start, prev_sigma_px) = (&from.model, from.prev_sigma_px);
    let (mut model, mut h, mut win) = (from.model, from.contrast_gradient, win);
    for _ in 0..MAX_PLACEMENTS {
        let st = extended_step(img, &win, &model, h, fixed, true, ws)?;
        let d = st.geometry_px(&win);
        let sigma = sqrt(0.5 * (st.sigma_xy[0] * st.sigma_xy[0] + st.sigma_xy[1] * st.sigma_xy[1]));
        if !(d * d <= ONE_STEP_SHARE * sigma * model.s && sigma <= EXT_SIGMA_RATIO * prev_sigma_px) {
            return None;
        }
        let (ox, oy) = img.origin();
        let base = CornerFit {
            model,
            sigma_xy: st.sigma_xy,
            noise: st.noise,
            sigma_a: st.sigma_a,
            sigma_theta: st.sigma_theta,
            pixels: st.pixels,
            half_window_px: half as u16,
            band_px: win.band,
            centre_px: [win.x0 + ox as i64, win.y0 + oy as i64],
            contrast_gradient: h,
            fallback: fixed,
            exclude: from.exclude,
            excluded_px: from.excluded_px,
        };
        let f = st.apply(&base, &model, h);
        check_pass(&f, start, half as f64, s_limit).ok()?;
        let next = window_without(img, &f.model, half, f.model.s, from.exclude);
        if next.x0 == win.x0 && next.y0 == win.y0 && crate::math::abs(next.band - win.band) < BAND_SETTLE_PX {
            return Some(f);
        }
        (model, h) = rereferenced(
            &f.model,
            f.contrast_gradient,
            (next.x0 - win.x0) as f64,
            (next.y0 - win.y0) as f64,
        );
        win = next;
    }
    None
}

/// `model` and the contrast gradient `h` with their levels referred to a window centre moved by
/// `(dx, dy)` px: `m + g·Δ`, and the contrast `a (1 + h·Δ)` with `h / (1 + h·Δ)`, the same
/// model of the pixels.
fn rereferenced(model: &CornerModel, h: [f64; 2], dx: f64, dy: f64) -> (CornerModel, [f64; 2]) {
    let k = 1.0 + h[0] * dx + h[1] * dy;
    let mut m = *model;
    m.m += m.gx * dx + m.gy * dy;
    if !(k > 0.0) {
        // A gradient that reverses the contrast within a window's move is no gradient to carry.
        return (m, [0.0; 2]);
    }
    m.a *= k;
    (m, [h[0] / k, h[1] / k])
}

/// The start model of a corner of the previous detection moved by `shift_px`, and its contrast
/// gradient: its geometry, blur, levels and gradient as fitted (referred to the pixel nearest the
/// new position, the window centre of the first placement).
fn start_of(c: &Corner, shift_px: (f64, f64)) -> Start {
    let (cx, cy) = (c.x + shift_px.0, c.y + shift_px.1);
    let [m, a, gx, gy] = c.quality.levels.map(|v| v as f64);
    let (dx, dy) = (
        libm::round(cx) - c.quality.centre[0] as f64,
        libm::round(cy) - c.quality.centre[1] as f64,
    );
    let model = CornerModel {
        cx,
        cy,
        theta1: c.quality.theta[0] as f64,
        theta2: c.quality.theta[1] as f64,
        s: c.quality.blur as f64,
        m,
        a,
        gx,
        gy,
    };
    let (model, contrast_gradient) = rereferenced(&model, c.quality.contrast.map(|v| v as f64), dx, dy);
    Start {
        model,
        contrast_gradient,
        prev_sigma_px: c.sigma_px,
        // The excluded disc is on the board (a mirror, a highlight): it moves with the corner.
        exclude: c.quality.exclude.map(|d| Disc {
            cx: d.cx + shift_px.0,
            cy: d.cy + shift_px.1,
            ..d
        }),
        excluded_px: c.quality.excluded_px as usize,
    }
}

/// Where a tracked corner's fit starts (see [`start_of`]).
struct Start {
    /// The previous fit's model moved by the shift.
    model: CornerModel,
    /// Its contrast gradient, per px.
    contrast_gradient: [f64; 2],
    /// The previous corner's sigma, px.
    prev_sigma_px: f64,
    /// The pixels its fit left out (full-frame px), moved with it, and how many there were.
    exclude: Option<Disc>,
    excluded_px: usize,
}

/// Refine the corners of the previous detection `prev` (in `corners`, row-major, as
/// [`super::detect`] wrote them) on `img`, each started at its previous position moved by
/// `shift_px` (full-frame px): see the module documentation. On success `corners` holds this
/// frame's corners with the previous labels, verified, and the returned detection describes
/// them (`decimation`, `trimmed`, `ambiguous` and `inverted` carried over; `square_px` the
/// previous one scaled by the change of the corners' median step).
pub fn track<P: Pixel>(
    img: &ImageView<'_, P>,
    board: Board,
    prev: &Detection,
    shift_px: (f64, f64),
    corners: &mut [Corner],
) -> Result<Detection, TrackFailure> {
    let n = board.corners();
    if board.cols < 2
        || board.rows < 2
        || board.cols > MAX_SIDE
        || board.rows > MAX_SIDE
        || prev.count != n
        || prev.ambiguous
        || corners.len() < n
        || !(shift_px.0.is_finite() && shift_px.1.is_finite())
    {
        return Err(TrackFailure::InvalidPrevious);
    }
    let corners = corners.get_mut(..n).ok_or(TrackFailure::InvalidPrevious)?;
    let labelled = corners
        .iter()
        .enumerate()
        .all(|(k, c)| c.i as usize == k % board.cols && c.j as usize == k / board.cols);
    if !labelled {
        return Err(TrackFailure::InvalidPrevious);
    }
    // What the previous detection says before it is overwritten: each corner's shorter local
    // lattice step (its window half-width follows from it, as the detector's last window round
    // sets it), its flags, and the board's median step.
    let mut steps = [0.0f32; MAX_SIDE * MAX_SIDE];
    let mut flags = [0u8; MAX_SIDE * MAX_SIDE];
    for (k, c) in corners.iter().enumerate() {
        let step = refined_step(corners, board, k % board.cols, k / board.cols).ok_or(TrackFailure::InvalidPrevious)?;
        if let (Some(s), Some(f)) = (steps.get_mut(k), flags.get_mut(k)) {
            *s = step as f32;
            *f = c.quality.flags;
        }
    }
    let prev_step = median_step(corners, board).ok_or(TrackFailure::InvalidPrevious)?;

    // Each corner starts at the shift its predecessor (row-major) was found at: what the
    // prediction missed (an acceleration, a turn) is then fitted once, not 54 times.
    let mut shift = shift_px;
    let mut ws = ExtWorkspace::new();
    for (k, c) in corners.iter_mut().enumerate() {
        let (i, j) = (k % board.cols, k / board.cols);
        let half = window_half_width(steps.get(k).copied().unwrap_or(0.0) as f64);
        let fixed = c.quality.has(CornerQuality::FALLBACK);
        let start = start_of(c, shift);
        let fit = fit_corner(img, &start, half, c.quality.band as f64, fixed, &mut ws).map_err(|reason| {
            TrackFailure::Fit {
                i: i as u16,
                j: j as u16,
                reason,
            }
        })?;
        // The same junction: its polarity and its edges where they were (a fit that turned an
        // edge by a right angle or more, or flipped the contrast, is on another junction or on
        // the same one described the other way round; either way not the previous label).
        let turned = |a: f64, b: f32| {
            crate::math::abs(crate::math::sin(a - b as f64)) > FRAC_1_SQRT_2 || crate::math::cos(a - b as f64) < 0.0
        };
        if (fit.model.a < 0.0) != (c.quality.levels[1] < 0.0)
            || turned(fit.model.theta1, c.quality.theta[0])
            || turned(fit.model.theta2, c.quality.theta[1])
        {
            return Err(TrackFailure::Label {
                i: i as u16,
                j: j as u16,
            });
        }
        shift = (fit.model.cx - c.x, fit.model.cy - c.y);
        *c = corner_of(i, j, &fit);
    }

    // The window half-widths from this frame's corners (the detector's window round): a corner
    // whose half-width changed (the board came nearer or turned) is fitted again in its own.
    let mut want = [0u16; MAX_SIDE * MAX_SIDE];
    for (k, w) in want.iter_mut().enumerate().take(n) {
        if let Some(step) = refined_step(corners, board, k % board.cols, k / board.cols) {
            *w = window_half_width(step) as u16;
        }
    }
    for (k, c) in corners.iter_mut().enumerate() {
        let w = want.get(k).copied().unwrap_or(0);
        if w == 0 || w == c.half_window_px {
            continue;
        }
        let (i, j) = (k % board.cols, k / board.cols);
        let fixed = c.quality.has(CornerQuality::FALLBACK);
        let start = start_of(c, (0.0, 0.0));
        let fit = fit_corner(img, &start, w as i64, c.quality.band as f64, fixed, &mut ws).map_err(|reason| {
            TrackFailure::Fit {
                i: i as u16,
                j: j as u16,
                reason,
            }
        })?;
        *c = corner_of(i, j, &fit);
    }

    // No two neighbours on one junction.
    for k in 0..n {
        let (i, j) = (k % board.cols, k / board.cols);
        let (Some(c), Some(&min_step)) = (corners.get(k).copied(), steps.get(k)) else {
            continue;
        };
        for (ni, nj) in [(i + 1, j), (i, j + 1)] {
            if ni >= board.cols || nj >= board.rows {
                continue;
            }
            if let Some(o) = corners.get(nj * board.cols + ni)
                && !(norm2((o.x - c.x, o.y - c.y)) > 0.25 * min_step as f64)
            {
                return Err(TrackFailure::Fit {
                    i: ni as u16,
                    j: nj as u16,
                    reason: RefineFailure::Moved,
                });
            }
        }
    }

    let flagged = verify::verify(corners, board).map_err(|(i, j, reason)| TrackFailure::Fit { i, j, reason })?;
    // The verification's flags are what the whole-frame detector would give for the same fits
    // (each test's false alarms, 1e-3 per corner and test, included): a newly flagged corner is
    // reported flagged with its sigma raised, as there. A new polarity flag (the label's parity)
    // and more than MAX_NEW_FLAGS newly flagged corners (by chance: probability below 1e-3 on
    // a 54-corner board) say that something changed on the board: refused.
    let mut new_count = 0usize;
    let mut first_new = None;
    for (k, c) in corners.iter().enumerate() {
        let new = c.quality.flags & !flags.get(k).copied().unwrap_or(0);
        if new & CornerQuality::LABEL != 0 {
            return Err(TrackFailure::Flagged {
                i: c.i,
                j: c.j,
                flags: new,
            });
        }
        if new != 0 {
            new_count += 1;
            first_new = first_new.or(Some((c.i, c.j, new)));
        }
    }
    if new_count > MAX_NEW_FLAGS
        && let Some((i, j, flags)) = first_new
    {
        return Err(TrackFailure::Flagged { i, j, flags });
    }
    let step = median_step(corners, board).ok_or(TrackFailure::Scale)?;
    let ratio = step / prev_step;
    if !((1.0 - MAX_SCALE_CHANGE)..=(1.0 / (1.0 - MAX_SCALE_CHANGE))).contains(&ratio) {
        return Err(TrackFailure::Scale);
    }
    let var: f64 = corners.iter().map(|c| c.sigma_px * c.sigma_px).sum();
    Ok(Detection {
        count: n,
        square_px: prev.square_px * ratio,
        rms_sigma_px: sqrt(var / n as f64),
        flagged,
        ..*prev
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::chessboard::refine::tests::{frame, junctions};
    use crate::chessboard::refine::{FINAL_TOL_PX, window_for};
    extern crate std;

    /// Levels and contrast gradient referred to a moved window centre describe the same pixels:
    /// `m + g·p + a (1 + h·p) E` about the old centre equals the same about the new one, at
    /// pixels across the window.
    #[test]
    fn rereferenced_levels_describe_the_same_pixels() {
        let truth = junctions()[0];
        let h = [0.004, -0.003];
        let (dx, dy) = (3.0, -2.0);
        let (moved, h2) = rereferenced(&truth, h, dx, dy);
        let (p0, p1) = (truth.prepare(), moved.prepare());
        let (x0, y0) = (50.0, 50.0);
        for (x, y) in [(20.0, 70.0), (50.3, 49.6), (80.0, 35.0), (61.0, 52.0)] {
            let (mu0, g0) = p0.eval(x, y, x0, y0);
            let (mu1, g1) = p1.eval(x, y, x0 + dx, y0 + dy);
            let v0 = mu0 + truth.a * (h[0] * (x - x0) + h[1] * (y - y0)) * g0[6];
            let v1 = mu1 + moved.a * (h2[0] * (x - x0 - dx) + h2[1] * (y - y0 - dy)) * g1[6];
            assert!((v0 - v1).abs() < 1e-9 * v0.abs(), "at ({x}, {y}): {v0} vs {v1}");
        }
    }

    /// What one Gauss–Newton step of the eleven-parameter model leaves, from a start `δ` away
    /// from the model's optimum, against the `δ²/s` that [`single_step`] accepts it by: on a
    /// junction with a contrast gradient (±8 % across the window) and noise, from starts 0.005
    /// to 0.1 px off in position (and the angles and blur moved alike), the remaining error is
    /// below `δ²/s` every time (measured: 0.41–0.86 of it, above the `f32` sums' floor of about 1e-5 px).
    #[test]
    fn one_step_leaves_less_than_the_square_of_the_step_over_the_blur() {
        for truth in junctions() {
            let s = truth.s;
            let h = [0.002, -0.0015];
            let data = frame(&truth, h, 40.0);
            let img = ImageView::packed(&data, 101, 101).unwrap();
            let win = window_for(&img, &truth, 30, truth.s);
            // The optimum: the nine-parameter fit, then eleven-parameter steps to convergence.
            let f = fit_once(&img, truth, win, false, FINAL_TOL_PX, false).unwrap();
            let (mut opt, mut oh) = (f.model, [0.0; 2]);
            for _ in 0..10 {
                let st = extended_step(&img, &win, &opt, oh, false, true, &mut ExtWorkspace::new()).unwrap();
                let g = st.apply(&f, &opt, oh);
                (opt, oh) = (g.model, g.contrast_gradient);
            }
            let last = extended_step(&img, &win, &opt, oh, false, true, &mut ExtWorkspace::new()).unwrap();
            assert!(
                last.geometry_px(&win) < 1e-5,
                "not converged: {}",
                last.geometry_px(&win)
            );
            for delta in [0.005, 0.01, 0.02, 0.05, 0.1] {
                let start = CornerModel {
                    cx: opt.cx + 0.8 * delta,
                    cy: opt.cy - 0.6 * delta,
                    theta1: opt.theta1 + 0.5 * delta / 30.0,
                    theta2: opt.theta2 - 0.5 * delta / 30.0,
                    s: opt.s + 0.5 * delta,
                    ..opt
                };
                let st = extended_step(&img, &win, &start, oh, false, true, &mut ExtWorkspace::new()).unwrap();
                let g = st.apply(&f, &start, oh);
                let err = libm::hypot(g.model.cx - opt.cx, g.model.cy - opt.cy);
                let d = st.geometry_px(&win);
                std::println!(
                    "s {s}: delta {delta} px, step {d:.4} px, left {err:.2e} px = {:.3} of d^2/s, sigma {:.4} px",
                    err / (d * d / s),
                    g.sigma_xy[0]
                );
                // Below 1e-5 px the f32 sums' resolution is the floor (the converged step above).
                assert!(
                    err < d * d / s + 1e-5,
                    "s {s} delta {delta}: left {err:e} px, step {d} px"
                );
            }
        }
    }
}
