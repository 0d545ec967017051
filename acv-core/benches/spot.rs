//! Criterion benchmarks of the spot finder on a full 2448 × 2048 frame (the instrument's
//! sensor), next to the floor: one plain pass over the same frame's memory.
//!
//! - `floor/max_u8`: the largest byte of the frame, a vectorised plain pass over its memory (what
//!   any algorithm that reads every pixel once costs at least).
//! - `spot/find_u8`: [`find_spot`] with the default configuration — background, coarse search,
//!   full-resolution search around the spot, two weighted fits and the covariance. Goal
//!   (issue 3): ≤ 2 ms on one core.
//! - `spot/find_u16`: the same scene from a 12-bit sensor.
//! - `spot/background_u8`, `spot/regions_u8`: the first two stages alone.
//!
//! Run: `cargo bench -p acv-core --bench spot`.
#![allow(missing_docs)] // criterion_main! generates undocumented items

use std::hint::black_box;
use std::time::Duration;

use acv_core::image::ImageView;
use acv_core::spot::{RegionSearch, SpotConfig, estimate_background, find_regions, find_spot};
use criterion::{Criterion, criterion_group, criterion_main};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

#[path = "../tests/spot_synth/mod.rs"]
mod spot_synth;
use spot_synth::{Sensor, TrueSpot};

const W: usize = 2448;
const H: usize = 2048;

fn bench_spot(c: &mut Criterion) {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let spot = TrueSpot {
        x: 1311.37,
        y: 877.81,
        flux_dn: 8000.0,
        sigma: 2.5,
    };
    let s8 = Sensor {
        black_dn: 8.0,
        background_dn: 12.0,
        read_dn: 1.5,
        gain_dn_per_e: 0.25,
        bits: 8,
    };
    let buf8 = spot_synth::frame_u8(W, H, W, &s8, &[spot], &mut rng);
    let img8 = ImageView::packed(&buf8, W, H).unwrap();
    let s12 = Sensor {
        black_dn: 64.0,
        background_dn: 90.0,
        read_dn: 3.0,
        gain_dn_per_e: 1.0,
        bits: 12,
    };
    let spot12 = TrueSpot {
        flux_dn: 100_000.0,
        ..spot
    };
    let buf16 = spot_synth::frame_u16(W, H, W, &s12, &[spot12], &mut rng);
    let img16 = ImageView::packed(&buf16, W, H).unwrap().with_bits(12).unwrap();
    let cfg = SpotConfig::default();
    // Sanity: a benchmark of an error path is useless.
    let s = find_spot(&img8, &cfg).expect("u8 spot");
    println!(
        "u8: spot ({:.4}, {:.4}) truth ({}, {}), u = ({:.4}, {:.4}) px",
        s.x_px,
        s.y_px,
        spot.x,
        spot.y,
        s.uncertainty_px().0,
        s.uncertainty_px().1
    );
    let s = find_spot(&img16, &cfg).expect("u16 spot");
    println!("u16: spot ({:.4}, {:.4})", s.x_px, s.y_px);

    let mut g = c.benchmark_group("floor");
    g.bench_function("max_u8", |b| {
        b.iter(|| black_box(&buf8).iter().fold(0u8, |a, &v| a.max(v)))
    });
    g.finish();

    let mut g = c.benchmark_group("spot");
    g.bench_function("find_u8", |b| b.iter(|| find_spot(black_box(&img8), &cfg).unwrap()));
    g.bench_function("find_u16", |b| b.iter(|| find_spot(black_box(&img16), &cfg).unwrap()));
    g.bench_function("background_u8", |b| b.iter(|| estimate_background(black_box(&img8))));
    let bg = estimate_background(&img8);
    let search = RegionSearch {
        threshold: (bg.level_dn + 8.0 * bg.noise_dn) as u32,
        level_dn: bg.level_dn,
        row_step: 2,
        pair_filter: true,
        saturation: 255,
    };
    g.bench_function("regions_u8", |b| {
        b.iter(|| find_regions(black_box(&img8), &search).unwrap())
    });
    g.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default()
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(2));
    targets = bench_spot
}
criterion_main!(benches);
