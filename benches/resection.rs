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

use acv_core::resection::{Correspondences, Estimator, Start, resect};
use criterion::{Criterion, criterion_group, criterion_main};

#[allow(dead_code)]
#[path = "common/scenario.rs"]
mod scenario;

fn bench_resection(c: &mut Criterion) {
    let s = scenario::paper_scenario();
    let corr = Correspondences::new(&s.points_mm, &s.pixels);
    // Sanity: every estimator succeeds on this scenario (a benchmark of an error path is useless).
    resect(&s.cam, &corr, Estimator::SixDof, Start::From(s.start), &s.opts).expect("refine_6dof");
    resect(
        &s.cam,
        &corr,
        Estimator::FourDof(s.constraint),
        Start::From(s.start),
        &s.opts,
    )
    .expect("refine_4dof");
    resect(
        &s.cam,
        &corr,
        Estimator::Soft(s.constraint),
        Start::From(s.start),
        &s.opts,
    )
    .expect("refine_soft");
    resect(&s.cam, &corr, Estimator::SixDof, Start::ClosedForm, &s.opts).expect("resect_6dof");
    resect(
        &s.cam,
        &corr,
        Estimator::FourDof(s.constraint),
        Start::ClosedForm,
        &s.opts,
    )
    .expect("resect_4dof");
    resect(&s.cam, &corr, Estimator::Soft(s.constraint), Start::ClosedForm, &s.opts).expect("resect_soft");

    let mut g = c.benchmark_group("refine");
    g.bench_function("4dof", |b| {
        b.iter(|| {
            resect(
                black_box(&s.cam),
                black_box(&corr),
                Estimator::FourDof(s.constraint),
                Start::From(*black_box(&s.start)),
                &s.opts,
            )
        })
    });
    g.bench_function("6dof", |b| {
        b.iter(|| {
            resect(
                black_box(&s.cam),
                black_box(&corr),
                Estimator::SixDof,
                Start::From(*black_box(&s.start)),
                &s.opts,
            )
        })
    });
    g.bench_function("soft", |b| {
        b.iter(|| {
            resect(
                black_box(&s.cam),
                black_box(&corr),
                Estimator::Soft(s.constraint),
                Start::From(*black_box(&s.start)),
                &s.opts,
            )
        })
    });
    g.finish();

    let mut g = c.benchmark_group("pipeline");
    g.bench_function("resect_4dof", |b| {
        b.iter(|| {
            resect(
                black_box(&s.cam),
                black_box(&corr),
                Estimator::FourDof(s.constraint),
                Start::ClosedForm,
                &s.opts,
            )
        })
    });
    g.bench_function("resect_6dof", |b| {
        b.iter(|| {
            resect(
                black_box(&s.cam),
                black_box(&corr),
                Estimator::SixDof,
                Start::ClosedForm,
                &s.opts,
            )
        })
    });
    g.bench_function("resect_soft", |b| {
        b.iter(|| {
            resect(
                black_box(&s.cam),
                black_box(&corr),
                Estimator::Soft(s.constraint),
                Start::ClosedForm,
                &s.opts,
            )
        })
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
