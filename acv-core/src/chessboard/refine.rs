//! Sub-pixel corner refinement by a maximum-likelihood fit of an X-junction model.
//!
//! Near an inner corner a printed chessboard seen through a lens is two straight edges crossing,
//! blurred by the optics and the pixel area. The model of the grey value at pixel centre `p` is
//!
//! ```text
//! μ(p) = m + g · (p − p₀) + a · E(d₁ / s) · E(d₂ / s),   E(z) = erf(z / √2),
//! d_k = n_k · (p − c),  n_k = (−sin θ_k, cos θ_k)
//! ```
//!
//! with nine parameters: the corner `c = (cx, cy)`, the line directions `θ₁, θ₂`, the edge blur
//! `s` (Gaussian PSF and pixel area together), the mean level `m`, a linear illumination gradient
//! `g` about the window centre `p₀`, and the half contrast `a`. It is exact for a Gaussian blur of
//! perpendicular edges and a very good approximation otherwise; above all it is point-symmetric
//! about `c` like the image it describes, so model errors do not move the fitted corner — the fit
//! has none of the pixel-locking bias of gradient-orthogonality refiners (e.g. OpenCV's
//! `cornerSubPix`). Least squares on this model is the maximum-likelihood estimate under Gaussian
//! noise, which reaches the Cramér–Rao bound; the bound for a given model and noise is
//! [`corner_crb`] (the inverse Fisher information of the same pixels).
//!
//! The window is a square of half-width `W = 0.45 ×` the shorter local lattice step (so it never
//! reaches a neighbouring corner), limited to 3..=40 px; only pixels within a band of `4 s + 2` px
//! (at least 4) of either edge take part: elsewhere the model is flat and carries no information
//! about the corner. The fit runs twice: first with the band of a 1 px blur around the start (it
//! only has to come close) — on the detector's box-averaged working image when the frame was
//! decimated, `d²` times fewer pixels ([`refine_corner_from`]) — then at full resolution with the
//! window recentred on that result and the band of the fitted blur.
//!
//! When this full model fails (on sharpened photographs the fitted blur runs down to 0.1 px,
//! where the cost is too ragged in the corner position for the solver to settle), the corner is
//! fitted again with the blur held fixed, at `FALLBACK_BLURS_PX` in turn, and the fit says so
//! ([`CornerFit::fallback`], flagged [`CornerQuality::FALLBACK`] by the detector); only a corner
//! no model fits is refused.
//!
//! The fit evaluates the model in `f32` SIMD lanes over runs of pixels ([`super::fastfit`]); this
//! module keeps the exact `f64` model for the Cramér–Rao bound, and a unit test checks that the
//! two give the same normal equations. The solver is Levenberg–Marquardt with trial
//! steps evaluated with their gradient, `JᵀJ` kept for steps far below the blur scale, and
//! convergence tests suited to the `f32` cost's resolution (`solve`).

use nalgebra::{SMatrix, SVector};

use super::candidates::Small;
use super::fastfit::{self, Runs, Source};
use super::identify::Labelling;
use super::model::{CornerModel, Disc, Window};
use super::verify::CornerQuality;
use super::{Board, ChessboardError, Corner, Detection, MAX_SIDE};
use crate::image::{ImageView, Pixel};
use crate::lm::{self, Accumulator, InvalidState, Problem};
use crate::math::{cos, sin, sqrt};

struct Fit<'a, P: Pixel> {
    img: &'a ImageView<'a, P>,
    win: Window,
}

impl<P: Pixel> Fit<'_, P> {
    /// Every pixel of the window's runs (see [`Runs`]) in full-frame coordinates with its value.
    fn for_each(&self, mut f: impl FnMut(f64, f64, f64)) {
        let (ox, oy) = self.img.origin();
        let runs = Runs::new(self.img, &self.win);
        for run in runs.as_slice() {
            let row = self.img.row(run.y as usize);
            let y = (run.y as usize + oy) as f64;
            for x in run.x..run.x + run.n {
                if let Some(p) = row.get(x as usize) {
                    f((x as usize + ox) as f64, y, p.to_f64());
                }
            }
        }
    }
}

impl<P: Pixel> Problem<9> for Fit<'_, P> {
    type State = SVector<f64, 9>;

    fn evaluate(&self, v: &SVector<f64, 9>, acc: &mut Accumulator<9>) -> Result<(), InvalidState> {
        let model = CornerModel::from_vec(v);
        if !(model.s > 0.05) || !v.iter().all(|x| x.is_finite()) {
            return Err(InvalidState);
        }
        let m = model.prepare();
        let (ox, oy) = self.img.origin();
        let (x0, y0) = ((self.win.x0 + ox as i64) as f64, (self.win.y0 + oy as i64) as f64);
        let want = acc.want_jacobian();
        self.for_each(|x, y, obs| {
            if want {
                let (mu, j) = m.eval(x, y, x0, y0);
                acc.push(
                    &SVector::<f64, 1>::new(mu - obs),
                    &SMatrix::<f64, 1, 9>::from_row_slice(j.as_slice()),
                );
            } else {
                acc.push_residual(&SVector::<f64, 1>::new(m.value(x, y, x0, y0) - obs));
            }
        });
        Ok(())
    }

    fn retract(&self, v: &SVector<f64, 9>, d: &SVector<f64, 9>) -> SVector<f64, 9> {
        v + d
    }

    /// The model's value needs the error functions anyway; its gradient adds one exponential
    /// and the rank-one update, so trial steps are evaluated with it and an accepted trial costs
    /// no second pass.
    fn jacobian_in_trials(&self) -> bool {
        true
    }

    /// Steps measured by how far they move the model's geometry, in px: the corner, the edge
    /// ends at the window border (angle × half-width) and the blur. Levels and gradients do not
    /// count: the fit is converged when the geometry has stopped moving.
    fn step_size(&self, _v: &SVector<f64, 9>, d: &SVector<f64, 9>) -> f64 {
        let w = self.win.half as f64;
        let mut m = crate::math::abs(d[0]).max(crate::math::abs(d[1]));
        m = m.max(crate::math::abs(d[2]) * w).max(crate::math::abs(d[3]) * w);
        m.max(crate::math::abs(d[4]))
    }
}

/// Why a corner fit was rejected.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum RefineFailure {
    /// Fewer than 16 usable pixels in the window (corner at the frame edge).
    TooFewPixels,
    /// The least-squares fit did not converge (why the solver stopped).
    NotConverged(crate::lm::Termination),
    /// The information matrix is singular (no structure in the window).
    Singular,
    /// The fitted corner left its window: the start was not near a corner.
    Moved,
    /// The fitted blur is implausible for the window.
    Blur,
    /// The X-junction's contrast is not significant (below 10 of its standard uncertainties).
    Contrast,
}

impl core::fmt::Display for RefineFailure {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            RefineFailure::TooFewPixels => write!(f, "fewer than 16 usable pixels in the corner's window"),
            RefineFailure::NotConverged(t) => write!(f, "the corner fit did not converge ({t:?})"),
            RefineFailure::Singular => write!(f, "the corner fit's information matrix is singular"),
            RefineFailure::Moved => write!(f, "the fitted corner left its window"),
            RefineFailure::Blur => write!(f, "the fitted blur is implausible for the window"),
            RefineFailure::Contrast => write!(f, "the corner's contrast is not significant"),
        }
    }
}

impl core::error::Error for RefineFailure {}

/// Fit result for one corner.
#[derive(Clone, Copy, Debug)]
pub struct CornerFit {
    /// The fitted model.
    pub model: CornerModel,
    /// Standard uncertainties of `cx`, `cy` (noise from the residuals), px.
    pub sigma_xy: [f64; 2],
    /// Residual standard deviation, grey levels.
    pub noise: f64,
    /// Standard uncertainty of the contrast `a`, grey levels.
    pub sigma_a: f64,
    /// Standard uncertainties of the edge directions `θ₁`, `θ₂`, rad.
    pub sigma_theta: [f64; 2],
    /// Pixels used.
    pub pixels: usize,
    /// Half-width of the window, px.
    pub half_window_px: u16,
    /// Half-width of the band around each edge the fit used, px.
    pub band_px: f64,
    /// The window's centre pixel (full-frame), to which the levels `m`, `gx`, `gy` refer.
    pub centre_px: [i64; 2],
    /// The contrast's gradient `h` across the window (the model `a (1 + h·(p − centre)) E₁E₂`,
    /// per px) of the eleven-parameter step (see [`contrast_gradient`]); zero when the
    /// nine-parameter fit is the result.
    pub contrast_gradient: [f64; 2],
    /// True when the full model did not converge and this is the fallback fit with the blur
    /// held fixed (see [`refine_corner`]); the detector flags such a corner
    /// [`CornerQuality::FALLBACK`].
    pub fallback: bool,
    /// The disc of pixels the fit left out (full-frame px), see [`Window::exclude`], and how
    /// many pixels of the window's band it took.
    pub exclude: Option<Disc>,
    /// Pixels of the band left out.
    pub excluded_px: usize,
}

/// Why the fit's own solver stopped without converging.
fn not_converged(t: crate::lm::Termination) -> RefineFailure {
    RefineFailure::NotConverged(t)
}

/// Size of a step in px of geometry: the corner, the edge ends at the window border (angle ×
/// half-width) and the blur. Levels and gradients do not count: the fit is converged when the
/// geometry has stopped moving.
fn step_size(d: &SVector<f64, 9>, half: f64) -> f64 {
    let mut m = crate::math::abs(d[0]).max(crate::math::abs(d[1]));
    m = m.max(crate::math::abs(d[2]) * half).max(crate::math::abs(d[3]) * half);
    m.max(crate::math::abs(d[4]))
}

/// Trial steps are evaluated without a new `JᵀJ` while the geometry has moved by less than this
/// fraction of the blur `s` since the current one was summed (see [`solve`]): `JᵀJ` changes on
/// the scale of `s`, so it is then within about 1 % of the one at the trial.
const HESSIAN_REUSE: f64 = 0.01;

/// Relative resolution of the `f32` evaluation's cost (observed rounding noise ~2e-7): a decrease
/// below it cannot be told from rounding. A promised decrease `Δc` below `COST_RESOLUTION · c`
/// means the optimum is within `√(2 Δc)` standard uncertainties, `√(1e-6 n)`: 0.04 σ for the
/// 1700 pixels of a typical window.
const COST_RESOLUTION: f64 = 1e-6;

/// Levenberg–Marquardt on the `f32` evaluation of [`fastfit`]: Marquardt's scaled damping with
/// Nielsen's update, like [`crate::lm`], with two changes for an evaluation whose cost is known to
/// about 1e-6 relative (`f32` model values and lane sums):
///
/// - **Convergence** is tested on the undamped Gauss–Newton step before any trial: when it moves
///   the geometry by less than `tol_px` (or than [`FAST_TOL_PX`] while the steps shrink at least
///   twentyfold per iteration), or the decrease it promises is below
///   [`COST_RESOLUTION`] of the cost, it is applied without another evaluation (its effect on
///   the normal equations, and so on the covariance, is of the order of the step).
/// - **Acceptance**: a trial counts as a decrease unless its cost rises by more than
///   `10 · COST_RESOLUTION` of the cost — below that the comparison is rounding, and a step that
///   small is well inside the region where the quadratic model holds.
/// - Trials that move the geometry by less than `HESSIAN_REUSE · s` in all (since the last
///   `JᵀJ`) sum only the gradient and the cost.
///
/// Returns the final model and the normal equations of the last evaluated state.
fn solve<S: Source>(
    img: &S,
    runs: &Runs,
    win: &Window,
    start: CornerModel,
    tol_px: f64,
    fixed_blur: bool,
) -> Result<(CornerModel, fastfit::Normal), RefineFailure> {
    use crate::lm::Termination;
    const MAX_ITERATIONS: u32 = 60;
    const MAX_REJECTIONS: u32 = 12;
    let valid = |v: &SVector<f64, 9>| v[4] > 0.05 && v.iter().all(|x| x.is_finite());
    let mut ws = fastfit::Workspace::new();
    let mut eval = |v: &SVector<f64, 9>, hessian: bool| {
        if !valid(v) {
            return None;
        }
        let mut n = fastfit::evaluate(img, runs, win, &CornerModel::from_vec(v), hessian, &mut ws)?;
        if fixed_blur {
            // The blur is not a parameter: its row and column of the normal equations are
            // replaced by the identity, so every step leaves it where it is.
            n.jtr[4] = 0.0;
            for i in 0..9 {
                n.jtj[(4, i)] = 0.0;
                n.jtj[(i, 4)] = 0.0;
            }
            n.jtj[(4, 4)] = if hessian { 1.0 } else { 0.0 };
        }
        Some(n)
    };
    let half = win.half as f64;
    let mut state = start.to_vec();
    let mut cur = eval(&state, true).ok_or(not_converged(Termination::NonFinite))?;
    let mut lambda = 1e-4;
    let mut nu = 2.0;
    // Geometry moved since `cur.jtj` was evaluated, px.
    let mut drift = 0.0;
    // Size of the last accepted step, px (0: none yet).
    let mut last_size = 0.0;
    for _ in 0..MAX_ITERATIONS {
        let g = cur.jtr;
        // The undamped step (a whisker of damping keeps a flat direction solvable).
        let mut dmax = 0.0f64;
        for i in 0..9 {
            dmax = dmax.max(cur.jtj[(i, i)]);
        }
        if !(dmax > 0.0) {
            return Err(RefineFailure::Singular);
        }
        let mut diag = SVector::<f64, 9>::zeros();
        for i in 0..9 {
            diag[i] = cur.jtj[(i, i)].max(1e-15 * dmax);
        }
        let mut a = cur.jtj;
        for i in 0..9 {
            a[(i, i)] += 1e-12 * dmax;
        }
        if let Some(ch) = a.cholesky() {
            let gn = -ch.solve(&g);
            let promised = -0.5 * g.dot(&gn);
            let gn_size = step_size(&gn, half);
            // Fast contraction: what remains after this step is about ratio × step.
            let fast = gn_size <= FAST_TOL_PX.max(tol_px) && gn_size <= FAST_CONTRACTION * last_size;
            if valid(&(state + gn)) && (gn_size <= tol_px || fast || promised <= COST_RESOLUTION * cur.cost) {
                state += gn;
                return Ok((CornerModel::from_vec(&state), cur));
            }
        }
        let mut rejections = 0u32;
        loop {
            if rejections > MAX_REJECTIONS || lambda > 1e16 {
                return Err(not_converged(Termination::Singular));
            }
            let mut a = cur.jtj;
            for i in 0..9 {
                a[(i, i)] += lambda * diag[i];
            }
            let step = match a.cholesky() {
                Some(ch) => -ch.solve(&g),
                None => SVector::<f64, 9>::from_element(f64::NAN),
            };
            let trial_state = state + step;
            // While the geometry has moved by less than HESSIAN_REUSE · s since the current JᵀJ
            // was summed, it is kept: the trial sums only the gradient and the cost.
            let size = step_size(&step, half);
            let hessian = drift + size > HESSIAN_REUSE * state[4].max(0.3);
            let trial = if step.iter().all(|x| x.is_finite()) {
                eval(&trial_state, hessian).map(|mut t| {
                    if !hessian {
                        t.jtj = cur.jtj;
                    }
                    t
                })
            } else {
                None
            };
            if let Some(t) = trial {
                let predicted = -(g.dot(&step)) - 0.5 * step.dot(&(cur.jtj * step));
                let actual = cur.cost - t.cost;
                if predicted > 0.0 && actual > -10.0 * COST_RESOLUTION * cur.cost {
                    let rho = actual / predicted;
                    let f = 1.0 - (2.0 * rho - 1.0) * (2.0 * rho - 1.0) * (2.0 * rho - 1.0);
                    lambda = (lambda * f.max(1.0 / 3.0)).max(1e-12);
                    nu = 2.0;
                    state = trial_state;
                    cur = t;
                    last_size = size;
                    drift = if hessian { 0.0 } else { drift + size };
                    break;
                }
            }
            lambda *= nu;
            nu *= 2.0;
            rejections += 1;
        }
    }
    Err(not_converged(Termination::IterationLimit))
}

/// Fit the model in the window once, from `start` (its levels are solved for first when
/// `levels` is true), until the geometry moves by less than `tol_px`.
pub(super) fn fit_once<S: Source>(
    img: &S,
    start: CornerModel,
    win: Window,
    levels: bool,
    tol_px: f64,
    fixed_blur: bool,
) -> Result<CornerFit, RefineFailure> {
    let runs = Runs::new(img, &win);
    if runs.pixels() < 16 {
        return Err(RefineFailure::TooFewPixels);
    }
    let mut start = start;
    if levels {
        // Linear start for m and a (the geometry fixed, no gradient).
        let (m, a) = fastfit::linear_levels(img, &runs, &win, &start).ok_or(RefineFailure::TooFewPixels)?;
        start = CornerModel {
            m,
            a,
            gx: 0.0,
            gy: 0.0,
            ..start
        };
    }
    let (model, normal) = solve(img, &runs, &win, start, tol_px, fixed_blur)?;
    let n = normal.n;
    if n <= 9 {
        return Err(RefineFailure::TooFewPixels);
    }
    let noise2 = 2.0 * normal.cost / (n - 9) as f64;
    let cov = normal.jtj.try_inverse().ok_or(RefineFailure::Singular)?;
    let vx = cov[(0, 0)] * noise2;
    let vy = cov[(1, 1)] * noise2;
    if !(vx >= 0.0 && vy >= 0.0) {
        return Err(RefineFailure::Singular);
    }
    let va = (cov[(6, 6)] * noise2).max(0.0);
    let vt = [(cov[(2, 2)] * noise2).max(0.0), (cov[(3, 3)] * noise2).max(0.0)];
    Ok(CornerFit {
        model,
        sigma_xy: [sqrt(vx), sqrt(vy)],
        noise: sqrt(noise2),
        sigma_a: sqrt(va),
        sigma_theta: [sqrt(vt[0]), sqrt(vt[1])],
        pixels: n,
        half_window_px: win.half as u16,
        band_px: win.band,
        centre_px: [win.x0 + img.origin().0 as i64, win.y0 + img.origin().1 as i64],
        contrast_gradient: [0.0; 2],
        fallback: fixed_blur,
        exclude: win.exclude.map(|d| Disc {
            cx: d.cx + img.origin().0 as f64,
            cy: d.cy + img.origin().1 as f64,
            ..d
        }),
        excluded_px: if win.exclude.is_some() {
            Runs::new(img, &Window { exclude: None, ..win })
                .pixels()
                .saturating_sub(n)
        } else {
            0
        },
    })
}

/// Window half-width for a local lattice step (shorter side) in px.
pub fn window_half_width(step_px: f64) -> i64 {
    let w = (0.45 * step_px) as i64;
    w.clamp(3, 40)
}

/// The fit window around `model` (full-frame coordinates in the model; the window is in the
/// view's coordinates): half-width `half`, band `4 s + 2` px (at least 4, at most `half`).
pub fn window_for<S: Source>(img: &S, model: &CornerModel, half: i64, band_s: f64) -> Window {
    let band = (4.0 * band_s + 2.0).max(4.0).min(half as f64);
    let (ox, oy) = img.origin();
    Window {
        x0: libm::round(model.cx) as i64 - ox as i64,
        y0: libm::round(model.cy) as i64 - oy as i64,
        half,
        band,
        reference: CornerModel {
            cx: model.cx - ox as f64,
            cy: model.cy - oy as f64,
            ..*model
        },
        exclude: None,
    }
}

/// [`window_for`] with the pixels of `exclude` (full-frame px) left out.
pub(super) fn window_without<S: Source>(
    img: &S,
    model: &CornerModel,
    half: i64,
    band_s: f64,
    exclude: Option<Disc>,
) -> Window {
    let (ox, oy) = img.origin();
    Window {
        exclude: exclude.map(|d| Disc {
            cx: d.cx - ox as f64,
            cy: d.cy - oy as f64,
            ..d
        }),
        ..window_for(img, model, half, band_s)
    }
}

/// The Cramér–Rao bound for the window the refiner's final pass uses around `model` (see
/// [`corner_crb`]): `half_window_px` as reported in [`Corner`], `noise_sigma` the pixel noise.
pub fn corner_crb_for_window<P: Pixel>(
    img: &ImageView<'_, P>,
    model: CornerModel,
    half_window_px: u16,
    noise_sigma: f64,
) -> Option<[f64; 2]> {
    let win = window_for(img, &model, half_window_px as i64, model.s);
    corner_crb(img, model, win, noise_sigma)
}

/// The first pass only has to come close: its result places the final window and band.
const PASS1_TOL_PX: f64 = 1e-3;
/// The final pass stops when the Gauss–Newton step moves the geometry by less than this (two
/// orders of magnitude below the best corner uncertainty the tests see, 0.002 px) …
pub(super) const FINAL_TOL_PX: f64 = 1e-5;
/// … or by less than `FAST_TOL_PX` while the solver contracts fast: at most
/// `FAST_CONTRACTION` of the step before. The step is applied, and what remains is about the
/// contraction times the step, below 5e-5 px (typically 0.02 × 1e-3 = 2e-5 px, 1 % of 0.002 px).
/// Slowly converging fits (real photographs, contraction up to ~0.8) go on to `FINAL_TOL_PX`.
const FAST_TOL_PX: f64 = 1e-3;
/// See [`FAST_TOL_PX`].
const FAST_CONTRACTION: f64 = 0.05;

/// Refine one corner from a start model: two passes (the second recentred). `step_px` is the
/// shorter local lattice step.
pub fn refine_corner<P: Pixel>(
    img: &ImageView<'_, P>,
    start: CornerModel,
    step_px: f64,
) -> Result<CornerFit, RefineFailure> {
    refine_corner_from(img, None, start, step_px)
}

/// Smallest working-image window half-width (px) for which the first pass runs on the working
/// image.
const MIN_SMALL_HALF: i64 = 5;

/// Excess factor `k` of the blur a Gaussian-edge fit reports for an edge seen through a pixel
/// box: a Gaussian PSF `σ` integrated over a box of width `w` and fitted with an `erf` edge at
/// the pixel centres gives `s² = σ² + k · w²/12`, with `k` a function of the box's share of the
/// variance `f = (w²/12) / (σ² + w²/12)` only (the problem scales with `w`). `k = 1` would be
/// variance matching; the box's flat top makes the fitted edge wider (`k → 1.22` for a pure box).
/// Least-squares fits of the continuous profile over the fit's band (`4 s + 2` px), phases
/// averaged, give `k − 1` from 0.012 (`w = σ`) to 0.197 (`w = 10 σ`); the quadratic here matches
/// them to 8e-4 for `w ≥ 0.75 σ` (and tends to 0 with `f` below).
fn box_fit_excess(f: f64) -> f64 {
    1.0 + f * (0.1514 + 0.0773 * f)
}

/// The full-resolution blur `s²` (px²) that corresponds to a blur fitted on the working image
/// decimated by `d`, given as `fitted2 = (d s_d)²` in full-resolution px²: the PSF variance `σ²`
/// is solved from `fitted2 = σ² + k(f_d) d²/12` by fixed-point iteration (a contraction: its
/// derivative is `k'(f) f² ≤ 0.31`; six steps leave under 1e-3 of the box term), then
/// `s² = σ² + k(f_1)/12` is what the full-resolution fit reports for the same PSF (see
/// [`box_fit_excess`]). At `d = 3` and the benchmark's blur this is 2.6 % below the
/// variance-matched `√(fitted2 − (d² − 1)/12)`, so the final pass starts at its blur.
fn full_blur_from_box_fit(fitted2: f64, d: f64) -> f64 {
    let box_d = d * d / 12.0;
    let mut v = (fitted2 - box_d).max(0.01);
    for _ in 0..6 {
        v = (fitted2 - box_d * box_fit_excess(box_d / (v + box_d))).max(0.01);
    }
    let box_1 = 1.0 / 12.0;
    v + box_1 * box_fit_excess(box_1 / (v + box_1))
}

/// The checks every pass must pass: the corner stayed inside its window (within half its
/// half-width of the start), the blur is plausible for the window, and the X is there: its
/// contrast at least 10 of its own standard uncertainties (a featureless or edge-only window
/// fails this; a real, imperfect print passes easily).
pub(super) fn check_pass(f: &CornerFit, start: &CornerModel, half: f64, s_limit: f64) -> Result<(), RefineFailure> {
    let (dx, dy) = (f.model.cx - start.cx, f.model.cy - start.cy);
    if sqrt(dx * dx + dy * dy) > 0.5 * half {
        return Err(RefineFailure::Moved);
    }
    if !(f.model.s < s_limit) {
        return Err(RefineFailure::Blur);
    }
    if !(f.model.a.abs() > 10.0 * f.sigma_a) {
        return Err(RefineFailure::Contrast);
    }
    Ok(())
}

/// [`refine_corner`], with the first pass on the detector's box-averaged working image `small`
/// when there is one (decimation `d > 1`) and the window there is at least [`MIN_SMALL_HALF`]
/// px: the same model on `d²` times fewer pixels. The box average is a convolution with a
/// symmetric kernel, so the junction stays point-symmetric about the same corner and the first
/// pass is as unbiased as on the frame; it only has to place the final window. Blurs convert
/// as `(d s_d)² = s² + (d² − 1)/12` (`s_d` in working px; the box adds the variance of `d`
/// pixels to that of one): the start's blur goes to the working image that way (and sets the
/// band there), the fitted one comes back. The final pass is the full-resolution fit either way.
pub fn refine_corner_from<P: Pixel>(
    img: &ImageView<'_, P>,
    small: Option<&Small<'_>>,
    start: CornerModel,
    step_px: f64,
) -> Result<CornerFit, RefineFailure> {
    let half = window_half_width(step_px);
    let fallback = || {
        FALLBACK_BLURS_PX
            .iter()
            .find_map(|&s_px| fixed_blur(img, start, half, s_px).ok())
    };
    // A near-step full fit is kept unless it is degenerate against the fixed-blur fit.
    let choose = |f: CornerFit, g: Option<CornerFit>| match g {
        Some(g) if f.model.s < SHARP_PX && worst_sigma(&f) > DEGENERATE_RATIO * worst_sigma(&g) => g,
        _ => f,
    };
    match full_model(img, small, start, step_px) {
        Ok(f) if f.model.s >= SHARP_PX => Ok(f),
        Ok(f) => Ok(choose(f, fallback())),
        Err(primary) => {
            let g = fallback().ok_or(primary)?;
            Ok(match full_from(img, g, &start, half) {
                Some(f) => choose(f, Some(g)),
                None => g,
            })
        }
    }
}

/// The full model once more, from the fallback's converged fit: whether the full model
/// converges from the lattice start is decided on a knife's edge on sharpened photographs (the
/// same corner of the same frame rotated converges or does not), while from a start at the
/// corner it converges wherever the model has a minimum there. A corner the full model fits
/// from here is not a fallback, so the outcome does not depend on the start.
fn full_from<P: Pixel>(
    img: &ImageView<'_, P>,
    fallback: CornerFit,
    start: &CornerModel,
    half: i64,
) -> Option<CornerFit> {
    let win = window_for(img, &fallback.model, half, fallback.model.s);
    let f = fit_once(img, fallback.model, win, false, FINAL_TOL_PX, false).ok()?;
    check_pass(&f, start, half as f64, half as f64).ok()?;
    Some(settle(img, f, win, start, half, false))
}

/// A full-model fit with a blur below this (px) is sharper than the pixel box alone can make an
/// edge (`1/√12 = 0.29` px): a sharpened photograph, where the model is close to a step sampled
/// at pixel centres and its cost can be ragged in the corner position. Such a fit is compared
/// with the fixed-blur fallback (see [`DEGENERATE_RATIO`]).
const SHARP_PX: f64 = 0.2;
/// A near-step full-model fit (see [`SHARP_PX`]) whose position uncertainty exceeds this many
/// times the fixed-blur fit's is degenerate — the ragged cost let the solver stop anywhere
/// within pixels (measured: σ of 7–300 px against 0.03 px for the fixed blur on the same
/// corner), and whether it converges at all depends on the start, so on the frame's
/// orientation — and the fixed-blur fit is returned instead, flagged as the fallback. Sound
/// near-step fits on the real sets have σ within 1.5× of the fixed blur's; degenerate ones 100×.
const DEGENERATE_RATIO: f64 = 3.0;

/// The larger of a fit's two position uncertainties, px.
fn worst_sigma(f: &CornerFit) -> f64 {
    f.sigma_xy[0].max(f.sigma_xy[1])
}

/// The blurs (px) the fallback tries in turn, each held fixed: a sharp edge (a sharpened phone
/// photograph fits `s` of 0.1–0.2 px, where the full model's cost is too ragged in the corner
/// position for the solver to settle) and a strongly blurred one. The X-junction model is
/// point-symmetric about the corner whatever its blur, so a blur that is not the image's costs
/// efficiency (the fit's own residuals then raise its sigma), not bias.
const FALLBACK_BLURS_PX: [f64; 2] = [0.7, 2.5];

/// The fallback fit: the model with its blur fixed at `s_px`, at full resolution, in two passes
/// like the full model (the second recentred on the first).
fn fixed_blur<P: Pixel>(
    img: &ImageView<'_, P>,
    start: CornerModel,
    half: i64,
    s_px: f64,
) -> Result<CornerFit, RefineFailure> {
    let st = CornerModel { s: s_px, ..start };
    let win = window_for(img, &st, half, s_px);
    let f = fit_once(img, st, win, true, PASS1_TOL_PX, true)?;
    check_pass(&f, &start, half as f64, f64::INFINITY)?;
    let (ox, oy) = (img.origin().0 as f64, img.origin().1 as f64);
    let (ref_x, ref_y) = (win.x0 as f64 + ox, win.y0 as f64 + oy);
    let mut model = f.model;
    let win = window_for(img, &model, half, s_px);
    let (x0, y0) = (win.x0 as f64 + ox, win.y0 as f64 + oy);
    model.m += model.gx * (x0 - ref_x) + model.gy * (y0 - ref_y);
    let f = fit_once(img, model, win, false, FINAL_TOL_PX, true)?;
    check_pass(&f, &start, half as f64, f64::INFINITY)?;
    Ok(settle(img, f, win, &start, half, true))
}

/// Most re-fits [`settle`] makes before it keeps what it has.
const MAX_SETTLE: usize = 3;
/// A change of the band half-width (px) below which [`settle`] does not re-fit: the band's
/// outer pixels are `4 s + 2` px from both edges, where the model is flat to `e^{-8}` of its
/// contrast and carries no information about the corner.
pub(super) const BAND_SETTLE_PX: f64 = 0.5;
/// How far (px of geometry, see `step_size`) the fit may be from the model whose edges placed
/// its band before [`settle`] places the band again.
const REFERENCE_SETTLE_PX: f64 = 0.01;

/// The final pass made independent of where it started: the window of a final fit is placed by
/// the pass before it (the nearest pixel to the first pass's corner, the first pass's blur for
/// the band), which depends on the decimation's phase and on the lattice start, so the same
/// corner in a rotated or mirrored frame would be fitted on other pixels and land up to tenths
/// of a px elsewhere on real photographs (model mismatch makes a fit depend on its window). Here
/// the window is placed again from the final fit itself and, if that moved its centre pixel or
/// its band by [`BAND_SETTLE_PX`] or more, the fit is repeated on it (from where it converged:
/// one or two iterations), up to [`MAX_SETTLE`] times; the result is a fit whose window is its own,
/// the same whatever the start. A re-fit that fails its checks keeps the fit before it.
fn settle<P: Pixel>(
    img: &ImageView<'_, P>,
    mut f: CornerFit,
    mut win: Window,
    start: &CornerModel,
    half: i64,
    fixed: bool,
) -> CornerFit {
    let s_limit = if fixed { f64::INFINITY } else { half as f64 };
    for _ in 0..MAX_SETTLE {
        let next = Window {
            exclude: win.exclude,
            ..window_for(img, &f.model, half, f.model.s)
        };
        let (ox, oy) = (img.origin().0 as f64, img.origin().1 as f64);
        let reference = CornerModel {
            cx: win.reference.cx + ox,
            cy: win.reference.cy + oy,
            ..win.reference
        };
        let moved = step_size(&(f.model.to_vec() - reference.to_vec()), half as f64);
        if next.x0 == win.x0
            && next.y0 == win.y0
            && crate::math::abs(next.band - win.band) < BAND_SETTLE_PX
            && moved < REFERENCE_SETTLE_PX
        {
            break;
        }
        let mut model = f.model;
        // The levels refer to the window centre, which moved.
        model.m += model.gx * (next.x0 - win.x0) as f64 + model.gy * (next.y0 - win.y0) as f64;
        match fit_once(img, model, next, false, FINAL_TOL_PX, fixed) {
            Ok(g) if check_pass(&g, start, half as f64, s_limit).is_ok() => {
                f = g;
                win = next;
            }
            _ => break,
        }
    }
    contrast_gradient(img, f, &win, fixed)
}

/// Largest step (px of geometry, see `step_size`), in units of the fitted blur `s`, that
/// [`contrast_gradient`] applies: the model's Jacobian changes on the scale of `s`, so one
/// Gauss–Newton step of `δ` leaves an error of about `δ / s` of itself, here at most a tenth of
/// the correction. The renderer's frames need at most 0.063 s, sound fits on the real sets
/// 0.01–0.05 s; beyond it (measured: degenerate near-step fits, `s` < 0.2 px, asking for
/// steps of 1e2–1e6 px) the nine-parameter fit is kept with its sigma raised to cover the step.
const LINEAR_STEP: f64 = 0.1;

/// The fit extended by a linear gradient of the contrast, `a (1 + h·(p − p₀)) E₁E₂`: light falling
/// unevenly on the print (a ramp, vignetting) scales its bright and dark squares alike, so the
/// contrast varies across the window as the mean level does. The nine-parameter model's additive
/// gradient describes the mean's part only; the contrast's part is odd about the corner, like a
/// shift of the corner, and moves the fitted one: on the independent renderer's frames with a
/// light ramp and vignetting by 0.02–0.19 px, up to 17 of the nine-parameter sigma
/// (docs/front-end.md, "Independent renderer"). Here the two parameters `h` are solved for by
/// one Gauss–Newton step of the eleven-parameter model from the converged nine-parameter fit
/// (where `h = 0` and the gradient in the other nine is zero): the step's neglected second-order
/// term is of the order of (the step / the blur)², under 1 % of the corrected bias for the
/// 0.2 px / 2–3 px seen, and the step equals the full eleven-parameter fit to 0.001 px on the
/// renderer's frames (numpy prototype). The corner's covariance is that of the eleven-parameter
/// model (its position sigma 1–4 % above the nine-parameter one on those frames), with the noise
/// from the residuals the step predicts. Pixels, window and equivariance are the fit's own. A
/// step whose normal equations are singular or not finite keeps the nine-parameter fit.
pub(super) fn contrast_gradient<P: Pixel>(
    img: &ImageView<'_, P>,
    f: CornerFit,
    win: &Window,
    fixed: bool,
) -> CornerFit {
    let Some(st) = extended_step(
        img,
        win,
        &f.model,
        [0.0; 2],
        fixed,
        false,
        &mut fastfit::ExtWorkspace::new(),
    ) else {
        return f;
    };
    // A window that does not determine the gradient (its position sigma grows by more than
    // `EXT_SIGMA_RATIO`) keeps the nine-parameter fit: see `EXT_SIGMA_RATIO`.
    if !(st.worst_sigma() <= EXT_SIGMA_RATIO * worst_sigma(&f)) {
        return f;
    }
    // Outside the step's linear regime (see `LINEAR_STEP`) the eleven-parameter estimate is not
    // trusted and the nine-parameter corner is kept, its sigma covering the step.
    if !(st.geometry_px(win) <= LINEAR_STEP * f.model.s) {
        let bias2 = 0.5 * (st.d[0] * st.d[0] + st.d[1] * st.d[1]);
        return CornerFit {
            sigma_xy: [
                sqrt(f.sigma_xy[0] * f.sigma_xy[0] + bias2),
                sqrt(f.sigma_xy[1] * f.sigma_xy[1] + bias2),
            ],
            ..f
        };
    }
    st.apply(&f, &f.model, [0.0; 2])
}

/// One Gauss–Newton step of the eleven-parameter model (the nine of [`CornerModel`] and the
/// contrast gradient `h`) from `model` and `h` in the window `win`, with the covariance of the
/// eleven-parameter model and the noise from the residuals the step predicts.
pub(super) struct ExtStep {
    /// The step, in the order of [`CornerModel`] then `hx`, `hy`.
    pub d: SVector<f64, { fastfit::EXT }>,
    /// Standard uncertainties of `cx`, `cy`, px.
    pub sigma_xy: [f64; 2],
    /// Residual standard deviation after the step, grey levels.
    pub noise: f64,
    /// Standard uncertainty of the contrast `a`.
    pub sigma_a: f64,
    /// Standard uncertainties of the edge directions, rad.
    pub sigma_theta: [f64; 2],
    /// Pixels used.
    pub pixels: usize,
}

/// Largest growth of a corner's position sigma from the nine-parameter fit to the eleven-parameter
/// step that [`contrast_gradient`] accepts. Where the window determines the contrast's gradient
/// the growth is small (1–4 % on the independent renderer's frames; on the real sets above 1.05
/// for 19 of 3634 corners, at most 1.31, so the limit is never reached there); a window that
/// does not (cut by the frame's edge, a corner on a fisheye board's rim) makes the 11 × 11
/// normal equations nearly singular, and there the step is not an estimate: such a corner keeps
/// the nine-parameter fit. The tracked detector uses the same limit against the previous
/// frame's sigma to send such a corner down the whole frame's path.
pub(super) const EXT_SIGMA_RATIO: f64 = 2.0;

impl ExtStep {
    /// The larger of the two position uncertainties, px.
    pub fn worst_sigma(&self) -> f64 {
        self.sigma_xy[0].max(self.sigma_xy[1])
    }

    /// The step's size in px of geometry (see `step_size`).
    pub fn geometry_px(&self, win: &Window) -> f64 {
        step_size(&self.nine(), win.half as f64)
    }

    fn nine(&self) -> SVector<f64, 9> {
        SVector::<f64, 9>::from_fn(|k, _| self.d[k])
    }

    /// The fit `f` (its window, flags) with the step applied to `model` and `h`.
    pub fn apply(&self, f: &CornerFit, model: &CornerModel, h: [f64; 2]) -> CornerFit {
        CornerFit {
            model: CornerModel::from_vec(&(model.to_vec() + self.nine())),
            sigma_xy: self.sigma_xy,
            noise: self.noise,
            sigma_a: self.sigma_a,
            sigma_theta: self.sigma_theta,
            pixels: self.pixels,
            contrast_gradient: [h[0] + self.d[9], h[1] + self.d[10]],
            ..*f
        }
    }
}

/// [`ExtStep`] from `model` and `h` in `win` (`ws` the kernels' buffers, reused across calls): `None` when the window has too few pixels, or
/// the normal equations are not positive definite or not finite (the blur is not a parameter when `fixed`).
/// `split` cuts the runs into kernels per chunk (the tracked path, see `fastfit::extended`);
/// the whole frame keeps whole runs, whose sums do not depend on the direction of a row (the
/// rotated and mirrored photographs' corners agree to 0.01 px, `tests/real_sets.rs`).
pub(super) fn extended_step<P: Pixel>(
    img: &ImageView<'_, P>,
    win: &Window,
    model: &CornerModel,
    h: [f64; 2],
    fixed: bool,
    split: bool,
    ws: &mut fastfit::ExtWorkspace,
) -> Option<ExtStep> {
    const P_EXT: usize = fastfit::EXT;
    let runs = Runs::new(img, win);
    let n = runs.pixels();
    if n <= P_EXT + 1 {
        return None;
    }
    let fastfit::Normal {
        mut jtj, mut jtr, cost, ..
    } = fastfit::extended(img, &runs, win, model, h, split, ws)?;
    if fixed {
        // The blur is not a parameter of a fixed-blur fit (as in `solve`).
        jtr[4] = 0.0;
        for i in 0..P_EXT {
            jtj[(4, i)] = 0.0;
            jtj[(i, 4)] = 0.0;
        }
        jtj[(4, 4)] = 1.0;
    }
    // The step and the variances of cx, cy, θ₁, θ₂, a: (JᵀJ)⁻¹'s diagonal, not the whole inverse.
    let (x, [c0, c1, c2, c3, c6]) = crate::math::spd_solve_diag(jtj, &jtr, [0, 1, 2, 3, 6])?;
    let d = -x;
    // ½ |r + J d|² at the Gauss–Newton step d = −(JᵀJ)⁻¹ Jᵀr.
    let cost1 = (cost + 0.5 * jtr.dot(&d)).max(0.0);
    let noise2 = 2.0 * cost1 / (n - P_EXT) as f64;
    let (vx, vy) = (c0 * noise2, c1 * noise2);
    if !(vx >= 0.0 && vy >= 0.0) {
        return None;
    }
    Some(ExtStep {
        d,
        sigma_xy: [sqrt(vx), sqrt(vy)],
        noise: sqrt(noise2),
        sigma_a: sqrt((c6 * noise2).max(0.0)),
        sigma_theta: [sqrt((c2 * noise2).max(0.0)), sqrt((c3 * noise2).max(0.0))],
        pixels: n,
    })
}

/// The full nine-parameter model in two passes (see [`refine_corner_from`]).
fn full_model<P: Pixel>(
    img: &ImageView<'_, P>,
    small: Option<&Small<'_>>,
    start: CornerModel,
    step_px: f64,
) -> Result<CornerFit, RefineFailure> {
    let half = window_half_width(step_px);
    let (ox, oy) = (img.origin().0 as f64, img.origin().1 as f64);
    // Pass 1, and the point (full-frame px) its levels refer to.
    let (mut model, (ref_x, ref_y), band_s) = match small.filter(|sm| sm.d > 1 && half / sm.d as i64 >= MIN_SMALL_HALF)
    {
        Some(sm) => {
            let d = sm.d as f64;
            let half_s = half / sm.d as i64;
            let (xs, ys) = sm.to_small(start.cx - ox, start.cy - oy);
            // The start's blur (1 px at full resolution) as the working image sees it.
            let s_small = sqrt(start.s * start.s + (d * d - 1.0) / 12.0) / d;
            let st = CornerModel {
                cx: xs,
                cy: ys,
                s: s_small,
                ..start
            };
            let win = window_for(sm, &st, half_s, s_small);
            let f = fit_once(sm, st, win, true, PASS1_TOL_PX / d, false)?;
            check_pass(&f, &st, half_s as f64, half_s as f64)?;
            let (xf, yf) = sm.to_full(f.model.cx, f.model.cy);
            let fitted2 = (d * f.model.s) * (d * f.model.s);
            // The band keeps the variance-matched blur (as before the conversion was corrected:
            // the final pass uses the same pixels); the start takes the corrected one.
            let band_s = sqrt((fitted2 - (d * d - 1.0) / 12.0).max(0.09));
            let (wx, wy) = sm.to_full(win.x0 as f64, win.y0 as f64);
            (
                CornerModel {
                    cx: xf + ox,
                    cy: yf + oy,
                    s: sqrt(full_blur_from_box_fit(fitted2, d).max(0.09)),
                    gx: f.model.gx / d,
                    gy: f.model.gy / d,
                    ..f.model
                },
                (wx + ox, wy + oy),
                band_s,
            )
        }
        None => {
            let win = window_for(img, &start, half, 1.0);
            let f = fit_once(img, start, win, true, PASS1_TOL_PX, false)?;
            check_pass(&f, &start, half as f64, half as f64)?;
            (f.model, ((win.x0 as f64) + ox, (win.y0 as f64) + oy), f.model.s)
        }
    };
    // Pass 2 at full resolution, recentred, band from the fitted blur. The levels carry over;
    // the gradient terms refer to the window centre, which moved.
    let win = window_for(img, &model, half, band_s);
    let (x0, y0) = (win.x0 as f64 + ox, win.y0 as f64 + oy);
    model.m += model.gx * (x0 - ref_x) + model.gy * (y0 - ref_y);
    let f = fit_once(img, model, win, false, FINAL_TOL_PX, false)?;
    check_pass(&f, &start, half as f64, half as f64)?;
    Ok(settle(img, f, win, &start, half, false))
}

/// Cramér–Rao bound of the corner position for the model `truth` observed with Gaussian noise
/// of `noise_sigma` grey levels in `window`: the `(cx, cy)` standard deviations from the inverse
/// Fisher information `σ² (JᵀJ)⁻¹` of the same pixels. Returns `None` if the information matrix is
/// singular. (The pixel set is what the refiner uses, so the bound and the estimator are compared
/// on equal terms.)
pub fn corner_crb<P: Pixel>(
    img: &ImageView<'_, P>,
    truth: CornerModel,
    window: Window,
    noise_sigma: f64,
) -> Option<[f64; 2]> {
    let problem = Fit { img, win: window };
    let acc = lm::normal_equations(&problem, &truth.to_vec(), crate::lm::Loss::Squared).ok()?;
    let cov = acc.jtj().try_inverse()?;
    let v = noise_sigma * noise_sigma;
    let (vx, vy) = (cov[(0, 0)] * v, cov[(1, 1)] * v);
    if vx >= 0.0 && vy >= 0.0 {
        Some([sqrt(vx), sqrt(vy)])
    } else {
        None
    }
}

pub(super) fn norm2(v: (f64, f64)) -> f64 {
    sqrt(v.0 * v.0 + v.1 * v.1)
}

/// The output corner `(i, j)` of a fit.
pub(super) fn corner_of(i: usize, j: usize, fit: &CornerFit) -> Corner {
    let sigma = sqrt(0.5 * (fit.sigma_xy[0] * fit.sigma_xy[0] + fit.sigma_xy[1] * fit.sigma_xy[1]));
    Corner {
        i: i as u16,
        j: j as u16,
        x: fit.model.cx,
        y: fit.model.cy,
        sigma_px: sigma,
        half_window_px: fit.half_window_px,
        quality: CornerQuality {
            noise2: (fit.noise * fit.noise) as f32,
            dof: fit.pixels.saturating_sub(fastfit::EXT) as u32,
            theta: [fit.model.theta1 as f32, fit.model.theta2 as f32],
            blur: fit.model.s as f32,
            band: fit.band_px as f32,
            levels: [
                fit.model.m as f32,
                fit.model.a as f32,
                fit.model.gx as f32,
                fit.model.gy as f32,
            ],
            centre: [fit.centre_px[0] as i32, fit.centre_px[1] as i32],
            contrast: [fit.contrast_gradient[0] as f32, fit.contrast_gradient[1] as f32],
            sigma_theta: [fit.sigma_theta[0] as f32, fit.sigma_theta[1] as f32],
            polarity: if fit.model.a < 0.0 { -1 } else { 1 },
            flags: if fit.fallback { CornerQuality::FALLBACK } else { 0 },
            excluded_px: fit.excluded_px.min(u16::MAX as usize) as u16,
            exclude: fit.exclude,
            ..CornerQuality::default()
        },
    }
}

/// The shorter local lattice step (px) at corner `(i, j)` from the refined corners in `out`:
/// central differences of its neighbours, one-sided on the border (as
/// [`super::grid::Lattice::central_vectors`] on the lattice).
pub(super) fn refined_step(out: &[Corner], board: Board, i: usize, j: usize) -> Option<f64> {
    let at = |ii: usize, jj: usize| out.get(jj * board.cols + ii).map(|c| (c.x, c.y));
    let diff = |a: Option<(f64, f64)>, b: Option<(f64, f64)>, k: f64| {
        a.zip(b).map(|(a, b)| norm2(((b.0 - a.0) / k, (b.1 - a.1) / k)))
    };
    let here = at(i, j);
    let (im, ip) = (
        i.checked_sub(1).and_then(|ii| at(ii, j)),
        (i + 1 < board.cols).then(|| at(i + 1, j)).flatten(),
    );
    let (jm, jp) = (
        j.checked_sub(1).and_then(|jj| at(i, jj)),
        (j + 1 < board.rows).then(|| at(i, j + 1)).flatten(),
    );
    let a_i = diff(im, ip, 2.0).or(diff(here, ip, 1.0)).or(diff(im, here, 1.0))?;
    let a_j = diff(jm, jp, 2.0).or(diff(here, jp, 1.0)).or(diff(jm, here, 1.0))?;
    Some(a_i.min(a_j))
}

/// A refined corner fitted again in a window of half-width `half`, from where it converged
/// (its levels solved for again), with the same model (free or fixed blur), settled on its own
/// window like every final pass.
fn refit<P: Pixel>(img: &ImageView<'_, P>, c: &Corner, half: i64) -> Result<CornerFit, RefineFailure> {
    let fixed = c.quality.has(CornerQuality::FALLBACK);
    let start = CornerModel {
        cx: c.x,
        cy: c.y,
        theta1: c.quality.theta[0] as f64,
        theta2: c.quality.theta[1] as f64,
        s: c.quality.blur as f64,
        m: 0.0,
        a: 0.0,
        gx: 0.0,
        gy: 0.0,
    };
    let win = window_for(img, &start, half, start.s);
    let f = fit_once(img, start, win, true, FINAL_TOL_PX, fixed)?;
    let s_limit = if fixed { f64::INFINITY } else { half as f64 };
    check_pass(&f, &start, half as f64, s_limit)?;
    Ok(settle(img, f, win, &start, half, fixed))
}

/// A flat pixel (both edges more than [`FLAT_BLURS`] blurs away, where the model is one level)
/// whose residual exceeds this many of the board's pixel noise is not the print.
const OUTLIER_SIGMAS: f64 = 6.0;
/// Distance from both edges, in blurs, beyond which the model of a window is flat: the edge
/// profile there is within `1 − E(3) = 0.27 %` of its level.
const FLAT_BLURS: f64 = 3.0;
/// Fewest outlying flat pixels that are taken for something covering the print.
const MIN_OUTLIERS: usize = 6;
/// Bins of the histogram whose median is a side's flat level.
const LEVEL_BINS: usize = 256;
/// The masked re-fit replaces a corner when its residual variance is at most this share of
/// the first fit's: the excluded pixels must explain most of the mismatch.
const MASK_GAIN: f64 = 0.5;

/// A corner whose fit does not match the board's noise, fitted again without what covers the
/// print in its window (a mirror on the board, a specular highlight, dust). The window is placed
/// at the lattice prediction `at` (full-frame px) with the lattice line directions `dirs` and
/// the board's median blur `blur_px`, so that the first fit's error does not place the mask.
/// Its flat parts (both edges more than [`FLAT_BLURS`] blurs away) have one level per side of
/// the junction, taken as the median of that side's pixels; a flat pixel more than
/// [`OUTLIER_SIGMAS`] of the board's noise `noise_dn` off its side's level is not the print.
/// The pixels left out are those beyond the outlier nearest the corner, along the direction
/// from the corner to the outliers' centroid, less two blurs and a pixel for the covering
/// object's blurred rim (a disc so large that it is that half-plane within the window, so that
/// a mirror cut by the window's edge is not enclosed by a circle reaching towards the corner).
/// Refused (`None`): fewer than [`MIN_OUTLIERS`] outliers (nothing to mask), a mask reaching
/// within [`FLAT_BLURS`] blurs of the corner or leaving out an outlier (the junction itself or
/// something on two sides of it), a mask taking half of the band, a re-fit that fails its
/// checks, or one that does not explain the mismatch ([`MASK_GAIN`]).
pub(super) fn masked_refit<P: Pixel>(
    img: &ImageView<'_, P>,
    c: &Corner,
    at: (f64, f64),
    dirs: [f64; 2],
    blur_px: f64,
    noise_dn: f64,
) -> Option<CornerFit> {
    let half = c.half_window_px as i64;
    // The board's blur: the mismatched fit's own may be what the covering object made of it.
    let s = blur_px.clamp(0.5, half as f64 / 4.0);
    // The lattice direction nearest (mod π) to the corner's own edge, so that the junction keeps
    // its orientation.
    let th = |a: usize| {
        let own = c.quality.theta.get(a).copied().unwrap_or(0.0) as f64;
        let d = own - dirs.get(a).copied().unwrap_or(0.0);
        own - crate::math::atan2(sin(2.0 * d), cos(2.0 * d)) / 2.0
    };
    let start = CornerModel {
        cx: at.0,
        cy: at.1,
        theta1: th(0),
        theta2: th(1),
        s,
        m: 0.0,
        a: 0.0,
        gx: 0.0,
        gy: 0.0,
    };
    let win = window_for(img, &start, half, s);
    let runs = Runs::new(img, &win);
    let geometry = win.reference.prepare();
    // The flat pixels of the window: view px, value, and the side of the junction (±1, the
    // sign of E₁E₂ there).
    let (w, h) = (img.width() as i64, img.height() as i64);
    let (x0, y0) = (win.x0 as f64, win.y0 as f64);
    let flat = |f: &mut dyn FnMut(f64, f64, f64, f64)| {
        for y in (win.y0 - half).max(0)..=(win.y0 + half).min(h - 1) {
            let row = Source::row(img, y as usize);
            for x in (win.x0 - half).max(0)..=(win.x0 + half).min(w - 1) {
                let Some(&v) = row.get(x as usize) else { continue };
                let (d1, d2) = geometry.distances(x as f64, y as f64);
                if crate::math::abs(d1) <= FLAT_BLURS * s || crate::math::abs(d2) <= FLAT_BLURS * s {
                    continue;
                }
                let side = if (d1 > 0.0) == (d2 > 0.0) { 1.0 } else { -1.0 };
                f(
                    x as f64 - x0,
                    y as f64 - y0,
                    <ImageView<'_, P> as Source>::value(v) as f64,
                    side,
                );
            }
        }
    };
    // The level of either side of the junction's flat parts, as the median of its pixels (a
    // histogram of LEVEL_BINS bins over their range): robust to what covers the print up to
    // half of a side's flat pixels, where a least-squares level with a gradient is not (the
    // gradient leans towards a mirror filling much of one square and the fit then rejects the
    // print instead of the mirror, measured on the independent renderer's mirror scene).
    let thr = OUTLIER_SIGMAS * noise_dn;
    let mut range = [(f64::INFINITY, f64::NEG_INFINITY); 2];
    let slot = |side: f64| usize::from(side < 0.0);
    flat(&mut |_, _, v, side| {
        if let Some(r) = range.get_mut(slot(side)) {
            *r = (r.0.min(v), r.1.max(v));
        }
    });
    let mut hist = [[0u32; LEVEL_BINS]; 2];
    let bin = |v: f64, (lo, hi): (f64, f64)| {
        let w = (hi - lo).max(1e-9) / LEVEL_BINS as f64;
        (((v - lo) / w) as usize).min(LEVEL_BINS - 1)
    };
    flat(&mut |_, _, v, side| {
        let k = slot(side);
        if let (Some(h), Some(&r)) = (hist.get_mut(k), range.get(k))
            && let Some(c) = h.get_mut(bin(v, r))
        {
            *c += 1;
        }
    });
    let mut level = [0.0f64; 2];
    for k in 0..2 {
        let (h, (lo, hi)) = (hist[k], range[k]);
        let total: u32 = h.iter().sum();
        if total == 0 {
            return None;
        }
        let (mut acc, mut at) = (0u32, 0usize);
        while at + 1 < LEVEL_BINS && 2 * (acc + h[at]) < total {
            acc += h[at];
            at += 1;
        }
        level[k] = lo + (at as f64 + 0.5) * (hi - lo).max(1e-9) / LEVEL_BINS as f64;
    }
    let lv = level;
    // The outlying flat pixels (window coordinates): their count and centroid.
    let outlying = |_: f64, _: f64, v: f64, side: f64| crate::math::abs(v - lv[slot(side)]) > thr;
    let (mut n, mut sx, mut sy) = (0usize, 0.0, 0.0);
    flat(&mut |x, y, v, side| {
        if outlying(x, y, v, side) {
            n += 1;
            sx += x;
            sy += y;
        }
    });
    if n < MIN_OUTLIERS {
        return None;
    }
    // The mask: a disc on the far side of the outliers from the corner, so large that within
    // the window it is the half-plane beyond the outlier nearest the corner (along the
    // direction from the corner to their centroid) less a margin of two blurs and a pixel for
    // the blurred rim. It must hold every outlier and stay FLAT_BLURS blurs off the corner.
    let (qx, qy) = (win.reference.cx - x0, win.reference.cy - y0);
    let (ux, uy) = (sx / n as f64 - qx, sy / n as f64 - qy);
    let len = sqrt(ux * ux + uy * uy);
    if !(len > 0.0) {
        return None;
    }
    let (ux, uy) = (ux / len, uy / len);
    let margin = 2.0 * s + 1.0;
    let mut near = f64::INFINITY;
    flat(&mut |x, y, v, side| {
        if outlying(x, y, v, side) {
            near = near.min((x - qx) * ux + (y - qy) * uy);
        }
    });
    let t = near - margin;
    if !(t >= FLAT_BLURS * s) {
        return None;
    }
    let r = 8.0 * half as f64;
    let (dcx, dcy) = (qx + ux * (t + r), qy + uy * (t + r));
    let mut outside = false;
    flat(&mut |x, y, v, side| {
        let (dx, dy) = (x - dcx, y - dcy);
        if outlying(x, y, v, side) && dx * dx + dy * dy > (r - 1.0) * (r - 1.0) {
            outside = true;
        }
    });
    if outside {
        return None;
    }
    let (m, a) = (0.5 * (lv[0] + lv[1]), 0.5 * (lv[0] - lv[1]));
    let (dcx, dcy) = (dcx + x0, dcy + y0);
    let masked = Window {
        exclude: Some(Disc { cx: dcx, cy: dcy, r }),
        ..win
    };
    if 2 * Runs::new(img, &masked).pixels() < runs.pixels() {
        return None;
    }
    let start = CornerModel { m, a, ..start };
    let f = fit_once(img, start, masked, true, FINAL_TOL_PX, false).ok()?;
    check_pass(&f, &start, half as f64, half as f64).ok()?;
    let f = settle(img, f, masked, &start, half, false);
    let old = c.quality.noise2 as f64;
    (f.noise * f.noise <= MASK_GAIN * old).then_some(f)
}

/// The masked re-fit ([`masked_refit`]) of every corner whose fit does not match the board's
/// noise, in place: each from its neighbours' lattice prediction without the other mismatched
/// corners (the corners around a mirror all are). Returns how many corners were replaced.
pub(super) fn mask_mismatched<P: Pixel>(img: &ImageView<'_, P>, corners: &mut [Corner], board: Board) -> usize {
    use super::verify::{NoiseModel, median, predict};
    let Some(noise) = NoiseModel::of(corners) else {
        return 0;
    };
    let Some(blur) = median(corners, |c| {
        (NoiseModel::tested(c) && !noise.mismatched(c)).then_some(c.quality.blur as f64)
    }) else {
        return 0;
    };
    let mut any = false;
    for c in corners.iter_mut() {
        if noise.mismatched(c) {
            c.quality.flags |= CornerQuality::FIT_MISMATCH;
            any = true;
        }
    }
    if !any {
        return 0;
    }
    let exclude = CornerQuality::FIT_MISMATCH | CornerQuality::PREDICTED;
    let mut replaced = 0;
    for k in 0..corners.len() {
        let Some(c) = corners.get(k).copied() else { continue };
        if !c.quality.has(CornerQuality::FIT_MISMATCH) {
            continue;
        }
        let (i, j) = (c.i as usize, c.j as usize);
        let fit = predict(corners, board, i, j, exclude)
            .and_then(|p| masked_refit(img, &c, (p.x, p.y), p.dir, blur, noise.noise()));
        if let Some(slot) = corners.get_mut(k) {
            match fit {
                Some(f) => {
                    *slot = corner_of(i, j, &f);
                    replaced += 1;
                }
                // The verification tests it again (and flags it there).
                None => slot.quality.flags &= !CornerQuality::FIT_MISMATCH,
            }
        }
    }
    // The flags set here were only for the predictions; the verification sets its own.
    for c in corners.iter_mut() {
        c.quality.flags &= !CornerQuality::FIT_MISMATCH;
    }
    replaced
}

/// Rounds of [`refine_all`]'s window sweep (see there).
const WINDOW_ROUNDS: usize = 2;

/// Refine every labelled corner and write the output (first passes on `small`, the working
/// image, where [`refine_corner_from`] can).
pub fn refine_all<P: Pixel>(
    img: &ImageView<'_, P>,
    small: Option<&Small<'_>>,
    lab: &Labelling<'_>,
    board: Board,
    out: &mut [Corner],
) -> Result<Detection, ChessboardError> {
    // The square size figure is the median over up to 64 corners sampled evenly (a fixed
    // stack array: no storage that grows with the board).
    const SAMPLES: usize = 64;
    let mut steps = [0.0f64; SAMPLES];
    let mut ns = 0usize;
    let (ox, oy) = (img.origin().0 as f64, img.origin().1 as f64);
    let n = board.corners();
    for j in 0..board.rows {
        for i in 0..board.cols {
            let k = j * board.cols + i;
            let l = lab.corner(i, j).ok_or(ChessboardError::NotFound)?;
            let step = {
                let (a, b) = (norm2(l.a_i), norm2(l.a_j));
                if a < b { a } else { b }
            };
            let start = CornerModel {
                // The lattice lives in the view's coordinates; the fit in full-frame ones.
                cx: l.x + ox,
                cy: l.y + oy,
                theta1: crate::math::atan2(l.a_i.1, l.a_i.0),
                theta2: crate::math::atan2(l.a_j.1, l.a_j.0),
                s: 1.0,
                m: 0.0,
                a: 0.0,
                gx: 0.0,
                gy: 0.0,
            };
            // A corner that was only predicted (no candidate) and does not fit is hidden: the
            // board is partly visible. A detected corner that does not fit falls back to the
            // lattice prediction of its neighbours (see `verify`), flagged; it is refused there
            // with this failure when too few neighbours remain to predict it.
            let corner = match refine_corner_from(img, small, start, step) {
                Ok(fit) => corner_of(i, j, &fit),
                Err(_) if l.predicted => {
                    return Err(ChessboardError::PartiallyVisible {
                        found: lab.detected(),
                        expected: board.corners(),
                    });
                }
                // A corner whose fit fails is refused, not placed at its neighbours' prediction:
                // on a curved board (fisheye, curled paper) the lattice prediction is off by
                // pixels while its sigma says tenths (measured by tests/real_sets.rs), which would
                // be a confident wrong corner. `CornerQuality::PREDICTED` stays reserved for a
                // prediction that can say how far it may be off. (The fixed-blur fallback of
                // `refine_corner_from` has already been tried when this is reached.)
                Err(reason) => {
                    return Err(ChessboardError::RefinementFailed {
                        i: i as u16,
                        j: j as u16,
                        reason,
                    });
                }
            };
            if let Some(o) = out.get_mut(k) {
                *o = corner;
            }
            if k * SAMPLES / board.corners() >= ns
                && let Some(s) = steps.get_mut(ns)
            {
                *s = step;
                ns += 1;
            }
        }
    }
    // The window half-width of every corner again, from the refined corners instead of the
    // lattice: the lattice's positions come from the decimated working image (whose blocks'
    // phase changes when the frame is rotated or mirrored) and from the growth, so its step can
    // put the same corner of a rotated frame in a window one px wider or narrower, and on a real
    // photograph a fit moves by hundredths of a px with its window. The refined corners are the
    // same whatever the orientation (each fit settles on its own window, `settle`), so the
    // half-widths they give are too; a corner whose half-width changes is fitted again from its
    // refined position (all half-widths of a round are taken before any corner moves, so the
    // order of the corners does not matter). A re-fit that fails keeps the first fit.
    for _ in 0..WINDOW_ROUNDS {
        let mut want = [0u16; MAX_SIDE * MAX_SIDE];
        for j in 0..board.rows {
            for i in 0..board.cols {
                if let (Some(w), Some(step)) = (want.get_mut(j * board.cols + i), refined_step(out, board, i, j)) {
                    *w = window_half_width(step) as u16;
                }
            }
        }
        let mut changed = 0usize;
        for j in 0..board.rows {
            for i in 0..board.cols {
                let k = j * board.cols + i;
                let (Some(&w), Some(c)) = (want.get(k), out.get(k).copied()) else {
                    continue;
                };
                if w == 0 || w == c.half_window_px {
                    continue;
                }
                let refit = refit(img, &c, w as i64).or_else(|_| {
                    let start = CornerModel {
                        cx: c.x,
                        cy: c.y,
                        theta1: c.quality.theta[0] as f64,
                        theta2: c.quality.theta[1] as f64,
                        s: 1.0,
                        m: 0.0,
                        a: 0.0,
                        gx: 0.0,
                        gy: 0.0,
                    };
                    // The step whose half-width is `w` (the inverse of `window_half_width`).
                    refine_corner_from(img, small, start, (w as f64 + 0.5) / 0.45)
                });
                if let (Ok(fit), Some(o)) = (refit, out.get_mut(k)) {
                    *o = corner_of(i, j, &fit);
                    changed += 1;
                }
            }
        }
        if changed == 0 {
            break;
        }
    }
    let mut sum_var = 0.0;
    for c in out.iter().take(n) {
        sum_var += c.sigma_px * c.sigma_px;
    }
    let used = &mut steps[..ns];
    used.sort_unstable_by(|a, b| a.total_cmp(b));
    let square_px = used.get(ns / 2).copied().unwrap_or(0.0);
    // Two refined corners must not have converged onto the same junction: neighbours stay at
    // least a quarter of the local step apart (else a fit slid to its neighbour's corner). The
    // local step is the lattice's and can itself be degenerate where the lattice put two points
    // on one junction (measured: 0.49 px on a fisheye photo rotated 90°, board median 27 px, and
    // two corners 0.13 px apart passed), so it counts at least a quarter of the board's median
    // step (a board foreshortened fourfold within itself keeps its local step).
    for j in 0..board.rows {
        for i in 0..board.cols {
            let k = j * board.cols + i;
            let (Some(c), Some(l)) = (out.get(k).copied(), lab.corner(i, j)) else {
                continue;
            };
            let min_step = norm2(l.a_i).min(norm2(l.a_j)).max(0.25 * square_px);
            for (ni, nj) in [(i + 1, j), (i, j + 1)] {
                if ni >= board.cols || nj >= board.rows {
                    continue;
                }
                if let Some(n) = out.get(nj * board.cols + ni) {
                    let d = sqrt((n.x - c.x) * (n.x - c.x) + (n.y - c.y) * (n.y - c.y));
                    if !(d > 0.25 * min_step) {
                        return Err(ChessboardError::RefinementFailed {
                            i: ni as u16,
                            j: nj as u16,
                            reason: RefineFailure::Moved,
                        });
                    }
                }
            }
        }
    }
    Ok(Detection {
        count: n,
        ambiguous: lab.ambiguous,
        inverted: lab.inverted,
        square_px,
        rms_sigma_px: sqrt(sum_var / n as f64),
        decimation: 1,
        flagged: 0,
        trimmed: super::TrimmedLines::default(),
    })
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;
    use crate::lm::Loss;

    /// A 101 × 101 frame of the exact model with a contrast gradient `h` (per px, about the
    /// centre (50, 50); zero: the nine-parameter model) and deterministic pseudo-random uniform
    /// noise of `noise` DN peak to peak.
    pub(in crate::chessboard) fn frame(truth: &CornerModel, h: [f64; 2], noise: f64) -> [u16; 101 * 101] {
        let mut data = [0u16; 101 * 101];
        let p = truth.prepare();
        let mut state = 0x2545_F491_4F6C_DD1Du64;
        for y in 0..101 {
            for x in 0..101 {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                let u = (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5;
                let (xf, yf) = (x as f64, y as f64);
                let mut v = p.value(xf, yf, 50.0, 50.0) + noise * u;
                if h != [0.0; 2] {
                    let e = p.eval(xf, yf, 50.0, 50.0).1[6];
                    v += truth.a * (h[0] * (xf - 50.0) + h[1] * (yf - 50.0)) * e;
                }
                data[y * 101 + x] = v.round().clamp(0.0, 65535.0) as u16;
            }
        }
        data
    }

    /// Three junctions: edges in each of the kernels' arrangements, blurs 0.6–2.3 px, the second
    /// of the other polarity.
    pub(in crate::chessboard) fn junctions() -> [CornerModel; 3] {
        let mut out = [CornerModel {
            cx: 50.3,
            cy: 49.6,
            theta1: 0.0,
            theta2: 0.0,
            s: 1.0,
            m: 2000.0,
            a: 1500.0,
            gx: 3.0,
            gy: -2.0,
        }; 3];
        for (k, (t1, t2, s)) in [(0.3, 1.9, 1.1), (-0.05, 1.52, 0.6), (0.8, 2.6, 2.3)]
            .into_iter()
            .enumerate()
        {
            out[k].theta1 = t1;
            out[k].theta2 = t2;
            out[k].s = s;
            if k == 1 {
                out[k].a = -1500.0;
            }
        }
        out
    }

    /// `truth` moved `off` times 0.4 px / 0.05 rad / 30 % of its blur / 10 % of its contrast.
    fn offset(truth: &CornerModel, off: f64) -> CornerModel {
        CornerModel {
            cx: truth.cx + 0.4 * off,
            cy: truth.cy - 0.3 * off,
            theta1: truth.theta1 + 0.05 * off,
            theta2: truth.theta2 - 0.04 * off,
            s: truth.s * (1.0 + 0.3 * off),
            m: truth.m + 20.0 * off,
            a: truth.a * (1.0 - 0.1 * off),
            ..*truth
        }
    }

    /// The `f32` evaluation the fit uses gives the normal equations of the exact `f64` model
    /// (the one the Cramér–Rao bound uses) on the same pixels, to the `f32` resolution of its sums,
    /// both at the truth and 0.4 px / 0.05 rad / 30 % of blur away from it, with the edges in any
    /// of the kernels' arrangements.
    #[test]
    fn fast_normal_equations_match_the_exact_model() {
        for (k, truth) in junctions().into_iter().enumerate() {
            let data = frame(&truth, [0.0; 2], 40.0);
            let img = ImageView::packed(&data, 101, 101).unwrap();
            for off in [0.0, 1.0] {
                let at = offset(&truth, off);
                let win = window_for(&img, &at, 30, at.s);
                let exact = lm::normal_equations(&Fit { img: &img, win }, &at.to_vec(), Loss::Squared).unwrap();
                let runs = Runs::new(&img, &win);
                let fast = fastfit::evaluate(&img, &runs, &win, &at, true, &mut fastfit::Workspace::new()).unwrap();
                assert_eq!(fast.n, exact.residual_count());
                let rel_cost = (fast.cost - exact.cost()).abs() / exact.cost();
                assert!(
                    rel_cost < 2e-6,
                    "case {k} off {off}: cost {} vs {}",
                    fast.cost,
                    exact.cost()
                );
                let (h, g) = (exact.jtj(), exact.jtr());
                for i in 0..9 {
                    let gi = (fast.jtr[i] - g[i]).abs() / (h[(i, i)] * 2.0 * exact.cost()).sqrt();
                    assert!(
                        gi < 1e-5,
                        "case {k} off {off}: Jtr[{i}] {} vs {} ({gi:e})",
                        fast.jtr[i],
                        g[i]
                    );
                    for j in 0..9 {
                        let e = (fast.jtj[(i, j)] - h[(i, j)]).abs() / (h[(i, i)] * h[(j, j)]).sqrt();
                        assert!(
                            e < 1e-5,
                            "case {k} off {off}: JtJ[{i},{j}] {} vs {} ({e:e})",
                            fast.jtj[(i, j)],
                            h[(i, j)]
                        );
                    }
                }
            }
        }
    }

    /// The `f32` evaluation of the model extended by the contrast gradient gives the normal
    /// equations of the exact `f64` extended model (the nine-parameter model's Jacobian scaled by
    /// `1 + h·p` where the contrast enters, and the two columns `a E₁E₂ p`) to the `f32`
    /// resolution of its sums, at `h = 0` and at a gradient of 0.4 % per px (±16 % of the
    /// contrast across the window), with the edges in any of the kernels' arrangements.
    #[test]
    fn fast_extended_normal_equations_match_the_exact_model() {
        for (k, truth) in junctions().into_iter().enumerate() {
            let data = frame(&truth, [0.0; 2], 40.0);
            let img = ImageView::packed(&data, 101, 101).unwrap();
            for (off, h) in [(0.0, [0.0, 0.0]), (1.0, [0.0, 0.0]), (1.0, [0.004, -0.003])] {
                let at = offset(&truth, off);
                let win = window_for(&img, &at, 30, at.s);
                let runs = Runs::new(&img, &win);
                let (x0, y0) = (win.x0 as f64, win.y0 as f64);
                let prep = at.prepare();
                let mut jtj = SMatrix::<f64, 11, 11>::zeros();
                let mut jtr = SVector::<f64, 11>::zeros();
                let mut cost = 0.0;
                let mut n = 0;
                for run in runs.as_slice() {
                    for x in run.x..run.x + run.n {
                        let (xf, yf) = (x as f64, run.y as f64);
                        let (mu, g9) = prep.eval(xf, yf, x0, y0);
                        let (px, py) = (xf - x0, yf - y0);
                        let hp = 1.0 + h[0] * px + h[1] * py;
                        let e = g9[6];
                        let mut j = SVector::<f64, 11>::zeros();
                        for i in 0..9 {
                            j[i] = if i < 5 || i == 6 { hp * g9[i] } else { g9[i] };
                        }
                        j[9] = at.a * e * px;
                        j[10] = at.a * e * py;
                        let r = mu + at.a * (hp - 1.0) * e - data[run.y as usize * 101 + x as usize] as f64;
                        jtj += j * j.transpose();
                        jtr += j * r;
                        cost += 0.5 * r * r;
                        n += 1;
                    }
                }
                let fast =
                    fastfit::extended(&img, &runs, &win, &at, h, true, &mut fastfit::ExtWorkspace::new()).unwrap();
                assert_eq!(fast.n, n);
                let rel_cost = (fast.cost - cost).abs() / cost;
                assert!(
                    rel_cost < 2e-6,
                    "case {k} off {off} h {h:?}: cost {} vs {cost}",
                    fast.cost
                );
                for i in 0..11 {
                    let gi = (fast.jtr[i] - jtr[i]).abs() / (jtj[(i, i)] * 2.0 * cost).sqrt();
                    assert!(
                        gi < 1e-5,
                        "case {k} off {off} h {h:?}: Jtr[{i}] {} vs {} ({gi:e})",
                        fast.jtr[i],
                        jtr[i]
                    );
                    for j in 0..11 {
                        let e = (fast.jtj[(i, j)] - jtj[(i, j)]).abs() / (jtj[(i, i)] * jtj[(j, j)]).sqrt();
                        assert!(
                            e < 1e-5,
                            "case {k} off {off} h {h:?}: JtJ[{i},{j}] {} vs {} ({e:e})",
                            fast.jtj[(i, j)],
                            jtj[(i, j)]
                        );
                    }
                }
            }
        }
    }

    /// A fit on the same frame recovers the corner to well within its reported uncertainty.
    #[test]
    fn fit_recovers_the_corner() {
        let truth = CornerModel {
            cx: 50.3,
            cy: 49.6,
            theta1: 0.3,
            theta2: 1.9,
            s: 1.1,
            m: 2000.0,
            a: 1500.0,
            gx: 3.0,
            gy: -2.0,
        };
        let data = frame(&truth, [0.0; 2], 40.0);
        let img = ImageView::packed(&data, 101, 101).unwrap();
        let start = CornerModel {
            cx: 51.2,
            cy: 48.9,
            theta1: 0.35,
            theta2: 1.8,
            s: 1.0,
            m: 0.0,
            a: 0.0,
            gx: 0.0,
            gy: 0.0,
        };
        let fit = refine_corner(&img, start, 70.0).unwrap();
        let (dx, dy) = (fit.model.cx - truth.cx, fit.model.cy - truth.cy);
        // Uniform noise of 40 DN peak to peak: σ = 11.5 DN, the fit's σ is ~0.01 px.
        assert!(fit.sigma_xy[0] > 1e-3 && fit.sigma_xy[0] < 0.05, "{:?}", fit.sigma_xy);
        assert!(
            dx.abs() < 4.0 * fit.sigma_xy[0] && dy.abs() < 4.0 * fit.sigma_xy[1],
            "{dx} {dy} {:?}",
            fit.sigma_xy
        );
        assert!((fit.noise - 40.0 / 12f64.sqrt()).abs() < 0.5, "noise {}", fit.noise);
    }

    /// The working-image blur converts back to what the full-resolution fit reports for the same
    /// PSF. Reference values: continuous least-squares `erf` fits (bisection to 1e-4, over the
    /// fit's band, phases averaged) of a Gaussian-PSF edge `σ` integrated over a box of `1` and
    /// of `d` px: (`d s_d` fitted, `d`) → `s` fitted at full resolution. The conversion must be
    /// within 1e-3 px (its excess factor matches the fits to 8e-4); the variance-matched
    /// conversion it replaces is off by 0.03–0.09 px on the same cases, so the test can fail.
    #[test]
    fn box_blur_converts_to_the_full_resolution_fit() {
        // (d s_d, d, s) for σ = 0.8, 0.5, 1.0 at d = 3, and σ = 0.8 at d = 2 and d = 4.
        let cases = [
            (1.2117, 3.0, 0.8514),
            (1.0575, 3.0, 0.5804),
            (1.3450, 3.0, 1.0413),
            (0.9967, 2.0, 0.8514),
            (1.4688, 4.0, 0.8514),
        ];
        for (sd, d, s) in cases {
            let got = sqrt(full_blur_from_box_fit(sd * sd, d));
            assert!((got - s).abs() < 1e-3, "d = {d}, d s_d = {sd}: {got} against {s}");
            let variance = sqrt(sd * sd - (d * d - 1.0) / 12.0);
            assert!(
                (variance - s).abs() > 5e-3,
                "variance matching {variance} is already right"
            );
        }
    }
}
