//! The happy path over the simulated instrument: single and continuous measurements against the
//! simulation's truth, and the full-size fixture pair through the replay sensor.

mod common;

use acv_core::math::Vec3;
use acv_core::sequence::{Ending, RunMode};
use acv_hal::doubles::fault::FaultPlan;
use acv_hal::doubles::sim::SimInstrument;
use acv_hal::doubles::SimClock;
use common::*;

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
        println!("dof {k}: A err {:+.3e} sigma {:.3e}; B err {:+.3e} sigma {:.3e}", ea[k], sa, eb[k], sb);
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
