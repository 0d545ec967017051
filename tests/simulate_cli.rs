//! End-to-end tests of `acv simulate`: the JSON keys of issue 4 with values that follow from
//! the inputs, figures, sweeps, determinism and the one-line typed errors.

use std::path::PathBuf;

use serde_json::Value;

mod common;
use common::acv;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn fixture() -> String {
    root().join("fixtures/sim/paper-5m.toml").to_str().unwrap().to_string()
}

fn temp(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("acv-sim-cli-{}-{name}", std::process::id()))
}

const DOF: [&str; 6] = ["tx_um", "ty_um", "tz_um", "rx_arcsec", "ry_arcsec", "rz_arcsec"];

/// 2000 trials of the paper's scenario: every key of the contract, and values that follow from
/// the inputs: the 4-DOF tilts are the autocollimator's (U = 15 arcsec; the Monte Carlo U has a
/// relative standard error of 1.6 % at N = 2000, the bound is 6σ), the 6-DOF frame-B Tx–Ry
/// and Ty–Rx correlations are −1 and +1.
#[test]
fn json_has_the_contract_keys_and_known_values() {
    let (ok, out, err) = acv(&["simulate", "--config", &fixture(), "--trials", "2000", "--json"]);
    assert!(ok, "{err}");
    let v: Value = serde_json::from_str(&out).expect("one JSON object");
    assert_eq!(v["trials"], 2000);
    assert_eq!(v["converged"], 2000);
    for f in ["a", "b"] {
        for s in ["6dof", "4dof", "soft"] {
            for part in ["U_k2", "mean", "u"] {
                for k in DOF {
                    assert!(v["frames"][f][s][part][k].is_number(), "frames.{f}.{s}.{part}.{k}");
                }
            }
            for k in DOF {
                assert!(v["gum"]["frames"][f][s]["validation"][k]["passed"].is_boolean());
                assert!(v["budget"]["gum"][f][s][k]["corners"].is_number());
            }
        }
        assert_eq!(v["correlation"][f]["6dof"].as_array().unwrap().len(), 6);
    }
    for s in ["4dof", "soft"] {
        for k in ["rx_arcsec", "ry_arcsec"] {
            let u = v["frames"]["a"][s]["U_k2"][k].as_f64().unwrap();
            assert!((u / 15.0 - 1.0).abs() < 0.1, "{s} {k}: {u}");
        }
    }
    let c = &v["correlation"]["b"]["6dof"];
    assert!((c[0][4].as_f64().unwrap() + 1.0).abs() < 1e-3);
    assert!((c[1][3].as_f64().unwrap() - 1.0).abs() < 1e-3);
    // Same seed, same output; another seed, other numbers.
    let (_, again, _) = acv(&["simulate", "--config", &fixture(), "--trials", "2000", "--json"]);
    assert_eq!(again, out);
    let (_, other, _) = acv(&[
        "simulate",
        "--config",
        &fixture(),
        "--trials",
        "2000",
        "--json",
        "--seed",
        "2",
    ]);
    assert_ne!(other, out);
}

#[test]
fn table_plots_and_sweep() {
    let dir = temp("plots");
    let _ = std::fs::remove_dir_all(&dir);
    let (ok, out, err) = acv(&[
        "simulate",
        "--config",
        &fixture(),
        "--trials",
        "500",
        "--plots",
        dir.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    assert!(
        out.contains("frame A") && out.contains("6dof") && out.contains("6/4"),
        "{out}"
    );
    for name in ["u_k2", "correlation_6dof", "hist_6dof_a", "hist_4dof_b", "hist_soft_a"] {
        let png = std::fs::read(dir.join(format!("{name}.png"))).unwrap();
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n", "{name}.png");
        let svg = std::fs::read_to_string(dir.join(format!("{name}.svg"))).unwrap();
        assert!(svg.contains("<svg") && svg.contains("Tx"), "{name}.svg");
    }
    let (ok, out, err) = acv(&[
        "simulate",
        "--config",
        &fixture(),
        "--sweep",
        "ac",
        "--trials",
        "300",
        "--json",
        "--plots",
        dir.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    let v: Value = serde_json::from_str(&out).unwrap();
    let pts = v["sweep"]["points"].as_array().unwrap();
    assert_eq!(pts.len(), 9);
    // The 6-DOF fit does not use the autocollimator: its tilt U is the same at every value, so
    // the ratio in rx falls in proportion to the autocollimator's U.
    let r = |i: usize| pts[i]["ratio_6dof_over_4dof"]["a"]["rx_arcsec"].as_f64().unwrap();
    let ac = |i: usize| pts[i]["value"].as_f64().unwrap();
    assert!((r(0) * ac(0) / (r(8) * ac(8)) - 1.0).abs() < 0.1, "{} {}", r(0), r(8));
    assert!(dir.join("sweep_ac.png").exists());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn errors_are_one_line_and_typed() {
    let base = std::fs::read_to_string(fixture()).unwrap();
    let bad = temp("bad.toml");
    for (from, to, want) in [
        (
            "corner_sigma_px = 0.05",
            "corner_sigma = 0.05",
            "acv: simulate: Config: line",
        ),
        (
            "corner_sigma_px = 0.05",
            "corner_sigma_px = -1",
            "acv: simulate: Invalid: uncertainty.corner_sigma_px",
        ),
        (
            "corner_sigma_px = 0.05",
            "corner_sigma_px = nan",
            "must be a finite number",
        ),
        (
            "t_mm = [0.0, 0.0, 5000.0]",
            "t_mm = [0.0, 0.0, -5000.0]",
            "behind the camera",
        ),
    ] {
        std::fs::write(&bad, base.replacen(from, to, 1)).unwrap();
        let (ok, out, err) = acv(&["simulate", "--config", bad.to_str().unwrap(), "--trials", "10"]);
        assert!(!ok && out.is_empty(), "{to}");
        assert!(err.contains(want), "{to}: {err}");
        assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    }
    let _ = std::fs::remove_file(&bad);
    let (ok, _, err) = acv(&["simulate", "--config", "/nonexistent.toml"]);
    assert!(!ok && err.starts_with("acv: simulate: Io: cannot read"), "{err}");
    let (ok, _, err) = acv(&["simulate", "--config", &fixture(), "--level", "pixel"]);
    assert!(!ok && err.lines().count() == 1, "{err}");
}

/// The autocollimator's calibration errors as inputs (fixtures/sim/paper-5m-autocollimator.toml):
/// the budget gains the `autocollimator_calibration` group, and its GUM contribution to the
/// 4-DOF tilts is what the channel geometry predicts (acv-sim/tests/mc_ac.rs derives it): zero
/// `σ_d/(2f)`, scale `σ_ε |n_y|` (rx) / `σ_ε |n_x|` (ry), coupling and roll `σ |n_x|` (rx) /
/// `σ |n_y|` (ry), in quadrature, with `n = R (0, 0, −1)` the true normal.
#[test]
fn autocollimator_calibration_in_the_budget() {
    let cfg = root().join("fixtures/sim/paper-5m-autocollimator.toml");
    let (ok, out, err) = acv(&[
        "simulate",
        "--config",
        cfg.to_str().unwrap(),
        "--trials",
        "2000",
        "--json",
    ]);
    assert!(ok, "{err}");
    let v: Value = serde_json::from_str(&out).unwrap();
    let arc = 180.0 * 3600.0 / std::f64::consts::PI;
    let (a, b, g) = (180.0 / arc, -120.0 / arc, 7200.0 / arc);
    // n = -R e_z, R = Rz(g) Ry(b) Rx(a).
    let (x, y) = (a.cos() * b.sin(), -a.sin());
    let (nx, ny) = ((x * g.cos() - y * g.sin()).abs(), (x * g.sin() + y * g.cos()).abs());
    let zero: f64 = 0.2 / (2.0 * 14492.75);
    let (eps, c, roll): (f64, f64, f64) = (0.001, 0.001, 60.0 / arc);
    let want_rx = (zero.powi(2) + (eps * ny).powi(2) + (c * nx).powi(2) + (roll * nx).powi(2)).sqrt() * arc;
    let want_ry = (zero.powi(2) + (eps * nx).powi(2) + (c * ny).powi(2) + (roll * ny).powi(2)).sqrt() * arc;
    for s in ["4dof", "soft"] {
        for (k, want) in [("rx_arcsec", want_rx), ("ry_arcsec", want_ry)] {
            let got = v["budget"]["gum"]["a"][s][k]["autocollimator_calibration"]
                .as_f64()
                .unwrap();
            assert!((got / want - 1.0).abs() < 0.01, "{s} {k}: {got} want {want}");
            assert!(v["budget"]["mc"]["a"][s][k]["autocollimator_calibration"].is_number());
        }
    }
    assert_eq!(
        v["budget"]["gum"]["a"]["6dof"]["rx_arcsec"]["autocollimator_calibration"],
        0.0
    );
}

/// The image level end to end through the CLI on the small scene: board and spot frames
/// rendered and measured in every trial, all converged, the JSON says so.
#[test]
fn image_level_small_scene() {
    let cfg = root().join("fixtures/sim/small-image.toml");
    let (ok, out, err) = acv(&["simulate", "--config", cfg.to_str().unwrap(), "--trials", "6", "--json"]);
    assert!(ok, "{err}");
    let v: Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["level"], "image");
    assert_eq!((v["trials"].as_u64(), v["converged"].as_u64()), (Some(6), Some(6)));
    // The GUM result at the image level: the stated 3 arcsec with the first spot frame's
    // statistical part (about 2.5 arcsec at f = 1200 px), so between 3 and 5 arcsec.
    let u = v["gum"]["frames"]["a"]["4dof"]["u"]["rx_arcsec"].as_f64().unwrap();
    assert!(u > 3.2 && u < 5.0, "GUM 4-DOF rx u {u}");
}

/// One configuration: the system.toml form of the paper's study (the instrument's sections plus
/// `[simulate]`) and the sim TOML import give the identical JSON, and the text table too; what
/// the instrument's sections state may not be repeated under `[simulate]`.
#[test]
fn system_toml_and_the_sim_toml_import_give_the_identical_study() {
    let sys = root().join("fixtures/sim/paper-5m.system.toml");
    let sys = sys.to_str().unwrap();
    let sim = fixture();
    for extra in [&["--json"][..], &[]] {
        let mut a = vec!["simulate", "--config", &sim, "--trials", "2000"];
        a.extend_from_slice(extra);
        let mut b = vec!["simulate", "--config", sys, "--trials", "2000"];
        b.extend_from_slice(extra);
        let (ok_a, out_a, err_a) = acv(&a);
        let (ok_b, out_b, err_b) = acv(&b);
        assert!(ok_a && ok_b, "{err_a}{err_b}");
        assert_eq!(out_a, out_b);
    }
    let text = std::fs::read_to_string(sys).unwrap();
    let bad = temp("repeated.system.toml");
    for (from, to, needle) in [
        (
            "[simulate.mc]",
            "[simulate.uncertainty]\ncorner_sigma_px = 0.05\n\n[simulate.mc]",
            "noise.sigma_px",
        ),
        (
            "[simulate.mc]",
            "[simulate.spot]\nfocal_px = 1.0\n\n[simulate.mc]",
            "autocollimator.focal_px",
        ),
        (
            "[simulate.mc]",
            "[simulate.typo]\nx = 1\n\n[simulate.mc]",
            "unknown field",
        ),
        ("seed = 1\nn_dig = 2", "n_dig = 9", "mc.n_dig"),
        ("sigma_px = 0.05 ", "sigma_px = \"estimate\" ", "estimate"),
    ] {
        assert!(text.contains(from), "{from}");
        std::fs::write(&bad, text.replacen(from, to, 1)).unwrap();
        let (ok, _, err) = acv(&["simulate", "--config", bad.to_str().unwrap(), "--trials", "2000"]);
        assert!(
            !ok && err.contains(needle) && err.trim_end().lines().count() == 1,
            "{needle}: {err}"
        );
    }
    // A system.toml without [simulate] says what is missing.
    let plain = text.split("[simulate.pose]").next().unwrap();
    std::fs::write(&bad, plain).unwrap();
    let (ok, _, err) = acv(&["simulate", "--config", bad.to_str().unwrap()]);
    assert!(!ok && err.contains("[simulate]"), "{err}");
    let _ = std::fs::remove_file(&bad);
}
