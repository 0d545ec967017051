//! The measurement model's inputs: the nominal (true) world built from the config, the input
//! groups with their standard uncertainties, and one trial's draw of every input.
//!
//! Truth and belief are kept apart the way a real measurement has them: the world is the
//! nominal camera, the nominal artefact points, the nominal mirror normal and pose; the
//! estimators are handed what the instrument *believes* — a calibrated camera, calibrated points
//! and mirror normal that differ from the truth by their calibration errors — together with
//! the measured pixels (truth projected through the true camera, plus corner noise) and the
//! measured mirror normal (the true one tilted by the autocollimator's error).

use acv_core::camera::Intrinsics;
use acv_core::chessboard::Board;
use acv_core::conventions::ARCSEC_PER_RAD;
use acv_core::math::{Vec3, tangent_basis};
use acv_core::pose::Pose;
use acv_core::rotation::{exp_so3, from_euler_xyz};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use super::McError;
use super::config::SimConfig;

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
}

impl Group {
    /// All groups in report order.
    pub const ALL: [Group; 5] = [
        Group::Corners,
        Group::Intrinsics,
        Group::Autocollimation,
        Group::Mirror,
        Group::Artefact,
    ];

    /// Key in reports.
    pub fn key(self) -> &'static str {
        match self {
            Group::Corners => "corners",
            Group::Intrinsics => "intrinsics",
            Group::Autocollimation => "autocollimation",
            Group::Mirror => "mirror",
            Group::Artefact => "artefact",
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
}

impl Sigmas {
    /// True when the group has any non-zero uncertainty.
    pub fn active(&self, g: Group) -> bool {
        match g {
            Group::Corners => self.corner_px > 0.0,
            Group::Intrinsics => {
                self.focal_rel > 0.0 || self.principal_px > 0.0 || self.distortion.iter().any(|s| *s > 0.0)
            }
            Group::Autocollimation => self.ac_rad > 0.0,
            Group::Mirror => self.mirror_rad > 0.0,
            Group::Artefact => self.point_mm > 0.0,
        }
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
    /// `sigma_tilt_rad` the constrained estimators are told (the autocollimator's standard
    /// uncertainty).
    pub solver_sigma_tilt_rad: f64,
    /// Tilt directions of the measured normal (`tangent_basis(n_c)`).
    pub n_basis: (Vec3, Vec3),
    /// Tilt directions of the calibrated mirror normal (`tangent_basis(m_a)`).
    pub m_basis: (Vec3, Vec3),
}

impl Model {
    /// Build and check the nominal world: every point in front of the camera and inside the
    /// image, the mirror facing the camera.
    pub fn new(cfg: &SimConfig) -> Result<Self, McError> {
        let c = &cfg.camera;
        let cam = Intrinsics {
            fx: c.fx,
            fy: c.fy,
            cx: c.cx,
            cy: c.cy,
            k1: c.k1,
            k2: c.k2,
            p1: c.p1,
            p2: c.p2,
            k3: c.k3,
        };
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
        let u = &cfg.uncertainty;
        let sigmas = Sigmas {
            corner_px: u.corner_sigma_px,
            focal_rel: u.focal_rel_sigma,
            principal_px: u.principal_point_sigma_px,
            distortion: [u.k1_sigma, u.k2_sigma, u.p1_sigma, u.p2_sigma, u.k3_sigma],
            ac_rad: 0.5 * u.autocollimation_u_k2_arcsec / ARCSEC_PER_RAD,
            mirror_rad: u.mirror_normal_sigma_arcsec / ARCSEC_PER_RAD,
            point_mm: 0.5 * u.point_u_k2_um / 1000.0,
        };
        Ok(Model {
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
            n_basis: tangent_basis(&n_c),
            m_basis: tangent_basis(&m_a),
        })
    }

    /// Number of artefact points.
    pub fn n_points(&self) -> usize {
        self.points_mm.len()
    }

    /// The camera the estimators believe in for a given draw.
    pub fn believed_camera(&self, p: &Perturbation) -> Intrinsics {
        let s = 1.0 + p.focal_rel;
        Intrinsics {
            fx: self.cam.fx * s,
            fy: self.cam.fy * s,
            cx: self.cam.cx + p.principal_px[0],
            cy: self.cam.cy + p.principal_px[1],
            k1: self.cam.k1 + p.distortion[0],
            k2: self.cam.k2 + p.distortion[1],
            p1: self.cam.p1 + p.distortion[2],
            p2: self.cam.p2 + p.distortion[3],
            k3: self.cam.k3 + p.distortion[4],
        }
    }

    /// The measured mirror normal in the camera frame: the true one tilted by the
    /// autocollimator's error about its two tangent directions.
    pub fn measured_normal(&self, p: &Perturbation) -> Vec3 {
        let (b1, b2) = self.n_basis;
        exp_so3(&(b1 * p.ac_rad[0] + b2 * p.ac_rad[1])) * self.n_c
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
        }
    }

    /// Number of scalar inputs for `n_points` points.
    pub fn len(n_points: usize) -> usize {
        2 * n_points + 8 + 2 + 2 + 3 * n_points
    }

    /// The scalar input `k` in the order corners (u, v per point), focal, cx, cy, k1, k2, p1,
    /// p2, k3, autocollimation (2), mirror (2), points (x, y, z per point).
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
        } else {
            self.focal_rel = 0.0;
            self.principal_px = [0.0; 2];
            self.distortion = [0.0; 5];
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
    }
}
