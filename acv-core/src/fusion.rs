//! Where the measured tilt enters the resection: from an autocollimation reading (the mirror's
//! two tilts, their statistical covariance, the instant) to the [`MirrorConstraint`] of the
//! constrained estimators.
//!
//! Three rules, written once and used by the measurement sequence ([`crate::sequence`]), the
//! Monte Carlo twin (`acv-sim`) and `acv resect`:
//!
//! 1. **The normal**: the tilts give the mirror normal in the channel frame
//!    ([`normal_from_tilts`]); the channel's boresight takes it to the camera frame.
//! 2. **The uncertainty**: the standard uncertainty per tilt given to the resection is the
//!    channel's characterisation `sigma_tilt_rad` and the larger statistical variance of the
//!    two tilts in quadrature, `√(σ_char² + max(var θ, var ψ))` ([`tilt_sigma_rad`]).
//! 3. **Continuous mode**: a photogrammetry frame between two autocollimation frames gets the
//!    tilts linearly interpolated to its instant ([`interpolate`]); the two readings are
//!    independent, so their covariances combine with the weights squared.
//!
//! The spot → tilts step (the channel geometry) is the autocollimator's
//! ([`crate::autocollimation`]); this module starts from tilts.

use nalgebra::Matrix2;

use crate::autocollimation::{Autocollimator, normal_from_tilts};
use crate::math::{Vec3, sqrt};
use crate::resection::MirrorConstraint;
use crate::time::{Duration, Instant};

/// One autocollimation reading: the exact tilts of the mirror in the channel frame, their
/// statistical covariance and the instant they refer to.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TiltReading {
    /// Exact tilt about the channel's `+y`, rad (see [`crate::conventions`]).
    pub theta_rad: f64,
    /// Exact tilt about the channel's `-x`, rad.
    pub psi_rad: f64,
    /// Statistical covariance of `(θ, ψ)` from the spot centre, rad².
    pub covariance: Matrix2<f64>,
    /// The instant of the reading (the middle of the exposure).
    pub time: Instant,
}

/// The tilts used for a measurement: the reading, its uncertainties and the mirror normal in
/// the camera frame, ready to become a [`MirrorConstraint`] ([`Tilts::constraint`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Tilts {
    /// Exact tilt about the channel's `+y`, rad (see [`crate::conventions`]).
    pub theta_rad: f64,
    /// Exact tilt about the channel's `-x`, rad.
    pub psi_rad: f64,
    /// Statistical standard uncertainty of `theta` from the spot centre(s), rad.
    pub sigma_theta_rad: f64,
    /// Statistical standard uncertainty of `psi`, rad.
    pub sigma_psi_rad: f64,
    /// Standard uncertainty per tilt given to the resection: the characterisation's
    /// `sigma_tilt_rad` and the larger statistical one in quadrature, rad.
    pub sigma_used_rad: f64,
    /// Unit mirror normal in the camera frame (boresight applied).
    pub normal_camera: Vec3,
    /// The instant the tilts refer to (the photogrammetry frame's in continuous mode).
    pub time: Instant,
    /// True when interpolated between two autocollimation frames.
    pub interpolated: bool,
}

impl Tilts {
    /// The tilts of `reading` through `channel` (its boresight), with the characterisation
    /// uncertainty `sigma_tilt_rad` per tilt. `interpolated` records whether the reading was
    /// interpolated ([`interpolate`]).
    pub fn new(reading: &TiltReading, channel: &Autocollimator, sigma_tilt_rad: f64, interpolated: bool) -> Tilts {
        let cov = &reading.covariance;
        let n_ch = normal_from_tilts(reading.theta_rad, reading.psi_rad);
        Tilts {
            theta_rad: reading.theta_rad,
            psi_rad: reading.psi_rad,
            sigma_theta_rad: sqrt(cov[(0, 0)].max(0.0)),
            sigma_psi_rad: sqrt(cov[(1, 1)].max(0.0)),
            sigma_used_rad: tilt_sigma_rad(sigma_tilt_rad, cov),
            normal_camera: channel.boresight * n_ch,
            time: reading.time,
            interpolated,
        }
    }

    /// The constraint of the 4-DOF and soft estimators: the artefact's calibrated mirror normal
    /// `normal_artefact` against the measured one, with [`sigma_used_rad`](Self::sigma_used_rad).
    pub fn constraint(&self, normal_artefact: Vec3) -> MirrorConstraint {
        constraint(normal_artefact, self.normal_camera, self.sigma_used_rad)
    }
}

/// The standard uncertainty per tilt given to the resection: `sigma_tilt_rad` (the channel's
/// characterisation) and the larger of the two statistical variances of `cov` in quadrature.
/// A statistical variance that is not a finite positive number counts as zero.
pub fn tilt_sigma_rad(sigma_tilt_rad: f64, cov: &Matrix2<f64>) -> f64 {
    let var = if cov[(0, 0)] > cov[(1, 1)] {
        cov[(0, 0)]
    } else {
        cov[(1, 1)]
    };
    let var = if var.is_finite() && var > 0.0 { var } else { 0.0 };
    sqrt(sigma_tilt_rad * sigma_tilt_rad + var)
}

/// The [`MirrorConstraint`] from a measured mirror normal in the camera frame: the one place a
/// measurement becomes the resection's constraint (the sequence, the twin and `acv resect`,
/// whose case files give the normal directly).
pub const fn constraint(normal_artefact: Vec3, normal_camera: Vec3, sigma_tilt_rad: f64) -> MirrorConstraint {
    MirrorConstraint {
        normal_artefact,
        normal_camera,
        sigma_tilt_rad,
    }
}

/// The two readings do not bracket the instant, or are more than the allowed gap apart
/// (linear interpolation over a longer gap is not trusted).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct InterpolationError;

impl core::fmt::Display for InterpolationError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(
            f,
            "tilt interpolation impossible (timestamps out of order or too far apart)"
        )
    }
}

impl core::error::Error for InterpolationError {}

/// The reading at `t` by linear interpolation between `a` and `b` (`a` strictly before `b`,
/// `t` between them, at most `max_gap` apart); the statistical covariances of the two
/// independent readings combine with the weights squared.
pub fn interpolate(
    a: &TiltReading,
    b: &TiltReading,
    t: Instant,
    max_gap: Duration,
) -> Result<TiltReading, InterpolationError> {
    let span = b.time.micros_since(a.time);
    if b.time <= a.time || t < a.time || t > b.time || span > max_gap.as_micros() {
        return Err(InterpolationError);
    }
    let w = t.micros_since(a.time) as f64 / span as f64;
    let theta = a.theta_rad + w * (b.theta_rad - a.theta_rad);
    let psi = a.psi_rad + w * (b.psi_rad - a.psi_rad);
    let cov = a.covariance * ((1.0 - w) * (1.0 - w)) + b.covariance * (w * w);
    Ok(TiltReading {
        theta_rad: theta,
        psi_rad: psi,
        covariance: cov,
        time: t,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn reading(theta: f64, var: f64, us: u64) -> TiltReading {
        TiltReading {
            theta_rad: theta,
            psi_rad: -theta,
            covariance: Matrix2::new(var, 0.0, 0.0, 0.5 * var),
            time: Instant::from_micros(us),
        }
    }

    #[test]
    fn sigma_is_characterisation_and_statistics_in_quadrature() {
        let cov = Matrix2::new(9e-12, 0.0, 0.0, 16e-12);
        assert_eq!(tilt_sigma_rad(3e-6, &cov), sqrt(3e-6 * 3e-6 + 16e-12));
        let bad = Matrix2::new(f64::NAN, 0.0, 0.0, -1.0);
        assert_eq!(tilt_sigma_rad(3e-6, &bad), 3e-6);
    }

    #[test]
    fn interpolation_is_linear_and_bracketed() {
        let (a, b) = (reading(1e-3, 4e-12, 1_000), reading(3e-3, 4e-12, 3_000));
        let gap = Duration::from_micros(5_000);
        let m = interpolate(&a, &b, Instant::from_micros(2_000), gap).unwrap();
        assert!((m.theta_rad - 2e-3).abs() < 1e-18);
        assert_eq!(m.covariance[(0, 0)], 2e-12);
        assert_eq!(
            interpolate(&a, &b, Instant::from_micros(3_001), gap),
            Err(InterpolationError)
        );
        assert_eq!(
            interpolate(&b, &a, Instant::from_micros(2_000), gap),
            Err(InterpolationError)
        );
        let short = Duration::from_micros(1_999);
        assert_eq!(
            interpolate(&a, &b, Instant::from_micros(2_000), short),
            Err(InterpolationError)
        );
    }
}
