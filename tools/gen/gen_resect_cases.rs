//! Regenerates the `acv resect` fixture cases in `fixtures/resect/` from their seeds:
//! `cargo run --example gen_resect_cases`. The committed files are checked against this
//! generator by `tests/resect_cli.rs`, so the fixtures can never drift from their truth.

use acv_core::camera::Intrinsics;
use acv_core::conventions::ARCSEC_PER_RAD;
use acv_core::math::Vec3;
use acv_core::pose::Pose;
use acv_core::rotation::{exp_so3, from_euler_xyz};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde_json::json;

fn paper_camera() -> Intrinsics {
    let mut cam = Intrinsics::pinhole(14492.75, 1223.5, 1023.5);
    cam.k1 = -0.08;
    cam
}

fn board_points(cols: usize, rows: usize, s: f64) -> Vec<[f64; 3]> {
    // The pinned board frame, from the one place that defines it.
    let b = acv_core::chessboard::Board::new(cols, rows);
    (0..rows)
        .flat_map(|j| (0..cols).map(move |i| b.corner_mm(i, j, s)))
        .collect()
}

fn case(
    name: &str,
    cam: &Intrinsics,
    pose: &Pose,
    pts: &[[f64; 3]],
    sigma_px: f64,
    constraint: Option<(&str, f64)>,
    seed: u64,
) -> (String, serde_json::Value, serde_json::Value) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let noise = Normal::new(0.0, sigma_px).unwrap();
    let pixels: Vec<[f64; 2]> = pts
        .iter()
        .map(|p| {
            let uv = cam.project(&pose.transform(&Vec3::from(*p))).unwrap();
            [uv.x + noise.sample(&mut rng), uv.y + noise.sample(&mut rng)]
        })
        .collect();
    let m_a = Vec3::new(0.0, 0.0, -1.0);
    let constraint_json = constraint.map(|(mode, sigma_arcsec)| {
        // The measured normal: the true one tilted by N(0, sigma) about two axes ⊥ to it.
        let tn = Normal::new(0.0, sigma_arcsec / ARCSEC_PER_RAD).unwrap();
        let n_true = pose.r * m_a;
        let (b1, b2) = acv_core::math::tangent_basis(&n_true);
        let e = b1 * tn.sample(&mut rng) + b2 * tn.sample(&mut rng);
        let n_meas = exp_so3(&e) * n_true;
        json!({"mode": mode, "mirror_normal_artefact": [0.0, 0.0, -1.0],
               "mirror_normal_camera": [n_meas.x, n_meas.y, n_meas.z], "sigma_arcsec": sigma_arcsec})
    });
    let c = json!({
        "camera": {"fx": cam.fx, "fy": cam.fy, "cx": cam.cx, "cy": cam.cy,
                   "k1": cam.k1, "k2": cam.k2, "p1": cam.p1, "p2": cam.p2, "k3": cam.k3},
        "points_mm": pts, "pixels": pixels, "sigma_px": sigma_px, "constraint": constraint_json,
    });
    let r = &pose.r;
    let truth = json!({
        "R": (0..3).map(|i| (0..3).map(|j| r[(i, j)]).collect::<Vec<_>>()).collect::<Vec<_>>(),
        "t_mm": [pose.t_mm.x, pose.t_mm.y, pose.t_mm.z], "seed": seed,
    });
    (name.to_string(), c, truth)
}

/// All fixture cases: (file stem, case, truth).
pub fn cases() -> Vec<(String, serde_json::Value, serde_json::Value)> {
    let cam = paper_camera();
    let arcmin = 1.0f64.to_radians() / 60.0;
    let paper = Pose {
        r: from_euler_xyz(3.0 * arcmin, -2.0 * arcmin, 2.0f64.to_radians()),
        t_mm: Vec3::new(0.0, 0.0, 5000.0),
    };
    let board = board_points(9, 7, 30.0);
    // A non-planar artefact: the board corners plus eight points on posts 20-60 mm proud.
    let mut solid = board_points(5, 4, 50.0);
    for (k, p) in board_points(4, 2, 60.0).iter().enumerate() {
        solid.push([p[0], p[1], -20.0 - 5.0 * k as f64]);
    }
    let near = Pose {
        r: from_euler_xyz(0.3, -0.2, 1.0),
        t_mm: Vec3::new(150.0, -80.0, 2000.0),
    };
    vec![
        case("paper-5m-6dof", &cam, &paper, &board, 0.05, None, 1),
        case("paper-5m-4dof", &cam, &paper, &board, 0.05, Some(("hard", 7.5)), 2),
        case("paper-5m-soft", &cam, &paper, &board, 0.05, Some(("soft", 7.5)), 3),
        case("nonplanar-2m-6dof", &cam, &near, &solid, 0.1, None, 4),
    ]
}

#[allow(dead_code)]
fn main() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/resect");
    std::fs::create_dir_all(&dir).unwrap();
    for (name, c, truth) in cases() {
        std::fs::write(
            dir.join(format!("{name}.json")),
            serde_json::to_string_pretty(&c).unwrap() + "\n",
        )
        .unwrap();
        std::fs::write(
            dir.join(format!("{name}.truth.json")),
            serde_json::to_string_pretty(&truth).unwrap() + "\n",
        )
        .unwrap();
        println!("wrote {name}");
    }
}
