//! `acv render` with the defocus and Airy PSFs: the scene keys are accepted, recorded verbatim in
//! the truth JSON, an unknown key inside them is refused, and the rendered frame equals acv-sim's
//! own render of the same scene, pixel for pixel; `acv spot` with `"model": "airy"` fits it.

use std::process::Command;

use serde_json::{Value, json};

fn acv(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_acv")).args(args).output().unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn dir() -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("acv-render-psf-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn small_board(blur: Value) -> Value {
    let mut s = acv_sim::BoardScene::new(
        acv_sim::CameraSpec::pinhole(96, 72, 900.0),
        acv_sim::PoseSpec {
            rotation_vector_rad: [0.2, -0.3, 0.1],
            translation_mm: [0.0, 0.0, 400.0],
        },
        acv_sim::Board::new(3, 2, 10.0),
    );
    s.sensor = acv_sim::Sensor::typical(12);
    let mut v = json!({ "board": serde_json::to_value(&s).unwrap() });
    v["board"]["blur"] = blur;
    v
}

#[test]
fn defocus_scene_renders_and_is_recorded() {
    let d = dir();
    let scene = small_board(json!({"kind": "defocus", "radius_px": 1.5, "sigma_px": 0.4}));
    let sp = d.join("defocus.scene.json");
    std::fs::write(&sp, scene.to_string()).unwrap();
    let (out, tp) = (d.join("defocus.pgm"), d.join("defocus.truth.json"));
    let (ok, stdout, stderr) = acv(&[
        "render",
        sp.to_str().unwrap(),
        out.to_str().unwrap(),
        "--truth",
        tp.to_str().unwrap(),
    ]);
    assert!(ok, "{stderr}");
    assert!(stdout.contains("\"kind\":\"board\""), "{stdout}");
    let truth: Value = serde_json::from_str(&std::fs::read_to_string(&tp).unwrap()).unwrap();
    assert_eq!(
        truth["scene"]["blur"],
        json!({"kind": "defocus", "radius_px": 1.5, "sigma_px": 0.4, "supersampling": 8})
    );
    // The file equals acv-sim's render of the same scene.
    let parsed: acv_sim::BoardScene = serde_json::from_value(scene["board"].clone()).unwrap();
    let want = acv_sim::render_board(&parsed).unwrap();
    let got = acv_frames::read_pgm(&out).unwrap();
    assert_eq!(got.data, want.data);
    // An unknown key inside the PSF is refused.
    let bad = small_board(json!({"kind": "defocus", "radius_px": 1.5, "radius_mm": 2.0}));
    std::fs::write(&sp, bad.to_string()).unwrap();
    let (ok, _, stderr) = acv(&["render", sp.to_str().unwrap(), out.to_str().unwrap()]);
    assert!(!ok && stderr.contains("UnknownKey"), "{stderr}");
    // Out of range: a typed error.
    let bad = small_board(json!({"kind": "defocus", "radius_px": -1.0}));
    std::fs::write(&sp, bad.to_string()).unwrap();
    let (ok, _, stderr) = acv(&["render", sp.to_str().unwrap(), out.to_str().unwrap()]);
    assert!(!ok && stderr.contains("InvalidScene"), "{stderr}");
}

#[test]
fn airy_spot_renders_and_the_airy_model_fits_it() {
    let d = dir();
    let mut s = acv_sim::SpotScene::instrument([0.0004, -0.0003, -1.0]);
    s.camera.width = 160;
    s.camera.height = 120;
    s.camera.intrinsics.cx = 79.5;
    s.camera.intrinsics.cy = 59.5;
    s.autocollimator.zero_px = [79.5, 59.5];
    s.spot = acv_sim::SpotShape::airy_from_optics(0.633, 8.0, 3.45, 24.0);
    s.spot_e = 20_000.0;
    let sp = d.join("airy.scene.json");
    std::fs::write(&sp, json!({ "spot": serde_json::to_value(&s).unwrap() }).to_string()).unwrap();
    let (out, tp) = (d.join("airy.png"), d.join("airy.truth.json"));
    let (ok, _, stderr) = acv(&[
        "render",
        sp.to_str().unwrap(),
        out.to_str().unwrap(),
        "--truth",
        tp.to_str().unwrap(),
    ]);
    assert!(ok, "{stderr}");
    let truth: Value = serde_json::from_str(&std::fs::read_to_string(&tp).unwrap()).unwrap();
    assert_eq!(truth["scene"]["spot"]["kind"], "airy");
    assert_eq!(truth["scene"]["spot"]["sigma_px"], 0.0);
    let c = acv_sim::spot_centre(&s).unwrap().unwrap();
    let cfg = d.join("airy.config.json");
    std::fs::write(
        &cfg,
        json!({"focal_px": s.autocollimator.focal_px, "zero_px": s.autocollimator.zero_px,
               "gain_dn_per_e": s.sensor.gain_dn_per_e, "model": "airy"})
        .to_string(),
    )
    .unwrap();
    let (ok, stdout, stderr) = acv(&["spot", out.to_str().unwrap(), "--config", cfg.to_str().unwrap()]);
    assert!(ok, "{stderr}");
    let r: Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(r["model"], "airy");
    let (x, y, sig) = (
        r["x_px"].as_f64().unwrap(),
        r["y_px"].as_f64().unwrap(),
        r["sigma_px"].as_f64().unwrap(),
    );
    // Within 5 reported standard uncertainties of the truth; r₀ within 5 %.
    assert!(
        (x - c[0]).abs() < 5.0 * sig && (y - c[1]).abs() < 5.0 * sig,
        "{x} {y} vs {c:?} ({sig})"
    );
    let r0 = acv_sim::scene::airy_first_zero_px(0.633, 8.0, 3.45);
    assert!(
        (r["width_px"].as_f64().unwrap() / r0 - 1.0).abs() < 0.05,
        "{}",
        r["width_px"]
    );
    // An unknown model name is a config error.
    std::fs::write(
        &cfg,
        json!({"focal_px": 1000.0, "zero_px": [0, 0], "model": "moffat"}).to_string(),
    )
    .unwrap();
    let (ok, _, stderr) = acv(&["spot", out.to_str().unwrap(), "--config", cfg.to_str().unwrap()]);
    assert!(!ok && stderr.contains("Config"), "{stderr}");
}
