//! Arbitrary text as a Monte Carlo study (sim TOML) or a render scene (JSON): the resource
//! plans (`acvision::limits`) must never panic or overflow, and a plan that is accepted must
//! be within its limits, so `acv simulate` and `acv render` never allocate past the budget.
#![no_main]
use acvision::limits::{MAX_RENDER_EVALUATIONS, max_memory_bytes, render_plan, simulate_plan};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    if let Ok(cfg) = acv_sim::mc::config::SimConfig::from_toml(text) {
        for trials in [None, Some(usize::MAX), Some(2)] {
            if let Ok(need) = simulate_plan(&cfg, trials) {
                assert!(need <= max_memory_bytes());
            }
        }
    }
    if let Ok(scene) = acvision::render::parse_scene(text)
        && let Ok((evals, need)) = render_plan(&scene)
    {
        assert!(evals <= MAX_RENDER_EVALUATIONS && need <= max_memory_bytes());
    }
});
