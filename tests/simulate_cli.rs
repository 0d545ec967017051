//! End-to-end tests of `acv simulate`: the JSON keys of issue 4 with values that follow from
//! the inputs, figures, sweeps, determinism and the one-line typed errors.

use std::path::PathBuf;
use std::process::Command;

use serde_json::Value;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn acv(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_acv"))
        .args(args)
        .output()
        .expect("run acv");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into(),
        String::from_utf8_lossy(&out.stderr).into(),
    )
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
