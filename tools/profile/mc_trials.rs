//! Runs N point-level trials of a config on one thread, for instruction counts that do not
//! depend on the machine's load:
//! `valgrind --tool=callgrind target/release/examples/mc_trials fixtures/sim/paper-5m.toml nominal 101`
//! minus the same with 1 trial, divided by 100, is the cost of one trial (all three solvers).

use acv_sim::mc::config::{SimConfig, Start};
use acv_sim::mc::inputs::{Group, Model};
use acv_sim::mc::trial::{Scratch, point_trial};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if args.len() != 4 {
        eprintln!("usage: mc_trials CONFIG.toml nominal|scratch N");
        std::process::exit(2);
    }
    let cfg = SimConfig::load(std::path::Path::new(&args[1])).unwrap_or_else(|e| panic!("{e}"));
    let start = if args[2] == "scratch" {
        Start::Scratch
    } else {
        Start::Nominal
    };
    let n: u64 = args[3].parse().expect("N");
    let model = Model::new(&cfg).unwrap_or_else(|e| panic!("{e}"));
    let mut s = Scratch::new(&model);
    let mut sum = 0.0;
    let mut failed = 0;
    for i in 0..n {
        let o = point_trial(&model, cfg.mc.seed, i, &Group::ALL, start, &mut s);
        if o.all_converged() {
            sum += o.y[0];
        } else {
            failed += 1;
        }
    }
    println!("{n} trials, {failed} with a failed solver, checksum {sum:.6e}");
}
