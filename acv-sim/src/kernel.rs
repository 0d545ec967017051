//! The pixel response: a Gaussian PSF convolved with the unit pixel box, its antiderivatives in
//! closed form, and Gauss–Legendre rules.
//!
//! With `Φ` the standard normal distribution function and `σ` the PSF width, the 1-D response
//! of a pixel centred at 0 is
//!
//! ```text
//! a(s) = Φ((s + ½)/σ) − Φ((s − ½)/σ)                     (∫ a = 1)
//! A(s) = ∫_{-∞}^{s} a = G(s + ½) − G(s − ½),   G(z) = z Φ(z/σ) + σ φ(z/σ)
//! B(s) = ∫_{-∞}^{s} t a(t) dt = [Q(s+½) − ½ G(s+½)] − [Q(s−½) + ½ G(s−½)],
//!        Q(z) = ½ (z² − σ²) Φ(z/σ) + ½ σ z φ(z/σ)
//! ```
//!
//! and the 2-D pixel response is the product `K(x, y) = a(x) a(y)` (both the Gaussian and the box
//! are separable). `σ = 0` is the pure box (`a` the indicator of `|s| < ½`).

use acv_core::math::FRAC_1_SQRT_2PI;
use libm::{erfc, exp};

/// How many PSF standard deviations the kernel support extends beyond the pixel edge. The
/// neglected tail mass per side is `1 − Φ(6.5) = 4·10⁻¹¹`.
pub const TAIL_SIGMAS: f64 = 6.5;

const INV_SQRT_2: f64 = core::f64::consts::FRAC_1_SQRT_2;

/// Standard normal distribution function, accurate in both tails.
#[inline]
pub fn phi_cdf(z: f64) -> f64 {
    0.5 * erfc(-z * INV_SQRT_2)
}

/// Standard normal density.
#[inline]
pub fn phi_pdf(z: f64) -> f64 {
    FRAC_1_SQRT_2PI * exp(-0.5 * z * z)
}

/// The separable pixel response of a Gaussian PSF of width `sigma` px integrated over a unit
/// pixel.
#[derive(Clone, Debug)]
pub struct PixelKernel {
    sigma: f64,
    radius: f64,
    /// Cubic Hermite tables of `a`, `A`, `B` (for `sigma >= TABLE_MIN_SIGMA`).
    tables: Option<[Table; 3]>,
    /// Sorted offsets (relative to the pixel centre) at which edge integrals are split into
    /// Gauss–Legendre panels, in both `x` and `y`.
    levels: Vec<f64>,
}

impl PixelKernel {
    /// Kernel for PSF width `sigma` px (`0` = no blur, box only). The panel spacing inside the
    /// transition zones is `panel_sigmas · sigma`.
    pub fn new(sigma: f64, panel_sigmas: f64) -> Self {
        let sigma = if sigma > 0.0 { sigma } else { 0.0 };
        let radius = 0.5 + TAIL_SIGMAS * sigma;
        let mut levels = Vec::new();
        if sigma == 0.0 {
            levels.extend_from_slice(&[-0.5, 0.5]);
        } else {
            // Zones where a or A is not polynomial: |s ± ½| < TAIL_SIGMAS·σ; merged if they meet.
            let w = TAIL_SIGMAS * sigma;
            let zones: Vec<(f64, f64)> = if w >= 0.5 {
                vec![(-radius, radius)]
            } else {
                vec![(-0.5 - w, -0.5 + w), (0.5 - w, 0.5 + w)]
            };
            let h = panel_sigmas * sigma;
            for (z0, z1) in zones {
                let n = ((z1 - z0) / h).ceil().max(1.0) as usize;
                for k in 0..=n {
                    levels.push(z0 + (z1 - z0) * k as f64 / n as f64);
                }
            }
            levels.push(-0.5);
            levels.push(0.5);
            levels.sort_by(f64::total_cmp);
            levels.dedup();
        }
        let mut k = PixelKernel {
            sigma,
            radius,
            levels,
            tables: None,
        };
        if sigma >= TABLE_MIN_SIGMA {
            let n = ((2.0 * radius) / (sigma / TABLE_PER_SIGMA)).ceil() as usize + 1;
            let xs: Vec<f64> = (0..n)
                .map(|i| -radius + 2.0 * radius * i as f64 / (n - 1) as f64)
                .collect();
            let da = |s: f64| (phi_pdf((s + 0.5) / sigma) - phi_pdf((s - 0.5) / sigma)) / sigma;
            let ta = Table::new(&xs, |s| k.a(s), da, 0.0, 0.0);
            let tba = Table::new(&xs, |s| k.big_a(s), |s| k.a(s), 0.0, 1.0);
            let tbb = Table::new(&xs, |s| k.big_b(s), |s| s * k.a(s), 0.0, 0.0);
            k.tables = Some([ta, tba, tbb]);
        }
        k
    }

    /// `a(s)`, from the table when there is one (error below 1e-8).
    #[inline]
    pub fn a_fast(&self, s: f64) -> f64 {
        match &self.tables {
            Some(t) => t[0].eval(s),
            None => self.a(s),
        }
    }

    /// `A(s)`, from the table when there is one.
    #[inline]
    pub fn big_a_fast(&self, s: f64) -> f64 {
        match &self.tables {
            Some(t) => t[1].eval(s),
            None => self.big_a(s),
        }
    }

    /// `B(s)`, from the table when there is one.
    #[inline]
    pub fn big_b_fast(&self, s: f64) -> f64 {
        match &self.tables {
            Some(t) => t[2].eval(s),
            None => self.big_b(s),
        }
    }

    /// PSF width, px.
    pub fn sigma(&self) -> f64 {
        self.sigma
    }

    /// Half-width of the support: `K(x, y)` is taken as zero for `|x| > radius` or `|y| > radius`.
    pub fn radius(&self) -> f64 {
        self.radius
    }

    /// Panel break levels (relative to the pixel centre).
    pub fn levels(&self) -> &[f64] {
        &self.levels
    }

    /// The 1-D response `a(s)`.
    #[inline]
    pub fn a(&self, s: f64) -> f64 {
        if self.sigma == 0.0 {
            if s.abs() < 0.5 {
                1.0
            } else if s.abs() == 0.5 {
                0.5
            } else {
                0.0
            }
        } else {
            if s.abs() > self.radius {
                return 0.0;
            }
            let is = 1.0 / self.sigma;
            // Φ(p) − Φ(m) = ½ [erfc(−p/√2) − erfc(−m/√2)]; for s > 0 use the mirror form to keep
            // the difference of two small numbers.
            if s > 0.0 {
                0.5 * (erfc((s - 0.5) * is * INV_SQRT_2) - erfc((s + 0.5) * is * INV_SQRT_2))
            } else {
                0.5 * (erfc(-(s + 0.5) * is * INV_SQRT_2) - erfc(-(s - 0.5) * is * INV_SQRT_2))
            }
        }
    }

    #[inline]
    fn g(&self, z: f64) -> f64 {
        let u = z / self.sigma;
        z * phi_cdf(u) + self.sigma * phi_pdf(u)
    }

    #[inline]
    fn q(&self, z: f64) -> f64 {
        let u = z / self.sigma;
        0.5 * (z * z - self.sigma * self.sigma) * phi_cdf(u) + 0.5 * self.sigma * z * phi_pdf(u)
    }

    /// The antiderivative `A(s) = ∫_{-∞}^{s} a`, in `[0, 1]`.
    #[inline]
    pub fn big_a(&self, s: f64) -> f64 {
        if s <= -self.radius {
            return 0.0;
        }
        if s >= self.radius {
            return 1.0;
        }
        if self.sigma == 0.0 {
            return s + 0.5;
        }
        if s > 0.0 {
            // 1 − A(s) = A(−s) by symmetry; compute the small side.
            1.0 - (self.g(-s + 0.5) - self.g(-s - 0.5))
        } else {
            self.g(s + 0.5) - self.g(s - 0.5)
        }
    }

    /// The first moment `B(s) = ∫_{-∞}^{s} t a(t) dt` (zero at both ends).
    #[inline]
    pub fn big_b(&self, s: f64) -> f64 {
        if s.abs() >= self.radius {
            return 0.0;
        }
        if self.sigma == 0.0 {
            let m = s.min(0.5);
            return 0.5 * (m * m - 0.25);
        }
        // B is even: B(s) = B(−s).
        let s = -s.abs();
        (self.q(s + 0.5) - 0.5 * self.g(s + 0.5)) - (self.q(s - 0.5) + 0.5 * self.g(s - 0.5))
    }
}

/// Smallest PSF sigma (px) for which the kernel functions are tabulated.
pub const TABLE_MIN_SIGMA: f64 = 0.05;
/// Table points per PSF sigma. Cubic Hermite error `h⁴ max|f''''| / 384` is below 1e-8 for
/// all three functions at `h = σ/32`.
const TABLE_PER_SIGMA: f64 = 32.0;

/// A cubic Hermite table of a function on `[x0, x1]` with its exact derivative, constant
/// outside.
#[derive(Clone, Debug)]
pub struct Table {
    lo: f64,
    h: f64,
    inv_h: f64,
    f: Vec<f64>,
    d: Vec<f64>,
    left: f64,
    right: f64,
}

impl Table {
    fn new(xs: &[f64], f: impl Fn(f64) -> f64, d: impl Fn(f64) -> f64, left: f64, right: f64) -> Self {
        let h = xs[1] - xs[0];
        Table {
            lo: xs[0],
            h,
            inv_h: 1.0 / h,
            f: xs.iter().map(|&x| f(x)).collect(),
            d: xs.iter().map(|&x| d(x)).collect(),
            left,
            right,
        }
    }

    /// Interpolated value at `s`.
    #[inline]
    pub fn eval(&self, s: f64) -> f64 {
        let x = (s - self.lo) * self.inv_h;
        if !(x >= 0.0) {
            return self.left;
        }
        let i = x as usize;
        if i + 1 >= self.f.len() {
            return self.right;
        }
        let t = x - i as f64;
        let (f0, f1) = (self.f[i], self.f[i + 1]);
        let (d0, d1) = (self.d[i] * self.h, self.d[i + 1] * self.h);
        let t2 = t * t;
        let t3 = t2 * t;
        f0 * (2.0 * t3 - 3.0 * t2 + 1.0) + d0 * (t3 - 2.0 * t2 + t) + f1 * (3.0 * t2 - 2.0 * t3) + d1 * (t3 - t2)
    }
}

/// Nodes and weights of the `n`-point Gauss–Legendre rule on `[-1, 1]` (Newton on the Legendre
/// recurrence, accurate to a few ulp).
pub fn gauss_legendre(n: usize) -> (Vec<f64>, Vec<f64>) {
    let mut x = vec![0.0; n];
    let mut w = vec![0.0; n];
    for i in 0..n.div_ceil(2) {
        let mut z = libm::cos(core::f64::consts::PI * (i as f64 + 0.75) / (n as f64 + 0.5));
        let mut dp = 1.0;
        for _ in 0..100 {
            let (mut p0, mut p1) = (1.0, z);
            for k in 2..=n {
                let p2 = ((2 * k - 1) as f64 * z * p1 - (k - 1) as f64 * p0) / k as f64;
                p0 = p1;
                p1 = p2;
            }
            let pn = if n == 0 { 1.0 } else { p1 };
            let pn1 = if n == 1 { 1.0 } else { p0 };
            dp = n as f64 * (z * pn - pn1) / (z * z - 1.0);
            let dz = pn / dp;
            z -= dz;
            if dz.abs() < 1e-16 {
                break;
            }
        }
        x[i] = -z;
        x[n - 1 - i] = z;
        let wi = 2.0 / ((1.0 - z * z) * dp * dp);
        w[i] = wi;
        w[n - 1 - i] = wi;
    }
    (x, w)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn integrate(f: impl Fn(f64) -> f64, a: f64, b: f64, n: usize) -> f64 {
        let (x, w) = gauss_legendre(16);
        let h = (b - a) / n as f64;
        let mut s = 0.0;
        for k in 0..n {
            let c = a + (k as f64 + 0.5) * h;
            for i in 0..16 {
                s += w[i] * f(c + 0.5 * h * x[i]);
            }
        }
        s * 0.5 * h
    }

    #[test]
    fn gauss_legendre_integrates_polynomials() {
        for n in 1..12 {
            let (x, w) = gauss_legendre(n);
            for deg in 0..2 * n {
                let s: f64 = x.iter().zip(&w).map(|(x, w)| w * x.powi(deg as i32)).sum();
                let exact = if deg % 2 == 1 { 0.0 } else { 2.0 / (deg as f64 + 1.0) };
                assert!((s - exact).abs() < 1e-14, "n {n} deg {deg}: {s} vs {exact}");
            }
        }
    }

    #[test]
    fn antiderivatives_match_quadrature() {
        for &sigma in &[0.0, 0.05, 0.3, 1.0, 2.5] {
            let k = PixelKernel::new(sigma, 1.0);
            let r = k.radius();
            for i in 0..=40 {
                let s = -r + 2.0 * r * i as f64 / 40.0;
                // Integrate from -r with breaks at ±½ for the box case.
                let f_a = |t: f64| k.a(t);
                let f_b = |t: f64| t * k.a(t);
                let mut ia = 0.0;
                let mut ib = 0.0;
                let mut pts = vec![-r, s];
                for b in [-0.5, 0.5] {
                    if b > -r && b < s {
                        pts.push(b);
                    }
                }
                pts.sort_by(f64::total_cmp);
                for w in pts.windows(2) {
                    ia += integrate(f_a, w[0], w[1], 64);
                    ib += integrate(f_b, w[0], w[1], 64);
                }
                assert!(
                    (k.big_a(s) - ia).abs() < 1e-10,
                    "sigma {sigma} s {s}: A {} vs {ia}",
                    k.big_a(s)
                );
                assert!(
                    (k.big_b(s) - ib).abs() < 1e-9,
                    "sigma {sigma} s {s}: B {} vs {ib}",
                    k.big_b(s)
                );
            }
            assert!((k.big_a(r) - 1.0).abs() < 1e-10);
            for i in 0..=4000 {
                let s = -1.1 * r + 2.2 * r * i as f64 / 4000.0;
                assert!((k.a_fast(s) - k.a(s)).abs() < 1e-8, "a table sigma {sigma} s {s}");
                assert!(
                    (k.big_a_fast(s) - k.big_a(s)).abs() < 1e-8,
                    "A table sigma {sigma} s {s}"
                );
                assert!(
                    (k.big_b_fast(s) - k.big_b(s)).abs() < 1e-8,
                    "B table sigma {sigma} s {s}"
                );
            }
        }
    }
}
