//! Issue 12's proof of the budget: the GUM U of `acv measure` with every calibration
//! uncertainty agrees with the Monte Carlo of `acv simulate` on the same `system.toml`, within
//! 10 % per DOF (JCGM 101 §8 on the user's own instrument).
//!
//! One configuration: the demo's instrument (`fixtures/measure/demo/system.toml`, the frames
//! `fixtures/frames/spot-5m-full.png` / `board-5m-full.png`) with every calibration uncertainty
//! non-zero and larger than the demo's, so that each one matters in some DOF — camera covariance
//! (fx, fy fully correlated at 0.05 %, principal point, distortion), the channel's zero
//! (per coordinate), focal length, roll and cross-talk, the boresight's x and y, the mirror
//! normal, the points and the board's scale — and a `[simulate]` section at the demo's true pose.
//! The measurement is `acvision::measure::measure` on the frames; the twin is
//! `acv_sim::mc::report::simulate` on `SystemFile::sim_config` of the same text (point level,
//! seeded, fixed trial counts).
//!
//! Tolerance: the Monte Carlo standard deviation of `M` trials has a relative standard error of
//! `1/√(2(M − 1))`; with `M = 3000` (total) and `2000` (each component alone) that is 1.3 % and
//! 1.6 %, so 10 % is 7.7 and 6.3 standard errors. What can make the two differ besides that: the
//! measurement's U is evaluated at the measured corners and pose, the twin's at the ideal ones
//! (the same geometry to a few µm), and the measurement's tilt sigma includes the spot's
//! statistics (0.03″ against 7.5″). The soft fusion is not compared: the twin tells its solvers
//! the channel's calibration uncertainty besides `sigma_arcsec` (docs/simulate.md), which changes
//! its weighting; 4-DOF and 6-DOF estimates do not depend on that sigma.

mod common;

use std::path::Path;

use acv_core::conventions::ARCSEC_PER_RAD;
use acv_core::math::Mat3;
use acv_core::resection::Mode;
use acv_core::rotation::euler_xyz;
use acv_sim::mc::inputs::Group;
use acv_sim::mc::report::simulate;
use acvision::budget::Component;
use acvision::config::{SystemConfig, SystemFile};
use acvision::measure::measure;
use acvision::report::{STD_KEYS, std6};
use serde_json::Value;

const M_TOTAL: usize = 3000;
const M_GROUP: usize = 2000;

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// The demo's true pose as `[simulate.pose]` (Euler angles of the conventions, arcsec).
fn simulate_section() -> String {
    let t: Value =
        serde_json::from_str(&std::fs::read_to_string(root().join("fixtures/measure/demo/truth.json")).unwrap())
            .unwrap();
    let r = Mat3::from_fn(|i, j| t["R"][i][j].as_f64().unwrap());
    let (rx, ry, rz) = euler_xyz(&r);
    let tm: Vec<f64> = (0..3).map(|k| t["t_mm"][k].as_f64().unwrap()).collect();
    format!(
        "\n[simulate.pose]\nt_mm = [{:?}, {:?}, {:?}]\neuler_xyz_arcsec = [{:?}, {:?}, {:?}]\n\n[simulate.mc]\nseed = 12\ntrials = {M_TOTAL}\nbudget_trials = {M_GROUP}\n",
        tm[0],
        tm[1],
        tm[2],
        rx * ARCSEC_PER_RAD,
        ry * ARCSEC_PER_RAD,
        rz * ARCSEC_PER_RAD
    )
}

/// The configuration: the demo's sections with every calibration uncertainty set here.
fn config_text() -> String {
    let demo = std::fs::read_to_string(root().join("fixtures/measure/demo/system.toml")).unwrap();
    let mut out = String::new();
    let mut skip = false;
    for line in demo.lines() {
        if line.starts_with('[') {
            skip = matches!(
                line.trim(),
                "[camera.uncertainty]" | "[autocollimator.uncertainty]" | "[artefact.uncertainty]"
            );
        }
        if !skip {
            out += line;
            out += "\n";
        }
    }
    // fx, fy fully correlated at 0.05 % (7.25 px), principal point 0.5 px, k1 0.002, k2 0.02,
    // p1, p2 2e-5 (the demo's camera); the rest larger than the demo's.
    let f2 = 7.246376811594203f64.powi(2);
    let mut cov = [[0.0f64; 9]; 9];
    cov[0][0] = f2;
    cov[0][1] = f2;
    cov[1][0] = f2;
    cov[1][1] = f2;
    cov[2][2] = 0.25;
    cov[3][3] = 0.25;
    cov[4][4] = 4e-6;
    cov[5][5] = 4e-4;
    cov[6][6] = 4e-10;
    cov[7][7] = 4e-10;
    let rows: Vec<String> = cov
        .iter()
        .map(|r| {
            format!(
                "[{}]",
                r.iter().map(|v| format!("{v:?}")).collect::<Vec<_>>().join(", ")
            )
        })
        .collect();
    out += &format!("\n[camera.uncertainty]\ncovariance = [{}]\n", rows.join(", "));
    out += "\n[autocollimator.uncertainty]\nfocal_px = 7.246376811594203\nzero_px = [0.8, 0.5]\nroll_arcsec = 60.0\ncoupling = 0.0005\nboresight_sigma_arcsec = [4.0, 3.0, 0.0]\n";
    out += "\n[artefact.uncertainty]\npoints_sigma_um = 5.0\nmirror_normal_sigma_arcsec = 4.0\nsquare_scale_rel_sigma = 0.0001\n";
    // The sections must come before [simulate]: append it last.
    out + &simulate_section()
}

/// The measurement's components as the twin's groups: the statistical part is the corner
/// noise and the autocollimation tilts.
fn groups_of(c: Component) -> &'static [Group] {
    match c {
        Component::Statistical => &[Group::Corners, Group::Autocollimation],
        Component::CameraIntrinsics => &[Group::Intrinsics],
        Component::AutocollimatorCalibration => &[Group::AutocollimatorCalibration],
        Component::MirrorNormal => &[Group::Mirror],
        Component::ArtefactPoints => &[Group::Artefact],
        Component::SquareScale => &[Group::SquareScale],
        Component::Boresight => &[Group::Boresight],
    }
}

#[test]
fn measure_gum_u_agrees_with_the_simulate_monte_carlo_per_dof() {
    let text = config_text();
    let base = root().join("fixtures/measure/demo");
    let cfg = SystemConfig::from_toml(&text, &base).expect("the configuration loads");
    let sim = SystemFile::parse(&text)
        .unwrap()
        .sim_config(&base)
        .expect("the twin reads it");
    // The twin draws what the configuration states.
    let u = &sim.uncertainty;
    assert_eq!(u.autocollimator_zero_sigma_xy_px, Some([0.8, 0.5]));
    assert_eq!(u.autocollimator_boresight_sigma_arcsec, [4.0, 3.0, 0.0]);
    assert_eq!(u.square_scale_rel_sigma, 1e-4);
    assert_eq!(u.autocollimator_roll_sigma_arcsec, 60.0);
    assert_eq!(u.autocollimator_coupling_sigma, 5e-4);
    let report = simulate(&sim, &|_| {}).expect("the twin runs");
    assert_eq!(report.mc.converged, M_TOTAL);
    let budget = report.mc_budget.as_ref().expect("the one-group budget ran");
    let group_u = |g: Group, s: usize, f: usize, d: usize| -> f64 {
        budget
            .groups
            .iter()
            .find(|(x, _)| *x == g)
            .map_or(0.0, |(_, r)| r.stats[s][f].u[d])
    };

    let (ac, pg) = (
        root().join("fixtures/frames/spot-5m-full.png"),
        root().join("fixtures/frames/board-5m-full.png"),
    );
    let tol = 0.10;
    for (s, mode) in [(0usize, Mode::SixDof), (1, Mode::FourDof)] {
        let o = measure(&cfg, mode, &ac, &pg).expect("the frames measure");
        for c in Component::ALL {
            assert!(o.budget.component(c).is_some(), "{} configured", c.key());
        }
        assert!(o.budget.excludes().is_empty(), "{:?}", o.budget.excludes());
        let total = [std6(&o.budget.total.frame_a), std6(&o.budget.total.frame_b)];
        for f in 0..2 {
            let mut worst = 0.0f64;
            let mut line = String::new();
            for d in 0..6 {
                let mc = report.mc.stats[s][f].u[d];
                let r = mc / total[f][d];
                worst = worst.max((r - 1.0).abs());
                line += &format!(
                    " {} {:.2}/{:.2} ({:+.1} %)",
                    STD_KEYS[d],
                    2.0 * total[f][d],
                    2.0 * mc,
                    100.0 * (r - 1.0)
                );
                assert!(
                    (r - 1.0).abs() <= tol,
                    "{mode} frame {} {}: U measure {} vs U simulate {} (ratio {r})",
                    ["A", "B"][f],
                    STD_KEYS[d],
                    2.0 * total[f][d],
                    2.0 * mc
                );
            }
            eprintln!(
                "{mode} frame {}: U (k = 2) measure / simulate:{line}; worst {:.1} %",
                ["A", "B"][f],
                100.0 * worst
            );
            // Component by component against the twin's one-group-at-a-time Monte Carlo, where
            // the component matters (at least 2 % of the total's variance... of its u: 0.02).
            for c in Component::ALL {
                let cov = o.budget.component(c).unwrap();
                let gum = std6(if f == 0 { &cov.frame_a } else { &cov.frame_b });
                for d in 0..6 {
                    let mc = groups_of(c)
                        .iter()
                        .map(|g| group_u(*g, s, f, d).powi(2))
                        .sum::<f64>()
                        .sqrt();
                    if gum[d] < 0.02 * total[f][d] {
                        assert!(
                            mc < 0.05 * total[f][d],
                            "{mode} frame {} {} {}: measure {} (negligible) vs simulate {mc}",
                            ["A", "B"][f],
                            c.key(),
                            STD_KEYS[d],
                            gum[d]
                        );
                        continue;
                    }
                    let r = mc / gum[d];
                    eprintln!(
                        "  {mode} {} {} {}: u measure {:.4} simulate {:.4} ({:+.1} %)",
                        ["A", "B"][f],
                        c.key(),
                        STD_KEYS[d],
                        gum[d],
                        mc,
                        100.0 * (r - 1.0)
                    );
                    assert!(
                        (r - 1.0).abs() <= tol,
                        "{mode} frame {} {} {}: u measure {} vs simulate {mc} (ratio {r})",
                        ["A", "B"][f],
                        c.key(),
                        STD_KEYS[d],
                        gum[d]
                    );
                }
            }
        }
    }
}

/// A channel with a coupling and a boresight that are not the identity, as the twin's true
/// (and believed) channel: at the nominal inputs the twin's three estimators reproduce the true
/// pose, and the contributions of the channel's calibration and of the boresight's uncertainty
/// are the same in the twin's GUM and in the measurement's budget (`acvision::budget`, the
/// estimator re-solved on the twin's ideal corners and spot), within 1 % per DOF (two first-order
/// propagations through the same estimators; the channels' parametrisations are the same:
/// coupling `C + E`, boresight `exp(β + δ)`).
#[test]
fn coupling_and_boresight_are_the_twins_channel() {
    use acv_sim::mc::config::Start;
    use acv_sim::mc::gum::gum;
    use acv_sim::mc::inputs::Model;
    use acv_sim::mc::output_index;

    let base = root().join("fixtures/sim");
    let text = std::fs::read_to_string(base.join("paper-5m.system.toml"))
        .unwrap()
        .replace(
            "sigma_arcsec = 7.5       # per tilt, standard: the paper's U(k = 2) = 15 arcsec",
            "coupling = [[1.002, 0.001], [-0.0005, 0.998]]\nboresight_rotation_vector_rad = [0.0001, -0.0002, 0.003]\nsigma_arcsec = 7.5\n\n[autocollimator.uncertainty]\nfocal_px = 14.0\nzero_px = [0.8, 0.5]\nroll_arcsec = 60.0\ncoupling = 0.0005\nboresight_sigma_arcsec = [4.0, 3.0, 0.0]",
        );
    assert!(text.contains("boresight_sigma_arcsec"));
    let cfg = SystemConfig::from_toml(&text, &base).unwrap();
    let sim = SystemFile::parse(&text).unwrap().sim_config(&base).unwrap();
    assert_eq!(sim.spot.coupling, Some([[1.002, 0.001], [-0.0005, 0.998]]));
    assert_eq!(sim.spot.boresight_rotation_vector_rad, Some([0.0001, -0.0002, 0.003]));
    let model = Model::new(&sim).unwrap();
    assert_eq!(model.channel.coupling, cfg.autocollimator.coupling);
    assert!((model.channel.boresight - cfg.autocollimator.boresight).amax() < 1e-15);
    assert_eq!(model.points_mm, cfg.points_mm);
    let g = gum(&model, Start::Nominal, &Group::ALL).unwrap();
    for (k, y) in g.y.iter().enumerate() {
        assert!(y.abs() < 1e-4, "nominal trial output {k}: {y}");
    }
    let modes = [Mode::SixDof, Mode::FourDof, Mode::Soft];
    for (s, (b, mode)) in common::ideal_budgets(&cfg, &model).into_iter().zip(modes).enumerate() {
        for (c, grp) in [
            (Component::AutocollimatorCalibration, Group::AutocollimatorCalibration),
            (Component::Boresight, Group::Boresight),
        ] {
            let gi = Group::ALL.iter().position(|x| *x == grp).unwrap();
            let cv = b.component(c).unwrap();
            for f in 0..2 {
                let m = std6(if f == 0 { &cv.frame_a } else { &cv.frame_b });
                for d in 0..6 {
                    let t = g.budget[gi][output_index(s, f, d)];
                    let scale = m[d].max(t).max(1e-9);
                    // Against the larger of the two and of 1e-3 of the DOF's scale (µm, arcsec):
                    // a contribution of ~0 must be ~0 in both.
                    assert!(
                        (m[d] - t).abs() <= 0.01 * scale + 1e-3,
                        "{mode} {} frame {} {}: measure {} twin {t}",
                        c.key(),
                        ["A", "B"][f],
                        STD_KEYS[d],
                        m[d]
                    );
                }
                if mode != Mode::SixDof {
                    eprintln!(
                        "{mode} {} frame {}: u rx, ry measure {:.3}, {:.3} twin {:.3}, {:.3} arcsec",
                        c.key(),
                        ["A", "B"][f],
                        m[3],
                        m[4],
                        g.budget[gi][output_index(s, f, 3)],
                        g.budget[gi][output_index(s, f, 4)]
                    );
                }
            }
        }
    }
}
