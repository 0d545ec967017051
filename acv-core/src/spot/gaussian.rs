//! The pixel-integrated circular Gaussian spot: its pixel means and derivatives (the model of the
//! fit stage), and its Cramér–Rao bound.
//!
//! [`gaussian_spot_crb`] computes the bound for a pixel-integrated Gaussian spot on a constant
//! background. The per-pixel mean is
//! `μ_ij = F · gx_i · gy_j + B` with `gx_i = Φ((x_i + ½ − x₀)/σ) − Φ((x_i − ½ − x₀)/σ)`; all
//! five parameters `θ = (x₀, y₀, F, σ, B)` are unknown (the fit estimates them, and ignoring the
//! nuisance parameters would understate the bound). The Fisher information is
//!
//! ```text
//! I(θ) = Σ_ij ∇μ_ij ∇μ_ijᵀ / var(μ_ij)
//! ```
//!
//! which is exact for Gaussian noise and for pure Poisson noise, and for their sum is the
//! standard shifted-Poisson approximation (the Gaussian read noise replaced by a Poisson variable
//! of the same variance, [`NoiseModel`]); quantisation enters as its `q²/12` variance. The sum
//! runs over a window of `± (8σ + 4)` px, beyond which the information is negligible; the bound
//! is `cov(θ̂) ≥ I⁻¹` and the reported `σ_x = √(I⁻¹)₀₀`. For a background-limited spot it tends
//! to the textbook `σ_x ≈ √(8π) σ² σ_bg / F` (for `σ ≫ 1` px); for a shot-limited one to
//! `σ / √N_e`. [`gaussian_spot_crb`], an analysis tool, needs about 20 kB of stack.

use nalgebra::{SMatrix, SVector};

use super::error::SpotError;
use super::noise::NoiseModel;
use crate::math::{FRAC_1_SQRT_2PI, abs, sqrt};

/// Side of the window the Cramér–Rao bound is summed over, at most.
const CRB_MAX_SIDE: usize = 401;

/// A circular Gaussian spot integrated over square pixels, on a constant background.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct GaussianSpot {
    /// Centre, px (pixel-centre convention of [`crate::conventions`]).
    pub x_px: f64,
    /// Centre, px.
    pub y_px: f64,
    /// Integrated signal above the background, DN.
    pub flux_dn: f64,
    /// Standard deviation of the Gaussian, px.
    pub sigma_px: f64,
    /// Background, DN.
    pub background_dn: f64,
}

impl GaussianSpot {
    fn valid(&self) -> bool {
        [self.x_px, self.y_px, self.flux_dn, self.sigma_px, self.background_dn]
            .iter()
            .all(|x| x.is_finite())
            && self.sigma_px > 0.0
            && abs(self.x_px) < 1e9
            && abs(self.y_px) < 1e9
    }

    /// Expected value of the pixel centred at `(x, y)`, DN.
    pub fn pixel_mean(&self, x: f64, y: f64) -> f64 {
        self.background_dn
            + self.flux_dn * pixel_fraction(x, self.x_px, self.sigma_px) * pixel_fraction(y, self.y_px, self.sigma_px)
    }
}

/// `Φ((u + ½ − c)/σ) − Φ((u − ½ − c)/σ)`, accurate in both tails.
fn pixel_fraction(u: f64, c: f64, s: f64) -> f64 {
    let a = (u + 0.5 - c) / s;
    let b = (u - 0.5 - c) / s;
    cdf_diff(tail(a), a, tail(b), b)
}

/// `0.5 · erfc(|z| / √2)`: the normal tail beyond `|z|`.
#[inline]
fn tail(z: f64) -> f64 {
    0.5 * libm::erfc(abs(z) * core::f64::consts::FRAC_1_SQRT_2)
}

/// `Φ(a) − Φ(b)` (`a > b`) from the tails `ta = tail(a)`, `tb = tail(b)` without cancellation.
#[inline]
fn cdf_diff(ta: f64, a: f64, tb: f64, b: f64) -> f64 {
    if b >= 0.0 {
        tb - ta
    } else if a <= 0.0 {
        ta - tb
    } else {
        1.0 - ta - tb
    }
}

/// The pixel-integrated Gaussian along one axis over `n` consecutive pixels, with derivatives
/// with respect to the centre and the width.
#[derive(Clone, Copy)]
pub(crate) struct Profile<const N: usize> {
    /// Pixel fractions `gx_i`.
    pub(crate) g: [f64; N],
    /// Their derivatives with respect to the centre.
    pub(crate) dc: [f64; N],
    /// Their derivatives with respect to the width.
    pub(crate) ds: [f64; N],
}

impl<const N: usize> Profile<N> {
    /// Pixels centred at `start, start + 1, …`, Gaussian centre `c`, width `s`.
    pub(crate) fn new(start: f64, n: usize, c: f64, s: f64) -> Self {
        let n = n.min(N);
        let mut p = Profile {
            g: [0.0; N],
            dc: [0.0; N],
            ds: [0.0; N],
        };
        let inv = 1.0 / s;
        // Edge k at start - 0.5 + k; pixel i spans edges i and i + 1.
        let mut zb = (start - 0.5 - c) * inv;
        let mut tb = tail(zb);
        let mut pb = FRAC_1_SQRT_2PI * libm::exp(-0.5 * zb * zb);
        for i in 0..n {
            let za = (start + i as f64 + 0.5 - c) * inv;
            let ta = tail(za);
            let pa = FRAC_1_SQRT_2PI * libm::exp(-0.5 * za * za);
            p.g[i] = cdf_diff(ta, za, tb, zb);
            p.dc[i] = -(pa - pb) * inv;
            p.ds[i] = -(za * pa - zb * pb) * inv;
            zb = za;
            tb = ta;
            pb = pa;
        }
        p
    }
}

/// The Cramér–Rao bound of a Gaussian spot's parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SpotBound {
    /// Bound on the standard deviation of the centre's `x`, px.
    pub sigma_x_px: f64,
    /// Bound on the standard deviation of the centre's `y`, px.
    pub sigma_y_px: f64,
    /// The inverse Fisher information, order `x, y, flux, sigma, background`.
    pub covariance: SMatrix<f64, 5, 5>,
}

/// The Cramér–Rao bound of the centre (and the other four parameters) of `spot` measured under
/// `noise`, all five parameters unknown; see the module documentation for the model. Widths
/// from 0.05 to 24 px. Public as an analysis tool: the accuracy tests and the simulator compare
/// the finder's scatter with it.
pub fn gaussian_spot_crb(spot: &GaussianSpot, noise: &NoiseModel) -> Result<SpotBound, SpotError> {
    if !(spot.valid() && noise.valid() && spot.sigma_px <= 24.0 && spot.sigma_px > 0.05) {
        return Err(SpotError::InvalidModel);
    }
    let h = ((libm::ceil(8.0 * spot.sigma_px + 4.0)) as usize).min(CRB_MAX_SIDE / 2);
    let n = 2 * h + 1;
    let x0 = libm::round(spot.x_px) - h as f64;
    let y0 = libm::round(spot.y_px) - h as f64;
    let (f, s, b) = (spot.flux_dn, spot.sigma_px, spot.background_dn);
    let px = Profile::<CRB_MAX_SIDE>::new(x0, n, spot.x_px, s);
    let py = Profile::<CRB_MAX_SIDE>::new(y0, n, spot.y_px, s);
    let mut fisher = SMatrix::<f64, 5, 5>::zeros();
    for j in 0..n {
        for i in 0..n {
            let gg = px.g[i] * py.g[j];
            let mean = f * gg + b;
            let var = noise.variance_dn2(mean);
            let jac = SVector::<f64, 5>::new(
                f * px.dc[i] * py.g[j],
                f * px.g[i] * py.dc[j],
                gg,
                f * (px.ds[i] * py.g[j] + px.g[i] * py.ds[j]),
                1.0,
            );
            fisher += jac * jac.transpose() / var;
        }
    }
    let cov = fisher.cholesky().ok_or(SpotError::InvalidModel)?.inverse();
    if !cov.iter().all(|x| x.is_finite()) || cov[(0, 0)] <= 0.0 || cov[(1, 1)] <= 0.0 {
        return Err(SpotError::InvalidModel);
    }
    Ok(SpotBound {
        sigma_x_px: sqrt(cov[(0, 0)]),
        sigma_y_px: sqrt(cov[(1, 1)]),
        covariance: cov,
    })
}
