//! Criterion benchmark of one full measurement through the Sans-IO sequence on the instrument's
//! frames (2448×2048, 12 bit: the committed `fixtures/frames/spot-5m-full.png` and
//! `board-5m-full.png`, 9×6 board at 5 m), single-threaded, with its breakdown: the spot
//! finder on the autocollimation frame, the chessboard detector on the photogrammetry frame and
//! the 4-DOF resection on the detected corners. The frames are borrowed as views (a sensor
//! driver hands the sequence its own buffer), so no copy is timed.
//!
//! Run: `cargo bench -p acv-sim --bench measurement`. Goal (issue 5): ≤ 15 ms.
#![allow(missing_docs)] // criterion_main! generates undocumented items

use std::hint::black_box;
use std::path::Path;
use std::time::Duration;

use acv_core::autocollimation::Autocollimator;
use acv_core::chessboard::{self, Board, Corner};
use acv_core::image::ImageView;
use acv_core::math::Vec3;
use acv_core::nalgebra::Vector2;
use acv_core::resection::{Correspondences, Estimator, MirrorConstraint, ResectOptions, Start, resect};
use acv_core::sequence::{
    Artefact, CornerStore, Instant, Measurement, Sequence, SequenceConfig, board_points_mm, measure_frames,
};
use acv_core::spot::find_spot;
use criterion::{Criterion, criterion_group, criterion_main};

fn load(name: &str) -> acv_frames::Frame {
    let p = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../fixtures/frames")
        .join(name);
    acv_frames::read_png(p).expect("fixture frame")
}

/// One single-mode measurement through the sequence ([`measure_frames`]: every
/// action answered at once by perfect hardware).
fn measure(
    cfg: SequenceConfig,
    artefact: Artefact<'_>,
    store: &mut CornerStore<54>,
    scratch: &mut [f32],
    ac: &ImageView<'_, u16>,
    pg: &ImageView<'_, u16>,
) -> Measurement {
    let mut seq = Sequence::new(cfg, artefact, store.buffers(scratch)).expect("config");
    measure_frames(&mut seq, Instant::from_micros(0), ac, pg).expect("measurement")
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
    let cfg = SequenceConfig::new(cam, autoc, 7.5 / 206_264.806);
    let board = Board::new(9, 6);
    let mut points = [[0.0; 3]; 54];
    board_points_mm(board, 30.0, &mut points).unwrap();
    let artefact = Artefact {
        board,
        points_mm: &points,
        normal_artefact: Vec3::new(0.0, 0.0, -1.0),
    };
    let mut store = CornerStore::<54>::default();
    let mut scratch = vec![0.0f32; chessboard::scratch_len(w, h)];
    let m = measure(cfg, artefact, &mut store, &mut scratch, &ac, &pg);
    // Inputs for the breakdown.
    let mut corners = [Corner::default(); 54];
    chessboard::detect(&pg, board, &mut scratch, &mut corners).unwrap();
    let pixels: Vec<[f64; 2]> = corners.iter().map(|c| [c.x, c.y]).collect();
    let k = MirrorConstraint {
        normal_artefact: Vec3::new(0.0, 0.0, -1.0),
        normal_camera: m.tilts.normal_camera,
        sigma_tilt_rad: m.tilts.sigma_used_rad,
    };
    let opts = ResectOptions::with_sigma(m.sigma_px);

    let mut g = c.benchmark_group("measurement_2448x2048");
    g.warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(6))
        .sample_size(20);
    g.bench_function("full_sequence_4dof", |b| {
        b.iter(|| measure(cfg, artefact, &mut store, &mut scratch, black_box(&ac), black_box(&pg)))
    });
    g.bench_function("part/find_spot", |b| {
        b.iter(|| find_spot(black_box(&ac), &cfg.spot).unwrap())
    });
    g.bench_function("part/chessboard_detect", |b| {
        b.iter(|| chessboard::detect(black_box(&pg), board, &mut scratch, &mut corners).unwrap())
    });
    g.bench_function("part/resect_4dof", |b| {
        b.iter(|| {
            resect(
                &cam,
                &Correspondences::new(&points, black_box(&pixels)),
                Estimator::FourDof(k),
                Start::ClosedForm,
                &opts,
            )
            .unwrap()
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
