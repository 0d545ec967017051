//! The defocus (pillbox) PSF against independent references.
//!
//! - Board: the renderer's sub-pixel cell grid (n × n offsets per pixel, exact disc area per
//!   cell) against a polar quadrature of the disc average of the exact box ⊗ Gaussian pixel
//!   value (`board_pixel_defocus_reference`: Gauss–Legendre rings × trapezoidal angles, no cell
//!   grid), at pixels on edges and at corners of a tilted board, for a pure pillbox and for a
//!   pillbox ⊗ Gaussian. The reference's own convergence is checked by refining it.
//! - Spot: the defocused Gaussian spot against a 2-D polar Gauss–Legendre integral of the
//!   closed-form Gaussian ⊗ box pixel response over the disc (2e-12 of the peak); total light.

use acv_sim::{
    Blur, Board, BoardScene, CameraSpec, PoseSpec, Sensor, SpotScene, SpotShape, board_pixel_defocus_reference,
    render_board_electrons, render_spot_electrons, spot_centre,
};

fn board_scene(blur: Blur) -> BoardScene {
    let camera = CameraSpec::pinhole(72, 60, 900.0);
    let pose = PoseSpec {
        rotation_vector_rad: [0.25, -0.35, 0.3],
        translation_mm: [3.0, -2.0, 400.0],
    };
    let mut s = BoardScene::new(camera, pose, Board::new(3, 2, 10.0));
    s.blur = blur;
    s.sensor = Sensor::noiseless(16);
    s
}

/// Pixels near corners and on edges of the board (found from the noise-free Gaussian render's
/// strongest gradients), plus one flat pixel.
fn probe_pixels(scene: &BoardScene) -> Vec<(u32, u32)> {
    let mut s = scene.clone();
    s.blur = Blur::Gaussian { sigma_px: 0.5 };
    let img = render_board_electrons(&s).unwrap();
    let mut g: Vec<(f64, u32, u32)> = Vec::new();
    for y in 4..img.height - 4 {
        for x in 4..img.width - 4 {
            let gx = img.get(x + 1, y) - img.get(x - 1, y);
            let gy = img.get(x, y + 1) - img.get(x, y - 1);
            g.push((gx.abs() * gy.abs(), x, y)); // large at corners
        }
    }
    g.sort_by(|a, b| b.0.total_cmp(&a.0));
    let mut out: Vec<(u32, u32)> = Vec::new();
    for (_, x, y) in g {
        if out
            .iter()
            .all(|&(a, b)| (a as i64 - x as i64).abs() + (b as i64 - y as i64).abs() > 6)
        {
            out.push((x, y));
        }
        if out.len() == 5 {
            break;
        }
    }
    out.push((2, 2));
    out
}

fn board_error(radius_px: f64, sigma_px: f64, supersampling: u32) -> f64 {
    let scene = board_scene(Blur::Defocus {
        radius_px,
        sigma_px,
        supersampling,
    });
    let img = render_board_electrons(&scene).unwrap();
    let contrast = scene.board.white - scene.board.black;
    let mut worst: f64 = 0.0;
    for (x, y) in probe_pixels(&scene) {
        let v = img.get(x, y) / scene.exposure_e;
        let r = board_pixel_defocus_reference(&scene, x as f64, y as f64, 8, 8, 256).unwrap();
        let r2 = board_pixel_defocus_reference(&scene, x as f64, y as f64, 16, 8, 512).unwrap();
        // The reference must be converged far below the error measured.
        assert!(
            (r - r2).abs() / contrast < 2e-6,
            "reference not converged at ({x}, {y}): {r} vs {r2}"
        );
        let e = (v - r2).abs() / contrast;
        println!(
            "R {radius_px} sigma {sigma_px} n {supersampling}: pixel ({x}, {y}) value {v:.8} ref {r2:.8} error {e:.2e}"
        );
        worst = worst.max(e);
    }
    worst
}

#[test]
fn defocused_board_matches_the_disc_average_reference() {
    // Measured: pure pillbox R = 2 px, n = 8: 3.5e-5 of the contrast (n = 16: 8.3e-6, the
    // cell-midpoint rule's second order); R = 2 ⊗ σ 0.5, n = 8: 3.8e-5. The bounds are those
    // measured values times 2 (set after measuring); n = 16 must improve on n = 8 by > 3×.
    let e8 = board_error(2.0, 0.0, 8);
    let e16 = board_error(2.0, 0.0, 16);
    let eg = board_error(2.0, 0.5, 8);
    println!("max errors: pillbox n=8 {e8:.2e}, n=16 {e16:.2e}; pillbox+gauss n=8 {eg:.2e}");
    assert!(e8 < 7e-5, "pillbox n=8 error {e8}");
    assert!(e16 < e8 / 3.0, "no second-order convergence: n=16 {e16} vs n=8 {e8}");
    assert!(eg < 7.6e-5, "pillbox + gaussian n=8 error {eg}");
}

#[test]
fn defocus_keeps_flat_areas_and_is_refused_out_of_range() {
    let scene = board_scene(Blur::Defocus {
        radius_px: 1.5,
        sigma_px: 0.0,
        supersampling: 8,
    });
    let img = render_board_electrons(&scene).unwrap();
    // Inside the white margin, farther than the disc from every edge: the white level exactly.
    let white = scene.board.white * scene.exposure_e;
    assert!((img.get(2, 2) - white).abs() < 1e-12 * white);
    for bad in [
        Blur::Defocus {
            radius_px: 0.0,
            sigma_px: 0.0,
            supersampling: 8,
        },
        Blur::Defocus {
            radius_px: 2.0,
            sigma_px: 0.0,
            supersampling: 4,
        },
    ] {
        assert!(render_board_electrons(&board_scene(bad)).is_err());
    }
}

/// Closed-form pixel response of a Gaussian ⊗ box, 1-D.
fn frac(u: f64, sigma: f64) -> f64 {
    let k = 1.0 / (sigma * std::f64::consts::SQRT_2);
    0.5 * (libm::erf((u + 0.5) * k) - libm::erf((u - 0.5) * k))
}

#[test]
fn defocused_spot_matches_a_polar_reference_and_keeps_the_light() {
    let mut s = SpotScene::instrument([0.002, -0.0015, -1.0]);
    s.camera.width = 64;
    s.camera.height = 64;
    s.camera.intrinsics.cx = 31.5;
    s.camera.intrinsics.cy = 31.5;
    s.autocollimator.zero_px = [31.5, 31.5];
    s.autocollimator.focal_px = 800.0;
    s.background_e = 0.0;
    let (radius, sigma) = (3.0, 0.4);
    s.spot = SpotShape::Defocus {
        radius_px: radius,
        sigma_px: sigma,
    };
    let c = spot_centre(&s).unwrap().unwrap();
    let img = render_spot_electrons(&s).unwrap();
    let (mut sum, mut mx, mut my) = (0.0, 0.0, 0.0);
    for y in 0..64 {
        for x in 0..64 {
            let v = img.get(x, y);
            sum += v;
            mx += v * x as f64;
            my += v * y as f64;
        }
    }
    assert!((sum / s.spot_e - 1.0).abs() < 1e-10, "light {sum} vs {}", s.spot_e);
    println!("centroid error {:.2e}, {:.2e}", mx / sum - c[0], my / sum - c[1]);
    // Polar reference: 64 rings × 16-point Gauss–Legendre in ρ, 1024 angles.
    let (gx, gw): (Vec<f64>, Vec<f64>) = {
        let n = 16;
        let mut x = vec![0.0; n];
        let mut w = vec![0.0; n];
        for i in 0..n {
            let mut z = (std::f64::consts::PI * (i as f64 + 0.75) / (n as f64 + 0.5)).cos();
            let mut dp = 0.0;
            for _ in 0..100 {
                let (mut p0, mut p1) = (1.0, z);
                for k in 2..=n {
                    let p2 = ((2 * k - 1) as f64 * z * p1 - (k - 1) as f64 * p0) / k as f64;
                    p0 = p1;
                    p1 = p2;
                }
                dp = n as f64 * (z * p1 - p0) / (z * z - 1.0);
                let dz = p1 / dp;
                z -= dz;
                if dz.abs() < 1e-16 {
                    break;
                }
            }
            x[i] = z;
            w[i] = 2.0 / ((1.0 - z * z) * dp * dp);
        }
        (x, w)
    };
    let mut worst: f64 = 0.0;
    let peak = img.data.iter().cloned().fold(0.0, f64::max);
    for (dx, dy) in [(0i64, 0i64), (2, 1), (3, 0), (-3, -1), (0, 4), (-2, -3)] {
        let (x, y) = ((c[0].round() as i64 + dx) as u32, (c[1].round() as i64 + dy) as u32);
        let (px, py) = (x as f64 - c[0], y as f64 - c[1]);
        let rings = 64;
        let nt = 1024;
        let mut acc = 0.0;
        for p in 0..rings {
            let (r0, r1) = (radius * p as f64 / rings as f64, radius * (p + 1) as f64 / rings as f64);
            for (z, w) in gx.iter().zip(&gw) {
                let rho = 0.5 * (r0 + r1) + 0.5 * (r1 - r0) * z;
                let mut ring = 0.0;
                for k in 0..nt {
                    let t = 2.0 * std::f64::consts::PI * k as f64 / nt as f64;
                    ring += frac(px - rho * t.cos(), sigma) * frac(py - rho * t.sin(), sigma);
                }
                acc += w * 0.5 * (r1 - r0) * rho * ring * 2.0 * std::f64::consts::PI / nt as f64;
            }
        }
        let reference = s.spot_e * acc / (std::f64::consts::PI * radius * radius);
        let e = (img.get(x, y) - reference).abs() / peak;
        println!(
            "spot pixel ({x}, {y}): {} vs {reference}: {e:.1e} of the peak",
            img.get(x, y)
        );
        worst = worst.max(e);
    }
    assert!(worst < 1e-9, "defocused spot error {worst} of the peak");
    // The pixel centroid of a sharp-edged disc is *not* its centre (Σ x v = ∫ f(t) round(t) dt:
    // the sawtooth round(t) − t meets the disc's slowly decaying spectrum; 1.7e-4 px here), so
    // it is only printed; the pixel values above are the check.
}
