//! `acv measure`'s main job through the library, without a process: the bundled demo measured
//! by `acvision::measure::measure_demo`, checked against `fixtures/measure/demo/truth.json`
//! with the bounds of `tests/measure_cli.rs` (every DOF within its U at k = 2 in both frames,
//! the tilts within 5 of the spot's own statistical σ; see there for why).

use std::path::Path;

use acv_core::conventions::ARCSEC_PER_RAD;
use acv_core::math::{Mat3, Vec3};
use acv_core::pose::Pose;
use acv_core::uncertainty::pose_difference;
use acvision::measure::{ModeArg, measure_demo};
use acvision::report::{STD_KEYS, u_k2};
use serde_json::Value;

mod common;
use common::pose_errors as errors;

/// The truth file read here, not by the library's reader.
fn truth_file() -> (Pose, f64, f64) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/measure/demo/truth.json");
    let t: Value = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    let mut r = Mat3::zeros();
    for i in 0..3 {
        for j in 0..3 {
            r[(i, j)] = t["R"][i][j].as_f64().unwrap();
        }
    }
    let v = |k: usize| t["t_mm"][k].as_f64().unwrap();
    let pose = Pose {
        r,
        t_mm: Vec3::new(v(0), v(1), v(2)),
    };
    (
        pose,
        t["theta_arcsec"].as_f64().unwrap(),
        t["psi_arcsec"].as_f64().unwrap(),
    )
}

#[test]
fn demo_measured_by_the_library_is_within_u() {
    let (o, truth) = measure_demo(ModeArg::FOUR_DOF).expect("the demo measures");
    let (t_pose, theta, psi) = truth_file();
    assert_eq!(truth.pose, t_pose, "the library reads the truth file as written");
    let m = &o.m;
    assert_eq!(m.board.count, 54);
    let cov = m.covariance();
    let (ua, ub) = (u_k2(&cov.frame_a), u_k2(&cov.frame_b));
    let (ea, eb) = errors(m.pose(), &t_pose);
    let d = pose_difference(m.pose(), &t_pose);
    let (da, db) = (d.frame_a, d.frame_b);
    for k in 0..6 {
        assert!(
            ea[k].abs() <= ua[k],
            "frame A {}: error {} > U {}",
            STD_KEYS[k],
            ea[k],
            ua[k]
        );
        assert!(
            eb[k].abs() <= ub[k],
            "frame B {}: error {} > U {}",
            STD_KEYS[k],
            eb[k],
            ub[k]
        );
        assert!(
            (da[k] - ea[k]).abs() <= 1e-6 * (1.0 + ea[k].abs()),
            "diff_a {}",
            STD_KEYS[k]
        );
        assert!(
            (db[k] - eb[k]).abs() <= 1e-6 * (1.0 + eb[k].abs()),
            "diff_b {}",
            STD_KEYS[k]
        );
    }
    let dth = m.tilts.theta_rad * ARCSEC_PER_RAD - theta;
    let dps = m.tilts.psi_rad * ARCSEC_PER_RAD - psi;
    let (st, sp) = (
        m.tilts.sigma_theta_rad * ARCSEC_PER_RAD,
        m.tilts.sigma_psi_rad * ARCSEC_PER_RAD,
    );
    assert!(
        dth.abs() <= 5.0 * st && dps.abs() <= 5.0 * sp,
        "tilts {dth}, {dps} vs sigma {st}, {sp}"
    );
}
