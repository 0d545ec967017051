//! The resource limits of every command: how large an input file may be, and how much memory
//! a Monte Carlo study or a rendering may ask for, checked **before** reading past the limit or
//! allocating. A hostile or mistaken input (`/dev/zero` as a config, a camera of 65536 px, a
//! trial count of 2^64 − 1) gets a typed error quoting the limit, never an allocation that
//! takes the machine.
//!
//! | limit | default | set with |
//! |---|---|---|
//! | text input (config, JSON, CSV, YAML, points file, camera file) | [`DEFAULT_MAX_TEXT_BYTES`] (64 MiB) | `ACV_MAX_INPUT_BYTES` |
//! | frame file (PGM, PNG, JPEG, TIFF) | [`acv_frames::size::DEFAULT_MAX_FILE_BYTES`] (1 GiB) | `ACV_MAX_INPUT_BYTES` |
//! | memory of `simulate` / `render` | [`DEFAULT_MAX_MEMORY_BYTES`] (2 GiB) | `ACV_MAX_MEMORY_BYTES` |
//! | work of `render` | [`MAX_RENDER_EVALUATIONS`] pixel integrals | — |
//!
//! See docs/errors.md for every refused input and its message.

use std::io;
use std::path::Path;

pub use acv_frames::size::MAX_INPUT_BYTES_ENV;

/// Default largest text input, bytes (64 MiB): a `compare` CSV of 100 000 positions is 20 MB,
/// a config or camera file a few kB.
pub const DEFAULT_MAX_TEXT_BYTES: u64 = 64 << 20;

/// Default memory a `simulate` study or a `render` may plan to use, bytes (2 GiB): the default
/// adaptive study (at most 2·10^6 trials) needs about 0.6 GB, an instrument-camera render 0.1 GB.
pub const DEFAULT_MAX_MEMORY_BYTES: u64 = 2 << 30;

/// The environment variable that sets [`max_memory_bytes`].
pub const MAX_MEMORY_BYTES_ENV: &str = "ACV_MAX_MEMORY_BYTES";

/// Largest number of exact pixel integrals one `acv render` may cost (2^29 = 5.4e8): a
/// defocused board renders the frame once per sub-pixel offset (`supersampling²` times), so
/// in-range settings (64² offsets of a 5 Mpx frame, 2e10 integrals) would run for hours. The
/// default defocus (8² offsets) of the instrument's 2448 × 2048 camera, 3.5e8 integrals, stays
/// within it. Measured: 1.27e8 integrals (16² offsets of 800 × 600) took 78 s in a debug build
/// on the loaded 2-core development machine, so the limit is minutes, not hours.
pub const MAX_RENDER_EVALUATIONS: u64 = 1 << 29;

/// The largest text input, bytes: `ACV_MAX_INPUT_BYTES` if set, else [`DEFAULT_MAX_TEXT_BYTES`].
pub fn max_text_bytes() -> u64 {
    acv_frames::size::input_limit_bytes(DEFAULT_MAX_TEXT_BYTES)
}

/// The memory budget, bytes: `ACV_MAX_MEMORY_BYTES` if set to a positive integer, else
/// [`DEFAULT_MAX_MEMORY_BYTES`].
pub fn max_memory_bytes() -> u64 {
    std::env::var(MAX_MEMORY_BYTES_ENV)
        .ok()
        .and_then(|v| v.trim().parse::<u64>().ok())
        .filter(|&v| v > 0)
        .unwrap_or(DEFAULT_MAX_MEMORY_BYTES)
}

/// A file over the input limit. Carried inside an [`io::Error`] (kind `InvalidData`) so that
/// every command's existing "cannot read FILE: why" message says it without a new variant.
#[derive(Debug, thiserror::Error)]
#[error(
    "TooLarge: {path} is {} bytes, over the input limit of {limit} bytes (set {MAX_INPUT_BYTES_ENV} to change it)",
    size.map_or_else(|| format!("more than {limit}"), |s| s.to_string())
)]
pub struct TooLarge {
    /// The file.
    pub path: String,
    /// Its size, bytes, when it is a regular file (`None`: a pipe or device).
    pub size: Option<u64>,
    /// The limit, bytes.
    pub limit: u64,
}

/// A FIFO or a socket given as an input file: refused unopened (opening a FIFO waits for a
/// writer, forever if there is none).
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("NotRegular: {path} is {kind}: opening it would wait for a writer; give a regular file")]
pub struct NotRegular {
    /// The file.
    pub path: String,
    /// What it is (`"a FIFO (named pipe)"`, `"a socket"`).
    pub kind: &'static str,
}

/// Read a file whole, at most `limit` bytes (reads `limit + 1` at most, so `/dev/zero` is
/// refused too); a FIFO or a socket is refused before it is opened ([`NotRegular`]).
pub fn read_bytes_limited(path: &Path, limit: u64) -> io::Result<Vec<u8>> {
    acv_frames::size::read_bounded(path, limit).map_err(|e| match e {
        acv_frames::size::ReadError::Io(e) => e,
        acv_frames::size::ReadError::NotRegular { kind } => io::Error::new(
            io::ErrorKind::InvalidInput,
            NotRegular {
                path: path.display().to_string(),
                kind,
            },
        ),
        acv_frames::size::ReadError::TooLarge { size, limit } => io::Error::new(
            io::ErrorKind::InvalidData,
            TooLarge {
                path: path.display().to_string(),
                size,
                limit,
            },
        ),
    })
}

/// [`std::fs::read_to_string`] with the text limit ([`max_text_bytes`]): the one way every
/// command reads a text input.
pub fn read_to_string(path: &Path) -> io::Result<String> {
    let bytes = read_bytes_limited(path, max_text_bytes())?;
    String::from_utf8(bytes)
        .map_err(|_| io::Error::new(io::ErrorKind::InvalidData, "stream did not contain valid UTF-8"))
}

/// Memory a planned computation would need, over the budget.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error(
    "Limit: {what} would need {} of memory, over the limit of {} (set {MAX_MEMORY_BYTES_ENV} to change it)",
    human(*need_bytes), human(*limit_bytes)
)]
pub struct OverBudget {
    /// What asked (the key and its value).
    pub what: String,
    /// The estimate, bytes (saturated at `u64::MAX`).
    pub need_bytes: u64,
    /// The budget, bytes.
    pub limit_bytes: u64,
}

/// Bytes in a readable unit (the exact count too, so the message can be checked).
pub fn human(bytes: u64) -> String {
    let b = bytes as f64;
    let (v, u) = if b >= (1u64 << 30) as f64 {
        (b / (1u64 << 30) as f64, "GiB")
    } else if b >= (1u64 << 20) as f64 {
        (b / (1u64 << 20) as f64, "MiB")
    } else {
        (b / 1024.0, "KiB")
    };
    format!("{v:.3e} {u} ({bytes} bytes)")
}

/// Refuse `need_bytes` over [`max_memory_bytes`], naming `what`.
pub fn check_memory(what: impl Into<String>, need_bytes: u64) -> Result<(), OverBudget> {
    let limit_bytes = max_memory_bytes();
    if need_bytes > limit_bytes {
        return Err(OverBudget {
            what: what.into(),
            need_bytes,
            limit_bytes,
        });
    }
    Ok(())
}

/// Work or memory a planned computation would cost, over its limit (a typed error quoting the
/// limit and what the input would need).
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum PlanError {
    /// Over the memory budget.
    #[error("{0}")]
    Memory(#[from] OverBudget),
    /// Over a fixed limit that is not memory (an image side, a work count).
    #[error("Limit: {what} is {value}; the limit is {limit}")]
    Work {
        /// What (the key).
        what: String,
        /// Its value (or the cost it implies).
        value: String,
        /// The limit.
        limit: String,
    },
}

/// Refuse an image size the core cannot take (a side over its limit, more pixels than frame
/// files may have), naming `what`.
pub fn check_image_size(what: &str, width: u64, height: u64) -> Result<(), PlanError> {
    let side = acv_core::image::MAX_DIMENSION as u64;
    if width == 0 || height == 0 || width > side || height > side || width * height > acv_frames::size::MAX_PIXELS {
        return Err(PlanError::Work {
            what: what.into(),
            value: format!("{width}x{height} px"),
            limit: format!(
                "1..={side} px a side and at most {} px in all (the core's image limit)",
                acv_frames::size::MAX_PIXELS
            ),
        });
    }
    Ok(())
}

/// Bytes per stored Monte Carlo trial: 36 outputs as `f32`, and a sorted copy of each for the
/// coverage intervals.
pub const SIM_BYTES_PER_TRIAL: u64 = (acv_sim::mc::trial::OUTPUTS as u64) * 4 * 2;

/// Bytes per trial of the block being run (the trial outputs and their `f64` columns).
pub const SIM_BYTES_PER_BLOCK_TRIAL: u64 = 1024;

/// Bytes per pixel of one image-level trial's frame (electrons `f64`, the exposed `u16` frame,
/// the detector's `f32` scratch and the renderer's tile moments).
pub const RENDER_BYTES_PER_PX: u64 = 8 + 2 + 4 + 24;

/// Memory a Monte Carlo study would need, bytes, and what decides it, before it runs:
/// `trials` stored trials (the fixed count, or the adaptive procedure's `max_trials`), one block
/// in flight, the one-group-at-a-time budget, and at the image level one frame per worker.
pub fn simulate_plan(cfg: &acv_sim::mc::config::SimConfig, trials_per_study: Option<usize>) -> Result<u64, PlanError> {
    let m = &cfg.mc;
    let (key, t) = match trials_per_study.or(m.trials) {
        Some(t) => ("mc.trials (--trials)", t as u64),
        None => ("mc.max_trials", m.max_trials as u64),
    };
    let block = (m.block_trials as u64).min(t);
    let mut need = t
        .saturating_mul(SIM_BYTES_PER_TRIAL)
        .saturating_add(block.saturating_mul(SIM_BYTES_PER_BLOCK_TRIAL))
        .saturating_add((m.budget_trials as u64).saturating_mul(SIM_BYTES_PER_TRIAL));
    let mut what = format!(
        "{key} = {t} (block_trials = {}, budget_trials = {})",
        m.block_trials, m.budget_trials
    );
    if m.level == acv_sim::mc::config::Level::Image {
        let (w, h) = (cfg.camera.width_px as u64, cfg.camera.height_px as u64);
        check_image_size("camera.width_px x height_px at the image level", w, h)?;
        let workers = std::thread::available_parallelism().map_or(1, |n| n.get()) as u64;
        need = need.saturating_add(w * h * RENDER_BYTES_PER_PX * workers);
        what += &format!(" at the image level with a {w}x{h} px camera on {workers} workers");
    }
    check_memory(what, need)?;
    Ok(need)
}

/// The cost of rendering one scene: `(pixel integrals, bytes)`. A defocused board is rendered
/// once per sub-pixel offset (`supersampling²`) on a frame grown by the disc; an Airy spot
/// integrates its exact rings by 8 × 8 points over the window's disc.
pub fn render_plan(scene: &crate::render::SceneFile) -> Result<(u64, u64), PlanError> {
    use crate::render::SceneFile;
    let cam = match scene {
        SceneFile::Board(s) => &s.camera,
        SceneFile::Spot(s) => &s.camera,
    };
    let (w, h) = (u64::from(cam.width), u64::from(cam.height));
    if w == 0 || h == 0 {
        // An empty camera is the scene validator's to refuse (InvalidScene), not a cost.
        return Ok((0, 0));
    }
    check_image_size("camera.width x height", w, h)?;
    let (evals, what) = match scene {
        SceneFile::Board(s) => match s.blur {
            acv_sim::Blur::Defocus {
                radius_px,
                supersampling,
                ..
            } => {
                let grow = if radius_px.is_finite() {
                    2 * (radius_px.max(0.0).ceil() as u64) + 2
                } else {
                    u64::MAX
                };
                let n = u64::from(supersampling);
                let e = (n * n).saturating_mul(w.saturating_add(grow).saturating_mul(h.saturating_add(grow)));
                (
                    e,
                    format!("blur.defocus (radius_px = {radius_px}, supersampling = {supersampling}) on {w}x{h} px"),
                )
            }
            _ => (w * h, format!("a {w}x{h} px frame")),
        },
        SceneFile::Spot(s) => match s.spot {
            acv_sim::SpotShape::Airy { window_radius_px, .. } => {
                let r = if window_radius_px.is_finite() {
                    window_radius_px.max(0.0)
                } else {
                    f64::MAX
                };
                let disc = (std::f64::consts::PI * r * r).min((w * h) as f64);
                (
                    (disc * 64.0) as u64 + w * h,
                    format!("spot.airy.window_radius_px = {window_radius_px} on {w}x{h} px"),
                )
            }
            _ => (w * h, format!("a {w}x{h} px frame")),
        },
    };
    if evals > MAX_RENDER_EVALUATIONS {
        return Err(PlanError::Work {
            what,
            value: format!("{evals} pixel integrals"),
            limit: format!("{MAX_RENDER_EVALUATIONS} pixel integrals per render"),
        });
    }
    let need = w * h * RENDER_BYTES_PER_PX;
    check_memory(format!("rendering a {w}x{h} px frame"), need)?;
    Ok((evals, need))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::SceneFile;

    /// The render limit keeps what the instrument renders and refuses what would run for hours.
    #[test]
    fn render_plan_accepts_the_default_defocus_and_refuses_the_costly_one() {
        let mut s = acv_sim::BoardScene::instrument_5m();
        assert_eq!((s.camera.width, s.camera.height), (2448, 2048));
        let defocus = |n| acv_sim::Blur::Defocus {
            radius_px: 50.0,
            sigma_px: 0.0,
            supersampling: n,
        };
        s.blur = defocus(acv_sim::scene::DEFOCUS_SUPERSAMPLING);
        let (evals, bytes) = render_plan(&SceneFile::Board(s.clone())).unwrap();
        assert_eq!(evals, 64 * 2550 * 2150);
        assert_eq!(bytes, 2448 * 2048 * RENDER_BYTES_PER_PX);
        s.blur = defocus(64);
        let e = render_plan(&SceneFile::Board(s.clone())).unwrap_err().to_string();
        assert!(e.starts_with("Limit: blur.defocus") && e.contains("536870912"), "{e}");
        s.camera.width = 65536;
        let e = render_plan(&SceneFile::Board(s)).unwrap_err().to_string();
        assert!(e.contains("65536x2048 px"), "{e}");
    }

    /// The default adaptive study fits the default budget; 2^64 - 1 trials saturate, never wrap.
    #[test]
    fn simulate_plan_counts_without_overflow() {
        let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/fixtures/sim/paper-5m.toml")).unwrap();
        let cfg = acv_sim::mc::config::SimConfig::from_toml(&text).unwrap();
        let need = simulate_plan(&cfg, None).unwrap();
        assert!(need < DEFAULT_MAX_MEMORY_BYTES / 2, "{need}");
        let e = simulate_plan(&cfg, Some(usize::MAX)).unwrap_err();
        match e {
            PlanError::Memory(o) => assert_eq!(o.need_bytes, u64::MAX),
            other => panic!("{other}"),
        }
    }
}
