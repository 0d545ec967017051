//! # acv-sim — physically based synthetic frames with exact truth
//!
//! The start of ACVISION's digital twin: photogrammetry frames of the chessboard artefact (with
//! its mirror) and autocollimation spot frames, rendered through `acv-core`'s camera model, with
//! a truth record (pose, every corner's pixel position, spot centre, mirror normal, every
//! rendering parameter) that a detector can be judged against at the 0.001 px level.
//!
//! ## API in one screen
//! - Scenes are plain serde structs: [`BoardScene`] (camera [`CameraSpec`], [`PoseSpec`],
//!   [`Board`], optional [`Mirror`] and occluding [`Patch`]es, [`Blur`], [`Vignetting`],
//!   [`Sensor`], seed) and [`SpotScene`] ([`AutocollimatorSpec`], mirror normal, [`SpotShape`],
//!   background, extra spots, the same sensor model).
//! - [`render_board`] / [`render_spot`] give an [`acv_frames::Frame`] (`width`, `height`,
//!   `bits`, `data: Vec<u16>`); [`render_board_electrons`] / [`render_spot_electrons`] give the mean
//!   electron [`Image`] before the sensor, and [`expose`] applies the sensor.
//! - [`board_truth`] / [`spot_truth`] give [`BoardTruth`] / [`SpotTruth`]: corners by the core's
//!   `Intrinsics::project` (bit-identical), spot centre by `Autocollimator::spot_from_normal`.
//! - [`instrument`]: the simulated instrument, `acv-hal`'s sensor, LED and focus traits over
//!   frames rendered here from the true LED and lens state (the instrument driver's tests).
//! - Frame files are `acv-frames`' (`write_pgm` / `read_pgm`, `write_png` / `read_png`,
//!   `save_frame` by extension, `read_frame` by magic bytes); the truth is written here by
//!   [`write_json`] ([`to_json`] for a string; floats round-trip exactly).
//!
//! ```
//! use acv_sim::{BoardScene, board_truth, render_board};
//! let mut scene = BoardScene::instrument_5m(); // 2448×2048, f = 50 mm, 9×6 board at 5 m
//! scene.camera.width = 320; // (a small crop keeps the doctest fast)
//! scene.camera.height = 240;
//! scene.camera.intrinsics.cx = 159.5;
//! scene.camera.intrinsics.cy = 119.5;
//! let frame = render_board(&scene).unwrap();
//! let truth = board_truth(&scene).unwrap();
//! assert_eq!(frame.bits, 12);
//! assert_eq!(truth.corners.len(), 54);
//! ```
//!
//! ## The board image model
//! The ideal (unblurred) irradiance is piecewise constant on the artefact plane: a white plate
//! (the checker area plus `margin_mm`), black squares, then the mirror patch and occluders
//! painted in order, over a uniform background. By inclusion–exclusion this is exactly
//! `background + Σ_k w_k·1[Ω_k]` with `Ω_k` the images of artefact-frame rectangles. Each
//! rectangle's boundary is the exact image of four straight artefact edges through the pose
//! and the core's Brown–Conrady projection — curved under distortion, never approximated by
//! chords; its vertices are exactly the truth corners.
//!
//! A pixel centred at `p = (u, v)` records `∫ f(x) K(x − p) dx` with the pixel response
//! `K = PSF ⊗ box`, the box being the unit pixel (100 % fill factor) and the PSF a Gaussian of
//! `sigma_px` (or none). `K(x, y) = a(x) a(y)` is separable with
//! `a(s) = Φ((s+½)/σ) − Φ((s−½)/σ)` (see [`kernel`]). The area integral over each `Ω_k` is
//! turned into a line integral by Green's theorem,
//!
//! ```text
//! ∫_Ω K(x − p) dA = ∮_∂Ω A(x − u) a(y − v) dy,      A(s) = ∫_{-∞}^{s} a   (closed form)
//! ```
//!
//! so the area integration and the PSF are applied **analytically** in `x` and by quadrature
//! along the (smooth) edge curves in `y` — no supersampling, no edge quantisation. The line
//! integrals run over short pieces (≤ 8 px) of each edge, parameterised by the artefact-edge
//! parameter and evaluated with the exact projection and its Jacobian:
//! - pieces entirely to the right of a pixel's support contribute `A(y₁ − v) − A(y₀ − v)` in
//!   closed form, pieces left of it, above or below it nothing;
//! - `σ ≥ 0.2 px`: every piece carries fixed Gauss–Legendre nodes (8 per panel, panels no longer
//!   than 2.5σ in `u` and in `v`), shared by all pixels; the integrand is smooth on the scale σ;
//! - `σ < 0.2 px` (including no blur): each pixel splits the pieces where they cross its own
//!   kinks `u ± ½`, `v ± ½` (roots by safeguarded Newton on the exact curve) and at levels
//!   `σ` apart inside the kinks' transition zones; for `σ = 0` the integrand is then smooth per
//!   panel and the result is the exact area of the curved polygon inside the pixel.
//!
//! Pixels are processed in 16×16 tiles: the tile's footprint (grown by the kernel radius
//! `½ + 6.5σ`) is mapped into the artefact plane through the inverse projection (undistort,
//! intersect the board plane, bound by the local scale × 1.2); rectangles that contain the
//! footprint add their weight, disjoint ones nothing, and only the rest are integrated per
//! pixel. This classification only chooses the work, it never changes a value (the direct
//! per-pixel sum over all rectangles agrees to 1e-16).
//!
//! **Vignetting** ([`Vignetting`]) multiplies the irradiance at the *source* point, as relative
//! illumination does, i.e. before the PSF: the renderer uses
//! `v(p)·∫Kf + ∇v(p)·∫(x − p)Kf` with the first moments by the same Green's integrals
//! (`B(s) = ∫ t a(t) dt` in closed form), exact for a linear illumination gradient and wrong by
//! `O(½ v'' σ²)` otherwise. Applying `v(p)` after the blur instead would shift blurred edges by
//! up to 1e-3 px under a strong gradient (measured in the tests).
//!
//! ## Error budget of the board intensities (relative to the black–white contrast)
//! | source | size | evidence |
//! | --- | --- | --- |
//! | edge-integral quadrature | ≤ 1e-9 | `quadrature_is_converged_near_corners_with_distortion`: default vs 4× finer panels and 16-point rules, at corners, with strong distortion and tilt |
//! | cubic Hermite tables of `a`, `A`, `B` (`h = σ/32`) | ≤ 1e-8, typically 1e-9 | `kernel` unit test against the closed forms |
//! | kernel truncated at `½ + 6.5σ` | 4e-11 per side | `1 − Φ(6.5)` |
//! | whole pipeline, axis-aligned board | ≤ 1.5e-9 | `axis_aligned_board_matches_closed_form_product` (exact separable products, σ = 0…2 px) |
//! | whole pipeline, σ = 0, tilted | ≤ 1e-11 | `box_only_render_equals_exact_polygon_clipping` (exact clipped areas) |
//! | whole pipeline, tilted edges | ≤ 1.3e-9 | `tilted_edges_match_straight_edge_profile` (2-D Gauss–Legendre edge profile) |
//! | vignetting (linear gradient) | ≤ 2e-9 | `vignetting_gradient_is_integrated_with_the_psf` |
//!
//! An intensity error `δ` moves an edge by about `δ / slope` with the profile slope at least
//! 0.2 per px for σ ≤ 2 px, so **edge and corner positions are exact to about 1e-8 px**. Measured
//! directly: corners recovered from the intensities (edge points inverted through the
//! straight-edge profile, two fitted lines intersected) agree with the truth to 2e-10 px; edge
//! points under strong distortion lie on the projected truth curve within 1e-5 px (the limit of
//! the test's locally-straight edge model, not of the renderer).
//!
//! Not modelled: a PSF that varies over the field, diffraction and aberrations on the board
//! frame other than distortion, pixel cross-talk or fill factor < 1. Defocus (a pillbox,
//! optionally ⊗ Gaussian, [`Blur::Defocus`]) is the disc average of this exact pixel response
//! over `n × n` sub-pixel offsets with exact disc areas per cell (see [`defocus`]).
//!
//! ## Spots
//! The spot centre is `Autocollimator::spot_from_normal` of the mirror normal. A Gaussian spot
//! is integrated over each pixel exactly (products of `Φ` differences); an Airy spot
//! `(2 J1(x)/x)²` by 8×8 Gauss–Legendre points per pixel, exactly within `window_radius_px` and
//! by its ring average `4/(π x³)` beyond (so the energy is complete and the profile radially
//! symmetric), optionally convolved with a Gaussian through a tabulated radial profile; a
//! defocused Gaussian spot ([`SpotShape::Defocus`]) in closed form along one axis. Vignetting scales each spot's total by the factor at its centre (all of the
//! spot's light comes from one field angle) and the background per pixel. Noise-free centroids
//! equal the truth to 1e-12 px (Gaussian) and 1.5e-6 px (Airy).
//!
//! ## Sensor and determinism
//! `e = min(Poisson(λ), full_well) + N(0, read²)`, `DN = clamp(round(black + gain·e), 0,
//! 2^bits − 1)` ([`Sensor`]). The noise comes from ChaCha12 seeded with the scene's seed, one
//! stream per row (`stream · 2³² + row`), so frames are bit-identical across runs and thread
//! counts; `rand_distr` is built without `std_math`, so its Poisson sampler uses `libm` too.
//! The renderer itself is a pure function per pixel.
//!
//! ## Speed
//! A 2448×2048 frame of the 9×6 board at 5 m, tilted, on one core of the development machine
//! (release build, `cargo run --release -p acv-sim --example render_speed` with
//! `RAYON_NUM_THREADS=1`, machine loaded): σ = 0: 0.2–0.3 s; σ = 0.1–0.19: 1.0–1.5 s;
//! σ = 0.5: 0.4–0.7 s; σ = 1: 0.6–1.0 s; σ = 2.5: 1.0–1.9 s for the mean image, plus about
//! 0.3 s for shot and read noise. Rows of tiles run in parallel under rayon.
#![forbid(unsafe_code)]
#![warn(missing_docs)]

use acv_frames::Frame;

pub mod board;
pub mod defocus;
pub mod instrument;
pub mod kernel;
pub mod mc;
pub mod scene;
pub mod sensor;
pub mod spot;
pub mod truth;

pub use board::{board_pixel, board_pixel_defocus_reference, board_pixel_reference, render_board_electrons};
pub use scene::{
    AutocollimatorSpec, Blur, Board, BoardScene, CameraSpec, ExtraSpot, Mirror, Patch, PoseSpec, Sensor, SpotScene,
    SpotShape, Vignetting,
};
pub use sensor::expose;
pub use spot::{render_spot_electrons, spot_centre, spot_centre_crb};
pub use truth::{BoardTruth, CornerTruth, PoseTruth, SpotTruth, board_truth, spot_truth, to_json, write_json};

/// Why a scene could not be rendered or its truth not written (frame files have their own
/// error, `acv_frames::FrameError`).
#[derive(Debug)]
pub enum SimError {
    /// A scene parameter is out of range (the message says which).
    Invalid(&'static str),
    /// Part of the artefact is on or behind the camera's projection-centre plane.
    BehindCamera,
    /// A value could not be encoded (the message says how).
    Format(&'static str),
    /// Writing a truth file failed.
    Io(std::io::Error),
}

impl std::fmt::Display for SimError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            SimError::Invalid(m) => write!(f, "invalid scene: {m}"),
            SimError::BehindCamera => write!(f, "part of the artefact is behind the camera"),
            SimError::Format(m) => write!(f, "format error: {m}"),
            SimError::Io(e) => write!(f, "I/O error: {e}"),
        }
    }
}

impl std::error::Error for SimError {}

/// A floating-point image (mean electrons before the sensor), row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct Image {
    /// Width, px.
    pub width: u32,
    /// Height, px.
    pub height: u32,
    /// Values, row-major.
    pub data: Vec<f64>,
}

impl Image {
    /// Value at `(x, y)`.
    pub fn get(&self, x: u32, y: u32) -> f64 {
        self.data[(y * self.width + x) as usize]
    }
}

/// Render a photogrammetry frame: [`render_board_electrons`] then [`expose`] with the scene's
/// sensor and seed.
pub fn render_board(scene: &BoardScene) -> Result<Frame, SimError> {
    let e = render_board_electrons(scene)?;
    expose(&scene.sensor, &e, scene.seed, sensor::STREAM_BOARD)
}

/// Render an autocollimation frame: [`render_spot_electrons`] then [`expose`].
pub fn render_spot(scene: &SpotScene) -> Result<Frame, SimError> {
    let e = render_spot_electrons(scene)?;
    expose(&scene.sensor, &e, scene.seed, sensor::STREAM_SPOT)
}
