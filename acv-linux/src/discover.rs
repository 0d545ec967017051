//! What devices this machine has, for `acv devices`: the V4L2 capture nodes with their formats,
//! sizes and controls, the GPIO chips with their lines, and the I²C buses.
//!
//! Each listing reads only what the kernel exposes to every user (sysfs, `QUERYCAP`,
//! `ENUM_FMT`, `ENUM_FRAMESIZES`, `QUERYCTRL`, the GPIO chip and line info); nothing is
//! configured or streamed. A machine without a kind of device gives an empty list, not an
//! error; a node that cannot be opened (permissions, busy) is listed with the reason instead of
//! its details, so that one bad node does not hide the others.

use std::path::{Path, PathBuf};

use crate::v4l2::{Camera, FrameSizes};

/// One V4L2 capture node.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraInfo {
    /// The node (`/dev/videoN`).
    pub path: PathBuf,
    /// Its sysfs name (what `[devices.camera] name` matches).
    pub name: String,
    /// Details, or why the node could not be queried.
    pub details: Result<CameraDetails, String>,
}

/// What a capture node offers.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraDetails {
    /// The driver.
    pub driver: String,
    /// The device's name.
    pub card: String,
    /// Where it is attached (what `[devices.camera] bus_info` matches).
    pub bus_info: String,
    /// Pixel formats (FourCC, description, sizes).
    pub formats: Vec<(String, String, Vec<FrameSizes>)>,
    /// Controls: (id, name, minimum, maximum, default).
    pub controls: Vec<(u32, String, i32, i32, i32)>,
}

/// One GPIO chip.
#[derive(Clone, Debug, PartialEq)]
pub struct GpioChipInfo {
    /// The chip (`/dev/gpiochipN`).
    pub path: PathBuf,
    /// Its label (what `[devices.led] chip` may name).
    pub label: String,
    /// Lines: (offset, name, consumer if in use).
    pub lines: Vec<(u32, String, Option<String>)>,
}

/// One I²C bus.
#[derive(Clone, Debug, PartialEq)]
pub struct I2cBusInfo {
    /// The bus node (`/dev/i2c-N`).
    pub path: PathBuf,
    /// The adapter's name from sysfs.
    pub name: String,
}

fn sysfs_entries(dir: &Path) -> Vec<(String, String)> {
    let Ok(rd) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut out: Vec<(String, String)> = rd
        .flatten()
        .map(|e| {
            let name = std::fs::read_to_string(e.path().join("name")).unwrap_or_default();
            (e.file_name().to_string_lossy().into_owned(), name.trim_end().to_owned())
        })
        .collect();
    out.sort();
    out
}

/// The V4L2 capture nodes (nodes that are not capture devices, such as metadata or output
/// nodes, are left out).
pub fn cameras() -> Vec<CameraInfo> {
    let mut out = Vec::new();
    for (node, name) in sysfs_entries(Path::new("/sys/class/video4linux")) {
        if !node.starts_with("video") {
            continue;
        }
        let path = Path::new("/dev").join(&node);
        let details = match Camera::open(&path) {
            Ok(cam) => Ok(details(&cam)),
            Err(crate::v4l2::CameraError::NotACaptureDevice { .. }) => continue,
            Err(e) => Err(e.to_string()),
        };
        out.push(CameraInfo { path, name, details });
    }
    out
}

fn details(cam: &Camera) -> CameraDetails {
    let formats = cam
        .formats()
        .unwrap_or_default()
        .into_iter()
        .map(|(f, d)| {
            (
                f.to_string().trim_end().to_owned(),
                d,
                cam.frame_sizes(f).unwrap_or_default(),
            )
        })
        .collect();
    let controls = cam
        .controls()
        .all()
        .unwrap_or_default()
        .into_iter()
        .map(|c| (c.id, c.name, c.minimum, c.maximum, c.default_value))
        .collect();
    CameraDetails {
        driver: cam.driver().to_owned(),
        card: cam.card().to_owned(),
        bus_info: cam.bus_info().to_owned(),
        formats,
        controls,
    }
}

/// The GPIO chips and their lines.
pub fn gpio_chips() -> Vec<GpioChipInfo> {
    let Ok(chips) = gpiocdev::chip::chips() else {
        return Vec::new();
    };
    let mut out = Vec::new();
    for path in chips {
        let Ok(chip) = gpiocdev::chip::Chip::from_path(&path) else {
            continue;
        };
        let Ok(info) = chip.info() else { continue };
        let lines = (0..info.num_lines)
            .filter_map(|o| chip.line_info(o).ok())
            .map(|l| (l.offset, l.name, l.used.then_some(l.consumer)))
            .collect();
        out.push(GpioChipInfo {
            path,
            label: info.label,
            lines,
        });
    }
    out
}

/// The I²C buses that have a character device (`i2c-dev` loaded).
pub fn i2c_buses() -> Vec<I2cBusInfo> {
    sysfs_entries(Path::new("/sys/class/i2c-dev"))
        .into_iter()
        .map(|(node, name)| I2cBusInfo {
            path: Path::new("/dev").join(node),
            name,
        })
        .collect()
}

/// The bus node of the I²C adapter named `name` (sysfs), if any.
pub fn find_i2c_bus(name: &str) -> Option<PathBuf> {
    i2c_buses().into_iter().find(|b| b.name == name).map(|b| b.path)
}

/// The capture node whose `bus_info` is `bus_info`, if any.
pub fn find_camera_by_bus_info(bus_info: &str) -> Option<PathBuf> {
    cameras()
        .into_iter()
        .find(|c| c.details.as_ref().is_ok_and(|d| d.bus_info == bus_info))
        .map(|c| c.path)
}
