//! The uncertainty budget of a measurement: what each calibration uncertainty of
//! `system.toml` (`[camera.uncertainty]`, `[autocollimator.uncertainty]`,
//! `[artefact.uncertainty]`) adds to the pose, beside the statistical part (corner noise and tilt
//! statistics) that the resection's own covariance gives.
//!
//! **Method: GUM first order (JCGM 100, 5.1.2) with the sensitivities by central finite
//! differences re-running the real estimator.** Every calibration uncertainty is written as
//! independent unit sources `ξ_s` (one per parameter when uncorrelated; the principal axes of the
//! camera's 9×9 covariance when it has correlations, `Σ = L Lᵀ`). For each source the
//! calibration is moved by `±1σ` along it and the *same* estimator (`acv_core::resection::resect`
//! with the measurement's mode, corners, per-corner weights, tilts and sigmas, started from the
//! measured pose) is solved again on the **same** observations; `g_s = (pose₊ − pose₋) / 2`,
//! in both reporting frames. A component's covariance is `Σ_s g_s g_sᵀ` over its sources.
//!
//! Why finite differences and not the implicit-function theorem on the normal equations: the
//! sensitivity then comes from the estimator that made the measurement, with all its
//! constructions (the 4-DOF rotation built from the two normals, the soft prior, the channel's
//! spot → normal map, the distortion model), so it cannot drift from it when an estimator
//! changes; analytic `∂r/∂(calibration)` for nine intrinsics, four channel parameters, the
//! normal and every point would be new code in the core for each of the three estimators. The
//! cost is two refinements per source (about 180 for a 9×6 board with every component), each a
//! few Levenberg–Marquardt iterations from the measured pose: within the timing noise of the
//! demo's detection (docs/measure.md). Central
//! differences with a `1σ` step make the error of `g` third order in `σ`; the seeded Monte Carlo
//! test (`tests/measure_lib.rs`) checks it against brute force per component.
//!
//! What is held fixed: the detected corners and spot, the screening's weights (a calibration
//! error is not allowed to re-decide which corners are outliers), and the tilt sigma given to
//! the fit. The channel's parameters enter through the change of the tilts they read from the
//! same spot, added to the measured tilts (so an interpolated reading of `acv run` is treated
//! alike).
//!
//! The consistency verdict ([`crate::report::Verdict`]) tests the statistical part only: the
//! fit's χ² and the tilt agreement are decided by the noise of this one measurement, which a
//! calibration error common to every measurement does not randomise (it biases them all alike).
//! The Birge-ratio scaling of a kept inconsistent result scales the statistical part only.

use acv_core::autocollimation::{Autocollimator, normal_from_tilts};
use acv_core::camera::Intrinsics;
use acv_core::conventions::{ARCSEC_PER_RAD, UM_PER_MM};
use acv_core::fusion;
use acv_core::math::{Mat3, Vec3, tangent_basis};
use acv_core::nalgebra::{Matrix2, Vector2};
use acv_core::pose::Pose;
use acv_core::resection::{Correspondences, Mode, ResectOptions, Start, resect};
use acv_core::rotation::{exp_so3, log_so3};
use acv_core::uncertainty::{Cov6, PoseCovariance, pose_difference};

use crate::config::SystemConfig;

/// A part of the budget. [`Component::Statistical`] is the resection's own covariance; the
/// others are the calibration uncertainties of `system.toml`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Component {
    /// Corner noise and tilt statistics (the resection's covariance, Birge-scaled when a kept
    /// result is inconsistent).
    Statistical,
    /// `[camera.uncertainty]`: the nine intrinsics.
    CameraIntrinsics,
    /// `[autocollimator.uncertainty]`: focal length, zero, roll, coupling of the channel.
    AutocollimatorCalibration,
    /// `artefact.uncertainty.mirror_normal_sigma_arcsec`.
    MirrorNormal,
    /// `artefact.uncertainty.points_sigma_um`.
    ArtefactPoints,
    /// `artefact.uncertainty.square_scale_rel_sigma`.
    SquareScale,
    /// `autocollimator.uncertainty.boresight_sigma_arcsec`: the boresight (channel → camera)
    /// rotation vector, per component.
    Boresight,
}

impl Component {
    /// Every component in report order.
    pub const ALL: [Component; 7] = [
        Component::Statistical,
        Component::CameraIntrinsics,
        Component::AutocollimatorCalibration,
        Component::MirrorNormal,
        Component::ArtefactPoints,
        Component::SquareScale,
        Component::Boresight,
    ];

    /// The key in `"budget"` and the prefix of the source names.
    pub const fn key(self) -> &'static str {
        match self {
            Component::Statistical => "statistical",
            Component::CameraIntrinsics => "camera_intrinsics",
            Component::AutocollimatorCalibration => "autocollimator_calibration",
            Component::MirrorNormal => "mirror_normal",
            Component::ArtefactPoints => "artefact_points",
            Component::SquareScale => "square_scale",
            Component::Boresight => "boresight",
        }
    }

    /// What the text report's budget table calls it.
    pub const fn label(self) -> &'static str {
        match self {
            Component::Statistical => "statistical",
            Component::CameraIntrinsics => "camera intrinsics",
            Component::AutocollimatorCalibration => "autocollimator",
            Component::MirrorNormal => "mirror normal",
            Component::ArtefactPoints => "artefact points",
            Component::SquareScale => "square scale",
            Component::Boresight => "boresight",
        }
    }

    /// What `u_covers` / `u_excludes` say of it (the statistical part is two entries).
    pub const fn covers(self) -> &'static [&'static str] {
        match self {
            Component::Statistical => &STATISTICAL,
            Component::CameraIntrinsics => &["camera intrinsics"],
            Component::AutocollimatorCalibration => &["autocollimator calibration"],
            Component::MirrorNormal => &["mirror normal"],
            Component::ArtefactPoints => &["artefact points"],
            Component::SquareScale => &["square scale"],
            Component::Boresight => &["boresight"],
        }
    }

    /// The `system.toml` key that gives it (the text report names it for a missing component).
    pub const fn config_key(self) -> &'static str {
        match self {
            Component::Statistical => "noise.sigma_px, autocollimator.sigma_arcsec",
            Component::CameraIntrinsics => "[camera.uncertainty]",
            Component::AutocollimatorCalibration => {
                "[autocollimator.uncertainty] focal_px, zero_px, roll_arcsec, coupling"
            }
            Component::MirrorNormal => "artefact.uncertainty.mirror_normal_sigma_arcsec",
            Component::ArtefactPoints => "artefact.uncertainty.points_sigma_um",
            Component::SquareScale => "artefact.uncertainty.square_scale_rel_sigma",
            Component::Boresight => "autocollimator.uncertainty.boresight_sigma_arcsec",
        }
    }
}

/// What the statistical part covers: the corner noise through the fit and the tilt statistics.
pub const STATISTICAL: [&str; 2] = [
    "corner noise (sigma_px)",
    "tilt statistics (autocollimator.sigma_arcsec, spot)",
];

/// Why the budget could not be computed (a re-solve with a calibration moved by 1σ failed:
/// then the first-order budget is meaningless and no U is reported).
#[derive(Debug, thiserror::Error)]
#[error("Budget: {source_name}: {message}")]
pub struct BudgetError {
    /// The source whose re-solve failed.
    pub source_name: String,
    /// What failed.
    pub message: String,
}

/// The calibration as the estimator uses it: what a source moves.
#[derive(Clone, Debug, PartialEq)]
pub struct Calibration {
    /// The camera.
    pub intrinsics: Intrinsics,
    /// The autocollimation channel.
    pub autocollimator: Autocollimator,
    /// Unit mirror normal, artefact frame.
    pub mirror_normal_artefact: Vec3,
    /// Artefact points, mm, detector order.
    pub points_mm: Vec<[f64; 3]>,
}

impl Calibration {
    /// The nominal calibration of a configuration.
    pub fn of(cfg: &SystemConfig) -> Calibration {
        Calibration {
            intrinsics: cfg.camera.intrinsics,
            autocollimator: cfg.autocollimator,
            mirror_normal_artefact: cfg.mirror_normal_artefact,
            points_mm: cfg.points_mm.clone(),
        }
    }
}

/// What the estimator saw, held fixed while the calibration moves.
#[derive(Clone, Debug, PartialEq)]
pub struct Observation {
    /// The estimator.
    pub mode: Mode,
    /// Corner pixels, px, detector order.
    pub pixels: Vec<[f64; 2]>,
    /// The screening's relative weights (0: not in the fit).
    pub weights: Vec<f64>,
    /// Corner noise, px.
    pub sigma_px: f64,
    /// The spot centre of the (latest) autocollimation frame, px.
    pub spot_px: Vector2<f64>,
    /// The spot centre's covariance, px².
    pub spot_cov_px2: Matrix2<f64>,
    /// The tilts the measurement used (interpolated in continuous mode), rad.
    pub tilts_rad: [f64; 2],
    /// The tilt sigma given to the fit, rad.
    pub sigma_tilt_used_rad: f64,
    /// The measured pose (the start of every re-solve).
    pub pose: Pose,
}

/// The re-solve: the measurement's estimator on `obs` with calibration `cal`, the channel
/// change read from `obs`'s spot relative to `nominal_ac`.
pub fn solve(obs: &Observation, cal: &Calibration, nominal_ac: &Autocollimator) -> Result<Pose, String> {
    let nom = nominal_ac
        .reading(&obs.spot_px, &obs.spot_cov_px2)
        .map_err(|e| format!("{e:?}"))?;
    let now = cal
        .autocollimator
        .reading(&obs.spot_px, &obs.spot_cov_px2)
        .map_err(|e| format!("{e:?}"))?;
    let theta = obs.tilts_rad[0] + (now.theta_rad - nom.theta_rad);
    let psi = obs.tilts_rad[1] + (now.psi_rad - nom.psi_rad);
    let normal_camera = cal.autocollimator.boresight * normal_from_tilts(theta, psi);
    let k = fusion::constraint(cal.mirror_normal_artefact, normal_camera, obs.sigma_tilt_used_rad);
    let c = Correspondences::new(&cal.points_mm, &obs.pixels).with_weights(&obs.weights);
    let opts = ResectOptions::with_sigma(obs.sigma_px);
    let r = resect(&cal.intrinsics, &c, obs.mode.estimator(k), Start::From(obs.pose), &opts)
        .map_err(|e| format!("{e:?}"))?;
    Ok(r.pose)
}

/// One move of the calibration by `+1σ` along an independent source.
#[derive(Clone, Debug, PartialEq)]
enum Step {
    /// Add to `(fx, fy, cx, cy, k1, k2, p1, p2, k3)`.
    Intrinsics([f64; 9]),
    /// Add to the channel's focal length, px.
    AcFocal(f64),
    /// Add to the channel's zero, px.
    AcZero([f64; 2]),
    /// Turn the channel about its optical axis (boresight · Rz), rad.
    AcRoll(f64),
    /// Add to the coupling's off-diagonal element `(0, 1)` or `(1, 0)`.
    AcCoupling(usize, f64),
    /// Turn the mirror normal by this rotation vector, rad.
    Normal(Vec3),
    /// Add to point `k`'s coordinate `axis`, mm.
    Point(usize, usize, f64),
    /// Scale every point by `1 + s`.
    Scale(f64),
    /// Add to the boresight's rotation vector, rad: `B = exp(β + δ)`.
    Boresight(Vec3),
    /// Add to the channel's `focal_px, zero_x_px, zero_y_px, coupling_00, coupling_01,
    /// coupling_10` (`[autocollimator.uncertainty] covariance`'s order); `coupling_11` follows
    /// so that the coupling's determinant stays what it was.
    AcChannel([f64; 6]),
}

impl Step {
    fn apply(&self, cal: &Calibration, sign: f64) -> Calibration {
        let mut c = cal.clone();
        match self {
            Step::Intrinsics(d) => {
                let k = &mut c.intrinsics;
                for (v, dv) in [
                    &mut k.fx, &mut k.fy, &mut k.cx, &mut k.cy, &mut k.k1, &mut k.k2, &mut k.p1, &mut k.p2, &mut k.k3,
                ]
                .into_iter()
                .zip(d)
                {
                    *v += sign * dv;
                }
            }
            Step::AcFocal(d) => c.autocollimator.focal_px += sign * d,
            Step::AcZero(d) => {
                c.autocollimator.zero_px.x += sign * d[0];
                c.autocollimator.zero_px.y += sign * d[1];
            }
            Step::AcRoll(a) => {
                let rz: Mat3 = exp_so3(&Vec3::new(0.0, 0.0, sign * a));
                c.autocollimator.boresight *= rz;
            }
            Step::AcCoupling(which, d) => {
                let (i, j) = if *which == 0 { (0, 1) } else { (1, 0) };
                c.autocollimator.coupling[(i, j)] += sign * d;
            }
            Step::Normal(w) => {
                c.mirror_normal_artefact = exp_so3(&(w * sign)) * c.mirror_normal_artefact;
            }
            Step::Point(k, axis, d) => c.points_mm[*k][*axis] += sign * d,
            Step::Scale(s) => {
                for p in &mut c.points_mm {
                    for v in p.iter_mut() {
                        *v *= 1.0 + sign * s;
                    }
                }
            }
            Step::Boresight(d) => {
                let beta = log_so3(&c.autocollimator.boresight);
                c.autocollimator.boresight = exp_so3(&(beta + d * sign));
            }
            Step::AcChannel(d) => {
                let a = &mut c.autocollimator;
                let det = a.coupling.determinant();
                a.focal_px += sign * d[0];
                a.zero_px.x += sign * d[1];
                a.zero_px.y += sign * d[2];
                a.coupling[(0, 0)] += sign * d[3];
                a.coupling[(0, 1)] += sign * d[4];
                a.coupling[(1, 0)] += sign * d[5];
                a.coupling[(1, 1)] = (det + a.coupling[(0, 1)] * a.coupling[(1, 0)]) / a.coupling[(0, 0)];
            }
        }
        c
    }
}

/// One independent unit source of a component.
#[derive(Clone, Debug, PartialEq)]
struct Source {
    component: Component,
    name: String,
    step: Step,
    /// False when the source cannot move the pose (a point out of the fit): `g = 0` without a
    /// re-solve.
    active: bool,
}

const INTRINSIC_NAMES: [&str; 9] = ["fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"];

/// The camera's sources: one per parameter when the covariance is diagonal, else the principal
/// axes of its correlation matrix scaled back (`Σ = L Lᵀ`, `L = D V √Λ`), which is exact for a
/// singular (e.g. fully correlated fx, fy) covariance too.
fn camera_sources(cov: &[[f64; 9]; 9], out: &mut Vec<Source>) {
    let sd: [f64; 9] = std::array::from_fn(|i| cov[i][i].max(0.0).sqrt());
    let diagonal = (0..9).all(|i| (0..9).all(|j| i == j || cov[i][j] == 0.0));
    let push = |out: &mut Vec<Source>, name: String, d: [f64; 9]| {
        out.push(Source {
            component: Component::CameraIntrinsics,
            name,
            step: Step::Intrinsics(d),
            active: true,
        })
    };
    if diagonal {
        for (i, s) in sd.iter().enumerate() {
            if *s > 0.0 {
                let mut d = [0.0; 9];
                d[i] = *s;
                push(out, format!("camera_intrinsics/{}", INTRINSIC_NAMES[i]), d);
            }
        }
        return;
    }
    // The correlation matrix (a fixed parameter, sd 0, is a zero row and column: its
    // eigenvalue is 0 and its entries of every other axis vanish with its sd).
    let r = nalgebra::SMatrix::<f64, 9, 9>::from_fn(|a, b| {
        if sd[a] > 0.0 && sd[b] > 0.0 {
            cov[a][b] / (sd[a] * sd[b])
        } else {
            0.0
        }
    });
    let e = nalgebra::SymmetricEigen::new(r);
    let max = e.eigenvalues.iter().fold(0.0f64, |m, &x| m.max(x));
    let mut order: Vec<usize> = (0..9).collect();
    order.sort_by(|&a, &b| e.eigenvalues[b].total_cmp(&e.eigenvalues[a]));
    for (mode, &k) in order.iter().enumerate() {
        let l = e.eigenvalues[k];
        if !(l > 1e-12 * max) {
            continue;
        }
        let d: [f64; 9] = std::array::from_fn(|i| sd[i] * e.eigenvectors[(i, k)] * l.sqrt());
        push(out, format!("camera_intrinsics/axis{mode}"), d);
    }
}

/// Independent unit steps whose outer products sum to the covariance `cov` (the eigenvectors of
/// its correlation matrix scaled back by the standard uncertainties), named `axis{k}` in the
/// order of decreasing eigenvalue; a parameter of standard uncertainty 0 takes no part.
fn covariance_axes(cov: &[[f64; 6]; 6]) -> Vec<(String, [f64; 6])> {
    let sd: [f64; 6] = std::array::from_fn(|i| cov[i][i].max(0.0).sqrt());
    let r = nalgebra::SMatrix::<f64, 6, 6>::from_fn(|a, b| {
        if sd[a] > 0.0 && sd[b] > 0.0 {
            cov[a][b] / (sd[a] * sd[b])
        } else {
            0.0
        }
    });
    let e = nalgebra::SymmetricEigen::new(r);
    let max = e.eigenvalues.iter().fold(0.0f64, |m, &x| m.max(x));
    let mut order: Vec<usize> = (0..6).collect();
    order.sort_by(|&a, &b| e.eigenvalues[b].total_cmp(&e.eigenvalues[a]));
    let mut out = Vec::new();
    for (mode, &k) in order.iter().enumerate() {
        let l = e.eigenvalues[k];
        if !(l > 1e-12 * max) {
            continue;
        }
        out.push((
            format!("axis{mode}"),
            std::array::from_fn(|i| sd[i] * e.eigenvectors[(i, k)] * l.sqrt()),
        ));
    }
    out
}

/// The independent sources of every configured calibration uncertainty, with which components
/// are configured.
fn sources(cfg: &SystemConfig, obs: &Observation) -> (Vec<Source>, Vec<Component>) {
    let mut out = Vec::new();
    let mut configured = vec![Component::Statistical];
    if let Some(cov) = &cfg.camera_covariance {
        configured.push(Component::CameraIntrinsics);
        camera_sources(cov, &mut out);
    }
    if let Some(u) = cfg.autocollimator_uncertainty.as_ref().filter(|u| u.propagates()) {
        configured.push(Component::AutocollimatorCalibration);
        let c = Component::AutocollimatorCalibration;
        let mut add = |name: &str, step: Step| {
            out.push(Source {
                component: c,
                name: format!("{}/{name}", c.key()),
                step,
                active: true,
            })
        };
        // The full covariance (validated with the configuration) wins over the independent
        // standard uncertainties, which are then its summaries.
        if let Ok(Some(cov)) = u.channel_covariance() {
            for (name, d) in covariance_axes(&cov) {
                add(&name, Step::AcChannel(d));
            }
        } else {
            if let Some(s) = u.focal_px.filter(|s| *s > 0.0) {
                add("focal_px", Step::AcFocal(s));
            }
            let z = u.zero_px.unwrap_or([0.0; 2]);
            if z[0] > 0.0 {
                add("zero_x_px", Step::AcZero([z[0], 0.0]));
            }
            if z[1] > 0.0 {
                add("zero_y_px", Step::AcZero([0.0, z[1]]));
            }
            if let Some(s) = u.roll_arcsec.filter(|s| *s > 0.0) {
                add("roll", Step::AcRoll(s / ARCSEC_PER_RAD));
            }
            if let Some(s) = u.coupling.filter(|s| *s > 0.0) {
                add("coupling_01", Step::AcCoupling(0, s));
                add("coupling_10", Step::AcCoupling(1, s));
            }
        }
    }
    if let Some(a) = &cfg.artefact_uncertainty {
        if let Some(s) = a.mirror_normal_sigma_arcsec {
            configured.push(Component::MirrorNormal);
            if s > 0.0 {
                let (b1, b2) = tangent_basis(&cfg.mirror_normal_artefact);
                let s = s / ARCSEC_PER_RAD;
                for (name, b) in [("tilt1", b1), ("tilt2", b2)] {
                    out.push(Source {
                        component: Component::MirrorNormal,
                        name: format!("mirror_normal/{name}"),
                        step: Step::Normal(b * s),
                        active: true,
                    });
                }
            }
        }
        if let Some(s) = a.points_sigma_um {
            configured.push(Component::ArtefactPoints);
            if s > 0.0 {
                for k in 0..cfg.points_mm.len() {
                    for (axis, an) in ["x", "y", "z"].iter().enumerate() {
                        out.push(Source {
                            component: Component::ArtefactPoints,
                            name: format!("artefact_points/{k}/{an}"),
                            step: Step::Point(k, axis, s / UM_PER_MM),
                            active: obs.weights.get(k).is_some_and(|w| *w > 0.0),
                        });
                    }
                }
            }
        }
        if let Some(s) = a.square_scale_rel_sigma {
            configured.push(Component::SquareScale);
            if s > 0.0 {
                out.push(Source {
                    component: Component::SquareScale,
                    name: "square_scale/scale".into(),
                    step: Step::Scale(s),
                    active: true,
                });
            }
        }
    }
    if let Some(b) = cfg
        .autocollimator_uncertainty
        .as_ref()
        .and_then(|u| u.boresight_sigma_arcsec)
    {
        configured.push(Component::Boresight);
        for (axis, (name, s)) in ["x", "y", "z"].iter().zip(b).enumerate() {
            if s > 0.0 {
                let mut d = Vec3::zeros();
                d[axis] = s / ARCSEC_PER_RAD;
                out.push(Source {
                    component: Component::Boresight,
                    name: format!("boresight/{name}"),
                    step: Step::Boresight(d),
                    active: true,
                });
            }
        }
    }
    (out, configured)
}

/// The budget of one measurement.
#[derive(Clone, Debug, PartialEq)]
pub struct Budget {
    /// Each configured component's covariance (the statistical one first), in both frames.
    pub components: Vec<(Component, PoseCovariance)>,
    /// The components the configuration has no uncertainty for (their contribution is not in
    /// [`Budget::total`]).
    pub missing: Vec<Component>,
    /// The sum of the components: what `std_*` and `u_k2_*` report.
    pub total: PoseCovariance,
    /// The names of the independent unit sources of the calibration components.
    pub source_names: Vec<String>,
    /// Per source, the pose change for `+1σ` of it in frame A, report units (µm, arcsec): the
    /// calibration Jacobian times the square root of its covariance, so that two measurements
    /// with the same calibration share the covariance `G_k G_lᵀ`.
    pub sensitivity_a: Vec<[f64; 6]>,
    /// The same in frame B.
    pub sensitivity_b: Vec<[f64; 6]>,
}

impl Budget {
    /// What the total covers, in report order.
    pub fn covers(&self) -> Vec<&'static str> {
        self.components
            .iter()
            .flat_map(|(c, _)| c.covers().iter().copied())
            .collect()
    }

    /// What the total leaves out: the calibration components without an uncertainty key.
    pub fn excludes(&self) -> Vec<&'static str> {
        self.missing.iter().flat_map(|c| c.covers().iter().copied()).collect()
    }

    /// The covariance of a component (`None` when not configured).
    pub fn component(&self, c: Component) -> Option<&PoseCovariance> {
        self.components.iter().find(|(k, _)| *k == c).map(|(_, v)| v)
    }
}

fn si(v: &[f64; 6]) -> [f64; 6] {
    std::array::from_fn(|k| if k < 3 { v[k] / UM_PER_MM } else { v[k] / ARCSEC_PER_RAD })
}

fn outer_sum(gs: &[[f64; 6]]) -> Cov6 {
    let mut c = Cov6::zeros();
    for g in gs {
        let g = si(g);
        for i in 0..6 {
            for j in 0..6 {
                c[(i, j)] += g[i] * g[j];
            }
        }
    }
    c
}

/// The budget: `statistical` (the resection's covariance as reported) and every configured
/// calibration component of `cfg` propagated through the estimator on `obs`.
pub fn budget(cfg: &SystemConfig, obs: &Observation, statistical: PoseCovariance) -> Result<Budget, BudgetError> {
    let nominal = Calibration::of(cfg);
    let (srcs, configured) = sources(cfg, obs);
    let fail = |name: &str, message: String| BudgetError {
        source_name: name.to_string(),
        message,
    };
    let reference = if srcs.iter().any(|s| s.active) {
        solve(obs, &nominal, &cfg.autocollimator).map_err(|m| fail("nominal", m))?
    } else {
        obs.pose
    };
    let mut ga = Vec::with_capacity(srcs.len());
    let mut gb = Vec::with_capacity(srcs.len());
    for s in &srcs {
        if !s.active {
            ga.push([0.0; 6]);
            gb.push([0.0; 6]);
            continue;
        }
        let plus = solve(obs, &s.step.apply(&nominal, 1.0), &cfg.autocollimator).map_err(|m| fail(&s.name, m))?;
        let minus = solve(obs, &s.step.apply(&nominal, -1.0), &cfg.autocollimator).map_err(|m| fail(&s.name, m))?;
        let dp = pose_difference(&plus, &reference);
        let dm = pose_difference(&minus, &reference);
        let a: [f64; 6] = std::array::from_fn(|k| 0.5 * (dp.frame_a[k] - dm.frame_a[k]));
        let b: [f64; 6] = std::array::from_fn(|k| 0.5 * (dp.frame_b[k] - dm.frame_b[k]));
        if !a.iter().chain(&b).all(|x| x.is_finite()) {
            return Err(fail(&s.name, "non-finite sensitivity".into()));
        }
        ga.push(a);
        gb.push(b);
    }
    let mut components = vec![(Component::Statistical, statistical)];
    let mut total_a = statistical.frame_a;
    let mut total_b = statistical.frame_b;
    for &c in configured.iter().filter(|c| **c != Component::Statistical) {
        let pick = |g: &[[f64; 6]]| -> Vec<[f64; 6]> {
            srcs.iter()
                .zip(g)
                .filter(|(s, _)| s.component == c)
                .map(|(_, v)| *v)
                .collect()
        };
        let ca = outer_sum(&pick(&ga));
        let cb = outer_sum(&pick(&gb));
        total_a += ca;
        total_b += cb;
        components.push((
            c,
            PoseCovariance {
                frame_a: ca,
                frame_b: cb,
            },
        ));
    }
    let missing = Component::ALL.into_iter().filter(|c| !configured.contains(c)).collect();
    Ok(Budget {
        components,
        missing,
        total: PoseCovariance {
            frame_a: total_a,
            frame_b: total_b,
        },
        source_names: srcs.iter().map(|s| s.name.clone()).collect(),
        sensitivity_a: ga,
        sensitivity_b: gb,
    })
}
