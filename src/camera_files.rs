//! Camera files in the two formats calibrations usually come in: converters between them and
//! the core's one camera type, [`acv_core::camera::Camera`] (what `system.toml`'s `camera.file`
//! and `acv camera import/export` use). This module depends only on the core type and its own
//! errors; `config` builds on it (the inline `[camera]` values are checked by the same
//! [`camera_from_parts`]), never the other way round.
//!
//! - **OpenCV FileStorage YAML** (`cv::FileStorage`, what `calibrateCamera` tools save):
//!   `image_width`, `image_height`, `camera_matrix` and `distortion_coefficients` as
//!   `!!opencv-matrix` mappings `{rows, cols, dt, data}`. The header line is `%YAML:1.0` (OpenCV
//!   up to 4.x — not valid YAML 1.1/1.2, so it is dropped before parsing) or `%YAML 1.2`
//!   (OpenCV 5). The tag on the matrices is not needed to read them.
//! - **ROS `camera_info` YAML** (`camera_calibration_parsers`): `image_width`, `image_height`,
//!   `camera_name`, `camera_matrix {rows, cols, data}`, `distortion_model` (`plumb_bob`, or
//!   `rational_polynomial` with its extra terms zero), `distortion_coefficients`,
//!   `rectification_matrix`, `projection_matrix`. The camera matrix and distortion describe the raw
//!   image, which is what ACVISION measures; the rectification and projection matrices only
//!   concern rectified (stereo) images and are not used on import. Export writes identity
//!   rectification and `P = [K | 0]`, as a monocular calibration does.
//!
//! The core's model has no skew: a camera matrix with `K[0][1] ≠ 0` or a last row other than
//! `(0, 0, 1)` is refused rather than approximated.
//!
//! The YAML parser is `yaml-rust2` (maintained, pure Rust); `serde_yaml` is deprecated.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use yaml_rust2::{Yaml, YamlLoader};

pub use acv_core::camera::Camera;
use acv_core::camera::Intrinsics;

/// Which camera file format.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum CameraFormat {
    /// OpenCV FileStorage YAML.
    Opencv,
    /// ROS camera_info YAML.
    Ros,
}

/// Why a camera file could not be read.
#[derive(Debug, thiserror::Error)]
pub enum CameraFileError {
    /// The file could not be read.
    #[error("Io: {path}: {message}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        message: String,
    },
    /// Not YAML.
    #[error("Yaml: {0}")]
    Yaml(String),
    /// A required key is missing.
    #[error("Missing: key {0:?} not found")]
    Missing(&'static str),
    /// A key has a value of the wrong kind or shape.
    #[error("Invalid: {0}")]
    Invalid(String),
    /// The values are not a valid camera.
    #[error("Camera: {0}")]
    Camera(CameraValueError),
    /// The format could not be told from the keys.
    #[error("UnknownFormat: neither OpenCV (camera_matrix with dt) nor ROS (camera_name, distortion_model) keys")]
    UnknownFormat,
}

/// Why camera values (sizes, `fx, fy, cx, cy`, a distortion vector) are not a valid camera. The
/// checks every camera source shares (camera files and `system.toml`'s inline `[camera]`); the
/// messages name the key as `system.toml` writes it, and read exactly as the matching
/// [`crate::config::ConfigError`] variants, into which they convert.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum CameraValueError {
    /// A number is NaN or infinite.
    #[error("NonFinite: {key} is NaN or infinite")]
    NonFinite {
        /// The key.
        key: &'static str,
    },
    /// A value that must be strictly positive is not.
    #[error("NotPositive: {key} must be > 0 (got {value})")]
    NotPositive {
        /// The key.
        key: &'static str,
        /// The value.
        value: f64,
    },
    /// The distortion vector has an unsupported length or non-zero terms the core cannot model.
    #[error("Distortion: {0}")]
    Distortion(String),
    /// A value is beyond what the core can take (an image side over its limit).
    #[error("Range: {key} = {value}; must be {range}")]
    Range {
        /// The key.
        key: &'static str,
        /// The value as written.
        value: String,
        /// The allowed range.
        range: String,
    },
}

fn finite(key: &'static str, v: f64) -> Result<f64, CameraValueError> {
    if v.is_finite() {
        Ok(v)
    } else {
        Err(CameraValueError::NonFinite { key })
    }
}

fn positive(key: &'static str, v: f64) -> Result<f64, CameraValueError> {
    finite(key, v)?;
    if v > 0.0 {
        Ok(v)
    } else {
        Err(CameraValueError::NotPositive { key, value: v })
    }
}

/// `[k1, k2, p1, p2, k3]` from an OpenCV distortion vector: 4 entries (`k3 = 0`) or 5; OpenCV's
/// longer vectors (8, 12, 14) only when every coefficient past `k3` is exactly 0 (the core has
/// no rational or thin-prism model, and dropping a non-zero term would silently change every
/// pixel).
pub fn distortion_from_opencv(d: &[f64]) -> Result<[f64; 5], CameraValueError> {
    if let Some(k) = d.iter().position(|v| !v.is_finite()) {
        return Err(CameraValueError::Distortion(format!(
            "coefficient {k} is NaN or infinite"
        )));
    }
    match d.len() {
        4 => Ok([d[0], d[1], d[2], d[3], 0.0]),
        5 => Ok([d[0], d[1], d[2], d[3], d[4]]),
        8 | 12 | 14 => {
            if let Some(k) = d[5..].iter().position(|v| *v != 0.0) {
                Err(CameraValueError::Distortion(format!(
                    "coefficient {} is {} but only k1, k2, p1, p2, k3 are modelled",
                    k + 5,
                    d[k + 5]
                )))
            } else {
                Ok([d[0], d[1], d[2], d[3], d[4]])
            }
        }
        n => Err(CameraValueError::Distortion(format!(
            "{n} coefficients; expected 4 or 5 (k1, k2, p1, p2[, k3])"
        ))),
    }
}

/// A validated [`Camera`] from sizes, `[fx, fy, cx, cy]` and `[k1, k2, p1, p2, k3]`: sizes and
/// focal lengths > 0, every number finite.
pub fn camera_from_parts(width: u32, height: u32, k: [f64; 4], d: [f64; 5]) -> Result<Camera, CameraValueError> {
    if width == 0 {
        return Err(CameraValueError::NotPositive {
            key: "camera.width",
            value: 0.0,
        });
    }
    if height == 0 {
        return Err(CameraValueError::NotPositive {
            key: "camera.height",
            value: 0.0,
        });
    }
    let side = acv_core::image::MAX_DIMENSION as u64;
    for (key, v) in [("camera.width", width), ("camera.height", height)] {
        if u64::from(v) > side {
            return Err(CameraValueError::Range {
                key,
                value: v.to_string(),
                range: format!("1..={side} px (the core's image limit)"),
            });
        }
    }
    if u64::from(width) * u64::from(height) > acv_frames::size::MAX_PIXELS {
        return Err(CameraValueError::Range {
            key: "camera.width",
            value: format!("{width} (x {height})"),
            range: format!("at most {} px in all", acv_frames::size::MAX_PIXELS),
        });
    }
    positive("camera.fx", k[0])?;
    positive("camera.fy", k[1])?;
    finite("camera.cx", k[2])?;
    finite("camera.cy", k[3])?;
    distortion_from_opencv(&d)?;
    Ok(Camera {
        width,
        height,
        intrinsics: Intrinsics {
            fx: k[0],
            fy: k[1],
            cx: k[2],
            cy: k[3],
            k1: d[0],
            k2: d[1],
            p1: d[2],
            p2: d[3],
            k3: d[4],
        },
    })
}

fn invalid(s: impl Into<String>) -> CameraFileError {
    CameraFileError::Invalid(s.into())
}

/// Most YAML nodes a camera file may expand to, aliases counted at their full size (a camera
/// file has about 60; a "billion laughs" file of 702 bytes expands to 10^9 and took 3.9 GB).
pub const MAX_YAML_NODES: u64 = 100_000;

/// Deepest nesting of YAML collections a camera file may have (a camera file has 2 or 3).
pub const MAX_YAML_DEPTH: usize = 64;

/// Walk the YAML events (no tree is built) and refuse a document whose aliases expand past
/// [`MAX_YAML_NODES`] or whose nesting is deeper than [`MAX_YAML_DEPTH`], before the loader
/// copies every alias into a tree.
pub fn check_yaml_size(text: &str) -> Result<(), CameraFileError> {
    use std::collections::HashMap;
    use yaml_rust2::parser::{Event, Parser};
    let mut parser = Parser::new_from_str(text);
    let mut anchors: HashMap<usize, u64> = HashMap::new();
    // (anchor id, nodes so far) of every open collection; the bottom one is the stream.
    let mut open: Vec<(usize, u64)> = vec![(0, 0)];
    let mut total: u64 = 0;
    loop {
        let (ev, _) = parser.next_token().map_err(|e| CameraFileError::Yaml(e.to_string()))?;
        let add = match ev {
            Event::StreamEnd => break,
            Event::Scalar(_, _, anchor, _) => {
                if anchor > 0 {
                    anchors.insert(anchor, 1);
                }
                1
            }
            Event::Alias(id) => anchors.get(&id).copied().unwrap_or(1),
            Event::SequenceStart(anchor, _) | Event::MappingStart(anchor, _) => {
                open.push((anchor, 1));
                if open.len() > MAX_YAML_DEPTH + 1 {
                    return Err(CameraFileError::Yaml(format!(
                        "nesting deeper than {MAX_YAML_DEPTH} levels (a camera file needs 3)"
                    )));
                }
                0
            }
            Event::SequenceEnd | Event::MappingEnd => {
                let (anchor, n) = open.pop().unwrap_or((0, 1));
                if anchor > 0 {
                    anchors.insert(anchor, n);
                }
                if let Some(top) = open.last_mut() {
                    top.1 = top.1.saturating_add(n);
                }
                0
            }
            _ => 0,
        };
        if let Some(top) = open.last_mut() {
            top.1 = top.1.saturating_add(add);
        }
        total = total.saturating_add(add);
        let inner: u64 = open.iter().map(|o| o.1).fold(0, u64::saturating_add);
        if total.max(inner) > MAX_YAML_NODES {
            return Err(CameraFileError::Yaml(format!(
                "the document expands to more than {MAX_YAML_NODES} nodes (anchors and aliases): not a camera file"
            )));
        }
    }
    Ok(())
}

fn load_yaml(text: &str) -> Result<Yaml, CameraFileError> {
    // OpenCV's `%YAML:1.0` header is not a valid directive; drop any `%YAML` line.
    let body: String = text
        .lines()
        .map(|l| if l.trim_start().starts_with("%YAML") { "" } else { l })
        .collect::<Vec<_>>()
        .join("\n");
    check_yaml_size(&body)?;
    let mut docs = YamlLoader::load_from_str(&body).map_err(|e| CameraFileError::Yaml(e.to_string()))?;
    if docs.is_empty() {
        return Err(CameraFileError::Yaml("empty document".into()));
    }
    let doc = docs.swap_remove(0);
    if doc.as_hash().is_none() {
        return Err(CameraFileError::Yaml("the top level is not a mapping".into()));
    }
    Ok(doc)
}

fn number(y: &Yaml, what: &str) -> Result<f64, CameraFileError> {
    match y {
        Yaml::Integer(i) => Ok(*i as f64),
        Yaml::Real(_) => y.as_f64().ok_or_else(|| invalid(format!("{what}: not a number"))),
        _ => Err(invalid(format!("{what}: not a number"))),
    }
}

fn size(doc: &Yaml, key: &'static str) -> Result<u32, CameraFileError> {
    match &doc[key] {
        Yaml::BadValue => Err(CameraFileError::Missing(key)),
        Yaml::Integer(i) if *i > 0 && *i <= u32::MAX as i64 => Ok(*i as u32),
        _ => Err(invalid(format!("{key} must be a positive integer"))),
    }
}

/// A `{rows, cols, data}` matrix (with `dt` for OpenCV), row-major.
fn matrix(doc: &Yaml, key: &'static str, opencv: bool) -> Result<(usize, usize, Vec<f64>), CameraFileError> {
    let m = &doc[key];
    if matches!(m, Yaml::BadValue) {
        return Err(CameraFileError::Missing(key));
    }
    if m.as_hash().is_none() {
        return Err(invalid(format!("{key} must be a mapping {{rows, cols, data}}")));
    }
    let dim = |k: &str| match &m[k] {
        Yaml::Integer(i) if *i > 0 && *i <= 64 => Ok(*i as usize),
        _ => Err(invalid(format!("{key}.{k} must be an integer 1..=64"))),
    };
    let (rows, cols) = (dim("rows")?, dim("cols")?);
    if opencv {
        match m["dt"].as_str() {
            Some("d") | Some("f") => {}
            Some(other) => return Err(invalid(format!("{key}.dt = {other:?}; expected d or f"))),
            None => return Err(invalid(format!("{key}.dt missing"))),
        }
    }
    let data = m["data"]
        .as_vec()
        .ok_or_else(|| invalid(format!("{key}.data must be a list")))?
        .iter()
        .enumerate()
        .map(|(k, v)| number(v, &format!("{key}.data[{k}]")))
        .collect::<Result<Vec<_>, _>>()?;
    if data.len() != rows * cols {
        return Err(invalid(format!("{key}: {} values for {rows}x{cols}", data.len())));
    }
    Ok((rows, cols, data))
}

fn camera_from(width: u32, height: u32, k: &[f64], d: &[f64]) -> Result<Camera, CameraFileError> {
    if k.len() != 9 {
        return Err(invalid("camera_matrix must be 3x3"));
    }
    if k[1] != 0.0 || k[3] != 0.0 || k[6] != 0.0 || k[7] != 0.0 || k[8] != 1.0 {
        return Err(invalid(
            "camera_matrix must be [fx 0 cx; 0 fy cy; 0 0 1] (the model has no skew)",
        ));
    }
    let d = distortion_from_opencv(d).map_err(CameraFileError::Camera)?;
    camera_from_parts(width, height, [k[0], k[4], k[2], k[5]], d).map_err(CameraFileError::Camera)
}

/// Read an OpenCV FileStorage camera file's text.
pub fn parse_opencv(text: &str) -> Result<Camera, CameraFileError> {
    let doc = load_yaml(text)?;
    let (w, h) = (size(&doc, "image_width")?, size(&doc, "image_height")?);
    let (kr, kc, k) = matrix(&doc, "camera_matrix", true)?;
    if (kr, kc) != (3, 3) {
        return Err(invalid("camera_matrix must be 3x3"));
    }
    let (dr, dc, d) = matrix(&doc, "distortion_coefficients", true)?;
    if dr != 1 && dc != 1 {
        return Err(invalid("distortion_coefficients must be a row or column vector"));
    }
    camera_from(w, h, &k, &d)
}

/// Read a ROS camera_info file's text.
pub fn parse_ros(text: &str) -> Result<Camera, CameraFileError> {
    let doc = load_yaml(text)?;
    let (w, h) = (size(&doc, "image_width")?, size(&doc, "image_height")?);
    let (kr, kc, k) = matrix(&doc, "camera_matrix", false)?;
    if (kr, kc) != (3, 3) {
        return Err(invalid("camera_matrix must be 3x3"));
    }
    let model = match &doc["distortion_model"] {
        Yaml::BadValue => return Err(CameraFileError::Missing("distortion_model")),
        y => y
            .as_str()
            .ok_or_else(|| invalid("distortion_model must be a string"))?
            .to_string(),
    };
    let (dr, dc, d) = matrix(&doc, "distortion_coefficients", false)?;
    if dr != 1 && dc != 1 {
        return Err(invalid("distortion_coefficients must be a row or column vector"));
    }
    match (model.as_str(), d.len()) {
        ("plumb_bob", 5) | ("rational_polynomial", 8) => {}
        ("plumb_bob" | "rational_polynomial", n) => {
            return Err(invalid(format!("{model} with {n} distortion coefficients")));
        }
        _ => {
            return Err(invalid(format!(
                "distortion_model {model:?}; only plumb_bob (and rational_polynomial with zero k4..k6) match the camera model"
            )));
        }
    }
    camera_from(w, h, &k, &d)
}

/// Tell the format from the keys: ROS files have `distortion_model` / `camera_name`, OpenCV
/// matrices have `dt`.
pub fn detect_format(text: &str) -> Result<CameraFormat, CameraFileError> {
    let doc = load_yaml(text)?;
    if !matches!(doc["distortion_model"], Yaml::BadValue) || !matches!(doc["camera_name"], Yaml::BadValue) {
        Ok(CameraFormat::Ros)
    } else if !matches!(doc["camera_matrix"]["dt"], Yaml::BadValue) {
        Ok(CameraFormat::Opencv)
    } else {
        Err(CameraFileError::UnknownFormat)
    }
}

/// Parse text in the given format, or the detected one.
pub fn parse_camera(text: &str, format: Option<CameraFormat>) -> Result<Camera, CameraFileError> {
    match format.map_or_else(|| detect_format(text), Ok)? {
        CameraFormat::Opencv => parse_opencv(text),
        CameraFormat::Ros => parse_ros(text),
    }
}

/// Read a camera file.
pub fn read_camera_file(path: &Path, format: Option<CameraFormat>) -> Result<Camera, CameraFileError> {
    let text = crate::limits::read_to_string(path).map_err(|e| CameraFileError::Io {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    parse_camera(&text, format)
}

/// A float that reads back exactly and that YAML 1.1 parsers (PyYAML, used by ROS tools) also
/// take for a float: a `.` in the mantissa and a signed exponent (`1.0e-5`, not `1e-5`).
pub fn yaml_float(x: f64) -> String {
    let s = format!("{x:?}");
    match s.split_once('e') {
        None => s,
        Some((m, e)) => {
            let m = if m.contains('.') {
                m.to_string()
            } else {
                format!("{m}.0")
            };
            let e = if e.starts_with('-') {
                e.to_string()
            } else {
                format!("+{e}")
            };
            format!("{m}e{e}")
        }
    }
}

fn list(v: &[f64]) -> String {
    v.iter().map(|x| yaml_float(*x)).collect::<Vec<_>>().join(", ")
}

/// The camera as OpenCV FileStorage YAML (`%YAML:1.0`, as OpenCV 4 writes and reads it; floats
/// written so that they read back exactly).
pub fn write_opencv(c: &Camera) -> String {
    let k = &c.intrinsics;
    format!(
        "%YAML:1.0\n---\nimage_width: {}\nimage_height: {}\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ {} ]\ndistortion_coefficients: !!opencv-matrix\n   rows: 1\n   cols: 5\n   dt: d\n   data: [ {} ]\n",
        c.width,
        c.height,
        list(&[k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0]),
        list(&[k.k1, k.k2, k.p1, k.p2, k.k3]),
    )
}

/// A YAML double-quoted scalar of `s` (YAML 1.2 §5.7 escapes, valid YAML 1.1 too): `\\`, `\"`,
/// the C escapes for the common controls and `\xXX` / `\uXXXX` for every other character that
/// is not printable in YAML (C0 and C1 controls, DEL, U+2028/2029 line separators, the BOM).
/// Rust's `{:?}` writes `\u{1}`, which no YAML reader accepts.
pub fn yaml_quoted(s: &str) -> String {
    let mut out = String::with_capacity(s.len() + 2);
    out.push('"');
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            '\0' => out.push_str("\\0"),
            '\u{7}' => out.push_str("\\a"),
            '\u{8}' => out.push_str("\\b"),
            '\t' => out.push_str("\\t"),
            '\n' => out.push_str("\\n"),
            '\u{b}' => out.push_str("\\v"),
            '\u{c}' => out.push_str("\\f"),
            '\r' => out.push_str("\\r"),
            '\u{1b}' => out.push_str("\\e"),
            c if (c as u32) < 0x20 || ('\u{7f}'..='\u{9f}').contains(&c) => {
                out.push_str(&format!("\\x{:02X}", c as u32));
            }
            '\u{2028}' | '\u{2029}' | '\u{feff}' | '\u{fffe}' | '\u{ffff}' => {
                out.push_str(&format!("\\u{:04X}", c as u32));
            }
            c => out.push(c),
        }
    }
    out.push('"');
    out
}

/// The camera as ROS camera_info YAML (identity rectification, `P = [K | 0]`).
pub fn write_ros(c: &Camera, camera_name: &str) -> String {
    let k = &c.intrinsics;
    // A name is a plain YAML scalar only if it is simple; quote everything else.
    let plain = !camera_name.is_empty()
        && camera_name
            .chars()
            .all(|ch| ch.is_ascii_alphanumeric() || ch == '_' || ch == '-' || ch == '.');
    let name = if plain {
        camera_name.to_string()
    } else {
        yaml_quoted(camera_name)
    };
    format!(
        "image_width: {}\nimage_height: {}\ncamera_name: {}\ncamera_matrix:\n  rows: 3\n  cols: 3\n  data: [{}]\ndistortion_model: plumb_bob\ndistortion_coefficients:\n  rows: 1\n  cols: 5\n  data: [{}]\nrectification_matrix:\n  rows: 3\n  cols: 3\n  data: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]\nprojection_matrix:\n  rows: 3\n  cols: 4\n  data: [{}]\n",
        c.width,
        c.height,
        name,
        list(&[k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0]),
        list(&[k.k1, k.k2, k.p1, k.p2, k.k3]),
        list(&[k.fx, 0.0, k.cx, 0.0, 0.0, k.fy, k.cy, 0.0, 0.0, 0.0, 1.0, 0.0]),
    )
}

/// Write in the given format.
pub fn write_camera(c: &Camera, format: CameraFormat, camera_name: &str) -> String {
    match format {
        CameraFormat::Opencv => write_opencv(c),
        CameraFormat::Ros => write_ros(c, camera_name),
    }
}
