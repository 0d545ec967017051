//! Borrowed monochrome frames: 8- and 16-bit pixels, row stride, regions of interest.
//!
//! A frame arrives from a capture driver as one buffer the size of `height × stride` pixels;
//! V4L2 and most camera SDKs pad every row to an alignment (`bytesperline` ≥ `width × bpp`), and
//! the last row may or may not carry its padding. An [`ImageView`] borrows such a buffer without
//! copying, checks once in its constructor that every pixel it will ever hand out lies inside the
//! buffer, and from then on gives out whole rows as slices, so the image-processing loops run
//! over plain slices (which the compiler vectorises) and cannot index out of bounds.
//!
//! A view may be a **region of interest** of a larger frame ([`ImageView::roi`]). It remembers
//! where its top-left pixel sits in the full frame ([`ImageView::origin`]) so that measurements
//! made in a ROI come back in full-frame pixel coordinates (see [`crate::conventions`]): the
//! autocollimator's zero position and the camera calibration are defined in those.
//!
//! Sizes are limited to [`MAX_DIMENSION`] per side: every later computation then fits its
//! arithmetic in `u32`/`usize` without overflow checks, on 32-bit firmware too.
//!
//! 16-bit data must be a `&[u16]` in native order. A V4L2 `Y16`/`Y12` buffer arrives as bytes;
//! on the host, `bytemuck::cast_slice` (a safe, checked cast) or a copy turns it into `u16`s, and
//! [`ImageView::from_stride_bytes`] takes the driver's `bytesperline` as it is.

use core::fmt;

/// Largest accepted width or height, px. Larger than any sensor the instrument uses (and it
/// keeps `width × height` below 2³² on 32-bit targets).
pub const MAX_DIMENSION: usize = 1 << 15;

mod sealed {
    pub trait Sealed {}
    impl Sealed for u8 {}
    impl Sealed for u16 {}
}

/// A monochrome pixel type: `u8` or `u16` (sealed: the algorithms rely on the value range).
pub trait Pixel: Copy + Ord + Default + sealed::Sealed + 'static {
    /// Bits of the container type (8 or 16).
    const BITS: u8;
    /// The value as `u32`.
    fn to_u32(self) -> u32;
    /// The value as `f64`.
    #[inline]
    fn to_f64(self) -> f64 {
        self.to_u32() as f64
    }
}

impl Pixel for u8 {
    const BITS: u8 = 8;
    #[inline]
    fn to_u32(self) -> u32 {
        self as u32
    }
}

impl Pixel for u16 {
    const BITS: u8 = 16;
    #[inline]
    fn to_u32(self) -> u32 {
        self as u32
    }
}

/// Why a view could not be made.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum ImageError {
    /// Width or height is zero.
    Empty,
    /// Width or height exceeds [`MAX_DIMENSION`].
    TooLarge,
    /// The row stride is smaller than the width.
    StrideTooSmall {
        /// Given stride, pixels.
        stride: usize,
        /// Width, pixels.
        width: usize,
    },
    /// A stride in bytes is not a whole number of pixels.
    StrideNotAligned {
        /// Given stride, bytes.
        stride_bytes: usize,
        /// Bytes per pixel.
        pixel_bytes: usize,
    },
    /// The buffer is shorter than `(height - 1) × stride + width` pixels.
    BufferTooSmall {
        /// Pixels needed.
        needed: usize,
        /// Pixels given.
        got: usize,
    },
    /// The region of interest is empty or reaches outside the view.
    RoiOutOfBounds,
    /// The significant bit depth is zero or exceeds the pixel type's.
    InvalidBitDepth,
}

impl fmt::Display for ImageError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ImageError::Empty => write!(f, "the image has zero width or height"),
            ImageError::TooLarge => write!(f, "the image exceeds {MAX_DIMENSION} px per side"),
            ImageError::StrideTooSmall { stride, width } => {
                write!(f, "row stride {stride} px is smaller than the width {width} px")
            }
            ImageError::StrideNotAligned {
                stride_bytes,
                pixel_bytes,
            } => write!(f, "row stride {stride_bytes} B is not a multiple of {pixel_bytes} B"),
            ImageError::BufferTooSmall { needed, got } => {
                write!(f, "buffer holds {got} px but the image needs {needed} px")
            }
            ImageError::RoiOutOfBounds => write!(f, "the region of interest is empty or outside the image"),
            ImageError::InvalidBitDepth => write!(f, "invalid significant bit depth"),
        }
    }
}

impl core::error::Error for ImageError {}

/// A rectangle of pixels: top-left `(x, y)` and size, in the coordinates of the view it is
/// applied to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Roi {
    /// Left column.
    pub x: usize,
    /// Top row.
    pub y: usize,
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
}

impl Roi {
    /// A rectangle.
    pub const fn new(x: usize, y: usize, width: usize, height: usize) -> Self {
        Roi { x, y, width, height }
    }
}

/// A borrowed monochrome frame (or part of one). Cheap to copy; never owns pixels.
///
/// Invariants, established by the constructors: `1 ≤ width, height ≤ MAX_DIMENSION`,
/// `stride ≥ width`, and the buffer holds at least `(height - 1) · stride + width` pixels.
#[derive(Clone, Copy, Debug)]
pub struct ImageView<'a, P: Pixel> {
    data: &'a [P],
    width: usize,
    height: usize,
    stride: usize,
    origin_x: usize,
    origin_y: usize,
    bits: u8,
}

/// An 8-bit view.
pub type ImageU8<'a> = ImageView<'a, u8>;
/// A 16-bit view (also for 10-, 12- and 14-bit sensors; see [`ImageView::with_bits`]).
pub type ImageU16<'a> = ImageView<'a, u16>;

impl<'a, P: Pixel> ImageView<'a, P> {
    /// A view of `width × height` pixels whose rows start `stride` pixels apart.
    pub fn new(data: &'a [P], width: usize, height: usize, stride: usize) -> Result<Self, ImageError> {
        if width == 0 || height == 0 {
            return Err(ImageError::Empty);
        }
        if width > MAX_DIMENSION || height > MAX_DIMENSION {
            return Err(ImageError::TooLarge);
        }
        if stride < width {
            return Err(ImageError::StrideTooSmall { stride, width });
        }
        let needed = (height - 1)
            .checked_mul(stride)
            .and_then(|n| n.checked_add(width))
            .ok_or(ImageError::BufferTooSmall {
                needed: usize::MAX,
                got: data.len(),
            })?;
        if data.len() < needed {
            return Err(ImageError::BufferTooSmall {
                needed,
                got: data.len(),
            });
        }
        Ok(ImageView {
            data,
            width,
            height,
            stride,
            origin_x: 0,
            origin_y: 0,
            bits: P::BITS,
        })
    }

    /// A view of tightly packed rows (`stride == width`).
    pub fn packed(data: &'a [P], width: usize, height: usize) -> Result<Self, ImageError> {
        Self::new(data, width, height, width)
    }

    /// A view with the stride in **bytes**, as V4L2's `bytesperline` gives it.
    pub fn from_stride_bytes(
        data: &'a [P],
        width: usize,
        height: usize,
        stride_bytes: usize,
    ) -> Result<Self, ImageError> {
        let pixel_bytes = (P::BITS / 8) as usize;
        if !stride_bytes.is_multiple_of(pixel_bytes) {
            return Err(ImageError::StrideNotAligned {
                stride_bytes,
                pixel_bytes,
            });
        }
        Self::new(data, width, height, stride_bytes / pixel_bytes)
    }

    /// The same view with `bits` significant bits (a 12-bit sensor delivers `u16` pixels up to
    /// 4095). Only the saturation level depends on it; `1 ≤ bits ≤ 8 or 16`.
    pub fn with_bits(mut self, bits: u8) -> Result<Self, ImageError> {
        if bits == 0 || bits > P::BITS {
            return Err(ImageError::InvalidBitDepth);
        }
        self.bits = bits;
        Ok(self)
    }

    /// Width, px.
    #[inline]
    pub fn width(&self) -> usize {
        self.width
    }

    /// Height, px.
    #[inline]
    pub fn height(&self) -> usize {
        self.height
    }

    /// Distance between the starts of two rows, px.
    #[inline]
    pub fn stride(&self) -> usize {
        self.stride
    }

    /// Significant bits per pixel.
    #[inline]
    pub fn bits(&self) -> u8 {
        self.bits
    }

    /// The largest value a pixel can take (`2^bits - 1`): the saturation level.
    #[inline]
    pub fn max_value(&self) -> u32 {
        (1u32 << self.bits) - 1
    }

    /// Position of this view's top-left pixel in the full frame `(x, y)`, px (zero unless the
    /// view is a region of interest).
    #[inline]
    pub fn origin(&self) -> (usize, usize) {
        (self.origin_x, self.origin_y)
    }

    /// Row `y` as a slice of `width` pixels; empty when `y >= height`.
    #[inline]
    pub fn row(&self, y: usize) -> &'a [P] {
        if y >= self.height {
            return &[];
        }
        let start = y * self.stride;
        self.data.get(start..start + self.width).unwrap_or(&[])
    }

    /// The pixel at `(x, y)`, or `None` outside the view.
    #[inline]
    pub fn get(&self, x: usize, y: usize) -> Option<P> {
        if x >= self.width {
            return None;
        }
        self.row(y).get(x).copied()
    }

    /// The region `roi` of this view (coordinates relative to this view) as a view of its own,
    /// sharing the buffer; its [`origin`](Self::origin) accumulates.
    pub fn roi(&self, roi: Roi) -> Result<Self, ImageError> {
        let fits = |start: usize, len: usize, size: usize| len > 0 && start < size && len <= size - start;
        if !fits(roi.x, roi.width, self.width) || !fits(roi.y, roi.height, self.height) {
            return Err(ImageError::RoiOutOfBounds);
        }
        let start = roi.y * self.stride + roi.x;
        Ok(ImageView {
            data: self.data.get(start..).unwrap_or(&[]),
            width: roi.width,
            height: roi.height,
            stride: self.stride,
            origin_x: self.origin_x + roi.x,
            origin_y: self.origin_y + roi.y,
            bits: self.bits,
        })
    }

    /// Iterator over the rows, top to bottom.
    pub fn rows(&self) -> impl Iterator<Item = &'a [P]> + '_ {
        (0..self.height).map(move |y| self.row(y))
    }
}
