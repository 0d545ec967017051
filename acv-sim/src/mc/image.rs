//! The image level: each trial's photogrammetry frame is rendered by acv-sim's renderer (the
//! true camera, the true board at the true pose, shot and read noise seeded per trial) and its
//! corners are found by the core's chessboard detector; the estimators then see the detected
//! corners instead of ideal ones plus Gaussian noise.
//!
//! The autocollimation channel is measured end to end too: each trial renders the spot frame
//! of the true mirror normal through the trial's **true** channel ([`Model::true_channel`]:
//! the characterisation error as a boresight the instrument does not know, and the calibration
//! errors) with acv-sim's spot renderer (`[spot]` table: shape, flux, sensor), finds the spot
//! with `acv_core::spot::find_spot` and reads the mirror with `Spot::mirror` through the
//! **believed** channel, and turns the tilts into the constraint with `acv_core::fusion` (as
//! `acv_core::sequence` does): the normal is `boresight · normal_from_tilts(θ, ψ)` and the
//! constraint's `sigma_tilt_rad` is `√(σ_char² + max(var θ, var ψ))` — the characterisation
//! uncertainty the instrument is told (`Model::solver_sigma_tilt_rad`) and the spot's
//! statistical one. The other input groups are
//! drawn as at the point level.
//!
//! A trial renders a full frame, which costs orders of magnitude more than a point-level trial
//! (measured by `tools/profile/render_speed.rs` and `cargo bench -p acv-sim --bench mc`; numbers
//! in docs/simulate.md), so the image level is for small runs (tens to hundreds of trials) that
//! check the point level's corner noise model; the pixel weight of the solvers is then the
//! detector's own `rms_sigma_px`.

use acv_core::autocollimation::Autocollimator;
use acv_core::chessboard::{Corner, detect, scratch_len};
use acv_core::fusion::{TiltReading, Tilts};
use acv_core::image::ImageView;
use acv_core::rotation::log_so3;
use acv_core::spot::{Spot, SpotConfig, SpotModel, find_spot};
use acv_core::time::Instant;

use super::config::{ImageConfig, Start};
use super::inputs::{Group, Model, Perturbation};
use super::trial::{AcInput, OUTPUTS, Scratch, TrialOutput, solve};
use crate::{
    AutocollimatorSpec, Blur, Board, BoardScene, CameraSpec, Mirror, PoseSpec, Sensor, SpotScene, SpotShape,
    Vignetting, render_board, render_spot,
};

/// The scene of trial `trial`: the true world with the trial's noise seed.
pub fn scene(model: &Model, img: &ImageConfig, seed: u64, trial: u64) -> BoardScene {
    let w = log_so3(&model.pose.r);
    let pose = PoseSpec {
        rotation_vector_rad: [w.x, w.y, w.z],
        translation_mm: [model.pose.t_mm.x, model.pose.t_mm.y, model.pose.t_mm.z],
    };
    let board = Board::new(model.board.cols as u32, model.board.rows as u32, model.square_mm);
    let mut sc = BoardScene::new(CameraSpec::new(model.width_px, model.height_px, model.cam), pose, board);
    sc.mirror = Some(Mirror {
        normal_a: [model.m_a.x, model.m_a.y, model.m_a.z],
        patch: None,
    });
    sc.blur = if img.blur_sigma_px > 0.0 {
        Blur::Gaussian {
            sigma_px: img.blur_sigma_px,
        }
    } else {
        Blur::None
    };
    sc.sensor.read_noise_e = img.read_noise_e;
    sc.sensor.shot_noise = img.shot_noise;
    sc.seed = splitmix(seed ^ splitmix(trial.wrapping_add(0x1234_5678)));
    sc
}

/// The autocollimation spot scene of trial `trial`: the true normal `R m_a` through the true
/// channel `ch`, the `[spot]` table's shape, flux and sensor, the trial's own noise seed.
pub fn spot_scene(model: &Model, ch: &Autocollimator, seed: u64, trial: u64) -> SpotScene {
    let sp = &model.spot;
    let c = &ch.coupling;
    let b = log_so3(&ch.boresight);
    let spot = match sp.airy_first_zero_radius_px {
        Some(r0) => SpotShape::Airy {
            first_zero_radius_px: r0,
            window_radius_px: (10.0 * r0).max(12.0),
            sigma_px: sp.sigma_px(),
        },
        None => SpotShape::Gaussian {
            sigma_px: sp.sigma_px(),
        },
    };
    let sensor = Sensor {
        read_noise_e: sp.read_noise_e(),
        shot_noise: sp.shot_noise(),
        ..Sensor::typical(sp.bits())
    };
    SpotScene {
        camera: CameraSpec::new(model.width_px, model.height_px, model.cam),
        autocollimator: AutocollimatorSpec {
            focal_px: ch.focal_px,
            zero_px: [ch.zero_px.x, ch.zero_px.y],
            coupling: [[c[(0, 0)], c[(0, 1)]], [c[(1, 0)], c[(1, 1)]]],
            boresight_rotation_vector_rad: [b.x, b.y, b.z],
        },
        mirror_normal_camera: [model.n_c.x, model.n_c.y, model.n_c.z],
        spot,
        spot_e: sp.spot_e(),
        background_e: sp.background_e(),
        extra_spots: Vec::new(),
        vignetting: Vignetting::default(),
        sensor,
        seed: splitmix(seed ^ splitmix(trial.wrapping_add(0x5EED_0000_AC00_0001))),
    }
}

/// One measured autocollimation frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SpotReading {
    /// What the constrained solvers get (normal and `sigma_tilt_rad`).
    pub ac: AcInput,
    /// The found spot (centre, covariance, quality).
    pub spot: Spot,
    /// Measured tilts `(θ, ψ)` in the believed channel's frame, rad.
    pub tilts_rad: [f64; 2],
    /// The spot's statistical standard uncertainty of `(θ, ψ)`, rad (`Spot::mirror`).
    pub sigma_stat_rad: [f64; 2],
    /// Where the true channel put the spot (the renderer's truth), px.
    pub true_centre_px: [f64; 2],
}

/// Render the autocollimation frame of draw `p` in trial `trial` and measure it: `find_spot`
/// with the core's default finder (the Airy model for an Airy spot), `Spot::mirror` through the
/// believed channel. `None` when the spot cannot be rendered, found or read.
pub fn measure_spot(model: &Model, p: &Perturbation, seed: u64, trial: u64) -> Option<SpotReading> {
    let ch = model.true_channel(p);
    let sc = spot_scene(model, &ch, seed, trial);
    let true_centre_px = crate::spot_centre(&sc).ok()??;
    let frame = render_spot(&sc).ok()?;
    let (w, h) = (frame.width as usize, frame.height as usize);
    let view = ImageView::packed(&frame.data, w, h).ok()?.with_bits(frame.bits).ok()?;
    let cfg = SpotConfig {
        model: if model.spot.airy_first_zero_radius_px.is_some() {
            SpotModel::Airy
        } else {
            SpotModel::Gaussian
        },
        ..SpotConfig::default()
    };
    let spot = find_spot(&view, &cfg).ok()?;
    let reading = model.channel.reading(&spot.centre(), &spot.covariance()).ok()?;
    let tilt = TiltReading {
        theta_rad: reading.theta_rad,
        psi_rad: reading.psi_rad,
        covariance: reading.tilt_covariance,
        time: Instant::default(),
    };
    let tilts = Tilts::new(&tilt, &model.channel, model.solver_sigma_tilt_rad, false);
    Some(SpotReading {
        ac: AcInput {
            normal_camera: tilts.normal_camera,
            sigma_tilt_rad: tilts.sigma_used_rad,
        },
        spot,
        tilts_rad: [reading.theta_rad, reading.psi_rad],
        sigma_stat_rad: [reading.sigma_theta_rad, reading.sigma_psi_rad],
        true_centre_px,
    })
}

fn splitmix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Render and measure trial `trial`: the photogrammetry frame (corners) and the autocollimation
/// frame (mirror normal). A frame that cannot be rendered, a board that is not detected or a
/// spot that is not found counts as a failure of all three solvers (reported as
/// `DegenerateImage`).
pub fn image_trial(
    model: &Model,
    img: &ImageConfig,
    seed: u64,
    trial: u64,
    active: &[Group],
    start: Start,
    s: &mut Scratch,
) -> TrialOutput {
    let others: Vec<Group> = active.iter().copied().filter(|g| *g != Group::Corners).collect();
    s.draw.resample(model, seed, trial, &others);
    let failed = TrialOutput {
        failure: [Some(acv_core::resection::ResectError::DegenerateImage); 3],
        y: [f64::NAN; OUTPUTS],
    };
    let Some((pixels, sigma)) = detect_corners(model, img, seed, trial) else {
        return failed;
    };
    let Some(reading) = measure_spot(model, &s.draw, seed, trial) else {
        return failed;
    };
    solve(
        model,
        &s.draw,
        start,
        Some(&pixels),
        Some(sigma),
        Some(reading.ac),
        &mut s.pixels,
        &mut s.points,
    )
}

/// The detected corners of trial `trial` in the model's point order and their RMS standard
/// uncertainty, or `None` when rendering or detection fails.
pub fn detect_corners(model: &Model, img: &ImageConfig, seed: u64, trial: u64) -> Option<(Vec<[f64; 2]>, f64)> {
    let sc = scene(model, img, seed, trial);
    let frame = render_board(&sc).ok()?;
    let (w, h) = (frame.width as usize, frame.height as usize);
    let view = ImageView::packed(&frame.data, w, h).ok()?.with_bits(frame.bits).ok()?;
    let mut scratch = vec![0.0f32; scratch_len(w, h)];
    let mut out = vec![Corner::default(); model.board.corners()];
    let det = detect(&view, model.board, &mut scratch, &mut out).ok()?;
    let mut px: Vec<[f64; 2]> = out.iter().map(|c| [c.x, c.y]).collect();
    // A board with cols + rows even is labelled up to a half turn; the instrument knows its
    // nominal pose, so take the labelling that matches the nominal projection.
    let d = |a: &[f64; 2], b: &[f64; 2]| (a[0] - b[0]).hypot(a[1] - b[1]);
    let last = model.ideal_px.len() - 1;
    if det.ambiguous && d(&px[0], &model.ideal_px[last]) < d(&px[0], &model.ideal_px[0]) {
        px.reverse();
    }
    Some((px, det.rms_sigma_px))
}
