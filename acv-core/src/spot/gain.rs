//! The shot-noise gain estimated from the spot itself (when it is not configured), for the fit's
//! weights and the χ² test.

use nalgebra::{Matrix2, SMatrix, SVector, Vector2};

use super::fit::{MAX_FIT_SIDE, SpotFit, State};
use super::gaussian::Profile;
use crate::image::Pixel;
use crate::lm::{self, Loss};
use crate::math::sqrt;

/// A shot-noise gain estimated from the spot itself, with its standard uncertainty.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct GainEstimate {
    /// Gain, DN per electron.
    pub(crate) gain: f64,
    /// Its standard uncertainty, DN per electron.
    pub(crate) sigma: f64,
}

/// Shot-noise gain from the photon-transfer relation inside the fit window, measured on
/// differences of **point-symmetric pixel pairs**.
///
/// Any centrosymmetric spot (Gaussian, Airy, a defocus disc, two merged spots of equal flux, an
/// elongated spot) has equal means at `p` and its mirror image `p' = 2m − p` through the centre.
/// With `m` the centre rounded to the nearest half pixel (so that `p'` is a pixel centre) and the
/// fitted model's own difference `μ_p − μ_p'` subtracted (it accounts for the sub-pixel offset of
/// `m` from the centre), the pair residual `d = r_p − r_p'` is zero-mean whatever the exact
/// profile is, and
///
/// ```text
/// E[d²] = 2 σ_bg² + g (s_p + s_p') − Δᵀ C Δ,        Δ = J_p − J_p'
/// ```
///
/// with `s` the spot signal, `J` the model Jacobian and `C` the fit's covariance: the last term
/// is the part of the noise the fit absorbed (leverage; here only the two centre parameters,
/// since the symmetric ones cancel in `Δ`). `g` is the generalised-least-squares solution of
/// that linear relation with weights `1 / (2 E[d²]²)` (iterated, since `C` and the weights
/// depend on `g`), with the intercept `2 σ_bg²` fitted too (the window's own background
/// variance: the frame-wide robust estimate is a few per cent high when the spot covers a
/// visible fraction of a small view, or at sub-DN noise where quantisation dominates, and with a
/// weak shot signal such an offset biases `g` by ten per cent). Its uncertainty is the
/// asymptotic `√(M⁻¹)₁₁` of those normal equations `M`: it leaves out that the weights come from
/// the same frame, and is measured 8–12 % below the observed scatter of `g` (whose relative
/// standard deviation is 30–80 % from one spot; `acv-sim/tests/spot_gain.rs`).
///
/// Why not the raw residuals (the earlier estimator): (a) a fit absorbs noise where its
/// leverage is, and for a spot that is exactly the few bright pixels that dominate a regression
/// on the signal, so `E[r²] = var · (1 − h)` with `h` up to ~0.5 there; uncorrected, that gave
/// 0.22 DN/e⁻ instead of 0.38 on the full fixture and a `sigma_px` about 22 % too small;
/// (b) raw residuals also contain any *model error*, which a gain fitted to them absorbs, so the
/// χ² test could not see two merged spots without a configured gain. Pair differences cancel
/// every symmetric model error, so the gain stays the sensor's and the χ² keeps its power.
pub(crate) fn estimate_gain<P: Pixel>(fit: &mut SpotFit<'_, '_, P>, s: &State, iterations: usize) -> GainEstimate {
    let n = fit.n;
    let px = Profile::<MAX_FIT_SIDE>::new(fit.x0 as f64, n, s[0], s[3]);
    let py = Profile::<MAX_FIT_SIDE>::new(fit.y0 as f64, n, s[1], s[3]);
    let (f, b) = (s[2], s[4]);
    // Twice the mirror centre, in window coordinates (an integer: the mirror is on the
    // half-pixel grid).
    let m2x = libm::round(2.0 * (s[0] - fit.x0 as f64)) as i64;
    let m2y = libm::round(2.0 * (s[1] - fit.y0 as f64)) as i64;
    let bg2 = 2.0 * fit.noise_var;
    let jac = |i: usize, j: usize| {
        SVector::<f64, 5>::new(
            f * px.dc[i] * py.g[j],
            f * px.g[i] * py.dc[j],
            px.g[i] * py.g[j],
            f * (px.ds[i] * py.g[j] + px.g[i] * py.ds[j]),
            1.0,
        )
    };
    let (img, wx0, wy0) = (fit.img, fit.x0, fit.y0);
    let value = |i: usize, j: usize| -> Option<f64> { img.row(wy0 + j).get(wx0 + i).map(|v| v.to_f64()) };
    // Visit every point-symmetric pair with `(x, y, w)` for the relation `y = a + g x`, with the
    // weights of the current `(a, g)` and the fit covariance `cov`.
    let pairs = |a_bg: f64, g: f64, cov: &SMatrix<f64, 5, 5>, visit: &mut dyn FnMut(f64, f64, f64)| {
        for j in 0..n {
            let jp = m2y - j as i64;
            if jp < 0 || jp >= n as i64 {
                continue;
            }
            let jp = jp as usize;
            for i in 0..n {
                let ip = m2x - i as i64;
                if ip < 0 || ip >= n as i64 {
                    continue;
                }
                let ip = ip as usize;
                // Each unordered pair once; the self-pair (the mirror pixel) carries nothing.
                if (jp, ip) <= (j, i) {
                    continue;
                }
                let (Some(va), Some(vb)) = (value(i, j), value(ip, jp)) else {
                    continue;
                };
                let (sa, sb) = (f * px.g[i] * py.g[j], f * px.g[ip] * py.g[jp]);
                let d = (va - sa - b) - (vb - sb - b);
                let delta = jac(i, j) - jac(ip, jp);
                let q = (delta.transpose() * cov * delta)[(0, 0)];
                let x = (sa + sb).max(0.0);
                let e = (a_bg + g * x - q).max(0.5 * a_bg);
                visit(x, d * d + q, 1.0 / (2.0 * e * e));
            }
        }
    };
    let mut est = GainEstimate { gain: 0.0, sigma: 0.0 };
    let mut a_bg = bg2;
    for _ in 0..iterations {
        fit.set_weights(s, est.gain);
        let Ok(ne) = lm::normal_equations(&*fit, s, Loss::Squared) else {
            break;
        };
        let Some(chol) = ne.jtj().cholesky() else {
            break;
        };
        let cov = chol.inverse();
        // Weighted least squares of `d² + q = a + g x`.
        let mut m = Matrix2::<f64>::zeros();
        let mut rhs = Vector2::<f64>::zeros();
        pairs(a_bg, est.gain, &cov, &mut |x, y, w| {
            m += Matrix2::new(w, w * x, w * x, w * x * x);
            rhs += Vector2::new(w * y, w * x * y);
        });
        let Some(minv) = m.try_inverse() else {
            break;
        };
        let sol = minv * rhs;
        if !sol.iter().all(|v| v.is_finite()) {
            break;
        }
        // A negative intercept or slope is noise around zero: keep the physical range.
        a_bg = sol[0].max(0.25 * bg2);
        est = GainEstimate {
            gain: sol[1].max(0.0),
            sigma: sqrt(minv[(1, 1)].max(0.0)),
        };
    }
    est
}
