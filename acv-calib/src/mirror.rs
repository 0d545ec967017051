//! The mirror normal in the artefact frame and the boresight between the autocollimation channel
//! and the camera, estimated in situ from views where both the spot and the board are measured,
//! or the mirror normal alone from a CMM's points on the mirror and on the board.
//!
//! The 4-DOF method is only as good as these two: at 5 m one arc-second of error in the normal
//! is 24 µm of camera-centre position. The fusion predicts the normal the channel reads as
//! `n_channel = Bᵀ R m` ([`acv_core::autocollimation::Autocollimator::boresight`] `B` maps the
//! channel frame into the camera frame, `R` is the artefact's attitude and `m` its normal; the
//! issue's `n_camera_k = B R_k m` with `B` the inverse rotation). With `K` views, each a 6-DOF
//! resection from the image alone (`R_k` and the covariance of its small left rotations about
//! the camera axes) and the channel's tilts `(θ_k, ψ_k)` with their covariance, the model is
//!
//! ```text
//! (θ_k, ψ_k) = tilts(Bᵀ R_k m) + errors,
//! ```
//!
//! five unknowns: `m` on the sphere by its own tilts in the artefact frame (2), `B` by its
//! rotation vector (3). Both `R_k` and the tilts are measured, so each view's residual is
//! weighted by its **effective covariance** `W_k = Σ_tilt + G Σ_R Gᵀ` with
//! `G = ∂tilts/∂δ = −J_tilt Bᵀ [R_k m]×` (errors in variables to first order: each `R_k` enters
//! only its own residual, so profiling it out leaves this weight). Gauss–Newton with step halving
//! minimises `Σ r_kᵀ W_k⁻¹ r_k` (the weights refreshed each iteration); the covariance of the
//! estimate is the inverse of the normal matrix, and `χ²` against `2K − p` degrees of freedom
//! says whether the input covariances explain the residuals.
//!
//! **What a set of views cannot determine.** If every view has the same attitude the data fix
//! only `Bᵀ R m` (2 of the 5 numbers). If the attitudes differ only by rotations about one axis
//! `a` of the camera frame, a rotation of `B` about `a` traded against a rotation of `m` is
//! invisible. Within the channel's range (a fraction of a degree of tilt) the normal and the
//! boresight's two tilts are separated only by **rolling the artefact about the line of sight**
//! (the reversal of the normal's in-plane component), and the boresight's roll about the channel
//! axis only by the tilts' spread. Before and after the fit the normal matrix is
//! eigen-decomposed: any direction of the parameters whose standard uncertainty exceeds
//! `max_std_rad` is refused ([`MirrorError::Undetermined`], naming the combination of
//! parameters), never reported with a meaningless covariance. A known boresight
//! (`fix_boresight`) leaves the normal alone, which one attitude determines.
//!
//! **CMM.** [`mirror_from_cmm`]: a plane through points probed on the mirror, the artefact frame
//! from probed board corners (the rigid fit of their nominal artefact coordinates, Kabsch), and
//! `m = Qᵀ n_cmm`; the uncertainty propagated from the points' standard uncertainties by a
//! numerical Jacobian through both fits.

use acv_core::autocollimation::{normal_from_tilts, tilts_from_normal};
use acv_core::consistency::chi2_sf;
use acv_core::math::{Mat3, Vec3};
use acv_core::rotation::{exp_so3, log_so3};
use nalgebra::{Matrix2, Matrix2x3, SMatrix, Vector2};

/// Number of parameters: the normal's two tilts, the boresight's rotation vector.
pub const N_MIRROR: usize = 5;

/// Names of the parameters, in the order of [`MirrorCalibration::covariance`].
pub const PARAMETER_NAMES: [&str; N_MIRROR] = [
    "normal_theta",
    "normal_psi",
    "boresight_x",
    "boresight_y",
    "boresight_z",
];

/// Default largest standard uncertainty of any parameter direction, rad (0.57°): beyond it
/// the linearised estimate and its covariance mean nothing, and the direction is reported as
/// undetermined.
pub const MAX_STD_RAD: f64 = 0.01;

/// One view: the artefact's attitude from the image alone and the channel's tilts.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MirrorView {
    /// Rotation artefact → camera (`X_c = R X_a + t`), from a 6-DOF resection (the tilts not
    /// used: a 4-DOF attitude already assumes the normal).
    pub r: Mat3,
    /// Covariance of the small left rotations `R' = exp([δ]×) R` about the camera axes, rad².
    pub rotation_cov_rad2: Mat3,
    /// The channel's exact tilts `(θ, ψ)` in its own frame (conventions), rad.
    pub tilts_rad: [f64; 2],
    /// Their covariance, rad².
    pub tilt_cov_rad2: Matrix2<f64>,
}

/// What is estimated and the start.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MirrorOptions {
    /// The boresight to start from (and to keep, for the fixed components), channel → camera.
    pub boresight_start: Mat3,
    /// Keep the boresight at `boresight_start`: estimate the normal only.
    pub fix_boresight: bool,
    /// Keep the boresight's rotation-vector z component (its roll about the channel axis) at
    /// the start's: the tilts' spread determines it only weakly, and the autocollimator's own
    /// characterisation already contains the channel's roll.
    pub fix_boresight_roll: bool,
    /// Largest standard uncertainty of a parameter direction before it is refused, rad.
    pub max_std_rad: f64,
}

impl Default for MirrorOptions {
    fn default() -> Self {
        MirrorOptions {
            boresight_start: Mat3::identity(),
            fix_boresight: false,
            fix_boresight_roll: false,
            max_std_rad: MAX_STD_RAD,
        }
    }
}

impl MirrorOptions {
    /// Which of the five parameters are estimated.
    pub fn free(&self) -> [bool; N_MIRROR] {
        [
            true,
            true,
            !self.fix_boresight,
            !self.fix_boresight,
            !(self.fix_boresight || self.fix_boresight_roll),
        ]
    }
}

/// A combination of the parameters the views do not determine.
#[derive(Clone, Debug, PartialEq)]
pub struct UndeterminedDirection {
    /// Standard uncertainty along it, rad (infinite when the normal matrix is singular there).
    pub std_rad: f64,
    /// The unit direction: `(parameter name, weight)` for the weights above 0.1 in magnitude.
    pub combination: Vec<(&'static str, f64)>,
}

impl core::fmt::Display for UndeterminedDirection {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        for (k, (name, w)) in self.combination.iter().enumerate() {
            if k > 0 {
                f.write_str(if *w < 0.0 { " - " } else { " + " })?;
                write!(f, "{:.2} {name}", w.abs())?;
            } else {
                write!(f, "{w:.2} {name}")?;
            }
        }
        if self.std_rad.is_finite() {
            write!(f, " (std {:.3e} rad)", self.std_rad)
        } else {
            f.write_str(" (singular)")
        }
    }
}

/// Why the normal and boresight could not be estimated.
#[derive(Clone, Debug, PartialEq)]
pub enum MirrorError {
    /// Fewer views than the free parameters need (`2K` tilts must exceed them).
    TooFewViews {
        /// Views given.
        usable: usize,
        /// Views needed.
        needed: usize,
    },
    /// A view (or a CMM point set) is unusable.
    BadView {
        /// Index of the view (for a CMM input: 0 the mirror points, 1 the board points).
        view: usize,
        /// What is wrong with it.
        reason: &'static str,
    },
    /// The views cannot determine these combinations of the parameters.
    Undetermined {
        /// The undetermined directions.
        directions: Vec<UndeterminedDirection>,
        /// The limit they exceed, rad.
        max_std_rad: f64,
    },
    /// Gauss–Newton did not converge.
    NotConverged {
        /// Iterations run.
        iterations: usize,
    },
}

impl core::fmt::Display for MirrorError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            MirrorError::TooFewViews { usable, needed } => {
                write!(f, "too few views: {usable}, at least {needed} needed")
            }
            MirrorError::BadView { view, reason } => write!(f, "view {view}: {reason}"),
            MirrorError::Undetermined {
                directions,
                max_std_rad,
            } => {
                write!(
                    f,
                    "Undetermined: the views cannot determine (standard uncertainty above {max_std_rad:e} rad) "
                )?;
                for (k, d) in directions.iter().enumerate() {
                    if k > 0 {
                        f.write_str("; ")?;
                    }
                    write!(f, "[{d}]")?;
                }
                f.write_str(
                    ": add views with the artefact rolled about the line of sight and tilted about two axes, or fix the boresight",
                )
            }
            MirrorError::NotConverged { iterations } => {
                write!(f, "the fit did not converge in {iterations} iterations")
            }
        }
    }
}

impl std::error::Error for MirrorError {}

/// The estimate.
#[derive(Clone, Debug, PartialEq)]
pub struct MirrorCalibration {
    /// Unit outward mirror normal, artefact frame.
    pub normal_artefact: Vec3,
    /// Its tilts in the artefact frame `(θ_a, ψ_a)` (conventions' formulas), rad: the
    /// parametrisation of the covariance's first two rows.
    pub normal_tilts_rad: [f64; 2],
    /// Boresight channel → camera.
    pub boresight: Mat3,
    /// Its rotation vector, rad.
    pub boresight_rotation_vector_rad: Vec3,
    /// Which parameters were estimated ([`PARAMETER_NAMES`] order).
    pub free: [bool; N_MIRROR],
    /// Covariance of `(θ_a, ψ_a, β_x, β_y, β_z)`, rad² (rows and columns of fixed parameters
    /// zero), from the input covariances (not scaled by the residuals: `chi2` tests them).
    pub covariance: SMatrix<f64, N_MIRROR, N_MIRROR>,
    /// Standard uncertainties, rad.
    pub std_rad: [f64; N_MIRROR],
    /// `Σ r_kᵀ W_k⁻¹ r_k` at the solution.
    pub chi2: f64,
    /// `2K − free parameters`.
    pub dof: usize,
    /// `P(χ²_dof > chi2)`.
    pub p_value: f64,
    /// Residual (predicted − measured) tilts of each view, rad.
    pub residuals_rad: Vec<[f64; 2]>,
    /// RMS over all tilts of the residuals, rad.
    pub residual_rms_rad: f64,
    /// Gauss–Newton iterations.
    pub iterations: usize,
}

fn skew(v: &Vec3) -> Mat3 {
    Mat3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// `∂(θ, ψ)/∂n` of the conventions' tilts (valid for a non-unit `n` too).
fn tilt_jacobian(n: &Vec3) -> Matrix2x3<f64> {
    let dt = Vec3::new(n.z, 0.0, -n.x) / (n.x * n.x + n.z * n.z);
    let dp = Vec3::new(0.0, n.z, -n.y) / (n.y * n.y + n.z * n.z);
    let mut j = Matrix2x3::zeros();
    j.set_row(0, &dt.transpose());
    j.set_row(1, &dp.transpose());
    j
}

type P5 = nalgebra::SVector<f64, N_MIRROR>;

fn unpack(p: &P5) -> (Vec3, Mat3) {
    (normal_from_tilts(p[0], p[1]), exp_so3(&Vec3::new(p[2], p[3], p[4])))
}

/// Predicted tilts of a view for normal `m` and boresight `b`.
fn predict(v: &MirrorView, m: &Vec3, b: &Mat3) -> Option<Vector2<f64>> {
    let w = b.transpose() * (v.r * m);
    if !(w.z < 0.0) {
        return None;
    }
    let (t, p) = tilts_from_normal(&w);
    Some(Vector2::new(t, p))
}

/// The effective covariance of a view's residual and its inverse square root (lower Cholesky
/// factor's inverse).
fn weight(v: &MirrorView, m: &Vec3, b: &Mat3) -> Option<Matrix2<f64>> {
    let rm = v.r * m;
    let w = b.transpose() * rm;
    let g = tilt_jacobian(&w) * (-(b.transpose() * skew(&rm)));
    let c = v.tilt_cov_rad2 + g * v.rotation_cov_rad2 * g.transpose();
    let c = (c + c.transpose()) * 0.5;
    let l = c.cholesky()?.l();
    l.try_inverse()
}

fn check_view(k: usize, v: &MirrorView) -> Result<(), MirrorError> {
    let bad = |reason| Err(MirrorError::BadView { view: k, reason });
    let finite = v.r.iter().all(|x| x.is_finite())
        && v.rotation_cov_rad2.iter().all(|x| x.is_finite())
        && v.tilt_cov_rad2.iter().all(|x| x.is_finite())
        && v.tilts_rad.iter().all(|x| x.is_finite());
    if !finite {
        return bad("non-finite value");
    }
    if (v.r.transpose() * v.r - Mat3::identity()).amax() > 1e-6 || v.r.determinant() <= 0.0 {
        return bad("R is not a rotation");
    }
    if (0..3).any(|i| v.rotation_cov_rad2[(i, i)] < 0.0) || (0..2).any(|i| v.tilt_cov_rad2[(i, i)] < 0.0) {
        return bad("negative variance");
    }
    if v.tilts_rad.iter().any(|t| t.abs() >= 0.7) {
        return bad("tilt beyond 40 deg");
    }
    Ok(())
}

/// Undetermined directions of a normal matrix (fixed parameters' rows and columns already
/// replaced by a decoupled diagonal, see [`normal_equations`]).
fn undetermined(n: &M5, free: &[bool; N_MIRROR], max_std_rad: f64) -> Vec<UndeterminedDirection> {
    let e = n.symmetric_eigen();
    let lmax = e.eigenvalues.iter().fold(0.0f64, |a, &b| a.max(b));
    let mut out = Vec::new();
    for (k, &l) in e.eigenvalues.iter().enumerate() {
        let v = e.eigenvectors.column(k);
        let on_fixed: f64 = (0..N_MIRROR).filter(|&i| !free[i]).map(|i| v[i] * v[i]).sum();
        if on_fixed > 0.5 {
            continue;
        }
        let std = if l > 1e-13 * lmax && l > 0.0 {
            1.0 / l.sqrt()
        } else {
            f64::INFINITY
        };
        if std > max_std_rad {
            let big = v.iter().fold(0.0f64, |a, &b| if b.abs() > a.abs() { b } else { a });
            let sign = if big < 0.0 { -1.0 } else { 1.0 };
            let combination = (0..N_MIRROR)
                .filter(|&i| free[i] && v[i].abs() > 0.1)
                .map(|i| (PARAMETER_NAMES[i], v[i] * sign))
                .collect();
            out.push(UndeterminedDirection {
                std_rad: std,
                combination,
            });
        }
    }
    out
}

type M5 = SMatrix<f64, N_MIRROR, N_MIRROR>;

/// The normal matrix and gradient at `p` over the free parameters, with the weights frozen at
/// `p`, the cost, and each view's whitening matrix; `None` when a prediction or a weight fails.
/// A fixed parameter's row and column are zero but for a diagonal equal to the largest free
/// one (decoupled, so the step leaves it and the eigen-analysis can skip it).
fn normal_equations(views: &[MirrorView], p: &P5, free: &[bool; N_MIRROR]) -> Option<(M5, P5, f64, Vec<Matrix2<f64>>)> {
    let (m, b) = unpack(p);
    let mut n = M5::zeros();
    let mut g = P5::zeros();
    let mut cost = 0.0;
    let mut ws = Vec::with_capacity(views.len());
    for v in views {
        let li = weight(v, &m, &b)?;
        let obs = Vector2::new(v.tilts_rad[0], v.tilts_rad[1]);
        let r = li * (predict(v, &m, &b)? - obs);
        let mut j = SMatrix::<f64, 2, N_MIRROR>::zeros();
        for i in (0..N_MIRROR).filter(|&i| free[i]) {
            let h = 1e-7;
            let (mut pp, mut pm) = (*p, *p);
            pp[i] += h;
            pm[i] -= h;
            let (mp, bp) = unpack(&pp);
            let (mm, bm) = unpack(&pm);
            let d = li * (predict(v, &mp, &bp)? - predict(v, &mm, &bm)?) / (2.0 * h);
            j[(0, i)] = d.x;
            j[(1, i)] = d.y;
        }
        n += j.transpose() * j;
        g += j.transpose() * r;
        cost += r.norm_squared();
        ws.push(li);
    }
    let dmax = (0..N_MIRROR).map(|i| n[(i, i)]).fold(0.0f64, f64::max).max(1.0);
    for i in (0..N_MIRROR).filter(|&i| !free[i]) {
        n[(i, i)] = dmax;
    }
    Some((n, g, cost, ws))
}

fn cost_with(views: &[MirrorView], p: &P5, ws: &[Matrix2<f64>]) -> Option<f64> {
    let (m, b) = unpack(p);
    let mut c = 0.0;
    for (v, li) in views.iter().zip(ws) {
        let obs = Vector2::new(v.tilts_rad[0], v.tilts_rad[1]);
        c += (li * (predict(v, &m, &b)? - obs)).norm_squared();
    }
    Some(c)
}

/// Estimate the mirror normal (artefact frame) and the boresight from `views`.
pub fn calibrate_mirror(views: &[MirrorView], options: &MirrorOptions) -> Result<MirrorCalibration, MirrorError> {
    for (k, v) in views.iter().enumerate() {
        check_view(k, v)?;
    }
    let b0 = options.boresight_start;
    if !b0.iter().all(|x| x.is_finite())
        || (b0.transpose() * b0 - Mat3::identity()).amax() > 1e-6
        || b0.determinant() <= 0.0
    {
        return Err(MirrorError::BadView {
            view: 0,
            reason: "the start boresight is not a rotation",
        });
    }
    if !(options.max_std_rad > 0.0) {
        return Err(MirrorError::BadView {
            view: 0,
            reason: "max_std_rad must be positive",
        });
    }
    let free = options.free();
    let nf = free.iter().filter(|&&f| f).count();
    let needed = nf / 2 + 1;
    if views.len() < needed {
        return Err(MirrorError::TooFewViews {
            usable: views.len(),
            needed,
        });
    }
    // Start: the boresight as given; the normal the mean of what each view implies with it.
    let mut s = Vec3::zeros();
    for v in views {
        let n_ch = normal_from_tilts(v.tilts_rad[0], v.tilts_rad[1]);
        s += v.r.transpose() * (b0 * n_ch);
    }
    let m0 = if s.norm() > 0.0 { s / s.norm() } else { -Vec3::z() };
    if !(m0.z < 0.0) {
        return Err(MirrorError::BadView {
            view: 0,
            reason: "the views imply a normal facing away from the printed face",
        });
    }
    let (t0, s0) = tilts_from_normal(&m0);
    let beta0 = log_so3(&b0);
    let mut p = P5::from([t0, s0, beta0.x, beta0.y, beta0.z]);
    let bad_geometry = MirrorError::BadView {
        view: 0,
        reason: "a view's mirror faces away from the channel at the estimate",
    };
    let max_it = 50;
    let mut iterations = 0;
    let mut converged = false;
    for it in 0..max_it {
        iterations = it + 1;
        let (n, g, cost, ws) = normal_equations(views, &p, &free).ok_or(bad_geometry.clone())?;
        if it == 0 {
            let u = undetermined(&n, &free, options.max_std_rad);
            if !u.is_empty() {
                return Err(MirrorError::Undetermined {
                    directions: u,
                    max_std_rad: options.max_std_rad,
                });
            }
        }
        let Some(ch) = n.cholesky() else {
            return Err(MirrorError::Undetermined {
                directions: undetermined(&n, &free, options.max_std_rad),
                max_std_rad: options.max_std_rad,
            });
        };
        let delta = ch.solve(&(-g));
        let mut step = 1.0;
        let mut accepted = false;
        for _ in 0..30 {
            let q = p + delta * step;
            if let Some(cq) = cost_with(views, &q, &ws)
                && cq <= cost * (1.0 + 1e-12)
            {
                p = q;
                accepted = true;
                break;
            }
            step *= 0.5;
        }
        let size = delta.amax() * step;
        if !accepted || size < 1e-12 {
            converged = true;
            break;
        }
    }
    if !converged {
        return Err(MirrorError::NotConverged { iterations });
    }
    let (n, _, chi2, _) = normal_equations(views, &p, &free).ok_or(bad_geometry.clone())?;
    let u = undetermined(&n, &free, options.max_std_rad);
    if !u.is_empty() {
        return Err(MirrorError::Undetermined {
            directions: u,
            max_std_rad: options.max_std_rad,
        });
    }
    let inv = n.try_inverse().ok_or(MirrorError::Undetermined {
        directions: undetermined(&n, &free, 0.0),
        max_std_rad: options.max_std_rad,
    })?;
    let covariance = M5::from_fn(|i, j| {
        if free[i] && free[j] {
            0.5 * (inv[(i, j)] + inv[(j, i)])
        } else {
            0.0
        }
    });
    let std_rad = core::array::from_fn(|i| covariance[(i, i)].max(0.0).sqrt());
    let (m, b) = unpack(&p);
    let mut residuals_rad = Vec::with_capacity(views.len());
    let mut ss = 0.0;
    for v in views {
        let r = predict(v, &m, &b).ok_or(bad_geometry.clone())? - Vector2::new(v.tilts_rad[0], v.tilts_rad[1]);
        ss += r.norm_squared();
        residuals_rad.push([r.x, r.y]);
    }
    let dof = 2 * views.len() - nf;
    Ok(MirrorCalibration {
        normal_artefact: m,
        normal_tilts_rad: [p[0], p[1]],
        boresight: b,
        boresight_rotation_vector_rad: Vec3::new(p[2], p[3], p[4]),
        free,
        covariance,
        std_rad,
        chi2,
        dof,
        p_value: chi2_sf(chi2, dof),
        residual_rms_rad: (ss / (2 * views.len()) as f64).sqrt(),
        residuals_rad,
        iterations,
    })
}

/// A CMM's measurement of the artefact: points probed on the mirror and on board corners, in
/// the CMM's frame.
#[derive(Clone, Debug, PartialEq)]
pub struct CmmInput {
    /// Points on the mirror surface, CMM frame, mm (at least 3, not collinear).
    pub mirror_points_mm: Vec<[f64; 3]>,
    /// Standard uncertainty of each coordinate of a mirror point, mm.
    pub mirror_sigma_mm: f64,
    /// Board corners as probed, CMM frame, mm (at least 3, not collinear).
    pub board_cmm_mm: Vec<[f64; 3]>,
    /// The same corners' nominal coordinates in the artefact frame, mm.
    pub board_artefact_mm: Vec<[f64; 3]>,
    /// Standard uncertainty of each coordinate of a probed corner, mm.
    pub board_sigma_mm: f64,
}

/// The normal from a CMM.
#[derive(Clone, Debug, PartialEq)]
pub struct CmmNormal {
    /// Unit outward mirror normal, artefact frame.
    pub normal_artefact: Vec3,
    /// Its tilts `(θ_a, ψ_a)`, rad.
    pub normal_tilts_rad: [f64; 2],
    /// Their covariance, rad².
    pub covariance: Matrix2<f64>,
    /// Their standard uncertainties, rad.
    pub std_rad: [f64; 2],
    /// RMS distance of the mirror points from their plane, mm.
    pub plane_rms_mm: f64,
    /// RMS 3-D residual of the board's rigid fit, mm.
    pub board_rms_mm: f64,
    /// `χ²` of both fits against the stated uncertainties.
    pub chi2: f64,
    /// Its degrees of freedom (`N_mirror − 3 + 3 N_board − 6`).
    pub dof: usize,
    /// `P(χ²_dof > chi2)`.
    pub p_value: f64,
}

fn centroid(p: &[Vec3]) -> Vec3 {
    p.iter().fold(Vec3::zeros(), |a, b| a + b) / p.len() as f64
}

/// Plane normal (unit, smallest-eigenvalue direction) and the two smallest eigenvalues'
/// ratio to the largest.
fn plane(points: &[Vec3]) -> (Vec3, Vec3, [f64; 3]) {
    let c = centroid(points);
    let mut s = Mat3::zeros();
    for p in points {
        let d = p - c;
        s += d * d.transpose();
    }
    let e = s.symmetric_eigen();
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| e.eigenvalues[a].total_cmp(&e.eigenvalues[b]));
    let n: Vec3 = e.eigenvectors.column(order[0]).into();
    (n, c, [order[0], order[1], order[2]].map(|k| e.eigenvalues[k]))
}

/// Rotation `Q` of the rigid fit `cmm ≈ Q art + s` (Kabsch) and the singular values of the
/// cross-covariance.
fn kabsch(art: &[Vec3], cmm: &[Vec3]) -> Option<(Mat3, Vec3, [f64; 3])> {
    let (ca, cc) = (centroid(art), centroid(cmm));
    let mut h = Mat3::zeros();
    for (a, c) in art.iter().zip(cmm) {
        h += (c - cc) * (a - ca).transpose();
    }
    let svd = h.svd(true, true);
    let (u, vt) = (svd.u?, svd.v_t?);
    let d = (u * vt).determinant().signum();
    let q = u * Mat3::from_diagonal(&Vec3::new(1.0, 1.0, d)) * vt;
    let mut sv = [svd.singular_values[0], svd.singular_values[1], svd.singular_values[2]];
    sv.sort_by(|a, b| b.total_cmp(a));
    Some((q, cc - q * ca, sv))
}

fn cmm_normal(mirror: &[Vec3], art: &[Vec3], cmm: &[Vec3]) -> Option<Vec3> {
    let (n, _, _) = plane(mirror);
    let (q, _, _) = kabsch(art, cmm)?;
    let m = q.transpose() * n;
    Some(if m.z > 0.0 { -m } else { m })
}

/// The mirror normal in the artefact frame from a CMM's points.
pub fn mirror_from_cmm(input: &CmmInput) -> Result<CmmNormal, MirrorError> {
    let bad = |view, reason| Err(MirrorError::BadView { view, reason });
    let v3 = |p: &[[f64; 3]]| p.iter().map(|x| Vec3::from(*x)).collect::<Vec<_>>();
    let (mirror, cmm, art) = (
        v3(&input.mirror_points_mm),
        v3(&input.board_cmm_mm),
        v3(&input.board_artefact_mm),
    );
    let finite = |p: &[Vec3]| p.iter().all(|x| x.iter().all(|c| c.is_finite()));
    if !(finite(&mirror) && input.mirror_sigma_mm.is_finite() && input.mirror_sigma_mm > 0.0) {
        return bad(0, "mirror points or their uncertainty non-finite or not positive");
    }
    if !(finite(&cmm) && finite(&art) && input.board_sigma_mm.is_finite() && input.board_sigma_mm > 0.0) {
        return bad(1, "board points or their uncertainty non-finite or not positive");
    }
    if mirror.len() < 3 {
        return bad(0, "fewer than 3 mirror points");
    }
    if cmm.len() != art.len() {
        return bad(1, "probed and nominal board points differ in number");
    }
    if cmm.len() < 3 {
        return bad(1, "fewer than 3 board points");
    }
    let (n_c, c_m, ev) = plane(&mirror);
    if !(ev[1] > 1e-12 * ev[2].max(1e-300)) || !(ev[1] > 0.0) {
        return bad(0, "mirror points collinear: they do not define a plane");
    }
    let (q, s, sv) = kabsch(&art, &cmm).ok_or(MirrorError::BadView {
        view: 1,
        reason: "board fit failed",
    })?;
    if !(sv[1] > 1e-9 * sv[0]) {
        return bad(1, "board points collinear: they do not define the artefact frame");
    }
    let m = cmm_normal(&mirror, &art, &cmm).ok_or(MirrorError::BadView {
        view: 1,
        reason: "board fit failed",
    })?;
    let (th, ps) = tilts_from_normal(&m);
    // Propagation: central differences over every coordinate, each with its own sigma.
    let mut cov = Matrix2::zeros();
    let tilts = |mi: &[Vec3], cm: &[Vec3]| cmm_normal(mi, &art, cm).map(|n| tilts_from_normal(&n));
    let h = 1e-6;
    for k in 0..mirror.len() {
        for a in 0..3 {
            let (mut mp, mut mm) = (mirror.clone(), mirror.clone());
            mp[k][a] += h;
            mm[k][a] -= h;
            let (Some(tp), Some(tm)) = (tilts(&mp, &cmm), tilts(&mm, &cmm)) else {
                return bad(0, "the plane fit is not differentiable at these points");
            };
            let j = Vector2::new(tp.0 - tm.0, tp.1 - tm.1) / (2.0 * h);
            cov += j * j.transpose() * input.mirror_sigma_mm.powi(2);
        }
    }
    for k in 0..cmm.len() {
        for a in 0..3 {
            let (mut cp, mut cm) = (cmm.clone(), cmm.clone());
            cp[k][a] += h;
            cm[k][a] -= h;
            let (Some(tp), Some(tm)) = (tilts(&mirror, &cp), tilts(&mirror, &cm)) else {
                return bad(1, "the board fit is not differentiable at these points");
            };
            let j = Vector2::new(tp.0 - tm.0, tp.1 - tm.1) / (2.0 * h);
            cov += j * j.transpose() * input.board_sigma_mm.powi(2);
        }
    }
    let plane_ss: f64 = mirror.iter().map(|p| (p - c_m).dot(&n_c).powi(2)).sum();
    let board_ss: f64 = art.iter().zip(&cmm).map(|(a, c)| (q * a + s - c).norm_squared()).sum();
    let chi2 = plane_ss / input.mirror_sigma_mm.powi(2) + board_ss / input.board_sigma_mm.powi(2);
    let dof = (mirror.len() - 3) + (3 * cmm.len() - 6);
    Ok(CmmNormal {
        normal_artefact: m,
        normal_tilts_rad: [th, ps],
        covariance: cov,
        std_rad: [cov[(0, 0)].sqrt(), cov[(1, 1)].sqrt()],
        plane_rms_mm: (plane_ss / mirror.len() as f64).sqrt(),
        board_rms_mm: (board_ss / cmm.len() as f64).sqrt(),
        chi2,
        dof,
        p_value: chi2_sf(chi2, dof),
    })
}
