//! What the calibration leaves uncertain, in the units a user reasons in: pixels over the image.
//!
//! The projection uncertainty at a pixel is the standard deviation of where a fixed point of the
//! camera frame would be imaged, over the calibration's intrinsics covariance: the ray through
//! the pixel is taken to the working distance (`X_c = z · (x̂, ŷ, 1)` with `(x̂, ŷ)` the undistorted
//! ray), and `C = J Σ Jᵀ` with `J = ∂(u, v)/∂(intrinsics)` at `X_c`. The map reports `√λ_max(C)`,
//! the semi-major axis of the 1σ ellipse. Because the instrument reports the artefact's pose in
//! the camera frame, an error in the principal point is a real error of the measurement and is
//! included in full (it is not absorbed by a re-posed calibration board as in an image-to-image
//! comparison).
//!
//! The cross-validation calibrates the two halves of the views (alternate views, so both halves
//! span the same tilts) and compares the two models' projections of the same camera-frame points
//! with what their two covariances predict: the mean `dᵀ (C_a + C_b)⁻¹ d / 2` over the grid is about
//! 1 when the covariance is honest, and well above when the calibration is less repeatable than
//! its covariance says (an unmodelled effect: board not flat, lens model too simple, focus drift).

use acv_core::camera::{Intrinsics, N_INTRINSICS};
use acv_core::math::Vec3;
use nalgebra::{Matrix2, SMatrix};

use crate::CalibError;
use crate::bundle::{Calibration, Options, calibrate};
use crate::view::View;

/// The projection uncertainty on a grid over the image.
#[derive(Clone, Debug, PartialEq)]
pub struct UncertaintyMap {
    /// Grid columns.
    pub nx: usize,
    /// Grid rows.
    pub ny: usize,
    /// Working distance of the points, mm.
    pub distance_mm: f64,
    /// Pixel `(u, v)` of each grid node, row-major.
    pub nodes_px: Vec<[f64; 2]>,
    /// `√λ_max` of the 2×2 projection covariance at each node, px (NaN where the ray cannot be
    /// undistorted).
    pub sigma_px: Vec<f64>,
    /// Largest value over the grid, px.
    pub worst_px: f64,
    /// Value at the node nearest the principal point, px.
    pub centre_px: f64,
}

/// The 2×2 covariance of the projection of the camera-frame point seen at pixel `(u, v)` at
/// `distance_mm`, and that point; `None` when the ray cannot be undistorted.
pub fn projection_covariance(
    k: &Intrinsics,
    cov: &SMatrix<f64, N_INTRINSICS, N_INTRINSICS>,
    u: f64,
    v: f64,
    distance_mm: f64,
) -> Option<(Matrix2<f64>, Vec3)> {
    let ray = k.undistort(u, v).ok()?;
    let x_c = Vec3::new(ray.x, ray.y, 1.0) * distance_mm;
    let j = k.jacobian_intrinsics(&x_c).ok()?;
    Some((j * cov * j.transpose(), x_c))
}

fn largest_eigenvalue(c: &Matrix2<f64>) -> f64 {
    let tr = c[(0, 0)] + c[(1, 1)];
    let det = c[(0, 0)] * c[(1, 1)] - c[(0, 1)] * c[(1, 0)];
    let disc = (0.25 * tr * tr - det).max(0.0).sqrt();
    0.5 * tr + disc
}

/// The projection-uncertainty map of `calibration` for a `width × height` image on an
/// `nx × ny` grid (nodes from the first to the last pixel centre), points at `distance_mm`.
pub fn projection_uncertainty(
    calibration: &Calibration,
    width: u32,
    height: u32,
    distance_mm: f64,
    nx: usize,
    ny: usize,
) -> UncertaintyMap {
    let k = &calibration.intrinsics;
    let (nx, ny) = (nx.max(2), ny.max(2));
    let mut nodes_px = Vec::with_capacity(nx * ny);
    let mut sigma_px = Vec::with_capacity(nx * ny);
    let (mut worst, mut centre, mut best_d) = (0.0f64, f64::NAN, f64::INFINITY);
    for r in 0..ny {
        for c in 0..nx {
            let u = c as f64 * (width as f64 - 1.0) / (nx - 1) as f64;
            let v = r as f64 * (height as f64 - 1.0) / (ny - 1) as f64;
            let s = projection_covariance(k, &calibration.covariance, u, v, distance_mm)
                .map_or(f64::NAN, |(cv, _)| largest_eigenvalue(&cv).sqrt());
            if s.is_finite() {
                worst = worst.max(s);
            }
            let d = (u - k.cx).hypot(v - k.cy);
            if d < best_d {
                best_d = d;
                centre = s;
            }
            nodes_px.push([u, v]);
            sigma_px.push(s);
        }
    }
    UncertaintyMap {
        nx,
        ny,
        distance_mm,
        nodes_px,
        sigma_px,
        worst_px: worst,
        centre_px: centre,
    }
}

/// The split-half cross-validation.
#[derive(Clone, Debug, PartialEq)]
pub struct CrossValidation {
    /// Views in each half.
    pub views: [usize; 2],
    /// The two halves' intrinsics.
    pub intrinsics: [Intrinsics; 2],
    /// RMS over the grid of the distance between the two models' projections, px.
    pub rms_difference_px: f64,
    /// Largest such distance, px.
    pub max_difference_px: f64,
    /// RMS over the grid of what the two covariances predict for that distance
    /// (`√trace(C_a + C_b)`), px.
    pub predicted_rms_px: f64,
    /// Mean of `dᵀ (C_a + C_b)⁻¹ d / 2` over the grid: about 1 when the covariance is honest.
    pub normalised: f64,
}

/// Calibrate alternate halves of the views used by `full` and compare the two models on a
/// `12 × 9` grid at `distance_mm`. Fails when a half cannot be calibrated (too few views).
pub fn cross_validate(
    views: &[View],
    full: &Calibration,
    width: u32,
    height: u32,
    options: &Options,
    distance_mm: f64,
) -> Result<CrossValidation, CalibError> {
    let used: Vec<&View> = views
        .iter()
        .zip(&full.poses)
        .filter(|(_, p)| p.is_some())
        .map(|(v, _)| v)
        .collect();
    let halves: [Vec<View>; 2] = [
        used.iter().step_by(2).map(|v| (*v).clone()).collect(),
        used.iter().skip(1).step_by(2).map(|v| (*v).clone()).collect(),
    ];
    let a = calibrate(&halves[0], width, height, options)?;
    let b = calibrate(&halves[1], width, height, options)?;
    let (nx, ny) = (12, 9);
    let (mut s_d2, mut s_pred, mut s_norm, mut max_d, mut n) = (0.0, 0.0, 0.0, 0.0f64, 0usize);
    for r in 0..ny {
        for c in 0..nx {
            let u = c as f64 * (width as f64 - 1.0) / (nx - 1) as f64;
            let v = r as f64 * (height as f64 - 1.0) / (ny - 1) as f64;
            let Some((ca, x_c)) = projection_covariance(&a.intrinsics, &a.covariance, u, v, distance_mm) else {
                continue;
            };
            let Ok(uv_b) = b.intrinsics.project(&x_c) else { continue };
            let Ok(jb) = b.intrinsics.jacobian_intrinsics(&x_c) else {
                continue;
            };
            let cb = jb * b.covariance * jb.transpose();
            let d = nalgebra::Vector2::new(uv_b.x - u, uv_b.y - v);
            let c_sum = ca + cb;
            let Some(ci) = c_sum.try_inverse() else { continue };
            s_d2 += d.norm_squared();
            max_d = max_d.max(d.norm());
            s_pred += c_sum.trace();
            s_norm += (d.transpose() * ci * d)[(0, 0)] / 2.0;
            n += 1;
        }
    }
    let n = n.max(1) as f64;
    Ok(CrossValidation {
        views: [halves[0].len(), halves[1].len()],
        intrinsics: [a.intrinsics, b.intrinsics],
        rms_difference_px: (s_d2 / n).sqrt(),
        max_difference_px: max_d,
        predicted_rms_px: (s_pred / n).sqrt(),
        normalised: s_norm / n,
    })
}
