//! Labelling the lattice: which lattice axis is the board's `i`, which sense is `+i`, `+j`.
//!
//! A `cols × rows` board admits eight labellings of a complete lattice (two axis assignments ×
//! two senses each). Three rules cut them down:
//!
//! 1. **Size** — the `i` axis has `cols` corners (both assignments survive only on square boards).
//! 2. **Handedness** — the board frame has `z = x × y` pointing away from the camera, so in the
//!    image (x right, y down) the `i` and `j` directions turn like the image axes:
//!    `cross(e_i, e_j) > 0`. This removes the mirror labellings.
//! 3. **Colour** — square `(i, j)` (towards `-i, -j` from corner `(i, j)`) is black exactly when
//!    `i + j` is even. The vote `S = Σ (-1)^(i+j) (I₋₋ + I₊₊ − I₊₋ − I₋₊)` over all corners, with
//!    `I±±` sampled a quarter lattice step into each of the four squares around a corner, is
//!    negative for a consistent labelling. A 180° turn multiplies `S` by `(-1)^(cols+rows)`, so it
//!    separates the two remaining labellings exactly when `cols + rows` is odd.
//!
//! When more than one labelling survives, the one whose corner `(0, 0)` lies nearest the image's
//! top-left is chosen (a consistent ordering) and the result is flagged ambiguous.
//!
//! **Reversed colours.** When `cols + rows` is even, all four corner squares of the board have one
//! colour, so a board printed negative (white corner squares), or a frame whose contrast is
//! inverted, has no labelling with square `(0, 0)` black: every labelling's vote is positive.
//! Rather than refuse a board every other detector finds, the colour rule is then applied with the
//! colours swapped (square `(0, 0)` white) and the result says so ([`Labelling::inverted`]). Such a
//! board is always also ambiguous (its sum is even), so the measurement path, which refuses
//! ambiguous boards, is unaffected; calibration, which only needs a consistent ordering, gets it.
//! When `cols + rows` is odd one of the two 180°-related labellings always passes the vote, so an
//! inverted frame is labelled from the other corner and cannot be told from a normal one.

use super::candidates::Small;
use super::grid::Lattice;
use super::{Board, ChessboardError};

/// A labelled corner before refinement.
#[derive(Clone, Copy, Debug, Default)]
pub struct Labelled {
    /// Position before refinement, full-frame px.
    pub x: f64,
    /// Position before refinement, full-frame px.
    pub y: f64,
    /// Lattice vector towards `i + 1`, px.
    pub a_i: (f64, f64),
    /// Lattice vector towards `j + 1`, px.
    pub a_j: (f64, f64),
    /// True when no candidate was detected here and the position was predicted from the
    /// neighbours (a failed fit then means the corner is hidden, not that the fit is bad).
    pub predicted: bool,
}

/// The labelled board: a view of the lattice through the chosen labelling (no copy, so no
/// storage beyond the lattice's own).
pub struct Labelling<'a> {
    lat: &'a Lattice<'a>,
    map: Map,
    board: Board,
    /// Whether the labelling is only unique up to a board symmetry.
    pub ambiguous: bool,
    /// Whether the colour rule held only with the colours swapped (square `(0, 0)` white): a board
    /// printed negative or an inverted frame (see the module documentation).
    pub inverted: bool,
    /// Which lattice vectors [`Labelling::corner`] reports (they set the refinement's start
    /// directions and window size).
    pub vectors: Vectors,
}

/// The lattice vectors a labelled corner carries into the refinement.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Vectors {
    /// The growth vectors' directions at the lengths of the differences of the neighbours'
    /// final positions inside the window (central, one-sided on the border). The lengths set the
    /// refinement window and are a property of the lattice, the same under any exact symmetry of
    /// the pixel grid, so a rotated or mirrored frame gets the same windows. The directions only
    /// start the fit's line angles, which it fits; the growth's are kept because the central
    /// differences' directions, measured on the real sets, start some knife-edge fits into other
    /// local outcomes (a board found upright that the growth start refuses, whose oblique corners
    /// under 3 px blur are more than 1 px off: `docs/notes/issue10-lattice-window.md`). The
    /// default.
    Lattice,
    /// The step each cell was reached by during growth (depends on the seed and the
    /// breadth-first order, so on the image's orientation): the second start the detector tries
    /// when a fit from the first fails.
    Growth,
}

impl Labelling<'_> {
    /// Corner `(i, j)` before refinement, if it is on the board.
    pub fn corner(&self, i: usize, j: usize) -> Option<Labelled> {
        if i >= self.board.cols || j >= self.board.rows {
            return None;
        }
        let m = self.map;
        let (u, v) = m.cell(self.lat, self.board, i, j);
        let cell = self.lat.cell(u, v)?;
        let (a_u, a_v) = match self.vectors {
            Vectors::Lattice => {
                // Lengths from the lattice, directions from the growth (see `Vectors`).
                let (cu, cv) = self.lat.central_vectors(u, v, cell);
                (rescale(cell.a_u, cu), rescale(cell.a_v, cv))
            }
            Vectors::Growth => (cell.a_u, cell.a_v),
        };
        let (ai, aj) = if m.swap { (a_v, a_u) } else { (a_u, a_v) };
        Some(Labelled {
            x: cell.x,
            y: cell.y,
            a_i: (ai.0 * m.si as f64, ai.1 * m.si as f64),
            a_j: (aj.0 * m.sj as f64, aj.1 * m.sj as f64),
            predicted: cell.cand.is_none(),
        })
    }

    /// The lattice lines trimmed by the window stage, expressed on the board's sides: which
    /// lattice axis is `i` and which sense is `+i` is this labelling's choice.
    pub fn trim_in_board_frame(&self, t: super::window::LatticeTrim) -> super::TrimmedLines {
        let m = self.map;
        let (i_lo_hi, j_lo_hi) = if m.swap {
            ((t.v_low, t.v_high), (t.u_low, t.u_high))
        } else {
            ((t.u_low, t.u_high), (t.v_low, t.v_high))
        };
        let orient = |(lo, hi): (u8, u8), s: i32| if s > 0 { (lo, hi) } else { (hi, lo) };
        let (minus_i, plus_i) = orient(i_lo_hi, m.si);
        let (minus_j, plus_j) = orient(j_lo_hi, m.sj);
        super::TrimmedLines {
            minus_i,
            plus_i,
            minus_j,
            plus_j,
        }
    }

    /// Corners backed by a detected candidate.
    pub fn detected(&self) -> usize {
        self.lat.detected()
    }
}

/// `dir` scaled to the length of `len` (`dir` itself when either is degenerate).
fn rescale(dir: (f64, f64), len: (f64, f64)) -> (f64, f64) {
    let (d, l) = (
        crate::math::sqrt(dir.0 * dir.0 + dir.1 * dir.1),
        crate::math::sqrt(len.0 * len.0 + len.1 * len.1),
    );
    if d > 0.0 && l.is_finite() && l > 0.0 {
        (dir.0 * l / d, dir.1 * l / d)
    } else {
        dir
    }
}

#[derive(Clone, Copy)]
struct Map {
    swap: bool,
    si: i32,
    sj: i32,
}

impl Map {
    /// Lattice cell of corner (i, j).
    fn cell(&self, lat: &Lattice<'_>, board: Board, i: usize, j: usize) -> (i32, i32) {
        let (i, j) = (i as i32, j as i32);
        let (cols, rows) = (board.cols as i32, board.rows as i32);
        let ii = if self.si > 0 { i } else { cols - 1 - i };
        let jj = if self.sj > 0 { j } else { rows - 1 - j };
        if self.swap {
            (lat.umin + jj, lat.vmin + ii)
        } else {
            (lat.umin + ii, lat.vmin + jj)
        }
    }
}

fn quadrant_vote(s: &Small<'_>, x: f64, y: f64, ai: (f64, f64), aj: (f64, f64)) -> Option<(f64, f64)> {
    let d = s.d as f64;
    let sample = |fx: f64, fy: f64| {
        let (xs, ys) = s.to_small(x + fx, y + fy);
        s.bilinear(xs, ys)
    };
    let (px, py) = (0.25 * (ai.0 + aj.0), 0.25 * (ai.1 + aj.1));
    let (qx, qy) = (0.25 * (ai.0 - aj.0), 0.25 * (ai.1 - aj.1));
    let mm = sample(-px, -py);
    let pp = sample(px, py);
    let pm = sample(qx, qy);
    let mp = sample(-qx, -qy);
    let _ = d;
    let v = mm + pp - pm - mp;
    if v.is_finite() { Some((v, v.abs())) } else { None }
}

/// Assign `(i, j)` to every lattice cell.
pub fn label<'a>(lat: &'a Lattice<'a>, board: Board, small: &Small<'_>) -> Result<Labelling<'a>, ChessboardError> {
    let (mut found, mut n) = survivors(lat, board, small, 1.0)?;
    let mut inverted = false;
    if n == 0 {
        (found, n) = survivors(lat, board, small, -1.0)?;
        inverted = n > 0;
    }
    if n == 0 {
        return Err(ChessboardError::NotFound);
    }
    let mut best = 0;
    for k in 1..n {
        if let (Some((_, a)), Some((_, b))) = (found[k], found[best])
            && a < b
        {
            best = k;
        }
    }
    let Some((m, _)) = found[best] else {
        return Err(ChessboardError::NotFound);
    };
    let out = Labelling {
        lat,
        map: m,
        board,
        ambiguous: n > 1,
        inverted,
        vectors: Vectors::Lattice,
    };
    // Every corner of the board must be a lattice cell (guaranteed by the size check; kept as a
    // typed error rather than an assumption).
    for j in 0..board.rows {
        for i in 0..board.cols {
            out.corner(i, j).ok_or(ChessboardError::NotFound)?;
        }
    }
    Ok(out)
}

/// Up to eight labellings with the top-left key of their corner `(0, 0)`.
type Survivors = [Option<(Map, f64)>; 8];

/// The labellings that pass the size, handedness and colour rules, with `polarity` 1 for square
/// `(0, 0)` black (the pinned convention) and −1 for square `(0, 0)` white, each with the
/// top-left key of its corner `(0, 0)`; `Err` when the lattice lacks a board corner.
fn survivors(
    lat: &Lattice<'_>,
    board: Board,
    small: &Small<'_>,
    polarity: f64,
) -> Result<(Survivors, usize), ChessboardError> {
    let mut survivors: [Option<(Map, f64)>; 8] = [None; 8];
    let mut n = 0;
    for swap in [false, true] {
        let (nu, nv) = if swap {
            (board.rows, board.cols)
        } else {
            (board.cols, board.rows)
        };
        if lat.nu() != nu || lat.nv() != nv {
            continue;
        }
        for si in [1, -1] {
            for sj in [1, -1] {
                let m = Map { swap, si, sj };
                // Handedness from the lattice vectors at corner (0, 0) → (1, 0) and (0, 1).
                let p = |i: usize, j: usize| {
                    let (u, v) = m.cell(lat, board, i, j);
                    lat.cell(u, v)
                };
                let (Some(c00), Some(c10), Some(c01)) = (p(0, 0), p(1, 0), p(0, 1)) else {
                    return Err(ChessboardError::NotFound);
                };
                let ei = (c10.x - c00.x, c10.y - c00.y);
                let ej = (c01.x - c00.x, c01.y - c00.y);
                if ei.0 * ej.1 - ei.1 * ej.0 <= 0.0 {
                    continue;
                }
                // Colour vote.
                let (mut vote, mut total) = (0.0, 0.0);
                for j in 0..board.rows {
                    for i in 0..board.cols {
                        let (u, v) = m.cell(lat, board, i, j);
                        let Some(cell) = lat.cell(u, v) else { continue };
                        let c = cell;
                        let (ai, aj) = if swap {
                            (cell.a_v, cell.a_u)
                        } else {
                            (cell.a_u, cell.a_v)
                        };
                        let ai = (ai.0 * si as f64, ai.1 * si as f64);
                        let aj = (aj.0 * sj as f64, aj.1 * sj as f64);
                        if let Some((vv, av)) = quadrant_vote(small, c.x, c.y, ai, aj) {
                            let sign = if (i + j) % 2 == 0 { polarity } else { -polarity };
                            vote += sign * vv;
                            total += av;
                        }
                    }
                }
                // Consistent colour: clearly negative vote (at least half the total agrees).
                if total > 0.0 && vote < -0.5 * total {
                    survivors[n] = Some((m, c00.x + c00.y));
                    n += 1;
                }
            }
        }
    }
    Ok((survivors, n))
}
