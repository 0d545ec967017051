//! Runs the chessboard detector on PGM files and prints every corner, one line each
//! (`FILE i j x y sigma_px`), or the error: for comparing detector versions on the same frames.
//!
//! `cargo run --release -p acv-sim --example detect_pgm -- COLSxROWS FILE.pgm ...`
use acv_core::chessboard::{Board as DBoard, Corner, detect, scratch_len};
use acv_core::image::ImageView;
use acv_frames::read_pgm;

fn main() {
    let mut args = std::env::args().skip(1);
    let board = args.next().expect("usage: detect_pgm COLSxROWS FILE.pgm ...");
    let (c, r) = board.split_once('x').expect("COLSxROWS");
    let board = DBoard::new(c.parse().expect("cols"), r.parse().expect("rows"));
    for path in args {
        let f = read_pgm(&path).expect("read frame");
        let (w, h) = (f.width as usize, f.height as usize);
        let d8;
        let res = if f.bits <= 8 {
            d8 = f.to_u8().expect("8 bit");
            let img = ImageView::packed(&d8, w, h).expect("view");
            run(&img, board)
        } else {
            let img = ImageView::packed(&f.data, w, h)
                .expect("view")
                .with_bits(f.bits)
                .expect("bits");
            run(&img, board)
        };
        match res {
            Ok(cs) => {
                for c in cs {
                    println!("{path} {} {} {:.6} {:.6} {:.6}", c.i, c.j, c.x, c.y, c.sigma_px);
                }
            }
            Err(e) => println!("{path} error {e}"),
        }
    }
}

fn run<P: acv_core::image::Pixel>(
    img: &ImageView<'_, P>,
    board: DBoard,
) -> Result<Vec<Corner>, acv_core::chessboard::ChessboardError> {
    let mut scratch = vec![0.0f32; scratch_len(img.width(), img.height())];
    let mut out = vec![Corner::default(); board.corners()];
    detect(img, board, &mut scratch, &mut out)?;
    Ok(out)
}
