//! Device tests against the kernel's own drivers: vivid (the virtual video test driver) for the
//! camera, and hid-cp2112 bound to an emulated CP2112 on `/dev/uhid` for the GPIO LED. The host
//! has neither, so they are `#[ignore]`d there; `bash acv-linux/vm/run.sh` boots Debian's stock
//! kernel in a VM and runs this binary with `--ignored --test-threads=1`.
//!
//! Known values (vivid 6.1, its test pattern generator): "100% White" is 254 in GREY and the
//! 16-bit formats carry the 8-bit value shifted up (Y10 `<< 2`, Y12 `<< 4`, Y16 `<< 8`);
//! "100% Black" is 0. vivid has no exposure or focus control, so the exposure path is tested for
//! its typed error and the focus actuator runs on vivid's "Integer 32 Bits" test control.

mod support;

use std::time::{Duration, Instant as StdInstant};

use acv_hal::focus::{Error as _, ErrorKind as FocusKind, FocusActuator, FocusTarget};
use acv_hal::sensor::{Error as _, ErrorKind, FrameFormat, ImageSensor};
use acv_linux::clock::monotonic_us;
use acv_linux::focus::{FocusError, FocusPositions, SettleModel, V4l2Focus};
use acv_linux::led::{GpioError, GpioLed, Polarity};
use acv_linux::sensor::V4l2Sensor;
use acv_linux::v4l2::{
    CID_EXPOSURE_ABSOLUTE, CID_GAIN, Camera, CameraError, ControlNode, CtrlDesc, ExposureControl, FourCc, Fract,
};
use embedded_hal::digital::{OutputPin, StatefulOutputPin};

const VIVID: &str = "vivid-000-vid-cap";
const W: u32 = 640;
const H: u32 = 360;
const WHITE: u32 = 254;

fn ctrl(cam: &Camera, name: &str) -> CtrlDesc {
    cam.controls()
        .find(name)
        .unwrap()
        .unwrap_or_else(|| panic!("vivid has no control {name:?}"))
}

fn set(cam: &Camera, name: &str, value: i32) {
    let d = ctrl(cam, name);
    cam.controls().set(d.id, value).unwrap();
}

fn press(cam: &Camera, name: &str) {
    set(cam, name, 0);
}

fn pattern(cam: &Camera, name: &str) {
    let d = ctrl(cam, "Test Pattern");
    let items = cam.controls().menu_items(&d).unwrap();
    let (i, _) = items
        .iter()
        .find(|(_, n)| n == name)
        .unwrap_or_else(|| panic!("no pattern {name:?}: {items:?}"));
    cam.controls().set(d.id, *i as i32).unwrap();
}

/// vivid at 25 fps with no overlay text, default pattern state, nothing injected.
fn vivid() -> Camera {
    let mut cam = Camera::open_by_name(VIVID).unwrap();
    cam.set_format(W, H, FourCc::GREY, 0).unwrap();
    let got = cam
        .set_frame_interval(Fract {
            numerator: 1,
            denominator: 25,
        })
        .unwrap();
    assert_eq!(
        got,
        Fract {
            numerator: 1,
            denominator: 25
        }
    );
    set(&cam, "OSD Text Mode", 2);
    set(&cam, "Percentage of Dropped Buffers", 0);
    set(&cam, "Timestamp Source", 0);
    pattern(&cam, "100% White");
    cam
}

fn sensor_u8(cam: Camera, stride: u32) -> V4l2Sensor<u8> {
    let mut s = V4l2Sensor::<u8>::new(cam);
    s.set_format(FrameFormat {
        width: W,
        height: H,
        stride,
        bits: 8,
    })
    .unwrap();
    s
}

#[test]
#[ignore = "needs vivid: run by acv-linux/vm/run.sh"]
fn vivid_is_found_by_name_and_lists_the_mono_formats() {
    let cam = Camera::open_by_name(VIVID).unwrap();
    assert_eq!(cam.driver(), "vivid");
    let f: Vec<FourCc> = cam.formats().unwrap().into_iter().map(|(f, _)| f).collect();
    for want in [FourCc::GREY, FourCc::Y10, FourCc::Y12, FourCc::Y16] {
        assert!(f.contains(&want), "{want} missing from {f:?}");
    }
    assert!(matches!(
        Camera::open_by_name("no-such-camera"),
        Err(CameraError::NotFound { .. })
    ));
}

/// The 16×16 checkerboard through the hal sensor: two values, constant on 16×16 blocks,
/// alternating — a wrong stride would shear it. Row padding is honoured and reported.
#[test]
#[ignore = "needs vivid: run by acv-linux/vm/run.sh"]
fn grey_checkers_with_packed_and_padded_rows() {
    for stride in [W, W + 64] {
        let cam = vivid();
        pattern(&cam, "16x16 Checkers");
        let mut s = sensor_u8(cam, stride);
        let f = s.format();
        assert_eq!((f.width, f.height, f.stride, f.bits), (W, H, stride, 8));
        let mut buf = vec![0u8; f.buffer_len()];
        let info = s.capture(&mut buf, 2_000_000).unwrap();
        assert_eq!(info.format, f);
        let px = |x: u32, y: u32| buf[(y * f.stride + x) as usize] as u32;
        let first = px(0, 0);
        assert!(first == 0 || first == WHITE, "top-left {first}");
        for y in 0..H {
            for x in 0..W {
                let same = ((x / 16) + (y / 16)) % 2 == 0;
                let want = if same { first } else { WHITE - first };
                assert_eq!(px(x, y), want, "pixel ({x}, {y}) with stride {stride}");
            }
        }
        // Zero-copy: the driver's buffer as an ImageView with stride = bytesperline.
        let cam = s.camera();
        cam.next_frame(Duration::from_secs(2), |fr| {
            let v = fr.view_u8().unwrap();
            assert_eq!(
                (v.width(), v.height(), v.stride()),
                (W as usize, H as usize, stride as usize)
            );
            assert_eq!(v.get(16, 0).unwrap() as u32, WHITE - first);
            assert_eq!(v.get(16, 16).unwrap() as u32, first);
            assert!(fr.view_u16().is_err(), "GREY is not a 16-bit view");
        })
        .unwrap();
    }
}

/// Every mono format through `V4l2Sensor<u16>`: white and a colour bar keep the 8-bit TPG
/// value shifted into the container (the note's Y16 quirk), black is 0.
#[test]
#[ignore = "needs vivid: run by acv-linux/vm/run.sh"]
fn sixteen_bit_formats_carry_the_eight_bit_value_shifted() {
    let cam = vivid();
    pattern(&cam, "100% Red");
    let mut s8 = sensor_u8(cam, W);
    let mut b8 = vec![0u8; s8.format().buffer_len()];
    s8.capture(&mut b8, 2_000_000).unwrap();
    let red8 = b8[0] as u32;
    assert!(b8.iter().all(|&p| p as u32 == red8));
    assert!(red8 > 0 && red8 < WHITE, "red luma {red8}");
    let mut s = V4l2Sensor::<u16>::new(s8.into_camera());
    for (bits, shift) in [(10u8, 2u32), (12, 4), (16, 8)] {
        s.set_format(FrameFormat::packed(W, H, bits)).unwrap();
        let f = s.format();
        assert_eq!((f.stride, f.bits), (W, bits));
        let mut buf = vec![0u16; f.buffer_len()];
        for (name, want) in [("100% White", WHITE), ("100% Black", 0), ("100% Red", red8)] {
            pattern(s.camera(), name);
            s.capture(&mut buf, 2_000_000).unwrap();
            assert!(
                buf.iter().all(|&p| p as u32 == want << shift),
                "{name} in {bits} bits: {:?}",
                &buf[..4]
            );
        }
        s.camera()
            .next_frame(Duration::from_secs(2), |fr| {
                let v = fr.view_u16().unwrap();
                assert_eq!(
                    (v.bits(), v.get(W as usize - 1, H as usize - 1).unwrap() as u32),
                    (bits, red8 << shift)
                );
            })
            .unwrap();
    }
    // A bit depth no V4L2 mono format has in the container is refused before the driver.
    let e = s.set_format(FrameFormat::packed(W, H, 14)).unwrap_err();
    assert_eq!(e.kind(), ErrorKind::Unsupported);
    let mut s8 = V4l2Sensor::<u8>::new(s.into_camera());
    assert_eq!(
        s8.set_format(FrameFormat::packed(W, H, 10)).unwrap_err().kind(),
        ErrorKind::Unsupported
    );
}

/// Timestamps are on CLOCK_MONOTONIC, increase with the frame counter, lie between the call
/// and the return of each capture (the exposure middle of a frame exposed after the call), and
/// a frame that waited in the queue is never returned.
#[test]
#[ignore = "needs vivid: run by acv-linux/vm/run.sh"]
fn timestamps_are_monotonic_fresh_and_follow_the_sequence() {
    let mut s = sensor_u8(vivid(), W);
    let interval_us = 40_000;
    assert_eq!(s.readout_us(), interval_us, "readout defaults to the frame interval");
    let mut buf = vec![0u8; s.format().buffer_len()];
    let mut last: Option<(u64, u32)> = None;
    for i in 0..8 {
        if i == 4 {
            // Let the queue fill with frames completed before the next call.
            std::thread::sleep(Duration::from_millis(300));
        }
        let called = monotonic_us();
        let info = s.capture(&mut buf, 2_000_000).unwrap();
        let returned = monotonic_us();
        let t = info.timestamp.as_micros();
        assert!(
            t >= called && t <= returned,
            "frame {i}: stamp {t} outside [{called}, {returned}]"
        );
        if let Some((t0, seq0)) = last {
            assert!(
                t > t0 && info.sequence > seq0,
                "frame {i}: ({t}, {}) after ({t0}, {seq0})",
                info.sequence
            );
            // At least one frame period apart (consecutive frames are exactly that in vivid's
            // schedule, up to its jitter, which the TCG guest makes large).
            assert!(t - t0 >= interval_us / 2, "frame {i}: {} µs after the previous", t - t0);
        }
        last = Some((t, info.sequence));
    }
    // A frame whose exposure (by the model) began before the call is skipped, however fresh its
    // buffer: with a 200 ms readout the first frames after the call started before it.
    s.set_readout_us(Some(200_000));
    let called = monotonic_us();
    let t = s.capture(&mut buf, 2_000_000).unwrap().timestamp.as_micros();
    let returned = monotonic_us();
    assert!(t >= called, "stamp {t} before the call {called}");
    assert!(
        returned - called >= 200_000 - interval_us,
        "returned after {} µs",
        returned - called
    );
    s.set_readout_us(None);

    // Start-of-exposure stamps: the flag is read, and the middle of the exposure (= the stamp,
    // the exposure being unknown on vivid) still lies between call and return.
    set(s.camera(), "Timestamp Source", 1);
    let soe = s
        .camera()
        .next_frame(Duration::from_secs(2), |fr| fr.timestamp_is_start_of_exposure)
        .unwrap();
    assert!(soe);
    for _ in 0..3 {
        let called = monotonic_us();
        let t = s.capture(&mut buf, 2_000_000).unwrap().timestamp.as_micros();
        let returned = monotonic_us();
        assert!(
            t >= called && t <= returned,
            "SOE stamp {t} outside [{called}, {returned}]"
        );
    }
}

/// Gain goes through V4L2_CID_GAIN (automatic gain switched off first); the missing exposure
/// control is a typed error, out-of-range values are refused before the driver clamps them.
#[test]
#[ignore = "needs vivid: run by acv-linux/vm/run.sh"]
fn gain_round_trips_and_missing_exposure_is_a_typed_error() {
    let mut cam = vivid();
    assert_eq!(cam.set_gain(37).unwrap(), 37);
    assert_eq!(cam.gain().unwrap(), 37);
    assert_eq!(cam.controls().get(ctrl(&cam, "Gain, Automatic").id).unwrap(), 0);
    assert_eq!(
        cam.set_gain(256),
        Err(CameraError::OutOfRange {
            what: "gain",
            value: 256,
            min: 0,
            max: 255
        })
    );
    assert_eq!(cam.gain().unwrap(), 37, "a refused value changes nothing");
    assert_eq!(
        cam.set_exposure_us(5_000),
        Err(CameraError::NoSuchControl {
            what: "exposure (V4L2_CID_EXPOSURE_ABSOLUTE)",
            id: CID_EXPOSURE_ABSOLUTE
        })
    );
    let mut s = sensor_u8(cam, W);
    let e = s.set_exposure_us(5_000).unwrap_err();
    assert_eq!(e.kind(), ErrorKind::Unsupported);
    assert!(e.to_string().contains("no exposure"), "{e}");
    assert_eq!(CID_GAIN, ctrl(s.camera(), "Gain").id);

    // An exposure control of known unit (as a sensor's V4L2_CID_EXPOSURE in lines): vivid's
    // "Alpha Component" (0..=255) standing in, 100 µs per unit.
    let alpha = ctrl(s.camera(), "Alpha Component");
    let bad = ExposureControl::Control {
        id: alpha.id,
        us_per_unit: 0.0,
    };
    assert_eq!(
        s.camera().set_exposure_control(bad),
        Err(CameraError::InvalidExposureUnit)
    );
    let good = ExposureControl::Control {
        id: alpha.id,
        us_per_unit: 100.0,
    };
    s.camera().set_exposure_control(good).unwrap();
    s.set_exposure_us(5_049).unwrap();
    assert_eq!(s.exposure_us(), 5_000, "rounded to the unit");
    assert_eq!(s.camera().controls().get(alpha.id).unwrap(), 50);
    let e = s.set_exposure_us(30_000).unwrap_err();
    assert_eq!(e.kind(), ErrorKind::Unsupported, "{e}");
    assert_eq!(s.exposure_us(), 5_000, "a refused exposure changes nothing");
}

/// With every buffer dropped no frame comes: a timeout of the asked length, typed; the stream
/// delivers again once the drops stop.
#[test]
#[ignore = "needs vivid: run by acv-linux/vm/run.sh"]
fn capture_times_out_when_no_frame_comes() {
    let mut s = sensor_u8(vivid(), W);
    let mut buf = vec![0u8; s.format().buffer_len()];
    s.capture(&mut buf, 2_000_000).unwrap();
    set(s.camera(), "Percentage of Dropped Buffers", 100);
    let t0 = StdInstant::now();
    let e = s.capture(&mut buf, 300_000).unwrap_err();
    let waited = t0.elapsed();
    assert_eq!(e.kind(), ErrorKind::Timeout, "{e}");
    assert_eq!(e.to_string(), "no frame within 300000 µs");
    assert!(waited >= Duration::from_millis(300), "returned after {waited:?}");
    set(s.camera(), "Percentage of Dropped Buffers", 0);
    s.capture(&mut buf, 2_000_000).unwrap();
    // A timeout beyond the clock's range means "no deadline", not an overflow.
    s.capture(&mut buf, u64::MAX).unwrap();
    // A buffer too small for the format is refused before anything is captured.
    let mut small = vec![0u8; s.format().buffer_len() - 1];
    assert_eq!(
        s.capture(&mut small, 2_000_000).unwrap_err().kind(),
        ErrorKind::BufferTooSmall
    );
}

/// vivid's error injections, each ending in its typed error, and the next capture recovering.
#[test]
#[ignore = "needs vivid: run by acv-linux/vm/run.sh"]
fn injected_driver_errors_are_typed_and_recovered_from() {
    let mut s = sensor_u8(vivid(), W);
    let mut buf = vec![0u8; s.format().buffer_len()];
    s.capture(&mut buf, 2_000_000).unwrap();

    // A buffer returned with V4L2_BUF_FLAG_ERROR: a dropped frame.
    press(s.camera(), "Inject V4L2_BUF_FLAG_ERROR");
    let mut kinds = Vec::new();
    for _ in 0..3 {
        match s.capture(&mut buf, 2_000_000) {
            Ok(_) => break,
            Err(e) => kinds.push((e.kind(), e.to_string())),
        }
    }
    assert_eq!(kinds.len(), 1, "{kinds:?}");
    assert_eq!(kinds[0].0, ErrorKind::Dropped);
    assert!(kinds[0].1.contains("V4L2_BUF_FLAG_ERROR"), "{}", kinds[0].1);

    // A fatal streaming error: EIO, the stream is torn down and restarted by the next capture.
    press(s.camera(), "Inject Fatal Streaming Error");
    let e = s.capture(&mut buf, 2_000_000).unwrap_err();
    assert!(
        matches!(
            e,
            acv_linux::sensor::SensorError::Camera(CameraError::Streaming {
                errno: nix::errno::Errno::EIO,
                ..
            })
        ),
        "{e:?}"
    );
    assert_eq!(e.kind(), ErrorKind::Other);
    assert!(!s.camera().is_streaming());
    s.capture(&mut buf, 2_000_000).unwrap();

    // Failing QBUF, STREAMON and REQBUFS (the latter two happen when streaming starts).
    for (button, op) in [
        ("Inject VIDIOC_QBUF Error", "VIDIOC_QBUF"),
        ("Inject VIDIOC_STREAMON Error", "VIDIOC_STREAMON"),
        ("Inject VIDIOC_REQBUFS Error", "VIDIOC_REQBUFS"),
    ] {
        s.camera().stop().unwrap();
        press(s.camera(), button);
        let e = s.capture(&mut buf, 2_000_000).unwrap_err();
        match &e {
            acv_linux::sensor::SensorError::Camera(CameraError::Streaming { op: got, .. }) => {
                assert_eq!(*got, op, "{button}")
            }
            other => panic!("{button}: {other:?}"),
        }
        assert!(
            !s.camera().is_streaming(),
            "{button}: the failed start leaves no stream"
        );
        s.capture(&mut buf, 2_000_000)
            .unwrap_or_else(|e| panic!("after {button}: {e}"));
        assert!(buf.iter().all(|&p| p as u32 == WHITE));
    }
}

/// The focus actuator on a V4L2 control: vivid has no V4L2_CID_FOCUS_ABSOLUTE (a typed error),
/// so the move/settle path runs on its "Integer 32 Bits" test control.
#[test]
#[ignore = "needs vivid: run by acv-linux/vm/run.sh"]
fn focus_moves_a_v4l2_control_and_settles_by_the_model() {
    let cam = vivid();
    let node = || ControlNode::open(cam.path()).unwrap();
    let pos = FocusPositions {
        infinity: 100,
        working: -400,
    };
    let model = SettleModel {
        base_us: 5_000,
        per_unit_us: 100.0,
        max_us: 80_000,
    };
    let e = V4l2Focus::new(node(), pos, model).unwrap_err();
    assert!(
        matches!(e, FocusError::Device(CameraError::NoSuchControl { .. })),
        "{e:?}"
    );
    assert_eq!(e.kind(), FocusKind::Other);

    let int = ctrl(&cam, "Integer 32 Bits");
    let mut f = V4l2Focus::with_control(node(), int.id, pos, model).unwrap();
    for (target, p, settle_us) in [
        (FocusTarget::Working, -400, 80_000u64),
        (FocusTarget::Infinity, 100, 55_000),
    ] {
        let t0 = StdInstant::now();
        f.move_to(target).unwrap();
        assert_eq!(
            cam.controls().get(int.id).unwrap(),
            p,
            "the control holds the commanded position"
        );
        let mut polls = 0;
        while !f.is_settled().unwrap() {
            polls += 1;
            std::thread::sleep(Duration::from_millis(2));
        }
        let took = t0.elapsed();
        assert!(polls > 0, "{target:?}: settled at once");
        assert!(
            took >= Duration::from_micros(settle_us),
            "{target:?}: settled after {took:?} < {settle_us} µs"
        );
    }
    // A calibrated position outside the control's range is refused at construction.
    let gain = ctrl(&cam, "Gain");
    let e = V4l2Focus::with_control(
        node(),
        gain.id,
        FocusPositions {
            infinity: 10,
            working: 300,
        },
        model,
    )
    .unwrap_err();
    assert_eq!(
        e,
        FocusError::OutOfRange {
            position: 300,
            min: 0,
            max: 255
        }
    );
    assert_eq!(e.kind(), FocusKind::OutOfRange);
}

/// The LED on the emulated CP2112's line 0: the pin really switches (the emulator's electrical
/// record), the read-back follows, the monitor line 1 (wired to line 0) sees it, and dropping
/// the LED leaves it dark.
#[test]
#[ignore = "needs uhid + hid-cp2112: run by acv-linux/vm/run.sh"]
fn led_switches_the_gpio_line() {
    let emu = support::cp2112::get();
    let mut led = GpioLed::by_chip_label("cp2112_gpio", 0, Polarity::ActiveHigh).unwrap();
    let monitor = gpiocdev::Request::builder()
        .on_chip(led.chip_path())
        .with_line(1)
        .as_input()
        .request()
        .unwrap();
    let level0 = || emu.pins.lock().unwrap().levels() & 1 != 0;
    let n0 = emu.pins.lock().unwrap().line0_levels.len();
    assert!(!level0() && !led.is_set_high().unwrap(), "requested dark");
    for lit in [true, false, true] {
        if lit {
            led.set_high().unwrap()
        } else {
            led.set_low().unwrap()
        }
        assert_eq!(level0(), lit, "pin level");
        assert_eq!(led.is_set_high().unwrap(), lit, "read-back");
        assert_eq!(
            monitor.value(1).unwrap() == gpiocdev::line::Value::Active,
            lit,
            "monitor line"
        );
    }
    drop(led);
    assert!(!level0(), "dropping a lit LED switches it off");
    assert_eq!(line0_changes_since(emu, n0), [true, false, true, false]);
    // A second request of a held line is refused with the kernel's EBUSY.
    let _a = GpioLed::by_chip_label("cp2112_gpio", 4, Polarity::ActiveHigh).unwrap();
    let e = GpioLed::by_chip_label("cp2112_gpio", 4, Polarity::ActiveHigh).unwrap_err();
    assert!(matches!(e, GpioError::Cdev(_)), "{e:?}");
    assert!(matches!(
        GpioLed::by_chip_label("cp2112_gpio", 8, Polarity::ActiveHigh),
        Err(GpioError::NoSuchOffset { lines: 8, .. })
    ));
    assert!(matches!(
        GpioLed::by_chip_label("no-such-chip", 0, Polarity::ActiveHigh),
        Err(GpioError::NoSuchChip(_))
    ));
}

/// The level changes of line 0 recorded since entry `n0` of the emulator's log (a leading
/// "dark" entry is the line becoming an output, not a switch).
fn line0_changes_since(emu: &support::cp2112::Cp2112, n0: usize) -> Vec<bool> {
    let log = emu.pins.lock().unwrap().line0_levels[n0..].to_vec();
    match log.split_first() {
        Some((false, rest)) => rest.to_vec(),
        _ => log,
    }
}

/// The acv-hal `Instrument` driver over the Linux parts (vivid sensor, CP2112 LED, focus on a
/// vivid control, CLOCK_MONOTONIC, thread sleep) running acv-core's measurement sequence: the
/// LED goes on for the autocollimation frame, the focus moves to infinity, and the capture
/// fails on vivid's missing exposure control — a typed capture fault, after which the LED has
/// really been switched off.
#[test]
#[ignore = "needs vivid, uhid + hid-cp2112: run by acv-linux/vm/run.sh"]
fn instrument_runs_the_sequence_over_the_linux_parts() {
    use acv_core::autocollimation::Autocollimator;
    use acv_core::camera::Intrinsics;
    use acv_core::chessboard::{self, Board};
    use acv_core::nalgebra::Vector2;
    use acv_core::sequence::{
        Artefact, Channel, CornerStore, Ending, Sequence, SequenceConfig, SequenceError, board_points_mm,
    };
    use acv_linux::clock::{LinuxClock, LinuxDelay};

    let emu = support::cp2112::get();
    let n0 = emu.pins.lock().unwrap().line0_levels.len();
    let cam = vivid();
    let int = ctrl(&cam, "Integer 32 Bits");
    let focus_node = ControlNode::open(cam.path()).unwrap();
    let model = SettleModel {
        base_us: 2_000,
        per_unit_us: 1.0,
        max_us: 20_000,
    };
    let focus = V4l2Focus::with_control(
        focus_node,
        int.id,
        FocusPositions {
            infinity: 1000,
            working: 0,
        },
        model,
    )
    .unwrap();
    let sensor = sensor_u8(cam, W);
    let led = GpioLed::by_chip_label("cp2112_gpio", 0, Polarity::ActiveHigh).unwrap();
    let mut inst = acv_hal::Instrument::new(sensor, led, focus, LinuxClock, LinuxDelay);

    let board = Board::new(9, 6);
    let mut points = [[0.0; 3]; 54];
    board_points_mm(board, 30.0, &mut points).unwrap();
    let f_px = 1000.0;
    let (cx, cy) = ((W as f64 - 1.0) / 2.0, (H as f64 - 1.0) / 2.0);
    let mut cfg = SequenceConfig::new(
        Intrinsics::pinhole(f_px, cx, cy),
        Autocollimator::new(f_px, Vector2::new(cx, cy)),
        7.5 / 206_264.8,
    );
    cfg.capture_timeout = acv_core::time::Duration::from_micros(2_000_000);
    let mut scratch = vec![0.0f32; chessboard::scratch_len(W as usize, H as usize)];
    let mut corners = CornerStore::<54>::default();
    let artefact = Artefact {
        board,
        points_mm: &points,
        normal_artefact: acv_core::math::Vec3::new(0.0, 0.0, -1.0),
    };
    let mut seq = Sequence::new(cfg, artefact, corners.buffers(&mut scratch)).unwrap();
    let mut frame = vec![0u8; W as usize * H as usize];
    let ending = inst.run(&mut seq, &mut frame, |_| std::ops::ControlFlow::Continue(()));
    assert_eq!(
        ending,
        Ending::Failed(SequenceError::CaptureFault {
            channel: Channel::Autocollimation
        })
    );
    assert!(!inst.led.is_set_high().unwrap(), "LED read back dark after the ending");
    assert_eq!(
        line0_changes_since(emu, n0),
        [true, false],
        "the LED pin was lit once, then darkened"
    );
    assert_eq!(
        inst.focus.node().controls().get(int.id).unwrap(),
        1000,
        "focus went to infinity"
    );

    // With an exposure control (vivid's "Alpha Component", 100 µs per unit) the frames flow:
    // the autocollimation frame (a black pattern: no spot) passes the sequence's freshness and
    // deadline checks on real V4L2 timestamps and ends in the typed NoSpot.
    let alpha = ctrl(inst.sensor.camera(), "Alpha Component");
    let exposure = ExposureControl::Control {
        id: alpha.id,
        us_per_unit: 100.0,
    };
    inst.sensor.camera().set_exposure_control(exposure).unwrap();
    pattern(inst.sensor.camera(), "100% Black");
    frame.fill(1);
    let n1 = emu.pins.lock().unwrap().line0_levels.len();
    let mut seq = Sequence::new(cfg, artefact, corners.buffers(&mut scratch)).unwrap();
    let ending = inst.run(&mut seq, &mut frame, |_| std::ops::ControlFlow::Continue(()));
    assert_eq!(ending, Ending::Failed(SequenceError::NoSpot));
    assert_eq!(
        inst.sensor.exposure_us() as u64,
        cfg.exposure_ac.as_micros(),
        "the autocollimation exposure was applied"
    );
    assert_eq!(
        inst.sensor.camera().controls().get(alpha.id).unwrap(),
        (cfg.exposure_ac.as_micros() / 100) as i32
    );
    assert!(frame.iter().all(|&p| p == 0), "the black frame was captured");
    assert!(!inst.led.is_set_high().unwrap());
    assert_eq!(line0_changes_since(emu, n1), [true, false]);
}

/// linux-embedded-hal's `CdevPin` (GPIO uAPI v1) is an `OutputPin` too, so it serves as the
/// acv-hal LED as it is; on a line requested active-low it inverts a second time on top of the
/// kernel, so "high" drives the pin high — the reason `GpioLed` (uAPI v2) is the crate's LED.
#[test]
#[ignore = "needs uhid + hid-cp2112: run by acv-linux/vm/run.sh"]
fn linux_embedded_hal_cdev_pin_works_but_double_inverts_active_low() {
    use linux_embedded_hal::CdevPin;
    use linux_embedded_hal::gpio_cdev::{self, LineRequestFlags};
    let emu = support::cp2112::get();
    let chip_path = acv_linux::led::find_chip("cp2112_gpio").unwrap();
    let mut chip = gpio_cdev::Chip::new(&chip_path).unwrap();
    let level = |line: u8| emu.pins.lock().unwrap().levels() & (1 << line) != 0;

    let h = chip
        .get_line(6)
        .unwrap()
        .request(LineRequestFlags::OUTPUT, 0, "cdevpin")
        .unwrap();
    let mut pin = CdevPin::new(h).unwrap();
    assert!(!level(6));
    pin.set_high().unwrap();
    assert!(level(6), "CdevPin drives an active-high LED");
    pin.set_low().unwrap();
    assert!(!level(6));

    let flags = LineRequestFlags::OUTPUT | LineRequestFlags::ACTIVE_LOW;
    let h = chip.get_line(7).unwrap().request(flags, 0, "cdevpin").unwrap();
    let mut pin = CdevPin::new(h).unwrap();
    pin.set_high().unwrap();
    assert!(
        level(7),
        "active-low request, set_high: the pin is high (inverted twice)"
    );
    pin.set_low().unwrap();
    assert!(!level(7));
}

/// An active-low LED: lit = line low, by the kernel's inversion alone.
#[test]
#[ignore = "needs uhid + hid-cp2112: run by acv-linux/vm/run.sh"]
fn active_low_led_drives_the_line_low_when_lit() {
    let emu = support::cp2112::get();
    let mut led = GpioLed::by_chip_label("cp2112_gpio", 2, Polarity::ActiveLow).unwrap();
    let level2 = || emu.pins.lock().unwrap().levels() & 0b100 != 0;
    assert!(level2(), "dark = high");
    led.set_high().unwrap();
    assert!(!level2() && led.is_set_high().unwrap());
    led.set_low().unwrap();
    assert!(level2() && led.is_set_low().unwrap());
}

/// A broken LED driver (pin stuck low) shows on the read-back, not only in the command.
#[test]
#[ignore = "needs uhid + hid-cp2112: run by acv-linux/vm/run.sh"]
fn stuck_led_pin_shows_on_the_read_back() {
    let emu = support::cp2112::get();
    emu.pins.lock().unwrap().stuck = (0b1000, 0);
    let mut led = GpioLed::by_chip_label("cp2112_gpio", 3, Polarity::ActiveHigh).unwrap();
    led.set_high().unwrap();
    assert!(!led.is_set_high().unwrap(), "read-back shows the stuck level");
    emu.pins.lock().unwrap().stuck = (0, 0);
    assert!(led.is_set_high().unwrap(), "released: the latch drives the pin again");
}

/// The DW9714 lens driver of acv-hal over linux-embedded-hal's `I2cdev` on the I²C adapter
/// that hid-cp2112 registers for the emulated chip: the words on the bus (the emulator's lens
/// log) are the calibrated codes in the DW9714's format, read back through the kernel too; a
/// repeated move writes nothing; another address is NACKed, a typed error.
#[test]
#[ignore = "needs uhid + hid-cp2112 + i2c-dev: run by acv-linux/vm/run.sh"]
fn dw9714_lens_over_the_cp2112_i2c_adapter() {
    use acv_hal::dw9714::Dw9714Positions;
    use embedded_hal::i2c::I2c;
    let emu = support::cp2112::get();
    let t0 = StdInstant::now();
    let bus = loop {
        if let Some(b) = acv_linux::discover::i2c_buses()
            .into_iter()
            .find(|b| b.name.starts_with("CP2112 SMBus Bridge"))
        {
            break b;
        }
        assert!(t0.elapsed() < Duration::from_secs(30), "no CP2112 I2C adapter");
        std::thread::sleep(Duration::from_millis(20));
    };
    assert_eq!(acv_linux::discover::find_i2c_bus(&bus.name), Some(bus.path.clone()));
    let words = || -> Vec<u16> { emu.lens.lock().unwrap().writes.iter().map(|w| w.1).collect() };
    let n0 = words().len();
    let pos = Dw9714Positions {
        infinity: 100,
        working: 700,
    };
    let mut lens = acv_linux::i2c::open_dw9714(&bus.path, 0x0c, pos, 3, 20_000).unwrap();
    assert_eq!(words().len(), n0, "nothing is written before the first move");
    lens.move_to(FocusTarget::Working).unwrap();
    assert!(!lens.is_settled().unwrap(), "settling right after the write");
    assert_eq!(words()[n0..], [700 << 4 | 3]);
    std::thread::sleep(Duration::from_millis(25));
    assert!(lens.is_settled().unwrap(), "settled after settle_us");
    lens.move_to(FocusTarget::Infinity).unwrap();
    lens.move_to(FocusTarget::Infinity).unwrap();
    assert_eq!(
        words()[n0..],
        [700 << 4 | 3, 100 << 4 | 3],
        "a repeated move writes nothing"
    );
    assert_eq!(emu.lens.lock().unwrap().code().map(|c| c.0), Some(100));
    lens.power_down().unwrap();
    assert_eq!(*words().last().unwrap(), 0x8000);
    assert_eq!(emu.lens.lock().unwrap().code(), None, "powered down");
    let (mut i2c, _) = lens.release();
    // The register read back through the kernel's I2C path (a read transfer).
    let mut back = [0u8; 2];
    i2c.read(0x0cu8, &mut back).unwrap();
    assert_eq!(u16::from_be_bytes(back), 0x8000);
    // Nobody at 0x0d: the emulator NACKs, the driver and linux-embedded-hal report it.
    let nacks = emu.lens.lock().unwrap().nacks;
    let e = i2c.write(0x0du8, &[0x12, 0x34]).unwrap_err();
    assert_eq!(emu.lens.lock().unwrap().nacks, nacks + 1, "{e:?}");
    let mut bad = acv_linux::i2c::open_dw9714(&bus.path, 0x0d, pos, 0, 0).unwrap();
    assert!(bad.move_to(FocusTarget::Working).is_err());
    assert_eq!(*words().last().unwrap(), 0x8000, "a NACKed word changes nothing");
}

/// Thread CPU time, µs (`CLOCK_THREAD_CPUTIME_ID`): the work of this thread without its waits.
fn thread_cpu_us() -> f64 {
    let t = nix::time::clock_gettime(nix::time::ClockId::CLOCK_THREAD_CPUTIME_ID).unwrap();
    t.tv_sec() as f64 * 1e6 + t.tv_nsec() as f64 * 1e-3
}

fn open_fds() -> usize {
    std::fs::read_dir("/proc/self/fd").unwrap().count()
}

/// 10³ frames through vivid and the V4L2 adapter into the core (its background estimate on
/// every frame), with the checkerboard verified in each: no file-descriptor growth during the
/// run, and none left after the sensor is dropped. Prints the rate and the adapter's CPU time
/// per frame beside a plain copy of the same bytes (the numbers of docs/benchmarks.md; TCG
/// makes both lower bounds of what hardware does).
#[test]
#[ignore = "needs vivid: run by acv-linux/vm/run.sh"]
fn soak_a_thousand_frames_without_fd_growth() {
    const N: usize = 1000;
    let (w, h) = (320u32, 180u32);
    let fds_before = open_fds();
    let mut cam = Camera::open_by_name(VIVID).unwrap();
    cam.set_format(w, h, FourCc::GREY, 0).unwrap();
    let fps = cam
        .set_frame_interval(Fract {
            numerator: 1,
            denominator: 60,
        })
        .unwrap();
    set(&cam, "OSD Text Mode", 2);
    set(&cam, "Percentage of Dropped Buffers", 0);
    pattern(&cam, "16x16 Checkers");
    let mut s = V4l2Sensor::<u8>::new(cam);
    s.set_format(FrameFormat::packed(w, h, 8)).unwrap();
    // vivid has no readout: a frame is fresh when it completes after the call.
    s.set_readout_us(Some(1));
    let mut buf = vec![0u8; s.format().buffer_len()];
    for _ in 0..5 {
        s.capture(&mut buf, 2_000_000).unwrap();
    }
    let fds_streaming = open_fds();
    let (wall0, cpu0) = (StdInstant::now(), thread_cpu_us());
    let mut last_seq = None;
    let mut background = 0.0;
    let mut core_us = 0.0;
    for i in 0..N {
        let info = s.capture(&mut buf, 2_000_000).unwrap();
        assert!(
            last_seq.is_none_or(|q| info.sequence > q),
            "frame {i}: sequence {}",
            info.sequence
        );
        last_seq = Some(info.sequence);
        let first = buf[0];
        assert!(first == 0 || first as u32 == WHITE, "frame {i}: top-left {first}");
        assert_eq!(buf[16] as u32, WHITE - first as u32, "frame {i}: the next square");
        let c0 = thread_cpu_us();
        let view = acv_core::image::ImageView::new(&buf, w as usize, h as usize, w as usize).unwrap();
        background += acv_core::spot::estimate_background(&view).level_dn;
        core_us += thread_cpu_us() - c0;
        if i % 100 == 0 {
            assert_eq!(open_fds(), fds_streaming, "frame {i}: descriptors grew");
        }
    }
    let (wall_s, cpu_us) = (wall0.elapsed().as_secs_f64(), thread_cpu_us() - cpu0);
    assert_eq!(open_fds(), fds_streaming, "descriptors grew");
    assert!(background.is_finite());
    // The same bytes copied N times: the floor of any adapter that hands over a copy.
    let src = buf.clone();
    let cpu1 = thread_cpu_us();
    for _ in 0..N {
        buf.copy_from_slice(std::hint::black_box(&src));
        std::hint::black_box(&buf);
    }
    let copy_us = thread_cpu_us() - cpu1;
    println!(
        "bench vivid {w}x{h} GREY at {}/{} s: {N} frames in {wall_s:.2} s = {:.1} frames/s; CPU per frame: adapter {:.1} µs, core (background estimate) {:.1} µs, memcpy of the frame {:.1} µs ({} B)",
        fps.numerator,
        fps.denominator,
        N as f64 / wall_s,
        (cpu_us - core_us) / N as f64,
        core_us / N as f64,
        copy_us / N as f64,
        buf.len()
    );
    drop(s);
    assert_eq!(open_fds(), fds_before, "descriptors left after the sensor is dropped");
}

/// Last (tests run in name order): vivid's "Disconnect" unregisters the device; every call is
/// then a typed Disconnected, and dropping everything does not panic.
#[test]
#[ignore = "needs vivid: run by acv-linux/vm/run.sh"]
fn zz_disconnect_is_a_typed_error() {
    let mut s = sensor_u8(vivid(), W);
    let mut buf = vec![0u8; s.format().buffer_len()];
    s.capture(&mut buf, 2_000_000).unwrap();
    press(s.camera(), "Disconnect");
    let e = s.capture(&mut buf, 2_000_000).unwrap_err();
    assert!(
        matches!(e, acv_linux::sensor::SensorError::Camera(CameraError::Disconnected)),
        "{e:?}"
    );
    assert_eq!(e.kind(), ErrorKind::Other);
    drop(s);
}
