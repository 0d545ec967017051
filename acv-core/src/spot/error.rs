//! Why the spot finder (or the Cramér–Rao bound) gave no answer.

use core::fmt;

/// Why no spot measurement came out.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum SpotError {
    /// A [`SpotConfig`](crate::spot::SpotConfig) field is out of its documented range.
    InvalidConfig,
    /// A [`GaussianSpot`](crate::spot::GaussianSpot) or [`NoiseModel`](crate::spot::NoiseModel) given to
    /// [`gaussian_spot_crb`](crate::spot::gaussian_spot_crb) is not finite or
    /// not physical (width or variance not positive).
    InvalidModel,
    /// Nothing above the threshold (or only specks smaller than `min_pixels`).
    NoSpot,
    /// More than one region carries at least `ambiguity_ratio` of the brightest one's flux.
    SeveralSpots {
        /// Comparable regions, the brightest included.
        count: u32,
    },
    /// The spot, or the window its centre needs, reaches the edge of the view.
    TouchesBorder,
    /// Pixels of the spot are at or above the saturation level.
    Saturated {
        /// Saturated pixels counted in the spot's search box.
        pixels: u32,
    },
    /// The spot is larger than the fit or search window allows.
    TooLarge,
    /// More above-threshold regions (or runs on one row) than the fixed tables hold.
    TooManyRegions,
    /// The model fit did not converge or ended at a degenerate solution.
    FitFailed,
    /// The fit converged but does not explain the pixels (`reduced_chi2` above
    /// [`SpotConfig::max_reduced_chi2`](crate::spot::SpotConfig::max_reduced_chi2)): two merged spots, a non-Gaussian spot, or a wrong gain.
    BadFit {
        /// `χ² / (n − 5)` of the fit.
        reduced_chi2: f64,
    },
}

impl fmt::Display for SpotError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SpotError::InvalidConfig => write!(f, "invalid spot-finder configuration"),
            SpotError::InvalidModel => write!(f, "invalid spot or noise model"),
            SpotError::NoSpot => write!(f, "no spot above the threshold"),
            SpotError::SeveralSpots { count } => write!(f, "{count} comparable spots: ambiguous"),
            SpotError::TouchesBorder => write!(f, "the spot touches the border of the image"),
            SpotError::Saturated { pixels } => write!(f, "the spot is saturated ({pixels} px)"),
            SpotError::TooLarge => write!(f, "the spot is larger than the fit window allows"),
            SpotError::TooManyRegions => write!(f, "too many bright regions in the image"),
            SpotError::FitFailed => write!(f, "the spot model fit failed"),
            SpotError::BadFit { reduced_chi2 } => {
                write!(f, "the spot model does not fit (reduced chi2 {reduced_chi2:.2})")
            }
        }
    }
}

impl core::error::Error for SpotError {}
