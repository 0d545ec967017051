//! The autocollimation spot: find it, measure its centre at the noise limit, and say how well it
//! was measured. (What the centre means for the mirror is the channel's business:
//! [`Autocollimator::reading`](crate::autocollimation::Autocollimator::reading) turns the centre
//! and its covariance into the mirror normal and tilts.)
//!
//! ## Why it is built this way
//! A returned spot covers a few hundred pixels of a five-megapixel frame, and the tilt is only as
//! good as the spot centre (1 px at `f = 14 500 px` is 7 arcsec). So the finder spends almost
//! nothing on the empty frame and everything on the spot. The pipeline, each stage in its own
//! module, is [`find_spot`]:
//!
//! 1. `background` — **background and noise** from a sparse grid of about 16 000 pixels
//!    ([`estimate_background`]): median and inter-quartile range of a zooming 256-bin histogram,
//!    no allocation, no sort.
//! 2. `regions` — **threshold** at `level + max(k · noise, min_contrast)` and **connected
//!    regions** on every `row_step`-th row ([`find_regions`]): vectorised chunk maxima, runs,
//!    a union–find over a fixed table ([`MAX_REGIONS`]), isolated hot pixels dropped.
//! 3. `select` — **selection** of the spot: the region with the largest background-subtracted
//!    flux, or a typed refusal rather than a wrong measurement ([`SpotError::NoSpot`],
//!    [`SpotError::SeveralSpots`], [`SpotError::TouchesBorder`], [`SpotError::Saturated`]); around
//!    the chosen region the search is repeated on every row at full resolution, which separates
//!    spots the coarse pass merged.
//! 4. `solve` — **subpixel centre** by a maximum-likelihood fit (the problem in `fit`) of a
//!    pixel-integrated circular Gaussian (`gaussian`: exact `erf` pixel integrals, separable) with the fixed-size
//!    Levenberg–Marquardt solver of [`crate::lm`], weighted by the noise model (`noise`,
//!    [`NoiseModel`]) with the gain configured or estimated from the spot (`gain`).
//!    [`SpotModel::Airy`] refines the result with the Airy pattern (`airy`).
//! 5. **Uncertainty** of the centre: the inverse of the Fisher information `JᵀWJ` of that fit at
//!    the solution, with the noise model built from the *measured* background noise. It is the
//!    Cramér–Rao bound of the spot as measured ([`gaussian_spot_crb`] computes it for a known
//!    spot); the tests check that the actual scatter matches it.
//!
//! ## Limits
//! Spots of width σ from about 0.7 px (below that the centre locks to pixels for any estimator)
//! up to about 11 px (fit window [`MAX_FIT_SIDE`] px); a search window around the coarse region
//! of at most [`MAX_SEARCH_SIDE`] px; at most [`MAX_REGIONS`] above-threshold regions per frame
//! and [`MAX_RUNS`] runs per row (a cluttered frame is refused with
//! [`SpotError::TooManyRegions`]; use a region of interest). Two spots whose footprints touch
//! merge into one region; [`SpotConfig::max_reduced_chi2`] catches them, with the gain configured
//! or estimated.
//! [`find_spot`] needs about 12 kB of stack (the region tables and the fit's profiles, never at
//! the same time); [`gaussian_spot_crb`], an analysis tool, about 20 kB.

mod airy;
mod background;
mod config;
mod error;
mod fit;
mod gain;
mod gaussian;
mod noise;
mod regions;
mod select;
mod solve;

use nalgebra::{Matrix2, Vector2};

pub use airy::AirySpot;
pub use background::{Background, estimate_background};
pub use config::{SpotConfig, SpotModel};
pub use error::SpotError;
pub use fit::MAX_FIT_SIDE;
pub use gaussian::{GaussianSpot, SpotBound, gaussian_spot_crb};
pub use noise::NoiseModel;
pub use regions::{MAX_REGIONS, MAX_RUNS, Region, RegionSearch, Regions, find_regions};
pub use select::MAX_SEARCH_SIDE;

use crate::image::{ImageView, Pixel};
use crate::math::sqrt;

/// A measured spot. Coordinates are full-frame pixels (a region of interest's origin is added).
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Spot {
    /// Centre `x`, px.
    pub x_px: f64,
    /// Centre `y`, px.
    pub y_px: f64,
    /// Variance of `x`, px² (from the measured noise; the Cramér–Rao bound at the estimate).
    pub var_x_px2: f64,
    /// Covariance of `x` and `y`, px².
    pub cov_xy_px2: f64,
    /// Variance of `y`, px².
    pub var_y_px2: f64,
    /// Width, px: the fitted Gaussian's standard deviation, or for [`SpotModel::Airy`] the
    /// fitted first-zero radius `r₀`.
    pub width_px: f64,
    /// Integrated signal above the local background, DN.
    pub flux_dn: f64,
    /// Peak of the fitted PSF above the local background, DN: `flux / (2π σ²)` (Gaussian) or
    /// `flux · k² / 4π` (Airy).
    pub peak_dn: f64,
    /// Local background from the fit, DN.
    pub background_dn: f64,
    /// Frame background (median of the sample), DN.
    pub frame_background_dn: f64,
    /// Measured background noise, DN.
    pub noise_dn: f64,
    /// Detection threshold used, DN.
    pub threshold_dn: f64,
    /// Peak signal-to-noise ratio `peak / noise`.
    pub snr: f64,
    /// Gain used for the weights, DN per electron.
    pub gain_dn_per_e: f64,
    /// Standard uncertainty of an estimated gain, DN per electron (0 when configured). The
    /// centre's reported variance scales about linearly with the gain in the shot-noise limit,
    /// so its relative uncertainty is up to this relative uncertainty.
    pub gain_sigma_dn_per_e: f64,
    /// Whether that gain was estimated from the spot (point-symmetric pixel pairs, not
    /// configured).
    pub gain_estimated: bool,
    /// `χ² / (n − 5)` of the weighted fit (≈ 1 when the noise model and the Gaussian hold).
    pub reduced_chi2: f64,
    /// Pixels in the fit window.
    pub pixels_fitted: u32,
    /// Levenberg–Marquardt iterations, all solves.
    pub iterations: u32,
    /// The model that gave the centre.
    pub model: SpotModel,
}

impl Spot {
    /// Centre `(x, y)`, px.
    pub fn centre(&self) -> Vector2<f64> {
        Vector2::new(self.x_px, self.y_px)
    }

    /// Covariance of the centre, px².
    pub fn covariance(&self) -> Matrix2<f64> {
        Matrix2::new(self.var_x_px2, self.cov_xy_px2, self.cov_xy_px2, self.var_y_px2)
    }

    /// Standard uncertainties `(u_x, u_y)` of the centre, px.
    pub fn uncertainty_px(&self) -> (f64, f64) {
        (sqrt(self.var_x_px2), sqrt(self.var_y_px2))
    }
}

/// Find the autocollimation spot in `img` and measure it (see the module documentation for the
/// method and the failures). Never panics; the work is bounded by the frame size.
pub fn find_spot<P: Pixel>(img: &ImageView<'_, P>, cfg: &SpotConfig) -> Result<Spot, SpotError> {
    cfg.validate()?;
    find_spot_with_background(img, &estimate_background(img), cfg)
}

/// [`find_spot`] with the background and noise already estimated, typically on the whole frame
/// when `img` is a region of interest of it ([`crate::tracking`]): the threshold and the noise
/// model are then the full frame's, and the spot found in the region is the one the full frame
/// gives, to the rounding of its coordinates (a region's own estimate, from fewer pixels
/// and with the spot in them, would weight the fit differently).
pub fn find_spot_with_background<P: Pixel>(
    img: &ImageView<'_, P>,
    bg: &Background,
    cfg: &SpotConfig,
) -> Result<Spot, SpotError> {
    cfg.validate()?;
    let bg = *bg;
    let saturation = cfg.saturation_dn.unwrap_or(img.max_value());
    let contrast = (cfg.threshold_sigmas * bg.noise_dn).max(cfg.min_contrast_dn);
    let thr_f = libm::floor(bg.level_dn + contrast);
    if !(thr_f < img.max_value() as f64) {
        return Err(SpotError::NoSpot);
    }
    let threshold = if thr_f > 0.0 { thr_f as u32 } else { 0 };
    let mut search = RegionSearch {
        threshold,
        level_dn: bg.level_dn,
        row_step: cfg.row_step,
        pair_filter: true,
        saturation,
    };

    // Coarse pass over the whole view (in a function of its own, so that its region table is off
    // the stack before the next search).
    let search_box = select::coarse_stage(img, &search, cfg)?;

    // Full resolution around it.
    search.row_step = 1;
    search.pair_filter = false;
    let main = select::fine_stage(img, search_box, &search, cfg)?;

    // Start values and the Gaussian fit.
    let start = solve::start_values(img, &main, search_box, &bg, threshold, saturation, cfg)?;
    let mut g = solve::gaussian_stage(img, &start, &bg, saturation, cfg)?;
    let (gain, gain_sigma, gain_estimated) = (g.gain, g.gain_sigma, g.gain_estimated);
    // The final model at the Gaussian solution.
    let m = match cfg.model {
        SpotModel::Gaussian => solve::gaussian_model(&mut g.fit, &g.state, gain)?,
        SpotModel::Airy => airy::airy_stage(img, &g.fit, &g.state, gain, saturation, &solve::solve_options())?,
    };
    let iterations = g.iterations + m.iterations;
    let (s, cov, cost, pixels, peak_dn) = (m.state, m.covariance, m.cost, m.pixels, m.peak_dn);
    if !cov.iter().all(|v| v.is_finite()) || cov[(0, 0)] <= 0.0 || cov[(1, 1)] <= 0.0 {
        return Err(SpotError::FitFailed);
    }
    let reduced_chi2 = 2.0 * cost / (pixels as f64 - 5.0);
    if reduced_chi2 > cfg.max_reduced_chi2 {
        return Err(SpotError::BadFit { reduced_chi2 });
    }
    let (ox, oy) = img.origin();
    Ok(Spot {
        x_px: s[0] + ox as f64,
        y_px: s[1] + oy as f64,
        var_x_px2: cov[(0, 0)],
        cov_xy_px2: cov[(0, 1)],
        var_y_px2: cov[(1, 1)],
        width_px: s[3],
        flux_dn: s[2],
        peak_dn,
        background_dn: s[4],
        frame_background_dn: bg.level_dn,
        noise_dn: bg.noise_dn,
        threshold_dn: threshold as f64,
        snr: peak_dn / bg.noise_dn,
        gain_dn_per_e: gain,
        gain_sigma_dn_per_e: gain_sigma,
        gain_estimated,
        reduced_chi2,
        pixels_fitted: pixels,
        iterations,
        model: cfg.model,
    })
}
