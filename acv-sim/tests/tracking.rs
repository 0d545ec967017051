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

/// `tracked` against the same measurement with every frame searched whole: the same spot to the
/// finder's convergence, and the board's corners from the tracked detector, which fits each
/// corner on a band of pixels placed from the previous frame's blur instead of this frame's
/// (see `the_tracked_detector_agrees_with_the_full_frame_detector_within_sigma`: corner
/// differences of RMS below 0.32 σ, mostly independent from corner to corner). The poses then
/// agree within a tenth of their uncertainty (54 corners: 0.32/√54 ≈ 0.04 σ for independent
/// differences, a margin of 2.3 for what is common to the corners). With the earlier tracked
/// mode (the detector on a window of the frame, the same computation) this was 1e-2.
fn assert_same_as_full_frame(tracked: &Measurement, full: &Measurement) {
    assert_eq!(tracked.pg_time, full.pg_time);
    let (ea, _) = errors(tracked.pose(), full.pose());
    let cov = full.covariance();
    for k in 0..6 {
        let s = cov.frame_a[(k, k)].sqrt();
        assert!(
            ea[k].abs() < 0.1 * s,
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

/// Render the 9×6 board of the tracking tests at `scale` with a lateral offset `(x, y)` mm at
/// 5 m, seeded.
fn render_at(scale: u32, x_mm: f64, y_mm: f64, seed: u64) -> acv_frames::Frame {
    let mut sc = acv_sim::BoardScene::new(
        camera(scale),
        acv_sim::PoseSpec::facing(5000.0),
        acv_sim::Board::new(9, 6, SQUARE_MM),
    );
    sc.seed = seed;
    sc.pose.translation_mm = [x_mm, y_mm, 5000.0];
    sc.pose.rotation_vector_rad = [0.02, -0.01, 0.3];
    acv_sim::render_board(&sc).expect("render")
}

fn view(f: &acv_frames::Frame) -> ImageView<'_, u16> {
    ImageView::packed(&f.data, f.width as usize, f.height as usize)
        .unwrap()
        .with_bits(f.bits)
        .unwrap()
}

/// The largest corner difference between `a` and `b` in px and in units of `b`'s sigma, and
/// the RMS of the differences in sigma, with the labels and flags asserted equal.
fn worst_difference(a: &[Corner], b: &[Corner]) -> (f64, f64, f64) {
    let mut sum2 = 0.0;
    let (px, sg) = a.iter().zip(b).fold((0.0f64, 0.0f64), |(px, sg), (a, b)| {
        assert_eq!((a.i, a.j, a.quality.flags), (b.i, b.j, b.quality.flags));
        let d = (a.x - b.x).hypot(a.y - b.y);
        sum2 += (d / b.sigma_px).powi(2);
        (px.max(d), sg.max(d / b.sigma_px))
    });
    (px, sg, (sum2 / a.len() as f64).sqrt())
}

/// The tracked detector (`chessboard::track`: each corner refined again from the last frame's
/// fit, no search) against the whole-frame detector on the same frame, on the instrument frame
/// (2448×2048) and the scaled one (612×512). A board moving at constant velocity (3 mm per frame
/// at 5 m: 8.7 px at 2448 px) is tracked with the tracker's velocity prediction; the same frame
/// tracked without any prediction (the whole motion left to the fits) and a still frame tracked
/// from its own detection.
///
/// Both are maximum-likelihood fits of the same model on the same window, but not on exactly
/// the same pixels: the band around the edges is `4 s + 2` px of a blur estimate, the previous
/// frame's final fit for the tracked detector, this frame's working-image fit for the whole
/// frame (each kept while within 0.5 px of its own fit's), so the two bands differ by up to
/// 0.5 px of about 5.5, at their flat outer edge. Two ML estimates on nested pixel sets differ
/// with variance `σ_small² − σ_large²`; at most 10 % of the pixels, and the least informative,
/// bound that by `0.1 σ²`: an RMS difference below `√0.1 = 0.32 σ`, and every corner within
/// its sigma (the brief's requirement; 1 σ is 3.2 of those standard deviations, over 108
/// coordinates). The stop at `TRACK_TOL_PX` (the Gauss–Newton step applied, what remains is of
/// the order of its square) adds nothing at that scale. The measured values are printed.
#[test]
fn the_tracked_detector_agrees_with_the_full_frame_detector_within_sigma() {
    for scale in [1u32, 4] {
        let frames: Vec<_> = (0..3)
            .map(|k| render_at(scale, 3.0 * k as f64, -(k as f64), 40 + k))
            .collect();
        let (w, h) = (frames[0].width as usize, frames[0].height as usize);
        let views: Vec<_> = frames.iter().map(view).collect();
        let board = Board::new(9, 6);
        let mut scratch = vec![0.0f32; chessboard::scratch_len(w, h)];
        let mut full = [[Corner::default(); 54]; 3];
        let mut dets = Vec::new();
        for k in 0..3 {
            dets.push(chessboard::detect(&views[k], board, &mut scratch, &mut full[k]).expect("whole frame"));
        }
        let mut tr = Tracker::new();
        let t = |k: u64| Instant::from_micros(50_000 * k);
        tr.record_board(t(0), SearchPath::FullFrame, Some((&dets[0], &full[0])));
        tr.record_board(t(1), SearchPath::FullFrame, Some((&dets[1], &full[1])));
        let p = tr
            .board_prediction(&TrackingConfig::default(), t(2), (0, 0), w, h)
            .expect("a prediction");
        let truth_shift = (full[2][0].x - full[1][0].x, full[2][0].y - full[1][0].y);
        for (name, from, shift, on) in [
            ("predicted", 1usize, p.shift_px, 2usize),
            ("unpredicted", 1, (0.0, 0.0), 2),
            ("still", 2, (0.0, 0.0), 2),
        ] {
            let mut ct = full[from];
            let dt = chessboard::track(&views[on], board, &dets[from], shift, &mut ct).expect(name);
            assert!(Tracker::tracked_accepted(&p, &dt, &ct) || name != "predicted");
            assert_eq!(
                (dt.count, dt.flagged, dt.decimation),
                (dets[on].count, dets[on].flagged, dets[on].decimation)
            );
            let ratio = dt.square_px / dets[on].square_px;
            let (px, sg, rms) = worst_difference(&ct, &full[on]);
            println!(
                "scale {scale} {name}: shift {shift:.3?} px (corner (0, 0) moved {truth_shift:.3?}), \
                 worst corner difference {px:.2e} px = {sg:.3} sigma (RMS {rms:.3} sigma), \
                 square {ratio:.4} of the whole frame's"
            );
            assert!(sg < 1.0, "scale {scale} {name}: {sg} sigma ({px:e} px)");
            assert!(rms < 0.32, "scale {scale} {name}: RMS {rms} sigma");
            assert!((ratio - 1.0).abs() < 0.01, "scale {scale} {name}: square {ratio}");
        }
    }
}

/// Motions the tracked detector cannot follow are refused, never fitted onto the wrong
/// junctions: a shift by exactly one square (every corner starts on its neighbour's junction,
/// whose polarity its label contradicts), half a square (starts between junctions), and a jump of
/// 40 px left unpredicted.
#[test]
fn the_tracked_detector_refuses_a_motion_it_cannot_follow() {
    let frames: Vec<_> = (0..2).map(|k| render_at(4, 3.0 * k as f64, 0.0, 60 + k)).collect();
    let (w, h) = (frames[0].width as usize, frames[0].height as usize);
    let views: Vec<_> = frames.iter().map(view).collect();
    let board = Board::new(9, 6);
    let mut scratch = vec![0.0f32; chessboard::scratch_len(w, h)];
    let mut c0 = [Corner::default(); 54];
    let d0 = chessboard::detect(&views[0], board, &mut scratch, &mut c0).expect("frame 0");
    let moved = (c0[1].x - c0[0].x, c0[1].y - c0[0].y);
    for (name, shift) in [
        ("one square", moved),
        ("half a square", (0.5 * moved.0, 0.5 * moved.1)),
        ("40 px", (40.0, 0.0)),
    ] {
        let mut ct = c0;
        let r = chessboard::track(&views[1], board, &d0, shift, &mut ct);
        println!("{name}: {r:?}");
        assert!(r.is_err(), "{name}: tracked {r:?}");
    }
}

/// A second board that appears beside the tracked one is not seen by the tracked detector
/// (the trade-off of tracking), and is refused at the tracker's periodic whole-frame check: the
/// sequence of frames is driven as the sequence does it (prediction, tracked detector, whole
/// frame when there is no prediction). The frames: the board alone, then with a second board of
/// the same size beside it (the right half of the frame taken from a render of it).
#[test]
fn a_second_board_is_refused_at_the_periodic_check() {
    let scale = 4;
    let cam = camera(scale);
    let render = |x_mm: f64, seed: u64| {
        let mut sc = acv_sim::BoardScene::new(
            cam,
            acv_sim::PoseSpec::facing(6000.0),
            acv_sim::Board::new(9, 6, SQUARE_MM),
        );
        sc.seed = seed;
        sc.pose.translation_mm = [x_mm, 0.0, 6000.0];
        acv_sim::render_board(&sc).expect("render")
    };
    let (w, h) = (cam.width as usize, cam.height as usize);
    // The split between the boards (their plates end at 0 and start at 20 mm), px: the
    // projection of x = 10 mm.
    let split = (cam.intrinsics.cx + cam.intrinsics.fx * 10.0 / 6000.0) as usize;
    let board = Board::new(9, 6);
    let mut scratch = vec![0.0f32; chessboard::scratch_len(w, h)];
    let mut corners = [Corner::default(); 54];
    let cfg = TrackingConfig {
        full_frame_every: 4,
        ..TrackingConfig::default()
    };
    let mut tr = Tracker::new();
    let mut paths = Vec::new();
    for k in 0..8u64 {
        let one = render(-180.0, 80 + k);
        let mut f = one.clone();
        if k >= 2 {
            let two = render(200.0, 180 + k);
            for y in 0..h {
                for x in split..w {
                    f.data[y * w + x] = two.data[y * w + x];
                }
            }
        }
        let v = view(&f);
        let t = Instant::from_micros(50_000 * k);
        let got = match tr.board_prediction(&cfg, t, (0, 0), w, h) {
            Some(p) => match chessboard::track(&v, board, &p.detection, p.shift_px, &mut corners) {
                Ok(d) if Tracker::tracked_accepted(&p, &d, &corners) => Ok((d, SearchPath::Tracked)),
                _ => chessboard::detect(&v, board, &mut scratch, &mut corners).map(|d| (d, SearchPath::Reacquired)),
            },
            None => chessboard::detect(&v, board, &mut scratch, &mut corners).map(|d| (d, SearchPath::FullFrame)),
        };
        match &got {
            Ok((d, path)) => tr.record_board(t, *path, Some((d, &corners))),
            Err(_) => tr.record_board(t, SearchPath::FullFrame, None),
        }
        paths.push(got.map(|(_, p)| p));
    }
    println!("{paths:?}");
    // Frames 0, 1 alone, the second board from frame 2. Frames 1-3 are tracked (2 and 3: the
    // trade-off, the second board is not seen between the checks); frame 4 is searched whole
    // (every 4th) and refused; after the loss every frame is searched whole, and refused while
    // both boards are there.
    assert_eq!(paths[0], Ok(SearchPath::FullFrame));
    for p in &paths[1..4] {
        assert_eq!(*p, Ok(SearchPath::Tracked), "{paths:?}");
    }
    for p in &paths[4..] {
        assert!(
            matches!(p, Err(chessboard::ChessboardError::SeveralBoards { .. })),
            "{paths:?}"
        );
    }
}
