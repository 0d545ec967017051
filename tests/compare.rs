//! `acv compare` and its fixtures: the paper's Tables 1–3, the rendered four-position sequence
//! whose truth plays the laser tracker, and the demo pair of `acv measure`.
//!
//! Bounds (from the uncertainty, fixed before looking):
//! - Table 3 is reproduced to 1e-9 (mm, arcsec): the implied ACVISION values are decimal sums
//!   of the printed numbers, so only binary rounding remains;
//! - every measured pose (core pipeline: spot → normal → 4-DOF resection) lies within 5 of its
//!   reported frame-A standard uncertainties of the truth per DOF, and so does every relative
//!   transform (ACVISION's and the tracker's) of the true one;
//! - the tracker fits' χ² are each below the 0.9999 quantile of χ²(6) (27.9).

use std::path::{Path, PathBuf};
use std::process::Command;

use acv_core::chessboard::{self, Corner};
use acv_core::conventions::ARCSEC_PER_RAD;
use acv_core::image::ImageView;
use acv_core::math::Vec3;
use acv_core::pose::Pose;
use acv_core::relative::relative_pose;
use acv_core::resection::{Correspondences, Estimator, MirrorConstraint, ResectOptions, Start, resect};
use acv_core::rotation::log_so3;
use acv_core::spot::{SpotConfig, find_spot};
use acv_core::uncertainty::Cov6;
use acvision::compare::*;
use acvision::config::{CornerNoise, SystemConfig};
use acvision::report::DOFS;
use serde_json::{Value, json};

#[allow(dead_code)]
#[path = "../tools/gen/gen_compare_fixtures.rs"]
mod generator;

fn root() -> PathBuf {
    generator::fixture_root()
}

fn read(rel: &str) -> String {
    let p = root().join(rel);
    std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

fn acv(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_acv")).args(args).output().unwrap();
    (
        out.status.success(),
        String::from_utf8(out.stdout).unwrap(),
        String::from_utf8(out.stderr).unwrap(),
    )
}

fn fx(rel: &str) -> String {
    root().join(rel).to_str().unwrap().to_string()
}

#[test]
fn fixtures_match_their_generator() {
    for (rel, text) in generator::text_files() {
        assert_eq!(read(&rel), text, "{rel} drifted from tools/gen/gen_compare_fixtures.rs");
    }
    // The demo's scenes are exactly those of the committed instrument frames it measures.
    let (board, spot) = generator::demo_scenes();
    assert_eq!(
        read("frames/board-5m-full.scene.json"),
        generator::pretty(&generator::Scene::Board(board))
    );
    assert_eq!(
        read("frames/spot-5m-full.scene.json"),
        generator::pretty(&generator::Scene::Spot(spot))
    );
}

#[test]
fn sequence_frames_reproduce_bit_for_bit() {
    for p in generator::positions() {
        let n = p.name.to_lowercase();
        for (file, frame) in [
            (format!("{n}-pg.png"), acv_sim::render_board(&p.board).unwrap()),
            (format!("{n}-ac.png"), acv_sim::render_spot(&p.spot).unwrap()),
        ] {
            let f = acv_frames::read_png(root().join("compare/sequence").join(&file)).unwrap();
            assert_eq!(
                (f.width, f.height, f.bits),
                (frame.width, frame.height, frame.bits),
                "{file}"
            );
            assert!(f.data == frame.data, "{file}: pixels differ from the renderer's");
        }
    }
}

/// The paper's Table 3 is ACVISION − tracker. The paper prints no ACVISION values, so the
/// fixture `paper-acvision-implied.csv` holds reference + Table 3; comparing it with the
/// reference built from Tables 1 and 2 must give Table 3 back, which checks the tables' units
/// (degrees → arcsec), the column mapping and the sign of the difference.
#[test]
fn paper_table3_is_reproduced_from_tables_1_and_2() {
    let reference = read_paper_tables(&read("compare/paper-table1.csv"), &read("compare/paper-table2.csv")).unwrap();
    // Unit conversion spot checks: Table 2's P2 Ry 0.3177° = 1143.72″; Table 1's P2 Tx −14.088 mm.
    assert!((reference[0].value[4] - 1143.72).abs() < 1e-9);
    assert_eq!(reference[0].value[0], -14.088);
    assert_eq!(reference[1].u_k2[4], 34.1858);
    let stored = read_relative_csv(&read("compare/paper-reference.csv"), "ref").unwrap();
    for (a, b) in reference.iter().zip(&stored) {
        for k in 0..6 {
            assert!((a.value[k] - b.value[k]).abs() < 1e-9 && a.u_k2[k] == b.u_k2[k]);
        }
    }
    let implied = read_relative_csv(&read("compare/paper-acvision-implied.csv"), "acv").unwrap();
    let rows = compare(&implied, &stored).unwrap();
    let t3 = generator::paper_table3();
    println!("position  diff (Tx Ty Tz mm, Rx Ry Rz arcsec)        E_n upper bound (U_acv = 0)");
    for (r, (name, d)) in rows.iter().zip(&t3) {
        assert_eq!(&r.position, name);
        for k in 0..6 {
            assert!(
                (r.diff[k] - d[k]).abs() < 1e-9,
                "{name}[{k}]: {} vs {}",
                r.diff[k],
                d[k]
            );
            // With U_acv = 0, E_n = |diff| / U_ref (U in µm for translations).
            let u = if k < 3 { r.u_ref[k] / 1000.0 } else { r.u_ref[k] };
            assert!((r.e_n[k] - d[k].abs() / u).abs() < 1e-9);
        }
        println!(
            "{name}  {:8.3} {:8.3} {:8.3} {:9.3} {:9.3} {:9.3}   {:6.2} {:6.2} {:6.2} {:6.2} {:6.2} {:6.2}",
            r.diff[0],
            r.diff[1],
            r.diff[2],
            r.diff[3],
            r.diff[4],
            r.diff[5],
            r.e_n[0],
            r.e_n[1],
            r.e_n[2],
            r.e_n[3],
            r.e_n[4],
            r.e_n[5]
        );
    }
    // The same through the command line, CSV and JSON.
    let (ok, out, err) = acv(&[
        "compare",
        "--acv",
        &fx("compare/paper-acvision-implied.csv"),
        "--ref",
        &fx("compare/paper-reference.csv"),
    ]);
    assert!(ok, "{err}");
    assert_eq!(out.trim_end(), comparison_csv(&rows).trim_end());
    assert_eq!(out.lines().next().unwrap(), comparison_header().join(","));
    let (ok, out, _) = acv(&[
        "compare",
        "--json",
        "--acv",
        &fx("compare/paper-acvision-implied.csv"),
        "--ref",
        &fx("compare/paper-reference.csv"),
    ]);
    assert!(ok);
    let v: Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["rows"].as_array().unwrap().len(), 3);
    assert!((v["rows"][0]["diff"]["ry_arcsec"].as_f64().unwrap() + 546.66).abs() < 1e-9);
    assert!((v["rows"][2]["diff"]["tz_mm"].as_f64().unwrap() - 0.023).abs() < 1e-9);
    assert_eq!(v["rows"][1]["u_ref"]["tz_um"].as_f64().unwrap(), 27.411);
}

#[test]
fn normalised_error_by_hand() {
    let a = RelativeRow {
        position: "P2".into(),
        value: [1.0, 0.0, 0.0, 10.0, 0.0, 0.0],
        u_k2: [30.0, 0.0, 0.0, 3.0, 0.0, 1.0],
    };
    let r = RelativeRow {
        position: "P2".into(),
        value: [1.1, 0.0, 0.0, 6.0, 0.0, 0.0],
        u_k2: [40.0, 0.0, 0.0, 4.0, 0.0, 0.0],
    };
    let c = compare(&[a], &[r]).unwrap();
    // |−0.1 mm| / √(30² + 40²) µm = 100 / 50 = 2; |4″| / √(3² + 4²)″ = 0.8.
    assert!((c[0].e_n[0] - 2.0).abs() < 1e-12);
    assert!((c[0].e_n[3] - 0.8).abs() < 1e-12);
    assert!(c[0].e_n[1].is_nan(), "both U zero: undefined");
    assert_eq!(c[0].e_n[5], 0.0);
    let csv = comparison_csv(&c);
    let line = csv.lines().nth(1).unwrap();
    let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
    let first = header.iter().position(|h| *h == "en_tx").unwrap();
    let en: Vec<&str> = line.split(',').skip(first).take(6).collect();
    // No nest-fit verdict with a relative reference: its columns are empty.
    assert!(line.ends_with(",,"), "{line}");
    assert!((en[0].parse::<f64>().unwrap() - 2.0).abs() < 1e-12, "{line}");
    assert_eq!(&en[1..], ["", "", "0.8", "", "0.0"], "{line}");
}

#[test]
fn malformed_inputs_are_typed_errors() {
    let h = RELATIVE_HEADER.join(",");
    let row = "P2,1,2,3,4,5,6,1,1,1,1,1,1";
    for (text, want) in [
        ("a,b\n1,2\n".to_string(), "Format: x: header"),
        (format!("{h}\n"), "Format: x: no rows"),
        (format!("{h}\nP2,1,2,3,4,5,6,1,1,1,1,1\n"), "Format: x"),
        (
            format!("{h}\nP2,1,2,abc,4,5,6,1,1,1,1,1,1\n"),
            "Format: x: line 2: \"abc\" is not a number",
        ),
        (format!("{h}\nP2,1,2,3,4,5,6,1,1,-1,1,1,1\n"), "uncertainty -1 < 0"),
        (format!("{h}\nP2,1,2,3,4,5,nan,1,1,1,1,1,1\n"), "not finite"),
        (format!("{h}\n{row}\n{row}\n"), "position \"P2\" twice"),
    ] {
        let e = read_relative_csv(&text, "x").unwrap_err().to_string();
        assert!(e.contains(want), "{text}: {e}");
    }
    let one = read_relative_csv(&format!("{h}\n{row}\n"), "x").unwrap();
    let other = read_relative_csv(&format!("{h}\n{}\n", row.replace("P2", "P3")), "x").unwrap();
    assert!(compare(&one, &other).unwrap_err().to_string().starts_with("Positions"));

    let nests = SystemConfig::load(&root().join("compare/sequence/system.toml"))
        .unwrap()
        .nests;
    let nh = NESTS_HEADER.join(",");
    let e = read_nests_csv(&format!("{nh}\nP1,N1,1,2,3,0\n"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("u_um must be > 0"), "{e}");
    let e = read_nests_csv(&format!("{nh}\nP1,N1,1,2,3,30\nP1,N1,1,2,3,30\n"))
        .unwrap_err()
        .to_string();
    assert!(e.starts_with("Nests: nest \"N1\" twice"), "{e}");
    let r = read_nests_csv(&format!("{nh}\nP1,N1,1,2,3,30\nP1,N9,1,2,3,30\n")).unwrap();
    let e = reference_from_nests(&nests, &r).unwrap_err().to_string();
    assert!(e.contains("nest \"N9\" is not in the config"), "{e}");
    let r = read_nests_csv(&format!("{nh}\nP1,N1,1,2,3,30\nP1,N2,1,2,3,30\n")).unwrap();
    let e = reference_from_nests(&nests, &r).unwrap_err().to_string();
    assert!(e.contains("2 nests, need at least 3"), "{e}");
    // One position only: nothing to compare.
    let all = read_nests_csv(&read("compare/sequence/nests.csv")).unwrap();
    let p1: Vec<_> = all.iter().filter(|r| r.position == "P1").cloned().collect();
    assert!(
        reference_from_nests(&nests, &p1)
            .unwrap_err()
            .to_string()
            .starts_with("Positions")
    );

    let id = json!([[1, 0, 0], [0, 1, 0], [0, 0, 1]]);
    let cov: Vec<Vec<f64>> = (0..6)
        .map(|i| (0..6).map(|j| if i == j { 1e-6 } else { 0.0 }).collect())
        .collect();
    let good = |p: &str| json!({"position": p, "R": id, "t_mm": [0, 0, 5000], "cov_a": cov});
    assert_eq!(
        read_poses_json(&json!([good("A"), good("B")]).to_string())
            .unwrap()
            .len(),
        2
    );
    for (v, want) in [
        (json!({"a": 1}), "expected an array"),
        (json!([good("A")]), "at least one more"),
        (json!([good("A"), good("A")]), "position \"A\" twice"),
        (
            json!([good("A"), {"position": "B", "R": [[2, 0, 0], [0, 1, 0], [0, 0, 1]], "t_mm": [0, 0, 1], "cov_a": cov}]),
            "not a rotation",
        ),
        (
            json!([good("A"), {"position": "B", "R": id, "t_mm": [0, 0], "cov_a": cov}]),
            "t_mm",
        ),
        (
            json!([good("A"), {"position": "B", "R": id, "t_mm": [0, 0, 1]}]),
            "either cov_a or std_a",
        ),
        (
            json!([good("A"), {"R": id, "t_mm": [0, 0, 1], "cov_a": cov}]),
            "\"position\"",
        ),
    ] {
        let e = read_poses_json(&v.to_string()).unwrap_err().to_string();
        assert!(e.contains(want), "{v}: {e}");
    }
    let (ok, out, err) = acv(&["compare", "--acv", "/nonexistent.csv", "--ref", "/nonexistent.csv"]);
    assert!(
        !ok && out.is_empty() && err.starts_with("acv: compare: Io: /nonexistent.csv"),
        "{err}"
    );
    let (ok, _, err) = acv(&["compare", "--acv", "x.csv"]);
    assert!(!ok && err.lines().count() == 1, "{err}");
    // Nests need the config that holds their artefact-frame coordinates.
    let (ok, _, err) = acv(&["compare", "--acv", "x.csv", "--ref-nests", "n.csv"]);
    assert!(!ok && err.contains("--config") && err.lines().count() == 1, "{err}");
    // A config without nests cannot align the tracker.
    let (ok, _, err) = acv(&[
        "compare",
        "--acv",
        &fx("compare/paper-acvision-implied.csv"),
        "--ref-nests",
        &fx("compare/sequence/nests.csv"),
        "--config",
        &fx("measure/demo/system.toml"),
    ]);
    assert!(
        !ok && err.starts_with("acv: compare: Nests:") && err.contains("no [[artefact.nests]]"),
        "{err}"
    );
}

/// One position measured by the core directly (what `acv measure` will wire): spot → mirror
/// normal → chessboard → 4-DOF resection.
fn measure(cfg: &SystemConfig, ac: &Path, pg: &Path) -> (Pose, Cov6, f64) {
    let spot_frame = acv_frames::read_png(ac).unwrap();
    let board_frame = acv_frames::read_png(pg).unwrap();
    let to8 = |f: &acv_frames::Frame| f.data.iter().map(|&v| v as u8).collect::<Vec<u8>>();
    let (w, h) = (spot_frame.width as usize, spot_frame.height as usize);
    let spot = if spot_frame.bits <= 8 {
        let px = to8(&spot_frame);
        let img = ImageView::packed(&px, w, h)
            .unwrap()
            .with_bits(spot_frame.bits)
            .unwrap();
        find_spot(&img, &SpotConfig::default()).unwrap()
    } else {
        let img = ImageView::packed(&spot_frame.data, w, h)
            .unwrap()
            .with_bits(spot_frame.bits)
            .unwrap();
        find_spot(&img, &SpotConfig::default()).unwrap()
    };
    let mirror = cfg.autocollimator.reading(&spot.centre(), &spot.covariance()).unwrap();
    // The measured tilts against the rendered truth, within 5 of the spot's own standard
    // uncertainties (its Cramér–Rao bound at the estimate, far below the configured 7.5″).
    let st: acv_sim::SpotTruth =
        serde_json::from_str(&std::fs::read_to_string(ac.with_extension("truth.json")).unwrap()).unwrap();
    let (et, ep) = (mirror.theta_rad - st.tilts_rad[0], mirror.psi_rad - st.tilts_rad[1]);
    assert!(
        et.abs() <= 5.0 * mirror.sigma_theta_rad && ep.abs() <= 5.0 * mirror.sigma_psi_rad,
        "{}: tilt errors {et:e} {ep:e} rad, sigma {:e} {:e}",
        ac.display(),
        mirror.sigma_theta_rad,
        mirror.sigma_psi_rad
    );
    let (w, h) = (board_frame.width as usize, board_frame.height as usize);
    let mut scratch = vec![0.0f32; chessboard::scratch_len(w, h)];
    let mut corners = vec![Corner::default(); cfg.board.corners()];
    let det = if board_frame.bits <= 8 {
        let px = to8(&board_frame);
        let img = ImageView::packed(&px, w, h)
            .unwrap()
            .with_bits(board_frame.bits)
            .unwrap();
        chessboard::detect(&img, cfg.board, &mut scratch, &mut corners).unwrap()
    } else {
        let img = ImageView::packed(&board_frame.data, w, h)
            .unwrap()
            .with_bits(board_frame.bits)
            .unwrap();
        chessboard::detect(&img, cfg.board, &mut scratch, &mut corners).unwrap()
    };
    assert!(!det.ambiguous && det.count == 54);
    let pixels: Vec<[f64; 2]> = corners.iter().map(|c| [c.x, c.y]).collect();
    let CornerNoise::SigmaPx(sigma_px) = cfg.noise else {
        panic!("the fixtures give sigma_px")
    };
    let r = resect(
        &cfg.camera.intrinsics,
        &Correspondences::new(&cfg.points_mm, &pixels),
        Estimator::FourDof(MirrorConstraint {
            normal_artefact: cfg.mirror_normal_artefact,
            normal_camera: mirror.normal_camera,
            sigma_tilt_rad: cfg.sigma_tilt_rad,
        }),
        Start::ClosedForm,
        &ResectOptions::with_sigma(sigma_px),
    )
    .unwrap();
    (r.pose, r.covariance.frame_a, det.rms_sigma_px)
}

/// `err` (frame-A left perturbation from truth to estimate) within 5 σ of `cov`, per DOF.
fn within(what: &str, err: [f64; 6], cov: &Cov6) {
    for k in 0..6 {
        let s = cov[(k, k)].sqrt();
        assert!(err[k].abs() <= 5.0 * s, "{what}[{k}]: error {} vs sigma {s}", err[k]);
    }
}

fn pose_error(truth: &Pose, est: &Pose) -> [f64; 6] {
    let d = log_so3(&(est.r * truth.r.transpose()));
    let t = est.t_mm - truth.t_mm;
    [t.x, t.y, t.z, d.x, d.y, d.z]
}

#[test]
fn sequence_measures_and_compares_with_the_tracker() {
    let dir = root().join("compare/sequence");
    let cfg = SystemConfig::load(&dir.join("system.toml")).unwrap();
    let positions = generator::positions();
    let mut poses = Vec::new();
    let mut entries = Vec::new();
    for p in &positions {
        let n = p.name.to_lowercase();
        let (pose, cov, rms_sigma) = measure(&cfg, &dir.join(format!("{n}-ac.png")), &dir.join(format!("{n}-pg.png")));
        // The configured corner noise is the detector's own within a factor 2 on these frames.
        let CornerNoise::SigmaPx(s) = cfg.noise else {
            unreachable!()
        };
        assert!(
            rms_sigma > 0.5 * s && rms_sigma < 2.0 * s,
            "{}: corner sigma {rms_sigma}",
            p.name
        );
        let truth = p.board.pose.pose();
        let e = pose_error(&truth, &pose);
        println!(
            "{}: error tx ty tz {:+.2} {:+.2} {:+.2} um, rx ry rz {:+.3} {:+.3} {:+.3} arcsec",
            p.name,
            e[0] * 1e3,
            e[1] * 1e3,
            e[2] * 1e3,
            e[3] * ARCSEC_PER_RAD,
            e[4] * ARCSEC_PER_RAD,
            e[5] * ARCSEC_PER_RAD
        );
        within(&p.name, e, &cov);
        let rows: Vec<Vec<f64>> = (0..3).map(|i| (0..3).map(|j| pose.r[(i, j)]).collect()).collect();
        let c: Vec<Vec<f64>> = (0..6).map(|i| (0..6).map(|j| cov[(i, j)]).collect()).collect();
        entries
            .push(json!({"position": p.name, "R": rows, "t_mm": [pose.t_mm.x, pose.t_mm.y, pose.t_mm.z], "cov_a": c}));
        poses.push((pose, cov));
    }

    // ACVISION's relative transforms against the true ones.
    let truth0 = positions[0].board.pose.pose();
    for (k, p) in positions.iter().enumerate().skip(1) {
        let rel = relative_pose(&poses[0].0, &poses[0].1, &poses[k].0, &poses[k].1).unwrap();
        let true_rel = truth0.inverse().compose(&p.board.pose.pose());
        within(
            &format!("{} relative", p.name),
            pose_error(&true_rel, &rel.pose),
            &rel.cov,
        );
    }

    // The tracker: a best fit per position, then its relative transforms against the truth.
    let readings = read_nests_csv(&read("compare/sequence/nests.csv")).unwrap();
    let fits = fit_positions(&cfg.nests, &readings).unwrap();
    assert_eq!(fits.len(), 4);
    let tc = generator::tracker_from_camera();
    for ((name, f), p) in fits.iter().zip(&positions) {
        assert_eq!(name, &p.name);
        assert!(f.chi2 < 27.9, "{name}: chi2 {}", f.chi2);
        within(
            &format!("{name} tracker pose"),
            pose_error(&tc.compose(&p.board.pose.pose()), &f.pose),
            &f.cov,
        );
    }
    for k in 1..4 {
        let rel = relative_pose(&fits[0].1.pose, &fits[0].1.cov, &fits[k].1.pose, &fits[k].1.cov).unwrap();
        let true_rel = truth0.inverse().compose(&positions[k].board.pose.pose());
        within(
            &format!("{} tracker relative", fits[k].0),
            pose_error(&true_rel, &rel.pose),
            &rel.cov,
        );
    }

    // The whole comparison through the command line: poses JSON against the nests.
    let tmp = std::env::temp_dir().join(format!("acv-compare-{}.json", std::process::id()));
    std::fs::write(&tmp, Value::Array(entries).to_string()).unwrap();
    let (ok, out, err) = acv(&[
        "compare",
        "--json",
        "--acv",
        tmp.to_str().unwrap(),
        "--ref-nests",
        &fx("compare/sequence/nests.csv"),
        "--config",
        &fx("compare/sequence/system.toml"),
    ]);
    assert!(ok, "{err}");
    let v: Value = serde_json::from_str(&out).unwrap();
    let rows = v["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 3);
    let truth_rows = read_relative_csv(&read("compare/sequence/truth-relative.csv"), "truth").unwrap();
    println!("position  diff ACV - tracker (mm, arcsec) | E_n");
    for (r, t) in rows.iter().zip(&truth_rows) {
        assert_eq!(r["position"], t.position.as_str());
        let mut line = t.position.to_string();
        for (k, (d, unit, _)) in DOFS.iter().enumerate() {
            let a = r["acv"][format!("{d}_{unit}")].as_f64().unwrap();
            let diff = r["diff"][format!("{d}_{unit}")].as_f64().unwrap();
            let en = r["en"][*d].as_f64().unwrap();
            // The reported values are the true motions up to the instrument's error (mm, arcsec).
            let u = r["u_acv"][format!("{d}_{}", DOFS[k].2)].as_f64().unwrap();
            let u_mm = if k < 3 { u / 1000.0 } else { u };
            assert!(
                (a - t.value[k]).abs() <= 2.5 * u_mm,
                "{} {d}: {a} vs {}",
                t.position,
                t.value[k]
            );
            line += &format!(" {diff:+.4}");
            line += &format!("/{en:.2}");
        }
        println!("{line}");
    }
}

#[test]
fn demo_pair_measures_its_truth() {
    let dir = root().join("measure/demo");
    let manifest: Value = serde_json::from_str(&read("measure/demo/demo.json")).unwrap();
    let cfg = SystemConfig::load(&dir.join(manifest["config"].as_str().unwrap())).unwrap();
    let (pose, cov, _) = measure(
        &cfg,
        &dir.join(manifest["ac"].as_str().unwrap()),
        &dir.join(manifest["pg"].as_str().unwrap()),
    );
    let t: Value = serde_json::from_str(&read("measure/demo/truth.json")).unwrap();
    let r: Vec<Vec<f64>> = serde_json::from_value(t["R"].clone()).unwrap();
    let tm: [f64; 3] = serde_json::from_value(t["t_mm"].clone()).unwrap();
    let truth = Pose {
        r: acv_core::math::Mat3::from_fn(|i, j| r[i][j]),
        t_mm: Vec3::from(tm),
    };
    let e = pose_error(&truth, &pose);
    println!(
        "demo: error tx ty tz {:+.2} {:+.2} {:+.2} um, rx ry rz {:+.3} {:+.3} {:+.3} arcsec",
        e[0] * 1e3,
        e[1] * 1e3,
        e[2] * 1e3,
        e[3] * ARCSEC_PER_RAD,
        e[4] * ARCSEC_PER_RAD,
        e[5] * ARCSEC_PER_RAD
    );
    within("demo", e, &cov);
    assert_eq!(cfg.camera.width, 2448);
    assert!(cfg.board.uniquely_identifiable());
}

/// The tracker's rigid fit of the nests, checked per position (issue 11): on consistent seeded
/// readings the test fails at its nominal rate (at alpha = 0.05, 400 positions: Binomial(400,
/// 0.05), [7, 35] is a two-sided 1e-3 band); one nest 1 mm off (67 sigma at U = 30 um) or two
/// labels swapped fail it every time, the worst nest or the swapped pair named, and
/// `acv compare` refuses such a reference unless --keep-inconsistent.
#[test]
fn tracker_nest_fits_are_checked() {
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};
    let cfg = SystemConfig::load(&root().join("compare/sequence/system.toml")).unwrap();
    let readings = read_nests_csv(&read("compare/sequence/nests.csv")).unwrap();
    let checks = nest_checks(&cfg.nests, &readings, 1e-3).unwrap();
    assert_eq!(checks.len(), 4);
    assert!(
        checks.iter().all(|k| k.test.passes(1e-3) && k.swapped.is_none()),
        "{checks:?}"
    );
    assert!(nests_verdict(&checks).ok());

    // Seeded consistent readings about the first position's fitted pose.
    let fit = &fit_positions(&cfg.nests, &readings).unwrap()[0].1;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0xAC11_0003);
    let u_um = 30.0;
    let g = Normal::new(0.0, 0.5 * u_um / 1000.0).unwrap();
    let reading = |pos: &str, rng: &mut rand_chacha::ChaCha8Rng| -> Vec<NestReading> {
        cfg.nests
            .iter()
            .map(|n| {
                let y = fit.pose.transform(&Vec3::from(n.xyz_mm));
                NestReading {
                    position: pos.into(),
                    nest: n.name.clone(),
                    xyz_mm: [y.x + g.sample(rng), y.y + g.sample(rng), y.z + g.sample(rng)],
                    u_um,
                }
            })
            .collect()
    };
    let mut fails = 0;
    for t in 0..400 {
        let r = reading(&format!("P{t}"), &mut rng);
        fails += !nest_checks(&cfg.nests, &r, 0.05).unwrap()[0].test.passes(0.05) as usize;
    }
    assert!(
        (7..=35).contains(&fails),
        "{fails} of 400 consistent positions failed at 5 %"
    );

    let n = cfg.nests.len();
    for t in 0..20 {
        let mut r = reading("P", &mut rng);
        let bad = t % n;
        r[bad].xyz_mm[t % 3] += if t % 2 == 0 { 1.0 } else { -1.0 };
        let k = &nest_checks(&cfg.nests, &r, 1e-3).unwrap()[0];
        assert!(!k.test.passes(1e-3), "1 mm on {} passed: {k:?}", r[bad].nest);
        assert_eq!(k.worst_nest, r[bad].nest);
        let mut r = reading("P", &mut rng);
        let (a, b) = (t % n, (t / n + 1 + t % n) % n);
        if a == b {
            continue;
        }
        r[a].nest = cfg.nests[b].name.clone();
        r[b].nest = cfg.nests[a].name.clone();
        let k = &nest_checks(&cfg.nests, &r, 1e-3).unwrap()[0];
        assert!(!k.test.passes(1e-3), "swapped labels passed: {k:?}");
        let (sa, sb) = k.swapped.clone().expect("the swap is found");
        let mut found = [sa, sb];
        found.sort();
        let mut want = [cfg.nests[a].name.clone(), cfg.nests[b].name.clone()];
        want.sort();
        assert_eq!(found, want);
    }

    // The command: a nests file with one reading 1 mm off is refused, naming the test; kept
    // with --keep-inconsistent, the JSON says which position and nest.
    let mut all = readings.clone();
    let i = all.iter().position(|r| r.position == "P3" && r.nest == "N2").unwrap();
    all[i].xyz_mm[2] += 1.0;
    let dir = std::env::temp_dir().join(format!("acv-compare-nests-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let nests = dir.join("nests.csv");
    std::fs::write(&nests, write_nests_csv(&all)).unwrap();
    let args = [
        "compare",
        "--acv",
        &fx("compare/sequence/truth-relative.csv"),
        "--ref-nests",
        nests.to_str().unwrap(),
        "--config",
        &fx("compare/sequence/system.toml"),
        "--json",
    ];
    let (ok, out, err) = acv(&args);
    assert!(!ok && out.is_empty(), "{out}");
    assert!(
        err.contains("Inconsistent") && err.contains("nests:P3") && err.contains("worst nest N2"),
        "{err}"
    );
    let mut keep = args.to_vec();
    keep.push("--keep-inconsistent");
    let (ok, out, err) = acv(&keep);
    assert!(ok, "{err}");
    let v: Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["consistency"]["verdict"], "inconsistent");
    assert_eq!(v["consistency"]["tests"]["nests:P3"]["worst_nest"], "N2");
    assert_eq!(v["consistency"]["tests"]["nests:P1"]["pass"], true);
    // The CSV carries the verdict too: per row its position's fit p-value, and the verdict.
    let csv_args: Vec<&str> = keep.iter().copied().filter(|a| *a != "--json").collect();
    let (ok, out, err) = acv(&csv_args);
    assert!(ok, "{err}");
    let header: Vec<&str> = out.lines().next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let (pc, vc) = (col("nests_p_value"), col("consistency"));
    for line in out.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        assert_eq!(f[vc], "inconsistent", "{line}");
        let p: f64 = f[pc].parse().unwrap();
        assert_eq!(p < 1e-3, f[0] == "P3", "{line}");
    }
}

/// The calibration is common to all positions: with `acv measure`'s calibration Jacobian on
/// every entry, its share cancels in a relative motion as the physics says. A focal-length
/// error of 0.05 % scales both poses' distance (5 m: 2.5 mm each, fully correlated) and a 10 mm
/// lateral motion by the same factor (5 µm): the motion's tz then carries only the two
/// statistical parts (1 µm each: √2 µm), its tx the 5 µm scale error with them (√27 µm), where
/// independent positions would give tz √2 × 2.5 mm.
#[test]
fn common_calibration_cancels_in_relative_motion() {
    let id = json!([[1, 0, 0], [0, 1, 0], [0, 0, 1]]);
    let stat_mm2 = 1e-6;
    let entry = |p: &str, t: [f64; 3], g_um: [f64; 3], with: bool| {
        let mut cov = [[0.0; 6]; 6];
        for i in 0..6 {
            for j in 0..6 {
                let gi = if i < 3 { g_um[i] / 1000.0 } else { 0.0 };
                let gj = if j < 3 { g_um[j] / 1000.0 } else { 0.0 };
                // Statistical: 1 µm per coordinate, 0.002 arcsec per rotation (so that the
                // 10 mm lever of the rotations adds nothing visible to the motion's U).
                let stat = if i < 3 { stat_mm2 } else { 1e-16 };
                cov[i][j] = gi * gj + if i == j { stat } else { 0.0 };
            }
        }
        let mut v = json!({"position": p, "R": id, "t_mm": t, "cov_a": cov});
        if with {
            v["calibration_jacobian"] = json!({
                "sources": ["camera_intrinsics/fx"],
                "a": [[g_um[0], g_um[1], g_um[2], 0.0, 0.0, 0.0]],
                "b": [[0.0, 0.0, 0.0, 0.0, 0.0, 0.0]],
            });
        }
        v
    };
    let eps = 5e-4;
    let a = |with| entry("A", [0.0, 0.0, 5000.0], [0.0, 0.0, 5000.0 * eps * 1000.0], with);
    let b = |with| {
        entry(
            "B",
            [10.0, 0.0, 5000.0],
            [10.0 * eps * 1000.0, 0.0, 5000.0 * eps * 1000.0],
            with,
        )
    };
    let common = relatives_from_poses(&read_poses_json(&json!([a(true), b(true)]).to_string()).unwrap()).unwrap();
    let indep = relatives_from_poses(&read_poses_json(&json!([a(false), b(false)]).to_string()).unwrap()).unwrap();
    let u = |r: &RelativeRow, k: usize| r.u_k2[k] / 2.0;
    let s = (2.0f64).sqrt();
    assert!(
        (u(&common[0], 2) / s - 1.0).abs() < 1e-6,
        "tz common {}",
        u(&common[0], 2)
    );
    assert!(
        (u(&common[0], 0) / 27f64.sqrt() - 1.0).abs() < 1e-6,
        "tx common {}",
        u(&common[0], 0)
    );
    let tz_indep = (2.0 * (2500.0f64.powi(2) + 1.0)).sqrt();
    assert!(
        (u(&indep[0], 2) / tz_indep - 1.0).abs() < 1e-6,
        "tz independent {}",
        u(&indep[0], 2)
    );
    // A calibration on some entries only (or other sources) is refused, not guessed.
    let e = read_poses_json(&json!([a(true), b(false)]).to_string())
        .unwrap_err()
        .to_string();
    assert!(e.contains("calibration_jacobian sources differ"), "{e}");
    let mut other = b(true);
    other["calibration_jacobian"]["sources"] = json!(["camera_intrinsics/fy"]);
    let e = read_poses_json(&json!([a(true), other]).to_string())
        .unwrap_err()
        .to_string();
    assert!(e.contains("calibration_jacobian sources differ"), "{e}");
}
