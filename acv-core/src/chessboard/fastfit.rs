//! The corner fit's pixel loop: the X-junction model, its Jacobian and the normal equations of one
//! evaluation, in `f32` lanes that the compiler turns into SIMD.
//!
//! [`model`](super::model) defines the model, `μ = m + g·p + a E(d₁/s) E(d₂/s)`, and computes
//! it exactly in `f64` for the Cramér–Rao bound. The fit evaluates it about ten thousand times per
//! corner, where `f64` and `libm`'s `erf` and `exp` cost hundreds of instructions a pixel (counted
//! with `tools/profile/detect_profile.rs` under callgrind; the numbers are in
//! `docs/notes/chessboard-speed.md`). Here:
//!
//! - **Runs**: the pixels a fit uses (a square window, and in it the band around either edge) are
//!   found once per window as at most two runs of consecutive pixels per row ([`Runs`]), so the
//!   inner loop never tests a pixel and reads the frame's rows as slices.
//! - **Lanes**: each run is processed [`LANES`] pixels at a time in fixed-size `f32` arrays
//!   (four: one SSE2 register on any x86-64, NEON on AArch64; plain scalar code on a
//!   Cortex-M4F), the last chunk of a run padded with zero-weight pixels. The lane count fixes
//!   the order of the sums, so every target gives the same corners bit for bit. The
//!   `wide-lanes` feature makes it eight, one AVX register when built for AVX2
//!   (`-C target-cpu=x86-64-v3`): the whole-frame detector about 15 % faster there, the
//!   tracked one not (docs/benchmarks.md), but other sums, so corners that differ at the `f32` rounding, and on
//!   a few degenerate corners of real photographs (whose fit converges on a knife's edge, with
//!   sigmas of 0.1 px and more) by up to their sigma; the tests' ratchets are the default's.
//! - **Edge profile** `E(z) = erf(z/√2)`: the rational approximation of Abramowitz & Stegun
//!   7.1.26 (absolute error below 1.5e-7, ~1.3 `f32` ulps at 1), which needs `exp(−z²/2)` —
//!   the very exponential that the derivative `E'(z) = √(2/π) exp(−z²/2)` needs, so one
//!   exponential serves both. `exp` is Cody–Waite range reduction and a degree-7 polynomial
//!   (relative error ~1e-7), exponent assembled from bits. `E` is odd and `E'` even by
//!   construction, so the model keeps its point symmetry about the corner, which is what makes
//!   the fit free of pixel-locking bias.
//! - **Sums**: the columns of the Jacobian that are constant or linear (`1`, `x`, `y`) are not
//!   multiplied out more than needed, and the 53 lane sums are folded into the `f64` normal
//!   equations once per evaluation. The cost `Σ r²` is moved into `f64` after every run, so that
//!   its rounding (the solver compares costs) stays near 1e-7 relative.
//!
//! The differences to the exact `f64` model are far below anything a fit can resolve (the
//! model's values differ by ~2e-7 of the contrast); a unit test compares the normal equations
//! with the exact ones, and the corner accuracy tests (noise-free error, efficiency against the
//! Cramér–Rao bound of the exact model) run on this path.

use nalgebra::{SMatrix, SVector};

use super::candidates::Small;
use super::model::{CornerModel, Window};
use crate::image::{ImageView, Pixel};

/// Rows of grey values the fit reads: a frame view (`u8`, `u16`) or the detector's box-averaged
/// working image (`f32`, where the first of the two fit passes runs on large frames).
pub trait Source {
    /// Stored sample type.
    type T: Copy;
    /// Row `y` (`width` samples, or empty outside).
    fn row(&self, y: usize) -> &[Self::T];
    /// Width, px.
    fn width(&self) -> usize;
    /// Height, px.
    fn height(&self) -> usize;
    /// Position of the source's pixel (0, 0) in the coordinates the model uses.
    fn origin(&self) -> (usize, usize);
    /// A sample as `f32`.
    fn value(v: Self::T) -> f32;
}

impl<P: Pixel> Source for ImageView<'_, P> {
    type T = P;
    #[inline]
    fn row(&self, y: usize) -> &[P] {
        ImageView::row(self, y)
    }
    #[inline]
    fn width(&self) -> usize {
        ImageView::width(self)
    }
    #[inline]
    fn height(&self) -> usize {
        ImageView::height(self)
    }
    #[inline]
    fn origin(&self) -> (usize, usize) {
        ImageView::origin(self)
    }
    #[inline(always)]
    fn value(v: P) -> f32 {
        v.to_u32() as f32
    }
}

/// The working image in its own pixel coordinates (origin 0).
impl Source for Small<'_> {
    type T = f32;
    #[inline]
    fn row(&self, y: usize) -> &[f32] {
        if y >= self.height {
            return &[];
        }
        self.data.get(y * self.width..(y + 1) * self.width).unwrap_or(&[])
    }
    #[inline]
    fn width(&self) -> usize {
        self.width
    }
    #[inline]
    fn height(&self) -> usize {
        self.height
    }
    #[inline]
    fn origin(&self) -> (usize, usize) {
        (0, 0)
    }
    #[inline(always)]
    fn value(v: f32) -> f32 {
        v
    }
}
use crate::math::{cos, sin, sqrt};

/// Pixels per chunk of the inner loop: four `f32` lanes (an SSE or NEON register), eight with
/// the `wide-lanes` feature (an AVX register; see the module documentation).
#[cfg(not(feature = "wide-lanes"))]
pub const LANES: usize = 4;
/// Pixels per chunk of the inner loop (see the module documentation).
#[cfg(feature = "wide-lanes")]
pub const LANES: usize = 8;

/// Largest window side the fit allows (`2 · 40 + 1` px, see `refine::window_half_width`).
const MAX_SIDE: usize = 81;

/// Most runs a window can have: two per row, three where an excluded disc cuts one of them.
pub const MAX_RUNS: usize = 3 * MAX_SIDE;

/// A run of consecutive pixels in one row of the view: `n` pixels from `(x, y)`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Run {
    /// Row, view px.
    pub y: u32,
    /// First pixel, view px.
    pub x: u32,
    /// Number of pixels.
    pub n: u32,
}

/// The pixels of a fit window as runs, in row order.
#[derive(Clone, Copy, Debug)]
pub struct Runs {
    runs: [Run; MAX_RUNS],
    len: usize,
    pixels: usize,
}

impl Runs {
    /// The pixels of `win` in `img`: the square window cut to the frame, and in it every pixel
    /// within `win.band` of either edge line of `win.reference` (`|d_k| ≤ band`), less the
    /// pixels of `win.exclude`.
    pub fn new<S: Source>(img: &S, win: &Window) -> Self {
        let mut out = Runs {
            runs: [Run::default(); MAX_RUNS],
            len: 0,
            pixels: 0,
        };
        let (w, h) = (img.width() as i64, img.height() as i64);
        let half = win.half.clamp(0, (MAX_SIDE as i64 - 1) / 2);
        let (xa, xb) = ((win.x0 - half).max(0), (win.x0 + half).min(w - 1));
        let (ya, yb) = ((win.y0 - half).max(0), (win.y0 + half).min(h - 1));
        if xa > xb || ya > yb {
            return out;
        }
        let r = &win.reference;
        let lines = [(sin(r.theta1), cos(r.theta1)), (sin(r.theta2), cos(r.theta2))];
        let b = win.band;
        for y in ya..=yb {
            let py = y as f64 - r.cy;
            // |−s (x − cx) + c py| ≤ b as an interval of x, cut to the window.
            let mut iv = [(0i64, -1i64); 2];
            for (k, &(s, c)) in lines.iter().enumerate() {
                let (lo, hi) = if crate::math::abs(s) < 1e-12 {
                    if crate::math::abs(c * py) <= b {
                        (xa as f64, xb as f64)
                    } else {
                        (1.0, 0.0)
                    }
                } else {
                    let centre = r.cx + c * py / s;
                    let hw = b / crate::math::abs(s);
                    let clamp = |x: f64| x.clamp(xa as f64 - 1.0, xb as f64 + 1.0);
                    (-floor_in(-clamp(centre - hw)), floor_in(clamp(centre + hw)))
                };
                let (lo, hi) = (lo.max(xa as f64), hi.min(xb as f64));
                if lo <= hi {
                    iv[k] = (lo as i64, hi as i64);
                }
            }
            let [a, c] = if iv[0].0 <= iv[1].0 { iv } else { [iv[1], iv[0]] };
            let (a_ok, c_ok) = (a.0 <= a.1, c.0 <= c.1);
            // The excluded disc's pixels of this row, `gap.0..=gap.1` (empty when it misses).
            let gap = win.exclude.map_or((1i64, 0i64), |d| {
                let dy = y as f64 - d.cy;
                let h2 = d.r * d.r - dy * dy;
                if !(h2 >= 0.0) {
                    return (1, 0);
                }
                let h = sqrt(h2);
                let clamp = |x: f64| x.clamp(xa as f64 - 1.0, xb as f64 + 1.0);
                (-floor_in(-clamp(d.cx - h)) as i64, floor_in(clamp(d.cx + h)) as i64)
            });
            let mut push = |lo: i64, hi: i64| {
                if gap.0 <= gap.1 && lo <= gap.1 && gap.0 <= hi {
                    // The run minus the gap: the parts before and after it.
                    for (l, h) in [(lo, gap.0 - 1), (gap.1 + 1, hi)] {
                        if l <= h
                            && let Some(slot) = out.runs.get_mut(out.len)
                        {
                            *slot = Run {
                                y: y as u32,
                                x: l as u32,
                                n: (h - l + 1) as u32,
                            };
                            out.len += 1;
                            out.pixels += (h - l + 1) as usize;
                        }
                    }
                    return;
                }
                if let Some(slot) = out.runs.get_mut(out.len) {
                    *slot = Run {
                        y: y as u32,
                        x: lo as u32,
                        n: (hi - lo + 1) as u32,
                    };
                    out.len += 1;
                    out.pixels += (hi - lo + 1) as usize;
                }
            };
            match (a_ok, c_ok) {
                (true, true) if c.0 <= a.1 + 1 => push(a.0, a.1.max(c.1)),
                (true, true) => {
                    push(a.0, a.1);
                    push(c.0, c.1);
                }
                (true, false) => push(a.0, a.1),
                (false, true) => push(c.0, c.1),
                (false, false) => {}
            }
        }
        out
    }

    /// The runs.
    pub fn as_slice(&self) -> &[Run] {
        &self.runs[..self.len]
    }

    /// Number of pixels.
    pub fn pixels(&self) -> usize {
        self.pixels
    }
}

/// `floor(x)` of a pixel coordinate (`|x|` far below 2⁵³, here clamped to the window) by
/// truncation: `libm::floor` is a call of some dozens of instructions in its generic form, and
/// the run builder rounds four interval ends per row of every window. The clamp to one pixel
/// beyond the window leaves the runs as they were: an end outside the window is cut to it.
/// NaN stays NaN.
#[inline]
fn floor_in(x: f64) -> f64 {
    if x.is_nan() {
        return x;
    }
    let t = x as i64 as f64;
    if t > x { t - 1.0 } else { t }
}

const SQRT_2_OVER_PI: f32 = crate::math::SQRT_2_OVER_PI as f32;
const FRAC_1_SQRT_2: f32 = core::f32::consts::FRAC_1_SQRT_2;

/// `exp(−w)` for `0 ≤ w ≤ 87` (callers clamp): `2^−n · exp(−f)` with `n = round(w / ln 2)`,
/// `f = w − n ln 2` in two parts (Cody–Waite), `exp(−f)` by its degree-7 Taylor polynomial
/// (`|f| ≤ ln 2 / 2`, remainder below 6e-9), `2^−n` assembled from its exponent bits.
#[inline(always)]
fn exp_neg(w: f32) -> f32 {
    const LOG2E: f32 = core::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    // Adding 1.5 · 2^23 rounds to an integer (round to nearest even) in the low mantissa bits.
    const MAGIC: f32 = 12_582_912.0;
    let y = w * LOG2E + MAGIC;
    let n = y - MAGIC;
    let ni = (y.to_bits() as i32).wrapping_sub(0x4B40_0000);
    let u = -((w - n * LN2_HI) - n * LN2_LO);
    let p = 1.0
        + u * (1.0
            + u * (0.5
                + u * (1.0 / 6.0 + u * (1.0 / 24.0 + u * (1.0 / 120.0 + u * (1.0 / 720.0 + u * (1.0 / 5040.0)))))));
    let scale = f32::from_bits((127i32.wrapping_sub(ni) as u32) << 23);
    p * scale
}

/// `(E(z), E'(z))`, `E(z) = erf(z/√2)`: Abramowitz & Stegun 7.1.26 on `|z|/√2` with the sign of
/// `z`, and `E'(z) = √(2/π) exp(−z²/2)` from the same exponential.
#[inline(always)]
fn edge(z: f32) -> (f32, f32) {
    const P: f32 = 0.327_591_1;
    const A1: f32 = 0.254_829_6;
    const A2: f32 = -0.284_496_72;
    const A3: f32 = 1.421_413_8;
    const A4: f32 = -1.453_152;
    const A5: f32 = 1.061_405_4;
    let w = (0.5 * z * z).min(87.0);
    let ex = exp_neg(w);
    let x = z.abs() * FRAC_1_SQRT_2;
    let t = 1.0 / (1.0 + P * x);
    let poly = t * (A1 + t * (A2 + t * (A3 + t * (A4 + t * A5))));
    let ea = 1.0 - poly * ex;
    // |ea| with the sign of z: odd exactly (ea rounds to ±1.2e-7 at z = 0).
    let e = f32::from_bits((ea.to_bits() & 0x7FFF_FFFF) | (z.to_bits() & 0x8000_0000));
    (e, SQRT_2_OVER_PI * ex)
}

/// `E(z)` alone.
#[inline(always)]
fn edge_value(z: f32) -> f32 {
    edge(z).0
}

/// The model in `f32`, relative to the window centre.
#[derive(Clone, Copy, Debug)]
struct Model32 {
    /// Corner relative to the window centre, px.
    cx: f32,
    cy: f32,
    s1: f32,
    c1: f32,
    s2: f32,
    c2: f32,
    inv_s: f32,
    m: f32,
    a: f32,
    gx: f32,
    gy: f32,
}

impl Model32 {
    fn new(model: &CornerModel, x0: f64, y0: f64) -> Self {
        Model32 {
            cx: (model.cx - x0) as f32,
            cy: (model.cy - y0) as f32,
            s1: sin(model.theta1) as f32,
            c1: cos(model.theta1) as f32,
            s2: sin(model.theta2) as f32,
            c2: cos(model.theta2) as f32,
            inv_s: (1.0 / model.s) as f32,
            m: model.m as f32,
            a: model.a as f32,
            gx: model.gx as f32,
            gy: model.gy as f32,
        }
    }
}

impl Model32 {
    /// `model` relative to the centre of `win` in `img` (the coordinates the kernels use).
    fn in_window<S: Source>(img: &S, win: &Window, model: &CornerModel) -> Self {
        let (ox, oy) = img.origin();
        Model32::new(model, (win.x0 + ox as i64) as f64, (win.y0 + oy as i64) as f64)
    }

    /// Edge `k` (1 or 2) as the active edge of an arm, the other saturated at `sign`.
    fn arm(&self, k: usize, sign: f32) -> Arm {
        let (s, c) = if k == 1 { (self.s1, self.c1) } else { (self.s2, self.c2) };
        Arm { s, c, sign }
    }
}

/// Columns of one pixel's Jacobian row as summed: `∂μ/∂(cx, cy, θ₁, θ₂, s)`, `E₁E₂` (`∂μ/∂a`),
/// `x`, `y` (`∂μ/∂g`) and the residual; `∂μ/∂m = 1` is the implicit column of plain sums.
const COLS: usize = 9;
/// Lane sums: `Σ col` (9) and `Σ col_a col_b` for `a ≤ b` except `Σ r²` (44).
const NS: usize = COLS + COLS * (COLS + 1) / 2 - 1;

type Lane = [f32; LANES];

/// One chunk of `LANES` pixels of a row: `dxw` their x and `dy` the row's y relative to the
/// window centre, `obs` their grey values, `v` 1 for a pixel and 0 for padding.
#[inline(always)]
fn chunk(p: &Model32, dxw: &Lane, dy: f32, obs: &Lane, v: &Lane, r2: &mut Lane) -> [Lane; COLS] {
    let py = dy - p.cy;
    let (b1, b2) = (p.c1 * py, p.c2 * py);
    let (q1, q2) = (p.s1 * py, p.s2 * py);
    let lin = p.m + p.gy * dy;
    let mut col = [[0.0f32; LANES]; COLS];
    for k in 0..LANES {
        let px = dxw[k] - p.cx;
        let z1 = (b1 - p.s1 * px) * p.inv_s;
        let z2 = (b2 - p.s2 * px) * p.inv_s;
        let (e1, g1) = edge(z1);
        let (e2, g2) = edge(z2);
        let e = e1 * e2;
        let r = (lin + p.gx * dxw[k] + p.a * e - obs[k]) * v[k];
        let ai = p.a * p.inv_s * v[k];
        let a1 = ai * g1 * e2;
        let a2 = ai * e1 * g2;
        let t1 = p.c1 * px + q1;
        let t2 = p.c2 * px + q2;
        col[0][k] = a1 * p.s1 + a2 * p.s2;
        col[1][k] = -(a1 * p.c1 + a2 * p.c2);
        col[2][k] = -(a1 * t1);
        col[3][k] = -(a2 * t2);
        col[4][k] = -(a1 * z1 + a2 * z2);
        col[5][k] = e * v[k];
        col[6][k] = dxw[k] * v[k];
        col[7][k] = dy * v[k];
        col[8][k] = r;
        r2[k] += r * r;
    }
    col
}

/// Columns of the arm kernel: `A = ∂μ/∂d` of the active edge, `A·t` (`t` along the edge), `A·z`,
/// `E` (`∂μ/∂a`), `x`, `y` and the residual.
const ARM_COLS: usize = 7;
/// Lane sums of the arm kernel.
const ARM_NS: usize = ARM_COLS + ARM_COLS * (ARM_COLS + 1) / 2 - 1;

/// One edge of the model with the other one saturated at `sign` (`|z| > SATURATED` over the
/// run, where `E = ±1` and `E' = 0` to `f32` precision): the pixels of an arm, away from the
/// corner. Half the exponentials and 34 sums instead of 53.
#[derive(Clone, Copy)]
struct Arm {
    s: f32,
    c: f32,
    sign: f32,
}

/// `|z|` beyond which an edge is saturated in `f32`: `1 − E(6) = 2e-9` and `E'(6) = 1.2e-8`,
/// below the `f32` resolution of the values they multiply.
const SATURATED: f64 = 6.0;

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn chunk_arm(p: &Model32, arm: Arm, dxw: &Lane, dy: f32, obs: &Lane, v: &Lane, r2: &mut Lane) -> [Lane; ARM_COLS] {
    let py = dy - p.cy;
    let (b, q) = (arm.c * py, arm.s * py);
    let lin = p.m + p.gy * dy;
    let asig = p.a * arm.sign;
    let ai = asig * p.inv_s;
    let mut col = [[0.0f32; LANES]; ARM_COLS];
    for k in 0..LANES {
        let px = dxw[k] - p.cx;
        let z = (b - arm.s * px) * p.inv_s;
        let (e1, g1) = edge(z);
        let r = (lin + p.gx * dxw[k] + asig * e1 - obs[k]) * v[k];
        let aa = ai * g1 * v[k];
        let t = arm.c * px + q;
        col[0][k] = aa;
        col[1][k] = aa * t;
        col[2][k] = aa * z;
        col[3][k] = e1 * arm.sign * v[k];
        col[4][k] = dxw[k] * v[k];
        col[5][k] = dy * v[k];
        col[6][k] = r;
        r2[k] += r * r;
    }
    col
}

/// Chunks buffered per kernel before their products are summed (64 pixels).
const BLOCK_CHUNKS: usize = 64 / LANES;

/// The columns of up to [`BLOCK_CHUNKS`] chunks of one kernel and the lane sums they go into:
/// `Σ col` (K) then `Σ col_a col_b` for `a ≤ b` without `Σ r²`. Summing a block at a time lets
/// each product's accumulator stay in a register over the block instead of a load and a store
/// per chunk.
///
/// A `wide` block moves its lane sums into `f64` every [`WIDE_BLOCKS`] blocks (see [`extended`]:
/// the eleven-parameter normal equations are the worse conditioned).
struct Block<const K: usize, const NSK: usize> {
    cols: [[Lane; BLOCK_CHUNKS]; K],
    n: usize,
    sums: [Lane; NSK],
    wide: Option<[f64; NSK]>,
    blocks: usize,
}

/// Blocks a wide [`Block`] sums in `f32` lanes before it moves the sums into `f64` (256 pixels:
/// at most 32 products per lane in `f32`).
const WIDE_BLOCKS: usize = 4;

impl<const K: usize, const NSK: usize> Block<K, NSK> {
    fn new() -> Self {
        Block {
            cols: [[[0.0; LANES]; BLOCK_CHUNKS]; K],
            n: 0,
            sums: [[0.0; LANES]; NSK],
            wide: None,
            blocks: 0,
        }
    }

    fn new_wide() -> Self {
        Block {
            wide: Some([0.0; NSK]),
            ..Self::new()
        }
    }

    /// Empty the block (the column buffer is overwritten before it is read).
    fn reset(&mut self) {
        self.n = 0;
        self.sums = [[0.0; LANES]; NSK];
        self.blocks = 0;
        if let Some(w) = &mut self.wide {
            *w = [0.0; NSK];
        }
    }

    /// The sums (`Σ col` then the products, see [`fold`]) over the lanes, in `f64`, each
    /// computed once for the fold.
    fn totals(&self) -> [f64; NSK] {
        let mut out = [0.0; NSK];
        for (i, (o, l)) in out.iter_mut().zip(self.sums.iter()).enumerate() {
            let lanes = l.iter().map(|&x| x as f64).sum::<f64>();
            *o = lanes + self.wide.as_ref().and_then(|w| w.get(i)).copied().unwrap_or(0.0);
        }
        out
    }

    #[inline(always)]
    fn push<const H: bool>(&mut self, col: &[Lane; K]) {
        if self.n >= BLOCK_CHUNKS {
            self.flush::<H>();
        }
        let n = self.n;
        for a in 0..K {
            if let Some(slot) = self.cols[a].get_mut(n) {
                *slot = col[a];
            }
        }
        self.n = n + 1;
    }

    /// Products of column `A` with columns `A..K`, and of column `B` with `B..K`, over the block
    /// (`A`, `B` const, so the inner loops unroll and the accumulators live in registers; a
    /// long and a short row together give each loop about ten independent sums, which keeps
    /// the adds from waiting on each other). A row `≥ K` is skipped.
    #[inline(always)]
    fn row_pair<const A: usize, const B: usize, const H: bool>(&mut self) {
        let n = self.n.min(BLOCK_CHUNKS);
        let mut acc_a = [[0.0f32; LANES]; K];
        let mut acc_b = [[0.0f32; LANES]; K];
        let mut plain_a = [0.0f32; LANES];
        let mut plain_b = [0.0f32; LANES];
        for c in 0..n {
            if A < K {
                accumulate::<K, A, H>(&self.cols, c, &mut acc_a, &mut plain_a);
            }
            if B < K {
                accumulate::<K, B, H>(&self.cols, c, &mut acc_b, &mut plain_b);
            }
        }
        if A < K {
            self.store::<A, H>(&acc_a, &plain_a);
        }
        if B < K {
            self.store::<B, H>(&acc_b, &plain_b);
        }
    }

    /// Add row `A`'s block sums to the lane sums.
    #[inline(always)]
    fn store<const A: usize, const H: bool>(&mut self, acc: &[Lane; K], plain: &Lane) {
        for k in 0..LANES {
            self.sums[A][k] += plain[k];
        }
        // Index of Σ col_A col_A in the row-major upper triangle after the K plain sums.
        let mut idx = K + A * K - A * (A + 1) / 2 + A;
        for b in A..K {
            if A == K - 1 && b == K - 1 {
                continue;
            }
            if H || b == K - 1 {
                for k in 0..LANES {
                    self.sums[idx][k] += acc[b][k];
                }
            }
            idx += 1;
        }
    }

    fn flush<const H: bool>(&mut self) {
        if self.n == 0 {
            return;
        }
        if K == 11 {
            self.row_pair::<0, 10, H>();
            self.row_pair::<1, 9, H>();
            self.row_pair::<2, 8, H>();
            self.row_pair::<3, 7, H>();
            self.row_pair::<4, 6, H>();
            self.row_pair::<5, 99, H>();
        } else if K == 9 {
            self.row_pair::<0, 8, H>();
            self.row_pair::<1, 7, H>();
            self.row_pair::<2, 6, H>();
            self.row_pair::<3, 5, H>();
            self.row_pair::<4, 99, H>();
        } else {
            // Any other K: rows paired long with short up to 7 columns, the rest alone.
            self.row_pair::<0, 6, H>();
            self.row_pair::<1, 5, H>();
            self.row_pair::<2, 4, H>();
            self.row_pair::<3, 99, H>();
            self.row_pair::<7, 8, H>();
        }
        self.n = 0;
        if let Some(w) = &mut self.wide {
            self.blocks += 1;
            if self.blocks >= WIDE_BLOCKS {
                self.blocks = 0;
                for (acc, lanes) in w.iter_mut().zip(self.sums.iter_mut()) {
                    *acc += lanes.iter().map(|&x| x as f64).sum::<f64>();
                    *lanes = [0.0; LANES];
                }
            }
        }
    }
}

/// One chunk `c` of row `A`: `plain += col_A`, `acc[b] += col_A col_b` for `b ≥ A` (only the
/// residual column without the Hessian, `H` false; the residual's own square is summed elsewhere).
#[inline(always)]
fn accumulate<const K: usize, const A: usize, const H: bool>(
    cols: &[[Lane; BLOCK_CHUNKS]; K],
    c: usize,
    acc: &mut [Lane; K],
    plain: &mut Lane,
) {
    let va = cols[A][c];
    for k in 0..LANES {
        plain[k] += va[k];
    }
    for b in A..K {
        if (!H && b != K - 1) || (A == K - 1 && b == K - 1) {
            continue;
        }
        for k in 0..LANES {
            acc[b][k] += va[k] * cols[b][c][k];
        }
    }
}

/// Add the sums of one kernel to the normal equations: `K` columns (the last the residual),
/// the block's sums `Σ col` then `Σ col_a col_b` (`a ≤ b`, row-major, without `Σ r²`); the Jacobian of
/// parameter `p` is `coef[p] · col[cols[p]]` (`cols[p] = None`: the constant `coef[p]`, and
/// `coef[p] = 0` for a parameter the kernel does not see) over its `n` pixels.
fn fold<const K: usize, const NSK: usize, const N: usize>(
    block: &Block<K, NSK>,
    cols: &[Option<usize>; N],
    coef: &[f64; N],
    n: f64,
    hessian: bool,
    jtj: &mut SMatrix<f64, N, N>,
    jtr: &mut SVector<f64, N>,
) {
    let totals = block.totals();
    let s = |i: usize| totals.get(i).copied().unwrap_or(0.0);
    let r = K - 1;
    // Index of Σ col_a col_b (a ≤ b) after the K plain sums.
    let pair = |a: usize, b: usize| {
        let (a, b) = if a <= b { (a, b) } else { (b, a) };
        K + a * K - a * (a + 1) / 2 + b
    };
    // Σ x_a x_b with x = col or the constant 1.
    let cross = |a: Option<usize>, b: Option<usize>| match (a, b) {
        (Some(a), Some(b)) => s(pair(a, b)),
        (Some(a), None) | (None, Some(a)) => s(a),
        (None, None) => n,
    };
    for p in 0..N {
        if coef[p] == 0.0 {
            continue;
        }
        jtr[p] += coef[p] * cross(cols[p], Some(r));
        if !hessian {
            continue;
        }
        for q in p..N {
            if coef[q] == 0.0 {
                continue;
            }
            let h = coef[p] * coef[q] * cross(cols[p], cols[q]);
            jtj[(p, q)] += h;
            if q != p {
                jtj[(q, p)] += h;
            }
        }
    }
}

/// The column buffers and sums of one evaluation's three kernels (both edges, and either edge
/// alone), made once per fit rather than once per evaluation: `K` columns and `NS` sums in the
/// both-edge kernel, `KA` and `NA` in the arm kernels.
pub struct Buffers<const K: usize, const NS: usize, const KA: usize, const NA: usize> {
    full: Block<K, NS>,
    arm1: Block<KA, NA>,
    arm2: Block<KA, NA>,
}

/// The buffers of [`evaluate`] (about 9 KB, 11 KB with `wide-lanes`).
pub type Workspace = Buffers<COLS, { NS }, ARM_COLS, { ARM_NS }>;

impl Workspace {
    /// Empty buffers.
    pub fn new() -> Self {
        Buffers {
            full: Block::new(),
            arm1: Block::new(),
            arm2: Block::new(),
        }
    }
}

impl<const K: usize, const NS: usize, const KA: usize, const NA: usize> Buffers<K, NS, KA, NA> {
    fn reset(&mut self) {
        self.full.reset();
        self.arm1.reset();
        self.arm2.reset();
    }
}

impl Default for Workspace {
    fn default() -> Self {
        Self::new()
    }
}

/// The normal equations of one evaluation, in the parameter order of
/// [`CornerModel`]: `cx, cy, θ₁, θ₂, s, m, a, gx, gy` (then `hx, hy` for [`extended`]).
#[derive(Clone, Copy, Debug)]
pub struct Normal<const N: usize = 9> {
    /// `JᵀJ`, complete and symmetric.
    pub jtj: SMatrix<f64, N, N>,
    /// `Jᵀr`.
    pub jtr: SVector<f64, N>,
    /// `½ Σ r²`.
    pub cost: f64,
    /// Pixels.
    pub n: usize,
}

/// Iterate the chunks of every run: full chunks straight from the row, the last one padded with
/// zero-weight pixels; `f(run, dxw, dy, obs, v, last)` with `last` set on a run's final chunk.
#[inline(always)]
fn for_chunks<S: Source>(img: &S, runs: &Runs, win: &Window, mut f: impl FnMut(usize, &Lane, f32, &Lane, &Lane, bool)) {
    const ONES: Lane = [1.0; LANES];
    for (ri, run) in runs.as_slice().iter().enumerate() {
        let row = img.row(run.y as usize);
        let Some(px) = row.get(run.x as usize..(run.x + run.n) as usize) else {
            continue;
        };
        if px.is_empty() {
            continue;
        }
        let dy = (run.y as i64 - win.y0) as f32;
        let mut base = (run.x as i64 - win.x0) as f32;
        let chunks = px.chunks_exact(LANES);
        let rest = chunks.remainder();
        let full = chunks.len();
        for (i, c) in chunks.enumerate() {
            let mut obs = [0.0f32; LANES];
            let mut dxw = [0.0f32; LANES];
            for k in 0..LANES {
                obs[k] = S::value(c[k]);
                dxw[k] = base + k as f32;
            }
            f(ri, &dxw, dy, &obs, &ONES, rest.is_empty() && i + 1 == full);
            base += LANES as f32;
        }
        if !rest.is_empty() {
            let mut obs = [0.0f32; LANES];
            let mut dxw = [0.0f32; LANES];
            let mut v = [0.0f32; LANES];
            for k in 0..LANES {
                dxw[k] = base + k as f32;
                if let Some(p) = rest.get(k) {
                    obs[k] = S::value(*p);
                    v[k] = 1.0;
                }
            }
            f(ri, &dxw, dy, &obs, &v, true);
        }
    }
}

/// Iterate the runs as slices of their row: `f(run, px, x, dy)` with `x` and `dy` the run's
/// first pixel and its row relative to the window centre. The caller picks a kernel once per
/// run and gives it to [`run_into`], whose chunk loop then holds the kernel's invariants (the
/// model's broadcast parameters) outside the loop: a chunk at a time through one closure
/// (`for_chunks`) dispatched and broadcast again for each chunk, some sixty instructions of
/// a chunk's three hundred. Same chunks, same lanes, same order of the sums.
#[inline(always)]
fn for_runs<S: Source>(img: &S, runs: &Runs, win: &Window, mut f: impl FnMut(&Run, &[S::T], f32, f32)) {
    for run in runs.as_slice() {
        let row = img.row(run.y as usize);
        let Some(px) = row.get(run.x as usize..(run.x + run.n) as usize) else {
            continue;
        };
        if px.is_empty() {
            continue;
        }
        f(run, px, (run.x as i64 - win.x0) as f32, (run.y as i64 - win.y0) as f32);
    }
}

/// A kernel of `K` columns for one chunk of a run (see [`chunk`]): a trait rather than a
/// closure so that its `#[inline(always)]` reaches into [`run_into`]'s loop (a closure around
/// the kernel was left a call per chunk, and its invariants with it).
trait Kernel<const K: usize> {
    fn chunk(&self, dxw: &Lane, dy: f32, obs: &Lane, v: &Lane, r2: &mut Lane) -> [Lane; K];
}

/// Both edges, nine parameters ([`chunk`]).
struct Both<'a>(&'a Model32);
/// One edge, the other saturated, nine parameters ([`chunk_arm`]).
struct OneEdge<'a>(&'a Model32, Arm);
/// Both edges, eleven parameters ([`chunk_ext`]).
struct BothExt<'a>(&'a Model32, Gradient32);
/// One edge, eleven parameters ([`chunk_arm_ext`]).
struct OneEdgeExt<'a>(&'a Model32, Arm, Gradient32);

impl Kernel<COLS> for Both<'_> {
    #[inline(always)]
    fn chunk(&self, dxw: &Lane, dy: f32, obs: &Lane, v: &Lane, r2: &mut Lane) -> [Lane; COLS] {
        chunk(self.0, dxw, dy, obs, v, r2)
    }
}

impl Kernel<ARM_COLS> for OneEdge<'_> {
    #[inline(always)]
    fn chunk(&self, dxw: &Lane, dy: f32, obs: &Lane, v: &Lane, r2: &mut Lane) -> [Lane; ARM_COLS] {
        chunk_arm(self.0, self.1, dxw, dy, obs, v, r2)
    }
}

impl Kernel<EXT_COLS> for BothExt<'_> {
    #[inline(always)]
    fn chunk(&self, dxw: &Lane, dy: f32, obs: &Lane, v: &Lane, r2: &mut Lane) -> [Lane; EXT_COLS] {
        chunk_ext(self.0, self.1, dxw, dy, obs, v, r2)
    }
}

impl Kernel<EXT_ARM_COLS> for OneEdgeExt<'_> {
    #[inline(always)]
    fn chunk(&self, dxw: &Lane, dy: f32, obs: &Lane, v: &Lane, r2: &mut Lane) -> [Lane; EXT_ARM_COLS] {
        chunk_arm_ext(self.0, self.1, self.2, dxw, dy, obs, v, r2)
    }
}

/// One run's pixels `px` (the first at `x`, the row at `dy`, both relative to the window
/// centre) through `kernel` into `block`, `LANES` at a time, the last chunk padded with
/// zero-weight pixels, as [`for_chunks`] gives them; the squared residuals into `r2`. (The
/// chunk loop is [`for_chunks`]'s, written out again: built on one closure-taking iterator
/// shared with it, the kernel was again left a call per chunk, 1.3 M instructions more per
/// tracked frame.)
#[inline(always)]
fn run_into<S: Source, const K: usize, const NSK: usize, const H: bool>(
    px: &[S::T],
    x: f32,
    dy: f32,
    block: &mut Block<K, NSK>,
    r2: &mut Lane,
    kernel: impl Kernel<K>,
) {
    const ONES: Lane = [1.0; LANES];
    let mut base = x;
    let chunks = px.chunks_exact(LANES);
    let rest = chunks.remainder();
    for c in chunks {
        let mut obs = [0.0f32; LANES];
        let mut dxw = [0.0f32; LANES];
        for k in 0..LANES {
            obs[k] = S::value(c[k]);
            dxw[k] = base + k as f32;
        }
        block.push::<H>(&kernel.chunk(&dxw, dy, &obs, &ONES, r2));
        base += LANES as f32;
    }
    if !rest.is_empty() {
        let mut obs = [0.0f32; LANES];
        let mut dxw = [0.0f32; LANES];
        let mut v = [0.0f32; LANES];
        for k in 0..LANES {
            dxw[k] = base + k as f32;
            if let Some(p) = rest.get(k) {
                obs[k] = S::value(*p);
                v[k] = 1.0;
            }
        }
        block.push::<H>(&kernel.chunk(&dxw, dy, &obs, &v, r2));
    }
}

/// A piece of a run that one kernel takes: `len` pixels from the run's pixel `start`, and the
/// kernel: `mode` 0 both edges, 1 edge 1 alone (edge 2 saturated at `sign`), 2 edge 2 alone.
#[derive(Clone, Copy, Default)]
struct Segment {
    start: u32,
    len: u32,
    mode: u8,
    sign: f32,
}

/// Segments a run is cut into at most (see [`segments`]).
const MAX_SEGMENTS: usize = 5;

/// The kernels of a run. Whole (`split` false): one segment, its kernel chosen for the whole
/// run, saturation tested at the run's ends (z is linear along a row). Split: the kernel chosen
/// per chunk of `LANES` pixels and runs of equal chunks joined, so that the part of a run past
/// the corner where one edge is saturated goes to the one-edge kernel (half the exponentials,
/// 53 sums instead of 76 for eleven parameters) instead of taking the whole run into the
/// both-edge kernel: measured on the tracked frame, 82 % of the both-edge kernel's pixels.
/// Cuts are at chunk boundaries of the run, so only its last chunk is padded, as whole. The
/// one-edge kernel sets the saturated edge to `±1` and its slope to 0, which `f32` resolves as
/// `1 − 2e-9` and `1.2e-8` at `|z| = 6`: the sums change at the rounding of `f32`.
fn segments(run: &Run, win: &Window, p: &Model32, split: bool) -> ([Segment; MAX_SEGMENTS], usize) {
    let dy = (run.y as i64 - win.y0) as f64;
    let px0 = (run.x as i64 - win.x0) as f64 - p.cx as f64;
    let py = dy - p.cy as f64;
    // z of either edge along the run: z(i) = z₀ + ż i at the run's pixel i.
    let line = |s: f32, c: f32| {
        let inv = p.inv_s as f64;
        ((c as f64 * py - s as f64 * px0) * inv, -(s as f64) * inv)
    };
    let (e1, e2) = (line(p.s1, p.c1), line(p.s2, p.c2));
    // The kernel of the run's pixels a..=b.
    let kind = |a: u32, b: u32| {
        let sat = |(z0, dz): (f64, f64)| {
            let (za, zb) = (z0 + dz * a as f64, z0 + dz * b as f64);
            if za > SATURATED && zb > SATURATED {
                Some(1.0f32)
            } else if za < -SATURATED && zb < -SATURATED {
                Some(-1.0)
            } else {
                None
            }
        };
        match (sat(e2), sat(e1)) {
            (Some(sg), _) => (1u8, sg),
            (None, Some(sg)) => (2u8, sg),
            (None, None) => (0u8, 0.0),
        }
    };
    let mut out = [Segment::default(); MAX_SEGMENTS];
    if run.n == 0 {
        return (out, 0);
    }
    let (mode, sign) = kind(0, run.n - 1);
    out[0] = Segment {
        start: 0,
        len: run.n,
        mode,
        sign,
    };
    if !split || mode != 0 || run.n <= LANES as u32 {
        return (out, 1);
    }
    // Along the run each edge's saturated pixels are a prefix and a suffix (z is monotone):
    // chunk `c` lies in edge k's prefix for c < cp_k, in its suffix for c ≥ cs_k.
    let n = run.n as f64;
    let chunks = run.n.div_ceil(LANES as u32);
    let ends = |(z0, dz): (f64, f64)| {
        // Pixels i with z(i) > 6 and with z(i) < −6, as (prefix length, its sign, suffix start,
        // its sign), in pixels.
        let index = |v: f64| ((v - z0) / dz).clamp(-1.0, n + 1.0);
        let (first, last) = if dz < 0.0 {
            // z falls along the run: z > 6 before, z < −6 after.
            (-floor_in(-index(SATURATED)), floor_in(index(-SATURATED)) + 1.0)
        } else if dz > 0.0 {
            (-floor_in(-index(-SATURATED)), floor_in(index(SATURATED)) + 1.0)
        } else {
            (0.0, n)
        };
        let (sp, ss) = if dz < 0.0 { (1.0f32, -1.0f32) } else { (-1.0, 1.0) };
        let (lp, fs) = (first.clamp(0.0, n) as u32, last.clamp(0.0, n) as u32);
        let cp = if lp >= run.n { chunks } else { lp / LANES as u32 };
        let cs = fs.div_ceil(LANES as u32);
        (cp, sp, cs.max(cp), ss)
    };
    let (k1, k2) = (ends(e1), ends(e2));
    let of = |c: u32| {
        if c < k2.0 {
            (1u8, k2.1)
        } else if c >= k2.2 {
            (1, k2.3)
        } else if c < k1.0 {
            (2, k1.1)
        } else if c >= k1.2 {
            (2, k1.3)
        } else {
            (0, 0.0)
        }
    };
    let mut cuts = [0, k2.0, k2.2, k1.0, k1.2, chunks].map(|c| c.min(chunks));
    cuts.sort_unstable();
    let mut len = 0usize;
    for w in cuts.windows(2) {
        let (u, v) = (w[0], w[1]);
        if u >= v {
            continue;
        }
        let (mode, sign) = of(u);
        let (a, b) = (u * LANES as u32, (v * LANES as u32).min(run.n));
        match len.checked_sub(1).and_then(|i| out.get_mut(i)) {
            Some(last) if (last.mode, last.sign) == (mode, sign) => last.len += b - a,
            _ => {
                if let Some(seg) = out.get_mut(len) {
                    *seg = Segment {
                        start: a,
                        len: b - a,
                        mode,
                        sign,
                    };
                    len += 1;
                }
            }
        }
    }
    (out, len)
}

/// Evaluate the model at `model` (full-frame coordinates) over the window's runs: the normal
/// equations, or `None` if any sum is not finite.
///
/// With `hessian` false only the gradient and the cost are summed and `jtj` is returned zero
/// (for trial steps so small that the solver keeps the `JᵀJ` it has).
pub fn evaluate<S: Source>(
    img: &S,
    runs: &Runs,
    win: &Window,
    model: &CornerModel,
    hessian: bool,
    ws: &mut Workspace,
) -> Option<Normal> {
    let p = Model32::in_window(img, win, model);
    ws.reset();
    let Buffers { full, arm1, arm2 } = ws;
    let mut r2 = [0.0f32; LANES];
    let mut cost2 = 0.0f64;
    let mut count = [0usize; 3];
    let arm = |k: usize, sign: f32| p.arm(k, sign);
    for_runs(img, runs, win, |run, px, x, dy| {
        let (segs, n) = segments(run, win, &p, false);
        for seg in segs.get(..n).unwrap_or_default() {
            let Some(px) = px.get(seg.start as usize..(seg.start + seg.len) as usize) else {
                continue;
            };
            let (x, sg, r2) = (x + seg.start as f32, seg.sign, &mut r2);
            if let Some(c) = count.get_mut(seg.mode as usize) {
                *c += px.len();
            }
            match (seg.mode, hessian) {
                (1, true) => run_into::<S, _, _, true>(px, x, dy, arm1, r2, OneEdge(&p, arm(1, sg))),
                (2, true) => run_into::<S, _, _, true>(px, x, dy, arm2, r2, OneEdge(&p, arm(2, sg))),
                (_, true) => run_into::<S, _, _, true>(px, x, dy, full, r2, Both(&p)),
                (1, false) => run_into::<S, _, _, false>(px, x, dy, arm1, r2, OneEdge(&p, arm(1, sg))),
                (2, false) => run_into::<S, _, _, false>(px, x, dy, arm2, r2, OneEdge(&p, arm(2, sg))),
                (_, false) => run_into::<S, _, _, false>(px, x, dy, full, r2, Both(&p)),
            }
        }
        // The cost leaves the lanes after every run (its rounding must stay small: the solver
        // compares costs).
        cost2 += r2.iter().map(|&x| x as f64).sum::<f64>();
        r2 = [0.0; LANES];
    });
    if hessian {
        full.flush::<true>();
        arm1.flush::<true>();
        arm2.flush::<true>();
    } else {
        full.flush::<false>();
        arm1.flush::<false>();
        arm2.flush::<false>();
    }
    let (full, arm1, arm2) = (&*full, &*arm1, &*arm2);
    let mut jtj = SMatrix::<f64, 9, 9>::zeros();
    let mut jtr = SVector::<f64, 9>::zeros();
    // ∂μ/∂m = 1 is the constant column of every kernel. Full kernel: parameter p is its own
    // column.
    let cols_full = [
        Some(0),
        Some(1),
        Some(2),
        Some(3),
        Some(4),
        None,
        Some(5),
        Some(6),
        Some(7),
    ];
    fold::<COLS, NS, 9>(
        full,
        &cols_full,
        &[1.0; 9],
        count[0] as f64,
        hessian,
        &mut jtj,
        &mut jtr,
    );
    for (k, sums, edge) in [(1usize, arm1, (p.s1, p.c1)), (2, arm2, (p.s2, p.c2))] {
        if count[k] == 0 {
            continue;
        }
        let (cols, coef) = arm_map::<9>(k, edge, 0.0);
        fold::<ARM_COLS, ARM_NS, 9>(sums, &cols, &coef, count[k] as f64, hessian, &mut jtj, &mut jtr);
    }
    normal(jtj, jtr, cost2, runs.pixels())
}

/// How the columns of an arm kernel make the Jacobian (see [`fold`]), for the nine parameters
/// (`N = 9`) or the extended eleven (`N = 11`, contrast `a` for the `h` columns): for the active
/// edge `k` with direction `(sin, cos)` = `edge`, `∂μ/∂c = A (s, −c)`, `∂μ/∂θ = −A t`,
/// `∂μ/∂s = −A z`; the other edge's direction is not seen.
fn arm_map<const N: usize>(k: usize, edge: (f32, f32), a: f64) -> ([Option<usize>; N], [f64; N]) {
    const COLS: [Option<usize>; EXT] = [
        Some(0),
        Some(0),
        Some(1),
        Some(1),
        Some(2),
        None,
        Some(3),
        Some(4),
        Some(5),
        Some(6),
        Some(7),
    ];
    let mut coef = [
        edge.0 as f64,
        -(edge.1 as f64),
        -1.0,
        -1.0,
        -1.0,
        1.0,
        1.0,
        1.0,
        1.0,
        a,
        a,
    ];
    if let Some(c) = coef.get_mut(if k == 1 { 3 } else { 2 }) {
        *c = 0.0;
    }
    (
        core::array::from_fn(|i| COLS.get(i).copied().flatten()),
        core::array::from_fn(|i| coef.get(i).copied().unwrap_or(0.0)),
    )
}

/// The normal equations from the folded sums, `None` if any is not finite.
fn normal<const N: usize>(jtj: SMatrix<f64, N, N>, jtr: SVector<f64, N>, cost2: f64, n: usize) -> Option<Normal<N>> {
    let cost = 0.5 * cost2;
    let ok = cost.is_finite() && jtr.iter().all(|x| x.is_finite()) && jtj.iter().all(|x| x.is_finite());
    ok.then_some(Normal { jtj, jtr, cost, n })
}

/// Parameters of the model extended by a contrast gradient (see [`extended`]).
pub const EXT: usize = 11;

/// Columns of the extended model's kernel for pixels near both edges: the five geometry columns
/// (with the local contrast `a (1 + h·p)`), `∂μ/∂a = (1 + h·p) E₁E₂`, `x`, `y`, `E₁E₂ x`,
/// `E₁E₂ y` (`∂μ/∂h` over `a`) and the residual; `∂μ/∂m = 1` is the implicit column.
const EXT_COLS: usize = 11;
/// Lane sums of the extended kernel.
const EXT_NS: usize = EXT_COLS + EXT_COLS * (EXT_COLS + 1) / 2 - 1;
/// Columns of the extended arm kernel: `A`, `A·t`, `A·z` of the active edge, `∂μ/∂a`, `x`, `y`,
/// `E x`, `E y` and the residual.
const EXT_ARM_COLS: usize = 9;
/// Lane sums of the extended arm kernel.
const EXT_ARM_NS: usize = EXT_ARM_COLS + EXT_ARM_COLS * (EXT_ARM_COLS + 1) / 2 - 1;

/// The contrast gradient `h` (per px, relative to the window centre) in `f32`.
#[derive(Clone, Copy)]
struct Gradient32 {
    hx: f32,
    hy: f32,
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn chunk_ext(p: &Model32, h: Gradient32, dxw: &Lane, dy: f32, obs: &Lane, v: &Lane, r2: &mut Lane) -> [Lane; EXT_COLS] {
    let py = dy - p.cy;
    let (b1, b2) = (p.c1 * py, p.c2 * py);
    let (q1, q2) = (p.s1 * py, p.s2 * py);
    let lin = p.m + p.gy * dy;
    let hrow = 1.0 + h.hy * dy;
    let mut col = [[0.0f32; LANES]; EXT_COLS];
    for k in 0..LANES {
        let px = dxw[k] - p.cx;
        let z1 = (b1 - p.s1 * px) * p.inv_s;
        let z2 = (b2 - p.s2 * px) * p.inv_s;
        let (e1, g1) = edge(z1);
        let (e2, g2) = edge(z2);
        let e = e1 * e2;
        let hp = hrow + h.hx * dxw[k];
        let ah = p.a * hp;
        let r = (lin + p.gx * dxw[k] + ah * e - obs[k]) * v[k];
        let ai = ah * p.inv_s * v[k];
        let a1 = ai * g1 * e2;
        let a2 = ai * e1 * g2;
        let t1 = p.c1 * px + q1;
        let t2 = p.c2 * px + q2;
        let ev = e * v[k];
        col[0][k] = a1 * p.s1 + a2 * p.s2;
        col[1][k] = -(a1 * p.c1 + a2 * p.c2);
        col[2][k] = -(a1 * t1);
        col[3][k] = -(a2 * t2);
        col[4][k] = -(a1 * z1 + a2 * z2);
        col[5][k] = ev * hp;
        col[6][k] = dxw[k] * v[k];
        col[7][k] = dy * v[k];
        col[8][k] = ev * dxw[k];
        col[9][k] = ev * dy;
        col[10][k] = r;
        r2[k] += r * r;
    }
    col
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn chunk_arm_ext(
    p: &Model32,
    arm: Arm,
    h: Gradient32,
    dxw: &Lane,
    dy: f32,
    obs: &Lane,
    v: &Lane,
    r2: &mut Lane,
) -> [Lane; EXT_ARM_COLS] {
    let py = dy - p.cy;
    let (b, q) = (arm.c * py, arm.s * py);
    let lin = p.m + p.gy * dy;
    let hrow = 1.0 + h.hy * dy;
    let mut col = [[0.0f32; LANES]; EXT_ARM_COLS];
    for k in 0..LANES {
        let px = dxw[k] - p.cx;
        let z = (b - arm.s * px) * p.inv_s;
        let (e1, g1) = edge(z);
        let hp = hrow + h.hx * dxw[k];
        let asig = p.a * arm.sign * hp;
        let r = (lin + p.gx * dxw[k] + asig * e1 - obs[k]) * v[k];
        let aa = asig * p.inv_s * g1 * v[k];
        let t = arm.c * px + q;
        let ev = e1 * arm.sign * v[k];
        col[0][k] = aa;
        col[1][k] = aa * t;
        col[2][k] = aa * z;
        col[3][k] = ev * hp;
        col[4][k] = dxw[k] * v[k];
        col[5][k] = dy * v[k];
        col[6][k] = ev * dxw[k];
        col[7][k] = ev * dy;
        col[8][k] = r;
        r2[k] += r * r;
    }
    col
}

/// The buffers of [`extended`] (about 12 KB, 15 KB with `wide-lanes`), their sums moved into
/// `f64` every 256 pixels.
pub type ExtWorkspace = Buffers<EXT_COLS, { EXT_NS }, EXT_ARM_COLS, { EXT_ARM_NS }>;

impl ExtWorkspace {
    /// Empty buffers.
    pub fn new() -> Self {
        Buffers {
            full: Block::new_wide(),
            arm1: Block::new_wide(),
            arm2: Block::new_wide(),
        }
    }
}

impl Default for ExtWorkspace {
    fn default() -> Self {
        Self::new()
    }
}

/// The normal equations of the model extended by a linear gradient of the contrast,
/// `μ = m + g·(p − p₀) + a (1 + h·(p − p₀)) E₁E₂` (`p₀` the window centre), at the nine
/// parameters of `model` and the gradient `h` (per px), over the window's runs: `JᵀJ` (11 × 11,
/// the parameter order of [`CornerModel`] then `hx`, `hy`), `Jᵀr` and `½ Σ r²`. At `h = 0` the
/// first nine columns are those of the nine-parameter model and the two new ones are
/// `a E₁E₂ (x − x₀)` and `a E₁E₂ (y − y₀)`. The pixels go through the kernels of [`evaluate`]
/// (both edges, or one edge with the other saturated) extended by the two columns, in `f32`
/// lanes with the cost moved to `f64` after every run and the sums every 256 pixels (the
/// worse-conditioned 11 × 11 equations keep `f64`'s resolution). `None` if a sum is not finite.
///
/// `split`: each run's kernel chosen per chunk rather than for the whole run ([`segments`]),
/// the tracked detector's one evaluation per corner (2.2 M of its 16.6 M instructions a frame
/// fewer, docs/benchmarks.md). The sums then differ from the whole runs' at the rounding of
/// `f32`, and depend on where a run's chunks start, so on the direction of the row: the
/// whole-frame detector keeps whole runs, whose corners a rotated photograph reproduces.
pub fn extended<S: Source>(
    img: &S,
    runs: &Runs,
    win: &Window,
    model: &CornerModel,
    h: [f64; 2],
    split: bool,
    ws: &mut ExtWorkspace,
) -> Option<Normal<EXT>> {
    let p = Model32::in_window(img, win, model);
    let g = Gradient32 {
        hx: h[0] as f32,
        hy: h[1] as f32,
    };
    ws.reset();
    let Buffers { full, arm1, arm2 } = ws;
    let mut r2 = [0.0f32; LANES];
    let mut cost2 = 0.0f64;
    let mut count = [0usize; 3];
    let arm = |k: usize, sign: f32| p.arm(k, sign);
    for_runs(img, runs, win, |run, px, x, dy| {
        let (segs, n) = segments(run, win, &p, split);
        for seg in segs.get(..n).unwrap_or_default() {
            let Some(px) = px.get(seg.start as usize..(seg.start + seg.len) as usize) else {
                continue;
            };
            let (x, sg, r2) = (x + seg.start as f32, seg.sign, &mut r2);
            if let Some(c) = count.get_mut(seg.mode as usize) {
                *c += px.len();
            }
            match seg.mode {
                1 => run_into::<S, _, _, true>(px, x, dy, arm1, r2, OneEdgeExt(&p, arm(1, sg), g)),
                2 => run_into::<S, _, _, true>(px, x, dy, arm2, r2, OneEdgeExt(&p, arm(2, sg), g)),
                _ => run_into::<S, _, _, true>(px, x, dy, full, r2, BothExt(&p, g)),
            }
        }
        cost2 += r2.iter().map(|&x| x as f64).sum::<f64>();
        r2 = [0.0; LANES];
    });
    full.flush::<true>();
    arm1.flush::<true>();
    arm2.flush::<true>();
    let mut jtj = SMatrix::<f64, EXT, EXT>::zeros();
    let mut jtr = SVector::<f64, EXT>::zeros();
    let a = p.a as f64;
    let cols_full = [
        Some(0),
        Some(1),
        Some(2),
        Some(3),
        Some(4),
        None,
        Some(5),
        Some(6),
        Some(7),
        Some(8),
        Some(9),
    ];
    let coef_full = [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, a, a];
    fold::<EXT_COLS, EXT_NS, EXT>(
        &*full,
        &cols_full,
        &coef_full,
        count[0] as f64,
        true,
        &mut jtj,
        &mut jtr,
    );
    for (k, sums, edge) in [(1usize, &*arm1, (p.s1, p.c1)), (2, &*arm2, (p.s2, p.c2))] {
        if count[k] == 0 {
            continue;
        }
        let (cols, coef) = arm_map::<EXT>(k, edge, a);
        fold::<EXT_ARM_COLS, EXT_ARM_NS, EXT>(sums, &cols, &coef, count[k] as f64, true, &mut jtj, &mut jtr);
    }
    normal(jtj, jtr, cost2, runs.pixels())
}

/// Least-squares levels `(m, a)` for the geometry of `model` (the gradient set to zero): the
/// linear start of a fit. `None` when the window has fewer than 16 pixels or no contrast.
pub fn linear_levels<S: Source>(img: &S, runs: &Runs, win: &Window, model: &CornerModel) -> Option<(f64, f64)> {
    let p = Model32::in_window(img, win, model);
    let mut acc = [[0.0f32; LANES]; 4];
    let (mut s12, mut s22, mut b1, mut b2) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    let mut n = 0usize;
    for_chunks(img, runs, win, |ri, dxw, dy, obs, v, end| {
        // Every second row: the levels only start the fit, which then uses every pixel.
        let Some(run) = runs.as_slice().get(ri) else {
            return;
        };
        if (run.y as i64 - win.y0) % 2 != 0 {
            return;
        }
        let py = dy - p.cy;
        let (bb1, bb2) = (p.c1 * py, p.c2 * py);
        for k in 0..LANES {
            let px = dxw[k] - p.cx;
            let f = edge_value((bb1 - p.s1 * px) * p.inv_s) * edge_value((bb2 - p.s2 * px) * p.inv_s) * v[k];
            acc[0][k] += f;
            acc[1][k] += f * f;
            acc[2][k] += obs[k];
            acc[3][k] += f * obs[k];
        }
        if end {
            n += run.n as usize;
            let s = |a: &Lane| a.iter().map(|&x| x as f64).sum::<f64>();
            s12 += s(&acc[0]);
            s22 += s(&acc[1]);
            b1 += s(&acc[2]);
            b2 += s(&acc[3]);
            acc = [[0.0; LANES]; 4];
        }
    });
    let s11 = n as f64;
    let det = s11 * s22 - s12 * s12;
    if n < 8 || !(det > 0.0) {
        return None;
    }
    Some(((s22 * b1 - s12 * b2) / det, (s11 * b2 - s12 * b1) / det))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn edge_profile_matches_libm() {
        let mut worst_e = 0.0f64;
        let mut worst_g = 0.0f64;
        let mut z = -12.0f64;
        let mut at = 0.0;
        while z <= 12.0 {
            let (e, g) = edge(z as f32);
            let zf = z as f32 as f64;
            let e_ref = libm::erf(zf * core::f64::consts::FRAC_1_SQRT_2);
            let g_ref = crate::math::SQRT_2_OVER_PI * libm::exp(-0.5 * zf * zf);
            if (e as f64 - e_ref).abs() > worst_e {
                worst_e = (e as f64 - e_ref).abs();
                at = z;
            }
            worst_g = worst_g.max((g as f64 - g_ref).abs());
            // Odd and even exactly.
            let (em, gm) = edge(-(z as f32));
            assert_eq!(em, -e);
            assert_eq!(gm, g);
            z += 0.001;
        }
        // About 4 f32 ulps at 1: a few 1e-5 grey levels of model error for a contrast of 100.
        assert!(worst_e < 5e-7, "E error {worst_e} at z = {at}");
        assert!(worst_g < 2e-7, "E' error {worst_g}");
    }

    /// The split of a run into kernels against every pixel's own z: the segments cover the run
    /// in order from chunk boundaries, an arm segment's other edge is saturated with its sign at
    /// every pixel, and a chunk goes to the both-edge kernel only when some pixel of it has both
    /// edges below saturation or its edge's sign changes within it. Seeded random corners
    /// (position, angles, blur) and rows through and beside the corner.
    #[test]
    fn split_runs_match_each_pixels_saturation() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0xAC5E_6001);
        let mut split_pixels = 0usize;
        for _ in 0..400 {
            let model = CornerModel {
                cx: 100.0 + rng.random_range(-0.5..0.5),
                cy: 100.0 + rng.random_range(-0.5..0.5),
                theta1: rng.random_range(-3.2..3.2),
                theta2: rng.random_range(-3.2..3.2),
                s: rng.random_range(0.4..3.0),
                m: 100.0,
                a: 50.0,
                gx: 0.0,
                gy: 0.0,
            };
            let win = Window {
                x0: 100,
                y0: 100,
                half: 30,
                band: 8.0,
                reference: model,
                exclude: None,
            };
            let p = Model32::new(&model, 100.0, 100.0);
            for _ in 0..8 {
                let run = Run {
                    y: rng.random_range(70..=130),
                    x: rng.random_range(70..=110),
                    n: rng.random_range(1..=40),
                };
                let z = |k: usize, i: u32| {
                    let (s, c) = if k == 1 { (p.s1, p.c1) } else { (p.s2, p.c2) };
                    let px = (run.x as i64 - 100) as f64 + i as f64 - p.cx as f64;
                    let py = (run.y as i64 - 100) as f64 - p.cy as f64;
                    (c as f64 * py - s as f64 * px) * p.inv_s as f64
                };
                let (segs, n) = segments(&run, &win, &p, true);
                let mut next = 0u32;
                for seg in &segs[..n] {
                    assert_eq!(seg.start, next, "segments in order and contiguous");
                    assert_eq!(seg.start % LANES as u32, 0, "cut at a chunk boundary");
                    assert!(seg.len > 0);
                    for i in seg.start..seg.start + seg.len {
                        match seg.mode {
                            // Edge 2 saturated, with the segment's sign (1e-9: the rounding of
                            // the index of z = ±6).
                            1 => assert!(z(2, i) * seg.sign as f64 > SATURATED - 1e-9, "{:?}", z(2, i)),
                            2 => assert!(z(1, i) * seg.sign as f64 > SATURATED - 1e-9, "{:?}", z(1, i)),
                            _ => {}
                        }
                    }
                    if seg.mode == 0 {
                        // Every chunk of a both-edge segment needs both edges, or mixes signs.
                        for c in (seg.start..seg.start + seg.len).step_by(LANES) {
                            let last = (c + LANES as u32).min(run.n) - 1;
                            let sat = |k: usize| {
                                let (a, b) = (z(k, c), z(k, last));
                                (a > SATURATED + 1e-9 && b > SATURATED + 1e-9)
                                    || (a < -SATURATED - 1e-9 && b < -SATURATED - 1e-9)
                            };
                            assert!(!sat(1) && !sat(2), "chunk {c} of a both-edge segment is saturated");
                        }
                    } else if n > 1 {
                        split_pixels += seg.len as usize;
                    }
                    next = seg.start + seg.len;
                }
                assert_eq!(next, run.n, "the run covered");
                // Whole: one segment, the same as the split's when it is one.
                let (whole, m) = segments(&run, &win, &p, false);
                assert_eq!((m, whole[0].start, whole[0].len), (1, 0, run.n));
            }
        }
        // The split does cut runs (a test of the cutting, not only of the whole runs).
        assert!(
            split_pixels > 10_000,
            "{split_pixels} pixels in arm segments of split runs"
        );
    }

    #[test]
    fn exp_matches_libm() {
        let mut w = 0.0f32;
        while w <= 87.0 {
            let r = libm::exp(-(w as f64));
            let rel = (exp_neg(w) as f64 - r).abs() / r;
            assert!(rel < 3e-7, "exp(-{w}): rel error {rel}");
            w += 0.0137;
        }
    }
}
