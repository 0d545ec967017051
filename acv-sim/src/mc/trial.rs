//! One trial: the three estimators of acv-core on the same inputs, and their errors against the
//! truth in both reporting frames.
//!
//! The errors are the outputs `y` of the Monte Carlo study, in report units: frame A
//! `(t_est − t, log(R_est Rᵀ))` — the artefact origin in the camera frame and small rotations
//! about the camera axes — and frame B `(C_est − C, log(R_estᵀ R))` — the camera centre in the
//! artefact frame and small rotations of the camera about the artefact axes (the definitions of
//! `acv_core::conventions`). Translations in µm, rotations in arcsec, order
//! `tx, ty, tz, rx, ry, rz`.

use acv_core::fusion;
use acv_core::math::Vec3;
use acv_core::pose::Pose;
use acv_core::resection::{self, Correspondences, Mode, ResectError, ResectOptions, Resection};
use acv_core::uncertainty::pose_difference;

use super::config::Start;
use super::inputs::{Model, Perturbation};

/// Number of outputs per solver (frames A and B, six DOF each).
pub const OUTPUTS_PER_SOLVER: usize = 12;
/// Number of outputs of a trial (three solvers).
pub const OUTPUTS: usize = 3 * OUTPUTS_PER_SOLVER;

/// Report keys of the six DOF.
pub const DOF_KEYS: [&str; 6] = ["tx_um", "ty_um", "tz_um", "rx_arcsec", "ry_arcsec", "rz_arcsec"];

/// Flat output index of `(solver, frame, dof)`; frame 0 is A, 1 is B.
pub fn output_index(solver: usize, frame: usize, dof: usize) -> usize {
    solver * OUTPUTS_PER_SOLVER + frame * 6 + dof
}

/// What one trial gives.
#[derive(Clone, Copy, Debug)]
pub struct TrialOutput {
    /// Per solver: `None` when it converged, else its error.
    pub failure: [Option<ResectError>; 3],
    /// Outputs, see [`output_index`] (NaN for a failed solver).
    pub y: [f64; OUTPUTS],
}

impl TrialOutput {
    /// True when all three solvers converged.
    pub fn all_converged(&self) -> bool {
        self.failure.iter().all(|f| f.is_none())
    }
}

/// The errors of `est` against `truth` in frames A and B, report units: the core's
/// [`pose_difference`] laid out as one trial output row (frame A, then frame B).
pub fn pose_errors(est: &Pose, truth: &Pose) -> [f64; OUTPUTS_PER_SOLVER] {
    let d = pose_difference(est, truth);
    let mut e = [0.0; OUTPUTS_PER_SOLVER];
    e[..6].copy_from_slice(&d.frame_a);
    e[6..].copy_from_slice(&d.frame_b);
    e
}

/// Reusable buffers of one worker.
#[derive(Clone, Debug)]
pub struct Scratch {
    /// Measured pixels.
    pub pixels: Vec<[f64; 2]>,
    /// Believed points.
    pub points: Vec<[f64; 3]>,
    /// The draw.
    pub draw: Perturbation,
}

impl Scratch {
    /// Buffers for `model`.
    pub fn new(model: &Model) -> Self {
        let n = model.n_points();
        Scratch {
            pixels: vec![[0.0; 2]; n],
            points: vec![[0.0; 3]; n],
            draw: Perturbation::zero(n),
        }
    }
}

/// The autocollimation reading the constrained estimators get: the measured mirror normal in
/// the camera frame and the tilt standard uncertainty they are told.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AcInput {
    /// Measured unit mirror normal, camera frame.
    pub normal_camera: Vec3,
    /// `sigma_tilt_rad` of the mirror constraint.
    pub sigma_tilt_rad: f64,
}

/// Run the three estimators on the inputs of `p`. `measured_px` replaces the point-level pixels
/// (ideal + `p.pixel_px`) with detected ones (the image level); `sigma_px` overrides the pixel
/// weight (the detector's own estimate at the image level); `ac` replaces the point-level
/// autocollimation reading ([`Model::measured_normal`], `model.solver_sigma_tilt_rad`) with a
/// measured one (the image level). A point-level draw whose normal the channel cannot return
/// fails all three solvers (`DegenerateImage`: no autocollimation reading).
#[allow(clippy::too_many_arguments)]
pub fn solve(
    model: &Model,
    p: &Perturbation,
    start: Start,
    measured_px: Option<&[[f64; 2]]>,
    sigma_px: Option<f64>,
    ac: Option<AcInput>,
    pixels: &mut Vec<[f64; 2]>,
    points: &mut Vec<[f64; 3]>,
) -> TrialOutput {
    pixels.clear();
    match measured_px {
        Some(m) => pixels.extend_from_slice(m),
        None => pixels.extend(
            model
                .ideal_px
                .iter()
                .zip(&p.pixel_px)
                .map(|(q, e)| [q[0] + e[0], q[1] + e[1]]),
        ),
    }
    // The believed points: calibration errors, then the board's scale about its origin (a
    // factor of exactly 1 without a scale error, so the bits are those of before).
    let f = 1.0 + p.scale_rel;
    points.clear();
    points.extend(
        model
            .points_mm
            .iter()
            .zip(&p.point_mm)
            .map(|(q, e)| [(q[0] + e[0]) * f, (q[1] + e[1]) * f, (q[2] + e[2]) * f]),
    );
    let mut out = TrialOutput {
        failure: [None; 3],
        y: [f64::NAN; OUTPUTS],
    };
    let ac = match ac {
        Some(a) => a,
        None => match point_ac(model, p) {
            Some(a) => a,
            None => {
                out.failure = [Some(ResectError::DegenerateImage); 3];
                return out;
            }
        },
    };
    let results = run_solvers(model, p, start, sigma_px, &ac, pixels, points);
    for (s, r) in results.iter().enumerate() {
        match r {
            Ok(r) => {
                let e = pose_errors(&r.pose, &model.pose);
                out.y[s * OUTPUTS_PER_SOLVER..(s + 1) * OUTPUTS_PER_SOLVER].copy_from_slice(&e);
            }
            Err(e) => out.failure[s] = Some(*e),
        }
    }
    out
}

/// The point-level autocollimation reading of `p` (`None` when the channel returns no spot).
pub fn point_ac(model: &Model, p: &Perturbation) -> Option<AcInput> {
    model.measured_normal(p).ok().map(|n| AcInput {
        normal_camera: n,
        sigma_tilt_rad: model.solver_sigma_tilt_rad,
    })
}

/// The three estimators on the believed camera, points and mirror normal of `p`, the
/// autocollimation reading `ac`, and the given pixels and believed points (already filled in).
pub fn run_solvers(
    model: &Model,
    p: &Perturbation,
    start: Start,
    sigma_px: Option<f64>,
    ac: &AcInput,
    pixels: &[[f64; 2]],
    points: &[[f64; 3]],
) -> [Result<Resection, ResectError>; 3] {
    let cam = model.believed_camera(p);
    let c = Correspondences::new(points, pixels);
    let opts = ResectOptions::with_sigma(sigma_px.unwrap_or(model.solver_sigma_px));
    let k = fusion::constraint(model.believed_mirror(p), ac.normal_camera, ac.sigma_tilt_rad);
    let start = match start {
        Start::Nominal => resection::Start::From(model.pose),
        Start::Scratch => resection::Start::ClosedForm,
    };
    Mode::ALL.map(|m| resection::resect(&cam, &c, m.estimator(k), start, &opts))
}

/// The point-level trial `trial`: draw the inputs of the `active` groups and solve.
pub fn point_trial(
    model: &Model,
    seed: u64,
    trial: u64,
    active: &[super::inputs::Group],
    start: Start,
    s: &mut Scratch,
) -> TrialOutput {
    s.draw.resample(model, seed, trial, active);
    solve(model, &s.draw, start, None, None, None, &mut s.pixels, &mut s.points)
}
