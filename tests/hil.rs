//! Hardware in the loop through the kernel's own drivers: `acv run` (the binary, on a
//! `[devices]` system.toml) measures a moving artefact whose frames come back through V4L2.
//!
//! The optical loop is closed inside the guest of `acv-linux/vm/run.sh`:
//!
//! - **LED**: line 0 of hid-cp2112's gpiochip, the chip emulated on `/dev/uhid`
//!   (`acv-linux/tests/support/cp2112.rs`), which keeps the pin's electrical level;
//! - **lens**: the DW9714 driver of `acv-hal` over linux-embedded-hal's `I2cdev` on the same
//!   CP2112's I²C adapter (`i2c-dev`); the emulator's lens logs every word on the bus;
//! - **camera**: vivid instance 1, its HDMI output looped to its HDMI input ("Loop Video",
//!   640×480 DV timings on both, GREY), read by `acv run` as an ordinary capture node;
//! - **scene**: a thread here that reads the pin and the lens and writes the matching frame into
//!   the vivid output, one `write(2)` per output frame: the spot (LED on, lens settled at the
//!   infinity code), the dark background (LED off at infinity), the chessboard (lens settled at
//!   the working code), a defocused blur while the lens moves (40 ms after each word) or sits
//!   anywhere else. The frames are rendered by acv-sim at start (three artefact poses), each
//!   served copy tagged with a serial number in the least significant bits of its first row,
//!   and logged with the pin level, the lens code and the pose it showed. The artefact moves:
//!   the pose steps after every third LED switch-on.
//!
//! The test then reads `acv run --record`'s recording and asserts, for every captured frame,
//! that it is a frame the scene served (tag found) and that the LED the instrument had
//! commanded and the lens position it had settled at are what the scene saw when it served
//! it, and that its bytes are the served ones; for every measurement whose three frames show one
//! pose, the pose error against that pose's truth not significant under the measurement's own
//! covariance (its U and correlations; α = 0.001); the lens words on the bus; and the clean stop on SIGTERM (exit status 0,
//! the pin dark, the recording's `end`, every output line complete).
//!
//! On the host (no devices) only the scene's own check runs: its frames through the core
//! measure their truth (`hil_scene_frames_measure_their_truth`, the same test).

#![cfg(target_os = "linux")]

#[path = "../acv-linux/tests/support/cp2112.rs"]
#[allow(dead_code)]
mod cp2112;

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant as StdInstant};

use acv_core::math::{Mat3, Vec3};
use acv_core::pose::Pose;
use acv_core::rotation::{from_euler_xyz, log_so3};
use acv_core::uncertainty::pose_difference;
use acv_sim::{AutocollimatorSpec, Board, BoardScene, CameraSpec, PoseSpec, Sensor, SpotScene};
use acvision::report::STD_KEYS;
use serde_json::Value;

const W: u32 = 640;
const H: u32 = 480;
/// Focal length, px: the 9×6 board of 30 mm squares at 2.5 m spans about 230 px.
const F_PX: f64 = 2400.0;
/// The lens codes of the two positions.
const INFINITY_CODE: u16 = 100;
const WORKING_CODE: u16 = 700;
/// How long the emulated coil takes to arrive after a word, µs (the instrument waits
/// `settle_us` = 150 ms: the loop adds up to two output frames of latency, and TCG's jitter).
const LENS_MOVE_US: u64 = 40_000;
/// LED switch-ons per artefact pose.
const HOLD: usize = 3;
/// Measurements before the SIGTERM.
const MEASUREMENTS: usize = 8;
/// Serial-number bits in the first row.
const TAG_BITS: usize = 24;

fn camera() -> CameraSpec {
    CameraSpec::pinhole(W, H, F_PX)
}

/// The artefact's poses (artefact → camera).
fn poses() -> Vec<Pose> {
    [
        ([0.002, -0.003, 0.01], [-20.0, 10.0, 2500.0]),
        ([0.004, 0.001, 0.02], [0.0, 15.0, 2480.0]),
        ([-0.002, 0.004, 0.03], [25.0, -5.0, 2520.0]),
    ]
    .into_iter()
    .map(|(e, t)| Pose {
        r: from_euler_xyz(e[0], e[1], e[2]),
        t_mm: Vec3::new(t[0], t[1], t[2]),
    })
    .collect()
}

/// What a served frame showed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Shown {
    /// The autocollimation spot of pose `k`.
    Spot(usize),
    /// The dark background at infinity focus.
    Dark,
    /// The chessboard of pose `k`.
    Board(usize),
    /// A defocused blur (lens moving or elsewhere).
    Defocused,
}

/// The rendered frames (8-bit, packed rows).
struct Frames {
    spot: Vec<Vec<u8>>,
    board: Vec<Vec<u8>>,
    dark: Vec<u8>,
    defocused: Vec<u8>,
}

fn to_u8(f: &acv_frames::Frame) -> Vec<u8> {
    f.data.iter().map(|&v| v.min(255) as u8).collect()
}

/// A box blur of radius `r` px (rows, then columns): the board far out of focus.
fn box_blur(src: &[u8], r: usize) -> Vec<u8> {
    let (w, h) = (W as usize, H as usize);
    let mut tmp = vec![0u8; w * h];
    let mut out = vec![0u8; w * h];
    for y in 0..h {
        for x in 0..w {
            let (a, b) = (x.saturating_sub(r), (x + r).min(w - 1));
            let s: u32 = src[y * w + a..=y * w + b].iter().map(|&v| v as u32).sum();
            tmp[y * w + x] = (s / (b - a + 1) as u32) as u8;
        }
    }
    for y in 0..h {
        let (a, b) = (y.saturating_sub(r), (y + r).min(h - 1));
        for x in 0..w {
            let s: u32 = (a..=b).map(|yy| tmp[yy * w + x] as u32).sum();
            out[y * w + x] = (s / (b - a + 1) as u32) as u8;
        }
    }
    out
}

fn board_scene(p: &Pose, seed: u64) -> BoardScene {
    let rv = log_so3(&p.r);
    let mut s = BoardScene::new(
        camera(),
        PoseSpec {
            rotation_vector_rad: [rv.x, rv.y, rv.z],
            translation_mm: [p.t_mm.x, p.t_mm.y, p.t_mm.z],
        },
        Board::new(9, 6, 30.0),
    );
    s.sensor = Sensor::typical(8);
    s.exposure_e = 0.85 * s.sensor.full_well_e / s.board.white.max(1e-9);
    s.seed = seed;
    s
}

fn spot_scene(p: &Pose, spot_e: f64, seed: u64) -> SpotScene {
    let cam = camera();
    let n = p.r * Vec3::new(0.0, 0.0, -1.0);
    let mut s = SpotScene::instrument([n.x, n.y, n.z]);
    s.camera = cam;
    s.autocollimator = AutocollimatorSpec::new(F_PX, [cam.intrinsics.cx, cam.intrinsics.cy]);
    s.sensor = Sensor::typical(8);
    // A 1.5 px Gaussian spot peaking near 30 % of full well.
    s.spot_e = spot_e;
    s.seed = seed;
    s
}

impl Frames {
    fn render() -> Frames {
        let ps = poses();
        let board: Vec<Vec<u8>> = ps
            .iter()
            .enumerate()
            .map(|(k, p)| to_u8(&acv_sim::render_board(&board_scene(p, 100 + k as u64)).unwrap()))
            .collect();
        let spot = ps
            .iter()
            .enumerate()
            .map(|(k, p)| to_u8(&acv_sim::render_spot(&spot_scene(p, 40_000.0, 200 + k as u64)).unwrap()))
            .collect();
        let dark = to_u8(&acv_sim::render_spot(&spot_scene(&ps[0], 0.0, 300)).unwrap());
        let defocused = box_blur(&board[0], 12);
        Frames {
            spot,
            board,
            dark,
            defocused,
        }
    }

    /// The frames as raw 8-bit files in `dir` (what `acv-linux/vm/run.sh` renders on the host
    /// and ships in the initramfs: rendering takes about a minute under TCG).
    fn save(&self, dir: &Path) {
        std::fs::create_dir_all(dir).unwrap();
        for (name, f) in self.named() {
            std::fs::write(dir.join(name), f).unwrap();
        }
    }

    fn load(dir: &Path) -> Frames {
        let n = poses().len();
        let read = |name: String| {
            let b = std::fs::read(dir.join(&name)).unwrap_or_else(|e| panic!("{name}: {e}"));
            assert_eq!(b.len(), (W * H) as usize, "{name}");
            b
        };
        Frames {
            spot: (0..n).map(|k| read(format!("spot{k}.raw"))).collect(),
            board: (0..n).map(|k| read(format!("board{k}.raw"))).collect(),
            dark: read("dark.raw".into()),
            defocused: read("defocused.raw".into()),
        }
    }

    fn named(&self) -> Vec<(String, &[u8])> {
        let mut v: Vec<(String, &[u8])> = vec![
            ("dark.raw".into(), &self.dark),
            ("defocused.raw".into(), &self.defocused),
        ];
        for (k, f) in self.spot.iter().enumerate() {
            v.push((format!("spot{k}.raw"), f));
        }
        for (k, f) in self.board.iter().enumerate() {
            v.push((format!("board{k}.raw"), f));
        }
        v
    }

    fn get(&self, s: Shown) -> &[u8] {
        match s {
            Shown::Spot(k) => &self.spot[k],
            Shown::Board(k) => &self.board[k],
            Shown::Dark => &self.dark,
            Shown::Defocused => &self.defocused,
        }
    }
}

fn system_toml(i2c_bus: &str) -> String {
    let c = camera().intrinsics;
    format!(
        "# acv run in the VM: vivid's looped HDMI capture, the emulated CP2112's LED line and lens.\n\
         [camera]\nwidth = {W}\nheight = {H}\nfx = {f:?}\nfy = {f:?}\ncx = {cx:?}\ncy = {cy:?}\n\
         dist = [0.0, 0.0, 0.0, 0.0, 0.0]\n\n\
         [autocollimator]\nfocal_px = {f:?}\nzero_px = [{cx:?}, {cy:?}]\nsigma_arcsec = 7.5\n\n\
         [artefact]\ncols = 9\nrows = 6\nsquare_mm = 30.0\nmirror_normal = [0.0, 0.0, -1.0]\n\n\
         [noise]\nsigma_px = \"estimate\"\n\n\
         [devices.camera]\nname = \"vivid-001-vid-cap\"\nbits = 8\nexposure_ac_us = 1000\nexposure_pg_us = 5000\n\
         # vivid has no exposure control: its \"Alpha Component\" (0..=255) stands in, 100 µs a unit.\n\
         exposure_control = \"0x00980929\"\nexposure_unit_us = 100.0\n\n\
         [devices.led]\nchip = \"cp2112_gpio\"\noffset = 0\n\n\
         [devices.focus]\nkind = \"dw9714\"\nbus = \"{i2c_bus}\"\naddress = 0x0c\n\
         infinity = {INFINITY_CODE}\nworking = {WORKING_CODE}\nsettle_us = 150000\n\n\
         # Under TCG a chessboard frame takes about a second to process: the two autocollimation\n\
         # frames of a measurement are seconds apart (the artefact holds still in between).\n\
         [devices.run]\nled_settle_us = 120000\ncapture_timeout_us = 2000000\nsettle_timeout_us = 1000000\n\
         max_consecutive_failures = 6\nmax_interpolation_gap_us = 10000000\n",
        f = F_PX,
        cx = c.cx,
        cy = c.cy,
    )
}

/// Writes the serial number `tag` into the least significant bits of the first row.
fn put_tag(frame: &mut [u8], tag: u32) {
    for (i, px) in frame.iter_mut().take(TAG_BITS).enumerate() {
        *px = (*px & !1) | ((tag >> i) & 1) as u8;
    }
}

fn get_tag(frame: &[u8]) -> u32 {
    frame
        .iter()
        .take(TAG_BITS)
        .enumerate()
        .fold(0, |t, (i, &px)| t | (((px & 1) as u32) << i))
}

/// One frame the scene wrote into the output.
#[derive(Clone, Copy, Debug)]
struct Served {
    tag: u32,
    shown: Shown,
    led: bool,
    code: Option<u16>,
    settled: bool,
    t_us: u64,
}

/// What the scene shows for the pin level, the lens and the pose.
fn choose(led: bool, lens: Option<(u16, u64)>, now_us: u64, pose: usize) -> (Shown, bool) {
    match lens {
        Some((code, at)) if now_us >= at + LENS_MOVE_US => match code {
            INFINITY_CODE if led => (Shown::Spot(pose), true),
            INFINITY_CODE => (Shown::Dark, true),
            WORKING_CODE => (Shown::Board(pose), true),
            _ => (Shown::Defocused, true),
        },
        Some(_) => (Shown::Defocused, false),
        None => (Shown::Defocused, true),
    }
}

fn acv_bin() -> PathBuf {
    std::env::var_os("ACV_BIN").map_or_else(|| PathBuf::from(env!("CARGO_BIN_EXE_acv")), PathBuf::from)
}

fn pose_of(v: &Value) -> Pose {
    let r = &v["R"];
    let t = &v["t_mm"];
    Pose {
        r: Mat3::from_fn(|i, j| r[i][j].as_f64().unwrap()),
        t_mm: Vec3::new(t[0].as_f64().unwrap(), t[1].as_f64().unwrap(), t[2].as_f64().unwrap()),
    }
}

/// The pose error against the truth judged with the measurement's own covariance (frame A:
/// the standard uncertainties `U / 2` and the correlations of the output line): the squared
/// Mahalanobis distance, χ² with 6 degrees of freedom for an honest covariance, must not be
/// significant at the project's α = 0.001 (the alpha of its consistency tests). The frames are
/// one noise draw each, so a single component may fall just outside its U (k = 2, 95 %)
/// without anything being wrong; the joint test is the one whose failure means it. Returns the
/// distance; panics naming the largest component error.
fn check_against_truth(line: &Value, truth: &Pose, what: &str) -> f64 {
    use acv_core::nalgebra::{Matrix6, Vector6};
    let d = pose_difference(&pose_of(line), truth);
    let mut sigma = [0.0; 6];
    for (k, key) in STD_KEYS.iter().enumerate() {
        let u = line["u_k2_a"][key].as_f64().unwrap();
        assert!(u > 0.0 && u.is_finite(), "{what} {key}: U = {u}");
        sigma[k] = u / acvision::report::K;
        println!("{what} {key}: error {:+.3} U {u:.3}", d.frame_a[k]);
    }
    let rho = &line["correlation_a"];
    let cov = Matrix6::from_fn(|i, j| rho[i][j].as_f64().unwrap() * sigma[i] * sigma[j]);
    let e = Vector6::from_column_slice(&d.frame_a);
    let m2 = (e.transpose() * cov.try_inverse().expect("an invertible covariance") * e)[(0, 0)];
    let p = acv_core::consistency::chi2_sf(m2, 6);
    println!("{what}: Mahalanobis² {m2:.2} (p = {p:.3})");
    let worst = (0..6)
        .max_by(|&a, &b| (e[a] / sigma[a]).abs().total_cmp(&(e[b] / sigma[b]).abs()))
        .unwrap();
    assert!(
        p >= 1e-3,
        "{what}: the error is significant (Mahalanobis² {m2:.2}, p = {p:.2e}); largest {} {:+.3} with U {:.3}",
        STD_KEYS[worst],
        e[worst],
        2.0 * sigma[worst]
    );
    m2
}

/// The scene's frames through the core, without any driver: each pose's spot and board
/// measure that pose within U. This is what makes the VM test's truth meaningful.
#[test]
fn hil_scene_frames_measure_their_truth() {
    use acv_core::resection::Mode;
    let dir = std::env::temp_dir().join(format!("acv-hil-scene-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let cfg = dir.join("system.toml");
    std::fs::write(&cfg, system_toml("unused")).unwrap();
    let (_, sys) = acvision::run::load(&cfg).unwrap();
    let t0 = StdInstant::now();
    let frames = Frames::render();
    println!("rendered the scene's frames in {:?}", t0.elapsed());
    // The tag survives and is invisible to the core (it only touches the lowest bit).
    let mut f = frames.board[0].clone();
    put_tag(&mut f, 0x00ab_cdef);
    assert_eq!(get_tag(&f), 0x00ab_cdef);
    let write = |name: &str, px: &[u8]| {
        let p = dir.join(name);
        let frame = acv_frames::Frame {
            width: W,
            height: H,
            bits: 8,
            data: px.iter().map(|&v| v as u16).collect(),
        };
        acv_frames::write_pgm(&p, &frame).unwrap();
        p
    };
    for (k, truth) in poses().iter().enumerate() {
        let mut pg = frames.get(Shown::Board(k)).to_vec();
        put_tag(&mut pg, 0x00ff_ffff);
        let ac = write("ac.pgm", frames.get(Shown::Spot(k)));
        let pg = write("pg.pgm", &pg);
        let o = acvision::measure::measure(&sys, Mode::FourDof, &ac, &pg).unwrap_or_else(|e| panic!("pose {k}: {e}"));
        let m = acvision::measure::result_json(&o, None, None);
        check_against_truth(&m, truth, &format!("pose {k} (direct)"));
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// Writes the scene's frames into `$ACV_HIL_FRAMES_OUT` (run on the host by
/// `acv-linux/vm/run.sh`, which ships them to the guest as `$ACV_HIL_FRAMES`).
#[test]
#[ignore = "writes the HIL frames for acv-linux/vm/run.sh"]
fn hil_write_scene_frames() {
    let dir = std::env::var_os("ACV_HIL_FRAMES_OUT").expect("ACV_HIL_FRAMES_OUT names the directory to write");
    let dir = PathBuf::from(dir);
    Frames::render().save(&dir);
    let back = Frames::load(&dir);
    assert_eq!(back.named().len(), 2 + 2 * poses().len());
}

/// Waits for the emulated CP2112's I²C adapter (`CP2112 SMBus Bridge on hidrawN`) under
/// `/dev/i2c-*`; returns its name.
fn cp2112_i2c_bus() -> String {
    let t0 = StdInstant::now();
    loop {
        if let Some(b) = acv_linux::discover::i2c_buses()
            .into_iter()
            .find(|b| b.name.starts_with("CP2112 SMBus Bridge"))
        {
            return b.name;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "no CP2112 I2C adapter within 30 s"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn set_ctrl(cam: &acv_linux::v4l2::Camera, name: &str, value: i32) {
    let d = cam
        .controls()
        .find(name)
        .unwrap()
        .unwrap_or_else(|| panic!("vivid has no control {name:?}"));
    cam.controls().set(d.id, value).unwrap();
}

fn read_jsonl(p: &Path) -> Vec<Value> {
    std::fs::read_to_string(p)
        .unwrap()
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{}: {e}: {l}", p.display())))
        .collect()
}

#[test]
#[ignore = "needs vivid (instance 1: HDMI out looped to HDMI in), uhid + hid-cp2112, i2c-dev: run by acv-linux/vm/run.sh"]
fn acv_run_measures_a_moving_artefact_through_the_kernel_drivers() {
    use acv_linux::v4l2::output::VideoOutput;
    use acv_linux::v4l2::{Camera, FourCc};

    let emu = cp2112::get();
    let bus = cp2112_i2c_bus();
    let t0 = StdInstant::now();
    let frames = Arc::new(match std::env::var_os("ACV_HIL_FRAMES") {
        Some(dir) => Frames::load(Path::new(&dir)),
        None => Frames::render(),
    });
    println!("the scene's frames ready in {:?}", t0.elapsed());

    // vivid instance 1: 640×480 on the HDMI input and output, the output looped to the input.
    let mut cap = Camera::open_by_name("vivid-001-vid-cap").unwrap();
    cap.set_dv_timings(W, H).unwrap();
    set_ctrl(&cap, "Loop Video", 1);
    set_ctrl(&cap, "OSD Text Mode", 2);
    let mut out = VideoOutput::open_by_name("vivid-001-vid-out").unwrap();
    out.set_dv_timings(W, H).unwrap();
    assert_eq!(out.set_format(W, H, FourCc::GREY).unwrap(), W, "packed output rows");
    drop(cap);

    // The scene.
    let stop = Arc::new(AtomicBool::new(false));
    let served: Arc<Mutex<Vec<Served>>> = Arc::default();
    let scene = {
        let (stop, served, frames) = (stop.clone(), served.clone(), frames.clone());
        let (pins, lens) = (emu.pins.clone(), emu.lens.clone());
        std::thread::spawn(move || {
            let edges0 = pins.lock().unwrap().line0_timed.iter().filter(|c| c.1).count();
            let mut tag = 0u32;
            while !stop.load(Ordering::Relaxed) {
                // What to show is decided once the output has handed a buffer back.
                out.fill_frame(|buf| {
                    let (led, edges) = {
                        let p = pins.lock().unwrap();
                        (
                            p.levels() & 1 != 0,
                            p.line0_timed.iter().filter(|c| c.1).count() - edges0,
                        )
                    };
                    let code = lens.lock().unwrap().code();
                    let now = acv_linux::clock::monotonic_us();
                    let pose = (edges.saturating_sub(1) / HOLD).min(poses().len() - 1);
                    let (shown, settled) = choose(led, code, now, pose);
                    tag += 1;
                    buf.copy_from_slice(frames.get(shown));
                    put_tag(buf, tag);
                    served.lock().unwrap().push(Served {
                        tag,
                        shown,
                        led,
                        code: code.map(|c| c.0),
                        settled,
                        t_us: now,
                    });
                })
                .unwrap();
            }
        })
    };

    // acv run, stopped by SIGTERM after MEASUREMENTS lines.
    let dir = std::env::temp_dir().join("acv-hil");
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let cfg = dir.join("system.toml");
    std::fs::write(&cfg, system_toml(&bus)).unwrap();
    let rec = dir.join("rec");
    let mut child = Command::new(acv_bin())
        .args(["run", "--config"])
        .arg(&cfg)
        .arg("--record")
        .arg(&rec)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let pid = child.id();
    let term = move || {
        let _ = Command::new("kill").args(["-TERM", &pid.to_string()]).status();
    };
    // A watchdog: a run that stops making lines is stopped too (and then fails below).
    let watchdog_done = Arc::new(AtomicBool::new(false));
    {
        let done = watchdog_done.clone();
        std::thread::spawn(move || {
            let t0 = StdInstant::now();
            while !done.load(Ordering::Relaxed) {
                if t0.elapsed() > Duration::from_secs(180) {
                    term();
                    return;
                }
                std::thread::sleep(Duration::from_millis(100));
            }
        });
    }
    let stderr = child.stderr.take().unwrap();
    let err_thread = std::thread::spawn(move || {
        let mut lines = Vec::new();
        for l in BufReader::new(stderr).lines().map_while(Result::ok) {
            eprintln!("[acv] {l}");
            lines.push(l);
        }
        lines
    });
    let t_run = StdInstant::now();
    let mut lines: Vec<String> = Vec::new();
    let mut termed = false;
    for l in BufReader::new(child.stdout.take().unwrap()).lines() {
        let l = l.unwrap();
        lines.push(l);
        if lines.len() == MEASUREMENTS && !termed {
            term();
            termed = true;
        }
    }
    let status = child.wait().unwrap();
    let run_s = t_run.elapsed().as_secs_f64();
    watchdog_done.store(true, Ordering::Relaxed);
    let err_lines = err_thread.join().unwrap();
    stop.store(true, Ordering::Relaxed);
    scene.join().unwrap();
    let served = served.lock().unwrap().clone();
    println!(
        "acv run: {} lines in {run_s:.1} s; the scene served {} frames ({:.1}/s)",
        lines.len(),
        served.len(),
        served.len() as f64 / run_s
    );

    // The clean stop: exit status 0 after SIGTERM, the pin dark, the recording ended by the
    // signal with every measurement printed, every printed line a whole JSON object.
    assert!(termed, "acv run ended after {} lines: {err_lines:?}", lines.len());
    assert!(status.success(), "acv run: {status}: {err_lines:?}");
    assert!(
        err_lines.last().is_some_and(|l| l.contains("(stopped: signal)")),
        "{err_lines:?}"
    );
    assert_eq!(
        emu.pins.lock().unwrap().levels() & 1,
        0,
        "the LED pin is dark after the stop"
    );
    assert_eq!(emu.pins.lock().unwrap().line0_timed.last().map(|c| c.1), Some(false));
    let out: Vec<Value> = lines
        .iter()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("incomplete line {l:?}: {e}")))
        .collect();
    for (i, m) in out.iter().enumerate() {
        assert_eq!(m["index"].as_u64(), Some(i as u64));
    }
    let log = read_jsonl(&rec.join("log.jsonl"));
    let end = log.last().unwrap();
    assert_eq!(end["op"], "end");
    assert_eq!(end["reason"], "signal");
    assert_eq!(end["measurements"].as_u64(), Some(out.len() as u64));
    let last_led = log.iter().rev().find(|e| e["op"] == "led").unwrap();
    assert_eq!(last_led["on"], false, "the last LED command is off");

    // Every captured frame: served by the scene, showing what the instrument had commanded.
    let by_tag: std::collections::HashMap<u32, Served> = served.iter().map(|s| (s.tag, *s)).collect();
    let mut led_on = false;
    let mut focus: Option<&str> = None;
    let mut captured: std::collections::HashMap<u64, Served> = Default::default();
    let mut n_captures = 0;
    let mut age_max_us = 0i64;
    for e in &log {
        match e["op"].as_str().unwrap() {
            "led" => led_on = e["on"].as_bool().unwrap(),
            "focus_move" => focus = e["target"].as_str(),
            "capture" if e.get("frame").is_some() => {
                n_captures += 1;
                let f = acv_frames::read_frame(rec.join(e["frame"].as_str().unwrap())).unwrap();
                assert_eq!((f.width, f.height), (W, H));
                let bytes: Vec<u8> = f.data.iter().map(|&v| v as u8).collect();
                let tag = get_tag(&bytes);
                let s = by_tag
                    .get(&tag)
                    .unwrap_or_else(|| panic!("capture {e}: tag {tag} was never served"));
                // The frame bytes are the served ones, bit for bit (the loop copies them).
                let mut want = frames.get(s.shown).to_vec();
                put_tag(&mut want, tag);
                assert!(bytes == want, "capture {e}: the frame differs from the served {s:?}");
                assert_eq!(
                    s.led, led_on,
                    "capture {e}: LED commanded {led_on}, the scene saw {s:?}"
                );
                let code = match focus {
                    Some("infinity") => INFINITY_CODE,
                    Some("working") => WORKING_CODE,
                    other => panic!("capture before any focus move: {other:?}"),
                };
                assert_eq!(
                    s.code,
                    Some(code),
                    "capture {e}: lens at {focus:?}, the scene saw {s:?}"
                );
                assert!(
                    s.settled,
                    "capture {e}: the lens was still moving when {s:?} was served"
                );
                // How long before its (mid-exposure) stamp the frame was written.
                age_max_us = age_max_us.max(e["timestamp_us"].as_i64().unwrap() - s.t_us as i64);
                captured.insert(e["sequence"].as_u64().unwrap(), *s);
            }
            _ => {}
        }
    }
    println!(
        "{n_captures} captures, each the served frame of the commanded LED and lens state \
         (written at most {age_max_us} µs before its stamp)"
    );

    // Poses: every measurement whose frames show one pose is within U of it.
    let truth = poses();
    let mut per_pose = vec![0usize; truth.len()];
    let mut worst = 0.0f64;
    for m in &out {
        let fs = &m["frame_sequences"];
        let seqs = [&fs["ac"][0], &fs["pg"], &fs["ac"][1]].map(|v| v.as_u64().unwrap());
        let shown = seqs.map(|q| captured[&q].shown);
        let (a0, pg, a1) = match shown {
            [Shown::Spot(a), Shown::Board(b), Shown::Spot(c)] => (a, b, c),
            other => panic!("measurement {}: frames {other:?}", m["index"]),
        };
        if a0 == pg && pg == a1 {
            per_pose[pg] += 1;
            worst = worst.max(check_against_truth(
                m,
                &truth[pg],
                &format!("measurement {} pose {pg}", m["index"]),
            ));
        } else {
            println!(
                "measurement {}: the artefact moved ({a0}, {pg}, {a1}): not compared",
                m["index"]
            );
        }
    }
    println!("measurements per pose {per_pose:?}; largest Mahalanobis² {worst:.2}");
    assert!(
        per_pose.iter().filter(|&&n| n > 0).count() >= 2,
        "the moving artefact was measured at fewer than two poses: {per_pose:?}"
    );

    // The lens: the DW9714 words the kernel put on the CP2112's bus, alternating infinity and
    // working (direct mode, no power-down), infinity first.
    // A transfer whose status reply came after the driver's 50 ms timeout (TCG) is retried by
    // the next sequence with the same word: repeats are collapsed.
    let mut words: Vec<u16> = emu.lens.lock().unwrap().writes.iter().map(|w| w.1).collect();
    words.dedup();
    assert!(words.len() >= 2 * out.len(), "{words:?}");
    for (i, w) in words.iter().enumerate() {
        let want = if i % 2 == 0 { INFINITY_CODE } else { WORKING_CODE } << 4;
        assert_eq!(*w, want, "lens word {i}: {words:?}");
    }
    assert_eq!(emu.lens.lock().unwrap().nacks, 0);
}
