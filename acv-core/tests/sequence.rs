//! The measurement sequence as a pure state machine: the protocol (actions in order, answers,
//! deadlines), the LED-off before every ending, typed failures, misuse, and the tilt
//! interpolation of continuous mode. Frames are drawn here: an exactly integrated Gaussian spot
//! and a 4×4-supersampled chessboard through the core's camera model.

use acv_core::autocollimation::Autocollimator;
use acv_core::camera::Intrinsics;
use acv_core::chessboard::{self, Board};
use acv_core::image::ImageView;
use acv_core::math::Vec3;
use acv_core::nalgebra::Vector2;
use acv_core::pose::Pose;
use acv_core::rotation::{from_euler_xyz, log_so3};
use acv_core::sequence::*;

const W: usize = 640;
const H: usize = 480;
const F_PX: f64 = 1600.0;
const SQUARE_MM: f64 = 30.0;
const BOARD: Board = Board::new(9, 6);

fn camera() -> Intrinsics {
    Intrinsics::pinhole(F_PX, (W as f64 - 1.0) / 2.0, (H as f64 - 1.0) / 2.0)
}

fn autocollimator() -> Autocollimator {
    Autocollimator::new(F_PX, Vector2::new((W as f64 - 1.0) / 2.0, (H as f64 - 1.0) / 2.0))
}

fn truth() -> Pose {
    Pose {
        r: from_euler_xyz(0.004, -0.003, 0.3),
        t_mm: Vec3::new(15.0, -10.0, 1000.0),
    }
}

/// A dark frame with a Gaussian spot (σ 1.5 px, `flux` DN) at `(x, y)`, exactly pixel-integrated,
/// background 100 DN, 12 bit, no noise.
fn spot_frame(x: f64, y: f64, flux: f64) -> Vec<u16> {
    let erf = libm::erf;
    let s = 1.5 * std::f64::consts::SQRT_2;
    let g = |a: f64, c: f64| 0.5 * (erf((a + 0.5 - c) / s) - erf((a - 0.5 - c) / s));
    let mut f = vec![0u16; W * H];
    for v in 0..H {
        for u in 0..W {
            f[v * W + u] = (100.0 + flux * g(u as f64, x) * g(v as f64, y)).round() as u16;
        }
    }
    f
}

/// The spot position of a pose's mirror (`m_a = (0, 0, -1)`).
fn spot_of(p: &Pose) -> Vector2<f64> {
    autocollimator()
        .spot_from_normal(&(p.r * Vec3::new(0.0, 0.0, -1.0)))
        .unwrap()
}

/// The 9×6 board at pose `p`, 4×4 samples per pixel, black 300 DN, white 3000 DN, surround
/// 1000 DN (pinned board frame: square (0, 0) black).
fn board_frame(p: &Pose) -> Vec<u16> {
    let cam = camera();
    let rt = p.r.transpose();
    let (cols, rows) = (BOARD.cols as f64, BOARD.rows as f64);
    let mut f = vec![0u16; W * H];
    for v in 0..H {
        for u in 0..W {
            let mut acc = 0.0f64;
            for sv in 0..4 {
                for su in 0..4 {
                    let uu = u as f64 - 0.375 + 0.25 * su as f64;
                    let vv = v as f64 - 0.375 + 0.25 * sv as f64;
                    let d = Vec3::new((uu - cam.cx) / cam.fx, (vv - cam.cy) / cam.fy, 1.0);
                    // Ray s·d meets the board plane z_a = 0: (Rᵀ(s d − t))_z = 0.
                    let (rd, rtt) = (rt * d, rt * p.t_mm);
                    let s = rtt.z / rd.z;
                    let xa = rd * s - rtt;
                    let pi = (xa.x / SQUARE_MM + (cols - 1.0) / 2.0).floor() + 1.0;
                    let qi = (xa.y / SQUARE_MM + (rows - 1.0) / 2.0).floor() + 1.0;
                    acc += if pi >= 0.0 && pi <= cols && qi >= 0.0 && qi <= rows {
                        if (pi as i64 + qi as i64) % 2 == 0 {
                            300.0
                        } else {
                            3000.0
                        }
                    } else if pi >= -1.0 && pi <= cols + 1.0 && qi >= -1.0 && qi <= rows + 1.0 {
                        3000.0
                    } else {
                        1000.0
                    };
                }
            }
            f[v * W + u] = (acc / 16.0).round() as u16;
        }
    }
    f
}

fn view(f: &[u16]) -> ImageView<'_, u16> {
    ImageView::packed(f, W, H).unwrap().with_bits(12).unwrap()
}

struct Store {
    scratch: Vec<f32>,
    corners: CornerStore<54>,
    points: [[f64; 3]; 54],
}

impl Store {
    fn new() -> Self {
        let mut points = [[0.0; 3]; 54];
        board_points_mm(BOARD, SQUARE_MM, &mut points).unwrap();
        Store {
            scratch: vec![0.0; chessboard::scratch_len(W, H)],
            corners: CornerStore::default(),
            points,
        }
    }

    fn sequence(&mut self, cfg: SequenceConfig) -> Sequence<'_> {
        let artefact = Artefact {
            board: BOARD,
            points_mm: &self.points,
            normal_artefact: Vec3::new(0.0, 0.0, -1.0),
        };
        Sequence::new(cfg, artefact, self.corners.buffers(&mut self.scratch)).unwrap()
    }
}

fn config() -> SequenceConfig {
    let mut c = SequenceConfig::new(camera(), autocollimator(), 7.5 / 206_264.8);
    c.sigma_px = Some(0.02);
    c
}

/// What the test harness does at each step (the "hardware").
#[derive(Clone, Copy)]
enum Answer {
    Normal,
    LedFails,
    FocusTimeout,
    FocusError,
    CaptureTimeout,
    CaptureDropped,
    CaptureFault,
    LateFrame,
    StaleFrame,
    Stop,
}

/// Drive `seq` with well-behaved hardware except for `answer` at the `at`-th action. Returns the
/// actions seen, the events and the ending. The clock advances 1 ms per action.
fn drive(
    seq: &mut Sequence<'_>,
    frames: &[Vec<u16>],
    at: usize,
    answer: Answer,
) -> (Vec<Action>, Vec<Measurement>, Ending) {
    let mut now = Instant::from_micros(10_000_000);
    let mut actions = Vec::new();
    let mut ms = Vec::new();
    let mut next_frame = 0;
    loop {
        while let Some(ev) = seq.poll_event() {
            match ev {
                Event::Measurement(m) => ms.push(m),
                Event::Finished(e) => {
                    // The LED-off was the last action, and was acknowledged before the ending.
                    assert_eq!(actions.last(), Some(&Action::Led { on: false }));
                    assert!(seq.poll_action().is_none() && seq.poll_event().is_none());
                    assert!(seq.is_finished());
                    return (actions, ms, e);
                }
            }
        }
        let a = seq.poll_action().expect("an action while not finished");
        let k = actions.len();
        actions.push(a);
        now = now.add_micros(1000);
        let ans = if k == at { answer } else { Answer::Normal };
        if let Answer::Stop = ans {
            seq.stop(now);
            // The abandoned action must not be answered; the next is the LED-off.
            continue;
        }
        match a {
            Action::Led { .. } => {
                let r = if let Answer::LedFails = ans {
                    Err(LedFailure)
                } else {
                    Ok(())
                };
                seq.handle_led(now, r).unwrap();
            }
            Action::WaitUntil(t) => {
                // Early timeouts change nothing.
                seq.handle_timeout(Instant::from_micros(t.as_micros() - 1));
                assert!(seq.poll_action().is_none());
                now = now.max(t);
                seq.handle_timeout(now);
            }
            Action::Focus { settle_by, .. } => match ans {
                Answer::FocusTimeout => {
                    assert_eq!(seq.poll_timeout(), Some(settle_by));
                    now = settle_by;
                    seq.handle_timeout(now);
                }
                Answer::FocusError => seq.handle_focus_error(now).unwrap(),
                _ => seq.handle_focus_settled(now).unwrap(),
            },
            Action::Capture { deadline, exposure, .. } => match ans {
                Answer::CaptureTimeout => {
                    assert_eq!(seq.poll_timeout(), Some(deadline));
                    seq.handle_timeout(deadline);
                }
                Answer::CaptureDropped => seq.handle_capture_error(now, CaptureFailure::Dropped).unwrap(),
                Answer::CaptureFault => seq.handle_capture_error(now, CaptureFailure::Fault).unwrap(),
                _ => {
                    let stamp = match ans {
                        Answer::StaleFrame => now.as_micros() - 5000,
                        _ => now.as_micros() + exposure.as_micros() / 2,
                    };
                    let arrive = match ans {
                        Answer::LateFrame => deadline.add_micros(1),
                        _ => Instant::from_micros(stamp + 20_000).min(deadline),
                    };
                    now = arrive;
                    let f = &frames[next_frame % frames.len()];
                    next_frame += 1;
                    seq.handle_frame(now, Instant::from_micros(stamp), &view(f)).unwrap();
                }
            },
        }
    }
}

fn frames() -> Vec<Vec<u16>> {
    let p = truth();
    let s = spot_of(&p);
    vec![spot_frame(s.x, s.y, 50_000.0), board_frame(&p)]
}

#[test]
fn single_measurement_protocol_and_result() {
    let frames = frames();
    let mut st = Store::new();
    let mut seq = st.sequence(config());
    let (actions, ms, ending) = drive(&mut seq, &frames, usize::MAX, Answer::Normal);
    assert_eq!(ending, Ending::Completed);
    let kinds: Vec<&str> = actions
        .iter()
        .map(|a| match a {
            Action::Led { on: true } => "led on",
            Action::Led { on: false } => "led off",
            Action::WaitUntil(_) => "wait",
            Action::Focus {
                target: FocusTarget::Infinity,
                ..
            } => "focus inf",
            Action::Focus {
                target: FocusTarget::Working,
                ..
            } => "focus work",
            Action::Capture {
                channel: Channel::Autocollimation,
                ..
            } => "capture ac",
            Action::Capture {
                channel: Channel::Photogrammetry,
                ..
            } => "capture pg",
        })
        .collect();
    assert_eq!(
        kinds,
        [
            "led on",
            "wait",
            "focus inf",
            "capture ac",
            "led off",
            "wait",
            "focus work",
            "capture pg",
            "led off"
        ]
    );
    assert_eq!(ms.len(), 1);
    let m = &ms[0];
    assert_eq!(m.mode(), acv_core::resection::Mode::FourDof);
    assert_eq!(m.board.count, 54);
    assert!(!m.tilts.interpolated);
    // Noise-free frames: the corners are good to about 0.01 px (supersampled edges), which at
    // 1 m and f = 1600 px is about 6 µm laterally and 0.1 mm in depth; the tilts come from the
    // exact spot.
    let p = truth();
    assert!((m.pose().t_mm - p.t_mm).norm() < 0.3, "{:?}", m.pose().t_mm - p.t_mm);
    assert!(log_so3(&(m.pose().r * p.r.transpose())).norm() < 1e-4);
    let n = p.r * Vec3::new(0.0, 0.0, -1.0);
    let (th, ps) = acv_core::autocollimation::tilts_from_normal(&n);
    assert!((m.tilts.theta_rad - th).abs() < 1e-7 && (m.tilts.psi_rad - ps).abs() < 1e-7);
    // The constraint's sigma is the characterisation's and the spot's in quadrature.
    assert!(m.tilts.sigma_used_rad >= 7.5 / 206_264.8 && m.tilts.sigma_used_rad < 7.6 / 206_264.8);
}

#[test]
fn every_ending_is_preceded_by_led_off() {
    let frames = frames();
    // The actions of a normal run: 0 led on, 1 wait, 2 focus, 3 capture ac, 4 led off, 5 wait,
    // 6 focus, 7 capture pg, 8 final led off.
    let cases: &[(usize, Answer, Ending)] = &[
        (
            0,
            Answer::LedFails,
            Ending::Failed(SequenceError::LedFault { on: true }),
        ),
        (
            4,
            Answer::LedFails,
            Ending::Failed(SequenceError::LedFault { on: false }),
        ),
        (
            8,
            Answer::LedFails,
            Ending::Failed(SequenceError::LedFault { on: false }),
        ),
        (
            2,
            Answer::FocusTimeout,
            Ending::Failed(SequenceError::FocusNotSettled {
                target: FocusTarget::Infinity,
            }),
        ),
        (
            6,
            Answer::FocusError,
            Ending::Failed(SequenceError::FocusFault {
                target: FocusTarget::Working,
            }),
        ),
        (
            3,
            Answer::CaptureTimeout,
            Ending::Failed(SequenceError::FrameTimeout {
                channel: Channel::Autocollimation,
            }),
        ),
        (
            7,
            Answer::CaptureFault,
            Ending::Failed(SequenceError::CaptureFault {
                channel: Channel::Photogrammetry,
            }),
        ),
        (
            7,
            Answer::LateFrame,
            Ending::Failed(SequenceError::FrameTimeout {
                channel: Channel::Photogrammetry,
            }),
        ),
        (
            3,
            Answer::StaleFrame,
            Ending::Failed(SequenceError::StaleFrame {
                channel: Channel::Autocollimation,
            }),
        ),
        (1, Answer::Stop, Ending::Stopped),
        (3, Answer::Stop, Ending::Stopped),
        (7, Answer::Stop, Ending::Stopped),
    ];
    for &(at, answer, expected) in cases {
        let mut st = Store::new();
        let mut seq = st.sequence(config());
        let (actions, ms, ending) = drive(&mut seq, &frames, at, answer);
        assert_eq!(ending, expected, "at {at}");
        assert_eq!(actions.last(), Some(&Action::Led { on: false }));
        // Single mode reports its measurement only with a completed ending... unless the final
        // LED-off failed after a good measurement, which is then reported with the fault.
        assert_eq!(ms.len(), usize::from(at == 8), "at {at}");
    }
}

#[test]
fn dropped_frames_are_retried_then_fail() {
    let frames = frames();
    let mut st = Store::new();
    let mut seq = st.sequence(config());
    let (actions, ms, ending) = drive(&mut seq, &frames, 3, Answer::CaptureDropped);
    assert_eq!(ending, Ending::Completed);
    assert_eq!(ms.len(), 1);
    assert!(
        matches!(
            actions[4],
            Action::Capture {
                channel: Channel::Autocollimation,
                ..
            }
        ),
        "retried"
    );

    let mut cfg = config();
    cfg.max_dropped_frames = 0;
    let mut st = Store::new();
    let mut seq = st.sequence(cfg);
    let (_, _, ending) = drive(&mut seq, &frames, 3, Answer::CaptureDropped);
    assert_eq!(
        ending,
        Ending::Failed(SequenceError::FrameDropped {
            channel: Channel::Autocollimation
        })
    );
}

#[test]
fn image_failures_are_typed() {
    let p = truth();
    let s = spot_of(&p);
    let dark = vec![100u16; W * H];
    let board = board_frame(&p);
    let spot = spot_frame(s.x, s.y, 50_000.0);
    let two = {
        let mut f = spot_frame(s.x, s.y, 50_000.0);
        let g = spot_frame(s.x + 80.0, s.y + 30.0, 45_000.0);
        for (a, b) in f.iter_mut().zip(&g) {
            *a += *b - 100;
        }
        f
    };
    let saturated = spot_frame(s.x, s.y, 5_000_000.0)
        .iter()
        .map(|&v| v.min(4095))
        .collect::<Vec<_>>();
    let cases: Vec<(Vec<Vec<u16>>, SequenceError)> = vec![
        (vec![dark.clone()], SequenceError::NoSpot),
        (vec![two], SequenceError::SeveralSpots { count: 2 }),
        (vec![saturated], SequenceError::SpotSaturated { pixels: 0 }),
        (vec![spot.clone(), dark], SequenceError::BoardNotFound),
        (vec![spot, board.clone(), board], SequenceError::Stopped),
    ];
    for (frames, expected) in cases {
        let mut st = Store::new();
        let mut seq = st.sequence(config());
        let (_, _, ending) = drive(&mut seq, &frames, usize::MAX, Answer::Normal);
        match (ending, expected) {
            (Ending::Failed(SequenceError::SpotSaturated { pixels }), SequenceError::SpotSaturated { .. }) => {
                assert!(pixels > 0)
            }
            (Ending::Completed, SequenceError::Stopped) => {}
            (e, x) => assert_eq!(e, Ending::Failed(x)),
        }
    }
}

#[test]
fn answers_out_of_turn_are_refused_and_change_nothing() {
    let frames = frames();
    let mut st = Store::new();
    let mut seq = st.sequence(config());
    let t = Instant::from_micros(1000);
    // Before the first action is even taken.
    assert_eq!(seq.handle_led(t, Ok(())), Err(UnexpectedInput));
    assert_eq!(seq.poll_action(), Some(Action::Led { on: true }));
    assert_eq!(seq.handle_focus_settled(t), Err(UnexpectedInput));
    assert_eq!(seq.handle_frame(t, t, &view(&frames[0])), Err(UnexpectedInput));
    assert_eq!(
        seq.handle_capture_error(t, CaptureFailure::Dropped),
        Err(UnexpectedInput)
    );
    seq.handle_timeout(Instant::from_micros(u64::MAX));
    assert!(seq.poll_event().is_none());
    assert_eq!(seq.handle_led(t, Ok(())), Ok(()));
    assert!(matches!(seq.poll_action(), Some(Action::WaitUntil(_))));
    assert_eq!(seq.handle_led(t, Ok(())), Err(UnexpectedInput));
}

#[test]
fn configuration_is_validated() {
    let mut st = Store::new();
    let artefact = |pts: &'static [[f64; 3]]| Artefact {
        board: BOARD,
        points_mm: pts,
        normal_artefact: Vec3::new(0.0, 0.0, -1.0),
    };
    let pts: &'static [[f64; 3]] = Box::leak(Box::new(st.points));
    let mut bad = config();
    bad.capture_timeout = Duration::ZERO;
    assert_eq!(
        Sequence::new(bad, artefact(pts), st.corners.buffers(&mut st.scratch)).err(),
        Some(ConfigError::Timing)
    );
    let mut bad = config();
    bad.sigma_px = Some(-1.0);
    assert_eq!(
        Sequence::new(bad, artefact(pts), st.corners.buffers(&mut st.scratch)).err(),
        Some(ConfigError::Sigma)
    );
    assert_eq!(
        Sequence::new(config(), artefact(&pts[..53]), st.corners.buffers(&mut st.scratch)).err(),
        Some(ConfigError::Points { expected: 54, got: 53 })
    );
    let mut small = CornerStore::<10>::default();
    assert_eq!(
        Sequence::new(config(), artefact(pts), small.buffers(&mut st.scratch)).err(),
        Some(ConfigError::BufferTooSmall { needed: 54 })
    );
    let mut bad = config();
    bad.autocollimator.focal_px = 0.0;
    assert!(matches!(
        Sequence::new(bad, artefact(pts), st.corners.buffers(&mut st.scratch)).err(),
        Some(ConfigError::Autocollimator(_))
    ));
    // A scratch too small for the frame is a typed failure of the photogrammetry frame.
    let mut tiny = vec![0.0f32; 16];
    let mut seq = Sequence::new(config(), artefact(pts), st.corners.buffers(&mut tiny)).unwrap();
    let (_, _, ending) = drive(&mut seq, &frames(), usize::MAX, Answer::Normal);
    assert!(matches!(ending, Ending::Failed(SequenceError::ScratchTooSmall { .. })));
}

/// Continuous mode: the tilt fed to each photogrammetry frame is the linear interpolation, at
/// its timestamp, of the two bracketing autocollimation readings.
#[test]
fn continuous_mode_interpolates_linearly_in_time() {
    let p = truth();
    let s = spot_of(&p);
    // Three autocollimation frames with the spot 6 px apart each (a turning mirror), the board
    // between them.
    let ac: Vec<Vec<u16>> = (0..3)
        .map(|k| spot_frame(s.x + 6.0 * k as f64, s.y - 3.0 * k as f64, 50_000.0))
        .collect();
    let board = board_frame(&p);
    let frames = [ac[0].clone(), board.clone(), ac[1].clone(), board, ac[2].clone()];
    // The single readings, for reference.
    let reading = |f: &Vec<u16>| {
        let sp = acv_core::spot::find_spot(&view(f), &Default::default()).unwrap();
        let r = autocollimator().reading(&sp.centre(), &sp.covariance()).unwrap();
        (r.theta_rad, r.psi_rad)
    };
    let mut cfg = config();
    cfg.run = RunMode::Continuous;
    let mut st = Store::new();
    let mut seq = st.sequence(cfg);
    let mut ms = Vec::new();
    let mut times = Vec::new();
    let mut now = Instant::from_micros(0);
    let mut k = 0;
    while ms.len() < 2 {
        while let Some(ev) = seq.poll_event() {
            if let Event::Measurement(m) = ev {
                ms.push(m);
            }
        }
        if ms.len() == 2 {
            break;
        }
        now = now.add_micros(1000);
        match seq.poll_action().unwrap() {
            Action::Led { .. } => seq.handle_led(now, Ok(())).unwrap(),
            Action::WaitUntil(t) => {
                now = t;
                seq.handle_timeout(t)
            }
            Action::Focus { .. } => seq.handle_focus_settled(now).unwrap(),
            Action::Capture { .. } => {
                // Uneven frame spacing so the weights are not 1/2.
                now = now.add_micros(if k % 2 == 0 { 3000 } else { 17_000 });
                times.push(now);
                seq.handle_frame(now, now, &view(&frames[k])).unwrap();
                k += 1;
            }
        }
    }
    seq.stop(now);
    assert_eq!(seq.poll_action(), Some(Action::Led { on: false }));
    seq.handle_led(now, Ok(())).unwrap();
    assert!(matches!(seq.poll_event(), Some(Event::Finished(Ending::Stopped))));
    for (i, m) in ms.iter().enumerate() {
        let (t0, tp, t1) = (times[2 * i], times[2 * i + 1], times[2 * i + 2]);
        assert_eq!(m.ac_times, [t0, t1]);
        assert_eq!(m.pg_time, tp);
        assert!(m.tilts.interpolated);
        let w = tp.micros_since(t0) as f64 / t1.micros_since(t0) as f64;
        assert!(w > 0.05 && w < 0.95 && (w - 0.5).abs() > 0.05, "w = {w}");
        let (a, b) = (reading(&ac[i]), reading(&ac[i + 1]));
        assert!((m.tilts.theta_rad - (a.0 + w * (b.0 - a.0))).abs() < 1e-12);
        assert!((m.tilts.psi_rad - (a.1 + w * (b.1 - a.1))).abs() < 1e-12);
    }
}

/// The offline helper gives the same measurement as the sequence driven step by step, and a
/// bad frame its typed error.
#[test]
fn measure_frames_equals_the_driven_sequence() {
    let frames = frames();
    let mut st = Store::new();
    let mut seq = st.sequence(config());
    let (_, ms, _) = drive(&mut seq, &frames, usize::MAX, Answer::Normal);
    let mut st = Store::new();
    let mut seq = st.sequence(config());
    let m = measure_frames(&mut seq, Instant::from_micros(0), &view(&frames[0]), &view(&frames[1])).unwrap();
    assert_eq!(m.pose(), ms[0].pose());
    assert_eq!(m.tilts.theta_rad, ms[0].tilts.theta_rad);
    assert!(seq.is_finished());
    let mut st = Store::new();
    let mut seq = st.sequence(config());
    let dark = vec![100u16; W * H];
    assert_eq!(
        measure_frames(&mut seq, Instant::from_micros(0), &view(&dark), &view(&frames[1])).err(),
        Some(OfflineError::Failed(SequenceError::NoSpot))
    );
    let mut cfg = config();
    cfg.run = RunMode::Continuous;
    let mut st = Store::new();
    let mut seq = st.sequence(cfg);
    // Continuous mode needs a third frame to bracket the board: none comes.
    assert_eq!(
        measure_frames(&mut seq, Instant::from_micros(0), &view(&frames[0]), &view(&frames[1])).err(),
        Some(OfflineError::NoMeasurement)
    );
}

/// Continuous mode paces the autocollimation frames to `period_us`: each cycle after the first
/// starts with a wait until the previous cycle's start plus the period.
#[test]
fn continuous_mode_is_paced_to_the_period() {
    let frames = frames();
    let mut cfg = config();
    cfg.run = RunMode::Continuous;
    cfg.period = Duration::from_micros(100_000);
    let mut st = Store::new();
    let mut seq = st.sequence(cfg);
    let (actions, ms, ending) = drive(&mut seq, &frames, 40, Answer::Stop);
    assert_eq!(ending, Ending::Stopped);
    assert!(ms.len() >= 3, "{} measurements", ms.len());
    // The waits that precede an LED-on (the pacing waits), in order.
    let paces: Vec<u64> = actions
        .windows(2)
        .filter_map(|w| match w {
            [Action::WaitUntil(t), Action::Led { on: true }] => Some(t.as_micros()),
            _ => None,
        })
        .collect();
    assert!(paces.len() >= 3);
    for p in paces.windows(2) {
        // The next cycle starts when the wait ends (plus the harness's 1 ms per action).
        assert!(p[1] - p[0] >= 100_000 && p[1] - p[0] <= 102_000, "{:?}", p);
    }
    // Measurements come one per period.
    for m in ms.windows(2) {
        let dt = m[1].pg_time.micros_since(m[0].pg_time);
        assert!((100_000..=102_000).contains(&dt), "{dt}");
    }
}
