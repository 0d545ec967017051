//! `acv measure` end to end: the demo scene, the JSON and CSV outputs against the truth, the
//! three modes, the noise estimate, the four-position sequence through `acv compare`, and every
//! failure as a one-line typed error.
//!
//! Bounds (fixed before looking, from the reported uncertainties):
//! - Demo, 4-DOF, both frames: every DOF within its U (k = 2). The demo is one seeded draw, so
//!   this is not a coverage test (that is `acv-sim/tests/coverage.rs`, 200 scenes): each DOF is
//!   inside with probability 0.954 if U is right, and the draw is fixed, so the check is
//!   deterministic for a given front end. A failure after a front-end change means the draw
//!   moved by more than its U, which must be judged against the coverage test, not by widening
//!   this bound. The tilts, whose U (15″) is the autocollimator's characterisation, are also
//!   held to 5 of the spot's own statistical σ (≈ 0.03″) of the rendered truth, which would
//!   catch an error in the spot path that the loose U could hide.
//! - Other modes: within 4 σ per DOF in both frames (P(|z| > 4) = 6e-5 per check, 24 checks).
//! - Estimated corner noise: within 25 % of the detector's per-corner σ (the detector's σ is
//!   right to 1 % on this frame, docs/front-end.md; the estimate's relative sd is 1/√(2·dof) = 7 %,
//!   so 25 % is 3.5 sd).
//! - Sequence through `acv compare` against the tracker nests: E_n = |d| / √(U_acv² + U_ref²)
//!   ≤ 1 is a 95 % statement per entry (k = 2). With 18 entries at most 3 may exceed 1
//!   (P(X ≥ 4 | 18, 0.046) ≈ 0.01) and none may exceed 2 (|z| > 4, 6e-5 each). Against the
//!   exact motions (U_ref = 0) the same rule.

use std::path::{Path, PathBuf};
use std::process::Command;

use acv_core::conventions::ARCSEC_PER_RAD;
use acv_core::math::{Mat3, Vec3};
use acv_core::pose::Pose;
use acv_core::rotation::euler_xyz;
use serde_json::Value;

mod common;
use common::pose_errors as errors;

const KEYS6: [&str; 6] = ["tx_um", "ty_um", "tz_um", "rx_arcsec", "ry_arcsec", "rz_arcsec"];

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn fx(rel: &str) -> String {
    root().join(rel).to_str().unwrap().to_string()
}

fn acv_in(dir: &Path, args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_acv"))
        .args(args)
        .current_dir(dir)
        .output()
        .unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8(out.stdout).unwrap(),
        String::from_utf8(out.stderr).unwrap(),
    )
}

fn acv(args: &[&str]) -> (i32, String, String) {
    acv_in(&root(), args)
}

fn json_ok(args: &[&str]) -> Value {
    let (code, out, err) = acv(args);
    assert_eq!(code, 0, "acv {args:?} failed: {err}");
    serde_json::from_str(&out).unwrap_or_else(|e| panic!("{e}: {out}"))
}

fn tmp(name: &str) -> PathBuf {
    let d = PathBuf::from(env!("CARGO_TARGET_TMPDIR"))
        .join("measure_cli")
        .join(name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn mat3(v: &Value) -> Mat3 {
    Mat3::from_fn(|i, j| v[i][j].as_f64().unwrap())
}

fn vec3(v: &Value) -> Vec3 {
    Vec3::new(v[0].as_f64().unwrap(), v[1].as_f64().unwrap(), v[2].as_f64().unwrap())
}

fn pose_of(v: &Value) -> Pose {
    Pose {
        r: mat3(&v["R"]),
        t_mm: vec3(&v["t_mm"]),
    }
}

fn std6(v: &Value) -> [f64; 6] {
    std::array::from_fn(|k| v[KEYS6[k]].as_f64().unwrap())
}

fn demo_truth() -> (Pose, f64, f64) {
    let t: Value =
        serde_json::from_str(&std::fs::read_to_string(root().join("fixtures/measure/demo/truth.json")).unwrap())
            .unwrap();
    (
        pose_of(&t),
        t["theta_arcsec"].as_f64().unwrap(),
        t["psi_arcsec"].as_f64().unwrap(),
    )
}

#[test]
fn demo_without_arguments_prints_the_report_and_is_within_u() {
    let (code, out, err) = acv(&["measure"]);
    assert_eq!(code, 0, "{err}");
    for needle in [
        "the bundled demo scene",
        "mode 4dof",
        "t_mm",
        "euler  rx",
        "theta",
        "psi",
        "U (k = 2)",
        "frame A",
        "frame B",
        "quality  spot: SNR",
        "board: 54 corners",
        "difference to the truth",
        "/ U",
        "corners: 54 used, 0 rejected",
        "consistency: ok (fit chi2",
        "tilt_agreement chi2",
    ] {
        assert!(out.contains(needle), "report lacks {needle:?}:\n{out}");
    }
    println!("{out}");

    // The same numbers as JSON, checked against the truth file here.
    let v = json_ok(&["measure", "--json"]);
    let (truth, theta, psi) = demo_truth();
    let (ea, eb) = errors(&pose_of(&v), &truth);
    let ua = std6(&v["std_a"]).map(|s| 2.0 * s);
    let ub = std6(&v["std_b"]).map(|s| 2.0 * s);
    for k in 0..6 {
        assert!(
            ea[k].abs() <= ua[k],
            "frame A {}: error {} > U {}",
            KEYS6[k],
            ea[k],
            ua[k]
        );
        assert!(
            eb[k].abs() <= ub[k],
            "frame B {}: error {} > U {}",
            KEYS6[k],
            eb[k],
            ub[k]
        );
        // The tool's own difference block says the same.
        let tool_a = v["truth"]["diff_a"][KEYS6[k]].as_f64().unwrap();
        let tool_b = v["truth"]["diff_b"][KEYS6[k]].as_f64().unwrap();
        assert!(
            (tool_a - ea[k]).abs() <= 1e-6 * (1.0 + ea[k].abs()),
            "diff_a {}",
            KEYS6[k]
        );
        assert!(
            (tool_b - eb[k]).abs() <= 1e-6 * (1.0 + eb[k].abs()),
            "diff_b {}",
            KEYS6[k]
        );
        let r = v["truth"]["diff_over_u_a"][KEYS6[k]].as_f64().unwrap();
        assert!((r - ea[k] / ua[k]).abs() < 1e-6);
    }
    let st = v["sigma_theta_arcsec"].as_f64().unwrap();
    let sp = v["sigma_psi_arcsec"].as_f64().unwrap();
    let dth = v["theta_arcsec"].as_f64().unwrap() - theta;
    let dps = v["psi_arcsec"].as_f64().unwrap() - psi;
    assert!(
        dth.abs() <= 5.0 * st && dps.abs() <= 5.0 * sp,
        "tilts {dth}, {dps} vs sigma {st}, {sp}"
    );
    println!("errors A {ea:?}\nU A {ua:?}\nerrors B {eb:?}\nU B {ub:?}\ntilts {dth} {dps}");
}

#[test]
fn demo_is_found_from_outside_the_repository() {
    // `cargo run` from a subdirectory: the demo falls back to the source tree as compiled.
    let d = tmp("elsewhere");
    let (code, out, err) = acv_in(&d, &["measure", "--csv"]);
    assert_eq!(code, 0, "{err}");
    assert_eq!(out.lines().count(), 2);
}

#[test]
fn json_has_the_contract_keys_and_values() {
    let v = json_ok(&[
        "measure",
        "--config",
        &fx("fixtures/measure/demo/system.toml"),
        "--ac",
        &fx("fixtures/frames/spot-5m-full.png"),
        "--pg",
        &fx("fixtures/frames/board-5m-full.png"),
        "--json",
        "--position",
        "demo",
    ]);
    // The demo configures every calibration uncertainty: U covers them all, and the budget has
    // each with its six keys in both frames, the total (std_*) being their root sum of squares.
    assert_eq!(v["u_excludes"], serde_json::json!([]));
    assert_eq!(
        v["u_covers"],
        serde_json::json!([
            "corner noise (sigma_px)",
            "tilt statistics (autocollimator.sigma_arcsec, spot)",
            "camera intrinsics",
            "autocollimator calibration",
            "mirror normal",
            "artefact points",
            "square scale",
            "boresight"
        ])
    );
    let budget = v["budget"].as_object().expect("budget");
    let names: Vec<&str> = budget.keys().map(String::as_str).collect();
    for c in [
        "statistical",
        "camera_intrinsics",
        "autocollimator_calibration",
        "mirror_normal",
        "artefact_points",
        "square_scale",
        "boresight",
    ] {
        assert!(names.contains(&c), "budget lacks {c}: {names:?}");
    }
    for f in ["a", "b"] {
        let total = std6(&v[format!("std_{f}")]);
        for k in 0..6 {
            let rss: f64 = budget.values().map(|c| std6(&c[f])[k].powi(2)).sum::<f64>().sqrt();
            assert!(
                (rss / total[k] - 1.0).abs() < 1e-9,
                "frame {f} {}: budget RSS {rss} vs total {}",
                KEYS6[k],
                total[k]
            );
        }
    }
    // At 5 m with the focal length known to 0.05 %, U(tz) is the focal length's share of 5 m
    // at k = 2: 2 x 5000 mm x 5e-4 = 5.0 mm (what the twin gives), the rest far below it.
    let u_tz_mm = v["u_k2_a"]["tz_um"].as_f64().unwrap() / 1000.0;
    assert!((4.9..5.2).contains(&u_tz_mm), "U(tz) = {u_tz_mm} mm");
    let cam_tz_um = std6(&budget["camera_intrinsics"]["a"])[2];
    assert!(
        (cam_tz_um / 2500.0 - 1.0).abs() < 0.02,
        "camera share of u(tz) {cam_tz_um} um"
    );
    // One sensitivity column per independent calibration source, in both frames.
    let jac = &v["calibration_jacobian"];
    let ns = jac["sources"].as_array().unwrap().len();
    assert_eq!(jac["a"].as_array().unwrap().len(), ns);
    assert_eq!(jac["b"].as_array().unwrap().len(), ns);
    for key in [
        "R",
        "t_mm",
        "mode",
        "std_a",
        "std_b",
        "correlation_a",
        "correlation_b",
        "theta_arcsec",
        "psi_arcsec",
        "rms_px",
        "quality",
        "chi2",
        "dof",
        "sigma_px",
        "position",
    ] {
        assert!(v.get(key).is_some(), "key {key} missing");
    }
    assert!(v.get("truth").is_none(), "no truth outside the demo");
    assert!(v.get("cov_a").is_none(), "acv compare refuses cov_a beside std_a");
    assert_eq!(v["mode"], "4dof");
    assert_eq!(v["position"], "demo");
    for frame in ["std_a", "std_b"] {
        let o = v[frame].as_object().unwrap();
        assert_eq!(o.len(), 6);
        for k in KEYS6 {
            assert!(o[k].as_f64().unwrap() > 0.0, "{frame}.{k}");
        }
    }
    let c = v["correlation_a"].as_array().unwrap();
    assert_eq!(c.len(), 6);
    for (i, row) in c.iter().enumerate() {
        assert_eq!(row.as_array().unwrap().len(), 6);
        assert!((row[i].as_f64().unwrap() - 1.0).abs() < 1e-12);
    }
    // 4-DOF: the tilts' statistical part carries the autocollimator's 7.5″ (⊕ 0.03″ statistics);
    // the total adds the channel's calibration (zero 0.2 px: 1.42″) and the mirror normal (1″).
    let sa = std6(&v["budget"]["statistical"]["a"]);
    assert!((sa[3] - 7.5).abs() < 0.01 && (sa[4] - 7.5).abs() < 0.01, "{sa:?}");
    let ta = std6(&v["std_a"]);
    let zero_arcsec = 0.2 / (2.0 * 14492.753623188406) * ARCSEC_PER_RAD;
    let expect = (7.5f64.powi(2) + zero_arcsec.powi(2) + 1.0).sqrt();
    assert!((ta[3] / expect - 1.0).abs() < 0.01, "total rx {} vs {expect}", ta[3]);
    let r = mat3(&v["R"]);
    assert!((r.transpose() * r - Mat3::identity()).amax() < 1e-12);
    let e = v["euler_deg"].as_array().unwrap();
    let (rx, ry, rz) = euler_xyz(&r);
    assert!((e[0].as_f64().unwrap() - rx.to_degrees()).abs() < 1e-12);
    assert!((e[1].as_f64().unwrap() - ry.to_degrees()).abs() < 1e-12);
    assert!((e[2].as_f64().unwrap() - rz.to_degrees()).abs() < 1e-12);
    let q = &v["quality"];
    assert_eq!(q["board"]["corners"], 54);
    assert!(q["spot"]["snr"].as_f64().unwrap() > 100.0);
    assert!(
        (q["spot"]["width_px"].as_f64().unwrap() - 1.5).abs() < 0.1,
        "rendered σ 1.5 px"
    );
    assert_eq!(v["sigma_px"], 0.002);
    assert_eq!(v["sigma_px_source"], "config");
    let (truth, _, _) = demo_truth();
    let (ea, _) = errors(&pose_of(&v), &truth);
    for k in 0..6 {
        assert!(ea[k].abs() <= 4.0 * sa[k], "{}: {} vs sigma {}", KEYS6[k], ea[k], sa[k]);
    }
}

#[test]
fn csv_is_one_header_and_one_row_equal_to_the_json() {
    let args = [
        "measure",
        "--config",
        &fx("fixtures/measure/demo/system.toml"),
        "--ac",
        &fx("fixtures/frames/spot-5m-full.png"),
        "--pg",
        &fx("fixtures/frames/board-5m-full.png"),
        "--position",
        "P0",
    ];
    let (code, out, err) = acv(&[&args[..], &["--csv"]].concat());
    assert_eq!(code, 0, "{err}");
    let lines: Vec<&str> = out.lines().collect();
    assert_eq!(lines.len(), 2, "{out}");
    let header: Vec<&str> = lines[0].split(',').collect();
    let row: Vec<&str> = lines[1].split(',').collect();
    assert_eq!(header.len(), row.len());
    assert_eq!(
        &header[..8],
        &[
            "position", "mode", "tx_mm", "ty_mm", "tz_mm", "rx_deg", "ry_deg", "rz_deg"
        ]
    );
    let col = |name: &str| {
        row[header
            .iter()
            .position(|h| *h == name)
            .unwrap_or_else(|| panic!("{name}"))]
    };
    let num = |name: &str| col(name).parse::<f64>().unwrap();
    assert_eq!(col("position"), "P0");
    assert_eq!(col("mode"), "4dof");
    let v = json_ok(&[&args[..], &["--json"]].concat());
    for (k, c) in ["tx_mm", "ty_mm", "tz_mm"].iter().enumerate() {
        assert_eq!(num(c), v["t_mm"][k].as_f64().unwrap());
    }
    for (k, c) in ["rx_deg", "ry_deg", "rz_deg"].iter().enumerate() {
        assert_eq!(num(c), v["euler_deg"][k].as_f64().unwrap());
    }
    for (frame, pre) in [("std_a", "u_a_"), ("std_b", "u_b_")] {
        for k in KEYS6 {
            let u = num(&format!("{pre}{k}"));
            assert!((u - 2.0 * v[frame][k].as_f64().unwrap()).abs() <= 1e-12 * u, "{pre}{k}");
        }
    }
    assert_eq!(num("theta_arcsec"), v["theta_arcsec"].as_f64().unwrap());
    assert_eq!(num("psi_arcsec"), v["psi_arcsec"].as_f64().unwrap());
    assert_eq!(num("rms_px"), v["rms_px"].as_f64().unwrap());
    assert_eq!(col("corners"), "54");
}

#[test]
fn modes_differ_as_the_physics_says() {
    let base = [
        "measure",
        "--config",
        &fx("fixtures/measure/demo/system.toml"),
        "--ac",
        &fx("fixtures/frames/spot-5m-full.png"),
        "--pg",
        &fx("fixtures/frames/board-5m-full.png"),
        "--json",
        "--mode",
    ];
    let (truth, _, _) = demo_truth();
    let mut tilt_std = Vec::new();
    for mode in ["4dof", "6dof", "soft"] {
        let v = json_ok(&[&base[..], &[mode]].concat());
        assert_eq!(v["mode"], mode);
        let (ea, eb) = errors(&pose_of(&v), &truth);
        let sa = std6(&v["std_a"]);
        let sb = std6(&v["std_b"]);
        for k in 0..6 {
            assert!(
                ea[k].abs() <= 4.0 * sa[k],
                "{mode} A {}: {} vs {}",
                KEYS6[k],
                ea[k],
                sa[k]
            );
            assert!(
                eb[k].abs() <= 4.0 * sb[k],
                "{mode} B {}: {} vs {}",
                KEYS6[k],
                eb[k],
                sb[k]
            );
        }
        // The modes differ in how they use the noise of this measurement: the statistical part
        // of the budget (the calibration components are the same errors seen by each mode).
        let qa = std6(&v["budget"]["statistical"]["a"]);
        let qb = std6(&v["budget"]["statistical"]["b"]);
        tilt_std.push((qa[3], qa[4], qb[0]));
    }
    let (four, six, soft) = (tilt_std[0], tilt_std[1], tilt_std[2]);
    // 6-DOF at σ = 0.002 px: the image alone gives the tilts to about 400″ × 0.002/0.05 = 16″
    // for docs/simulate.md's 9×7 board (about 21″ for this 9×6 one), worse than the autocollimator's
    // 7.5″; soft combines the two informations: below either.
    assert!(six.0 > 1.5 * four.0 && six.1 > 1.5 * four.1, "{six:?} vs {four:?}");
    for (s, a, b) in [(soft.0, four.0, six.0), (soft.1, four.1, six.1)] {
        let expect = 1.0 / (1.0 / (a * a) + 1.0 / (b * b)).sqrt();
        assert!(s < a && s < b, "soft {s} vs 4dof {a}, 6dof {b}");
        assert!(
            (s - expect).abs() < 0.05 * expect,
            "soft {s} vs information sum {expect}"
        );
    }
    // Frame B lateral: the camera centre swings with the tilt over 5 m.
    assert!(six.2 > four.2 && four.2 > soft.2 * 0.99);
}

#[test]
fn sigma_px_estimate_from_residuals() {
    let d = tmp("estimate");
    let text = std::fs::read_to_string(root().join("fixtures/measure/demo/system.toml"))
        .unwrap()
        .replace("sigma_px = 0.002", "sigma_px = \"estimate\"");
    assert!(text.contains("\"estimate\""));
    let cfg = d.join("system.toml");
    std::fs::write(&cfg, text).unwrap();
    let v = json_ok(&[
        "measure",
        "--config",
        cfg.to_str().unwrap(),
        "--ac",
        &fx("fixtures/frames/spot-5m-full.png"),
        "--pg",
        &fx("fixtures/frames/board-5m-full.png"),
        "--json",
    ]);
    assert_eq!(v["sigma_px_source"], "estimate");
    let s = v["sigma_px"].as_f64().unwrap();
    let rms = v["rms_px"].as_f64().unwrap();
    let dof = v["dof"].as_f64().unwrap();
    assert!((s - rms * (108.0 / dof).sqrt()).abs() < 1e-12 * s, "σ² = Σr²/dof");
    let det = v["quality"]["board"]["rms_sigma_px"].as_f64().unwrap();
    assert!((s / det - 1.0).abs() < 0.25, "estimate {s} vs detector {det}");
    // With σ from the residuals, χ² equals its degrees of freedom (4-DOF: image residuals only).
    assert!((v["chi2"].as_f64().unwrap() - dof).abs() < 1e-6 * dof);
}

fn read_csv_rows(text: &str) -> Vec<Vec<String>> {
    text.lines()
        .map(|l| l.split(',').map(str::to_string).collect())
        .collect()
}

/// E_n rule of the module docs.
fn check_en(all: &[(String, f64)], what: &str) {
    let above1 = all.iter().filter(|(_, e)| *e > 1.0).count();
    println!("{what}: E_n {all:?}");
    assert!(all.iter().all(|(_, e)| *e <= 2.0), "{what}: E_n > 2: {all:?}");
    assert!(above1 <= 3, "{what}: {above1} of {} E_n > 1: {all:?}", all.len());
}

#[test]
fn sequence_through_compare_against_the_tracker() {
    let seq = root().join("fixtures/compare/sequence");
    let cfg = seq.join("system.toml");
    let mut poses = Vec::new();
    for p in ["P1", "P2", "P3", "P4"] {
        let l = p.to_lowercase();
        let v = json_ok(&[
            "measure",
            "--config",
            cfg.to_str().unwrap(),
            "--ac",
            seq.join(format!("{l}-ac.png")).to_str().unwrap(),
            "--pg",
            seq.join(format!("{l}-pg.png")).to_str().unwrap(),
            "--json",
            "--position",
            p,
        ]);
        // This configuration has no uncertainty sections: U is the statistical part, and the
        // report names every calibration component it leaves out.
        assert_eq!(
            v["u_excludes"],
            serde_json::json!([
                "camera intrinsics",
                "autocollimator calibration",
                "mirror normal",
                "artefact points",
                "square scale",
                "boresight"
            ])
        );
        assert_eq!(v["budget"].as_object().unwrap().len(), 1, "statistical only");
        assert!(v.get("calibration_jacobian").is_none());
        // Each pose against its rendered truth (4 σ, frame A).
        let t: Value =
            serde_json::from_str(&std::fs::read_to_string(seq.join(format!("{l}-pg.truth.json"))).unwrap()).unwrap();
        let tp = &t["scene"]["pose"];
        let truth = Pose::from_rotation_vector(&vec3(&tp["rotation_vector_rad"]), &vec3(&tp["translation_mm"]));
        let (ea, _) = errors(&pose_of(&v), &truth);
        let sa = std6(&v["std_a"]);
        for k in 0..6 {
            assert!(ea[k].abs() <= 4.0 * sa[k], "{p} {}: {} vs {}", KEYS6[k], ea[k], sa[k]);
        }
        poses.push(v);
    }
    let d = tmp("sequence");
    let poses_file = d.join("poses.json");
    std::fs::write(&poses_file, Value::Array(poses).to_string()).unwrap();
    let out = json_ok(&[
        "compare",
        "--acv",
        poses_file.to_str().unwrap(),
        "--ref-nests",
        seq.join("nests.csv").to_str().unwrap(),
        "--config",
        cfg.to_str().unwrap(),
        "--json",
    ]);
    let rows = out["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 3);
    let mut all = Vec::new();
    for r in rows {
        for (k, e) in r["en"].as_object().unwrap() {
            all.push((format!("{} {k}", r["position"].as_str().unwrap()), e.as_f64().unwrap()));
        }
    }
    assert_eq!(all.len(), 18);
    check_en(&all, "vs tracker nests");

    // Against the exact motions (U_ref = 0): E_n = |d| / U_acv.
    let (code, csv, err) = acv(&[
        "compare",
        "--acv",
        poses_file.to_str().unwrap(),
        "--ref",
        seq.join("truth-relative.csv").to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    let t = read_csv_rows(&csv);
    let en_cols: Vec<usize> = (0..t[0].len()).filter(|&i| t[0][i].starts_with("en_")).collect();
    assert_eq!(en_cols.len(), 6);
    let mut all = Vec::new();
    for row in &t[1..] {
        for &i in &en_cols {
            all.push((format!("{} {}", row[0], t[0][i]), row[i].parse::<f64>().unwrap()));
        }
    }
    assert_eq!(all.len(), 18);
    check_en(&all, "vs exact motions");
}

// --- errors -----------------------------------------------------------------------------

fn expect_error(args: &[&str], name: &str) -> String {
    let (code, out, err) = acv(args);
    assert_eq!(code, 1, "acv {args:?}: expected failure, got {out}");
    assert!(out.is_empty(), "stdout must be empty: {out}");
    assert_eq!(err.lines().count(), 1, "one line: {err}");
    assert!(
        err.starts_with(&format!("acv: measure: {name}")),
        "expected {name}, got {err}"
    );
    err
}

/// A system.toml for a camera of `w × h` (f, k1 as the small fixtures' 800×600 camera).
fn small_config(dir: &Path, w: u32, h: u32, f: f64, k1: f64, cols: u32, rows: u32) -> PathBuf {
    let text = format!(
        "[camera]\nwidth = {w}\nheight = {h}\nfx = {f:?}\nfy = {f:?}\ncx = {:?}\ncy = {:?}\ndist = [{k1:?}, 0.0, 0.0, 0.0, 0.0]\n\
         [autocollimator]\nfocal_px = {f:?}\nzero_px = [{:?}, {:?}]\nsigma_arcsec = 7.5\n\
         [artefact]\ncols = {cols}\nrows = {rows}\nsquare_mm = 30.0\nmirror_normal = [0.0, 0.0, -1.0]\n\
         [noise]\nsigma_px = 0.01\n",
        (w as f64 - 1.0) / 2.0,
        (h as f64 - 1.0) / 2.0,
        (w as f64 - 1.0) / 2.0,
        (h as f64 - 1.0) / 2.0
    );
    let p = dir.join(format!("system-{w}x{h}-{cols}x{rows}.toml"));
    std::fs::write(&p, text).unwrap();
    p
}

/// A uniform 8-bit PGM (no spot, no board).
fn blank_pgm(dir: &Path, w: usize, h: usize) -> PathBuf {
    let mut b = format!("P5\n{w} {h}\n255\n").into_bytes();
    b.extend(std::iter::repeat_n(60u8, w * h));
    let p = dir.join(format!("blank-{w}x{h}.pgm"));
    std::fs::write(&p, b).unwrap();
    p
}

/// Render a scene file (changed by `edit`) with `acv render`.
fn render(dir: &Path, scene: &str, out: &str, edit: impl FnOnce(&mut Value)) -> PathBuf {
    let mut v: Value = serde_json::from_str(&std::fs::read_to_string(root().join(scene)).unwrap()).unwrap();
    edit(&mut v);
    let s = dir.join(format!("{out}.scene.json"));
    std::fs::write(&s, v.to_string()).unwrap();
    let p = dir.join(out);
    let (code, _, err) = acv(&["render", s.to_str().unwrap(), p.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    p
}

#[test]
fn file_and_config_errors_are_typed() {
    let d = tmp("file_errors");
    let demo_cfg = fx("fixtures/measure/demo/system.toml");
    let ac = fx("fixtures/frames/spot-5m-full.png");
    let pg = fx("fixtures/frames/board-5m-full.png");
    let s = |p: &PathBuf| p.to_str().unwrap().to_string();

    // Truncated PNG and PGM, a file that is neither, a missing file.
    let png = std::fs::read(root().join("fixtures/frames/spot-5m-full.png")).unwrap();
    let trunc_png = d.join("trunc.png");
    std::fs::write(&trunc_png, &png[..png.len() / 2]).unwrap();
    expect_error(
        &["measure", "--config", &demo_cfg, "--ac", &s(&trunc_png), "--pg", &pg],
        "Decode",
    );
    let trunc_pgm = d.join("trunc.pgm");
    std::fs::write(&trunc_pgm, b"P5\n2448 2048\n4095\n\x01\x02\x03").unwrap();
    expect_error(
        &["measure", "--config", &demo_cfg, "--ac", &ac, "--pg", &s(&trunc_pgm)],
        "Decode",
    );
    let corrupt = d.join("corrupt.pgm");
    std::fs::write(&corrupt, b"P5\nwide high\n255\n").unwrap();
    expect_error(
        &["measure", "--config", &demo_cfg, "--ac", &s(&corrupt), "--pg", &pg],
        "Decode",
    );
    let text = d.join("notes.png");
    std::fs::write(&text, "not an image").unwrap();
    expect_error(
        &["measure", "--config", &demo_cfg, "--ac", &ac, "--pg", &s(&text)],
        "UnknownFormat",
    );
    expect_error(
        &[
            "measure",
            "--config",
            &demo_cfg,
            "--ac",
            &s(&d.join("missing.png")),
            "--pg",
            &pg,
        ],
        "Io",
    );

    // A frame of another size than [camera].
    let e = expect_error(
        &[
            "measure",
            "--config",
            &demo_cfg,
            "--ac",
            &fx("fixtures/frames/spot-small.pgm"),
            "--pg",
            &pg,
        ],
        "SizeMismatch",
    );
    assert!(e.contains("640x480") && e.contains("2448x2048"), "{e}");

    // Configuration: missing, a typo, a bad value.
    expect_error(
        &[
            "measure",
            "--config",
            &s(&d.join("none.toml")),
            "--ac",
            &ac,
            "--pg",
            &pg,
        ],
        "Config: Io",
    );
    let typo = d.join("typo.toml");
    std::fs::write(
        &typo,
        std::fs::read_to_string(&demo_cfg)
            .unwrap()
            .replace("sigma_arcsec", "sigma_arsec"),
    )
    .unwrap();
    expect_error(
        &["measure", "--config", &s(&typo), "--ac", &ac, "--pg", &pg],
        "Config: Syntax",
    );
    let word = d.join("word.toml");
    std::fs::write(
        &word,
        std::fs::read_to_string(&demo_cfg)
            .unwrap()
            .replace("sigma_px = 0.002", "sigma_px = \"guess\""),
    )
    .unwrap();
    expect_error(&["measure", "--config", &s(&word), "--ac", &ac, "--pg", &pg], "Config");

    // Usage: --ac without the rest is a one-line usage error (exit 2).
    let (code, out, err) = acv(&["measure", "--ac", &ac]);
    assert_eq!(code, 2);
    assert!(out.is_empty() && err.lines().count() == 1, "{err}");
    let (code, _, _) = acv(&["measure", "--json", "--csv"]);
    assert_eq!(code, 2);
}

#[test]
fn measurement_failures_are_typed() {
    let d = tmp("failures");
    let s = |p: &PathBuf| p.to_str().unwrap().to_string();

    // 640×480: the spot fixtures; the photogrammetry frame is never reached when the spot fails.
    let c640 = s(&small_config(&d, 640, 480, 1600.0, 0.0, 9, 6));
    let blank640 = s(&blank_pgm(&d, 640, 480));
    for (file, name) in [
        ("spot-none.png", "NoSpot"),
        ("spot-two.png", "SeveralSpots"),
        ("spot-saturated.png", "SpotSaturated"),
    ] {
        expect_error(
            &[
                "measure",
                "--config",
                &c640,
                "--ac",
                &fx(&format!("fixtures/frames/{file}")),
                "--pg",
                &blank640,
            ],
            name,
        );
    }
    // A good spot, then no board.
    expect_error(
        &[
            "measure",
            "--config",
            &c640,
            "--ac",
            &fx("fixtures/frames/spot-small.pgm"),
            "--pg",
            &blank640,
        ],
        "BoardNotFound",
    );

    // 800×600: the board fixtures, with a spot rendered for the same camera.
    let ac800 = s(&render(
        &d,
        "fixtures/frames/spot-small.scene.json",
        "spot-800.png",
        |v| {
            let c = &mut v["spot"]["camera"];
            c["width"] = 800.into();
            c["height"] = 600.into();
            c["cx"] = 399.5.into();
            c["cy"] = 299.5.into();
            v["spot"]["autocollimator"]["zero_px"] = serde_json::json!([399.5, 299.5]);
        },
    ));
    let c800 = s(&small_config(&d, 800, 600, 1600.0, -0.05, 9, 6));
    let e = expect_error(
        &[
            "measure",
            "--config",
            &c800,
            "--ac",
            &ac800,
            "--pg",
            &fx("fixtures/frames/board-occluded.png"),
        ],
        "BoardPartiallyVisible",
    );
    assert!(e.contains("of 54 corners"), "{e}");
    // The same spot with a complete board measures: an 8-bit PNG beside a 16-bit PGM (the
    // 8-bit frame is widened keeping its saturation level). 6-DOF, since this spot's tilts are
    // not the board's; the pose within 4 σ of the board's truth. The disagreement of the two
    // tilts is what the consistency verdict catches: an error by default, reported with
    // --keep-inconsistent.
    let args = [
        "measure",
        "--config",
        &c800,
        "--ac",
        &ac800,
        "--pg",
        &fx("fixtures/frames/board-clean.pgm"),
        "--mode",
        "6dof",
        "--json",
    ];
    let e = expect_error(&args, "Inconsistent: tilt_agreement");
    assert!(e.contains("from the measured one"), "{e}");
    let mut keep = args.to_vec();
    keep.push("--keep-inconsistent");
    let (code, out, err) = acv(&keep);
    assert_eq!(code, 0, "{err}");
    let v: Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["consistency"]["verdict"], "inconsistent");
    assert_eq!(v["consistency"]["tests"]["tilt_agreement"]["pass"], false);
    assert_eq!(v["consistency"]["tests"]["fit"]["pass"], true);
    // A systematic disagreement: U is not scaled, and the report says so.
    assert_eq!(v["consistency"]["u_scale"], 1.0);
    let t: Value =
        serde_json::from_str(&std::fs::read_to_string(root().join("fixtures/frames/board-clean.truth.json")).unwrap())
            .unwrap();
    let tp = &t["scene"]["pose"];
    let truth = Pose::from_rotation_vector(&vec3(&tp["rotation_vector_rad"]), &vec3(&tp["translation_mm"]));
    let (ea, _) = errors(&pose_of(&v), &truth);
    let sa = std6(&v["std_a"]);
    for k in 0..6 {
        assert!(
            ea[k].abs() <= 4.0 * sa[k],
            "board-clean {}: {} vs {}",
            KEYS6[k],
            ea[k],
            sa[k]
        );
    }
    // A symmetric 8×6 board: the roll would be a guess.
    let pg86 = s(&render(
        &d,
        "fixtures/frames/board-clean.scene.json",
        "board-8x6.pgm",
        |v| {
            v["board"]["board"]["cols"] = 8.into();
        },
    ));
    let c86 = s(&small_config(&d, 800, 600, 1600.0, -0.05, 8, 6));
    expect_error(
        &["measure", "--config", &c86, "--ac", &ac800, "--pg", &pg86],
        "BoardAmbiguous",
    );

    // Resection failure: a zero position 10 000 px off puts the measured normal about 20° away
    // from the true one; the 4-DOF fit cannot reach the image.
    let demo = std::fs::read_to_string(root().join("fixtures/measure/demo/system.toml")).unwrap();
    let off = d.join("zero-off.toml");
    std::fs::write(
        &off,
        demo.replace("zero_px = [1223.5, 1023.5]", "zero_px = [-8776.5, 1023.5]"),
    )
    .unwrap();
    assert!(std::fs::read_to_string(&off).unwrap().contains("-8776.5"));
    expect_error(
        &[
            "measure",
            "--config",
            &s(&off),
            "--ac",
            &fx("fixtures/frames/spot-5m-full.png"),
            "--pg",
            &fx("fixtures/frames/board-5m-full.png"),
        ],
        "Resection",
    );
}

#[test]
fn a_closed_pipe_is_not_a_panic() {
    // `acv measure | head -1`: the reader is gone before the report is written (the read end is
    // closed right after the spawn; the measurement takes a quarter of a second).
    let mut child = Command::new(env!("CARGO_BIN_EXE_acv"))
        .args(["measure", "--json"])
        .current_dir(root())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(!err.contains("panicked"), "{err}");
    assert!(out.status.success(), "{err}");
}

/// Issue 11's measured cases: the demo's `mirror_normal` 0.2 / 1 / 5.7 deg off the truth.
/// Before the verdict `acv measure` exited 0 with chi2/dof 24 / 597 / 62000 and U unchanged;
/// now every mode refuses it (exit 1, one line naming the test and its numbers): the image's
/// own tilt disagrees with the measured one by the error, far beyond the image's ~20 arcsec.
/// With --keep-inconsistent the result is reported with its "consistency", U not scaled (the
/// error is systematic). The demo itself passes every test (above), in every mode.
#[test]
fn a_wrong_mirror_normal_is_caught_in_every_mode() {
    let d = tmp("mirror-normal");
    let base = std::fs::read_to_string(root().join("fixtures/measure/demo/system.toml")).unwrap();
    assert!(base.contains("mirror_normal = [0.0, 0.0, -1.0]"));
    let (ac, pg) = (
        fx("fixtures/frames/spot-5m-full.png"),
        fx("fixtures/frames/board-5m-full.png"),
    );
    for deg in [0.2f64, 1.0, 5.7] {
        let a = deg.to_radians();
        let cfg = d.join(format!("system-{deg}.toml"));
        let line = format!("mirror_normal = [{:?}, 0.0, {:?}]", a.sin(), -a.cos());
        std::fs::write(&cfg, base.replace("mirror_normal = [0.0, 0.0, -1.0]", &line)).unwrap();
        for mode in ["4dof", "6dof", "soft"] {
            let args = [
                "measure",
                "--config",
                cfg.to_str().unwrap(),
                "--ac",
                &ac,
                "--pg",
                &pg,
                "--mode",
                mode,
                "--json",
            ];
            let e = expect_error(&args, "Inconsistent:");
            assert!(e.contains("tilt_agreement: chi2"), "{deg} deg {mode}: {e}");
            if mode == "4dof" {
                assert!(e.contains("fit: chi2"), "{deg} deg {mode}: {e}");
            }
            let mut keep = args.to_vec();
            keep.push("--keep-inconsistent");
            let v = json_ok(&keep);
            let c = &v["consistency"];
            assert_eq!(c["verdict"], "inconsistent", "{deg} {mode}");
            let t = &c["tests"]["tilt_agreement"];
            assert_eq!(t["pass"], false);
            // The disagreement is the configured error (to the image's uncertainty).
            let angle = t["angle_arcsec"].as_f64().unwrap();
            assert!(
                (angle - deg * 3600.0).abs() < 5.0 * 40.0,
                "{deg} {mode}: {angle} arcsec"
            );
            assert_eq!(c["u_scale"], 1.0);
        }
    }
}
