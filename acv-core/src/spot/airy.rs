//! The Airy spot model ([`SpotModel::Airy`](super::SpotModel::Airy)): a diffraction-limited
//! spot's pixel integrals, and the fit that refines the Gaussian fit's result with it.

use nalgebra::{SMatrix, SVector};

use super::error::SpotError;
use super::fit::{MAX_FIT_SIDE, ModelFit, SpotFit, State, state_in_window};
use super::select::count_saturated;
use crate::image::{ImageView, Pixel, Roi};
use crate::lm::{self, Accumulator, InvalidState, LmOptions, Loss, Problem};
use crate::math::{AIRY_J1_ZERO, FRAC_1_SQRT_12, sqrt};

/// 4-point Gauss–Legendre nodes and weights on `[-1, 1]`.
const GL4_X: [f64; 4] = [
    -0.861_136_311_594_052_6,
    -0.339_981_043_584_856_3,
    0.339_981_043_584_856_3,
    0.861_136_311_594_052_6,
];
const GL4_W: [f64; 4] = [
    0.347_854_845_137_453_9,
    0.652_145_154_862_546_1,
    0.652_145_154_862_546_1,
    0.347_854_845_137_453_9,
];

/// `f(u) = 2 J1(u)/u` and `g(u) = f'(u)/u = −2 J2(u)/u²`, accurate near 0.
#[inline]
fn airy_f_g(u: f64) -> (f64, f64) {
    if u < 0.05 {
        let u2 = u * u;
        let f = 1.0 - u2 / 8.0 * (1.0 - u2 / 24.0 * (1.0 - u2 / 48.0));
        // J2(u) = (u²/8)(1 − u²/12 + u⁴/384 − u⁶/23040 …)
        let g = -0.25 * (1.0 - u2 / 12.0 * (1.0 - u2 / 32.0 * (1.0 - u2 / 60.0)));
        (f, g)
    } else {
        let j1 = libm::j1(u);
        let j0 = libm::j0(u);
        let f = 2.0 * j1 / u;
        let j2 = f - j0;
        (f, -2.0 * j2 / (u * u))
    }
}

/// A circular Airy spot integrated over square pixels, on a constant background.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct AirySpot {
    /// Centre, px.
    pub x_px: f64,
    /// Centre, px.
    pub y_px: f64,
    /// Integrated signal above the background, DN.
    pub flux_dn: f64,
    /// Radius of the first dark ring, px (`1.2197 λ N / pitch`).
    pub first_zero_radius_px: f64,
    /// Background, DN.
    pub background_dn: f64,
}

impl AirySpot {
    /// Expected value of the pixel centred at `(x, y)`, DN (the model [`SpotModel::Airy`]
    /// fits).
    pub fn pixel_mean(&self, x: f64, y: f64) -> f64 {
        let k = AIRY_J1_ZERO / self.first_zero_radius_px;
        self.background_dn + self.flux_dn * airy_pixel(x - self.x_px, y - self.y_px, k).0
    }
}

/// The normalised Airy PSF integrated over the pixel whose centre is `(dx, dy)` from the spot
/// centre, and its derivatives `(∂/∂x₀, ∂/∂y₀, ∂/∂k)` (x₀, y₀ the spot centre).
#[inline]
fn airy_pixel(dx: f64, dy: f64, k: f64) -> (f64, f64, f64, f64) {
    let c = k * k / (4.0 * core::f64::consts::PI);
    let c4 = k * k * k * k / (2.0 * core::f64::consts::PI);
    let (mut p, mut px, mut py, mut pk) = (0.0, 0.0, 0.0, 0.0);
    for (yb, wy) in GL4_X.iter().zip(&GL4_W) {
        let y = dy + 0.5 * yb;
        for (xa, wx) in GL4_X.iter().zip(&GL4_W) {
            let x = dx + 0.5 * xa;
            let r2 = x * x + y * y;
            let u = k * sqrt(r2);
            let (f, g) = airy_f_g(u);
            let w = 0.25 * wx * wy;
            p += w * c * f * f;
            // ∂A/∂x₀ = −∂A/∂x = −(k⁴/2π) f g x;  ∂A/∂k = (k/2π) f² + (k³ r²/2π) f g.
            let fg = f * g;
            px -= w * c4 * fg * x;
            py -= w * c4 * fg * y;
            pk += w * (k / (2.0 * core::f64::consts::PI) * f * f + k * k * k * r2 / (2.0 * core::f64::consts::PI) * fg);
        }
    }
    (p, px, py, pk)
}

/// The weighted ML fit of the pixel-integrated Airy model (state: x, y, flux, r₀, background),
/// with the shot-noise weights taken from a fixed Airy state.
struct AiryFit<'i, 'a, P: Pixel> {
    img: &'i ImageView<'a, P>,
    x0: usize,
    y0: usize,
    n: usize,
    noise_var: f64,
    gain: f64,
    weight_state: State,
}

impl<P: Pixel> AiryFit<'_, '_, P> {
    fn valid(&self, s: &State) -> bool {
        state_in_window(s, self.x0, self.y0, self.n, 0.3)
    }

    /// Shot-noise signal of the weights at pixel `(i, j)` of the window (a 2 × 2-point rule is
    /// ample for a weight).
    fn weight_signal(&self, i: usize, j: usize) -> f64 {
        let w = &self.weight_state;
        let k = AIRY_J1_ZERO / w[3];
        let (dx, dy) = ((self.x0 + i) as f64 - w[0], (self.y0 + j) as f64 - w[1]);
        let c = k * k / (4.0 * core::f64::consts::PI);
        let h = FRAC_1_SQRT_12; // 1/(2√3): the 2-point rule on [−½, ½]
        let mut p = 0.0;
        for (a, b) in [(-h, -h), (h, -h), (-h, h), (h, h)] {
            let (f, _) = airy_f_g(k * sqrt((dx + a) * (dx + a) + (dy + b) * (dy + b)));
            p += 0.25 * c * f * f;
        }
        (w[2] * p).max(0.0)
    }
}

impl<P: Pixel> Problem<5> for AiryFit<'_, '_, P> {
    type State = State;

    fn evaluate(&self, s: &State, acc: &mut Accumulator<5>) -> Result<(), InvalidState> {
        if !self.valid(s) {
            return Err(InvalidState);
        }
        let (f, b) = (s[2], s[4]);
        let k = AIRY_J1_ZERO / s[3];
        let dk_dr0 = -k / s[3];
        let want_j = acc.want_jacobian();
        for j in 0..self.n {
            let row = self.img.row(self.y0 + j);
            let row = row.get(self.x0..self.x0 + self.n).ok_or(InvalidState)?;
            let dy = (self.y0 + j) as f64 - s[1];
            for (i, v) in row.iter().enumerate() {
                let dx = (self.x0 + i) as f64 - s[0];
                let (p, px, py, pk) = airy_pixel(dx, dy, k);
                let var = self.noise_var + self.gain * self.weight_signal(i, j);
                let w = 1.0 / sqrt(var);
                let r = SVector::<f64, 1>::new((f * p + b - v.to_f64()) * w);
                if want_j {
                    let jac = SMatrix::<f64, 1, 5>::new(f * px * w, f * py * w, p * w, f * pk * dk_dr0 * w, w);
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

/// The Airy fit after the Gaussian one: window of at least `± 3 r₀` where the frame allows it
/// (else the Gaussian window), two weighted solves (weights from the start, then from the first
/// solution), and the normal equations at the result.
pub(crate) fn airy_stage<P: Pixel>(
    img: &ImageView<'_, P>,
    gfit: &SpotFit<'_, '_, P>,
    g: &State,
    gain: f64,
    saturation: u32,
    opts: &LmOptions,
) -> Result<ModelFit, SpotError> {
    // The pixel-integrated Gaussian closest to an Airy pattern has σ ≈ 0.3437 r₀
    // (0.42 λN / 1.22 λN).
    let r0 = g[3] / 0.3437;
    let start = State::new(g[0], g[1], g[2], r0, g[4]);
    let max_h = (MAX_FIT_SIDE - 1) / 2;
    let h_want = libm::ceil(3.0 * r0).max(((gfit.n - 1) / 2) as f64);
    let (cx, cy) = (libm::round(g[0]), libm::round(g[1]));
    let mut win = (gfit.x0, gfit.y0, gfit.n);
    if h_want <= max_h as f64 {
        let h = h_want as usize;
        let inside = cx - h as f64 >= 0.0
            && cy - h as f64 >= 0.0
            && cx + (h as f64) < img.width() as f64
            && cy + (h as f64) < img.height() as f64;
        if inside {
            let cand = (cx as usize - h, cy as usize - h, 2 * h + 1);
            if count_saturated(img, Roi::new(cand.0, cand.1, cand.2, cand.2), saturation) == 0 {
                win = cand;
            }
        }
    }
    let mut fit = AiryFit {
        img,
        x0: win.0,
        y0: win.1,
        n: win.2,
        noise_var: gfit.noise_var,
        gain,
        weight_state: start,
    };
    let r1 = lm::solve(&fit, start, opts);
    if !(r1.termination.converged() || r1.termination == lm::Termination::IterationLimit) || !fit.valid(&r1.state) {
        return Err(SpotError::FitFailed);
    }
    fit.weight_state = r1.state;
    let r2 = lm::solve(&fit, r1.state, opts);
    if !r2.termination.converged() || !fit.valid(&r2.state) {
        return Err(SpotError::FitFailed);
    }
    let s = r2.state;
    fit.weight_state = s;
    let ne = lm::normal_equations(&fit, &s, Loss::Squared).map_err(|_| SpotError::FitFailed)?;
    let cov = ne.jtj().cholesky().ok_or(SpotError::FitFailed)?.inverse();
    let k = AIRY_J1_ZERO / s[3];
    Ok(ModelFit {
        state: s,
        covariance: cov,
        cost: ne.cost(),
        pixels: (fit.n * fit.n) as u32,
        peak_dn: s[2] * k * k / (4.0 * core::f64::consts::PI),
        iterations: r1.iterations + r2.iterations,
    })
}

#[cfg(test)]
mod airy_tests {
    use super::*;

    #[test]
    fn airy_pixel_derivatives_match_central_differences() {
        let k = AIRY_J1_ZERO / 1.7;
        for &(dx, dy) in &[(0.0, 0.0), (0.3, -0.2), (1.1, 0.4), (-2.3, 1.7), (0.01, 0.02)] {
            let (p, px, py, pk) = airy_pixel(dx, dy, k);
            assert!(p > 0.0);
            let h = 1e-5;
            // ∂/∂x₀ = −∂/∂dx.
            let nx = -(airy_pixel(dx + h, dy, k).0 - airy_pixel(dx - h, dy, k).0) / (2.0 * h);
            let ny = -(airy_pixel(dx, dy + h, k).0 - airy_pixel(dx, dy - h, k).0) / (2.0 * h);
            let nk = (airy_pixel(dx, dy, k + h).0 - airy_pixel(dx, dy, k - h).0) / (2.0 * h);
            for (a, n) in [(px, nx), (py, ny), (pk, nk)] {
                assert!(
                    (a - n).abs() < 1e-8 * (1.0 + n.abs()),
                    "({dx}, {dy}): {a} vs {n} ({p} {px} {py} {pk})"
                );
            }
        }
        // Near zero the series and the Bessel forms agree.
        for u in [0.49, 0.5, 0.51] {
            let (f, g) = airy_f_g(u);
            let j1 = libm::j1(u);
            let j2 = 2.0 * j1 / u - libm::j0(u);
            assert!((f - 2.0 * j1 / u).abs() < 1e-12);
            assert!((g + 2.0 * j2 / (u * u)).abs() < 1e-9);
        }
    }
}
