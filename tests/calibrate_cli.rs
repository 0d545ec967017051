//! `acv calibrate camera` end to end: on views rendered with known intrinsics (the truth
//! within the reported covariance), on the real set with a published calibration
//! (`../shared/data/boofcv_sony_dsc_hx5v_640x480`, SKIPPED when absent), and its typed
//! refusals.

mod common;

use std::path::{Path, PathBuf};

use acv_core::camera::{Camera, Intrinsics};
use acv_core::math::Vec3;
use acv_core::rotation::{exp_so3, log_so3};
use acv_sim::scene::{Board, BoardScene, PoseSpec};
use common::acv;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::Value;

const KEYS: [&str; 9] = ["fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"];

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("acv-calibrate-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Render `n` views of a 9 x 6 board of 20 mm squares at 400-600 mm, tilted 15-40 deg, every
/// corner (and a square beyond) inside the frame.
fn render_views(dir: &Path, camera: &Camera, n: usize, seed: u64) -> Vec<String> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let board = Board::new(9, 6, 20.0);
    let mut files = Vec::new();
    let k = &camera.intrinsics;
    while files.len() < n {
        let tilt = rng.random_range(15f64..40.0).to_radians();
        let az = rng.random_range(0.0..std::f64::consts::TAU);
        let roll = rng.random_range(-0.4..0.4);
        let r = exp_so3(&Vec3::new(tilt * az.cos(), tilt * az.sin(), 0.0)) * exp_so3(&Vec3::new(0.0, 0.0, roll));
        let c = board.corner_mm(4, 2);
        let centre = r * Vec3::new(c[0] + 10.0, c[1] + 10.0, 0.0);
        let t = Vec3::new(
            rng.random_range(-60.0..60.0),
            rng.random_range(-45.0..45.0),
            rng.random_range(400.0..600.0),
        ) - centre;
        let inside = (-1..=9).all(|i| {
            (-1..=6).all(|j| {
                let p = board.corner_mm(i, j);
                k.project(&(r * Vec3::new(p[0], p[1], 0.0) + t)).is_ok_and(|uv| {
                    uv.x > 4.0 && uv.y > 4.0 && uv.x < camera.width as f64 - 5.0 && uv.y < camera.height as f64 - 5.0
                })
            })
        });
        if !inside {
            continue;
        }
        let w = log_so3(&r);
        let pose = PoseSpec {
            rotation_vector_rad: [w.x, w.y, w.z],
            translation_mm: [t.x, t.y, t.z],
        };
        let mut scene = BoardScene::new(*camera, pose, board.clone());
        scene.seed = seed * 1000 + files.len() as u64;
        let frame = acv_sim::render_board(&scene).unwrap();
        let path = dir.join(format!("view{:02}.pgm", files.len()));
        acv_frames::write_pgm(&path, &frame).unwrap();
        files.push(path.display().to_string());
    }
    files
}

fn calibrate_json(args: &[&str], files: &[String]) -> Value {
    let mut a: Vec<&str> = vec!["calibrate", "camera"];
    a.extend_from_slice(args);
    a.push("--json");
    a.extend(files.iter().map(String::as_str));
    let (ok, out, err) = acv(&a);
    assert!(ok, "{err}");
    serde_json::from_str(&out).unwrap()
}

#[test]
fn rendered_views_give_the_true_intrinsics_within_their_covariance() {
    let camera = Camera::new(
        800,
        600,
        Intrinsics {
            fx: 900.0,
            fy: 900.0,
            cx: 403.2,
            cy: 297.6,
            k1: -0.15,
            k2: 0.05,
            p1: 0.0,
            p2: 0.0,
            k3: 0.0,
        },
    );
    let dir = tmp("rendered");
    let files = render_views(&dir, &camera, 12, 3);
    let j = calibrate_json(&["--board", "9x6", "--square-mm", "20", "--fix-k3"], &files);
    assert_eq!(j["views_used"].as_array().unwrap().len(), 12, "{}", j["views_rejected"]);
    // The error of the eight free intrinsics against their 8 x 8 covariance: chi-square with 8
    // degrees of freedom, below its 0.999 quantile (26.12) for an honest covariance.
    let truth = camera.intrinsics.to_array();
    let est: Vec<f64> = KEYS.iter().map(|k| j[k].as_f64().unwrap()).collect();
    let cov: Vec<Vec<f64>> = serde_json::from_value(j["covariance"].clone()).unwrap();
    let c = acv_core::nalgebra::SMatrix::<f64, 8, 8>::from_fn(|a, b| cov[a][b]);
    let e = acv_core::nalgebra::SVector::<f64, 8>::from_fn(|a, _| est[a] - truth[a]);
    let chi2 = (e.transpose() * c.try_inverse().unwrap() * e)[(0, 0)];
    eprintln!(
        "rendered: chi2 {chi2:.2}, rms {} px, floor {} px, fx {} +- {}",
        j["rms_px"], j["floor_px"], j["fx"], j["std"]["fx"]
    );
    assert!(chi2 < 26.12, "chi2 {chi2}: {est:?}");
    // The renderer's corners are good to a few hundredths of a pixel.
    assert!(j["rms_px"].as_f64().unwrap() < 0.05, "{}", j["rms_px"]);
    // The fixed term is reported as fixed and exactly zero.
    assert_eq!(j["k3"].as_f64().unwrap(), 0.0);
    assert_eq!(j["std"]["k3"].as_f64().unwrap(), 0.0);
    assert_eq!(j["fixed"], serde_json::json!(["k3"]));
    // --out writes a [camera] section that `acv config` reads back with its covariance.
    let toml_out = dir.join("camera.toml");
    let mut args = vec![
        "calibrate",
        "camera",
        "--board",
        "9x6",
        "--square-mm",
        "20",
        "--fix-k3",
        "--out",
    ];
    let out_s = toml_out.display().to_string();
    args.push(&out_s);
    args.extend(files.iter().map(String::as_str));
    let (ok, text, err) = acv(&args);
    assert!(ok, "{err}");
    assert!(text.contains("cross-validation"), "{text}");
    let section = std::fs::read_to_string(&toml_out).unwrap();
    let demo = std::fs::read_to_string("fixtures/measure/demo/system.toml").unwrap();
    let without_camera: String = remove_section(&demo, "camera");
    let sys = dir.join("system.toml");
    std::fs::write(&sys, format!("{section}\n{without_camera}")).unwrap();
    let (ok, cfg, err) = acv(&["config", sys.to_str().unwrap()]);
    assert!(ok, "{err}");
    let cfg: Value = serde_json::from_str(&cfg).unwrap();
    assert_eq!(cfg["camera"]["fx"], j["fx"]);
    let back: Vec<Vec<f64>> = serde_json::from_value(cfg["camera_covariance"].clone()).unwrap();
    assert_eq!(back.len(), 9);
    assert!((back[0][0] / cov[0][0] - 1.0).abs() < 1e-12);
    std::fs::remove_dir_all(&dir).ok();
}

/// `text` without its `[name]` table (and `[name.*]` sub-tables).
fn remove_section(text: &str, name: &str) -> String {
    let mut out = String::new();
    let mut skip = false;
    for line in text.lines() {
        let t = line.trim();
        if t.starts_with('[') && !t.starts_with("[[") {
            let n = t.trim_matches(|c| c == '[' || c == ']');
            skip = n == name || n.starts_with(&format!("{name}."));
        } else if t.starts_with("[[") {
            skip = false;
        }
        if !skip {
            out.push_str(line);
            out.push('\n');
        }
    }
    out
}

#[test]
fn the_published_calibration_of_a_real_set_is_reproduced() {
    let d = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/boofcv_sony_dsc_hx5v_640x480");
    if !d.is_dir() {
        eprintln!("SKIPPED: ../shared/data not present (the photographs are not shipped)");
        return;
    }
    let mut files: Vec<String> = std::fs::read_dir(&d)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "jpg"))
        .map(|p| p.display().to_string())
        .collect();
    files.sort();
    // BoofCV's published model: two radial terms, no tangential.
    let j = calibrate_json(
        &["--board", "6x4", "--square-mm", "30", "--fix-k3", "--fix-tangential"],
        &files,
    );
    let published = [("fx", 701.0117), ("fy", 698.6538), ("cx", 308.4552), ("cy", 246.8430)];
    for (k, v) in published {
        let (est, s) = (j[k].as_f64().unwrap(), j["std"][k].as_f64().unwrap());
        // Within 3 of our sigma (the published result gives none of its own).
        assert!((est - v).abs() < 3.0 * s, "{k}: {est} +- {s} vs published {v}");
    }
    // OpenCV calibrateCamera on SB's corners of the same 13 photos reprojects at 0.148 px in
    // this model (the set's SOURCE.txt): acv's must do better.
    let rms = j["rms_px"].as_f64().unwrap();
    assert!(rms < 0.148, "rms {rms}");
    assert!(
        j["views_used"].as_array().unwrap().len() >= 12,
        "{}",
        j["views_rejected"]
    );
}

#[test]
fn the_board_deformation_of_a_real_set_is_reported() {
    let d = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/boofcv_sony_dsc_hx5v_640x480");
    if !d.is_dir() {
        eprintln!("SKIPPED: ../shared/data not present (the photographs are not shipped)");
        return;
    }
    let mut files: Vec<String> = std::fs::read_dir(&d)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "jpg"))
        .map(|p| p.display().to_string())
        .collect();
    files.sort();
    let args = ["--board", "6x4", "--square-mm", "30", "--fix-k3", "--fix-tangential"];
    let flat = calibrate_json(&args, &files);
    assert!(flat.get("board_deformation_mm").is_none());
    let mut bent_args = args.to_vec();
    bent_args.push("--board-deformation");
    let bent = calibrate_json(&bent_args, &files);
    let ab = bent["board_deformation_mm"].as_array().unwrap();
    let s = bent["board_deformation_std_mm"].as_array().unwrap();
    for (v, s) in ab.iter().zip(s) {
        let (v, s) = (v.as_f64().unwrap(), s.as_f64().unwrap());
        // A printed 150 x 90 mm board: a sag well under a millimetre, determined to a few
        // hundredths (measured: 0.096 +- 0.023 and 0.072 +- 0.017 mm).
        assert!(v.abs() < 0.5 && s > 0.0 && s < 0.1, "{v} +- {s}");
    }
    assert_eq!(bent["board_shape"]["half_size_mm"], serde_json::json!([75.0, 45.0]));
    // Two more parameters of a nested model: the weighted fit can only improve, and the RMS
    // with it (both keep every corner but at most one).
    let (rf, rb) = (flat["rms_px"].as_f64().unwrap(), bent["rms_px"].as_f64().unwrap());
    assert!(rb <= rf + 1e-3, "rms {rb} vs flat {rf}");
    // The focal length moves by a few of its sigmas at most (measured: 5.1 px, 4 sigma).
    let (ff, fb, sb) = (
        flat["fx"].as_f64().unwrap(),
        bent["fx"].as_f64().unwrap(),
        bent["std"]["fx"].as_f64().unwrap(),
    );
    assert!((fb - ff).abs() < 6.0 * sb, "fx {fb} vs {ff} +- {sb}");
}

#[test]
fn refusals_are_typed() {
    let dir = tmp("refusals");
    let blank = dir.join("blank.pgm");
    std::fs::write(&blank, [b"P5\n64 48\n255\n".as_slice(), &[128u8; 64 * 48]].concat()).unwrap();
    let b = blank.display().to_string();
    let (ok, out, err) = acv(&["calibrate", "camera", "--board", "9x6", "--square-mm", "20", &b]);
    assert!(!ok && out.is_empty());
    assert!(
        err.starts_with("acv: calibrate camera: NoBoards: the board was found in none of the 1 images"),
        "{err}"
    );
    let (ok, _, err) = acv(&["calibrate", "camera", "--board", "9x6", "--square-mm=-3", &b]);
    assert!(!ok);
    assert!(
        err.contains("InvalidArgument: --square-mm must be in (0, 1e6) mm, got -3"),
        "{err}"
    );
    let (ok, _, err) = acv(&["calibrate", "camera", "--board", "9by6", "--square-mm", "20", &b]);
    assert!(!ok);
    assert!(err.contains("InvalidBoardArgument"), "{err}");
    let (ok, _, err) = acv(&[
        "calibrate",
        "camera",
        "--board",
        "9x6",
        "--square-mm",
        "20",
        "/nonexistent/x.png",
    ]);
    assert!(!ok);
    assert!(err.contains("NoBoards") && err.contains("x.png"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}

/// A run of the instrument's channel (f = 50 mm / 3.45 um) with a 0.3 deg roll and a zero
/// 6.9 px off the centre, against a reference of u = 0.2 arcsec: 7 x 7 tilts over +-300 arcsec.
fn ac_run(path: &Path, seed: u64) -> (acv_core::autocollimation::Autocollimator, f64) {
    use acv_core::autocollimation::{Autocollimator, normal_from_tilts};
    use acv_core::nalgebra::{Matrix2, Vector2};
    use rand_distr::{Distribution, Normal};
    let roll = 0.3f64.to_radians();
    let mut ac = Autocollimator::new(14492.75, Vector2::new(1230.4, 1019.7));
    ac.coupling = Matrix2::new(roll.cos(), -roll.sin(), roll.sin(), roll.cos());
    let arcsec = 1.0 / acv_core::conventions::ARCSEC_PER_RAD;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let e = Normal::new(0.0, 0.2 * arcsec).unwrap();
    let mut csv = String::from("theta_ref_arcsec,psi_ref_arcsec,u_ref_arcsec,x_px,y_px\n");
    for i in -3..=3 {
        for j in -3..=3 {
            let (th, ps) = (i as f64 * 100.0, j as f64 * 100.0);
            let s = ac
                .spot_from_normal(&normal_from_tilts(
                    th * arcsec + e.sample(&mut rng),
                    ps * arcsec + e.sample(&mut rng),
                ))
                .unwrap();
            csv.push_str(&format!("{th},{ps},0.2,{},{}\n", s.x, s.y));
        }
    }
    std::fs::write(path, csv).unwrap();
    (ac, roll)
}

#[test]
fn autocollimator_characterisation_end_to_end() {
    let dir = tmp("ac");
    let (run, valid) = (dir.join("run.csv"), dir.join("valid.csv"));
    let (ac, roll) = ac_run(&run, 1);
    ac_run(&valid, 2);
    let out = dir.join("calibrated.toml");
    let (ok, text, err) = acv(&[
        "calibrate",
        "autocollimator",
        run.to_str().unwrap(),
        "--config",
        "fixtures/measure/demo/system.toml",
        "--validate",
        valid.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--json",
    ]);
    assert!(ok, "{err}");
    let j: Value = serde_json::from_str(&text).unwrap();
    let z = |v: f64, t: f64, s: f64| (v - t).abs() / s;
    assert!(
        z(
            j["focal_px"].as_f64().unwrap(),
            ac.focal_px,
            j["std"]["focal_px"].as_f64().unwrap()
        ) < 4.0,
        "{j}"
    );
    assert!(
        z(
            j["zero_px"][0].as_f64().unwrap(),
            1230.4,
            j["std"]["zero_x_px"].as_f64().unwrap()
        ) < 4.0,
        "{j}"
    );
    assert!(
        z(
            j["zero_px"][1].as_f64().unwrap(),
            1019.7,
            j["std"]["zero_y_px"].as_f64().unwrap()
        ) < 4.0,
        "{j}"
    );
    let roll_arcsec = roll * acv_core::conventions::ARCSEC_PER_RAD;
    assert!(
        z(
            j["roll_arcsec"].as_f64().unwrap(),
            roll_arcsec,
            j["std"]["roll_arcsec"].as_f64().unwrap()
        ) < 4.0,
        "{j}"
    );
    // The hold-out residual is the reference's 0.2 arcsec (plus a little of the calibration's).
    let v = j["validation"]["rms_arcsec"].as_f64().unwrap();
    assert!(v > 0.15 && v < 0.3, "{v}");
    assert_eq!(j["validation"]["n"], 49);
    // The written system.toml is valid and carries the new channel.
    let (ok, cfg, err) = acv(&["config", out.to_str().unwrap()]);
    assert!(ok, "{err}");
    let cfg: Value = serde_json::from_str(&cfg).unwrap();
    assert_eq!(cfg["autocollimator"]["focal_px"], j["focal_px"]);
    // The channel parameters' full covariance (focal, zero x, zero y, coupling 00, 01, 10):
    // in the JSON and in the written [autocollimator.uncertainty], its diagonal the reported
    // standard uncertainties (the same first-order propagation). On this symmetric run (a
    // centred 7 x 7 grid) the correlations are small (0.004 at most).
    let sys = acvision::config::SystemConfig::load(&out).unwrap();
    let c = sys
        .autocollimator_uncertainty
        .unwrap()
        .channel_covariance()
        .unwrap()
        .expect("--out writes the covariance");
    assert_eq!(j["covariance"][0][0].as_f64().unwrap(), c[0][0]);
    assert_eq!(j["covariance_order"][3], "coupling_00");
    for (k, key) in ["focal_px", "zero_x_px", "zero_y_px"].iter().enumerate() {
        let s = j["std"][key].as_f64().unwrap();
        assert!(
            (c[k][k].sqrt() - s).abs() < 1e-6 * s,
            "{key}: {} vs {s}",
            c[k][k].sqrt()
        );
    }
    let max_corr = (0..6)
        .flat_map(|a| (0..a).map(move |b| (a, b)))
        .map(|(a, b)| (c[a][b] / (c[a][a] * c[b][b]).sqrt()).abs())
        .fold(0.0f64, f64::max);
    eprintln!("largest correlation of the channel's parameters: {max_corr:.3}");
    // Refusals name the cause.
    std::fs::write(
        dir.join("bad.csv"),
        "theta_ref_arcsec,psi_ref_arcsec,x_px,y_px\n0,0,1,1\n",
    )
    .unwrap();
    let (ok, _, err) = acv(&[
        "calibrate",
        "autocollimator",
        dir.join("bad.csv").to_str().unwrap(),
        "--config",
        "fixtures/measure/demo/system.toml",
    ]);
    assert!(!ok);
    assert!(
        err.contains("RunFile") && err.contains("no column u_ref_arcsec"),
        "{err}"
    );
    std::fs::write(dir.join("axis.csv"), "theta_ref_arcsec,psi_ref_arcsec,u_ref_arcsec,x_px,y_px\n0,0,0.2,1,1\n100,0,0.2,2,1\n200,0,0.2,3,1\n300,0,0.2,4,1\n").unwrap();
    let (ok, _, err) = acv(&[
        "calibrate",
        "autocollimator",
        dir.join("axis.csv").to_str().unwrap(),
        "--config",
        "fixtures/measure/demo/system.toml",
    ]);
    assert!(!ok);
    assert!(err.contains("Calibration"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}
