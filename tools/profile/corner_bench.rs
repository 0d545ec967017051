//! Renders the chessboard benchmark frames (the instrument's 2448×2048 frame, a 9×6 board of
//! 30 mm squares at 5 m, typical 8-bit sensor with shot and read noise, blur 0.8 px) at ten
//! sub-pixel shifts, runs ACVISION's detector on each (best of 5 timings) and writes
//! `frameNN.pgm`, `frameNN.truth.json` and `ours.json` into the output folder for
//! `tools/opencv/opencv_chessboard.py`.
//!
//! `cargo run --release -p acv-sim --example corner_bench -- OUT_DIR`
use acv_core::chessboard::{Board as DBoard, Corner, detect, scratch_len};
use acv_core::image::ImageView;
use acv_frames::*;
use acv_sim::*;
use serde_json::json;

fn main() {
    let dir = std::path::PathBuf::from(std::env::args().nth(1).expect("usage: corner_bench OUT_DIR"));
    std::fs::create_dir_all(&dir).unwrap();
    let mut frames = Vec::new();
    for k in 0..10 {
        let mut sc = BoardScene::instrument_5m();
        // 0.1 px steps of the image position (5 m / 14 492.75 px = 0.345 mm per px), a small
        // rotation so that rows and columns sample every phase.
        let shift_mm = 0.1 * k as f64 * 5000.0 / 14492.75;
        sc.pose = PoseSpec {
            rotation_vector_rad: [0.02, -0.015, 0.05 + 0.01 * k as f64],
            translation_mm: [shift_mm, 0.7 * shift_mm, 5000.0],
        };
        sc.sensor = Sensor::typical(8);
        sc.exposure_e = 0.85 * sc.sensor.full_well_e / 0.9;
        sc.seed = 1000 + k;
        let f = render_board(&sc).unwrap();
        let truth = board_truth(&sc).unwrap();
        write_pgm(dir.join(format!("frame{k:02}.pgm")), &f).unwrap();
        write_json(dir.join(format!("frame{k:02}.truth.json")), &truth).unwrap();
        let d8 = f.to_u8().unwrap();
        let img = ImageView::packed(&d8, f.width as usize, f.height as usize).unwrap();
        let mut scratch = vec![0.0f32; scratch_len(f.width as usize, f.height as usize)];
        let mut out = [Corner::default(); 54];
        let mut best = f64::INFINITY;
        for _ in 0..5 {
            let t = std::time::Instant::now();
            detect(&img, DBoard::new(9, 6), &mut scratch, &mut out).expect("board found");
            best = best.min(t.elapsed().as_secs_f64());
        }
        frames.push(json!({
            "frame": format!("frame{k:02}.pgm"),
            "time_ms": best * 1e3,
            "corners": out.iter().map(|c| json!({"i": c.i, "j": c.j, "x": c.x, "y": c.y, "sigma_px": c.sigma_px})).collect::<Vec<_>>(),
        }));
        eprintln!("frame {k}: {:.1} ms", best * 1e3);
    }
    std::fs::write(dir.join("ours.json"), serde_json::to_string_pretty(&frames).unwrap()).unwrap();
}
