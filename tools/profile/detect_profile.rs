//! Runs the chessboard detector `N` times on the benchmark frame (the same scene as
//! `benches/chessboard.rs`: 2448×2048, 8 bit, 9×6 board at 5 m), for instruction counts under
//! callgrind without the renderer in the profile: the frame is rendered once into `FRAME.pgm`
//! and read back from there on later runs.
//!
//! ```sh
//! cargo run --release -p acv-sim --example detect_profile -- /tmp/bench_frame.pgm 0   # render only
//! valgrind --tool=callgrind target/release/examples/detect_profile /tmp/bench_frame.pgm 1
//! ```
//!
//! The difference between the counts of `N = 2` and `N = 1` is one detection.
use acv_core::chessboard::{Board as DBoard, Corner, detect, scratch_len};
use acv_core::image::ImageView;
use acv_frames::*;
use acv_sim::*;

fn main() {
    let mut args = std::env::args().skip(1);
    let path = std::path::PathBuf::from(args.next().expect("usage: detect_profile FRAME.pgm N"));
    let n: usize = args.next().map(|s| s.parse().expect("N")).unwrap_or(1);
    let f = if path.exists() {
        read_pgm(&path).expect("read frame")
    } else {
        let mut sc = BoardScene::instrument_5m();
        sc.pose.rotation_vector_rad = [0.05, -0.03, 0.2];
        sc.sensor = Sensor::typical(8);
        sc.exposure_e = 0.85 * sc.sensor.full_well_e / 0.9;
        let f = render_board(&sc).expect("render");
        write_pgm(&path, &f).expect("write frame");
        f
    };
    let data = f.to_u8().expect("8-bit frame");
    let (w, h) = (f.width as usize, f.height as usize);
    let img = ImageView::packed(&data, w, h).expect("view");
    let mut scratch = vec![0.0f32; scratch_len(w, h)];
    let mut out = [Corner::default(); 54];
    let mut sum = 0.0;
    for _ in 0..n {
        let d = detect(&img, DBoard::new(9, 6), &mut scratch, &mut out).expect("board found");
        sum += d.rms_sigma_px + out.iter().map(|c| c.x + c.y).sum::<f64>();
    }
    println!("{n} detections, checksum {sum:.6}");
}
