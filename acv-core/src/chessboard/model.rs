//! The X-junction intensity model of a chessboard corner and the pixel window a fit of it uses:
//! shared by the exact `f64` fit and bound in `refine` and the `f32` SIMD pixel loop in `fastfit`
//! (each of which depends on this module, not on the other's).
//!
//! ```text
//! μ(p) = m + g · (p − p₀) + a · E(d₁ / s) · E(d₂ / s),   E(z) = erf(z / √2),
//! d_k = n_k · (p − c),  n_k = (−sin θ_k, cos θ_k)
//! ```

use nalgebra::SVector;

use crate::math::{SQRT_2_OVER_PI, cos, sin};

/// Parameters of the X-junction model.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CornerModel {
    /// Corner x, px.
    pub cx: f64,
    /// Corner y, px.
    pub cy: f64,
    /// Direction of the first edge, rad.
    pub theta1: f64,
    /// Direction of the second edge, rad.
    pub theta2: f64,
    /// Edge blur (standard deviation of the equivalent Gaussian), px.
    pub s: f64,
    /// Mean grey level at the window centre.
    pub m: f64,
    /// Half contrast (sign: positive when the quadrant `d₁ > 0, d₂ > 0` is bright).
    pub a: f64,
    /// Illumination gradient along x, grey levels per px.
    pub gx: f64,
    /// Illumination gradient along y.
    pub gy: f64,
}

/// `E(z) = erf(z/√2)` and its derivative `E'(z) = √(2/π) e^{-z²/2}`, both exact (`libm`): the
/// Jacobian must be the derivative of the very function whose residuals are minimised, or the
/// solver cannot settle on real images whose residuals are not small.
#[inline]
fn e_and_de(z: f64) -> (f64, f64) {
    (
        libm::erf(z * core::f64::consts::FRAC_1_SQRT_2),
        SQRT_2_OVER_PI * libm::exp(-0.5 * z * z),
    )
}

#[inline]
fn e(z: f64) -> f64 {
    libm::erf(z * core::f64::consts::FRAC_1_SQRT_2)
}

impl CornerModel {
    /// Model value and gradient with respect to the nine parameters at pixel `(x, y)`, for a
    /// window centred at `(x0, y0)`.
    #[inline]
    pub fn eval(&self, x: f64, y: f64, x0: f64, y0: f64) -> (f64, SVector<f64, 9>) {
        self.prepare().eval(x, y, x0, y0)
    }

    /// The model with its trigonometry evaluated once (for loops over pixels).
    pub fn prepare(&self) -> Prepared {
        Prepared {
            m: *self,
            s1: sin(self.theta1),
            c1: cos(self.theta1),
            s2: sin(self.theta2),
            c2: cos(self.theta2),
            inv_s: 1.0 / self.s,
        }
    }

    /// The parameters as the fit's state vector, in the field order.
    pub(crate) fn to_vec(self) -> SVector<f64, 9> {
        SVector::<f64, 9>::from_column_slice(&[
            self.cx,
            self.cy,
            self.theta1,
            self.theta2,
            self.s,
            self.m,
            self.a,
            self.gx,
            self.gy,
        ])
    }

    /// The model of a fit's state vector (inverse of [`CornerModel::to_vec`]).
    pub(crate) fn from_vec(v: &SVector<f64, 9>) -> Self {
        CornerModel {
            cx: v[0],
            cy: v[1],
            theta1: v[2],
            theta2: v[3],
            s: v[4],
            m: v[5],
            a: v[6],
            gx: v[7],
            gy: v[8],
        }
    }
}

/// A [`CornerModel`] with `sin`, `cos` and `1/s` computed once.
#[derive(Clone, Copy, Debug)]
pub struct Prepared {
    m: CornerModel,
    s1: f64,
    c1: f64,
    s2: f64,
    c2: f64,
    inv_s: f64,
}

impl Prepared {
    /// Signed distances of a pixel to the two edges.
    #[inline]
    pub fn distances(&self, x: f64, y: f64) -> (f64, f64) {
        let (px, py) = (x - self.m.cx, y - self.m.cy);
        (-self.s1 * px + self.c1 * py, -self.s2 * px + self.c2 * py)
    }

    /// Model value only.
    #[inline]
    pub fn value(&self, x: f64, y: f64, x0: f64, y0: f64) -> f64 {
        let (d1, d2) = self.distances(x, y);
        let m = &self.m;
        m.m + m.gx * (x - x0) + m.gy * (y - y0) + m.a * e(d1 * self.inv_s) * e(d2 * self.inv_s)
    }

    /// Model value and gradient (see [`CornerModel::eval`]).
    #[inline]
    pub fn eval(&self, x: f64, y: f64, x0: f64, y0: f64) -> (f64, SVector<f64, 9>) {
        let (s1, c1, s2, c2, inv_s) = (self.s1, self.c1, self.s2, self.c2, self.inv_s);
        let m = &self.m;
        let (px, py) = (x - m.cx, y - m.cy);
        let d1 = -s1 * px + c1 * py;
        let d2 = -s2 * px + c2 * py;
        let (z1, z2) = (d1 * inv_s, d2 * inv_s);
        let ((e1, g1), (e2, g2)) = (e_and_de(z1), e_and_de(z2));
        let v = m.m + m.gx * (x - x0) + m.gy * (y - y0) + m.a * e1 * e2;
        let a1 = m.a * g1 * e2 * inv_s; // ∂μ/∂d₁
        let a2 = m.a * e1 * g2 * inv_s; // ∂μ/∂d₂
        let mut j = SVector::<f64, 9>::zeros();
        // ∂d_k/∂c = -n_k = (s_k, -c_k)
        j[0] = a1 * s1 + a2 * s2;
        j[1] = -a1 * c1 - a2 * c2;
        // ∂d_k/∂θ_k = -(c_k px + s_k py)
        j[2] = -a1 * (c1 * px + s1 * py);
        j[3] = -a2 * (c2 * px + s2 * py);
        j[4] = -(a1 * z1 + a2 * z2);
        j[5] = 1.0;
        j[6] = e1 * e2;
        j[7] = x - x0;
        j[8] = y - y0;
        (v, j)
    }
}

/// The pixels a fit uses: a square window and the band around the edges of a reference model.
#[derive(Clone, Copy, Debug)]
pub struct Window {
    /// Centre x (integer pixel).
    pub x0: i64,
    /// Centre y (integer pixel).
    pub y0: i64,
    /// Half-width, px.
    pub half: i64,
    /// Band half-width around each edge, px.
    pub band: f64,
    /// The model whose edges define the band.
    pub reference: CornerModel,
    /// Pixels left out: a disc of the window where the print is hidden or outshone (a mirror,
    /// a highlight, dust), found from the residuals of a fit that did not match (see
    /// `refine::masked_refit`). `None` for an ordinary corner.
    pub exclude: Option<Disc>,
}

/// A disc of pixels, in the window's (view) coordinates: a pixel is inside when its centre is
/// within `r` of `(cx, cy)`.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Disc {
    /// Centre x, px.
    pub cx: f64,
    /// Centre y, px.
    pub cy: f64,
    /// Radius, px.
    pub r: f64,
}
