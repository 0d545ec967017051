//! `acv simulate --config system.toml` with the instrument's calibration uncertainties
//! (`[camera.uncertainty]`, `[autocollimator.uncertainty]`, `[artefact.uncertainty]`): the twin's
//! calibration-error inputs come from them, and the Monte Carlo standard uncertainty per DOF
//! grows as a hand GUM estimate says; the same quantity stated twice is refused.

use std::path::PathBuf;

use serde_json::Value;

mod common;
use common::acv;

fn base() -> String {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("fixtures/sim/paper-5m.system.toml");
    std::fs::read_to_string(p).unwrap()
}

fn write(name: &str, text: &str) -> String {
    let p = std::env::temp_dir().join(format!("acv-sim-cal-{}-{name}", std::process::id()));
    std::fs::write(&p, text).unwrap();
    p.display().to_string()
}

fn study(path: &str) -> Value {
    let (ok, out, err) = acv(&["simulate", "--config", path, "--trials", "2000", "--json"]);
    assert!(ok, "{err}");
    serde_json::from_str(&out).unwrap()
}

fn u(v: &Value, frame: &str, solver: &str, dof: &str) -> f64 {
    v["frames"][frame][solver]["u"][dof].as_f64().unwrap()
}

/// At N = 2000 trials the Monte Carlo standard deviation has a relative standard error of
/// 1/sqrt(2N) = 1.6 %; the bound is 4 of those.
const TOL: f64 = 0.064;

#[test]
fn camera_covariance_drives_the_depth() {
    // fx and fy known to 0.05 % (7.246 px of 14492.75), fully correlated (one focal length),
    // as a 9 x 9 covariance (singular: the other parameters exact). The dominant term of the
    // depth: u(Tz) = Tz u(f)/f = 5000 mm x 0.0005 = 2500 um (the corner noise's 110 um adds
    // 0.1 % in quadrature).
    let s2 = (14492.75f64 * 0.0005).powi(2);
    let mut rows = Vec::new();
    for i in 0..9 {
        let row: Vec<String> = (0..9)
            .map(|j| {
                if i < 2 && j < 2 {
                    format!("{s2:e}")
                } else {
                    "0.0".into()
                }
            })
            .collect();
        rows.push(format!("  [{}],", row.join(", ")));
    }
    let text = format!(
        "{}\n[camera.uncertainty]\ncovariance = [\n{}\n]\n",
        base(),
        rows.join("\n")
    );
    let v = study(&write("camera.toml", &text));
    for solver in ["6dof", "4dof"] {
        let tz = u(&v, "a", solver, "tz_um");
        println!("{solver}: u(Tz) = {tz:.1} um");
        assert!(
            (tz / 2500.0 - 1.0).abs() < TOL,
            "{solver}: u(Tz) = {tz} um, hand GUM 2500 um"
        );
        // The GUM of the same study agrees with it (first-order model, linear here).
        let g = v["gum"]["frames"]["a"][solver]["u"]["tz_um"]
            .as_f64()
            .unwrap_or(f64::NAN);
        assert!((g / 2500.0 - 1.0).abs() < 0.01, "{solver}: GUM u(Tz) = {g}");
    }
    // Without the section the depth is the corner noise's only (docs/simulate.md: 110 um).
    let v0 = study(&write("plain.toml", &base()));
    let tz0 = u(&v0, "a", "4dof", "tz_um");
    println!("without [camera.uncertainty]: u(Tz) = {tz0:.1} um");
    assert!(tz0 > 80.0 && tz0 < 140.0, "{tz0}");

    // Stated twice: refused, naming the instrument's section.
    let twice = text.replace(
        "[simulate.mc]",
        "[simulate.uncertainty]\nfocal_rel_sigma = 0.0005\n\n[simulate.mc]",
    );
    let (ok, _, err) = acv(&["simulate", "--config", &write("twice.toml", &twice), "--trials", "200"]);
    assert!(!ok);
    assert!(
        err.contains("camera.uncertainty") && err.contains("focal_rel_sigma"),
        "{err}"
    );
}

#[test]
fn autocollimator_and_mirror_uncertainty_drive_the_tilts() {
    // The channel's zero known to (2, 1) px (per coordinate: tilt errors of 2 / (2 f) =
    // 14.23 arcsec about the camera's y, ry, and 1 / (2 f) = 7.12 arcsec about x, rx) and the
    // mirror normal to 20 arcsec per tilt, over the stated 7.5 arcsec: the 4-DOF tilts'
    // u = sqrt(7.5^2 + 14.23^2 + 20^2) = 25.66 arcsec (ry), sqrt(7.5^2 + 7.12^2 + 20^2) =
    // 22.52 arcsec (rx).
    let text = base()
        .replace(
            "sigma_arcsec = 7.5       # per tilt, standard: the paper's U(k = 2) = 15 arcsec",
            "sigma_arcsec = 7.5\n\n[autocollimator.uncertainty]\nzero_px = [2.0, 1.0]",
        )
        .replace(
            "mirror_normal = [0.0, 0.0, -1.0]   # mirror normal = board normal, facing the camera",
            "mirror_normal = [0.0, 0.0, -1.0]\n\n[artefact.uncertainty]\nmirror_normal_sigma_arcsec = 20.0",
        );
    assert!(text.contains("[autocollimator.uncertainty]") && text.contains("[artefact.uncertainty]"));
    let v = study(&write("tilts.toml", &text));
    for (dof, zero_px) in [("rx_arcsec", 1.0), ("ry_arcsec", 2.0)] {
        let zero = zero_px / (2.0 * 14492.75) * 206264.806;
        let want = (7.5f64.powi(2) + zero * zero + 20.0f64.powi(2)).sqrt();
        let got = u(&v, "a", "4dof", dof);
        println!("4dof {dof}: {got:.3} arcsec (hand GUM {want:.3})");
        assert!(
            (got / want - 1.0).abs() < TOL,
            "4dof {dof}: {got} arcsec, hand GUM {want}"
        );
    }
    // The 6-DOF solution does not use the channel or the normal.
    let v0 = study(&write("plain2.toml", &base()));
    for dof in ["rx_arcsec", "ry_arcsec"] {
        let (a, b) = (u(&v, "a", "6dof", dof), u(&v0, "a", "6dof", dof));
        assert!((a / b - 1.0).abs() < 1e-9, "6dof {dof}: {a} vs {b}");
    }
    // The board's scale known to 1e-4: every believed point scaled about the board's origin,
    // so the distance with it: u(Tz) = sqrt(u0^2 + (5000 mm x 1e-4)^2) in frame A, u0 the
    // study's without it (the tilts unchanged).
    let scale = text.replace(
        "mirror_normal_sigma_arcsec = 20.0",
        "mirror_normal_sigma_arcsec = 20.0\nsquare_scale_rel_sigma = 1e-4",
    );
    let vs = study(&write("scale.toml", &scale));
    for solver in ["6dof", "4dof"] {
        let u0 = u(&v, "a", solver, "tz_um");
        let want = (u0 * u0 + 500.0f64.powi(2)).sqrt();
        let got = u(&vs, "a", solver, "tz_um");
        println!("{solver}: u(Tz) with the scale {got:.1} um (hand GUM {want:.1})");
        assert!((got / want - 1.0).abs() < TOL, "{solver}: u(Tz) {got}, hand GUM {want}");
        let g = vs["gum"]["frames"]["a"][solver]["u"]["tz_um"].as_f64().unwrap();
        assert!((g / want - 1.0).abs() < 0.01, "{solver}: GUM u(Tz) = {g}");
    }
    // Stated twice: refused.
    let twice = scale.replace(
        "[simulate.mc]",
        "[simulate.uncertainty]\nsquare_scale_rel_sigma = 1e-4\n\n[simulate.mc]",
    );
    let (ok, _, err) = acv(&["simulate", "--config", &write("scale2.toml", &twice), "--trials", "200"]);
    assert!(!ok);
    assert!(err.contains("square_scale_rel_sigma"), "{err}");
}
