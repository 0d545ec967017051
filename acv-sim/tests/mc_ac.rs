//! The autocollimation channel of the digital twin against what its geometry and the spot
//! finder's statistics predict.
//!
//! - Point level, the calibration inputs of the channel (`autocollimator_calibration` group):
//!   each gives the 4-DOF tilts the contribution the autocollimation geometry predicts, in GUM
//!   (1 %) and Monte Carlo (4 standard errors of `u`), and nothing to the 6-DOF solution.
//! - Image level, the rendered and measured spot frame: the measured tilt is unbiased and
//!   scatters as the spot finder reports; the 4-DOF tilt uncertainty is the autocollimator's
//!   stated one combined with the spot's statistical one; the 4-DOF tilt of each trial is the
//!   one its measured normal dictates.
//! - Thread-count independence at both levels with the new inputs, and the config errors of the
//!   new keys.
//!
//! Geometry used for the expectations (acv_core::autocollimation): the channel decodes a spot
//! offset `o = spot − zero` into `u = normalise(o/f, 1)` and `n = −(z + u)/‖z + u‖`, so for a
//! mirror near square to the beam `n_x ≈ −o_x / (2f)`, `n_y ≈ −o_y / (2f)` — the factor 2 is the
//! reflection (a mirror tilt θ turns the returned beam by 2θ). The 4-DOF solution fixes
//! `R̂ m_a = n̂`, so its frame-A rotation error is the rotation taking `n = R m_a ≈ (0, 0, −1)`
//! to `n̂`: `r_x ≈ Δn_y`, `r_y ≈ −Δn_x`. Hence
//! - a zero error `d` (px) gives `|Δn| = d / (2f)`: `u(r_x) = u(r_y) = σ_d / (2f)` rad;
//! - a focal (scale) error `ε` multiplies the offset: `Δn = ε n_⊥`, `u(r_x) = σ_ε |n_y|`,
//!   `u(r_y) = σ_ε |n_x|`;
//! - a coupling `offset' = (I + K)⁻¹ o`, `K = [[0, c₁], [c₂, 0]]`: `Δn_x = −c₁ n_y`,
//!   `Δn_y = −c₂ n_x`, so `u(r_x) = σ_c |n_x|`, `u(r_y) = σ_c |n_y|`;
//! - a roll `ρ` of the channel about its axis rotates `n_⊥` by `−ρ`: `u(r_x) = σ_ρ |n_x|`,
//!   `u(r_y) = σ_ρ |n_y|`.
//!   The relative error of these first-order forms is of the order of the tilt (1e-3 rad).

use acv_core::autocollimation::tilts_from_normal;
use acv_core::conventions::ARCSEC_PER_RAD;
use acv_sim::mc::config::{SimConfig, Start};
use acv_sim::mc::gum::gum;
use acv_sim::mc::image::measure_spot;
use acv_sim::mc::inputs::{Group, Model, Perturbation};
use acv_sim::mc::{McError, output_index};
use rayon::prelude::*;

mod common;
use common::{fixture, run};

fn gi(g: Group) -> usize {
    Group::ALL.iter().position(|x| *x == g).unwrap()
}

/// The small image-level scene: 480×360 px, f = 1200 px, a 7×6 board of 10 mm squares
/// (24 px) at 0.5 m, tilted 10′ and −6′40″, rolled 1°. The spot frame is deliberately faint
/// (12 bit, 8000 e⁻ on 200 e⁻ of background, σ 1.5 px: about 0.035 px of centre noise, i.e.
/// 0.035 / 2400 rad ≈ 3″ of tilt at f = 1200 px) so that the spot's statistical part is of the
/// order of the autocollimator's stated 3″ (U = 6″, k = 2) and the test can see both. (On the
/// typical 8-bit sensor the same flux leaves the background noise below 1 DN, where the
/// finder's reported σ is about 18 % above the scatter — a known limit of its noise estimate,
/// see docs/front-end.md — so this test uses 12 bits.)
const SMALL: &str = r#"
[camera]
width_px = 480
height_px = 360
fx = 1200.0
fy = 1200.0
cx = 239.5
cy = 179.5
[artefact]
cols = 7
rows = 6
square_mm = 10.0
[pose]
t_mm = [2.0, -1.0, 500.0]
euler_xyz_arcsec = [600.0, -400.0, 3600.0]
[uncertainty]
corner_sigma_px = 0.05
autocollimation_U_k2_arcsec = 6.0
[mc]
level = "image"
budget_trials = 0
[spot]
sigma_px = 1.5
spot_e = 8000.0
background_e = 200.0
bits = 12
"#;

/// Each calibration input alone gives the 4-DOF (and soft) frame-A tilts the contribution the
/// geometry predicts (module doc), GUM within 1 % and a one-group Monte Carlo run of 4000
/// trials within 4 standard errors of `u` (`u / √(2N)`), and the 6-DOF solution none.
#[test]
fn calibration_inputs_give_the_geometric_tilt_contribution() {
    let f_px = 14492.75;
    let base = fixture("paper-5m.toml");
    let model = Model::new(&base).unwrap();
    let (nx, ny) = (model.n_c.x.abs(), model.n_c.y.abs());
    let a = ARCSEC_PER_RAD;
    // (key, sigma, expected u(rx), u(ry) in arcsec)
    let zero = 0.5;
    let eps = 0.01;
    let coup = 0.02;
    let roll_arcsec = 3600.0;
    let roll = roll_arcsec / a;
    let cases: [(&str, [f64; 2]); 4] = [
        ("zero", [zero / (2.0 * f_px) * a, zero / (2.0 * f_px) * a]),
        ("focal", [eps * ny * a, eps * nx * a]),
        ("coupling", [coup * nx * a, coup * ny * a]),
        ("roll", [roll * nx * a, roll * ny * a]),
    ];
    let n = 4000;
    let tol_mc = 4.0 / (2.0 * n as f64).sqrt();
    for (key, want) in cases {
        let mut cfg = base.clone();
        let u = &mut cfg.uncertainty;
        match key {
            "zero" => u.autocollimator_zero_sigma_px = zero,
            "focal" => u.autocollimator_focal_rel_sigma = eps,
            "coupling" => u.autocollimator_coupling_sigma = coup,
            _ => u.autocollimator_roll_sigma_arcsec = roll_arcsec,
        }
        let model = Model::new(&cfg).unwrap();
        let g = gum(&model, Start::Nominal, &Group::ALL).unwrap();
        let mc = run(&cfg, &[Group::AutocollimatorCalibration], n);
        for s in 1..3 {
            for (d, w) in [(3, want[0]), (4, want[1])] {
                let k = output_index(s, 0, d);
                let ug = g.budget[gi(Group::AutocollimatorCalibration)][k];
                assert!(
                    (ug / w - 1.0).abs() < 0.01,
                    "{key} solver {s} dof {d}: GUM {ug} want {w}"
                );
                let um = mc.stats[s][0].u[d];
                assert!(
                    (um / w - 1.0).abs() < tol_mc,
                    "{key} solver {s} dof {d}: MC {um} want {w}"
                );
            }
        }
        for f in 0..2 {
            for d in 0..6 {
                assert_eq!(
                    g.budget[gi(Group::AutocollimatorCalibration)][output_index(0, f, d)],
                    0.0
                );
                assert!(mc.stats[0][f].u[d] < 1e-6, "{key}: 6-DOF frame {f} dof {d}");
            }
        }
        // The solvers are told the calibration's tilt uncertainty with the stated one.
        let cal = want[0].max(want[1]) / a;
        let stated = 7.5 / a;
        assert!((model.solver_sigma_tilt_rad / stated.hypot(cal) - 1.0).abs() < 0.01);
    }
}

/// The measured spot tilt at the image level, 1200 spot frames of the small scene with the
/// autocollimator's characterisation error drawn: against the tilt of the same (true) channel
/// without noise it is unbiased (|mean| < 4 σ/√N), its scatter equals the spot finder's
/// reported statistical σ within 4 standard errors (`σ/√(2N)`), and that σ is the Cramér–Rao
/// bound of the rendering model (acv_sim::spot_centre_crb) divided by `2f` within the same band.
#[test]
fn image_level_spot_tilt_is_unbiased_and_scatters_as_reported() {
    let cfg = SimConfig::from_toml(SMALL).unwrap();
    let model = Model::new(&cfg).unwrap();
    let n = 1200usize;
    let seed = cfg.mc.seed;
    let rows: Vec<([f64; 2], [f64; 2])> = (0..n as u64)
        .into_par_iter()
        .map(|t| {
            let p = Perturbation::sample(&model, seed, t, &[Group::Autocollimation]);
            let r = measure_spot(&model, &p, seed, t).expect("spot found");
            let ideal = model.measured_normal(&p).unwrap();
            let (ti, pi) = tilts_from_normal(&ideal);
            ([r.tilts_rad[0] - ti, r.tilts_rad[1] - pi], r.sigma_stat_rad)
        })
        .collect();
    let nf = n as f64;
    let crb = {
        let p = Perturbation::zero(model.n_points());
        let sc = acv_sim::mc::image::spot_scene(&model, &model.true_channel(&p), seed, 0);
        acv_sim::spot_centre_crb(&sc).unwrap()
    };
    let f2 = 2.0 * model.channel.focal_px;
    for c in 0..2 {
        let mean = rows.iter().map(|r| r.0[c]).sum::<f64>() / nf;
        let rms = (rows.iter().map(|r| r.0[c].powi(2)).sum::<f64>() / nf).sqrt();
        let rep = (rows.iter().map(|r| r.1[c].powi(2)).sum::<f64>() / nf).sqrt();
        let bound = crb[c] / f2;
        println!(
            "tilt {c}: mean {:.4}\" rms {:.4}\" reported {:.4}\" CRB/2f {:.4}\"",
            mean * ARCSEC_PER_RAD,
            rms * ARCSEC_PER_RAD,
            rep * ARCSEC_PER_RAD,
            bound * ARCSEC_PER_RAD
        );
        assert!(mean.abs() < 4.0 * rms / nf.sqrt(), "tilt {c}: bias {mean} rad");
        let band = 4.0 / (2.0 * nf).sqrt();
        assert!((rms / rep - 1.0).abs() < band, "tilt {c}: rms {rms} reported {rep}");
        assert!(
            (rep / bound - 1.0).abs() < band,
            "tilt {c}: reported {rep} CRB/2f {bound}"
        );
    }
}

/// The whole image level, 240 trials of the small scene (board and spot frame rendered and
/// measured): all converge; every trial's 4-DOF frame-A tilts are the rotation that takes the
/// true normal to its measured one (to 0.05″: the roll error couples in only through the 10′
/// tilt); and the 4-DOF tilt uncertainty is `√(σ_ac² + σ_stat²)` with σ_ac = 3″ the stated one and
/// σ_stat the spot finder's reported statistical σ (RMS over the trials), within 4 standard
/// errors `u/√(2(N−1))` of the Monte Carlo `u`; the mean error is zero within 4 `u/√N`.
#[test]
fn image_level_tilt_uncertainty_is_the_stated_one_plus_the_spots() {
    let cfg = SimConfig::from_toml(SMALL).unwrap();
    let model = Model::new(&cfg).unwrap();
    let n = 240usize;
    let mc = run(&cfg, &Group::ALL, n);
    assert_eq!((mc.converged, mc.failures), (n, [0, 0, 0]));
    let seed = cfg.mc.seed;
    let readings: Vec<_> = (0..n as u64)
        .into_par_iter()
        .map(|t| {
            let p = Perturbation::sample(&model, seed, t, &Group::ALL);
            measure_spot(&model, &p, seed, t).unwrap()
        })
        .collect();
    let a = ARCSEC_PER_RAD;
    for (t, r) in readings.iter().enumerate() {
        let nh = r.ac.normal_camera;
        let delta = model.n_c.cross(&nh);
        for (d, want) in [(3, delta.x), (4, delta.y)] {
            let y = mc.outcome.values[output_index(1, 0, d)][t] as f64;
            assert!(
                (y - want * a).abs() < 0.05,
                "trial {t} dof {d}: 4-DOF {y}\" normal says {}\"",
                want * a
            );
        }
    }
    let nf = n as f64;
    let stat = |c: usize| (readings.iter().map(|r| r.sigma_stat_rad[c].powi(2)).sum::<f64>() / nf).sqrt();
    // rx follows n_y (ψ, the tilt about −x), ry follows n_x (θ).
    for (d, c) in [(3, 1), (4, 0)] {
        let want = (3.0f64).hypot(stat(c) * a);
        let u = mc.stats[1][0].u[d];
        let mean = mc.stats[1][0].mean[d];
        println!(
            "4-DOF dof {d}: u {u:.3}\" predicted {want:.3}\" (spot {:.3}\"), mean {mean:.3}\"",
            stat(c) * a
        );
        assert!(
            (u / want - 1.0).abs() < 4.0 / (2.0 * (nf - 1.0)).sqrt(),
            "dof {d}: u {u} want {want}"
        );
        assert!(mean.abs() < 4.0 * want / nf.sqrt(), "dof {d}: mean {mean}");
    }
}

/// Results stay bit-identical for 1 and 2 threads with the new inputs: the image level (spot
/// frames included) and the point level with every calibration input on.
#[test]
fn thread_count_independence_with_the_channel() {
    let go = |cfg: &SimConfig, n: usize, threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| run(cfg, &Group::ALL, n))
    };
    let img = SimConfig::from_toml(SMALL).unwrap();
    let (a, b) = (go(&img, 6, 1), go(&img, 6, 2));
    assert_eq!(a.outcome.values, b.outcome.values);
    assert_eq!(a.cov, b.cov);
    let mut pt = fixture("paper-5m-intrinsics.toml");
    let u = &mut pt.uncertainty;
    u.autocollimator_zero_sigma_px = 0.3;
    u.autocollimator_focal_rel_sigma = 0.002;
    u.autocollimator_coupling_sigma = 0.003;
    u.autocollimator_roll_sigma_arcsec = 60.0;
    let (a, b) = (go(&pt, 3000, 1), go(&pt, 3000, 2));
    assert_eq!(a.outcome.values, b.outcome.values);
    assert_eq!(a.stats, b.stats);
    // The calibration draw really enters: another seed's values differ, and switching the group
    // off changes the 4-DOF tilts.
    let off = run(&fixture("paper-5m-intrinsics.toml"), &Group::ALL, 3000);
    assert_ne!(
        off.outcome.values[output_index(1, 0, 3)],
        a.outcome.values[output_index(1, 0, 3)]
    );
}

#[test]
fn config_errors_of_the_new_keys() {
    let base =
        std::fs::read_to_string(format!("{}/../fixtures/sim/paper-5m.toml", env!("CARGO_MANIFEST_DIR"))).unwrap();
    let anchor = "corner_sigma_px = 0.05";
    assert!(base.contains(anchor));
    let with = |extra: &str| base.replacen(anchor, &format!("{anchor}\n{extra}"), 1);
    let cases = [
        (
            with("autocollimator_zero_sigma_px = -0.1"),
            "uncertainty.autocollimator_zero_sigma_px: must be >= 0",
        ),
        (
            with("autocollimator_focal_rel_sigma = nan"),
            "uncertainty.autocollimator_focal_rel_sigma: must be a finite number",
        ),
        (
            with("autocollimator_focal_rel_sigma = 0.2"),
            "uncertainty.autocollimator_focal_rel_sigma: must be < 0.1",
        ),
        (
            with("autocollimator_coupling_sigma = 0.5"),
            "uncertainty.autocollimator_coupling_sigma: must be < 0.1",
        ),
        (
            with("autocollimator_roll_sigma_arcsec = inf"),
            "uncertainty.autocollimator_roll_sigma_arcsec: must be a finite number",
        ),
        (
            with("autocollimator_zero_px = 0.1"),
            "unknown field `autocollimator_zero_px`",
        ),
        (
            format!("{base}\n[spot]\nfocal_px = 0.0\n"),
            "spot.focal_px: must be > 0",
        ),
        (format!("{base}\n[spot]\nbits = 4\n"), "spot.bits: must be 8..=16"),
        (
            format!("{base}\n[spot]\nsigma_px = 0.0\n"),
            "spot.sigma_px: must be > 0",
        ),
        (format!("{base}\n[spot]\nspot_e = -5.0\n"), "spot.spot_e: must be > 0"),
        (
            format!("{base}\n[spot]\nzero_px = [1.0, nan]\n"),
            "spot.zero_px: must be a finite number",
        ),
        (
            format!("{base}\n[spot]\nairy_first_zero_radius_px = -1.0\n"),
            "spot.airy_first_zero_radius_px: must be > 0",
        ),
        (format!("{base}\n[spot]\nsigma = 1.0\n"), "unknown field `sigma`"),
        (
            with("autocollimator_zero_sigma_px = 0.1\nautocollimator_zero_sigma_xy_px = [0.1, 0.2]"),
            "uncertainty.autocollimator_zero_sigma_xy_px: give either it or autocollimator_zero_sigma_px",
        ),
        (
            with("autocollimator_zero_sigma_xy_px = [0.1, -0.2]"),
            "uncertainty.autocollimator_zero_sigma_xy_px: must be >= 0",
        ),
        (
            with("autocollimator_boresight_sigma_arcsec = [1.0, 1.0, 40000.0]"),
            "uncertainty.autocollimator_boresight_sigma_arcsec: must be <= 36000",
        ),
        (
            with("autocollimator_boresight_sigma_arcsec = [1.0, nan, 0.0]"),
            "uncertainty.autocollimator_boresight_sigma_arcsec: must be a finite number",
        ),
        (
            with("autocollimator_boresight_sigma_arcsec = [1.0, 1.0, 30.0]\nautocollimator_roll_sigma_arcsec = 30.0"),
            "uncertainty.autocollimator_boresight_sigma_arcsec: its z and autocollimator_roll_sigma_arcsec describe one rotation",
        ),
        (
            with("square_scale_rel_sigma = 0.2"),
            "uncertainty.square_scale_rel_sigma: must be < 0.1",
        ),
        (
            with("square_scale_rel_sigma = -1e-5"),
            "uncertainty.square_scale_rel_sigma: must be >= 0",
        ),
        (
            format!("{base}\n[spot]\ncoupling = [[1.0, inf], [0.0, 1.0]]\n"),
            "spot.coupling: must be a finite number",
        ),
        (
            format!("{base}\n[spot]\nboresight_rotation_vector_rad = [0.0, nan, 0.0]\n"),
            "spot.boresight_rotation_vector_rad: must be a finite number",
        ),
    ];
    for (text, want) in cases {
        let e = SimConfig::from_toml(&text).unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains(want), "want {want}: got {msg}");
        assert!(!msg.contains('\n'), "multi-line: {msg}");
    }
    // At the image level the nominal spot must fall inside the frame (a zero far off the image
    // puts it outside); at the point level the spot is never rendered, so it is accepted.
    let mut cfg = SimConfig::from_toml(SMALL).unwrap();
    cfg.spot.zero_px = Some([-50.0, 10.0]);
    assert!(matches!(Model::new(&cfg), Err(McError::Invalid(m)) if m.contains("spot") && m.contains("not inside")));
    cfg.mc.level = acv_sim::mc::Level::Point;
    assert!(Model::new(&cfg).is_ok());
}
