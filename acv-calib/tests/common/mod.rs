//! The synthetic camera, board and views shared by the calibration tests (seeded: the same
//! seed draws the same views in every test file).
#![allow(dead_code)]

use acv_calib::View;
use acv_core::camera::Intrinsics;
use acv_core::math::Vec3;
use acv_core::pose::Pose;
use acv_core::rotation::exp_so3;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

pub const W: u32 = 1280;
pub const H: u32 = 960;

pub fn truth() -> Intrinsics {
    Intrinsics {
        fx: 1200.0,
        fy: 1192.0,
        cx: 645.3,
        cy: 478.1,
        k1: -0.21,
        k2: 0.12,
        p1: 8e-4,
        p2: -5e-4,
        k3: 0.0,
    }
}

/// A 9 x 6 board of 30 mm squares, corners in row-major order.
pub fn board() -> Vec<[f64; 3]> {
    let mut p = Vec::new();
    for j in 0..6 {
        for i in 0..9 {
            p.push([i as f64 * 30.0, j as f64 * 30.0, 0.0]);
        }
    }
    p
}

/// `n` views at 450-800 mm, tilted up to 45 deg about random in-plane axes, the board
/// anywhere in the image with every corner inside it, pixels with Gaussian noise `sigma`.
/// `n` views of [`board`] seen by `k` from seeded random poses (tilt 10-45 deg, 450-800 mm),
/// every corner inside the image, pixel noise `sigma`; `point` maps a board point to the 3-D point
/// that is imaged (the flat board, or a bent one). Returns the views and their poses.
pub fn views(
    rng: &mut ChaCha8Rng,
    k: &Intrinsics,
    n: usize,
    sigma: f64,
    point: impl Fn(&[f64; 3]) -> Vec3,
) -> (Vec<View>, Vec<Pose>) {
    let pts = board();
    let noise = Normal::new(0.0, sigma).unwrap();
    let mut out = Vec::new();
    let mut poses = Vec::new();
    while out.len() < n {
        let tilt = rng.random_range(10f64..45.0).to_radians();
        let az = rng.random_range(0.0..std::f64::consts::TAU);
        let roll = rng.random_range(-0.5..0.5);
        let r = exp_so3(&Vec3::new(tilt * az.cos(), tilt * az.sin(), 0.0)) * exp_so3(&Vec3::new(0.0, 0.0, roll));
        let z = rng.random_range(450.0..800.0);
        let c = r * Vec3::new(120.0, 75.0, 0.0);
        let t = Vec3::new(rng.random_range(-150.0..150.0), rng.random_range(-110.0..110.0), z) - c;
        let pose = Pose { r, t_mm: t };
        let mut pixels = Vec::new();
        let mut ok = true;
        for p in &pts {
            match k.project(&pose.transform(&point(p))) {
                Ok(uv) if uv.x > 5.0 && uv.y > 5.0 && uv.x < W as f64 - 6.0 && uv.y < H as f64 - 6.0 => {
                    pixels.push([uv.x + noise.sample(rng), uv.y + noise.sample(rng)])
                }
                _ => ok = false,
            }
        }
        if ok {
            out.push(View {
                name: format!("view{}", out.len()),
                points_mm: pts.clone(),
                pixels,
                sigma_px: vec![sigma; pts.len()],
            });
            poses.push(pose);
        }
    }
    (out, poses)
}
