//! The truth agrees with the rendered intensities: edges and corners found in noise-free
//! renders sit where the truth says, spot centroids equal the truth spot centre, and the truth
//! record carries the core's exact projections.

use acv_core::math::Vec3;
use acv_sim::{
    Blur, Board, BoardScene, BoardTruth, CameraSpec, ExtraSpot, Image, PoseSpec, Sensor, SpotScene, SpotShape,
    Vignetting, board_truth, render_board_electrons, render_spot, render_spot_electrons, spot_truth, to_json,
};

fn phi(z: f64) -> f64 {
    0.5 * (1.0 + libm::erf(z / std::f64::consts::SQRT_2))
}

/// Gauss–Legendre rule on [-1, 1] (midpoint-free Newton iteration).
fn gl(n: usize) -> Vec<(f64, f64)> {
    let mut out = Vec::new();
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
        out.push((z, 2.0 / ((1.0 - z * z) * dp * dp)));
    }
    out
}

/// Straight-edge profile: the fraction of a pixel's response on the side `n·x < d`.
fn profile(d: f64, n: [f64; 2], sigma: f64, rule: &[(f64, f64)]) -> f64 {
    let mut s = 0.0;
    for &(x1, w1) in rule {
        for &(x2, w2) in rule {
            s += w1 * w2 * phi((d - n[0] * 0.5 * x1 - n[1] * 0.5 * x2) / sigma);
        }
    }
    0.25 * s
}

/// Invert the profile: the `d` with `profile(d) = f` (bisection, the profile is monotone).
fn invert_profile(f: f64, n: [f64; 2], sigma: f64, rule: &[(f64, f64)]) -> f64 {
    let (mut lo, mut hi) = (-10.0 * sigma - 1.0, 10.0 * sigma + 1.0);
    for _ in 0..80 {
        let m = 0.5 * (lo + hi);
        if profile(m, n, sigma, rule) < f {
            lo = m;
        } else {
            hi = m;
        }
    }
    0.5 * (lo + hi)
}

fn noiseless(camera: CameraSpec, pose: PoseSpec, board: Board, sigma: f64) -> BoardScene {
    let mut s = BoardScene::new(camera, pose, board);
    s.blur = Blur::Gaussian { sigma_px: sigma };
    s.exposure_e = 1.0;
    s.sensor = Sensor::noiseless(16);
    s
}

fn corner(t: &BoardTruth, i: u32, j: u32) -> [f64; 2] {
    let c = t.corners.iter().find(|c| c.i == i && c.j == j).unwrap();
    [c.x, c.y]
}

/// Sub-pixel edge points measured from the intensities of pixels near the straight edge
/// `a → b` (pixels whose support meets no other edge): each pixel value gives its distance to
/// the edge through the profile; the point is the pixel centre moved back by that distance.
fn edge_points(
    img: &Image,
    s: &BoardScene,
    a: [f64; 2],
    b: [f64; 2],
    sigma: f64,
    rule: &[(f64, f64)],
) -> Vec<[f64; 2]> {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let len = (dx * dx + dy * dy).sqrt();
    let n = [-dy / len, dx / len];
    let reach = 0.5 + 6.5 * sigma + 1.0;
    let margin = 2.0 * reach;
    let (white, black) = (s.board.white, s.board.black);
    let mut pts = Vec::new();
    // Which side is dark: sample the render well inside each side at the edge midpoint.
    let mid = [0.5 * (a[0] + b[0]), 0.5 * (a[1] + b[1])];
    let probe = |k: f64| img.get((mid[0] + k * n[0]).round() as u32, (mid[1] + k * n[1]).round() as u32);
    let plus_dark = probe(2.0 * reach) < probe(-2.0 * reach);
    let (lp, lm) = if plus_dark { (black, white) } else { (white, black) };
    let (x0, x1) = (a[0].min(b[0]) - reach, a[0].max(b[0]) + reach);
    let (y0, y1) = (a[1].min(b[1]) - reach, a[1].max(b[1]) + reach);
    for y in y0.ceil().max(0.0) as u32..=(y1.floor() as u32).min(img.height - 1) {
        for x in x0.ceil().max(0.0) as u32..=(x1.floor() as u32).min(img.width - 1) {
            let (u, v) = (x as f64, y as f64);
            let d = (u - a[0]) * n[0] + (v - a[1]) * n[1];
            let along = ((u - a[0]) * dx + (v - a[1]) * dy) / len;
            // Keep the steep part of the profile only (well-conditioned inversion).
            if d.abs() > 0.5 + sigma || along < margin || along > len - margin {
                continue;
            }
            let frac_plus = (img.get(x, y) - lm) / (lp - lm);
            // Fraction on the +n side = 1 − profile(−d)  ⇒  d = −profile⁻¹(1 − frac).
            let d_meas = -invert_profile(1.0 - frac_plus, n, sigma, rule);
            pts.push([u - d_meas * n[0], v - d_meas * n[1]]);
        }
    }
    pts
}

/// Total-least-squares line `(point, unit direction)`.
fn fit_line(p: &[[f64; 2]]) -> ([f64; 2], [f64; 2]) {
    let n = p.len() as f64;
    let mx = p.iter().map(|q| q[0]).sum::<f64>() / n;
    let my = p.iter().map(|q| q[1]).sum::<f64>() / n;
    let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
    for q in p {
        let (x, y) = (q[0] - mx, q[1] - my);
        sxx += x * x;
        sxy += x * y;
        syy += y * y;
    }
    let th = 0.5 * (2.0 * sxy).atan2(sxx - syy);
    ([mx, my], [th.cos(), th.sin()])
}

fn intersect(l1: ([f64; 2], [f64; 2]), l2: ([f64; 2], [f64; 2])) -> [f64; 2] {
    let (p, d) = l1;
    let (q, e) = l2;
    let den = d[0] * e[1] - d[1] * e[0];
    let t = ((q[0] - p[0]) * e[1] - (q[1] - p[1]) * e[0]) / den;
    [p[0] + t * d[0], p[1] + t * d[1]]
}

#[test]
fn corners_from_edge_intensities_match_truth() {
    // Pinhole with strong tilt: measure edge points from the intensities on both sides of every
    // interior corner along both board lines, fit the two lines, intersect, compare.
    let cam = CameraSpec::pinhole(640, 520, 2200.0);
    let pose = PoseSpec {
        rotation_vector_rad: [0.55, -0.4, 0.3],
        translation_mm: [1.1, -2.3, 800.0],
    };
    let board = Board::new(4, 3, 22.0);
    let rule = gl(24);
    for sigma in [0.3, 0.9] {
        let s = noiseless(cam, pose.clone(), board.clone(), sigma);
        let img = render_board_electrons(&s).unwrap();
        let t = board_truth(&s).unwrap();
        let mut worst: f64 = 0.0;
        for j in 1..board.rows - 1 {
            for i in 1..board.cols - 1 {
                let c = corner(&t, i, j);
                let mut hor = edge_points(&img, &s, corner(&t, i - 1, j), c, sigma, &rule);
                hor.extend(edge_points(&img, &s, c, corner(&t, i + 1, j), sigma, &rule));
                let mut ver = edge_points(&img, &s, corner(&t, i, j - 1), c, sigma, &rule);
                ver.extend(edge_points(&img, &s, c, corner(&t, i, j + 1), sigma, &rule));
                assert!(hor.len() > 20 && ver.len() > 20);
                let m = intersect(fit_line(&hor), fit_line(&ver));
                let err = ((m[0] - c[0]).powi(2) + (m[1] - c[1]).powi(2)).sqrt();
                worst = worst.max(err);
            }
        }
        println!("sigma {sigma}: worst |corner from intensities - truth| = {worst:.2e} px");
        assert!(worst < 0.002, "sigma {sigma}: {worst}");
    }
}

#[test]
fn edge_crossings_follow_the_distorted_truth_curve() {
    // Strong distortion: the edge between two inner corners is the image of a straight board
    // segment, a curve. Every intensity-derived edge point must lie on that curve (projected
    // with the core) within 0.002 px, measured along the local normal.
    let mut cam = CameraSpec::pinhole(420, 340, 900.0);
    cam.intrinsics.k1 = -0.3;
    cam.intrinsics.k2 = 0.1;
    cam.intrinsics.p1 = 0.001;
    cam.intrinsics.p2 = -0.0015;
    let pose = PoseSpec {
        rotation_vector_rad: [0.45, 0.3, -0.2],
        translation_mm: [3.0, 2.0, 330.0],
    };
    let board = Board::new(4, 3, 16.0);
    let rule = gl(24);
    let sigma = 0.7;
    let s = noiseless(cam, pose.clone(), board.clone(), sigma);
    let img = render_board_electrons(&s).unwrap();
    let t = board_truth(&s).unwrap();
    let k = cam.intrinsics;
    let p = pose.pose();
    let proj = |x: f64, y: f64| {
        let q = k.project(&p.transform(&Vec3::new(x, y, 0.0))).unwrap();
        [q.x, q.y]
    };
    let mut worst: f64 = 0.0;
    let mut count = 0;
    for j in 0..board.rows {
        for i in 0..board.cols - 1 {
            let (ba, bb) = (
                board.corner_mm(i as i64, j as i64),
                board.corner_mm(i as i64 + 1, j as i64),
            );
            let (a, b) = (corner(&t, i, j), corner(&t, i + 1, j));
            // Edge points from the chord's geometry (the curve is within a small sagitta of it).
            for q in edge_points(&img, &s, a, b, sigma, &rule) {
                // Distance from q to the exact curve: minimise over the board parameter.
                let (mut lo, mut hi) = (0.0, 1.0);
                let dist2 = |tt: f64| {
                    let c = proj(ba[0] + tt * (bb[0] - ba[0]), ba[1] + tt * (bb[1] - ba[1]));
                    (c[0] - q[0]).powi(2) + (c[1] - q[1]).powi(2)
                };
                for _ in 0..200 {
                    let m1 = lo + (hi - lo) / 3.0;
                    let m2 = hi - (hi - lo) / 3.0;
                    if dist2(m1) < dist2(m2) {
                        hi = m2;
                    } else {
                        lo = m1;
                    }
                }
                worst = worst.max(dist2(0.5 * (lo + hi)).sqrt());
                count += 1;
            }
        }
    }
    println!("{count} edge points, worst distance to the distorted truth curve {worst:.2e} px");
    assert!(count > 200);
    assert!(worst < 0.002, "{worst}");
}

#[test]
fn truth_record_holds_core_projections_and_round_trips() {
    let mut s = BoardScene::instrument_5m();
    s.pose.rotation_vector_rad = [0.02, -0.3, 0.1];
    s.camera.intrinsics.k1 = -0.05;
    s.occluders.push(acv_sim::Patch {
        centre_mm: [0.0, 0.0],
        size_mm: [5.0, 5.0],
        reflectance: 0.5,
    });
    let t = board_truth(&s).unwrap();
    assert_eq!(t.corners.len(), 54);
    let k = s.camera.intrinsics;
    let p = s.pose.pose();
    for c in &t.corners {
        let x = (c.i as f64 - 4.0) * 30.0;
        let y = (c.j as f64 - 2.5) * 30.0;
        assert_eq!(c.board_mm, [x, y]);
        let q = k.project(&p.transform(&Vec3::new(x, y, 0.0))).unwrap();
        assert_eq!((c.x, c.y), (q.x, q.y), "bit-identical to the core's projection");
        assert!(c.in_image);
        assert_eq!(c.occluded, x == 0.0 && y.abs() <= 2.5, "corner ({}, {})", c.i, c.j);
    }
    // Corner (0, 0) is the corner of black square (0, 0) and lies at negative x and y.
    assert!(t.corners[0].board_mm[0] < 0.0 && t.corners[0].board_mm[1] < 0.0);
    let n = t.mirror_normal_camera.unwrap();
    let expect = p.r * Vec3::new(0.0, 0.0, -1.0);
    assert!((Vec3::from(n) - expect).norm() < 1e-15);
    let json = to_json(&t).unwrap();
    let back: BoardTruth = serde_json::from_str(&json).unwrap();
    assert_eq!(back, t, "JSON round trip is exact");
}

/// Background-subtracted centroid over a square window of half-width `half` centred on `c` in
/// continuous coordinates (edge pixels weighted by their overlap with the window), so the window
/// itself is symmetric about `c`.
fn centroid(img: &Image, bg: f64, c: [f64; 2], half: f64) -> [f64; 2] {
    let overlap = |p: f64, c: f64| ((p + 0.5).min(c + half) - (p - 0.5).max(c - half)).clamp(0.0, 1.0);
    let (mut s, mut sx, mut sy) = (0.0, 0.0, 0.0);
    let (y0, y1) = ((c[1] - half).floor() as i64, (c[1] + half).ceil() as i64);
    let (x0, x1) = ((c[0] - half).floor() as i64, (c[0] + half).ceil() as i64);
    for y in y0..=y1 {
        for x in x0..=x1 {
            let w = overlap(x as f64, c[0]) * overlap(y as f64, c[1]);
            let v = w * (img.get(x as u32, y as u32) - bg);
            s += v;
            sx += v * x as f64;
            sy += v * y as f64;
        }
    }
    [sx / s, sy / s]
}

#[test]
fn spot_centroid_equals_truth() {
    // Tilts of a few hundred arc-seconds; Gaussian and Airy spots; noise-free.
    let normal = acv_core::autocollimation::normal_from_tilts(1.3e-3, -0.9e-3);
    let mut s = SpotScene::instrument([normal.x, normal.y, normal.z]);
    s.vignetting = Vignetting {
        cos_power: 4.0,
        a2: -0.2,
        a4: 0.0,
        gradient: [0.05, -0.03],
    };
    let t = spot_truth(&s).unwrap();
    let c = t.spot_px.unwrap();
    let ac = s.autocollimator.autocollimator();
    let expect = ac.spot_from_normal(&normal).unwrap();
    assert_eq!(c, [expect.x, expect.y]);
    // The background is vignetted per pixel, so subtract it per pixel.
    let mut s0 = s.clone();
    s0.spot_e = 0.0;
    let bg = render_spot_electrons(&s0).unwrap();
    for shape in [
        SpotShape::Gaussian { sigma_px: 1.2 },
        SpotShape::Airy {
            first_zero_radius_px: 2.4,
            window_radius_px: 80.0,
            sigma_px: 0.0,
        },
    ] {
        s.spot = shape.clone();
        let img = render_spot_electrons(&s).unwrap();
        let mut diff = img.clone();
        for (d, b) in diff.data.iter_mut().zip(&bg.data) {
            *d -= b;
        }
        let half = if matches!(shape, SpotShape::Gaussian { .. }) {
            12.0
        } else {
            150.0
        };
        let m = centroid(&diff, 0.0, c, half);
        let err = ((m[0] - c[0]).powi(2) + (m[1] - c[1]).powi(2)).sqrt();
        let total: f64 = diff.data.iter().sum();
        println!(
            "{shape:?}: centroid error {err:.2e} px, total {total:.1} e vs {:.1}",
            t.spot_e_vignetted
        );
        assert!(err < 1e-4, "{shape:?}: {err}");
    }
    // Quantised, noiseless 16-bit frame of the Gaussian spot: centroid within 0.001 px.
    s.spot = SpotShape::Gaussian { sigma_px: 1.2 };
    s.vignetting = Vignetting::default();
    s.sensor = Sensor::noiseless(16);
    s.sensor.full_well_e = 1e9;
    s.sensor.gain_dn_per_e = 0.5;
    let f = render_spot(&s).unwrap();
    let bg_dn = s.sensor.black_level_dn + s.sensor.gain_dn_per_e * s.background_e;
    let img = Image {
        width: f.width,
        height: f.height,
        data: f.data.iter().map(|&v| v as f64).collect(),
    };
    let m = centroid(&img, bg_dn, c, 10.0);
    let err = ((m[0] - c[0]).powi(2) + (m[1] - c[1]).powi(2)).sqrt();
    println!("quantised 16-bit Gaussian spot: centroid error {err:.2e} px");
    assert!(err < 1e-3);
}

#[test]
fn spot_frames_cover_the_failure_cases() {
    // No spot when the mirror faces away; a second spot when asked; saturation clips.
    let mut s = SpotScene::instrument([0.0, 0.0, 1.0]);
    assert_eq!(spot_truth(&s).unwrap().spot_px, None);
    let e = render_spot_electrons(&s).unwrap();
    assert!(e.data.iter().all(|&v| v == s.background_e));
    s.mirror_normal_camera = [0.0, 0.0, -1.0];
    s.extra_spots.push(ExtraSpot {
        centre_px: [300.25, 400.5],
        spot_e: 1e5,
    });
    s.spot_e = 5e7;
    s.sensor.shot_noise = false;
    s.sensor.read_noise_e = 0.0;
    let f = render_spot(&s).unwrap();
    let c = spot_truth(&s).unwrap().spot_px.unwrap();
    let peak = f.get(c[0].round() as u32, c[1].round() as u32);
    let full_dn = (s.sensor.black_level_dn + s.sensor.gain_dn_per_e * s.sensor.full_well_e).round() as u16;
    assert_eq!(peak, full_dn.min(f.max_value()), "saturated at full well");
    assert!(f.get(300, 400) > 1000, "second spot present");
}
