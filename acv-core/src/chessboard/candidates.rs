//! Corner candidates: box-averaged working image, X-junction response, local maxima with the
//! directions of their two grid lines.
//!
//! The response at a pixel reads 16 samples `I₀ … I₁₅` on a ring of radius [`RING_RADIUS`]:
//!
//! ```text
//! sum  = Σₙ₌₀³ |(Iₙ + Iₙ₊₈) − (Iₙ₊₄ + Iₙ₊₁₂)|    large when opposite quadrants match and
//!                                                  neighbouring quadrants differ (an X)
//! diff = Σₙ₌₀⁷ |Iₙ − Iₙ₊₈|                         large across a straight edge
//! mean = 16 · |ring mean − centre mean|            large on blobs and line ends
//! R    = sum − diff − mean
//! ```
//!
//! (ChESS, Bennett & Lasenby, 2014). Only positive local maxima in a 5×5 neighbourhood above a
//! fraction of the strongest response survive; each gets a sub-pixel peak position and the
//! angles of its two lines from the four sign changes of the mean-removed intensity on a ring.
//! A candidate whose ring does not show exactly two lines through its centre is dropped.

use crate::image::{ImageView, Pixel};
use crate::math::{cos, sin};

/// Ring radius of the response, working-image px.
pub const RING_RADIUS: usize = 5;
/// Capacity of the candidate list.
pub const MAX_CANDIDATES: usize = 1024;
/// `f32` fields per candidate: x, y (full-frame px), score, θ₁, θ₂ (rad, in `[0, π)`).
pub const FIELDS: usize = 5;

const RING: [(i32, i32); 16] = [
    (5, 0),
    (5, 2),
    (4, 4),
    (2, 5),
    (0, 5),
    (-2, 5),
    (-4, 4),
    (-5, 2),
    (-5, 0),
    (-5, -2),
    (-4, -4),
    (-2, -5),
    (0, -5),
    (2, -5),
    (4, -4),
    (5, -2),
];

/// The box-averaged working image.
#[derive(Clone, Copy)]
pub struct Small<'a> {
    /// Row-major pixels (mean grey value of each `d × d` block).
    pub data: &'a [f32],
    /// Width, working px.
    pub width: usize,
    /// Height, working px.
    pub height: usize,
    /// Decimation factor.
    pub d: usize,
}

impl Small<'_> {
    /// Pixel, or 0 outside.
    #[inline]
    pub fn get(&self, x: i32, y: i32) -> f32 {
        if x < 0 || y < 0 || x as usize >= self.width || y as usize >= self.height {
            return 0.0;
        }
        self.data
            .get(y as usize * self.width + x as usize)
            .copied()
            .unwrap_or(0.0)
    }

    /// Bilinear sample at working-image coordinates (pixel centres at integers).
    pub fn bilinear(&self, x: f64, y: f64) -> f64 {
        if !(x >= 0.0 && y >= 0.0 && x < (self.width - 1) as f64 && y < (self.height - 1) as f64) {
            return f64::NAN;
        }
        let (x0, y0) = (x as i32, y as i32);
        let (fx, fy) = (x - x0 as f64, y - y0 as f64);
        let a = self.get(x0, y0) as f64;
        let b = self.get(x0 + 1, y0) as f64;
        let c = self.get(x0, y0 + 1) as f64;
        let d = self.get(x0 + 1, y0 + 1) as f64;
        (a * (1.0 - fx) + b * fx) * (1.0 - fy) + (c * (1.0 - fx) + d * fx) * fy
    }

    /// Full-frame coordinates of a working-image position.
    // A coordinate map of the borrowed view, by reference like its other methods (not a conversion).
    #[allow(clippy::wrong_self_convention)]
    pub fn to_full(&self, x: f64, y: f64) -> (f64, f64) {
        let d = self.d as f64;
        ((x + 0.5) * d - 0.5, (y + 0.5) * d - 0.5)
    }

    /// Working-image coordinates of a full-frame position.
    // A coordinate map of the borrowed view, by reference like its other methods (not a conversion).
    #[allow(clippy::wrong_self_convention)]
    pub fn to_small(&self, x: f64, y: f64) -> (f64, f64) {
        let d = self.d as f64;
        ((x + 0.5) / d - 0.5, (y + 0.5) / d - 0.5)
    }
}

/// Box-average `img` by `d` into `out` (`(w/d) × (h/d)`, row-major).
///
/// The `d` input rows of an output row are first summed column by column into integers (a
/// plain vectorised pass over contiguous memory), a block of columns at a time in a small stack
/// buffer; then each output pixel adds `d` neighbouring column sums. Sums are exact integers, so
/// the result is `(Σ block) / d²` for any `d` (as `f32`, exact below 2²⁴).
pub fn downsample<P: Pixel>(img: &ImageView<'_, P>, d: usize, out: &mut [f32]) {
    match d {
        1 if P::BITS == 8 => downsample_d::<P, u16, 1>(img, out),
        2 if P::BITS == 8 => downsample_d::<P, u16, 2>(img, out),
        3 if P::BITS == 8 => downsample_d::<P, u16, 3>(img, out),
        4 if P::BITS == 8 => downsample_d::<P, u16, 4>(img, out),
        5 if P::BITS == 8 => downsample_d::<P, u16, 5>(img, out),
        6 if P::BITS == 8 => downsample_d::<P, u16, 6>(img, out),
        1 => downsample_d::<P, u32, 1>(img, out),
        2 => downsample_d::<P, u32, 2>(img, out),
        3 => downsample_d::<P, u32, 3>(img, out),
        4 => downsample_d::<P, u32, 4>(img, out),
        5 => downsample_d::<P, u32, 5>(img, out),
        6 => downsample_d::<P, u32, 6>(img, out),
        _ => downsample_any(img, d, out),
    }
}

/// Input columns summed per block of [`downsample`].
const DOWN_BLOCK: usize = 960;

/// The integer type of [`downsample_d`]'s column sums: `u16` for 8-bit pixels (`D · 255` fits
/// for every `D` used here, and twice the lanes of `u32`), `u32` otherwise.
trait ColumnSum: Copy + core::ops::AddAssign + Into<u32> {
    const ZERO: Self;
    fn from_pixel(v: u32) -> Self;
}

impl ColumnSum for u16 {
    const ZERO: Self = 0;
    fn from_pixel(v: u32) -> Self {
        v as u16
    }
}

impl ColumnSum for u32 {
    const ZERO: Self = 0;
    fn from_pixel(v: u32) -> Self {
        v
    }
}

fn downsample_d<P: Pixel, A: ColumnSum, const D: usize>(img: &ImageView<'_, P>, out: &mut [f32]) {
    let ws = img.width() / D;
    let hs = img.height() / D;
    let inv = 1.0 / (D * D) as f32;
    let per_block = DOWN_BLOCK / D;
    let mut tmp = [A::ZERO; DOWN_BLOCK];
    for ys in 0..hs {
        let Some(orow) = out.get_mut(ys * ws..(ys + 1) * ws) else {
            return;
        };
        let rows: [&[P]; D] = core::array::from_fn(|k| img.row(ys * D + k));
        let mut xs0 = 0;
        while xs0 < ws {
            let nout = (ws - xs0).min(per_block);
            let (x_in, n_in) = (xs0 * D, nout * D);
            let t = &mut tmp[..n_in];
            for (k, row) in rows.iter().enumerate() {
                match row.get(x_in..x_in + n_in) {
                    Some(src) if k == 0 => {
                        for (a, p) in t.iter_mut().zip(src) {
                            *a = A::from_pixel(p.to_u32());
                        }
                    }
                    Some(src) => {
                        for (a, p) in t.iter_mut().zip(src) {
                            *a += A::from_pixel(p.to_u32());
                        }
                    }
                    None if k == 0 => t.iter_mut().for_each(|v| *v = A::ZERO),
                    None => {}
                }
            }
            if let Some(o) = orow.get_mut(xs0..xs0 + nout) {
                for (o, blk) in o.iter_mut().zip(t.chunks_exact(D)) {
                    let mut acc = 0u32;
                    for &v in blk {
                        acc += v.into();
                    }
                    *o = acc as f32 * inv;
                }
            }
            xs0 += nout;
        }
    }
}

fn downsample_any<P: Pixel>(img: &ImageView<'_, P>, d: usize, out: &mut [f32]) {
    let ws = img.width() / d;
    let hs = img.height() / d;
    let inv = 1.0 / (d * d) as f32;
    for ys in 0..hs {
        let orow = match out.get_mut(ys * ws..(ys + 1) * ws) {
            Some(r) => r,
            None => return,
        };
        orow.iter_mut().for_each(|v| *v = 0.0);
        for k in 0..d {
            let row = img.row(ys * d + k);
            for (xs, o) in orow.iter_mut().enumerate() {
                let mut acc = 0u32;
                if let Some(block) = row.get(xs * d..xs * d + d) {
                    for p in block {
                        acc += p.to_u32();
                    }
                }
                *o += acc as f32;
            }
        }
        orow.iter_mut().for_each(|v| *v *= inv);
    }
}

/// The X-junction response of every working pixel (zero within the ring radius of the border).
///
/// Row by row: each of the 16 ring samples (and the 5 centre samples) is a slice of one input row,
/// shifted by the sample's offset and cut to the same length, so the inner loop runs over equal
/// slices without per-sample index arithmetic (and vectorises).
pub fn response(s: &Small<'_>, out: &mut [f32]) {
    let r = RING_RADIUS;
    let (w, h) = (s.width, s.height);
    if w <= 2 * r || h <= 2 * r || s.data.len() < w * h || out.len() < w * h {
        out.iter_mut().for_each(|v| *v = 0.0);
        return;
    }
    // Zero the border (the first and last r rows, the first and last r pixels of the others);
    // every other pixel is written below.
    let mut zero = |a: usize, b: usize| {
        if let Some(sl) = out.get_mut(a..b) {
            sl.iter_mut().for_each(|v| *v = 0.0);
        }
    };
    zero(0, r * w);
    zero((h - r) * w, w * h);
    for y in r..h - r {
        zero(y * w, y * w + r);
        zero((y + 1) * w - r, (y + 1) * w);
    }
    let len = w - 2 * r;
    let d = s.data;
    // The slice of row `y + dy` that holds the sample at `(x + dx, y + dy)` for x = r .. w - r.
    let shifted = |y: usize, dx: i32, dy: i32| -> &[f32] {
        let yy = (y as i32 + dy) as usize;
        let start = yy * w + (r as i32 + dx) as usize;
        d.get(start..start + len).unwrap_or(&[])
    };
    for y in r..h - r {
        let ring: [&[f32]; 16] = core::array::from_fn(|k| shifted(y, RING[k].0, RING[k].1));
        let centre: [&[f32]; 5] = [
            shifted(y, 0, 0),
            shifted(y, -1, 0),
            shifted(y, 1, 0),
            shifted(y, 0, -1),
            shifted(y, 0, 1),
        ];
        if ring.iter().chain(centre.iter()).any(|sl| sl.len() != len) {
            return;
        }
        let Some(orow) = out.get_mut(y * w + r..y * w + r + len) else {
            return;
        };
        for (x, o) in orow.iter_mut().enumerate() {
            let mut v = [0.0f32; 16];
            for k in 0..16 {
                v[k] = ring[k][x];
            }
            let mut sum = 0.0;
            for n in 0..4 {
                sum += ((v[n] + v[n + 8]) - (v[n + 4] + v[n + 12])).abs();
            }
            let mut diff = 0.0;
            for n in 0..8 {
                diff += (v[n] - v[n + 8]).abs();
            }
            let ring_mean: f32 = v.iter().sum::<f32>() / 16.0;
            let c = (centre[0][x] + centre[1][x] + centre[2][x] + centre[3][x] + centre[4][x]) / 5.0;
            *o = sum - diff - 16.0 * (ring_mean - c).abs();
        }
    }
}

/// The candidate list, stored in the caller's scratch.
#[derive(Clone, Copy)]
pub struct Candidates<'a> {
    buf: &'a [f32],
    n: usize,
}

/// One candidate.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Candidate {
    /// Full-frame x, px.
    pub x: f64,
    /// Full-frame y, px.
    pub y: f64,
    /// Response.
    pub score: f64,
    /// Direction of the first line, rad in `[0, π)`.
    pub theta1: f64,
    /// Direction of the second line, rad in `[0, π)`.
    pub theta2: f64,
}

impl Candidates<'_> {
    /// Number of candidates.
    pub fn len(&self) -> usize {
        self.n
    }
    /// Candidate `k` (`k < len()`).
    pub fn get(&self, k: usize) -> Candidate {
        let f = |o: usize| self.buf.get(k * FIELDS + o).copied().unwrap_or(0.0) as f64;
        Candidate {
            x: f(0),
            y: f(1),
            score: f(2),
            theta1: f(3),
            theta2: f(4),
        }
    }
}

fn wrap_pi(a: f64) -> f64 {
    let pi = core::f64::consts::PI;
    let mut a = a % pi;
    if a < 0.0 {
        a += pi;
    }
    a
}

const N_RING: usize = 64;

/// The unit circle sampled at `N_RING` angles (computed once per search, not per candidate).
pub struct Circle([(f64, f64); N_RING]);

impl Circle {
    /// The table.
    pub fn new() -> Self {
        let mut t = [(0.0, 0.0); N_RING];
        for (k, e) in t.iter_mut().enumerate() {
            let a = k as f64 * (2.0 * core::f64::consts::PI / N_RING as f64);
            *e = (cos(a), sin(a));
        }
        Circle(t)
    }
}

impl Default for Circle {
    fn default() -> Self {
        Self::new()
    }
}

/// The two line directions through a working-image point (on the sampled `circle`), or `None`
/// unless the ring shows exactly four sign changes in two antipodal pairs.
fn line_directions_on(s: &Small<'_>, circle: &Circle, x: f64, y: f64, radius: f64) -> Option<(f64, f64)> {
    const N: usize = N_RING;
    let mut v = [0.0f64; N];
    let mut mean = 0.0;
    for (k, vk) in v.iter_mut().enumerate() {
        let (c, sn) = circle.0[k];
        let sample = s.bilinear(x + radius * c, y + radius * sn);
        if !sample.is_finite() {
            return None;
        }
        *vk = sample;
        mean += sample;
    }
    mean /= N as f64;
    let mut crossings = [0.0f64; 4];
    let mut nc = 0;
    for k in 0..N {
        let a = v[k] - mean;
        let b = v[(k + 1) % N] - mean;
        if (a < 0.0) != (b < 0.0) {
            if nc == 4 {
                return None;
            }
            let t = if a != b { a / (a - b) } else { 0.5 };
            crossings[nc] = (k as f64 + t) * (2.0 * core::f64::consts::PI / N as f64);
            nc += 1;
        }
    }
    if nc != 4 {
        return None;
    }
    let pi = core::f64::consts::PI;
    let antipodal = |a: f64, b: f64| ((b - a) - pi).abs() < 0.6;
    if !antipodal(crossings[0], crossings[2]) || !antipodal(crossings[1], crossings[3]) {
        return None;
    }
    let t1 = wrap_pi(0.5 * (crossings[0] + crossings[2] - pi));
    let t2 = wrap_pi(0.5 * (crossings[1] + crossings[3] - pi));
    // Two distinct lines: at least 20° apart.
    let sep = {
        let d = (t1 - t2).abs();
        if d > pi / 2.0 { pi - d } else { d }
    };
    if sep < 0.35 {
        return None;
    }
    Some((t1, t2))
}

/// Is `(x, y)` a strict 5×5 maximum of the response (ties broken towards the first in scan
/// order)? The caller keeps `x, y` at least 2 px from the border.
fn is_local_max(resp: &[f32], w: usize, x: usize, y: usize, v: f32) -> bool {
    for dy in 0..5 {
        let yy = y + dy - 2;
        let Some(row) = resp.get(yy * w + x - 2..yy * w + x + 3) else {
            return false;
        };
        for (dx, &u) in row.iter().enumerate() {
            let xx = x + dx - 2;
            if (xx, yy) == (x, y) {
                continue;
            }
            if u > v || (u == v && (yy < y || (yy == y && xx < x))) {
                return false;
            }
        }
    }
    true
}

/// Block length of [`lane_max`] and [`above_spans`].
const SCAN_LANES: usize = 16;

/// The largest value of `v` and 0 (exactly the running maximum, in lanes of [`SCAN_LANES`]).
fn lane_max(v: &[f32]) -> f32 {
    let mut acc = [0.0f32; SCAN_LANES];
    let mut blocks = v.chunks_exact(SCAN_LANES);
    for b in &mut blocks {
        for (a, &x) in acc.iter_mut().zip(b) {
            *a = if x > *a { x } else { *a };
        }
    }
    let mut m = 0.0f32;
    for &x in acc.iter().chain(blocks.remainder()) {
        if x > m {
            m = x;
        }
    }
    m
}

/// The `(index, value)` pairs of `row` with value above `base`, in order: blocks of
/// [`SCAN_LANES`] with none above are skipped after one lane-wise comparison (most of a frame is
/// far below the candidate threshold).
fn above_spans(row: &[f32], base: f32) -> impl Iterator<Item = (usize, &f32)> {
    row.chunks(SCAN_LANES)
        .enumerate()
        .filter(move |(_, b)| match <&[f32; SCAN_LANES]>::try_from(*b) {
            // A whole block as an array: the comparisons become one vector compare.
            Ok(a) => {
                let mut hit = [false; SCAN_LANES];
                for (h, &x) in hit.iter_mut().zip(a.iter()) {
                    *h = x > base;
                }
                hit.iter().fold(false, |acc, &h| acc | h)
            }
            Err(_) => b.iter().any(|&x| x > base),
        })
        .flat_map(move |(k, b)| {
            b.iter()
                .enumerate()
                .filter(move |(_, x)| **x > base)
                .map(move |(i, x)| (k * SCAN_LANES + i, x))
        })
}

/// Local maxima of the response with their line directions. When there are more maxima above the
/// base threshold than [`MAX_CANDIDATES`], a first pass over a 256-bin histogram of their
/// strengths raises the threshold so that only the strongest are examined (bounded work, no
/// per-candidate replacement scans).
pub fn find<'a>(s: &Small<'_>, resp: &[f32], buf: &'a mut [f32]) -> Candidates<'a> {
    let (w, h) = (s.width, s.height);
    let rmax = lane_max(resp);
    let r = RING_RADIUS + 2;
    if !(rmax > 0.0) || w <= 2 * r || h <= 2 * r || resp.len() < w * h {
        return Candidates { buf, n: 0 };
    }
    let base = 0.04 * rmax;
    let at = |x: usize, y: usize| resp.get(y * w + x).copied().unwrap_or(0.0);
    // Pass 1: how many maxima at each strength.
    const BINS: usize = 256;
    let mut hist = [0u32; BINS];
    let bin = |v: f32| ((((v - base) / (rmax - base)) * BINS as f32) as usize).min(BINS - 1);
    // Rows as slices: the common case (below the base threshold) is one compare per pixel.
    let row = |y: usize| resp.get(y * w + r..(y + 1) * w - r).unwrap_or(&[]);
    for y in r..h - r {
        for (i, &v) in above_spans(row(y), base) {
            if is_local_max(resp, w, i + r, y, v) {
                hist[bin(v)] += 1;
            }
        }
    }
    let mut threshold = base;
    let mut above = 0u32;
    for k in (0..BINS).rev() {
        if above + hist[k] > MAX_CANDIDATES as u32 {
            threshold = base + (rmax - base) * (k + 1) as f32 / BINS as f32;
            break;
        }
        above += hist[k];
    }
    // Pass 2: collect, with line directions.
    let circle = Circle::new();
    let mut n = 0usize;
    for y in r..h - r {
        for (i, &v) in above_spans(row(y), base) {
            let x = i + r;
            if !(v >= threshold && is_local_max(resp, w, x, y, v)) {
                continue;
            }
            if n >= MAX_CANDIDATES {
                break;
            }
            // Sub-pixel peak by a separable parabola.
            let par = |a: f32, b: f32, c: f32| {
                let den = a - 2.0 * b + c;
                if den < 0.0 {
                    (0.5 * (a - c) / den).clamp(-0.5, 0.5) as f64
                } else {
                    0.0
                }
            };
            let ox = par(at(x - 1, y), v, at(x + 1, y));
            let oy = par(at(x, y - 1), v, at(x, y + 1));
            let (xs, ys) = (x as f64 + ox, y as f64 + oy);
            // Rings of several radii: small squares need a small ring, blur and an off-centre
            // peak a large one.
            let Some((t1, t2)) = [5.0, 3.5, 7.0, 2.5]
                .iter()
                .find_map(|&rr| line_directions_on(s, &circle, xs, ys, rr))
            else {
                continue;
            };
            let (xf, yf) = s.to_full(xs, ys);
            if let Some(dst) = buf.get_mut(n * FIELDS..n * FIELDS + FIELDS) {
                dst.copy_from_slice(&[xf as f32, yf as f32, v, t1 as f32, t2 as f32]);
                n += 1;
            }
        }
    }
    Candidates { buf, n }
}
