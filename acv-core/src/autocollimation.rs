//! Autocollimation geometry: where the returned spot falls for a given mirror normal, and the
//! mirror normal (and tilts) for a measured spot.
//!
//! The channel works at infinity focus: the LED beam leaves along the channel's `+z` axis, the
//! mirror reflects it, and the camera images the returned parallel bundle as a spot whose
//! position depends only on the bundle's direction — never on the mirror's position, which is
//! what makes the tilt measurement immune to translation. With `d = (0, 0, 1)` the outgoing
//! direction and `u` the direction towards the apparent source of the returned bundle (the ray
//! the spot's pixel looks along), the law of reflection makes the mirror normal the bisector:
//!
//! ```text
//! n = -(d + u) / ‖d + u‖,      u = normalise((x - x0) / f, (y - y0) / f, 1)
//! ```
//!
//! (`n` points out of the mirror, towards the instrument, so a square mirror has `n = (0, 0, -1)`).
//! The spot offset from zero is first corrected by an optional 2×2 matrix (scale and cross
//! coupling found in characterisation against an angle generator), and the normal is finally
//! rotated by an optional boresight rotation into the photogrammetry camera frame.
//!
//! The paper's small-angle form `theta = dx / (2 f)`, `psi = dy / (2 f)` is available through
//! [`small_angle_tilts`] for comparison; the exact tilts are `theta = atan2(-n_x, -n_z)` and
//! `psi = atan2(-n_y, -n_z)` (see [`crate::conventions`]). The two differ by about
//! `4θ³/3` — 0.2 arcsec at a 0.5° tilt, 12 arcsec at 2°.

use nalgebra::{Matrix2, Matrix2x3, Matrix3x2, Vector2};

use crate::math::{Mat3, Vec3, abs, all_finite, atan2, norm3, sqrt};

/// Why an autocollimation computation failed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum AutocollimationError {
    /// A parameter or input is NaN or infinite.
    NonFinite,
    /// The focal length is not strictly positive.
    NonPositiveFocal,
    /// The coupling matrix is singular.
    SingularCoupling,
    /// The boresight matrix is not a rotation.
    InvalidBoresight,
    /// The normal has zero length.
    ZeroNormal,
    /// The mirror normal faces away from the instrument (`n_z >= 0` in the channel frame): no
    /// light can come back.
    FacesAway,
    /// The returned beam misses the lens (mirror tilt of 45° or more).
    OutOfRange,
}

impl core::fmt::Display for AutocollimationError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        use AutocollimationError::*;
        f.write_str(match self {
            NonFinite => "an autocollimation parameter or input is NaN or infinite",
            NonPositiveFocal => "the autocollimation focal length must be > 0",
            SingularCoupling => "the autocollimation coupling matrix is singular",
            InvalidBoresight => "the boresight matrix is not a rotation",
            ZeroNormal => "the mirror normal has zero length",
            FacesAway => "the mirror normal faces away from the instrument",
            OutOfRange => "the returned beam misses the lens (mirror tilt of 45° or more)",
        })
    }
}

impl core::error::Error for AutocollimationError {}

/// Parameters of the autocollimation channel.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Autocollimator {
    /// Focal length of the infinity-focus channel, px.
    pub focal_px: f64,
    /// Spot position for a mirror square to the beam, px.
    pub zero_px: Vector2<f64>,
    /// Correction applied to the raw spot offset: `offset = coupling · (spot - zero)`
    /// (identity when uncharacterised).
    pub coupling: Matrix2<f64>,
    /// Rotation from the channel frame into the photogrammetry camera frame (identity when the
    /// two share their axes).
    pub boresight: Mat3,
}

impl Autocollimator {
    /// A channel with the given focal length and zero, no coupling correction and no boresight.
    pub fn new(focal_px: f64, zero_px: Vector2<f64>) -> Self {
        Autocollimator {
            focal_px,
            zero_px,
            coupling: Matrix2::identity(),
            boresight: Mat3::identity(),
        }
    }

    /// Check every parameter.
    pub fn validate(&self) -> Result<(), AutocollimationError> {
        if !(self.focal_px.is_finite()
            && all_finite(self.zero_px.as_slice())
            && all_finite(self.coupling.as_slice())
            && all_finite(self.boresight.as_slice()))
        {
            return Err(AutocollimationError::NonFinite);
        }
        if self.focal_px <= 0.0 {
            return Err(AutocollimationError::NonPositiveFocal);
        }
        if abs(self.coupling.determinant()) < 1e-12 {
            return Err(AutocollimationError::SingularCoupling);
        }
        let b = &self.boresight;
        let ortho = (b.transpose() * b - Mat3::identity()).amax();
        if ortho > 1e-9 || b.determinant() <= 0.0 {
            return Err(AutocollimationError::InvalidBoresight);
        }
        Ok(())
    }

    /// Mirror normal in the **camera** frame from the spot centre (px), with
    /// `∂n/∂(x, y)` for propagating the spot-centre uncertainty.
    pub fn normal_from_spot(&self, spot_px: &Vector2<f64>) -> Result<(Vec3, Matrix2x3<f64>), AutocollimationError> {
        self.validate()?;
        if !all_finite(spot_px.as_slice()) {
            return Err(AutocollimationError::NonFinite);
        }
        let off = self.coupling * (spot_px - self.zero_px);
        let f = self.focal_px;
        let (a, b) = (off.x / f, off.y / f);
        let q = Vec3::new(a, b, 1.0);
        let nq = norm3(&q);
        let u = q / nq;
        let s = Vec3::z() + u;
        let ns = norm3(&s);
        let n_ch = -(s / ns);
        // Jacobian: n = -s/|s|, s = d + q/|q|; dq/d(x,y) = [coupling; 0]/f.
        let dn_ds = -(Mat3::identity() - s * s.transpose() / (ns * ns)) / ns;
        let du_dq = (Mat3::identity() - u * u.transpose()) / nq;
        let mut dq = nalgebra::Matrix3x2::zeros();
        dq.fixed_view_mut::<2, 2>(0, 0).copy_from(&(self.coupling / f));
        let j = self.boresight * dn_ds * du_dq * dq;
        Ok((self.boresight * n_ch, j.transpose()))
    }

    /// Spot centre (px) at which a mirror with normal `n_camera` (camera frame) returns the beam.
    pub fn spot_from_normal(&self, n_camera: &Vec3) -> Result<Vector2<f64>, AutocollimationError> {
        self.validate()?;
        if !all_finite(n_camera.as_slice()) {
            return Err(AutocollimationError::NonFinite);
        }
        let nn = norm3(n_camera);
        if nn == 0.0 {
            return Err(AutocollimationError::ZeroNormal);
        }
        let n = self.boresight.transpose() * (n_camera / nn);
        if !(n.z < 0.0) {
            return Err(AutocollimationError::FacesAway);
        }
        // u = -r, r = d - 2 (d·n) n  =>  u = 2 n_z n - d.
        let u = n * (2.0 * n.z) - Vec3::z();
        if !(u.z > 1e-9) {
            return Err(AutocollimationError::OutOfRange);
        }
        let off = Vector2::new(u.x / u.z, u.y / u.z) * self.focal_px;
        let inv = self
            .coupling
            .try_inverse()
            .ok_or(AutocollimationError::SingularCoupling)?;
        Ok(self.zero_px + inv * off)
    }

    /// The mirror as this channel reads it from a spot centre `centre_px` (px) with covariance
    /// `centre_cov` (px²): the normal in the camera frame and the exact tilts, with their
    /// uncertainties propagated to first order through [`Autocollimator::normal_from_spot`]'s
    /// Jacobian. The channel, not the spot, owns this geometry: the spot finder only measures a
    /// centre and how well it knows it.
    pub fn reading(
        &self,
        centre_px: &Vector2<f64>,
        centre_cov: &Matrix2<f64>,
    ) -> Result<MirrorReading, AutocollimationError> {
        let cov = *centre_cov;
        let (n_cam, j) = self.normal_from_spot(centre_px)?;
        // j is ∂n/∂(x, y) transposed (2 × 3).
        let jn: Matrix3x2<f64> = j.transpose();
        let cov_n: Mat3 = jn * cov * jn.transpose();
        let bt = self.boresight.transpose();
        let n = bt * n_cam;
        let jn_ch = bt * jn;
        // θ = atan2(-n_x, -n_z), ψ = atan2(-n_y, -n_z): dθ = (n_z dn_x − n_x dn_z) / (n_x² + n_z²).
        let dt = Vec3::new(n.z, 0.0, -n.x) / (n.x * n.x + n.z * n.z);
        let dp = Vec3::new(0.0, n.z, -n.y) / (n.y * n.y + n.z * n.z);
        let mut jt = Matrix2x3::zeros();
        jt.set_row(0, &dt.transpose());
        jt.set_row(1, &dp.transpose());
        let j_tilt = jt * jn_ch;
        let cov_t = j_tilt * cov * j_tilt.transpose();
        let (theta, psi) = tilts_from_normal(&n);
        let s = |v: f64| if v >= 0.0 { sqrt(v) } else { f64::NAN };
        Ok(MirrorReading {
            normal_camera: n_cam,
            normal_covariance: (cov_n + cov_n.transpose()) * 0.5,
            theta_rad: theta,
            psi_rad: psi,
            sigma_theta_rad: s(cov_t[(0, 0)]),
            sigma_psi_rad: s(cov_t[(1, 1)]),
            tilt_covariance: (cov_t + cov_t.transpose()) * 0.5,
        })
    }
}

/// The mirror as the autocollimation channel reads it from one spot ([`Autocollimator::reading`]):
/// what the sequence and the Monte Carlo twin turn into the resection's tilt constraint.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MirrorReading {
    /// Unit mirror normal in the camera frame (boresight applied).
    pub normal_camera: Vec3,
    /// Its covariance (rank 2: the normal stays unit), 1.
    pub normal_covariance: Mat3,
    /// Exact tilt about the channel's `+y`, rad ([`crate::conventions`]).
    pub theta_rad: f64,
    /// Exact tilt about the channel's `-x`, rad.
    pub psi_rad: f64,
    /// Standard uncertainty of `theta`, rad.
    pub sigma_theta_rad: f64,
    /// Standard uncertainty of `psi`, rad.
    pub sigma_psi_rad: f64,
    /// Covariance of `(theta, psi)`, rad².
    pub tilt_covariance: Matrix2<f64>,
}

/// Exact tilts `(theta, psi)` in radians of a mirror normal given in the channel's frame:
/// `theta = atan2(-n_x, -n_z)` (rotation about `+y`), `psi = atan2(-n_y, -n_z)` (rotation about
/// `-x`). Both are zero for `n = (0, 0, -1)`.
pub fn tilts_from_normal(n: &Vec3) -> (f64, f64) {
    (atan2(-n.x, -n.z), atan2(-n.y, -n.z))
}

/// The unit normal with the given exact tilts (inverse of [`tilts_from_normal`]).
pub fn normal_from_tilts(theta_rad: f64, psi_rad: f64) -> Vec3 {
    let v = Vec3::new(-libm::tan(theta_rad), -libm::tan(psi_rad), -1.0);
    v / norm3(&v)
}

/// The paper's small-angle tilts: `theta = dx / (2 f)`, `psi = dy / (2 f)` (equations 1 and 2),
/// from the corrected spot offset `(dx, dy)` in px.
pub fn small_angle_tilts(offset_px: &Vector2<f64>, focal_px: f64) -> (f64, f64) {
    (offset_px.x / (2.0 * focal_px), offset_px.y / (2.0 * focal_px))
}
