//! The autocollimation spot renderer.

use acv_core::math::{AIRY_J1_ZERO, Vec3};
use rayon::prelude::*;

use crate::kernel::{PixelKernel, gauss_legendre, phi_cdf};
use crate::scene::{SpotScene, SpotShape};
use crate::{Image, SimError};

/// The spot centre (px) the scene's mirror normal returns the beam to, or `None` when the
/// mirror does not return it (faces away or tilted by 45° or more).
pub fn spot_centre(scene: &SpotScene) -> Result<Option<[f64; 2]>, SimError> {
    scene.validate()?;
    let ac = scene.autocollimator.autocollimator();
    ac.validate()
        .map_err(|_| SimError::Invalid("autocollimator parameters invalid"))?;
    match ac.spot_from_normal(&Vec3::from(scene.mirror_normal_camera)) {
        Ok(c) => Ok(Some([c.x, c.y])),
        Err(acv_core::autocollimation::AutocollimationError::FacesAway)
        | Err(acv_core::autocollimation::AutocollimationError::OutOfRange)
        | Err(acv_core::autocollimation::AutocollimationError::ZeroNormal) => Ok(None),
        Err(_) => Err(SimError::Invalid("autocollimator parameters invalid")),
    }
}

/// Normalised Airy PSF (integrates to 1 over the plane) at radius `r` px.
#[inline]
fn airy(r: f64, k: f64) -> f64 {
    let x = k * r;
    let f = if x.abs() < 1e-6 {
        1.0 - x * x / 8.0
    } else {
        2.0 * libm::j1(x) / x
    };
    k * k / (4.0 * core::f64::consts::PI) * f * f
}

/// Ring-averaged far field of the normalised Airy PSF: `⟨(2 J1(x)/x)²⟩ = 4/(π x³)`.
#[inline]
fn airy_envelope(r: f64, k: f64) -> f64 {
    1.0 / (core::f64::consts::PI * core::f64::consts::PI * k * r * r * r)
}

/// Mean electrons of every pixel of a spot scene (no noise, no quantisation).
pub fn render_spot_electrons(scene: &SpotScene) -> Result<Image, SimError> {
    let centre = spot_centre(scene)?;
    let cam = &scene.camera;
    let (w, h) = (cam.width as usize, cam.height as usize);
    let mut spots: Vec<([f64; 2], f64)> = Vec::new();
    if let Some(c) = centre {
        spots.push((c, scene.spot_e));
    }
    for s in &scene.extra_spots {
        spots.push((s.centre_px, s.spot_e));
    }
    // Vignetting acts on each spot's total (all its light comes from one field angle).
    let spots: Vec<([f64; 2], f64)> = spots
        .into_iter()
        .map(|(c, e)| (c, e * scene.vignetting.factor(cam, c[0], c[1]).0))
        .filter(|(_, e)| *e > 0.0)
        .collect();
    let mut data = vec![0.0; w * h];
    let vig_none = scene.vignetting.is_none();
    data.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        for (x, px) in row.iter_mut().enumerate() {
            let f = if vig_none {
                1.0
            } else {
                scene.vignetting.factor(cam, x as f64, y as f64).0
            };
            *px = scene.background_e * f;
        }
    });
    let (glx, glw) = gauss_legendre(8);
    for (c, e) in spots {
        match scene.spot {
            SpotShape::Gaussian { sigma_px } => {
                let reach = 0.5 + 8.0 * sigma_px;
                let profile = |c: f64, n: usize| -> Option<(usize, Vec<f64>)> {
                    let lo = (c - reach).floor().max(0.0);
                    let hi = (c + reach).ceil().min((n - 1) as f64);
                    if !(lo <= hi) {
                        return None;
                    }
                    let v = (lo as usize..=hi as usize)
                        .map(|i| {
                            let d = i as f64 - c;
                            // Φ((d+½)/σ) − Φ((d−½)/σ), from the small side.
                            if d > 0.0 {
                                phi_cdf(-(d - 0.5) / sigma_px) - phi_cdf(-(d + 0.5) / sigma_px)
                            } else {
                                phi_cdf((d + 0.5) / sigma_px) - phi_cdf((d - 0.5) / sigma_px)
                            }
                        })
                        .collect();
                    Some((lo as usize, v))
                };
                let (Some((x0, px)), Some((y0, py))) = (profile(c[0], w), profile(c[1], h)) else {
                    continue;
                };
                for (j, gy) in py.iter().enumerate() {
                    let row = &mut data[(y0 + j) * w..(y0 + j + 1) * w];
                    for (i, gx) in px.iter().enumerate() {
                        row[x0 + i] += e * gx * gy;
                    }
                }
            }
            SpotShape::Defocus { radius_px, sigma_px } => {
                let kern = PixelKernel::new(sigma_px, 1.0);
                let rule = crate::defocus::spot_rule();
                let reach = radius_px + kern.radius();
                let lo_x = (c[0] - reach).floor().max(0.0) as usize;
                let hi_x = ((c[0] + reach).ceil().max(0.0) as usize).min(w - 1);
                let lo_y = (c[1] - reach).floor().max(0.0) as usize;
                let hi_y = ((c[1] + reach).ceil().max(0.0) as usize).min(h - 1);
                if c[0] - reach > (w - 1) as f64 || c[1] - reach > (h - 1) as f64 || lo_x > hi_x || lo_y > hi_y {
                    continue;
                }
                data.par_chunks_mut(w)
                    .enumerate()
                    .skip(lo_y)
                    .take(hi_y - lo_y + 1)
                    .for_each(|(y, row)| {
                        for (x, px) in row.iter_mut().enumerate().take(hi_x + 1).skip(lo_x) {
                            let v = crate::defocus::defocused_gaussian_pixel(
                                &kern,
                                radius_px,
                                x as f64 - c[0],
                                y as f64 - c[1],
                                &rule,
                            );
                            *px += e * v;
                        }
                    });
            }
            SpotShape::Airy {
                first_zero_radius_px,
                window_radius_px,
                sigma_px,
            } => {
                let k = AIRY_J1_ZERO / first_zero_radius_px;
                let rw = window_radius_px;
                // Exact Airy within `rw` of the centre (decided per integration point, so the
                // boundary is a circle in continuous coordinates), its ring average
                // 1/(π² k r³) beyond: radially symmetric everywhere, full energy.
                let bare = |r: f64| if r <= rw { airy(r, k) } else { airy_envelope(r, k) };
                let table =
                    (sigma_px > 0.0).then(|| RadialTable::airy_gaussian(&bare, first_zero_radius_px, sigma_px, rw));
                let psf = |r: f64| match &table {
                    None => bare(r),
                    Some(t) => t.eval(r, k),
                };
                let reach = match &table {
                    None => rw + 1.0,
                    Some(t) => t.r_max,
                };
                let far = |r: f64| match &table {
                    None => airy_envelope(r, k),
                    Some(t) => t.eval(r, k),
                };
                data.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
                    let dy = y as f64 - c[1];
                    for (x, px) in row.iter_mut().enumerate() {
                        let dx = x as f64 - c[0];
                        let rc = (dx * dx + dy * dy).sqrt();
                        let v = if rc > reach {
                            far(rc)
                        } else {
                            let mut s = 0.0;
                            for (yi, wy) in glx.iter().zip(&glw) {
                                let py = dy + 0.5 * yi;
                                for (xi, wx) in glx.iter().zip(&glw) {
                                    let pxx = dx + 0.5 * xi;
                                    s += wx * wy * psf((pxx * pxx + py * py).sqrt());
                                }
                            }
                            0.25 * s
                        };
                        *px += e * v;
                    }
                });
            }
        }
    }
    Ok(Image {
        width: cam.width,
        height: cam.height,
        data,
    })
}

/// `e^{−x} I0(x)` for `x ≥ 0`: power series up to 20, the asymptotic series beyond (both to
/// about 1e-15 relative).
pub fn bessel_i0e(x: f64) -> f64 {
    if x <= 20.0 {
        let q = 0.25 * x * x;
        let (mut term, mut sum) = (1.0, 1.0);
        let mut m = 1.0;
        while term > 1e-17 * sum {
            term *= q / (m * m);
            sum += term;
            m += 1.0;
        }
        sum * (-x).exp()
    } else {
        // 1/√(2πx) Σ ((2m−1)!!)² / (m! (8x)^m)
        let (mut term, mut sum) = (1.0, 1.0);
        for m in 1..40 {
            let mf = m as f64;
            term *= (2.0 * mf - 1.0) * (2.0 * mf - 1.0) / (mf * 8.0 * x);
            sum += term;
            if term < 1e-17 * sum {
                break;
            }
        }
        sum / (2.0 * core::f64::consts::PI * x).sqrt()
    }
}

/// The radial profile of the (windowed) Airy PSF convolved with a circular Gaussian,
/// `h(r) = ∫₀^∞ ρ A(ρ) σ⁻² exp(−(r−ρ)²/2σ²) I0e(rρ/σ²) dρ`, tabulated on `[0, r_max]` with
/// 4-point Lagrange interpolation; beyond `r_max` the Gaussian-smoothed envelope
/// `(1 + 9σ²/2r²) / (π² k r³)` (the envelope's Laplacian term).
struct RadialTable {
    step: f64,
    values: Vec<f64>,
    r_max: f64,
    sigma: f64,
}

impl RadialTable {
    fn airy_gaussian(psf: &(dyn Fn(f64) -> f64 + Sync), r0: f64, sigma: f64, rw: f64) -> Self {
        let r_max = rw + 8.0 * sigma + 1.5;
        let step = sigma.min(0.25 * r0) / 32.0;
        let count = (r_max / step).ceil() as usize + 3;
        let (gx, gw) = gauss_legendre(8);
        let panel = (0.5 * sigma).min(r0 / 8.0);
        let values = (0..count)
            .into_par_iter()
            .map(|i| {
                let r = i as f64 * step;
                let (lo, hi) = ((r - 8.5 * sigma).max(0.0), r + 8.5 * sigma);
                let np = ((hi - lo) / panel).ceil().max(1.0) as usize;
                let h = (hi - lo) / np as f64;
                let mut acc = 0.0;
                for p in 0..np {
                    let c = lo + (p as f64 + 0.5) * h;
                    for (z, w) in gx.iter().zip(&gw) {
                        let rho = c + 0.5 * h * z;
                        let d = (r - rho) / sigma;
                        acc +=
                            w * 0.5 * h * rho * psf(rho) * (-0.5 * d * d).exp() * bessel_i0e(r * rho / (sigma * sigma));
                    }
                }
                acc / (sigma * sigma)
            })
            .collect();
        RadialTable {
            step,
            values,
            r_max,
            sigma,
        }
    }

    fn eval(&self, r: f64, k: f64) -> f64 {
        if r > self.r_max {
            return (1.0 + 4.5 * self.sigma * self.sigma / (r * r)) * airy_envelope(r, k);
        }
        let x = r / self.step;
        let i = (x.floor() as usize).max(1).min(self.values.len() - 3);
        let t = x - i as f64;
        let (a, b, c, d) = (
            self.values[i - 1],
            self.values[i],
            self.values[i + 1],
            self.values[i + 2],
        );
        // Lagrange through t = −1, 0, 1, 2.
        -a * t * (t - 1.0) * (t - 2.0) / 6.0 + b * (t + 1.0) * (t - 1.0) * (t - 2.0) / 2.0
            - c * (t + 1.0) * t * (t - 2.0) / 2.0
            + d * (t + 1.0) * t * (t - 1.0) / 6.0
    }
}

/// The Cramér–Rao bound of the spot centre for the scene's own rendering model (Gaussian, Airy
/// or defocused spot), with every nuisance parameter unknown: centre `(x, y)`, the spot's
/// electrons, its width parameter (`sigma_px`, `first_zero_radius_px` or `radius_px`) and the
/// background level. The Fisher information `Σ ∇μ ∇μᵀ / var` is summed over every pixel of the
/// frame, with `μ` the rendered mean electrons ([`render_spot_electrons`]; derivatives by central
/// differences, steps 1e-3 px and 1e-3 relative) and the sensor's noise `var = μ + read² +
/// 1/(12 gain²)` electrons² (shot noise, read noise, quantisation; the shifted-Poisson form).
/// Returns `(σ_x, σ_y)` in px. Meant for a scene with one spot, no vignetting, not saturated.
pub fn spot_centre_crb(scene: &SpotScene) -> Result<[f64; 2], SimError> {
    let base = render_spot_electrons(scene)?;
    let h = 1e-3;
    // Central differences of the centre through the channel's zero (the spot moves with it) and of
    // the width parameter.
    let render_with = |f: &dyn Fn(&mut SpotScene)| -> Result<Vec<f64>, SimError> {
        let mut s = scene.clone();
        f(&mut s);
        Ok(render_spot_electrons(&s)?.data)
    };
    let central = |plus: &dyn Fn(&mut SpotScene), minus: &dyn Fn(&mut SpotScene), step: f64| {
        let p = render_with(plus)?;
        let m = render_with(minus)?;
        Ok::<Vec<f64>, SimError>(p.iter().zip(&m).map(|(a, b)| (a - b) / (2.0 * step)).collect())
    };
    let dx = central(
        &|s| s.autocollimator.zero_px[0] += h,
        &|s| s.autocollimator.zero_px[0] -= h,
        h,
    )?;
    let dy = central(
        &|s| s.autocollimator.zero_px[1] += h,
        &|s| s.autocollimator.zero_px[1] -= h,
        h,
    )?;
    let width = |s: &mut SpotScene, k: f64| match &mut s.spot {
        SpotShape::Gaussian { sigma_px } => *sigma_px *= k,
        SpotShape::Airy {
            first_zero_radius_px, ..
        } => *first_zero_radius_px *= k,
        SpotShape::Defocus { radius_px, .. } => *radius_px *= k,
    };
    let dw = central(&|s| width(s, 1.0 + h), &|s| width(s, 1.0 - h), h)?;
    let sensor = &scene.sensor;
    let q_e2 = 1.0 / (12.0 * sensor.gain_dn_per_e * sensor.gain_dn_per_e);
    let mut fisher = acv_core::nalgebra::SMatrix::<f64, 5, 5>::zeros();
    let flux = scene.spot_e.max(1e-300);
    for i in 0..base.data.len() {
        let mu = base.data[i];
        let var = mu + sensor.read_noise_e * sensor.read_noise_e + q_e2;
        let g = acv_core::nalgebra::SVector::<f64, 5>::new(dx[i], dy[i], (mu - scene.background_e) / flux, dw[i], 1.0);
        fisher += g * g.transpose() / var;
    }
    let cov = fisher
        .try_inverse()
        .ok_or(SimError::Invalid("singular Fisher information"))?;
    Ok([cov[(0, 0)].sqrt(), cov[(1, 1)].sqrt()])
}
