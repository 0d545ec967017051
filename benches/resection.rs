//! Criterion benchmarks of the resections on the paper's scenario (63 chessboard corners at
//! 5 m, see `common/scenario.rs`).
//!
//! - `refine/*`: Levenberg–Marquardt from a start 1° / 10 mm off the truth (the goal:
//!   ≤ 5 µs for 4-DOF, ≤ 15 µs for 6-DOF on the development machine).
//! - `pipeline/*`: the full estimators with their closed-form initialisation (6-DOF: homography,
//!   both IPPE poses, two refinements; 4-DOF: the linear start; soft: 4-DOF then soft LM).
//!
//! Every solve includes input validation, the fit checks and the covariance.
//!
//! Run: `cargo bench --bench resection` (≈ 30 s; warm-up 1 s, measurement 3 s per benchmark).

use std::hint::black_box;
use std::time::Duration;

use acv_core::resection::{
    Correspondences, refine_4dof, refine_6dof, refine_soft, resect_4dof, resect_6dof, resect_soft,
};
use criterion::{Criterion, criterion_group, criterion_main};

#[allow(dead_code)]
#[path = "common/scenario.rs"]
mod scenario;

fn bench_resection(c: &mut Criterion) {
    let s = scenario::paper_scenario();
    let corr = Correspondences::new(&s.points_mm, &s.pixels);
    // Sanity: every estimator succeeds on this scenario (a benchmark of an error path is useless).
    refine_6dof(&s.cam, &corr, &s.start, &s.opts).expect("refine_6dof");
    refine_4dof(&s.cam, &corr, &s.constraint, &s.start, &s.opts).expect("refine_4dof");
    refine_soft(&s.cam, &corr, &s.constraint, &s.start, &s.opts).expect("refine_soft");
    resect_6dof(&s.cam, &corr, &s.opts).expect("resect_6dof");
    resect_4dof(&s.cam, &corr, &s.constraint, &s.opts).expect("resect_4dof");
    resect_soft(&s.cam, &corr, &s.constraint, &s.opts).expect("resect_soft");

    let mut g = c.benchmark_group("refine");
    g.bench_function("4dof", |b| {
        b.iter(|| {
            refine_4dof(
                black_box(&s.cam),
                black_box(&corr),
                &s.constraint,
                black_box(&s.start),
                &s.opts,
            )
        })
    });
    g.bench_function("6dof", |b| {
        b.iter(|| refine_6dof(black_box(&s.cam), black_box(&corr), black_box(&s.start), &s.opts))
    });
    g.bench_function("soft", |b| {
        b.iter(|| {
            refine_soft(
                black_box(&s.cam),
                black_box(&corr),
                &s.constraint,
                black_box(&s.start),
                &s.opts,
            )
        })
    });
    g.finish();

    let mut g = c.benchmark_group("pipeline");
    g.bench_function("resect_4dof", |b| {
        b.iter(|| resect_4dof(black_box(&s.cam), black_box(&corr), &s.constraint, &s.opts))
    });
    g.bench_function("resect_6dof", |b| {
        b.iter(|| resect_6dof(black_box(&s.cam), black_box(&corr), &s.opts))
    });
    g.bench_function("resect_soft", |b| {
        b.iter(|| resect_soft(black_box(&s.cam), black_box(&corr), &s.constraint, &s.opts))
    });
    g.finish();
}

/// The group lives in a private module: `criterion_group!` makes an undocumented `pub fn`.
mod group {
    use super::*;
    criterion_group! {
        name = benches;
        config = Criterion::default()
            .warm_up_time(Duration::from_secs(1))
            .measurement_time(Duration::from_secs(3))
            .sample_size(50);
        targets = bench_resection
    }
}
criterion_main!(group::benches);
