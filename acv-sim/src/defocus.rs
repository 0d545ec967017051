//! Defocus (the geometric circle of confusion): a uniform disc PSF, alone or convolved with a
//! Gaussian, for the board and the spot frames.
//!
//! The disc enters the pixel response as one more convolution factor,
//! `K = disc ⊗ Gaussian ⊗ box`, so a pixel value is the disc average of the box (⊗ Gaussian)
//! pixel value `I_K` evaluated at shifted pixel centres:
//!
//! ```text
//! I(p) = (1/πR²) ∫_{|d| ≤ R} I_K(p + d) dd
//! ```
//!
//! - **Board**: `I_K` at any point is what the exact renderer computes (Green's theorem along the
//!   projected edges), so the disc integral is evaluated on a grid of `n × n` sub-pixel offsets
//!   `d = (i/n, j/n)`, each weighted by the **exact** area of the disc inside its cell
//!   `[i/n ± 1/2n] × [j/n ± 1/2n]` ([`disc_cell_area`], closed form). All pixels share one offset
//!   table, so the frame is `n²` exact renders on shifted pixel grids combined by a fixed
//!   kernel ([`pillbox_taps`]). The only approximation is the midpoint rule inside each cell; its
//!   size is measured against independent references in `acv-sim/tests/defocus.rs`.
//! - **Gaussian spot**: the disc integral is done in closed form along one axis and by
//!   Gauss–Legendre along the other ([`defocused_gaussian_pixel`]), which converges to machine
//!   precision (the integrand is smooth after the substitution `ξ = R sin θ`).

use crate::kernel::{PixelKernel, gauss_legendre};

/// `∫_0^x √(R² − t²) dt` for `|x| ≤ R`.
fn half_disc_antiderivative(x: f64, r: f64) -> f64 {
    let x = x.clamp(-r, r);
    0.5 * (x * (r * r - x * x).max(0.0).sqrt() + r * r * (x / r).clamp(-1.0, 1.0).asin())
}

/// Exact area of the disc of radius `r` centred at the origin inside the rectangle
/// `[x0, x1] × [y0, y1]`.
pub fn disc_cell_area(r: f64, x0: f64, x1: f64, y0: f64, y1: f64) -> f64 {
    let (xa, xb) = (x0.max(-r), x1.min(r));
    if !(xb > xa) || !(y1 > y0) {
        return 0.0;
    }
    // Breakpoints where the circle crosses the levels y0 and y1.
    let mut pts = vec![xa, xb];
    for y in [y0, y1] {
        if y.abs() < r {
            let x = (r * r - y * y).sqrt();
            for c in [-x, x] {
                if c > xa && c < xb {
                    pts.push(c);
                }
            }
        }
    }
    pts.sort_by(f64::total_cmp);
    let f = |x: f64| half_disc_antiderivative(x, r);
    let mut area = 0.0;
    for w in pts.windows(2) {
        let (a, b) = (w[0], w[1]);
        if !(b > a) {
            continue;
        }
        let m = 0.5 * (a + b);
        let s = (r * r - m * m).max(0.0).sqrt();
        let upper_is_circle = s < y1;
        let lower_is_circle = -s > y0;
        let upper = if upper_is_circle { s } else { y1 };
        let lower = if lower_is_circle { -s } else { y0 };
        if upper <= lower {
            continue;
        }
        let circle = f(b) - f(a);
        area += if upper_is_circle { circle } else { y1 * (b - a) };
        area -= if lower_is_circle { -circle } else { y0 * (b - a) };
    }
    area
}

/// The disc of radius `r` px on the sub-pixel grid of `n` offsets per pixel: every cell
/// `(i, j)` (offset `(i/n, j/n)` px) that the disc overlaps, with the fraction of the disc's
/// area inside it (the fractions sum to 1).
pub fn pillbox_taps(r: f64, n: u32) -> Vec<(i64, i64, f64)> {
    let nf = n as f64;
    let h = 0.5 / nf;
    let k = (r * nf + 1.0).ceil() as i64;
    let mut taps = Vec::new();
    let mut sum = 0.0;
    for j in -k..=k {
        for i in -k..=k {
            let (cx, cy) = (i as f64 / nf, j as f64 / nf);
            let a = disc_cell_area(r, cx - h, cx + h, cy - h, cy + h);
            if a > 0.0 {
                taps.push((i, j, a));
                sum += a;
            }
        }
    }
    for t in taps.iter_mut() {
        t.2 /= sum;
    }
    taps
}

/// Fraction of the light of a spot centred at the origin — a disc of radius `r` px convolved with
/// a Gaussian of `sigma` px — that falls on the pixel centred at `(x, y)`:
///
/// ```text
/// (1/πR²) ∫_{−R}^{R} a(x − ξ) [A(y + s(ξ)) − A(y − s(ξ))] dξ,    s(ξ) = √(R² − ξ²)
/// ```
///
/// with `a`, `A` the 1-D Gaussian ⊗ box response and its antiderivative in closed form
/// ([`PixelKernel`]); the `ξ` integral by `gl` Gauss–Legendre points on panels in
/// `θ = asin(ξ/R)` no wider than `σ / (2R)` (where `a` changes on the scale `σ`).
pub fn defocused_gaussian_pixel(kern: &PixelKernel, r: f64, x: f64, y: f64, gl: &(Vec<f64>, Vec<f64>)) -> f64 {
    let sigma = kern.sigma().max(1e-3);
    let half_pi = core::f64::consts::FRAC_PI_2;
    let panels = ((std::f64::consts::PI * r / (0.5 * sigma)).ceil() as usize).clamp(4, 20_000);
    let dt = 2.0 * half_pi / panels as f64;
    let reach = kern.radius();
    let mut s = 0.0;
    for p in 0..panels {
        let (t0, t1) = (-half_pi + p as f64 * dt, -half_pi + (p + 1) as f64 * dt);
        // Skip panels whose ξ range is outside the support of a(x − ξ).
        let (xa, xb) = (r * t0.sin(), r * t1.sin());
        if x - xb > reach || xa - x > reach {
            continue;
        }
        let (c, hw) = (0.5 * (t0 + t1), 0.5 * (t1 - t0));
        for (z, w) in gl.0.iter().zip(&gl.1) {
            let t = c + hw * z;
            let (st, ct) = t.sin_cos();
            let xi = r * st;
            let sy = r * ct;
            let ax = kern.a(x - xi);
            if ax == 0.0 {
                continue;
            }
            s += w * hw * r * ct * ax * (kern.big_a(y + sy) - kern.big_a(y - sy));
        }
    }
    s / (std::f64::consts::PI * r * r)
}

/// Gauss–Legendre rule used by [`defocused_gaussian_pixel`] (16 points per panel).
pub fn spot_rule() -> (Vec<f64>, Vec<f64>) {
    gauss_legendre(16)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cell_areas_are_exact() {
        let r = 1.7;
        // Whole disc, quadrants, a cell fully inside, one outside.
        let pi = std::f64::consts::PI;
        assert!((disc_cell_area(r, -9.0, 9.0, -9.0, 9.0) - pi * r * r).abs() < 1e-13);
        assert!((disc_cell_area(r, 0.0, 9.0, 0.0, 9.0) - 0.25 * pi * r * r).abs() < 1e-13);
        assert!((disc_cell_area(r, -0.1, 0.2, 0.3, 0.5) - 0.3 * 0.2).abs() < 1e-15);
        assert_eq!(disc_cell_area(r, 1.3, 2.0, 1.3, 2.0), 0.0);
        // A half-plane cut: the circular segment y > 1, area R² acos(d/R) − d √(R² − d²).
        let d: f64 = 1.0;
        let seg = r * r * (d / r).acos() - d * (r * r - d * d).sqrt();
        assert!((disc_cell_area(r, -9.0, 9.0, d, 9.0) - seg).abs() < 1e-13);
        // Taps sum to one and are symmetric.
        let taps = pillbox_taps(r, 8);
        let s: f64 = taps.iter().map(|t| t.2).sum();
        assert!((s - 1.0).abs() < 1e-14);
        let m: f64 = taps.iter().map(|t| t.2 * t.0 as f64).sum();
        assert!(m.abs() < 1e-15);
    }
}
