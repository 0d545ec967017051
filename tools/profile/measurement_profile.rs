//! Repeat one stage of a full-size measurement N times, for instruction counts under callgrind:
//!
//! ```sh
//! cargo build --release -p acv-sim --example measurement_profile
//! for s in sequence detect spot; do for n in 1 3; do
//!   valgrind --tool=callgrind --callgrind-out-file=/dev/null target/release/examples/measurement_profile $s $n 2>&1 | grep refs
//! done; done
//! ```
//!
//! (instructions per run = (I(3) − I(1)) / 2). Frames: `fixtures/frames/spot-5m-full.png` and
//! `board-5m-full.png`.

use std::path::Path;

use acv_core::autocollimation::Autocollimator;
use acv_core::chessboard::{self, Board, Corner};
use acv_core::image::ImageView;
use acv_core::math::Vec3;
use acv_core::nalgebra::Vector2;
use acv_core::sequence::{Artefact, CornerStore, Instant, Sequence, SequenceConfig, board_points_mm, measure_frames};

fn main() {
    let mut args = std::env::args().skip(1);
    let stage = args.next().unwrap_or_else(|| "sequence".into());
    let n: usize = args.next().and_then(|s| s.parse().ok()).unwrap_or(1);
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../fixtures/frames");
    let acf = acv_frames::read_png(dir.join("spot-5m-full.png")).expect("fixture");
    let pgf = acv_frames::read_png(dir.join("board-5m-full.png")).expect("fixture");
    let (w, h) = (pgf.width as usize, pgf.height as usize);
    let ac = ImageView::packed(&acf.data, w, h).unwrap().with_bits(acf.bits).unwrap();
    let pg = ImageView::packed(&pgf.data, w, h).unwrap().with_bits(pgf.bits).unwrap();
    let f = 50.0 / 3.45e-3;
    let mut cam = acv_core::camera::Intrinsics::pinhole(f, 1223.5, 1023.5);
    cam.k1 = -0.08;
    let cfg = SequenceConfig::new(
        cam,
        Autocollimator::new(f, Vector2::new(1223.5, 1023.5)),
        7.5 / 206_264.806,
    );
    let board = Board::new(9, 6);
    let mut points = [[0.0; 3]; 54];
    board_points_mm(board, 30.0, &mut points).unwrap();
    let artefact = Artefact {
        board,
        points_mm: &points,
        normal_artefact: Vec3::new(0.0, 0.0, -1.0),
    };
    let mut store = CornerStore::<54>::default();
    let mut scratch = vec![0.0f32; chessboard::scratch_len(w, h)];
    let mut corners = [Corner::default(); 54];
    let mut sink = 0.0;
    for _ in 0..n {
        match stage.as_str() {
            "sequence" => {
                let mut seq = Sequence::new(cfg, artefact, store.buffers(&mut scratch)).unwrap();
                sink += measure_frames(&mut seq, Instant::from_micros(0), &ac, &pg)
                    .unwrap()
                    .pose()
                    .t_mm
                    .z;
            }
            "detect" => {
                sink += chessboard::detect(&pg, board, &mut scratch, &mut corners)
                    .unwrap()
                    .square_px
            }
            "spot" => sink += acv_core::spot::find_spot(&ac, &cfg.spot).unwrap().x_px,
            other => panic!("unknown stage {other}"),
        }
    }
    println!("{sink}");
}
