//! `acv run` without hardware: the bundled recording of the simulated instrument
//! (`fixtures/run/sim`, made by `tools/gen/gen_run_recording.rs`) replayed bit for bit and
//! judged against the simulation's truth; a diverging replay refused; the run going on after a
//! failed measurement and giving up after too many in a row; `acv devices` on a machine without
//! devices; the `[devices]` section's typed errors.

use std::path::{Path, PathBuf};

use acv_core::math::{Mat3, Vec3};
use acv_core::pose::Pose;
use acv_core::sequence::Instant;
use acv_core::uncertainty::pose_difference;
use acv_hal::doubles::SimClock;
use acv_hal::doubles::fault::{FaultPlan, FaultyFocus, FaultyLed, FaultySensor};
use acv_sim::instrument::{SimInstrument, SimSetup, Still};
use acv_sim::{AutocollimatorSpec, BoardScene, CameraSpec, PoseSpec, SpotScene};
use acvision::config::{ConfigError, SystemConfig};
use acvision::devices::DevicesError;
use acvision::report::STD_KEYS;
use acvision::run::{LoopConfig, RunError, load, replay_lines, run_parts, sequence_config};
use serde_json::Value;

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/run/sim")
}

fn read_lines(p: &Path) -> Vec<String> {
    std::fs::read_to_string(p)
        .unwrap()
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(str::to_owned)
        .collect()
}

fn pose_of(v: &Value) -> Pose {
    let r = &v["R"];
    let m = Mat3::from_fn(|i, j| r[i][j].as_f64().unwrap());
    let t = &v["t_mm"];
    Pose {
        r: m,
        t_mm: Vec3::new(t[0].as_f64().unwrap(), t[1].as_f64().unwrap(), t[2].as_f64().unwrap()),
    }
}

#[test]
fn the_bundled_recording_replays_bit_for_bit() {
    let recorded = read_lines(&fixture().join("measurements.jsonl"));
    assert_eq!(recorded.len(), 4);
    let replayed = replay_lines(&fixture(), None, None).expect("a faithful replay");
    assert_eq!(replayed.len(), recorded.len());
    for (a, b) in replayed.iter().zip(&recorded) {
        // serde_json prints each f64 in its shortest round-trip form: equal text is equal bits.
        assert_eq!(&a.to_string(), b);
    }
}

/// The recording was measured with tracking on (the default): after the first pair, the spot
/// was searched in its predicted region and the board's corners refined again from the last
/// frame's fits (`chessboard::track`). The same recording replayed with
/// `[devices.run] tracking = false` searches every frame whole; the spots are the same to the
/// rounding of their coordinates (the region uses the whole frame's background estimate). The
/// tracked corners are maximum-likelihood fits of the same model on bands of pixels placed from
/// the previous frame's blur instead of this frame's: they differ from the whole frame's by an
/// RMS below 0.32 of their sigma (`acv-sim/tests/tracking.rs` derives and measures it), and the
/// poses by less than a tenth of their standard uncertainty, 0.05 of U (k = 2). (With the
/// earlier tracked mode, the detector run on a window, the two were the same computation and
/// agreed to 1e-3 of U.)
#[test]
fn tracking_changes_the_replayed_poses_by_less_than_a_tenth_of_sigma() {
    let recorded: Vec<Value> = read_lines(&fixture().join("measurements.jsonl"))
        .iter()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let paths: Vec<(&str, &str)> = recorded
        .iter()
        .map(|l| (l["search"]["ac"].as_str().unwrap(), l["search"]["pg"].as_str().unwrap()))
        .collect();
    // Measurement k: the board of PG frame k (the first searched whole), the spot of the AC
    // frame after it (already tracked from the first AC frame).
    assert_eq!(
        paths,
        [
            ("tracked", "full_frame"),
            ("tracked", "tracked"),
            ("tracked", "tracked"),
            ("tracked", "tracked")
        ]
    );
    let dir = std::env::temp_dir().join(format!("acv-run-untracked-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let text = std::fs::read_to_string(fixture().join("system.toml")).unwrap();
    let cfg = dir.join("system.toml");
    std::fs::write(&cfg, format!("{text}\n[devices.run]\ntracking = false\n")).unwrap();
    let full = replay_lines(&fixture(), Some(&cfg), None).expect("a faithful replay");
    let _ = std::fs::remove_dir_all(&dir);
    assert_eq!(full.len(), recorded.len());
    for (f, r) in full.iter().zip(&recorded) {
        assert_eq!(f["search"], serde_json::json!({"ac": "full_frame", "pg": "full_frame"}));
        let (a, b) = (pose_of(f), pose_of(r));
        let d = pose_difference(&a, &b);
        for (frame, diff) in [("u_k2_a", d.frame_a), ("u_k2_b", d.frame_b)] {
            for (k, key) in STD_KEYS.iter().enumerate() {
                let u = r[frame][key].as_f64().unwrap();
                assert!(
                    u > 0.0 && diff[k].abs() <= 0.05 * u,
                    "{frame} {key}: {} vs U {u}",
                    diff[k]
                );
            }
        }
        let spot = |v: &Value, k: &str| v["quality"]["spot"][k].as_f64().unwrap();
        for k in ["x_px", "y_px"] {
            assert!((spot(f, k) - spot(r, k)).abs() < 1e-9, "spot {k}");
        }
        assert_eq!(spot(f, "noise_dn"), spot(r, "noise_dn"));
    }
}

#[test]
fn replayed_poses_agree_with_the_simulation_truth_within_u() {
    let truth = read_lines(&fixture().join("truth.jsonl"));
    let lines = replay_lines(&fixture(), None, None).unwrap();
    let mut worst = 0.0f64;
    for (l, t) in lines.iter().zip(&truth) {
        let t: Value = serde_json::from_str(t).unwrap();
        assert_eq!(l["pg_timestamp_us"], t["pg_timestamp_us"]);
        // Every measurement brackets its photogrammetry frame by two autocollimation frames.
        let ac = &l["ac_timestamps_us"];
        let pg = l["pg_timestamp_us"].as_u64().unwrap();
        assert!(ac[0].as_u64().unwrap() < pg && pg < ac[1].as_u64().unwrap());
        let fs = &l["frame_sequences"];
        assert_eq!(fs["ac"][0].as_u64().unwrap() + 1, fs["pg"].as_u64().unwrap());
        assert_eq!(fs["pg"].as_u64().unwrap() + 1, fs["ac"][1].as_u64().unwrap());
        let d = pose_difference(&pose_of(l), &pose_of(&t));
        for (frame, diff) in [("u_k2_a", d.frame_a), ("u_k2_b", d.frame_b)] {
            for (k, key) in STD_KEYS.iter().enumerate() {
                let u = l[frame][key].as_f64().unwrap();
                println!(
                    "measurement {} {frame} {key}: error {:+.3} U {:.3}",
                    l["index"], diff[k], u
                );
                assert!(u > 0.0 && u.is_finite());
                worst = worst.max(diff[k].abs() / u);
                // U is k = 2: a single comparison exceeds it with probability 0.046, and the
                // 48 here (4 measurements, 6 DOF, 2 frames) would do so about twice by chance.
                // The bound is the family-wise one: Bonferroni at 1 % over 48 comparisons,
                // z = 3.70, i.e. |error| <= 1.85 U.
                assert!(
                    diff[k].abs() <= 1.85 * u,
                    "{frame} {key}: |{}| > 1.85 U = {}",
                    diff[k],
                    1.85 * u
                );
            }
        }
    }
    println!("largest |error| / U: {worst:.3}");
}

#[test]
fn a_replay_that_diverges_from_its_recording_is_refused() {
    let dir = std::env::temp_dir().join(format!("acv-run-diverge-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(dir.join("frames")).unwrap();
    for f in std::fs::read_dir(fixture().join("frames")).unwrap().flatten() {
        std::fs::copy(f.path(), dir.join("frames").join(f.file_name())).unwrap();
    }
    std::fs::copy(fixture().join("system.toml"), dir.join("system.toml")).unwrap();
    // Drop one settle answer: the driver asks a question the recording no longer answers there.
    let log = std::fs::read_to_string(fixture().join("log.jsonl")).unwrap();
    let k = log.find("\"settled\":false").unwrap();
    let start = log[..k].rfind('\n').unwrap() + 1;
    let end = k + log[k..].find('\n').unwrap() + 1;
    std::fs::write(dir.join("log.jsonl"), format!("{}{}", &log[..start], &log[end..])).unwrap();
    let r = replay_lines(&dir, None, None);
    assert!(
        matches!(r, Err(RunError::ReplayDiverged { mismatches }) if mismatches > 0),
        "{r:?}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// The simulated instrument of the fixture, standing still, behind the fault injector.
fn faulty_sim(plan: &FaultPlan) -> (SystemConfig, LoopConfig, SimInstrument) {
    let (file, sys) = load(&fixture().join("system.toml")).unwrap();
    let dev = file.devices.unwrap();
    let lc = LoopConfig {
        seq: sequence_config(&sys, &dev, acv_core::resection::Mode::FourDof).unwrap(),
        max_consecutive_failures: 3,
        count: Some(2),
    };
    let cam = CameraSpec {
        width: sys.camera.width,
        height: sys.camera.height,
        intrinsics: sys.camera.intrinsics,
    };
    let mut board = BoardScene::new(cam, PoseSpec::facing(4000.0), acv_sim::Board::new(9, 6, 30.0));
    board.seed = 5;
    let mut spot = SpotScene::instrument([0.0, 0.0, -1.0]);
    spot.camera = cam;
    spot.autocollimator = AutocollimatorSpec::new(cam.intrinsics.fx, [cam.intrinsics.cx, cam.intrinsics.cy]);
    spot.spot_e = 100_000.0;
    let pose = Pose {
        r: acv_core::rotation::from_euler_xyz(0.002, 0.001, 0.5),
        t_mm: Vec3::new(10.0, -5.0, 4000.0),
    };
    let sim = SimInstrument::new(SimSetup::new(board, spot, 1000, 5000), Still(pose), SimClock::new(0)).unwrap();
    let _ = plan;
    (sys, lc, sim)
}

#[test]
fn a_failed_measurement_is_reported_and_the_run_goes_on() {
    let plan = FaultPlan::new();
    plan.with(|f| f.sensor_fault_at = Some(1)); // the first photogrammetry frame
    let (sys, lc, sim) = faulty_sim(&plan);
    let clock = sim.clock();
    let parts = (
        FaultySensor::new(sim.sensor(), plan.clone(), Some(clock.clone())),
        FaultyLed::new(sim.led(), plan.clone()),
        FaultyFocus::new(sim.focus(), plan.clone()),
        clock.clone(),
        clock,
    );
    let lines = run_parts(parts, &sys, &lc, None).expect("one failure is below the limit");
    assert_eq!(lines.len(), 2);
    // The first measurement comes from the restarted sequence: after the failed frame.
    let caps = sim.captures();
    assert!(lines[0]["ac_timestamps_us"][0].as_u64().unwrap() > caps[0].timestamp.as_micros());
    assert!(!sim.led_lit(), "the LED is off at the end");
    assert_eq!(plan.last_led_command(), Some(false));
}

#[test]
fn too_many_failures_in_a_row_end_the_run_with_an_error() {
    let plan = FaultPlan::new();
    plan.with(|f| f.timeout_from = Some(0));
    let (sys, lc, sim) = faulty_sim(&plan);
    let clock = sim.clock();
    let parts = (
        FaultySensor::new(sim.sensor(), plan.clone(), Some(clock.clone())),
        FaultyLed::new(sim.led(), plan.clone()),
        FaultyFocus::new(sim.focus(), plan.clone()),
        clock.clone(),
        clock,
    );
    let r = run_parts(parts, &sys, &lc, None);
    assert!(matches!(r, Err(RunError::Failures { count: 3, .. })), "{r:?}");
    assert_eq!(plan.last_led_command(), Some(false));
    let _ = Instant::from_micros(0);
}

#[test]
fn acv_devices_lists_nothing_on_a_machine_without_devices() {
    let v = acvision::devices::list_json();
    for key in ["cameras", "gpio_chips", "i2c_buses"] {
        assert!(v[key].is_array(), "{key}");
    }
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_acv"))
        .args(["devices", "--json"])
        .output()
        .unwrap();
    assert!(out.status.success());
    let cli: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(cli, v);
    // This machine (and CI's) has no video, GPIO or I2C devices: empty lists, not an error.
    if !Path::new("/sys/class/video4linux").exists() {
        assert_eq!(v["cameras"], serde_json::json!([]));
    }
    if !Path::new("/sys/class/i2c-dev").exists() {
        assert_eq!(v["i2c_buses"], serde_json::json!([]));
    }
    if std::fs::read_dir("/dev")
        .unwrap()
        .flatten()
        .all(|e| !e.file_name().to_string_lossy().starts_with("gpiochip"))
    {
        assert_eq!(v["gpio_chips"], serde_json::json!([]));
    }
}

fn devices_error(devices: &str) -> DevicesError {
    let base = std::fs::read_to_string(fixture().join("system.toml")).unwrap();
    let head = &base[..base.find("[devices.camera]").unwrap()];
    match SystemConfig::from_toml(&format!("{head}{devices}"), Path::new(".")) {
        Err(ConfigError::Devices(e)) => e,
        other => panic!("expected a Devices error, got {other:?}"),
    }
}

#[test]
fn bad_device_values_get_typed_errors_naming_the_key() {
    let cam = "[devices.camera]\npath = \"/dev/video0\"\nbits = 12\nexposure_ac_us = 1000\nexposure_pg_us = 5000\n";
    let key = |e: DevicesError| match e {
        DevicesError::Definition { key, .. } | DevicesError::OutOfRange { key, .. } => key,
        DevicesError::Missing(k) => k,
    };
    assert_eq!(key(devices_error(&cam.replace("bits = 12", "bits = 9"))), "camera.bits");
    assert_eq!(
        key(devices_error(&cam.replace(
            "path = \"/dev/video0\"",
            "path = \"/dev/video0\"\nname = \"x\""
        ))),
        "camera"
    );
    assert_eq!(
        key(devices_error(
            &cam.replace("exposure_ac_us = 1000", "exposure_ac_us = 0")
        )),
        "camera.exposure_ac_us"
    );
    assert_eq!(key(devices_error(&format!("{cam}gain_pg = -1\n"))), "camera.gain_pg");
    assert_eq!(
        key(devices_error(&format!("{cam}exposure_control = \"exposure\"\n"))),
        "camera.exposure_unit_us"
    );
    assert_eq!(key(devices_error("[devices.led]\nchip = \"gpiochip0\"\n")), "led");
    assert_eq!(
        key(devices_error(
            "[devices.led]\nchip = \"a\"\noffset = 1\nline = \"LED\"\n"
        )),
        "led"
    );
    let lens =
        "[devices.focus]\nkind = \"dw9714\"\nbus = \"/dev/i2c-1\"\ninfinity = 100\nworking = 900\nsettle_us = 8000\n";
    assert_eq!(
        key(devices_error(&lens.replace("working = 900", "working = 1024"))),
        "focus.working"
    );
    assert_eq!(key(devices_error(&format!("{lens}address = 0x80\n"))), "focus.address");
    assert_eq!(key(devices_error(&format!("{lens}slew = 16\n"))), "focus.slew");
    assert_eq!(
        key(devices_error(&lens.replace("settle_us = 8000", "settle_us = 0"))),
        "focus.settle_us"
    );
    assert_eq!(key(devices_error(&lens.replace("dw9714", "stepper"))), "focus.kind");
    assert_eq!(key(devices_error(&format!("{lens}node = \"/dev/video0\"\n"))), "focus");
    assert_eq!(
        key(devices_error("[devices.run]\nmax_consecutive_failures = 0\n")),
        "run.max_consecutive_failures"
    );
    assert_eq!(
        key(devices_error("[devices.run]\ntracking_full_frame_every = 0\n")),
        "run.tracking_full_frame_every"
    );
    // An unknown key is a syntax error, as in every section.
    let base = std::fs::read_to_string(fixture().join("system.toml")).unwrap();
    let r = SystemConfig::from_toml(&base.replace("bits = 12", "bits = 12\nbitz = 3"), Path::new("."));
    assert!(matches!(r, Err(ConfigError::Syntax(_))), "{r:?}");
    // The bundled one is valid.
    assert!(SystemConfig::from_toml(&base, Path::new(".")).is_ok());
}

/// `acv run`'s lines carry the same budget as `acv measure`: the bundled recording replayed with
/// every calibration uncertainty in its `system.toml` gives lines whose U is the total of the
/// statistical part (bit-identical to the recorded lines' U, which had no calibration
/// uncertainty) and every calibration component, re-solved on each measurement's own corners;
/// nothing is left in `u_excludes`. The camera's focal length known to 0.05 % (fx, fy fully
/// correlated) gives u(tz) = tz · 5e-4 within 2 % (the board at about 0.6 m here).
#[test]
fn run_lines_carry_the_calibration_budget() {
    let recorded: Vec<Value> = read_lines(&fixture().join("measurements.jsonl"))
        .iter()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let dir = std::env::temp_dir().join(format!("acv-run-budget-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let text = std::fs::read_to_string(fixture().join("system.toml")).unwrap();
    let f2 = (1811.5942028985507f64 * 5e-4).powi(2);
    let mut cov = vec![vec![0.0f64; 9]; 9];
    cov[0][0] = f2;
    cov[0][1] = f2;
    cov[1][0] = f2;
    cov[1][1] = f2;
    cov[2][2] = 0.01;
    cov[3][3] = 0.01;
    let cov = serde_json::to_string(&cov).unwrap();
    let cfg = dir.join("system.toml");
    std::fs::write(
        &cfg,
        format!(
            "{text}\n[camera.uncertainty]\ncovariance = {cov}\n\n[autocollimator.uncertainty]\nfocal_px = 0.9\nzero_px = [0.05, 0.05]\nroll_arcsec = 30.0\ncoupling = 1e-4\nboresight_sigma_arcsec = [1.0, 1.0, 0.0]\n\n[artefact.uncertainty]\npoints_sigma_um = 2.0\nmirror_normal_sigma_arcsec = 1.0\nsquare_scale_rel_sigma = 1e-5\n"
        ),
    )
    .unwrap();
    let lines = replay_lines(&fixture(), Some(&cfg), None).expect("a faithful replay");
    let _ = std::fs::remove_dir_all(&dir);
    assert_eq!(lines.len(), recorded.len());
    for (l, r) in lines.iter().zip(&recorded) {
        assert_eq!(l["u_excludes"], serde_json::json!([]));
        let b = l["budget"].as_object().unwrap();
        assert_eq!(b.len(), 7, "{:?}", b.keys().collect::<Vec<_>>());
        assert_eq!(l["budget"]["statistical"], r["budget"]["statistical"]);
        assert_eq!(l["R"], r["R"]);
        assert!(l["calibration_jacobian"]["sources"].as_array().unwrap().len() > 100);
        for f in ["a", "b"] {
            for key in STD_KEYS {
                let rss = b
                    .values()
                    .map(|c| c[f][key].as_f64().unwrap().powi(2))
                    .sum::<f64>()
                    .sqrt();
                let total = l[format!("std_{f}")][key].as_f64().unwrap();
                assert!((rss / total - 1.0).abs() < 1e-9, "{f} {key}: {rss} vs {total}");
                let stat = r[format!("std_{f}")][key].as_f64().unwrap();
                assert!(
                    total >= stat,
                    "{f} {key}: the total {total} below the statistical {stat}"
                );
            }
        }
        let tz_mm = l["t_mm"][2].as_f64().unwrap();
        let cam = l["budget"]["camera_intrinsics"]["a"]["tz_um"].as_f64().unwrap();
        assert!(
            (cam / (tz_mm * 1000.0 * 5e-4) - 1.0).abs() < 0.02,
            "camera u(tz) {cam} um at tz {tz_mm} mm"
        );
    }
}
