//! The image level: each trial's photogrammetry frame is rendered by acv-sim's renderer (the
//! true camera, the true board at the true pose, shot and read noise seeded per trial) and its
//! corners are found by the core's chessboard detector; the estimators then see the detected
//! corners instead of ideal ones plus Gaussian noise. The other input groups are drawn as at
//! the point level.
//!
//! Cost per trial (release, one core of the development machine): rendering a 2448×2048 frame
//! with a 0.8 px PSF takes about 0.6–1.0 s and the detection about 0.1 s, so the image level
//! is for small runs (tens to hundreds of trials) that check the point level's corner noise
//! model; the pixel weight of the solvers is then the detector's own `rms_sigma_px`.

use acv_core::chessboard::{Corner, detect, scratch_len};
use acv_core::image::ImageView;
use acv_core::rotation::log_so3;

use super::config::{ImageConfig, Start};
use super::inputs::{Group, Model};
use super::trial::{OUTPUTS, Scratch, TrialOutput, solve};
use crate::{Blur, Board, BoardScene, CameraSpec, Mirror, PoseSpec, render_board};

/// The scene of trial `trial`: the true world with the trial's noise seed.
pub fn scene(model: &Model, img: &ImageConfig, seed: u64, trial: u64) -> BoardScene {
    let w = log_so3(&model.pose.r);
    let pose = PoseSpec {
        rotation_vector_rad: [w.x, w.y, w.z],
        translation_mm: [model.pose.t_mm.x, model.pose.t_mm.y, model.pose.t_mm.z],
    };
    let board = Board::new(model.board.cols as u32, model.board.rows as u32, model.square_mm);
    let mut sc = BoardScene::new(
        CameraSpec::from_intrinsics(model.width_px, model.height_px, &model.cam),
        pose,
        board,
    );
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

fn splitmix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Render and detect trial `trial`. A frame that cannot be rendered or a board that is not
/// detected counts as a failure of all three solvers (reported as `DegenerateImage`).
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
    solve(
        model,
        &s.draw,
        start,
        Some(&pixels),
        Some(sigma),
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
