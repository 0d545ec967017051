//! The image sensor: monochrome frames into a caller-owned buffer.
//!
//! No allocation anywhere: the caller owns the frame buffer (on firmware a static DMA buffer, on
//! Linux an mmap'ed V4L2 buffer copied or borrowed), sized by [`FrameFormat::buffer_len`]. A
//! capture blocks until the frame is in the buffer or the timeout passes, and reports the
//! frame's timestamp on the instrument's monotonic clock ([`crate::clock::Monotonic`]).

use acv_core::image::Pixel;
use acv_core::time::Instant;

/// What went wrong, independent of the implementation.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum ErrorKind {
    /// No frame within the timeout.
    Timeout,
    /// The frame was lost (overrun, transfer error); the next capture may succeed.
    Dropped,
    /// The requested format or exposure is not supported.
    Unsupported,
    /// The caller's buffer is smaller than the format needs.
    BufferTooSmall,
    /// Anything else (the sensor or its interface failed).
    Other,
}

/// An image sensor error.
pub trait Error: core::fmt::Debug {
    /// The kind of error.
    fn kind(&self) -> ErrorKind;
}

impl Error for core::convert::Infallible {
    fn kind(&self) -> ErrorKind {
        match *self {}
    }
}

impl Error for ErrorKind {
    fn kind(&self) -> ErrorKind {
        *self
    }
}

/// The error type of an image sensor.
pub trait ErrorType {
    /// Error type.
    type Error: Error;
}

impl<T: ErrorType + ?Sized> ErrorType for &mut T {
    type Error = T::Error;
}

/// A monochrome frame format.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct FrameFormat {
    /// Width, px.
    pub width: u32,
    /// Height, px.
    pub height: u32,
    /// Distance between row starts, px (≥ width; drivers pad rows).
    pub stride: u32,
    /// Significant bits per pixel (≤ the pixel type's).
    pub bits: u8,
}

impl FrameFormat {
    /// A packed format (`stride == width`).
    pub const fn packed(width: u32, height: u32, bits: u8) -> Self {
        FrameFormat {
            width,
            height,
            stride: width,
            bits,
        }
    }

    /// Pixels a buffer must hold: `(height − 1) · stride + width` (0 for an empty format).
    pub const fn buffer_len(&self) -> usize {
        if self.width == 0 || self.height == 0 {
            return 0;
        }
        (self.height as usize - 1) * self.stride as usize + self.width as usize
    }
}

/// What a capture reports about its frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct FrameInfo {
    /// The middle of the exposure on the instrument's monotonic clock: the instant the frame
    /// shows (what the sequence interpolates to and checks against the capture request).
    pub timestamp: Instant,
    /// The frame's format (the buffer's first [`FrameFormat::buffer_len`] pixels).
    pub format: FrameFormat,
    /// The sensor's frame counter (gaps reveal dropped frames).
    pub sequence: u32,
}

/// A monochrome image sensor.
pub trait ImageSensor: ErrorType {
    /// The pixel container: `u8` or `u16` (10/12-bit sensors deliver `u16`).
    type Pixel: Pixel;

    /// Set the frame format (size, region of the sensor, bit depth).
    fn set_format(&mut self, format: FrameFormat) -> Result<(), Self::Error>;

    /// The current frame format.
    fn format(&self) -> FrameFormat;

    /// Set the exposure time of the next captures, µs.
    fn set_exposure_us(&mut self, exposure_us: u32) -> Result<(), Self::Error>;

    /// Expose and read out one frame into `buf` (at least [`FrameFormat::buffer_len`]
    /// pixels), waiting at most `timeout_us`.
    fn capture(&mut self, buf: &mut [Self::Pixel], timeout_us: u64) -> Result<FrameInfo, Self::Error>;
}

impl<T: ImageSensor + ?Sized> ImageSensor for &mut T {
    type Pixel = T::Pixel;

    #[inline]
    fn set_format(&mut self, format: FrameFormat) -> Result<(), Self::Error> {
        T::set_format(self, format)
    }

    #[inline]
    fn format(&self) -> FrameFormat {
        T::format(self)
    }

    #[inline]
    fn set_exposure_us(&mut self, exposure_us: u32) -> Result<(), Self::Error> {
        T::set_exposure_us(self, exposure_us)
    }

    #[inline]
    fn capture(&mut self, buf: &mut [Self::Pixel], timeout_us: u64) -> Result<FrameInfo, Self::Error> {
        T::capture(self, buf, timeout_us)
    }
}
