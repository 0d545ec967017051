//! The calibration bundle: Levenberg–Marquardt over the free intrinsics and every view's pose,
//! solved through the Schur complement on the intrinsics, with outlier rejection.
//!
//! Residuals are `r = observed − projected` per pixel coordinate, weighted by `1/σ²` with `σ`
//! the detector's corner sigma; the cost is `χ² = Σ |r|²/σ²`. The pose update is the core's left
//! perturbation (`t += dt`, `R ← exp([δ]×) R`), the intrinsics are additive. Each step solves
//!
//! ```text
//! [ U   W₁ … Wₙ ] [Δk ]   [g_k]
//! [ W₁ᵀ V₁      ] [Δp₁] = [g₁ ]     S = U − Σ Wᵢ Vᵢ⁻¹ Wᵢᵀ,  S Δk = g_k − Σ Wᵢ Vᵢ⁻¹ gᵢ,
//! [ ⋮       ⋱   ] [ ⋮ ]   [ ⋮ ]     Δpᵢ = Vᵢ⁻¹ (gᵢ − Wᵢᵀ Δk)
//! ```
//!
//! with Marquardt's damping `λ · diag` on `U` and every `Vᵢ`. The same `S` at `λ = 0` after
//! convergence is the information matrix of the intrinsics with the poses marginalised out; its
//! inverse times the variance factor `σ₀² = χ² / dof` is their covariance.
//!
//! Rejection: a corner whose normalised residual `z = |r|²/σ²` exceeds `σ̂₀² · q` is dropped and
//! the bundle is run again, where `σ̂₀²` is the robust variance factor (median of `z` over
//! `2 ln 2`, the median of a χ²₂ variable) and `q = −2 ln p` is the χ²₂ quantile of the per-corner
//! false-alarm probability `p` (exact for two degrees of freedom). A view that loses more than a
//! quarter of its corners is dropped whole: its pose is not what the rest of the board says.

use acv_core::camera::{Intrinsics, N_INTRINSICS};
use acv_core::math::Vec3;
use acv_core::pose::Pose;
use nalgebra::{SMatrix, SVector};

use crate::CalibError;
use crate::view::{MIN_POINTS, View};
use crate::zhang;

/// The nine intrinsics in the core's order (`fx, fy, cx, cy, k1, k2, p1, p2, k3`), each free or
/// fixed at its start value.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Free(pub [bool; N_INTRINSICS]);

impl Free {
    /// All nine free.
    pub const ALL: Free = Free([true; N_INTRINSICS]);

    /// The names of the nine intrinsics in order (the JSON keys of the report).
    pub const NAMES: [&'static str; N_INTRINSICS] = ["fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"];

    /// Fix `k3` at 0 (the default for narrow lenses, where `k3` is not determined).
    pub fn fix_k3(mut self) -> Self {
        self.0[8] = false;
        self
    }

    /// Fix the tangential terms `p1`, `p2` at 0.
    pub fn fix_tangential(mut self) -> Self {
        self.0[6] = false;
        self.0[7] = false;
        self
    }

    /// Number of free parameters.
    pub fn count(&self) -> usize {
        self.0.iter().filter(|f| **f).count()
    }
}

/// Settings of the bundle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Options {
    /// Which intrinsics are free.
    pub free: Free,
    /// Per-corner false-alarm probability of the rejection test (`0` disables rejection).
    pub reject_p: f64,
    /// Largest fraction of all corners that may be rejected; past it the rejection stops (the
    /// model, not the corners, is wrong: see [`Calibration::rejection_capped`]).
    pub max_reject_fraction: f64,
    /// Iteration limit of each LM run.
    pub max_iterations: usize,
    /// Estimate the error floor (see [`Calibration::floor_px`]).
    pub estimate_floor: bool,
    /// Fit the board's deformation (see [`BoardShape`]): two more global parameters.
    pub board_deformation: bool,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            free: Free::ALL,
            reject_p: 1e-5,
            max_reject_fraction: 0.1,
            max_iterations: 500,
            estimate_floor: true,
            board_deformation: false,
        }
    }
}

/// Why a corner was left out of the final bundle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum RejectReason {
    /// Its normalised residual failed the χ²₂ test.
    Outlier {
        /// `|r|` in px at the rejection.
        residual_px: f64,
        /// `|r|² / (σ² σ̂₀²)`, compared with the quantile.
        z: f64,
    },
}

/// One rejected corner.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CornerRejection {
    /// Index of the view.
    pub view: usize,
    /// Index of the corner in the view.
    pub corner: usize,
    /// Why.
    pub reason: RejectReason,
}

/// One view left out, and why.
#[derive(Clone, Debug, PartialEq)]
pub struct ViewRejection {
    /// Index of the view.
    pub view: usize,
    /// Why, in words.
    pub reason: String,
}

/// The result of a calibration.
#[derive(Clone, Debug, PartialEq)]
pub struct Calibration {
    /// The fitted intrinsics (fixed ones at their start value).
    pub intrinsics: Intrinsics,
    /// Which were free.
    pub free: Free,
    /// Covariance of the nine intrinsics (px², unitless for distortion; zero rows and columns
    /// for fixed ones), scaled by the variance factor `sigma0²`.
    pub covariance: SMatrix<f64, N_INTRINSICS, N_INTRINSICS>,
    /// `√(χ² / dof)`: 1 when the detector's sigmas describe the residuals; above 1 the corners
    /// scatter more than their sigma says (or the lens model does not fit), and the covariance
    /// has been scaled up by its square.
    pub sigma0: f64,
    /// Degrees of freedom `2·corners − free − 6·views`.
    pub dof: usize,
    /// RMS reprojection error over the used corners, px (per coordinate pair, OpenCV's form).
    pub rms_px: f64,
    /// Per input view: its pose (board → camera), or `None` when it was not used.
    pub poses: Vec<Option<Pose>>,
    /// Per input view: the RMS reprojection error of its used corners, px.
    pub per_view_rms_px: Vec<Option<f64>>,
    /// Per input view and corner: the residual `observed − projected`, px, and whether it was
    /// used (empty for views not used).
    pub residuals: Vec<Vec<([f64; 2], bool)>>,
    /// Corners used.
    pub corners_used: usize,
    /// Corners rejected, with the reason.
    pub rejected_corners: Vec<CornerRejection>,
    /// Views rejected, with the reason.
    pub rejected_views: Vec<ViewRejection>,
    /// True when the rejection stopped at [`Options::max_reject_fraction`].
    pub rejection_capped: bool,
    /// LM iterations over all runs.
    pub iterations: usize,
    /// The corner error not in the detector's sigmas, px per coordinate (0 when the residuals
    /// agree with them): each corner was weighted by `√(σ_detector² + floor²)`, the floor
    /// estimated so that `χ²/dof = 1` (a variance-component estimate). Real photographs have
    /// one (lens-model misfit, board flatness, JPEG), and a fit weighted by the detector's
    /// sigma alone would let the sharpest corners dominate the calibration.
    pub floor_px: f64,
    /// The fitted board shape (`a = b = 0` when the deformation was not fitted).
    pub board: BoardShape,
    /// When the deformation was fitted: the covariance of `(a, b)`, mm², scaled by `sigma0²`
    /// (the intrinsics' covariance above is then marginal over it).
    pub board_deformation_covariance: Option<[[f64; 2]; 2]>,
}

/// The board's deformation, common to all views: the board point `(x, y, 0)` is at
///
/// ```text
/// z = a · ((x − x₀)/Lx)² + b · ((y − y₀)/Ly)²
/// ```
///
/// with `(x₀, y₀)` the centre of the board points' bounding box and `Lx`, `Ly` its half-sizes,
/// so `a` and `b` (mm) are how far the middles of the board's edges stand off the plane through
/// its centre, along the board's `z`. A paraboloid has no constant or linear term, which a
/// view's pose would absorb; it is the first term of a curl (a sheet of paper bent about one
/// axis is `a ≠ 0, b = 0`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BoardShape {
    /// Centre of the board points, mm.
    pub centre_mm: [f64; 2],
    /// Half-sizes of the board points' bounding box, mm.
    pub half_size_mm: [f64; 2],
    /// The deformation `[a, b]`, mm.
    pub deformation_mm: [f64; 2],
}

impl BoardShape {
    /// The flat board spanned by the points of `views` (centre and half-sizes of their
    /// bounding box; a degenerate extent is taken as 1 mm).
    pub fn flat(views: &[View]) -> BoardShape {
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for p in views.iter().flat_map(|v| &v.points_mm) {
            for a in 0..2 {
                lo[a] = lo[a].min(p[a]);
                hi[a] = hi[a].max(p[a]);
            }
        }
        let centre_mm = core::array::from_fn(|a| if lo[a].is_finite() { 0.5 * (lo[a] + hi[a]) } else { 0.0 });
        let half_size_mm = core::array::from_fn(|a| {
            let h = 0.5 * (hi[a] - lo[a]);
            if h.is_finite() && h > 0.0 { h } else { 1.0 }
        });
        BoardShape {
            centre_mm,
            half_size_mm,
            deformation_mm: [0.0; 2],
        }
    }

    /// `∂z/∂a`, `∂z/∂b` at the board point `p`.
    pub fn basis(&self, p: &[f64; 3]) -> [f64; 2] {
        core::array::from_fn(|a| {
            let s = (p[a] - self.centre_mm[a]) / self.half_size_mm[a];
            s * s
        })
    }

    /// The deformed position of the board point `p` (`z = 0` on the nominal board), mm.
    pub fn point(&self, p: &[f64; 3]) -> Vec3 {
        let e = self.basis(p);
        Vec3::new(
            p[0],
            p[1],
            p[2] + self.deformation_mm[0] * e[0] + self.deformation_mm[1] * e[1],
        )
    }
}

impl Calibration {
    /// Standard uncertainty of each intrinsic (0 for fixed ones).
    pub fn std(&self) -> [f64; N_INTRINSICS] {
        core::array::from_fn(|k| self.covariance[(k, k)].max(0.0).sqrt())
    }

    /// The correlation matrix of the free intrinsics (identity rows for fixed ones).
    pub fn correlation(&self) -> SMatrix<f64, N_INTRINSICS, N_INTRINSICS> {
        let s = self.std();
        SMatrix::from_fn(|a, b| {
            if a == b {
                1.0
            } else if s[a] > 0.0 && s[b] > 0.0 {
                self.covariance[(a, b)] / (s[a] * s[b])
            } else {
                0.0
            }
        })
    }
}

/// The global block: the nine intrinsics, then the board's `a`, `b`.
const NG: usize = N_INTRINSICS + 2;
type M9 = SMatrix<f64, N_INTRINSICS, N_INTRINSICS>;
type MG = SMatrix<f64, NG, NG>;
type MG6 = SMatrix<f64, NG, 6>;
type M6 = SMatrix<f64, 6, 6>;
type VG = SVector<f64, NG>;
type V6 = SVector<f64, 6>;

/// Which of the global parameters are free.
fn global_free(options: &Options) -> [bool; NG] {
    core::array::from_fn(|a| {
        if a < N_INTRINSICS {
            options.free.0[a]
        } else {
            options.board_deformation
        }
    })
}

/// The per-view blocks of the normal equations.
struct Normal {
    u: MG,
    g_k: VG,
    w: Vec<MG6>,
    v: Vec<M6>,
    g_p: Vec<V6>,
    chi2: f64,
}

/// Calibrate from `views` of a `width × height` camera.
pub fn calibrate(views_in: &[View], width: u32, height: u32, options: &Options) -> Result<Calibration, CalibError> {
    if width == 0 || height == 0 {
        return Err(CalibError::BadImageSize);
    }
    for (k, v) in views_in.iter().enumerate() {
        v.validate(k)?;
    }
    // The working copy carries each corner's effective sigma, sqrt(detector² + floor²).
    let mut work: Vec<View> = views_in.to_vec();
    let views = &mut work;
    let mut floor_px = 0.0;
    let needed = needed_views(&options.free);
    let (mut k, start_poses) = zhang::start(views, width as f64, height as f64)?;
    let mut board = BoardShape::flat(views_in);
    let gfree = global_free(options);
    let n_global = gfree.iter().filter(|f| **f).count();
    let mut rejected_views = Vec::new();
    let mut poses: Vec<Option<Pose>> = start_poses;
    for (i, p) in poses.iter().enumerate() {
        if p.is_none() {
            rejected_views.push(ViewRejection {
                view: i,
                reason: "its homography is undetermined".into(),
            });
        }
    }
    let mut used: Vec<Vec<bool>> = views.iter().map(|v| vec![true; v.pixels.len()]).collect();
    let total: usize = views.iter().map(|v| v.pixels.len()).sum();
    let mut rejected_corners = Vec::new();
    let mut iterations = 0;
    let mut capped = false;
    let mut rounds = 0;
    loop {
        let active = poses.iter().filter(|p| p.is_some()).count();
        if active < needed {
            return Err(CalibError::TooFewViews { usable: active, needed });
        }
        iterations += run_lm(views, &used, &mut k, &mut board, &mut poses, options)?;
        if options.estimate_floor {
            // Alternate the fit and the floor until the floor settles (1 % or 1e-4 px).
            for _ in 0..8 {
                let f = error_floor(views_in, &used, &k, &board, &poses, n_global);
                let settled = (f - floor_px).abs() <= 0.01 * floor_px + 1e-4;
                floor_px = f;
                for (v, v_in) in views.iter_mut().zip(views_in) {
                    for (s, s_in) in v.sigma_px.iter_mut().zip(&v_in.sigma_px) {
                        *s = s_in.hypot(floor_px);
                    }
                }
                if settled {
                    break;
                }
                iterations += run_lm(views, &used, &mut k, &mut board, &mut poses, options)?;
            }
        }
        if !(options.reject_p > 0.0) {
            break;
        }
        // The rejection round: against the current fit every corner is tested again (a corner
        // rejected while an outlier nearby pulled the pose comes back once that is gone), and in
        // each view only the worst failing corner is newly rejected per round, so one gross
        // outlier cannot take its neighbours with it.
        let q = -2.0 * options.reject_p.ln();
        let mut zs = Vec::new();
        for (i, v) in views.iter().enumerate() {
            let Some(pose) = poses[i] else { continue };
            for j in 0..v.pixels.len() {
                if used[i][j] {
                    zs.push(normalised(&k, &board, &pose, v, j));
                }
            }
        }
        let s2 = median(&mut zs) / (2.0 * core::f64::consts::LN_2);
        let mut changed = false;
        let mut next: Vec<CornerRejection> = Vec::new();
        for (i, v) in views.iter().enumerate() {
            let Some(pose) = poses[i] else { continue };
            let mut worst: Option<(usize, f64)> = None;
            for j in 0..v.pixels.len() {
                let z = normalised(&k, &board, &pose, v, j) / s2;
                if z > q {
                    if !used[i][j] {
                        next.push(rejection(&k, &board, &pose, v, i, j, z));
                    } else if worst.is_none_or(|(_, zw)| z > zw) {
                        worst = Some((j, z));
                    }
                } else if !used[i][j] {
                    used[i][j] = true;
                    changed = true;
                }
            }
            if let Some((j, z)) = worst {
                used[i][j] = false;
                changed = true;
                next.push(rejection(&k, &board, &pose, v, i, j, z));
            }
        }
        rounds += 1;
        if next.len() as f64 > options.max_reject_fraction * total as f64 {
            // Too many: the lens model, not the corners, is wrong. Keep every corner.
            for u in used.iter_mut() {
                u.iter_mut().for_each(|x| *x = true);
            }
            rejected_corners.clear();
            capped = true;
            iterations += run_lm(views, &used, &mut k, &mut board, &mut poses, options)?;
            break;
        }
        rejected_corners = next;
        // A view that lost a quarter of its corners (or is left below the minimum) is dropped.
        for (i, v) in views.iter().enumerate() {
            if poses[i].is_none() {
                continue;
            }
            let n_used = used[i].iter().filter(|u| **u).count();
            if n_used < MIN_POINTS || (n_used as f64) < 0.75 * v.pixels.len() as f64 {
                poses[i] = None;
                changed = true;
                rejected_views.push(ViewRejection {
                    view: i,
                    reason: format!(
                        "{} of its {} corners failed the residual test",
                        v.pixels.len() - n_used,
                        v.pixels.len()
                    ),
                });
            }
        }
        if !changed {
            break;
        }
        if rounds >= MAX_ROUNDS {
            iterations += run_lm(views, &used, &mut k, &mut board, &mut poses, options)?;
            break;
        }
    }
    // Final statistics at the solution.
    let n = normal_equations(views, &used, &k, &board, &poses, &gfree).ok_or(CalibError::Singular)?;
    let corners_used: usize = (0..views.len())
        .filter(|i| poses[*i].is_some())
        .map(|i| used[i].iter().filter(|u| **u).count())
        .sum();
    let active = poses.iter().filter(|p| p.is_some()).count();
    let n_par = n_global + 6 * active;
    let dof = (2 * corners_used).saturating_sub(n_par);
    if dof == 0 {
        return Err(CalibError::TooFewViews {
            usable: active,
            needed: needed + 1,
        });
    }
    let sigma0 = (n.chi2 / dof as f64).sqrt();
    let s = schur(&n, 0.0, &gfree).ok_or(CalibError::Singular)?;
    let det = determinacy(&s, &gfree);
    if !(det >= MIN_DETERMINACY) {
        return Err(CalibError::Singular);
    }
    let s_inv = s.try_inverse().ok_or(CalibError::Singular)?;
    let mut covariance = M9::zeros();
    for a in 0..N_INTRINSICS {
        for b in 0..N_INTRINSICS {
            if options.free.0[a] && options.free.0[b] {
                covariance[(a, b)] = s_inv[(a, b)] * sigma0 * sigma0;
            }
        }
    }
    if !(0..N_INTRINSICS).all(|a| !options.free.0[a] || covariance[(a, a)] > 0.0) {
        return Err(CalibError::Singular);
    }
    let board_deformation_covariance = if options.board_deformation {
        let c: [[f64; 2]; 2] = core::array::from_fn(|a| {
            core::array::from_fn(|b| s_inv[(N_INTRINSICS + a, N_INTRINSICS + b)] * sigma0 * sigma0)
        });
        if !(c[0][0] > 0.0 && c[1][1] > 0.0) {
            return Err(CalibError::Singular);
        }
        Some(c)
    } else {
        None
    };
    let mut residuals = Vec::with_capacity(views.len());
    let mut per_view_rms_px = Vec::with_capacity(views.len());
    let (mut ss, mut nn) = (0.0, 0usize);
    for (i, v) in views.iter().enumerate() {
        let Some(pose) = poses[i] else {
            residuals.push(Vec::new());
            per_view_rms_px.push(None);
            continue;
        };
        let mut rv = Vec::with_capacity(v.pixels.len());
        let (mut s_v, mut n_v) = (0.0, 0usize);
        for j in 0..v.pixels.len() {
            let r = residual(&k, &board, &pose, v, j).unwrap_or([f64::NAN; 2]);
            if used[i][j] {
                s_v += r[0] * r[0] + r[1] * r[1];
                n_v += 1;
            }
            rv.push((r, used[i][j]));
        }
        ss += s_v;
        nn += n_v;
        per_view_rms_px.push(Some((s_v / n_v as f64).sqrt()));
        residuals.push(rv);
    }
    rejected_views.sort_by_key(|r| r.view);
    Ok(Calibration {
        intrinsics: k,
        free: options.free,
        covariance,
        sigma0,
        dof,
        rms_px: (ss / nn as f64).sqrt(),
        poses,
        per_view_rms_px,
        residuals,
        corners_used,
        rejected_corners,
        rejected_views,
        rejection_capped: capped,
        iterations,
        floor_px,
        board,
        board_deformation_covariance,
    })
}

/// Views needed for the free parameters: the principal point needs three (two tilt directions
/// and one more), the focal lengths alone two.
fn needed_views(free: &Free) -> usize {
    if free.0[2] || free.0[3] { 3 } else { 2 }
}

fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// The floor `s` with `Σ |r|² / (σ² + s²) = dof` over the used corners (σ the detector's
/// sigma), by bisection on the monotone left side; 0 when the residuals are within the
/// detector's sigmas already.
fn error_floor(
    views: &[View],
    used: &[Vec<bool>],
    k: &Intrinsics,
    board: &BoardShape,
    poses: &[Option<Pose>],
    n_free: usize,
) -> f64 {
    let mut r2s = Vec::new();
    for (i, v) in views.iter().enumerate() {
        let Some(pose) = poses[i] else { continue };
        for j in 0..v.pixels.len() {
            if used[i][j]
                && let Some(r) = residual(k, board, &pose, v, j)
            {
                r2s.push((r[0] * r[0] + r[1] * r[1], v.sigma_px[j] * v.sigma_px[j]));
            }
        }
    }
    let active = poses.iter().filter(|p| p.is_some()).count();
    let dof = (2 * r2s.len()) as f64 - (n_free + 6 * active) as f64;
    if !(dof > 0.0) {
        return 0.0;
    }
    let f = |s2: f64| r2s.iter().map(|(r2, v)| r2 / (v + s2)).sum::<f64>() - dof;
    if f(0.0) <= 0.0 {
        return 0.0;
    }
    let mut hi = r2s.iter().map(|(r2, _)| *r2).sum::<f64>() / dof;
    while f(hi) > 0.0 {
        hi *= 2.0;
    }
    let mut lo = 0.0;
    for _ in 0..100 {
        let mid = 0.5 * (lo + hi);
        if f(mid) > 0.0 { lo = mid } else { hi = mid }
    }
    (0.5 * (lo + hi)).sqrt()
}

/// Rounds of rejection and refit at most (each newly rejects at most one corner per view).
const MAX_ROUNDS: usize = 20;

/// `|r|² / σ²` of corner `j` (infinite when it projects behind the camera).
fn normalised(k: &Intrinsics, board: &BoardShape, pose: &Pose, v: &View, j: usize) -> f64 {
    residual(k, board, pose, v, j).map_or(f64::INFINITY, |r| {
        (r[0] * r[0] + r[1] * r[1]) / (v.sigma_px[j] * v.sigma_px[j])
    })
}

fn rejection(
    k: &Intrinsics,
    board: &BoardShape,
    pose: &Pose,
    v: &View,
    view: usize,
    corner: usize,
    z: f64,
) -> CornerRejection {
    let residual_px = residual(k, board, pose, v, corner).map_or(f64::INFINITY, |r| r[0].hypot(r[1]));
    CornerRejection {
        view,
        corner,
        reason: RejectReason::Outlier { residual_px, z },
    }
}

/// `observed − projected` of corner `j` of view `v`, px; `None` when it projects behind the
/// camera.
fn residual(k: &Intrinsics, board: &BoardShape, pose: &Pose, v: &View, j: usize) -> Option<[f64; 2]> {
    let uv = k.project(&pose.transform(&board.point(&v.points_mm[j]))).ok()?;
    Some([v.pixels[j][0] - uv.x, v.pixels[j][1] - uv.y])
}

fn chi2(views: &[View], used: &[Vec<bool>], k: &Intrinsics, board: &BoardShape, poses: &[Option<Pose>]) -> f64 {
    let mut c = 0.0;
    for (i, v) in views.iter().enumerate() {
        let Some(pose) = poses[i] else { continue };
        for j in 0..v.pixels.len() {
            if used[i][j] {
                match residual(k, board, &pose, v, j) {
                    Some(r) => c += (r[0] * r[0] + r[1] * r[1]) / (v.sigma_px[j] * v.sigma_px[j]),
                    None => return f64::INFINITY,
                }
            }
        }
    }
    c
}

fn normal_equations(
    views: &[View],
    used: &[Vec<bool>],
    k: &Intrinsics,
    board: &BoardShape,
    poses: &[Option<Pose>],
    free: &[bool; NG],
) -> Option<Normal> {
    let mut n = Normal {
        u: MG::zeros(),
        g_k: VG::zeros(),
        w: vec![MG6::zeros(); views.len()],
        v: vec![M6::zeros(); views.len()],
        g_p: vec![V6::zeros(); views.len()],
        chi2: 0.0,
    };
    for (i, view) in views.iter().enumerate() {
        let Some(pose) = poses[i] else { continue };
        for j in 0..view.pixels.len() {
            if !used[i][j] {
                continue;
            }
            let x_a = board.point(&view.points_mm[j]);
            let proj = k.project_point(&pose, &x_a).ok()?;
            let x_c = pose.transform(&x_a);
            let ji = k.jacobian_intrinsics(&x_c).ok()?;
            let e = board.basis(&view.points_mm[j]);
            let dz = proj.d_point.column(2);
            let mut jk = SMatrix::<f64, 2, NG>::zeros();
            jk.fixed_columns_mut::<N_INTRINSICS>(0).copy_from(&ji);
            jk.set_column(N_INTRINSICS, &(dz * e[0]));
            jk.set_column(N_INTRINSICS + 1, &(dz * e[1]));
            for (c, f) in free.iter().enumerate() {
                if !f {
                    jk.column_mut(c).fill(0.0);
                }
            }
            let jp = proj.d_pose;
            let w = 1.0 / (view.sigma_px[j] * view.sigma_px[j]);
            let r = nalgebra::Vector2::new(view.pixels[j][0] - proj.uv.x, view.pixels[j][1] - proj.uv.y);
            n.u += jk.transpose() * jk * w;
            n.g_k += jk.transpose() * r * w;
            n.w[i] += jk.transpose() * jp * w;
            n.v[i] += jp.transpose() * jp * w;
            n.g_p[i] += jp.transpose() * r * w;
            n.chi2 += r.norm_squared() * w;
        }
    }
    n.chi2.is_finite().then_some(n)
}

/// The damped Schur complement on the intrinsics (fixed ones: identity rows and columns).
fn schur(n: &Normal, lambda: f64, free: &[bool; NG]) -> Option<MG> {
    let mut s = n.u;
    for a in 0..NG {
        s[(a, a)] *= 1.0 + lambda;
    }
    for i in 0..n.v.len() {
        if n.v[i] == M6::zeros() {
            continue;
        }
        let vi = damped_inverse(&n.v[i], lambda)?;
        s -= n.w[i] * vi * n.w[i].transpose();
    }
    for a in 0..NG {
        if !free[a] {
            s.row_mut(a).fill(0.0);
            s.column_mut(a).fill(0.0);
            s[(a, a)] = 1.0;
        }
    }
    Some(s)
}

/// The smallest eigenvalue of the information matrix of the free intrinsics in correlation
/// form (`D^-1/2 S D^-1/2`, D its diagonal): 1 for independent parameters, 0 for a combination
/// that the views do not determine. Below [`MIN_DETERMINACY`] the covariance is not a valid
/// linearisation (a correlation of 1 − 1e-9 is a rank deficiency seen through noise).
fn determinacy(s: &MG, free: &[bool; NG]) -> f64 {
    let mut c = MG::identity();
    for a in 0..NG {
        for b in 0..NG {
            if free[a] && free[b] {
                c[(a, b)] = s[(a, b)] / (s[(a, a)] * s[(b, b)]).sqrt();
            }
        }
    }
    if !c.iter().all(|v| v.is_finite()) {
        return 0.0;
    }
    nalgebra::SymmetricEigen::new(c).eigenvalues.min()
}

/// Smallest [`determinacy`] accepted.
pub const MIN_DETERMINACY: f64 = 1e-10;

fn damped_inverse(v: &M6, lambda: f64) -> Option<M6> {
    let mut d = *v;
    for a in 0..6 {
        d[(a, a)] *= 1.0 + lambda;
    }
    d.cholesky().map(|c| c.inverse())
}

/// One LM run to convergence; returns the iterations used.
fn run_lm(
    views: &[View],
    used: &[Vec<bool>],
    k: &mut Intrinsics,
    board: &mut BoardShape,
    poses: &mut [Option<Pose>],
    options: &Options,
) -> Result<usize, CalibError> {
    let free = &global_free(options);
    let mut lambda = 1e-3;
    let mut cost = chi2(views, used, k, board, poses);
    if !cost.is_finite() {
        return Err(CalibError::DegenerateStart);
    }
    for it in 0..options.max_iterations {
        let n = normal_equations(views, used, k, board, poses, free).ok_or(CalibError::Singular)?;
        let mut accepted = false;
        while lambda < 1e12 {
            let step = solve_step(&n, lambda, free);
            if let Some((dk, dp)) = step {
                let mut k_new = Intrinsics::from_array(&core::array::from_fn(|a| k.to_array()[a] + dk[a]));
                if k_new.validate().is_err() {
                    k_new = *k;
                }
                let mut board_new = *board;
                board_new.deformation_mm = [
                    board.deformation_mm[0] + dk[N_INTRINSICS],
                    board.deformation_mm[1] + dk[N_INTRINSICS + 1],
                ];
                let poses_new: Vec<Option<Pose>> = poses
                    .iter()
                    .zip(&dp)
                    .map(|(p, d)| p.map(|p| p.perturbed(&Vec3::new(d[0], d[1], d[2]), &Vec3::new(d[3], d[4], d[5]))))
                    .collect();
                let c_new = chi2(views, used, &k_new, &board_new, &poses_new);
                if c_new.is_finite() && c_new <= cost {
                    let gain = cost - c_new;
                    *k = k_new;
                    *board = board_new;
                    poses.copy_from_slice(&poses_new);
                    lambda = (lambda / 10.0).max(1e-12);
                    accepted = true;
                    let small = dk.norm() < 1e-12 * (1.0 + k.fx.abs());
                    let converged = gain <= 1e-10 * cost.max(1e-300) || small;
                    cost = c_new;
                    if converged {
                        return Ok(it + 1);
                    }
                    break;
                }
            }
            lambda *= 10.0;
        }
        if !accepted {
            // No step lowers the cost: at the minimum to machine precision.
            return Ok(it + 1);
        }
    }
    Err(CalibError::NotConverged {
        iterations: options.max_iterations,
    })
}

/// The damped step: `Δk` from the Schur complement, then each view's `Δp`.
fn solve_step(n: &Normal, lambda: f64, free: &[bool; NG]) -> Option<(VG, Vec<V6>)> {
    let s = schur(n, lambda, free)?;
    let mut rhs = n.g_k;
    let mut vinv = Vec::with_capacity(n.v.len());
    for i in 0..n.v.len() {
        if n.v[i] == M6::zeros() {
            vinv.push(None);
            continue;
        }
        let vi = damped_inverse(&n.v[i], lambda)?;
        rhs -= n.w[i] * vi * n.g_p[i];
        vinv.push(Some(vi));
    }
    for a in 0..NG {
        if !free[a] {
            rhs[a] = 0.0;
        }
    }
    let dk = s.cholesky()?.solve(&rhs);
    let dp = vinv
        .iter()
        .enumerate()
        .map(|(i, vi)| vi.map_or(V6::zeros(), |vi| vi * (n.g_p[i] - n.w[i].transpose() * dk)))
        .collect();
    Some((dk, dp))
}
