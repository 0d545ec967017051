//! The camera bundle's speed on 50 synthetic views x 204 corners (17 x 12 board), seeded, with
//! the corners written to `target/calib_speed_corners.json` so that
//! `tools/opencv/calib_speed.py` times OpenCV's `calibrateCamera` on exactly the same data.
//!
//!     cargo run --release -p acv-calib --example calib_speed
//!     python3 tools/opencv/calib_speed.py
//!
//! Prints the median of 7 runs of `acv_calib::calibrate` (single thread) and its RMS.

use std::time::Instant;

use acv_calib::{Free, Options, View, calibrate};
use acv_core::camera::Intrinsics;
use acv_core::math::Vec3;
use acv_core::pose::Pose;
use acv_core::rotation::exp_so3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

fn main() {
    let (w, h) = (1920u32, 1200u32);
    let k = Intrinsics {
        fx: 1650.0,
        fy: 1648.0,
        cx: 962.3,
        cy: 597.1,
        k1: -0.12,
        k2: 0.08,
        p1: 3e-4,
        p2: -2e-4,
        k3: 0.0,
    };
    let (cols, rows, sq) = (17, 12, 15.0);
    let mut rng = ChaCha8Rng::seed_from_u64(42);
    let noise = Normal::new(0.0, 0.05).unwrap();
    let mut views = Vec::new();
    while views.len() < 50 {
        let tilt = rng.random_range(10f64..45.0).to_radians();
        let az = rng.random_range(0.0..std::f64::consts::TAU);
        let r = exp_so3(&Vec3::new(tilt * az.cos(), tilt * az.sin(), 0.0))
            * exp_so3(&Vec3::new(0.0, 0.0, rng.random_range(-0.5..0.5)));
        let c = r * Vec3::new(8.0 * sq, 5.5 * sq, 0.0);
        let t = Vec3::new(
            rng.random_range(-200.0..200.0),
            rng.random_range(-120.0..120.0),
            rng.random_range(500.0..900.0),
        ) - c;
        let pose = Pose { r, t_mm: t };
        let mut pts = Vec::new();
        let mut px = Vec::new();
        let mut ok = true;
        for j in 0..rows {
            for i in 0..cols {
                let p = [i as f64 * sq, j as f64 * sq, 0.0];
                match k.project(&pose.transform(&Vec3::new(p[0], p[1], 0.0))) {
                    Ok(uv) if uv.x > 2.0 && uv.y > 2.0 && uv.x < w as f64 - 3.0 && uv.y < h as f64 - 3.0 => {
                        pts.push(p);
                        px.push([uv.x + noise.sample(&mut rng), uv.y + noise.sample(&mut rng)]);
                    }
                    _ => ok = false,
                }
            }
        }
        if ok {
            views.push(View {
                name: format!("v{}", views.len()),
                points_mm: pts,
                sigma_px: vec![0.05; px.len()],
                pixels: px,
            });
        }
    }
    let options = Options {
        free: Free::ALL.fix_k3(),
        ..Options::default()
    };
    let mut times = Vec::new();
    let mut rms = 0.0;
    for _ in 0..7 {
        let t0 = Instant::now();
        let c = calibrate(&views, w, h, &options).unwrap();
        times.push(t0.elapsed().as_secs_f64());
        rms = c.rms_px;
    }
    times.sort_by(f64::total_cmp);
    println!(
        "acv-calib: 50 views x {} corners, median {:.1} ms, RMS {:.4} px",
        views[0].pixels.len(),
        times[3] * 1e3,
        rms
    );
    let json = serde_like(&views, w, h);
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../target");
    std::fs::write(dir.join("calib_speed_corners.json"), json).unwrap();
}

/// The views as JSON by hand (this crate has no serde): `{"width", "height", "views": [{"points", "pixels"}]}`.
fn serde_like(views: &[View], w: u32, h: u32) -> String {
    let mut s = format!("{{\"width\":{w},\"height\":{h},\"views\":[");
    for (n, v) in views.iter().enumerate() {
        if n > 0 {
            s.push(',');
        }
        let p: Vec<String> = v
            .points_mm
            .iter()
            .map(|p| format!("[{},{},{}]", p[0], p[1], p[2]))
            .collect();
        let q: Vec<String> = v.pixels.iter().map(|p| format!("[{:?},{:?}]", p[0], p[1])).collect();
        s.push_str(&format!(
            "{{\"points\":[{}],\"pixels\":[{}]}}",
            p.join(","),
            q.join(",")
        ));
    }
    s.push_str("]}");
    s
}
