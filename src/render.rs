//! `acv render SCENE.json OUT.(pgm|png) [--truth TRUTH.json]`: render one acv-sim scene.
//!
//! The scene file is acv-sim's serde scene, tagged by its kind: `{"board": BoardScene}` or
//! `{"spot": SpotScene}`. Every key must be one the scene format knows: acv-sim fills omitted
//! optional fields with defaults, and a misspelt key would otherwise be dropped silently.

use std::path::Path;

use acv_frames::{Frame, FrameError};
use acv_sim::{BoardScene, SimError, SpotScene};
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

/// A scene file: one of the two scene kinds under its tag.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum SceneFile {
    /// A photogrammetry (chessboard) frame.
    Board(BoardScene),
    /// An autocollimation (spot) frame.
    Spot(SpotScene),
}

/// Why `acv render` wrote nothing. Each message starts with the typed error's name.
#[derive(Debug, thiserror::Error)]
pub enum RenderCommandError {
    /// The scene file could not be read.
    #[error("Io: cannot read {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The operating system's error.
        source: std::io::Error,
    },
    /// The scene file is not a valid scene.
    #[error("SceneFormat: {0}")]
    SceneFormat(String),
    /// The scene has a key the format does not know.
    #[error("UnknownKey: {0} is not a key of the scene format")]
    UnknownKey(String),
    /// An output file could not be written.
    #[error("Io: cannot write {path}: {source}")]
    Write {
        /// The file.
        path: String,
        /// The operating system's error.
        source: std::io::Error,
    },
    /// The output name ends neither in `.pgm` nor in `.png`.
    #[error("OutputFormat: {0} must end in .pgm or .png")]
    OutputFormat(String),
    /// The renderer refused the scene or could not encode the truth.
    #[error("{kind}: {source}")]
    Sim {
        /// The `SimError` variant.
        kind: &'static str,
        /// The error.
        source: SimError,
    },
    /// The frame could not be encoded.
    #[error("Format: {0}")]
    Frame(FrameError),
    /// The scene would cost more work or memory than the limits allow (checked before
    /// rendering; see [`crate::limits::render_plan`]).
    #[error("{0}")]
    Limit(#[from] crate::limits::PlanError),
}

fn sim(e: SimError) -> RenderCommandError {
    let kind = match e {
        SimError::Invalid(_) => "InvalidScene",
        SimError::BehindCamera => "BehindCamera",
        SimError::Format(_) => "Format",
        SimError::Io(_) => "Io",
    };
    RenderCommandError::Sim { kind, source: e }
}

/// The first key of `given` (a JSON path) that `parsed` does not have: a key serde ignored.
fn unknown_key(given: &Value, parsed: &Value, path: &str) -> Option<String> {
    match (given, parsed) {
        (Value::Object(g), Value::Object(p)) => g.iter().find_map(|(k, v)| {
            let here = format!("{path}.{k}");
            match p.get(k) {
                None => Some(here),
                Some(pv) => unknown_key(v, pv, &here),
            }
        }),
        (Value::Array(g), Value::Array(p)) => g
            .iter()
            .zip(p)
            .enumerate()
            .find_map(|(i, (gv, pv))| unknown_key(gv, pv, &format!("{path}[{i}]"))),
        _ => None,
    }
}

/// Parse a scene file's text, rejecting unknown keys.
pub fn parse_scene(text: &str) -> Result<SceneFile, RenderCommandError> {
    let given: Value = serde_json::from_str(text).map_err(|e| RenderCommandError::SceneFormat(e.to_string()))?;
    let scene: SceneFile = serde_json::from_value(given.clone()).map_err(|e| {
        RenderCommandError::SceneFormat(format!(
            "{e} (expected {{\"board\": {{...}}}} or {{\"spot\": {{...}}}})"
        ))
    })?;
    let back = serde_json::to_value(&scene).map_err(|e| RenderCommandError::SceneFormat(e.to_string()))?;
    if let Some(k) = unknown_key(&given, &back, "") {
        return Err(RenderCommandError::UnknownKey(k));
    }
    Ok(scene)
}

/// Render a scene and its truth (as JSON text with a trailing newline, as acv-sim writes it).
pub fn render(scene: &SceneFile) -> Result<(Frame, String), SimError> {
    Ok(match scene {
        SceneFile::Board(s) => (
            acv_sim::render_board(s)?,
            acv_sim::to_json(&acv_sim::board_truth(s)?)? + "\n",
        ),
        SceneFile::Spot(s) => (
            acv_sim::render_spot(s)?,
            acv_sim::to_json(&acv_sim::spot_truth(s)?)? + "\n",
        ),
    })
}

/// Run `acv render` and return its JSON summary.
pub fn run(scene: &Path, out: &Path, truth: Option<&Path>) -> Result<Value, RenderCommandError> {
    let ext = out.extension().and_then(|e| e.to_str()).map(|e| e.to_ascii_lowercase());
    if !matches!(ext.as_deref(), Some("pgm" | "png")) {
        return Err(RenderCommandError::OutputFormat(out.display().to_string()));
    }
    let text = crate::limits::read_to_string(scene).map_err(|source| RenderCommandError::Io {
        path: scene.display().to_string(),
        source,
    })?;
    let s = parse_scene(&text)?;
    crate::limits::render_plan(&s)?;
    let (frame, truth_json) = render(&s).map_err(sim)?;
    let bytes = acv_frames::encode_frame_for(out, &frame).map_err(RenderCommandError::Frame)?;
    // Both files or neither: a truth that cannot be written must not leave the frame behind.
    let mut files: Vec<(&Path, &[u8])> = vec![(out, &bytes)];
    if let Some(t) = truth {
        files.push((t, truth_json.as_bytes()));
    }
    crate::atomic::write_all(&files).map_err(|(path, source)| RenderCommandError::Write {
        path: path.display().to_string(),
        source,
    })?;
    let max = frame.max_value();
    Ok(json!({
        "kind": match s { SceneFile::Board(_) => "board", SceneFile::Spot(_) => "spot" },
        "width": frame.width,
        "height": frame.height,
        "bits": frame.bits,
        "min_dn": frame.data.iter().copied().min(),
        "max_dn": frame.data.iter().copied().max(),
        "saturated_px": frame.data.iter().filter(|&&v| v == max).count(),
    }))
}
