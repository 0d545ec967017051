//! The board-sized window of a larger lattice, on synthetic frames with exact corner positions.
//!
//! A 9 × 6 board (10 × 7 squares of 24 px) printed to its edge, beside a column of faded
//! stripes that continue the board's row pattern at low contrast: the edge points between the
//! board and the stripes alternate around their mean like an X, so the lattice grows one line
//! past the board, but their quadrants do not alternate (a light stripe beside a black square,
//! stripe against stripe at a quarter of the contrast). The detector must keep the 9 × 6 window,
//! say it trimmed one line, and refuse (not trim) when the extra line is a real line of corners.

use acv_core::chessboard::{Board, ChessboardError, Corner, detect, scratch_len};
use acv_core::image::ImageView;

const SQ: usize = 24;
const X0: usize = 120;
const Y0: usize = 100;
const W: usize = 480;
const H: usize = 400;

/// `squares_x × squares_y` squares from (X0, Y0); `stripes`: a 2-square column of faded stripes
/// left of the board.
fn frame(squares_x: usize, squares_y: usize, stripes: bool) -> Vec<u8> {
    let mut img = vec![0.0f64; W * H];
    for y in 0..H {
        for x in 0..W {
            let mut v = 0.5;
            if x >= X0 && y >= Y0 && x < X0 + squares_x * SQ && y < Y0 + squares_y * SQ {
                let (p, q) = ((x - X0) / SQ, (y - Y0) / SQ);
                v = if (p + q).is_multiple_of(2) { 0.05 } else { 0.9 };
            } else if stripes && x + 2 * SQ >= X0 && x < X0 && y >= Y0 && y < Y0 + squares_y * SQ {
                let q = (y - Y0) / SQ;
                // Outer square of row q is black when q is even: the stripe is light there.
                v = if q.is_multiple_of(2) { 0.6 } else { 0.35 };
            }
            img[y * W + x] = v;
        }
    }
    // Two passes of a 3 × 3 box blur: an optical-like edge instead of a pixel step.
    for _ in 0..2 {
        let src = img.clone();
        for y in 1..H - 1 {
            for x in 1..W - 1 {
                let mut s = 0.0;
                for dy in 0..3 {
                    for dx in 0..3 {
                        s += src[(y + dy - 1) * W + x + dx - 1];
                    }
                }
                img[y * W + x] = s / 9.0;
            }
        }
    }
    img.iter().map(|v| (v * 255.0).round() as u8).collect()
}

fn run(px: &[u8], board: Board) -> Result<(acv_core::chessboard::Detection, Vec<Corner>), ChessboardError> {
    let img = ImageView::packed(px, W, H).unwrap();
    let mut scratch = vec![0.0f32; scratch_len(W, H)];
    let mut out = vec![Corner::default(); board.corners()];
    detect(&img, board, &mut scratch, &mut out).map(|d| (d, out))
}

#[test]
fn a_board_beside_faded_stripes_keeps_its_own_window() {
    let px = frame(10, 7, true);
    let r = run(&px, Board::new(9, 6));
    let (det, out) = r.expect("the 9 x 6 board is found");
    println!("trimmed {:?}", det.trimmed);
    assert_eq!(det.trimmed.total(), 1);
    // The stripes are left of the board, where the pinned labelling puts `i = 0`.
    assert_eq!(det.trimmed.minus_i, 1);
    // Every corner on the board's inner grid: x = X0 + 24 k - 0.5 (pixel-centre convention),
    // k = 1..=9, y likewise; never on the stripes' column (k = 0).
    for c in &out {
        let kx = (c.x + 0.5 - X0 as f64) / SQ as f64;
        let ky = (c.y + 0.5 - Y0 as f64) / SQ as f64;
        assert!((kx - kx.round()).abs() * (SQ as f64) < 0.1, "corner {c:?}");
        assert!((ky - ky.round()).abs() * (SQ as f64) < 0.1, "corner {c:?}");
        assert!(
            (1.0..=9.0).contains(&kx.round()) && (1.0..=6.0).contains(&ky.round()),
            "{c:?}"
        );
    }
}

#[test]
fn a_lattice_of_real_corners_larger_than_the_board_is_refused() {
    // 11 x 8 squares = 10 x 7 inner corners, asked as 9 x 6: every line is X-junctions, so no
    // window may be chosen (that would be a guess).
    let px = frame(11, 8, false);
    match run(&px, Board::new(9, 6)) {
        Err(ChessboardError::WrongSize { .. }) | Err(ChessboardError::AmbiguousWindow { .. }) => {}
        other => panic!("expected a refusal, got {:?}", other.map(|(d, _)| d)),
    }
}

/// Two 9 × 6 boards (10 × 7 squares of 24 px) side by side on grey, the second shifted by a
/// non-multiple of the square in both directions so their lattices cannot join, and one board
/// alone in the same frame size.
fn two_boards(second: bool) -> (Vec<u8>, usize, usize) {
    const W2: usize = 680;
    const H2: usize = 360;
    let boards: &[(usize, usize)] = if second { &[(40, 60), (350, 110)] } else { &[(40, 60)] };
    let mut img = vec![0.5f64; W2 * H2];
    for &(x0, y0) in boards {
        for y in y0..y0 + 7 * SQ {
            for x in x0..x0 + 10 * SQ {
                let (p, q) = ((x - x0) / SQ, (y - y0) / SQ);
                img[y * W2 + x] = if (p + q).is_multiple_of(2) { 0.05 } else { 0.9 };
            }
        }
    }
    let src = img.clone();
    for y in 1..H2 - 1 {
        for x in 1..W2 - 1 {
            let mut s = 0.0;
            for dy in 0..3 {
                for dx in 0..3 {
                    s += src[(y + dy - 1) * W2 + x + dx - 1];
                }
            }
            img[y * W2 + x] = s / 9.0;
        }
    }
    (img.iter().map(|v| (v * 255.0).round() as u8).collect(), W2, H2)
}

#[test]
fn two_complete_boards_in_view_are_refused() {
    let board = Board::new(9, 6);
    let detect_in = |(px, w, h): (Vec<u8>, usize, usize)| {
        let img = ImageView::packed(&px, w, h).unwrap();
        let mut scratch = vec![0.0f32; scratch_len(w, h)];
        let mut out = vec![Corner::default(); board.corners()];
        detect(&img, board, &mut scratch, &mut out)
    };
    // Alone, the same board is found whole (so the refusal below is about the second board).
    let one = detect_in(two_boards(false)).expect("a single board is found");
    assert_eq!(one.count, 54);
    assert_eq!(one.trimmed.total(), 0);
    assert_eq!(
        detect_in(two_boards(true)),
        Err(ChessboardError::SeveralBoards { count: 2 })
    );
}
