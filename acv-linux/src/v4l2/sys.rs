//! The V4L2 uAPI structures and ioctls this crate uses, and nothing else.
//!
//! This is the crate's only `unsafe` code (the workspace denies it; it is allowed for this module
//! alone). It is here because every V4L2 crate on crates.io either generates its bindings with
//! bindgen at build time (a libclang dependency for every build of the workspace) or panics on
//! driver values it does not know (see `docs/linux.md`). The surface is small: plain-data
//! `#[repr(C)]` structures laid out as in `<linux/videodev2.h>` (sizes and field offsets are
//! checked at compile time against the kernel header's, and the ioctl request numbers, which
//! encode the sizes, by a unit test against the header's values), ioctls that the kernel
//! validates, and one `mmap` per buffer whose lifetime [`Mapping`] owns.
//!
//! Everything exported is safe to call.
#![allow(unsafe_code)]

use std::ffi::c_void;
use std::num::NonZeroUsize;
use std::os::fd::{AsFd, AsRawFd, BorrowedFd};
use std::ptr::NonNull;

use nix::errno::Errno;
use nix::sys::mman::{MapFlags, ProtFlags};

#[cfg(not(all(target_os = "linux", target_pointer_width = "64")))]
compile_error!("acv-linux's V4L2 layouts are written for 64-bit Linux (struct timeval of 16 bytes)");

/// `V4L2_BUF_TYPE_VIDEO_CAPTURE`.
pub const BUF_TYPE_VIDEO_CAPTURE: u32 = 1;
/// `V4L2_BUF_TYPE_VIDEO_OUTPUT`.
pub const BUF_TYPE_VIDEO_OUTPUT: u32 = 2;
/// `V4L2_MEMORY_MMAP`.
pub const MEMORY_MMAP: u32 = 1;
/// `V4L2_FIELD_NONE` (progressive frames).
pub const FIELD_NONE: u32 = 1;

/// `V4L2_CAP_VIDEO_CAPTURE`.
pub const CAP_VIDEO_CAPTURE: u32 = 0x0000_0001;
/// `V4L2_CAP_STREAMING`.
pub const CAP_STREAMING: u32 = 0x0400_0000;
/// `V4L2_CAP_VIDEO_OUTPUT`.
pub const CAP_VIDEO_OUTPUT: u32 = 0x0000_0002;
/// `V4L2_CAP_READWRITE`.
pub const CAP_READWRITE: u32 = 0x0100_0000;
/// `V4L2_CAP_DEVICE_CAPS`.
pub const CAP_DEVICE_CAPS: u32 = 0x8000_0000;

/// `V4L2_BUF_FLAG_ERROR`: the buffer was returned, but its data are not trustworthy.
pub const BUF_FLAG_ERROR: u32 = 0x0000_0040;
/// `V4L2_BUF_FLAG_TIMESTAMP_MASK`.
pub const BUF_FLAG_TIMESTAMP_MASK: u32 = 0x0000_e000;
/// `V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC`: the timestamp is on `CLOCK_MONOTONIC`.
pub const BUF_FLAG_TIMESTAMP_MONOTONIC: u32 = 0x0000_2000;
/// `V4L2_BUF_FLAG_TSTAMP_SRC_MASK`.
pub const BUF_FLAG_TSTAMP_SRC_MASK: u32 = 0x0007_0000;
/// `V4L2_BUF_FLAG_TSTAMP_SRC_SOE`: the timestamp is the start of the exposure (else end of frame).
pub const BUF_FLAG_TSTAMP_SRC_SOE: u32 = 0x0001_0000;

/// `V4L2_CTRL_FLAG_NEXT_CTRL`: `QUERYCTRL` returns the next control after the id.
pub const CTRL_FLAG_NEXT_CTRL: u32 = 0x8000_0000;
/// `V4L2_CTRL_FLAG_DISABLED`.
pub const CTRL_FLAG_DISABLED: u32 = 0x0001;
/// `V4L2_CTRL_FLAG_READ_ONLY`.
pub const CTRL_FLAG_READ_ONLY: u32 = 0x0004;
/// `V4L2_CTRL_FLAG_VOLATILE`: the value is read from the hardware (e.g. a lens position).
pub const CTRL_FLAG_VOLATILE: u32 = 0x0080;
/// `V4L2_CTRL_TYPE_CTRL_CLASS` (a class heading, not a control).
pub const CTRL_TYPE_CTRL_CLASS: u32 = 6;
/// `V4L2_CTRL_TYPE_MENU`.
pub const CTRL_TYPE_MENU: u32 = 3;
/// `V4L2_CTRL_TYPE_BUTTON`.
pub const CTRL_TYPE_BUTTON: u32 = 4;
/// `V4L2_CTRL_TYPE_INTEGER_MENU`.
pub const CTRL_TYPE_INTEGER_MENU: u32 = 9;

/// `struct v4l2_capability`. Fields as in `<linux/videodev2.h>`, which documents them.
#[allow(missing_docs)]
#[repr(C)]
#[derive(Clone, Copy)]
pub struct Capability {
    pub driver: [u8; 16],
    pub card: [u8; 32],
    pub bus_info: [u8; 32],
    pub version: u32,
    pub capabilities: u32,
    pub device_caps: u32,
    pub reserved: [u32; 3],
}

/// `struct v4l2_fmtdesc`. Fields as in `<linux/videodev2.h>`, which documents them.
#[allow(missing_docs)]
#[repr(C)]
#[derive(Clone, Copy)]
pub struct FmtDesc {
    pub index: u32,
    pub type_: u32,
    pub flags: u32,
    pub description: [u8; 32],
    pub pixelformat: u32,
    pub mbus_code: u32,
    pub reserved: [u32; 3],
}

/// `struct v4l2_frmsizeenum`, with its union as the six words of `v4l2_frmsize_stepwise` (the
/// discrete size is the first two). Fields as in `<linux/videodev2.h>`, which documents them.
#[allow(missing_docs)]
#[repr(C)]
#[derive(Clone, Copy, Default)]
pub struct FrmSizeEnum {
    pub index: u32,
    pub pixel_format: u32,
    pub type_: u32,
    pub size: [u32; 6],
    pub reserved: [u32; 2],
}

/// `V4L2_FRMSIZE_TYPE_DISCRETE`.
pub const FRMSIZE_TYPE_DISCRETE: u32 = 1;

/// `struct v4l2_pix_format` (single-planar). Fields as in `<linux/videodev2.h>`, which documents them.
#[allow(missing_docs)]
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct PixFormat {
    pub width: u32,
    pub height: u32,
    pub pixelformat: u32,
    pub field: u32,
    pub bytesperline: u32,
    pub sizeimage: u32,
    pub colorspace: u32,
    pub priv_: u32,
    pub flags: u32,
    pub ycbcr_enc: u32,
    pub quantization: u32,
    pub xfer_func: u32,
}

/// The 200-byte union of `struct v4l2_format`, of which only `pix` is used here. It is
/// pointer-aligned like the kernel's (the union contains `struct v4l2_window`, which holds
/// pointers).
#[repr(C)]
#[derive(Clone, Copy)]
struct FormatUnion {
    pix: PixFormat,
    rest: [u8; 200 - 48],
    _align: [usize; 0],
}

/// `struct v4l2_format`.
#[repr(C)]
#[derive(Clone, Copy)]
struct Format {
    type_: u32,
    fmt: FormatUnion,
}

/// `struct v4l2_requestbuffers`.
#[repr(C)]
#[derive(Clone, Copy, Default)]
struct RequestBuffers {
    count: u32,
    type_: u32,
    memory: u32,
    capabilities: u32,
    flags: u8,
    reserved: [u8; 3],
}

/// `struct v4l2_timecode`.
#[repr(C)]
#[derive(Clone, Copy, Default)]
struct Timecode {
    type_: u32,
    flags: u32,
    frames: u8,
    seconds: u8,
    minutes: u8,
    hours: u8,
    userbits: [u8; 4],
}

/// The `m` union of `struct v4l2_buffer` (`offset` for MMAP buffers).
#[repr(C)]
#[derive(Clone, Copy)]
union BufferM {
    offset: u32,
    userptr: std::ffi::c_ulong,
}

/// `struct v4l2_buffer`.
#[repr(C)]
#[derive(Clone, Copy)]
struct Buffer {
    index: u32,
    type_: u32,
    bytesused: u32,
    flags: u32,
    field: u32,
    timestamp: libc_timeval,
    timecode: Timecode,
    sequence: u32,
    memory: u32,
    m: BufferM,
    length: u32,
    reserved2: u32,
    request_fd: i32,
}

/// `struct timeval` on 64-bit Linux.
#[repr(C)]
#[derive(Clone, Copy, Default)]
#[allow(non_camel_case_types)]
struct libc_timeval {
    tv_sec: i64,
    tv_usec: i64,
}

impl Buffer {
    fn new(index: u32) -> Self {
        Buffer {
            index,
            type_: BUF_TYPE_VIDEO_CAPTURE,
            bytesused: 0,
            flags: 0,
            field: 0,
            timestamp: libc_timeval::default(),
            timecode: Timecode::default(),
            sequence: 0,
            memory: MEMORY_MMAP,
            m: BufferM { userptr: 0 },
            length: 0,
            reserved2: 0,
            request_fd: 0,
        }
    }
}

/// `struct v4l2_control`.
#[repr(C)]
#[derive(Clone, Copy, Default)]
struct Control {
    id: u32,
    value: i32,
}

/// `struct v4l2_queryctrl`.
#[repr(C)]
#[derive(Clone, Copy)]
struct QueryCtrl {
    id: u32,
    type_: u32,
    name: [u8; 32],
    minimum: i32,
    maximum: i32,
    step: i32,
    default_value: i32,
    flags: u32,
    reserved: [u32; 2],
}

/// `struct v4l2_querymenu` (packed in the kernel header).
#[repr(C, packed)]
#[derive(Clone, Copy)]
struct QueryMenu {
    id: u32,
    index: u32,
    name: [u8; 32],
    reserved: u32,
}

/// `struct v4l2_fract`. Fields as in `<linux/videodev2.h>`, which documents them.
#[allow(missing_docs)]
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Fract {
    pub numerator: u32,
    pub denominator: u32,
}

/// `struct v4l2_captureparm`.
#[repr(C)]
#[derive(Clone, Copy, Default)]
struct CaptureParm {
    capability: u32,
    capturemode: u32,
    timeperframe: Fract,
    extendedmode: u32,
    readbuffers: u32,
    reserved: [u32; 4],
}

/// `struct v4l2_streamparm` (capture half of the union, padded to the kernel's 200 bytes).
#[repr(C)]
#[derive(Clone, Copy)]
struct StreamParm {
    type_: u32,
    capture: CaptureParm,
    rest: [u8; 200 - 40],
}

/// `struct v4l2_dv_timings` (packed in the header, 132 bytes) kept as its bytes: it is only
/// read for the active size (`bt.width` at 4, `bt.height` at 8) and handed back to the driver.
#[repr(C)]
#[derive(Clone, Copy)]
pub struct DvTimings {
    raw: [u8; 132],
}

impl DvTimings {
    /// `bt.width`, px.
    pub fn width(&self) -> u32 {
        u32::from_ne_bytes([self.raw[4], self.raw[5], self.raw[6], self.raw[7]])
    }

    /// `bt.height`, px.
    pub fn height(&self) -> u32 {
        u32::from_ne_bytes([self.raw[8], self.raw[9], self.raw[10], self.raw[11]])
    }

    /// `bt.pixelclock`, Hz.
    pub fn pixelclock_hz(&self) -> u64 {
        let mut b = [0u8; 8];
        b.copy_from_slice(&self.raw[20..28]);
        u64::from_ne_bytes(b)
    }
}

/// `struct v4l2_enum_dv_timings`.
#[repr(C)]
#[derive(Clone, Copy)]
struct EnumDvTimings {
    index: u32,
    pad: u32,
    reserved: [u32; 2],
    timings: DvTimings,
}

// The layouts, checked against <linux/videodev2.h> (x86-64 / aarch64).
const _: () = {
    use std::mem::{offset_of, size_of};
    assert!(size_of::<Capability>() == 104);
    assert!(size_of::<FmtDesc>() == 64);
    assert!(size_of::<FrmSizeEnum>() == 44);
    assert!(size_of::<PixFormat>() == 48);
    assert!(size_of::<Format>() == 208);
    assert!(offset_of!(Format, fmt) == 8);
    assert!(size_of::<RequestBuffers>() == 20);
    assert!(size_of::<Buffer>() == 88);
    assert!(offset_of!(Buffer, timestamp) == 24);
    assert!(offset_of!(Buffer, timecode) == 40);
    assert!(offset_of!(Buffer, sequence) == 56);
    assert!(offset_of!(Buffer, m) == 64);
    assert!(offset_of!(Buffer, length) == 72);
    assert!(size_of::<Control>() == 8);
    assert!(size_of::<QueryCtrl>() == 68);
    assert!(size_of::<QueryMenu>() == 44);
    assert!(size_of::<CaptureParm>() == 40);
    assert!(size_of::<StreamParm>() == 204);
    assert!(size_of::<DvTimings>() == 132);
    assert!(size_of::<EnumDvTimings>() == 148);
};

mod ioctls {
    use super::*;
    nix::ioctl_read!(querycap, b'V', 0, Capability);
    nix::ioctl_readwrite!(enum_fmt, b'V', 2, FmtDesc);
    nix::ioctl_readwrite!(g_fmt, b'V', 4, Format);
    nix::ioctl_readwrite!(s_fmt, b'V', 5, Format);
    nix::ioctl_readwrite!(reqbufs, b'V', 8, RequestBuffers);
    nix::ioctl_readwrite!(querybuf, b'V', 9, Buffer);
    nix::ioctl_readwrite!(qbuf, b'V', 15, Buffer);
    nix::ioctl_readwrite!(dqbuf, b'V', 17, Buffer);
    nix::ioctl_write_ptr!(streamon, b'V', 18, i32);
    nix::ioctl_write_ptr!(streamoff, b'V', 19, i32);
    nix::ioctl_readwrite!(g_parm, b'V', 21, StreamParm);
    nix::ioctl_readwrite!(s_parm, b'V', 22, StreamParm);
    nix::ioctl_readwrite!(g_ctrl, b'V', 27, Control);
    nix::ioctl_readwrite!(s_ctrl, b'V', 28, Control);
    nix::ioctl_readwrite!(queryctrl, b'V', 36, QueryCtrl);
    nix::ioctl_readwrite!(querymenu, b'V', 37, QueryMenu);
    nix::ioctl_readwrite!(enum_framesizes, b'V', 74, FrmSizeEnum);
    nix::ioctl_readwrite!(s_dv_timings, b'V', 87, DvTimings);
    nix::ioctl_readwrite!(enum_dv_timings, b'V', 98, EnumDvTimings);
}

/// Calls an ioctl again while it is interrupted by a signal.
fn retry<T>(mut f: impl FnMut() -> nix::Result<T>) -> nix::Result<T> {
    loop {
        match f() {
            Err(Errno::EINTR) => continue,
            r => return r,
        }
    }
}

/// The C string in a fixed-size field, up to its first NUL, lossily as UTF-8.
pub fn c_str(bytes: &[u8]) -> String {
    let end = bytes.iter().position(|&b| b == 0).unwrap_or(bytes.len());
    String::from_utf8_lossy(&bytes[..end]).into_owned()
}

// SAFETY (for every wrapper below): the argument is a valid, exclusively borrowed,
// properly initialised `#[repr(C)]` value whose size and layout equal the kernel structure the
// request number names (checked above), so the kernel reads and writes only inside it; `fd` is
// a borrowed, open file descriptor for the duration of the call.

/// `VIDIOC_QUERYCAP`.
pub fn querycap(fd: BorrowedFd<'_>) -> nix::Result<Capability> {
    let mut cap = Capability {
        driver: [0; 16],
        card: [0; 32],
        bus_info: [0; 32],
        version: 0,
        capabilities: 0,
        device_caps: 0,
        reserved: [0; 3],
    };
    retry(|| unsafe { ioctls::querycap(fd.as_raw_fd(), &mut cap) })?;
    Ok(cap)
}

/// `VIDIOC_ENUM_FMT` for the capture queue: the FourCC and description of format `index`, or
/// `None` past the last one.
pub fn enum_fmt(fd: BorrowedFd<'_>, index: u32) -> nix::Result<Option<(u32, String)>> {
    let mut d = FmtDesc {
        index,
        type_: BUF_TYPE_VIDEO_CAPTURE,
        flags: 0,
        description: [0; 32],
        pixelformat: 0,
        mbus_code: 0,
        reserved: [0; 3],
    };
    match retry(|| unsafe { ioctls::enum_fmt(fd.as_raw_fd(), &mut d) }) {
        Ok(_) => Ok(Some((d.pixelformat, c_str(&d.description)))),
        Err(Errno::EINVAL) => Ok(None),
        Err(e) => Err(e),
    }
}

/// `VIDIOC_ENUM_FRAMESIZES` for `fourcc`: size entry `index` (`type_` says discrete, continuous
/// or stepwise), or `None` past the last one.
pub fn enum_framesizes(fd: BorrowedFd<'_>, fourcc: u32, index: u32) -> nix::Result<Option<FrmSizeEnum>> {
    let mut d = FrmSizeEnum {
        index,
        pixel_format: fourcc,
        ..FrmSizeEnum::default()
    };
    match retry(|| unsafe { ioctls::enum_framesizes(fd.as_raw_fd(), &mut d) }) {
        Ok(_) => Ok(Some(d)),
        Err(Errno::EINVAL) | Err(Errno::ENOTTY) => Ok(None),
        Err(e) => Err(e),
    }
}

/// `VIDIOC_S_FMT` on the capture queue; returns what the driver chose.
pub fn s_fmt(fd: BorrowedFd<'_>, pix: PixFormat) -> nix::Result<PixFormat> {
    s_fmt_of(fd, BUF_TYPE_VIDEO_CAPTURE, pix)
}

/// `VIDIOC_S_FMT` on the queue of buffer type `type_` (capture or output); returns what the
/// driver chose.
pub fn s_fmt_of(fd: BorrowedFd<'_>, type_: u32, pix: PixFormat) -> nix::Result<PixFormat> {
    let mut f = Format {
        type_,
        fmt: FormatUnion {
            pix,
            rest: [0; 152],
            _align: [],
        },
    };
    retry(|| unsafe { ioctls::s_fmt(fd.as_raw_fd(), &mut f) })?;
    Ok(f.fmt.pix)
}

/// `VIDIOC_G_FMT` on the capture queue.
pub fn g_fmt(fd: BorrowedFd<'_>) -> nix::Result<PixFormat> {
    let mut f = Format {
        type_: BUF_TYPE_VIDEO_CAPTURE,
        fmt: FormatUnion {
            pix: PixFormat::default(),
            rest: [0; 152],
            _align: [],
        },
    };
    retry(|| unsafe { ioctls::g_fmt(fd.as_raw_fd(), &mut f) })?;
    Ok(f.fmt.pix)
}

/// `VIDIOC_REQBUFS` (MMAP, capture): the number of buffers the driver allocated (0 frees them).
pub fn reqbufs(fd: BorrowedFd<'_>, count: u32) -> nix::Result<u32> {
    let mut r = RequestBuffers {
        count,
        type_: BUF_TYPE_VIDEO_CAPTURE,
        memory: MEMORY_MMAP,
        ..Default::default()
    };
    retry(|| unsafe { ioctls::reqbufs(fd.as_raw_fd(), &mut r) })?;
    Ok(r.count)
}

/// `VIDIOC_QUERYBUF`: the mmap offset and length of buffer `index`.
pub fn querybuf(fd: BorrowedFd<'_>, index: u32) -> nix::Result<(u32, u32)> {
    let mut b = Buffer::new(index);
    retry(|| unsafe { ioctls::querybuf(fd.as_raw_fd(), &mut b) })?;
    // SAFETY: for MMAP buffers the kernel fills `m.offset`.
    Ok((unsafe { b.m.offset }, b.length))
}

/// `VIDIOC_QBUF` of MMAP buffer `index`.
pub fn qbuf(fd: BorrowedFd<'_>, index: u32) -> nix::Result<()> {
    let mut b = Buffer::new(index);
    retry(|| unsafe { ioctls::qbuf(fd.as_raw_fd(), &mut b) })?;
    Ok(())
}

/// A dequeued buffer's metadata.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Dequeued {
    /// Buffer index.
    pub index: u32,
    /// Bytes of image data in the buffer.
    pub bytesused: u32,
    /// `V4L2_BUF_FLAG_*`.
    pub flags: u32,
    /// The driver's frame counter.
    pub sequence: u32,
    /// The timestamp, µs (on the clock the flags name).
    pub timestamp_us: i64,
}

/// `VIDIOC_DQBUF` (the fd must be non-blocking: `EAGAIN` when no buffer is done).
pub fn dqbuf(fd: BorrowedFd<'_>) -> nix::Result<Dequeued> {
    let mut b = Buffer::new(0);
    retry(|| unsafe { ioctls::dqbuf(fd.as_raw_fd(), &mut b) })?;
    Ok(Dequeued {
        index: b.index,
        bytesused: b.bytesused,
        flags: b.flags,
        sequence: b.sequence,
        timestamp_us: b
            .timestamp
            .tv_sec
            .saturating_mul(1_000_000)
            .saturating_add(b.timestamp.tv_usec),
    })
}

/// `VIDIOC_STREAMON` / `VIDIOC_STREAMOFF` on the capture queue.
pub fn stream(fd: BorrowedFd<'_>, on: bool) -> nix::Result<()> {
    let t = BUF_TYPE_VIDEO_CAPTURE as i32;
    if on {
        retry(|| unsafe { ioctls::streamon(fd.as_raw_fd(), &t) })?;
    } else {
        retry(|| unsafe { ioctls::streamoff(fd.as_raw_fd(), &t) })?;
    }
    Ok(())
}

/// `VIDIOC_G_PARM`: the capture frame interval, s (`None` if the driver has none).
pub fn g_frame_interval(fd: BorrowedFd<'_>) -> nix::Result<Fract> {
    let mut p = StreamParm {
        type_: BUF_TYPE_VIDEO_CAPTURE,
        capture: CaptureParm::default(),
        rest: [0; 160],
    };
    retry(|| unsafe { ioctls::g_parm(fd.as_raw_fd(), &mut p) })?;
    Ok(p.capture.timeperframe)
}

/// `VIDIOC_S_PARM`: request a capture frame interval, s; returns the driver's choice.
pub fn s_frame_interval(fd: BorrowedFd<'_>, interval: Fract) -> nix::Result<Fract> {
    let mut p = StreamParm {
        type_: BUF_TYPE_VIDEO_CAPTURE,
        capture: CaptureParm {
            timeperframe: interval,
            ..Default::default()
        },
        rest: [0; 160],
    };
    retry(|| unsafe { ioctls::s_parm(fd.as_raw_fd(), &mut p) })?;
    Ok(p.capture.timeperframe)
}

/// `VIDIOC_G_CTRL`.
pub fn g_ctrl(fd: BorrowedFd<'_>, id: u32) -> nix::Result<i32> {
    let mut c = Control { id, value: 0 };
    retry(|| unsafe { ioctls::g_ctrl(fd.as_raw_fd(), &mut c) })?;
    Ok(c.value)
}

/// `VIDIOC_S_CTRL`; returns the value the driver applied (integer controls are clamped and
/// rounded to their step by the control framework).
pub fn s_ctrl(fd: BorrowedFd<'_>, id: u32, value: i32) -> nix::Result<i32> {
    let mut c = Control { id, value };
    retry(|| unsafe { ioctls::s_ctrl(fd.as_raw_fd(), &mut c) })?;
    Ok(c.value)
}

/// A control's description (`VIDIOC_QUERYCTRL`).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CtrlDesc {
    /// Control id.
    pub id: u32,
    /// `V4L2_CTRL_TYPE_*`.
    pub type_: u32,
    /// The driver's name for it.
    pub name: String,
    /// Minimum value.
    pub minimum: i32,
    /// Maximum value.
    pub maximum: i32,
    /// Step.
    pub step: i32,
    /// Default value.
    pub default_value: i32,
    /// `V4L2_CTRL_FLAG_*`.
    pub flags: u32,
}

/// `VIDIOC_QUERYCTRL` of `id` (which may carry `CTRL_FLAG_NEXT_CTRL`); `None` when there is no
/// such control.
pub fn queryctrl(fd: BorrowedFd<'_>, id: u32) -> nix::Result<Option<CtrlDesc>> {
    let mut q = QueryCtrl {
        id,
        type_: 0,
        name: [0; 32],
        minimum: 0,
        maximum: 0,
        step: 0,
        default_value: 0,
        flags: 0,
        reserved: [0; 2],
    };
    match retry(|| unsafe { ioctls::queryctrl(fd.as_raw_fd(), &mut q) }) {
        Ok(_) => Ok(Some(CtrlDesc {
            id: q.id,
            type_: q.type_,
            name: c_str(&q.name),
            minimum: q.minimum,
            maximum: q.maximum,
            step: q.step,
            default_value: q.default_value,
            flags: q.flags,
        })),
        Err(Errno::EINVAL) => Ok(None),
        Err(e) => Err(e),
    }
}

/// `VIDIOC_QUERYMENU`: the name of item `index` of menu control `id` (`None`: no such item).
pub fn querymenu(fd: BorrowedFd<'_>, id: u32, index: u32) -> nix::Result<Option<String>> {
    let mut q = QueryMenu {
        id,
        index,
        name: [0; 32],
        reserved: 0,
    };
    match retry(|| unsafe { ioctls::querymenu(fd.as_raw_fd(), &mut q) }) {
        Ok(_) => {
            let name = q.name;
            Ok(Some(c_str(&name)))
        }
        Err(Errno::EINVAL) => Ok(None),
        Err(e) => Err(e),
    }
}

/// `VIDIOC_REQBUFS` (MMAP) on the output queue: the number of buffers allocated.
pub fn reqbufs_out(fd: BorrowedFd<'_>, count: u32) -> nix::Result<u32> {
    let mut r = RequestBuffers {
        count,
        type_: BUF_TYPE_VIDEO_OUTPUT,
        memory: MEMORY_MMAP,
        ..Default::default()
    };
    retry(|| unsafe { ioctls::reqbufs(fd.as_raw_fd(), &mut r) })?;
    Ok(r.count)
}

/// `VIDIOC_QUERYBUF` on the output queue: the mmap offset and length of buffer `index`.
pub fn querybuf_out(fd: BorrowedFd<'_>, index: u32) -> nix::Result<(u32, u32)> {
    let mut b = Buffer::new(index);
    b.type_ = BUF_TYPE_VIDEO_OUTPUT;
    retry(|| unsafe { ioctls::querybuf(fd.as_raw_fd(), &mut b) })?;
    // SAFETY: for MMAP buffers the kernel fills `m.offset`.
    Ok((unsafe { b.m.offset }, b.length))
}

/// `VIDIOC_QBUF` of output MMAP buffer `index` holding `bytesused` bytes of a progressive
/// frame.
pub fn qbuf_out(fd: BorrowedFd<'_>, index: u32, bytesused: u32) -> nix::Result<()> {
    let mut b = Buffer::new(index);
    b.type_ = BUF_TYPE_VIDEO_OUTPUT;
    b.bytesused = bytesused;
    b.field = FIELD_NONE;
    retry(|| unsafe { ioctls::qbuf(fd.as_raw_fd(), &mut b) })?;
    Ok(())
}

/// `VIDIOC_DQBUF` on the output queue: the index of a buffer the device is done with.
pub fn dqbuf_out(fd: BorrowedFd<'_>) -> nix::Result<u32> {
    let mut b = Buffer::new(0);
    b.type_ = BUF_TYPE_VIDEO_OUTPUT;
    retry(|| unsafe { ioctls::dqbuf(fd.as_raw_fd(), &mut b) })?;
    Ok(b.index)
}

/// `VIDIOC_STREAMON` / `VIDIOC_STREAMOFF` on the output queue.
pub fn stream_out(fd: BorrowedFd<'_>, on: bool) -> nix::Result<()> {
    let t = BUF_TYPE_VIDEO_OUTPUT as i32;
    if on {
        retry(|| unsafe { ioctls::streamon(fd.as_raw_fd(), &t) })?;
    } else {
        retry(|| unsafe { ioctls::streamoff(fd.as_raw_fd(), &t) })?;
    }
    Ok(())
}

/// One V4L2 output buffer mapped writable into this process (`MAP_SHARED`), unmapped on drop.
#[derive(Debug)]
pub struct WritableMapping {
    ptr: NonNull<c_void>,
    len: usize,
}

// SAFETY: the mapping is plain memory owned by this value; nothing in it is thread-affine.
unsafe impl Send for WritableMapping {}

impl WritableMapping {
    /// Maps output buffer memory at `offset` (from [`querybuf_out`]) of `len` bytes.
    pub fn new(fd: BorrowedFd<'_>, offset: u32, len: u32) -> nix::Result<WritableMapping> {
        let n = NonZeroUsize::new(len as usize).ok_or(Errno::EINVAL)?;
        // SAFETY: a fresh mapping chosen by the kernel (no address hint), so no existing memory
        // is affected; offset and length come from VIDIOC_QUERYBUF for this fd.
        let ptr = unsafe {
            nix::sys::mman::mmap(
                None,
                n,
                ProtFlags::PROT_READ | ProtFlags::PROT_WRITE,
                MapFlags::MAP_SHARED,
                fd.as_fd(),
                offset as i64,
            )?
        };
        Ok(WritableMapping { ptr, len: len as usize })
    }

    /// The buffer's bytes to fill. Callers write it only while the buffer is not queued
    /// (owned by user space), which `VideoOutput` guarantees: it fills a buffer before its
    /// first queueing and after each dequeue.
    pub fn bytes_mut(&mut self) -> &mut [u8] {
        // SAFETY: `ptr` is a live, writable mapping of `len` bytes for as long as `self`
        // exists, and `&mut self` makes this the only slice of it.
        unsafe { std::slice::from_raw_parts_mut(self.ptr.as_ptr() as *mut u8, self.len) }
    }
}

impl Drop for WritableMapping {
    fn drop(&mut self) {
        // SAFETY: unmaps exactly the region `new` mapped; no slice of it outlives `self`.
        let _ = unsafe { nix::sys::mman::munmap(self.ptr, self.len) };
    }
}

/// `VIDIOC_ENUM_DV_TIMINGS` (on a video node with an HDMI-like input or output): preset
/// `index`, or `None` past the last one (or where the node has no DV timings).
pub fn enum_dv_timings(fd: BorrowedFd<'_>, index: u32) -> nix::Result<Option<DvTimings>> {
    let mut e = EnumDvTimings {
        index,
        pad: 0,
        reserved: [0; 2],
        timings: DvTimings { raw: [0; 132] },
    };
    match retry(|| unsafe { ioctls::enum_dv_timings(fd.as_raw_fd(), &mut e) }) {
        Ok(_) => Ok(Some(e.timings)),
        Err(Errno::EINVAL) | Err(Errno::ENOTTY) | Err(Errno::ENODATA) => Ok(None),
        Err(err) => Err(err),
    }
}

/// `VIDIOC_S_DV_TIMINGS` with a preset from [`enum_dv_timings`].
pub fn s_dv_timings(fd: BorrowedFd<'_>, timings: DvTimings) -> nix::Result<DvTimings> {
    let mut t = timings;
    retry(|| unsafe { ioctls::s_dv_timings(fd.as_raw_fd(), &mut t) })?;
    Ok(t)
}

/// One V4L2 buffer mapped into this process (`MAP_SHARED`, read-only), unmapped on drop.
#[derive(Debug)]
pub struct Mapping {
    ptr: NonNull<c_void>,
    len: usize,
}

// SAFETY: the mapping is plain memory owned by this value; nothing in it is thread-affine.
unsafe impl Send for Mapping {}

impl Mapping {
    /// Maps buffer memory at `offset` (from [`querybuf`]) of `len` bytes.
    pub fn new(fd: BorrowedFd<'_>, offset: u32, len: u32) -> nix::Result<Mapping> {
        let n = NonZeroUsize::new(len as usize).ok_or(Errno::EINVAL)?;
        // SAFETY: a fresh mapping chosen by the kernel (no address hint), so no existing memory
        // is affected; offset and length come from VIDIOC_QUERYBUF for this fd.
        let ptr = unsafe {
            nix::sys::mman::mmap(
                None,
                n,
                ProtFlags::PROT_READ,
                MapFlags::MAP_SHARED,
                fd.as_fd(),
                offset as i64,
            )?
        };
        Ok(Mapping { ptr, len: len as usize })
    }

    /// The buffer's bytes. Callers read it only while the buffer is dequeued (owned by user
    /// space, so the device does not write it), which `Camera` guarantees by borrowing.
    pub fn bytes(&self) -> &[u8] {
        // SAFETY: `ptr` is a live mapping of `len` readable bytes for as long as `self` exists.
        unsafe { std::slice::from_raw_parts(self.ptr.as_ptr() as *const u8, self.len) }
    }
}

impl Drop for Mapping {
    fn drop(&mut self) {
        // SAFETY: unmaps exactly the region `new` mapped; no slice of it outlives `self`
        // (`bytes` borrows `self`). A failure can only mean an invalid range, which cannot
        // happen; there is nothing useful to do with it in a destructor.
        let _ = unsafe { nix::sys::mman::munmap(self.ptr, self.len) };
    }
}

#[cfg(test)]
mod tests {
    /// The request numbers nix computes from our structure sizes equal `<linux/videodev2.h>`'s
    /// (printed by a C program on Debian 12's linux-libc-dev 6.1). A layout that differs from
    /// the kernel's changes the number, and the kernel would refuse the call with ENOTTY.
    #[test]
    fn request_numbers_match_the_kernel_header() {
        use super::*;
        use std::mem::size_of;
        let rw = |nr: u32, size: usize| nix::request_code_readwrite!(b'V', nr, size);
        assert_eq!(nix::request_code_read!(b'V', 0, size_of::<Capability>()), 0x8068_5600);
        assert_eq!(rw(2, size_of::<FmtDesc>()), 0xc040_5602);
        assert_eq!(rw(4, size_of::<Format>()), 0xc0d0_5604);
        assert_eq!(rw(5, size_of::<Format>()), 0xc0d0_5605);
        assert_eq!(rw(8, size_of::<RequestBuffers>()), 0xc014_5608);
        assert_eq!(rw(9, size_of::<Buffer>()), 0xc058_5609);
        assert_eq!(rw(15, size_of::<Buffer>()), 0xc058_560f);
        assert_eq!(rw(17, size_of::<Buffer>()), 0xc058_5611);
        assert_eq!(nix::request_code_write!(b'V', 18, size_of::<i32>()), 0x4004_5612);
        assert_eq!(nix::request_code_write!(b'V', 19, size_of::<i32>()), 0x4004_5613);
        assert_eq!(rw(21, size_of::<StreamParm>()), 0xc0cc_5615);
        assert_eq!(rw(22, size_of::<StreamParm>()), 0xc0cc_5616);
        assert_eq!(rw(27, size_of::<Control>()), 0xc008_561b);
        assert_eq!(rw(28, size_of::<Control>()), 0xc008_561c);
        assert_eq!(rw(36, size_of::<QueryCtrl>()), 0xc044_5624);
        assert_eq!(rw(37, size_of::<QueryMenu>()), 0xc02c_5625);
        assert_eq!(rw(74, size_of::<FrmSizeEnum>()), 0xc02c_564a);
        assert_eq!(rw(87, size_of::<DvTimings>()), 0xc084_5657);
        assert_eq!(rw(98, size_of::<EnumDvTimings>()), 0xc094_5662);
    }

    #[test]
    fn c_strings_stop_at_the_first_nul() {
        assert_eq!(super::c_str(b"vivid\0\0junk"), "vivid");
        assert_eq!(super::c_str(b"full"), "full");
    }
}
