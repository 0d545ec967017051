//! The `[devices]` section of `system.toml` (which camera, LED line and focus actuator `acv run`
//! drives) and `acv devices`, which lists what the machine has so that a user can write it.
//!
//! ```toml
//! [devices.camera]
//! path = "/dev/video0"          # or name = "<sysfs name>", or bus_info = "usb-0000:00:14.0-2"
//! bits = 12                     # 8 (GREY), 10 (Y10), 12 (Y12) or 16 (Y16)
//! width = 2448                  # optional: [camera] width and height by default
//! height = 2048
//! exposure_ac_us = 1000         # the autocollimation frame (LED on, infinity)
//! exposure_pg_us = 5000         # the photogrammetry frame (LED off, working focus)
//! gain_ac = 0                   # optional: V4L2 gain per channel (driver units)
//! gain_pg = 0
//! exposure_control = "absolute" # or "exposure" (V4L2_CID_EXPOSURE, with exposure_unit_us),
//!                               # or another integer control by id, e.g. "0x00980929"
//! exposure_unit_us = 14.8       # only with "exposure" or an id: µs per control unit (the line time)
//! readout_us = 20000            # optional: sensor readout (end-of-frame stamps), default the frame interval
//!
//! [devices.led]
//! chip = "/dev/gpiochip0"       # a chip path or label, with offset; or line = "<line name>"
//! offset = 17
//! active_low = false
//!
//! [devices.focus]
//! kind = "v4l2"                 # a V4L2 control on the camera or a lens sub-device ...
//! node = "/dev/v4l-subdev0"     # optional: the camera node by default
//! control = 0x009a090a          # optional: V4L2_CID_FOCUS_ABSOLUTE by default
//! infinity = 120                # the calibrated positions, control units
//! working = 480
//! settle_us = 10000             # the settle time of a full move
//! # ... or kind = "dw9714": bus = "/dev/i2c-1" (or the adapter's sysfs name), address = 0x0c,
//! # slew = 0, infinity / working as 10-bit codes, settle_us.
//!
//! [devices.run]                 # optional: the run's timing and failure policy
//! max_consecutive_failures = 10
//! capture_timeout_us = 100000
//! settle_timeout_us = 200000
//! led_settle_us = 1000
//! period_us = 0                 # least time between two autocollimation frames
//! tracking = true               # search only the predicted regions (whole frame when lost)
//! tracking_full_frame_every = 8 # ... and the whole frame every 8th frame anyway
//! max_interpolation_gap_us = 200000 # the two autocollimation frames of a measurement at most this far apart
//! ```
//!
//! Every value is checked when the file is loaded ([`DevicesSection::validate`], called by
//! [`crate::config::SystemFile::resolve`]), with a typed [`DevicesError`] naming the key: a
//! device given two ways or none, a bit depth without a V4L2 mono format, a zero exposure or
//! settle time, a DW9714 code above 1023, an I²C address outside 7 bits, a negative gain.
//! Whether the devices exist is checked only when `acv run` opens them.

use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

/// Why the `[devices]` section was refused. The message names the key.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DevicesError {
    /// A device is named two ways, or none.
    #[error("devices.{key}: {message}")]
    Definition {
        /// The key.
        key: &'static str,
        /// What is wrong.
        message: String,
    },
    /// A value is out of its range.
    #[error("devices.{key} = {value}: {expected}")]
    OutOfRange {
        /// The key.
        key: &'static str,
        /// The value.
        value: String,
        /// The accepted range.
        expected: &'static str,
    },
    /// A section `acv run` needs is missing.
    #[error("[devices.{0}] is missing (acv devices lists what this machine has)")]
    Missing(&'static str),
}

/// `[devices.camera]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraDevice {
    /// The video node.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub path: Option<String>,
    /// The node's sysfs name.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    /// The device's bus info (stable across replugs into the same port).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bus_info: Option<String>,
    /// Significant bits: 8, 10, 12 or 16.
    pub bits: u8,
    /// Frame width, px (default `[camera] width`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub width: Option<u32>,
    /// Frame height, px (default `[camera] height`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub height: Option<u32>,
    /// Exposure of the autocollimation frame, µs.
    pub exposure_ac_us: u32,
    /// Exposure of the photogrammetry frame, µs.
    pub exposure_pg_us: u32,
    /// Gain of the autocollimation frame (V4L2 gain units).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gain_ac: Option<i64>,
    /// Gain of the photogrammetry frame.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gain_pg: Option<i64>,
    /// `"absolute"` (`V4L2_CID_EXPOSURE_ABSOLUTE`, 100 µs units), `"exposure"`
    /// (`V4L2_CID_EXPOSURE` in units of `exposure_unit_us`) or the id of another integer control
    /// in hex (`"0x00980929"`, also in units of `exposure_unit_us`): a sensor driver's own
    /// exposure control, or a stand-in where a test device has none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub exposure_control: Option<String>,
    /// µs per unit of `V4L2_CID_EXPOSURE`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub exposure_unit_us: Option<f64>,
    /// Readout time, µs.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub readout_us: Option<u64>,
}

/// `[devices.led]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LedDevice {
    /// The chip: a path (`/dev/gpiochipN`) or its label.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub chip: Option<String>,
    /// The line's offset on `chip`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub offset: Option<u32>,
    /// The line's name (instead of chip and offset).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub line: Option<String>,
    /// The LED is lit when the line is low.
    #[serde(default)]
    pub active_low: bool,
}

/// `[devices.focus]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FocusDevice {
    /// `"v4l2"` or `"dw9714"`.
    pub kind: String,
    /// v4l2: the node with the control (default: the camera's).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub node: Option<String>,
    /// v4l2: the control id (default `V4L2_CID_FOCUS_ABSOLUTE`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub control: Option<u32>,
    /// dw9714: the I²C bus, a path or the adapter's sysfs name.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bus: Option<String>,
    /// dw9714: the 7-bit address (default 0x0c).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub address: Option<u8>,
    /// dw9714: the slew setting, 0..=15 (default 0).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub slew: Option<u8>,
    /// The position focusing at infinity (control units or 10-bit code).
    pub infinity: i32,
    /// The position focusing on the artefact.
    pub working: i32,
    /// Settle time of a full move, µs.
    pub settle_us: u64,
}

/// `[devices.run]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunSettings {
    /// Failed measurements in a row after which the run gives up.
    #[serde(default = "default_failures")]
    pub max_consecutive_failures: u32,
    /// Time allowed for a frame beyond its exposure, µs.
    #[serde(default = "default_capture_timeout")]
    pub capture_timeout_us: u64,
    /// Time allowed for a focus move, µs.
    #[serde(default = "default_settle_timeout")]
    pub settle_timeout_us: u64,
    /// Wait after switching the LED, µs.
    #[serde(default = "default_led_settle")]
    pub led_settle_us: u64,
    /// Least time between two autocollimation frames, µs (0: as fast as the hardware goes).
    #[serde(default)]
    pub period_us: u64,
    /// Search each frame only where the board / the spot is predicted from the last one, the
    /// whole frame when that fails (`acv_core::tracking`; docs/run.md, "Tracking").
    #[serde(default = "default_tracking")]
    pub tracking: bool,
    /// With tracking, every this many frames of a channel are searched whole anyway: the
    /// latency in frames with which a second board or spot outside the tracked region is
    /// refused (≥ 1).
    #[serde(default = "default_full_frame_every")]
    pub tracking_full_frame_every: u32,
    /// Longest time between the two autocollimation frames that bracket a photogrammetry
    /// frame, µs: the tilt is interpolated linearly between them, which is trusted only over a
    /// gap in which the artefact's motion is linear. A lens that settles slowly, or a slow host,
    /// needs more than the default 200 ms (then the artefact must move more slowly).
    #[serde(default = "default_interpolation_gap")]
    pub max_interpolation_gap_us: u64,
}

fn default_failures() -> u32 {
    10
}
fn default_capture_timeout() -> u64 {
    100_000
}
fn default_settle_timeout() -> u64 {
    200_000
}
fn default_interpolation_gap() -> u64 {
    200_000
}
fn default_led_settle() -> u64 {
    1_000
}
fn default_tracking() -> bool {
    true
}
fn default_full_frame_every() -> u32 {
    acv_core::tracking::TrackingConfig::default().full_frame_every
}

impl Default for RunSettings {
    fn default() -> Self {
        RunSettings {
            max_consecutive_failures: default_failures(),
            capture_timeout_us: default_capture_timeout(),
            settle_timeout_us: default_settle_timeout(),
            led_settle_us: default_led_settle(),
            period_us: 0,
            tracking: default_tracking(),
            tracking_full_frame_every: default_full_frame_every(),
            max_interpolation_gap_us: default_interpolation_gap(),
        }
    }
}

/// `V4L2_CID_EXPOSURE`.
const CID_EXPOSURE: u32 = 0x0098_0911;

/// A V4L2 control id written in hex (`"0x00980929"`).
fn parse_control_id(s: &str) -> Option<u32> {
    let hex = s.strip_prefix("0x").or_else(|| s.strip_prefix("0X"))?;
    u32::from_str_radix(hex, 16).ok().filter(|&id| id != 0)
}

impl CameraDevice {
    /// The exposure control counted in `exposure_unit_us` (`None`: `V4L2_CID_EXPOSURE_ABSOLUTE`,
    /// 100 µs units).
    pub fn exposure_control_id(&self) -> Option<u32> {
        match self.exposure_control.as_deref() {
            Some("exposure") => Some(CID_EXPOSURE),
            Some(id) => parse_control_id(id),
            None => None,
        }
    }
}

/// The whole `[devices]` section (every part optional in the file; `acv run` needs camera, led
/// and focus).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DevicesSection {
    /// The camera.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub camera: Option<CameraDevice>,
    /// The LED line.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub led: Option<LedDevice>,
    /// The focus actuator.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub focus: Option<FocusDevice>,
    /// Timing and failure policy.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub run: Option<RunSettings>,
}

fn range(key: &'static str, value: impl ToString, expected: &'static str) -> DevicesError {
    DevicesError::OutOfRange {
        key,
        value: value.to_string(),
        expected,
    }
}

fn def(key: &'static str, message: &str) -> DevicesError {
    DevicesError::Definition {
        key,
        message: message.to_owned(),
    }
}

impl DevicesSection {
    /// Check every value (not whether the devices exist).
    pub fn validate(&self) -> Result<(), DevicesError> {
        if let Some(c) = &self.camera {
            let ways = [c.path.is_some(), c.name.is_some(), c.bus_info.is_some()];
            if ways.iter().filter(|&&w| w).count() != 1 {
                return Err(def("camera", "name the camera exactly one way: path, name or bus_info"));
            }
            if ![8, 10, 12, 16].contains(&c.bits) {
                return Err(range("camera.bits", c.bits, "8 (GREY), 10 (Y10), 12 (Y12) or 16 (Y16)"));
            }
            for (key, v) in [("camera.width", c.width), ("camera.height", c.height)] {
                if v == Some(0) || v.is_some_and(|v| v > 65_535) {
                    return Err(range(key, v.unwrap_or(0), "1..=65535 px"));
                }
            }
            for (key, v) in [
                ("camera.exposure_ac_us", c.exposure_ac_us),
                ("camera.exposure_pg_us", c.exposure_pg_us),
            ] {
                if v == 0 {
                    return Err(range(key, v, "> 0 µs"));
                }
            }
            for (key, v) in [("camera.gain_ac", c.gain_ac), ("camera.gain_pg", c.gain_pg)] {
                if let Some(g) = v
                    && !(0..=i32::MAX as i64).contains(&g)
                {
                    return Err(range(key, g, "0..=2147483647 (driver units)"));
                }
            }
            let by_unit = match c.exposure_control.as_deref() {
                Some("exposure") => Some("exposure"),
                Some(id) if parse_control_id(id).is_some() => Some("exposure"),
                other => other,
            };
            match (by_unit, c.exposure_unit_us) {
                (None | Some("absolute"), None) => {}
                (None | Some("absolute"), Some(_)) => {
                    return Err(def(
                        "camera.exposure_unit_us",
                        "only with exposure_control = \"exposure\" (absolute exposure is in 100 µs units)",
                    ));
                }
                (Some("exposure"), Some(u)) if u.is_finite() && u > 0.0 => {}
                (Some("exposure"), Some(u)) => return Err(range("camera.exposure_unit_us", u, "finite and > 0 µs")),
                (Some("exposure"), None) => {
                    return Err(def(
                        "camera.exposure_unit_us",
                        "exposure_control = \"exposure\" needs the µs per control unit",
                    ));
                }
                (Some(other), _) => {
                    return Err(range(
                        "camera.exposure_control",
                        other,
                        "\"absolute\", \"exposure\" or a control id (\"0x00980929\")",
                    ));
                }
            }
        }
        if let Some(l) = &self.led {
            match (&l.chip, l.offset, &l.line) {
                (Some(_), Some(_), None) | (None, None, Some(_)) => {}
                _ => return Err(def("led", "give chip and offset, or line (a line name), not both")),
            }
            if l.chip.as_deref() == Some("") || l.line.as_deref() == Some("") {
                return Err(def("led", "empty chip or line name"));
            }
        }
        if let Some(f) = &self.focus {
            if f.settle_us == 0 {
                return Err(range("focus.settle_us", 0, "> 0 µs (no lens settles instantly)"));
            }
            match f.kind.as_str() {
                "v4l2" => {
                    if f.bus.is_some() || f.address.is_some() || f.slew.is_some() {
                        return Err(def("focus", "bus, address and slew belong to kind = \"dw9714\""));
                    }
                }
                "dw9714" => {
                    if f.node.is_some() || f.control.is_some() {
                        return Err(def("focus", "node and control belong to kind = \"v4l2\""));
                    }
                    if f.bus.as_deref().is_none_or(str::is_empty) {
                        return Err(def("focus.bus", "kind = \"dw9714\" needs the I2C bus"));
                    }
                    for (key, v) in [("focus.infinity", f.infinity), ("focus.working", f.working)] {
                        if !(0..=acv_hal::dw9714::MAX_CODE as i32).contains(&v) {
                            return Err(range(key, v, "0..=1023 (10-bit DW9714 code)"));
                        }
                    }
                    if let Some(a) = f.address
                        && !(0x08..=0x77).contains(&a)
                    {
                        return Err(range("focus.address", a, "0x08..=0x77 (7-bit, not reserved)"));
                    }
                    if let Some(s) = f.slew
                        && s > 15
                    {
                        return Err(range("focus.slew", s, "0..=15"));
                    }
                }
                other => return Err(range("focus.kind", other, "\"v4l2\" or \"dw9714\"")),
            }
        }
        if let Some(r) = &self.run {
            for (key, v) in [
                ("run.capture_timeout_us", r.capture_timeout_us),
                ("run.settle_timeout_us", r.settle_timeout_us),
                ("run.max_interpolation_gap_us", r.max_interpolation_gap_us),
            ] {
                if v == 0 {
                    return Err(range(key, v, "> 0 µs"));
                }
            }
            if r.max_consecutive_failures == 0 {
                return Err(range("run.max_consecutive_failures", 0, ">= 1"));
            }
            if r.tracking_full_frame_every == 0 {
                return Err(range("run.tracking_full_frame_every", 0, ">= 1"));
            }
        }
        Ok(())
    }

    /// The run settings (defaults when the section is absent).
    pub fn run_settings(&self) -> RunSettings {
        self.run.clone().unwrap_or_default()
    }
}

/// `acv devices`: the machine's cameras, GPIO chips and I²C buses (`--json`: one object with
/// three lists; otherwise a short text). A machine with none has empty lists.
#[cfg(target_os = "linux")]
pub fn list_json() -> Value {
    use acv_linux::discover;
    use acv_linux::v4l2::FrameSizes;
    let cameras: Vec<Value> = discover::cameras()
        .into_iter()
        .map(|c| {
            let mut v = json!({"path": c.path, "name": c.name});
            match c.details {
                Ok(d) => {
                    v["driver"] = json!(d.driver);
                    v["card"] = json!(d.card);
                    v["bus_info"] = json!(d.bus_info);
                    v["formats"] = d
                        .formats
                        .iter()
                        .map(|(f, desc, sizes)| {
                            let sizes: Vec<Value> = sizes
                                .iter()
                                .map(|s| match *s {
                                    FrameSizes::Discrete { width, height } => json!({"width": width, "height": height}),
                                    FrameSizes::Stepwise {
                                        min_width,
                                        max_width,
                                        step_width,
                                        min_height,
                                        max_height,
                                        step_height,
                                    } => json!({"width": [min_width, max_width, step_width],
                                                "height": [min_height, max_height, step_height]}),
                                })
                                .collect();
                            json!({"fourcc": f, "description": desc, "sizes": sizes})
                        })
                        .collect();
                    v["controls"] = d
                        .controls
                        .iter()
                        .map(|(id, name, min, max, def)| {
                            json!({"id": format!("0x{id:08x}"), "name": name, "min": min, "max": max, "default": def})
                        })
                        .collect();
                }
                Err(e) => v["error"] = json!(e),
            }
            v
        })
        .collect();
    let gpio: Vec<Value> = discover::gpio_chips()
        .into_iter()
        .map(|c| {
            json!({"path": c.path, "label": c.label,
                   "lines": c.lines.iter().map(|(o, n, u)| json!({"offset": o, "name": n, "consumer": u})).collect::<Vec<_>>()})
        })
        .collect();
    let i2c: Vec<Value> = discover::i2c_buses()
        .into_iter()
        .map(|b| json!({"path": b.path, "name": b.name}))
        .collect();
    json!({"cameras": cameras, "gpio_chips": gpio, "i2c_buses": i2c})
}

/// `acv devices` off Linux: nothing to list.
#[cfg(not(target_os = "linux"))]
pub fn list_json() -> Value {
    json!({"cameras": [], "gpio_chips": [], "i2c_buses": []})
}

/// The text form of [`list_json`].
pub fn list_text(v: &Value) -> String {
    let mut s = String::new();
    let empty = Vec::new();
    let arr = |k: &str| v[k].as_array().unwrap_or(&empty).clone();
    s += "cameras:\n";
    for c in arr("cameras") {
        s += &format!(
            "  {} name={:?} card={:?} bus_info={:?}{}\n",
            c["path"].as_str().unwrap_or(""),
            c["name"].as_str().unwrap_or(""),
            c["card"].as_str().unwrap_or(""),
            c["bus_info"].as_str().unwrap_or(""),
            c.get("error").map(|e| format!(" error: {e}")).unwrap_or_default()
        );
        for f in c["formats"].as_array().unwrap_or(&empty) {
            s += &format!(
                "    format {} ({}) sizes {}\n",
                f["fourcc"], f["description"], f["sizes"]
            );
        }
        for k in c["controls"].as_array().unwrap_or(&empty) {
            s += &format!(
                "    control {} {} [{}, {}] default {}\n",
                k["id"].as_str().unwrap_or(""),
                k["name"],
                k["min"],
                k["max"],
                k["default"]
            );
        }
    }
    s += "gpio chips:\n";
    for g in arr("gpio_chips") {
        s += &format!("  {} label={}\n", g["path"].as_str().unwrap_or(""), g["label"]);
        for l in g["lines"].as_array().unwrap_or(&empty) {
            s += &format!(
                "    line {} name={}{}\n",
                l["offset"],
                l["name"],
                l["consumer"]
                    .as_str()
                    .map(|c| format!(" used by {c:?}"))
                    .unwrap_or_default()
            );
        }
    }
    s += "i2c buses:\n";
    for b in arr("i2c_buses") {
        s += &format!("  {} name={}\n", b["path"].as_str().unwrap_or(""), b["name"]);
    }
    s.trim_end().to_owned()
}

/// `acv devices [--json]`.
pub fn run(json_out: bool) -> String {
    let v = list_json();
    if json_out { v.to_string() } else { list_text(&v) }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn camera(control: Option<&str>, unit: Option<f64>) -> DevicesSection {
        let text = format!(
            "[camera]\npath = \"/dev/video0\"\nbits = 8\nexposure_ac_us = 1000\nexposure_pg_us = 5000\n{}{}",
            control.map_or(String::new(), |c| format!("exposure_control = \"{c}\"\n")),
            unit.map_or(String::new(), |u| format!("exposure_unit_us = {u:?}\n")),
        );
        toml::from_str(&text).unwrap()
    }

    /// A control id in hex counts in `exposure_unit_us`, like "exposure"; a bad id or a
    /// missing unit is refused by name.
    #[test]
    fn exposure_control_by_id_needs_its_unit() {
        let d = camera(Some("0x00980929"), Some(100.0));
        d.validate().unwrap();
        assert_eq!(d.camera.as_ref().unwrap().exposure_control_id(), Some(0x0098_0929));
        let d = camera(Some("exposure"), Some(14.8));
        assert_eq!(d.camera.as_ref().unwrap().exposure_control_id(), Some(CID_EXPOSURE));
        assert_eq!(camera(None, None).camera.unwrap().exposure_control_id(), None);
        let e = camera(Some("0x00980929"), None).validate().unwrap_err().to_string();
        assert!(e.contains("camera.exposure_unit_us"), "{e}");
        for bad in ["0x", "0xzz", "0x0", "980929"] {
            let e = camera(Some(bad), Some(100.0)).validate().unwrap_err().to_string();
            assert!(e.contains("camera.exposure_control"), "{bad}: {e}");
        }
    }
}
