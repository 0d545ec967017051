//! Generates `fixtures/run/sim/`: a small recording of `acv run` on the simulated instrument
//! (acv-sim's `SimInstrument`: every frame rendered from the true LED and focus state), the
//! artefact moving, replayed by `tests/run_replay.rs`.
//!
//! `cargo run --release --example gen_run_recording` (rewrites the fixture: the replay test
//! pins its numbers bit for bit, so regenerate only on purpose and say so in the commit).
//!
//! The instrument is the 2448×2048 / f = 50 mm camera scaled by 1/8 (306×256 px, same field of
//! view) so that the fixture stays small; 9×6 board of 30 mm squares at 4 m, turning at
//! 0.6°/s about the camera's y axis while drifting; 4 measurements (9 frames, PNG).

use std::path::Path;

use acv_core::math::Vec3;
use acv_core::pose::Pose;
use acv_core::sequence::Instant;
use acv_hal::doubles::SimClock;
use acv_sim::instrument::{SimInstrument, SimSetup, Uniform};
use acv_sim::{AutocollimatorSpec, BoardScene, CameraSpec, PoseSpec, SpotScene};
use acvision::record::FrameFormatFile;
use acvision::run::{LoopConfig, load, run_parts, sequence_config};

const SCALE: u32 = 8;
const MEASUREMENTS: u64 = 4;

fn camera() -> CameraSpec {
    let mut c = CameraSpec::pinhole(2448 / SCALE, 2048 / SCALE, 50.0 / 3.45e-3 / SCALE as f64);
    c.intrinsics.k1 = -0.05;
    c
}

fn system_toml(c: &CameraSpec) -> String {
    let k = &c.intrinsics;
    format!(
        "# The simulated instrument of tools/gen/gen_run_recording.rs (1/8 scale), as acv run saw it.\n\
         # sigma_px = \"estimate\": a continuous run uses the detector's RMS corner uncertainty.\n\n\
         [camera]\nwidth = {w}\nheight = {h}\nfx = {fx:?}\nfy = {fy:?}\ncx = {cx:?}\ncy = {cy:?}\n\
         dist = [{k1:?}, 0.0, 0.0, 0.0, 0.0]\n\n\
         [autocollimator]\nfocal_px = {fx:?}\nzero_px = [{cx:?}, {cy:?}]\nsigma_arcsec = 7.5\n\n\
         [artefact]\ncols = 9\nrows = 6\nsquare_mm = 30.0\nmirror_normal = [0.0, 0.0, -1.0]\n\n\
         [noise]\nsigma_px = \"estimate\"\n\n\
         [devices.camera]\npath = \"simulated\"\nbits = 12\nexposure_ac_us = 1000\nexposure_pg_us = 5000\n\n\
         [devices.led]\nchip = \"simulated\"\noffset = 0\n\n\
         [devices.focus]\nkind = \"v4l2\"\ninfinity = 0\nworking = 1\nsettle_us = 5000\n",
        w = c.width,
        h = c.height,
        fx = k.fx,
        fy = k.fy,
        cx = k.cx,
        cy = k.cy,
        k1 = k.k1
    )
}

fn main() {
    let cam = camera();
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/run/sim");
    let _ = std::fs::remove_dir_all(&root);
    std::fs::create_dir_all(&root).expect("fixture directory");
    let text = system_toml(&cam);
    let cfg_path = root.join("system.toml");
    std::fs::write(&cfg_path, &text).unwrap();
    let (file, sys) = load(&cfg_path).expect("valid configuration");
    std::fs::remove_file(&cfg_path).unwrap(); // the recording writes its own copy
    let dev = file.devices.clone().unwrap();
    let lc = LoopConfig {
        seq: sequence_config(&sys, &dev, acv_core::resection::Mode::FourDof).unwrap(),
        max_consecutive_failures: 3,
        count: Some(MEASUREMENTS),
    };

    let mut board = BoardScene::new(cam, PoseSpec::facing(4000.0), acv_sim::Board::new(9, 6, 30.0));
    board.seed = 13;
    let mut spot = SpotScene::instrument([0.0, 0.0, -1.0]);
    spot.camera = cam;
    spot.autocollimator = AutocollimatorSpec::new(cam.intrinsics.fx, [cam.intrinsics.cx, cam.intrinsics.cy]);
    spot.spot_e = 100_000.0;
    let setup = SimSetup::new(board, spot, 1000, 5000);
    let traj = Uniform {
        pose0: Pose {
            r: acv_core::rotation::from_euler_xyz(0.001, -0.002, 1.0),
            t_mm: Vec3::new(-30.0, 20.0, 4000.0),
        },
        t0: Instant::from_micros(0),
        omega_rad_per_s: Vec3::new(0.0, 0.0105, 0.0),
        v_mm_per_s: Vec3::new(5.0, 0.0, -2.0),
    };
    let sim = SimInstrument::new(setup, traj, SimClock::new(1_000_000)).unwrap();
    let clock = sim.clock();
    let lines = run_parts(
        (sim.sensor(), sim.led(), sim.focus(), clock.clone(), clock),
        &sys,
        &lc,
        Some((&root, &text, FrameFormatFile::Png)),
    )
    .expect("the run");
    assert_eq!(lines.len() as u64, MEASUREMENTS);
    let mut truth = String::new();
    for l in &lines {
        let t = Instant::from_micros(l["pg_timestamp_us"].as_u64().unwrap());
        let p = sim.pose_at(t);
        let r: Vec<Vec<f64>> = (0..3).map(|i| (0..3).map(|j| p.r[(i, j)]).collect()).collect();
        truth += &serde_json::json!({"index": l["index"], "pg_timestamp_us": t.as_micros(), "R": r,
            "t_mm": [p.t_mm.x, p.t_mm.y, p.t_mm.z]})
        .to_string();
        truth.push('\n');
    }
    std::fs::write(root.join("truth.jsonl"), truth).unwrap();
    println!(
        "{} measurements, {} captures -> {}",
        lines.len(),
        sim.captures().len(),
        root.display()
    );
}
