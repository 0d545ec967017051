//! Arbitrary bytes as the inputs of `acv compare` (relative CSV, poses JSON, tracker nests CSV):
//! reading and comparing must never panic; what is accepted round-trips through the writers and
//! every comparison entry is finite (E_n non-negative where it is defined).
#![no_main]
use acvision::compare::{
    compare, read_nests_csv, read_poses_json, read_relative_csv, relatives_from_poses, write_nests_csv,
    write_relative_csv,
};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    if let Ok(rows) = read_relative_csv(text, "fuzz") {
        let back = read_relative_csv(&write_relative_csv(&rows), "fuzz").expect("written CSV reads");
        assert_eq!(back, rows, "relative CSV round trip");
        if let Ok(cmp) = compare(&rows, &rows) {
            for c in &cmp {
                assert!(
                    c.diff.iter().all(|d| *d == 0.0),
                    "a side compared with itself differs by 0"
                );
                for k in 0..6 {
                    let both_zero = c.u_acv[k] == 0.0 && c.u_ref[k] == 0.0;
                    assert!(
                        if both_zero { c.e_n[k].is_nan() } else { c.e_n[k] == 0.0 },
                        "E_n of a self-comparison"
                    );
                }
            }
            let _ = acvision::compare::comparison_json(&cmp).to_string();
        }
    }
    if let Ok(readings) = read_nests_csv(text) {
        let back = read_nests_csv(&write_nests_csv(&readings)).expect("written nests CSV reads");
        assert_eq!(
            write_nests_csv(&back),
            write_nests_csv(&readings),
            "nests CSV round trip"
        );
    }
    if let Ok(poses) = read_poses_json(text)
        && let Ok(rel) = relatives_from_poses(&poses)
    {
        for r in &rel {
            assert!(
                r.value.iter().chain(r.u_k2.iter()).all(|v| v.is_finite()),
                "finite relative transform"
            );
        }
    }
});
