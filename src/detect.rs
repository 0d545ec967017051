//! `acv detect IMAGE --board COLSxROWS`: find, label and refine the chessboard's inner corners.
//!
//! Every corner carries the verification's verdict: `quality_flags` (the names of
//! [`acv_core::chessboard::CornerQuality`]'s bits, empty for a clean corner; a flagged corner's
//! `sigma_px` is raised to cover how far it can be off), its fit's `reduced_chi2` and its
//! distance from the lattice prediction `lattice_sigmas`; `flagged` counts the flagged ones.
//! `excluded_px`: pixels its fit left out because something covered the print there (a mirror
//! on the board, a highlight: 0 for an ordinary corner).

use std::path::Path;

use acv_core::chessboard::{Board, ChessboardError, Corner, Detection, MAX_SIDE, detect, scratch_len};
use acv_core::image::{ImageView, Pixel};
use serde_json::{Value, json};

use acv_frames::{FrameError, read_frame};

use crate::report::flag_names;

/// Why `acv detect` produced no corners. Each message starts with the typed error's name.
#[derive(Debug, thiserror::Error)]
pub enum DetectCommandError {
    /// The `--board` argument is not `COLSxROWS`.
    #[error("InvalidBoardArgument: {0:?} is not COLSxROWS (for example 9x6)")]
    BoardArgument(String),
    /// The frame could not be read.
    #[error("{0}")]
    Frame(#[from] FrameError),
    /// The detector refused the frame.
    #[error("{0:?}: {0}")]
    Chessboard(ChessboardError),
}

/// Parse `COLSxROWS` (inner corners; `x` or `X`).
pub fn parse_board(s: &str) -> Result<Board, DetectCommandError> {
    let bad = || DetectCommandError::BoardArgument(s.to_string());
    let (c, r) = s.split_once(['x', 'X']).ok_or_else(bad)?;
    let cols: usize = c.trim().parse().map_err(|_| bad())?;
    let rows: usize = r.trim().parse().map_err(|_| bad())?;
    Ok(Board::new(cols, rows))
}

type Found = Result<(Detection, Vec<Corner>), ChessboardError>;

fn run_detector<P: Pixel>(img: &ImageView<'_, P>, board: Board) -> Found {
    let mut scratch = vec![0.0f32; scratch_len(img.width(), img.height())];
    // Sized without trusting the argument: an oversized board is refused by `detect` itself
    // (`InvalidBoard`) before it looks at `out`.
    let n = board.cols.min(MAX_SIDE) * board.rows.min(MAX_SIDE);
    let mut out = vec![Corner::default(); n.max(1)];
    detect(img, board, &mut scratch, &mut out).map(|d| {
        out.truncate(d.count);
        (d, out)
    })
}

/// Read a frame and detect `board` in it: the frame's size, the detection and its corners.
pub fn detect_file(image: &Path, board: Board) -> Result<(u32, u32, Detection, Vec<Corner>), DetectCommandError> {
    let frame = read_frame(image)?;
    let (det, corners) = frame
        .with_view(|v| run_detector(v, board), |v| run_detector(v, board))
        .map_err(|source| FrameError::Image {
            path: image.display().to_string(),
            source,
        })?
        .map_err(DetectCommandError::Chessboard)?;
    Ok((frame.width, frame.height, det, corners))
}

/// Run `acv detect` and return its JSON output.
pub fn run(image: &Path, board: &str) -> Result<Value, DetectCommandError> {
    let board = parse_board(board)?;
    let (_, _, det, corners) = detect_file(image, board)?;
    let corners: Vec<Value> = corners
        .iter()
        .map(|c| {
            json!({
                "i": c.i, "j": c.j, "x": c.x, "y": c.y, "sigma_px": c.sigma_px,
                "quality_flags": flag_names(c.quality.flags),
                "reduced_chi2": c.quality.reduced_chi2,
                "lattice_sigmas": c.quality.lattice_sigmas,
                "excluded_px": c.quality.excluded_px,
            })
        })
        .collect();
    Ok(json!({
        "board": {"cols": board.cols, "rows": board.rows},
        "corners": corners,
        "count": det.count,
        "ambiguous": det.ambiguous,
        "inverted": det.inverted,
        "square_px": det.square_px,
        "rms_sigma_px": det.rms_sigma_px,
        "decimation": det.decimation,
        "flagged": det.flagged,
        "trimmed": {
            "minus_i": det.trimmed.minus_i,
            "plus_i": det.trimmed.plus_i,
            "minus_j": det.trimmed.minus_j,
            "plus_j": det.trimmed.plus_j,
        },
    }))
}
