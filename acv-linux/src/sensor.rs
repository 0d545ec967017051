//! The `acv-hal` image sensor on a V4L2 capture device.
//!
//! `V4l2Sensor<u8>` captures GREY, `V4l2Sensor<u16>` Y10, Y12 or Y16 (chosen by
//! [`FrameFormat::bits`]). The row stride of [`ImageSensor::format`](acv_hal::sensor::ImageSensor::format) is the driver's
//! `bytesperline` in pixels, which may exceed the stride asked for (drivers pad rows); the
//! caller's buffer then needs [`FrameFormat::buffer_len`] of the reported format.
//!
//! Timestamps: V4L2 stamps each buffer on `CLOCK_MONOTONIC` (checked per buffer), either at the
//! start of the exposure (`TSTAMP_SRC_SOE`) or, for most drivers, at the end of the frame
//! (`TSTAMP_SRC_EOF`). The sequence wants the middle of the exposure, so the sensor reports
//! `SOE + exposure/2`, or `EOF − readout − exposure/2` where the readout time is the frame
//! interval unless set with [`V4l2Sensor::set_readout_us`] (most sensors read out for nearly a
//! whole frame period at their full rate; calibrate it for a slower mode). The exposure is the
//! one last applied through [`ImageSensor::set_exposure_us`](acv_hal::sensor::ImageSensor::set_exposure_us); on a device without an exposure
//! control it is unknown and counted as 0.
//!
//! Freshness: a capture first requeues every frame that completed before the call and then
//! skips any frame whose exposure started before the call (judged with the longer of the
//! requested and the applied exposure, as the sequence judges it), so the frame it returns was
//! exposed entirely after it (the sequence refuses stale frames, and the LED or focus may have
//! just changed).

use core::marker::PhantomData;
use std::time::Duration;

use acv_core::image::Pixel;
use acv_hal::Instant;
use acv_hal::sensor::{ErrorKind, FrameFormat, FrameInfo};

use crate::v4l2::{Camera, CameraError, FourCc, Frame};

/// A pixel container this adapter fills from V4L2 bytes (`u8` from GREY, `u16` from
/// little-endian Y10 / Y12 / Y16).
pub trait MonoPixel: Pixel + sealed::Sealed {
    /// The V4L2 format with `bits` significant bits in this container, if any.
    fn fourcc(bits: u8) -> Option<FourCc>;
    /// Converts `dst.len()` pixels from their little-endian bytes.
    fn copy_from_le(dst: &mut [Self], src: &[u8]);
}

mod sealed {
    pub trait Sealed {}
    impl Sealed for u8 {}
    impl Sealed for u16 {}
}

impl MonoPixel for u8 {
    fn fourcc(bits: u8) -> Option<FourCc> {
        (bits == 8).then_some(FourCc::GREY)
    }
    fn copy_from_le(dst: &mut [u8], src: &[u8]) {
        dst.copy_from_slice(&src[..dst.len()]);
    }
}

impl MonoPixel for u16 {
    fn fourcc(bits: u8) -> Option<FourCc> {
        match bits {
            10 => Some(FourCc::Y10),
            12 => Some(FourCc::Y12),
            16 => Some(FourCc::Y16),
            _ => None,
        }
    }
    fn copy_from_le(dst: &mut [u16], src: &[u8]) {
        for (d, s) in dst.iter_mut().zip(src.chunks_exact(2)) {
            *d = u16::from_le_bytes([s[0], s[1]]);
        }
    }
}

/// Why a sensor operation failed.
#[derive(Debug, thiserror::Error, Clone, PartialEq, Eq)]
#[non_exhaustive]
pub enum SensorError {
    /// The V4L2 device failed or refused.
    #[error(transparent)]
    Camera(#[from] CameraError),
    /// No V4L2 format carries this bit depth in this pixel container.
    #[error(
        "no monochrome V4L2 format has {bits} bits in a {container}-bit pixel (GREY: 8 in u8; Y10, Y12, Y16 in u16)"
    )]
    UnsupportedBits {
        /// Bits asked for.
        bits: u8,
        /// Container bits.
        container: u8,
    },
    /// The caller's buffer is shorter than the format needs.
    #[error("frame buffer of {got} px is shorter than the {needed} px the format needs")]
    BufferTooSmall {
        /// Pixels needed.
        needed: usize,
        /// Pixels given.
        got: usize,
    },
    /// Capture before a format was set.
    #[error("no format set: call set_format first")]
    NoFormat,
}

impl acv_hal::sensor::Error for SensorError {
    fn kind(&self) -> ErrorKind {
        match self {
            SensorError::Camera(CameraError::Timeout { .. }) => ErrorKind::Timeout,
            SensorError::Camera(CameraError::CorruptFrame { .. }) => ErrorKind::Dropped,
            SensorError::Camera(
                CameraError::FormatRefused { .. }
                | CameraError::UnsupportedFormat(_)
                | CameraError::BadStride { .. }
                | CameraError::NoSuchControl { .. }
                | CameraError::OutOfRange { .. },
            ) => ErrorKind::Unsupported,
            SensorError::UnsupportedBits { .. } => ErrorKind::Unsupported,
            SensorError::BufferTooSmall { .. } => ErrorKind::BufferTooSmall,
            SensorError::Camera(_) | SensorError::NoFormat => ErrorKind::Other,
        }
    }
}

/// The `acv-hal` image sensor on a V4L2 capture device.
#[derive(Debug)]
pub struct V4l2Sensor<P: MonoPixel> {
    cam: Camera,
    format: FrameFormat,
    exposure_us: u32,
    requested_exposure_us: u32,
    readout_us: Option<u64>,
    frame_interval_us: u64,
    _pixel: PhantomData<P>,
}

impl<P: MonoPixel> V4l2Sensor<P> {
    /// The sensor on `cam` (no format yet: call [`ImageSensor::set_format`](acv_hal::sensor::ImageSensor::set_format)).
    pub fn new(cam: Camera) -> Self {
        V4l2Sensor {
            cam,
            format: FrameFormat::packed(0, 0, P::BITS),
            exposure_us: 0,
            requested_exposure_us: 0,
            readout_us: None,
            frame_interval_us: 0,
            _pixel: PhantomData,
        }
    }

    /// The underlying device (controls, frame interval, zero-copy frames).
    pub fn camera(&mut self) -> &mut Camera {
        &mut self.cam
    }

    /// The device back.
    pub fn into_camera(self) -> Camera {
        self.cam
    }

    /// Sets the sensor's readout time, µs (end-of-frame timestamps are corrected by it); `None`
    /// uses the frame interval.
    pub fn set_readout_us(&mut self, readout_us: Option<u64>) {
        self.readout_us = readout_us;
    }

    /// The exposure the timestamps assume, µs (the last applied, 0 if unknown).
    pub fn exposure_us(&self) -> u32 {
        self.exposure_us
    }

    fn refresh_interval(&mut self) {
        self.frame_interval_us = match self.cam.frame_interval() {
            Ok(f) if f.denominator > 0 => (f.numerator as u64).saturating_mul(1_000_000) / f.denominator as u64,
            _ => 0,
        };
    }

    /// The readout time the timestamps assume, µs.
    pub fn readout_us(&self) -> u64 {
        self.readout_us.unwrap_or(self.frame_interval_us)
    }

    /// The exposure window of a frame on `CLOCK_MONOTONIC`, µs: (start, middle).
    pub fn exposure_window_us(&self, frame: &Frame<'_>) -> (i64, i64) {
        exposure_window_us(self.exposure_us, self.readout_us(), frame)
    }
}

impl<P: MonoPixel> acv_hal::sensor::ErrorType for V4l2Sensor<P> {
    type Error = SensorError;
}

impl<P: MonoPixel> acv_hal::sensor::ImageSensor for V4l2Sensor<P> {
    type Pixel = P;

    fn set_format(&mut self, format: FrameFormat) -> Result<(), SensorError> {
        let fourcc = P::fourcc(format.bits).ok_or(SensorError::UnsupportedBits {
            bits: format.bits,
            container: P::BITS,
        })?;
        let bpp = (P::BITS / 8) as u32;
        let f = self
            .cam
            .set_format(format.width, format.height, fourcc, format.stride.saturating_mul(bpp))?;
        self.format = FrameFormat {
            width: f.width,
            height: f.height,
            stride: f.stride_px(),
            bits: f.bits,
        };
        self.refresh_interval();
        Ok(())
    }

    fn format(&self) -> FrameFormat {
        self.format
    }

    fn set_exposure_us(&mut self, exposure_us: u32) -> Result<(), SensorError> {
        self.exposure_us = self.cam.set_exposure_us(exposure_us)?;
        self.requested_exposure_us = exposure_us;
        Ok(())
    }

    fn capture(&mut self, buf: &mut [P], timeout_us: u64) -> Result<FrameInfo, SensorError> {
        if self.cam.format().is_none() {
            return Err(SensorError::NoFormat);
        }
        let needed = self.format.buffer_len();
        if buf.len() < needed {
            return Err(SensorError::BufferTooSmall { needed, got: buf.len() });
        }
        let called_us = crate::clock::monotonic_us() as i64;
        let deadline = std::time::Instant::now().checked_add(Duration::from_micros(timeout_us));
        self.cam.drain()?;
        loop {
            let left = deadline.map_or(Duration::MAX, |d| {
                d.saturating_duration_since(std::time::Instant::now())
            });
            let (format, exposure_us, readout_us) = (self.format, self.exposure_us, self.readout_us());
            // The sequence calls a frame stale when `mid − requested exposure / 2` precedes the
            // request; the applied exposure may be rounded below the requested one, so the skip
            // uses the longer of the two (never returning a frame the sequence would refuse).
            let half_us = exposure_us.max(self.requested_exposure_us) as i64 / 2;
            let got = self.cam.next_frame(left, |fr| {
                let (start, mid) = exposure_window_us(exposure_us, readout_us, fr);
                if start.min(mid - half_us) < called_us {
                    return None; // exposed (partly) before the call: skip
                }
                P::copy_from_le(&mut buf[..needed], fr.data);
                Some(FrameInfo {
                    timestamp: Instant::from_micros(mid.max(0) as u64),
                    format,
                    sequence: fr.sequence,
                })
            });
            match got {
                Ok(Some(info)) => return Ok(info),
                Ok(None) => continue,
                Err(CameraError::Timeout { .. }) => return Err(CameraError::Timeout { timeout_us }.into()),
                Err(e) => return Err(e.into()),
            }
        }
    }
}

/// (start, middle) of a frame's exposure on `CLOCK_MONOTONIC`, µs, from its V4L2 timestamp.
fn exposure_window_us(exposure_us: u32, readout_us: u64, frame: &Frame<'_>) -> (i64, i64) {
    let e = exposure_us as i64;
    let ts = frame.timestamp_us;
    if frame.timestamp_is_start_of_exposure {
        (ts, ts + e / 2)
    } else {
        let r = readout_us.min(i64::MAX as u64) as i64;
        (ts - r - e, ts - r - e / 2)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::v4l2::ActiveFormat;
    use acv_hal::sensor::Error as _;

    fn frame(data: &[u8], soe: bool) -> Frame<'_> {
        Frame {
            data,
            format: ActiveFormat {
                width: 2,
                height: 1,
                fourcc: FourCc::Y12,
                bytesperline: 4,
                bytes_per_px: 2,
                bits: 12,
            },
            sequence: 7,
            timestamp_us: 1_000_000,
            timestamp_is_start_of_exposure: soe,
        }
    }

    #[test]
    fn exposure_window_from_start_and_end_stamps() {
        let d = [0u8; 4];
        // Start of exposure: [ts, ts + e), middle ts + e/2.
        assert_eq!(
            exposure_window_us(5_000, 40_000, &frame(&d, true)),
            (1_000_000, 1_002_500)
        );
        // End of frame: readout then exposure back from the stamp.
        assert_eq!(exposure_window_us(5_000, 40_000, &frame(&d, false)), (955_000, 957_500));
        // Exposure unknown (0): start = middle.
        assert_eq!(exposure_window_us(0, 40_000, &frame(&d, false)), (960_000, 960_000));
    }

    #[test]
    fn pixels_are_little_endian_and_formats_follow_the_bit_depth() {
        let mut px = [0u16; 2];
        u16::copy_from_le(&mut px, &[0x34, 0x12, 0xff, 0x0f]);
        assert_eq!(px, [0x1234, 0x0fff]);
        let mut b = [0u8; 3];
        u8::copy_from_le(&mut b, &[1, 2, 3, 4]);
        assert_eq!(b, [1, 2, 3]);
        assert_eq!(u8::fourcc(8), Some(FourCc::GREY));
        assert_eq!(u8::fourcc(10), None);
        assert_eq!(u16::fourcc(10), Some(FourCc::Y10));
        assert_eq!(u16::fourcc(12), Some(FourCc::Y12));
        assert_eq!(u16::fourcc(16), Some(FourCc::Y16));
        assert_eq!(u16::fourcc(8), None);
        assert_eq!(FourCc::Y16.to_string(), "Y16 ");
    }

    #[test]
    fn error_kinds() {
        let k = |e: SensorError| e.kind();
        assert_eq!(k(CameraError::Timeout { timeout_us: 1 }.into()), ErrorKind::Timeout);
        assert_eq!(k(CameraError::CorruptFrame { sequence: 1 }.into()), ErrorKind::Dropped);
        assert_eq!(
            k(CameraError::UnsupportedFormat(FourCc::new(b"YUYV")).into()),
            ErrorKind::Unsupported
        );
        let missing = CameraError::NoSuchControl {
            what: "exposure",
            id: 1,
        };
        assert_eq!(k(missing.into()), ErrorKind::Unsupported);
        assert_eq!(
            k(SensorError::BufferTooSmall { needed: 2, got: 1 }),
            ErrorKind::BufferTooSmall
        );
        assert_eq!(k(CameraError::Disconnected.into()), ErrorKind::Other);
        let streaming = CameraError::Streaming {
            op: "VIDIOC_DQBUF",
            errno: nix::errno::Errno::EIO,
        };
        assert_eq!(k(streaming.into()), ErrorKind::Other);
    }
}
