//! The benchmark scenario of the paper, generated deterministically. Shared by
//! `benches/resection.rs` and `tools/profile/time_resect.rs` (included with `#[path]`), so the
//! criterion numbers, the timing example and the OpenCV comparison all solve the same problem.
//!
//! - Camera 2448 × 2048 px, `fx = fy = 14492.75`, `cx = 1223.5`, `cy = 1023.5`, `k1 = -0.08`.
//! - Artefact: 9 × 7 inner corners of a chessboard with 30 mm squares,
//!   `X = ((i - 4) · 30, (j - 3) · 30, 0)` mm, `j` outer, `i` inner (63 points).
//! - Truth: grid centre on the optical axis at 5000 mm, `R = from_euler_xyz(3', -2', 2°)`.
//! - Pixels: the exact projection plus N(0, 0.05 px) noise per coordinate from
//!   `ChaCha8Rng::seed_from_u64(seed)` (u then v for each point, in point order).
//! - Mirror: normal `(0, 0, -1)` in the artefact frame, measured `R · (0, 0, -1)` in the camera
//!   frame, `σ = 7.5″` per tilt.
//! - Solver options: acv-core's defaults, `ResectOptions::with_sigma(0.05)`.
//! - Start for the refinements: the truth rotated by exactly 1° about `(1, 1, 1)/√3` (left
//!   perturbation) and shifted by exactly 10 mm along `(1, -1, 1)/√3`.

use acv_core::camera::Intrinsics;
use acv_core::conventions::ARCSEC_PER_RAD;
use acv_core::math::{Mat3, Vec3};
use acv_core::pose::Pose;
use acv_core::resection::{MirrorConstraint, ResectOptions};
use acv_core::rotation::{exp_so3, from_euler_xyz};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// Seed of the pixel noise.
pub const SEED: u64 = 20_240_607;
/// Pixel noise, px (standard deviation per coordinate).
pub const SIGMA_PX: f64 = 0.05;
/// Autocollimator uncertainty per tilt, arc-seconds.
pub const SIGMA_TILT_ARCSEC: f64 = 7.5;
/// Image size, px.
pub const IMAGE_SIZE: [u32; 2] = [2448, 2048];
/// Rotation error of the refinement start, degrees.
pub const START_ROT_DEG: f64 = 1.0;
/// Translation error of the refinement start, mm.
pub const START_T_MM: f64 = 10.0;

/// Everything a solve needs, plus the truth and the noise-free pixels.
pub struct Scenario {
    /// Camera intrinsics.
    pub cam: Intrinsics,
    /// Artefact points, mm.
    pub points_mm: Vec<[f64; 3]>,
    /// Noisy observed pixels.
    pub pixels: Vec<[f64; 2]>,
    /// Noise-free pixels (projection of the truth).
    pub pixels_clean: Vec<[f64; 2]>,
    /// True pose (artefact → camera).
    pub truth: Pose,
    /// Start of the refinements (1° / 10 mm off the truth).
    pub start: Pose,
    /// The autocollimation measurement.
    pub constraint: MirrorConstraint,
    /// Solver options, `ResectOptions::with_sigma(SIGMA_PX)`.
    pub opts: ResectOptions,
}

/// Build the scenario (deterministic).
pub fn paper_scenario() -> Scenario {
    paper_scenario_seeded(SEED)
}

/// The scenario with another noise seed.
pub fn paper_scenario_seeded(seed: u64) -> Scenario {
    let cam = Intrinsics {
        fx: 14492.75,
        fy: 14492.75,
        cx: 1223.5,
        cy: 1023.5,
        k1: -0.08,
        k2: 0.0,
        p1: 0.0,
        p2: 0.0,
        k3: 0.0,
    };
    let am = (1.0f64 / 60.0).to_radians();
    let r: Mat3 = from_euler_xyz(3.0 * am, -2.0 * am, 2.0f64.to_radians());
    let truth = Pose {
        r,
        t_mm: Vec3::new(0.0, 0.0, 5000.0),
    };
    let mut points_mm = Vec::with_capacity(63);
    for j in 0..7 {
        for i in 0..9 {
            points_mm.push([(i as f64 - 4.0) * 30.0, (j as f64 - 3.0) * 30.0, 0.0]);
        }
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let noise = Normal::new(0.0, SIGMA_PX).expect("valid sigma");
    let mut pixels = Vec::with_capacity(points_mm.len());
    let mut pixels_clean = Vec::with_capacity(points_mm.len());
    for p in &points_mm {
        let xc = truth.transform(&Vec3::new(p[0], p[1], p[2]));
        let uv = cam.project(&xc).expect("point in front of the camera");
        pixels_clean.push([uv.x, uv.y]);
        let du = noise.sample(&mut rng);
        let dv = noise.sample(&mut rng);
        pixels.push([uv.x + du, uv.y + dv]);
    }
    let axis = Vec3::new(1.0, 1.0, 1.0).normalize();
    let shift = Vec3::new(1.0, -1.0, 1.0).normalize();
    let start = Pose {
        r: exp_so3(&(axis * START_ROT_DEG.to_radians())) * truth.r,
        t_mm: truth.t_mm + shift * START_T_MM,
    };
    let constraint = MirrorConstraint {
        normal_artefact: Vec3::new(0.0, 0.0, -1.0),
        normal_camera: truth.r * Vec3::new(0.0, 0.0, -1.0),
        sigma_tilt_rad: SIGMA_TILT_ARCSEC / ARCSEC_PER_RAD,
    };
    Scenario {
        cam,
        points_mm,
        pixels,
        pixels_clean,
        truth,
        start,
        constraint,
        opts: ResectOptions::with_sigma(SIGMA_PX),
    }
}
