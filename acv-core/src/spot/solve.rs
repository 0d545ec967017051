//! Stage 4 of [`find_spot`](super::find_spot): the subpixel centre. Start values from the spot's
//! region, the weighted Gaussian fit (problem in `fit`) with the gain configured or estimated
//! (`gain`), and the Gaussian model's covariance at the solution (the Airy model's is in `airy`).

use super::background::Background;
use super::config::SpotConfig;
use super::error::SpotError;
use super::fit::{MAX_FIT_SIDE, ModelFit, SpotFit, State};
use super::gain::estimate_gain;
use super::regions::Region;
use super::select::count_saturated;
use crate::image::{ImageView, Pixel, Roi};
use crate::lm::{self, LmOptions, Loss};
use crate::math::sqrt;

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
