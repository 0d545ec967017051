//! Characterisation of the autocollimation channel against a reference of angle (an angle
//! generator, a rotary table, an electronic level): the zero position, the focal length, the
//! 2×2 coupling (scale, shear and the channel's roll about its axis) with their covariance, and
//! what that leaves uncertain in a measured tilt.
//!
//! The core's channel model ([`acv_core::autocollimation`]) maps a spot centre `s` to the
//! direction `(a, b, 1)` of the returned bundle through `(a, b) = C (s − z) / f`. With the
//! reference tilts `(θ, ψ)` the mirror normal is known, hence the bundle direction
//! (`u = 2 n_z n − d`, the law of reflection), and the model is **linear** in the six numbers of
//! `A = C / f` and `c = −A z`:
//!
//! ```text
//! a = A₁₁ x + A₁₂ y + c₁,    b = A₂₁ x + A₂₂ y + c₂
//! ```
//!
//! so the fit is a weighted linear least squares, exact and without a start. Each row is
//! weighted by the reference's uncertainty mapped to the bundle direction (`∂a/∂θ ≈ 2`: the beam
//! turns by twice the mirror's tilt); the covariance is scaled by the variance factor when the
//! residuals exceed what the reference's uncertainty explains (the spot's own noise and the
//! channel's non-linearity are then in it). From `A`: `f = 1/√det A` (the geometric-mean scale),
//! `C = f A` (unit determinant), the zero `z = −A⁻¹ c`, and the roll the rotation of the polar
//! decomposition of `C`.

use acv_core::autocollimation::{Autocollimator, normal_from_tilts, tilts_from_normal};
use acv_core::math::Vec3;
use nalgebra::{Matrix2, SMatrix, SVector, Vector2};

use crate::CalibError;

/// One point of a calibration run: the reference tilts and the spot centre the channel saw.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AcPoint {
    /// Reference tilt about the channel's `+y` (conventions), rad.
    pub theta_ref_rad: f64,
    /// Reference tilt about the channel's `−x`, rad.
    pub psi_ref_rad: f64,
    /// Standard uncertainty of each reference tilt, rad.
    pub u_ref_rad: f64,
    /// Spot centre, px.
    pub spot_px: [f64; 2],
}

/// The characterised channel.
#[derive(Clone, Debug, PartialEq)]
pub struct AcCalibration {
    /// The channel, ready for `system.toml` (boresight identity: the boresight is the mirror
    /// calibration's business).
    pub autocollimator: Autocollimator,
    /// Roll of the channel about its axis relative to the reference's axes, rad (part of the
    /// coupling; reported for the operator).
    pub roll_rad: f64,
    /// Covariance of `(A₁₁, A₁₂, A₂₁, A₂₂, c₁, c₂)`, scaled by the variance factor.
    pub covariance: SMatrix<f64, 6, 6>,
    /// Standard uncertainties of `focal_px`, `zero_x_px`, `zero_y_px`, `roll_rad` (first order).
    pub std: [f64; 4],
    /// Covariance of the channel's own parameters in the order [`CHANNEL_PARAMETERS`]
    /// (`focal_px`, `zero_x_px`, `zero_y_px`, `coupling_00`, `coupling_01`, `coupling_10`;
    /// px², px², px², unitless; `coupling_11` follows from the unit determinant), first order
    /// from [`AcCalibration::covariance`]: what `[autocollimator.uncertainty] covariance`
    /// carries. The map from the fit's six parameters is one to one, so it is full rank.
    pub channel_covariance: SMatrix<f64, 6, 6>,
    /// `√(χ²/dof)` against the reference uncertainties (1 when they explain the residuals).
    pub sigma0: f64,
    /// Residual (measured − reference) of each point, `(θ, ψ)`, rad.
    pub residuals_rad: Vec<[f64; 2]>,
    /// RMS over both tilts of the residuals, rad.
    pub residual_rms_rad: f64,
    /// The calibrated range: the largest reference tilt magnitude, rad.
    pub range_rad: f64,
    /// Over a grid of tilts within the calibrated range, the largest standard uncertainty that
    /// the calibration's parameter covariance gives a measured tilt, rad.
    pub tilt_sigma_from_calibration_rad: f64,
}

const P: usize = 6;

/// The order of [`AcCalibration::channel_covariance`].
pub const CHANNEL_PARAMETERS: [&str; 6] = [
    "focal_px",
    "zero_x_px",
    "zero_y_px",
    "coupling_00",
    "coupling_01",
    "coupling_10",
];

/// The bundle direction `(a, b)` for a mirror with reference tilts `(θ, ψ)`.
fn direction(theta: f64, psi: f64) -> Vector2<f64> {
    let n = normal_from_tilts(theta, psi);
    let u = n * (2.0 * n.z) - Vec3::z();
    Vector2::new(u.x / u.z, u.y / u.z)
}

fn channel(p: &SVector<f64, P>) -> Option<(Autocollimator, f64)> {
    let a = Matrix2::new(p[0], p[1], p[2], p[3]);
    let det = a.determinant();
    if !(det > 0.0) || !det.is_finite() {
        return None;
    }
    let f = 1.0 / det.sqrt();
    let c = a * f;
    let zero = -(a.try_inverse()? * Vector2::new(p[4], p[5]));
    let mut ac = Autocollimator::new(f, zero);
    ac.coupling = c;
    ac.validate().ok()?;
    let roll = (c[(1, 0)] - c[(0, 1)]).atan2(c[(0, 0)] + c[(1, 1)]);
    Some((ac, roll))
}

/// The tilts the channel reads from a spot.
pub fn measured_tilts(ac: &Autocollimator, spot_px: [f64; 2]) -> Option<(f64, f64)> {
    let (n, _) = ac.normal_from_spot(&Vector2::new(spot_px[0], spot_px[1])).ok()?;
    Some(tilts_from_normal(&(ac.boresight.transpose() * n)))
}

/// Fit the channel to a run. Needs at least 4 points spanning both axes.
pub fn calibrate_autocollimator(points: &[AcPoint]) -> Result<AcCalibration, CalibError> {
    for (k, p) in points.iter().enumerate() {
        let ok = [p.theta_ref_rad, p.psi_ref_rad, p.u_ref_rad, p.spot_px[0], p.spot_px[1]]
            .iter()
            .all(|v| v.is_finite());
        if !ok {
            return Err(CalibError::BadView {
                view: k,
                reason: "non-finite value",
            });
        }
        if !(p.u_ref_rad > 0.0) {
            return Err(CalibError::BadView {
                view: k,
                reason: "u_ref must be positive",
            });
        }
        if p.theta_ref_rad.abs() >= 0.7 || p.psi_ref_rad.abs() >= 0.7 {
            return Err(CalibError::BadView {
                view: k,
                reason: "reference tilt beyond 40 deg",
            });
        }
    }
    if points.len() < 4 {
        return Err(CalibError::TooFewViews {
            usable: points.len(),
            needed: 4,
        });
    }
    // Centre the pixel coordinates for conditioning (the fit is exact either way).
    let n = points.len() as f64;
    let (mx, my) = points
        .iter()
        .fold((0.0, 0.0), |(a, b), p| (a + p.spot_px[0] / n, b + p.spot_px[1] / n));
    let mut ata = SMatrix::<f64, P, P>::zeros();
    let mut atb = SVector::<f64, P>::zeros();
    let rows = |p: &AcPoint| {
        let (x, y) = (p.spot_px[0] - mx, p.spot_px[1] - my);
        let d = direction(p.theta_ref_rad, p.psi_ref_rad);
        let w = 1.0 / (2.0 * p.u_ref_rad).powi(2);
        (
            [
                SVector::<f64, P>::from([x, y, 0.0, 0.0, 1.0, 0.0]),
                SVector::<f64, P>::from([0.0, 0.0, x, y, 0.0, 1.0]),
            ],
            d,
            w,
        )
    };
    for p in points {
        let (r, d, w) = rows(p);
        for k in 0..2 {
            ata += r[k] * r[k].transpose() * w;
            atb += r[k] * d[k] * w;
        }
    }
    // The two axes must both be spanned: the centred design's x and y columns independent.
    let chol = ata.cholesky().ok_or(CalibError::Singular)?;
    let inv = chol.inverse();
    let pc = inv * atb;
    let mut chi2 = 0.0;
    for p in points {
        let (r, d, w) = rows(p);
        for k in 0..2 {
            chi2 += (d[k] - r[k].dot(&pc)).powi(2) * w;
        }
    }
    let dof = 2 * points.len() - P;
    let sigma0 = if dof > 0 { (chi2 / dof as f64).sqrt() } else { f64::NAN };
    let scale = if sigma0.is_finite() { sigma0.max(1.0) } else { 1.0 };
    // Back from centred coordinates: c = c' − A m.
    let to_raw = |q: &SVector<f64, P>| {
        let mut r = *q;
        r[4] = q[4] - q[0] * mx - q[1] * my;
        r[5] = q[5] - q[2] * mx - q[3] * my;
        r
    };
    let p_raw = to_raw(&pc);
    // The covariance of the raw parameters: the same linear map.
    let mut t = SMatrix::<f64, P, P>::identity();
    t[(4, 0)] = -mx;
    t[(4, 1)] = -my;
    t[(5, 2)] = -mx;
    t[(5, 3)] = -my;
    let covariance = t * inv * t.transpose() * (scale * scale);
    let (ac, roll) = channel(&p_raw).ok_or(CalibError::Singular)?;
    // Derived standard uncertainties by central differences along the covariance.
    let derived = |q: &SVector<f64, P>| channel(q).map(|(a, r)| [a.focal_px, a.zero_px.x, a.zero_px.y, r]);
    let mut jd = SMatrix::<f64, 4, P>::zeros();
    for k in 0..P {
        let h = 1e-6 * covariance[(k, k)].sqrt().max(1e-12);
        let mut qp = p_raw;
        let mut qm = p_raw;
        qp[k] += h;
        qm[k] -= h;
        let (Some(a), Some(b)) = (derived(&qp), derived(&qm)) else {
            return Err(CalibError::Singular);
        };
        for m in 0..4 {
            jd[(m, k)] = (a[m] - b[m]) / (2.0 * h);
        }
    }
    let cd = jd * covariance * jd.transpose();
    let channel6 = |q: &SVector<f64, P>| {
        channel(q).map(|(a, _)| {
            [
                a.focal_px,
                a.zero_px.x,
                a.zero_px.y,
                a.coupling[(0, 0)],
                a.coupling[(0, 1)],
                a.coupling[(1, 0)],
            ]
        })
    };
    let mut j6 = SMatrix::<f64, 6, P>::zeros();
    for k in 0..P {
        let h = 1e-6 * covariance[(k, k)].sqrt().max(1e-12);
        let mut qp = p_raw;
        let mut qm = p_raw;
        qp[k] += h;
        qm[k] -= h;
        let (Some(a), Some(b)) = (channel6(&qp), channel6(&qm)) else {
            return Err(CalibError::Singular);
        };
        for m in 0..6 {
            j6[(m, k)] = (a[m] - b[m]) / (2.0 * h);
        }
    }
    let channel_covariance = j6 * covariance * j6.transpose();
    let channel_covariance = (channel_covariance + channel_covariance.transpose()) * 0.5;
    let std = core::array::from_fn(|m| cd[(m, m)].max(0.0).sqrt());
    // Residuals in tilt.
    let mut residuals_rad = Vec::with_capacity(points.len());
    let mut ss = 0.0;
    let mut range_rad: f64 = 0.0;
    for p in points {
        let (th, ps) = measured_tilts(&ac, p.spot_px).ok_or(CalibError::Singular)?;
        let r = [th - p.theta_ref_rad, ps - p.psi_ref_rad];
        ss += r[0] * r[0] + r[1] * r[1];
        residuals_rad.push(r);
        range_rad = range_rad.max(p.theta_ref_rad.abs()).max(p.psi_ref_rad.abs());
    }
    // The calibration's contribution to a measured tilt over the range: the tilt as a function
    // of the six parameters at a fixed spot, propagated.
    let mut worst: f64 = 0.0;
    for gi in -2i32..=2 {
        for gj in -2i32..=2 {
            let (th, ps) = (range_rad * gi as f64 / 2.0, range_rad * gj as f64 / 2.0);
            let Ok(spot) = ac.spot_from_normal(&(ac.boresight * normal_from_tilts(th, ps))) else {
                continue;
            };
            let s = [spot.x, spot.y];
            let mut j = SMatrix::<f64, 2, P>::zeros();
            for k in 0..P {
                let h = 1e-6 * covariance[(k, k)].sqrt().max(1e-12);
                let mut qp = p_raw;
                let mut qm = p_raw;
                qp[k] += h;
                qm[k] -= h;
                let (Some((ap, _)), Some((am, _))) = (channel(&qp), channel(&qm)) else {
                    continue;
                };
                let (Some(tp), Some(tm)) = (measured_tilts(&ap, s), measured_tilts(&am, s)) else {
                    continue;
                };
                j[(0, k)] = (tp.0 - tm.0) / (2.0 * h);
                j[(1, k)] = (tp.1 - tm.1) / (2.0 * h);
            }
            let c = j * covariance * j.transpose();
            worst = worst.max(c[(0, 0)].sqrt()).max(c[(1, 1)].sqrt());
        }
    }
    Ok(AcCalibration {
        autocollimator: ac,
        roll_rad: roll,
        covariance,
        channel_covariance,
        std,
        sigma0,
        residual_rms_rad: (ss / (2.0 * n)).sqrt(),
        residuals_rad,
        range_rad,
        tilt_sigma_from_calibration_rad: worst,
    })
}

/// Hold-out residuals of a calibrated channel on another run: `(rms, max, n)`, rad.
pub fn validate_autocollimator(ac: &Autocollimator, points: &[AcPoint]) -> Option<(f64, f64, usize)> {
    let mut ss = 0.0;
    let mut mx: f64 = 0.0;
    for p in points {
        let (th, ps) = measured_tilts(ac, p.spot_px)?;
        let r = [th - p.theta_ref_rad, ps - p.psi_ref_rad];
        ss += r[0] * r[0] + r[1] * r[1];
        mx = mx.max(r[0].abs()).max(r[1].abs());
    }
    (!points.is_empty()).then(|| ((ss / (2.0 * points.len() as f64)).sqrt(), mx, points.len()))
}

/// The optional non-linearity of the channel: a radial cubic term of the bundle direction,
///
/// ```text
/// (a, b) = A s + c + κ s' |s'|²,    s' = (s − z) / f,
/// ```
///
/// (`s'` is the spot offset in direction units, about twice the tilt), the lowest-order odd
/// term a rotationally symmetric lens adds to the channel's linear model. It is fitted only when
/// asked ([`calibrate_autocollimator_cubic`]): `s'` is taken from the linear fit's zero and focal
/// length and the seven parameters `(A, c, κ)` refitted, twice (the term is small, so this
/// fixed point converges at once). The core's channel model has no such term, so `system.toml`
/// cannot carry it: the report says how large it is, and whether it is significant, so the user
/// knows what the linear model leaves in the tilts.
#[derive(Clone, Debug, PartialEq)]
pub struct CubicFit {
    /// The channel's linear part from the seven-parameter fit.
    pub autocollimator: Autocollimator,
    /// `κ` (dimensionless).
    pub kappa: f64,
    /// Its standard uncertainty (scaled by the variance factor when above 1).
    pub kappa_std: f64,
    /// The term's effect on a tilt at the edge of the calibrated range,
    /// `κ (2 θ_max)³ / 2`, rad, and its standard uncertainty.
    pub at_range_rad: (f64, f64),
    /// `√(χ²/dof)` of the seven-parameter fit.
    pub sigma0: f64,
    /// RMS over both tilts of its residuals, rad.
    pub residual_rms_rad: f64,
}

/// The tilts for a bundle direction `(a, b)` (the channel's exact geometry, boresight identity).
fn tilts_from_direction(a: f64, b: f64) -> (f64, f64) {
    let q = Vec3::new(a, b, 1.0);
    let u = q / q.norm();
    let s = Vec3::z() + u;
    tilts_from_normal(&(-(s / s.norm())))
}

/// Fit the channel with the radial cubic term ([`CubicFit`]); the linear fit
/// ([`calibrate_autocollimator`]) is its start and is unchanged by it.
pub fn calibrate_autocollimator_cubic(points: &[AcPoint]) -> Result<CubicFit, CalibError> {
    const Q: usize = 7;
    let lin = calibrate_autocollimator(points)?;
    if points.len() < 5 {
        return Err(CalibError::TooFewViews {
            usable: points.len(),
            needed: 5,
        });
    }
    let (mut z, mut f) = (lin.autocollimator.zero_px, lin.autocollimator.focal_px);
    let n = points.len() as f64;
    let (mx, my) = points
        .iter()
        .fold((0.0, 0.0), |(a, b), p| (a + p.spot_px[0] / n, b + p.spot_px[1] / n));
    let mut result = None;
    for _ in 0..3 {
        let rows = |p: &AcPoint| {
            let (x, y) = (p.spot_px[0] - mx, p.spot_px[1] - my);
            let (sx, sy) = ((p.spot_px[0] - z.x) / f, (p.spot_px[1] - z.y) / f);
            let r2 = sx * sx + sy * sy;
            let d = direction(p.theta_ref_rad, p.psi_ref_rad);
            let w = 1.0 / (2.0 * p.u_ref_rad).powi(2);
            (
                [
                    SVector::<f64, Q>::from([x, y, 0.0, 0.0, 1.0, 0.0, sx * r2]),
                    SVector::<f64, Q>::from([0.0, 0.0, x, y, 0.0, 1.0, sy * r2]),
                ],
                d,
                w,
            )
        };
        let mut ata = SMatrix::<f64, Q, Q>::zeros();
        let mut atb = SVector::<f64, Q>::zeros();
        for p in points {
            let (r, d, w) = rows(p);
            for k in 0..2 {
                ata += r[k] * r[k].transpose() * w;
                atb += r[k] * d[k] * w;
            }
        }
        let inv = ata.cholesky().ok_or(CalibError::Singular)?.inverse();
        let pc = inv * atb;
        let mut chi2 = 0.0;
        let mut ss = 0.0;
        for p in points {
            let (r, d, w) = rows(p);
            let a = r[0].dot(&pc);
            let b = r[1].dot(&pc);
            chi2 += ((d[0] - a).powi(2) + (d[1] - b).powi(2)) * w;
            let (th, ps) = tilts_from_direction(a, b);
            ss += (th - p.theta_ref_rad).powi(2) + (ps - p.psi_ref_rad).powi(2);
        }
        let dof = 2 * points.len() - Q;
        let sigma0 = (chi2 / dof as f64).sqrt();
        let scale = sigma0.max(1.0);
        let mut lin6 = SVector::<f64, P>::from_fn(|k, _| pc[k]);
        lin6[4] = pc[4] - pc[0] * mx - pc[1] * my;
        lin6[5] = pc[5] - pc[2] * mx - pc[3] * my;
        let (ac, _) = channel(&lin6).ok_or(CalibError::Singular)?;
        z = ac.zero_px;
        f = ac.focal_px;
        let kappa_std = inv[(Q - 1, Q - 1)].max(0.0).sqrt() * scale;
        let e = (2.0 * lin.range_rad).powi(3) / 2.0;
        result = Some(CubicFit {
            autocollimator: ac,
            kappa: pc[Q - 1],
            kappa_std,
            at_range_rad: (pc[Q - 1] * e, kappa_std * e),
            sigma0,
            residual_rms_rad: (ss / (2.0 * n)).sqrt(),
        });
    }
    result.ok_or(CalibError::Singular)
}
