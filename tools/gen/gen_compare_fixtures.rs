//! Writes the fixtures of `acv compare` and `acv measure`:
//! `cargo run --release --example gen_compare_fixtures` (about 10 s; `-- OUT_DIR` writes
//! `OUT_DIR/compare` and `OUT_DIR/measure` instead of `fixtures/`).
//!
//! - `fixtures/compare/paper-reference.csv`: the paper's Tables 1 and 2 (`paper-table1.csv`,
//!   `paper-table2.csv`, typed in by hand) in the relative CSV format of `acv compare`;
//!   `paper-acvision-implied.csv`: the ACVISION values the paper's Table 3 implies
//!   (reference + difference; the paper gives no ACVISION uncertainty, so U = 0).
//! - `fixtures/compare/sequence/`: four artefact positions rendered with acv-sim, each an
//!   autocollimation frame `posK-ac.png` and a photogrammetry frame `posK-pg.png` (1280×1024,
//!   8 bit, the instrument's 50 mm lens and 3.45 µm pixels, k1 = −0.08, 9×6 board of 30 mm
//!   squares at 5 m), with scenes and acv-sim truth. Position 1 is the pose of the instrument
//!   fixture `board-5m-full`; positions 2–4 are moved by exactly the paper's reference motions
//!   (Tables 1 and 2), so the sequence replays the paper's experiment. The truth plays the laser
//!   tracker: `nests.csv` holds the four nests' centres in a tracker frame about 1 m from the
//!   artefact with N(0, (15 µm)²) noise per coordinate (U = 30 µm at k = 2, the paper's tracker),
//!   seeded; `truth-relative.csv` the exact relative motions; `system.toml` the instrument.
//! - `fixtures/measure/demo/`: the demo of `acv measure` — `system.toml`, `demo.json` (the pair
//!   to measure: the 2448×2048 instrument frames `fixtures/frames/board-5m-full.png` and
//!   `spot-5m-full.png`, referenced rather than copied to keep `fixtures/` small) and
//!   `truth.json` (pose, mirror normal and tilts of the scene).

use std::path::{Path, PathBuf};

use acv_core::conventions::ARCSEC_PER_RAD;
use acv_core::math::Vec3;
use acv_core::pose::Pose;
use acv_core::rotation::{from_euler_xyz, log_so3};
use acv_sim::{AutocollimatorSpec, Board, BoardScene, CameraSpec, PoseSpec, Sensor, SpotScene};
use acvision::compare::{NestReading, RelativeRow, read_paper_tables, write_nests_csv, write_relative_csv};
use acvision::config::{
    ArtefactSection, ArtefactUncertaintySection, AutocollimatorSection, AutocollimatorUncertaintySection,
    CameraSection, CameraUncertaintySection, NestSection, NoiseSection, SigmaPxSection, SystemFile,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::Serialize;
use serde_json::json;

#[allow(dead_code)]
#[path = "gen_frames.rs"]
mod frames;

/// A scene file in the tagged form `acv render` reads.
#[derive(Clone, Debug, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Scene {
    /// A photogrammetry frame.
    Board(BoardScene),
    /// An autocollimation frame.
    Spot(SpotScene),
}

/// Standard uncertainty of each tracker coordinate, mm (U = 30 µm at k = 2).
pub const TRACKER_SIGMA_MM: f64 = 0.015;
/// Seed of the tracker noise.
pub const TRACKER_SEED: u64 = 5005;
/// Standard uncertainty of each tilt assumed in both system files, arcsec (the paper's 15″ at
/// k = 2).
pub const SIGMA_ARCSEC: f64 = 7.5;
/// Corner noise in both system files, px: the renderer's corner accuracy at these exposures
/// (`board-5m-full`: RMS error 0.0018 px, README).
pub const SIGMA_PX: f64 = 0.002;

/// The artefact's tracker nests (artefact frame, mm): three 0.5″ nests on the front face
/// (SMR centre 12.7 mm in front of it) and one on a 40 mm post.
pub fn nests() -> Vec<(String, [f64; 3])> {
    vec![
        ("N1".into(), [-170.0, -120.0, -12.7]),
        ("N2".into(), [170.0, -120.0, -12.7]),
        ("N3".into(), [150.0, 130.0, -12.7]),
        ("N4".into(), [-160.0, 110.0, -40.0]),
    ]
}

/// The fixture directories.
pub fn dirs(root: &Path) -> (PathBuf, PathBuf, PathBuf) {
    (
        root.join("compare"),
        root.join("compare/sequence"),
        root.join("measure/demo"),
    )
}

/// The default root, `fixtures/`.
pub fn fixture_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures")
}

fn read(p: &Path) -> String {
    std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

/// Round to 1e-9 (the paper's values are decimals with at most 4 places; this writes them as
/// such instead of as the nearest binary sum).
fn dec(x: f64) -> f64 {
    (x * 1e9).round() / 1e9
}

/// The paper's reference rows (Tables 1 and 2) and the ACVISION rows Table 3 implies.
pub fn paper_rows() -> (Vec<RelativeRow>, Vec<RelativeRow>) {
    let d = fixture_root().join("compare");
    let reference = read_paper_tables(&read(&d.join("paper-table1.csv")), &read(&d.join("paper-table2.csv")))
        .expect("the paper's tables parse");
    let reference: Vec<RelativeRow> = reference
        .into_iter()
        .map(|mut r| {
            r.value = r.value.map(dec);
            r
        })
        .collect();
    let t3 = paper_table3();
    let implied = reference
        .iter()
        .zip(&t3)
        .map(|(r, (name, diff))| {
            assert_eq!(&r.position, name);
            let mut value = [0.0; 6];
            for k in 0..6 {
                value[k] = dec(r.value[k] + diff[k]);
            }
            RelativeRow {
                position: r.position.clone(),
                value,
                u_k2: [0.0; 6],
            }
        })
        .collect();
    (reference, implied)
}

/// Table 3 of the paper as stored in `paper-table3.csv`: position, differences (mm, arcsec).
pub fn paper_table3() -> Vec<(String, [f64; 6])> {
    let text = read(&fixture_root().join("compare/paper-table3.csv"));
    let mut rdr = csv::ReaderBuilder::new()
        .comment(Some(b'#'))
        .from_reader(text.as_bytes());
    rdr.records()
        .map(|r| {
            let r = r.expect("table 3 parses");
            let mut v = [0.0; 6];
            for k in 0..6 {
                v[k] = r[k + 1].parse().expect("a number");
            }
            (r[0].to_string(), v)
        })
        .collect()
}

/// The relative motion `D` of a reference row (mm, arcsec → pose).
pub fn motion(row: &RelativeRow) -> Pose {
    let k = 1.0 / ARCSEC_PER_RAD;
    Pose {
        r: from_euler_xyz(row.value[3] * k, row.value[4] * k, row.value[5] * k),
        t_mm: Vec3::new(row.value[0], row.value[1], row.value[2]),
    }
}

/// The sequence's camera: the instrument's lens and pixel on a 1280×1024 sensor.
pub fn sequence_camera() -> CameraSpec {
    let mut c = CameraSpec::pinhole(1280, 1024, 50.0 / 3.45e-3);
    c.intrinsics.k1 = -0.08;
    c
}

/// One position of the sequence.
pub struct Position {
    /// Label (`P1` … `P4`).
    pub name: String,
    /// Photogrammetry scene.
    pub board: BoardScene,
    /// Autocollimation scene.
    pub spot: SpotScene,
}

/// The demo pair's scenes (those of `fixtures/frames/board-5m-full` and `spot-5m-full`).
pub fn demo_scenes() -> (BoardScene, SpotScene) {
    let cases = frames::cases();
    let get = |n: &str| {
        cases
            .into_iter()
            .find(|c| c.name == n)
            .expect("the instrument case")
            .scene
    };
    let board = match get("board-5m-full") {
        frames::Scene::Board(b) => b,
        _ => unreachable!("board-5m-full is a board"),
    };
    let spot = match frames::cases()
        .into_iter()
        .find(|c| c.name == "spot-5m-full")
        .map(|c| c.scene)
    {
        Some(frames::Scene::Spot(s)) => s,
        _ => unreachable!("spot-5m-full is a spot"),
    };
    (board, spot)
}

/// The four positions: P1 the demo pose, P2..P4 moved by the paper's reference motions.
pub fn positions() -> Vec<Position> {
    let (demo, _) = demo_scenes();
    let p1 = demo.pose.pose();
    let (reference, _) = paper_rows();
    let mut poses = vec![("P1".to_string(), p1)];
    for r in &reference {
        poses.push((r.position.clone(), p1.compose(&motion(r))));
    }
    poses
        .into_iter()
        .enumerate()
        .map(|(k, (name, p))| {
            let w = log_so3(&p.r);
            let mut board = BoardScene::new(
                sequence_camera(),
                PoseSpec {
                    rotation_vector_rad: [w.x, w.y, w.z],
                    translation_mm: [p.t_mm.x, p.t_mm.y, p.t_mm.z],
                },
                Board::new(9, 6, 30.0),
            );
            board.sensor = Sensor::typical(8);
            board.exposure_e = 0.85 * board.sensor.full_well_e / board.board.white;
            board.seed = 5100 + k as u64;
            let cam = sequence_camera();
            let normal = board.mirror_normal_camera().expect("the board has a mirror");
            let spot = SpotScene {
                autocollimator: AutocollimatorSpec::new(cam.intrinsics.fx, [cam.intrinsics.cx, cam.intrinsics.cy]),
                camera: cam,
                mirror_normal_camera: normal,
                spot_e: 100_000.0,
                sensor: Sensor::typical(8),
                seed: 5200 + k as u64,
                ..SpotScene::instrument(normal)
            };
            Position { name, board, spot }
        })
        .collect()
}

/// A fixed tracker placement: the camera → tracker transform (the tracker about 1 m from the
/// artefact, looking at it from the side).
pub fn tracker_from_camera() -> Pose {
    let r = acv_core::rotation::exp_so3(&Vec3::new(0.15, -1.2, 0.08));
    // Put the artefact at position 1 (5 m in front of the camera) 1 m from the tracker.
    let artefact = Vec3::new(12.0, -8.0, 5000.0);
    Pose {
        r,
        t_mm: Vec3::new(250.0, -120.0, 1000.0) - r * artefact,
    }
}

/// The tracker's nest readings of every position (seeded noise).
pub fn nest_readings(pos: &[Position]) -> Vec<NestReading> {
    let mut rng = ChaCha8Rng::seed_from_u64(TRACKER_SEED);
    let noise = Normal::new(0.0, TRACKER_SIGMA_MM).expect("a valid sigma");
    let tc = tracker_from_camera();
    let mut out = Vec::new();
    for p in pos {
        let t = tc.compose(&p.board.pose.pose());
        for (name, x) in nests() {
            let y = t.transform(&Vec3::from(x));
            out.push(NestReading {
                position: p.name.clone(),
                nest: name,
                xyz_mm: [
                    y.x + noise.sample(&mut rng),
                    y.y + noise.sample(&mut rng),
                    y.z + noise.sample(&mut rng),
                ],
                u_um: 2.0 * TRACKER_SIGMA_MM * 1000.0,
            });
        }
    }
    out
}

/// The exact relative motions of the sequence (U = 0).
pub fn truth_relative(pos: &[Position]) -> Vec<RelativeRow> {
    let p0 = pos[0].board.pose.pose();
    pos[1..]
        .iter()
        .map(|p| {
            let rel = acv_core::relative::relative_pose(
                &p0,
                &acv_core::uncertainty::Cov6::zeros(),
                &p.board.pose.pose(),
                &acv_core::uncertainty::Cov6::zeros(),
            )
            .expect("finite poses");
            RelativeRow::from_report(&p.name, &rel.report().expect("no gimbal lock"))
        })
        .collect()
}

/// A system file for a camera and a spot channel.
pub fn system_file(cam: &CameraSpec, ac: &AutocollimatorSpec, with_nests: bool) -> SystemFile {
    let k = &cam.intrinsics;
    let c = acvision::camera_files::camera_from_parts(
        cam.width,
        cam.height,
        [k.fx, k.fy, k.cx, k.cy],
        [k.k1, k.k2, k.p1, k.p2, k.k3],
    )
    .expect("a valid camera");
    SystemFile {
        camera: CameraSection::from_camera(&c),
        autocollimator: AutocollimatorSection {
            focal_px: ac.focal_px,
            zero_px: ac.zero_px,
            coupling: Some(ac.coupling),
            boresight_rotation_vector_rad: Some(ac.boresight_rotation_vector_rad),
            sigma_arcsec: SIGMA_ARCSEC,
            uncertainty: None,
        },
        artefact: ArtefactSection {
            cols: 9,
            rows: 6,
            square_mm: Some(30.0),
            points_file: None,
            mirror_normal: [0.0, 0.0, -1.0],
            uncertainty: None,
            nests: if with_nests {
                nests()
                    .into_iter()
                    .map(|(name, xyz_mm)| NestSection { name, xyz_mm })
                    .collect()
            } else {
                Vec::new()
            },
        },
        noise: NoiseSection {
            sigma_px: SigmaPxSection::Value(SIGMA_PX),
        },
        spot: None,
        simulate: None,
        devices: None,
    }
}

/// Relative standard uncertainty of the demo camera's focal length, common to `fx` and `fy`
/// (the "known to 0.05 %", the twin's `focal_rel_sigma`).
pub const DEMO_FOCAL_REL_SIGMA: f64 = 5e-4;

/// The demo's calibration uncertainties, realistic for this instrument so that its report names
/// every component: the camera as a bundle calibration leaves it (focal length to 0.05 %, fx and
/// fy fully correlated as one focal length; principal point 0.5 px; k1 0.002, k2 0.02, p1 and p2
/// 2e-5; k3 fixed), the channel as an angle-generator run leaves it (focal 0.05 %, zero 0.2 px,
/// roll 30 arcsec, cross-talk 1e-4), the artefact as a CMM leaves it (2 µm per coordinate, the
/// mirror normal to 1 arcsec, the scale to 10 ppm: about 1 K of thermal expansion).
pub fn with_demo_uncertainty(mut f: SystemFile) -> SystemFile {
    let fx = f.camera.fx.expect("inline camera");
    let fy = f.camera.fy.expect("inline camera");
    let sd = [
        DEMO_FOCAL_REL_SIGMA * fx,
        DEMO_FOCAL_REL_SIGMA * fy,
        0.5,
        0.5,
        0.002,
        0.02,
        2e-5,
        2e-5,
        0.0,
    ];
    let mut cov = vec![vec![0.0; 9]; 9];
    for (i, row) in cov.iter_mut().enumerate() {
        row[i] = sd[i] * sd[i];
    }
    cov[0][1] = sd[0] * sd[1];
    cov[1][0] = sd[0] * sd[1];
    f.camera.uncertainty = Some(CameraUncertaintySection {
        covariance: Some(cov),
        ..Default::default()
    });
    let focal = f.autocollimator.focal_px;
    f.autocollimator.uncertainty = Some(AutocollimatorUncertaintySection {
        focal_px: Some(DEMO_FOCAL_REL_SIGMA * focal),
        zero_px: Some([0.2, 0.2]),
        roll_arcsec: Some(30.0),
        coupling: Some(1e-4),
        // What `acv calibrate mirror` states for the boresight's tilts (its roll is the
        // channel's roll above: one rotation, stated once).
        boresight_sigma_arcsec: Some([1.0, 1.0, 0.0]),
        ..Default::default()
    });
    f.artefact.uncertainty = Some(ArtefactUncertaintySection {
        points_sigma_um: Some(2.0),
        mirror_normal_sigma_arcsec: Some(1.0),
        square_scale_rel_sigma: Some(1e-5),
    });
    f
}

/// The header comment of a generated system file.
pub fn system_text(what: &str, f: &SystemFile) -> String {
    format!(
        "# {what}\n# Generated by `cargo run --release --example gen_compare_fixtures`; format: src/config.rs.\n# sigma_arcsec: the paper's 15 arcsec at k = 2; sigma_px: the renderer's corner accuracy.\n\n{}",
        f.to_toml()
    )
}

/// Pretty JSON with a trailing newline.
pub fn pretty<T: Serialize>(v: &T) -> String {
    acv_sim::to_json(v).expect("JSON encoding") + "\n"
}

/// Every generated text file: (path relative to the root, contents).
pub fn text_files() -> Vec<(String, String)> {
    let mut out = Vec::new();
    let (reference, implied) = paper_rows();
    out.push(("compare/paper-reference.csv".into(), write_relative_csv(&reference)));
    out.push((
        "compare/paper-acvision-implied.csv".into(),
        write_relative_csv(&implied),
    ));
    let pos = positions();
    for p in &pos {
        let n = p.name.to_lowercase();
        out.push((
            format!("compare/sequence/{n}-pg.scene.json"),
            pretty(&Scene::Board(p.board.clone())),
        ));
        out.push((
            format!("compare/sequence/{n}-ac.scene.json"),
            pretty(&Scene::Spot(p.spot.clone())),
        ));
        out.push((
            format!("compare/sequence/{n}-pg.truth.json"),
            pretty(&acv_sim::board_truth(&p.board).expect("valid scene")),
        ));
        out.push((
            format!("compare/sequence/{n}-ac.truth.json"),
            pretty(&acv_sim::spot_truth(&p.spot).expect("valid scene")),
        ));
    }
    out.push((
        "compare/sequence/nests.csv".into(),
        write_nests_csv(&nest_readings(&pos)),
    ));
    out.push((
        "compare/sequence/truth-relative.csv".into(),
        write_relative_csv(&truth_relative(&pos)),
    ));
    let tc = tracker_from_camera();
    let w = log_so3(&tc.r);
    out.push((
        "compare/sequence/tracker.json".into(),
        pretty(&json!({
            "about": "the simulated laser tracker: X_tracker = R X_camera + t; nest noise N(0, sigma^2) per coordinate",
            "rotation_vector_rad": [w.x, w.y, w.z],
            "translation_mm": [tc.t_mm.x, tc.t_mm.y, tc.t_mm.z],
            "sigma_mm": TRACKER_SIGMA_MM,
            "seed": TRACKER_SEED,
            "positions": pos.iter().map(|p| json!({
                "position": p.name,
                "pg": format!("{}-pg.png", p.name.to_lowercase()),
                "ac": format!("{}-ac.png", p.name.to_lowercase()),
            })).collect::<Vec<_>>(),
        })),
    ));
    out.push((
        "compare/sequence/system.toml".into(),
        system_text(
            "The four-position sequence: 1280x1024 sensor, f = 50 mm / 3.45 um, k1 = -0.08, 9x6 board, tracker nests.",
            &system_file(&pos[0].board.camera, &pos[0].spot.autocollimator, true),
        ),
    ));

    let (board, spot) = demo_scenes();
    out.push((
        "measure/demo/system.toml".into(),
        system_text(
            "The demo of `acv measure`: the instrument at 5 m (2448x2048, f = 50 mm / 3.45 um, k1 = -0.08, 9x6 board).",
            &with_demo_uncertainty(system_file(&board.camera, &spot.autocollimator, false)),
        ),
    ));
    out.push((
        "measure/demo/demo.json".into(),
        pretty(&json!({
            "about": "the pair `acv measure` measures without arguments; paths relative to this file",
            "config": "system.toml",
            "ac": "../../frames/spot-5m-full.png",
            "pg": "../../frames/board-5m-full.png",
            "truth": "truth.json",
        })),
    ));
    let bt = acv_sim::board_truth(&board).expect("valid scene");
    let st = acv_sim::spot_truth(&spot).expect("valid scene");
    out.push((
        "measure/demo/truth.json".into(),
        pretty(&json!({
            "about": "truth of the demo pair (from the scenes of fixtures/frames/board-5m-full and spot-5m-full)",
            "R": bt.pose.rotation_matrix,
            "t_mm": bt.pose.translation_mm,
            "rotation_vector_rad": bt.pose.rotation_vector_rad,
            "mirror_normal_camera": st.mirror_normal_camera,
            "spot_px": st.spot_px,
            "theta_arcsec": st.tilts_arcsec[0],
            "psi_arcsec": st.tilts_arcsec[1],
        })),
    ));
    out
}

#[allow(dead_code)] // `main` is not used when the tests include this file as a module.
fn main() -> Result<(), Box<dyn std::error::Error>> {
    let root = std::env::args().nth(1).map(PathBuf::from).unwrap_or_else(fixture_root);
    let (_, seq, demo) = dirs(&root);
    std::fs::create_dir_all(&seq)?;
    std::fs::create_dir_all(&demo)?;
    for (rel, text) in text_files() {
        std::fs::write(root.join(rel), text)?;
    }
    for p in positions() {
        let n = p.name.to_lowercase();
        let t0 = std::time::Instant::now();
        acv_frames::save_frame(seq.join(format!("{n}-pg.png")), &acv_sim::render_board(&p.board)?)?;
        acv_frames::save_frame(seq.join(format!("{n}-ac.png")), &acv_sim::render_spot(&p.spot)?)?;
        println!("{n}: {:.2} s", t0.elapsed().as_secs_f64());
    }
    Ok(())
}
