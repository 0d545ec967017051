//! Stage 1 of [`find_spot`](super::find_spot): the frame's background level and noise from a
//! sparse grid of about 16 000 pixels.
//!
//! The median and the inter-quartile range of a fixed 256-bin histogram that zooms in (at most
//! three passes over the sample) until its bins are single DN, so `u8` and `u16` frames need no
//! allocation and no sort. Quantiles are interpolated inside a bin, which keeps the noise estimate
//! meaningful down to a fraction of a DN. The IQR / 1.349 equals the MAD / 0.6745 for a symmetric
//! distribution and is not carried away by the spot, hot pixels or anything else covering less
//! than a quarter of the frame (a bright fraction `ε` of the view raises it by about `1.8 ε`:
//! negligible on a full frame, a few per cent in a small region of interest around the spot,
//! where the reported uncertainty is then that much pessimistic).

use crate::image::{ImageView, Pixel};
use crate::math::FRAC_1_SQRT_12;

/// Target number of background samples.
const BACKGROUND_SAMPLES: usize = 16_384;
/// The inter-quartile range of the standard normal distribution, `2 Φ⁻¹(¾)`.
const NORMAL_IQR: f64 = 1.348_979_500_392_163_5;

/// Background level and noise of a frame, from a sparse sample.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Background {
    /// Median, DN.
    pub level_dn: f64,
    /// Robust standard deviation `IQR / 1.349`, DN (never below `1/√12`, the quantisation
    /// noise).
    pub noise_dn: f64,
    /// Pixels sampled.
    pub samples: u32,
}

/// The grid step that samples about [`BACKGROUND_SAMPLES`] pixels.
fn sample_step(width: usize, height: usize) -> usize {
    let n = width * height;
    let mut step = 1usize;
    while n / (step * step) > BACKGROUND_SAMPLES {
        step += 1;
    }
    step
}

fn for_each_sample<P: Pixel>(img: &ImageView<'_, P>, step: usize, mut f: impl FnMut(u32)) {
    let mut y = step / 2;
    while y < img.height() {
        let row = img.row(y);
        let mut x = step / 2;
        while x < row.len() {
            f(row[x].to_u32());
            x += step;
        }
        y += step;
    }
}

/// Median and robust noise of the frame from a grid of about 16 000 pixels (see the module
/// documentation). Bounded work: at most three passes over the sample. Public as a stable building
/// block: the spot benchmark times this stage alone and the property tests call it on any view.
pub fn estimate_background<P: Pixel>(img: &ImageView<'_, P>) -> Background {
    const QS: [f64; 3] = [0.25, 0.5, 0.75];
    let step = sample_step(img.width(), img.height());
    let mut lo: u32 = 0;
    let mut shift: u32 = if P::BITS > 8 { (P::BITS - 8) as u32 } else { 0 };
    let mut out = [0.0f64; 3];
    let mut samples = 0u32;
    for _pass in 0..3 {
        let mut hist = [0u32; 256];
        let mut below = 0u32;
        let mut n = 0u32;
        for_each_sample(img, step, |v| {
            n += 1;
            if v < lo {
                below += 1;
            } else {
                let b = ((v - lo) >> shift) as usize;
                if b < 256 {
                    hist[b] += 1;
                }
            }
        });
        samples = n;
        if n == 0 {
            break;
        }
        // Bin and fraction within the bin of each quantile.
        let mut bins = [0usize; 3];
        for (qi, q) in QS.iter().enumerate() {
            let target = q * n as f64;
            let mut cum = below as f64;
            let mut k = 0usize;
            let mut frac = 0.0;
            while k < 256 {
                let h = hist[k] as f64;
                if h > 0.0 && cum + h >= target {
                    frac = ((target - cum) / h).clamp(0.0, 1.0);
                    break;
                }
                cum += h;
                k += 1;
            }
            let k = k.min(255);
            bins[qi] = k;
            let width = (1u64 << shift) as f64;
            out[qi] = lo as f64 + k as f64 * width - 0.5 + frac * width;
        }
        if shift == 0 {
            break;
        }
        // Zoom into the bins holding the quartiles.
        let span = ((bins[2].saturating_sub(bins[0]) + 1) as u64) << shift;
        let mut new_shift = 0u32;
        while (span >> new_shift) > 256 {
            new_shift += 1;
        }
        if new_shift >= shift {
            break;
        }
        lo += (bins[0] as u32) << shift;
        shift = new_shift;
    }
    let noise = ((out[2] - out[0]) / NORMAL_IQR).max(FRAC_1_SQRT_12);
    Background {
        level_dn: out[1],
        noise_dn: noise,
        samples,
    }
}
