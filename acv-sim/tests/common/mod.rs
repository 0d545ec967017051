//! Helpers shared by the Monte Carlo tests (`mc.rs`, `mc_ac.rs`).
#![allow(dead_code)]

use acv_sim::mc::config::SimConfig;
use acv_sim::mc::inputs::{Group, Model};
use acv_sim::mc::{McResult, RunOptions, adaptive_options, monte_carlo};

/// A config from `fixtures/sim/`.
pub fn fixture(name: &str) -> SimConfig {
    let path = format!("{}/../fixtures/sim/{name}", env!("CARGO_MANIFEST_DIR"));
    SimConfig::load(std::path::Path::new(&path)).expect("fixture loads")
}

/// A fixed-count run of `cfg` with only the `active` input groups drawn.
pub fn run(cfg: &SimConfig, active: &[Group], trials: usize) -> McResult {
    let model = Model::new(cfg).unwrap();
    let opts = RunOptions {
        seed: cfg.mc.seed,
        level: cfg.mc.level,
        start: cfg.mc.start,
        adaptive: adaptive_options(cfg, Some(trials)),
        active,
        image: &cfg.image,
    };
    monte_carlo(&model, &opts, &|_| {}).unwrap()
}
