//! Growing the corner lattice from the candidates.
//!
//! A seed (tried in order of response) finds its neighbours along its own two line directions —
//! on a chessboard the grid lines run from corner to corner. Its lattice vectors `a_u`, `a_v` are
//! the displacements to those neighbours. Then breadth first: every lattice cell predicts its
//! four neighbours at `p ± a_u`, `p ± a_v`; the nearest unused candidate within 30 % of the
//! shorter lattice vector, whose own line directions agree with the lattice vectors within 17°,
//! is taken, and it inherits the lattice vectors with the one along the step replaced by the step
//! itself — so the prediction follows perspective and distortion gradually across the board.

use super::candidates::{Candidates, MAX_CANDIDATES, Small};
use super::{Board, ChessboardError, MAX_SIDE};

/// Side of the lattice map: any board fits whatever corner the seed is.
pub const GRID: usize = 2 * MAX_SIDE - 1;
const CENTRE: i32 = (MAX_SIDE - 1) as i32;
/// Per cell: candidate index (−1 empty, −2 predicted without a candidate), x, y, a_u, a_v.
const CELL_FIELDS: usize = 7;
const EMPTY: f32 = -1.0;
const PREDICTED: f32 = -2.0;

/// Scratch `f32`s the lattice needs.
pub const fn scratch_len() -> usize {
    GRID * GRID * CELL_FIELDS + 2 * GRID * GRID
}

/// The lattice found: a map from cells `(u, v)` to corner positions plus local lattice vectors.
pub struct Lattice<'a> {
    buf: &'a [f32],
    /// Cell bounds (inclusive), in lattice coordinates.
    pub umin: i32,
    /// See `umin`.
    pub umax: i32,
    /// See `umin`.
    pub vmin: i32,
    /// See `umin`.
    pub vmax: i32,
}

/// A filled lattice cell.
#[derive(Clone, Copy, Debug)]
pub struct Cell {
    /// The candidate, or `None` for a corner predicted from its neighbours (no candidate was
    /// detected there, e.g. under glare); the refinement decides whether a corner is really there.
    pub cand: Option<usize>,
    /// Position, full-frame px.
    pub x: f64,
    /// Position, full-frame px.
    pub y: f64,
    /// Lattice vector towards `u + 1`, full-frame px.
    pub a_u: (f64, f64),
    /// Lattice vector towards `v + 1`, full-frame px.
    pub a_v: (f64, f64),
}

fn slot(u: i32, v: i32) -> Option<usize> {
    let (x, y) = (u + CENTRE, v + CENTRE);
    if x < 0 || y < 0 || x as usize >= GRID || y as usize >= GRID {
        return None;
    }
    Some(y as usize * GRID + x as usize)
}

fn read(map: &[f32], u: i32, v: i32) -> Option<Cell> {
    let s = slot(u, v)? * CELL_FIELDS;
    let f = map.get(s..s + CELL_FIELDS)?;
    if f[0] == EMPTY {
        return None;
    }
    Some(Cell {
        cand: if f[0] >= 0.0 { Some(f[0] as usize) } else { None },
        x: f[1] as f64,
        y: f[2] as f64,
        a_u: (f[3] as f64, f[4] as f64),
        a_v: (f[5] as f64, f[6] as f64),
    })
}

/// Store a cell; true if it was stored (its slot is inside the map).
fn write(map: &mut [f32], u: i32, v: i32, c: &Cell) -> bool {
    if let Some(sl) = slot(u, v)
        && let Some(f) = map.get_mut(sl * CELL_FIELDS..sl * CELL_FIELDS + CELL_FIELDS)
    {
        let k = match c.cand {
            Some(k) => k as f32,
            None => PREDICTED,
        };
        f.copy_from_slice(&[
            k,
            c.x as f32,
            c.y as f32,
            c.a_u.0 as f32,
            c.a_u.1 as f32,
            c.a_v.0 as f32,
            c.a_v.1 as f32,
        ]);
        true
    } else {
        false
    }
}

/// Which candidates a lattice being grown holds: one bit per candidate, set when a cell with it
/// is written (cells are written once, into empty slots, and never cleared during a growth), so
/// "used" is a bit test instead of a scan over the map's cells.
#[derive(Clone, Copy)]
struct Used([u32; MAX_CANDIDATES.div_ceil(32)]);

impl Used {
    fn new() -> Self {
        Used([0; MAX_CANDIDATES.div_ceil(32)])
    }
    fn set(&mut self, k: usize) {
        if let Some(w) = self.0.get_mut(k / 32) {
            *w |= 1 << (k % 32);
        }
    }
    fn get(&self, k: usize) -> bool {
        self.0.get(k / 32).is_some_and(|w| w & (1 << (k % 32)) != 0)
    }
    /// Candidates in both sets.
    fn common(&self, other: &Used) -> usize {
        self.0
            .iter()
            .zip(&other.0)
            .map(|(a, b)| (a & b).count_ones() as usize)
            .sum()
    }
    /// Number of candidates in the set.
    fn count(&self) -> usize {
        self.0.iter().map(|w| w.count_ones() as usize).sum()
    }
    /// Add every candidate of `other`.
    fn union(&mut self, other: &Used) {
        for (a, b) in self.0.iter_mut().zip(&other.0) {
            *a |= b;
        }
    }
}

impl Lattice<'_> {
    /// The cell at `(u, v)`, if filled.
    pub fn cell(&self, u: i32, v: i32) -> Option<Cell> {
        read(self.buf, u, v)
    }
    /// Number of filled cells backed by a detected candidate (not predicted).
    pub fn detected(&self) -> usize {
        let mut n = 0;
        for v in self.vmin..=self.vmax {
            for u in self.umin..=self.umax {
                if self.cell(u, v).is_some_and(|c| c.cand.is_some()) {
                    n += 1;
                }
            }
        }
        n
    }
    /// Extent along `u`.
    pub fn nu(&self) -> usize {
        (self.umax - self.umin + 1) as usize
    }
    /// Extent along `v`.
    pub fn nv(&self) -> usize {
        (self.vmax - self.vmin + 1) as usize
    }
    /// The lattice vectors of cell `(u, v)` from its neighbours' final positions inside the
    /// bounds: central differences, one-sided on the border (the growth vectors of `c` when a
    /// line has a single cell). Growth sets a cell's vectors from the step it came in by, which
    /// depends on the seed and the breadth-first order — not on the image alone — so the same
    /// board rotated or mirrored would get other vectors and with them another refinement
    /// window; these differences are a property of the lattice, the same under any exact
    /// symmetry of the pixel grid.
    pub fn central_vectors(&self, u: i32, v: i32, c: Cell) -> ((f64, f64), (f64, f64)) {
        let inside = |uu: i32, vv: i32| {
            if uu < self.umin || uu > self.umax || vv < self.vmin || vv > self.vmax {
                None
            } else {
                self.cell(uu, vv)
            }
        };
        let diff = |a: Option<Cell>, b: Option<Cell>, k: f64| a.zip(b).map(|(a, b)| ((b.x - a.x) / k, (b.y - a.y) / k));
        let here = Some(c);
        let (um, up, vm, vp) = (inside(u - 1, v), inside(u + 1, v), inside(u, v - 1), inside(u, v + 1));
        let a_u = diff(um, up, 2.0)
            .or(diff(here, up, 1.0))
            .or(diff(um, here, 1.0))
            .unwrap_or(c.a_u);
        let a_v = diff(vm, vp, 2.0)
            .or(diff(here, vp, 1.0))
            .or(diff(vm, here, 1.0))
            .unwrap_or(c.a_v);
        (a_u, a_v)
    }
}

fn angle_diff_mod_pi(a: f64, b: f64) -> f64 {
    let pi = core::f64::consts::PI;
    let mut d = (a - b) % pi;
    if d < 0.0 {
        d += pi;
    }
    if d > pi / 2.0 { pi - d } else { d }
}

fn dir_of(v: (f64, f64)) -> f64 {
    crate::math::atan2(v.1, v.0)
}

/// Do the candidate's two lines match the two lattice directions (in either pairing)?
fn lines_match(c: &super::candidates::Candidate, au: (f64, f64), av: (f64, f64), tol: f64) -> bool {
    let (du, dv) = (dir_of(au), dir_of(av));
    let straight = angle_diff_mod_pi(c.theta1, du) < tol && angle_diff_mod_pi(c.theta2, dv) < tol;
    let crossed = angle_diff_mod_pi(c.theta2, du) < tol && angle_diff_mod_pi(c.theta1, dv) < tol;
    straight || crossed
}

const LINE_TOL: f64 = 0.3;

/// Nearest unused candidate to `(px, py)` within `radius` whose lines match the lattice vectors.
#[allow(clippy::too_many_arguments)]
fn nearest(
    cands: &Candidates<'_>,
    used: &Used,
    px: f64,
    py: f64,
    radius: f64,
    au: (f64, f64),
    av: (f64, f64),
    line_tol: f64,
) -> Option<usize> {
    let mut best = None;
    let mut best_d2 = radius * radius;
    for k in 0..cands.len() {
        let c = cands.get(k);
        let d2 = (c.x - px) * (c.x - px) + (c.y - py) * (c.y - py);
        if d2 < best_d2 && lines_match(&c, au, av, line_tol) && !used.get(k) {
            best_d2 = d2;
            best = Some(k);
        }
    }
    best
}

/// The seed's neighbour along direction `theta` (either sense `sign`).
fn seed_neighbour(cands: &Candidates<'_>, seed: usize, theta: f64, sign: f64) -> Option<(f64, f64)> {
    let s = cands.get(seed);
    let (dx, dy) = (crate::math::cos(theta) * sign, crate::math::sin(theta) * sign);
    let mut best: Option<(f64, (f64, f64))> = None;
    for k in 0..cands.len() {
        if k == seed {
            continue;
        }
        let c = cands.get(k);
        let (vx, vy) = (c.x - s.x, c.y - s.y);
        let along = vx * dx + vy * dy;
        let across = (vx * dy - vy * dx).abs();
        // Within ~12° of the line, and with the same pair of line directions (±17°).
        if along <= 2.0 || across > 0.2 * along {
            continue;
        }
        let same = (angle_diff_mod_pi(c.theta1, s.theta1) < LINE_TOL
            && angle_diff_mod_pi(c.theta2, s.theta2) < LINE_TOL)
            || (angle_diff_mod_pi(c.theta1, s.theta2) < LINE_TOL && angle_diff_mod_pi(c.theta2, s.theta1) < LINE_TOL);
        if !same {
            continue;
        }
        if best.is_none_or(|(d, _)| along < d) {
            best = Some((along, (vx, vy)));
        }
    }
    best.map(|(_, v)| v)
}

fn clear(buf: &mut [f32]) {
    for (k, v) in buf.iter_mut().enumerate() {
        *v = if k % CELL_FIELDS == 0 { EMPTY } else { 0.0 };
    }
}

fn norm(v: (f64, f64)) -> f64 {
    crate::math::sqrt(v.0 * v.0 + v.1 * v.1)
}

/// Grow a lattice from one seed; returns the number of cells filled, the bounds and the
/// candidates it holds.
fn grow_from(
    cands: &Candidates<'_>,
    resp: &Small<'_>,
    seed: usize,
    map: &mut [f32],
    queue: &mut [f32],
) -> Option<(usize, [i32; 4], Used)> {
    let s = cands.get(seed);
    let pick = |t: f64| {
        let f = seed_neighbour(cands, seed, t, 1.0);
        let b = seed_neighbour(cands, seed, t, -1.0);
        match (f, b) {
            (Some(f), _) => Some(f),
            (None, Some(b)) => Some((-b.0, -b.1)),
            _ => None,
        }
    };
    let au = pick(s.theta1)?;
    let av = pick(s.theta2)?;
    clear(map);
    let mut used = Used::new();
    let cell = Cell {
        cand: Some(seed),
        x: s.x,
        y: s.y,
        a_u: au,
        a_v: av,
    };
    if write(map, 0, 0, &cell) {
        used.set(seed);
    }
    let (mut head, mut tail) = (0usize, 0usize);
    let push = |queue: &mut [f32], tail: &mut usize, u: i32, v: i32| {
        if let Some(q) = queue.get_mut(*tail * 2..*tail * 2 + 2) {
            q[0] = u as f32;
            q[1] = v as f32;
            *tail += 1;
        }
    };
    push(queue, &mut tail, 0, 0);
    let mut bounds = [0i32; 4];
    let mut filled = 1usize;
    while head < tail {
        let (u, v) = match queue.get(head * 2..head * 2 + 2) {
            Some(q) => (q[0] as i32, q[1] as i32),
            None => break,
        };
        head += 1;
        let Some(c) = read(map, u, v) else { continue };
        for (du, dv) in [(1i32, 0i32), (-1, 0), (0, 1), (0, -1)] {
            let (nu, nv) = (u + du, v + dv);
            if slot(nu, nv).is_none() || read(map, nu, nv).is_some() {
                continue;
            }
            // Keep the lattice within one board's size in each direction.
            let (lo_u, hi_u) = (bounds[0].min(nu), bounds[1].max(nu));
            let (lo_v, hi_v) = (bounds[2].min(nv), bounds[3].max(nv));
            if (hi_u - lo_u) as usize >= MAX_SIDE || (hi_v - lo_v) as usize >= MAX_SIDE {
                continue;
            }
            let px = c.x + du as f64 * c.a_u.0 + dv as f64 * c.a_v.0;
            let py = c.y + du as f64 * c.a_u.1 + dv as f64 * c.a_v.1;
            let radius = 0.3 * norm(c.a_u).min(norm(c.a_v));
            let Some(k) = nearest(cands, &used, px, py, radius, c.a_u, c.a_v, LINE_TOL) else {
                continue;
            };
            let n = cands.get(k);
            let sign = (du + dv) as f64;
            let step = ((n.x - c.x) * sign, (n.y - c.y) * sign);
            let (a_u, a_v) = if du != 0 { (step, c.a_v) } else { (c.a_u, step) };
            let cell = Cell {
                cand: Some(k),
                x: n.x,
                y: n.y,
                a_u,
                a_v,
            };
            if write(map, nu, nv, &cell) {
                used.set(k);
            }
            bounds = [lo_u, hi_u, lo_v, hi_v];
            filled += 1;
            push(queue, &mut tail, nu, nv);
        }
    }
    // Second pass over the holes inside the bounds: predict from both sides (or from the
    // parallelogram of three neighbours at a lattice corner), match with relaxed tolerances —
    // glare and blur weaken some corners' line estimates — and, if no candidate is there at all,
    // keep the prediction itself: the sub-pixel fit then decides whether a corner is there.
    loop {
        let mut added = false;
        for v in bounds[2]..=bounds[3] {
            for u in bounds[0]..=bounds[1] {
                if read(map, u, v).is_some() {
                    continue;
                }
                let cell = |uu: i32, vv: i32| read(map, uu, vv);
                let mut pred = None;
                for (a, b) in [((u - 1, v), (u + 1, v)), ((u, v - 1), (u, v + 1))] {
                    if let (Some(pa), Some(pb)) = (cell(a.0, a.1), cell(b.0, b.1)) {
                        pred = Some(((pa.x + pb.x) / 2.0, (pa.y + pb.y) / 2.0, pa.a_u, pa.a_v));
                        break;
                    }
                }
                if pred.is_none() {
                    'corners: for du in [-1, 1] {
                        for dv in [-1, 1] {
                            if let (Some(a), Some(b), Some(d)) =
                                (cell(u + du, v), cell(u, v + dv), cell(u + du, v + dv))
                            {
                                pred = Some((a.x + b.x - d.x, a.y + b.y - d.y, a.a_u, a.a_v));
                                break 'corners;
                            }
                        }
                    }
                }
                let Some((px, py, au, av)) = pred else { continue };
                let radius = 0.4 * norm(au).min(norm(av));
                let found = nearest(cands, &used, px, py, radius, au, av, 2.0 * LINE_TOL);
                let (x, y) = match found {
                    Some(k) => (cands.get(k).x, cands.get(k).y),
                    None => response_peak(resp, px, py, radius).unwrap_or((px, py)),
                };
                let cell = Cell {
                    cand: found,
                    x,
                    y,
                    a_u: au,
                    a_v: av,
                };
                if write(map, u, v, &cell)
                    && let Some(k) = found
                {
                    used.set(k);
                }
                filled += 1;
                added = true;
            }
        }
        if !added {
            break;
        }
    }
    Some((filled, bounds, used))
}

/// The strongest positive X-junction response within `radius` (full-frame px) of a point, as a
/// full-frame position.
fn response_peak(resp: &Small<'_>, px: f64, py: f64, radius: f64) -> Option<(f64, f64)> {
    let (sx, sy) = resp.to_small(px, py);
    let r = (radius / resp.d as f64) as i32 + 1;
    let (cx, cy) = (libm::round(sx) as i32, libm::round(sy) as i32);
    let mut best: Option<(f32, i32, i32)> = None;
    for y in cy - r..=cy + r {
        for x in cx - r..=cx + r {
            let v = resp.get(x, y);
            if v > 0.0 && best.is_none_or(|(b, _, _)| v > b) {
                best = Some((v, x, y));
            }
        }
    }
    best.map(|(_, x, y)| resp.to_full(x as f64, y as f64))
}

/// Most lattice lines beyond the board per axis that the board-sized window stage
/// (`window`) may trim: a board printed to its edge adds one line on each side.
pub const MAX_EXTRA_LINES: usize = 2;

/// Seeds weaker than this fraction of the board's seed are not searched for a second board.
const SECOND_BOARD_SCORE: f64 = 0.1;
/// A second board's corners respond at least this fraction of the first's on average.
const SECOND_BOARD_CONTRAST: f64 = 0.5;

/// The bounding box `[xmin, xmax, ymin, ymax]` (full-frame px), the centroid and the mean
/// X-junction response of a set of candidates.
fn extent(cands: &Candidates<'_>, used: &Used) -> ([f64; 4], (f64, f64), f64) {
    let mut b = [f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY];
    let (mut sx, mut sy, mut ss, mut n) = (0.0, 0.0, 0.0, 0usize);
    for k in 0..cands.len() {
        if used.get(k) {
            let c = cands.get(k);
            b = [b[0].min(c.x), b[1].max(c.x), b[2].min(c.y), b[3].max(c.y)];
            sx += c.x;
            sy += c.y;
            ss += c.score;
            n += 1;
        }
    }
    let n = n.max(1) as f64;
    (b, (sx / n, sy / n), ss / n)
}

/// Is a lattice of `filled` cells within `bounds` the board's size (in either orientation, up to
/// [`MAX_EXTRA_LINES`] lines larger per axis for a board printed to its edge) and at least as
/// full as the board?
fn board_sized(board: Board, filled: usize, b: [i32; 4]) -> bool {
    let (nu, nv) = ((b[1] - b[0] + 1) as usize, (b[3] - b[2] + 1) as usize);
    let fits = |c: usize, r: usize| nu >= c && nv >= r && nu - c <= MAX_EXTRA_LINES && nv - r <= MAX_EXTRA_LINES;
    (fits(board.cols, board.rows) || fits(board.rows, board.cols)) && filled >= board.corners()
}

/// Grow lattices from the strongest candidates and keep the largest; check it against the board.
/// A lattice up to [`MAX_EXTRA_LINES`] lines larger than the board per axis is returned as it is,
/// for `window` to choose the board-sized part.
pub fn grow<'a>(
    cands: &Candidates<'_>,
    resp: &Small<'_>,
    board: Board,
    buf: &'a mut [f32],
) -> Result<Lattice<'a>, ChessboardError> {
    let (best_map, queue) = buf.split_at_mut(GRID * GRID * CELL_FIELDS);
    // Seeds: the strongest candidates, in order (selection without sorting the scratch).
    const SEEDS: usize = 12;
    let mut tried = [usize::MAX; SEEDS];
    let mut best: Option<(usize, [i32; 4], usize)> = None;
    // Once a lattice of the board's size is grown, the remaining seeds look for a second one:
    // seeds already in a board-sized lattice are skipped (they would grow the same board), and a
    // board-sized lattice of detected corners that is not the board found is another board in
    // view, refused like two autocollimation spots (`SeveralBoards`).
    let mut covered: Option<Used> = None;
    let mut boards = 0usize;
    let mut first_box = [0.0f64; 4];
    let mut first_score = 0.0;
    let mut best_seed_score = 0.0;
    for t in 0..SEEDS {
        let mut pick = None;
        let mut pick_score = f64::NEG_INFINITY;
        for k in 0..cands.len() {
            let sc = cands.get(k).score;
            if sc > pick_score && !tried[..t].contains(&k) && !covered.is_some_and(|c| c.get(k)) {
                pick_score = sc;
                pick = Some(k);
            }
        }
        let Some(seed) = pick else { break };
        // A second board's corners answer the X-junction response like the first's; clutter
        // weaker than a tenth of the best seed is not searched for one.
        if covered.is_some() && pick_score < SECOND_BOARD_SCORE * best_seed_score {
            break;
        }
        tried[t] = seed;
        let Some((filled, bounds, used)) = grow_from(cands, resp, seed, best_map, queue) else {
            continue;
        };
        let sized = board_sized(board, filled, bounds);
        if let Some(c) = covered.as_mut() {
            // Growth fills the holes inside its bounds with predictions, so clutter beside a
            // board (stripes, a grid of tiles) can span a board-sized box: a second board must
            // have a detected X-junction at nine in ten of its corners and share at most one in
            // ten with the boards already found.
            // Its candidates' centroid must also lie outside the first board's extent (a
            // lattice through the board's own unused candidates — a doubled response, a
            // reflection of its pattern — is the same board, not a second one), and their mean
            // response reach half the first board's: a printed board's corners, not a checked
            // fabric or tiles in the background (measured: photonvision img14/img16 blurred by
            // 1 px grow such a lattice beside the board).
            let n = board.corners();
            if sized && used.count() * 10 >= 9 * n && used.common(c) * 10 <= n && {
                let (_, (x, y), score) = extent(cands, &used);
                let b = first_box;
                (x < b[0] || x > b[1] || y < b[2] || y > b[3]) && score >= SECOND_BOARD_CONTRAST * first_score
            } {
                boards += 1;
                c.union(&used);
            }
            continue;
        }
        if best.is_none_or(|(f, _, _)| filled > f) {
            best = Some((filled, bounds, seed));
            if sized {
                covered = Some(used);
                (first_box, _, first_score) = extent(cands, &used);
                boards = 1;
                best_seed_score = pick_score;
            }
        }
    }
    if boards > 1 {
        return Err(ChessboardError::SeveralBoards { count: boards });
    }
    let Some((filled, bounds, seed)) = best else {
        return Err(ChessboardError::NotFound);
    };
    // Re-grow the best unless it was the last attempt (the map holds the last attempt).
    if tried.iter().rev().find(|&&k| k != usize::MAX) != Some(&seed) {
        let _ = grow_from(cands, resp, seed, best_map, queue);
    }
    let lattice = Lattice {
        buf: best_map,
        umin: bounds[0],
        umax: bounds[1],
        vmin: bounds[2],
        vmax: bounds[3],
    };
    let (nu, nv) = (lattice.nu(), lattice.nv());
    // Noise, texture and clutter grow small lattices too: only a lattice of at least 3 × 3 cells
    // and 9 detected corners is evidence of a chessboard ("partly visible"); anything less is
    // "not found".
    if lattice.detected() < 9 || nu < 3 || nv < 3 {
        return Err(ChessboardError::NotFound);
    }
    let fits = (nu == board.cols && nv == board.rows) || (nu == board.rows && nv == board.cols);
    let within = (nu <= board.cols && nv <= board.rows) || (nu <= board.rows && nv <= board.cols);
    // Larger than the board by at most [`MAX_EXTRA_LINES`] lines per axis, in either orientation:
    // a board printed to its edge grows one line past each side; `window` decides from the
    // junctions' evidence whether (and which) board-sized part to keep.
    let larger = |c: usize, r: usize| nu >= c && nv >= r && nu - c <= MAX_EXTRA_LINES && nv - r <= MAX_EXTRA_LINES;
    if !fits && (larger(board.cols, board.rows) || larger(board.rows, board.cols)) {
        return Ok(lattice);
    }
    if !within {
        return Err(ChessboardError::WrongSize {
            found_cols: nu,
            found_rows: nv,
        });
    }
    if !fits || filled < nu * nv {
        return Err(ChessboardError::PartiallyVisible {
            found: filled,
            expected: board.corners(),
        });
    }
    Ok(lattice)
}
