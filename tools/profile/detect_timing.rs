//! Times the chessboard detector on the instrument's full frame (2448×2048, 9×6 board at 5 m):
//! `cargo run --release -p acv-sim --example detect_timing`.
use acv_core::chessboard::{Board as DBoard, Corner, detect, scratch_len};
use acv_core::image::ImageView;
use acv_sim::*;
fn main() {
    let mut sc = BoardScene::instrument_5m();
    sc.pose.rotation_vector_rad = [0.05, -0.03, 0.2];
    sc.sensor = Sensor::typical(8);
    sc.exposure_e = 0.85 * sc.sensor.full_well_e / 0.9;
    let f = render_board(&sc).unwrap();
    let d8: Vec<u8> = f.data.iter().map(|&v| v as u8).collect();
    let img = ImageView::packed(&d8, f.width as usize, f.height as usize).unwrap();
    let mut scratch = vec![0.0f32; scratch_len(f.width as usize, f.height as usize)];
    let mut out = [Corner::default(); 54];
    let mut best = f64::INFINITY;
    for _ in 0..10 {
        let t = std::time::Instant::now();
        let r = detect(&img, DBoard::new(9, 6), &mut scratch, &mut out);
        best = best.min(t.elapsed().as_secs_f64());
        assert!(r.is_ok(), "{r:?}");
    }
    println!("detect 2448x2048 u8: best of 10 = {:.2} ms", best * 1e3);
}
