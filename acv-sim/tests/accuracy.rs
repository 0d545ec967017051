//! The rendered intensities against independent exact formulas and the truth.
//!
//! Every reference here is computed without the renderer's machinery (Green's theorem along
//! edges, the kernel tables, the tile classification): closed-form products for axis-aligned
//! boards, exact polygon clipping for the box-only case, a 2-D Gauss–Legendre integral of the
//! straight-edge profile for tilted edges.

use acv_core::math::Vec3;
use acv_sim::{
    Blur, Board, BoardScene, CameraSpec, PoseSpec, Sensor, board_pixel, board_pixel_reference, board_truth,
    render_board_electrons,
};

fn phi(z: f64) -> f64 {
    0.5 * (1.0 + libm::erf(z / std::f64::consts::SQRT_2))
}

fn phi_pdf(z: f64) -> f64 {
    (-0.5 * z * z).exp() / (2.0 * std::f64::consts::PI).sqrt()
}

/// `∫_{-∞}^{s}` of the 1-D pixel response (Gaussian ⊗ unit box).
fn big_a(s: f64, sigma: f64) -> f64 {
    if sigma == 0.0 {
        return (s + 0.5).clamp(0.0, 1.0);
    }
    let g = |z: f64| z * phi(z / sigma) + sigma * phi_pdf(z / sigma);
    g(s + 0.5) - g(s - 0.5)
}

/// Gauss–Legendre nodes on [-1, 1] by Golub–Welsch-free Newton iteration (independent copy).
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

/// Fraction of the pixel response on the side `n·(x − p) < d` of a straight edge through the
/// pixel centre's offset `d` (unit normal `n`): `E_U[Φ((d − nx U1 − ny U2)/σ)]`, `U` uniform on
/// the pixel, by 2-D Gauss–Legendre (the integrand is smooth for σ > 0).
fn edge_profile(d: f64, n: [f64; 2], sigma: f64, rule: &[(f64, f64)]) -> f64 {
    let mut s = 0.0;
    for &(x1, w1) in rule {
        for &(x2, w2) in rule {
            s += w1 * w2 * phi((d - n[0] * 0.5 * x1 - n[1] * 0.5 * x2) / sigma);
        }
    }
    s * 0.25
}

fn scene_base(camera: CameraSpec, pose: PoseSpec, board: Board, sigma: f64) -> BoardScene {
    let mut s = BoardScene::new(camera, pose, board);
    s.blur = if sigma > 0.0 {
        Blur::Gaussian { sigma_px: sigma }
    } else {
        Blur::None
    };
    s.exposure_e = 1.0;
    s.sensor = Sensor::noiseless(16);
    s
}

/// The weighted rectangles of the ideal image (independent of the crate's decomposition).
fn rects(b: &Board, bg: f64) -> Vec<([f64; 4], f64)> {
    let lx = |i: i64| (i as f64 - (b.cols as f64 - 1.0) / 2.0) * b.square_mm;
    let ly = |j: i64| (j as f64 - (b.rows as f64 - 1.0) / 2.0) * b.square_mm;
    let mut v = vec![(
        [
            lx(-1) - b.margin_mm,
            lx(b.cols as i64) + b.margin_mm,
            ly(-1) - b.margin_mm,
            ly(b.rows as i64) + b.margin_mm,
        ],
        b.white - bg,
    )];
    for q in 0..=b.rows as i64 {
        for p in 0..=b.cols as i64 {
            if (p + q) % 2 == 0 {
                v.push(([lx(p - 1), lx(p), ly(q - 1), ly(q)], b.black - b.white));
            }
        }
    }
    v
}

#[test]
fn axis_aligned_board_matches_closed_form_product() {
    // R = I and a pinhole: every square images to an axis-aligned rectangle, and the pixel
    // response of a rectangle is a product of 1-D antiderivatives.
    let cam = CameraSpec::pinhole(260, 210, 1500.0);
    let pose = PoseSpec {
        rotation_vector_rad: [0.0; 3],
        translation_mm: [3.3, -2.1, 600.0],
    };
    let board = Board::new(5, 4, 10.0);
    for sigma in [0.0, 0.03, 0.12, 0.35, 0.8, 2.0] {
        let s = scene_base(cam, pose.clone(), board.clone(), sigma);
        let img = render_board_electrons(&s).unwrap();
        let (f, cx, cy) = (cam.intrinsics.fx, cam.intrinsics.cx, cam.intrinsics.cy);
        let t = pose.translation_mm;
        let rs: Vec<([f64; 4], f64)> = rects(&board, s.background)
            .into_iter()
            .map(|(r, w)| {
                let u = |x: f64| f * ((x + t[0]) / t[2]) + cx;
                let v = |y: f64| f * ((y + t[1]) / t[2]) + cy;
                ([u(r[0]), u(r[1]), v(r[2]), v(r[3])], w)
            })
            .collect();
        let mut worst: f64 = 0.0;
        for y in 0..img.height {
            for x in 0..img.width {
                let (u0, v0) = (x as f64, y as f64);
                let mut e = s.background;
                for (r, w) in &rs {
                    e += w
                        * (big_a(r[1] - u0, sigma) - big_a(r[0] - u0, sigma))
                        * (big_a(r[3] - v0, sigma) - big_a(r[2] - v0, sigma));
                }
                worst = worst.max((img.get(x, y) - e).abs());
            }
        }
        println!("sigma {sigma}: max |rendered - exact| = {worst:.2e}");
        assert!(worst < 2e-9, "sigma {sigma}: max error {worst:e}");
    }
}

/// Area of the convex polygon `poly` inside the pixel square centred at `(u, v)`
/// (Sutherland–Hodgman, then the shoelace formula).
fn clip_area(poly: &[[f64; 2]], u: f64, v: f64) -> f64 {
    let mut p: Vec<[f64; 2]> = poly.to_vec();
    let planes: [(usize, f64, f64); 4] = [
        (0, u - 0.5, 1.0),
        (0, u + 0.5, -1.0),
        (1, v - 0.5, 1.0),
        (1, v + 0.5, -1.0),
    ];
    for (axis, c, sgn) in planes {
        let inside = |q: &[f64; 2]| sgn * (q[axis] - c) >= 0.0;
        let mut out = Vec::new();
        for i in 0..p.len() {
            let a = p[i];
            let b = p[(i + 1) % p.len()];
            let (ia, ib) = (inside(&a), inside(&b));
            if ia {
                out.push(a);
            }
            if ia != ib {
                let t = (c - a[axis]) / (b[axis] - a[axis]);
                out.push([a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])]);
            }
        }
        p = out;
        if p.is_empty() {
            return 0.0;
        }
    }
    let mut s = 0.0;
    for i in 0..p.len() {
        let (a, b) = (p[i], p[(i + 1) % p.len()]);
        s += a[0] * b[1] - a[1] * b[0];
    }
    0.5 * s.abs()
}

#[test]
fn box_only_render_equals_exact_polygon_clipping() {
    // σ = 0, tilted pinhole view: pixel value = exact area of each projected square inside the
    // pixel, corners and all.
    let cam = CameraSpec::pinhole(240, 200, 1400.0);
    let pose = PoseSpec {
        rotation_vector_rad: [0.35, -0.5, 0.6],
        translation_mm: [1.7, 0.9, 650.0],
    };
    let board = Board::new(4, 3, 12.0);
    let s = scene_base(cam, pose.clone(), board.clone(), 0.0);
    let img = render_board_electrons(&s).unwrap();
    let p = pose.pose();
    let k = cam.intrinsics;
    let quads: Vec<(Vec<[f64; 2]>, f64)> = rects(&board, s.background)
        .into_iter()
        .map(|(r, w)| {
            let q = [[r[0], r[2]], [r[1], r[2]], [r[1], r[3]], [r[0], r[3]]]
                .iter()
                .map(|c| {
                    let uv = k.project(&p.transform(&Vec3::new(c[0], c[1], 0.0))).unwrap();
                    [uv.x, uv.y]
                })
                .collect();
            (q, w)
        })
        .collect();
    let mut worst: f64 = 0.0;
    for y in 0..img.height {
        for x in 0..img.width {
            let mut e = s.background;
            for (q, w) in &quads {
                e += w * clip_area(q, x as f64, y as f64);
            }
            worst = worst.max((img.get(x, y) - e).abs());
        }
    }
    println!("box only: max |rendered - clipped area| = {worst:.2e}");
    assert!(worst < 1e-10, "max error {worst:e}");
}

#[test]
fn tilted_edges_match_straight_edge_profile() {
    // Pinhole, strong tilt and roll, Gaussian blur: pixels whose support meets exactly one
    // edge (far from every corner) must follow the straight-edge profile of that edge, with
    // the edge through the truth corners.
    let cam = CameraSpec::pinhole(440, 360, 1800.0);
    let pose = PoseSpec {
        rotation_vector_rad: [0.6, -0.35, 0.45],
        translation_mm: [2.3, -1.4, 700.0],
    };
    let board = Board::new(3, 2, 24.0);
    let rule = gl(24);
    for sigma in [0.25, 0.7, 1.6] {
        let s = scene_base(cam, pose.clone(), board.clone(), sigma);
        let img = render_board_electrons(&s).unwrap();
        let truth = board_truth(&s).unwrap();
        let c = |i: u32, j: u32| {
            let k = truth.corners.iter().find(|c| c.i == i && c.j == j).unwrap();
            [k.x, k.y]
        };
        let reach = 0.5 + 6.5 * sigma + 1.0;
        let mut checked = 0;
        let mut worst: f64 = 0.0;
        // Edges between inner corners: along i (j fixed) and along j (i fixed).
        let mut edges = Vec::new();
        for j in 0..board.rows {
            for i in 0..board.cols - 1 {
                edges.push(((i, j), (i + 1, j)));
            }
        }
        for i in 0..board.cols {
            for j in 0..board.rows - 1 {
                edges.push(((i, j), (i, j + 1)));
            }
        }
        for ((i0, j0), (i1, j1)) in edges {
            let (a, b) = (c(i0, j0), c(i1, j1));
            let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
            let len = (dx * dx + dy * dy).sqrt();
            let n = [-dy / len, dx / len];
            // Which side is black: the square on the +n side. Squares adjacent to edge
            // (i,j)-(i+1,j) are (i+1, j) and (i+1, j+1); to (i,j)-(i,j+1): (i, j+1), (i+1, j+1).
            let (p_sq, q_sq) = (i0 + 1, j0 + 1);
            // The +y/+x side square (p_sq, q_sq): black iff p + q even. Decide which image side it
            // is on from the artefact geometry: project a point inside it.
            let ctr = board.corner_mm(p_sq as i64, q_sq as i64);
            let inside = [ctr[0] - 0.5 * board.square_mm, ctr[1] - 0.5 * board.square_mm];
            let pi = cam
                .intrinsics
                .project(&pose.pose().transform(&Vec3::new(inside[0], inside[1], 0.0)))
                .unwrap();
            let side = ((pi.x - a[0]) * n[0] + (pi.y - a[1]) * n[1]).signum();
            let level_plus = if (p_sq + q_sq) % 2 == 0 {
                board.black
            } else {
                board.white
            };
            let level_minus = if (p_sq + q_sq) % 2 == 0 {
                board.white
            } else {
                board.black
            };
            let (lp, lm) = if side > 0.0 {
                (level_plus, level_minus)
            } else {
                (level_minus, level_plus)
            };
            let (xmin, xmax) = (a[0].min(b[0]) - reach, a[0].max(b[0]) + reach);
            let (ymin, ymax) = (a[1].min(b[1]) - reach, a[1].max(b[1]) + reach);
            for y in ymin.ceil().max(0.0) as u32..=(ymax.floor() as u32).min(img.height - 1) {
                for x in xmin.ceil().max(0.0) as u32..=(xmax.floor() as u32).min(img.width - 1) {
                    let (u, v) = (x as f64, y as f64);
                    // Signed distance to the edge line and position along it.
                    let d = (u - a[0]) * n[0] + (v - a[1]) * n[1];
                    let along = ((u - a[0]) * dx + (v - a[1]) * dy) / len;
                    let margin = 2.0 * reach;
                    if d.abs() > reach || along < margin || along > len - margin {
                        continue;
                    }
                    // Fraction on the +n side: P(n·Z > -d) with Z the response offset.
                    let plus = 1.0 - edge_profile(-d, n, sigma, &rule);
                    let e = lm + (lp - lm) * plus;
                    worst = worst.max((img.get(x, y) - e).abs());
                    checked += 1;
                }
            }
        }
        println!("sigma {sigma}: {checked} edge pixels, max |rendered - profile| = {worst:.2e}");
        assert!(checked > 300);
        assert!(worst < 2e-8, "sigma {sigma}: {worst:e}");
    }
}

fn distorted_scene(sigma: f64) -> BoardScene {
    let mut cam = CameraSpec::pinhole(300, 240, 700.0);
    cam.intrinsics.cx = 151.3;
    cam.intrinsics.cy = 118.6;
    cam.intrinsics.k1 = -0.28;
    cam.intrinsics.k2 = 0.11;
    cam.intrinsics.p1 = 0.0012;
    cam.intrinsics.p2 = -0.0009;
    cam.intrinsics.k3 = -0.02;
    let pose = PoseSpec {
        rotation_vector_rad: [0.75, -0.3, 0.5],
        translation_mm: [4.0, -3.0, 260.0],
    };
    scene_base(cam, pose, Board::new(5, 4, 14.0), sigma)
}

#[test]
fn quadrature_is_converged_near_corners_with_distortion() {
    // Strong distortion and tilt: the default quadrature against a four times finer adaptive
    // one with twice the Gauss–Legendre order, at pixels around every inner corner, and the
    // full render against the direct per-pixel evaluation (tile classification).
    for sigma in [0.0, 0.08, 0.19, 0.2, 0.6, 1.5] {
        let s = distorted_scene(sigma);
        let img = render_board_electrons(&s).unwrap();
        let truth = board_truth(&s).unwrap();
        let mut worst_ref: f64 = 0.0;
        let mut worst_img: f64 = 0.0;
        for (k, c) in truth.corners.iter().enumerate() {
            if k % 3 != 0 {
                continue;
            }
            for dy in -2..=2 {
                for dx in -2..=2 {
                    let (x, y) = (c.x.round() + dx as f64, c.y.round() + dy as f64);
                    let fast = board_pixel(&s, x, y).unwrap();
                    let reference = board_pixel_reference(&s, x, y, 0.25, 16).unwrap();
                    worst_ref = worst_ref.max((fast - reference).abs());
                    worst_img = worst_img.max((img.get(x as u32, y as u32) - fast).abs());
                }
            }
        }
        println!("sigma {sigma}: |default - fine| <= {worst_ref:.2e}, |render - direct| <= {worst_img:.2e}");
        assert!(worst_ref < 1e-8, "sigma {sigma}: quadrature {worst_ref:e}");
        assert!(worst_img < 1e-9, "sigma {sigma}: render {worst_img:e}");
    }
}

/// `∫_{-∞}^{s} t a(t) dt` by composite Gauss–Legendre (independent of the crate's closed form).
fn big_b_numeric(s: f64, sigma: f64, rule: &[(f64, f64)]) -> f64 {
    let a = |t: f64| phi((t + 0.5) / sigma) - phi((t - 0.5) / sigma);
    let lo = -0.5 - 9.0 * sigma;
    if s <= lo {
        return 0.0;
    }
    let n = (((s - lo) / (0.5 * sigma)).ceil() as usize).max(1);
    let h = (s - lo) / n as f64;
    let mut acc = 0.0;
    for k in 0..n {
        let c = lo + (k as f64 + 0.5) * h;
        for &(x, w) in rule {
            let t = c + 0.5 * h * x;
            acc += w * t * a(t);
        }
    }
    acc * 0.5 * h
}

#[test]
fn vignetting_gradient_is_integrated_with_the_psf() {
    // A linear illumination gradient is integrated exactly by the first-moment correction:
    // pixel = v(p)·∫K f + ∇v·∫(x − p) K f. Axis-aligned board, so both terms are products.
    let cam = CameraSpec::pinhole(200, 170, 1500.0);
    let pose = PoseSpec {
        rotation_vector_rad: [0.0; 3],
        translation_mm: [3.3, -2.1, 600.0],
    };
    let board = Board::new(4, 3, 10.0);
    let rule = gl(16);
    for sigma in [0.8, 1.7] {
        let mut s = scene_base(cam, pose.clone(), board.clone(), sigma);
        s.vignetting.gradient = [0.6, -0.45];
        let img = render_board_electrons(&s).unwrap();
        let (f, cx, cy) = (cam.intrinsics.fx, cam.intrinsics.cx, cam.intrinsics.cy);
        let t = pose.translation_mm;
        let h = 0.5 * ((cam.width as f64).powi(2) + (cam.height as f64).powi(2)).sqrt();
        let (gu, gv) = (0.6 / h, -0.45 / h);
        let rs: Vec<([f64; 4], f64)> = rects(&board, s.background)
            .into_iter()
            .map(|(r, w)| {
                let u = |x: f64| f * ((x + t[0]) / t[2]) + cx;
                let v = |y: f64| f * ((y + t[1]) / t[2]) + cy;
                ([u(r[0]), u(r[1]), v(r[2]), v(r[3])], w)
            })
            .collect();
        let mut worst: f64 = 0.0;
        let mut worst_plain: f64 = 0.0;
        for y in (0..img.height).step_by(3) {
            for x in (0..img.width).step_by(3) {
                let (u0, v0) = (x as f64, y as f64);
                let vig = 1.0 + gu * (u0 - cx) + gv * (v0 - cy);
                let mut i0 = s.background;
                let (mut iu, mut iv) = (0.0, 0.0);
                for (r, w) in &rs {
                    let ax = big_a(r[1] - u0, sigma) - big_a(r[0] - u0, sigma);
                    let ay = big_a(r[3] - v0, sigma) - big_a(r[2] - v0, sigma);
                    if ax == 0.0 || ay == 0.0 {
                        continue;
                    }
                    let bx = big_b_numeric(r[1] - u0, sigma, &rule) - big_b_numeric(r[0] - u0, sigma, &rule);
                    let by = big_b_numeric(r[3] - v0, sigma, &rule) - big_b_numeric(r[2] - v0, sigma, &rule);
                    i0 += w * ax * ay;
                    iu += w * bx * ay;
                    iv += w * ax * by;
                }
                let exact = vig * i0 + gu * iu + gv * iv;
                worst = worst.max((img.get(x, y) - exact).abs());
                worst_plain = worst_plain.max((vig * i0 - exact).abs());
            }
        }
        println!(
            "sigma {sigma}: max |rendered - exact| = {worst:.2e} (vignetting at the pixel centre only: {worst_plain:.2e})"
        );
        assert!(worst < 1e-8, "sigma {sigma}: {worst:e}");
    }
}

#[test]
fn vignetting_factor_gradient_is_analytic() {
    let cam = CameraSpec::pinhole(640, 480, 500.0);
    let v = acv_sim::Vignetting {
        cos_power: 4.0,
        a2: -0.3,
        a4: 0.07,
        gradient: [0.1, -0.2],
    };
    for (u, w) in [(10.0, 20.0), (320.0, 240.0), (600.0, 33.0), (-5.0, 470.0)] {
        let (_, g) = v.factor(&cam, u, w);
        let e = 1e-4;
        let du = (v.factor(&cam, u + e, w).0 - v.factor(&cam, u - e, w).0) / (2.0 * e);
        let dv = (v.factor(&cam, u, w + e).0 - v.factor(&cam, u, w - e).0) / (2.0 * e);
        assert!(
            (g[0] - du).abs() < 1e-9 && (g[1] - dv).abs() < 1e-9,
            "{g:?} vs {du}, {dv}"
        );
    }
}

#[test]
fn patches_overwrite_the_board_and_partial_views_render() {
    // A mirror patch and an occluder painted over the board, the board half out of the frame.
    let cam = CameraSpec::pinhole(300, 220, 1500.0);
    let pose = PoseSpec {
        rotation_vector_rad: [0.0; 3],
        translation_mm: [40.0, 0.0, 600.0],
    };
    let mut s = scene_base(cam, pose, Board::new(7, 5, 10.0), 0.7);
    s.mirror = Some(acv_sim::Mirror {
        normal_a: [0.0, 0.0, -1.0],
        patch: Some(acv_sim::Patch {
            centre_mm: [-10.0, 5.0],
            size_mm: [14.0, 12.0],
            reflectance: 0.02,
        }),
    });
    s.occluders.push(acv_sim::Patch {
        centre_mm: [-4.0, 0.0],
        size_mm: [6.0, 30.0],
        reflectance: 0.6,
    });
    let img = render_board_electrons(&s).unwrap();
    let t = board_truth(&s).unwrap();
    let px = |x: f64, y: f64| {
        let u = 1500.0 * (x + 40.0) / 600.0 + cam.intrinsics.cx;
        let v = 1500.0 * y / 600.0 + cam.intrinsics.cy;
        img.get(u.round() as u32, v.round() as u32)
    };
    // Well inside the mirror patch (and not under the occluder): its level.
    assert!((px(-14.0, 8.0) - 0.02).abs() < 1e-9, "{}", px(-14.0, 8.0));
    // Under the occluder, which is drawn last, also where it overlaps the mirror.
    assert!((px(-4.0, -12.0) - 0.6).abs() < 1e-9);
    assert!((px(-4.0, 6.0) - 0.6).abs() < 1e-9);
    // Occlusion flags and in-image flags in the truth.
    let occluded: Vec<(u32, u32)> = t.corners.iter().filter(|c| c.occluded).map(|c| (c.i, c.j)).collect();
    assert_eq!(occluded, vec![(2, 2), (2, 3)]);
    assert!(t.corners.iter().any(|c| !c.in_image) && t.corners.iter().any(|c| c.in_image));
    // Behind the camera: a typed error, no panic.
    s.pose.translation_mm[2] = 20.0;
    s.pose.rotation_vector_rad = [1.4, 0.0, 0.0];
    assert!(matches!(
        render_board_electrons(&s),
        Err(acv_sim::SimError::BehindCamera)
    ));
}
