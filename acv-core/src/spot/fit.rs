//! Stage 4 of [`find_spot`](super::find_spot): the subpixel centre by a maximum-likelihood fit of
//! a pixel-integrated circular Gaussian.
//!
//! The state is centre, flux, width and local background; the solver is the fixed-size
//! Levenberg–Marquardt of [`crate::lm`], over a window of `± window_sigmas · width`. The model
//! integrates the Gaussian over each pixel exactly (through `erf`, see [`super::gaussian`]), so
//! there is no pixel-locking bias from sampling; it is separable, so one iteration costs
//! `O(w + h)` error functions and `O(w · h)` multiplications. The residuals are weighted by the
//! noise model ([`NoiseModel`](super::NoiseModel); fixed within a solve and taken from the
//! previous estimate, never from the data, which would bias the flux), which is what makes the fit
//! efficient — an unweighted fit or a windowed centroid loses up to half of the information of a
//! shot-noise-limited spot. The covariance of the centre is the inverse of the Fisher
//! information `JᵀWJ` of that fit at the solution, with the noise model built from the *measured*
//! background noise: the Cramér–Rao bound of the spot as measured.

use nalgebra::{SMatrix, SVector};

use super::background::Background;
use super::gain::estimate_gain;
use super::gaussian::Profile;
use super::regions::Region;
use super::select::count_saturated;
use super::{SpotConfig, SpotError};
use crate::image::{ImageView, Pixel, Roi};
use crate::lm::{self, Accumulator, InvalidState, LmOptions, Loss, Problem};
use crate::math::sqrt;

/// Largest side of the fit window, px (the window is `2h + 1` with `h = ⌈window_sigmas · σ⌉`).
pub const MAX_FIT_SIDE: usize = 96;

/// The weighted least-squares problem of the Gaussian fit over a window of the view.
pub(crate) struct SpotFit<'i, 'a, P: Pixel> {
    /// The view the window is in.
    pub(crate) img: &'i ImageView<'a, P>,
    /// Window's first column, view px.
    pub(crate) x0: usize,
    /// Window's first row, view px.
    pub(crate) y0: usize,
    /// Window side, px.
    pub(crate) n: usize,
    /// Background variance of the weights, DN².
    pub(crate) noise_var: f64,
    gain: f64,
    /// Spot signal of the weight model along x and y (fixed within one solve).
    wx: [f64; MAX_FIT_SIDE],
    wy: [f64; MAX_FIT_SIDE],
    wflux: f64,
}

/// A spot fit's state: `x, y, flux, width, background`.
pub(crate) type State = SVector<f64, 5>;

impl<'i, 'a, P: Pixel> SpotFit<'i, 'a, P> {
    pub(crate) fn new(img: &'i ImageView<'a, P>, x0: usize, y0: usize, n: usize, noise_var: f64) -> Self {
        SpotFit {
            img,
            x0,
            y0,
            n: n.min(MAX_FIT_SIDE),
            noise_var,
            gain: 0.0,
            wx: [0.0; MAX_FIT_SIDE],
            wy: [0.0; MAX_FIT_SIDE],
            wflux: 0.0,
        }
    }

    /// Take the weights from the spot `s` with `gain`.
    pub(crate) fn set_weights(&mut self, s: &State, gain: f64) {
        self.gain = gain;
        let px = Profile::<MAX_FIT_SIDE>::new(self.x0 as f64, self.n, s[0], s[3]);
        let py = Profile::<MAX_FIT_SIDE>::new(self.y0 as f64, self.n, s[1], s[3]);
        self.wx = px.g;
        self.wy = py.g;
        self.wflux = s[2];
    }

    pub(crate) fn valid(&self, s: &State) -> bool {
        state_in_window(s, self.x0, self.y0, self.n, 0.1)
    }
}

impl<P: Pixel> Problem<5> for SpotFit<'_, '_, P> {
    type State = State;

    fn evaluate(&self, s: &State, acc: &mut Accumulator<5>) -> Result<(), InvalidState> {
        if !self.valid(s) {
            return Err(InvalidState);
        }
        let (f, b) = (s[2], s[4]);
        let px = Profile::<MAX_FIT_SIDE>::new(self.x0 as f64, self.n, s[0], s[3]);
        let py = Profile::<MAX_FIT_SIDE>::new(self.y0 as f64, self.n, s[1], s[3]);
        let want_j = acc.want_jacobian();
        for j in 0..self.n {
            let row = self.img.row(self.y0 + j);
            let row = row.get(self.x0..self.x0 + self.n).ok_or(InvalidState)?;
            let (gy, dcy, dsy, wyj) = (py.g[j], py.dc[j], py.ds[j], self.wy[j]);
            for (i, v) in row.iter().enumerate() {
                let gx = px.g[i];
                let var = self.noise_var + self.gain * (self.wflux * self.wx[i] * wyj).max(0.0);
                let w = 1.0 / sqrt(var);
                let r = SVector::<f64, 1>::new((f * gx * gy + b - v.to_f64()) * w);
                if want_j {
                    let jac = SMatrix::<f64, 1, 5>::new(
                        f * px.dc[i] * gy * w,
                        f * gx * dcy * w,
                        gx * gy * w,
                        f * (px.ds[i] * gy + gx * dsy) * w,
                        w,
                    );
                    acc.push(&r, &jac);
                } else {
                    acc.push_residual(&r);
                }
            }
        }
        Ok(())
    }

    fn retract(&self, s: &State, delta: &SVector<f64, 5>) -> State {
        s + delta
    }
}

/// Whether a fit state `(x, y, flux, width, background)` is a spot in the `n × n` window at
/// `(x0, y0)`: finite, positive flux, width between `min_width_px` and the window, and the centre
/// on the window's pixels (which lie inside the view). A fit that wanders past the window's outer
/// pixel edge is not a spot in this window (fuzz finding: a centre 0.5 px beyond the frame's last
/// pixel).
pub(crate) fn state_in_window(s: &State, x0: usize, y0: usize, n: usize, min_width_px: f64) -> bool {
    let lo_x = x0 as f64 - 0.5;
    let lo_y = y0 as f64 - 0.5;
    let hi = n as f64;
    s.iter().all(|v| v.is_finite())
        && s[0] > lo_x
        && s[0] < lo_x + hi
        && s[1] > lo_y
        && s[1] < lo_y + hi
        && s[2] > 0.0
        && s[3] > min_width_px
        && s[3] < hi
}

/// Where the Gaussian fit starts: its `n × n` window at `(x0, y0)` (half-width `h`) and the start
/// state.
pub(crate) struct Start {
    x0: usize,
    y0: usize,
    n: usize,
    h: usize,
    state: State,
}

/// Start values from the spot's region (found in `search_box`): centroid of the above-threshold
/// pixels, width from their area and peak, flux from the window's sum; and the fit window, or why
/// the spot cannot be fitted (too large, at the border, saturated).
#[allow(clippy::too_many_arguments)]
pub(crate) fn start_values<P: Pixel>(
    img: &ImageView<'_, P>,
    main: &Region,
    search_box: Roi,
    bg: &Background,
    threshold: u32,
    saturation: u32,
    cfg: &SpotConfig,
) -> Result<Start, SpotError> {
    let (bx0, by0) = (search_box.x, search_box.y);
    // Start values: centroid of the above-threshold pixels, width from their area and peak.
    let (cx, cy) = main.centroid();
    let (cx, cy) = (cx + bx0 as f64, cy + by0 as f64);
    let peak = main.peak as f64 - bg.level_dn;
    let cut = threshold as f64 + 0.5 - bg.level_dn;
    let sigma0 = if cut > 0.0 && peak > 1.5 * cut {
        sqrt(main.pixels as f64 / (2.0 * core::f64::consts::PI * libm::log(peak / cut)))
    } else {
        sqrt(main.pixels as f64 / core::f64::consts::PI) * 0.5
    };
    let max_h = (MAX_FIT_SIDE - 1) / 2;
    if !(sigma0 <= max_h as f64 / cfg.window_sigmas) {
        return Err(SpotError::TooLarge);
    }
    let sigma0 = sigma0.max(0.5);
    let h = (libm::ceil(cfg.window_sigmas * sigma0) as usize).clamp(3, max_h);
    let (ix, iy) = (libm::round(cx), libm::round(cy));
    if !(ix - h as f64 >= 0.0 && iy - h as f64 >= 0.0) {
        return Err(SpotError::TouchesBorder);
    }
    let (ix, iy) = (ix as usize, iy as usize);
    if ix + h >= img.width() || iy + h >= img.height() {
        return Err(SpotError::TouchesBorder);
    }
    let (x0, y0, n) = (ix - h, iy - h, 2 * h + 1);
    let window = Roi::new(x0, y0, n, n);
    let sat_in_window = count_saturated(img, window, saturation);
    if sat_in_window > 0 {
        return Err(SpotError::Saturated { pixels: sat_in_window });
    }
    let mut flux0 = 0.0;
    for j in 0..n {
        if let Some(row) = img.row(y0 + j).get(x0..x0 + n) {
            flux0 += row.iter().map(|v| v.to_f64() - bg.level_dn).sum::<f64>();
        }
    }
    let flux0 = flux0.max(main.flux_dn).max(1e-3);
    Ok(Start {
        x0,
        y0,
        n,
        h,
        state: State::new(cx, cy, flux0, sigma0, bg.level_dn),
    })
}

/// The solver settings of the final solves (of the Gaussian and of the Airy fit).
pub(crate) fn solve_options() -> LmOptions {
    LmOptions {
        max_iterations: 40,
        ..LmOptions::default()
    }
}

/// The Gaussian fit at its solution: the problem in its final window, the state, and the gain of
/// the weights.
pub(crate) struct GaussianFit<'i, 'a, P: Pixel> {
    /// The problem, in the window of the last solve.
    pub(crate) fit: SpotFit<'i, 'a, P>,
    /// The solution.
    pub(crate) state: State,
    /// Gain for the final weights, DN per electron.
    pub(crate) gain: f64,
    /// Its standard uncertainty when estimated (0 when configured).
    pub(crate) gain_sigma: f64,
    /// Whether the gain was estimated from the spot.
    pub(crate) gain_estimated: bool,
    /// Levenberg–Marquardt iterations of all solves.
    pub(crate) iterations: u32,
}

/// The weighted Gaussian fit from `start`: a loose solve for the weights, the gain (configured or
/// estimated), the final solve, a wider window if the fitted width asks for one, and the gain
/// measured again at the solution when it is not configured.
pub(crate) fn gaussian_stage<'i, 'a, P: Pixel>(
    img: &'i ImageView<'a, P>,
    start: &Start,
    bg: &Background,
    saturation: u32,
    cfg: &SpotConfig,
) -> Result<GaussianFit<'i, 'a, P>, SpotError> {
    let (x0, y0, n, h) = (start.x0, start.y0, start.n, start.h);
    let start = start.state;
    let max_h = (MAX_FIT_SIDE - 1) / 2;
    // Two weighted solves: weights from the start, then from the first solution.
    let noise_var = bg.noise_dn * bg.noise_dn;
    let mut fit = SpotFit::new(img, x0, y0, n, noise_var);
    let opts = solve_options();
    fit.set_weights(&start, cfg.gain_dn_per_e.unwrap_or(0.0));
    // The first solve only has to come close enough for the weights of the second.
    let loose = LmOptions {
        max_iterations: 20,
        cost_rel_tol: 1e-6,
        step_tol: 1e-4,
        ..opts
    };
    let r1 = lm::solve(&fit, start, &loose);
    if !(r1.termination.converged() || r1.termination == lm::Termination::IterationLimit) || !fit.valid(&r1.state) {
        return Err(SpotError::FitFailed);
    }
    let gain = match cfg.gain_dn_per_e {
        Some(g) => g,
        // Two rounds suffice for the weights of the next solve.
        None => estimate_gain(&mut fit, &r1.state, 2).gain,
    };
    fit.set_weights(&r1.state, gain);
    let mut r2 = lm::solve(&fit, r1.state, &opts);
    if !r2.termination.converged() || !fit.valid(&r2.state) {
        return Err(SpotError::FitFailed);
    }
    // A spot wider than its start value suggested gets the window its width asks for, where the
    // frame allows (the fit in the smaller window is unbiased too, only less precise).
    let h2 = libm::ceil(cfg.window_sigmas * r2.state[3]);
    let (cx2, cy2) = (libm::round(r2.state[0]), libm::round(r2.state[1]));
    if h2 > (h + 1) as f64 && h2 <= max_h as f64 {
        let h2 = h2 as usize;
        let inside = cx2 - h2 as f64 >= 0.0
            && cy2 - h2 as f64 >= 0.0
            && cx2 + (h2 as f64) < img.width() as f64
            && cy2 + (h2 as f64) < img.height() as f64;
        let (x2, y2, n2) = (
            cx2 as usize - h2.min(cx2 as usize),
            cy2 as usize - h2.min(cy2 as usize),
            2 * h2 + 1,
        );
        if inside && count_saturated(img, Roi::new(x2, y2, n2, n2), saturation) == 0 {
            let mut wide = SpotFit::new(img, x2, y2, n2, noise_var);
            wide.set_weights(&r2.state, gain);
            let r3 = lm::solve(&wide, r2.state, &opts);
            if r3.termination.converged() && wide.valid(&r3.state) {
                fit = wide;
                r2 = lm::Report {
                    iterations: r2.iterations + r3.iterations,
                    ..r3
                };
            }
        }
    }
    let s = r2.state;
    // With the gain unknown, measure it again at the final solution and window (the first
    // estimate only had to be good enough for the weights of the last solve).
    let (gain, gain_sigma, gain_estimated) = match cfg.gain_dn_per_e {
        Some(g) => (g, 0.0, false),
        None => {
            let e = estimate_gain(&mut fit, &s, 4);
            (e.gain, e.sigma, true)
        }
    };
    Ok(GaussianFit {
        fit,
        state: s,
        gain,
        gain_sigma,
        gain_estimated,
        iterations: r1.iterations + r2.iterations,
    })
}

/// The final model fit: the state, its covariance, the cost `χ²/2`, the pixels fitted, the
/// fitted PSF's peak and the iterations it added.
pub(crate) struct ModelFit {
    /// `x, y, flux, width, background`.
    pub(crate) state: State,
    /// Inverse of the normal equations at the state.
    pub(crate) covariance: SMatrix<f64, 5, 5>,
    /// `χ²/2`.
    pub(crate) cost: f64,
    /// Pixels in the window.
    pub(crate) pixels: u32,
    /// Peak of the PSF above the background, DN.
    pub(crate) peak_dn: f64,
    /// Solver iterations of this stage.
    pub(crate) iterations: u32,
}

/// The Gaussian model's covariance at the solution `s` with the final weights.
pub(crate) fn gaussian_model<P: Pixel>(
    fit: &mut SpotFit<'_, '_, P>,
    s: &State,
    gain: f64,
) -> Result<ModelFit, SpotError> {
    fit.set_weights(s, gain);
    let ne = lm::normal_equations(&*fit, s, Loss::Squared).map_err(|_| SpotError::FitFailed)?;
    let cov = ne.jtj().cholesky().ok_or(SpotError::FitFailed)?.inverse();
    let peak = s[2] / (2.0 * core::f64::consts::PI * s[3] * s[3]);
    Ok(ModelFit {
        state: *s,
        covariance: cov,
        cost: ne.cost(),
        pixels: (fit.n * fit.n) as u32,
        peak_dn: peak,
        iterations: 0,
    })
}
