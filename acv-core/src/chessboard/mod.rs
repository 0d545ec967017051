//! Chessboard detection: find the inner-corner grid of a `cols × rows` board, label every corner
//! with its `(i, j)` in the pinned board frame of [`crate::conventions`], and refine each corner
//! to sub-pixel accuracy by a maximum-likelihood model fit.
//!
//! The pipeline, each stage in its own module:
//!
//! 1. `candidates` — the frame is box-averaged by a factor `D` (chosen from the frame size so the
//!    working image is about 800 px wide) and an X-junction response in the style of ChESS
//!    (Bennett & Lasenby 2014) is computed on a 16-sample ring: it is large at chessboard corners
//!    and negative on edges, blobs and texture. Local maxima become candidates, each with the
//!    directions of its two grid lines from the sign changes around a finer ring.
//! 2. `grid` — from the strongest candidates, a lattice is grown breadth-first: each known corner
//!    predicts its four neighbours from its local lattice vectors, and a candidate is accepted only
//!    near the prediction and with matching line directions. A result that is not a complete
//!    `cols × rows` rectangle is reported as partly visible, never guessed.
//! 3. `window` — a lattice up to two lines per axis larger than the board (a board printed to
//!    its edge: the outer squares meet the background in L/T-junctions that grow one line past
//!    the board) is narrowed to the `cols × rows` window whose lines are X-junctions, from the
//!    alternation of the four quadrants at every point; refused when the evidence does not single
//!    out one window. What was trimmed is reported in [`Detection::trimmed`].
//! 4. `identify` — the lattice axes are assigned to `i` and `j` so that the board frame is
//!    right-handed as seen from the camera, and the 180° ambiguity is resolved by the colour of the
//!    squares at the corners (square `(0, 0)` is black). That is only possible when one side has an
//!    odd and the other an even number of squares; otherwise the ordering is made consistent and
//!    the result is flagged [`Detection::ambiguous`].
//! 5. `refine` — every corner is refined on the full-resolution frame by Levenberg–Marquardt on
//!    the intensity model of a blurred X-junction, `m + g·p + a · E(d₁/s) E(d₂/s)`, over a window
//!    sized from the local square size. The model is point-symmetric about the corner like the
//!    image it describes, which makes the fit free of the pixel-locking bias of gradient-based
//!    refiners; the fit's covariance gives each corner's standard uncertainty, and the same
//!    Fisher information evaluated at the truth is the Cramér–Rao bound ([`corner_crb`]).
//!    The first of the two passes runs on the working image of step 1; the pixel loop is `f32`
//!    SIMD (`fastfit`). The model and
//!    its pixel window live in `model`, which both the exact and the SIMD path use. When the
//!    full model does not converge the corner is fitted with its blur held fixed (0.7 px, then
//!    2.5 px) and flagged [`CornerQuality::FALLBACK`]; a corner that no model fits refuses the
//!    detection (`RefinementFailed`): a lattice prediction is never returned as a corner
//!    (`PREDICTED` is not set today). The final fit is repeated on the window its own result
//!    places, and window sizes are re-derived from the refined corners, so the pixels a corner is
//!    fitted on do not depend on the decimation phase or the frame's orientation.
//! 6. `verify` — every corner is checked against its own fit (residuals against the board's
//!    noise), against the local homography of its neighbours (position and edge directions) and
//!    against its label's polarity; a corner that fails keeps its place in the output but is
//!    flagged in [`Corner::quality`] with the reason and its `sigma_px` says how far it can be
//!    off. Never a wrong corner in silence.
//!
//! **Tracked mode** (`track`, [`track()`]): on the next frame of a sequence, the corners of the
//! last detection are refined again from their own fits moved by a predicted shift (stage 5's
//! full-resolution fit only, warm-started and stopped at [`TRACK_TOL_PX`]) and verified by stage 6;
//! none of stages 1–4 runs. Any failure is reported and the caller searches the whole frame
//! ([`crate::tracking`]).
//!
//! No heap: the caller passes a scratch buffer of [`scratch_len`] `f32`s and an output slice of at
//! least `cols · rows` [`Corner`]s.

pub(crate) mod candidates;
pub(crate) mod fastfit;
pub(crate) mod grid;
pub(crate) mod identify;
pub(crate) mod model;
pub(crate) mod refine;
pub(crate) mod track;
pub(crate) mod verify;
pub(crate) mod window;

// The refinement stage's model, single-corner fit and Cramér–Rao bound are stable building blocks:
// the simulator's corner-accuracy tests compare the fit with the bound on rendered corners.
pub use model::{CornerModel, Disc, Window};
pub use refine::{CornerFit, RefineFailure, corner_crb, corner_crb_for_window, refine_corner};
// The tracked mode: the previous detection refined again on the next frame.
pub use track::{MAX_NEW_FLAGS, MAX_SCALE_CHANGE, TRACK_TOL_PX, TrackFailure, track};
// The verification's verdict travels with every corner.
pub use verify::{CornerQuality, FALSE_ALARM};

use crate::image::{ImageView, Pixel};

/// Largest number of inner corners per side the detector handles.
pub const MAX_SIDE: usize = 32;

/// A board to look for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Board {
    /// Inner corners along `i` (the board's x axis).
    pub cols: usize,
    /// Inner corners along `j` (the board's y axis).
    pub rows: usize,
}

impl Board {
    /// A board with `cols × rows` inner corners.
    pub const fn new(cols: usize, rows: usize) -> Self {
        Board { cols, rows }
    }

    /// Number of inner corners.
    pub const fn corners(&self) -> usize {
        self.cols * self.rows
    }

    /// True when the labelling is unique over 360° of roll: one side has an odd and the other an
    /// even number of squares (`cols + rows` odd).
    pub const fn uniquely_identifiable(&self) -> bool {
        (self.cols + self.rows) % 2 == 1
    }

    /// The artefact-frame position (mm) of corner `(i, j)` for squares of `square_mm`: the origin is
    /// the centre of the inner-corner grid, `z = 0` on the printed face.
    pub fn corner_mm(&self, i: usize, j: usize, square_mm: f64) -> [f64; 3] {
        [
            (i as f64 - (self.cols as f64 - 1.0) / 2.0) * square_mm,
            (j as f64 - (self.rows as f64 - 1.0) / 2.0) * square_mm,
            0.0,
        ]
    }
}

/// One labelled, refined corner.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Corner {
    /// Index along the board's x axis (`0 .. cols`).
    pub i: u16,
    /// Index along the board's y axis (`0 .. rows`).
    pub j: u16,
    /// Sub-pixel position, px (OpenCV convention; full-frame coordinates).
    pub x: f64,
    /// Sub-pixel position, px.
    pub y: f64,
    /// Standard uncertainty of each coordinate from the fit (noise estimated from its
    /// residuals), px.
    pub sigma_px: f64,
    /// Half-width of the refinement window chosen from the local square size, px.
    pub half_window_px: u16,
    /// What the verification found (no flag set: the corner passed every test). A flagged
    /// corner is still reported, with `sigma_px` raised to cover how far it can be off; a caller
    /// that wants only verified corners drops those with `!quality.is_clean()`.
    pub quality: CornerQuality,
}

/// What a successful detection reports besides the corners.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Detection {
    /// Number of corners written (`cols · rows`), in row-major order of `(j, i)`.
    pub count: usize,
    /// True when the board's symmetry leaves the labelling undetermined up to a rotation (the
    /// ordering is then consistent, not unique): `cols + rows` even, or a square board.
    pub ambiguous: bool,
    /// True when the board's colours are the reverse of the pinned convention: no labelling with
    /// square `(0, 0)` black exists (a board with `cols + rows` even printed negative, or an
    /// inverted frame), so the labelling puts square `(0, 0)` on a white square instead. Such a
    /// board is always `ambiguous` too.
    pub inverted: bool,
    /// Median local square size, px.
    pub square_px: f64,
    /// RMS of the corners' standard uncertainties, px.
    pub rms_sigma_px: f64,
    /// Decimation factor used for the search.
    pub decimation: usize,
    /// Corners the verification flagged (see [`Corner::quality`]); they are included in
    /// `count` and in `rms_sigma_px` with their raised sigma.
    pub flagged: usize,
    /// Lattice lines that were found beyond the board and trimmed (all zero unless the board is
    /// printed to its edge, see [`TrimmedLines`]).
    pub trimmed: TrimmedLines,
}

/// Lines of the grown lattice that lay beyond the board and were trimmed, per side of the board in
/// the board frame. A board printed to its edge (no white margin) meets the background in L- and
/// T-junctions one line past its outer inner corners; the detector keeps the `cols × rows` window
/// whose lines are X-junctions and reports here what it removed, so a caller can tell a board
/// found whole from one chosen out of a larger lattice.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct TrimmedLines {
    /// Lines trimmed beyond corner column `i = 0` (on the `−i` side).
    pub minus_i: u8,
    /// Lines trimmed beyond column `i = cols − 1`.
    pub plus_i: u8,
    /// Lines trimmed beyond corner row `j = 0` (on the `−j` side).
    pub minus_j: u8,
    /// Lines trimmed beyond row `j = rows − 1`.
    pub plus_j: u8,
}

impl TrimmedLines {
    /// Total number of lines trimmed.
    pub const fn total(&self) -> usize {
        self.minus_i as usize + self.plus_i as usize + self.minus_j as usize + self.plus_j as usize
    }
}

/// Why no board was reported.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum ChessboardError {
    /// `cols` or `rows` is below 2 or above [`MAX_SIDE`].
    InvalidBoard,
    /// The scratch buffer is shorter than [`scratch_len`].
    ScratchTooSmall {
        /// Required length, `f32`s.
        needed: usize,
    },
    /// The output slice holds fewer than `cols · rows` corners.
    OutputTooSmall {
        /// Required length.
        needed: usize,
    },
    /// The frame is too small to hold a board the detector can see.
    FrameTooSmall,
    /// No chessboard-like lattice was found.
    NotFound,
    /// A lattice was found but it is not the whole board (occluded, cut by the frame edge, or too
    /// oblique): `found` of `expected` corners.
    PartiallyVisible {
        /// Corners in the lattice found.
        found: usize,
        /// Corners of the board.
        expected: usize,
    },
    /// The lattice found does not match the board (more corners along a side than the board has:
    /// wrong board size or several boards).
    WrongSize {
        /// Lattice extent along its first axis.
        found_cols: usize,
        /// Lattice extent along its second axis.
        found_rows: usize,
    },
    /// The lattice is larger than the board and its junctions do not single out one board-sized
    /// window (two placements are about equally supported by X-junction evidence), so no
    /// labelling is offered rather than a guessed one.
    AmbiguousWindow {
        /// Lattice extent along its first axis.
        found_cols: usize,
        /// Lattice extent along its second axis.
        found_rows: usize,
    },
    /// More than one complete board of this size is in view (lattices grown from different
    /// candidates): which one is meant cannot be told from the frame, so none is returned
    /// rather than whichever grew first — as the spot finder refuses two spots.
    SeveralBoards {
        /// Board-sized lattices found (at least 2).
        count: usize,
    },
    /// The sub-pixel fit of a corner failed (too little contrast, or an occluder in its window).
    RefinementFailed {
        /// `i` of the corner.
        i: u16,
        /// `j` of the corner.
        j: u16,
        /// What was wrong with the fit.
        reason: RefineFailure,
    },
}

impl core::fmt::Display for ChessboardError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        use ChessboardError::*;
        match self {
            InvalidBoard => write!(f, "board size must be 2..={MAX_SIDE} inner corners per side"),
            ScratchTooSmall { needed } => write!(f, "scratch buffer too small: {needed} f32 needed"),
            OutputTooSmall { needed } => write!(f, "output slice too small: {needed} corners needed"),
            FrameTooSmall => write!(f, "frame too small for chessboard detection"),
            NotFound => write!(f, "no chessboard found"),
            PartiallyVisible { found, expected } => {
                write!(f, "chessboard only partly visible: {found} of {expected} corners")
            }
            WrongSize { found_cols, found_rows } => {
                write!(
                    f,
                    "found a {found_cols}x{found_rows} corner lattice, which is not the board"
                )
            }
            AmbiguousWindow { found_cols, found_rows } => write!(
                f,
                "found a {found_cols}x{found_rows} corner lattice and no single board-sized part of it"
            ),
            SeveralBoards { count } => write!(f, "{count} complete boards of this size in view"),
            RefinementFailed { i, j, reason } => {
                write!(f, "sub-pixel refinement failed at corner ({i}, {j}): {reason:?}")
            }
        }
    }
}

impl core::error::Error for ChessboardError {}

/// Decimation factor for a frame: the search runs on an image about 800 px wide.
pub fn decimation(width: usize, height: usize) -> usize {
    let m = if width > height { width } else { height };
    let d = m / 800;
    if d < 1 { 1 } else { d }
}

/// Length in `f32`s of the scratch buffer [`detect`] needs for a `width × height` frame.
pub fn scratch_len(width: usize, height: usize) -> usize {
    let d = decimation(width, height);
    let small = (width / d) * (height / d);
    2 * small + candidates::MAX_CANDIDATES * candidates::FIELDS + grid::scratch_len()
}

/// Find, label and refine the board. Writes `board.corners()` corners into `out` ordered by
/// `(j, i)` (row-major, `i` fastest).
pub fn detect<P: Pixel>(
    img: &ImageView<'_, P>,
    board: Board,
    scratch: &mut [f32],
    out: &mut [Corner],
) -> Result<Detection, ChessboardError> {
    if board.cols < 2 || board.rows < 2 || board.cols > MAX_SIDE || board.rows > MAX_SIDE {
        return Err(ChessboardError::InvalidBoard);
    }
    let needed = scratch_len(img.width(), img.height());
    if scratch.len() < needed {
        return Err(ChessboardError::ScratchTooSmall { needed });
    }
    if out.len() < board.corners() {
        return Err(ChessboardError::OutputTooSmall {
            needed: board.corners(),
        });
    }
    let d = decimation(img.width(), img.height());
    let (ws, hs) = (img.width() / d, img.height() / d);
    if ws < 4 * candidates::RING_RADIUS || hs < 4 * candidates::RING_RADIUS {
        return Err(ChessboardError::FrameTooSmall);
    }
    let (small, rest) = scratch.split_at_mut(ws * hs);
    let (response, rest) = rest.split_at_mut(ws * hs);
    let (cand_buf, grid_buf) = rest.split_at_mut(candidates::MAX_CANDIDATES * candidates::FIELDS);
    candidates::downsample(img, d, small);
    let small_view = candidates::Small {
        data: small,
        width: ws,
        height: hs,
        d,
    };
    candidates::response(&small_view, response);
    let cands = candidates::find(&small_view, response, cand_buf);
    if cands.len() < 4 {
        return Err(ChessboardError::NotFound);
    }
    let resp_view = candidates::Small {
        data: response,
        width: ws,
        height: hs,
        d,
    };
    let lattice = grid::grow(&cands, &resp_view, board, grid_buf)?;
    let (lattice, trim) = window::choose(lattice, board, &small_view)?;
    let mut labelled = identify::label(&lattice, board, &small_view)?;
    let trimmed = labelled.trim_in_board_frame(trim);
    // First from the lattice's own vectors (the same start under any rotation or mirroring of
    // the frame); a fit that fails from there is tried once more from the growth vectors (another
    // start direction and window size) before the board is refused. The first failure is the one
    // reported, so a refusal does not depend on the frame's orientation either.
    let (det, flagged) = match refine_and_verify(img, &small_view, &labelled, board, out) {
        Err(first @ ChessboardError::RefinementFailed { .. }) => {
            labelled.vectors = identify::Vectors::Growth;
            refine_and_verify(img, &small_view, &labelled, board, out).map_err(|_| first)?
        }
        r => r?,
    };
    let n = board.corners();
    let corners = out.get(..n).unwrap_or_default();
    let var: f64 = corners.iter().map(|c| c.sigma_px * c.sigma_px).sum();
    Ok(Detection {
        decimation: d,
        flagged,
        rms_sigma_px: crate::math::sqrt(var / n as f64),
        trimmed,
        ..det
    })
}

/// The refinement and verification stages on one labelling: the detection and the number of
/// corners the verification flagged.
fn refine_and_verify<P: Pixel>(
    img: &ImageView<'_, P>,
    small: &candidates::Small<'_>,
    labelled: &identify::Labelling<'_>,
    board: Board,
    out: &mut [Corner],
) -> Result<(Detection, usize), ChessboardError> {
    let det = refine::refine_all(img, Some(small), labelled, board, out)?;
    let corners = out.get_mut(..board.corners()).unwrap_or_default();
    // A corner whose window holds something that is not the print (a mirror, a highlight)
    // fitted again without it, before the verification tests every corner.
    refine::mask_mismatched(img, corners, board);
    let flagged =
        verify::verify(corners, board).map_err(|(i, j, reason)| ChessboardError::RefinementFailed { i, j, reason })?;
    Ok((det, flagged))
}
