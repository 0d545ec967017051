//! OpenCV FileStorage and ROS camera_info YAML: files written by OpenCV 4 and 5 themselves, the
//! ROS layout, round trips through the writers, every refusal, and the `acv camera` commands.

use std::path::{Path, PathBuf};
use std::process::Command;

use acv_core::camera::Camera;
use acvision::camera_files::{
    CameraFormat, detect_format, parse_camera, parse_opencv, parse_ros, read_camera_file, write_opencv, write_ros,
};
use acvision::config::camera_section_toml;

fn data(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/camera")
        .join(name)
}

/// The camera of every file in tests/data/camera (see its README).
fn expected() -> Camera {
    acvision::camera_files::camera_from_parts(
        2448,
        2048,
        [14492.75, 14480.25, 1223.5, 1021.75],
        [-0.08, 0.125, 0.00015, -0.00025, 0.0375],
    )
    .unwrap()
}

#[test]
fn files_written_by_opencv_read_exactly() {
    // OpenCV writes 17 significant digits, so the doubles come back bit for bit.
    for f in ["opencv4.yaml", "opencv5.yaml"] {
        let text = std::fs::read_to_string(data(f)).unwrap();
        assert_eq!(detect_format(&text).unwrap(), CameraFormat::Opencv, "{f}");
        assert_eq!(parse_opencv(&text).unwrap(), expected(), "{f}");
        assert_eq!(read_camera_file(&data(f), None).unwrap(), expected(), "{f}");
    }
    assert!(
        std::fs::read_to_string(data("opencv4.yaml"))
            .unwrap()
            .starts_with("%YAML:1.0\n")
    );
}

#[test]
fn ros_camera_info_reads() {
    let text = std::fs::read_to_string(data("ros_camera_info.yaml")).unwrap();
    assert_eq!(detect_format(&text).unwrap(), CameraFormat::Ros);
    assert_eq!(parse_ros(&text).unwrap(), expected());
}

#[test]
fn writers_round_trip_exactly() {
    let c = expected();
    assert_eq!(parse_opencv(&write_opencv(&c)).unwrap(), c);
    assert_eq!(parse_ros(&write_ros(&c, "acv pg/1")).unwrap(), c);
    assert_eq!(parse_camera(&write_ros(&c, "acv"), None).unwrap(), c);
    assert_eq!(parse_camera(&write_opencv(&c), None).unwrap(), c);
    // The [camera] TOML section reads back as the same camera.
    let toml = camera_section_toml(&c);
    #[derive(serde::Deserialize)]
    struct W {
        camera: acvision::config::CameraSection,
    }
    let w: W = toml::from_str(&toml).unwrap();
    assert_eq!(w.camera.inline_camera().unwrap(), c);
}

#[test]
fn floats_are_yaml_1_1_floats_and_exact() {
    use acvision::camera_files::yaml_float;
    for (x, want) in [
        (1e-5, "1.0e-5"),
        (1.5e16, "1.5e+16"),
        (-2.5e-7, "-2.5e-7"),
        (0.0, "0.0"),
        (14492.753623188406, "14492.753623188406"),
    ] {
        assert_eq!(yaml_float(x), want);
        assert_eq!(yaml_float(x).parse::<f64>().unwrap(), x);
    }
    let mut c = expected();
    c.intrinsics.p1 = 1e-5;
    c.intrinsics.k3 = -3e-17;
    let y = write_ros(&c, "x");
    assert!(y.contains("1.0e-5") && y.contains("-3.0e-17"), "{y}");
    assert_eq!(parse_ros(&y).unwrap(), c);
    assert_eq!(parse_opencv(&write_opencv(&c)).unwrap(), c);
}

#[test]
fn refusals_are_typed() {
    let good = write_opencv(&expected());
    let cases: Vec<(String, &str)> = vec![
        ("".into(), "Yaml"),
        ("- 1\n- 2\n".into(), "Yaml: the top level"),
        ("image_width: [\n".into(), "Yaml"),
        (good.replace("image_width: 2448\n", ""), "Missing: key \"image_width\""),
        (
            good.replace("image_width: 2448", "image_width: -4"),
            "Invalid: image_width",
        ),
        (
            good.replace("image_height: 2048", "image_height: 0"),
            "Invalid: image_height",
        ),
        (
            good.replace("   dt: d\n   data: [ 14492.75", "   dt: u\n   data: [ 14492.75"),
            "Invalid: camera_matrix.dt",
        ),
        (
            good.replace("14492.75, 0.0, 1223.5", "14492.75, 3.0, 1223.5"),
            "Invalid: camera_matrix must be [fx 0 cx",
        ),
        (
            good.replace("0.0, 0.0, 1.0 ]", "0.0, 0.0, 2.0 ]"),
            "Invalid: camera_matrix must be [fx 0 cx",
        ),
        (
            good.replace("14492.75, 0.0, 1223.5", "-14492.75, 0.0, 1223.5"),
            "Camera: NotPositive: camera.fx",
        ),
        (
            good.replace("14492.75, 0.0, 1223.5", "abc, 0.0, 1223.5"),
            "Invalid: camera_matrix.data[0]",
        ),
        (
            good.replace("   rows: 3\n   cols: 3", "   rows: 3\n   cols: 4"),
            "Invalid: camera_matrix: 9 values for 3x4",
        ),
        (
            good.replace("   rows: 1\n   cols: 5", "   rows: 1\n   cols: 3")
                .replace("[ -0.08, 0.125, 0.00015, -0.00025, 0.0375 ]", "[ 0.0, 0.0, 0.0 ]"),
            "Camera: Distortion: 3 coefficients",
        ),
        (
            good.replace("distortion_coefficients", "dist_coeffs"),
            "Missing: key \"distortion_coefficients\"",
        ),
    ];
    for (text, want) in &cases {
        let e = parse_opencv(text).unwrap_err().to_string();
        assert!(e.starts_with(want), "want {want:?}, got {e:?} for\n{text}");
    }
    let ros = write_ros(&expected(), "x");
    for (text, want) in [
        (
            ros.replace("plumb_bob", "equidistant"),
            "Invalid: distortion_model \"equidistant\"",
        ),
        (
            ros.replace("distortion_model: plumb_bob\n", ""),
            "Missing: key \"distortion_model\"",
        ),
        (
            ros.replace("  rows: 1\n  cols: 5", "  rows: 1\n  cols: 4").replace(
                "[-0.08, 0.125, 0.00015, -0.00025, 0.0375]",
                "[-0.08, 0.125, 0.00015, -0.00025]",
            ),
            "Invalid: plumb_bob with 4",
        ),
    ] {
        let e = parse_ros(&text).unwrap_err().to_string();
        assert!(e.starts_with(want), "want {want:?}, got {e:?}");
    }
    assert!(
        detect_format("image_width: 3\n")
            .unwrap_err()
            .to_string()
            .starts_with("UnknownFormat")
    );
    let e = read_camera_file(Path::new("/nonexistent.yaml"), None)
        .unwrap_err()
        .to_string();
    assert!(e.starts_with("Io: /nonexistent.yaml"), "{e}");
}

fn acv(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_acv")).args(args).output().unwrap();
    (
        out.status.success(),
        String::from_utf8(out.stdout).unwrap(),
        String::from_utf8(out.stderr).unwrap(),
    )
}

#[test]
fn cli_import_and_export() {
    let (ok, out, err) = acv(&["camera", "import", data("opencv4.yaml").to_str().unwrap()]);
    assert!(ok, "{err}");
    assert!(out.starts_with("[camera]\nwidth = 2448\n"), "{out}");
    assert_eq!(out.trim_end(), camera_section_toml(&expected()).trim_end());
    let (ok, out2, _) = acv(&[
        "camera",
        "import",
        "--format",
        "ros",
        data("ros_camera_info.yaml").to_str().unwrap(),
    ]);
    assert!(ok);
    assert_eq!(out, out2);

    // Export from a system.toml whose [camera] is the imported section.
    let dir = std::env::temp_dir().join(format!("acv-camera-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let cfg = dir.join("system.toml");
    std::fs::write(
        &cfg,
        format!(
            "{out}\n[autocollimator]\nfocal_px = 14492.75\nzero_px = [1223.5, 1023.5]\nsigma_arcsec = 7.5\n\
             [artefact]\ncols = 9\nrows = 6\nsquare_mm = 30.0\nmirror_normal = [0.0, 0.0, -1.0]\n[noise]\nsigma_px = 0.05\n"
        ),
    )
    .unwrap();
    for (fmt, parse) in [
        (
            "opencv",
            parse_opencv as fn(&str) -> Result<Camera, acvision::camera_files::CameraFileError>,
        ),
        ("ros", parse_ros),
    ] {
        let (ok, y, err) = acv(&["camera", "export", "--config", cfg.to_str().unwrap(), "--format", fmt]);
        assert!(ok, "{err}");
        assert_eq!(parse(&y).unwrap(), expected(), "{fmt}");
    }
    let (ok, out, err) = acv(&["camera", "import", "/nonexistent.yaml"]);
    assert!(!ok && out.is_empty());
    assert!(
        err.starts_with("acv: camera import: Io: /nonexistent.yaml") && err.lines().count() == 1,
        "{err}"
    );
}
