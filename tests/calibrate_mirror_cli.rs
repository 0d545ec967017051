//! `acv calibrate mirror` end to end. One real `acv measure --mode 6dof --json` object of the
//! bundled demo fixes the input format and the conventions (its attitude and its channel tilts
//! agree through `n_channel = Bᵀ R m`); seeded copies of it with a known normal and boresight,
//! close-range attitude noise and the tilts' noise are calibrated and the truth must be within
//! the reported uncertainty; `--out` writes a system.toml that `acv config` reads back; the
//! undetermined and the wrong-mode inputs are refused; a CMM result gives the normal.

mod common;

use std::path::{Path, PathBuf};

use acv_core::autocollimation::{normal_from_tilts, tilts_from_normal};
use acv_core::conventions::ARCSEC_PER_RAD;
use acv_core::math::{Mat3, Vec3};
use acv_core::rotation::exp_so3;
use common::acv;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde_json::{Value, json};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn fx(rel: &str) -> String {
    root().join(rel).display().to_string()
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("acv-mirror-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn mat3(v: &Value) -> Mat3 {
    Mat3::from_fn(|i, j| v[i][j].as_f64().unwrap())
}

/// The demo measured with `--mode 6dof`.
fn demo_6dof() -> Value {
    let (ok, out, err) = acv(&[
        "measure",
        "--config",
        &fx("fixtures/measure/demo/system.toml"),
        "--ac",
        &fx("fixtures/frames/spot-5m-full.png"),
        "--pg",
        &fx("fixtures/frames/board-5m-full.png"),
        "--mode",
        "6dof",
        "--json",
    ]);
    assert!(ok, "{err}");
    serde_json::from_str(&out).unwrap()
}

const A: f64 = ARCSEC_PER_RAD;

/// A copy of the real object for the attitude `r_true`, with a close-range attitude
/// uncertainty (4 / 5 / 1 arcsec, the demo's correlations kept) and 0.3 arcsec tilts.
fn synthetic(base: &Value, rng: &mut ChaCha8Rng, r_true: &Mat3, m: &Vec3, b: &Mat3) -> Value {
    let mut v = base.clone();
    let sd = [4.0, 5.0, 1.0];
    for (k, key) in ["rx_arcsec", "ry_arcsec", "rz_arcsec"].iter().enumerate() {
        v["std_a"][key] = json!(sd[k]);
    }
    let corr = |i: usize, j: usize| base["correlation_a"][i + 3][j + 3].as_f64().unwrap_or(0.0);
    let cov = Mat3::from_fn(|i, j| {
        if i == j {
            sd[i] * sd[i]
        } else {
            corr(i, j) * sd[i] * sd[j]
        }
    }) / (A * A);
    let l = cov.cholesky().unwrap().l();
    let g = Vec3::from_fn(|_, _| StandardNormal.sample(rng));
    let r = exp_so3(&(l * g)) * r_true;
    v["R"] = json!(
        (0..3)
            .map(|i| (0..3).map(|j| r[(i, j)]).collect::<Vec<_>>())
            .collect::<Vec<_>>()
    );
    let (th, ps) = tilts_from_normal(&(b.transpose() * (r_true * m)));
    let n1: f64 = StandardNormal.sample(rng);
    let n2: f64 = StandardNormal.sample(rng);
    v["theta_arcsec"] = json!(th * A + 0.3 * n1);
    v["psi_arcsec"] = json!(ps * A + 0.3 * n2);
    v["sigma_theta_arcsec"] = json!(0.3);
    v["sigma_psi_arcsec"] = json!(0.3);
    v
}

fn write(dir: &Path, name: &str, v: &Value) -> String {
    let p = dir.join(name);
    std::fs::write(&p, v.to_string()).unwrap();
    p.display().to_string()
}

#[test]
fn demo_object_agrees_with_the_model_and_a_synthetic_set_is_recovered() {
    let base = demo_6dof();
    // The real object: the configured normal (0, 0, -1), no boresight, predicts the measured
    // tilts within the attitude's uncertainty (42 / 29 arcsec at 5 m).
    let r = mat3(&base["R"]);
    let (th, ps) = tilts_from_normal(&(r * -Vec3::z()));
    let (mt, mp) = (
        base["theta_arcsec"].as_f64().unwrap(),
        base["psi_arcsec"].as_f64().unwrap(),
    );
    let (sy, sx) = (
        base["std_a"]["ry_arcsec"].as_f64().unwrap(),
        base["std_a"]["rx_arcsec"].as_f64().unwrap(),
    );
    assert!((th * A - mt).abs() < 4.0 * sy, "theta {} vs {mt}", th * A);
    assert!((ps * A - mp).abs() < 4.0 * sx, "psi {} vs {mp}", ps * A);

    // Truth: normal 150 / -90 arcsec off, boresight (50, -30, 200) arcsec.
    let m = normal_from_tilts(150.0 / A, -90.0 / A);
    let beta = Vec3::new(50.0, -30.0, 200.0) / A;
    let b = exp_so3(&beta);
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut views = Vec::new();
    for roll in [0.0f64, 90.0, 180.0, 270.0] {
        for _ in 0..4 {
            let tilt = Vec3::new(rng.random_range(-0.25..0.25), rng.random_range(-0.25..0.25), 0.0);
            let r_true = exp_so3(&(tilt * 1f64.to_radians())) * exp_so3(&(Vec3::z() * roll.to_radians()));
            views.push(synthetic(&base, &mut rng, &r_true, &m, &b));
        }
    }
    let dir = tmp("views");
    let file = write(&dir, "views.json", &Value::Array(views.clone()));
    let out = dir.join("calibrated.toml");
    let (ok, stdout, err) = acv(&[
        "calibrate",
        "mirror",
        &file,
        "--config",
        &fx("fixtures/measure/demo/system.toml"),
        "--out",
        &out.display().to_string(),
        "--json",
    ]);
    assert!(ok, "{err}");
    let v: Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(v["views"], 16);
    assert_eq!(v["verdict"], "ok");
    assert_eq!(v["dof"], 27);
    let n: Vec<f64> = v["mirror_normal"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    let (gt, gp) = tilts_from_normal(&Vec3::new(n[0], n[1], n[2]));
    let (tt, tp) = tilts_from_normal(&m);
    let ns = &v["mirror_normal_std_arcsec"];
    for (k, (g, t)) in [(gt, tt), (gp, tp)].iter().enumerate() {
        let z = (g - t) * A / ns[k].as_f64().unwrap();
        assert!(z.abs() < 4.0, "normal {k}: {z} sigma");
        assert!(ns[k].as_f64().unwrap() < 3.0);
    }
    for k in 0..3 {
        let g = v["boresight_rotation_vector_rad"][k].as_f64().unwrap();
        let s = v["boresight_std_arcsec"][k].as_f64().unwrap();
        let z = (g - beta[k]) * A / s;
        assert!(z.abs() < 4.0, "boresight {k}: {z} sigma ({s} arcsec)");
    }
    assert!(v["residual_rms_arcsec"].as_f64().unwrap() < 20.0);
    // The written system.toml reads back with the new values.
    let (ok, cfg, err) = acv(&["config", &out.display().to_string()]);
    assert!(ok, "{err}");
    let text = std::fs::read_to_string(&out).unwrap();
    assert!(text.contains("mirror_normal_sigma_arcsec"), "{text}");
    assert!(text.contains("boresight_rotation_vector_rad"), "{text}");
    assert!(cfg.contains("boresight"), "{cfg}");
    // The boresight's uncertainty is written as acv measure's key, the roll estimated here
    // replacing the characterisation's roll_arcsec (one rotation, stated once).
    let sys = acvision::config::SystemConfig::load(&out).unwrap();
    let au = sys.autocollimator_uncertainty.clone().unwrap();
    let sd = au.boresight_sigma_arcsec.expect("boresight_sigma_arcsec written");
    for k in 0..3 {
        assert_eq!(
            sd[k],
            v["boresight_std_arcsec"][k].as_f64().unwrap(),
            "boresight sigma {k}"
        );
    }
    assert!(sd[2] > 0.0 && au.roll_arcsec.is_none(), "{au:?}");

    // Text report.
    let (ok, text, err) = acv(&["calibrate", "mirror", &file]);
    assert!(ok, "{err}");
    println!("{text}");
    assert!(
        text.contains("mirror calibration from 16 views") && text.contains("consistency: ok"),
        "{text}"
    );

    // One attitude repeated: undetermined, named; with the boresight fixed it is accepted.
    let r0 = exp_so3(&Vec3::new(0.002, -0.001, 0.3));
    let same: Vec<Value> = (0..8).map(|_| synthetic(&base, &mut rng, &r0, &m, &b)).collect();
    let file = write(&dir, "same.json", &Value::Array(same));
    let (ok, _, err) = acv(&["calibrate", "mirror", &file, "--json"]);
    assert!(!ok);
    println!("{err}");
    assert!(err.contains("Undetermined") && err.contains("boresight"), "{err}");
    let (ok, stdout, err) = acv(&["calibrate", "mirror", &file, "--json", "--fix-boresight"]);
    assert!(ok, "{err}");
    let v: Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(v["boresight_fixed"], json!(["x", "y", "z"]));

    // A 4-DOF attitude already assumes the normal: refused.
    let mut wrong = views.clone();
    wrong[3]["mode"] = json!("4dof");
    let file = write(&dir, "wrong.json", &Value::Array(wrong));
    let (ok, _, err) = acv(&["calibrate", "mirror", &file]);
    assert!(!ok);
    assert!(
        err.contains("ViewsFile") && err.contains("views[3]") && err.contains("6dof"),
        "{err}"
    );

    // Tilts inconsistent with the attitudes (one view's tilt 60 arcsec off): refused, or kept
    // with the Birge ratio.
    let mut bad = views.clone();
    bad[5]["theta_arcsec"] = json!(bad[5]["theta_arcsec"].as_f64().unwrap() + 60.0);
    let file = write(&dir, "bad.json", &Value::Array(bad));
    let (ok, _, err) = acv(&["calibrate", "mirror", &file]);
    assert!(!ok);
    assert!(err.contains("Inconsistent"), "{err}");
    let (ok, stdout, err) = acv(&["calibrate", "mirror", &file, "--json", "--keep-inconsistent"]);
    assert!(ok, "{err}");
    let v: Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(v["verdict"], "inconsistent");
    assert!(v["u_scale"].as_f64().unwrap() > 1.0);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn cmm_result_gives_the_normal() {
    // The demo's 9 x 6 board of 30 mm squares, probed at 20 corners with U = 4 um, and 16
    // points with U = 2 um on a mirror whose normal is 60 / 40 arcsec off the board's.
    let m = normal_from_tilts(60.0 / A, 40.0 / A);
    let q = exp_so3(&Vec3::new(0.3, 0.2, -0.8));
    let s = Vec3::new(500.0, 250.0, 120.0);
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let mut noise = |sigma_mm: f64| {
        Vec3::from_fn(|_, _| {
            let g: f64 = StandardNormal.sample(&mut rng);
            sigma_mm * g
        })
    };
    let mut board = Vec::new();
    for (i, j) in (0..9)
        .flat_map(|i| (0..6).map(move |j| (i, j)))
        .step_by(3)
        .chain([(8, 5)])
    {
        let a = Vec3::new((i as f64 - 4.0) * 30.0, (j as f64 - 2.5) * 30.0, 0.0);
        let c = q * a + s + noise(0.002);
        board.push(json!({"i": i, "j": j, "xyz_mm": [c.x, c.y, c.z]}));
    }
    let e1 = m.cross(&Vec3::x()).normalize();
    let e2 = m.cross(&e1);
    let mut mirror = Vec::new();
    for a in 0..4 {
        for b in 0..4 {
            let p = Vec3::new(0.0, 0.0, 8.0) + e1 * (a as f64 * 12.0 - 18.0) + e2 * (b as f64 * 12.0 - 18.0);
            let c = q * p + s + noise(0.001);
            mirror.push(json!([c.x, c.y, c.z]));
        }
    }
    let input = json!({"cmm": {"mirror_points_mm": mirror, "mirror_u_k2_um": 2.0,
                               "board_points": board, "board_u_k2_um": 4.0}});
    let dir = tmp("cmm");
    let file = write(&dir, "cmm.json", &input);
    let cfg = fx("fixtures/measure/demo/system.toml");
    let (ok, stdout, err) = acv(&["calibrate", "mirror", &file, "--config", &cfg, "--json"]);
    assert!(ok, "{err}");
    let v: Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(v["source"], "cmm");
    assert!(v["boresight_rotation_vector_rad"].is_null());
    let n: Vec<f64> = v["mirror_normal"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    let (gt, gp) = tilts_from_normal(&Vec3::new(n[0], n[1], n[2]));
    let (tt, tp) = tilts_from_normal(&m);
    for (k, (g, t)) in [(gt, tt), (gp, tp)].iter().enumerate() {
        let sd = v["mirror_normal_std_arcsec"][k].as_f64().unwrap();
        let z = (g - t) * A / sd;
        assert!(z.abs() < 4.0, "normal {k}: {z} sigma of {sd} arcsec");
    }
    // Without --config the board's nominal corners are unknown.
    let (ok, _, err) = acv(&["calibrate", "mirror", &file]);
    assert!(!ok);
    assert!(err.contains("--config"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}
