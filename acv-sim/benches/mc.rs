//! Point-level Monte Carlo trials of the paper's scenario: one trial = draw every input and run
//! all three estimators (6-DOF, 4-DOF, soft) on them. The goal of issue 4 is 10^6 trials in
//! 60 s on the 2-core development machine, i.e. at most 120 µs of CPU per trial.
//! `cargo bench -p acv-sim --bench mc`.
#![allow(missing_docs)] // criterion_main! generates undocumented items

use acv_sim::mc::config::{SimConfig, Start};
use acv_sim::mc::inputs::{Group, Model};
use acv_sim::mc::trial::{Scratch, point_trial};
use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;

fn config(name: &str) -> SimConfig {
    let path = format!("{}/../fixtures/sim/{name}", env!("CARGO_MANIFEST_DIR"));
    SimConfig::load(std::path::Path::new(&path)).expect("fixture")
}

fn bench(c: &mut Criterion) {
    for (fixture, label) in [
        ("paper-5m.toml", "paper-5m"),
        ("paper-5m-intrinsics.toml", "paper-5m-intrinsics"),
    ] {
        let cfg = config(fixture);
        let model = Model::new(&cfg).unwrap();
        for start in [Start::Nominal, Start::Scratch] {
            let mut s = Scratch::new(&model);
            let mut i = 0u64;
            c.bench_function(&format!("trial/{label}/{start:?}"), |b| {
                b.iter(|| {
                    i += 1;
                    black_box(point_trial(&model, 1, i, &Group::ALL, start, &mut s))
                })
            });
        }
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
