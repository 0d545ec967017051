//! Arbitrary bytes as a frame for the chessboard detector: board size and buffer sizes from the
//! first three bytes, then the frame header of `common` (size, stride, `u8` or `u16`, bit depth,
//! region of interest), pixels from the rest. Checks: no panic (overflow checks are on), the
//! documented refusals (invalid board, short scratch or output), and for a detection: every
//! corner finite, inside the frame, with its own `(i, j)` in row-major order, neighbours apart,
//! the symmetry flag consistent with the board, and a region of interest detected like a frame
//! holding only its pixels (shifted by the region's origin). The scratch buffer starts as NaN so
//! that a read before a write shows in the results.
#![no_main]

mod common;

use acv_core::chessboard::{self, Board, ChessboardError, Corner, Detection, MAX_SIDE};
use acv_core::image::{ImageView, Pixel};
use common::{FrameSpec, Reader, Sample};
use libfuzzer_sys::fuzz_target;

/// Board and buffer bytes: `cols`, `rows` (each modulo 34, so invalid sizes occur), and flags
/// (bit 0: scratch one short, bit 1: output one short).
pub const BOARD_BYTES: usize = 3;

fn detect<P: Pixel>(
    v: &ImageView<'_, P>,
    board: Board,
    flags: u8,
) -> Result<(Detection, Vec<Corner>), ChessboardError> {
    let valid = (2..=MAX_SIDE).contains(&board.cols) && (2..=MAX_SIDE).contains(&board.rows);
    let need = chessboard::scratch_len(v.width(), v.height());
    let short_scratch = flags & 1 != 0 && need > 0;
    let short_out = flags & 2 != 0 && board.corners() > 0;
    let mut scratch = vec![f32::NAN; need - short_scratch as usize];
    let mut out = vec![Corner::default(); board.corners() - short_out as usize];
    let r = chessboard::detect(v, board, &mut scratch, &mut out);
    if !valid {
        assert_eq!(r, Err(ChessboardError::InvalidBoard), "{board:?}");
    } else if short_scratch {
        assert_eq!(r, Err(ChessboardError::ScratchTooSmall { needed: need }));
    } else if short_out {
        assert_eq!(
            r,
            Err(ChessboardError::OutputTooSmall {
                needed: board.corners()
            })
        );
    }
    let det = r?;
    assert_eq!(det.count, board.corners(), "{det:?}");
    assert_eq!(det.decimation, chessboard::decimation(v.width(), v.height()));
    assert!(det.square_px.is_finite() && det.square_px > 0.0, "{det:?}");
    assert!(det.rms_sigma_px.is_finite() && det.rms_sigma_px >= 0.0, "{det:?}");
    if board.uniquely_identifiable() {
        assert!(
            !det.ambiguous,
            "{board:?} is identified uniquely, yet flagged ambiguous"
        );
    }
    for (k, c) in out.iter().enumerate() {
        assert_eq!(
            (c.i as usize, c.j as usize),
            (k % board.cols, k / board.cols),
            "corner {k} of {board:?}: {c:?}"
        );
        assert!(common::inside(v, c.x, c.y), "corner outside the view: {c:?}");
        assert!(c.sigma_px.is_finite() && c.sigma_px >= 0.0, "{c:?}");
    }
    // Lattice neighbours are distinct points (a corner counted twice is not a board; found once,
    // `regressions/chessboard/corners_coincide_*`).
    let at = |i: usize, j: usize| out[j * board.cols + i];
    for j in 0..board.rows {
        for i in 0..board.cols {
            let c = at(i, j);
            for n in [
                (i + 1 < board.cols).then(|| at(i + 1, j)),
                (j + 1 < board.rows).then(|| at(i, j + 1)),
            ]
            .into_iter()
            .flatten()
            {
                let d = ((c.x - n.x).powi(2) + (c.y - n.y).powi(2)).sqrt();
                assert!(d > 1.0, "neighbours {c:?} and {n:?} are {d} px apart");
            }
        }
    }
    Ok((det, out))
}

fn run<P: Sample>(spec: &FrameSpec, board: Board, flags: u8, bytes: &[u8]) {
    let mut buf = Vec::new();
    common::pixels::<P>(spec, bytes, &mut buf);
    let Some(v) = common::view(spec, &buf) else { return };
    let r = detect(&v, board, flags);

    // A region of interest is detected like a frame of its own pixels, shifted by its origin.
    // Search, lattice and labelling see the same pixels, so they succeed or fail alike; the
    // sub-pixel fit works in full-frame coordinates, so its result may differ by rounding. With
    // `ACV_FUZZ_SKIP_KNOWN` set, differences after the labelling pass (reported: the refinement
    // in a region at a non-zero origin, `regressions/chessboard/roi_origin_*`).
    let (ox, oy) = v.origin();
    if (ox, oy) == (0, 0) {
        return;
    }
    let copy = common::packed_copy(&v);
    let alone = ImageView::packed(&copy, v.width(), v.height())
        .and_then(|a| a.with_bits(v.bits()))
        .expect("a packed copy of a view is a valid view");
    let ra = detect(&alone, board, flags);
    let strict = common::check_known();
    let refined = |r: &Result<_, ChessboardError>| matches!(r, Ok(_) | Err(ChessboardError::RefinementFailed { .. }));
    match (&r, &ra) {
        (Ok((_, cr)), Ok((_, ca))) if strict => {
            for (c, a) in cr.iter().zip(ca) {
                let (dx, dy) = (c.x - a.x - ox as f64, c.y - a.y - oy as f64);
                assert!(
                    dx.abs() < 1e-6 && dy.abs() < 1e-6,
                    "ROI at ({ox}, {oy}): {c:?}, alone: {a:?}"
                );
            }
        }
        (Err(a), Err(b)) if a == b => {}
        (Err(ChessboardError::RefinementFailed { .. }), Err(ChessboardError::RefinementFailed { .. })) => {}
        (r, ra) if !strict && refined(r) && refined(ra) => {}
        (r, ra) => panic!(
            "ROI at ({ox}, {oy}) of a {}x{} view: {:?}, the same pixels alone: {:?}",
            v.width(),
            v.height(),
            r.as_ref().map(|d| d.0),
            ra.as_ref().map(|d| d.0)
        ),
    }
}

fuzz_target!(|data: &[u8]| {
    let mut r = Reader::new(data);
    let board = Board::new(r.u8() as usize % 34, r.u8() as usize % 34);
    let flags = r.u8();
    let spec = FrameSpec::parse(&mut r);
    let bytes = r.rest();
    if spec.wide {
        run::<u16>(&spec, board, flags, bytes);
    } else {
        run::<u8>(&spec, board, flags, bytes);
    }
});
