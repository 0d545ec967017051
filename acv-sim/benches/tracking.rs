//! Criterion benchmark of tracking at frame rate (`acv_core::tracking`) on the instrument's
//! frames (2448×2048, 12 bit: the committed `fixtures/frames/spot-5m-full.png` and
//! `board-5m-full.png`, 9×6 board at 5 m), single-threaded, tracked against whole-frame:
//!
//! - `pg/*`: the chessboard detector on the photogrammetry frame, whole (`full_frame`) or in the
//!   tracker's window (`window`: a full-width stripe that keeps the detector's decimation, the
//!   search path before the tracked detector); `track_still`: the tracked detector
//!   (`chessboard::track`, what the sequence uses now) on the same frame from its own detection;
//! - `pg_moved/*`: on rendered frames of a board moving 3 mm per frame at 5 m (8.7 px): the whole
//!   frame, the tracked detector from the previous frame with the tracker's constant-velocity
//!   prediction (`track_predicted`), and with no prediction (`track_unpredicted`: the fits
//!   follow the whole 8.7 px);
//! - `ac/*`: the spot finder on the autocollimation frame, whole or in the tracker's window
//!   (with the whole frame's background estimate, as the sequence does);
//! - `pair/*`: one AC + PG measurement of a running continuous sequence (spot, board, 4-DOF
//!   fusion, interpolation), steady state: `full_frame` with tracking off, `tracked` with the
//!   periodic whole-frame check off, `tracked_check8` with the default check every 8th frame
//!   (the same still frames every time: the tracked detector's best case, see `pg/track_still`);
//!   `pair_moving/tracked`: the same with the board translating at constant velocity (the
//!   fixture's scene rendered with the board moved 3 mm and −1 mm per frame at 5 m, 8.7 px and
//!   −2.9 px; its tilt and so the spot unchanged), 12 PG frames in turn, the periodic check off;
//!   the sequence is restarted untimed after the last frame.
//!
//! Run: `cargo bench -p acv-sim --bench tracking`. Goal (issue 13): ≤ 2 ms per PG frame and
//! ≤ 4 ms per pair tracked.
#![allow(missing_docs)] // criterion_main! generates undocumented items

use std::hint::black_box;
use std::path::Path;
use std::time::Duration;

use acv_core::autocollimation::Autocollimator;
use acv_core::chessboard::{self, Board, Corner, Detection};
use acv_core::image::ImageView;
use acv_core::math::Vec3;
use acv_core::nalgebra::Vector2;
use acv_core::sequence::{
    Action, Artefact, Channel, CornerStore, Event, Instant, Measurement, RunMode, Sequence, SequenceConfig,
    board_points_mm,
};
use acv_core::spot::{estimate_background, find_spot, find_spot_with_background};
use acv_core::tracking::{SearchPath, Tracker, TrackingConfig};
use criterion::{Criterion, criterion_group, criterion_main};

fn load(name: &str) -> acv_frames::Frame {
    let p = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../fixtures/frames")
        .join(name);
    acv_frames::read_png(p).expect("fixture frame")
}

/// A continuous sequence answered by perfect hardware on a simulated clock.
struct Driver {
    now_us: u64,
}

impl Driver {
    /// Drive `seq` until its next measurement.
    fn next(&mut self, seq: &mut Sequence<'_>, ac: &ImageView<'_, u16>, pg: &ImageView<'_, u16>) -> Measurement {
        loop {
            match seq.poll_event() {
                Some(Event::Measurement(m)) => return m,
                Some(Event::Finished(e)) => panic!("sequence ended: {e:?}"),
                None => {}
            }
            let t = Instant::from_micros(self.now_us);
            match seq.poll_action() {
                Some(Action::Led { .. }) => seq.handle_led(t, Ok(())).unwrap(),
                Some(Action::Focus { .. }) => seq.handle_focus_settled(t).unwrap(),
                Some(Action::Capture { channel, exposure, .. }) => {
                    self.now_us += exposure.as_micros();
                    let t = Instant::from_micros(self.now_us);
                    let v = if channel == Channel::Autocollimation { ac } else { pg };
                    seq.handle_frame(t, t, v).unwrap()
                }
                Some(Action::WaitUntil(u)) => {
                    self.now_us = self.now_us.max(u.as_micros());
                    seq.handle_timeout(Instant::from_micros(self.now_us))
                }
                None => {
                    let u = seq.poll_timeout().expect("something to wait for");
                    self.now_us = self.now_us.max(u.as_micros());
                    seq.handle_timeout(Instant::from_micros(self.now_us))
                }
            }
        }
    }
}

/// Three rendered 2448×2048 12-bit frames of the 9×6 board at 5 m moving 3 mm and −1 mm per
/// frame (k1 = −0.05; the scene of `acv-sim/tests/tracking.rs` at scale 1).
fn moving_frames() -> Vec<acv_frames::Frame> {
    let mut cam = acv_sim::CameraSpec::pinhole(2448, 2048, 50.0 / 3.45e-3);
    cam.intrinsics.k1 = -0.05;
    (0..3u64)
        .map(|k| {
            let mut sc =
                acv_sim::BoardScene::new(cam, acv_sim::PoseSpec::facing(5000.0), acv_sim::Board::new(9, 6, 30.0));
            sc.seed = 40 + k;
            sc.pose.translation_mm = [3.0 * k as f64, -(k as f64), 5000.0];
            sc.pose.rotation_vector_rad = [0.02, -0.01, 0.3];
            acv_sim::render_board(&sc).expect("render")
        })
        .collect()
}

/// The scene of `fixtures/frames/board-5m-full.png` (its `.scene.json`) rendered `n` times with
/// the board translated by `k · (3, −1, 0)` mm and its own noise seed.
fn translating_frames(n: usize) -> Vec<acv_frames::Frame> {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../fixtures/frames/board-5m-full.scene.json");
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(p).expect("scene")).expect("JSON");
    let scene: acv_sim::BoardScene = serde_json::from_value(v["board"].clone()).expect("board scene");
    (0..n)
        .map(|k| {
            let mut sc = scene.clone();
            sc.seed = scene.seed + 100 + k as u64;
            sc.pose.translation_mm[0] += 3.0 * k as f64;
            sc.pose.translation_mm[1] -= k as f64;
            acv_sim::render_board(&sc).expect("render")
        })
        .collect()
}

/// `chessboard::track` from a copy of `prev`'s corners (the copy is part of the timing: 54
/// corners, negligible).
fn track_from(
    img: &ImageView<'_, u16>,
    board: Board,
    det: &Detection,
    prev: &[Corner; 54],
    shift: (f64, f64),
    out: &mut [Corner; 54],
) -> Detection {
    *out = *prev;
    chessboard::track(img, board, det, shift, out).expect("tracked")
}

fn bench(c: &mut Criterion) {
    let (acf, pgf) = (load("spot-5m-full.png"), load("board-5m-full.png"));
    let (w, h) = (pgf.width as usize, pgf.height as usize);
    let ac = ImageView::packed(&acf.data, w, h).unwrap().with_bits(acf.bits).unwrap();
    let pg = ImageView::packed(&pgf.data, w, h).unwrap().with_bits(pgf.bits).unwrap();
    let f = 50.0 / 3.45e-3;
    let mut cam = acv_core::camera::Intrinsics::pinhole(f, 1223.5, 1023.5);
    cam.k1 = -0.08;
    let autoc = Autocollimator::new(f, Vector2::new(1223.5, 1023.5));
    let mut cfg = SequenceConfig::new(cam, autoc, 7.5 / 206_264.806);
    cfg.run = RunMode::Continuous;
    let board = Board::new(9, 6);
    let mut points = [[0.0; 3]; 54];
    board_points_mm(board, 30.0, &mut points).unwrap();
    let artefact = Artefact {
        board,
        points_mm: &points,
        normal_artefact: Vec3::new(0.0, 0.0, -1.0),
    };
    let mut scratch = vec![0.0f32; chessboard::scratch_len(w, h)];

    // The tracker's windows from the frames' own results (a still artefact).
    let mut corners = [Corner::default(); 54];
    let det = chessboard::detect(&pg, board, &mut scratch, &mut corners).unwrap();
    let spot = find_spot(&ac, &cfg.spot).unwrap();
    let mut tr = Tracker::new();
    let t0 = Instant::from_micros(0);
    tr.record_board(t0, SearchPath::FullFrame, Some((&det, &corners)));
    tr.record_spot(t0, SearchPath::FullFrame, Some(&spot));
    let t1 = Instant::from_micros(50_000);
    let bw = tr.board_window(&cfg.tracking, t1, (0, 0), w, h).expect("board window");
    let sw = tr.spot_window(&cfg.tracking, t1, (0, 0), w, h).expect("spot window");
    println!("board window {:?}, spot window {:?}", bw.roi, sw.roi);
    let pg_roi = pg.roi(bw.roi).unwrap();
    let ac_roi = ac.roi(sw.roi).unwrap();

    let mut g = c.benchmark_group("tracking_2448x2048");
    g.warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(5))
        .sample_size(20);
    g.bench_function("pg/full_frame", |b| {
        b.iter(|| chessboard::detect(black_box(&pg), board, &mut scratch, &mut corners).unwrap())
    });
    g.bench_function("pg/window", |b| {
        b.iter(|| chessboard::detect(black_box(&pg_roi), board, &mut scratch, &mut corners).unwrap())
    });
    let still = corners;
    let mut out = [Corner::default(); 54];
    g.bench_function("pg/track_still", |b| {
        b.iter(|| track_from(black_box(&pg), board, &det, &still, (0.0, 0.0), &mut out))
    });
    // The moving board: detections of frames 0 and 1, the prediction for frame 2.
    let moving = moving_frames();
    let mviews: Vec<_> = moving
        .iter()
        .map(|f| ImageView::packed(&f.data, w, h).unwrap().with_bits(f.bits).unwrap())
        .collect();
    let mut mc = [[Corner::default(); 54]; 2];
    let md0 = chessboard::detect(&mviews[0], board, &mut scratch, &mut mc[0]).unwrap();
    let md1 = chessboard::detect(&mviews[1], board, &mut scratch, &mut mc[1]).unwrap();
    let mut mtr = Tracker::new();
    mtr.record_board(Instant::from_micros(0), SearchPath::FullFrame, Some((&md0, &mc[0])));
    mtr.record_board(
        Instant::from_micros(50_000),
        SearchPath::FullFrame,
        Some((&md1, &mc[1])),
    );
    let shift = mtr
        .board_prediction(&cfg.tracking, Instant::from_micros(100_000), (0, 0), w, h)
        .expect("prediction")
        .shift_px;
    println!("moving board: predicted shift {shift:?} px");
    g.bench_function("pg_moved/full_frame", |b| {
        b.iter(|| chessboard::detect(black_box(&mviews[2]), board, &mut scratch, &mut corners).unwrap())
    });
    let prev = mc[1];
    g.bench_function("pg_moved/track_predicted", |b| {
        b.iter(|| track_from(black_box(&mviews[2]), board, &md1, &prev, shift, &mut out))
    });
    g.bench_function("pg_moved/track_unpredicted", |b| {
        b.iter(|| track_from(black_box(&mviews[2]), board, &md1, &prev, (0.0, 0.0), &mut out))
    });
    g.bench_function("ac/full_frame", |b| {
        b.iter(|| find_spot(black_box(&ac), &cfg.spot).unwrap())
    });
    g.bench_function("ac/tracked", |b| {
        b.iter(|| {
            let bg = estimate_background(black_box(&ac));
            find_spot_with_background(black_box(&ac_roi), &bg, &cfg.spot).unwrap()
        })
    });
    for (name, tracking, want) in [
        ("pair/full_frame", TrackingConfig::off(), SearchPath::FullFrame),
        (
            "pair/tracked",
            TrackingConfig {
                full_frame_every: u32::MAX,
                ..TrackingConfig::default()
            },
            SearchPath::Tracked,
        ),
        ("pair/tracked_check8", TrackingConfig::default(), SearchPath::Tracked),
    ] {
        let mut store = CornerStore::<54>::default();
        let mut c2 = cfg;
        c2.tracking = tracking;
        let mut seq = Sequence::new(c2, artefact, store.buffers(&mut scratch)).expect("config");
        let mut drv = Driver { now_us: 1_000_000 };
        // Past the first (whole-frame) pair.
        for _ in 0..2 {
            drv.next(&mut seq, &ac, &pg);
        }
        let m = drv.next(&mut seq, &ac, &pg);
        assert_eq!(m.search.board, want, "{name}");
        g.bench_function(name, |b| b.iter(|| drv.next(&mut seq, black_box(&ac), black_box(&pg))));
    }
    // The translating board: each pair gets the next frame; a new sequence (untimed, its first
    // two pairs whole-frame) after the last one.
    let frames = translating_frames(12);
    let views: Vec<_> = frames
        .iter()
        .map(|f| ImageView::packed(&f.data, w, h).unwrap().with_bits(f.bits).unwrap())
        .collect();
    let tracked = TrackingConfig {
        full_frame_every: u32::MAX,
        ..TrackingConfig::default()
    };
    g.bench_function("pair_moving/tracked", |b| {
        b.iter_custom(|iters| {
            let mut total = Duration::ZERO;
            let mut done = 0u64;
            while done < iters {
                let mut store = CornerStore::<54>::default();
                let mut c2 = cfg;
                c2.tracking = tracked;
                let mut seq = Sequence::new(c2, artefact, store.buffers(&mut scratch)).expect("config");
                let mut drv = Driver { now_us: 1_000_000 };
                for v in &views[..2] {
                    drv.next(&mut seq, &ac, v);
                }
                for v in &views[2..] {
                    if done == iters {
                        break;
                    }
                    let t = std::time::Instant::now();
                    let m = drv.next(&mut seq, black_box(&ac), black_box(v));
                    total += t.elapsed();
                    assert_eq!(m.search.board, SearchPath::Tracked, "moving pair");
                    done += 1;
                }
            }
            total
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
