//! The measurement model's inputs: the nominal (true) world built from the config, the input
//! groups with their standard uncertainties, and one trial's draw of every input.
//!
//! Truth and belief are kept apart the way a real measurement has them: the world is the
//! nominal camera, the nominal artefact points, the nominal mirror normal and pose; the
//! estimators are handed what the instrument *believes* — a calibrated camera, calibrated points
//! and mirror normal that differ from the truth by their calibration errors — together with
//! the measured pixels (truth projected through the true camera, plus corner noise) and the
//! measured mirror normal. The measured normal comes from the autocollimation channel's
//! geometry (`acv_core::autocollimation::Autocollimator`): the true normal returns the beam to
//! the spot position of the **true** channel, and the instrument decodes that spot with the
//! **believed** (nominal) channel. The two channels differ by the autocollimator's
//! characterisation error (a boresight rotation of the true channel about its `x` and `y`
//! axes: it tilts the measured normal by exactly the drawn tilts about `tangent_basis(n_c)`)
//! and by its calibration errors (zero, focal length, coupling, roll about the channel axis).
//! At the point level the spot is the ideal one; at the image level it is rendered and
//! measured (see [`super::image`]).

use acv_core::autocollimation::{AutocollimationError, Autocollimator, tilts_from_normal};
use acv_core::camera::Intrinsics;
use acv_core::chessboard::Board;
use acv_core::conventions::ARCSEC_PER_RAD;
use acv_core::math::{Vec3, tangent_basis};
use acv_core::pose::Pose;
use acv_core::rotation::{exp_so3, from_euler_xyz};
use nalgebra::{Matrix2, Vector2};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use super::McError;
use super::config::{Level, SimConfig, SpotTableConfig};

/// The input groups of the uncertainty budget.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Group {
    /// Corner position noise.
    Corners,
    /// Camera calibration (focal length, principal point, distortion).
    Intrinsics,
    /// Autocollimation tilts.
    Autocollimation,
    /// Calibration of the mirror normal in the artefact frame.
    Mirror,
    /// CMM calibration of the artefact points.
    Artefact,
    /// Calibration of the autocollimation channel: zero, focal length (scale), coupling and
    /// roll about its axis (the boresight about `x`, `y` is the `Autocollimation` group).
    AutocollimatorCalibration,
    /// Calibration of the board's scale: every believed point scaled about the board origin by
    /// `1 + ε` (the square size, thermal expansion).
    SquareScale,
    /// Calibration of the boresight (channel → camera): the true boresight's rotation vector
    /// differs from the believed one by the drawn `δ` (what `acv calibrate mirror` states).
    Boresight,
}

/// Number of input groups (the per-trial streams are `8 · trial + group`: at most 8).
pub const N_GROUPS: usize = 8;

/// Scalar inputs of the autocollimator calibration group, in [`Perturbation::ac_cal`] order:
/// zero `x`, zero `y` (px), relative focal error, roll about the channel axis (rad), coupling
/// elements `(0, 1)` and `(1, 0)`.
pub const AC_CAL_INPUTS: usize = 6;

/// Inputs of a full intrinsics covariance: nine unit normals, appended after the autocollimator
/// calibration in [`Perturbation::component_mut`] order.
pub const N_INTRINSICS_COV: usize = 9;

/// Inputs of a full autocollimator covariance: six unit normals, appended after the boresight
/// in [`Perturbation::component_mut`] order.
pub const N_AC_COV: usize = 6;

impl Group {
    /// All groups in report order.
    pub const ALL: [Group; N_GROUPS] = [
        Group::Corners,
        Group::Intrinsics,
        Group::Autocollimation,
        Group::Mirror,
        Group::Artefact,
        Group::AutocollimatorCalibration,
        Group::SquareScale,
        Group::Boresight,
    ];

    /// Key in reports.
    pub fn key(self) -> &'static str {
        match self {
            Group::Corners => "corners",
            Group::Intrinsics => "intrinsics",
            Group::Autocollimation => "autocollimation",
            Group::Mirror => "mirror",
            Group::Artefact => "artefact",
            Group::AutocollimatorCalibration => "autocollimator_calibration",
            Group::SquareScale => "square_scale",
            Group::Boresight => "boresight",
        }
    }

    fn index(self) -> u64 {
        Group::ALL.iter().position(|g| *g == self).unwrap_or(0) as u64
    }
}

/// Standard uncertainties in the model's units (px, relative, rad, mm).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sigmas {
    /// Corner noise per coordinate, px.
    pub corner_px: f64,
    /// Relative focal length (common to fx and fy).
    pub focal_rel: f64,
    /// Principal point per coordinate, px.
    pub principal_px: f64,
    /// `k1, k2, p1, p2, k3`.
    pub distortion: [f64; 5],
    /// Each autocollimation tilt, rad.
    pub ac_rad: f64,
    /// Each tilt of the calibrated mirror normal, rad.
    pub mirror_rad: f64,
    /// Each artefact point coordinate, mm.
    pub point_mm: f64,
    /// Autocollimator zero, `x` and `y`, px.
    pub ac_zero_px: [f64; 2],
    /// Autocollimator relative focal error.
    pub ac_focal_rel: f64,
    /// Autocollimator coupling, each off-diagonal element.
    pub ac_coupling: f64,
    /// Autocollimator roll about its axis, rad.
    pub ac_roll_rad: f64,
    /// Relative scale of the board (believed points `× (1 + ε)`).
    pub scale_rel: f64,
    /// The boresight's rotation vector, per component (camera `x, y, z`), rad.
    pub boresight_rad: [f64; 3],
    /// Factor `L` (`L Lᵀ` = the intrinsics' 9×9 covariance, order fx, fy, cx, cy, k1, k2, p1,
    /// p2, k3) when the camera's uncertainty is a full covariance: the draw is `L z` with `z`
    /// nine independent unit normals ([`Perturbation::intrinsics_z`]).
    pub intrinsics_sqrt: Option<[[f64; 9]; 9]>,
    /// Factor `L` (`L Lᵀ` = the channel's 6×6 covariance, order focal_px, zero_x_px, zero_y_px,
    /// coupling_00, coupling_01, coupling_10) when the autocollimator's calibration uncertainty
    /// is a full covariance: the draw is `L z` with `z` six independent unit normals
    /// ([`Perturbation::ac_cov_z`]).
    pub ac_cal_sqrt: Option<[[f64; 6]; 6]>,
}

impl Sigmas {
    /// True when the group has any non-zero uncertainty.
    pub fn active(&self, g: Group) -> bool {
        match g {
            Group::Corners => self.corner_px > 0.0,
            Group::Intrinsics => {
                self.focal_rel > 0.0
                    || self.principal_px > 0.0
                    || self.distortion.iter().any(|s| *s > 0.0)
                    || self
                        .intrinsics_sqrt
                        .is_some_and(|l| l.iter().flatten().any(|v| *v != 0.0))
            }
            Group::Autocollimation => self.ac_rad > 0.0,
            Group::Mirror => self.mirror_rad > 0.0,
            Group::Artefact => self.point_mm > 0.0,
            Group::AutocollimatorCalibration => {
                self.ac_cal().iter().any(|s| *s > 0.0)
                    || self.ac_cal_sqrt.is_some_and(|l| l.iter().flatten().any(|v| *v != 0.0))
            }
            Group::SquareScale => self.scale_rel > 0.0,
            Group::Boresight => self.boresight_rad.iter().any(|s| *s > 0.0),
        }
    }

    /// Standard uncertainties of the [`AC_CAL_INPUTS`] calibration inputs, in order.
    pub fn ac_cal(&self) -> [f64; AC_CAL_INPUTS] {
        [
            self.ac_zero_px[0],
            self.ac_zero_px[1],
            self.ac_focal_rel,
            self.ac_roll_rad,
            self.ac_coupling,
            self.ac_coupling,
        ]
    }
}

/// The nominal world and what the estimators are told besides the trial's inputs.
#[derive(Clone, Debug)]
pub struct Model {
    /// True (and nominal) intrinsics.
    pub cam: Intrinsics,
    /// Image size, px.
    pub width_px: u32,
    /// Image height, px.
    pub height_px: u32,
    /// Board (for the image level and the point order: row-major `(j, i)`).
    pub board: Board,
    /// Square size, mm.
    pub square_mm: f64,
    /// True artefact points, mm, in the detector's row-major order.
    pub points_mm: Vec<[f64; 3]>,
    /// True pose.
    pub pose: Pose,
    /// True mirror normal, artefact frame (unit).
    pub m_a: Vec3,
    /// True mirror normal, camera frame (unit): `R m_a`.
    pub n_c: Vec3,
    /// The ideal (noise-free) corner pixels through the true camera.
    pub ideal_px: Vec<[f64; 2]>,
    /// Input standard uncertainties.
    pub sigmas: Sigmas,
    /// `sigma_px` the estimators weight the pixels with (the corner noise; 0.05 px when the
    /// corner noise is switched off, where the weight only scales the reported covariance).
    pub solver_sigma_px: f64,
    /// `sigma_tilt_rad` the constrained estimators are told at the point level: the channel's
    /// characterisation uncertainty, `√(σ_ac² + σ_cal²)` with `σ_ac` the autocollimator's
    /// stated standard uncertainty and `σ_cal` the larger of the two tilts' linearised
    /// uncertainty from the calibration inputs at the nominal normal. At the image level the
    /// spot's statistical uncertainty is added in quadrature, as the core's sequence does.
    pub solver_sigma_tilt_rad: f64,
    /// The channel the instrument believes in (nominal: `[spot]` focal length, zero, coupling
    /// (default identity) and boresight (default none)).
    pub channel: Autocollimator,
    /// The spot frame of the image level.
    pub spot: SpotTableConfig,
    /// Tilt directions of the measured normal (`tangent_basis(n_c)`).
    pub n_basis: (Vec3, Vec3),
    /// Tilt directions of the calibrated mirror normal (`tangent_basis(m_a)`).
    pub m_basis: (Vec3, Vec3),
    /// The believed boresight's rotation vector, rad (`[spot] boresight_rotation_vector_rad`).
    pub boresight_vector_rad: Vec3,
}

impl Model {
    /// Build and check the nominal world: every point in front of the camera and inside the
    /// image, the mirror facing the camera.
    pub fn new(cfg: &SimConfig) -> Result<Self, McError> {
        let c = &cfg.camera;
        let cam = c.camera().intrinsics;
        let a = &cfg.artefact;
        let board = Board::new(a.cols, a.rows);
        let points_mm: Vec<[f64; 3]> = (0..a.rows)
            .flat_map(|j| (0..a.cols).map(move |i| board.corner_mm(i, j, a.square_mm)))
            .collect();
        let e = cfg.pose.euler_xyz_arcsec.map(|v| v / ARCSEC_PER_RAD);
        let pose = Pose {
            r: from_euler_xyz(e[0], e[1], e[2]),
            t_mm: Vec3::from(cfg.pose.t_mm),
        };
        let m = Vec3::from(a.mirror_normal);
        let m_a = m / m.norm();
        let n_c = pose.r * m_a;
        if !(n_c.z < -0.05) {
            return Err(McError::Invalid(
                "artefact.mirror_normal: the mirror does not face the camera at the nominal pose".into(),
            ));
        }
        let mut ideal_px = Vec::with_capacity(points_mm.len());
        for p in &points_mm {
            let x_c = pose.transform(&Vec3::from(*p));
            if !(x_c.z > 0.0) {
                return Err(McError::Invalid("pose: artefact points on or behind the camera".into()));
            }
            let uv = cam
                .project(&x_c)
                .map_err(|e| McError::Invalid(format!("camera: projection failed ({e:?})")))?;
            let inside =
                uv.x >= -0.5 && uv.y >= -0.5 && uv.x <= c.width_px as f64 - 0.5 && uv.y <= c.height_px as f64 - 0.5;
            if !inside {
                return Err(McError::Invalid(format!(
                    "pose: corner at ({:.1}, {:.1}) px lies outside the {}x{} image",
                    uv.x, uv.y, c.width_px, c.height_px
                )));
            }
            ideal_px.push([uv.x, uv.y]);
        }
        let sp = &cfg.spot;
        let focal = sp.focal_px.unwrap_or(c.fx);
        let zero = sp.zero_px.unwrap_or([c.cx, c.cy]);
        let mut channel = Autocollimator::new(focal, Vector2::new(zero[0], zero[1]));
        if let Some(c) = sp.coupling {
            channel.coupling = Matrix2::new(c[0][0], c[0][1], c[1][0], c[1][1]);
        }
        if let Some(b) = sp.boresight_rotation_vector_rad {
            channel.boresight = exp_so3(&Vec3::from(b));
        }
        channel
            .validate()
            .map_err(|e| McError::Invalid(format!("spot: invalid autocollimation channel ({e:?})")))?;
        let nominal_spot = channel.spot_from_normal(&n_c).map_err(|e| {
            McError::Invalid(format!(
                "artefact.mirror_normal: the autocollimator sees no spot at the nominal pose ({e:?})"
            ))
        })?;
        if cfg.mc.level == Level::Image {
            let width = sp.airy_first_zero_radius_px.unwrap_or(0.0) + sp.sigma_px();
            let margin = (6.0 * width).max(4.0);
            let (x, y) = (nominal_spot.x, nominal_spot.y);
            if !(x >= margin
                && y >= margin
                && x <= c.width_px as f64 - 1.0 - margin
                && y <= c.height_px as f64 - 1.0 - margin)
            {
                return Err(McError::Invalid(format!(
                    "spot: the autocollimation spot at ({x:.1}, {y:.1}) px is not inside the {}x{} image (margin {margin:.0} px)",
                    c.width_px, c.height_px
                )));
            }
        }
        let u = &cfg.uncertainty;
        let sigmas = Sigmas {
            corner_px: u.corner_sigma_px,
            focal_rel: u.focal_rel_sigma,
            principal_px: u.principal_point_sigma_px,
            distortion: [u.k1_sigma, u.k2_sigma, u.p1_sigma, u.p2_sigma, u.k3_sigma],
            ac_rad: 0.5 * u.autocollimation_u_k2_arcsec / ARCSEC_PER_RAD,
            mirror_rad: u.mirror_normal_sigma_arcsec / ARCSEC_PER_RAD,
            point_mm: 0.5 * u.point_u_k2_um / 1000.0,
            ac_zero_px: u.autocollimator_zero_xy_px(),
            ac_focal_rel: u.autocollimator_focal_rel_sigma,
            ac_coupling: u.autocollimator_coupling_sigma,
            ac_roll_rad: u.autocollimator_roll_sigma_arcsec / ARCSEC_PER_RAD,
            scale_rel: u.square_scale_rel_sigma,
            boresight_rad: u.autocollimator_boresight_sigma_arcsec.map(|v| v / ARCSEC_PER_RAD),
            intrinsics_sqrt: u.intrinsics_sqrt(),
            ac_cal_sqrt: u.autocollimator_sqrt(),
        };
        let mut model = Model {
            cam,
            width_px: c.width_px,
            height_px: c.height_px,
            board,
            square_mm: a.square_mm,
            points_mm,
            pose,
            m_a,
            n_c,
            ideal_px,
            sigmas,
            solver_sigma_px: if sigmas.corner_px > 0.0 { sigmas.corner_px } else { 0.05 },
            solver_sigma_tilt_rad: sigmas.ac_rad,
            channel,
            spot: sp.clone(),
            n_basis: tangent_basis(&n_c),
            m_basis: tangent_basis(&m_a),
            boresight_vector_rad: sp.boresight_rotation_vector_rad.map_or(Vec3::zeros(), Vec3::from),
        };
        let cal = model.calibration_tilt_sigma_rad()?;
        model.solver_sigma_tilt_rad = sigmas.ac_rad.hypot(cal);
        Ok(model)
    }

    /// The larger of the two tilts' standard uncertainties from the calibration inputs alone
    /// (the channel's calibration and the boresight), linearised at the nominal normal by
    /// central differences through the channel geometry (one standard uncertainty per step),
    /// rad.
    pub fn calibration_tilt_sigma_rad(&self) -> Result<f64, McError> {
        let mut var = [0.0f64; 2];
        let mut p = Perturbation::zero(self.n_points());
        // The covariance's unit normals last (one standard uncertainty is 1: a column of `L`).
        let cov = if self.sigmas.ac_cal_sqrt.is_some() { 1.0 } else { 0.0 };
        let inputs = self
            .sigmas
            .ac_cal()
            .into_iter()
            .chain(self.sigmas.boresight_rad)
            .chain([cov; N_AC_COV]);
        for (k, u) in inputs.enumerate() {
            if !(u > 0.0) {
                continue;
            }
            let mut tilt = |h: f64| -> Result<(f64, f64), McError> {
                let set = |p: &mut Perturbation, v: f64| {
                    if k < AC_CAL_INPUTS {
                        p.ac_cal[k] = v;
                    } else if k < AC_CAL_INPUTS + 3 {
                        p.boresight_rad[k - AC_CAL_INPUTS] = v;
                    } else {
                        p.ac_cov_z[k - AC_CAL_INPUTS - 3] = v;
                    }
                };
                set(&mut p, h);
                let n = self.measured_normal(&p);
                set(&mut p, 0.0);
                let n = n.map_err(|e| {
                    McError::Invalid(format!("uncertainty: autocollimator calibration input {k} ± u: {e:?}"))
                })?;
                Ok(tilts_from_normal(&(self.channel.boresight.transpose() * n)))
            };
            let (tp, pp) = tilt(u)?;
            let (tm, pm) = tilt(-u)?;
            var[0] += (0.5 * (tp - tm)).powi(2);
            var[1] += (0.5 * (pp - pm)).powi(2);
        }
        Ok(var[0].max(var[1]).sqrt())
    }

    /// Number of artefact points.
    pub fn n_points(&self) -> usize {
        self.points_mm.len()
    }

    /// The camera the estimators believe in for a given draw.
    pub fn believed_camera(&self, p: &Perturbation) -> Intrinsics {
        let s = 1.0 + p.focal_rel;
        let mut d = [0.0; N_INTRINSICS_COV];
        if let Some(l) = &self.sigmas.intrinsics_sqrt {
            for (i, di) in d.iter_mut().enumerate() {
                *di = (0..N_INTRINSICS_COV).map(|j| l[i][j] * p.intrinsics_z[j]).sum();
            }
        }
        Intrinsics {
            fx: self.cam.fx * s + d[0],
            fy: self.cam.fy * s + d[1],
            cx: self.cam.cx + p.principal_px[0] + d[2],
            cy: self.cam.cy + p.principal_px[1] + d[3],
            k1: self.cam.k1 + p.distortion[0] + d[4],
            k2: self.cam.k2 + p.distortion[1] + d[5],
            p1: self.cam.p1 + p.distortion[2] + d[6],
            p2: self.cam.p2 + p.distortion[3] + d[7],
            k3: self.cam.k3 + p.distortion[4] + d[8],
        }
    }

    /// The true autocollimation channel of a draw: the believed one with the calibration errors
    /// (`f (1 + ε)`, zero `+ d`, coupling `C + [[0, c₁], [c₂, 0]]`, boresight `exp(β + δ)` for
    /// the believed `exp(β)`, roll `ρ` about its axis) and the characterisation error as a
    /// boresight rotation `exp(−w)`,
    /// `w = b₁ a₁ + b₂ a₂` about the tangent basis of the true normal: decoding the true
    /// channel's spot with the believed channel then gives `Rz(−ρ) exp(w) n_c` up to the other
    /// calibration errors — the true normal tilted by exactly the drawn tilts `(a₁, a₂)`.
    pub fn true_channel(&self, p: &Perturbation) -> Autocollimator {
        let (b1, b2) = self.n_basis;
        let w = b1 * p.ac_rad[0] + b2 * p.ac_rad[1];
        let c = &p.ac_cal;
        let mut ch = self.channel;
        ch.focal_px *= 1.0 + c[2];
        ch.zero_px += Vector2::new(c[0], c[1]);
        // Additive, as the coupling's uncertainty is stated (per element); with the identity
        // coupling the same bits as the product `(I + E) C` of before.
        ch.coupling = self.channel.coupling + Matrix2::new(0.0, c[4], c[5], 0.0);
        let b = if p.boresight_rad.iter().all(|v| *v == 0.0) {
            self.channel.boresight
        } else {
            exp_so3(&(self.boresight_vector_rad + Vec3::from(p.boresight_rad)))
        };
        ch.boresight = exp_so3(&(-w)) * b * exp_so3(&Vec3::new(0.0, 0.0, c[3]));
        if let Some(l) = &self.sigmas.ac_cal_sqrt {
            // The covariance's draw `L z` on focal_px, zero_x_px, zero_y_px, coupling_00, _01,
            // _10, with coupling_11 keeping the coupling's determinant (as
            // `acvision::budget`'s step of the same covariance).
            let d: [f64; N_AC_COV] = core::array::from_fn(|i| (0..N_AC_COV).map(|j| l[i][j] * p.ac_cov_z[j]).sum());
            let det = ch.coupling.determinant();
            ch.focal_px += d[0];
            ch.zero_px += Vector2::new(d[1], d[2]);
            ch.coupling[(0, 0)] += d[3];
            ch.coupling[(0, 1)] += d[4];
            ch.coupling[(1, 0)] += d[5];
            ch.coupling[(1, 1)] = (det + ch.coupling[(0, 1)] * ch.coupling[(1, 0)]) / ch.coupling[(0, 0)];
        }
        ch
    }

    /// The measured mirror normal in the camera frame at the point level: the ideal spot of the
    /// true normal through the true channel ([`Model::true_channel`],
    /// `Autocollimator::spot_from_normal`), decoded by the believed channel
    /// (`Autocollimator::normal_from_spot`, the call `Spot::mirror` makes).
    pub fn measured_normal(&self, p: &Perturbation) -> Result<Vec3, AutocollimationError> {
        let spot = self.true_channel(p).spot_from_normal(&self.n_c)?;
        Ok(self.channel.normal_from_spot(&spot)?.0)
    }

    /// The calibrated mirror normal in the artefact frame.
    pub fn believed_mirror(&self, p: &Perturbation) -> Vec3 {
        let (c1, c2) = self.m_basis;
        exp_so3(&(c1 * p.mirror_rad[0] + c2 * p.mirror_rad[1])) * self.m_a
    }

    /// One scalar input of the model by flat index (see [`Perturbation::component_mut`]), with
    /// its standard uncertainty and group; `None` past the end.
    pub fn input(&self, k: usize) -> Option<(Group, f64)> {
        let n = self.n_points();
        let s = &self.sigmas;
        let mut k = k;
        if k < 2 * n {
            return Some((Group::Corners, s.corner_px));
        }
        k -= 2 * n;
        if k < 8 {
            let u = match k {
                0 => s.focal_rel,
                1 | 2 => s.principal_px,
                _ => s.distortion[k - 3],
            };
            return Some((Group::Intrinsics, u));
        }
        k -= 8;
        if k < 2 {
            return Some((Group::Autocollimation, s.ac_rad));
        }
        k -= 2;
        if k < 2 {
            return Some((Group::Mirror, s.mirror_rad));
        }
        k -= 2;
        if k < 3 * n {
            return Some((Group::Artefact, s.point_mm));
        }
        k -= 3 * n;
        if k < AC_CAL_INPUTS {
            return Some((Group::AutocollimatorCalibration, s.ac_cal()[k]));
        }
        k -= AC_CAL_INPUTS;
        if k < N_INTRINSICS_COV {
            // A unit normal: one standard uncertainty is 1 (its effect is the column of `L`).
            return Some((Group::Intrinsics, if s.intrinsics_sqrt.is_some() { 1.0 } else { 0.0 }));
        }
        k -= N_INTRINSICS_COV;
        if k == 0 {
            return Some((Group::SquareScale, s.scale_rel));
        }
        k -= 1;
        if k < 3 {
            return Some((Group::Boresight, s.boresight_rad[k]));
        }
        k -= 3;
        if k < N_AC_COV {
            // A unit normal, as the intrinsics covariance's.
            return Some((
                Group::AutocollimatorCalibration,
                if s.ac_cal_sqrt.is_some() { 1.0 } else { 0.0 },
            ));
        }
        None
    }
}

/// One draw of every input, as deviations from the nominal values.
#[derive(Clone, Debug, PartialEq)]
pub struct Perturbation {
    /// Corner noise per point, px.
    pub pixel_px: Vec<[f64; 2]>,
    /// Relative focal error.
    pub focal_rel: f64,
    /// Principal point error, px.
    pub principal_px: [f64; 2],
    /// `k1, k2, p1, p2, k3` errors.
    pub distortion: [f64; 5],
    /// Autocollimation tilt errors, rad.
    pub ac_rad: [f64; 2],
    /// Mirror-normal calibration errors, rad.
    pub mirror_rad: [f64; 2],
    /// Artefact point calibration errors, mm.
    pub point_mm: Vec<[f64; 3]>,
    /// Autocollimator calibration errors ([`AC_CAL_INPUTS`] order: zero x, y px, relative focal,
    /// roll rad, coupling (0, 1), (1, 0)).
    pub ac_cal: [f64; AC_CAL_INPUTS],
    /// The nine unit normals `z` of a full intrinsics covariance (the camera believed is moved
    /// by `L z`, [`Sigmas::intrinsics_sqrt`]); zero without one.
    pub intrinsics_z: [f64; N_INTRINSICS_COV],
    /// Relative scale error of the believed board.
    pub scale_rel: f64,
    /// The boresight's rotation-vector error (true minus believed), rad.
    pub boresight_rad: [f64; 3],
    /// The six unit normals `z` of a full autocollimator covariance (the true channel is moved
    /// by `L z`, [`Sigmas::ac_cal_sqrt`]); zero without one.
    pub ac_cov_z: [f64; N_AC_COV],
}

impl Perturbation {
    /// All inputs at their nominal values.
    pub fn zero(n_points: usize) -> Self {
        Perturbation {
            pixel_px: vec![[0.0; 2]; n_points],
            focal_rel: 0.0,
            principal_px: [0.0; 2],
            distortion: [0.0; 5],
            ac_rad: [0.0; 2],
            mirror_rad: [0.0; 2],
            point_mm: vec![[0.0; 3]; n_points],
            ac_cal: [0.0; AC_CAL_INPUTS],
            intrinsics_z: [0.0; N_INTRINSICS_COV],
            scale_rel: 0.0,
            boresight_rad: [0.0; 3],
            ac_cov_z: [0.0; N_AC_COV],
        }
    }

    /// Number of scalar inputs for `n_points` points.
    pub fn len(n_points: usize) -> usize {
        2 * n_points + 8 + 2 + 2 + 3 * n_points + AC_CAL_INPUTS + N_INTRINSICS_COV + 1 + 3 + N_AC_COV
    }

    /// The scalar input `k` in the order corners (u, v per point), focal, cx, cy, k1, k2, p1,
    /// p2, k3, autocollimation (2), mirror (2), points (x, y, z per point), autocollimator
    /// calibration ([`AC_CAL_INPUTS`]), the full-covariance intrinsics' unit normals
    /// ([`N_INTRINSICS_COV`]), the board's scale, the boresight (3), the full-covariance
    /// autocollimator calibration's unit normals ([`N_AC_COV`]).
    pub fn component_mut(&mut self, k: usize) -> Option<&mut f64> {
        let n = self.pixel_px.len();
        let mut k = k;
        if k < 2 * n {
            return Some(&mut self.pixel_px[k / 2][k % 2]);
        }
        k -= 2 * n;
        if k < 8 {
            return Some(match k {
                0 => &mut self.focal_rel,
                1 | 2 => &mut self.principal_px[k - 1],
                _ => &mut self.distortion[k - 3],
            });
        }
        k -= 8;
        if k < 2 {
            return Some(&mut self.ac_rad[k]);
        }
        k -= 2;
        if k < 2 {
            return Some(&mut self.mirror_rad[k]);
        }
        k -= 2;
        if k < 3 * n {
            return Some(&mut self.point_mm[k / 3][k % 3]);
        }
        k -= 3 * n;
        if k < AC_CAL_INPUTS {
            return Some(&mut self.ac_cal[k]);
        }
        k -= AC_CAL_INPUTS;
        if k < N_INTRINSICS_COV {
            return Some(&mut self.intrinsics_z[k]);
        }
        k -= N_INTRINSICS_COV;
        if k == 0 {
            return Some(&mut self.scale_rel);
        }
        k -= 1;
        if k < 3 {
            return Some(&mut self.boresight_rad[k]);
        }
        k -= 3;
        if k < N_AC_COV {
            return Some(&mut self.ac_cov_z[k]);
        }
        None
    }

    /// Draw every input of the `active` groups for trial `trial`: each group has its own ChaCha8
    /// stream, `seed` with stream `8 · trial + group`, so a trial's draw depends on nothing but
    /// `(seed, trial)` — not on the thread that runs it nor on which other groups are active.
    pub fn sample(model: &Model, seed: u64, trial: u64, active: &[Group]) -> Self {
        let mut p = Perturbation::zero(model.n_points());
        p.resample(model, seed, trial, active);
        p
    }

    /// [`Perturbation::sample`] into an existing draw (no allocation).
    pub fn resample(&mut self, model: &Model, seed: u64, trial: u64, active: &[Group]) {
        let s = &model.sigmas;
        let rng_for = |g: Group| {
            let mut r = ChaCha8Rng::seed_from_u64(seed);
            r.set_stream(trial.wrapping_mul(8).wrapping_add(g.index()));
            r
        };
        let on = |g: Group| active.contains(&g) && s.active(g);
        let normal = |r: &mut ChaCha8Rng| -> f64 { StandardNormal.sample(r) };
        if on(Group::Corners) {
            let mut r = rng_for(Group::Corners);
            for q in &mut self.pixel_px {
                q[0] = s.corner_px * normal(&mut r);
                q[1] = s.corner_px * normal(&mut r);
            }
        } else {
            self.pixel_px.iter_mut().for_each(|q| *q = [0.0; 2]);
        }
        if on(Group::Intrinsics) {
            let mut r = rng_for(Group::Intrinsics);
            self.focal_rel = s.focal_rel * normal(&mut r);
            self.principal_px = [s.principal_px * normal(&mut r), s.principal_px * normal(&mut r)];
            for (d, sd) in self.distortion.iter_mut().zip(s.distortion) {
                *d = sd * normal(&mut r);
            }
            // Drawn after the scalar inputs from the same stream: without a covariance the
            // stream, and every earlier draw, is what it was.
            if s.intrinsics_sqrt.is_some() {
                for z in &mut self.intrinsics_z {
                    *z = normal(&mut r);
                }
            } else {
                self.intrinsics_z = [0.0; N_INTRINSICS_COV];
            }
        } else {
            self.focal_rel = 0.0;
            self.principal_px = [0.0; 2];
            self.distortion = [0.0; 5];
            self.intrinsics_z = [0.0; N_INTRINSICS_COV];
        }
        self.ac_rad = if on(Group::Autocollimation) {
            let mut r = rng_for(Group::Autocollimation);
            [s.ac_rad * normal(&mut r), s.ac_rad * normal(&mut r)]
        } else {
            [0.0; 2]
        };
        self.mirror_rad = if on(Group::Mirror) {
            let mut r = rng_for(Group::Mirror);
            [s.mirror_rad * normal(&mut r), s.mirror_rad * normal(&mut r)]
        } else {
            [0.0; 2]
        };
        if on(Group::Artefact) {
            let mut r = rng_for(Group::Artefact);
            for q in &mut self.point_mm {
                for v in q.iter_mut() {
                    *v = s.point_mm * normal(&mut r);
                }
            }
        } else {
            self.point_mm.iter_mut().for_each(|q| *q = [0.0; 3]);
        }
        if on(Group::AutocollimatorCalibration) {
            let mut r = rng_for(Group::AutocollimatorCalibration);
            for (v, sv) in self.ac_cal.iter_mut().zip(s.ac_cal()) {
                *v = sv * normal(&mut r);
            }
            // Drawn after the scalar inputs from the same stream: without a covariance the
            // stream, and every earlier draw, is what it was.
            if s.ac_cal_sqrt.is_some() {
                for z in &mut self.ac_cov_z {
                    *z = normal(&mut r);
                }
            } else {
                self.ac_cov_z = [0.0; N_AC_COV];
            }
        } else {
            self.ac_cal = [0.0; AC_CAL_INPUTS];
            self.ac_cov_z = [0.0; N_AC_COV];
        }
        // Groups added later draw from streams of their own (6 and 7), so every earlier
        // group's draws are what they were.
        self.scale_rel = if on(Group::SquareScale) {
            s.scale_rel * normal(&mut rng_for(Group::SquareScale))
        } else {
            0.0
        };
        self.boresight_rad = if on(Group::Boresight) {
            let mut r = rng_for(Group::Boresight);
            let b = s.boresight_rad;
            [b[0] * normal(&mut r), b[1] * normal(&mut r), b[2] * normal(&mut r)]
        } else {
            [0.0; 3]
        };
    }
}
