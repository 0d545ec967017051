//! A V4L2 video **output** node fed frame by frame: what a hardware-in-the-loop test uses to
//! put rendered frames into a real capture device (vivid's output looped to its capture with
//! the "Loop Video" control, or a v4l2loopback node), so that the instrument sees them through
//! the kernel's V4L2 capture path.
//!
//! Only what that needs: open by path or sysfs name, DV timings (the size of an HDMI-like
//! output), a single-planar format, and whole frames queued one per [`VideoOutput::write_frame`]
//! through MMAP streaming (a few buffers; once all are queued, each call waits until the device
//! has shown one and refills it, so the caller runs at the output's frame rate). MMAP rather than
//! `write(2)`: vb2's write emulation in Linux 6.1 queues its buffers with a zero payload, which
//! vivid's output refuses (`EINVAL`).

use std::fs::{File, OpenOptions};
use std::os::fd::{AsFd, BorrowedFd};
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};

use nix::errno::Errno;

use super::sys::{self, PixFormat};
use super::{CameraError, FourCc, find_node, ioctl_err};

/// Output buffers requested: the fewest that keep the device showing while one is refilled.
pub const OUTPUT_BUFFERS: u32 = 2;

/// A video output node.
#[derive(Debug)]
pub struct VideoOutput {
    file: File,
    path: PathBuf,
    format: Option<PixFormat>,
    maps: Vec<sys::WritableMapping>,
    /// Buffers queued once so far (all of them: streaming, each further frame dequeues one).
    primed: usize,
}

impl VideoOutput {
    /// Opens the output node at `path` (blocking writes) and checks that it is a video output
    /// that supports `write(2)`.
    pub fn open(path: impl AsRef<Path>) -> Result<VideoOutput, CameraError> {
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
        let cap = sys::querycap(file.as_fd()).map_err(|e| ioctl_err("VIDIOC_QUERYCAP", e))?;
        let caps = if cap.capabilities & sys::CAP_DEVICE_CAPS != 0 {
            cap.device_caps
        } else {
            cap.capabilities
        };
        if caps & sys::CAP_VIDEO_OUTPUT == 0 || caps & sys::CAP_READWRITE == 0 {
            return Err(CameraError::NotAnOutputDevice { path, caps });
        }
        Ok(VideoOutput {
            file,
            path,
            format: None,
            maps: Vec::new(),
            primed: 0,
        })
    }

    /// Opens the output node whose sysfs name is `name` (e.g. `vivid-001-vid-out`).
    pub fn open_by_name(name: &str) -> Result<VideoOutput, CameraError> {
        VideoOutput::open(find_node(name)?)
    }

    /// The node's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Selects the DV timings preset of `width` × `height` (the first the driver lists);
    /// returns its pixel clock, Hz.
    pub fn set_dv_timings(&mut self, width: u32, height: u32) -> Result<u64, CameraError> {
        set_dv_timings(self.file.as_fd(), width, height)
    }

    /// Sets the output format; the driver must take it exactly (else `FormatRefused`).
    /// Returns the row stride in bytes.
    pub fn set_format(&mut self, width: u32, height: u32, fourcc: FourCc) -> Result<u32, CameraError> {
        let want = PixFormat {
            width,
            height,
            pixelformat: fourcc.0,
            field: sys::FIELD_NONE,
            ..PixFormat::default()
        };
        let got = sys::s_fmt_of(self.file.as_fd(), sys::BUF_TYPE_VIDEO_OUTPUT, want)
            .map_err(|e| ioctl_err("VIDIOC_S_FMT", e))?;
        if (got.width, got.height, got.pixelformat) != (width, height, fourcc.0) {
            return Err(CameraError::FormatRefused {
                width,
                height,
                fourcc,
                got_width: got.width,
                got_height: got.height,
                got_fourcc: FourCc(got.pixelformat),
            });
        }
        self.format = Some(got);
        Ok(got.bytesperline)
    }

    /// Queues one whole frame (`sizeimage` bytes of the format, rows `bytesperline` apart).
    /// The first calls fill the fresh buffers (streaming starts with the first); then each call
    /// blocks until the device is done with a buffer, refills it and queues it again.
    pub fn write_frame(&mut self, frame: &[u8]) -> Result<(), CameraError> {
        self.fill_frame(|buf| buf.copy_from_slice(frame))
    }

    /// Like [`VideoOutput::write_frame`], but `fill` writes the frame (`sizeimage` bytes) into
    /// the buffer once the device has handed it back: a caller that decides *what* to show
    /// (a scene that follows an LED) decides as late as possible, one buffer of latency less.
    pub fn fill_frame<R>(&mut self, fill: impl FnOnce(&mut [u8]) -> R) -> Result<R, CameraError> {
        let f = self.format.ok_or(CameraError::NoFormat)?;
        let size = f.sizeimage as usize;
        let fd = self.file.as_fd();
        if self.maps.is_empty() {
            let n = sys::reqbufs_out(fd, OUTPUT_BUFFERS).map_err(|e| ioctl_err("VIDIOC_REQBUFS", e))?;
            for i in 0..n {
                let (offset, len) = sys::querybuf_out(fd, i).map_err(|e| ioctl_err("VIDIOC_QUERYBUF", e))?;
                if (len as usize) < size {
                    return Err(CameraError::ShortFrame {
                        bytesused: len,
                        needed: size,
                    });
                }
                let m = sys::WritableMapping::new(fd, offset, len).map_err(|e| ioctl_err("mmap", e))?;
                self.maps.push(m);
            }
            sys::stream_out(fd, true).map_err(|e| ioctl_err("VIDIOC_STREAMON", e))?;
        }
        let index = if self.primed < self.maps.len() {
            self.primed += 1;
            self.primed - 1
        } else {
            sys::dqbuf_out(fd).map_err(|e| ioctl_err("VIDIOC_DQBUF", e))? as usize
        };
        let buf = self
            .maps
            .get_mut(index)
            .ok_or(CameraError::Ioctl {
                op: "VIDIOC_DQBUF",
                errno: Errno::EINVAL,
            })?
            .bytes_mut();
        let r = fill(&mut buf[..size]);
        sys::qbuf_out(fd, index as u32, size as u32).map_err(|e| ioctl_err("VIDIOC_QBUF", e))?;
        Ok(r)
    }
}

impl Drop for VideoOutput {
    fn drop(&mut self) {
        if !self.maps.is_empty() {
            // Nothing useful to do with a failure in a destructor; closing the node frees the
            // buffers anyway.
            let _ = sys::stream_out(self.file.as_fd(), false);
        }
    }
}

/// Selects the first DV timings preset of `width` × `height` on the node `fd`; returns its
/// pixel clock, Hz. `FormatRefused` (with the size asked) when the node lists none.
pub(super) fn set_dv_timings(fd: BorrowedFd<'_>, width: u32, height: u32) -> Result<u64, CameraError> {
    for index in 0.. {
        match sys::enum_dv_timings(fd, index).map_err(|e| ioctl_err("VIDIOC_ENUM_DV_TIMINGS", e))? {
            None => break,
            Some(t) if t.width() == width && t.height() == height => {
                let got = sys::s_dv_timings(fd, t).map_err(|e| ioctl_err("VIDIOC_S_DV_TIMINGS", e))?;
                return Ok(got.pixelclock_hz());
            }
            Some(_) => {}
        }
    }
    Err(CameraError::FormatRefused {
        width,
        height,
        fourcc: FourCc(0),
        got_width: 0,
        got_height: 0,
        got_fourcc: FourCc(0),
    })
}
