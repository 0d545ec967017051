//! The camera model: pinhole with Brown–Conrady distortion, parameters and formulas exactly as
//! OpenCV's `calibrateCamera` / `projectPoints` use them, so calibrations move between the two
//! without conversion.
//!
//! For a point `X_c = (x, y, z)` in the camera frame (`z > 0`), with `a = x/z`, `b = y/z`,
//! `r² = a² + b²`, `ρ = 1 + k1 r² + k2 r⁴ + k3 r⁶`:
//!
//! ```text
//! x_d = a ρ + 2 p1 a b + p2 (r² + 2 a²)
//! y_d = b ρ + p1 (r² + 2 b²) + 2 p2 a b
//! u = fx x_d + cx,   v = fy y_d + cy
//! ```
//!
//! The Jacobians are analytic because the solvers evaluate them for every point of every
//! iteration, and calibration (intrinsics Jacobian) needs them too; the property tests check them
//! against central differences.

use nalgebra::{Matrix2, Matrix2x3, SMatrix, Vector2};

use crate::math::{Vec3, abs, all_finite};
use crate::pose::Pose;

/// Number of intrinsic parameters, in the order `fx, fy, cx, cy, k1, k2, p1, p2, k3`.
pub const N_INTRINSICS: usize = 9;

/// Camera intrinsics with OpenCV's names and meaning (focal lengths and principal point in
/// pixels, distortion coefficients dimensionless).
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Intrinsics {
    /// Focal length along `u`, px.
    pub fx: f64,
    /// Focal length along `v`, px.
    pub fy: f64,
    /// Principal point `u`, px (centre of the top-left pixel is 0).
    pub cx: f64,
    /// Principal point `v`, px.
    pub cy: f64,
    /// Radial distortion, `r²` term.
    pub k1: f64,
    /// Radial distortion, `r⁴` term.
    pub k2: f64,
    /// Tangential distortion (OpenCV `p1`).
    pub p1: f64,
    /// Tangential distortion (OpenCV `p2`).
    pub p2: f64,
    /// Radial distortion, `r⁶` term.
    pub k3: f64,
}

/// Why a camera operation could not be carried out.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum CameraError {
    /// A parameter or input is NaN or infinite.
    NonFinite,
    /// A focal length is not strictly positive.
    NonPositiveFocal,
    /// The point is on or behind the projection centre's plane (`z <= 0`).
    BehindCamera,
    /// The distortion model could not be inverted at this pixel (outside the region where the
    /// model is one-to-one, or the guarded iteration did not converge).
    UndistortFailed,
}

/// The pixel of a point and the Jacobians of the pixel with respect to the pose and the point.
#[derive(Clone, Copy, Debug)]
pub struct Projection {
    /// Pixel position `(u, v)`.
    pub uv: Vector2<f64>,
    /// `∂(u, v) / ∂(dt, δ)` for the left perturbation `X_c = exp([δ]×) R X_a + t + dt`
    /// (order `tx, ty, tz, rx, ry, rz`).
    pub d_pose: SMatrix<f64, 2, 6>,
    /// `∂(u, v) / ∂X_a` (the artefact point).
    pub d_point: Matrix2x3<f64>,
}

impl Intrinsics {
    /// An ideal pinhole with square pixels and no distortion.
    pub fn pinhole(f_px: f64, cx: f64, cy: f64) -> Self {
        Intrinsics {
            fx: f_px,
            fy: f_px,
            cx,
            cy,
            k1: 0.0,
            k2: 0.0,
            p1: 0.0,
            p2: 0.0,
            k3: 0.0,
        }
    }

    /// The parameters as an array in the documented order.
    pub fn to_array(&self) -> [f64; N_INTRINSICS] {
        [
            self.fx, self.fy, self.cx, self.cy, self.k1, self.k2, self.p1, self.p2, self.k3,
        ]
    }

    /// Intrinsics from an array in the documented order.
    pub fn from_array(p: &[f64; N_INTRINSICS]) -> Self {
        Intrinsics {
            fx: p[0],
            fy: p[1],
            cx: p[2],
            cy: p[3],
            k1: p[4],
            k2: p[5],
            p1: p[6],
            p2: p[7],
            k3: p[8],
        }
    }

    /// Check that every parameter is finite and the focal lengths are positive.
    pub fn validate(&self) -> Result<(), CameraError> {
        if !all_finite(&self.to_array()) {
            return Err(CameraError::NonFinite);
        }
        if self.fx <= 0.0 || self.fy <= 0.0 {
            return Err(CameraError::NonPositiveFocal);
        }
        Ok(())
    }

    /// Distort ideal normalised coordinates `(a, b)`; also returns `∂(x_d, y_d)/∂(a, b)`.
    #[inline]
    pub fn distort(&self, a: f64, b: f64) -> (Vector2<f64>, Matrix2<f64>) {
        let (k1, k2, k3, p1, p2) = (self.k1, self.k2, self.k3, self.p1, self.p2);
        let r2 = a * a + b * b;
        let rho = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        // dρ/d(r²)
        let drho = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2);
        let xd = a * rho + 2.0 * p1 * a * b + p2 * (r2 + 2.0 * a * a);
        let yd = b * rho + p1 * (r2 + 2.0 * b * b) + 2.0 * p2 * a * b;
        let cross = 2.0 * a * b * drho + 2.0 * p1 * a + 2.0 * p2 * b;
        let j = Matrix2::new(
            rho + 2.0 * a * a * drho + 2.0 * p1 * b + 6.0 * p2 * a,
            cross,
            cross,
            rho + 2.0 * b * b * drho + 6.0 * p1 * b + 2.0 * p2 * a,
        );
        (Vector2::new(xd, yd), j)
    }

    /// Pixel of a camera-frame point.
    #[inline]
    pub fn project(&self, x_c: &Vec3) -> Result<Vector2<f64>, CameraError> {
        if !(x_c.z > 0.0) {
            return Err(CameraError::BehindCamera);
        }
        // The same arithmetic as `project_with_jacobian` (multiply by 1/z), so that cost-only
        // and Jacobian passes of a solver see bit-identical residuals.
        let iz = 1.0 / x_c.z;
        let (d, _) = self.distort(x_c.x * iz, x_c.y * iz);
        Ok(Vector2::new(self.fx * d.x + self.cx, self.fy * d.y + self.cy))
    }

    /// Pixel of a camera-frame point and `∂(u, v)/∂X_c`.
    #[inline]
    pub fn project_with_jacobian(&self, x_c: &Vec3) -> Result<(Vector2<f64>, Matrix2x3<f64>), CameraError> {
        if !(x_c.z > 0.0) {
            return Err(CameraError::BehindCamera);
        }
        let iz = 1.0 / x_c.z;
        let a = x_c.x * iz;
        let b = x_c.y * iz;
        let (d, jd) = self.distort(a, b);
        let uv = Vector2::new(self.fx * d.x + self.cx, self.fy * d.y + self.cy);
        // ∂(a, b)/∂X_c
        let jn = Matrix2x3::new(iz, 0.0, -a * iz, 0.0, iz, -b * iz);
        let jf = Matrix2::new(self.fx, 0.0, 0.0, self.fy);
        Ok((uv, jf * jd * jn))
    }

    /// Project an artefact point through a pose, with the Jacobians with respect to the pose
    /// (left perturbation, frame-A order) and to the point.
    #[inline]
    pub fn project_point(&self, pose: &Pose, x_a: &Vec3) -> Result<Projection, CameraError> {
        let rx = pose.r * x_a;
        let x_c = rx + pose.t_mm;
        let (uv, j) = self.project_with_jacobian(&x_c)?;
        let mut d_pose = SMatrix::<f64, 2, 6>::zeros();
        d_pose.fixed_view_mut::<2, 3>(0, 0).copy_from(&j);
        // ∂X_c/∂δ = -[R X_a]×
        let jr = -(j * crate::math::skew(&rx));
        d_pose.fixed_view_mut::<2, 3>(0, 3).copy_from(&jr);
        Ok(Projection {
            uv,
            d_pose,
            d_point: j * pose.r,
        })
    }

    /// `∂(u, v)/∂(fx, fy, cx, cy, k1, k2, p1, p2, k3)` at a camera-frame point (for calibration).
    pub fn jacobian_intrinsics(&self, x_c: &Vec3) -> Result<SMatrix<f64, 2, N_INTRINSICS>, CameraError> {
        if !(x_c.z > 0.0) {
            return Err(CameraError::BehindCamera);
        }
        let iz = 1.0 / x_c.z;
        let a = x_c.x * iz;
        let b = x_c.y * iz;
        let (d, _) = self.distort(a, b);
        let r2 = a * a + b * b;
        let r4 = r2 * r2;
        let r6 = r4 * r2;
        let (fx, fy) = (self.fx, self.fy);
        let mut j = SMatrix::<f64, 2, N_INTRINSICS>::zeros();
        j[(0, 0)] = d.x;
        j[(1, 1)] = d.y;
        j[(0, 2)] = 1.0;
        j[(1, 3)] = 1.0;
        j[(0, 4)] = fx * a * r2;
        j[(1, 4)] = fy * b * r2;
        j[(0, 5)] = fx * a * r4;
        j[(1, 5)] = fy * b * r4;
        j[(0, 6)] = fx * 2.0 * a * b;
        j[(1, 6)] = fy * (r2 + 2.0 * b * b);
        j[(0, 7)] = fx * (r2 + 2.0 * a * a);
        j[(1, 7)] = fy * 2.0 * a * b;
        j[(0, 8)] = fx * a * r6;
        j[(1, 8)] = fy * b * r6;
        Ok(j)
    }

    /// Ideal normalised coordinates `(x/z, y/z)` of the ray seen at pixel `(u, v)`: the inverse of
    /// the distortion by Newton's method on the 2×2 model, started at the distorted point and
    /// capped at 30 iterations. Fails (instead of returning a wrong ray) when the iteration does
    /// not converge to 1e-12 px or leaves the region where the model is one-to-one (the
    /// distortion Jacobian must stay positive definite in the sense `det > 0`).
    pub fn undistort(&self, u: f64, v: f64) -> Result<Vector2<f64>, CameraError> {
        if !(u.is_finite() && v.is_finite()) {
            return Err(CameraError::NonFinite);
        }
        let target = Vector2::new((u - self.cx) / self.fx, (v - self.cy) / self.fy);
        let mut p = target;
        // 1e-12 px, but never below what f64 can resolve at this radius.
        let f_max = if self.fx > self.fy { self.fx } else { self.fy };
        let tol = 1e-12 / f_max + 8.0 * f64::EPSILON * (1.0 + abs(target.x) + abs(target.y));
        for _ in 0..30 {
            let (d, j) = self.distort(p.x, p.y);
            let res = d - target;
            if abs(res.x) <= tol && abs(res.y) <= tol {
                return Ok(p);
            }
            let det = j.determinant();
            if !(det > 0.0) || !det.is_finite() {
                return Err(CameraError::UndistortFailed);
            }
            let step = Matrix2::new(j[(1, 1)], -j[(0, 1)], -j[(1, 0)], j[(0, 0)]) * res / det;
            p -= step;
            if !(p.x.is_finite() && p.y.is_finite()) {
                return Err(CameraError::UndistortFailed);
            }
        }
        Err(CameraError::UndistortFailed)
    }
}
