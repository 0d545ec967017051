//! Arbitrary bytes as a `system.toml`: parsing and validation must never panic; a file that
//! parses must write back to TOML that parses to the same file; a file that validates must
//! give the core finite, usable values (the guarantees `acv measure` relies on).
#![no_main]
use std::path::Path;

use acvision::config::{CornerNoise, SystemFile};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    let Ok(file) = SystemFile::parse(text) else { return };
    let written = file.to_toml();
    let again = SystemFile::parse(&written).expect("to_toml output parses");
    assert_eq!(again.to_toml(), written, "a parsed file round-trips through TOML");
    // Relative camera and points files resolve against a folder that does not exist.
    let Ok(c) = file.resolve(Path::new("acv-fuzz-no-such-dir")) else {
        return;
    };
    let k = c.camera.intrinsics;
    assert!(k.validate().is_ok(), "validated intrinsics are usable");
    assert!(c.camera.width > 0 && c.camera.height > 0);
    assert!(
        (c.mirror_normal_artefact.norm() - 1.0).abs() < 1e-12,
        "the normal is unit"
    );
    assert!(c.mirror_normal_artefact.z < 0.0, "the normal faces the camera");
    assert!(c.sigma_tilt_rad.is_finite() && c.sigma_tilt_rad > 0.0);
    assert_eq!(c.points_mm.len(), c.board.cols * c.board.rows);
    assert!(c.points_mm.iter().flatten().all(|v| v.is_finite()));
    assert!(c.nests.iter().all(|n| n.xyz_mm.iter().all(|v| v.is_finite())));
    if let CornerNoise::SigmaPx(s) = c.noise {
        assert!(s.is_finite() && s > 0.0);
    }
});
