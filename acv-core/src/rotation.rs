//! Rotations: the SO(3) exponential and logarithm, the minimal rotation between two directions,
//! rotations about an axis, and the Euler convention used in reports.
//!
//! The exponential and logarithm are the workhorses of the solvers (every Levenberg–Marquardt
//! step is a small rotation vector), so both stay accurate to the last bits near the identity
//! and the logarithm stays well defined near a half turn, where the textbook formula divides
//! zero by zero.

use crate::math::{Mat3, Vec3, abs, atan2, cos, norm3, sin, skew, sqrt};

/// Below this squared angle the series expansions are used (they are then exact in `f64`).
const SMALL_ANGLE_SQ: f64 = 1e-8;

/// Rotation matrix of the rotation vector `w` (axis · angle, radians): Rodrigues' formula,
/// `R = I + A [w]× + B [w]×²` with `A = sin θ / θ`, `B = (1 - cos θ) / θ²`.
pub fn exp_so3(w: &Vec3) -> Mat3 {
    let th2 = w.norm_squared();
    let (a, b) = if th2 < SMALL_ANGLE_SQ {
        (
            1.0 - th2 / 6.0 * (1.0 - th2 / 20.0),
            0.5 - th2 / 24.0 * (1.0 - th2 / 30.0),
        )
    } else {
        let th = sqrt(th2);
        let h = sin(0.5 * th) / (0.5 * th);
        (sin(th) / th, 0.5 * h * h)
    };
    let k = skew(w);
    Mat3::identity() + k * a + k * k * b
}

/// Rotation vector of the rotation matrix `r` (the inverse of [`exp_so3`]), with angle in
/// `[0, π]`. Accurate near the identity (series) and near a half turn (axis from the symmetric
/// part). `r` is assumed orthonormal; the result for other matrices is that of a nearby rotation.
pub fn log_so3(r: &Mat3) -> Vec3 {
    let vee = Vec3::new(r[(2, 1)] - r[(1, 2)], r[(0, 2)] - r[(2, 0)], r[(1, 0)] - r[(0, 1)]);
    let s = 0.5 * norm3(&vee); // sin θ
    let c = (0.5 * (r.trace() - 1.0)).clamp(-1.0, 1.0); // cos θ
    let th = atan2(s, c);
    if c > -0.5 {
        // θ < 120°: w = θ / (2 sin θ) · vee, series for small θ.
        let f = if th * th < SMALL_ANGLE_SQ {
            0.5 * (1.0 + th * th / 6.0)
        } else {
            0.5 * th / s
        };
        vee * f
    } else {
        // Near π: (R + Rᵀ)/2 = cos θ I + (1 - cos θ) n nᵀ. Take the best-conditioned column.
        let sym = (r + r.transpose()) * 0.5;
        let inv = 1.0 / (1.0 - c);
        let mut best = 0;
        for i in 1..3 {
            if sym[(i, i)] > sym[(best, best)] {
                best = i;
            }
        }
        let mut n = Vec3::zeros();
        for i in 0..3 {
            n[i] = (sym[(i, best)] - if i == best { c } else { 0.0 }) * inv;
        }
        let nn = norm3(&n);
        if nn == 0.0 || !nn.is_finite() {
            return Vec3::zeros();
        }
        let mut n = n / nn;
        if n.dot(&vee) < 0.0 {
            n = -n;
        }
        n * th
    }
}

/// Rotation by `angle_rad` about the unit axis `axis`.
pub fn axis_angle(axis: &Vec3, angle_rad: f64) -> Mat3 {
    exp_so3(&(axis * angle_rad))
}

/// The minimal rotation taking the unit vector `from` onto the unit vector `to` (rotation about
/// `from × to`). For anti-parallel inputs the axis is an arbitrary perpendicular. Returns `None`
/// for non-finite or zero-length inputs.
pub fn rotation_between(from: &Vec3, to: &Vec3) -> Option<Mat3> {
    let nf = norm3(from);
    let nt = norm3(to);
    if !(nf.is_finite() && nt.is_finite()) || nf == 0.0 || nt == 0.0 {
        return None;
    }
    let a = from / nf;
    let b = to / nt;
    let axis = a.cross(&b);
    let s = norm3(&axis);
    let c = a.dot(&b);
    let th = atan2(s, c);
    if s > 1e-12 {
        Some(exp_so3(&(axis * (th / s))))
    } else if c > 0.0 {
        // Parallel: first-order exact.
        Some(exp_so3(&(axis * 1.0)))
    } else {
        let (p, _) = crate::math::tangent_basis(&a);
        Some(exp_so3(&(p * th)))
    }
}

/// Euler angles `(rx, ry, rz)` in radians of `r = Rz(rz) · Ry(ry) · Rx(rx)` (rotation first about
/// `x`, then `y`, then `z`, all fixed axes). `ry` lies in `[-π/2, π/2]`; at the gimbal lock
/// `|ry| = π/2` the split between `rx` and `rz` is arbitrary and `rz = 0` is returned.
pub fn euler_xyz(r: &Mat3) -> (f64, f64, f64) {
    let cy = sqrt(r[(0, 0)] * r[(0, 0)] + r[(1, 0)] * r[(1, 0)]);
    let ry = atan2(-r[(2, 0)], cy);
    if cy > 1e-12 {
        (atan2(r[(2, 1)], r[(2, 2)]), ry, atan2(r[(1, 0)], r[(0, 0)]))
    } else {
        (atan2(-r[(1, 2)], r[(1, 1)]), ry, 0.0)
    }
}

/// The matrix `Rz(rz) · Ry(ry) · Rx(rx)` of [`euler_xyz`]'s convention.
pub fn from_euler_xyz(rx: f64, ry: f64, rz: f64) -> Mat3 {
    let (sx, cx) = (sin(rx), cos(rx));
    let (sy, cy) = (sin(ry), cos(ry));
    let (sz, cz) = (sin(rz), cos(rz));
    let rxm = Mat3::new(1.0, 0.0, 0.0, 0.0, cx, -sx, 0.0, sx, cx);
    let rym = Mat3::new(cy, 0.0, sy, 0.0, 1.0, 0.0, -sy, 0.0, cy);
    let rzm = Mat3::new(cz, -sz, 0.0, sz, cz, 0.0, 0.0, 0.0, 1.0);
    rzm * rym * rxm
}

/// Angle in radians between two rotations (the norm of `log(a⁻¹ b)`).
pub fn angle_between(a: &Mat3, b: &Mat3) -> f64 {
    norm3(&log_so3(&(a.transpose() * b)))
}

/// Project a nearly orthonormal matrix onto SO(3) by a few Newton iterations of the polar
/// decomposition (`X ← (X + X⁻ᵀ) / 2`). Returns `None` if the matrix is singular, non-finite or
/// has a negative determinant.
pub fn orthonormalize(m: &Mat3) -> Option<Mat3> {
    if !crate::math::all_finite(m.as_slice()) || m.determinant() <= 0.0 {
        return None;
    }
    let mut x = *m;
    for _ in 0..30 {
        let inv_t = x.try_inverse()?.transpose();
        let next = (x + inv_t) * 0.5;
        let d = (next - x).abs().max();
        x = next;
        if d < 1e-15 {
            break;
        }
    }
    // Fix any residual non-orthogonality at the 1e-16 level.
    let err = (x.transpose() * x - Mat3::identity()).abs().max();
    if abs(err) > 1e-9 { None } else { Some(x) }
}
