//! End-to-end tests of `acv render`, `acv spot` and `acv detect` on the fixtures of
//! `fixtures/frames/`: the documented keys, the truth (coarsely: the accuracy itself is checked
//! in `tests/frames.rs`), and one-line typed errors with a non-zero exit on every failure.

use std::path::{Path, PathBuf};

use serde_json::Value;

mod common;
use common::acv;

#[allow(dead_code)]
#[path = "../tools/gen/gen_frames.rs"]
mod generator;

use generator::{Expect, Scene};

fn fixtures() -> PathBuf {
    generator::fixture_dir()
}

fn tmp() -> PathBuf {
    let d = std::env::temp_dir().join(format!("acv-cli-frames-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn ok_json(args: &[&str]) -> Value {
    let (ok, out, err) = acv(args);
    assert!(ok, "acv {args:?} failed: {err}");
    assert_eq!(out.lines().count(), 1, "one JSON line on stdout");
    serde_json::from_str(&out).expect("stdout is one JSON object")
}

/// A failure: non-zero exit, nothing on stdout, exactly one line on stderr that names the typed
/// error `needle`.
fn expect_error(args: &[&str], needle: &str) -> String {
    let (ok, out, err) = acv(args);
    assert!(!ok, "acv {args:?}: expected failure, got {out}");
    assert!(out.is_empty(), "acv {args:?}: nothing on stdout on error, got {out:?}");
    assert_eq!(
        err.trim_end().lines().count(),
        1,
        "acv {args:?}: one-line message, got {err:?}"
    );
    assert!(err.starts_with("acv: "), "{err:?}");
    assert!(err.contains(needle), "acv {args:?}: message {err:?} lacks {needle:?}");
    err
}

fn decode(p: &Path) -> acv_frames::Frame {
    let b = std::fs::read(p).unwrap();
    if b.starts_with(b"P5") {
        acv_frames::decode_pgm(&b).unwrap()
    } else {
        acv_frames::decode_png(&b).unwrap()
    }
}

/// `acv render` writes the committed frame (same pixels) and the committed truth (same text).
#[test]
fn render_reproduces_fixtures() {
    let dir = fixtures();
    let out_dir = tmp();
    for name in ["board-clean", "board-roll150", "board-noise", "spot-small", "spot-two"] {
        let c = generator::cases().into_iter().find(|c| c.name == name).unwrap();
        let out = out_dir.join(c.image());
        let truth = out_dir.join(format!("{name}.truth.json"));
        let scene = dir.join(format!("{name}.scene.json"));
        let v = ok_json(&["render", s(&scene), s(&out), "--truth", s(&truth)]);
        for key in ["kind", "width", "height", "bits", "min_dn", "max_dn", "saturated_px"] {
            assert!(v.get(key).is_some(), "{name}: render output lacks {key}");
        }
        let kind = if matches!(c.scene, Scene::Board(_)) {
            "board"
        } else {
            "spot"
        };
        assert_eq!(v["kind"], kind);
        let (a, b) = (decode(&out), decode(&dir.join(c.image())));
        assert_eq!(a, b, "{name}: rendered frame differs from the fixture");
        if c.ext == "pgm" {
            assert_eq!(
                std::fs::read(&out).unwrap(),
                std::fs::read(dir.join(c.image())).unwrap()
            );
        }
        assert_eq!(
            std::fs::read_to_string(&truth).unwrap(),
            std::fs::read_to_string(dir.join(format!("{name}.truth.json"))).unwrap(),
            "{name}: truth differs"
        );
    }
}

#[test]
fn detect_on_every_board_fixture() {
    let dir = fixtures();
    let mut wrong = Vec::new();
    for c in generator::cases().iter().filter(|c| matches!(c.scene, Scene::Board(_))) {
        let img = dir.join(c.image());
        let board = c.board_arg().unwrap();
        match c.expect {
            Expect::Corners => {
                let v = ok_json(&["detect", s(&img), "--board", &board]);
                for key in ["corners", "ambiguous", "square_px", "count", "rms_sigma_px", "board"] {
                    assert!(v.get(key).is_some(), "{}: detect output lacks {key}", c.name);
                }
                assert_eq!(v["ambiguous"], false, "{}", c.name);
                let truth: Value =
                    serde_json::from_str(&std::fs::read_to_string(dir.join(format!("{}.truth.json", c.name))).unwrap())
                        .unwrap();
                let tc = truth["corners"].as_array().unwrap();
                let corners = v["corners"].as_array().unwrap();
                assert_eq!(corners.len(), tc.len(), "{}", c.name);
                assert!(v["square_px"].as_f64().unwrap() > 10.0);
                for k in corners {
                    for key in ["i", "j", "x", "y", "sigma_px"] {
                        assert!(k.get(key).is_some(), "{}: corner lacks {key}", c.name);
                    }
                    let (i, j) = (k["i"].as_u64().unwrap(), k["j"].as_u64().unwrap());
                    let t = &tc[(j * 9 + i) as usize];
                    assert_eq!((t["i"].as_u64(), t["j"].as_u64()), (Some(i), Some(j)));
                    let dx = k["x"].as_f64().unwrap() - t["x"].as_f64().unwrap();
                    let dy = k["y"].as_f64().unwrap() - t["y"].as_f64().unwrap();
                    // Plumbing, not accuracy: a wrong label or axis would be a square (> 20 px) off.
                    assert!(
                        dx.hypot(dy) < 0.25,
                        "{}: corner ({i}, {j}) off by ({dx}, {dy}) px",
                        c.name
                    );
                }
            }
            e => {
                // Plumbing strictly (non-zero exit, one line, typed), the expected type collected
                // so that every fixture is tried.
                let err = expect_error(&["detect", s(&img), "--board", &board], "acv: detect: ");
                if !err.contains(e.name()) {
                    wrong.push(format!("{}: {}", c.name, err.trim_end()));
                }
            }
        }
    }
    assert!(wrong.is_empty(), "unexpected errors:\n{}", wrong.join("\n"));
}

#[test]
fn spot_on_every_spot_fixture() {
    let dir = fixtures();
    for c in generator::cases().iter().filter(|c| matches!(c.scene, Scene::Spot(_))) {
        let img = dir.join(c.image());
        let cfg = dir.join(format!("{}.config.json", c.name));
        match c.expect {
            Expect::Spot => {
                let v = ok_json(&["spot", s(&img), "--config", s(&cfg)]);
                for key in [
                    "x_px",
                    "y_px",
                    "sigma_px",
                    "normal_camera",
                    "theta_arcsec",
                    "psi_arcsec",
                    "snr",
                    "sigma_theta_arcsec",
                    "sigma_psi_arcsec",
                ] {
                    assert!(v.get(key).is_some(), "{}: spot output lacks {key}", c.name);
                }
                assert_eq!(v["normal_camera"].as_array().unwrap().len(), 3);
                assert_eq!(v["autocollimator"]["source"], "config");
                let truth: Value =
                    serde_json::from_str(&std::fs::read_to_string(dir.join(format!("{}.truth.json", c.name))).unwrap())
                        .unwrap();
                let sig = v["sigma_px"].as_f64().unwrap();
                let dx = v["x_px"].as_f64().unwrap() - truth["spot_px"][0].as_f64().unwrap();
                let dy = v["y_px"].as_f64().unwrap() - truth["spot_px"][1].as_f64().unwrap();
                assert!(
                    dx.abs() < 5.0 * sig && dy.abs() < 5.0 * sig,
                    "{}: ({dx}, {dy}) px",
                    c.name
                );
                let st = v["sigma_theta_arcsec"].as_f64().unwrap();
                let dt = v["theta_arcsec"].as_f64().unwrap() - truth["tilts_arcsec"][0].as_f64().unwrap();
                let dp = v["psi_arcsec"].as_f64().unwrap() - truth["tilts_arcsec"][1].as_f64().unwrap();
                assert!(
                    dt.abs() < 5.0 * st && dp.abs() < 5.0 * st,
                    "{}: tilts ({dt}, {dp})",
                    c.name
                );

                // Without a config: the documented defaults, and the output says so.
                let d = ok_json(&["spot", s(&img)]);
                assert_eq!(d["autocollimator"]["source"], "default");
                let f = d["autocollimator"]["focal_px"].as_f64().unwrap();
                assert!((f - 50.0 / 3.45e-3).abs() < 1e-9);
                let w = truth["scene"]["camera"]["width"].as_f64().unwrap();
                assert_eq!(d["autocollimator"]["zero_px"][0].as_f64().unwrap(), (w - 1.0) / 2.0);
                assert_eq!(d["gain_estimated"], true);
            }
            e => {
                expect_error(&["spot", s(&img), "--config", s(&cfg)], e.name());
                expect_error(&["spot", s(&img)], e.name());
            }
        }
    }
}

/// `acv spot --config` takes the instrument's `system.toml` (its `[autocollimator]` and `[spot]`
/// sections) and the spot-only JSON as an import: on every committed spot frame the two forms
/// of the same settings give byte-identical output (or the same error).
#[test]
fn spot_reads_system_toml_and_the_json_import_alike() {
    let dir = fixtures();
    for c in generator::cases().iter().filter(|c| matches!(c.scene, Scene::Spot(_))) {
        let img = dir.join(c.image());
        let json = dir.join(format!("{}.config.json", c.name));
        let toml = dir.join(format!("{}.system.toml", c.name));
        let a = acv(&["spot", s(&img), "--config", s(&json)]);
        let b = acv(&["spot", s(&img), "--config", s(&toml)]);
        assert_eq!(a, b, "{}: system.toml and JSON differ", c.name);
        assert_eq!(a.0, matches!(c.expect, Expect::Spot), "{}: {}", c.name, a.2);
    }
    // The system.toml is validated whole, and a bad [spot] setting is refused.
    let t = tmp();
    let text = std::fs::read_to_string(dir.join("spot-small.system.toml")).unwrap();
    let img = dir.join("spot-small.pgm");
    let bad = t.join("bad-spot.system.toml");
    std::fs::write(&bad, text.replace("[spot]\n", "[spot]\nrow_step = 0\n")).unwrap();
    let e = expect_error(&["spot", s(&img), "--config", s(&bad)], "Config");
    assert!(e.contains("Spot: a finder setting"), "{e}");
    std::fs::write(&bad, text.replace("[spot]\n", "[spot]\ngain = 1.0\n")).unwrap();
    let e = expect_error(&["spot", s(&img), "--config", s(&bad)], "Config");
    assert!(e.contains("unknown field"), "{e}");
    std::fs::write(&bad, text.replace("sigma_arcsec = 7.5", "sigma_arcsec = 0.0")).unwrap();
    expect_error(&["spot", s(&img), "--config", s(&bad)], "NotPositive");
    expect_error(&["spot", s(&img), "--config", s(&t.join("none.toml"))], "Config");
}

#[test]
fn errors_are_one_line_and_typed() {
    let dir = fixtures();
    let t = tmp();
    let write = |name: &str, bytes: &[u8]| {
        let p = t.join(name);
        std::fs::write(&p, bytes).unwrap();
        p
    };
    let cut = |src: &str, keep: f64, name: &str| {
        let b = std::fs::read(dir.join(src)).unwrap();
        write(name, &b[..(b.len() as f64 * keep) as usize])
    };

    // Truncated files: 16-bit PNG, 8-bit PNG, 16-bit PGM, 8-bit PGM, a PGM cut in its header.
    for (p, cmd) in [
        (cut("board-tilt55.png", 0.5, "cut16.png"), "detect"),
        (cut("board-roll150.png", 0.9, "cut8.png"), "detect"),
        (cut("spot-two.png", 0.3, "cutspot.png"), "spot"),
        (cut("board-blur2.5.pgm", 0.99, "cut16.pgm"), "detect"),
        (cut("spot-small.pgm", 0.5, "cut8.pgm"), "spot"),
        (cut("spot-small.pgm", 0.00002, "cuthead.pgm"), "spot"),
    ] {
        let args: Vec<&str> = if cmd == "detect" {
            vec!["detect", s(&p), "--board", "9x6"]
        } else {
            vec!["spot", s(&p)]
        };
        let e = expect_error(&args, "Decode");
        assert!(e.contains("truncated") || e.contains("PNG"), "{e}");
    }
    let png_head = &std::fs::read(dir.join("spot-none.png")).unwrap()[..8];
    let p = write("signature-only.png", png_head);
    expect_error(&["spot", s(&p)], "Decode");

    // Not an image, no file.
    let p = write("text.png", b"hello\n");
    expect_error(&["spot", s(&p)], "UnknownFormat");
    expect_error(&["detect", s(&p), "--board", "9x6"], "UnknownFormat");
    let missing = t.join("missing.pgm");
    expect_error(&["spot", s(&missing)], "Io");
    expect_error(&["detect", s(&missing), "--board", "9x6"], "Io");

    // A flat frame: no spot, no board.
    let mut flat = b"P5\n320 240\n255\n".to_vec();
    flat.extend(std::iter::repeat_n(100u8, 320 * 240));
    let p = write("flat.pgm", &flat);
    expect_error(&["spot", s(&p)], "NoSpot");
    expect_error(&["detect", s(&p), "--board", "9x6"], "NotFound");

    // The board argument.
    let img = dir.join("board-clean.pgm");
    expect_error(&["detect", s(&img), "--board", "9by6"], "InvalidBoardArgument");
    expect_error(
        &["detect", s(&img), "--board", "99999999999999999999x6"],
        "InvalidBoardArgument",
    );
    expect_error(&["detect", s(&img), "--board", "1x6"], "InvalidBoard");
    expect_error(&["detect", s(&img), "--board", "40x6"], "InvalidBoard");
    expect_error(&["detect", s(&img)], "--board"); // usage error, one line too
    // A 9x7 board is not in a 9x6 frame.
    expect_error(&["detect", s(&img), "--board", "9x7"], "PartiallyVisible");

    // The spot config.
    let cfg = write(
        "bad-config.json",
        br#"{"focal_px": 1600, "zero_px": [319.5, 239.5], "gain": 1}"#,
    );
    expect_error(&["spot", s(&dir.join("spot-small.pgm")), "--config", s(&cfg)], "Config");
    let cfg = write("zero-focal.json", br#"{"focal_px": 0, "zero_px": [319.5, 239.5]}"#);
    expect_error(
        &["spot", s(&dir.join("spot-small.pgm")), "--config", s(&cfg)],
        "InvalidAutocollimator",
    );
    let cfg = write(
        "bad-finder.json",
        br#"{"focal_px": 1600, "zero_px": [0, 0], "row_step": 0}"#,
    );
    expect_error(&["spot", s(&dir.join("spot-small.pgm")), "--config", s(&cfg)], "Config");
    expect_error(
        &[
            "spot",
            s(&dir.join("spot-small.pgm")),
            "--config",
            s(&t.join("none.json")),
        ],
        "Config",
    );

    // Render: untagged, unknown key, invalid value, bad output name, unwritable output.
    let scene: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("board-clean.scene.json")).unwrap()).unwrap();
    let out = t.join("out.png");
    let p = write("untagged.json", scene["board"].to_string().as_bytes());
    expect_error(&["render", s(&p), s(&out)], "SceneFormat");
    let p = write("garbage.json", b"{ not json");
    expect_error(&["render", s(&p), s(&out)], "SceneFormat");
    let mut v = scene.clone();
    v["board"]["camera"]["k7"] = Value::from(0.1);
    let p = write("unknown.json", v.to_string().as_bytes());
    let e = expect_error(&["render", s(&p), s(&out)], "UnknownKey");
    assert!(e.contains("board.camera.k7"), "{e}");
    let mut v = scene.clone();
    v["board"]["camera"]["width"] = Value::from(0);
    let p = write("zero-width.json", v.to_string().as_bytes());
    expect_error(&["render", s(&p), s(&out)], "InvalidScene");
    let p = dir.join("board-clean.scene.json");
    expect_error(&["render", s(&p), s(&t.join("out.jpg"))], "OutputFormat");
    expect_error(&["render", s(&p), s(&t.join("no-such-dir/out.pgm"))], "Io");
    expect_error(&["render", s(&t.join("none.json")), s(&out)], "Io");
}
