//! Hostile inputs (issue 11): every input that used to take the machine, and the kinds around
//! them, each with its expected typed error: exit code 1, one line on stderr naming the cause,
//! nothing on stdout. Every file is generated here (none is copied), and every `acv` runs under
//! an address-space limit (`ulimit -v`, [`MEMORY_LIMIT_KB`]), so a regression that allocates
//! without bound fails its test instead of taking the machine. The table of these inputs and
//! their messages is docs/errors.md.

use std::path::{Path, PathBuf};
use std::process::Command;

/// Address space of every `acv` run here, KiB (2 GiB): twice what the largest accepted input
/// (a 1 GiB frame file) needs, far below what the regressions asked for (3.9 GB for a YAML of
/// 702 bytes, 34 GB for a render, 360 GB for a Monte Carlo block).
const MEMORY_LIMIT_KB: u64 = 2 << 20;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir()
        .join(format!("acv-hostile-{}", std::process::id()))
        .join(name);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Run `acv` under the memory limit, with extra environment: (exit code, stdout, stderr).
fn acv_env(args: &[&str], env: &[(&str, &str)]) -> (i32, String, String) {
    let mut c = Command::new("sh");
    c.arg("-c")
        .arg(format!("ulimit -v {MEMORY_LIMIT_KB} && exec \"$0\" \"$@\""))
        .arg(env!("CARGO_BIN_EXE_acv"))
        .args(args)
        .env_remove("ACV_MAX_INPUT_BYTES")
        .env_remove("ACV_MAX_MEMORY_BYTES");
    for (k, v) in env {
        c.env(k, v);
    }
    let out = c.output().expect("run acv under sh");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into(),
        String::from_utf8_lossy(&out.stderr).into(),
    )
}

fn acv(args: &[&str]) -> (i32, String, String) {
    acv_env(args, &[])
}

/// The typed-error contract: exit 1, nothing on stdout, one stderr line containing every needle.
#[track_caller]
fn refused(args: &[&str], needles: &[&str]) -> String {
    refused_env(args, &[], needles)
}

#[track_caller]
fn refused_env(args: &[&str], env: &[(&str, &str)], needles: &[&str]) -> String {
    let (code, out, err) = acv_env(args, env);
    assert_eq!(
        code, 1,
        "acv {args:?}: exit code {code} (a signal or abort is -1), stderr {err:?}"
    );
    assert!(
        out.is_empty(),
        "acv {args:?}: stdout must be empty on error, got {out:?}"
    );
    assert_eq!(
        err.trim_end().lines().count(),
        1,
        "acv {args:?}: one stderr line, got {err:?}"
    );
    assert!(err.starts_with("acv: "), "{err:?}");
    for n in needles {
        assert!(err.contains(n), "acv {args:?}: {err:?} lacks {n:?}");
    }
    err
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

const SYSTEM: &str = "fixtures/measure/demo/system.toml";

fn system_text() -> String {
    std::fs::read_to_string(root().join(SYSTEM)).unwrap()
}

/// A system.toml with `from` replaced by `to` (asserting that `from` is there).
fn system_with(dir: &Path, name: &str, edits: &[(&str, &str)]) -> PathBuf {
    let mut t = system_text();
    for (from, to) in edits {
        assert!(t.contains(from), "{from:?} not in the demo system.toml");
        t = t.replacen(from, to, 1);
    }
    let p = dir.join(name);
    std::fs::write(&p, t).unwrap();
    p
}

fn link(dir: &Path, name: &str, target: &str) -> PathBuf {
    let p = dir.join(name);
    let _ = std::fs::remove_file(&p);
    std::os::unix::fs::symlink(target, &p).unwrap();
    p
}

// ---------------------------------------------------------------- files without end

/// `/dev/zero` (and links to it with every extension a command looks at) as every input of
/// every command: refused at the limit, whatever the command.
#[test]
fn endless_files_are_refused_at_the_input_limit() {
    let d = tmp("endless");
    let zero_json = link(&d, "zero.json", "/dev/zero");
    let zero_toml = link(&d, "zero.toml", "/dev/zero");
    let zero_csv = link(&d, "zero.csv", "/dev/zero");
    let sys = root().join(SYSTEM);
    let frame = root().join("fixtures/frames/spot-5m-full.png");
    let too = [
        "TooLarge",
        "over the input limit of 67108864 bytes",
        "ACV_MAX_INPUT_BYTES",
    ];
    refused(&["config", "/dev/zero"], &too);
    refused(&["resect", "/dev/zero"], &too);
    refused(&["camera", "import", "/dev/zero"], &too);
    refused(
        &["camera", "export", "--config", s(&zero_toml), "--format", "ros"],
        &too,
    );
    refused(&["render", "/dev/zero", s(&d.join("out.png"))], &too);
    refused(&["simulate", "--config", s(&zero_toml)], &too);
    refused(&["spot", s(&frame), "--config", s(&zero_json)], &too);
    refused(&["spot", s(&frame), "--config", s(&zero_toml)], &too);
    refused(&["compare", "--acv", s(&zero_csv), "--ref", s(&zero_csv)], &too);
    refused(&["compare", "--acv", s(&zero_json), "--ref", s(&zero_csv)], &too);
    refused(
        &[
            "measure",
            "--config",
            s(&zero_toml),
            "--ac",
            s(&frame),
            "--pg",
            s(&frame),
        ],
        &too,
    );
    // Files named inside a config: the points file and the camera file.
    let pts = system_with(
        &d,
        "points.toml",
        &[("square_mm = 30.0", &format!("points_file = {:?}", s(&zero_csv)))],
    );
    refused(&["config", s(&pts)], &["PointsFile", "TooLarge"]);
    let zero_yaml = link(&d, "zero.yaml", "/dev/zero");
    let cam = camera_file_system(&d, "camfile.toml", &zero_yaml);
    refused(&["config", s(&cam)], &["CameraFile", "TooLarge"]);
    refused(
        &["camera", "export", "--config", s(&cam), "--format", "opencv"],
        &["TooLarge"],
    );
    // Frames: the frame limit (1 GiB by default; here set lower to keep the test quick).
    let small = [("ACV_MAX_INPUT_BYTES", "5000000")];
    for args in [
        vec!["spot", "/dev/zero"],
        vec!["detect", "/dev/zero", "--board", "9x6"],
        vec!["measure", "--config", s(&sys), "--ac", "/dev/zero", "--pg", s(&frame)],
        vec!["measure", "--config", s(&sys), "--ac", s(&frame), "--pg", "/dev/zero"],
    ] {
        refused_env(&args, &small, &["TooLarge", "/dev/zero", "more than 5000000 bytes"]);
    }
    // The default frame limit holds too, within the memory limit.
    refused(
        &["spot", "/dev/zero"],
        &["TooLarge", "over the input limit of 1073741824 bytes"],
    );
    // A regular file over the limit is refused by its size, which the message gives.
    let big = d.join("big.toml");
    std::fs::write(&big, vec![b'#'; 2000]).unwrap();
    refused_env(
        &["config", s(&big)],
        &[("ACV_MAX_INPUT_BYTES", "1000")],
        &["TooLarge", "is 2000 bytes, over the input limit of 1000 bytes"],
    );
}

/// A FIFO with no writer: opening it would wait forever (`acv spot some.fifo` hung); it is
/// refused unopened, naming the path, for a frame and for a text input. Run under `timeout`, so
/// that a regression fails instead of hanging.
#[test]
fn a_fifo_without_writer_is_refused_not_waited_on() {
    let d = tmp("fifo-nowriter");
    let fifo = d.join("some.fifo");
    let _ = std::fs::remove_file(&fifo);
    assert!(Command::new("mkfifo").arg(&fifo).status().unwrap().success());
    let sys = root().join(SYSTEM);
    let frame = root().join("fixtures/frames/spot-5m-full.png");
    for args in [
        vec!["spot", s(&fifo)],
        vec!["detect", s(&fifo), "--board", "9x6"],
        vec!["config", s(&fifo)],
        vec!["resect", s(&fifo)],
        vec!["measure", "--config", s(&sys), "--ac", s(&fifo), "--pg", s(&frame)],
    ] {
        let out = Command::new("timeout")
            .arg("60")
            .arg(env!("CARGO_BIN_EXE_acv"))
            .args(&args)
            .output()
            .expect("run acv under timeout");
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{args:?}: {err}");
        assert!(out.stdout.is_empty(), "{args:?}");
        assert_eq!(err.trim_end().lines().count(), 1, "{args:?}: {err}");
        assert!(
            err.contains("NotRegular") && err.contains(s(&fifo)) && err.contains("FIFO"),
            "{args:?}: {err}"
        );
    }
}

/// A FIFO fed without end (another process writing zeros) is refused too, unopened: whether a
/// FIFO has a writer cannot be told without opening it.
#[test]
fn a_fifo_without_end_is_refused() {
    let d = tmp("fifo");
    let fifo = d.join("feed.toml");
    let _ = std::fs::remove_file(&fifo);
    assert!(Command::new("mkfifo").arg(&fifo).status().unwrap().success());
    let mut writer = Command::new("sh")
        .arg("-c")
        .arg(format!("cat /dev/zero > '{}' 2>/dev/null", s(&fifo)))
        .spawn()
        .unwrap();
    refused(&["config", s(&fifo)], &["NotRegular", "FIFO"]);
    let _ = writer.kill();
    let _ = writer.wait();
}

// ---------------------------------------------------------------- frames

/// CRC-32 (IEEE) of PNG chunks, written out here so the test builds its files by hand.
fn crc32(data: &[u8]) -> u32 {
    let mut c = 0xffff_ffffu32;
    for &b in data {
        c ^= b as u32;
        for _ in 0..8 {
            c = if c & 1 != 0 { 0xedb8_8320 ^ (c >> 1) } else { c >> 1 };
        }
    }
    !c
}

fn chunk(out: &mut Vec<u8>, kind: &[u8; 4], data: &[u8]) {
    out.extend((data.len() as u32).to_be_bytes());
    let mut body = kind.to_vec();
    body.extend(data);
    out.extend(&body);
    out.extend(crc32(&body).to_be_bytes());
}

/// A greyscale 8-bit PNG header declaring `w x h` with a tiny (stored, empty) IDAT.
fn png_header(w: u32, h: u32) -> Vec<u8> {
    let mut p = b"\x89PNG\r\n\x1a\n".to_vec();
    let mut ihdr = Vec::new();
    ihdr.extend(w.to_be_bytes());
    ihdr.extend(h.to_be_bytes());
    ihdr.extend([8, 0, 0, 0, 0]);
    chunk(&mut p, b"IHDR", &ihdr);
    chunk(&mut p, b"IDAT", &[0x78, 0x01, 0x03, 0x00, 0x00, 0x00, 0x00, 0x01]);
    chunk(&mut p, b"IEND", &[]);
    p
}

#[test]
fn frame_headers_are_checked_before_decoding() {
    let d = tmp("frames");
    // A side over the core's limit (the issue's 65536 x 4096: 256 Mpx, decoded in full before).
    let p = d.join("wide.png");
    std::fs::write(&p, png_header(65536, 4096)).unwrap();
    for args in [vec!["spot", s(&p)], vec!["detect", s(&p), "--board", "9x6"]] {
        refused(&args, &["Size", "65536x4096 px is outside the core's limits"]);
    }
    // Allowed sides, more pixels than frame files may have.
    std::fs::write(&p, png_header(32768, 32768)).unwrap();
    refused(&["spot", s(&p)], &["Size", "32768x32768"]);
    // An allowed size (16384 x 16384 = 2^28 px) that the file's few bytes cannot hold: refused
    // before the 256 MB buffer is allocated.
    std::fs::write(&p, png_header(16384, 16384)).unwrap();
    refused(
        &["spot", s(&p)],
        &["Decode", "more pixel data than its compressed size can hold"],
    );
    // PGM: the same limits from the header.
    let g = d.join("wide.pgm");
    std::fs::write(&g, b"P5\n65536 4096\n255\n\0\0\0").unwrap();
    refused(&["spot", s(&g)], &["Size", "65536x4096"]);
    std::fs::write(&g, b"P5\n4294967296 1\n255\n\0").unwrap();
    refused(&["spot", s(&g)], &["Decode"]);
    std::fs::write(&g, b"P5\n16384 16384\n65535\n\0\0").unwrap();
    refused(&["spot", s(&g)], &["Decode", "truncated"]);
    // JPEG and TIFF headers declaring 16384 x 16384 in a few bytes: refused before decoding.
    let j = d.join("big.jpg");
    let mut jpeg = b"\xff\xd8\xff\xc0\x00\x0b\x08".to_vec();
    jpeg.extend(16384u16.to_be_bytes());
    jpeg.extend(16384u16.to_be_bytes());
    jpeg.extend([1, 1, 0x11, 0, 0xff, 0xd9]);
    std::fs::write(&j, jpeg).unwrap();
    let lie = [
        "Decode",
        "the header declares more pixels than the file's data can encode",
    ];
    refused(&["spot", s(&j)], &lie);
    let t = d.join("big.tif");
    let mut tiff = b"II*\0\x08\0\0\0".to_vec();
    let tags: [(u16, u16, u32); 8] = [
        (256, 3, 16384),
        (257, 3, 16384),
        (258, 3, 8),
        (259, 3, 1),
        (262, 3, 1),
        (273, 4, 8),
        (278, 3, 16384),
        (279, 4, 16),
    ];
    tiff.extend((tags.len() as u16).to_le_bytes());
    for (tag, kind, v) in tags {
        tiff.extend(tag.to_le_bytes());
        tiff.extend(kind.to_le_bytes());
        tiff.extend(1u32.to_le_bytes());
        tiff.extend(v.to_le_bytes());
    }
    tiff.extend(0u32.to_le_bytes());
    std::fs::write(&t, tiff).unwrap();
    refused(&["detect", s(&t), "--board", "9x6"], &lie);
}

// ---------------------------------------------------------------- YAML

/// The "billion laughs": nine levels of aliases, ten each (10^9 nodes from about 700 bytes).
fn laughs() -> String {
    let mut y = String::from("a0: &a0 [1, 1, 1, 1, 1, 1, 1, 1, 1, 1]\n");
    for k in 1..9 {
        let p = format!("*a{}", k - 1);
        y += &format!("a{k}: &a{k} [{}]\n", [p.as_str(); 10].join(", "));
    }
    y += "image_width: *a8\nimage_height: 2048\n";
    y
}

fn camera_file_system(dir: &Path, name: &str, camera_file: &Path) -> PathBuf {
    let mut t = system_text();
    let start = t.find("[camera]").unwrap();
    let end = t.find("[autocollimator]").unwrap();
    t.replace_range(start..end, &format!("[camera]\nfile = {:?}\n\n", s(camera_file)));
    let p = dir.join(name);
    std::fs::write(&p, t).unwrap();
    p
}

#[test]
fn yaml_aliases_and_nesting_are_bounded() {
    let d = tmp("yaml");
    let bomb = d.join("bomb.yaml");
    std::fs::write(&bomb, laughs()).unwrap();
    assert!(std::fs::metadata(&bomb).unwrap().len() < 1000);
    let expands = ["Yaml", "expands to more than 100000 nodes"];
    refused(&["camera", "import", s(&bomb)], &expands);
    refused(&["camera", "import", s(&bomb), "--format", "ros"], &expands);
    let sys = camera_file_system(&d, "bomb.toml", &bomb);
    refused(&["config", s(&sys)], &expands);
    refused(&["camera", "export", "--config", s(&sys), "--format", "ros"], &expands);
    let frame = root().join("fixtures/frames/spot-5m-full.png");
    refused(
        &["measure", "--config", s(&sys), "--ac", s(&frame), "--pg", s(&frame)],
        &expands,
    );
    refused(&["spot", s(&frame), "--config", s(&sys)], &expands);
    // Deep nesting (a stack, not a tree) and a wide flat list are refused the same way.
    let deep = d.join("deep.yaml");
    std::fs::write(&deep, format!("a: {}{}\n", "[".repeat(100_000), "]".repeat(100_000))).unwrap();
    refused(&["camera", "import", s(&deep)], &["Yaml", "recursion limit"]);
    std::fs::write(&deep, format!("a: {}{}\n", "[".repeat(100), "]".repeat(100))).unwrap();
    refused(
        &["camera", "import", s(&deep)],
        &["Yaml", "nesting deeper than 64 levels"],
    );
    let wide = d.join("wide.yaml");
    std::fs::write(&wide, format!("a: [{}]\n", vec!["1"; 200_000].join(","))).unwrap();
    refused(&["camera", "import", s(&wide)], &expands);
    // A few aliases are fine YAML and reach the camera checks.
    let ok = d.join("alias.yaml");
    std::fs::write(&ok, "w: &w 2448\nimage_width: *w\nimage_height: *w\n").unwrap();
    refused(
        &["camera", "import", s(&ok), "--format", "opencv"],
        &["Missing", "camera_matrix"],
    );
}

// ---------------------------------------------------------------- simulate and render

fn sim_system(dir: &Path, name: &str, extra: &str) -> PathBuf {
    let mut t = std::fs::read_to_string(root().join("fixtures/sim/paper-5m.system.toml")).unwrap();
    t += extra;
    let p = dir.join(name);
    std::fs::write(&p, t).unwrap();
    p
}

fn sim_text_with(dir: &Path, name: &str, from: &str, to: &str) -> PathBuf {
    let t = std::fs::read_to_string(root().join("fixtures/sim/paper-5m.system.toml")).unwrap();
    assert!(t.contains(from), "{from:?}");
    let p = dir.join(name);
    std::fs::write(&p, t.replacen(from, to, 1)).unwrap();
    p
}

#[test]
fn simulate_counts_and_sizes_are_planned_before_allocating() {
    let d = tmp("simulate");
    let base = root().join("fixtures/sim/paper-5m.system.toml");
    let limit = ["Limit", "of memory, over the limit of", "ACV_MAX_MEMORY_BYTES"];
    // Every trial count of 2^64 - 1, 2^40, and one just over the budget.
    refused(
        &["simulate", "--config", s(&base), "--trials", "18446744073709551615"],
        &limit,
    );
    refused(&["simulate", "--config", s(&base), "--trials", "1099511627776"], &limit);
    refused(&["simulate", "--config", s(&base), "--trials", "10000000"], &limit);
    refused(
        &[
            "simulate",
            "--config",
            s(&base),
            "--trials",
            "18446744073709551615",
            "--sweep",
            "distance",
        ],
        &limit,
    );
    // Huge blocks (a capacity overflow or 360 GB before), with max_trials to match.
    let t = std::fs::read_to_string(&base).unwrap();
    let mc = t.find("[simulate.mc]").unwrap();
    for (block, max) in [
        ("4611686018427387904", "9223372036854775807"),
        ("1000000000", "2000000000"),
        ("9223372036854775807", "9223372036854775807"),
    ] {
        let mut t2 = t.clone();
        t2.insert_str(
            mc + "[simulate.mc]\n".len(),
            &format!("block_trials = {block}\nmax_trials = {max}\n"),
        );
        let p = d.join("block.toml");
        std::fs::write(&p, t2).unwrap();
        let e = refused(&["simulate", "--config", s(&p)], &["simulate: "]);
        assert!(e.contains("Limit") || e.contains("mc.max_trials"), "{e}");
    }
    // A 65536 px camera at the image level (34 GB per frame before).
    let wide = sim_text_with(
        &d,
        "wide.toml",
        "width = 2448\nheight = 2048",
        "width = 16384\nheight = 16384",
    );
    refused(
        &["simulate", "--config", s(&wide), "--level", "image", "--trials", "10"],
        &["Limit"],
    );
    let side = sim_text_with(&d, "side.toml", "width = 2448", "width = 65536");
    refused(
        &["simulate", "--config", s(&side), "--level", "image", "--trials", "10"],
        &["camera.width"],
    );
    // The budget is configurable: a small one refuses the default study, naming its value.
    refused_env(
        &["simulate", "--config", s(&base), "--trials", "100000"],
        &[("ACV_MAX_MEMORY_BYTES", "1000000")],
        &[
            "Limit",
            "mc.trials (--trials) = 100000",
            "over the limit of",
            "(1000000 bytes)",
        ],
    );
    let _ = sim_system(&d, "unused.toml", "");
}

fn board_scene(dir: &Path, name: &str, edit: impl Fn(&mut serde_json::Value)) -> PathBuf {
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(root().join("fixtures/frames/board-clean.scene.json")).unwrap())
            .unwrap();
    edit(&mut v);
    let p = dir.join(name);
    std::fs::write(&p, v.to_string()).unwrap();
    p
}

#[test]
fn render_sizes_and_costs_are_bounded() {
    let d = tmp("render");
    let out = d.join("out.png");
    let wide = board_scene(&d, "wide.json", |v| {
        v["board"]["camera"]["width"] = 65536.into();
        v["board"]["camera"]["height"] = 65536.into();
    });
    refused(
        &["render", s(&wide), s(&out)],
        &["Limit", "65536x65536 px", "1..=32768 px a side"],
    );
    let big = board_scene(&d, "big.json", |v| {
        v["board"]["camera"]["width"] = 32768.into();
        v["board"]["camera"]["height"] = 8192.into();
    });
    refused(&["render", s(&big), s(&out)], &["Limit", "of memory"]);
    // In-range defocus settings whose cost is not (64^2 renders of a grown frame).
    let slow = board_scene(&d, "slow.json", |v| {
        v["board"]["blur"] = serde_json::json!({"kind": "defocus", "radius_px": 50.0, "supersampling": 64});
    });
    refused(
        &["render", s(&slow), s(&out)],
        &["Limit", "pixel integrals", "supersampling = 64"],
    );
    assert!(!out.exists(), "nothing written on a refusal");
}

// ---------------------------------------------------------------- validation

#[test]
fn config_values_the_instrument_cannot_use_name_their_key() {
    let d = tmp("config");
    let cases: &[(&str, &str, &[&str])] = &[
        (
            "square_mm = 30.0",
            "square_mm = 1e308",
            &["Range", "artefact.square_mm", "non-finite"],
        ),
        (
            "square_mm = 30.0",
            "square_mm = 1e200",
            &["Range", "artefact.square_mm", "within ±1e6 mm"],
        ),
        (
            "width = 2448",
            "width = 4294967295",
            &["Range", "camera.width = 4294967295", "1..=32768"],
        ),
        ("height = 2048", "height = 40000", &["Range", "camera.height = 40000"]),
        (
            "focal_px = 14492.753623188406",
            "focal_px = 1e-300",
            &["Range", "autocollimator.focal_px"],
        ),
        (
            "focal_px = 14492.753623188406",
            "focal_px = 1e300",
            &["Range", "autocollimator.focal_px"],
        ),
        (
            "zero_px = [1223.5, 1023.5]",
            "zero_px = [1e308, 1023.5]",
            &["Range", "autocollimator.zero_px[0]"],
        ),
        (
            "coupling = [[1.0, 0.0], [0.0, 1.0]]",
            "coupling = [[1e300, 0.0], [0.0, 1e300]]",
            &["Range", "autocollimator.coupling[0][0]"],
        ),
        (
            "coupling = [[1.0, 0.0], [0.0, 1.0]]",
            "coupling = [[0.001, 0.0], [0.0, 0.001]]",
            &["Range", "autocollimator.coupling", "|det|"],
        ),
    ];
    for (k, (from, to, needles)) in cases.iter().enumerate() {
        let p = system_with(&d, &format!("c{k}.toml"), &[(from, to)]);
        refused(&["config", s(&p)], needles);
    }
    // Every spot-finder setting names its own key and range.
    for (set, key) in [
        ("threshold_sigmas = 0.0", "spot.threshold_sigmas"),
        ("min_contrast_dn = -1.0", "spot.min_contrast_dn"),
        ("row_step = 9", "spot.row_step = 9; must be 1..=8"),
        ("ambiguity_ratio = 1.5", "spot.ambiguity_ratio"),
        ("min_pixels = 0", "spot.min_pixels"),
        ("window_sigmas = 2.0", "spot.window_sigmas"),
        ("saturation_dn = 0", "spot.saturation_dn"),
        ("gain_dn_per_e = -1.0", "spot.gain_dn_per_e"),
        ("max_reduced_chi2 = 0.0", "spot.max_reduced_chi2"),
        ("threshold_sigmas = nan", "spot.threshold_sigmas"),
        ("window_sigmas = inf", "spot.window_sigmas"),
    ] {
        let mut t = system_text();
        t += &format!("\n[spot]\n{set}\n");
        let p = d.join("spot.toml");
        std::fs::write(&p, t).unwrap();
        refused(&["config", s(&p)], &["Spot", key]);
    }
    // Points files: identical and collinear corners (a 3 x 2 board).
    let write_points = |name: &str, pts: &[[f64; 3]]| {
        let mut c = String::from("i,j,x_mm,y_mm,z_mm\n");
        for (k, p) in pts.iter().enumerate() {
            c += &format!("{},{},{},{},{}\n", k % 3, k / 3, p[0], p[1], p[2]);
        }
        let f = d.join(name);
        std::fs::write(&f, c).unwrap();
        system_with(
            &d,
            &format!("{name}.toml"),
            &[
                ("cols = 9", "cols = 3"),
                ("rows = 6", "rows = 2"),
                ("square_mm = 30.0", &format!("points_file = {:?}", s(&f))),
            ],
        )
    };
    let same = write_points(
        "same.csv",
        &[
            [0.0; 3],
            [30.0, 0.0, 0.0],
            [60.0, 0.0, 0.0],
            [0.0, 30.0, 0.0],
            [0.0; 3],
            [60.0, 30.0, 0.0],
        ],
    );
    refused(
        &["config", s(&same)],
        &["Range", "corners (0, 0) and (1, 1) are the same point"],
    );
    let line: Vec<[f64; 3]> = (0..6).map(|k| [10.0 * k as f64, 0.0, 0.0]).collect();
    let col = write_points("line.csv", &line);
    refused(&["config", s(&col)], &["Range", "collinear"]);
}

#[test]
fn the_spot_json_is_checked_like_system_toml() {
    let d = tmp("spotjson");
    let frame = root().join("fixtures/frames/spot-5m-full.png");
    for (cfg, needle) in [
        (
            r#"{"focal_px": 1e-300, "zero_px": [1223.5, 1023.5]}"#,
            "focal_px = 1e-300",
        ),
        (r#"{"focal_px": 14492.75, "zero_px": [1e308, 1023.5]}"#, "zero_px[0]"),
        (
            r#"{"focal_px": 14492.75, "zero_px": [1223.5, 1023.5], "coupling": [[1e300, 0], [0, 1e300]]}"#,
            "coupling[0][0]",
        ),
        (
            r#"{"focal_px": 14492.75, "zero_px": [1223.5, 1023.5], "row_step": 0}"#,
            "row_step = 0; must be 1..=8",
        ),
    ] {
        let p = d.join("ac.json");
        std::fs::write(&p, cfg).unwrap();
        refused(&["spot", s(&frame), "--config", s(&p)], &["Config", needle]);
    }
}

fn poses(dir: &Path, std_rx: f64, rho: f64, cov: Option<[[f64; 6]; 6]>) -> PathBuf {
    let id = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    let mut corr = [[0.0; 6]; 6];
    for (i, row) in corr.iter_mut().enumerate() {
        row[i] = 1.0;
    }
    corr[0][4] = rho;
    corr[4][0] = rho;
    let entry = |name: &str, tz: f64| {
        let mut e = serde_json::json!({"position": name, "R": id, "t_mm": [0.0, 0.0, tz]});
        match cov {
            Some(c) => e["cov_a"] = serde_json::json!(c),
            None => {
                e["std_a"] = serde_json::json!({"tx_um": 1.0, "ty_um": 1.0, "tz_um": 1.0,
                    "rx_arcsec": std_rx, "ry_arcsec": 1.0, "rz_arcsec": 1.0});
                e["correlation_a"] = serde_json::json!(corr);
            }
        }
        e
    };
    let p = dir.join("poses.json");
    std::fs::write(
        &p,
        serde_json::json!([entry("P0", 5000.0), entry("P1", 5001.0)]).to_string(),
    )
    .unwrap();
    p
}

#[test]
fn compare_refuses_invalid_covariances_and_is_linear_in_positions() {
    let d = tmp("compare");
    let reference = d.join("ref.csv");
    std::fs::write(&reference, "position,tx_mm,ty_mm,tz_mm,rx_arcsec,ry_arcsec,rz_arcsec,u_tx_um,u_ty_um,u_tz_um,u_rx_arcsec,u_ry_arcsec,u_rz_arcsec\nP1,0,0,1,0,0,0,1,1,1,1,1,1\n").unwrap();
    let run = |p: &Path, needles: &[&str]| {
        refused(&["compare", "--acv", s(p), "--ref", s(&reference)], needles);
    };
    run(&poses(&d, -1.0, 0.0, None), &["Format", "std_a.rx_arcsec = -1", ">= 0"]);
    run(
        &poses(&d, 1.0, 1.5, None),
        &["Format", "correlation_a[0][4] = 1.5", "[-1, 1]"],
    );
    let mut c = [[0.0; 6]; 6];
    for (i, row) in c.iter_mut().enumerate() {
        row[i] = 1e-6;
    }
    c[0][1] = 2e-6;
    c[1][0] = 2e-6;
    run(
        &poses(&d, 1.0, 0.0, Some(c)),
        &["Format", "cov_a: not positive semi-definite"],
    );
    c[0][1] = 0.0;
    c[1][0] = 0.0;
    c[2][2] = -1e-6;
    run(&poses(&d, 1.0, 0.0, Some(c)), &["Format", "negative variance"]);
    // A reference U that is not a number is refused, never printed as 0.
    let nan_ref = d.join("nan.csv");
    std::fs::write(
        &nan_ref,
        std::fs::read_to_string(&reference)
            .unwrap()
            .replace("1,1,1,1,1,1\n", "1,1,1,NaN,1,1\n"),
    )
    .unwrap();
    refused(
        &["compare", "--acv", s(&reference), "--ref", s(&nan_ref)],
        &["Format", "not"],
    );
    // 200 000 positions with one duplicate: found (a set, not a quadratic scan).
    let mut big = String::from(
        "position,tx_mm,ty_mm,tz_mm,rx_arcsec,ry_arcsec,rz_arcsec,u_tx_um,u_ty_um,u_tz_um,u_rx_arcsec,u_ry_arcsec,u_rz_arcsec\n",
    );
    for k in 0..200_000 {
        big += &format!("P{k},0,0,1,0,0,0,1,1,1,1,1,1\n");
    }
    big += "P7,0,0,1,0,0,0,1,1,1,1,1,1\n";
    let bp = d.join("big.csv");
    std::fs::write(&bp, &big).unwrap();
    refused(
        &["compare", "--acv", s(&bp), "--ref", s(&bp)],
        &["Format", "position \"P7\" twice"],
    );
    // And 200 000 positions compare (the speed is measured in benches, not asserted here).
    let ok = d.join("ok.csv");
    std::fs::write(&ok, &big[..big.rfind("P7,").unwrap()]).unwrap();
    let (code, out, err) = acv(&["compare", "--acv", s(&ok), "--ref", s(&ok)]);
    assert_eq!(code, 0, "{err}");
    assert_eq!(out.lines().count(), 200_001);
}

#[test]
fn resect_failures_say_which_input_caused_them() {
    let d = tmp("resect");
    let case: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(root().join("fixtures/resect/paper-5m-6dof.json")).unwrap())
            .unwrap();
    let write = |name: &str, edit: &dyn Fn(&mut serde_json::Value)| {
        let mut c = case.clone();
        edit(&mut c);
        let p = d.join(name);
        std::fs::write(&p, c.to_string()).unwrap();
        p
    };
    let p = write("sigma0.json", &|c| c["sigma_px"] = 0.0.into());
    refused(&["resect", s(&p)], &["invalid case file", "sigma_px = 0", "> 0"]);
    let p = write("sigma-neg.json", &|c| c["sigma_px"] = (-1.0).into());
    refused(&["resect", s(&p)], &["sigma_px = -1"]);
    let p = write("same.json", &|c| {
        let first = c["pixels"][0].clone();
        for px in c["pixels"].as_array_mut().unwrap() {
            *px = first.clone();
        }
    });
    refused(&["resect", s(&p)], &["pixels[0] and pixels[1] are the same pixel"]);
    let p = write("twin.json", &|c| {
        let px = c["pixels"][5].clone();
        c["pixels"][9] = px;
    });
    refused(&["resect", s(&p)], &["pixels[5] and pixels[9] are the same pixel"]);
    let p = write("line.json", &|c| {
        for (k, px) in c["pixels"].as_array_mut().unwrap().iter_mut().enumerate() {
            *px = serde_json::json!([100.0 + k as f64, 200.0 + 2.0 * k as f64]);
        }
    });
    refused(&["resect", s(&p)], &["pixels: all on one line"]);
    // Shuffled correspondences (a seeded reversal-and-rotation, every pixel moved).
    let p = write("shuffled.json", &|c| {
        let v = c["pixels"].as_array_mut().unwrap();
        v.reverse();
        v.rotate_left(17);
    });
    refused(
        &["resect", s(&p)],
        &["resection failed", "shuffled or mislabelled correspondences"],
    );
}

// ---------------------------------------------------------------- outputs

#[test]
fn csv_and_yaml_outputs_are_escaped() {
    // RFC 4180: the label with a comma and a newline stays one field of one row.
    let label = "a,b\nc \"q\"";
    let (code, out, err) = acv(&["measure", "--csv", "--position", label]);
    assert_eq!(code, 0, "{err}");
    let mut r = csv::ReaderBuilder::new().from_reader(out.as_bytes());
    let header = r.headers().unwrap().clone();
    let rows: Vec<csv::StringRecord> = r.records().map(Result::unwrap).collect();
    assert_eq!(rows.len(), 1);
    assert_eq!(rows[0].len(), header.len());
    assert_eq!(&rows[0][0], label);
    // YAML: control characters and quotes in the ROS camera name read back exactly.
    let name = "cam\u{1}\t\"x\"\\\u{7f}\u{2028}é";
    let sys = root().join(SYSTEM);
    let (code, out, err) = acv(&[
        "camera",
        "export",
        "--config",
        s(&sys),
        "--format",
        "ros",
        "--name",
        name,
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(!out.contains("\\u{"), "a Rust escape in YAML: {out}");
    let docs = yaml_rust2::YamlLoader::load_from_str(&out).unwrap();
    assert_eq!(docs[0]["camera_name"].as_str(), Some(name));
    // And the written file is read back by the importer.
    let d = tmp("yaml-out");
    let f = d.join("cam.yaml");
    std::fs::write(&f, &out).unwrap();
    let (code, _, err) = acv(&["camera", "import", s(&f)]);
    assert_eq!(code, 0, "{err}");
}

#[test]
fn failed_outputs_leave_nothing_half_written() {
    let d = tmp("atomic");
    let scene = root().join("fixtures/frames/board-clean.scene.json");
    let frame = d.join("frame.pgm");
    let _ = std::fs::remove_file(&frame);
    let truth = d.join("missing-folder/truth.json");
    refused(
        &["render", s(&scene), s(&frame), "--truth", s(&truth)],
        &["Io", "cannot write", "truth.json"],
    );
    assert!(!frame.exists(), "the frame must not be left behind");
    let leftovers: Vec<_> = std::fs::read_dir(&d).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert!(leftovers.is_empty(), "temporary files left: {leftovers:?}");
    // Both written when both can be.
    let truth = d.join("truth.json");
    let (code, _, err) = acv(&["render", s(&scene), s(&frame), "--truth", s(&truth)]);
    assert_eq!(code, 0, "{err}");
    assert!(frame.exists() && truth.exists());
    // A figure folder that cannot be written fails before the study, not after it.
    let file = d.join("a-file");
    std::fs::write(&file, "x").unwrap();
    let base = root().join("fixtures/sim/paper-5m.system.toml");
    refused(
        &["simulate", "--config", s(&base), "--trials", "20", "--plots", s(&file)],
        &["Io", "cannot write figures into"],
    );
}

#[test]
fn reports_say_what_they_do_not_establish() {
    // 6-DOF does not use the tilt sigma: not printed as "used in the fit".
    let (code, out, err) = acv(&["measure", "--mode", "6dof"]);
    assert_eq!(code, 0, "{err}");
    assert!(
        out.contains("not used by the 6-DOF fit") && !out.contains("used in the fit"),
        "{out}"
    );
    let (code, out, _) = acv(&["measure"]);
    assert_eq!(code, 0);
    assert!(out.contains("used in the fit 7.500 arcsec per tilt"), "{out}");
    // A fixed run says the section 8 test needs the adaptive run, and few trials are flagged.
    let base = root().join("fixtures/sim/paper-5m.system.toml");
    let (code, out, err) = acv(&["simulate", "--config", s(&base), "--trials", "20"]);
    assert_eq!(code, 0, "{err}");
    assert!(
        out.contains("JCGM 101 §8 validation of the GUM values (the * marks) needs the adaptive run"),
        "{out}"
    );
    assert!(out.contains("warning: U from only 20 converged trials"), "{out}");
    assert!(out.contains("uncertain by about 16 %"), "{out}");
    let (code, out, _) = acv(&["simulate", "--config", s(&base), "--trials", "20", "--json"]);
    assert_eq!(code, 0);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["notes"].as_array().map(Vec::len), Some(2));
}

/// The kinds around them: nesting without end in every text format, bytes that are not text.
#[test]
fn deep_nesting_and_binary_text_are_typed_errors() {
    let d = tmp("nesting");
    let deep_json = d.join("deep.json");
    std::fs::write(&deep_json, format!("{}{}", "[".repeat(100_000), "]".repeat(100_000))).unwrap();
    let deep_toml = d.join("deep.toml");
    std::fs::write(
        &deep_toml,
        format!("a = {}{}\n", "[".repeat(100_000), "]".repeat(100_000)),
    )
    .unwrap();
    let tables = d.join("tables.toml");
    std::fs::write(
        &tables,
        format!("a = {}1{}\n", "{b = ".repeat(10_000), "}".repeat(10_000)),
    )
    .unwrap();
    let binary = d.join("binary.toml");
    std::fs::write(&binary, b"\xff\xfe\x00garbage").unwrap();
    let out = d.join("o.png");
    refused(&["render", s(&deep_json), s(&out)], &["SceneFormat", "recursion limit"]);
    refused(&["resect", s(&deep_json)], &["invalid case file"]);
    refused(
        &["compare", "--acv", s(&deep_json), "--ref", s(&deep_json)],
        &["Format", "recursion limit"],
    );
    refused(&["config", s(&deep_toml)], &["Syntax", "recurse"]);
    refused(&["config", s(&tables)], &["Syntax", "recurse"]);
    refused(&["simulate", "--config", s(&deep_toml)], &["recurse"]);
    refused(&["config", s(&binary)], &["Io", "valid UTF-8"]);
    refused(&["camera", "import", s(&binary)], &["Io", "valid UTF-8"]);
}
