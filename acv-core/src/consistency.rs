//! Consistency tests: does a result agree with its own model? The statistics every verdict of
//! the instrument is made of, in one place (`no_std`, `libm` only).
//!
//! A metrology result must say when it contradicts its model instead of reporting a confident
//! wrong number. Three tests, each a χ² against its degrees of freedom with its upper-tail
//! probability (the p-value, [`chi2_sf`]):
//!
//! - **The fit** ([`Chi2Test`] of a resection): `χ² = Σ (r/σ)²` of the reprojection residuals
//!   (and the soft prior) against `dof` with the declared noise. Too large: the noise is larger
//!   than declared, or the model (camera, artefact, mirror normal) is wrong.
//! - **Autocollimation against photogrammetry** ([`tilt_agreement`]): the image's own tilt (the
//!   mirror normal `R m_a` predicted by a 6-DOF fit, which does not use the autocollimator)
//!   against the measured normal `n_c`, with both uncertainties: `d = (b₁·R m_a, b₂·R m_a)` in the
//!   tangent basis of `n_c`, `C = G Σ_rot Gᵀ + σ_n² I` with `G` the rows `R m_a × b_k` and
//!   `Σ_rot` the 6-DOF rotation covariance (frame A, scaled by that fit's Birge ratio when it
//!   exceeds 1), `χ² = dᵀ C⁻¹ d` on 2 degrees of freedom.
//!   No camera-only or tracker-only instrument can make this test; it catches a wrong
//!   calibrated mirror normal, a wrong boresight or a mis-identified spot.
//! - **A rigid fit** (the tracker's nests in `acv compare`): `χ² = Σ |y − R x − t|² / σ²` on
//!   `3N − 6` degrees of freedom ([`Chi2Test::new`] of [`crate::relative::RigidFit::chi2`]).
//!
//! A test fails when its p-value is below the significance `α` ([`DEFAULT_ALPHA`], per test);
//! on consistent data it then fails with probability `α`. The Birge ratio `√(χ²/dof)`
//! ([`Chi2Test::birge_ratio`]) is the factor by which the declared noise would have to grow to
//! explain the fit; scaling U by it is honest only when the excess is unmodelled random noise,
//! not for a systematic error (which the agreement test points at).

use crate::math::{Vec3, sqrt, tangent_basis};
use crate::pose::Pose;
use crate::uncertainty::Cov6;

/// The significance of each test by default: a consistent result fails one test with
/// probability 0.1 %.
pub const DEFAULT_ALPHA: f64 = 1e-3;

/// `ln Γ(a)` for `a > 0`.
fn ln_gamma(a: f64) -> f64 {
    libm::lgamma(a)
}

/// The regularised lower incomplete gamma `P(a, x)` by its series (for `x < a + 1`).
fn gamma_p_series(a: f64, x: f64) -> f64 {
    let mut term = 1.0 / a;
    let mut sum = term;
    let mut ap = a;
    for _ in 0..10_000 {
        ap += 1.0;
        term *= x / ap;
        sum += term;
        if crate::math::abs(term) < crate::math::abs(sum) * 1e-16 {
            break;
        }
    }
    sum * libm::exp(-x + a * libm::log(x) - ln_gamma(a))
}

/// The regularised upper incomplete gamma `Q(a, x)` by its continued fraction (modified Lentz,
/// for `x >= a + 1`).
fn gamma_q_fraction(a: f64, x: f64) -> f64 {
    const TINY: f64 = 1e-300;
    let mut b = x + 1.0 - a;
    let mut c = 1.0 / TINY;
    let mut d = 1.0 / b;
    let mut h = d;
    for i in 1..10_000 {
        let an = -(i as f64) * (i as f64 - a);
        b += 2.0;
        d = an * d + b;
        if crate::math::abs(d) < TINY {
            d = TINY;
        }
        c = b + an / c;
        if crate::math::abs(c) < TINY {
            c = TINY;
        }
        d = 1.0 / d;
        let delta = d * c;
        h *= delta;
        if crate::math::abs(delta - 1.0) < 1e-16 {
            break;
        }
    }
    libm::exp(-x + a * libm::log(x) - ln_gamma(a)) * h
}

/// `P(χ²_dof > chi2)`: the upper-tail probability (p-value) of a χ² with `dof` degrees of
/// freedom. `1` for `chi2 <= 0`; NaN for `dof == 0` or a NaN `chi2` (no test).
pub fn chi2_sf(chi2: f64, dof: usize) -> f64 {
    if dof == 0 || chi2.is_nan() {
        return f64::NAN;
    }
    if chi2 <= 0.0 {
        return 1.0;
    }
    if chi2 == f64::INFINITY {
        return 0.0;
    }
    let a = 0.5 * dof as f64;
    let x = 0.5 * chi2;
    let q = if x < a + 1.0 {
        1.0 - gamma_p_series(a, x)
    } else {
        gamma_q_fraction(a, x)
    };
    q.clamp(0.0, 1.0)
}

/// `P(χ²_dof <= chi2)`, the cumulative distribution (`1 − `[`chi2_sf`]).
pub fn chi2_cdf(chi2: f64, dof: usize) -> f64 {
    1.0 - chi2_sf(chi2, dof)
}

/// One χ² test: the statistic, its degrees of freedom and its p-value.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Chi2Test {
    /// The statistic.
    pub chi2: f64,
    /// Its degrees of freedom.
    pub dof: usize,
    /// `P(χ²_dof > chi2)` ([`chi2_sf`]).
    pub p_value: f64,
}

impl Chi2Test {
    /// The test of `chi2` on `dof` degrees of freedom.
    pub fn new(chi2: f64, dof: usize) -> Self {
        Chi2Test {
            chi2,
            dof,
            p_value: chi2_sf(chi2, dof),
        }
    }

    /// True when the p-value is at least `alpha` (or there is no test: `dof == 0`).
    pub fn passes(&self, alpha: f64) -> bool {
        (self.dof == 0 && self.p_value.is_nan()) || self.p_value >= alpha
    }

    /// `√(χ²/dof)`: by how much the declared noise would have to grow to explain the fit (1 on
    /// average for a consistent one); NaN without degrees of freedom.
    pub fn birge_ratio(&self) -> f64 {
        if self.dof == 0 {
            f64::NAN
        } else {
            sqrt(self.chi2 / self.dof as f64)
        }
    }
}

/// The factor [`tilt_agreement`] applies to the image's uncertainty: the Birge ratio of the
/// image's 6-DOF fit (`chi2` on `dof`) when it exceeds 1, else 1.
pub fn image_scale(chi2: f64, dof: usize) -> f64 {
    let b = Chi2Test::new(chi2, dof).birge_ratio();
    if b > 1.0 { b } else { 1.0 }
}

/// The autocollimation–photogrammetry agreement of one measurement.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct TiltAgreement {
    /// The image's tilt minus the measured one along the tangent basis `b₁, b₂` of the measured
    /// normal, rad (the components of `R m_a` along them: sines of the tilt differences).
    pub diff_rad: [f64; 2],
    /// Standard uncertainty of the image's tilt along `b₁, b₂`, rad (from the 6-DOF fit).
    pub sigma_image_rad: [f64; 2],
    /// Standard uncertainty of each measured tilt, rad.
    pub sigma_measured_rad: f64,
    /// The angle between the two normals, rad.
    pub angle_rad: f64,
    /// `dᵀ C⁻¹ d` on 2 degrees of freedom.
    pub test: Chi2Test,
}

/// The agreement of the image's own mirror normal `R m_a` (`image_pose` and its frame-A
/// covariance from a fit that does not use the autocollimator: the 6-DOF one) with the measured
/// normal `normal_camera` of standard uncertainty `sigma_measured_rad` per tilt (see the module
/// docs). `None` when an input is not finite, a normal is zero or the combined covariance is
/// not positive definite. `image_scale` multiplies the image's standard uncertainty: the
/// Birge ratio of the 6-DOF fit when it exceeds 1 ([`image_scale`]), so that pixel noise above
/// the declared one, which the fit test reports, is not mistaken for a tilt disagreement.
pub fn tilt_agreement(
    image_pose: &Pose,
    image_cov_a: &Cov6,
    image_scale: f64,
    normal_artefact: &Vec3,
    normal_camera: &Vec3,
    sigma_measured_rad: f64,
) -> Option<TiltAgreement> {
    if !(image_scale.is_finite() && image_scale > 0.0) {
        return None;
    }
    let (na, nc) = (normal_artefact.norm(), normal_camera.norm());
    if !(na > 0.0 && nc > 0.0 && na.is_finite() && nc.is_finite() && sigma_measured_rad >= 0.0) {
        return None;
    }
    let n_img = image_pose.r * (normal_artefact / na);
    let n_c = normal_camera / nc;
    let (b1, b2) = tangent_basis(&n_c);
    let d = [b1.dot(&n_img), b2.dot(&n_img)];
    // δ(R m_a) = δθ × (R m_a) for a left rotation δθ (frame A), so b_k·δn = δθ·(n × b_k).
    let g = [n_img.cross(&b1), n_img.cross(&b2)];
    let rot = image_cov_a.fixed_view::<3, 3>(3, 3);
    let mut c = [[0.0f64; 2]; 2];
    for (a, ga) in g.iter().enumerate() {
        for (b, gb) in g.iter().enumerate() {
            c[a][b] = ga.dot(&(rot * gb)) * image_scale * image_scale;
        }
    }
    let s2 = sigma_measured_rad * sigma_measured_rad;
    let (c00, c01, c11) = (c[0][0] + s2, 0.5 * (c[0][1] + c[1][0]), c[1][1] + s2);
    let det = c00 * c11 - c01 * c01;
    if !(det > 0.0 && c00 > 0.0 && det.is_finite()) {
        return None;
    }
    let chi2 = (d[0] * d[0] * c11 - 2.0 * d[0] * d[1] * c01 + d[1] * d[1] * c00) / det;
    let cosang = n_img.dot(&n_c).clamp(-1.0, 1.0);
    Some(TiltAgreement {
        diff_rad: d,
        sigma_image_rad: [sqrt(c[0][0].max(0.0)), sqrt(c[1][1].max(0.0))],
        sigma_measured_rad,
        angle_rad: libm::acos(cosang),
        test: Chi2Test::new(chi2, 2),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Reference values of the χ² tail (closed forms for 2 dof, tables for others).
    #[test]
    fn chi2_tail_matches_closed_forms_and_tables() {
        // 2 dof: exp(-x/2).
        for x in [0.1, 1.0, 5.0, 30.0, 200.0] {
            let p = chi2_sf(x, 2);
            assert!((p - libm::exp(-0.5 * x)).abs() <= 1e-13 * p.max(1e-300), "{x}: {p}");
        }
        // 1 dof: erfc(sqrt(x/2)).
        for x in [0.01, 0.5, 3.84, 10.83, 50.0] {
            let p = chi2_sf(x, 1);
            let r = libm::erfc(sqrt(0.5 * x));
            assert!((p - r).abs() <= 1e-12 * r, "{x}: {p} vs {r}");
        }
        // Table: the 0.05 and 0.001 critical values of 10 and 100 dof.
        assert!((chi2_sf(18.307, 10) - 0.05).abs() < 1e-4);
        assert!((chi2_sf(29.588, 10) - 0.001).abs() < 1e-5);
        assert!((chi2_sf(124.342, 100) - 0.05).abs() < 1e-4);
        assert!((chi2_sf(149.449, 100) - 0.001).abs() < 1e-5);
        assert!(chi2_sf(2500.0, 104) < 1e-300);
        assert_eq!(chi2_sf(0.0, 3), 1.0);
        assert!(chi2_sf(1.0, 0).is_nan());
        assert!((chi2_cdf(18.307, 10) - 0.95).abs() < 1e-4);
    }
}
