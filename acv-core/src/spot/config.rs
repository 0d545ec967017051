//! The settings of [`find_spot`](super::find_spot) and the choice of the spot model.

use super::error::SpotError;

/// Settings of [`find_spot`](super::find_spot). The defaults suit a dark autocollimation frame with one spot.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct SpotConfig {
    /// Detection threshold above the background in units of the measured noise (> 0). At 8, a
    /// five-megapixel frame of Gaussian noise has no false detection.
    pub threshold_sigmas: f64,
    /// The threshold is at least this far above the background, DN (≥ 0): keeps a clean
    /// synthetic or very quiet frame from detecting the quantisation noise.
    pub min_contrast_dn: f64,
    /// The coarse search reads every `row_step`-th row (1 ..= 8). 2 halves the memory traffic
    /// and still sees every spot wider than σ ≈ 0.7 px.
    pub row_step: usize,
    /// A second region with at least this fraction of the spot's flux makes the frame
    /// ambiguous, `(0, 1]`.
    pub ambiguity_ratio: f64,
    /// A spot has at least this many above-threshold pixels (1 ..= 10 000); smaller regions
    /// are hot pixels or specks and are ignored.
    pub min_pixels: u32,
    /// Half-width of the fit window in units of the spot width (3 ..= 8).
    pub window_sigmas: f64,
    /// Saturation level, DN; `None`: the view's `2^bits − 1`.
    pub saturation_dn: Option<u32>,
    /// Conversion gain, DN per electron, for the shot-noise weights (≥ 0); `None`: estimated
    /// from the fit residuals.
    pub gain_dn_per_e: Option<f64>,
    /// Refuse a fit whose `χ²/(n − 5)` is larger ([`SpotError::BadFit`]); infinity to accept
    /// any (the default, since a real spot is only approximately Gaussian).
    pub max_reduced_chi2: f64,
    /// The spot model of the final fit: [`SpotModel::Gaussian`] (the default) or
    /// [`SpotModel::Airy`] for a diffraction-limited spot.
    pub model: SpotModel,
}

/// The model whose pixel integrals [`find_spot`](super::find_spot) fits to the spot.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum SpotModel {
    /// Circular Gaussian (centre, flux, σ, background), exact `erf` pixel integrals, separable:
    /// fast, and efficient for a Gaussian-like spot. On an Airy spot it stays near the Airy bound
    /// but shifts the centre by a few thousandths of a pixel at sub-pixel phases between 0 and ½
    /// (the model's misfit is not symmetric about the pixel grid there); measured by
    /// `acv-sim/tests/airy_spot.rs`, the numbers are in `docs/front-end.md`.
    #[default]
    Gaussian,
    /// Airy pattern `(k²/4π)(2 J1(k r)/(k r))²`, `k = j₁,₁ / r₀` ([`crate::math::AIRY_J1_ZERO`];
    /// centre, flux, first-zero radius `r₀`, background), integrated over each pixel by 4 × 4 Gauss–Legendre points
    /// (accurate to ~1e-5 of the peak for r₀ ≥ 1.5 px), fitted after the Gaussian fit and
    /// started from it over a window of at least `± 3 r₀`. An order of magnitude dearer than the
    /// Gaussian fit (`tools/profile/spot_cost.rs` under callgrind; numbers in
    /// `docs/front-end.md`).
    Airy,
}

impl Default for SpotConfig {
    fn default() -> Self {
        SpotConfig {
            threshold_sigmas: 8.0,
            min_contrast_dn: 3.0,
            row_step: 2,
            ambiguity_ratio: 0.25,
            min_pixels: 3,
            window_sigmas: 4.0,
            saturation_dn: None,
            gain_dn_per_e: None,
            max_reduced_chi2: f64::INFINITY,
            model: SpotModel::Gaussian,
        }
    }
}

impl SpotConfig {
    /// Check every field against its documented range.
    pub fn validate(&self) -> Result<(), SpotError> {
        let ok = self.threshold_sigmas.is_finite()
            && self.threshold_sigmas > 0.0
            && self.min_contrast_dn.is_finite()
            && self.min_contrast_dn >= 0.0
            && (1..=8).contains(&self.row_step)
            && self.ambiguity_ratio > 0.0
            && self.ambiguity_ratio <= 1.0
            && (1..=10_000).contains(&self.min_pixels)
            && (3.0..=8.0).contains(&self.window_sigmas)
            && self.saturation_dn.is_none_or(|s| s >= 1)
            && self.gain_dn_per_e.is_none_or(|g| g.is_finite() && g >= 0.0)
            && !self.max_reduced_chi2.is_nan()
            && self.max_reduced_chi2 > 0.0;
        if ok { Ok(()) } else { Err(SpotError::InvalidConfig) }
    }
}
