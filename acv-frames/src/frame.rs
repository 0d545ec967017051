//! The owned frame and its views.

use acv_core::image::{ImageError, ImageView};

use crate::FrameError;

/// A mono frame as a sensor delivers it: `data[y · width + x]`, every value `< 2^bits`.
///
/// The samples are `u16` whatever the depth, so that one type carries 8-bit and deeper frames
/// (renderer, files, replay sensor) without a conversion at each hand-over; [`Frame::view`]
/// and [`Frame::with_view`] give the core's checked views.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Frame {
    /// Width, px.
    pub width: u32,
    /// Height, px.
    pub height: u32,
    /// Significant bits (1..=16).
    pub bits: u8,
    /// Samples, row-major.
    pub data: Vec<u16>,
}

impl Frame {
    /// Sample at `(x, y)`.
    pub fn get(&self, x: u32, y: u32) -> u16 {
        self.data[(y * self.width + x) as usize]
    }

    /// Largest code, `2^bits − 1` (the saturation level).
    pub fn max_value(&self) -> u16 {
        ((1u32 << self.bits) - 1) as u16
    }

    /// Check size, depth and sample range: what every encoder needs and every decoder
    /// guarantees.
    pub fn validate(&self) -> Result<(), FrameError> {
        if !(1..=16).contains(&self.bits) {
            return Err(FrameError::Format("bits must be 1..=16"));
        }
        if self.width == 0 || self.height == 0 || self.data.len() != self.width as usize * self.height as usize {
            return Err(FrameError::Format("frame size does not match its data"));
        }
        let m = self.max_value();
        if self.data.iter().any(|&v| v > m) {
            return Err(FrameError::Format("sample exceeds 2^bits - 1"));
        }
        Ok(())
    }

    /// The samples as bytes (frames of up to 8 bits only).
    pub fn to_u8(&self) -> Option<Vec<u8>> {
        (self.bits <= 8).then(|| self.data.iter().map(|&v| v as u8).collect())
    }

    /// The frame as the core's 16-bit view with its significant bits (so the saturation level
    /// is `2^bits − 1`). Fails if the core's views refuse the size (for example wider than
    /// 32768 px).
    pub fn view(&self) -> Result<ImageView<'_, u16>, ImageError> {
        ImageView::packed(&self.data, self.width as usize, self.height as usize).and_then(|v| v.with_bits(self.bits))
    }

    /// Run `f8` on an 8-bit view for frames of up to 8 bits (the samples narrowed to bytes,
    /// which the core's 8-bit paths want), `f16` on [`Frame::view`] otherwise.
    pub fn with_view<T>(
        &self,
        f8: impl FnOnce(&ImageView<'_, u8>) -> T,
        f16: impl FnOnce(&ImageView<'_, u16>) -> T,
    ) -> Result<T, ImageError> {
        match self.to_u8() {
            Some(d) => {
                let v = ImageView::packed(&d, self.width as usize, self.height as usize)
                    .and_then(|v| v.with_bits(self.bits))?;
                Ok(f8(&v))
            }
            None => Ok(f16(&self.view()?)),
        }
    }
}
