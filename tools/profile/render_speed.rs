//! Time the full-size renders: `cargo run --release -p acv-sim --example render_speed`
//! (set `RAYON_NUM_THREADS=1` for one core).
use std::time::Instant;

use acv_sim::{Blur, BoardScene, SpotScene, render_board, render_board_electrons, render_spot};

fn main() {
    for sigma in [0.0, 0.1, 0.19, 0.5, 1.0, 2.5] {
        let mut s = BoardScene::instrument_5m();
        s.pose.rotation_vector_rad = [0.3, -0.4, 0.2];
        s.blur = Blur::Gaussian { sigma_px: sigma };
        let t = Instant::now();
        let e = render_board_electrons(&s).unwrap();
        let te = t.elapsed();
        let t = Instant::now();
        let f = render_board(&s).unwrap();
        let tf = t.elapsed();
        println!(
            "board 2448x2048 sigma {sigma}: electrons {:.3} s, full frame with noise {:.3} s (sum {})",
            te.as_secs_f64(),
            tf.as_secs_f64(),
            e.data.iter().sum::<f64>() as u64 + f.data.iter().map(|&v| v as u64).sum::<u64>()
        );
    }
    let mut s = BoardScene::instrument_5m();
    s.pose.rotation_vector_rad = [0.3, -0.4, 0.2];
    s.vignetting.cos_power = 4.0;
    s.vignetting.a2 = -0.3;
    let t = Instant::now();
    let f = render_board(&s).unwrap();
    println!(
        "board sigma 0.8 with vignetting: {:.3} s ({})",
        t.elapsed().as_secs_f64(),
        f.data[0]
    );
    let s = SpotScene::instrument([0.001, -0.002, -1.0]);
    let t = Instant::now();
    let f = render_spot(&s).unwrap();
    println!("spot 2448x2048: {:.3} s ({})", t.elapsed().as_secs_f64(), f.data[0]);
}
