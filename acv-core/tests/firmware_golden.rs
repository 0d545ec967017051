//! Host side of the firmware golden check: the host solves the golden cases of
//! `fixtures/golden/cases.rs` and its output must equal `fixtures/golden/expected.txt` bit for
//! bit. The firmware (`firmware/`, run by `firmware/run.sh` under QEMU) solves the same cases on
//! a Cortex-M4 and checks its output against the same file, so host == file == firmware.
//!
//! After an intended numerical change, regenerate the file with
//! `ACV_BLESS_GOLDEN=1 cargo test -p acv-core --test firmware_golden` (and rerun the firmware).

#[allow(dead_code)]
mod golden {
    include!("../../fixtures/golden/cases.rs");
}

use acv_core::rotation::angle_between;
use acv_core::uncertainty::standard_uncertainties;

const EXPECTED: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../fixtures/golden/expected.txt");

/// Decode the hex words of a line into numbers, for a readable failure message.
fn decode(line: &str) -> String {
    line.split_whitespace()
        .map(|w| match u64::from_str_radix(w, 16) {
            Ok(b) if w.len() == 16 => format!("{:e}", f64::from_bits(b)),
            _ => w.to_string(),
        })
        .collect::<Vec<_>>()
        .join(" ")
}

fn host_lines() -> String {
    let mut s = String::new();
    let n = golden::write_all(&mut s).unwrap_or_else(|e| panic!("golden case failed on the host: {e:?}\n{s}"));
    assert_eq!(n, golden::N_CASES);
    s
}

#[test]
fn host_results_equal_the_committed_golden_file() {
    let host = host_lines();
    if std::env::var_os("ACV_BLESS_GOLDEN").is_some() {
        std::fs::write(EXPECTED, &host).expect("write expected.txt");
    }
    let file = std::fs::read_to_string(EXPECTED)
        .expect("fixtures/golden/expected.txt missing: run with ACV_BLESS_GOLDEN=1 to create it");
    let (h, f): (Vec<_>, Vec<_>) = (host.lines().collect(), file.lines().collect());
    for (i, (a, b)) in h.iter().zip(f.iter()).enumerate() {
        assert_eq!(
            a,
            b,
            "line {} differs\n host: {}\n file: {}",
            i + 1,
            decode(a),
            decode(b)
        );
    }
    assert_eq!(
        h.len(),
        f.len(),
        "line count differs (host {}, file {})",
        h.len(),
        f.len()
    );
    assert_eq!(host, file, "byte-level difference (line endings?)");
}

/// The golden results are not just reproducible but right: each case recovers its true pose
/// within a few reported standard uncertainties, with a plausible RMS for 0.05 px noise.
#[test]
fn golden_results_are_sane() {
    for id in 0..golden::N_CASES {
        let case = golden::build_case(id).unwrap();
        let r = golden::solve(&case).unwrap_or_else(|e| panic!("{}: {e:?}", case.name));
        let std = standard_uncertainties(&r.covariance.frame_a);
        let dt = r.pose.t_mm - case.truth.t_mm;
        for k in 0..3 {
            let s_mm = std.t_um[k] / 1000.0;
            assert!(
                dt[k].abs() < 5.0 * s_mm,
                "{}: t[{k}] off by {} mm, std {s_mm}",
                case.name,
                dt[k]
            );
        }
        let max_rot_std = std.r_arcsec.iter().cloned().fold(0.0, f64::max) / 206_264.8;
        let ang = angle_between(&r.pose.r, &case.truth.r);
        assert!(
            ang < 5.0 * 3f64.sqrt() * max_rot_std,
            "{}: rotation off by {ang} rad",
            case.name
        );
        assert!(
            r.rms_px > 0.02 && r.rms_px < 0.1,
            "{}: rms {} px for 0.05 px noise",
            case.name,
            r.rms_px
        );
        assert!(r.termination.converged());
    }
    assert!(golden::build_case(golden::N_CASES).is_none());
}
