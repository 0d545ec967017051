//! Instruction counts of the tracked detector (`chessboard::track`) against the whole-frame
//! detector on the same frame, for callgrind: three 2448×2048 12-bit frames of the 9×6 board at
//! 5 m moving 3 mm and −1 mm per frame (the scene of `acv-sim/benches/tracking.rs`,
//! `pg_moved/*`), rendered once into `DIR/moving-{0,1,2}.pgm` and read back on later runs.
//! Frames 0 and 1 are detected whole and give the tracker's prediction for frame 2; then `N`
//! times `MODE` on frame 2: `full` (the whole-frame detector), `predicted` (tracked from frame
//! 1 with the prediction), `unpredicted` (tracked from frame 1, no shift) or `still` (tracked
//! from frame 2's own detection).
//!
//! ```sh
//! cargo build --release -p acv-sim --example track_profile
//! target/release/examples/track_profile /tmp/trk full 0          # renders the frames once
//! for m in full predicted unpredicted still; do for n in 1 11; do
//!   valgrind --tool=callgrind --callgrind-out-file=cg.$m.$n target/release/examples/track_profile /tmp/trk $m $n
//! done; done
//! ```
//!
//! (the totals of `N = 11` less `N = 1`, over 10, are one call.)
use acv_core::chessboard::{Board as DBoard, Corner, detect, scratch_len, track};
use acv_core::image::ImageView;
use acv_core::sequence::Instant;
use acv_core::tracking::{SearchPath, Tracker, TrackingConfig};
use acv_frames::*;
use acv_sim::*;

fn frame(dir: &std::path::Path, k: u64) -> Frame {
    let path = dir.join(format!("moving-{k}.pgm"));
    if path.exists() {
        return read_pgm(&path).expect("read frame");
    }
    let mut cam = CameraSpec::pinhole(2448, 2048, 50.0 / 3.45e-3);
    cam.intrinsics.k1 = -0.05;
    let mut sc = BoardScene::new(cam, PoseSpec::facing(5000.0), Board::new(9, 6, 30.0));
    sc.seed = 40 + k;
    sc.pose.translation_mm = [3.0 * k as f64, -(k as f64), 5000.0];
    sc.pose.rotation_vector_rad = [0.02, -0.01, 0.3];
    let f = render_board(&sc).expect("render");
    std::fs::create_dir_all(dir).expect("frame directory");
    write_pgm(&path, &f).expect("write frame");
    f
}

fn main() {
    let mut args = std::env::args().skip(1);
    let dir = std::path::PathBuf::from(args.next().expect("usage: track_profile DIR MODE N"));
    let mode = args.next().expect("MODE: full, predicted, unpredicted or still");
    let n: usize = args.next().map(|s| s.parse().expect("N")).unwrap_or(1);
    let frames: Vec<Frame> = (0..3).map(|k| frame(&dir, k)).collect();
    let (w, h) = (frames[0].width as usize, frames[0].height as usize);
    let views: Vec<_> = frames
        .iter()
        .map(|f| ImageView::packed(&f.data, w, h).unwrap().with_bits(f.bits).unwrap())
        .collect();
    let board = DBoard::new(9, 6);
    let mut scratch = vec![0.0f32; scratch_len(w, h)];
    let mut c = [[Corner::default(); 54]; 3];
    let d0 = detect(&views[0], board, &mut scratch, &mut c[0]).expect("frame 0");
    let d1 = detect(&views[1], board, &mut scratch, &mut c[1]).expect("frame 1");
    let mut tr = Tracker::new();
    tr.record_board(Instant::from_micros(0), SearchPath::FullFrame, Some((&d0, &c[0])));
    tr.record_board(Instant::from_micros(50_000), SearchPath::FullFrame, Some((&d1, &c[1])));
    let shift = tr
        .board_prediction(&TrackingConfig::default(), Instant::from_micros(100_000), (0, 0), w, h)
        .expect("prediction")
        .shift_px;
    let (prev, pdet, shift) = match mode.as_str() {
        "full" | "predicted" => (c[1], d1, shift),
        "unpredicted" => (c[1], d1, (0.0, 0.0)),
        "still" => {
            let d2 = detect(&views[2], board, &mut scratch, &mut c[2]).expect("frame 2");
            (c[2], d2, (0.0, 0.0))
        }
        m => panic!("unknown mode {m}"),
    };
    let mut out = [Corner::default(); 54];
    let mut sum = 0.0;
    for _ in 0..n {
        let d = if mode == "full" {
            detect(&views[2], board, &mut scratch, &mut out).expect("board found")
        } else {
            out = prev;
            track(&views[2], board, &pdet, shift, &mut out).expect("tracked")
        };
        sum += d.rms_sigma_px + out.iter().map(|c| c.x + c.y).sum::<f64>();
    }
    println!("{mode}: {n} calls, shift {shift:?}, checksum {sum:.6}");
}
