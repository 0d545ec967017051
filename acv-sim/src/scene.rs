//! Scene descriptions: plain serde structs that say everything a frame depends on (and are
//! written back verbatim into the truth JSON).

use acv_core::autocollimation::Autocollimator;
use acv_core::camera::Camera;
use acv_core::math::{Mat3, Vec3};
use acv_core::nalgebra::{Matrix2, Vector2};
use acv_core::pose::Pose;
use acv_core::rotation::exp_so3;
use serde::{Deserialize, Serialize};

use crate::SimError;

/// The camera of a scene: the core's [`Camera`] (sensor size and OpenCV-compatible intrinsics,
/// pixel centres at integer coordinates, see `acv_core::conventions`). In a scene file it is
/// the flat object `{width, height, fx, fy, cx, cy, k1, k2, p1, p2, k3}` (distortion terms
/// default to 0), which is the core type's `serde` form.
pub type CameraSpec = Camera;

/// Check a scene's camera: an image size the renderer handles and valid intrinsics.
pub(crate) fn validate_camera(c: &Camera) -> Result<(), SimError> {
    if c.width == 0 || c.height == 0 || c.width > 65_536 || c.height > 65_536 {
        return Err(SimError::Invalid("image size must be 1..=65536 px per side"));
    }
    c.intrinsics
        .validate()
        .map_err(|_| SimError::Invalid("intrinsics must be finite with positive focal lengths"))
}

/// A pose `X_c = R X_a + t` as a rotation vector (rad) and a translation (mm).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PoseSpec {
    /// Rotation vector (axis × angle) of `R`, rad.
    pub rotation_vector_rad: [f64; 3],
    /// Translation `t` (the artefact origin in the camera frame), mm.
    pub translation_mm: [f64; 3],
}

impl PoseSpec {
    /// The core's pose.
    pub fn pose(&self) -> Pose {
        Pose::from_rotation_vector(&Vec3::from(self.rotation_vector_rad), &Vec3::from(self.translation_mm))
    }

    /// A board facing the camera squarely at distance `z_mm` on the optical axis.
    pub fn facing(z_mm: f64) -> Self {
        PoseSpec {
            rotation_vector_rad: [0.0; 3],
            translation_mm: [0.0, 0.0, z_mm],
        }
    }
}

/// The chessboard (pinned convention, see `acv_core::conventions`): `cols × rows` inner
/// corners, `(cols + 1) × (rows + 1)` squares, square `(0, 0)` black, inner corner `(i, j)` at
/// `((i − (cols−1)/2)·s, (j − (rows−1)/2)·s, 0)`, printed on a white plate that extends
/// `margin_mm` beyond the outer squares.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Board {
    /// Inner corners along `x` (`i = 0..cols`).
    pub cols: u32,
    /// Inner corners along `y` (`j = 0..rows`).
    pub rows: u32,
    /// Square size `s`, mm.
    pub square_mm: f64,
    /// White margin around the outer squares, mm (one square by default).
    pub margin_mm: f64,
    /// Reflectance of the white squares and the margin (fraction of `exposure_e`).
    pub white: f64,
    /// Reflectance of the black squares.
    pub black: f64,
}

impl Board {
    /// A board with a one-square margin, white 0.9 and black 0.05.
    pub fn new(cols: u32, rows: u32, square_mm: f64) -> Self {
        Board {
            cols,
            rows,
            square_mm,
            margin_mm: square_mm,
            white: 0.9,
            black: 0.05,
        }
    }

    /// Artefact-frame position of inner corner `(i, j)` (mm). `i = -1` and `i = cols` give the
    /// outer edges of the checker area (likewise `j`).
    pub fn corner_mm(&self, i: i64, j: i64) -> [f64; 2] {
        [self.line_x(i), self.line_y(j)]
    }

    pub(crate) fn line_x(&self, i: i64) -> f64 {
        (i as f64 - (self.cols as f64 - 1.0) / 2.0) * self.square_mm
    }

    pub(crate) fn line_y(&self, j: i64) -> f64 {
        (j as f64 - (self.rows as f64 - 1.0) / 2.0) * self.square_mm
    }

    /// The plate (checker area plus margin) as `[x0, x1, y0, y1]`, mm.
    pub fn plate_mm(&self) -> [f64; 4] {
        [
            self.line_x(-1) - self.margin_mm,
            self.line_x(self.cols as i64) + self.margin_mm,
            self.line_y(-1) - self.margin_mm,
            self.line_y(self.rows as i64) + self.margin_mm,
        ]
    }

    pub(crate) fn validate(&self) -> Result<(), SimError> {
        if self.cols < 1 || self.rows < 1 || self.cols > 1000 || self.rows > 1000 {
            return Err(SimError::Invalid("board needs 1..=1000 inner corners per side"));
        }
        if !(self.square_mm > 0.0 && self.square_mm.is_finite()) {
            return Err(SimError::Invalid("square_mm must be positive"));
        }
        if !(self.margin_mm >= 0.0 && self.margin_mm.is_finite()) {
            return Err(SimError::Invalid("margin_mm must be >= 0"));
        }
        check_level(self.white, "white")?;
        check_level(self.black, "black")
    }
}

fn check_level(x: f64, _what: &'static str) -> Result<(), SimError> {
    if x.is_finite() && x >= 0.0 {
        Ok(())
    } else {
        Err(SimError::Invalid("reflectances must be finite and >= 0"))
    }
}

/// An axis-aligned rectangle in the artefact plane `z = 0`, drawn over everything before it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Patch {
    /// Centre `(x, y)` in the artefact frame, mm.
    pub centre_mm: [f64; 2],
    /// Full size `(width along x, height along y)`, mm.
    pub size_mm: [f64; 2],
    /// Reflectance (fraction of `exposure_e`).
    pub reflectance: f64,
}

impl Patch {
    pub(crate) fn rect(&self) -> [f64; 4] {
        [
            self.centre_mm[0] - 0.5 * self.size_mm[0],
            self.centre_mm[0] + 0.5 * self.size_mm[0],
            self.centre_mm[1] - 0.5 * self.size_mm[1],
            self.centre_mm[1] + 0.5 * self.size_mm[1],
        ]
    }

    /// A disc of `radius_mm` about `centre_mm` (artefact frame) as `strips` abutting rectangles
    /// of equal height, each as wide as the disc's chord at its middle: the renderer integrates
    /// rectangles exactly, so a disc (a round mirror, a specular highlight) is drawn as this
    /// staircase. Its area differs from the disc's by `O(1/strips²)`; at 32 strips the staircase's
    /// steps are `radius / 16`, below a pixel for any disc smaller than 16 px in radius.
    pub fn disc(centre_mm: [f64; 2], radius_mm: f64, reflectance: f64, strips: usize) -> Vec<Patch> {
        let n = strips.max(1);
        let h = 2.0 * radius_mm / n as f64;
        (0..n)
            .map(|k| {
                let y = -radius_mm + (k as f64 + 0.5) * h;
                let half = (radius_mm * radius_mm - y * y).max(0.0).sqrt();
                Patch {
                    centre_mm: [centre_mm[0], centre_mm[1] + y],
                    size_mm: [2.0 * half, h],
                    reflectance,
                }
            })
            .collect()
    }

    pub(crate) fn validate(&self) -> Result<(), SimError> {
        let ok =
            self.centre_mm.iter().all(|v| v.is_finite()) && self.size_mm.iter().all(|v| v.is_finite() && *v >= 0.0);
        if !ok {
            return Err(SimError::Invalid("patch centre must be finite and size >= 0"));
        }
        check_level(self.reflectance, "patch")
    }
}

/// The artefact's flat mirror: its normal in the artefact frame and, optionally, the area it
/// covers in the photogrammetry frame (where it shows the dark room: a low reflectance).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Mirror {
    /// Outward mirror normal in the artefact frame (`(0, 0, −1)` for a mirror parallel to the
    /// board, facing the camera). Need not be normalised.
    pub normal_a: [f64; 3],
    /// Visible extent, drawn after the board (`None`: the mirror is outside the field).
    pub patch: Option<Patch>,
}

/// Optical blur of the photogrammetry frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Blur {
    /// No blur: exact area integration over each pixel only.
    None,
    /// Gaussian PSF of standard deviation `sigma_px`.
    Gaussian {
        /// Standard deviation, px.
        sigma_px: f64,
    },
    /// Defocus: a uniform disc (the geometric circle of confusion) of radius `radius_px`,
    /// convolved with a Gaussian of `sigma_px` (0: the pure pillbox). Rendered as the exact
    /// box (⊗ Gaussian) pixel integrals at `supersampling²` sub-pixel offsets per pixel, combined
    /// with the disc's exact area over each sub-pixel cell (see `board::render_defocused`).
    Defocus {
        /// Radius of the circle of confusion, px (`(0, 50]`).
        radius_px: f64,
        /// Standard deviation of an additional Gaussian PSF, px (0 = none).
        #[serde(default)]
        sigma_px: f64,
        /// Sub-pixel offsets per pixel side of the disc integration (8 ..= 64).
        #[serde(default = "default_supersampling")]
        supersampling: u32,
    },
}

fn default_supersampling() -> u32 {
    DEFOCUS_SUPERSAMPLING
}

/// Default sub-pixel sampling of the defocus disc per pixel side.
pub const DEFOCUS_SUPERSAMPLING: u32 = 8;

impl Blur {
    /// The Gaussian part of the PSF, px.
    pub(crate) fn sigma(&self) -> f64 {
        match self {
            Blur::None => 0.0,
            Blur::Gaussian { sigma_px } => *sigma_px,
            Blur::Defocus { sigma_px, .. } => *sigma_px,
        }
    }

    /// The defocus disc `(radius_px, supersampling)`, if any.
    pub(crate) fn defocus(&self) -> Option<(f64, u32)> {
        match self {
            Blur::Defocus {
                radius_px,
                supersampling,
                ..
            } => Some((*radius_px, *supersampling)),
            _ => None,
        }
    }

    pub(crate) fn validate(&self) -> Result<(), SimError> {
        let s = self.sigma();
        if !(s.is_finite() && (0.0..=50.0).contains(&s)) {
            return Err(SimError::Invalid("PSF sigma must be in 0..=50 px"));
        }
        if let Some((r, n)) = self.defocus() {
            if !(r > 0.0 && r <= 50.0) {
                return Err(SimError::Invalid("defocus radius must be in (0, 50] px"));
            }
            if !(8..=64).contains(&n) {
                return Err(SimError::Invalid("defocus supersampling must be 8..=64"));
            }
        }
        Ok(())
    }
}

/// Relative illumination across the field, a smooth factor applied to the irradiance:
///
/// ```text
/// v(u, v) = cos(θ)^cos_power · (1 + a2 ρ² + a4 ρ⁴) · (1 + gx ρx + gy ρy)
/// ```
///
/// with `θ` the field angle of the pixel (`tan²θ = ((u−cx)/fx)² + ((v−cy)/fy)²`), `ρx = (u−cx)/h`,
/// `ρy = (v−cy)/h`, `ρ² = ρx² + ρy²` and `h` half the image diagonal. `cos_power = 4` is natural
/// vignetting; `a2`, `a4` model the lens; `gx`, `gy` an uneven illumination of the scene.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Vignetting {
    /// Exponent of the `cos θ` factor (0 = off, 4 = natural vignetting).
    #[serde(default)]
    pub cos_power: f64,
    /// `ρ²` coefficient.
    #[serde(default)]
    pub a2: f64,
    /// `ρ⁴` coefficient.
    #[serde(default)]
    pub a4: f64,
    /// Linear gradient `(gx, gy)`.
    #[serde(default)]
    pub gradient: [f64; 2],
}

impl Vignetting {
    /// True when the factor is identically 1.
    pub fn is_none(&self) -> bool {
        self.cos_power == 0.0 && self.a2 == 0.0 && self.a4 == 0.0 && self.gradient == [0.0, 0.0]
    }

    /// The factor and its gradient `(∂v/∂u, ∂v/∂v)` at pixel `(u, v)`.
    pub fn factor(&self, cam: &CameraSpec, u: f64, v: f64) -> (f64, [f64; 2]) {
        let h = 0.5 * ((cam.width as f64).powi(2) + (cam.height as f64).powi(2)).sqrt();
        let (dx, dy) = (u - cam.intrinsics.cx, v - cam.intrinsics.cy);
        let (nx, ny) = (dx / cam.intrinsics.fx, dy / cam.intrinsics.fy);
        let t2 = nx * nx + ny * ny;
        // c(θ)^p = (1 + tan²θ)^(−p/2)
        let base = 1.0 + t2;
        let cosp = libm::pow(base, -0.5 * self.cos_power);
        let dcos = -0.5 * self.cos_power * cosp / base; // ∂/∂(t2)
        let (rx, ry) = (dx / h, dy / h);
        let r2 = rx * rx + ry * ry;
        let poly = 1.0 + r2 * (self.a2 + self.a4 * r2);
        let dpoly = self.a2 + 2.0 * self.a4 * r2; // ∂/∂(r2)
        let lin = 1.0 + self.gradient[0] * rx + self.gradient[1] * ry;
        let f = cosp * poly * lin;
        let du = dcos * 2.0 * nx / cam.intrinsics.fx * poly * lin
            + cosp * dpoly * 2.0 * rx / h * lin
            + cosp * poly * self.gradient[0] / h;
        let dv = dcos * 2.0 * ny / cam.intrinsics.fy * poly * lin
            + cosp * dpoly * 2.0 * ry / h * lin
            + cosp * poly * self.gradient[1] / h;
        (f, [du, dv])
    }

    pub(crate) fn validate(&self) -> Result<(), SimError> {
        let ok = [self.cos_power, self.a2, self.a4, self.gradient[0], self.gradient[1]]
            .iter()
            .all(|v| v.is_finite());
        if ok {
            Ok(())
        } else {
            Err(SimError::Invalid("vignetting must be finite"))
        }
    }
}

/// The sensor: photon shot noise, full-well clipping, read noise, gain, black level and
/// quantisation.
///
/// ```text
/// e  = min(Poisson(λ), full_well_e) + N(0, read_noise_e²)      (λ the mean electrons)
/// DN = clamp(round(black_level_dn + gain_dn_per_e · e), 0, 2^bits − 1)
/// ```
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Sensor {
    /// Output bit depth (1..=16; 8, 10, 12 and 16 are the usual ones).
    pub bits: u8,
    /// Full-well capacity, electrons.
    pub full_well_e: f64,
    /// Conversion gain, DN per electron.
    pub gain_dn_per_e: f64,
    /// Black level (offset), DN.
    pub black_level_dn: f64,
    /// Read noise, electrons RMS (0 = none).
    pub read_noise_e: f64,
    /// Draw photon shot noise (Poisson) when true; use the mean when false.
    pub shot_noise: bool,
}

impl Sensor {
    /// A typical machine-vision sensor at `bits` depth: 10 500 e⁻ full well mapped onto the
    /// range above a black level of 1/32 of full scale, 2.5 e⁻ read noise, shot noise on.
    pub fn typical(bits: u8) -> Self {
        let max = ((1u32 << bits.clamp(1, 16)) - 1) as f64;
        let black = (max / 32.0).round();
        Sensor {
            bits,
            full_well_e: 10_500.0,
            gain_dn_per_e: (max - black) / 10_500.0,
            black_level_dn: black,
            read_noise_e: 2.5,
            shot_noise: true,
        }
    }

    /// The same conversion without any noise (the mean image, quantised).
    pub fn noiseless(bits: u8) -> Self {
        Sensor {
            read_noise_e: 0.0,
            shot_noise: false,
            ..Self::typical(bits)
        }
    }

    /// Largest code, `2^bits − 1`.
    pub fn max_dn(&self) -> u16 {
        ((1u32 << self.bits) - 1) as u16
    }

    pub(crate) fn validate(&self) -> Result<(), SimError> {
        if !(1..=16).contains(&self.bits) {
            return Err(SimError::Invalid("bits must be 1..=16"));
        }
        let ok = self.full_well_e > 0.0
            && self.gain_dn_per_e > 0.0
            && self.gain_dn_per_e.is_finite()
            && self.black_level_dn.is_finite()
            && self.read_noise_e.is_finite()
            && self.read_noise_e >= 0.0
            && !self.full_well_e.is_nan();
        if ok {
            Ok(())
        } else {
            Err(SimError::Invalid("sensor parameters out of range"))
        }
    }
}

/// Everything a photogrammetry (chessboard) frame depends on.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BoardScene {
    /// Camera geometry.
    pub camera: CameraSpec,
    /// Artefact pose `X_c = R X_a + t`.
    pub pose: PoseSpec,
    /// The chessboard.
    pub board: Board,
    /// The artefact's mirror (normal for the truth; optional visible patch).
    pub mirror: Option<Mirror>,
    /// Further patches in the artefact plane, drawn in order after the mirror (occlusion,
    /// clutter, a partial cover of the board).
    #[serde(default)]
    pub occluders: Vec<Patch>,
    /// Reflectance of everything that is not the artefact.
    pub background: f64,
    /// Mean electrons a pixel collects from a reflectance of 1 where the vignetting factor is 1.
    pub exposure_e: f64,
    /// Optical blur.
    pub blur: Blur,
    /// Relative illumination.
    #[serde(default)]
    pub vignetting: Vignetting,
    /// Sensor model.
    pub sensor: Sensor,
    /// Seed of the noise (ChaCha12).
    pub seed: u64,
}

impl BoardScene {
    /// A scene with defaults around the given geometry: background 0.25, white mapped to 85 %
    /// of the 12-bit range's full well, Gaussian blur 0.8 px, no vignetting, typical 12-bit
    /// sensor, seed 1, mirror parallel to the board but outside the field.
    pub fn new(camera: CameraSpec, pose: PoseSpec, board: Board) -> Self {
        let sensor = Sensor::typical(12);
        BoardScene {
            camera,
            pose,
            exposure_e: 0.85 * sensor.full_well_e / board.white.max(1e-9),
            board,
            mirror: Some(Mirror {
                normal_a: [0.0, 0.0, -1.0],
                patch: None,
            }),
            occluders: Vec::new(),
            background: 0.25,
            blur: Blur::Gaussian { sigma_px: 0.8 },
            vignetting: Vignetting::default(),
            sensor,
            seed: 1,
        }
    }

    /// The instrument's geometry: [`CameraSpec::instrument`], a 9×6 board of 30 mm squares
    /// facing the camera at 5 m.
    pub fn instrument_5m() -> Self {
        Self::new(
            CameraSpec::instrument(),
            PoseSpec::facing(5000.0),
            Board::new(9, 6, 30.0),
        )
    }

    /// The mirror normal in the camera frame, `R m_a` (unit), when the scene has a mirror.
    pub fn mirror_normal_camera(&self) -> Option<[f64; 3]> {
        let m = self.mirror.as_ref()?;
        let n = Vec3::from(m.normal_a);
        let nn = n.norm();
        if !(nn > 0.0) {
            return None;
        }
        let nc = self.pose.pose().r * (n / nn);
        Some([nc.x, nc.y, nc.z])
    }

    pub(crate) fn validate(&self) -> Result<(), SimError> {
        validate_camera(&self.camera)?;
        let p = &self.pose;
        if !(p
            .rotation_vector_rad
            .iter()
            .chain(&p.translation_mm)
            .all(|v| v.is_finite()))
        {
            return Err(SimError::Invalid("pose must be finite"));
        }
        self.board.validate()?;
        if let Some(m) = &self.mirror {
            if !m.normal_a.iter().all(|v| v.is_finite()) {
                return Err(SimError::Invalid("mirror normal must be finite"));
            }
            if let Some(p) = &m.patch {
                p.validate()?;
            }
        }
        for o in &self.occluders {
            o.validate()?;
        }
        check_level(self.background, "background")?;
        if !(self.exposure_e.is_finite() && self.exposure_e >= 0.0) {
            return Err(SimError::Invalid("exposure_e must be finite and >= 0"));
        }
        self.blur.validate()?;
        self.vignetting.validate()?;
        self.sensor.validate()
    }
}

/// The autocollimation channel (the core's `Autocollimator` in serde form).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AutocollimatorSpec {
    /// Focal length of the infinity-focus channel, px.
    pub focal_px: f64,
    /// Spot position for a mirror square to the beam, px.
    pub zero_px: [f64; 2],
    /// Coupling matrix (row-major), identity when uncharacterised.
    pub coupling: [[f64; 2]; 2],
    /// Boresight rotation (channel → camera) as a rotation vector, rad.
    pub boresight_rotation_vector_rad: [f64; 3],
}

impl AutocollimatorSpec {
    /// A channel with the given focal length and zero, no coupling, no boresight.
    pub fn new(focal_px: f64, zero_px: [f64; 2]) -> Self {
        AutocollimatorSpec {
            focal_px,
            zero_px,
            coupling: [[1.0, 0.0], [0.0, 1.0]],
            boresight_rotation_vector_rad: [0.0; 3],
        }
    }

    /// The core's autocollimator.
    pub fn autocollimator(&self) -> Autocollimator {
        let c = &self.coupling;
        let b: Mat3 = exp_so3(&Vec3::from(self.boresight_rotation_vector_rad));
        Autocollimator {
            focal_px: self.focal_px,
            zero_px: Vector2::new(self.zero_px[0], self.zero_px[1]),
            coupling: Matrix2::new(c[0][0], c[0][1], c[1][0], c[1][1]),
            boresight: b,
        }
    }
}

/// The returned spot's shape.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum SpotShape {
    /// Gaussian of standard deviation `sigma_px` (integrated over each pixel exactly).
    Gaussian {
        /// Standard deviation, px.
        sigma_px: f64,
    },
    /// Airy pattern `(2 J1(x)/x)²`, `x = 3.8317 r / first_zero_radius_px`, exact within
    /// `window_radius_px` of the centre (8×8 Gauss–Legendre points per pixel), replaced by its
    /// ring average `4/(π x³)` beyond (smooth, same energy, radially symmetric).
    Airy {
        /// Radius of the first dark ring (`1.22 λ N / pitch`), px.
        first_zero_radius_px: f64,
        /// Radius of the exact-ring zone, px.
        window_radius_px: f64,
        /// Standard deviation of a Gaussian PSF the pattern is convolved with (aberrations,
        /// vibration, pixel cross-talk), px; 0 (the default) = the pure Airy pattern. The
        /// convolution is a tabulated radial profile (Hankel-type integral with `I0`), then
        /// pixel-integrated like the pure pattern.
        #[serde(default)]
        sigma_px: f64,
    },
    /// Defocused Gaussian spot: a uniform disc (circle of confusion) of radius `radius_px`
    /// convolved with a Gaussian of `sigma_px`, integrated over each pixel (closed form along
    /// one axis, converged Gauss–Legendre along the other; see [`crate::defocus`]).
    Defocus {
        /// Radius of the circle of confusion, px.
        radius_px: f64,
        /// Standard deviation of the Gaussian part, px (> 0).
        sigma_px: f64,
    },
}

impl SpotShape {
    /// The Airy pattern of a diffraction-limited circular aperture: first-zero radius
    /// `r₀ = 1.2197 λ N / pitch` px (`N` the f-number, or focal length / aperture diameter),
    /// from `wavelength_um`, `f_number` and `pixel_um`; exact rings within `window_radius_px`.
    pub fn airy_from_optics(wavelength_um: f64, f_number: f64, pixel_um: f64, window_radius_px: f64) -> Self {
        SpotShape::Airy {
            first_zero_radius_px: airy_first_zero_px(wavelength_um, f_number, pixel_um),
            window_radius_px,
            sigma_px: 0.0,
        }
    }
}

/// First-zero radius of the Airy pattern, px: `(j₁,₁ / π) λ N / pitch` with `j₁,₁ = 3.8317` the
/// first zero of `J1` (`1.2197 λ N`). `f_number = focal length / aperture diameter`.
pub fn airy_first_zero_px(wavelength_um: f64, f_number: f64, pixel_um: f64) -> f64 {
    acv_core::math::AIRY_J1_ZERO / core::f64::consts::PI * wavelength_um * f_number / pixel_um
}

/// A further spot (a ghost reflection or a second mirror), with the main spot's shape.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ExtraSpot {
    /// Centre, px.
    pub centre_px: [f64; 2],
    /// Total electrons.
    pub spot_e: f64,
}

/// Everything an autocollimation (spot) frame depends on.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SpotScene {
    /// Camera geometry (size; the intrinsics are used for the vignetting only).
    pub camera: CameraSpec,
    /// The autocollimation channel.
    pub autocollimator: AutocollimatorSpec,
    /// Mirror normal in the camera frame (need not be normalised); the spot falls at
    /// `Autocollimator::spot_from_normal` of it. No spot when the mirror does not return the
    /// beam.
    pub mirror_normal_camera: [f64; 3],
    /// Spot shape.
    pub spot: SpotShape,
    /// Total electrons in the spot (before vignetting).
    pub spot_e: f64,
    /// Uniform background, electrons per pixel (before vignetting).
    pub background_e: f64,
    /// Further spots.
    #[serde(default)]
    pub extra_spots: Vec<ExtraSpot>,
    /// Relative illumination (applied per pixel to the background and at its centre to each
    /// spot's total).
    #[serde(default)]
    pub vignetting: Vignetting,
    /// Sensor model.
    pub sensor: Sensor,
    /// Seed of the noise (ChaCha12).
    pub seed: u64,
}

impl SpotScene {
    /// A spot scene on the instrument camera: channel focal length equal to the camera's, zero
    /// at the image centre, Gaussian spot of 1.5 px, 200 000 e⁻ in the spot, 50 e⁻ background,
    /// typical 12-bit sensor.
    pub fn instrument(mirror_normal_camera: [f64; 3]) -> Self {
        let camera = CameraSpec::instrument();
        SpotScene {
            autocollimator: AutocollimatorSpec::new(camera.intrinsics.fx, [camera.intrinsics.cx, camera.intrinsics.cy]),
            camera,
            mirror_normal_camera,
            spot: SpotShape::Gaussian { sigma_px: 1.5 },
            spot_e: 200_000.0,
            background_e: 50.0,
            extra_spots: Vec::new(),
            vignetting: Vignetting::default(),
            sensor: Sensor::typical(12),
            seed: 1,
        }
    }

    pub(crate) fn validate(&self) -> Result<(), SimError> {
        validate_camera(&self.camera)?;
        if !self.mirror_normal_camera.iter().all(|v| v.is_finite()) {
            return Err(SimError::Invalid("mirror normal must be finite"));
        }
        match self.spot {
            SpotShape::Gaussian { sigma_px } => {
                if !(sigma_px > 0.0 && sigma_px <= 100.0) {
                    return Err(SimError::Invalid("spot sigma must be in (0, 100] px"));
                }
            }
            SpotShape::Airy {
                first_zero_radius_px,
                window_radius_px,
                sigma_px,
            } => {
                if !(0.0..=50.0).contains(&sigma_px) {
                    return Err(SimError::Invalid("Airy Gaussian sigma must be in [0, 50] px"));
                }
                if !(first_zero_radius_px > 0.0 && first_zero_radius_px <= 100.0) {
                    return Err(SimError::Invalid("Airy radius must be in (0, 100] px"));
                }
                if !(window_radius_px > 0.0 && window_radius_px <= 4096.0) {
                    return Err(SimError::Invalid("Airy window must be in (0, 4096] px"));
                }
            }
            SpotShape::Defocus { radius_px, sigma_px } => {
                if !(radius_px > 0.0 && radius_px <= 50.0) {
                    return Err(SimError::Invalid("defocus radius must be in (0, 50] px"));
                }
                if !(0.05..=100.0).contains(&sigma_px) {
                    return Err(SimError::Invalid("defocused spot sigma must be in [0.05, 100] px"));
                }
            }
        }
        let ok = self.spot_e.is_finite()
            && self.spot_e >= 0.0
            && self.background_e.is_finite()
            && self.background_e >= 0.0
            && self
                .extra_spots
                .iter()
                .all(|s| s.centre_px.iter().all(|v| v.is_finite()) && s.spot_e.is_finite() && s.spot_e >= 0.0);
        if !ok {
            return Err(SimError::Invalid(
                "spot and background electrons must be finite and >= 0",
            ));
        }
        self.vignetting.validate()?;
        self.sensor.validate()
    }
}
