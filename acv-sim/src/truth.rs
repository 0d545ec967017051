//! The exact truth of a rendered frame, and its JSON file.

use std::io::Write;
use std::path::Path;

use acv_core::autocollimation::tilts_from_normal;
use acv_core::math::Vec3;
use serde::{Deserialize, Serialize};

use crate::SimError;
use crate::scene::{BoardScene, SpotScene};
use crate::spot::spot_centre;

/// A pose written out in full.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PoseTruth {
    /// `R` (artefact → camera), row-major.
    pub rotation_matrix: [[f64; 3]; 3],
    /// Rotation vector of `R`, rad.
    pub rotation_vector_rad: [f64; 3],
    /// `t`, mm.
    pub translation_mm: [f64; 3],
}

/// One inner corner.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CornerTruth {
    /// Index along `cols`.
    pub i: u32,
    /// Index along `rows`.
    pub j: u32,
    /// Artefact-frame position `(x, y)` (`z = 0`), mm.
    pub board_mm: [f64; 2],
    /// Pixel `x` (OpenCV convention), by the core's `Intrinsics::project`.
    pub x: f64,
    /// Pixel `y`.
    pub y: f64,
    /// Inside the image (`-0.5 <= x < width − 0.5`, same for `y`).
    pub in_image: bool,
    /// Covered by the mirror patch or an occluder (closed rectangle test in the artefact plane).
    pub occluded: bool,
}

/// The truth of a photogrammetry frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BoardTruth {
    /// Format tag.
    pub kind: String,
    /// The scene, verbatim (every rendering parameter).
    pub scene: BoardScene,
    /// The pose in full.
    pub pose: PoseTruth,
    /// Every inner corner, `j`-major (`index = j · cols + i`).
    pub corners: Vec<CornerTruth>,
    /// Mirror normal in the camera frame, `R m_a` (unit), when the artefact has a mirror.
    pub mirror_normal_camera: Option<[f64; 3]>,
    /// Pixel positions of the plate's corners (artefact `(x0,y0), (x1,y0), (x1,y1), (x0,y1)`).
    pub plate_corners_px: Vec<[f64; 2]>,
}

/// The truth of an autocollimation frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SpotTruth {
    /// Format tag.
    pub kind: String,
    /// The scene, verbatim (every rendering parameter).
    pub scene: SpotScene,
    /// Spot centre by the core's `Autocollimator::spot_from_normal` (`None`: no spot returned).
    pub spot_px: Option<[f64; 2]>,
    /// The unit mirror normal in the camera frame.
    pub mirror_normal_camera: [f64; 3],
    /// Exact tilts `(theta, psi)` of the normal in the channel frame, rad.
    pub tilts_rad: [f64; 2],
    /// Exact tilts in arc-seconds.
    pub tilts_arcsec: [f64; 2],
    /// Spot total electrons after vignetting (`0` when no spot).
    pub spot_e_vignetted: f64,
}

fn m3(m: &acv_core::math::Mat3) -> [[f64; 3]; 3] {
    [
        [m[(0, 0)], m[(0, 1)], m[(0, 2)]],
        [m[(1, 0)], m[(1, 1)], m[(1, 2)]],
        [m[(2, 0)], m[(2, 1)], m[(2, 2)]],
    ]
}

/// The truth of a board scene: every inner corner projected by the core's exact camera model.
pub fn board_truth(scene: &BoardScene) -> Result<BoardTruth, SimError> {
    scene.validate()?;
    let pose = scene.pose.pose();
    let intr = scene.camera.intrinsics;
    let b = &scene.board;
    let mut covers: Vec<[f64; 4]> = Vec::new();
    if let Some(p) = scene.mirror.as_ref().and_then(|m| m.patch.as_ref()) {
        covers.push(p.rect());
    }
    covers.extend(scene.occluders.iter().map(|o| o.rect()));
    let (w, h) = (scene.camera.width as f64, scene.camera.height as f64);
    let project = |x: f64, y: f64| -> Result<[f64; 2], SimError> {
        let p = intr
            .project(&pose.transform(&Vec3::new(x, y, 0.0)))
            .map_err(|_| SimError::BehindCamera)?;
        Ok([p.x, p.y])
    };
    let mut corners = Vec::with_capacity((b.cols * b.rows) as usize);
    for j in 0..b.rows {
        for i in 0..b.cols {
            let [x, y] = b.corner_mm(i as i64, j as i64);
            let q = project(x, y)?;
            corners.push(CornerTruth {
                i,
                j,
                board_mm: [x, y],
                x: q[0],
                y: q[1],
                in_image: q[0] >= -0.5 && q[0] < w - 0.5 && q[1] >= -0.5 && q[1] < h - 0.5,
                occluded: covers.iter().any(|r| x >= r[0] && x <= r[1] && y >= r[2] && y <= r[3]),
            });
        }
    }
    let p = b.plate_mm();
    let plate_corners_px = vec![
        project(p[0], p[2])?,
        project(p[1], p[2])?,
        project(p[1], p[3])?,
        project(p[0], p[3])?,
    ];
    let rv = pose.rotation_vector();
    Ok(BoardTruth {
        kind: "acv-sim board frame".into(),
        scene: scene.clone(),
        pose: PoseTruth {
            rotation_matrix: m3(&pose.r),
            rotation_vector_rad: [rv.x, rv.y, rv.z],
            translation_mm: [pose.t_mm.x, pose.t_mm.y, pose.t_mm.z],
        },
        corners,
        mirror_normal_camera: scene.mirror_normal_camera(),
        plate_corners_px,
    })
}

/// The truth of a spot scene.
pub fn spot_truth(scene: &SpotScene) -> Result<SpotTruth, SimError> {
    let spot_px = spot_centre(scene)?;
    let n = Vec3::from(scene.mirror_normal_camera);
    let nn = n.norm();
    let n = if nn > 0.0 { n / nn } else { n };
    let ac = scene.autocollimator.autocollimator();
    let n_ch = ac.boresight.transpose() * n;
    let (th, ps) = tilts_from_normal(&n_ch);
    let k = acv_core::conventions::ARCSEC_PER_RAD;
    let spot_e_vignetted = match spot_px {
        Some(c) => scene.spot_e * scene.vignetting.factor(&scene.camera, c[0], c[1]).0,
        None => 0.0,
    };
    Ok(SpotTruth {
        kind: "acv-sim spot frame".into(),
        scene: scene.clone(),
        spot_px,
        mirror_normal_camera: [n.x, n.y, n.z],
        tilts_rad: [th, ps],
        tilts_arcsec: [th * k, ps * k],
        spot_e_vignetted,
    })
}

/// Serialise a truth record (or any serde value) as pretty JSON. `f64` values are written with
/// the shortest representation that reads back to the same bits.
pub fn to_json<T: Serialize>(value: &T) -> Result<String, SimError> {
    serde_json::to_string_pretty(value).map_err(|_| SimError::Format("JSON encoding failed"))
}

/// Write a truth record as pretty JSON (with a trailing newline).
pub fn write_json<T: Serialize>(path: impl AsRef<Path>, value: &T) -> Result<(), SimError> {
    let mut f = std::fs::File::create(path).map_err(SimError::Io)?;
    f.write_all(to_json(value)?.as_bytes()).map_err(SimError::Io)?;
    f.write_all(b"\n").map_err(SimError::Io)
}
