//! Tracking at frame rate (`acv_core::tracking`) over seeded, rendered moving-artefact
//! sequences: the path each frame took (whole frame, tracked region, reacquired), the poses
//! against the simulation's truth within their uncertainty, and the tracked results against the
//! whole-frame ones (the same frames searched with tracking off).

mod instrument_common;

use acv_core::chessboard::{self, Board, Corner};
use acv_core::image::ImageView;
use acv_core::math::Vec3;
use acv_core::pose::Pose;
use acv_core::rotation::exp_so3;
use acv_core::sequence::{Ending, Instant, Measurement, RunMode};
use acv_core::tracking::{SearchPath, Tracker, TrackingConfig};
use acv_hal::doubles::SimClock;
use acv_hal::doubles::fault::FaultPlan;
use acv_sim::instrument::{SimInstrument, Trajectory, Uniform};
use instrument_common::*;

/// Continuous measurements over `traj` (scale-4 instrument, 612×512), with `tracking`.
fn measure_run(
    traj: impl Trajectory + 'static,
    tracking: TrackingConfig,
    n: usize,
) -> (SimInstrument, Vec<Measurement>) {
    let cam = camera(4);
    let sim = SimInstrument::new(setup(&cam, 31, [0.0; 3]), traj, SimClock::new(0)).unwrap();
    let mut cfg = config(&cam);
    cfg.run = RunMode::Continuous;
    cfg.tracking = tracking;
    let (ending, ms) = run(&sim, &FaultPlan::new(), cfg, n);
    assert_eq!(ending, Ending::Stopped);
    assert_eq!(ms.len(), n);
    (sim, ms)
}

/// The pose within 4 σ of the truth at its instant, in both frames.
fn assert_within_u(m: &Measurement, truth: &Pose) {
    let (ea, eb) = errors(m.pose(), truth);
    let cov = m.covariance();
    for k in 0..6 {
        assert!(
            ea[k].abs() < 4.0 * cov.frame_a[(k, k)].sqrt(),
            "measurement {} frame A dof {k}: {:e}",
            m.index,
            ea[k]
        );
        assert!(
            eb[k].abs() < 4.0 * cov.frame_b[(k, k)].sqrt(),
            "measurement {} frame B dof {k}: {:e}",
            m.index,
            eb[k]
        );
    }
}

/// `tracked` against the same measurement with every frame searched whole: the same board and
/// spot to the detector's and the finder's convergence (their fits stop at 1e-5 px steps), so
/// the poses agree to a small fraction of their uncertainty.
fn assert_same_as_full_frame(tracked: &Measurement, full: &Measurement) {
    assert_eq!(tracked.pg_time, full.pg_time);
    let (ea, _) = errors(tracked.pose(), full.pose());
    let cov = full.covariance();
    for k in 0..6 {
        let s = cov.frame_a[(k, k)].sqrt();
        assert!(
            ea[k].abs() < 1e-2 * s,
            "measurement {} dof {k}: {:e} vs sigma {s:e}",
            full.index,
            ea[k]
        );
    }
    let ds = (tracked.spot.x_px - full.spot.x_px).hypot(tracked.spot.y_px - full.spot.y_px);
    assert!(ds < 1e-6, "spot moved by {ds:e} px");
    assert_eq!(
        tracked.spot.noise_dn, full.spot.noise_dn,
        "the full frame's noise estimate"
    );
}

/// The path expected with `full_frame_every = n` and nothing lost: frame `k` of a channel (0 the
/// first) is searched whole when `k` is a multiple of `n`.
fn periodic(k: usize, n: u32) -> SearchPath {
    if k.is_multiple_of(n as usize) {
        SearchPath::FullFrame
    } else {
        SearchPath::Tracked
    }
}

#[test]
fn a_slow_drift_is_tracked_with_the_periodic_full_frame_check() {
    // Turning at 0.6°/s and drifting 5 mm/s: a few px per frame on the 612×512 frame.
    let traj = || Uniform {
        pose0: pose(4000.0, 0.001, -0.002, 1.0, -30.0, 20.0),
        t0: Instant::from_micros(0),
        omega_rad_per_s: Vec3::new(0.0, 0.0105, 0.0),
        v_mm_per_s: Vec3::new(5.0, 0.0, -2.0),
    };
    let cfg = TrackingConfig {
        full_frame_every: 4,
        ..TrackingConfig::default()
    };
    let n = 9;
    let (sim, tracked) = measure_run(traj(), cfg, n);
    let (_, full) = measure_run(traj(), TrackingConfig::off(), n);
    for (k, (t, f)) in tracked.iter().zip(&full).enumerate() {
        // Measurement k: the board of photogrammetry frame k, the spot of autocollimation frame
        // k + 1 (the later of its bracket).
        assert_eq!(t.search.board, periodic(k, 4), "board of measurement {k}");
        assert_eq!(t.search.spot, periodic(k + 1, 4), "spot of measurement {k}");
        assert_eq!(f.search.board, SearchPath::FullFrame);
        assert_eq!(f.search.spot, SearchPath::FullFrame);
        assert_within_u(t, &sim.pose_at(t.pg_time));
        assert_same_as_full_frame(t, f);
    }
}

#[test]
fn a_jump_loses_the_track_and_the_whole_frame_reacquires_it() {
    // At 200 ms the artefact jumps 120 mm sideways (about 110 px) and turns by 0.01 rad about
    // y (the spot moves about 70 px): both far outside the tracked margins.
    let jump_us = 200_000;
    let base = Uniform {
        pose0: pose(4000.0, 0.001, -0.002, 1.0, -30.0, 20.0),
        t0: Instant::from_micros(0),
        omega_rad_per_s: Vec3::zeros(),
        v_mm_per_s: Vec3::new(4.0, 0.0, 0.0),
    };
    let traj = move |t: Instant| {
        let p = base.pose_at(t);
        if t.as_micros() < jump_us {
            p
        } else {
            Pose {
                r: exp_so3(&Vec3::new(0.0, 0.01, 0.0)) * p.r,
                t_mm: p.t_mm + Vec3::new(120.0, 0.0, 0.0),
            }
        }
    };
    let n = 11;
    let (sim, ms) = measure_run(traj, TrackingConfig::default(), n);
    let (_, full) = measure_run(traj, TrackingConfig::off(), n);
    let after = |t: Instant| t.as_micros() >= jump_us;
    let first_pg = ms
        .iter()
        .position(|m| after(m.pg_time))
        .expect("a frame after the jump");
    // The autocollimation frame after the jump is the later bracket of measurement first_pg - 1.
    let first_ac = ms
        .iter()
        .position(|m| after(m.ac_times[1]))
        .expect("an AC frame after the jump");
    let times: Vec<_> = ms.iter().map(|m| m.pg_time.as_micros()).collect();
    assert!(
        first_pg >= 2 && first_pg + 3 < n,
        "jump at measurement {first_pg}: {times:?}"
    );
    for (k, m) in ms.iter().enumerate() {
        let board = if k == first_pg {
            SearchPath::Reacquired
        } else if k == 0 {
            SearchPath::FullFrame
        } else {
            SearchPath::Tracked
        };
        let spot = if k == first_ac {
            SearchPath::Reacquired
        } else {
            SearchPath::Tracked
        };
        assert_eq!(m.search.board, board, "board of measurement {k}");
        assert_eq!(m.search.spot, spot, "spot of measurement {k}");
        // A bracket that straddles the jump interpolates across it: the tilt of that one
        // measurement is not the truth's (the tilt-agreement test is there to flag it), so only
        // the others are held to their U.
        let straddles = !after(m.ac_times[0]) && after(m.ac_times[1]);
        if !straddles {
            assert_within_u(m, &sim.pose_at(m.pg_time));
        }
        assert_same_as_full_frame(m, &full[k]);
    }
}

/// Corners found in the tracker's window against the whole frame's, on the instrument-size
/// frame (2448×2048: the window is a stripe with the full frame's decimation 3 and phase) and on
/// the scaled one (612×512: decimation 1, the tight box).
#[test]
fn tracked_corners_equal_the_full_frame_corners() {
    for (scale, bound_px) in [(1u32, 1e-5), (4, 1e-5)] {
        let cam = camera(scale);
        let mut sc = acv_sim::BoardScene::new(
            cam,
            acv_sim::PoseSpec::facing(5000.0),
            acv_sim::Board::new(9, 6, SQUARE_MM),
        );
        sc.seed = 5;
        let frames: Vec<_> = [(0.0, 0.0), (3.0, -1.5)]
            .iter()
            .map(|&(x, y)| {
                sc.pose.translation_mm = [x, y, 5000.0];
                sc.pose.rotation_vector_rad = [0.02, -0.01, 0.3];
                sc.seed += 1;
                acv_sim::render_board(&sc).expect("render")
            })
            .collect();
        let (w, h) = (frames[0].width as usize, frames[0].height as usize);
        let data: Vec<Vec<u16>> = frames.iter().map(|f| f.data.clone()).collect();
        let views: Vec<_> = data
            .iter()
            .map(|d| ImageView::packed(d, w, h).unwrap().with_bits(frames[0].bits).unwrap())
            .collect();
        let board = Board::new(9, 6);
        let mut scratch = vec![0.0f32; chessboard::scratch_len(w, h)];
        let mut c0 = [Corner::default(); 54];
        let d0 = chessboard::detect(&views[0], board, &mut scratch, &mut c0).expect("frame 0");
        let mut tr = Tracker::new();
        tr.record_board(Instant::from_micros(0), SearchPath::FullFrame, Some((&d0, &c0)));
        let win = tr
            .board_window(&TrackingConfig::default(), Instant::from_micros(50_000), (0, 0), w, h)
            .expect("a window");
        let sub = views[1].roi(win.roi).unwrap();
        let mut ct = [Corner::default(); 54];
        let dt = chessboard::detect(&sub, board, &mut scratch, &mut ct).expect("tracked");
        let mut cf = [Corner::default(); 54];
        let df = chessboard::detect(&views[1], board, &mut scratch, &mut cf).expect("full frame");
        assert!(Tracker::board_accepted(&win, &dt, &ct, (0, 0), w, h));
        assert_eq!(
            (dt.decimation, dt.count, dt.flagged),
            (df.decimation, df.count, df.flagged)
        );
        let worst = ct
            .iter()
            .zip(&cf)
            .map(|(a, b)| {
                assert_eq!((a.i, a.j, a.quality.flags), (b.i, b.j, b.quality.flags));
                (a.x - b.x).abs().max((a.y - b.y).abs())
            })
            .fold(0.0, f64::max);
        println!(
            "scale {scale}: window {:?} of {w}x{h}, d = {}, worst corner difference {worst:e} px",
            win.roi, dt.decimation
        );
        assert!(worst < bound_px, "scale {scale}: {worst:e} px");
        if scale == 1 {
            assert_eq!((win.roi.x, win.roi.width), (0, w), "a stripe keeps the decimation");
            assert!(win.roi.height < h / 2);
        }
    }
}
