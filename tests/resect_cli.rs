//! End-to-end tests of `acv resect`: the fixture cases against their truth, the contract's keys,
//! and the typed errors on bad input.

use std::path::{Path, PathBuf};

use serde_json::Value;

mod common;
use common::acv;

#[path = "../tools/gen/gen_resect_cases.rs"]
mod generator;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn resect_file(p: &Path) -> Value {
    let (ok, out, err) = acv(&["resect", p.to_str().unwrap()]);
    assert!(ok, "acv resect {} failed: {err}", p.display());
    serde_json::from_str(&out).expect("stdout is one JSON object")
}

/// The committed fixtures are exactly what the seeded generator writes.
#[test]
fn fixtures_match_their_generator() {
    for (name, case, truth) in generator::cases() {
        let dir = root().join("fixtures/resect");
        let c = std::fs::read_to_string(dir.join(format!("{name}.json"))).unwrap();
        let t = std::fs::read_to_string(dir.join(format!("{name}.truth.json"))).unwrap();
        assert_eq!(
            c,
            serde_json::to_string_pretty(&case).unwrap() + "\n",
            "{name}.json drifted"
        );
        assert_eq!(
            t,
            serde_json::to_string_pretty(&truth).unwrap() + "\n",
            "{name}.truth.json drifted"
        );
    }
}

fn rot_err_arcsec(r: &Value, truth: &Value) -> [f64; 3] {
    // δ = log(R_est R_trueᵀ) about the camera axes (frame A), in arcsec.
    let m = |v: &Value| acv_core::math::Mat3::from_fn(|i, j| v[i][j].as_f64().unwrap());
    let d = acv_core::rotation::log_so3(&(m(r) * m(truth).transpose()));
    [d.x * 206264.806, d.y * 206264.806, d.z * 206264.806]
}

/// Every fixture: the estimate lies within 4 reported standard uncertainties of the truth for
/// each DOF in frame A (a 4σ miss happens with probability 6e-5 per DOF for a correct estimator
/// and correct uncertainty), and the output has every key of the contract.
#[test]
fn fixtures_recover_truth_within_reported_uncertainty() {
    let dir = root().join("fixtures/resect");
    for (name, _, _) in generator::cases() {
        let out = resect_file(&dir.join(format!("{name}.json")));
        let truth: Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join(format!("{name}.truth.json"))).unwrap()).unwrap();
        for key in [
            "R",
            "t_mm",
            "rms_px",
            "iterations",
            "ambiguity_ratio",
            "std_a",
            "std_b",
            "correlation_a",
            "correlation_b",
        ] {
            assert!(out.get(key).is_some(), "{name}: key {key} missing");
        }
        let sa = &out["std_a"];
        for (k, axis) in ["tx_um", "ty_um", "tz_um"].iter().enumerate() {
            let err_um = (out["t_mm"][k].as_f64().unwrap() - truth["t_mm"][k].as_f64().unwrap()) * 1000.0;
            let s = sa[axis].as_f64().unwrap();
            assert!(
                err_um.abs() < 4.0 * s,
                "{name}: {axis} error {err_um:.3} um vs std {s:.3} um"
            );
        }
        let re = rot_err_arcsec(&out["R"], &truth["R"]);
        for (k, axis) in ["rx_arcsec", "ry_arcsec", "rz_arcsec"].iter().enumerate() {
            let s = sa[axis].as_f64().unwrap();
            assert!(re[k].abs() < 4.0 * s, "{name}: {axis} error {:.3} vs std {s:.3}", re[k]);
        }
        let ca = out["correlation_a"].as_array().unwrap();
        assert_eq!(ca.len(), 6);
        for i in 0..6 {
            assert_eq!(ca[i].as_array().unwrap().len(), 6);
            assert!((ca[i][i].as_f64().unwrap() - 1.0).abs() < 1e-12);
        }
    }
}

/// The paper's claim at the level of one case: with the tilt from the autocollimator, the
/// lateral camera-centre uncertainty (frame B) drops by more than an order of magnitude.
#[test]
fn constraint_shrinks_frame_b_lateral_uncertainty() {
    let dir = root().join("fixtures/resect");
    let six = resect_file(&dir.join("paper-5m-6dof.json"));
    let four = resect_file(&dir.join("paper-5m-4dof.json"));
    for axis in ["tx_um", "ty_um"] {
        let a = six["std_b"][axis].as_f64().unwrap();
        let b = four["std_b"][axis].as_f64().unwrap();
        assert!(a / b > 10.0, "{axis}: 6-DOF {a} um vs 4-DOF {b} um");
    }
    // And the 6-DOF Tx–Ry correlation in frame B is almost perfect.
    let r = six["correlation_b"][0][4].as_f64().unwrap();
    assert!(r.abs() > 0.99, "Tx-Ry correlation {r}");
}

fn write_case(name: &str, text: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("acv-resect-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

fn expect_error(name: &str, case: &Value, needle: &str) {
    let p = write_case(name, &case.to_string());
    let (ok, out, err) = acv(&["resect", p.to_str().unwrap()]);
    assert!(!ok, "{name}: expected failure, got {out}");
    assert!(out.is_empty(), "{name}: nothing on stdout on error");
    assert_eq!(
        err.trim_end().lines().count(),
        1,
        "{name}: one-line message, got {err:?}"
    );
    assert!(err.contains(needle), "{name}: message {err:?} lacks {needle:?}");
}

#[test]
fn bad_input_gives_one_line_typed_errors() {
    let base: Value =
        serde_json::from_str(&std::fs::read_to_string(root().join("fixtures/resect/paper-5m-4dof.json")).unwrap())
            .unwrap();

    let p = write_case("garbage.json", "{ not json");
    let (ok, _, err) = acv(&["resect", p.to_str().unwrap()]);
    assert!(!ok && err.contains("invalid case file"), "{err}");

    let (ok, _, err) = acv(&["resect", "/nonexistent/case.json"]);
    assert!(!ok && err.contains("cannot read"), "{err}");

    let mut c = base.clone();
    c["pixels"].as_array_mut().unwrap().pop();
    expect_error("mismatch.json", &c, "points but");

    let mut c = base.clone();
    c["points_mm"] = serde_json::json!([[0, 0, 0], [1, 0, 0]]);
    c["pixels"] = serde_json::json!([[0, 0], [1, 0]]);
    expect_error("few.json", &c, "too few points");

    let mut c = base.clone();
    c["constraint"]["mirror_normal_camera"] = serde_json::json!([0.0, 0.0, 1.0]);
    expect_error("away.json", &c, "faces away");

    let mut c = base.clone();
    c["sigma_px"] = serde_json::json!(-1.0);
    expect_error("sigma.json", &c, "sigma");

    let mut c = base.clone();
    c["camera"]["fx"] = serde_json::json!(0.0);
    expect_error("focal.json", &c, "focal");

    let mut c = base.clone();
    c["constraint"] = Value::Null;
    let n = c["points_mm"].as_array().unwrap().len();
    c["points_mm"] = Value::Array(
        (0..n)
            .map(|i| serde_json::json!([i as f64, 2.0 * i as f64, 0.0]))
            .collect(),
    );
    expect_error("collinear.json", &c, "collinear");

    let mut c = base.clone();
    c["constraint"] = Value::Null;
    c["points_mm"] = Value::Array((0..n).map(|_| serde_json::json!([1.0, 2.0, 3.0])).collect());
    expect_error("coincident.json", &c, "coincide");

    // Pixels that no pose explains: shuffle them.
    let mut c = base.clone();
    c["constraint"] = Value::Null;
    let px = c["pixels"].as_array_mut().unwrap();
    px.reverse();
    px.swap(3, 40);
    expect_error("shuffled.json", &c, "bad fit");

    let mut c = base.clone();
    c["typo_key"] = serde_json::json!(1);
    expect_error("typo.json", &c, "unknown field");
}

/// Issue 11: the true pixel noise 10x the declared `sigma_px` (every fit used to be accepted with
/// chi2/dof ~100 and k = 2 coverage 11-26 %). Each fixture re-noised at 10x: refused with the
/// fit test named; with --keep-inconsistent reported with U scaled by the Birge ratio (the
/// excess is random noise, so that scaling is honest), which is ~10 and brings the error back
/// within the scaled U. The fixtures themselves pass.
#[test]
fn ten_times_the_declared_noise_is_caught() {
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};
    let dir = root().join("fixtures/resect");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0xAC11_0004);
    for (name, _, _) in generator::cases() {
        let out = resect_file(&dir.join(format!("{name}.json")));
        assert_eq!(out["consistency"]["verdict"], "ok", "{name}");
        assert_eq!(out["screening"]["rejected"], 0, "{name}");
        let mut case: Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join(format!("{name}.json"))).unwrap()).unwrap();
        let sigma = case["sigma_px"].as_f64().unwrap();
        let g = Normal::new(0.0, 9.95 * sigma).unwrap();
        for p in case["pixels"].as_array_mut().unwrap() {
            for x in p.as_array_mut().unwrap() {
                *x = Value::from(x.as_f64().unwrap() + g.sample(&mut rng));
            }
        }
        expect_error(&format!("{name}-10x.json"), &case, "Inconsistent: fit: chi2");
        let p = write_case(&format!("{name}-10x-keep.json"), &case.to_string());
        let (ok, out, err) = acv(&["resect", p.to_str().unwrap(), "--keep-inconsistent"]);
        assert!(ok, "{name}: {err}");
        let v: Value = serde_json::from_str(&out).unwrap();
        let c = &v["consistency"];
        assert_eq!(c["verdict"], "inconsistent");
        assert_eq!(c["tests"]["fit"]["pass"], false);
        let b = c["u_scale"].as_f64().unwrap();
        assert!((5.0..20.0).contains(&b), "{name}: Birge ratio {b}");
        // Nothing rejected: the excess is the whole board's, not a corner's.
        assert_eq!(v["screening"]["rejected"], 0, "{name}");
        assert_eq!(v["screening"]["screened"], false, "{name}");
    }
}

/// Issue 11 item 2 through the command: the 6-DOF fixture (the paper's board at 5 m) re-noised
/// at 5 px with `sigma_px = 5` (consistent, but weak geometry: the tilt then rests on the
/// foreshortening and the planar ambiguity's two minima are nearly equal). The result says
/// `"linearisation": "invalid"`, carries the other solution and the first-order std it
/// replaced, its U covers the truth in every DOF, and `--refuse-nonlinear` refuses it with a
/// typed one-line error. The fixtures themselves stay `"valid"` (their U unchanged).
#[test]
fn weak_geometry_is_flagged_with_a_covering_u() {
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};
    let dir = root().join("fixtures/resect");
    for (name, _, _) in generator::cases() {
        let out = resect_file(&dir.join(format!("{name}.json")));
        assert_eq!(out["linearisation"], "valid", "{name}");
        assert_eq!(
            out["linearisation_test"]["reasons"].as_array().unwrap().len(),
            0,
            "{name}"
        );
        assert_eq!(out["std_a"], out["linearisation_test"]["std_first_order_a"], "{name}");
    }
    let truth: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("paper-5m-6dof.truth.json")).unwrap()).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0xAC11_0002);
    let g = Normal::new(0.0, 5.0).unwrap();
    let mut flagged = 0;
    for trial in 0..10 {
        let mut case: Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("paper-5m-6dof.json")).unwrap()).unwrap();
        case["sigma_px"] = Value::from(5.0);
        for p in case["pixels"].as_array_mut().unwrap() {
            for x in p.as_array_mut().unwrap() {
                *x = Value::from(x.as_f64().unwrap() + g.sample(&mut rng));
            }
        }
        let p = write_case(&format!("weak-5px-{trial}.json"), &case.to_string());
        let v = resect_file(&p);
        assert_eq!(v["consistency"]["verdict"], "ok", "{trial}");
        let sa = &v["std_a"];
        let re = rot_err_arcsec(&v["R"], &truth["R"]);
        for (k, axis) in ["rx_arcsec", "ry_arcsec", "rz_arcsec"].iter().enumerate() {
            let s = sa[axis].as_f64().unwrap();
            assert!(
                re[k].abs() <= 2.0 * s,
                "{trial}: {axis} error {:.0} vs U {:.0}",
                re[k],
                2.0 * s
            );
        }
        if v["linearisation"] == "invalid" {
            flagged += 1;
            let l = &v["linearisation_test"];
            assert!(l["note"].as_str().unwrap().contains("not valid"), "{l}");
            let first = l["std_first_order_a"]["rx_arcsec"].as_f64().unwrap();
            assert!(sa["rx_arcsec"].as_f64().unwrap() >= first, "U never shrinks: {l}");
            if l["reasons"].as_array().unwrap().contains(&Value::from("ambiguity")) {
                assert!(l["other"]["t_mm"].is_array(), "{l}");
            }
            let (ok, out, err) = acv(&["resect", p.to_str().unwrap(), "--refuse-nonlinear"]);
            assert!(!ok && out.is_empty(), "{out}");
            assert_eq!(err.trim_end().lines().count(), 1, "{err}");
            assert!(err.contains("LinearisationInvalid"), "{err}");
        }
    }
    assert!(flagged >= 7, "only {flagged} of 10 weak boards flagged");
}
