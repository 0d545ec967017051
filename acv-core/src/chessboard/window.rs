//! The board-sized window of a larger lattice.
//!
//! A board printed to its edge (no white margin) has no margin between its outer squares and the
//! background, so the outer squares' edges meet the background in L- and T-junctions that the
//! X-junction response can pass; the lattice then grows one line past the board on such a side.
//! This stage decides, from the junctions themselves, which `cols × rows` part is the board:
//!
//! - an inner corner is an **X-junction**: its four quadrants alternate, dark–light–dark–light,
//!   so every pair of neighbouring quadrants differs by the board's contrast and each pair of
//!   opposite quadrants agrees;
//! - a point on the board's edge has one or two quadrants on the background, which is in general
//!   not the colour the chessboard would continue with: a neighbouring pair agrees or an opposite
//!   pair differs.
//!
//! The **X-evidence** of a lattice point is `min(neighbouring differences) − max(opposite
//! differences)` of its four quadrant means (sampled a quarter lattice step into each square on
//! the working image), divided by the median of that figure over the lattice's interior (the
//! cells that every candidate window keeps): about 1 at a real inner corner, about 0 or below at
//! an L/T junction. A line's evidence is the mean over its cells. Every placement of the board
//! (both orientations, every offset) is scored by the evidence of the lines it trims; the one
//! trimming least is kept when (a) every line it trims is clearly not X-junctions (evidence below
//! [`X_LINE`]) and (b) every other placement trims at least [`MARGIN`] more evidence. If the
//! least-trimming placement trims X-junction lines the lattice really is larger than the board
//! (another board size, two boards): `WrongSize`. If two placements are about as good:
//! `AmbiguousWindow`. Never a guess.

use super::candidates::Small;
use super::grid::Lattice;
use super::{Board, ChessboardError};

/// A line whose mean X-evidence reaches this is a line of inner corners and is never trimmed.
pub const X_LINE: f64 = 0.5;
/// The chosen placement must trim at least this much less X-evidence than any other.
pub const MARGIN: f64 = 0.5;

/// Lattice lines trimmed from the grown lattice at each of its sides (lattice axes `u`, `v`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct LatticeTrim {
    /// Lines removed below `umin`.
    pub u_low: u8,
    /// Lines removed above `umax`.
    pub u_high: u8,
    /// Lines removed below `vmin`.
    pub v_low: u8,
    /// Lines removed above `vmax`.
    pub v_high: u8,
}

/// The X-evidence (not yet normalised) of the lattice cell at `(u, v)`, or `None` when its
/// quadrants are outside the working image.
fn x_evidence(lat: &Lattice<'_>, small: &Small<'_>, u: i32, v: i32) -> Option<f64> {
    let c = lat.cell(u, v)?;
    let q = |su: f64, sv: f64| {
        let x = c.x + 0.25 * (su * c.a_u.0 + sv * c.a_v.0);
        let y = c.y + 0.25 * (su * c.a_u.1 + sv * c.a_v.1);
        let (xs, ys) = small.to_small(x, y);
        small.bilinear(xs, ys)
    };
    // The four quadrants in cyclic order around the point.
    let qs = [q(-1.0, -1.0), q(1.0, -1.0), q(1.0, 1.0), q(-1.0, 1.0)];
    if qs.iter().any(|v| !v.is_finite()) {
        return None;
    }
    let mut neighbour_min = f64::INFINITY;
    for k in 0..4 {
        neighbour_min = neighbour_min.min((qs[k] - qs[(k + 1) % 4]).abs());
    }
    let opposite_max = (qs[0] - qs[2]).abs().max((qs[1] - qs[3]).abs());
    Some(neighbour_min - opposite_max)
}

/// Mean X-evidence of the cells of one lattice line (`along_u`: the line of fixed `v = k`,
/// else of fixed `u = k`), normalised by `reference`. Cells outside the image count as 0 (no
/// evidence of an X-junction).
fn line_evidence(lat: &Lattice<'_>, small: &Small<'_>, along_u: bool, k: i32, reference: f64) -> f64 {
    let (lo, hi) = if along_u {
        (lat.umin, lat.umax)
    } else {
        (lat.vmin, lat.vmax)
    };
    let mut sum = 0.0;
    for t in lo..=hi {
        let (u, v) = if along_u { (t, k) } else { (k, t) };
        sum += x_evidence(lat, small, u, v).unwrap_or(0.0);
    }
    sum / ((hi - lo + 1) as f64 * reference)
}

/// The median X-evidence over the cells in `[u0, u1] × [v0, v1]` (at most 256 sampled evenly).
fn median_evidence(lat: &Lattice<'_>, small: &Small<'_>, u: (i32, i32), v: (i32, i32)) -> Option<f64> {
    let mut vals = [0.0f64; 256];
    let mut n = 0;
    let total = ((u.1 - u.0 + 1) * (v.1 - v.0 + 1)) as usize;
    let stride = total.div_ceil(256).max(1);
    let mut idx = 0usize;
    for vv in v.0..=v.1 {
        for uu in u.0..=u.1 {
            if idx.is_multiple_of(stride)
                && n < vals.len()
                && let Some(e) = x_evidence(lat, small, uu, vv)
            {
                vals[n] = e;
                n += 1;
            }
            idx += 1;
        }
    }
    if n == 0 {
        return None;
    }
    let s = &mut vals[..n];
    s.sort_unstable_by(|a, b| a.total_cmp(b));
    Some(s[n / 2])
}

/// Choose the `board`-sized window of a lattice that is larger than the board (see the module
/// documentation). Returns the lattice narrowed to the window and the lines trimmed; a lattice
/// that already has the board's size is returned unchanged.
pub fn choose<'a>(
    mut lat: Lattice<'a>,
    board: Board,
    small: &Small<'_>,
) -> Result<(Lattice<'a>, LatticeTrim), ChessboardError> {
    let (nu, nv) = (lat.nu(), lat.nv());
    if (nu == board.cols && nv == board.rows) || (nu == board.rows && nv == board.cols) {
        return Ok((lat, LatticeTrim::default()));
    }
    let wrong = ChessboardError::WrongSize {
        found_cols: nu,
        found_rows: nv,
    };
    // The interior every placement keeps: `min(cols, rows)` is the shortest a kept side can be.
    let keep = board.cols.min(board.rows);
    let core_u = (lat.umax - keep as i32 + 1, lat.umin + keep as i32 - 1);
    let core_v = (lat.vmax - keep as i32 + 1, lat.vmin + keep as i32 - 1);
    // (On an elongated board the orientations keep no common interior: then the whole lattice,
    // whose majority of cells are still inner corners with at most two extra lines per axis.)
    let reference = if core_u.0 <= core_u.1 && core_v.0 <= core_v.1 {
        median_evidence(&lat, small, core_u, core_v)
    } else {
        median_evidence(&lat, small, (lat.umin, lat.umax), (lat.vmin, lat.vmax))
    };
    let Some(reference) = reference.filter(|r| *r > 0.0) else {
        return Err(wrong);
    };
    // Evidence per line (at most MAX_SIDE + extra lines per axis).
    const LINES: usize = super::MAX_SIDE + 2 * super::grid::MAX_EXTRA_LINES;
    let mut eu = [0.0f64; LINES];
    let mut ev = [0.0f64; LINES];
    if nu > LINES || nv > LINES {
        return Err(wrong);
    }
    for (k, e) in eu.iter_mut().enumerate().take(nu) {
        *e = line_evidence(&lat, small, false, lat.umin + k as i32, reference);
    }
    for (k, e) in ev.iter_mut().enumerate().take(nv) {
        *e = line_evidence(&lat, small, true, lat.vmin + k as i32, reference);
    }
    // Every placement: (trimmed evidence, largest trimmed line, trim).
    let mut best: Option<(f64, f64, LatticeTrim)> = None;
    let mut second = f64::INFINITY;
    for (tu, tv) in [(board.cols, board.rows), (board.rows, board.cols)] {
        if nu < tu || nv < tv {
            continue;
        }
        for ou in 0..=(nu - tu) {
            for ov in 0..=(nv - tv) {
                let trim = LatticeTrim {
                    u_low: ou as u8,
                    u_high: (nu - tu - ou) as u8,
                    v_low: ov as u8,
                    v_high: (nv - tv - ov) as u8,
                };
                if best.is_some_and(|(_, _, t)| t == trim) {
                    continue; // a square board: both orientations give the same placements
                }
                let trimmed = eu[..ou]
                    .iter()
                    .chain(&eu[ou + tu..nu])
                    .chain(&ev[..ov])
                    .chain(&ev[ov + tv..nv]);
                let (mut sum, mut worst) = (0.0, f64::NEG_INFINITY);
                for &e in trimmed {
                    sum += e;
                    worst = worst.max(e);
                }
                match best {
                    Some((b, _, _)) if sum >= b => second = second.min(sum),
                    _ => {
                        if let Some((b, _, _)) = best {
                            second = second.min(b);
                        }
                        best = Some((sum, worst, trim));
                    }
                }
            }
        }
    }
    let Some((sum, worst, trim)) = best else {
        return Err(wrong);
    };
    if worst >= X_LINE {
        return Err(wrong);
    }
    if second < sum + MARGIN {
        return Err(ChessboardError::AmbiguousWindow {
            found_cols: nu,
            found_rows: nv,
        });
    }
    lat.umin += trim.u_low as i32;
    lat.umax -= trim.u_high as i32;
    lat.vmin += trim.v_low as i32;
    lat.vmax -= trim.v_high as i32;
    // The window must be complete.
    let mut filled = 0;
    for v in lat.vmin..=lat.vmax {
        for u in lat.umin..=lat.umax {
            if lat.cell(u, v).is_some() {
                filled += 1;
            }
        }
    }
    if filled < board.corners() || lat.detected() < 9 {
        return Err(ChessboardError::PartiallyVisible {
            found: filled,
            expected: board.corners(),
        });
    }
    Ok((lat, trim))
}
