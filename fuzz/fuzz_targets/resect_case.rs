//! Arbitrary bytes as an `acv resect` case file: parsing and solving must never panic, and a
//! successful solve must be a real fit.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    let Ok(case) = acvision::resect::parse_case(text) else {
        return;
    };
    if let Ok(r) = acvision::resect::solve(&case) {
        assert!(r.pose.is_finite());
        assert!(r.termination.converged());
        let _ = acvision::report::resection_json(&r).to_string();
    }
});
