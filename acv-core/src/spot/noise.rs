//! The sensor's noise model, the weights of the spot fits and the input of the Cramér–Rao bound.
//!
//! A pixel's value in DN is `gain · N_e + black + read` with `N_e` Poisson (photo-electrons) and
//! `read` Gaussian, then quantised. Its variance is
//!
//! ```text
//! var(μ) = σ_read² + gain · (μ − black) + q² / 12
//! ```
//!
//! ([`NoiseModel::variance_dn2`]). For estimation the finder measures `σ_bg² = var(background)`
//! directly (it contains the read noise, the background's shot noise and quantisation) and adds
//! `gain · s` for the spot signal `s`; the gain (DN per electron) is configured, or, when unknown,
//! estimated from the spot itself by the photon-transfer relation on differences of
//! point-symmetric pixel pairs (corrected for the noise the fit absorbs; see the `gain` stage),
//! which is blind to any symmetric model error, so the χ² test keeps its power without a
//! configured gain.

/// The sensor's noise: read noise, shot noise through the gain, quantisation.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct NoiseModel {
    /// Read noise (everything independent of the signal), DN.
    pub read_noise_dn: f64,
    /// Conversion gain, DN per photo-electron (0: no shot noise).
    pub gain_dn_per_e: f64,
    /// Black level (the value of zero electrons), DN.
    pub black_level_dn: f64,
    /// Quantisation step, DN (1 for integer pixels, 0 to leave quantisation out).
    pub quantisation_dn: f64,
}

impl NoiseModel {
    /// Variance of a pixel whose mean is `mean_dn`:
    /// `read² + gain · max(mean − black, 0) + q² / 12`, DN².
    pub fn variance_dn2(&self, mean_dn: f64) -> f64 {
        let shot = mean_dn - self.black_level_dn;
        self.read_noise_dn * self.read_noise_dn
            + self.gain_dn_per_e * if shot > 0.0 { shot } else { 0.0 }
            + self.quantisation_dn * self.quantisation_dn / 12.0
    }

    pub(crate) fn valid(&self) -> bool {
        let f = [
            self.read_noise_dn,
            self.gain_dn_per_e,
            self.black_level_dn,
            self.quantisation_dn,
        ];
        f.iter().all(|x| x.is_finite()) && self.gain_dn_per_e >= 0.0 && self.variance_dn2(self.black_level_dn) > 0.0
    }
}
