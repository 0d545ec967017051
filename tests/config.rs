//! `system.toml`: every validation error, the conversion into the core's types, a round trip,
//! the points file and camera files referenced from the config.

use std::path::{Path, PathBuf};

use acv_core::chessboard::Board;
use acvision::config::{ConfigError, CornerNoise, SystemConfig, SystemFile, points_csv, read_points_file};

const GOOD: &str = r#"
[camera]
width = 2448
height = 2048
fx = 14492.75
fy = 14480.25
cx = 1223.5
cy = 1021.75
dist = [-0.08, 0.125, 0.00015, -0.00025, 0.0375]

[autocollimator]
focal_px = 14500.0
zero_px = [1220.25, 1025.5]
coupling = [[1.001, 0.002], [-0.001, 0.999]]
boresight_rotation_vector_rad = [0.0001, -0.0002, 0.0003]
sigma_arcsec = 7.5

[artefact]
cols = 9
rows = 6
square_mm = 30.0
mirror_normal = [0.0, 0.0, -1.0]

[[artefact.nests]]
name = "N1"
xyz_mm = [-170.0, -120.0, -12.7]
[[artefact.nests]]
name = "N2"
xyz_mm = [170.0, -120.0, -12.7]
[[artefact.nests]]
name = "N3"
xyz_mm = [0.0, 130.0, -12.7]

[noise]
sigma_px = 0.05
"#;

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("acv-config-test-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
}

fn load(text: &str) -> Result<SystemConfig, ConfigError> {
    SystemConfig::from_toml(text, Path::new("."))
}

/// `GOOD` with one line replaced (the replaced text must occur).
fn with(from: &str, to: &str) -> String {
    assert!(GOOD.contains(from), "{from}");
    GOOD.replacen(from, to, 1)
}

fn err(text: &str) -> String {
    match load(text) {
        Ok(_) => panic!("accepted:\n{text}"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn good_config_converts_to_the_core_types() {
    let c = load(GOOD).unwrap();
    assert_eq!((c.camera.width, c.camera.height), (2448, 2048));
    let k = c.camera.intrinsics;
    assert_eq!([k.fx, k.fy, k.cx, k.cy], [14492.75, 14480.25, 1223.5, 1021.75]);
    assert_eq!(
        [k.k1, k.k2, k.p1, k.p2, k.k3],
        [-0.08, 0.125, 0.00015, -0.00025, 0.0375]
    );
    let a = c.autocollimator;
    assert_eq!(a.focal_px, 14500.0);
    assert_eq!([a.zero_px.x, a.zero_px.y], [1220.25, 1025.5]);
    assert_eq!(a.coupling[(0, 1)], 0.002);
    assert_eq!(a.coupling[(1, 0)], -0.001);
    let w = acv_core::rotation::log_so3(&a.boresight);
    assert!((w - acv_core::math::Vec3::new(0.0001, -0.0002, 0.0003)).norm() < 1e-15);
    assert!((c.sigma_tilt_arcsec() - 7.5).abs() < 1e-12);
    assert_eq!(c.board, Board::new(9, 6));
    assert_eq!(c.points_mm.len(), 54);
    // Row-major (j, i) with the core's pinned frame: corner (0, 0) at (-120, -75), (8, 5) at (120, 75).
    assert_eq!(c.points_mm[0], [-120.0, -75.0, 0.0]);
    assert_eq!(c.points_mm[1], [-90.0, -75.0, 0.0]);
    assert_eq!(c.points_mm[53], [120.0, 75.0, 0.0]);
    for j in 0..6 {
        for i in 0..9 {
            assert_eq!(c.points_mm[j * 9 + i], c.board.corner_mm(i, j, 30.0));
        }
    }
    assert_eq!(c.mirror_normal_artefact, acv_core::math::Vec3::new(0.0, 0.0, -1.0));
    assert_eq!(c.nests.len(), 3);
    assert_eq!(c.nests[2].xyz_mm, [0.0, 130.0, -12.7]);
    assert_eq!(c.noise, CornerNoise::SigmaPx(0.05));
}

#[test]
fn round_trip_through_toml_is_exact() {
    let f = SystemFile::parse(GOOD).unwrap();
    let text = f.to_toml();
    let g = SystemFile::parse(&text).unwrap();
    assert_eq!(f, g);
    assert_eq!(f.resolve(Path::new(".")).unwrap(), g.resolve(Path::new(".")).unwrap());
    // Optional parts left out stay out, and defaults are the documented ones.
    let minimal = with("coupling = [[1.001, 0.002], [-0.001, 0.999]]\n", "")
        .replace("boresight_rotation_vector_rad = [0.0001, -0.0002, 0.0003]\n", "");
    let m = load(&minimal).unwrap();
    assert_eq!(m.autocollimator.coupling, acv_core::nalgebra::Matrix2::identity());
    assert_eq!(m.autocollimator.boresight, acv_core::math::Mat3::identity());
    let text = SystemFile::parse(&minimal).unwrap().to_toml();
    assert!(!text.contains("coupling") && !text.contains("boresight"), "{text}");
}

#[test]
fn estimate_noise_and_four_distortion_terms() {
    let c = load(&with("sigma_px = 0.05", "sigma_px = \"estimate\"")).unwrap();
    assert_eq!(c.noise, CornerNoise::Estimate);
    let c = load(&with(
        "dist = [-0.08, 0.125, 0.00015, -0.00025, 0.0375]",
        "dist = [-0.08, 0.125, 0.00015, -0.00025]",
    ))
    .unwrap();
    assert_eq!(c.camera.intrinsics.k3, 0.0);
    // OpenCV's 8-term vector with zero rational terms is the same camera.
    let c = load(&with(
        "dist = [-0.08, 0.125, 0.00015, -0.00025, 0.0375]",
        "dist = [-0.08, 0.125, 0.00015, -0.00025, 0.0375, 0.0, 0.0, 0.0]",
    ))
    .unwrap();
    assert_eq!(c.camera.intrinsics.k3, 0.0375);
}

#[test]
fn mirror_normal_is_normalised_within_tolerance_only() {
    let c = load(&with(
        "mirror_normal = [0.0, 0.0, -1.0]",
        "mirror_normal = [0.0017, 0.0, -0.9995]",
    ))
    .unwrap();
    let n = c.mirror_normal_artefact;
    assert!((n.norm() - 1.0).abs() < 1e-15);
    assert!((n.x / n.z - 0.0017 / -0.9995).abs() < 1e-15);
    for (bad, what) in [
        ("[0.0, 0.0, 0.0]", "zero"),
        ("[0.0, 0.0, -2.0]", "differs from 1"),
        ("[0.1, 0.0, -1.0]", "differs from 1"),
        ("[0.0, 0.0, 1.0]", "z must be < 0"),
        ("[1.0, 0.0, 0.0]", "z must be < 0"),
    ] {
        let e = err(&with("[0.0, 0.0, -1.0]", bad));
        assert!(e.starts_with("MirrorNormal") && e.contains(what), "{bad}: {e}");
    }
}

#[test]
fn every_invalid_value_is_a_typed_error() {
    let cases: &[(&str, &str, &str)] = &[
        ("fx = 14492.75", "fx = 0.0", "NotPositive: camera.fx"),
        ("fx = 14492.75", "fx = -5.0", "NotPositive: camera.fx"),
        ("fy = 14480.25", "fy = nan", "NonFinite: camera.fy"),
        ("cx = 1223.5", "cx = inf", "NonFinite: camera.cx"),
        ("width = 2448", "width = 0", "NotPositive: camera.width"),
        ("height = 2048", "height = -3", "Syntax"),
        (
            "dist = [-0.08, 0.125, 0.00015, -0.00025, 0.0375]",
            "dist = [-0.08, 0.125, 0.0]",
            "Distortion: 3 coefficients",
        ),
        (
            "dist = [-0.08, 0.125, 0.00015, -0.00025, 0.0375]",
            "dist = [-0.08, 0.125, 0.0, 0.0, 0.0, 0.01, 0.0, 0.0]",
            "Distortion: coefficient 5",
        ),
        (
            "dist = [-0.08, 0.125, 0.00015, -0.00025, 0.0375]",
            "dist = [nan, 0.0, 0.0, 0.0]",
            "Distortion",
        ),
        (
            "focal_px = 14500.0",
            "focal_px = 0.0",
            "NotPositive: autocollimator.focal_px",
        ),
        (
            "zero_px = [1220.25, 1025.5]",
            "zero_px = [1220.25, nan]",
            "NonFinite: autocollimator.zero_px",
        ),
        (
            "coupling = [[1.001, 0.002], [-0.001, 0.999]]",
            "coupling = [[1.0, 2.0], [0.5, 1.0]]",
            "Autocollimator: SingularCoupling",
        ),
        (
            "coupling = [[1.001, 0.002], [-0.001, 0.999]]",
            "coupling = [[1.0, 0.0]]",
            "Syntax",
        ),
        (
            "boresight_rotation_vector_rad = [0.0001, -0.0002, 0.0003]",
            "boresight_rotation_vector_rad = [0.0, inf, 0.0]",
            "NonFinite: autocollimator.boresight",
        ),
        (
            "sigma_arcsec = 7.5",
            "sigma_arcsec = 0.0",
            "NotPositive: autocollimator.sigma_arcsec",
        ),
        ("sigma_arcsec = 7.5", "sigma_arcsec = -1.0", "NotPositive"),
        ("cols = 9", "cols = 1", "Board: artefact.cols = 1"),
        ("rows = 6", "rows = 0", "Board: artefact.rows = 0"),
        ("rows = 6", "rows = 33", "Board: artefact.rows = 33"),
        ("square_mm = 30.0", "square_mm = 0.0", "NotPositive: artefact.square_mm"),
        ("square_mm = 30.0", "", "Definition: artefact needs square_mm"),
        (
            "square_mm = 30.0",
            "square_mm = 30.0\npoints_file = \"p.csv\"",
            "Definition: artefact.square_mm and artefact.points_file",
        ),
        ("sigma_px = 0.05", "sigma_px = 0.0", "NotPositive: noise.sigma_px"),
        ("sigma_px = 0.05", "sigma_px = -0.1", "NotPositive: noise.sigma_px"),
        ("sigma_px = 0.05", "sigma_px = nan", "NonFinite: noise.sigma_px"),
        ("sigma_px = 0.05", "sigma_px = \"guess\"", "Syntax: noise.sigma_px"),
        ("sigma_arcsec = 7.5", "sigma_arcsec = 7.5\nsigma_arsec = 1.0", "Syntax"),
        ("fx = 14492.75", "fx = 14492.75\nfx = 14000.0", "Syntax"),
        ("fx = 14492.75", "", "Definition: camera.fx is missing"),
        (
            "dist = [-0.08, 0.125, 0.00015, -0.00025, 0.0375]",
            "",
            "Definition: camera.dist is missing",
        ),
        (
            "fx = 14492.75",
            "fx = 14492.75\nfile = \"cam.yaml\"",
            "Definition: camera.file and inline",
        ),
        ("name = \"N2\"", "name = \"N1\"", "Nests: nest \"N1\" defined twice"),
        (
            "xyz_mm = [0.0, 130.0, -12.7]",
            "xyz_mm = [0.0, -120.0, -12.7]",
            "Nests: the nests are (nearly) collinear",
        ),
        (
            "xyz_mm = [0.0, 130.0, -12.7]",
            "xyz_mm = [0.0, nan, -12.7]",
            "NonFinite: artefact.nests",
        ),
    ];
    for (from, to, want) in cases {
        let e = err(&with(from, to));
        assert!(
            e.starts_with(want) || e.contains(want),
            "{from} -> {to}: got {e:?}, want {want:?}"
        );
    }
    // Two nests are not enough for a best fit.
    let two = GOOD.replacen(
        "[[artefact.nests]]\nname = \"N3\"\nxyz_mm = [0.0, 130.0, -12.7]\n",
        "",
        1,
    );
    assert!(err(&two).starts_with("Nests: 2 nests"), "{}", err(&two));
    // A section missing altogether.
    let no_noise = GOOD.replace("[noise]\nsigma_px = 0.05\n", "");
    assert!(err(&no_noise).starts_with("Syntax"));
    assert!(err("not toml at all").starts_with("Syntax"));
    let e = SystemConfig::load(Path::new("/nonexistent/system.toml"))
        .unwrap_err()
        .to_string();
    assert!(e.starts_with("Io: /nonexistent/system.toml"), "{e}");
}

#[test]
fn points_file_in_both_key_forms_and_its_errors() {
    let board = Board::new(3, 2);
    let pts: Vec<[f64; 3]> = (0..6)
        // A calibrated 3 x 2 board (not collinear: a collinear set is refused on load).
        .map(|k| [(k % 3) as f64 * 10.1, -((k / 3) as f64) * 10.3, 0.001 * k as f64])
        .collect();
    let p = tmp("points-ij.csv");
    std::fs::write(&p, format!("# calibrated by CMM\n{}", points_csv(board, &pts))).unwrap();
    assert_eq!(read_points_file(&p, board).unwrap(), pts);
    // index form, shuffled rows, spaces.
    let p2 = tmp("points-index.csv");
    let mut s = String::from("index, x_mm, y_mm, z_mm\n");
    for k in [3usize, 0, 5, 1, 4, 2] {
        s += &format!("{k}, {:?}, {:?}, {:?}\n", pts[k][0], pts[k][1], pts[k][2]);
    }
    std::fs::write(&p2, s).unwrap();
    assert_eq!(read_points_file(&p2, board).unwrap(), pts);

    let bad = |body: &str, want: &str| {
        let p = tmp("points-bad.csv");
        std::fs::write(&p, body).unwrap();
        let e = read_points_file(&p, board).unwrap_err().to_string();
        assert!(e.starts_with("PointsFile") && e.contains(want), "{body:?}: {e}");
    };
    let rows = |n: usize| {
        (0..n)
            .map(|k| format!("{},{},1.0,2.0,3.0\n", k % 3, k / 3))
            .collect::<String>()
    };
    bad(&format!("i,j,x,y,z\n{}", rows(6)), "header");
    bad(
        &format!("i,j,x_mm,y_mm,z_mm\n{}", rows(5)),
        "corners missing, e.g. (2, 1)",
    );
    bad(&format!("i,j,x_mm,y_mm,z_mm\n{}0,0,1,2,3\n", rows(6)), "given twice");
    bad(
        &format!("i,j,x_mm,y_mm,z_mm\n{}3,0,1,2,3\n", rows(5)),
        "outside the 3x2 board",
    );
    bad("index,x_mm,y_mm,z_mm\n6,1,2,3\n", "index 6 outside 0..6");
    bad("i,j,x_mm,y_mm,z_mm\n0,0,1,2\n", "line 2");
    bad("i,j,x_mm,y_mm,z_mm\n0,0,1,abc,3\n", "\"abc\" is not a number");
    bad("i,j,x_mm,y_mm,z_mm\n-1,0,1,2,3\n", "not a non-negative integer");
    bad("i,j,x_mm,y_mm,z_mm\n0,0,1,inf,3\n", "not finite");
    let e = read_points_file(Path::new("/nonexistent/p.csv"), board)
        .unwrap_err()
        .to_string();
    assert!(e.starts_with("PointsFile: /nonexistent/p.csv"), "{e}");

    // From a config, relative to the config's folder.
    let cfg = tmp("system-points.toml");
    let text = with("cols = 9", "cols = 3")
        .replace("rows = 6", "rows = 2")
        .replace("square_mm = 30.0", "points_file = \"points-ij.csv\"");
    std::fs::write(&cfg, text).unwrap();
    let c = SystemConfig::load(&cfg).unwrap();
    assert_eq!(c.points_mm, pts);
    assert_eq!(c.board, board);
}

#[test]
fn camera_file_instead_of_inline_values() {
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/camera");
    let inline = load(GOOD).unwrap().camera;
    for (file, format) in [
        ("opencv4.yaml", ""),
        ("opencv5.yaml", "format = \"opencv\"\n"),
        ("ros_camera_info.yaml", "format = \"ros\"\n"),
        ("ros_camera_info.yaml", ""),
    ] {
        let section = format!("[camera]\nfile = {:?}\n{format}", data.join(file).display().to_string());
        let start = GOOD.find("[camera]").unwrap();
        let end = GOOD.find("[autocollimator]").unwrap();
        let text = format!("{}{section}\n{}", &GOOD[..start], &GOOD[end..]);
        let c = load(&text).unwrap_or_else(|e| panic!("{file}: {e}"));
        assert_eq!(c.camera, inline, "{file}");
    }
    let e = err(&with("fx = 14492.75", "fx = 14492.75\nformat = \"ros\""));
    assert!(e.starts_with("Definition: camera.format without camera.file"), "{e}");
    let e = err(
        "[camera]\nfile = \"/nonexistent/cam.yaml\"\n[autocollimator]\nfocal_px = 1.0\nzero_px = [0.0, 0.0]\nsigma_arcsec = 1.0\n[artefact]\ncols = 9\nrows = 6\nsquare_mm = 30.0\nmirror_normal = [0.0, 0.0, -1.0]\n[noise]\nsigma_px = 0.05\n",
    );
    assert!(e.starts_with("CameraFile: Io: /nonexistent/cam.yaml"), "{e}");
}

#[test]
fn cli_prints_the_validated_config_or_one_line() {
    let run = |p: &Path| {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_acv"))
            .args(["config", p.to_str().unwrap()])
            .output()
            .unwrap();
        (
            out.status.success(),
            String::from_utf8(out.stdout).unwrap(),
            String::from_utf8(out.stderr).unwrap(),
        )
    };
    let good = tmp("cli-good.toml");
    std::fs::write(&good, GOOD).unwrap();
    let (ok, out, err) = run(&good);
    assert!(ok, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["camera"]["fy"], 14480.25);
    assert_eq!(v["autocollimator"]["coupling"][1][0], -0.001);
    assert_eq!(v["board"]["uniquely_identifiable"], true);
    assert_eq!(v["points_mm"].as_array().unwrap().len(), 54);
    assert_eq!(v["noise"]["sigma_px"], 0.05);
    assert_eq!(v["nests"][1]["name"], "N2");
    let bad = tmp("cli-bad.toml");
    std::fs::write(
        &bad,
        with("sigma_arcsec = 7.5", "sigma_arcsec = 7.5\nsigma_arsec = 1.0"),
    )
    .unwrap();
    let (ok, out, err) = run(&bad);
    assert!(!ok && out.is_empty());
    assert!(
        err.starts_with("acv: config: Syntax:") && err.contains("sigma_arsec") && err.lines().count() == 1,
        "{err}"
    );
    // The fixtures' configurations are valid.
    for f in [
        "fixtures/compare/sequence/system.toml",
        "fixtures/measure/demo/system.toml",
    ] {
        let (ok, _, err) = run(&Path::new(env!("CARGO_MANIFEST_DIR")).join(f));
        assert!(ok, "{f}: {err}");
    }
}

/// The optional `[spot]` section: the finder settings over the core's defaults, validated, and
/// written back as given; without it the core's defaults.
#[test]
fn spot_section_sets_the_finder_over_the_defaults() {
    use acv_core::spot::{SpotConfig, SpotModel};
    assert_eq!(load(GOOD).unwrap().spot, SpotConfig::default());
    let text = format!("{GOOD}\n[spot]\ngain_dn_per_e = 0.25\nrow_step = 1\nmodel = \"airy\"\n");
    let c = load(&text).unwrap();
    let want = SpotConfig {
        gain_dn_per_e: Some(0.25),
        row_step: 1,
        model: SpotModel::Airy,
        ..SpotConfig::default()
    };
    assert_eq!(c.spot, want);
    let f = SystemFile::parse(&text).unwrap();
    assert_eq!(SystemFile::parse(&f.to_toml()).unwrap(), f);
    let e = load(&format!("{GOOD}\n[spot]\nwindow_sigmas = 20.0\n")).unwrap_err();
    assert!(matches!(e, ConfigError::Spot(_)), "{e}");
    let e = load(&format!("{GOOD}\n[spot]\nthreshold = 5.0\n")).unwrap_err();
    assert!(
        matches!(e, ConfigError::Syntax(_)) && e.to_string().contains("unknown field"),
        "{e}"
    );
}

/// A system.toml with a `[simulate]` study (fixtures/sim/paper-5m.system.toml) round-trips
/// through TOML, and its study is the sim TOML's (fixtures/sim/paper-5m.toml) field for field.
#[test]
fn simulate_section_round_trips_and_converts_to_the_sim_config() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(root.join("fixtures/sim/paper-5m.system.toml")).unwrap();
    let f = SystemFile::parse(&text).unwrap();
    assert_eq!(SystemFile::parse(&f.to_toml()).unwrap(), f);
    let mut from_system = f.sim_config(root).unwrap();
    let sim = acv_sim::mc::config::SimConfig::load(&root.join("fixtures/sim/paper-5m.toml")).unwrap();
    // The one stated difference: system.toml always names the channel's focal length and zero
    // (the sim TOML's defaults are the camera's fx and principal point, the same numbers here).
    assert_eq!(from_system.spot.focal_px, Some(sim.camera.fx));
    assert_eq!(from_system.spot.zero_px, Some([sim.camera.cx, sim.camera.cy]));
    from_system.spot.focal_px = None;
    from_system.spot.zero_px = None;
    assert_eq!(from_system, sim);
}
