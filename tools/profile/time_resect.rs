//! Time our resections on the paper's scenario and print everything as one JSON object on
//! stdout: the camera, the 63 points and their noisy pixels, the truth, the refinement start,
//! and for each estimator the median time per solve and the pose it found. `tools/opencv/opencv_pnp.py`
//! reads this and times OpenCV's `solvePnP` on exactly the same data.
//!
//! ```text
//! cargo run --release --example time_resect [-- --batches 201 --batch-ms 2]
//! ```
//!
//! Timing: each estimator is warmed up, then run in `batches` batches of `k` back-to-back solves
//! (`k` chosen so that a batch takes about `batch-ms`); the time per solve of each batch is
//! `batch time / k` and the median (and min, p10, p90) over the batches is reported. A short
//! human-readable summary goes to stderr.

use std::hint::black_box;
use std::time::{Duration, Instant};

use acv_core::conventions::{ARCSEC_PER_RAD, UM_PER_MM};
use acv_core::pose::Pose;
use acv_core::resection::{Correspondences, Estimator, ResectError, ResectOptions, Resection, Start, resect};
use acv_core::rotation::angle_between;
use serde_json::{Value, json};

#[allow(dead_code)]
#[path = "../../benches/common/scenario.rs"]
mod scenario;

fn pose_json(p: &Pose) -> Value {
    let r = &p.r;
    let w = p.rotation_vector();
    json!({
        "R": [[r[(0, 0)], r[(0, 1)], r[(0, 2)]], [r[(1, 0)], r[(1, 1)], r[(1, 2)]], [r[(2, 0)], r[(2, 1)], r[(2, 2)]]],
        "t_mm": [p.t_mm.x, p.t_mm.y, p.t_mm.z],
        "rvec": [w.x, w.y, w.z],
    })
}

/// Time per solve (ns) of each batch.
fn time_batches(mut f: impl FnMut(), batches: usize, batch: Duration) -> (usize, Vec<f64>) {
    // Warm up for ~50 ms and estimate the cost of one call.
    let t0 = Instant::now();
    let mut n = 0usize;
    while t0.elapsed() < Duration::from_millis(50) {
        f();
        n += 1;
    }
    let per = t0.elapsed().as_secs_f64() / n as f64;
    let k = ((batch.as_secs_f64() / per).round() as usize).max(1);
    let mut out = Vec::with_capacity(batches);
    for _ in 0..batches {
        let t = Instant::now();
        for _ in 0..k {
            f();
        }
        out.push(t.elapsed().as_secs_f64() * 1e9 / k as f64);
    }
    out.sort_by(f64::total_cmp);
    (k, out)
}

fn quantile(sorted: &[f64], q: f64) -> f64 {
    let i = ((sorted.len() - 1) as f64 * q).round() as usize;
    sorted[i]
}

fn main() {
    let mut batches = 201usize;
    let mut batch_ms = 2.0f64;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut val = || args.next().unwrap_or_else(|| panic!("{a} needs a value"));
        match a.as_str() {
            "--batches" => batches = val().parse().expect("--batches N"),
            "--batch-ms" => batch_ms = val().parse().expect("--batch-ms F"),
            "-h" | "--help" => {
                eprintln!("usage: time_resect [--batches N (201)] [--batch-ms F (2)]");
                return;
            }
            other => panic!("unknown argument {other}"),
        }
    }
    let batch = Duration::from_secs_f64(batch_ms * 1e-3);

    let s = scenario::paper_scenario();
    let corr = Correspondences::new(&s.points_mm, &s.pixels);
    let (cam, k, start, opts) = (&s.cam, &s.constraint, &s.start, &s.opts);

    type Solver<'a> = Box<dyn Fn(&ResectOptions) -> Result<Resection, ResectError> + 'a>;
    let solvers: Vec<(&str, &str, Solver)> = vec![
        (
            "refine_4dof",
            "refine",
            Box::new(|o| {
                resect(
                    cam,
                    black_box(&corr),
                    Estimator::FourDof(*k),
                    Start::From(*black_box(start)),
                    o,
                )
            }),
        ),
        (
            "refine_6dof",
            "refine",
            Box::new(|o| {
                resect(
                    cam,
                    black_box(&corr),
                    Estimator::SixDof,
                    Start::From(*black_box(start)),
                    o,
                )
            }),
        ),
        (
            "refine_soft",
            "refine",
            Box::new(|o| {
                resect(
                    cam,
                    black_box(&corr),
                    Estimator::Soft(*k),
                    Start::From(*black_box(start)),
                    o,
                )
            }),
        ),
        (
            "resect_4dof",
            "pipeline",
            Box::new(|o| resect(cam, black_box(&corr), Estimator::FourDof(*k), Start::ClosedForm, o)),
        ),
        (
            "resect_6dof",
            "pipeline",
            Box::new(|o| resect(cam, black_box(&corr), Estimator::SixDof, Start::ClosedForm, o)),
        ),
        (
            "resect_soft",
            "pipeline",
            Box::new(|o| resect(cam, black_box(&corr), Estimator::Soft(*k), Start::ClosedForm, o)),
        ),
    ];

    let time = |solve: &Solver, o: &ResectOptions| -> Result<(Resection, Value), ResectError> {
        let res = solve(o)?;
        let (k_batch, t) = time_batches(
            || {
                let _ = black_box(solve(black_box(o)));
            },
            batches,
            batch,
        );
        let times = json!({
            "median": quantile(&t, 0.5) * 1e-3,
            "min": t[0] * 1e-3,
            "p10": quantile(&t, 0.1) * 1e-3,
            "p90": quantile(&t, 0.9) * 1e-3,
            "solves_per_batch": k_batch,
            "batches": batches,
        });
        Ok((res, times))
    };

    let mut ours = Vec::new();
    eprintln!("options: ResectOptions::with_sigma({})", scenario::SIGMA_PX);
    eprintln!(
        "{:<12} {:>10} {:>10} {:>12} {:>12} {:>5}",
        "estimator", "median us", "min us", "dt truth um", "dR truth \"", "iter"
    );
    for (name, kind, solve) in &solvers {
        let (res, times) = time(solve, opts).unwrap_or_else(|e| panic!("{name} failed: {e}"));
        let dt_um = (res.pose.t_mm - s.truth.t_mm).norm() * UM_PER_MM;
        let dr_as = angle_between(&res.pose.r, &s.truth.r) * ARCSEC_PER_RAD;
        eprintln!(
            "{name:<12} {:>10.2} {:>10.2} {dt_um:>12.2} {dr_as:>12.3} {:>5}",
            times["median"].as_f64().unwrap_or(f64::NAN),
            times["min"].as_f64().unwrap_or(f64::NAN),
            res.iterations
        );
        ours.push(json!({
            "name": name,
            "kind": kind,
            "time_us": times,
            "pose": pose_json(&res.pose),
            "iterations": res.iterations,
            "termination": format!("{:?}", res.termination),
            "rms_px": res.rms_px,
            "chi2": res.chi2,
            "ambiguity_ratio": res.ambiguity_ratio,
        }));
    }

    let c = &s.cam;
    let n = &s.constraint;
    let out = json!({
        "scenario": {
            "description": "paper scenario: 9x7 chessboard, 30 mm squares, 5000 mm, 0.05 px noise",
            "seed": scenario::SEED,
            "sigma_px": scenario::SIGMA_PX,
            "sigma_tilt_arcsec": scenario::SIGMA_TILT_ARCSEC,
            "image_size": scenario::IMAGE_SIZE,
            "start_offset": {"rot_deg": scenario::START_ROT_DEG, "t_mm": scenario::START_T_MM},
        },
        "camera": {"fx": c.fx, "fy": c.fy, "cx": c.cx, "cy": c.cy,
                   "k1": c.k1, "k2": c.k2, "p1": c.p1, "p2": c.p2, "k3": c.k3},
        "camera_matrix": [[c.fx, 0.0, c.cx], [0.0, c.fy, c.cy], [0.0, 0.0, 1.0]],
        "dist_coeffs": [c.k1, c.k2, c.p1, c.p2, c.k3],
        "points_mm": s.points_mm,
        "pixels": s.pixels,
        "pixels_clean": s.pixels_clean,
        "truth": pose_json(&s.truth),
        "start": pose_json(&s.start),
        "constraint": {
            "mirror_normal_artefact": [n.normal_artefact.x, n.normal_artefact.y, n.normal_artefact.z],
            "mirror_normal_camera": [n.normal_camera.x, n.normal_camera.y, n.normal_camera.z],
            "sigma_arcsec": n.sigma_tilt_rad * ARCSEC_PER_RAD,
        },
        "options": {"sigma_px": opts.sigma_px, "max_rms_px": opts.max_rms_px, "cost_rel_tol": opts.lm.cost_rel_tol},
        "ours": ours,
    });
    println!("{}", serde_json::to_string_pretty(&out).expect("serialise"));
}
