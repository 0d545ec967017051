//! The autocollimation spot: find it, measure its centre at the noise limit, say how well it was
//! measured, and turn it into the mirror normal and tilts.
//!
//! ## Why it is built this way
//! A returned spot covers a few hundred pixels of a five-megapixel frame, and the tilt is only as
//! good as the spot centre (1 px at `f = 14 500 px` is 7 arcsec). So the finder spends almost
//! nothing on the empty frame and everything on the spot:
//!
//! 1. **Background and noise** from a sparse grid of about 16 000 pixels
//!    ([`estimate_background`]): the median and the inter-quartile range of a fixed 256-bin
//!    histogram that zooms in (at most three passes over the sample) until its bins are single
//!    DN, so `u8` and `u16` frames need no allocation and no sort. Quantiles are interpolated
//!    inside a bin, which keeps the noise estimate meaningful down to a fraction of a DN. The
//!    IQR / 1.349 equals the MAD / 0.6745 for a symmetric distribution and is not carried away by
//!    the spot, hot pixels or anything else covering less than a quarter of the frame (a bright
//!    fraction `ε` of the view raises it by about `1.8 ε`: negligible on a full frame, a few per
//!    cent in a small region of interest around the spot, where the reported uncertainty is then
//!    that much pessimistic).
//! 2. **Threshold** at `level + max(k · noise, min_contrast)` and **connected regions** found on
//!    every `row_step`-th row ([`find_regions`]): a row is scanned in 64-pixel chunks whose
//!    maximum the compiler vectorises, and only chunks above the threshold are looked at pixel by
//!    pixel. Above-threshold pixels form runs; runs that overlap (8-connectivity, one pixel of
//!    slack for noise) on consecutive scanned rows are merged with a union–find over a
//!    fixed-capacity table ([`MAX_REGIONS`]). In this coarse pass a pixel counts only if a
//!    horizontal neighbour is above the threshold too, which removes isolated hot pixels.
//! 3. **Selection** of the spot: the region with the largest background-subtracted flux. A
//!    frame is refused with a typed error rather than measured wrongly: [`SpotError::NoSpot`],
//!    [`SpotError::SeveralSpots`] (a second region with at least `ambiguity_ratio` of the flux —
//!    a ghost from a glass mirror's second surface, a second reflector), [`SpotError::TouchesBorder`]
//!    (a truncated spot has a biased centre), [`SpotError::Saturated`] (a clipped profile has a
//!    biased centre and no usable model). Around the chosen region the search is repeated on every
//!    row at full resolution, which separates spots the coarse pass merged.
//! 4. **Subpixel centre** by a maximum-likelihood fit of a pixel-integrated circular Gaussian
//!    (centre, flux, width, local background) with the fixed-size Levenberg–Marquardt solver of
//!    [`crate::lm`], over a window of `± window_sigmas · width`. The model integrates the
//!    Gaussian over each pixel exactly (through `erf`), so there is no pixel-locking bias from
//!    sampling; it is separable, so one iteration costs `O(w + h)` error functions and `O(w · h)`
//!    multiplications. The residuals are weighted by the noise model below (fixed within a solve
//!    and taken from the previous estimate, never from the data, which would bias the flux), which
//!    is what makes the fit efficient — an unweighted fit or a windowed centroid loses up to half
//!    of the information of a shot-noise-limited spot.
//! 5. **Uncertainty** of the centre: the inverse of the Fisher information `JᵀWJ` of that fit at
//!    the solution, with the noise model built from the *measured* background noise. It is the
//!    Cramér–Rao bound of the spot as measured; the tests check that the actual scatter matches it.
//!
//! ## Noise model and the Cramér–Rao bound
//! A pixel's value in DN is `gain · N_e + black + read` with `N_e` Poisson (photo-electrons) and
//! `read` Gaussian, then quantised. Its variance is
//!
//! ```text
//! var(μ) = σ_read² + gain · (μ − black) + q² / 12
//! ```
//!
//! ([`NoiseModel::variance_dn2`]). For estimation the finder measures `σ_bg² = var(background)`
//! directly (it contains the read noise, the background's shot noise and quantisation) and adds
//! `gain · s` for the spot signal `s`; the gain (DN per electron) is configured, or, when unknown,
//! estimated from the spot itself by the photon-transfer relation on differences of
//! point-symmetric pixel pairs (corrected for the noise the fit absorbs; see `estimate_gain`),
//! which is blind to any symmetric model error, so the χ² test keeps its power without a
//! configured gain.
//!
//! [`gaussian_spot_crb`] computes the bound for a pixel-integrated Gaussian spot on a constant
//! background. The per-pixel mean is
//! `μ_ij = F · gx_i · gy_j + B` with `gx_i = Φ((x_i + ½ − x₀)/σ) − Φ((x_i − ½ − x₀)/σ)`; all
//! five parameters `θ = (x₀, y₀, F, σ, B)` are unknown (the fit estimates them, and ignoring the
//! nuisance parameters would understate the bound). The Fisher information is
//!
//! ```text
//! I(θ) = Σ_ij ∇μ_ij ∇μ_ijᵀ / var(μ_ij)
//! ```
//!
//! which is exact for Gaussian noise and for pure Poisson noise, and for their sum is the
//! standard shifted-Poisson approximation (the Gaussian read noise replaced by a Poisson variable
//! of the same variance); quantisation enters as its `q²/12` variance. The sum runs over a window
//! of `± (8σ + 4)` px, beyond which the information is negligible; the bound is
//! `cov(θ̂) ≥ I⁻¹` and the reported `σ_x = √(I⁻¹)₀₀`. For a background-limited spot it tends to
//! the textbook `σ_x ≈ √(8π) σ² σ_bg / F` (for `σ ≫ 1` px); for a shot-limited one to
//! `σ / √N_e`.
//!
//! ## Limits
//! Spots of width σ from about 0.7 px (below that the centre locks to pixels for any estimator)
//! up to about 11 px (fit window [`MAX_FIT_SIDE`] px); a search window around the coarse region
//! of at most [`MAX_SEARCH_SIDE`] px; at most [`MAX_REGIONS`] above-threshold regions per frame
//! and [`MAX_RUNS`] runs per row (a cluttered frame is refused with
//! [`SpotError::TooManyRegions`]; use a region of interest). Two spots whose footprints touch
//! merge into one region; [`SpotConfig::max_reduced_chi2`] catches them, with the gain configured
//! or estimated.
//! [`find_spot`] needs about 12 kB of stack (the region tables and the fit's profiles, never at
//! the same time); [`gaussian_spot_crb`], an analysis tool, about 20 kB.

use core::fmt;

use nalgebra::{Matrix2, Matrix3x2, SMatrix, SVector, Vector2};

use crate::autocollimation::{AutocollimationError, Autocollimator};
use crate::image::{ImageView, Pixel, Roi};
use crate::lm::{self, Accumulator, InvalidState, LmOptions, Loss, Problem};
use crate::math::{Mat3, Vec3, abs, sqrt};

/// Capacity of the region table of one search.
pub const MAX_REGIONS: usize = 64;
/// Capacity of the above-threshold runs on one scanned row.
pub const MAX_RUNS: usize = 64;
/// Largest side of the fit window, px (the window is `2h + 1` with `h = ⌈window_sigmas · σ⌉`).
pub const MAX_FIT_SIDE: usize = 96;
/// Largest side of the full-resolution search window around the coarse region, px.
pub const MAX_SEARCH_SIDE: usize = 256;
/// Target number of background samples.
const BACKGROUND_SAMPLES: usize = 16_384;
/// Chunk of a row whose maximum decides whether to look at its pixels.
const CHUNK: usize = 64;
/// Gap (off pixels) bridged within a row and between rows.
const GAP: usize = 1;
/// Side of the window the Cramér–Rao bound is summed over, at most.
const CRB_MAX_SIDE: usize = 401;
const FRAC_1_SQRT_2PI: f64 = 0.398_942_280_401_432_7;

/// Why no spot measurement came out.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum SpotError {
    /// A [`SpotConfig`] field is out of its documented range.
    InvalidConfig,
    /// A [`GaussianSpot`] or [`NoiseModel`] given to [`gaussian_spot_crb`] is not finite or
    /// not physical (width or variance not positive).
    InvalidModel,
    /// Nothing above the threshold (or only specks smaller than `min_pixels`).
    NoSpot,
    /// More than one region carries at least `ambiguity_ratio` of the brightest one's flux.
    SeveralSpots {
        /// Comparable regions, the brightest included.
        count: u32,
    },
    /// The spot, or the window its centre needs, reaches the edge of the view.
    TouchesBorder,
    /// Pixels of the spot are at or above the saturation level.
    Saturated {
        /// Saturated pixels counted in the spot's search box.
        pixels: u32,
    },
    /// The spot is larger than the fit or search window allows.
    TooLarge,
    /// More above-threshold regions (or runs on one row) than the fixed tables hold.
    TooManyRegions,
    /// The model fit did not converge or ended at a degenerate solution.
    FitFailed,
    /// The fit converged but does not explain the pixels (`reduced_chi2` above
    /// [`SpotConfig::max_reduced_chi2`]): two merged spots, a non-Gaussian spot, or a wrong gain.
    BadFit {
        /// `χ² / (n − 5)` of the fit.
        reduced_chi2: f64,
    },
}

impl fmt::Display for SpotError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SpotError::InvalidConfig => write!(f, "invalid spot-finder configuration"),
            SpotError::InvalidModel => write!(f, "invalid spot or noise model"),
            SpotError::NoSpot => write!(f, "no spot above the threshold"),
            SpotError::SeveralSpots { count } => write!(f, "{count} comparable spots: ambiguous"),
            SpotError::TouchesBorder => write!(f, "the spot touches the border of the image"),
            SpotError::Saturated { pixels } => write!(f, "the spot is saturated ({pixels} px)"),
            SpotError::TooLarge => write!(f, "the spot is larger than the fit window allows"),
            SpotError::TooManyRegions => write!(f, "too many bright regions in the image"),
            SpotError::FitFailed => write!(f, "the spot model fit failed"),
            SpotError::BadFit { reduced_chi2 } => {
                write!(f, "the spot model does not fit (reduced chi2 {reduced_chi2:.2})")
            }
        }
    }
}

impl core::error::Error for SpotError {}

// ---------------------------------------------------------------------------------------------
// Background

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
/// documentation). Bounded work: at most three passes over the sample.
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
    let noise = ((out[2] - out[0]) / 1.348_979_500_392_163_5).max(0.288_675_134_594_812_9);
    Background {
        level_dn: out[1],
        noise_dn: noise,
        samples,
    }
}

// ---------------------------------------------------------------------------------------------
// Regions

/// One connected above-threshold region, in the coordinates of the view searched.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Region {
    /// Leftmost column.
    pub x_min: u32,
    /// Rightmost column.
    pub x_max: u32,
    /// Top scanned row.
    pub y_min: u32,
    /// Bottom scanned row.
    pub y_max: u32,
    /// Above-threshold pixels (on the scanned rows).
    pub pixels: u32,
    /// `Σ (v − level)` over those pixels, DN.
    pub flux_dn: f64,
    /// Brightest pixel value, DN.
    pub peak: u32,
    /// Column of the brightest pixel.
    pub peak_x: u32,
    /// Row of the brightest pixel.
    pub peak_y: u32,
    /// Pixels at or above the saturation level.
    pub saturated: u32,
    sum_x: f64,
    sum_y: f64,
    parent: u16,
}

impl Region {
    /// Flux-weighted centroid `(x, y)` of the above-threshold pixels (biased towards the
    /// threshold; a start value, not a measurement).
    pub fn centroid(&self) -> (f64, f64) {
        if self.flux_dn > 0.0 {
            (self.sum_x / self.flux_dn, self.sum_y / self.flux_dn)
        } else {
            (
                0.5 * (self.x_min as f64 + self.x_max as f64),
                0.5 * (self.y_min as f64 + self.y_max as f64),
            )
        }
    }

    fn merge(&mut self, o: &Region) {
        self.x_min = self.x_min.min(o.x_min);
        self.x_max = self.x_max.max(o.x_max);
        self.y_min = self.y_min.min(o.y_min);
        self.y_max = self.y_max.max(o.y_max);
        self.pixels = self.pixels.saturating_add(o.pixels);
        self.flux_dn += o.flux_dn;
        self.sum_x += o.sum_x;
        self.sum_y += o.sum_y;
        self.saturated = self.saturated.saturating_add(o.saturated);
        if o.peak > self.peak {
            self.peak = o.peak;
            self.peak_x = o.peak_x;
            self.peak_y = o.peak_y;
        }
    }
}

/// The regions of one search (fixed capacity, no allocation).
#[derive(Clone, Debug)]
pub struct Regions {
    list: [Region; MAX_REGIONS],
    len: usize,
}

impl Regions {
    /// The regions found, in order of first appearance (top to bottom).
    pub fn as_slice(&self) -> &[Region] {
        &self.list[..self.len.min(MAX_REGIONS)]
    }

    /// Index of the region with the largest flux.
    fn brightest(&self, min_pixels: u32) -> Option<usize> {
        let mut best: Option<usize> = None;
        for (i, r) in self.as_slice().iter().enumerate() {
            if r.pixels < min_pixels {
                continue;
            }
            if best.is_none_or(|b| r.flux_dn > self.list[b].flux_dn) {
                best = Some(i);
            }
        }
        best
    }
}

/// Parameters of a region search.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct RegionSearch {
    /// A pixel is above threshold when its value is strictly greater, DN.
    pub threshold: u32,
    /// Background level subtracted for the flux, DN.
    pub level_dn: f64,
    /// Scan every `row_step`-th row (0 is taken as 1).
    pub row_step: usize,
    /// Count a pixel only if a horizontal neighbour is above the threshold too (drops isolated
    /// hot pixels).
    pub pair_filter: bool,
    /// Pixels at or above this value count as saturated, DN.
    pub saturation: u32,
}

#[derive(Clone, Copy, Default)]
struct Run {
    x0: usize,
    x1: usize,
    label: u16,
}

struct Labeller {
    slots: [Region; MAX_REGIONS],
    n: usize,
}

impl Labeller {
    fn find(&mut self, mut i: u16) -> u16 {
        // Bounded: each step moves towards a root; depth < MAX_REGIONS.
        for _ in 0..MAX_REGIONS {
            let p = self.slots[i as usize].parent;
            if p == i {
                break;
            }
            let gp = self.slots[p as usize].parent;
            self.slots[i as usize].parent = gp;
            i = p;
        }
        i
    }

    fn union(&mut self, a: u16, b: u16) -> u16 {
        let (ra, rb) = (self.find(a), self.find(b));
        if ra == rb {
            return ra;
        }
        let (keep, gone) = if ra < rb { (ra, rb) } else { (rb, ra) };
        let g = self.slots[gone as usize];
        self.slots[keep as usize].merge(&g);
        self.slots[gone as usize].parent = keep;
        keep
    }

    fn fresh(&mut self) -> Option<u16> {
        if self.n >= MAX_REGIONS {
            return None;
        }
        let i = self.n as u16;
        self.slots[self.n] = Region {
            x_min: u32::MAX,
            y_min: u32::MAX,
            parent: i,
            ..Region::default()
        };
        self.n += 1;
        Some(i)
    }
}

/// Connected regions of pixels above `search.threshold` (see the module documentation).
/// Coordinates are those of `img`. Fails with [`SpotError::TooManyRegions`] when a table
/// overflows.
pub fn find_regions<P: Pixel>(img: &ImageView<'_, P>, search: &RegionSearch) -> Result<Regions, SpotError> {
    let thr = search.threshold;
    let step = search.row_step.max(1);
    let mut lab = Labeller {
        slots: [Region::default(); MAX_REGIONS],
        n: 0,
    };
    let mut prev = [Run::default(); MAX_RUNS];
    let mut prev_n = 0usize;
    let mut cur = [Run::default(); MAX_RUNS];
    let mut y = 0usize;
    while y < img.height() {
        let row = img.row(y);
        let mut cur_n = 0usize;
        let mut open: Option<(usize, usize)> = None;
        // Fast path for the (many) empty rows: one vectorised maximum over the row.
        let row_max = row.iter().fold(P::default(), |a, &b| a.max(b));
        let chunks = if row_max.to_u32() > thr {
            row.chunks(CHUNK)
        } else {
            [].chunks(CHUNK)
        };
        for (ci, chunk) in chunks.enumerate() {
            let m = chunk.iter().fold(P::default(), |a, &b| a.max(b));
            if m.to_u32() <= thr {
                continue;
            }
            let base = ci * CHUNK;
            for (k, &v) in chunk.iter().enumerate() {
                if v.to_u32() <= thr {
                    continue;
                }
                let x = base + k;
                if search.pair_filter {
                    let left = x > 0 && row.get(x - 1).is_some_and(|p| p.to_u32() > thr);
                    let right = row.get(x + 1).is_some_and(|p| p.to_u32() > thr);
                    if !(left || right) {
                        continue;
                    }
                }
                open = match open {
                    Some((a, b)) if x <= b + 1 + GAP => Some((a, x)),
                    Some((a, b)) => {
                        if cur_n >= MAX_RUNS {
                            return Err(SpotError::TooManyRegions);
                        }
                        cur[cur_n] = Run { x0: a, x1: b, label: 0 };
                        cur_n += 1;
                        Some((x, x))
                    }
                    None => Some((x, x)),
                };
            }
        }
        if let Some((a, b)) = open {
            if cur_n >= MAX_RUNS {
                return Err(SpotError::TooManyRegions);
            }
            cur[cur_n] = Run { x0: a, x1: b, label: 0 };
            cur_n += 1;
        }
        // Connect to the previous scanned row.
        for run in cur.iter_mut().take(cur_n) {
            let mut label: Option<u16> = None;
            for p in prev.iter().take(prev_n) {
                if p.x0 <= run.x1 + 1 + GAP && run.x0 <= p.x1 + 1 + GAP {
                    label = Some(match label {
                        None => lab.find(p.label),
                        Some(l) => lab.union(l, p.label),
                    });
                }
            }
            let l = match label {
                Some(l) => l,
                None => lab.fresh().ok_or(SpotError::TooManyRegions)?,
            };
            let root = lab.find(l) as usize;
            run.label = root as u16;
            let r = &mut lab.slots[root];
            for x in run.x0..=run.x1 {
                let v = match row.get(x) {
                    Some(v) => v.to_u32(),
                    None => break,
                };
                if v <= thr {
                    continue;
                }
                let w = v as f64 - search.level_dn;
                r.x_min = r.x_min.min(x as u32);
                r.x_max = r.x_max.max(x as u32);
                r.y_min = r.y_min.min(y as u32);
                r.y_max = r.y_max.max(y as u32);
                r.pixels = r.pixels.saturating_add(1);
                r.flux_dn += w;
                r.sum_x += w * x as f64;
                r.sum_y += w * y as f64;
                if v >= search.saturation {
                    r.saturated = r.saturated.saturating_add(1);
                }
                if v > r.peak || r.pixels == 1 {
                    r.peak = v;
                    r.peak_x = x as u32;
                    r.peak_y = y as u32;
                }
            }
        }
        prev[..cur_n].copy_from_slice(&cur[..cur_n]);
        prev_n = cur_n;
        y += step;
    }
    // Compact the roots to the front, in place (the table is the answer).
    let mut len = 0usize;
    for i in 0..lab.n.min(MAX_REGIONS) {
        if lab.slots[i].parent as usize == i && lab.slots[i].pixels > 0 {
            lab.slots[len] = lab.slots[i];
            len += 1;
        }
    }
    Ok(Regions { list: lab.slots, len })
}

// ---------------------------------------------------------------------------------------------
// Noise model, spot model, Cramér–Rao bound

/// The sensor's noise: read noise, shot noise through the gain, quantisation.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct NoiseModel {
    /// Read noise (everything independent of the signal), DN.
    pub read_noise_dn: f64,
    /// Conversion gain, DN per photo-electron (0: no shot noise).
    pub gain_dn_per_e: f64,
    /// Black level (the value of zero electrons), DN.
    pub black_level_dn: f64,
    /// Quantisation step, DN (1 for integer pixels, 0 to leave quantisation out).
    pub quantisation_dn: f64,
}

impl NoiseModel {
    /// Variance of a pixel whose mean is `mean_dn`:
    /// `read² + gain · max(mean − black, 0) + q² / 12`, DN².
    pub fn variance_dn2(&self, mean_dn: f64) -> f64 {
        let shot = mean_dn - self.black_level_dn;
        self.read_noise_dn * self.read_noise_dn
            + self.gain_dn_per_e * if shot > 0.0 { shot } else { 0.0 }
            + self.quantisation_dn * self.quantisation_dn / 12.0
    }

    fn valid(&self) -> bool {
        let f = [
            self.read_noise_dn,
            self.gain_dn_per_e,
            self.black_level_dn,
            self.quantisation_dn,
        ];
        f.iter().all(|x| x.is_finite()) && self.gain_dn_per_e >= 0.0 && self.variance_dn2(self.black_level_dn) > 0.0
    }
}

/// A circular Gaussian spot integrated over square pixels, on a constant background.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct GaussianSpot {
    /// Centre, px (pixel-centre convention of [`crate::conventions`]).
    pub x_px: f64,
    /// Centre, px.
    pub y_px: f64,
    /// Integrated signal above the background, DN.
    pub flux_dn: f64,
    /// Standard deviation of the Gaussian, px.
    pub sigma_px: f64,
    /// Background, DN.
    pub background_dn: f64,
}

impl GaussianSpot {
    fn valid(&self) -> bool {
        [self.x_px, self.y_px, self.flux_dn, self.sigma_px, self.background_dn]
            .iter()
            .all(|x| x.is_finite())
            && self.sigma_px > 0.0
            && abs(self.x_px) < 1e9
            && abs(self.y_px) < 1e9
    }

    /// Expected value of the pixel centred at `(x, y)`, DN.
    pub fn pixel_mean(&self, x: f64, y: f64) -> f64 {
        self.background_dn
            + self.flux_dn * pixel_fraction(x, self.x_px, self.sigma_px) * pixel_fraction(y, self.y_px, self.sigma_px)
    }
}

/// `Φ((u + ½ − c)/σ) − Φ((u − ½ − c)/σ)`, accurate in both tails.
fn pixel_fraction(u: f64, c: f64, s: f64) -> f64 {
    let a = (u + 0.5 - c) / s;
    let b = (u - 0.5 - c) / s;
    cdf_diff(tail(a), a, tail(b), b)
}

/// `0.5 · erfc(|z| / √2)`: the normal tail beyond `|z|`.
#[inline]
fn tail(z: f64) -> f64 {
    0.5 * libm::erfc(abs(z) * core::f64::consts::FRAC_1_SQRT_2)
}

/// `Φ(a) − Φ(b)` (`a > b`) from the tails `ta = tail(a)`, `tb = tail(b)` without cancellation.
#[inline]
fn cdf_diff(ta: f64, a: f64, tb: f64, b: f64) -> f64 {
    if b >= 0.0 {
        tb - ta
    } else if a <= 0.0 {
        ta - tb
    } else {
        1.0 - ta - tb
    }
}

/// The pixel-integrated Gaussian along one axis over `n` consecutive pixels, with derivatives
/// with respect to the centre and the width.
#[derive(Clone, Copy)]
struct Profile<const N: usize> {
    g: [f64; N],
    dc: [f64; N],
    ds: [f64; N],
}

impl<const N: usize> Profile<N> {
    /// Pixels centred at `start, start + 1, …`, Gaussian centre `c`, width `s`.
    fn new(start: f64, n: usize, c: f64, s: f64) -> Self {
        let n = n.min(N);
        let mut p = Profile {
            g: [0.0; N],
            dc: [0.0; N],
            ds: [0.0; N],
        };
        let inv = 1.0 / s;
        // Edge k at start - 0.5 + k; pixel i spans edges i and i + 1.
        let mut zb = (start - 0.5 - c) * inv;
        let mut tb = tail(zb);
        let mut pb = FRAC_1_SQRT_2PI * libm::exp(-0.5 * zb * zb);
        for i in 0..n {
            let za = (start + i as f64 + 0.5 - c) * inv;
            let ta = tail(za);
            let pa = FRAC_1_SQRT_2PI * libm::exp(-0.5 * za * za);
            p.g[i] = cdf_diff(ta, za, tb, zb);
            p.dc[i] = -(pa - pb) * inv;
            p.ds[i] = -(za * pa - zb * pb) * inv;
            zb = za;
            tb = ta;
            pb = pa;
        }
        p
    }
}

/// The Cramér–Rao bound of a Gaussian spot's parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SpotBound {
    /// Bound on the standard deviation of the centre's `x`, px.
    pub sigma_x_px: f64,
    /// Bound on the standard deviation of the centre's `y`, px.
    pub sigma_y_px: f64,
    /// The inverse Fisher information, order `x, y, flux, sigma, background`.
    pub covariance: SMatrix<f64, 5, 5>,
}

/// The Cramér–Rao bound of the centre (and the other four parameters) of `spot` measured under
/// `noise`, all five parameters unknown; see the module documentation for the model. Widths
/// from 0.05 to 24 px.
pub fn gaussian_spot_crb(spot: &GaussianSpot, noise: &NoiseModel) -> Result<SpotBound, SpotError> {
    if !(spot.valid() && noise.valid() && spot.sigma_px <= 24.0 && spot.sigma_px > 0.05) {
        return Err(SpotError::InvalidModel);
    }
    let h = ((libm::ceil(8.0 * spot.sigma_px + 4.0)) as usize).min(CRB_MAX_SIDE / 2);
    let n = 2 * h + 1;
    let x0 = libm::round(spot.x_px) - h as f64;
    let y0 = libm::round(spot.y_px) - h as f64;
    let (f, s, b) = (spot.flux_dn, spot.sigma_px, spot.background_dn);
    let px = Profile::<CRB_MAX_SIDE>::new(x0, n, spot.x_px, s);
    let py = Profile::<CRB_MAX_SIDE>::new(y0, n, spot.y_px, s);
    let mut fisher = SMatrix::<f64, 5, 5>::zeros();
    for j in 0..n {
        for i in 0..n {
            let gg = px.g[i] * py.g[j];
            let mean = f * gg + b;
            let var = noise.variance_dn2(mean);
            let jac = SVector::<f64, 5>::new(
                f * px.dc[i] * py.g[j],
                f * px.g[i] * py.dc[j],
                gg,
                f * (px.ds[i] * py.g[j] + px.g[i] * py.ds[j]),
                1.0,
            );
            fisher += jac * jac.transpose() / var;
        }
    }
    let cov = fisher.cholesky().ok_or(SpotError::InvalidModel)?.inverse();
    if !cov.iter().all(|x| x.is_finite()) || cov[(0, 0)] <= 0.0 || cov[(1, 1)] <= 0.0 {
        return Err(SpotError::InvalidModel);
    }
    Ok(SpotBound {
        sigma_x_px: sqrt(cov[(0, 0)]),
        sigma_y_px: sqrt(cov[(1, 1)]),
        covariance: cov,
    })
}

// ---------------------------------------------------------------------------------------------
// The spot finder

/// Settings of [`find_spot`]. The defaults suit a dark autocollimation frame with one spot.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct SpotConfig {
    /// Detection threshold above the background in units of the measured noise (> 0). At 8, a
    /// five-megapixel frame of Gaussian noise has no false detection.
    pub threshold_sigmas: f64,
    /// The threshold is at least this far above the background, DN (≥ 0): keeps a clean
    /// synthetic or very quiet frame from detecting the quantisation noise.
    pub min_contrast_dn: f64,
    /// The coarse search reads every `row_step`-th row (1 ..= 8). 2 halves the memory traffic
    /// and still sees every spot wider than σ ≈ 0.7 px.
    pub row_step: usize,
    /// A second region with at least this fraction of the spot's flux makes the frame
    /// ambiguous, `(0, 1]`.
    pub ambiguity_ratio: f64,
    /// A spot has at least this many above-threshold pixels (1 ..= 10 000); smaller regions
    /// are hot pixels or specks and are ignored.
    pub min_pixels: u32,
    /// Half-width of the fit window in units of the spot width (3 ..= 8).
    pub window_sigmas: f64,
    /// Saturation level, DN; `None`: the view's `2^bits − 1`.
    pub saturation_dn: Option<u32>,
    /// Conversion gain, DN per electron, for the shot-noise weights (≥ 0); `None`: estimated
    /// from the fit residuals.
    pub gain_dn_per_e: Option<f64>,
    /// Refuse a fit whose `χ²/(n − 5)` is larger ([`SpotError::BadFit`]); infinity to accept
    /// any (the default, since a real spot is only approximately Gaussian).
    pub max_reduced_chi2: f64,
    /// The spot model of the final fit: [`SpotModel::Gaussian`] (the default) or
    /// [`SpotModel::Airy`] for a diffraction-limited spot.
    pub model: SpotModel,
}

/// The model whose pixel integrals [`find_spot`] fits to the spot.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum SpotModel {
    /// Circular Gaussian (centre, flux, σ, background), exact `erf` pixel integrals, separable:
    /// fast, and efficient for a Gaussian-like spot. On an Airy spot (r₀ = 1.8 px) it is still
    /// within 1.12× of the Airy bound, but shifts the centre by up to ~0.005 px at sub-pixel
    /// phases between 0 and ½ (the model's misfit is not symmetric about the pixel grid there).
    #[default]
    Gaussian,
    /// Airy pattern `(k²/4π)(2 J1(k r)/(k r))²`, `k = 3.8317 / r₀` (centre, flux, first-zero
    /// radius `r₀`, background), integrated over each pixel by 4 × 4 Gauss–Legendre points
    /// (accurate to ~1e-5 of the peak for r₀ ≥ 1.5 px), fitted after the Gaussian fit and
    /// started from it over a window of at least `± 3 r₀`. About 20× the Gaussian fit's cost.
    Airy,
}

impl Default for SpotConfig {
    fn default() -> Self {
        SpotConfig {
            threshold_sigmas: 8.0,
            min_contrast_dn: 3.0,
            row_step: 2,
            ambiguity_ratio: 0.25,
            min_pixels: 3,
            window_sigmas: 4.0,
            saturation_dn: None,
            gain_dn_per_e: None,
            max_reduced_chi2: f64::INFINITY,
            model: SpotModel::Gaussian,
        }
    }
}

impl SpotConfig {
    /// Check every field against its documented range.
    pub fn validate(&self) -> Result<(), SpotError> {
        let ok = self.threshold_sigmas.is_finite()
            && self.threshold_sigmas > 0.0
            && self.min_contrast_dn.is_finite()
            && self.min_contrast_dn >= 0.0
            && (1..=8).contains(&self.row_step)
            && self.ambiguity_ratio > 0.0
            && self.ambiguity_ratio <= 1.0
            && (1..=10_000).contains(&self.min_pixels)
            && (3.0..=8.0).contains(&self.window_sigmas)
            && self.saturation_dn.is_none_or(|s| s >= 1)
            && self.gain_dn_per_e.is_none_or(|g| g.is_finite() && g >= 0.0)
            && !self.max_reduced_chi2.is_nan()
            && self.max_reduced_chi2 > 0.0;
        if ok { Ok(()) } else { Err(SpotError::InvalidConfig) }
    }
}

/// A measured spot. Coordinates are full-frame pixels (a region of interest's origin is added).
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Spot {
    /// Centre `x`, px.
    pub x_px: f64,
    /// Centre `y`, px.
    pub y_px: f64,
    /// Variance of `x`, px² (from the measured noise; the Cramér–Rao bound at the estimate).
    pub var_x_px2: f64,
    /// Covariance of `x` and `y`, px².
    pub cov_xy_px2: f64,
    /// Variance of `y`, px².
    pub var_y_px2: f64,
    /// Width, px: the fitted Gaussian's standard deviation, or for [`SpotModel::Airy`] the
    /// fitted first-zero radius `r₀`.
    pub width_px: f64,
    /// Integrated signal above the local background, DN.
    pub flux_dn: f64,
    /// Peak of the fitted PSF above the local background, DN: `flux / (2π σ²)` (Gaussian) or
    /// `flux · k² / 4π` (Airy).
    pub peak_dn: f64,
    /// Local background from the fit, DN.
    pub background_dn: f64,
    /// Frame background (median of the sample), DN.
    pub frame_background_dn: f64,
    /// Measured background noise, DN.
    pub noise_dn: f64,
    /// Detection threshold used, DN.
    pub threshold_dn: f64,
    /// Peak signal-to-noise ratio `peak / noise`.
    pub snr: f64,
    /// Gain used for the weights, DN per electron.
    pub gain_dn_per_e: f64,
    /// Standard uncertainty of an estimated gain, DN per electron (0 when configured). The
    /// centre's reported variance scales about linearly with the gain in the shot-noise limit,
    /// so its relative uncertainty is up to this relative uncertainty.
    pub gain_sigma_dn_per_e: f64,
    /// Whether that gain was estimated from the spot (point-symmetric pixel pairs, not
    /// configured).
    pub gain_estimated: bool,
    /// `χ² / (n − 5)` of the weighted fit (≈ 1 when the noise model and the Gaussian hold).
    pub reduced_chi2: f64,
    /// Pixels in the fit window.
    pub pixels_fitted: u32,
    /// Levenberg–Marquardt iterations, all solves.
    pub iterations: u32,
    /// The model that gave the centre.
    pub model: SpotModel,
}

impl Spot {
    /// Centre `(x, y)`, px.
    pub fn centre(&self) -> Vector2<f64> {
        Vector2::new(self.x_px, self.y_px)
    }

    /// Covariance of the centre, px².
    pub fn covariance(&self) -> Matrix2<f64> {
        Matrix2::new(self.var_x_px2, self.cov_xy_px2, self.cov_xy_px2, self.var_y_px2)
    }

    /// Standard uncertainties `(u_x, u_y)` of the centre, px.
    pub fn uncertainty_px(&self) -> (f64, f64) {
        (sqrt(self.var_x_px2), sqrt(self.var_y_px2))
    }

    /// The mirror normal and tilts this spot implies through the channel's geometry, with their
    /// uncertainties propagated from the centre's covariance (first order, through
    /// [`Autocollimator::normal_from_spot`]'s Jacobian).
    pub fn mirror(&self, ac: &Autocollimator) -> Result<MirrorReading, AutocollimationError> {
        let (n_cam, j) = ac.normal_from_spot(&self.centre())?;
        // j is ∂n/∂(x, y) transposed (2 × 3).
        let jn: Matrix3x2<f64> = j.transpose();
        let cov_n: Mat3 = jn * self.covariance() * jn.transpose();
        let bt = ac.boresight.transpose();
        let n = bt * n_cam;
        let jn_ch = bt * jn;
        // θ = atan2(-n_x, -n_z), ψ = atan2(-n_y, -n_z): dθ = (n_z dn_x − n_x dn_z) / (n_x² + n_z²).
        let dt = Vec3::new(n.z, 0.0, -n.x) / (n.x * n.x + n.z * n.z);
        let dp = Vec3::new(0.0, n.z, -n.y) / (n.y * n.y + n.z * n.z);
        let mut jt = nalgebra::Matrix2x3::zeros();
        jt.set_row(0, &dt.transpose());
        jt.set_row(1, &dp.transpose());
        let j_tilt = jt * jn_ch;
        let cov_t = j_tilt * self.covariance() * j_tilt.transpose();
        let (theta, psi) = crate::autocollimation::tilts_from_normal(&n);
        let s = |v: f64| if v >= 0.0 { sqrt(v) } else { f64::NAN };
        Ok(MirrorReading {
            normal_camera: n_cam,
            normal_covariance: (cov_n + cov_n.transpose()) * 0.5,
            theta_rad: theta,
            psi_rad: psi,
            sigma_theta_rad: s(cov_t[(0, 0)]),
            sigma_psi_rad: s(cov_t[(1, 1)]),
            tilt_covariance: (cov_t + cov_t.transpose()) * 0.5,
        })
    }
}

/// The mirror as the spot sees it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MirrorReading {
    /// Unit mirror normal in the camera frame (boresight applied).
    pub normal_camera: Vec3,
    /// Its covariance (rank 2: the normal stays unit), 1.
    pub normal_covariance: Mat3,
    /// Exact tilt about the channel's `+y`, rad ([`crate::conventions`]).
    pub theta_rad: f64,
    /// Exact tilt about the channel's `-x`, rad.
    pub psi_rad: f64,
    /// Standard uncertainty of `theta`, rad.
    pub sigma_theta_rad: f64,
    /// Standard uncertainty of `psi`, rad.
    pub sigma_psi_rad: f64,
    /// Covariance of `(theta, psi)`, rad².
    pub tilt_covariance: Matrix2<f64>,
}

/// The weighted least-squares problem of the Gaussian fit over a window of the view.
struct SpotFit<'i, 'a, P: Pixel> {
    img: &'i ImageView<'a, P>,
    x0: usize,
    y0: usize,
    n: usize,
    noise_var: f64,
    gain: f64,
    /// Spot signal of the weight model along x and y (fixed within one solve).
    wx: [f64; MAX_FIT_SIDE],
    wy: [f64; MAX_FIT_SIDE],
    wflux: f64,
}

type State = SVector<f64, 5>;

impl<'i, 'a, P: Pixel> SpotFit<'i, 'a, P> {
    fn new(img: &'i ImageView<'a, P>, x0: usize, y0: usize, n: usize, noise_var: f64) -> Self {
        SpotFit {
            img,
            x0,
            y0,
            n: n.min(MAX_FIT_SIDE),
            noise_var,
            gain: 0.0,
            wx: [0.0; MAX_FIT_SIDE],
            wy: [0.0; MAX_FIT_SIDE],
            wflux: 0.0,
        }
    }

    /// Take the weights from the spot `s` with `gain`.
    fn set_weights(&mut self, s: &State, gain: f64) {
        self.gain = gain;
        let px = Profile::<MAX_FIT_SIDE>::new(self.x0 as f64, self.n, s[0], s[3]);
        let py = Profile::<MAX_FIT_SIDE>::new(self.y0 as f64, self.n, s[1], s[3]);
        self.wx = px.g;
        self.wy = py.g;
        self.wflux = s[2];
    }

    fn valid(&self, s: &State) -> bool {
        state_in_window(s, self.x0, self.y0, self.n, 0.1)
    }
}

impl<P: Pixel> Problem<5> for SpotFit<'_, '_, P> {
    type State = State;

    fn evaluate(&self, s: &State, acc: &mut Accumulator<5>) -> Result<(), InvalidState> {
        if !self.valid(s) {
            return Err(InvalidState);
        }
        let (f, b) = (s[2], s[4]);
        let px = Profile::<MAX_FIT_SIDE>::new(self.x0 as f64, self.n, s[0], s[3]);
        let py = Profile::<MAX_FIT_SIDE>::new(self.y0 as f64, self.n, s[1], s[3]);
        let want_j = acc.want_jacobian();
        for j in 0..self.n {
            let row = self.img.row(self.y0 + j);
            let row = row.get(self.x0..self.x0 + self.n).ok_or(InvalidState)?;
            let (gy, dcy, dsy, wyj) = (py.g[j], py.dc[j], py.ds[j], self.wy[j]);
            for (i, v) in row.iter().enumerate() {
                let gx = px.g[i];
                let var = self.noise_var + self.gain * (self.wflux * self.wx[i] * wyj).max(0.0);
                let w = 1.0 / sqrt(var);
                let r = SVector::<f64, 1>::new((f * gx * gy + b - v.to_f64()) * w);
                if want_j {
                    let jac = SMatrix::<f64, 1, 5>::new(
                        f * px.dc[i] * gy * w,
                        f * gx * dcy * w,
                        gx * gy * w,
                        f * (px.ds[i] * gy + gx * dsy) * w,
                        w,
                    );
                    acc.push(&r, &jac);
                } else {
                    acc.push_residual(&r);
                }
            }
        }
        Ok(())
    }

    fn retract(&self, s: &State, delta: &SVector<f64, 5>) -> State {
        s + delta
    }
}

// ---------------------------------------------------------------------------------------------
// The Airy model

/// First zero of `J1`: the Airy pattern's first dark ring is at `k r = 3.8317`.
pub const AIRY_J1_ZERO: f64 = 3.831_705_970_207_512;

/// 4-point Gauss–Legendre nodes and weights on `[-1, 1]`.
const GL4_X: [f64; 4] = [
    -0.861_136_311_594_052_6,
    -0.339_981_043_584_856_3,
    0.339_981_043_584_856_3,
    0.861_136_311_594_052_6,
];
const GL4_W: [f64; 4] = [
    0.347_854_845_137_453_9,
    0.652_145_154_862_546_1,
    0.652_145_154_862_546_1,
    0.347_854_845_137_453_9,
];

/// `f(u) = 2 J1(u)/u` and `g(u) = f'(u)/u = −2 J2(u)/u²`, accurate near 0.
#[inline]
fn airy_f_g(u: f64) -> (f64, f64) {
    if u < 0.05 {
        let u2 = u * u;
        let f = 1.0 - u2 / 8.0 * (1.0 - u2 / 24.0 * (1.0 - u2 / 48.0));
        // J2(u) = (u²/8)(1 − u²/12 + u⁴/384 − u⁶/23040 …)
        let g = -0.25 * (1.0 - u2 / 12.0 * (1.0 - u2 / 32.0 * (1.0 - u2 / 60.0)));
        (f, g)
    } else {
        let j1 = libm::j1(u);
        let j0 = libm::j0(u);
        let f = 2.0 * j1 / u;
        let j2 = f - j0;
        (f, -2.0 * j2 / (u * u))
    }
}

/// A circular Airy spot integrated over square pixels, on a constant background.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct AirySpot {
    /// Centre, px.
    pub x_px: f64,
    /// Centre, px.
    pub y_px: f64,
    /// Integrated signal above the background, DN.
    pub flux_dn: f64,
    /// Radius of the first dark ring, px (`1.2197 λ N / pitch`).
    pub first_zero_radius_px: f64,
    /// Background, DN.
    pub background_dn: f64,
}

impl AirySpot {
    /// Expected value of the pixel centred at `(x, y)`, DN (the model [`SpotModel::Airy`]
    /// fits).
    pub fn pixel_mean(&self, x: f64, y: f64) -> f64 {
        let k = AIRY_J1_ZERO / self.first_zero_radius_px;
        self.background_dn + self.flux_dn * airy_pixel(x - self.x_px, y - self.y_px, k).0
    }
}

/// The normalised Airy PSF integrated over the pixel whose centre is `(dx, dy)` from the spot
/// centre, and its derivatives `(∂/∂x₀, ∂/∂y₀, ∂/∂k)` (x₀, y₀ the spot centre).
#[inline]
fn airy_pixel(dx: f64, dy: f64, k: f64) -> (f64, f64, f64, f64) {
    let c = k * k / (4.0 * core::f64::consts::PI);
    let c4 = k * k * k * k / (2.0 * core::f64::consts::PI);
    let (mut p, mut px, mut py, mut pk) = (0.0, 0.0, 0.0, 0.0);
    for (yb, wy) in GL4_X.iter().zip(&GL4_W) {
        let y = dy + 0.5 * yb;
        for (xa, wx) in GL4_X.iter().zip(&GL4_W) {
            let x = dx + 0.5 * xa;
            let r2 = x * x + y * y;
            let u = k * sqrt(r2);
            let (f, g) = airy_f_g(u);
            let w = 0.25 * wx * wy;
            p += w * c * f * f;
            // ∂A/∂x₀ = −∂A/∂x = −(k⁴/2π) f g x;  ∂A/∂k = (k/2π) f² + (k³ r²/2π) f g.
            let fg = f * g;
            px -= w * c4 * fg * x;
            py -= w * c4 * fg * y;
            pk += w * (k / (2.0 * core::f64::consts::PI) * f * f + k * k * k * r2 / (2.0 * core::f64::consts::PI) * fg);
        }
    }
    (p, px, py, pk)
}

/// The weighted ML fit of the pixel-integrated Airy model (state: x, y, flux, r₀, background),
/// with the shot-noise weights taken from a fixed Airy state.
struct AiryFit<'i, 'a, P: Pixel> {
    img: &'i ImageView<'a, P>,
    x0: usize,
    y0: usize,
    n: usize,
    noise_var: f64,
    gain: f64,
    weight_state: State,
}

/// Whether a fit state `(x, y, flux, width, background)` is a spot in the `n × n` window at
/// `(x0, y0)`: finite, positive flux, width between `min_width_px` and the window, and the centre
/// on the window's pixels (which lie inside the view). A fit that wanders past the window's outer
/// pixel edge is not a spot in this window (fuzz finding: a centre 0.5 px beyond the frame's last
/// pixel).
fn state_in_window(s: &State, x0: usize, y0: usize, n: usize, min_width_px: f64) -> bool {
    let lo_x = x0 as f64 - 0.5;
    let lo_y = y0 as f64 - 0.5;
    let hi = n as f64;
    s.iter().all(|v| v.is_finite())
        && s[0] > lo_x
        && s[0] < lo_x + hi
        && s[1] > lo_y
        && s[1] < lo_y + hi
        && s[2] > 0.0
        && s[3] > min_width_px
        && s[3] < hi
}

impl<P: Pixel> AiryFit<'_, '_, P> {
    fn valid(&self, s: &State) -> bool {
        state_in_window(s, self.x0, self.y0, self.n, 0.3)
    }

    /// Shot-noise signal of the weights at pixel `(i, j)` of the window (a 2 × 2-point rule is
    /// ample for a weight).
    fn weight_signal(&self, i: usize, j: usize) -> f64 {
        let w = &self.weight_state;
        let k = AIRY_J1_ZERO / w[3];
        let (dx, dy) = ((self.x0 + i) as f64 - w[0], (self.y0 + j) as f64 - w[1]);
        let c = k * k / (4.0 * core::f64::consts::PI);
        let h = 0.288_675_134_594_812_9; // 1/(2√3): the 2-point rule on [−½, ½]
        let mut p = 0.0;
        for (a, b) in [(-h, -h), (h, -h), (-h, h), (h, h)] {
            let (f, _) = airy_f_g(k * sqrt((dx + a) * (dx + a) + (dy + b) * (dy + b)));
            p += 0.25 * c * f * f;
        }
        (w[2] * p).max(0.0)
    }
}

impl<P: Pixel> Problem<5> for AiryFit<'_, '_, P> {
    type State = State;

    fn evaluate(&self, s: &State, acc: &mut Accumulator<5>) -> Result<(), InvalidState> {
        if !self.valid(s) {
            return Err(InvalidState);
        }
        let (f, b) = (s[2], s[4]);
        let k = AIRY_J1_ZERO / s[3];
        let dk_dr0 = -k / s[3];
        let want_j = acc.want_jacobian();
        for j in 0..self.n {
            let row = self.img.row(self.y0 + j);
            let row = row.get(self.x0..self.x0 + self.n).ok_or(InvalidState)?;
            let dy = (self.y0 + j) as f64 - s[1];
            for (i, v) in row.iter().enumerate() {
                let dx = (self.x0 + i) as f64 - s[0];
                let (p, px, py, pk) = airy_pixel(dx, dy, k);
                let var = self.noise_var + self.gain * self.weight_signal(i, j);
                let w = 1.0 / sqrt(var);
                let r = SVector::<f64, 1>::new((f * p + b - v.to_f64()) * w);
                if want_j {
                    let jac = SMatrix::<f64, 1, 5>::new(f * px * w, f * py * w, p * w, f * pk * dk_dr0 * w, w);
                    acc.push(&r, &jac);
                } else {
                    acc.push_residual(&r);
                }
            }
        }
        Ok(())
    }

    fn retract(&self, s: &State, delta: &SVector<f64, 5>) -> State {
        s + delta
    }
}

/// The Airy fit after the Gaussian one: window of at least `± 3 r₀` where the frame allows it
/// (else the Gaussian window), two weighted solves (weights from the start, then from the first
/// solution), and the normal equations at the result. Returns the state, its covariance, the
/// cost `χ²/2`, the window side and the iterations.
#[allow(clippy::type_complexity)]
fn airy_stage<P: Pixel>(
    img: &ImageView<'_, P>,
    gfit: &SpotFit<'_, '_, P>,
    g: &State,
    gain: f64,
    saturation: u32,
    opts: &LmOptions,
) -> Result<(State, SMatrix<f64, 5, 5>, f64, usize, u32), SpotError> {
    // The pixel-integrated Gaussian closest to an Airy pattern has σ ≈ 0.3437 r₀
    // (0.42 λN / 1.22 λN).
    let r0 = g[3] / 0.3437;
    let start = State::new(g[0], g[1], g[2], r0, g[4]);
    let max_h = (MAX_FIT_SIDE - 1) / 2;
    let h_want = libm::ceil(3.0 * r0).max(((gfit.n - 1) / 2) as f64);
    let (cx, cy) = (libm::round(g[0]), libm::round(g[1]));
    let mut win = (gfit.x0, gfit.y0, gfit.n);
    if h_want <= max_h as f64 {
        let h = h_want as usize;
        let inside = cx - h as f64 >= 0.0
            && cy - h as f64 >= 0.0
            && cx + (h as f64) < img.width() as f64
            && cy + (h as f64) < img.height() as f64;
        if inside {
            let cand = (cx as usize - h, cy as usize - h, 2 * h + 1);
            if count_saturated(img, Roi::new(cand.0, cand.1, cand.2, cand.2), saturation) == 0 {
                win = cand;
            }
        }
    }
    let mut fit = AiryFit {
        img,
        x0: win.0,
        y0: win.1,
        n: win.2,
        noise_var: gfit.noise_var,
        gain,
        weight_state: start,
    };
    let r1 = lm::solve(&fit, start, opts);
    if !(r1.termination.converged() || r1.termination == lm::Termination::IterationLimit) || !fit.valid(&r1.state) {
        return Err(SpotError::FitFailed);
    }
    fit.weight_state = r1.state;
    let r2 = lm::solve(&fit, r1.state, opts);
    if !r2.termination.converged() || !fit.valid(&r2.state) {
        return Err(SpotError::FitFailed);
    }
    let s = r2.state;
    fit.weight_state = s;
    let ne = lm::normal_equations(&fit, &s, Loss::Squared).map_err(|_| SpotError::FitFailed)?;
    let cov = ne.jtj().cholesky().ok_or(SpotError::FitFailed)?.inverse();
    Ok((s, cov, ne.cost(), fit.n, r1.iterations + r2.iterations))
}

fn touches_border<P: Pixel>(r: &Region, img: &ImageView<'_, P>, row_step: usize) -> bool {
    r.x_min == 0
        || r.y_min < row_step as u32
        || r.x_max as usize + 1 >= img.width()
        || r.y_max as usize + row_step >= img.height()
}

/// Find the autocollimation spot in `img` and measure it (see the module documentation for the
/// method and the failures). Never panics; the work is bounded by the frame size.
pub fn find_spot<P: Pixel>(img: &ImageView<'_, P>, cfg: &SpotConfig) -> Result<Spot, SpotError> {
    cfg.validate()?;
    let bg = estimate_background(img);
    let saturation = cfg.saturation_dn.unwrap_or(img.max_value());
    let contrast = (cfg.threshold_sigmas * bg.noise_dn).max(cfg.min_contrast_dn);
    let thr_f = libm::floor(bg.level_dn + contrast);
    if !(thr_f < img.max_value() as f64) {
        return Err(SpotError::NoSpot);
    }
    let threshold = if thr_f > 0.0 { thr_f as u32 } else { 0 };
    let mut search = RegionSearch {
        threshold,
        level_dn: bg.level_dn,
        row_step: cfg.row_step,
        pair_filter: true,
        saturation,
    };

    // Coarse pass over the whole view (in a function of its own, so that its region table is off
    // the stack before the next search).
    let search_box = coarse_stage(img, &search, cfg)?;
    let (bx0, by0) = (search_box.x, search_box.y);

    // Full resolution around it.
    search.row_step = 1;
    search.pair_filter = false;
    let main = fine_stage(img, search_box, &search, cfg)?;

    // Start values: centroid of the above-threshold pixels, width from their area and peak.
    let (cx, cy) = main.centroid();
    let (cx, cy) = (cx + bx0 as f64, cy + by0 as f64);
    let peak = main.peak as f64 - bg.level_dn;
    let cut = threshold as f64 + 0.5 - bg.level_dn;
    let sigma0 = if cut > 0.0 && peak > 1.5 * cut {
        sqrt(main.pixels as f64 / (2.0 * core::f64::consts::PI * libm::log(peak / cut)))
    } else {
        sqrt(main.pixels as f64 / core::f64::consts::PI) * 0.5
    };
    let max_h = (MAX_FIT_SIDE - 1) / 2;
    if !(sigma0 <= max_h as f64 / cfg.window_sigmas) {
        return Err(SpotError::TooLarge);
    }
    let sigma0 = sigma0.max(0.5);
    let h = (libm::ceil(cfg.window_sigmas * sigma0) as usize).clamp(3, max_h);
    let (ix, iy) = (libm::round(cx), libm::round(cy));
    if !(ix - h as f64 >= 0.0 && iy - h as f64 >= 0.0) {
        return Err(SpotError::TouchesBorder);
    }
    let (ix, iy) = (ix as usize, iy as usize);
    if ix + h >= img.width() || iy + h >= img.height() {
        return Err(SpotError::TouchesBorder);
    }
    let (x0, y0, n) = (ix - h, iy - h, 2 * h + 1);
    let window = Roi::new(x0, y0, n, n);
    let sat_in_window = count_saturated(img, window, saturation);
    if sat_in_window > 0 {
        return Err(SpotError::Saturated { pixels: sat_in_window });
    }
    let mut flux0 = 0.0;
    for j in 0..n {
        if let Some(row) = img.row(y0 + j).get(x0..x0 + n) {
            flux0 += row.iter().map(|v| v.to_f64() - bg.level_dn).sum::<f64>();
        }
    }
    let flux0 = flux0.max(main.flux_dn).max(1e-3);

    // Two weighted solves: weights from the start, then from the first solution.
    let noise_var = bg.noise_dn * bg.noise_dn;
    let mut fit = SpotFit::new(img, x0, y0, n, noise_var);
    let start = State::new(cx, cy, flux0, sigma0, bg.level_dn);
    let opts = LmOptions {
        max_iterations: 40,
        ..LmOptions::default()
    };
    fit.set_weights(&start, cfg.gain_dn_per_e.unwrap_or(0.0));
    // The first solve only has to come close enough for the weights of the second.
    let loose = LmOptions {
        max_iterations: 20,
        cost_rel_tol: 1e-6,
        step_tol: 1e-4,
        ..opts
    };
    let r1 = lm::solve(&fit, start, &loose);
    if !(r1.termination.converged() || r1.termination == lm::Termination::IterationLimit) || !fit.valid(&r1.state) {
        return Err(SpotError::FitFailed);
    }
    let gain = match cfg.gain_dn_per_e {
        Some(g) => g,
        // Two rounds suffice for the weights of the next solve.
        None => estimate_gain(&mut fit, &r1.state, 2).gain,
    };
    fit.set_weights(&r1.state, gain);
    let mut r2 = lm::solve(&fit, r1.state, &opts);
    if !r2.termination.converged() || !fit.valid(&r2.state) {
        return Err(SpotError::FitFailed);
    }
    // A spot wider than its start value suggested gets the window its width asks for, where the
    // frame allows (the fit in the smaller window is unbiased too, only less precise).
    let h2 = libm::ceil(cfg.window_sigmas * r2.state[3]);
    let (cx2, cy2) = (libm::round(r2.state[0]), libm::round(r2.state[1]));
    if h2 > (h + 1) as f64 && h2 <= max_h as f64 {
        let h2 = h2 as usize;
        let inside = cx2 - h2 as f64 >= 0.0
            && cy2 - h2 as f64 >= 0.0
            && cx2 + (h2 as f64) < img.width() as f64
            && cy2 + (h2 as f64) < img.height() as f64;
        let (x2, y2, n2) = (
            cx2 as usize - h2.min(cx2 as usize),
            cy2 as usize - h2.min(cy2 as usize),
            2 * h2 + 1,
        );
        if inside && count_saturated(img, Roi::new(x2, y2, n2, n2), saturation) == 0 {
            let mut wide = SpotFit::new(img, x2, y2, n2, noise_var);
            wide.set_weights(&r2.state, gain);
            let r3 = lm::solve(&wide, r2.state, &opts);
            if r3.termination.converged() && wide.valid(&r3.state) {
                fit = wide;
                r2 = lm::Report {
                    iterations: r2.iterations + r3.iterations,
                    ..r3
                };
            }
        }
    }
    let s = r2.state;
    // With the gain unknown, measure it again at the final solution and window (the first
    // estimate only had to be good enough for the weights of the last solve).
    let (gain, gain_sigma, gain_estimated) = match cfg.gain_dn_per_e {
        Some(g) => (g, 0.0, false),
        None => {
            let e = estimate_gain(&mut fit, &s, 4);
            (e.gain, e.sigma, true)
        }
    };
    let mut iterations = r1.iterations + r2.iterations;
    let (s, cov, cost, pixels, peak_dn) = match cfg.model {
        SpotModel::Gaussian => {
            fit.set_weights(&s, gain);
            let ne = lm::normal_equations(&fit, &s, Loss::Squared).map_err(|_| SpotError::FitFailed)?;
            let cov = ne.jtj().cholesky().ok_or(SpotError::FitFailed)?.inverse();
            let peak = s[2] / (2.0 * core::f64::consts::PI * s[3] * s[3]);
            (s, cov, ne.cost(), (fit.n * fit.n) as u32, peak)
        }
        SpotModel::Airy => {
            let (a, cov, cost, n, it) = airy_stage(img, &fit, &s, gain, saturation, &opts)?;
            iterations += it;
            let k = AIRY_J1_ZERO / a[3];
            (
                a,
                cov,
                cost,
                (n * n) as u32,
                a[2] * k * k / (4.0 * core::f64::consts::PI),
            )
        }
    };
    if !cov.iter().all(|v| v.is_finite()) || cov[(0, 0)] <= 0.0 || cov[(1, 1)] <= 0.0 {
        return Err(SpotError::FitFailed);
    }
    let reduced_chi2 = 2.0 * cost / (pixels as f64 - 5.0);
    if reduced_chi2 > cfg.max_reduced_chi2 {
        return Err(SpotError::BadFit { reduced_chi2 });
    }
    let (ox, oy) = img.origin();
    Ok(Spot {
        x_px: s[0] + ox as f64,
        y_px: s[1] + oy as f64,
        var_x_px2: cov[(0, 0)],
        cov_xy_px2: cov[(0, 1)],
        var_y_px2: cov[(1, 1)],
        width_px: s[3],
        flux_dn: s[2],
        peak_dn,
        background_dn: s[4],
        frame_background_dn: bg.level_dn,
        noise_dn: bg.noise_dn,
        threshold_dn: threshold as f64,
        snr: peak_dn / bg.noise_dn,
        gain_dn_per_e: gain,
        gain_sigma_dn_per_e: gain_sigma,
        gain_estimated,
        reduced_chi2,
        pixels_fitted: pixels,
        iterations,
        model: cfg.model,
    })
}

/// The coarse search over the whole view: the spot's search box, or why there is none.
#[inline(never)]
fn coarse_stage<P: Pixel>(img: &ImageView<'_, P>, search: &RegionSearch, cfg: &SpotConfig) -> Result<Roi, SpotError> {
    let coarse = find_regions(img, search)?;
    let best_i = coarse.brightest(1).ok_or(SpotError::NoSpot)?;
    let best = coarse.as_slice()[best_i];
    let pad = cfg.row_step + 4;
    let bx0 = (best.x_min as usize).saturating_sub(pad);
    let by0 = (best.y_min as usize).saturating_sub(pad);
    let bx1 = (best.x_max as usize + pad).min(img.width() - 1);
    let by1 = (best.y_max as usize + pad).min(img.height() - 1);
    let search_box = Roi::new(bx0, by0, bx1 - bx0 + 1, by1 - by0 + 1);
    if best.saturated > 0 {
        return Err(SpotError::Saturated {
            pixels: count_saturated(img, search_box, search.saturation),
        });
    }
    if touches_border(&best, img, cfg.row_step) {
        return Err(SpotError::TouchesBorder);
    }
    let outside = |r: &Region| {
        (r.x_max as usize) < bx0 || (r.x_min as usize) > bx1 || (r.y_max as usize) < by0 || (r.y_min as usize) > by1
    };
    let rivals = coarse
        .as_slice()
        .iter()
        .enumerate()
        .filter(|(i, r)| *i != best_i && outside(r) && r.flux_dn >= cfg.ambiguity_ratio * best.flux_dn)
        .count() as u32;
    if rivals > 0 {
        return Err(SpotError::SeveralSpots { count: rivals + 1 });
    }
    if search_box.width > MAX_SEARCH_SIDE || search_box.height > MAX_SEARCH_SIDE {
        return Err(SpotError::TooLarge);
    }

    Ok(search_box)
}

/// The full-resolution search in the box around the coarse region: the spot's region (in the
/// box's coordinates), or why there is none.
#[inline(never)]
fn fine_stage<P: Pixel>(
    img: &ImageView<'_, P>,
    search_box: Roi,
    search: &RegionSearch,
    cfg: &SpotConfig,
) -> Result<Region, SpotError> {
    let (bx0, by0) = (search_box.x, search_box.y);
    let view = img.roi(search_box).map_err(|_| SpotError::FitFailed)?;
    let fine = find_regions(&view, search)?;
    let main_i = fine.brightest(cfg.min_pixels).ok_or(SpotError::NoSpot)?;
    let main = fine.as_slice()[main_i];
    let rivals = fine
        .as_slice()
        .iter()
        .enumerate()
        .filter(|(i, r)| *i != main_i && r.pixels >= cfg.min_pixels && r.flux_dn >= cfg.ambiguity_ratio * main.flux_dn)
        .count() as u32;
    if rivals > 0 {
        return Err(SpotError::SeveralSpots { count: rivals + 1 });
    }
    let (mx0, my0) = (bx0 + main.x_min as usize, by0 + main.y_min as usize);
    let (mx1, my1) = (bx0 + main.x_max as usize, by0 + main.y_max as usize);
    if mx0 == 0 || my0 == 0 || mx1 + 1 >= img.width() || my1 + 1 >= img.height() {
        return Err(SpotError::TouchesBorder);
    }
    if main.saturated > 0 {
        return Err(SpotError::Saturated {
            pixels: count_saturated(img, search_box, search.saturation),
        });
    }

    Ok(main)
}

/// A shot-noise gain estimated from the spot itself, with its standard uncertainty.
#[derive(Clone, Copy, Debug, PartialEq)]
struct GainEstimate {
    gain: f64,
    sigma: f64,
}

/// Shot-noise gain from the photon-transfer relation inside the fit window, measured on
/// differences of **point-symmetric pixel pairs**.
///
/// Any centrosymmetric spot (Gaussian, Airy, a defocus disc, two merged spots of equal flux, an
/// elongated spot) has equal means at `p` and its mirror image `p' = 2m − p` through the centre.
/// With `m` the centre rounded to the nearest half pixel (so that `p'` is a pixel centre) and the
/// fitted model's own difference `μ_p − μ_p'` subtracted (it accounts for the sub-pixel offset of
/// `m` from the centre), the pair residual `d = r_p − r_p'` is zero-mean whatever the exact
/// profile is, and
///
/// ```text
/// E[d²] = 2 σ_bg² + g (s_p + s_p') − Δᵀ C Δ,        Δ = J_p − J_p'
/// ```
///
/// with `s` the spot signal, `J` the model Jacobian and `C` the fit's covariance: the last term
/// is the part of the noise the fit absorbed (leverage; here only the two centre parameters,
/// since the symmetric ones cancel in `Δ`). `g` is the generalised-least-squares solution of
/// that linear relation with weights `1 / (2 E[d²]²)` (iterated, since `C` and the weights
/// depend on `g`), with the intercept `2 σ_bg²` fitted too (the window's own background
/// variance: the frame-wide robust estimate is a few per cent high when the spot covers a
/// visible fraction of a small view, or at sub-DN noise where quantisation dominates, and with a
/// weak shot signal such an offset biases `g` by ten per cent). Its uncertainty is the
/// asymptotic `√(M⁻¹)₁₁` of those normal equations `M`: it leaves out that the weights come from
/// the same frame, and is measured 8–12 % below the observed scatter of `g` (whose relative
/// standard deviation is 30–80 % from one spot; `acv-sim/tests/spot_gain.rs`).
///
/// Why not the raw residuals (the earlier estimator): (a) a fit absorbs noise where its
/// leverage is, and for a spot that is exactly the few bright pixels that dominate a regression
/// on the signal, so `E[r²] = var · (1 − h)` with `h` up to ~0.5 there; uncorrected, that gave
/// 0.22 DN/e⁻ instead of 0.38 on the full fixture and a `sigma_px` about 22 % too small;
/// (b) raw residuals also contain any *model error*, which a gain fitted to them absorbs, so the
/// χ² test could not see two merged spots without a configured gain. Pair differences cancel
/// every symmetric model error, so the gain stays the sensor's and the χ² keeps its power.
fn estimate_gain<P: Pixel>(fit: &mut SpotFit<'_, '_, P>, s: &State, iterations: usize) -> GainEstimate {
    let n = fit.n;
    let px = Profile::<MAX_FIT_SIDE>::new(fit.x0 as f64, n, s[0], s[3]);
    let py = Profile::<MAX_FIT_SIDE>::new(fit.y0 as f64, n, s[1], s[3]);
    let (f, b) = (s[2], s[4]);
    // Twice the mirror centre, in window coordinates (an integer: the mirror is on the
    // half-pixel grid).
    let m2x = libm::round(2.0 * (s[0] - fit.x0 as f64)) as i64;
    let m2y = libm::round(2.0 * (s[1] - fit.y0 as f64)) as i64;
    let bg2 = 2.0 * fit.noise_var;
    let jac = |i: usize, j: usize| {
        SVector::<f64, 5>::new(
            f * px.dc[i] * py.g[j],
            f * px.g[i] * py.dc[j],
            px.g[i] * py.g[j],
            f * (px.ds[i] * py.g[j] + px.g[i] * py.ds[j]),
            1.0,
        )
    };
    let (img, wx0, wy0) = (fit.img, fit.x0, fit.y0);
    let value = |i: usize, j: usize| -> Option<f64> { img.row(wy0 + j).get(wx0 + i).map(|v| v.to_f64()) };
    // Visit every point-symmetric pair with `(x, y, w)` for the relation `y = a + g x`, with the
    // weights of the current `(a, g)` and the fit covariance `cov`.
    let pairs = |a_bg: f64, g: f64, cov: &SMatrix<f64, 5, 5>, visit: &mut dyn FnMut(f64, f64, f64)| {
        for j in 0..n {
            let jp = m2y - j as i64;
            if jp < 0 || jp >= n as i64 {
                continue;
            }
            let jp = jp as usize;
            for i in 0..n {
                let ip = m2x - i as i64;
                if ip < 0 || ip >= n as i64 {
                    continue;
                }
                let ip = ip as usize;
                // Each unordered pair once; the self-pair (the mirror pixel) carries nothing.
                if (jp, ip) <= (j, i) {
                    continue;
                }
                let (Some(va), Some(vb)) = (value(i, j), value(ip, jp)) else {
                    continue;
                };
                let (sa, sb) = (f * px.g[i] * py.g[j], f * px.g[ip] * py.g[jp]);
                let d = (va - sa - b) - (vb - sb - b);
                let delta = jac(i, j) - jac(ip, jp);
                let q = (delta.transpose() * cov * delta)[(0, 0)];
                let x = (sa + sb).max(0.0);
                let e = (a_bg + g * x - q).max(0.5 * a_bg);
                visit(x, d * d + q, 1.0 / (2.0 * e * e));
            }
        }
    };
    let mut est = GainEstimate { gain: 0.0, sigma: 0.0 };
    let mut a_bg = bg2;
    for _ in 0..iterations {
        fit.set_weights(s, est.gain);
        let Ok(ne) = lm::normal_equations(&*fit, s, Loss::Squared) else {
            break;
        };
        let Some(chol) = ne.jtj().cholesky() else {
            break;
        };
        let cov = chol.inverse();
        // Weighted least squares of `d² + q = a + g x`.
        let mut m = Matrix2::<f64>::zeros();
        let mut rhs = Vector2::<f64>::zeros();
        pairs(a_bg, est.gain, &cov, &mut |x, y, w| {
            m += Matrix2::new(w, w * x, w * x, w * x * x);
            rhs += Vector2::new(w * y, w * x * y);
        });
        let Some(minv) = m.try_inverse() else {
            break;
        };
        let sol = minv * rhs;
        if !sol.iter().all(|v| v.is_finite()) {
            break;
        }
        // A negative intercept or slope is noise around zero: keep the physical range.
        a_bg = sol[0].max(0.25 * bg2);
        est = GainEstimate {
            gain: sol[1].max(0.0),
            sigma: sqrt(minv[(1, 1)].max(0.0)),
        };
    }
    est
}

fn count_saturated<P: Pixel>(img: &ImageView<'_, P>, roi: Roi, saturation: u32) -> u32 {
    let mut count = 0u32;
    for y in roi.y..roi.y.saturating_add(roi.height).min(img.height()) {
        let row = img.row(y);
        let end = roi.x.saturating_add(roi.width).min(row.len());
        if let Some(seg) = row.get(roi.x.min(end)..end) {
            count = count.saturating_add(seg.iter().filter(|v| v.to_u32() >= saturation).count() as u32);
        }
    }
    count
}

#[cfg(test)]
mod airy_tests {
    use super::*;

    #[test]
    fn airy_pixel_derivatives_match_central_differences() {
        let k = AIRY_J1_ZERO / 1.7;
        for &(dx, dy) in &[(0.0, 0.0), (0.3, -0.2), (1.1, 0.4), (-2.3, 1.7), (0.01, 0.02)] {
            let (p, px, py, pk) = airy_pixel(dx, dy, k);
            assert!(p > 0.0);
            let h = 1e-5;
            // ∂/∂x₀ = −∂/∂dx.
            let nx = -(airy_pixel(dx + h, dy, k).0 - airy_pixel(dx - h, dy, k).0) / (2.0 * h);
            let ny = -(airy_pixel(dx, dy + h, k).0 - airy_pixel(dx, dy - h, k).0) / (2.0 * h);
            let nk = (airy_pixel(dx, dy, k + h).0 - airy_pixel(dx, dy, k - h).0) / (2.0 * h);
            for (a, n) in [(px, nx), (py, ny), (pk, nk)] {
                assert!(
                    (a - n).abs() < 1e-8 * (1.0 + n.abs()),
                    "({dx}, {dy}): {a} vs {n} ({p} {px} {py} {pk})"
                );
            }
        }
        // Near zero the series and the Bessel forms agree.
        for u in [0.49, 0.5, 0.51] {
            let (f, g) = airy_f_g(u);
            let j1 = libm::j1(u);
            let j2 = 2.0 * j1 / u - libm::j0(u);
            assert!((f - 2.0 * j1 / u).abs() < 1e-12);
            assert!((g + 2.0 * j2 / (u * u)).abs() < 1e-9);
        }
    }
}
