//! A V4L2 capture device: monochrome formats, MMAP streaming, controls, frame timestamps.
//!
//! [`Camera`] is the safe layer over the few V4L2 ioctls in [`sys`]; the `acv-hal` image sensor
//! ([`crate::sensor::V4l2Sensor`]) and the focus actuator ([`crate::focus::V4l2Focus`]) are built
//! on it. It is usable on its own (the host tool can borrow frames zero-copy through
//! [`Frame::view_u8`] / [`Frame::view_u16`], whose row stride is the driver's `bytesperline`).
//!
//! Streaming: [`Camera::start`] allocates and maps `buffers` MMAP buffers, queues them all and
//! starts the stream; [`Camera::next_frame`] waits (with a timeout) for the next filled buffer,
//! lends it to a closure and queues it again; [`Camera::drain`] requeues every buffer the driver
//! has already filled, so the next frame is one that completes after the call. Any streaming
//! error stops the stream and frees the buffers, so the next capture starts afresh (this is the
//! recovery V4L2 documents for `EIO` after a fatal driver error).

pub mod output;
pub mod sys;

use std::fs::{File, OpenOptions};
use std::os::fd::{AsFd, BorrowedFd};
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant as StdInstant};

use acv_core::image::{ImageError, ImageView};
use nix::errno::Errno;
use nix::poll::{PollFd, PollFlags, PollTimeout};

pub use sys::{CtrlDesc, Fract, PixFormat};

/// `V4L2_CID_EXPOSURE` (user class, driver-specific units).
pub const CID_EXPOSURE: u32 = 0x0098_0911;
/// `V4L2_CID_AUTOGAIN`.
pub const CID_AUTOGAIN: u32 = 0x0098_0912;
/// `V4L2_CID_GAIN` (driver-specific units).
pub const CID_GAIN: u32 = 0x0098_0913;
/// `V4L2_CID_EXPOSURE_AUTO` (menu; 1 = `V4L2_EXPOSURE_MANUAL`).
pub const CID_EXPOSURE_AUTO: u32 = 0x009a_0901;
/// `V4L2_CID_EXPOSURE_ABSOLUTE` (units of 100 µs).
pub const CID_EXPOSURE_ABSOLUTE: u32 = 0x009a_0902;
/// `V4L2_CID_FOCUS_ABSOLUTE` (driver-specific units).
pub const CID_FOCUS_ABSOLUTE: u32 = 0x009a_090a;
/// `V4L2_CID_FOCUS_AUTO` (boolean).
pub const CID_FOCUS_AUTO: u32 = 0x009a_090c;
/// `V4L2_EXPOSURE_MANUAL`.
pub const EXPOSURE_MANUAL: i32 = 1;

/// A V4L2 pixel format code.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct FourCc(pub u32);

impl FourCc {
    /// From its four characters (`b"Y16 "`).
    pub const fn new(c: &[u8; 4]) -> Self {
        FourCc(u32::from_le_bytes(*c))
    }

    /// `GREY`: 8-bit luminance.
    pub const GREY: FourCc = FourCc::new(b"GREY");
    /// `Y10 `: 10-bit luminance in the low bits of little-endian 16-bit words.
    pub const Y10: FourCc = FourCc::new(b"Y10 ");
    /// `Y12 `: 12-bit luminance in little-endian 16-bit words.
    pub const Y12: FourCc = FourCc::new(b"Y12 ");
    /// `Y16 `: 16-bit little-endian luminance.
    pub const Y16: FourCc = FourCc::new(b"Y16 ");

    /// Bytes per pixel and significant bits of the monochrome formats this crate reads.
    pub const fn mono_layout(self) -> Option<(u32, u8)> {
        match self {
            FourCc::GREY => Some((1, 8)),
            FourCc::Y10 => Some((2, 10)),
            FourCc::Y12 => Some((2, 12)),
            FourCc::Y16 => Some((2, 16)),
            _ => None,
        }
    }
}

impl core::fmt::Display for FourCc {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        let b = self.0.to_le_bytes();
        for c in b {
            let c = if c.is_ascii_graphic() || c == b' ' {
                c as char
            } else {
                '?'
            };
            write!(f, "{c}")?;
        }
        Ok(())
    }
}

/// Why a camera operation failed.
#[derive(Debug, thiserror::Error, Clone, PartialEq, Eq)]
#[non_exhaustive]
pub enum CameraError {
    /// No video node with this sysfs name.
    #[error("no V4L2 device named {name:?} under /sys/class/video4linux")]
    NotFound {
        /// The name looked for.
        name: String,
    },
    /// The node exists but cannot be opened.
    #[error("cannot open {path}: {errno}")]
    Open {
        /// The node.
        path: PathBuf,
        /// The error.
        errno: Errno,
    },
    /// The node is not a streaming video capture device.
    #[error("{path} is not a streaming video capture device (device caps {caps:#010x})")]
    NotACaptureDevice {
        /// The node.
        path: PathBuf,
        /// Its device capabilities.
        caps: u32,
    },
    /// The node is not a video output that accepts `write(2)` ([`output::VideoOutput`]).
    #[error("{path} is not a video output device with write() (device caps {caps:#010x})")]
    NotAnOutputDevice {
        /// The node.
        path: PathBuf,
        /// Its device capabilities.
        caps: u32,
    },
    /// An ioctl failed.
    #[error("{op} failed: {errno} ({})", errno.desc())]
    Ioctl {
        /// The ioctl.
        op: &'static str,
        /// The error.
        errno: Errno,
    },
    /// The device is gone (unplugged, driver unbound): every further call fails.
    #[error("the V4L2 device was disconnected")]
    Disconnected,
    /// The driver does not offer the requested format as asked.
    #[error("format {width}x{height} {fourcc} refused: the driver offers {got_width}x{got_height} {got_fourcc}")]
    FormatRefused {
        /// Requested width, px.
        width: u32,
        /// Requested height, px.
        height: u32,
        /// Requested format.
        fourcc: FourCc,
        /// The driver's width, px.
        got_width: u32,
        /// The driver's height, px.
        got_height: u32,
        /// The driver's format.
        got_fourcc: FourCc,
    },
    /// A format this crate does not read (only GREY, Y10, Y12, Y16).
    #[error("pixel format {0} is not a supported monochrome format (GREY, Y10, Y12, Y16)")]
    UnsupportedFormat(FourCc),
    /// The driver's row length is not a whole number of pixels or shorter than a row.
    #[error("driver row stride {bytesperline} B does not hold {width} px of {bytes_per_px} B")]
    BadStride {
        /// `bytesperline`.
        bytesperline: u32,
        /// Width, px.
        width: u32,
        /// Bytes per pixel.
        bytes_per_px: u32,
    },
    /// Streaming was requested before a format was set.
    #[error("no format set: call set_format before capturing")]
    NoFormat,
    /// The device has no such control.
    #[error("the device has no {what} control (id {id:#010x})")]
    NoSuchControl {
        /// What it is for.
        what: &'static str,
        /// Its id.
        id: u32,
    },
    /// A control value outside the control's range.
    #[error("{what} {value} is outside the device's range {min}..={max}")]
    OutOfRange {
        /// What it is for.
        what: &'static str,
        /// The value asked for (in the control's units).
        value: i64,
        /// The control's minimum.
        min: i32,
        /// The control's maximum.
        max: i32,
    },
    /// The control exists but refused the value (read-only, busy, inactive).
    #[error("the {what} control refused the value: {errno} ({})", errno.desc())]
    ControlRefused {
        /// What it is for.
        what: &'static str,
        /// The error.
        errno: Errno,
    },
    /// An exposure control unit that is not a positive, finite number of µs.
    #[error("the exposure control's unit must be a positive, finite number of µs")]
    InvalidExposureUnit,
    /// No frame completed within the timeout.
    #[error("no frame within {timeout_us} µs")]
    Timeout {
        /// The timeout, µs.
        timeout_us: u64,
    },
    /// The driver returned a buffer flagged `V4L2_BUF_FLAG_ERROR`: its data are not usable.
    #[error("frame {sequence} was returned with V4L2_BUF_FLAG_ERROR (corrupt data)")]
    CorruptFrame {
        /// Its sequence number.
        sequence: u32,
    },
    /// The stream failed (`EIO` after a fatal driver error, a failing `QBUF` / `STREAMON`);
    /// it has been stopped and the next capture restarts it.
    #[error("streaming failed in {op}: {errno} ({}); the stream was stopped", errno.desc())]
    Streaming {
        /// The ioctl.
        op: &'static str,
        /// The error.
        errno: Errno,
    },
    /// The driver's buffer timestamps are not on `CLOCK_MONOTONIC`.
    #[error("buffer timestamps are not on CLOCK_MONOTONIC (flags {flags:#010x})")]
    ClockNotMonotonic {
        /// The buffer flags.
        flags: u32,
    },
    /// The buffer holds fewer bytes than the format needs.
    #[error("short frame: {bytesused} B for a format that needs {needed} B")]
    ShortFrame {
        /// Bytes in the buffer.
        bytesused: u32,
        /// Bytes the format needs.
        needed: usize,
    },
}

fn ioctl_err(op: &'static str, errno: Errno) -> CameraError {
    if errno == Errno::ENODEV {
        CameraError::Disconnected
    } else {
        CameraError::Ioctl { op, errno }
    }
}

fn stream_err(op: &'static str, errno: Errno) -> CameraError {
    if errno == Errno::ENODEV {
        CameraError::Disconnected
    } else {
        CameraError::Streaming { op, errno }
    }
}

/// The video node whose sysfs name is `name` (e.g. `vivid-000-vid-cap`): the stable way to find
/// a device, node numbers depend on probe order.
pub fn find_node(name: &str) -> Result<PathBuf, CameraError> {
    let not_found = || CameraError::NotFound { name: name.to_owned() };
    let dir = std::fs::read_dir("/sys/class/video4linux").map_err(|_| not_found())?;
    let mut hits: Vec<PathBuf> = dir
        .flatten()
        .filter(|e| std::fs::read_to_string(e.path().join("name")).is_ok_and(|n| n.trim_end() == name))
        .map(|e| Path::new("/dev").join(e.file_name()))
        .collect();
    hits.sort();
    hits.into_iter().next().ok_or_else(not_found)
}

/// Frame sizes a device offers for one pixel format (`VIDIOC_ENUM_FRAMESIZES`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FrameSizes {
    /// One size.
    Discrete {
        /// Width, px.
        width: u32,
        /// Height, px.
        height: u32,
    },
    /// A range (continuous when the steps are 1).
    Stepwise {
        /// Smallest width, px.
        min_width: u32,
        /// Largest width, px.
        max_width: u32,
        /// Width step, px.
        step_width: u32,
        /// Smallest height, px.
        min_height: u32,
        /// Largest height, px.
        max_height: u32,
        /// Height step, px.
        step_height: u32,
    },
}

/// The active capture format, as the driver chose it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ActiveFormat {
    /// Width, px.
    pub width: u32,
    /// Height, px.
    pub height: u32,
    /// Pixel format.
    pub fourcc: FourCc,
    /// Row stride, bytes (`bytesperline`).
    pub bytesperline: u32,
    /// Bytes per pixel.
    pub bytes_per_px: u32,
    /// Significant bits per pixel.
    pub bits: u8,
}

impl ActiveFormat {
    /// Row stride, px.
    pub fn stride_px(&self) -> u32 {
        self.bytesperline / self.bytes_per_px
    }

    /// Bytes a frame occupies: `(height − 1) · bytesperline + width · bytes_per_px`.
    pub fn frame_bytes(&self) -> usize {
        (self.height as usize - 1) * self.bytesperline as usize + (self.width * self.bytes_per_px) as usize
    }
}

/// One filled buffer, lent by [`Camera::next_frame`].
#[derive(Debug)]
pub struct Frame<'a> {
    /// The frame's bytes (`bytesused` of them).
    pub data: &'a [u8],
    /// Its format.
    pub format: ActiveFormat,
    /// The driver's frame counter (gaps are dropped frames).
    pub sequence: u32,
    /// The V4L2 buffer timestamp on `CLOCK_MONOTONIC`, µs.
    pub timestamp_us: i64,
    /// True if the timestamp marks the start of exposure (`V4L2_BUF_FLAG_TSTAMP_SRC_SOE`),
    /// false for the end of the frame (the default of most drivers).
    pub timestamp_is_start_of_exposure: bool,
}

impl<'a> Frame<'a> {
    /// The frame as an 8-bit view (GREY), row stride = `bytesperline`; a 16-bit format is
    /// [`ImageError::InvalidBitDepth`].
    pub fn view_u8(&self) -> Result<ImageView<'a, u8>, ImageError> {
        let f = self.format;
        if f.bytes_per_px != 1 {
            return Err(ImageError::InvalidBitDepth);
        }
        ImageView::from_stride_bytes(self.data, f.width as usize, f.height as usize, f.bytesperline as usize)
    }

    /// The frame as a 16-bit view (Y10, Y12, Y16; little-endian host), row stride =
    /// `bytesperline / 2`, with the format's significant bits; GREY (or a big-endian host) is
    /// [`ImageError::InvalidBitDepth`].
    pub fn view_u16(&self) -> Result<ImageView<'a, u16>, ImageError> {
        let f = self.format;
        if f.bytes_per_px != 2 || cfg!(target_endian = "big") {
            return Err(ImageError::InvalidBitDepth);
        }
        let n = self.data.len() / 2 * 2;
        // The mapping is page-aligned, so the cast cannot fail on alignment.
        let px: &'a [u16] = bytemuck::try_cast_slice(&self.data[..n]).map_err(|_| ImageError::StrideNotAligned {
            stride_bytes: f.bytesperline as usize,
            pixel_bytes: 2,
        })?;
        ImageView::from_stride_bytes(px, f.width as usize, f.height as usize, f.bytesperline as usize)?
            .with_bits(f.bits)
    }
}

struct Stream {
    maps: Vec<sys::Mapping>,
}

/// A V4L2 video capture device.
pub struct Camera {
    file: File,
    path: PathBuf,
    driver: String,
    card: String,
    bus_info: String,
    format: Option<ActiveFormat>,
    buffers: u32,
    stream: Option<Stream>,
    exposure: ExposureControl,
}

impl core::fmt::Debug for Camera {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Camera")
            .field("path", &self.path)
            .field("driver", &self.driver)
            .field("card", &self.card)
            .field("format", &self.format)
            .field("streaming", &self.stream.is_some())
            .finish()
    }
}

/// Which control sets the exposure time.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub enum ExposureControl {
    /// `V4L2_CID_EXPOSURE_ABSOLUTE`, 100 µs units (UVC cameras), automatic exposure switched to
    /// manual first.
    #[default]
    Absolute,
    /// Another integer control whose unit the caller knows: e.g. `V4L2_CID_EXPOSURE`
    /// ([`CID_EXPOSURE`]) of a sensor driver counting lines, with the line time as the unit.
    Control {
        /// The control.
        id: u32,
        /// Microseconds per control unit.
        us_per_unit: f64,
    },
}

/// Buffers requested by default: enough to keep streaming while one is lent out.
pub const DEFAULT_BUFFERS: u32 = 4;

impl Camera {
    /// Opens the video node at `path` (non-blocking; waits use `poll` with a timeout) and checks
    /// that it is a streaming capture device.
    pub fn open(path: impl AsRef<Path>) -> Result<Camera, CameraError> {
        let path = path.as_ref().to_path_buf();
        let file = OpenOptions::new()
            .read(true)
            .write(true)
            .custom_flags(nix::fcntl::OFlag::O_NONBLOCK.bits() | nix::fcntl::OFlag::O_CLOEXEC.bits())
            .open(&path)
            .map_err(|e| CameraError::Open {
                path: path.clone(),
                errno: Errno::from_raw(e.raw_os_error().unwrap_or(0)),
            })?;
        let cap = sys::querycap(file.as_fd()).map_err(|e| ioctl_err("VIDIOC_QUERYCAP", e))?;
        let caps = if cap.capabilities & sys::CAP_DEVICE_CAPS != 0 {
            cap.device_caps
        } else {
            cap.capabilities
        };
        if caps & sys::CAP_VIDEO_CAPTURE == 0 || caps & sys::CAP_STREAMING == 0 {
            return Err(CameraError::NotACaptureDevice { path, caps });
        }
        Ok(Camera {
            file,
            path,
            driver: sys::c_str(&cap.driver),
            card: sys::c_str(&cap.card),
            bus_info: sys::c_str(&cap.bus_info),
            format: None,
            buffers: DEFAULT_BUFFERS,
            stream: None,
            exposure: ExposureControl::Absolute,
        })
    }

    /// Opens the video node whose sysfs name is `name` (see [`find_node`]).
    pub fn open_by_name(name: &str) -> Result<Camera, CameraError> {
        Camera::open(find_node(name)?)
    }

    fn fd(&self) -> BorrowedFd<'_> {
        self.file.as_fd()
    }

    /// The node's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The driver's name (`VIDIOC_QUERYCAP`).
    pub fn driver(&self) -> &str {
        &self.driver
    }

    /// The device's name (`VIDIOC_QUERYCAP`).
    pub fn card(&self) -> &str {
        &self.card
    }

    /// Selects the DV timings preset of `width` × `height` (the first the driver lists) on a
    /// node with an HDMI-like input, before [`Camera::set_format`]; returns its pixel clock, Hz.
    /// `FormatRefused` when the node lists no such preset.
    pub fn set_dv_timings(&mut self, width: u32, height: u32) -> Result<u64, CameraError> {
        output::set_dv_timings(self.fd(), width, height)
    }

    /// Where the device is attached (`VIDIOC_QUERYCAP`'s `bus_info`, e.g. `usb-0000:00:14.0-2`):
    /// stable across replugs into the same port, unlike the node number.
    pub fn bus_info(&self) -> &str {
        &self.bus_info
    }

    /// The frame sizes the device offers for `fourcc`.
    pub fn frame_sizes(&self, fourcc: FourCc) -> Result<Vec<FrameSizes>, CameraError> {
        let mut out = Vec::new();
        for i in 0..4096 {
            match sys::enum_framesizes(self.fd(), fourcc.0, i).map_err(|e| ioctl_err("VIDIOC_ENUM_FRAMESIZES", e))? {
                Some(d) if d.type_ == sys::FRMSIZE_TYPE_DISCRETE => out.push(FrameSizes::Discrete {
                    width: d.size[0],
                    height: d.size[1],
                }),
                Some(d) => {
                    out.push(FrameSizes::Stepwise {
                        min_width: d.size[0],
                        max_width: d.size[1],
                        step_width: d.size[2],
                        min_height: d.size[3],
                        max_height: d.size[4],
                        step_height: d.size[5],
                    });
                    break; // a range is the only entry
                }
                None => break,
            }
        }
        Ok(out)
    }

    /// The capture formats the device lists (FourCC, description).
    pub fn formats(&self) -> Result<Vec<(FourCc, String)>, CameraError> {
        let mut out = Vec::new();
        for i in 0.. {
            match sys::enum_fmt(self.fd(), i).map_err(|e| ioctl_err("VIDIOC_ENUM_FMT", e))? {
                Some((f, d)) => out.push((FourCc(f), d)),
                None => break,
            }
        }
        Ok(out)
    }

    /// Sets the capture format: exactly `width × height` in `fourcc` (GREY, Y10, Y12, Y16),
    /// progressive, with rows of at least `bytesperline` bytes (0: the driver's minimum). Stops
    /// the stream and frees its buffers first (V4L2 refuses a new format while buffers exist).
    /// The driver may pad rows further; [`Camera::format`] tells the stride it chose.
    pub fn set_format(
        &mut self,
        width: u32,
        height: u32,
        fourcc: FourCc,
        bytesperline: u32,
    ) -> Result<ActiveFormat, CameraError> {
        let (bytes_per_px, bits) = fourcc.mono_layout().ok_or(CameraError::UnsupportedFormat(fourcc))?;
        self.stop()?;
        self.format = None;
        let req = PixFormat {
            width,
            height,
            pixelformat: fourcc.0,
            field: sys::FIELD_NONE,
            bytesperline,
            ..PixFormat::default()
        };
        let got = sys::s_fmt(self.fd(), req).map_err(|e| ioctl_err("VIDIOC_S_FMT", e))?;
        if got.width != width || got.height != height || got.pixelformat != fourcc.0 {
            return Err(CameraError::FormatRefused {
                width,
                height,
                fourcc,
                got_width: got.width,
                got_height: got.height,
                got_fourcc: FourCc(got.pixelformat),
            });
        }
        if got.bytesperline % bytes_per_px != 0 || got.bytesperline < width * bytes_per_px {
            return Err(CameraError::BadStride {
                bytesperline: got.bytesperline,
                width,
                bytes_per_px,
            });
        }
        let f = ActiveFormat {
            width,
            height,
            fourcc,
            bytesperline: got.bytesperline,
            bytes_per_px,
            bits,
        };
        self.format = Some(f);
        Ok(f)
    }

    /// The active format (`None` before [`Camera::set_format`]).
    pub fn format(&self) -> Option<ActiveFormat> {
        self.format
    }

    /// Requests a frame interval (`VIDIOC_S_PARM`); returns the driver's choice.
    pub fn set_frame_interval(&mut self, interval: Fract) -> Result<Fract, CameraError> {
        sys::s_frame_interval(self.fd(), interval).map_err(|e| ioctl_err("VIDIOC_S_PARM", e))
    }

    /// The frame interval (`VIDIOC_G_PARM`).
    pub fn frame_interval(&self) -> Result<Fract, CameraError> {
        sys::g_frame_interval(self.fd()).map_err(|e| ioctl_err("VIDIOC_G_PARM", e))
    }

    /// Number of buffers the next [`Camera::start`] requests (≥ 2).
    pub fn set_buffer_count(&mut self, n: u32) {
        self.buffers = n.max(2);
    }

    /// True while streaming.
    pub fn is_streaming(&self) -> bool {
        self.stream.is_some()
    }

    /// Allocates, maps and queues the buffers and starts streaming (no-op while streaming).
    pub fn start(&mut self) -> Result<(), CameraError> {
        if self.stream.is_some() {
            return Ok(());
        }
        let f = self.format.ok_or(CameraError::NoFormat)?;
        let n = sys::reqbufs(self.fd(), self.buffers).map_err(|e| stream_err("VIDIOC_REQBUFS", e))?;
        let r = self.map_and_start(n, f);
        if r.is_err() {
            // Leave no buffers behind: the next start must be able to REQBUFS again.
            let _ = sys::stream(self.fd(), false);
            let _ = sys::reqbufs(self.fd(), 0);
        }
        r
    }

    fn map_and_start(&mut self, n: u32, f: ActiveFormat) -> Result<(), CameraError> {
        if n == 0 {
            return Err(CameraError::Streaming {
                op: "VIDIOC_REQBUFS",
                errno: Errno::ENOMEM,
            });
        }
        let mut maps = Vec::with_capacity(n as usize);
        for i in 0..n {
            let (offset, len) = sys::querybuf(self.fd(), i).map_err(|e| stream_err("VIDIOC_QUERYBUF", e))?;
            if (len as usize) < f.frame_bytes() {
                return Err(CameraError::ShortFrame {
                    bytesused: len,
                    needed: f.frame_bytes(),
                });
            }
            maps.push(sys::Mapping::new(self.fd(), offset, len).map_err(|e| stream_err("mmap", e))?);
        }
        for i in 0..n {
            sys::qbuf(self.fd(), i).map_err(|e| stream_err("VIDIOC_QBUF", e))?;
        }
        sys::stream(self.fd(), true).map_err(|e| stream_err("VIDIOC_STREAMON", e))?;
        self.stream = Some(Stream { maps });
        Ok(())
    }

    /// Stops streaming and frees the buffers (no-op when not streaming).
    pub fn stop(&mut self) -> Result<(), CameraError> {
        let Some(stream) = self.stream.take() else {
            return Ok(());
        };
        let off = sys::stream(self.fd(), false);
        drop(stream);
        let free = sys::reqbufs(self.fd(), 0);
        off.map_err(|e| ioctl_err("VIDIOC_STREAMOFF", e))?;
        free.map_err(|e| ioctl_err("VIDIOC_REQBUFS", e))?;
        Ok(())
    }

    /// Tears the stream down after a failure and converts the error.
    fn fail(&mut self, e: CameraError) -> CameraError {
        let _ = self.stop();
        self.stream = None;
        e
    }

    /// Requeues every buffer the driver has already filled (they hold frames that completed
    /// before now); returns how many. Starts the stream if needed.
    pub fn drain(&mut self) -> Result<u32, CameraError> {
        self.start()?;
        let mut n = 0;
        loop {
            match sys::dqbuf(self.fd()) {
                Ok(b) => {
                    n += 1;
                    if let Err(e) = sys::qbuf(self.fd(), b.index) {
                        return Err(self.fail(stream_err("VIDIOC_QBUF", e)));
                    }
                }
                Err(Errno::EAGAIN) => return Ok(n),
                Err(e) => return Err(self.fail(stream_err("VIDIOC_DQBUF", e))),
            }
        }
    }

    /// Waits at most `timeout` for the next filled buffer, lends it to `f` and queues it again.
    /// Starts the stream if needed. A buffer flagged `V4L2_BUF_FLAG_ERROR` is requeued and
    /// reported as [`CameraError::CorruptFrame`]; a timestamp not on `CLOCK_MONOTONIC` as
    /// [`CameraError::ClockNotMonotonic`].
    pub fn next_frame<R>(&mut self, timeout: Duration, f: impl FnOnce(&Frame<'_>) -> R) -> Result<R, CameraError> {
        self.start()?;
        let format = self.format.ok_or(CameraError::NoFormat)?;
        // No deadline at all for a timeout beyond the clock's range (u64::MAX µs, say).
        let deadline = StdInstant::now().checked_add(timeout);
        let b = loop {
            match sys::dqbuf(self.fd()) {
                Ok(b) => break b,
                Err(Errno::EAGAIN) => {}
                Err(e) => return Err(self.fail(stream_err("VIDIOC_DQBUF", e))),
            }
            let left = deadline.map_or(Duration::MAX, |d| d.saturating_duration_since(StdInstant::now()));
            if left.is_zero() {
                return Err(CameraError::Timeout {
                    timeout_us: timeout.as_micros().min(u64::MAX as u128) as u64,
                });
            }
            // Round up so that a sub-millisecond remainder still waits.
            let ms = left.as_micros().div_ceil(1000).min(i32::MAX as u128) as i32;
            let mut fds = [PollFd::new(self.file.as_fd(), PollFlags::POLLIN)];
            match nix::poll::poll(&mut fds, PollTimeout::try_from(ms).unwrap_or(PollTimeout::MAX)) {
                Ok(_) | Err(Errno::EINTR) => {}
                Err(e) => return Err(self.fail(stream_err("poll", e))),
            }
            // POLLERR (a stopped or failed queue) shows as the DQBUF error on the next turn.
        };
        let requeue = |cam: &mut Camera| sys::qbuf(cam.fd(), b.index).map_err(|e| stream_err("VIDIOC_QBUF", e));
        let checked = if b.flags & sys::BUF_FLAG_ERROR != 0 {
            Err(CameraError::CorruptFrame { sequence: b.sequence })
        } else if b.flags & sys::BUF_FLAG_TIMESTAMP_MASK != sys::BUF_FLAG_TIMESTAMP_MONOTONIC {
            Err(CameraError::ClockNotMonotonic { flags: b.flags })
        } else if (b.bytesused as usize) < format.frame_bytes() {
            Err(CameraError::ShortFrame {
                bytesused: b.bytesused,
                needed: format.frame_bytes(),
            })
        } else {
            Ok(())
        };
        let out = match checked {
            Err(e) => Err(e),
            Ok(()) => {
                let stream = self.stream.as_ref().ok_or(CameraError::NoFormat)?;
                let map = stream.maps.get(b.index as usize).ok_or(CameraError::Streaming {
                    op: "VIDIOC_DQBUF",
                    errno: Errno::EINVAL,
                })?;
                let frame = Frame {
                    data: &map.bytes()[..b.bytesused as usize],
                    format,
                    sequence: b.sequence,
                    timestamp_us: b.timestamp_us,
                    timestamp_is_start_of_exposure: b.flags & sys::BUF_FLAG_TSTAMP_SRC_MASK
                        == sys::BUF_FLAG_TSTAMP_SRC_SOE,
                };
                Ok(f(&frame))
            }
        };
        if let Err(e) = requeue(self) {
            return Err(self.fail(e));
        }
        out
    }

    /// The control interface of this node.
    pub fn controls(&self) -> Controls<'_> {
        Controls(self.fd())
    }

    /// Sets the analogue gain (`V4L2_CID_GAIN`, driver units), switching automatic gain off
    /// first where the device has it. Returns the applied value.
    pub fn set_gain(&mut self, gain: i64) -> Result<i32, CameraError> {
        let c = self.controls();
        if c.query(CID_AUTOGAIN)?.is_some() {
            c.set_checked("automatic gain", CID_AUTOGAIN, 0)?;
        }
        c.set_checked("gain", CID_GAIN, gain)
    }

    /// The gain (`V4L2_CID_GAIN`).
    pub fn gain(&self) -> Result<i32, CameraError> {
        let c = self.controls();
        if c.query(CID_GAIN)?.is_none() {
            return Err(CameraError::NoSuchControl {
                what: "gain",
                id: CID_GAIN,
            });
        }
        c.get(CID_GAIN)
    }

    /// Chooses the control [`Camera::set_exposure_us`] uses (default
    /// [`ExposureControl::Absolute`]).
    /// [`ExposureControl::Control`]'s unit must be positive and finite.
    pub fn set_exposure_control(&mut self, control: ExposureControl) -> Result<(), CameraError> {
        if let ExposureControl::Control { us_per_unit, .. } = control
            && (!(us_per_unit > 0.0) || !us_per_unit.is_finite())
        {
            return Err(CameraError::InvalidExposureUnit);
        }
        self.exposure = control;
        Ok(())
    }

    /// Sets the exposure time, µs, through the chosen [`ExposureControl`]: by default
    /// `V4L2_CID_EXPOSURE_ABSOLUTE` (100 µs units, the only exposure control whose unit V4L2
    /// defines), switching automatic exposure to manual first where the device has it. Returns
    /// the applied exposure, µs (rounded to the control's unit).
    pub fn set_exposure_us(&mut self, exposure_us: u32) -> Result<u32, CameraError> {
        if let ExposureControl::Control { id, us_per_unit } = self.exposure {
            let units = (exposure_us as f64 / us_per_unit).round() as i64;
            let v = self.controls().set_checked("exposure", id, units)?;
            return Ok((v.max(0) as f64 * us_per_unit).round().min(u32::MAX as f64) as u32);
        }
        let c = self.controls();
        if c.query(CID_EXPOSURE_ABSOLUTE)?.is_none() {
            return Err(CameraError::NoSuchControl {
                what: "exposure (V4L2_CID_EXPOSURE_ABSOLUTE)",
                id: CID_EXPOSURE_ABSOLUTE,
            });
        }
        if c.query(CID_EXPOSURE_AUTO)?.is_some() {
            c.set_checked("automatic exposure", CID_EXPOSURE_AUTO, EXPOSURE_MANUAL as i64)?;
        }
        let units = (exposure_us as i64 + 50) / 100;
        let v = c.set_checked("exposure (100 µs units)", CID_EXPOSURE_ABSOLUTE, units)?;
        Ok((v.max(0) as u32).saturating_mul(100))
    }
}

impl Drop for Camera {
    fn drop(&mut self) {
        // Best effort: a disconnected device refuses, and a destructor cannot report it.
        let _ = self.stop();
    }
}

/// The control interface of a V4L2 node (a video node or a sub-device such as a lens driver):
/// borrowed from a [`Camera`] or a [`ControlNode`].
#[derive(Clone, Copy, Debug)]
pub struct Controls<'a>(BorrowedFd<'a>);

impl Controls<'_> {
    /// The description of control `id`, `None` if the device has none.
    pub fn query(&self, id: u32) -> Result<Option<CtrlDesc>, CameraError> {
        let d = sys::queryctrl(self.0, id).map_err(|e| ioctl_err("VIDIOC_QUERYCTRL", e))?;
        // A driver may answer for a disabled control; treat it as absent.
        Ok(d.filter(|d| d.id == id && d.flags & sys::CTRL_FLAG_DISABLED == 0))
    }

    /// Every control the device offers (control classes excluded).
    pub fn all(&self) -> Result<Vec<CtrlDesc>, CameraError> {
        let mut out = Vec::new();
        let mut id = 0;
        while let Some(d) =
            sys::queryctrl(self.0, id | sys::CTRL_FLAG_NEXT_CTRL).map_err(|e| ioctl_err("VIDIOC_QUERYCTRL", e))?
        {
            if d.id <= id {
                break; // a driver that does not advance would loop forever
            }
            id = d.id;
            if d.flags & sys::CTRL_FLAG_DISABLED == 0 && d.type_ != sys::CTRL_TYPE_CTRL_CLASS {
                out.push(d);
            }
        }
        Ok(out)
    }

    /// The control named `name` (the driver's name, e.g. `"Test Pattern"`).
    pub fn find(&self, name: &str) -> Result<Option<CtrlDesc>, CameraError> {
        Ok(self.all()?.into_iter().find(|d| d.name == name))
    }

    /// The items of a menu control: (index, name).
    pub fn menu_items(&self, d: &CtrlDesc) -> Result<Vec<(u32, String)>, CameraError> {
        let mut out = Vec::new();
        if d.type_ != sys::CTRL_TYPE_MENU && d.type_ != sys::CTRL_TYPE_INTEGER_MENU {
            return Ok(out);
        }
        for i in d.minimum.max(0)..=d.maximum.max(0) {
            if let Some(n) = sys::querymenu(self.0, d.id, i as u32).map_err(|e| ioctl_err("VIDIOC_QUERYMENU", e))? {
                out.push((i as u32, n));
            }
        }
        Ok(out)
    }

    /// Reads control `id`.
    pub fn get(&self, id: u32) -> Result<i32, CameraError> {
        sys::g_ctrl(self.0, id).map_err(|e| ioctl_err("VIDIOC_G_CTRL", e))
    }

    /// Writes control `id`; returns the value the driver applied.
    pub fn set(&self, id: u32, value: i32) -> Result<i32, CameraError> {
        sys::s_ctrl(self.0, id, value).map_err(|e| ioctl_err("VIDIOC_S_CTRL", e))
    }

    /// Writes a control after checking that it exists and that `value` is in its range; `what`
    /// names it in errors. Returns the applied value.
    pub fn set_checked(&self, what: &'static str, id: u32, value: i64) -> Result<i32, CameraError> {
        let d = self.query(id)?.ok_or(CameraError::NoSuchControl { what, id })?;
        if value < d.minimum as i64 || value > d.maximum as i64 {
            return Err(CameraError::OutOfRange {
                what,
                value,
                min: d.minimum,
                max: d.maximum,
            });
        }
        if d.flags & sys::CTRL_FLAG_READ_ONLY != 0 {
            return Err(CameraError::ControlRefused {
                what,
                errno: Errno::EACCES,
            });
        }
        match sys::s_ctrl(self.0, id, value as i32) {
            Ok(v) => Ok(v),
            Err(Errno::ENODEV) => Err(CameraError::Disconnected),
            Err(errno) => Err(CameraError::ControlRefused { what, errno }),
        }
    }
}

/// A V4L2 node opened for its controls only (a lens sub-device, or a second handle on a camera
/// whose stream another handle owns: V4L2 controls are shared by every handle of a node).
#[derive(Debug)]
pub struct ControlNode {
    file: File,
    path: PathBuf,
}

impl ControlNode {
    /// Opens `path` (any V4L2 node).
    pub fn open(path: impl AsRef<Path>) -> Result<ControlNode, CameraError> {
        let path = path.as_ref().to_path_buf();
        let file = OpenOptions::new()
            .read(true)
            .write(true)
            .custom_flags(nix::fcntl::OFlag::O_CLOEXEC.bits())
            .open(&path)
            .map_err(|e| CameraError::Open {
                path: path.clone(),
                errno: Errno::from_raw(e.raw_os_error().unwrap_or(0)),
            })?;
        Ok(ControlNode { file, path })
    }

    /// The node's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Its controls.
    pub fn controls(&self) -> Controls<'_> {
        Controls(self.file.as_fd())
    }
}
