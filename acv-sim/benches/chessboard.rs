//! Criterion benchmark of the chessboard detector on the instrument's full frame (2448 × 2048,
//! 8 bit, 9×6 board of 30 mm squares at 5 m rendered by acv-sim), next to the floor: one plain
//! pass over the same frame's memory; and on a webcam-sized frame (640 × 480, 8 bit, f = 800 px,
//! the same board at 0.625 m tilted about 20°, squares of about 38 px).
//!
//! Run: `cargo bench -p acv-sim --bench chessboard`. Goals (issues 3 and 10): ≤ 10 ms at
//! 2448 × 2048 and ≤ 3 ms at 640 × 480 on one core. The side-by-side with OpenCV on the same
//! frames is `python3 tools/opencv/chessboard_speed.py`.
#![allow(missing_docs)] // criterion_main! generates undocumented items

use std::hint::black_box;
use std::time::Duration;

use acv_core::chessboard::{Board as DBoard, Corner, detect, scratch_len};
use acv_core::image::ImageView;
use acv_sim::{Board, BoardScene, CameraSpec, PoseSpec, Sensor, render_board};
use criterion::{Criterion, criterion_group, criterion_main};

fn bench(c: &mut Criterion) {
    let mut sc = BoardScene::instrument_5m();
    sc.pose.rotation_vector_rad = [0.05, -0.03, 0.2];
    sc.sensor = Sensor::typical(8);
    sc.exposure_e = 0.85 * sc.sensor.full_well_e / 0.9;
    let f = render_board(&sc).expect("render");
    let data = f.to_u8().expect("8-bit frame");
    let (w, h) = (f.width as usize, f.height as usize);
    let img = ImageView::packed(&data, w, h).expect("view");
    let mut scratch = vec![0.0f32; scratch_len(w, h)];
    let mut out = [Corner::default(); 54];
    let mut g = c.benchmark_group("chessboard_2448x2048_u8");
    g.warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(5))
        .sample_size(20);
    g.bench_function("floor/max_u8", |b| b.iter(|| black_box(data.iter().copied().max())));
    g.bench_function("detect", |b| {
        b.iter(|| detect(black_box(&img), DBoard::new(9, 6), &mut scratch, &mut out).expect("board found"))
    });
    g.finish();

    let mut pose = PoseSpec::facing(625.0);
    pose.rotation_vector_rad = [0.30, -0.20, 0.2];
    let mut sc = BoardScene::new(CameraSpec::pinhole(640, 480, 800.0), pose, Board::new(9, 6, 30.0));
    sc.sensor = Sensor::typical(8);
    sc.exposure_e = 0.85 * sc.sensor.full_well_e / 0.9;
    let f = render_board(&sc).expect("render 640x480");
    let data = f.to_u8().expect("8-bit frame");
    let (w, h) = (f.width as usize, f.height as usize);
    let img = ImageView::packed(&data, w, h).expect("view");
    let mut scratch = vec![0.0f32; scratch_len(w, h)];
    let mut g = c.benchmark_group("chessboard_640x480_u8");
    g.warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(3))
        .sample_size(20);
    g.bench_function("detect", |b| {
        b.iter(|| detect(black_box(&img), DBoard::new(9, 6), &mut scratch, &mut out).expect("board found"))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
