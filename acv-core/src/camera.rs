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

use core::ops::{Add, Div, Mul, Neg, Sub};

use nalgebra::{Matrix2, Matrix2x3, SMatrix, Vector2};

use crate::math::{Mat3, Vec3, abs, all_finite};
use crate::pose::Pose;

/// Number of intrinsic parameters, in the order `fx, fy, cx, cy, k1, k2, p1, p2, k3`.
pub const N_INTRINSICS: usize = 9;

/// Camera intrinsics with OpenCV's names and meaning (focal lengths and principal point in
/// pixels, distortion coefficients dimensionless).
///
/// With the `serde` feature it reads and writes as the flat map of these nine keys, the
/// distortion terms defaulting to 0 and unknown keys refused (the `camera` object of an
/// `acv resect` case file). Its type errors name it `struct CameraJson`, as `acv resect`'s
/// messages always have (the case-file contract, docs/resection.md).
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[cfg_attr(
    feature = "serde",
    derive(serde::Serialize, serde::Deserialize),
    serde(deny_unknown_fields, expecting = "struct CameraJson")
)]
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
    #[cfg_attr(feature = "serde", serde(default))]
    pub k1: f64,
    /// Radial distortion, `r⁴` term.
    #[cfg_attr(feature = "serde", serde(default))]
    pub k2: f64,
    /// Tangential distortion (OpenCV `p1`).
    #[cfg_attr(feature = "serde", serde(default))]
    pub p1: f64,
    /// Tangential distortion (OpenCV `p2`).
    #[cfg_attr(feature = "serde", serde(default))]
    pub p2: f64,
    /// Radial distortion, `r⁶` term.
    #[cfg_attr(feature = "serde", serde(default))]
    pub k3: f64,
}

/// A camera: its image size and its projection model. The one camera type of the project:
/// the host's `system.toml` and camera files, the simulator's scenes and the Monte Carlo twin
/// all convert their own file shapes into it at the edge, so "which camera" is never answered
/// in two places.
///
/// With the `serde` feature it reads and writes as one flat map, `width`, `height` and the
/// nine [`Intrinsics`] keys (distortion terms default to 0; unknown keys are ignored, as the
/// simulator's scene files always did), which is the `camera` object of a scene file.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[cfg_attr(
    feature = "serde",
    derive(serde::Serialize, serde::Deserialize),
    serde(from = "wire::CameraWire", into = "wire::CameraWire")
)]
pub struct Camera {
    /// Image width, px.
    pub width: u32,
    /// Image height, px.
    pub height: u32,
    /// The projection model.
    pub intrinsics: Intrinsics,
}

impl Camera {
    /// A camera of this image size and projection model.
    pub fn new(width: u32, height: u32, intrinsics: Intrinsics) -> Self {
        Camera {
            width,
            height,
            intrinsics,
        }
    }

    /// A distortion-free camera with square pixels and the principal point at the image centre
    /// (`((width - 1) / 2, (height - 1) / 2)`, the pixel-centre convention of
    /// [`crate::conventions`]).
    pub fn pinhole(width: u32, height: u32, f_px: f64) -> Self {
        Camera {
            width,
            height,
            intrinsics: Intrinsics::pinhole(f_px, (width as f64 - 1.0) / 2.0, (height as f64 - 1.0) / 2.0),
        }
    }

    /// The instrument's nominal camera: 2448×2048 px of 3.45 µm behind a 50 mm lens
    /// (f = 14 492.75 px), principal point at the centre, no distortion. The default of the
    /// simulator's scenes and the Monte Carlo studies.
    pub fn instrument() -> Self {
        Self::pinhole(2448, 2048, 50.0 / 3.45e-3)
    }
}

/// The flat serde shape of [`Camera`] (converter only: the files write the intrinsics beside the
/// size, not nested). A private struct because `#[serde(flatten)]` needs an allocator.
#[cfg(feature = "serde")]
mod wire {
    use super::{Camera, Intrinsics};

    #[derive(Clone, serde::Serialize, serde::Deserialize)]
    pub(super) struct CameraWire {
        width: u32,
        height: u32,
        fx: f64,
        fy: f64,
        cx: f64,
        cy: f64,
        #[serde(default)]
        k1: f64,
        #[serde(default)]
        k2: f64,
        #[serde(default)]
        p1: f64,
        #[serde(default)]
        p2: f64,
        #[serde(default)]
        k3: f64,
    }

    impl From<CameraWire> for Camera {
        fn from(c: CameraWire) -> Self {
            Camera {
                width: c.width,
                height: c.height,
                intrinsics: Intrinsics {
                    fx: c.fx,
                    fy: c.fy,
                    cx: c.cx,
                    cy: c.cy,
                    k1: c.k1,
                    k2: c.k2,
                    p1: c.p1,
                    p2: c.p2,
                    k3: c.k3,
                },
            }
        }
    }

    impl From<Camera> for CameraWire {
        fn from(c: Camera) -> Self {
            let k = c.intrinsics;
            CameraWire {
                width: c.width,
                height: c.height,
                fx: k.fx,
                fy: k.fy,
                cx: k.cx,
                cy: k.cy,
                k1: k.k1,
                k2: k.k2,
                p1: k.p1,
                p2: k.p2,
                k3: k.k3,
            }
        }
    }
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

impl core::fmt::Display for CameraError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(match self {
            CameraError::NonFinite => "a camera parameter or input is NaN or infinite",
            CameraError::NonPositiveFocal => "a focal length is not > 0",
            CameraError::BehindCamera => "the point is on or behind the camera",
            CameraError::UndistortFailed => "the pixel lies outside the valid region of the distortion model",
        })
    }
}

impl core::error::Error for CameraError {}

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

/// Arithmetic on one value (`f64`) or several side by side ([`F2`]): the projection is written
/// once for both, so the solvers can project points in pairs (2-wide SIMD where the target has
/// it) and an odd last point alone, with the same arithmetic for every point.
pub(crate) trait Lanes:
    Copy + Add<Output = Self> + Sub<Output = Self> + Mul<Output = Self> + Div<Output = Self> + Neg<Output = Self>
{
    /// Every lane `x`.
    fn splat(x: f64) -> Self;
    /// True when every lane is `> 0` (false for NaN).
    fn all_positive(self) -> bool;
    /// `f` applied to every lane.
    fn map2(self, f: impl Fn(f64) -> (f64, f64)) -> (Self, Self);
}

impl Lanes for f64 {
    #[inline(always)]
    fn splat(x: f64) -> Self {
        x
    }
    #[inline(always)]
    fn all_positive(self) -> bool {
        self > 0.0
    }
    #[inline(always)]
    fn map2(self, f: impl Fn(f64) -> (f64, f64)) -> (Self, Self) {
        f(self)
    }
}

/// Two independent values side by side (two points).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct F2(pub [f64; 2]);

macro_rules! f2_op {
    ($tr:ident, $f:ident, $op:tt) => {
        impl $tr for F2 {
            type Output = F2;
            #[inline(always)]
            fn $f(self, o: F2) -> F2 {
                F2([self.0[0] $op o.0[0], self.0[1] $op o.0[1]])
            }
        }
    };
}
f2_op!(Add, add, +);
f2_op!(Sub, sub, -);
f2_op!(Mul, mul, *);
f2_op!(Div, div, /);

impl Neg for F2 {
    type Output = F2;
    #[inline(always)]
    fn neg(self) -> F2 {
        F2([-self.0[0], -self.0[1]])
    }
}

impl Lanes for F2 {
    #[inline(always)]
    fn splat(x: f64) -> Self {
        F2([x, x])
    }
    #[inline(always)]
    fn all_positive(self) -> bool {
        self.0[0] > 0.0 && self.0[1] > 0.0
    }
    #[inline(always)]
    fn map2(self, f: impl Fn(f64) -> (f64, f64)) -> (Self, Self) {
        let (a0, b0) = f(self.0[0]);
        let (a1, b1) = f(self.0[1]);
        (F2([a0, a1]), F2([b0, b1]))
    }
}

/// What [`Intrinsics::project_lanes`] returns, per lane.
#[derive(Clone, Copy, Debug)]
pub(crate) struct ProjectedLanes<L> {
    /// Pixel `[u, v]`.
    pub uv: [L; 2],
    /// `∂(u, v)/∂X_c` by columns (`∂/∂x`, `∂/∂y`, `∂/∂z`), each `[u, v]`.
    pub g: [[L; 2]; 3],
    /// `R X_a`: the derivative of the pixel along a camera-frame rotation `exp([ω]×)` is
    /// `g · (ω × R X_a)`.
    pub w: [L; 3],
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
        let (d, [ja, jb]) = self.distort_lanes(a, b);
        (Vector2::new(d[0], d[1]), Matrix2::new(ja[0], jb[0], ja[1], jb[1]))
    }

    /// [`distort`](Self::distort) for one point or several side by side: `(x_d, y_d)` and the
    /// columns `∂/∂a`, `∂/∂b` of its Jacobian, each as `[x, y]`.
    #[inline(always)]
    pub(crate) fn distort_lanes<L: Lanes>(&self, a: L, b: L) -> ([L; 2], [[L; 2]; 2]) {
        let s = L::splat;
        let (k1, k2, k3, p1, p2) = (self.k1, self.k2, self.k3, self.p1, self.p2);
        let r2 = a * a + b * b;
        let rho = s(1.0) + r2 * (s(k1) + r2 * (s(k2) + r2 * s(k3)));
        // dρ/d(r²)
        let drho = s(k1) + r2 * (s(2.0 * k2) + s(3.0 * k3) * r2);
        if p1 == 0.0 && p2 == 0.0 {
            // Radial only (the common calibration): the tangential terms below are exact zeros,
            // so this gives the same numbers (up to the sign of a zero) with half the arithmetic.
            let cross = s(2.0) * a * b * drho;
            let ja = [rho + s(2.0) * a * a * drho, cross];
            let jb = [cross, rho + s(2.0) * b * b * drho];
            return ([a * rho, b * rho], [ja, jb]);
        }
        let xd = a * rho + s(2.0 * p1) * a * b + s(p2) * (r2 + s(2.0) * a * a);
        let yd = b * rho + s(p1) * (r2 + s(2.0) * b * b) + s(2.0 * p2) * a * b;
        let cross = s(2.0) * a * b * drho + s(2.0 * p1) * a + s(2.0 * p2) * b;
        let ja = [rho + s(2.0) * a * a * drho + s(2.0 * p1) * b + s(6.0 * p2) * a, cross];
        let jb = [cross, rho + s(2.0) * b * b * drho + s(6.0 * p1) * b + s(2.0 * p2) * a];
        ([xd, yd], [ja, jb])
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

    /// Project an artefact point through a pose, the solvers' hot path: the pixel (the same
    /// bits as `project(&pose.transform(x_a))`) and `∂(u, v)/∂(dt, δ)`, the pose Jacobian of
    /// [`project_point`](Self::project_point) (the same values up to rounding), without the
    /// point Jacobian.
    #[inline]
    pub fn project_pose_jacobian(
        &self,
        pose: &Pose,
        x_a: &Vec3,
    ) -> Result<(Vector2<f64>, SMatrix<f64, 2, 6>), CameraError> {
        let p = self
            .project_lanes(&pose.r, &pose.t_mm, [x_a.x, x_a.y, x_a.z])
            .ok_or(CameraError::BehindCamera)?;
        let [g0, g1, g2] = p.g;
        let w = p.w;
        let mut j = SMatrix::<f64, 2, 6>::zeros();
        for k in 0..2 {
            j[(k, 0)] = g0[k];
            j[(k, 1)] = g1[k];
            j[(k, 2)] = g2[k];
            // ∂X_c/∂δ = -[R X_a]×: each rotation row is (R X_a) × (its ∂/∂X_c row).
            j[(k, 3)] = w[1] * g2[k] - w[2] * g1[k];
            j[(k, 4)] = w[2] * g0[k] - w[0] * g2[k];
            j[(k, 5)] = w[0] * g1[k] - w[1] * g0[k];
        }
        Ok((Vector2::new(p.uv[0], p.uv[1]), j))
    }

    /// The projection of artefact points `x_a` (one, or several side by side in lanes) through
    /// `X_c = r X_a + t`, with what the pose Jacobian is made of; `None` when a point is not in
    /// front of the camera. The pixel has the same bits as [`project`](Self::project).
    #[inline(always)]
    pub(crate) fn project_lanes<L: Lanes>(&self, r: &Mat3, t: &Vec3, x: [L; 3]) -> Option<ProjectedLanes<L>> {
        let s = L::splat;
        // R X_a in the order of nalgebra's matrix-vector product (columns accumulated).
        let mut w = [s(0.0); 3];
        for (i, wi) in w.iter_mut().enumerate() {
            *wi = s(r[(i, 0)]) * x[0] + s(r[(i, 1)]) * x[1] + s(r[(i, 2)]) * x[2];
        }
        let zc = w[2] + s(t.z);
        if !zc.all_positive() {
            return None;
        }
        let iz = s(1.0) / zc;
        let a = (w[0] + s(t.x)) * iz;
        let b = (w[1] + s(t.y)) * iz;
        let (d, [ja, jb]) = self.distort_lanes(a, b);
        let uv = [s(self.fx) * d[0] + s(self.cx), s(self.fy) * d[1] + s(self.cy)];
        // diag(fx, fy) · ∂(x_d, y_d)/∂(a, b) · [1/z, 0, -a/z; 0, 1/z, -b/z], by columns.
        let fz = [s(self.fx) * iz, s(self.fy) * iz];
        let g0 = [fz[0] * ja[0], fz[1] * ja[1]];
        let g1 = [fz[0] * jb[0], fz[1] * jb[1]];
        let g2 = [-(g0[0] * a + g1[0] * b), -(g0[1] * a + g1[1] * b)];
        Some(ProjectedLanes { uv, g: [g0, g1, g2], w })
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rotation::exp_so3;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn cameras() -> [Intrinsics; 3] {
        let radial = Intrinsics {
            k1: -0.08,
            k2: 0.3,
            k3: -0.5,
            ..Intrinsics::pinhole(14492.75, 1223.5, 1023.5)
        };
        let full = Intrinsics {
            fx: 2400.0,
            fy: 2390.0,
            p1: 1e-3,
            p2: -2e-3,
            ..radial
        };
        [Intrinsics::pinhole(1000.0, 640.0, 480.0), radial, full]
    }

    fn random_case(rng: &mut ChaCha8Rng) -> (Pose, [Vec3; 2]) {
        let mut v = |s: f64| {
            Vec3::new(
                rng.random_range(-s..s),
                rng.random_range(-s..s),
                rng.random_range(-s..s),
            )
        };
        let r = exp_so3(&v(1.0));
        let t = v(200.0) + Vec3::new(0.0, 0.0, 3000.0);
        (Pose { r, t_mm: t }, [v(300.0), v(300.0)])
    }

    /// The hot-path projection gives `project`'s pixel bit for bit, the same numbers in pairs
    /// of lanes as one by one, and `project_point`'s pose Jacobian.
    #[test]
    fn lanes_match_the_reference_projection() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for cam in cameras() {
            for _ in 0..200 {
                let (pose, [x0, x1]) = random_case(&mut rng);
                let lane = |x: &Vec3| cam.project_lanes(&pose.r, &pose.t_mm, [x.x, x.y, x.z]).unwrap();
                let pair = cam
                    .project_lanes(
                        &pose.r,
                        &pose.t_mm,
                        [F2([x0.x, x1.x]), F2([x0.y, x1.y]), F2([x0.z, x1.z])],
                    )
                    .unwrap();
                for (k, x) in [x0, x1].iter().enumerate() {
                    let one = lane(x);
                    let uv = cam.project(&pose.transform(x)).unwrap();
                    assert_eq!(
                        [one.uv[0].to_bits(), one.uv[1].to_bits()],
                        [uv.x.to_bits(), uv.y.to_bits()]
                    );
                    for i in 0..2 {
                        assert_eq!(pair.uv[i].0[k].to_bits(), one.uv[i].to_bits());
                        for c in 0..3 {
                            assert_eq!(pair.g[c][i].0[k].to_bits(), one.g[c][i].to_bits());
                        }
                    }
                    for c in 0..3 {
                        assert_eq!(pair.w[c].0[k].to_bits(), one.w[c].to_bits());
                    }
                    let (uv2, j) = cam.project_pose_jacobian(&pose, x).unwrap();
                    assert_eq!(uv2, uv);
                    let reference = cam.project_point(&pose, x).unwrap().d_pose;
                    assert!((j - reference).amax() <= 1e-12 * reference.amax(), "{j} vs {reference}");
                }
            }
        }
    }

    /// The radial-only branch of the distortion equals the general formulas with `p1 = p2 = 0`.
    #[test]
    fn radial_branch_matches_the_general_model() {
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let cam = cameras()[1];
        for _ in 0..500 {
            let (a, b) = (rng.random_range(-0.5..0.5), rng.random_range(-0.5..0.5));
            let (d, j) = cam.distort(a, b);
            // Tiny tangential terms take the general branch; in the limit they vanish.
            let general = Intrinsics {
                p1: f64::MIN_POSITIVE,
                ..cam
            };
            let (dg, jg) = general.distort(a, b);
            assert_eq!(d, dg);
            assert_eq!(j, jg);
        }
    }

    #[test]
    fn lanes_refuse_points_behind_the_camera() {
        let cam = cameras()[0];
        let pose = Pose::identity();
        assert!(cam.project_lanes(&pose.r, &pose.t_mm, [0.0, 0.0, -1.0]).is_none());
        assert!(cam.project_lanes(&pose.r, &pose.t_mm, [0.0, 0.0, f64::NAN]).is_none());
        let pair = [F2([0.0, 0.0]), F2([0.0, 0.0]), F2([1.0, 0.0])];
        assert!(cam.project_lanes(&pose.r, &pose.t_mm, pair).is_none());
        assert!(cam.project_pose_jacobian(&pose, &Vec3::new(0.0, 0.0, 0.0)).is_err());
    }
}
