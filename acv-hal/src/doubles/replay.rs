//! A sensor that replays recorded frames.

use std::collections::VecDeque;

use acv_core::time::Instant;

use super::SimClock;
use crate::sensor::{ErrorKind, ErrorType, FrameFormat, FrameInfo, ImageSensor};

/// A recorded monochrome frame, row-major and packed: the project's one owned frame type,
/// so that frames rendered by acv-sim or read from files replay without a conversion.
pub type RecordedFrame = acv_frames::Frame;

/// Replays frames in order, one per capture, on a [`SimClock`]: a capture takes the exposure
/// plus `readout_us` of virtual time and is stamped at the middle of its exposure. When the
/// frames run out, a capture waits for its whole timeout and fails with
/// [`ErrorKind::Timeout`], unless [`ReplaySensor::looping`] is on: then the frames are handed
/// out again from the first, for ever (a soak over a few recorded frames). The format is the first frame's; a frame of another size fails with
/// [`ErrorKind::Unsupported`], a short buffer with [`ErrorKind::BufferTooSmall`].
#[derive(Debug)]
pub struct ReplaySensor {
    frames: VecDeque<RecordedFrame>,
    clock: SimClock,
    format: FrameFormat,
    exposure_us: u32,
    /// Readout and transfer time after the exposure, µs.
    pub readout_us: u64,
    /// Start again from the first frame when the frames run out (no allocation: a replayed
    /// frame goes back to the end of the queue).
    pub looping: bool,
    count: u32,
}

impl ReplaySensor {
    /// Replay `frames` (at least one) on `clock`.
    pub fn new(frames: Vec<RecordedFrame>, clock: SimClock) -> Option<Self> {
        let first = frames.first()?;
        let format = FrameFormat::packed(first.width, first.height, first.bits);
        Some(ReplaySensor {
            frames: frames.into(),
            clock,
            format,
            exposure_us: 1000,
            readout_us: 20_000,
            looping: false,
            count: 0,
        })
    }

    /// Replay frames read from PGM or PNG files (acv-frames' reader; the format is taken from
    /// the magic bytes).
    pub fn from_files<P: AsRef<std::path::Path>>(paths: &[P], clock: SimClock) -> Result<Self, acv_frames::FrameError> {
        let frames = paths
            .iter()
            .map(acv_frames::read_frame)
            .collect::<Result<Vec<_>, _>>()?;
        Self::new(frames, clock).ok_or(acv_frames::FrameError::Format("no frames to replay"))
    }

    /// Frames not yet replayed.
    pub fn remaining(&self) -> usize {
        self.frames.len()
    }
}

impl ErrorType for ReplaySensor {
    type Error = ErrorKind;
}

impl ImageSensor for ReplaySensor {
    type Pixel = u16;

    fn set_format(&mut self, format: FrameFormat) -> Result<(), ErrorKind> {
        if format == self.format {
            Ok(())
        } else {
            Err(ErrorKind::Unsupported)
        }
    }

    fn format(&self) -> FrameFormat {
        self.format
    }

    fn set_exposure_us(&mut self, exposure_us: u32) -> Result<(), ErrorKind> {
        self.exposure_us = exposure_us;
        Ok(())
    }

    fn capture(&mut self, buf: &mut [u16], timeout_us: u64) -> Result<FrameInfo, ErrorKind> {
        let takes_us = self.exposure_us as u64 + self.readout_us;
        if takes_us > timeout_us {
            self.clock.advance_us(timeout_us);
            return Err(ErrorKind::Timeout);
        }
        let Some(f) = self.frames.pop_front() else {
            self.clock.advance_us(timeout_us);
            return Err(ErrorKind::Timeout);
        };
        if f.width != self.format.width || f.height != self.format.height || f.bits != self.format.bits {
            return Err(ErrorKind::Unsupported);
        }
        let n = f.data.len();
        let Some(dst) = buf.get_mut(..n) else {
            return Err(ErrorKind::BufferTooSmall);
        };
        dst.copy_from_slice(&f.data);
        if self.looping {
            self.frames.push_back(f);
        }
        let start = self.clock.instant();
        let stamp: Instant = start.add_micros(self.exposure_us as u64 / 2);
        self.clock.advance_us(takes_us);
        let sequence = self.count;
        self.count = self.count.wrapping_add(1);
        Ok(FrameInfo {
            timestamp: stamp,
            format: self.format,
            sequence,
        })
    }
}
