//! The rigid transform between the artefact and the camera.

use crate::math::{Mat3, Vec3, all_finite};
use crate::rotation::{exp_so3, log_so3};

/// A rigid transform `X_c = R · X_a + t` (see [`crate::conventions`]): `r` rotates artefact
/// axes into camera axes, `t_mm` is the artefact origin in the camera frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    /// Rotation artefact → camera (orthonormal, det +1).
    pub r: Mat3,
    /// Artefact origin in the camera frame, mm.
    pub t_mm: Vec3,
}

impl Pose {
    /// The identity transform.
    pub fn identity() -> Self {
        Pose {
            r: Mat3::identity(),
            t_mm: Vec3::zeros(),
        }
    }

    /// Pose from a rotation vector (rad) and a translation (mm).
    pub fn from_rotation_vector(w_rad: &Vec3, t_mm: &Vec3) -> Self {
        Pose {
            r: exp_so3(w_rad),
            t_mm: *t_mm,
        }
    }

    /// The rotation vector of `r`.
    pub fn rotation_vector(&self) -> Vec3 {
        log_so3(&self.r)
    }

    /// Map an artefact point into the camera frame.
    #[inline]
    pub fn transform(&self, x_a: &Vec3) -> Vec3 {
        self.r * x_a + self.t_mm
    }

    /// `self ∘ other`: first `other`, then `self` (`X ↦ R_s (R_o X + t_o) + t_s`).
    pub fn compose(&self, other: &Pose) -> Pose {
        Pose {
            r: self.r * other.r,
            t_mm: self.r * other.t_mm + self.t_mm,
        }
    }

    /// The inverse transform (camera → artefact).
    pub fn inverse(&self) -> Pose {
        let rt = self.r.transpose();
        Pose {
            r: rt,
            t_mm: -(rt * self.t_mm),
        }
    }

    /// The camera's projection centre in the artefact frame, `C = -Rᵀ t` (mm): the position part
    /// of the photogrammetric exterior orientation.
    pub fn camera_centre_mm(&self) -> Vec3 {
        -(self.r.transpose() * self.t_mm)
    }

    /// Apply a left perturbation: rotation `exp([δ]×) · R` and translation `t + dt`
    /// (`delta = [dt_mm; δ_rad]`, the order of frame A).
    pub fn perturbed(&self, dt_mm: &Vec3, drot_rad: &Vec3) -> Pose {
        Pose {
            r: exp_so3(drot_rad) * self.r,
            t_mm: self.t_mm + dt_mm,
        }
    }

    /// True when every entry is finite.
    pub fn is_finite(&self) -> bool {
        all_finite(self.r.as_slice()) && all_finite(self.t_mm.as_slice())
    }
}
