//! The resection problems' hot loop: the normal equations of all pixel blocks in one pass.
//!
//! The sums live in local variables (registers) instead of the solver's accumulator, with the
//! Jacobian unwhitened (whitened once at the end). The points are split into two interleaved
//! halves (even and odd positions, the last point of an odd count apart), each summed in point
//! order, and the halves are added at the end. On hosts ([`SPECIALISE`]) the two halves are
//! computed side by side in [`F2`] lanes (2-wide SIMD where the target has it), in chunks; on
//! bare-metal targets by one scalar loop with two sets of sums (less code). Both do the same
//! operations in the same order, so the results are the same bits on every target.

use nalgebra::{SMatrix, SVector};

use crate::camera::{F2, Lanes};
use crate::lm::{Accumulator, Loss};
use crate::math::Vec3;

/// Whether the hot loops are compiled for speed (points in pairs of SIMD lanes, specialised
/// copies for the common distortion model and for full chunks) rather than size. Bare-metal
/// targets, where `f64` arithmetic is in software and flash is scarce, take the compact form.
/// The results are the same bits either way.
pub(super) const SPECIALISE: bool = !cfg!(target_os = "none");

/// Pairs of points per chunk (see [`sum_blocks`]).
const CHUNK: usize = 4;

/// Jacobian columns of a 2-residual block, each `[∂u, ∂v]`.
pub(super) type Columns<L, const N: usize> = [[L; 2]; N];

/// A problem's residual blocks, per point (or per pair of points in lanes).
pub(super) trait Blocks<const N: usize> {
    /// The whitened residuals `[u, v]` and the (unwhitened) Jacobian columns of the point(s)
    /// `x` (artefact frame) observed at `q`; `None` when a point is not in front of the camera.
    fn block<L: Lanes>(&self, x: [L; 3], q: [L; 2]) -> Option<([L; 2], Columns<L, N>)>;
}

/// `Σ ω JᵀJ` (upper triangle), `Σ ω Jᵀr`, `Σ ρ` and `Σ r²` over blocks (`ω`: robust weight).
#[derive(Clone, Copy)]
pub(super) struct Sums<L, const N: usize> {
    pub h: [[L; N]; N],
    pub g: [L; N],
    pub rho: L,
    pub ss: L,
    pub blocks: usize,
}

impl<L: Lanes, const N: usize> Sums<L, N> {
    #[inline(always)]
    fn new() -> Self {
        let z = L::splat(0.0);
        Sums {
            h: [[z; N]; N],
            g: [z; N],
            rho: z,
            ss: z,
            blocks: 0,
        }
    }

    /// One block (per lane). `ROBUST == false` is least squares (the loss is not looked at).
    #[inline(always)]
    fn add<const ROBUST: bool>(&mut self, loss: Loss, r: [L; 2], j: &Columns<L, N>) {
        let wt = if ROBUST {
            let s2 = r[0] * r[0] + r[1] * r[1];
            let (rho, wt) = s2.map2(|x| loss.rho_weight(x));
            self.rho = self.rho + rho;
            Some(wt)
        } else {
            None
        };
        self.ss = self.ss + r[0] * r[0] + r[1] * r[1];
        for a in 0..N {
            let ja = match wt {
                Some(wt) => [j[a][0] * wt, j[a][1] * wt],
                None => j[a],
            };
            self.g[a] = self.g[a] + ja[0] * r[0] + ja[1] * r[1];
            for b in a..N {
                self.h[a][b] = self.h[a][b] + ja[0] * j[b][0] + ja[1] * j[b][1];
            }
        }
        self.blocks += 1;
    }

    /// Least-squares blocks, entry by entry: the same operations in the same order as `add`
    /// block by block, with less for the compiler to keep in registers at a time.
    #[inline(always)]
    fn add_chunk(&mut self, blocks: &[([L; 2], Columns<L, N>)]) {
        let mut ss = self.ss;
        for (r, _) in blocks {
            ss = ss + r[0] * r[0] + r[1] * r[1];
        }
        self.ss = ss;
        for a in 0..N {
            let mut g = self.g[a];
            for (r, j) in blocks {
                g = g + j[a][0] * r[0] + j[a][1] * r[1];
            }
            self.g[a] = g;
            for b in a..N {
                let mut h = self.h[a][b];
                for (_, j) in blocks {
                    h = h + j[a][0] * j[b][0] + j[a][1] * j[b][1];
                }
                self.h[a][b] = h;
            }
        }
        self.blocks += blocks.len();
    }
}

impl<const N: usize> Sums<F2, N> {
    /// The sums of lane `k`.
    #[inline(always)]
    fn lane(&self, k: usize) -> Sums<f64, N> {
        Sums {
            h: self.h.map(|row| row.map(|x| x.0[k])),
            g: self.g.map(|x| x.0[k]),
            rho: self.rho.0[k],
            ss: self.ss.0[k],
            blocks: self.blocks,
        }
    }
}

impl<const N: usize> Sums<f64, N> {
    /// `(even + odd) + last` entry by entry.
    #[inline(always)]
    fn combine(halves: [&Sums<f64, N>; 2], last: &Sums<f64, N>) -> Self {
        let f = |x0: f64, x1: f64, y: f64| (x0 + x1) + y;
        let [e, o] = halves;
        let mut out = Sums::<f64, N>::new();
        for a in 0..N {
            out.g[a] = f(e.g[a], o.g[a], last.g[a]);
            for b in a..N {
                out.h[a][b] = f(e.h[a][b], o.h[a][b], last.h[a][b]);
            }
        }
        out.rho = f(e.rho, o.rho, last.rho);
        out.ss = f(e.ss, o.ss, last.ss);
        out.blocks = e.blocks + o.blocks + last.blocks;
        out
    }

    /// Add the sums to `acc`, whitening the Jacobian by `w`; `robust` as in [`sum_blocks`].
    #[inline(always)]
    pub fn add_to(&self, acc: &mut Accumulator<N>, w: f64, robust: bool) {
        let w2 = w * w;
        let h = SMatrix::<f64, N, N>::from_fn(|a, b| if a <= b { self.h[a][b] * w2 } else { 0.0 });
        let g = SVector::<f64, N>::from_fn(|a, _| self.g[a] * w);
        let rho = if robust { self.rho } else { self.ss };
        acc.add_sums(&h, &g, 0.5 * rho, self.ss, self.blocks, 2);
    }
}

/// The two points of a pair side by side in lanes.
#[inline(always)]
fn pair_lanes(p: &[[f64; 3]], q: &[[f64; 2]]) -> ([F2; 3], [F2; 2]) {
    let x = |k: usize| F2([p[0][k], p[1][k]]);
    ([x(0), x(1), x(2)], [F2([q[0][0], q[1][0]]), F2([q[0][1], q[1][1]])])
}

/// The sums of `problem`'s blocks over all correspondences (`points[i]` seen at `pixels[i]`), or
/// `None` if a point is not in front of the camera. `ROBUST == false`: least squares (`loss`
/// unused, `rho` not summed). `weights` (per point, relative to the problem's whitening): each
/// block's residuals and Jacobian are multiplied by its weight (a weight of 0 removes the
/// point); `None` is the unweighted loop, untouched, so that unweighted fits keep their bits.
#[inline(always)]
pub(super) fn sum_blocks<B: Blocks<N>, const N: usize, const ROBUST: bool>(
    problem: &B,
    points: &[[f64; 3]],
    pixels: &[[f64; 2]],
    weights: Option<&[f64]>,
    loss: Loss,
) -> Option<Sums<f64, N>> {
    match weights {
        None => sum_blocks_as::<B, N, ROBUST, SPECIALISE, false>(problem, points, pixels, &[], loss),
        Some(w) => sum_blocks_as::<B, N, ROBUST, SPECIALISE, true>(problem, points, pixels, w, loss),
    }
}

/// A block with its residuals and Jacobian columns multiplied by the weight(s) `w`.
#[inline(always)]
fn weigh<L: Lanes, const N: usize>(b: ([L; 2], Columns<L, N>), w: L) -> ([L; 2], Columns<L, N>) {
    let (r, j) = b;
    ([r[0] * w, r[1] * w], j.map(|c| [c[0] * w, c[1] * w]))
}

/// [`sum_blocks`] in lanes (`PAIRED`) or scalar, weighted (`WEIGHTED`, `weights[i]` per point)
/// or not (`weights` unused).
#[inline(always)]
fn sum_blocks_as<B: Blocks<N>, const N: usize, const ROBUST: bool, const PAIRED: bool, const WEIGHTED: bool>(
    problem: &B,
    points: &[[f64; 3]],
    pixels: &[[f64; 2]],
    weights: &[f64],
    loss: Loss,
) -> Option<Sums<f64, N>> {
    let n = points.len().min(pixels.len());
    let n = if WEIGHTED { n.min(weights.len()) } else { n };
    let wt = |i: usize| weights.get(i).copied().unwrap_or(0.0);
    let paired = n - n % 2;
    let (points, pixels) = (&points[..n], &pixels[..n]);
    let halves = if PAIRED {
        let mut pairs = Sums::<F2, N>::new();
        // Blocks of up to CHUNK pairs are computed first and summed after, so that the
        // compiler does not interleave the two (which costs registers and shuffles).
        let z = F2::splat(0.0);
        let mut buf = [([z; 2], [[z; 2]; N]); CHUNK];
        let mut pp = points[..paired].chunks_exact(2).zip(pixels[..paired].chunks_exact(2));
        let mut first = 0;
        loop {
            let mut m = 0;
            for (slot, (p, q)) in buf.iter_mut().zip(pp.by_ref()) {
                let (x, o) = pair_lanes(p, q);
                let b = problem.block(x, o)?;
                *slot = if WEIGHTED {
                    weigh(b, F2([wt(first), wt(first + 1)]))
                } else {
                    b
                };
                first += 2;
                m += 1;
            }
            if ROBUST {
                for (r, j) in &buf[..m] {
                    pairs.add::<true>(loss, *r, j);
                }
            } else if m == CHUNK {
                // A constant length: the compiler unrolls the sums.
                pairs.add_chunk(&buf[..CHUNK]);
            } else {
                pairs.add_chunk(&buf[..m]);
            }
            if m < CHUNK {
                break;
            }
        }
        [pairs.lane(0), pairs.lane(1)]
    } else {
        let mut halves = [Sums::<f64, N>::new(), Sums::<f64, N>::new()];
        for (i, (p, q)) in points[..paired].iter().zip(&pixels[..paired]).enumerate() {
            let b = problem.block([p[0], p[1], p[2]], [q[0], q[1]])?;
            let (r, j) = if WEIGHTED { weigh(b, wt(i)) } else { b };
            halves[i % 2].add::<ROBUST>(loss, r, &j);
        }
        halves
    };
    let mut last = Sums::<f64, N>::new();
    for (p, q) in points[paired..].iter().zip(&pixels[paired..]) {
        let b = problem.block([p[0], p[1], p[2]], [q[0], q[1]])?;
        let (r, j) = if WEIGHTED { weigh(b, wt(paired)) } else { b };
        last.add::<ROBUST>(loss, r, &j);
    }
    Some(Sums::combine([&halves[0], &halves[1]], &last))
}

/// A problem's Jacobian columns split into `N` fitted ones and `E` others (for the covariance of
/// a fit with respect to parameters it holds fixed), per point or pair of points.
pub(super) trait SplitBlocks<const N: usize, const E: usize> {
    /// The (unwhitened) columns of the point(s) `x`; `None` when a point is not in front of the
    /// camera.
    fn columns<L: Lanes>(&self, x: [L; 3]) -> Option<(Columns<L, N>, Columns<L, E>)>;
}

/// `Σ JᵀJ_e` and (if `WITH_H`) the upper triangle of `Σ JᵀJ`.
struct SplitSums<L, const N: usize, const E: usize> {
    x: [[L; E]; N],
    h: [[L; N]; N],
}

impl<L: Lanes, const N: usize, const E: usize> SplitSums<L, N, E> {
    #[inline(always)]
    fn new() -> Self {
        let z = L::splat(0.0);
        SplitSums {
            x: [[z; E]; N],
            h: [[z; N]; N],
        }
    }

    #[inline(always)]
    fn add<const WITH_H: bool>(&mut self, j: &Columns<L, N>, je: &Columns<L, E>) {
        for a in 0..N {
            for e in 0..E {
                self.x[a][e] = self.x[a][e] + (j[a][0] * je[e][0] + j[a][1] * je[e][1]);
            }
            if WITH_H {
                for b in a..N {
                    self.h[a][b] = self.h[a][b] + (j[a][0] * j[b][0] + j[a][1] * j[b][1]);
                }
            }
        }
    }
}

/// `JᵀJ_e` (`N × E`) and, if `WITH_H`, `JᵀJ` (`N × N`, complete) over all points, whitened by
/// `w` and by the per-point `weights` (as in [`sum_blocks`]); `None` if a point is not in front
/// of the camera. Summed as in [`sum_blocks`].
#[inline(always)]
pub(super) fn sum_split<B: SplitBlocks<N, E>, const N: usize, const E: usize, const WITH_H: bool>(
    problem: &B,
    points: &[[f64; 3]],
    weights: Option<&[f64]>,
    w: f64,
) -> Option<(SMatrix<f64, N, E>, SMatrix<f64, N, N>)> {
    match weights {
        None => sum_split_as::<B, N, E, WITH_H, SPECIALISE, false>(problem, points, &[], w),
        Some(ws) => sum_split_as::<B, N, E, WITH_H, SPECIALISE, true>(problem, points, ws, w),
    }
}

/// Columns multiplied by the weight(s) `w`.
#[inline(always)]
fn weigh_columns<L: Lanes, const N: usize, const E: usize>(
    b: (Columns<L, N>, Columns<L, E>),
    w: L,
) -> (Columns<L, N>, Columns<L, E>) {
    let (j, je) = b;
    (j.map(|c| [c[0] * w, c[1] * w]), je.map(|c| [c[0] * w, c[1] * w]))
}

/// [`sum_split`] in lanes (`PAIRED`) or scalar, weighted or not (as [`sum_blocks_as`]).
#[inline(always)]
fn sum_split_as<
    B: SplitBlocks<N, E>,
    const N: usize,
    const E: usize,
    const WITH_H: bool,
    const PAIRED: bool,
    const WEIGHTED: bool,
>(
    problem: &B,
    points: &[[f64; 3]],
    weights: &[f64],
    w: f64,
) -> Option<(SMatrix<f64, N, E>, SMatrix<f64, N, N>)> {
    let points = if WEIGHTED {
        &points[..points.len().min(weights.len())]
    } else {
        points
    };
    let wt = |i: usize| weights.get(i).copied().unwrap_or(0.0);
    let paired = points.len() - points.len() % 2;
    let halves: [SplitSums<f64, N, E>; 2] = if PAIRED {
        let mut pairs = SplitSums::<F2, N, E>::new();
        let z = F2::splat(0.0);
        let mut buf = [([[z; 2]; N], [[z; 2]; E]); CHUNK];
        let mut pp = points[..paired].chunks_exact(2);
        let mut first = 0;
        loop {
            let mut m = 0;
            for (slot, p) in buf.iter_mut().zip(pp.by_ref()) {
                let x = |k: usize| F2([p[0][k], p[1][k]]);
                let b = problem.columns([x(0), x(1), x(2)])?;
                *slot = if WEIGHTED {
                    weigh_columns(b, F2([wt(first), wt(first + 1)]))
                } else {
                    b
                };
                first += 2;
                m += 1;
            }
            for (j, je) in &buf[..m] {
                pairs.add::<WITH_H>(j, je);
            }
            if m < CHUNK {
                break;
            }
        }
        let lane = |k: usize| SplitSums {
            x: pairs.x.map(|row| row.map(|v| v.0[k])),
            h: pairs.h.map(|row| row.map(|v| v.0[k])),
        };
        [lane(0), lane(1)]
    } else {
        let mut halves = [SplitSums::new(), SplitSums::new()];
        for (i, p) in points[..paired].iter().enumerate() {
            let b = problem.columns([p[0], p[1], p[2]])?;
            let (j, je) = if WEIGHTED { weigh_columns(b, wt(i)) } else { b };
            halves[i % 2].add::<WITH_H>(&j, &je);
        }
        halves
    };
    let mut last = SplitSums::<f64, N, E>::new();
    for p in &points[paired..] {
        let b = problem.columns([p[0], p[1], p[2]])?;
        let (j, je) = if WEIGHTED { weigh_columns(b, wt(paired)) } else { b };
        last.add::<WITH_H>(&j, &je);
    }
    let w2 = w * w;
    let [e, o] = &halves;
    let cross = SMatrix::<f64, N, E>::from_fn(|a, k| ((e.x[a][k] + o.x[a][k]) + last.x[a][k]) * w2);
    let h = SMatrix::<f64, N, N>::from_fn(|a, b| {
        let (a, b) = if a <= b { (a, b) } else { (b, a) };
        ((e.h[a][b] + o.h[a][b]) + last.h[a][b]) * w2
    });
    Some((cross, h))
}

// The Jacobian columns of a rotation about a fixed axis, on lanes (the 4-DOF problem and its
// covariance share them).

/// `a × w` for a constant `a` and lanes `w`.
#[inline(always)]
pub(super) fn cross_lanes<L: Lanes>(a: &Vec3, w: &[L; 3]) -> [L; 3] {
    let s = L::splat;
    [
        s(a.y) * w[2] - s(a.z) * w[1],
        s(a.z) * w[0] - s(a.x) * w[2],
        s(a.x) * w[1] - s(a.y) * w[0],
    ]
}

/// `g · c` for the columns `g` of `∂(u, v)/∂X_c`: the derivative of `[u, v]` along `c`.
#[inline(always)]
pub(super) fn along<L: Lanes>(g: &[[L; 2]; 3], c: &[L; 3]) -> [L; 2] {
    [
        g[0][0] * c[0] + g[1][0] * c[1] + g[2][0] * c[2],
        g[0][1] * c[0] + g[1][1] * c[1] + g[2][1] * c[2],
    ]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::Intrinsics;
    use crate::math::Vec3;
    use crate::pose::Pose;
    use crate::rotation::from_euler_xyz;

    /// A 3-column problem built on the camera's projection.
    struct Toy<'a> {
        cam: &'a Intrinsics,
        pose: Pose,
    }

    impl Blocks<3> for Toy<'_> {
        fn block<L: Lanes>(&self, x: [L; 3], q: [L; 2]) -> Option<([L; 2], Columns<L, 3>)> {
            let p = self.cam.project_lanes(&self.pose.r, &self.pose.t_mm, x)?;
            Some(([p.uv[0] - q[0], p.uv[1] - q[1]], p.g))
        }
    }

    impl SplitBlocks<2, 1> for Toy<'_> {
        fn columns<L: Lanes>(&self, x: [L; 3]) -> Option<(Columns<L, 2>, Columns<L, 1>)> {
            let p = self.cam.project_lanes(&self.pose.r, &self.pose.t_mm, x)?;
            Some(([p.g[0], p.g[1]], [p.g[2]]))
        }
    }

    fn bits<const R: usize, const C: usize>(m: &SMatrix<f64, R, C>) -> [[u64; C]; R] {
        core::array::from_fn(|i| core::array::from_fn(|j| m[(i, j)].to_bits()))
    }

    /// The paired (host) and scalar (bare-metal) forms give the same bits.
    #[test]
    fn paired_and_scalar_sums_are_the_same_bits() {
        let cam = Intrinsics {
            k1: -0.1,
            p1: 1e-4,
            ..Intrinsics::pinhole(3000.0, 640.0, 480.0)
        };
        let toy = Toy {
            cam: &cam,
            pose: Pose {
                r: from_euler_xyz(0.1, -0.2, 0.3),
                t_mm: Vec3::new(10.0, -20.0, 2000.0),
            },
        };
        let points: [[f64; 3]; 23] = core::array::from_fn(|i| [(i % 5) as f64 * 40.0, (i / 5) as f64 * 35.0, i as f64]);
        let pixels: [[f64; 2]; 23] = core::array::from_fn(|i| [600.0 + i as f64, 400.0 - i as f64]);
        for n in 0..=23 {
            let (p, q) = (&points[..n], &pixels[..n]);
            for loss in [Loss::Squared, Loss::Huber { delta: 5.0 }] {
                let run = |paired: bool| {
                    let s = match (loss, paired) {
                        (Loss::Squared, true) => sum_blocks_as::<_, 3, false, true, false>(&toy, p, q, &[], loss),
                        (Loss::Squared, false) => sum_blocks_as::<_, 3, false, false, false>(&toy, p, q, &[], loss),
                        (_, true) => sum_blocks_as::<_, 3, true, true, false>(&toy, p, q, &[], loss),
                        (_, false) => sum_blocks_as::<_, 3, true, false, false>(&toy, p, q, &[], loss),
                    }
                    .unwrap();
                    let mut acc = Accumulator::<3>::new(true, loss);
                    s.add_to(&mut acc, 0.5, loss != Loss::Squared);
                    (
                        bits(acc.jtj()),
                        bits(acc.jtr()),
                        acc.cost().to_bits(),
                        acc.sum_squares().to_bits(),
                        acc.block_count(),
                    )
                };
                let (a, b) = (run(true), run(false));
                assert_eq!(a, b, "n = {n}, {loss:?}");
                assert_eq!(a.4, n);
            }
            let (x1, h1) = sum_split_as::<_, 2, 1, true, true, false>(&toy, p, &[], 2.0).unwrap();
            let (x2, h2) = sum_split_as::<_, 2, 1, true, false, false>(&toy, p, &[], 2.0).unwrap();
            assert_eq!((bits(&x1), bits(&h1)), (bits(&x2), bits(&h2)), "n = {n}");
        }
    }
}
