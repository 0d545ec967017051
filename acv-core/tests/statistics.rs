//! Statistical validation of the reported covariances (seeded Monte Carlo).
//!
//! For each scenario and mode, 3000 noisy trials (pixel noise σ_px per coordinate and, for the
//! constrained modes, the measured mirror normal tilted by σ_tilt about two axes) are solved and
//! the sample variance of every DOF, in both reporting frames, is compared with the variance the
//! estimator reports at the truth. With n = 3000 the sample variance has a relative standard
//! deviation of √(2/n) = 2.6 %, so the 10 % tolerance is a 3.9σ band: a correct estimator with a
//! correct covariance passes all 72 comparisons with probability > 99 %, while a missing term
//! (e.g. dropping the autocollimation part of the 4-DOF covariance, which is most of the tilt
//! variance) fails by far more than 10 %.

use acv_core::camera::Intrinsics;
use acv_core::math::Vec3;
use acv_core::pose::Pose;
use acv_core::resection::*;
use acv_core::rotation::{exp_so3, from_euler_xyz, log_so3};
use acv_core::uncertainty::Cov6;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

const TRIALS: usize = 3000;
const TOL: f64 = 0.10;

struct Scenario {
    name: &'static str,
    cam: Intrinsics,
    pose: Pose,
    pts: Vec<[f64; 3]>,
    sigma_px: f64,
    sigma_tilt_rad: f64,
}

fn board(cols: usize, rows: usize, s: f64) -> Vec<[f64; 3]> {
    // The pinned board frame, from the one place that defines it.
    let b = acv_core::chessboard::Board::new(cols, rows);
    (0..rows)
        .flat_map(|j| (0..cols).map(move |i| b.corner_mm(i, j, s)))
        .collect()
}

fn scenarios() -> Vec<Scenario> {
    let mut cam = Intrinsics::pinhole(14492.75, 1223.5, 1023.5);
    cam.k1 = -0.08;
    let arcmin = 1.0f64.to_radians() / 60.0;
    vec![
        // The paper's scenario: 9x7 corners, 30 mm, 5 m, 0.05 px, 15 arcsec at k = 2.
        Scenario {
            name: "paper-5m",
            cam,
            pose: Pose {
                r: from_euler_xyz(3.0 * arcmin, -2.0 * arcmin, 2.0f64.to_radians()),
                t_mm: Vec3::new(0.0, 0.0, 5000.0),
            },
            pts: board(9, 7, 30.0),
            sigma_px: 0.05,
            sigma_tilt_rad: 7.5 / 206264.806,
        },
        // Near, strongly tilted and off axis: a different correlation structure.
        Scenario {
            name: "near-1.5m",
            cam,
            pose: Pose {
                r: from_euler_xyz(0.35, -0.2, 1.0),
                t_mm: Vec3::new(120.0, -60.0, 1500.0),
            },
            pts: board(9, 6, 25.0),
            sigma_px: 0.1,
            sigma_tilt_rad: 3.0 / 206264.806,
        },
    ]
}

fn errors(est: &Pose, truth: &Pose) -> ([f64; 6], [f64; 6]) {
    let da = log_so3(&(est.r * truth.r.transpose()));
    let dt = est.t_mm - truth.t_mm;
    let db = log_so3(&(est.r.transpose() * truth.r));
    let dc = est.camera_centre_mm() - truth.camera_centre_mm();
    (
        [dt.x, dt.y, dt.z, da.x, da.y, da.z],
        [dc.x, dc.y, dc.z, db.x, db.y, db.z],
    )
}

#[test]
fn sample_covariance_matches_reported_covariance() {
    let mut failures = Vec::new();
    for sc in scenarios() {
        let m_a = Vec3::new(0.0, 0.0, -1.0);
        let n_true = sc.pose.r * m_a;
        let exact: Vec<[f64; 2]> = sc
            .pts
            .iter()
            .map(|p| {
                let uv = sc.cam.project(&sc.pose.transform(&Vec3::from(*p))).unwrap();
                [uv.x, uv.y]
            })
            .collect();
        let opts = ResectOptions::with_sigma(sc.sigma_px);
        let k_true = MirrorConstraint {
            normal_artefact: m_a,
            normal_camera: n_true,
            sigma_tilt_rad: sc.sigma_tilt_rad,
        };
        let c0 = Correspondences::new(&sc.pts, &exact);
        let reported: [(&str, Cov6, Cov6); 3] = {
            let r6 = resect(&sc.cam, &c0, Estimator::SixDof, Start::ClosedForm, &opts).unwrap();
            let r4 = resect(&sc.cam, &c0, Estimator::FourDof(k_true), Start::ClosedForm, &opts).unwrap();
            let rs = resect(&sc.cam, &c0, Estimator::Soft(k_true), Start::ClosedForm, &opts).unwrap();
            [
                ("6dof", r6.covariance.frame_a, r6.covariance.frame_b),
                ("4dof", r4.covariance.frame_a, r4.covariance.frame_b),
                ("soft", rs.covariance.frame_a, rs.covariance.frame_b),
            ]
        };
        let mut rng = ChaCha8Rng::seed_from_u64(0x5747_0002);
        let npx = Normal::new(0.0, sc.sigma_px).unwrap();
        let ntilt = Normal::new(0.0, sc.sigma_tilt_rad).unwrap();
        let (b1, b2) = acv_core::math::tangent_basis(&n_true);
        // Sums of squared errors [mode][frame][dof].
        let mut ss = [[[0.0f64; 6]; 2]; 3];
        for _ in 0..TRIALS {
            let pixels: Vec<[f64; 2]> = exact
                .iter()
                .map(|p| [p[0] + npx.sample(&mut rng), p[1] + npx.sample(&mut rng)])
                .collect();
            let e = b1 * ntilt.sample(&mut rng) + b2 * ntilt.sample(&mut rng);
            let k = MirrorConstraint {
                normal_camera: exp_so3(&e) * n_true,
                ..k_true
            };
            let c = Correspondences::new(&sc.pts, &pixels);
            let sols = [
                resect(&sc.cam, &c, Estimator::SixDof, Start::ClosedForm, &opts)
                    .unwrap_or_else(|e| panic!("{} 6dof: {e}", sc.name))
                    .pose,
                resect(&sc.cam, &c, Estimator::FourDof(k), Start::ClosedForm, &opts)
                    .unwrap_or_else(|e| panic!("{} 4dof: {e}", sc.name))
                    .pose,
                resect(&sc.cam, &c, Estimator::Soft(k), Start::ClosedForm, &opts)
                    .unwrap_or_else(|e| panic!("{} soft: {e}", sc.name))
                    .pose,
            ];
            for (m, p) in sols.iter().enumerate() {
                let (ea, eb) = errors(p, &sc.pose);
                for d in 0..6 {
                    ss[m][0][d] += ea[d] * ea[d];
                    ss[m][1][d] += eb[d] * eb[d];
                }
            }
        }
        const DOF: [&str; 6] = ["tx", "ty", "tz", "rx", "ry", "rz"];
        for (m, (mode, ca, cb)) in reported.iter().enumerate() {
            for (f, cov) in [ca, cb].iter().enumerate() {
                for d in 0..6 {
                    let sample = ss[m][f][d] / TRIALS as f64;
                    let rep = cov[(d, d)];
                    let ratio = sample / rep;
                    let line = format!(
                        "{} {mode} frame {} {}: sample/reported variance = {ratio:.4}",
                        sc.name,
                        ["A", "B"][f],
                        DOF[d]
                    );
                    println!("{line}");
                    if (ratio - 1.0).abs() > TOL {
                        failures.push(line);
                    }
                }
            }
        }
    }
    assert!(failures.is_empty(), "covariance mismatches:\n{}", failures.join("\n"));
}
