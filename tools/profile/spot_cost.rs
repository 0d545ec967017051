//! Instruction-count probe of the spot finder on the instrument's frame (run under
//! `valgrind --tool=callgrind`): renders the `spot-5m-full`-like frame once, then runs
//! `find_spot` `N` times (first argument, default 20) with the gain estimated (or configured
//! with a second argument `known`), optionally an Airy spot (r₀ 1.79 px) fitted with the Airy model (`airy`).

use acv_core::image::ImageView;
use acv_core::spot::{SpotConfig, SpotModel, find_spot};
use acv_sim::{SpotScene, render_spot};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let n: usize = args.get(1).and_then(|a| a.parse().ok()).unwrap_or(20);
    let mut scene = SpotScene::instrument([0.000_581_776_162_989_055_3, 0.000_872_664_515_235_149_6, -1.0]);
    scene.spot_e = 100_000.0;
    scene.seed = 102;
    if args.iter().any(|a| a == "airy") {
        // 633 nm at f/8 on 3.45 µm pixels (r₀ = 1.79 px), 20 000 e⁻ (peak below full well).
        scene.spot = acv_sim::SpotShape::airy_from_optics(0.633, 8.0, 3.45, 24.0);
        scene.spot_e = 20_000.0;
    }
    let f = render_spot(&scene).expect("render");
    let img = ImageView::packed(&f.data, f.width as usize, f.height as usize)
        .expect("view")
        .with_bits(f.bits)
        .expect("bits");
    let cfg = SpotConfig {
        gain_dn_per_e: args.iter().any(|a| a == "known").then_some(scene.sensor.gain_dn_per_e),
        model: if args.iter().any(|a| a == "airy") {
            SpotModel::Airy
        } else {
            SpotModel::Gaussian
        },
        ..SpotConfig::default()
    };
    let mut sum = 0.0;
    for _ in 0..n {
        let s = find_spot(&img, &cfg).expect("spot");
        sum += s.x_px;
    }
    println!("{} runs, mean x {:.6}", n, sum / n as f64);
}
