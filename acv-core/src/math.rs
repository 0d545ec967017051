//! Numeric helpers shared by the crate.
//!
//! `core` has no `sqrt`, `sin`, … for `f64`, and the host's standard library would give results
//! that differ in the last bit from a Cortex-M. Everything goes through [`libm`] instead, so host
//! and firmware agree bit for bit.

use nalgebra::{Matrix3, SMatrix, SVector, Vector3};

/// 3-vector of `f64`.
pub type Vec3 = Vector3<f64>;
/// 3×3 matrix of `f64`.
pub type Mat3 = Matrix3<f64>;

// ---------------------------------------------------------------------------------------------
// Constants shared by the detectors and the simulator (each written once, so that the renderer and
// the models it is checked against cannot drift apart in the last digit).

/// First zero of the Bessel function `J1`, `j₁,₁`: the Airy pattern's first dark ring is at
/// `k r = 3.8317`. The spot finder's Airy model and the simulator's Airy renderer both scale by it.
pub const AIRY_J1_ZERO: f64 = 3.831_705_970_207_512;

/// `1/√(2π)`, the peak of the standard normal density (`core` has `FRAC_1_SQRT_2PI` only as an
/// unstable constant).
pub const FRAC_1_SQRT_2PI: f64 = 0.398_942_280_401_432_7;

/// `√(2/π)`, the peak of the derivative of `erf(z/√2)`: the slope of the blurred-edge profile of
/// the chessboard corner model.
pub const SQRT_2_OVER_PI: f64 = 0.797_884_560_802_865_4;

/// `1/√12`, the standard deviation of a uniform variable of unit width: the quantisation noise
/// of one DN, and the half-spacing of the 2-point Gauss–Legendre rule on `[−½, ½]`.
pub const FRAC_1_SQRT_12: f64 = 0.288_675_134_594_812_9;

/// Square root (`libm`).
#[inline]
pub fn sqrt(x: f64) -> f64 {
    libm::sqrt(x)
}

/// Absolute value.
#[inline]
pub fn abs(x: f64) -> f64 {
    libm::fabs(x)
}

/// Sine (`libm`).
#[inline]
pub fn sin(x: f64) -> f64 {
    libm::sin(x)
}

/// Cosine (`libm`).
#[inline]
pub fn cos(x: f64) -> f64 {
    libm::cos(x)
}

/// Four-quadrant arctangent (`libm`).
#[inline]
pub fn atan2(y: f64, x: f64) -> f64 {
    libm::atan2(y, x)
}

/// Cube root (`libm`).
#[inline]
pub fn cbrt(x: f64) -> f64 {
    libm::cbrt(x)
}

/// The cross-product matrix: `skew(a) * b == a × b`.
#[inline]
pub fn skew(a: &Vec3) -> Mat3 {
    Mat3::new(0.0, -a.z, a.y, a.z, 0.0, -a.x, -a.y, a.x, 0.0)
}

/// Euclidean norm of a 3-vector through [`sqrt`] (nalgebra's `norm` would do too with
/// `libm-force`; this one is explicit about it).
#[inline]
pub fn norm3(a: &Vec3) -> f64 {
    sqrt(a.x * a.x + a.y * a.y + a.z * a.z)
}

/// True when every entry of the slice is finite.
#[inline]
pub fn all_finite(xs: &[f64]) -> bool {
    xs.iter().all(|x| x.is_finite())
}

/// Solve `A x = b` for a symmetric positive definite `A` (normal equations, an information
/// matrix) by Cholesky, with the diagonal entries `(A⁻¹)ₖₖ` for each `k` of `diag`: the
/// variances a caller needs, without the whole inverse (an `N = 11` inverse by LU is ~15 k
/// instructions, this ~2 k; the detector's tracked path does one per corner and frame).
/// `(A⁻¹)ₖₖ = |L⁻¹ eₖ|²` with `A = L Lᵀ`, one forward substitution from row `k` on. `None`
/// when `A` is not positive definite to working precision (or not finite).
pub fn spd_solve_diag<const N: usize, const K: usize>(
    a: SMatrix<f64, N, N>,
    b: &SVector<f64, N>,
    diag: [usize; K],
) -> Option<(SVector<f64, N>, [f64; K])> {
    let ch = a.cholesky()?;
    let x = ch.solve(b);
    let l = ch.l_dirty();
    let mut out = [0.0; K];
    for (slot, &k) in out.iter_mut().zip(diag.iter()) {
        if k >= N {
            return None;
        }
        // y = L⁻¹ eₖ: zero above row k.
        let mut y = [0.0f64; N];
        let mut sum2 = 0.0;
        for i in k..N {
            let mut acc = if i == k { 1.0 } else { 0.0 };
            for j in k..i {
                acc -= l[(i, j)] * y[j];
            }
            let yi = acc / l[(i, i)];
            y[i] = yi;
            sum2 += yi * yi;
        }
        *slot = sum2;
    }
    (x.iter().all(|v| v.is_finite()) && out.iter().all(|v| v.is_finite())).then_some((x, out))
}

/// Two unit vectors that complete the unit vector `n` to a right-handed orthonormal basis
/// `(b1, b2, n)`. Continuous away from `n ≈ ±x`; used for the tangent plane of a normal.
pub fn tangent_basis(n: &Vec3) -> (Vec3, Vec3) {
    // Pick the coordinate axis least aligned with n to avoid cancellation.
    let a = if abs(n.x) < 0.9 { Vec3::x() } else { Vec3::y() };
    let b1 = a - n * n.dot(&a);
    let b1 = b1 / norm3(&b1);
    let b2 = n.cross(&b1);
    (b1, b2)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// The Cholesky solve and the selected variances against the LU inverse, on seeded random
    /// normal equations as badly scaled as the corner fit's (columns from 1e-3 to 1e3), and a
    /// matrix that is not positive definite refused.
    #[test]
    fn spd_solve_diag_matches_the_inverse() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0xAC5D_0011);
        for _ in 0..200 {
            let scale = SVector::<f64, 11>::from_fn(|_, _| 10f64.powf(rng.random_range(-3.0..3.0)));
            let j = SMatrix::<f64, 40, 11>::from_fn(|_, c| rng.random_range(-1.0..1.0) * scale[c]);
            let a = j.transpose() * j;
            let b = SVector::<f64, 11>::from_fn(|_, _| rng.random_range(-1.0..1.0));
            let inv = a.try_inverse().unwrap();
            let (x, d) = spd_solve_diag(a, &b, [0, 1, 2, 3, 6, 10]).unwrap();
            let x_ref = inv * b;
            for k in 0..11 {
                assert!(
                    (x[k] - x_ref[k]).abs() <= 1e-8 * x_ref.amax(),
                    "x[{k}] {} vs {}",
                    x[k],
                    x_ref[k]
                );
            }
            for (v, k) in d.iter().zip([0, 1, 2, 3, 6, 10]) {
                assert!(
                    (v - inv[(k, k)]).abs() <= 1e-8 * inv[(k, k)],
                    "({k}, {k}): {v} vs {}",
                    inv[(k, k)]
                );
            }
        }
        let mut a = SMatrix::<f64, 3, 3>::identity();
        a[(2, 2)] = -1.0;
        assert!(spd_solve_diag(a, &SVector::zeros(), [0]).is_none());
        assert!(spd_solve_diag(SMatrix::<f64, 3, 3>::identity(), &SVector::zeros(), [3]).is_none());
    }
}
