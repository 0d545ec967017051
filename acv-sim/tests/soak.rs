//! Soak (issue 13, item 7): the continuous measurement loop (`acv_hal::Instrument` over the
//! core's sequence) run for many measurements over frames of the simulated instrument, counting
//! the heap allocations of the measuring thread with a counting global allocator: after the
//! first measurements (warm-up) there must be none, and no file descriptor may be opened.
//!
//! The frames are rendered once by the simulated instrument (1/8 scale, 306×256) and handed out
//! again and again by the looping replay sensor, so the loop measures the driver, the sequence,
//! the spot finder, the detector and the resection, not the renderer (which allocates by
//! design). `ACV_SOAK_N` sets the number of measurements (default 1000); the 10⁵ run is
//! `ACV_SOAK_N=100000 cargo test --release -p acv-sim --test soak -- --nocapture` (measured
//! result in docs/run.md).
#![allow(unsafe_code)] // the counting allocator only forwards to the system allocator

mod instrument_common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::ops::ControlFlow;

use acv_core::sequence::{Artefact, Ending, RunMode, Sequence};
use acv_hal::Instrument;
use acv_hal::doubles::SimClock;
use acv_hal::doubles::fault::FaultPlan;
use acv_hal::doubles::ideal::{IdealFocus, IdealLed};
use acv_hal::doubles::replay::ReplaySensor;
use acv_sim::instrument::SimInstrument;
use instrument_common::*;

struct Counting;

thread_local! {
    static ALLOCS: Cell<u64> = const { Cell::new(0) };
}

// SAFETY: every call is forwarded unchanged to the system allocator; the counter is a
// const-initialised thread-local (no allocation to reach it).
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let _ = ALLOCS.try_with(|c| c.set(c.get() + 1));
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let _ = ALLOCS.try_with(|c| c.set(c.get() + 1));
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocs() -> u64 {
    ALLOCS.with(Cell::get)
}

fn open_fds() -> usize {
    std::fs::read_dir("/proc/self/fd").map_or(0, |d| d.count())
}

#[test]
fn continuous_measurement_allocates_nothing_per_frame_after_warm_up() {
    // The counter counts (a test that cannot fail is a defect).
    let before = allocs();
    drop(std::hint::black_box(Vec::<u8>::with_capacity(16)));
    assert!(allocs() > before);
    let n: u64 = std::env::var("ACV_SOAK_N")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1000);
    const WARM_UP: u64 = 3;
    let cam = camera(8);
    let truth = pose(4000.0, 0.002, -0.001, 0.5, 15.0, -10.0);
    // One autocollimation and one photogrammetry frame of the simulated instrument.
    let sim = SimInstrument::new(setup(&cam, 3, [0.0; 3]), still(truth), SimClock::new(0)).unwrap();
    sim.keep_frames(true);
    let mut cfg = config(&cam);
    cfg.run = RunMode::Continuous;
    let (_, first) = run(&sim, &FaultPlan::new(), cfg, 1);
    assert_eq!(first.len(), 1);
    let caps = sim.captures();
    let frames = vec![caps[0].frame.clone().unwrap(), caps[1].frame.clone().unwrap()];

    let clock = SimClock::new(1_000_000);
    let mut sensor = ReplaySensor::new(frames, clock.clone()).unwrap();
    sensor.looping = true;
    sensor.readout_us = 10_000;
    let mut inst = Instrument::new(
        sensor,
        IdealLed::default(),
        IdealFocus::new(clock.clone(), 5_000),
        clock.clone(),
        clock,
    );
    let mut st = Storage::new(cam.width, cam.height);
    let artefact = Artefact {
        board: BOARD,
        points_mm: &st.points,
        normal_artefact: acv_core::math::Vec3::new(0.0, 0.0, -1.0),
    };
    let mut seq = Sequence::new(cfg, artefact, st.corners.buffers(&mut st.scratch)).unwrap();
    let (mut count, mut at_warm_up, mut fds_at_warm_up) = (0u64, 0u64, 0usize);
    // Tracking (on by default) searches the board whole on the first frame and every 8th, and
    // refines the last frame's corners again otherwise (`chessboard::track`, warm-started from
    // the last result): the same frames must give the same pose bit for bit *per search path*
    // for the whole-frame search, and for the tracked one within 1e-3 of the pose's standard
    // uncertainty of the first tracked pose (each tracked fit starts where the last one ended and
    // applies a last Gauss–Newton step below `TRACK_TOL_PX`, so it moves by far less than
    // that); both paths must occur. (A fixed table: the measuring thread must not allocate.)
    let mut pose0: [Option<(acv_core::tracking::SearchPaths, acv_core::math::Vec3)>; 9] = [None; 9];
    let mut same_pose = true;
    let t0 = std::time::Instant::now();
    let ending = inst.run(&mut seq, &mut st.frame, |m| {
        count += 1;
        if count == WARM_UP {
            at_warm_up = allocs();
            fds_at_warm_up = open_fds();
            at_warm_up = at_warm_up.max(allocs()); // reading the fds allocates; not the loop's
        }
        let p = m.pose().t_mm;
        match pose0.iter().flatten().find(|(k, _)| *k == m.search) {
            Some((k, p0)) if k.board == acv_core::tracking::SearchPath::Tracked => {
                let cov = m.covariance();
                same_pose &= (0..3).all(|i| (p0[i] - p[i]).abs() <= 1e-3 * cov.frame_a[(i, i)].sqrt());
            }
            Some((_, p0)) => same_pose &= *p0 == p,
            None => {
                if let Some(slot) = pose0.iter_mut().find(|e| e.is_none()) {
                    *slot = Some((m.search, p));
                }
            }
        }
        if count >= n {
            ControlFlow::Break(())
        } else {
            ControlFlow::Continue(())
        }
    });
    let after = allocs();
    let secs = t0.elapsed().as_secs_f64();
    assert_eq!(ending, Ending::Stopped);
    assert_eq!(count, n);
    assert!(
        same_pose,
        "the same frames must give the same pose every time (per search path)"
    );
    assert!(
        pose0
            .iter()
            .flatten()
            .any(|(k, _)| k.board == acv_core::tracking::SearchPath::Tracked),
        "tracked: {pose0:?}"
    );
    let per_frame = (after - at_warm_up) as f64 / (2 * (n - WARM_UP)) as f64;
    println!(
        "{n} measurements ({} frames) in {secs:.1} s ({:.0} measurements/s): {} allocations after warm-up ({per_frame} per frame), fds {} -> {}",
        2 * n + 1,
        n as f64 / secs,
        after - at_warm_up,
        fds_at_warm_up,
        open_fds()
    );
    assert_eq!(after, at_warm_up, "allocations in the measuring loop after warm-up");
    assert_eq!(open_fds(), fds_at_warm_up, "file descriptors opened by the loop");
    let e = errors(&first[0].resection.pose, &truth);
    assert!(e.0[2].abs() < 4.0 * first[0].covariance().frame_a[(2, 2)].sqrt());
}
