//! Renders the image fixtures in `fixtures/frames/` from their seeded scenes:
//! `cargo run --release --example gen_frames` (or `-- OUT_DIR` to write elsewhere).
//!
//! For every case it writes `NAME.scene.json` (the scene in the tagged form `acv render` reads),
//! the frame (`NAME.png` or `NAME.pgm`), `NAME.truth.json` (acv-sim's exact truth) and, for
//! spot frames, `NAME.config.json` (the `acv spot --config` file of the channel that rendered
//! it); `cases.json` lists the cases with what the front end must report for each. Rendering is
//! deterministic (seeded ChaCha12 noise, one stream per row), so `tests/frames.rs` re-renders
//! every frame from its committed scene and compares the pixels bit for bit.

use std::path::{Path, PathBuf};

use acv_core::math::Vec3;
use acv_core::rotation::{exp_so3, log_so3};
use acv_sim::{
    AutocollimatorSpec, Blur, Board, BoardScene, CameraSpec, ExtraSpot, Patch, PoseSpec, Sensor, SpotScene, SpotShape,
    Vignetting,
};
use serde::Serialize;
use serde_json::json;

/// A scene file: one scene kind under its tag (the form `acv render` reads).
#[derive(Clone, Debug, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Scene {
    /// A photogrammetry (chessboard) frame.
    Board(BoardScene),
    /// An autocollimation (spot) frame.
    Spot(SpotScene),
}

/// What the front end must report for a case.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Expect {
    /// Every corner of the board, correctly labelled.
    Corners,
    /// `ChessboardError::PartiallyVisible`.
    PartiallyVisible,
    /// The spot at its true centre.
    Spot,
    /// `SpotError::NoSpot`.
    NoSpot,
    /// `SpotError::SeveralSpots`.
    SeveralSpots,
    /// `SpotError::Saturated`.
    Saturated,
}

impl Expect {
    /// The name written to `cases.json`.
    pub fn name(self) -> &'static str {
        match self {
            Expect::Corners => "corners",
            Expect::PartiallyVisible => "PartiallyVisible",
            Expect::Spot => "spot",
            Expect::NoSpot => "NoSpot",
            Expect::SeveralSpots => "SeveralSpots",
            Expect::Saturated => "Saturated",
        }
    }
}

/// One fixture.
pub struct Case {
    /// File stem.
    pub name: &'static str,
    /// What it shows.
    pub about: &'static str,
    /// Frame format: `"png"` or `"pgm"`.
    pub ext: &'static str,
    /// The scene.
    pub scene: Scene,
    /// The expected outcome.
    pub expect: Expect,
}

impl Case {
    /// The frame's file name.
    pub fn image(&self) -> String {
        format!("{}.{}", self.name, self.ext)
    }

    /// `COLSxROWS` of a board case.
    pub fn board_arg(&self) -> Option<String> {
        match &self.scene {
            Scene::Board(s) => Some(format!("{}x{}", s.board.cols, s.board.rows)),
            Scene::Spot(_) => None,
        }
    }
}

/// Rotation vector of `R = Ry(tilt_y) · Rx(tilt_x) · Rz(roll)`: the artefact rolled about its
/// own normal, then tilted about the camera's x and y axes (angles in degrees).
fn rotation(tilt_x_deg: f64, tilt_y_deg: f64, roll_deg: f64) -> [f64; 3] {
    let d = std::f64::consts::PI / 180.0;
    let r = exp_so3(&Vec3::new(0.0, tilt_y_deg * d, 0.0))
        * exp_so3(&Vec3::new(tilt_x_deg * d, 0.0, 0.0))
        * exp_so3(&Vec3::new(0.0, 0.0, roll_deg * d));
    let v = log_so3(&r);
    [v.x, v.y, v.z]
}

/// The small-frame camera: 800×600 px, f = 1600 px, mild barrel distortion.
fn small_camera() -> CameraSpec {
    let mut c = CameraSpec::pinhole(800, 600, 1600.0);
    c.intrinsics.k1 = -0.05;
    c
}

/// A 9×6 board (30 mm squares) at `z_mm` on the small camera.
fn small_board(z_mm: f64, rotation_vector_rad: [f64; 3], seed: u64) -> BoardScene {
    let mut s = BoardScene::new(
        small_camera(),
        PoseSpec {
            rotation_vector_rad,
            translation_mm: [6.0, -4.0, z_mm],
        },
        Board::new(9, 6, 30.0),
    );
    s.seed = seed;
    s
}

/// The channel of the small spot frames: 640×480 px, f = 1600 px.
fn small_spot(normal: [f64; 3], seed: u64) -> SpotScene {
    let camera = CameraSpec::pinhole(640, 480, 1600.0);
    SpotScene {
        autocollimator: AutocollimatorSpec::new(camera.intrinsics.fx, [camera.intrinsics.cx, camera.intrinsics.cy]),
        camera,
        mirror_normal_camera: normal,
        spot: SpotShape::Gaussian { sigma_px: 1.5 },
        spot_e: 100_000.0,
        background_e: 50.0,
        extra_spots: Vec::new(),
        vignetting: Vignetting::default(),
        sensor: Sensor::typical(12),
        seed,
    }
}

/// Unit normal of a mirror tilted by `theta`, `psi` (arcsec), facing the camera.
fn tilted_normal(theta_arcsec: f64, psi_arcsec: f64) -> [f64; 3] {
    let k = 1.0 / acv_core::conventions::ARCSEC_PER_RAD;
    let n = acv_core::autocollimation::normal_from_tilts(theta_arcsec * k, psi_arcsec * k);
    [n.x, n.y, n.z]
}

/// Every fixture, in a fixed order.
pub fn cases() -> Vec<Case> {
    let mut out = Vec::new();

    // The instrument pair: 2448×2048, f = 50 mm over 3.45 µm pixels, k1 = −0.08, the 9×6 board
    // (30 mm squares) at 5 m with the paper's tilts (3′, −2′) and a 2° roll; the spot is the
    // return from the artefact's mirror (parallel to the board) at that pose.
    let mut board = BoardScene::instrument_5m();
    board.camera.intrinsics.k1 = -0.08;
    board.pose = PoseSpec {
        rotation_vector_rad: rotation(3.0 / 60.0, -2.0 / 60.0, 2.0),
        translation_mm: [12.0, -8.0, 5000.0],
    };
    board.seed = 101;
    let normal = board.mirror_normal_camera().expect("the instrument board has a mirror");
    out.push(Case {
        name: "board-5m-full",
        about: "instrument frame: 9x6 board at 5 m, 2448x2048, 12 bit, blur 0.8 px, shot and read noise",
        ext: "png",
        scene: Scene::Board(board),
        expect: Expect::Corners,
    });
    let mut spot = SpotScene::instrument(normal);
    // 100 000 e- rather than the default 200 000 e-, whose central pixel (6.8 % of the light
    // at sigma 1.5 px) would exceed the 10 500 e- full well.
    spot.spot_e = 100_000.0;
    spot.seed = 102;
    out.push(Case {
        name: "spot-5m-full",
        about: "instrument autocollimation frame of the same pose: Gaussian spot 1.5 px, 100 000 e-, 12 bit",
        ext: "png",
        scene: Scene::Spot(spot),
        expect: Expect::Spot,
    });

    // Small boards: 800×600, f = 1600 px, k1 = −0.05.
    let mut s = small_board(1300.0, rotation(4.0, -6.0, 3.0), 201);
    s.sensor = Sensor::noiseless(16);
    s.exposure_e = 0.85 * s.sensor.full_well_e / s.board.white;
    out.push(Case {
        name: "board-clean",
        about: "noise-free (quantised only) 16-bit frame, blur 0.8 px, small tilt",
        ext: "pgm",
        scene: Scene::Board(s),
        expect: Expect::Corners,
    });
    out.push(Case {
        name: "board-tilt55",
        about: "strong perspective: 55 deg about y, 12 deg about x, 25 deg roll",
        ext: "png",
        scene: Scene::Board(small_board(1000.0, rotation(12.0, 55.0, 25.0), 202)),
        expect: Expect::Corners,
    });
    let mut s = small_board(1300.0, rotation(-5.0, 8.0, 150.0), 203);
    s.sensor = Sensor::typical(8);
    out.push(Case {
        name: "board-roll150",
        about: "roll 150 deg (identification over 360 deg), 8-bit PNG",
        ext: "png",
        scene: Scene::Board(s),
        expect: Expect::Corners,
    });
    let mut s = small_board(1300.0, rotation(6.0, 10.0, -8.0), 204);
    s.blur = Blur::Gaussian { sigma_px: 2.5 };
    out.push(Case {
        name: "board-blur2.5",
        about: "Gaussian blur sigma 2.5 px, 12 bit in a 16-bit PGM (maxval 4095)",
        ext: "pgm",
        scene: Scene::Board(s),
        expect: Expect::Corners,
    });
    let mut s = small_board(1300.0, rotation(-8.0, 5.0, 12.0), 205);
    s.sensor = Sensor {
        read_noise_e: 25.0,
        ..Sensor::typical(8)
    };
    s.exposure_e = 2000.0;
    out.push(Case {
        name: "board-noise",
        about: "noisy: 2000 e- exposure (white 1800 e-), 25 e- read noise, 8-bit PGM",
        ext: "pgm",
        scene: Scene::Board(s),
        expect: Expect::Corners,
    });
    let mut s = small_board(1300.0, rotation(3.0, -10.0, 5.0), 206);
    s.board.white = 0.5;
    s.board.black = 0.4;
    s.background = 0.45;
    s.exposure_e = 0.85 * s.sensor.full_well_e / s.board.white;
    s.vignetting = Vignetting {
        cos_power: 4.0,
        a2: -0.3,
        a4: 0.0,
        gradient: [0.25, -0.15],
    };
    out.push(Case {
        name: "board-lowcontrast",
        about: "low contrast (white 0.5, black 0.4) under uneven light (vignetting and a gradient)",
        ext: "png",
        scene: Scene::Board(s),
        expect: Expect::Corners,
    });
    let mut s = small_board(1300.0, rotation(4.0, -6.0, 3.0), 207);
    // A grey card over the corner block i = 7..8, j = 4..5 (x 75..225 mm, y 30..130 mm): its
    // edges run half a square from the nearest corners, covered or not.
    s.occluders.push(Patch {
        centre_mm: [150.0, 80.0],
        size_mm: [150.0, 100.0],
        reflectance: 0.5,
    });
    out.push(Case {
        name: "board-occluded",
        about: "a grey card covers the four corners (7..8, 4..5): must be PartiallyVisible, never mislabelled",
        ext: "png",
        scene: Scene::Board(s),
        expect: Expect::PartiallyVisible,
    });
    let mut s = small_board(1300.0, rotation(4.0, -6.0, 3.0), 208);
    // A vertical bar (a post in front of the artefact) over the whole column i = 2.
    s.occluders.push(Patch {
        centre_mm: [-60.0, 0.0],
        size_mm: [30.0, 400.0],
        reflectance: 0.3,
    });
    out.push(Case {
        name: "board-occluded-bar",
        about: "a bar hides the whole corner column i = 2: must be PartiallyVisible, never mislabelled",
        ext: "png",
        scene: Scene::Board(s),
        expect: Expect::PartiallyVisible,
    });

    // Small spot frames: 640×480, f = 1600 px, 12 bit.
    out.push(Case {
        name: "spot-small",
        about: "Gaussian spot 1.5 px, 30 000 e-, tilts (300, -200) arcsec, 8-bit PGM",
        ext: "pgm",
        scene: Scene::Spot(SpotScene {
            sensor: Sensor::typical(8),
            spot_e: 30_000.0,
            ..small_spot(tilted_normal(300.0, -200.0), 301)
        }),
        expect: Expect::Spot,
    });
    out.push(Case {
        name: "spot-none",
        about: "the mirror is tilted by 50 deg: no spot returns",
        ext: "png",
        scene: Scene::Spot(small_spot(tilted_normal(50.0 * 3600.0, 0.0), 302)),
        expect: Expect::NoSpot,
    });
    let mut s = small_spot(tilted_normal(-400.0, 150.0), 303);
    s.extra_spots.push(ExtraSpot {
        centre_px: [470.25, 130.5],
        spot_e: 80_000.0,
    });
    out.push(Case {
        name: "spot-two",
        about: "a second spot (a ghost) with 80 % of the main spot's light",
        ext: "png",
        scene: Scene::Spot(s),
        expect: Expect::SeveralSpots,
    });
    out.push(Case {
        name: "spot-saturated",
        about: "5 000 000 e- in the spot: its core clips at full well",
        ext: "png",
        scene: Scene::Spot(SpotScene {
            spot_e: 5_000_000.0,
            ..small_spot(tilted_normal(120.0, 80.0), 304)
        }),
        expect: Expect::Saturated,
    });
    out
}

/// The `acv spot --config` file of a spot scene's channel (gain known).
pub fn spot_config(s: &SpotScene) -> serde_json::Value {
    let a = &s.autocollimator;
    json!({
        "focal_px": a.focal_px,
        "zero_px": a.zero_px,
        "coupling": a.coupling,
        "boresight_rotation_vector_rad": a.boresight_rotation_vector_rad,
        "gain_dn_per_e": s.sensor.gain_dn_per_e,
    })
}

/// The index `cases.json`.
pub fn index(cases: &[Case]) -> serde_json::Value {
    let v: Vec<serde_json::Value> = cases
        .iter()
        .map(|c| {
            let (kind, config) = match &c.scene {
                Scene::Board(_) => ("board", None),
                Scene::Spot(_) => ("spot", Some(format!("{}.config.json", c.name))),
            };
            json!({
                "name": c.name,
                "about": c.about,
                "kind": kind,
                "image": c.image(),
                "scene": format!("{}.scene.json", c.name),
                "truth": format!("{}.truth.json", c.name),
                "config": config,
                "board": c.board_arg(),
                "expect": c.expect.name(),
            })
        })
        .collect();
    serde_json::Value::Array(v)
}

/// Pretty JSON with a trailing newline (acv-sim's `write_json` format).
pub fn pretty<T: Serialize>(v: &T) -> String {
    acv_sim::to_json(v).expect("JSON encoding") + "\n"
}

/// The text of a case's truth file.
pub fn truth_text(c: &Case) -> String {
    match &c.scene {
        Scene::Board(s) => pretty(&acv_sim::board_truth(s).expect("valid scene")),
        Scene::Spot(s) => pretty(&acv_sim::spot_truth(s).expect("valid scene")),
    }
}

/// The default output directory.
pub fn fixture_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/frames")
}

#[allow(dead_code)] // `main` is not used when the tests include this file as a module.
fn main() -> Result<(), Box<dyn std::error::Error>> {
    let dir = std::env::args().nth(1).map(PathBuf::from).unwrap_or_else(fixture_dir);
    std::fs::create_dir_all(&dir)?;
    let cases = cases();
    for c in &cases {
        let t0 = std::time::Instant::now();
        std::fs::write(dir.join(format!("{}.scene.json", c.name)), pretty(&c.scene))?;
        let frame = match &c.scene {
            Scene::Board(s) => acv_sim::render_board(s)?,
            Scene::Spot(s) => {
                std::fs::write(dir.join(format!("{}.config.json", c.name)), pretty(&spot_config(s)))?;
                acv_sim::render_spot(s)?
            }
        };
        acv_frames::save_frame(dir.join(c.image()), &frame)?;
        std::fs::write(dir.join(format!("{}.truth.json", c.name)), truth_text(c))?;
        println!("{:<18} {:>9.2} s  {}", c.image(), t0.elapsed().as_secs_f64(), c.about);
    }
    std::fs::write(dir.join("cases.json"), pretty(&index(&cases)))?;
    Ok(())
}
