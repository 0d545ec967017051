//! `acv calibrate camera --plots DIR`: the four figures are written as SVG on the real set with a
//! published calibration (`../shared/data/boofcv_sony_dsc_hx5v_640x480`, SKIPPED when absent),
//! and they draw what the report says (one residual vector per corner, the coverage per view).

mod common;

use std::path::Path;

use common::acv;

#[test]
fn plots_are_written() {
    let d = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/boofcv_sony_dsc_hx5v_640x480");
    if !d.is_dir() {
        eprintln!("SKIPPED: ../shared/data not present (the photographs are not shipped)");
        return;
    }
    let mut files: Vec<String> = std::fs::read_dir(&d)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "jpg"))
        .map(|p| p.display().to_string())
        .collect();
    files.sort();
    let dir = std::env::temp_dir().join(format!("acv-calib-plots-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let mut args = vec![
        "calibrate".to_string(),
        "camera".into(),
        "--board".into(),
        "6x4".into(),
        "--square-mm".into(),
        "30".into(),
        "--fix-k3".into(),
        "--json".into(),
        "--plots".into(),
        dir.display().to_string(),
    ];
    args.extend(files);
    let a: Vec<&str> = args.iter().map(String::as_str).collect();
    let (ok, out, err) = acv(&a);
    assert!(ok, "{err}");
    let j: serde_json::Value = serde_json::from_str(&out).unwrap();
    let corners = j["corners_used"].as_u64().unwrap() + j["corners_rejected"].as_u64().unwrap();
    let views = j["views_used"].as_array().unwrap().len();
    for f in [
        "residuals.svg",
        "residual_hist.svg",
        "coverage.svg",
        "uncertainty_map.svg",
    ] {
        let text = std::fs::read_to_string(dir.join(f)).unwrap_or_else(|e| panic!("{f}: {e}"));
        assert!(text.starts_with("<svg") && text.trim_end().ends_with("</svg>"), "{f}");
    }
    let res = std::fs::read_to_string(dir.join("residuals.svg")).unwrap();
    // The vectors are the blue (used) and red (not used) polylines; the mesh is grey.
    let count = |colour: &str| {
        res.split("<polyline")
            .skip(1)
            .filter(|e| e.split('>').next().unwrap_or("").to_ascii_uppercase().contains(colour))
            .count() as u64
    };
    let used = j["corners_used"].as_u64().unwrap();
    assert_eq!(count("#0000FF"), used, "one vector per used corner");
    assert!(count("#FF0000") >= j["corners_rejected"].as_u64().unwrap());
    assert!(count("#0000FF") + count("#FF0000") >= corners);
    let cov = std::fs::read_to_string(dir.join("coverage.svg")).unwrap();
    assert!(cov.matches("<circle").count() as u64 >= used);
    assert!(views >= 10);
    std::fs::remove_dir_all(&dir).ok();
}
