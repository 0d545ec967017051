//! The happy path over the simulated instrument: single and continuous measurements against the
//! simulation's truth, and the full-size fixture pair through the replay sensor.

mod instrument_common;

use acv_core::math::Vec3;
use acv_core::sequence::{Ending, RunMode};
use acv_hal::doubles::SimClock;
use acv_hal::doubles::fault::FaultPlan;
use acv_sim::instrument::SimInstrument;
use instrument_common::*;

#[test]
fn single_measurement_matches_the_truth() {
    let cam = camera(4);
    let truth = pose(5000.0, 0.003, -0.002, 0.6, 40.0, -25.0);
    let sim = SimInstrument::new(setup(&cam, 7, [0.0; 3]), still(truth), SimClock::new(1_000_000)).unwrap();
    let plan = FaultPlan::new();
    let m = measure(&sim, &plan, config(&cam)).expect("measurement");
    let (ea, eb) = errors(m.pose(), &truth);
    let cov = m.covariance();
    for k in 0..6 {
        let (sa, sb) = (cov.frame_a[(k, k)].sqrt(), cov.frame_b[(k, k)].sqrt());
        println!(
            "dof {k}: A err {:+.3e} sigma {:.3e}; B err {:+.3e} sigma {:.3e}",
            ea[k], sa, eb[k], sb
        );
        assert!(ea[k].abs() < 4.0 * sa && eb[k].abs() < 4.0 * sb);
    }
    assert!(!sim.led_lit());
    assert_eq!(plan.last_led_command(), Some(false));
    let caps = sim.captures();
    assert_eq!(caps.len(), 2);
    assert!(caps[0].led_lit && caps[0].focus == Some(acv_hal::focus::FocusTarget::Infinity));
    assert!(!caps[1].led_lit && caps[1].focus == Some(acv_hal::focus::FocusTarget::Working));
    let _ = Vec3::zeros();
    let _ = (Ending::Completed, RunMode::Single);
}

#[test]
fn continuous_mode_interpolates_the_tilt_of_a_moving_artefact() {
    use acv_sim::instrument::Uniform;
    let cam = camera(4);
    // The artefact turns at 0.6°/s about the camera's y axis and drifts sideways: between two
    // autocollimation frames (about 40 ms apart) the tilt changes by about 90″.
    let traj = Uniform {
        pose0: pose(4000.0, 0.001, -0.002, 1.0, -30.0, 20.0),
        t0: acv_core::sequence::Instant::from_micros(0),
        omega_rad_per_s: Vec3::new(0.0, 0.0105, 0.0),
        v_mm_per_s: Vec3::new(5.0, 0.0, -2.0),
    };
    let sim = SimInstrument::new(setup(&cam, 21, [0.0; 3]), traj, SimClock::new(0)).unwrap();
    let plan = FaultPlan::new();
    let mut cfg = config(&cam);
    cfg.run = RunMode::Continuous;
    let (ending, ms) = run(&sim, &plan, cfg, 5);
    assert_eq!(ending, Ending::Stopped);
    assert_eq!(ms.len(), 5);
    assert!(!sim.led_lit());
    for m in &ms {
        assert!(m.tilts.interpolated);
        assert!(m.ac_times[0] < m.pg_time && m.pg_time < m.ac_times[1]);
        assert_eq!(m.tilts.time, m.pg_time);
        let truth = sim.pose_at(m.pg_time);
        let n_c = truth.r * Vec3::new(0.0, 0.0, -1.0);
        let (th, ps) = true_tilts(&n_c);
        // Statistical uncertainty only: the simulated channel is the configured one.
        let (dth, dps) = (m.tilts.theta_rad - th, m.tilts.psi_rad - ps);
        println!(
            "measurement {}: tilt error {:+.3}″ {:+.3}″ (sigma {:.3}″); bracket tilt change {:.1}″",
            m.index,
            dth * 206264.8,
            dps * 206264.8,
            m.tilts.sigma_theta_rad * 206264.8,
            0.0105 * (m.ac_times[1].micros_since(m.ac_times[0]) as f64 * 1e-6) * 206264.8
        );
        assert!(dth.abs() < 5.0 * m.tilts.sigma_theta_rad && dps.abs() < 5.0 * m.tilts.sigma_psi_rad);
        // Without interpolation the error would be half the change over the bracket: far
        // outside the statistical uncertainty.
        let half_change = 0.5 * 0.0105 * m.ac_times[1].micros_since(m.ac_times[0]) as f64 * 1e-6;
        assert!(half_change > 20.0 * m.tilts.sigma_theta_rad);
        let (ea, eb) = errors(m.pose(), &truth);
        let cov = m.covariance();
        for k in 0..6 {
            assert!(ea[k].abs() < 4.0 * cov.frame_a[(k, k)].sqrt(), "frame A dof {k}");
            assert!(eb[k].abs() < 4.0 * cov.frame_b[(k, k)].sqrt(), "frame B dof {k}");
        }
    }
}

/// The full-size pair of `fixtures/frames` (2448×2048, 5 m) through the replay sensor and the
/// driver: the instrument-size case.
#[test]
fn full_size_fixture_pair_through_the_replay_sensor() {
    use acv_core::autocollimation::Autocollimator;
    use acv_core::nalgebra::Vector2;
    use acv_core::sequence::{Artefact, Sequence, SequenceConfig};
    use acv_hal::Instrument;
    use acv_hal::doubles::ideal::{IdealFocus, IdealLed};
    use acv_hal::doubles::replay::ReplaySensor;

    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../fixtures/frames");
    let truth: acv_sim::BoardTruth =
        serde_json::from_str(&std::fs::read_to_string(dir.join("board-5m-full.truth.json")).unwrap()).unwrap();
    let spot_truth: acv_sim::SpotTruth =
        serde_json::from_str(&std::fs::read_to_string(dir.join("spot-5m-full.truth.json")).unwrap()).unwrap();
    let cam = &truth.scene.camera;
    let ac_spec = &spot_truth.scene.autocollimator;
    let ac = Autocollimator::new(ac_spec.focal_px, Vector2::new(ac_spec.zero_px[0], ac_spec.zero_px[1]));
    let mut cfg = SequenceConfig::new(cam.intrinsics, ac, SIGMA_TILT_ARCSEC / 206264.806);
    cfg.spot.gain_dn_per_e = Some(spot_truth.scene.sensor.gain_dn_per_e);
    let clock = SimClock::new(0);
    let sensor = ReplaySensor::from_files(
        &[dir.join("spot-5m-full.png"), dir.join("board-5m-full.png")],
        clock.clone(),
    )
    .unwrap();
    let mut st = Storage::new(cam.width, cam.height);
    let artefact = Artefact {
        board: BOARD,
        points_mm: &st.points,
        normal_artefact: Vec3::new(0.0, 0.0, -1.0),
    };
    let mut seq = Sequence::new(cfg, artefact, st.corners.buffers(&mut st.scratch)).unwrap();
    // The parts by `&mut` (the traits' blanket implementations).
    let (mut sensor, mut led, mut focus) = (sensor, IdealLed::default(), IdealFocus::new(clock.clone(), 3000));
    let (mut clk, mut delay) = (clock.clone(), clock);
    let mut drv = Instrument::new(&mut sensor, &mut led, &mut focus, &mut clk, &mut delay);
    let m = drv.measure(&mut seq, &mut st.frame).expect("measurement");
    assert!(!led.lit);
    assert_eq!(focus.target, Some(acv_hal::focus::FocusTarget::Working));
    assert_eq!(sensor.remaining(), 0);
    let p = &truth.pose;
    let truth_pose = rotvec_pose(p.rotation_vector_rad, p.translation_mm);
    let (ea, eb) = errors(m.pose(), &truth_pose);
    let cov = m.covariance();
    for k in 0..6 {
        let (sa, sb) = (cov.frame_a[(k, k)].sqrt(), cov.frame_b[(k, k)].sqrt());
        println!(
            "full size dof {k}: A {:+.3e} ({:.2} sigma), B {:+.3e} ({:.2} sigma)",
            ea[k],
            ea[k] / sa,
            eb[k],
            eb[k] / sb
        );
        assert!(ea[k].abs() < 4.0 * sa && eb[k].abs() < 4.0 * sb);
    }
    let [th, ps] = spot_truth.tilts_rad;
    assert!((m.tilts.theta_rad - th).abs() < 5.0 * m.tilts.sigma_theta_rad);
    assert!((m.tilts.psi_rad - ps).abs() < 5.0 * m.tilts.sigma_psi_rad);
    assert_eq!(m.board.count, 54);
}
