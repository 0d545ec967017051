//! The weighted least-squares problem of the Gaussian fit (stage 4 of
//! [`find_spot`](super::find_spot); the stage itself is `solve`), and the result every final model
//! fit returns.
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

use super::gaussian::Profile;
use crate::image::{ImageView, Pixel};
use crate::lm::{Accumulator, InvalidState, Problem};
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
