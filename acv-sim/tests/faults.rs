//! Every failure mode, driven through the fault injector (or the simulated physics) and the
//! sequence, ends in its typed error, and the LED has been commanded off at every ending
//! (and is dark, unless the fault is that it cannot be switched off).

mod instrument_common;

use std::ops::ControlFlow;

use acv_core::math::Vec3;
use acv_core::sequence::{Channel, Ending, FocusTarget, RunMode, SequenceError};
use acv_core::time::Duration;
use acv_hal::doubles::SimClock;
use acv_hal::doubles::fault::{FaultPlan, FocusFault, LedFault};
use acv_sim::ExtraSpot;
use acv_sim::instrument::{SimInstrument, SimSetup};
use instrument_common::*;

fn nominal_pose() -> acv_core::pose::Pose {
    pose(5000.0, 0.003, -0.002, 0.4, 20.0, 10.0)
}

fn sim_with(edit: impl FnOnce(&mut SimSetup)) -> SimInstrument {
    let cam = camera(4);
    let mut s = setup(&cam, 11, [0.0; 3]);
    edit(&mut s);
    SimInstrument::new(s, still(nominal_pose()), SimClock::new(5_000_000)).unwrap()
}

/// Run a single measurement and return its ending, checking the LED-off invariant.
fn ending_of(
    sim: &SimInstrument,
    plan: &FaultPlan,
    edit_cfg: impl FnOnce(&mut acv_core::sequence::SequenceConfig),
) -> Ending {
    let mut cfg = config(&camera(4));
    edit_cfg(&mut cfg);
    let (ending, ms) = run(sim, plan, cfg, 10);
    assert_eq!(
        plan.last_led_command(),
        Some(false),
        "LED not commanded off at the ending {ending:?}"
    );
    if let Ending::Failed(_) = ending {
        assert!(ms.is_empty(), "a failed single sequence reported a measurement");
    }
    ending
}

fn failed(e: Ending) -> SequenceError {
    match e {
        Ending::Failed(e) => e,
        other => panic!("expected a failure, got {other:?}"),
    }
}

#[test]
fn nominal_run_completes_with_the_led_off() {
    let sim = sim_with(|_| {});
    let plan = FaultPlan::new();
    assert_eq!(ending_of(&sim, &plan, |_| {}), Ending::Completed);
    assert!(!sim.led_lit());
    // LED on for the autocollimation frame, off for the photogrammetry frame, off at the end.
    assert_eq!(plan.get(|f| f.led_commands.clone()), vec![true, false, false]);
}

#[test]
fn led_driver_fault() {
    let sim = sim_with(|_| {});
    let plan = FaultPlan::new();
    plan.with(|f| f.led = LedFault::FailsToSwitch);
    assert_eq!(
        failed(ending_of(&sim, &plan, |_| {})),
        SequenceError::LedFault { on: true }
    );
    assert!(!sim.led_lit());
}

#[test]
fn led_that_does_not_switch_off() {
    let sim = sim_with(|_| {});
    let plan = FaultPlan::new();
    plan.with(|f| f.led = LedFault::FailsOff);
    assert_eq!(
        failed(ending_of(&sim, &plan, |_| {})),
        SequenceError::LedFault { on: false }
    );
    // The off command was given at the ending; the fault is that the LED ignores it.
    assert!(sim.led_lit());
}

#[test]
fn led_stuck_dark_gives_no_spot() {
    let sim = sim_with(|_| {});
    let plan = FaultPlan::new();
    plan.with(|f| f.led = LedFault::StuckOff);
    assert_eq!(failed(ending_of(&sim, &plan, |_| {})), SequenceError::NoSpot);
    let caps = sim.captures();
    assert_eq!(caps.len(), 1);
    assert!(!caps[0].led_lit);
}

#[test]
fn focus_that_never_settles() {
    let sim = sim_with(|_| {});
    let plan = FaultPlan::new();
    plan.with(|f| f.focus = FocusFault::NeverSettles);
    let t0 = sim.clock().instant();
    let e = failed(ending_of(&sim, &plan, |_| {}));
    assert_eq!(
        e,
        SequenceError::FocusNotSettled {
            target: FocusTarget::Infinity
        }
    );
    let waited = sim.clock().instant().micros_since(t0);
    let cfg = config(&camera(4));
    assert!(
        waited >= cfg.settle_timeout.as_micros() && waited < cfg.settle_timeout.as_micros() + 10_000,
        "waited {waited} us"
    );
    assert!(sim.captures().is_empty());
    assert!(!sim.led_lit());
}

#[test]
fn focus_actuator_fault() {
    let sim = sim_with(|_| {});
    let plan = FaultPlan::new();
    plan.with(|f| f.focus = FocusFault::MoveFails);
    assert_eq!(
        failed(ending_of(&sim, &plan, |_| {})),
        SequenceError::FocusFault {
            target: FocusTarget::Infinity
        }
    );
    assert!(!sim.led_lit());
}

#[test]
fn focus_stuck_at_infinity_blurs_the_board_away() {
    let sim = sim_with(|_| {});
    let plan = FaultPlan::new();
    plan.with(|f| f.focus = FocusFault::StuckAt(FocusTarget::Infinity));
    assert_eq!(failed(ending_of(&sim, &plan, |_| {})), SequenceError::BoardNotFound);
    let caps = sim.captures();
    assert_eq!(caps[1].focus, Some(FocusTarget::Infinity));
    assert!(!sim.led_lit());
}

#[test]
fn focus_stuck_at_working_position_loses_the_spot() {
    let sim = sim_with(|_| {});
    let plan = FaultPlan::new();
    plan.with(|f| f.focus = FocusFault::StuckAt(FocusTarget::Working));
    // The wrapper claims settled while the lens is still travelling: a defocused frame.
    assert_eq!(failed(ending_of(&sim, &plan, |_| {})), SequenceError::NoSpot);
    assert!(!sim.led_lit());
}

#[test]
fn frame_timeouts_in_either_channel() {
    for (from, channel) in [(0, Channel::Autocollimation), (1, Channel::Photogrammetry)] {
        let sim = sim_with(|_| {});
        let plan = FaultPlan::new();
        plan.with(|f| f.timeout_from = Some(from));
        assert_eq!(
            failed(ending_of(&sim, &plan, |_| {})),
            SequenceError::FrameTimeout { channel }
        );
        assert!(!sim.led_lit());
    }
}

#[test]
fn a_readout_slower_than_the_deadline_is_a_timeout() {
    let sim = sim_with(|s| s.readout_us = 200_000);
    let plan = FaultPlan::new();
    assert_eq!(
        failed(ending_of(&sim, &plan, |_| {})),
        SequenceError::FrameTimeout {
            channel: Channel::Autocollimation
        }
    );
}

#[test]
fn one_dropped_frame_is_retried() {
    let sim = sim_with(|_| {});
    let plan = FaultPlan::new();
    plan.with(|f| f.drop_captures = vec![1]);
    assert_eq!(ending_of(&sim, &plan, |_| {}), Ending::Completed);
    assert_eq!(plan.get(|f| f.captures), 3);
}

#[test]
fn persistent_dropped_frames_fail() {
    let sim = sim_with(|_| {});
    let plan = FaultPlan::new();
    plan.with(|f| f.drop_captures = vec![0, 1, 2]);
    assert_eq!(
        failed(ending_of(&sim, &plan, |_| {})),
        SequenceError::FrameDropped {
            channel: Channel::Autocollimation
        }
    );
    assert_eq!(plan.get(|f| f.captures), 3, "max_dropped_frames = 2 retries");
    assert!(!sim.led_lit());
}

#[test]
fn sensor_fault() {
    let sim = sim_with(|_| {});
    let plan = FaultPlan::new();
    plan.with(|f| f.sensor_fault_at = Some(1));
    assert_eq!(
        failed(ending_of(&sim, &plan, |_| {})),
        SequenceError::CaptureFault {
            channel: Channel::Photogrammetry
        }
    );
}

#[test]
fn stale_frame_is_refused() {
    let sim = sim_with(|_| {});
    let plan = FaultPlan::new();
    plan.with(|f| {
        f.stale_capture = Some(1);
        f.stale_by_us = 50_000;
    });
    assert_eq!(
        failed(ending_of(&sim, &plan, |_| {})),
        SequenceError::StaleFrame {
            channel: Channel::Photogrammetry
        }
    );
}

#[test]
fn mirror_out_of_range_gives_no_spot() {
    let cam = camera(4);
    let sim = SimInstrument::new(
        setup(&cam, 3, [0.0; 3]),
        still(pose(5000.0, 0.0, 0.1, 0.0, 0.0, 0.0)),
        SimClock::new(0),
    )
    .unwrap();
    let plan = FaultPlan::new();
    assert_eq!(failed(ending_of(&sim, &plan, |_| {})), SequenceError::NoSpot);
    assert!(!sim.led_lit());
}

#[test]
fn ghost_gives_several_spots() {
    let sim = sim_with(|s| {
        let (cx, cy) = (s.spot.camera.intrinsics.cx, s.spot.camera.intrinsics.cy);
        s.spot.extra_spots.push(ExtraSpot {
            centre_px: [cx + 60.0, cy - 40.0],
            spot_e: 0.8 * s.spot.spot_e,
        });
    });
    let plan = FaultPlan::new();
    assert_eq!(
        failed(ending_of(&sim, &plan, |_| {})),
        SequenceError::SeveralSpots { count: 2 }
    );
    assert!(!sim.led_lit());
}

#[test]
fn overexposed_spot_is_saturated() {
    let sim = sim_with(|_| {});
    let plan = FaultPlan::new();
    let e = failed(ending_of(&sim, &plan, |c| {
        c.exposure_ac = Duration::from_micros(c.exposure_ac.as_micros() * 40)
    }));
    assert!(
        matches!(e, SequenceError::SpotSaturated { pixels } if pixels > 0),
        "{e:?}"
    );
    assert!(!sim.led_lit());
}

#[test]
fn board_cut_by_the_frame_edge() {
    let cam = camera(4);
    let sim = SimInstrument::new(
        setup(&cam, 5, [0.0; 3]),
        // Half the frame is 422 mm wide at 5 m; the board's corner grid reaches 120 mm from its
        // centre: at x = 350 mm two of its nine columns are outside.
        still(pose(5000.0, 0.0, 0.0, 0.0, 350.0, 0.0)),
        SimClock::new(0),
    )
    .unwrap();
    let plan = FaultPlan::new();
    let e = failed(ending_of(&sim, &plan, |_| {}));
    assert!(
        matches!(e, SequenceError::BoardPartiallyVisible { expected: 54, found } if found < 54),
        "{e:?}"
    );
    assert!(!sim.led_lit());
}

#[test]
fn symmetric_board_is_ambiguous() {
    let cam = camera(4);
    let mut s = setup(&cam, 5, [0.0; 3]);
    s.board.board = acv_sim::Board::new(8, 6, SQUARE_MM);
    let sim = SimInstrument::new(s, still(nominal_pose()), SimClock::new(0)).unwrap();
    let plan = FaultPlan::new();
    let (ending, ms) = run_board(
        &sim,
        &plan,
        config(&cam),
        acv_core::chessboard::Board::new(8, 6),
        Vec3::new(0.0, 0.0, -1.0),
        1,
    );
    assert_eq!(failed(ending), SequenceError::BoardAmbiguous);
    assert!(ms.is_empty());
    assert_eq!(plan.last_led_command(), Some(false));
}

#[test]
fn mirror_calibrated_on_the_wrong_side_fails_the_resection() {
    // The configuration says the mirror faces away from the printed face: the 4-DOF model then
    // sees the board from behind, a mirror image no rotation explains.
    let cam = camera(4);
    let sim = SimInstrument::new(setup(&cam, 5, [0.0; 3]), still(nominal_pose()), SimClock::new(0)).unwrap();
    let plan = FaultPlan::new();
    let (ending, ms) = run_board(&sim, &plan, config(&cam), BOARD, Vec3::new(0.0, 0.0, 1.0), 1);
    let e = failed(ending);
    assert!(matches!(e, SequenceError::Resection(_)), "{e:?}");
    assert!(ms.is_empty());
    assert_eq!(plan.last_led_command(), Some(false));
    assert!(!sim.led_lit());
}

#[test]
fn continuous_mode_spot_lost() {
    let cam = camera(4);
    // The mirror swings out of the beam 150 ms into the run.
    let p0 = nominal_pose();
    let traj = move |t: acv_core::sequence::Instant| {
        if t.as_micros() < 150_000 {
            p0
        } else {
            pose(5000.0, 0.0, 0.2, 0.4, 20.0, 10.0)
        }
    };
    let sim = SimInstrument::new(setup(&cam, 5, [0.0; 3]), traj, SimClock::new(0)).unwrap();
    let plan = FaultPlan::new();
    let (ending, ms) = run(&sim, &plan, continuous(&cam), 100);
    assert_eq!(failed(ending), SequenceError::SpotLost);
    assert!(!ms.is_empty(), "measurements before the loss");
    assert_eq!(plan.last_led_command(), Some(false));
    assert!(!sim.led_lit());
}

#[test]
fn continuous_mode_interpolation_gap() {
    let cam = camera(4);
    let sim = SimInstrument::new(setup(&cam, 5, [0.0; 3]), still(nominal_pose()), SimClock::new(0)).unwrap();
    let plan = FaultPlan::new();
    let mut cfg = continuous(&cam);
    cfg.max_interpolation_gap = Duration::from_micros(10_000);
    let (ending, ms) = run(&sim, &plan, cfg, 100);
    assert_eq!(failed(ending), SequenceError::Interpolation);
    assert!(ms.is_empty());
    assert!(!sim.led_lit());
}

#[test]
fn continuous_mode_stops_with_the_led_off() {
    let cam = camera(4);
    let sim = SimInstrument::new(setup(&cam, 5, [0.0; 3]), still(nominal_pose()), SimClock::new(0)).unwrap();
    let plan = FaultPlan::new();
    let (ending, ms) = run(&sim, &plan, continuous(&cam), 3);
    assert_eq!(ending, Ending::Stopped);
    assert_eq!(ms.len(), 3);
    // Stopped right after the third measurement, which came with an autocollimation frame (LED
    // on): the ending switched it off.
    assert_eq!(plan.last_led_command(), Some(false));
    assert!(!sim.led_lit());
    let _ = (Vec3::zeros(), ControlFlow::<()>::Continue(()), RunMode::Continuous);
}

fn continuous(cam: &acv_sim::CameraSpec) -> acv_core::sequence::SequenceConfig {
    let mut c = config(cam);
    c.run = RunMode::Continuous;
    c
}
