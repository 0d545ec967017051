//! Stage 2 of [`find_spot`](super::find_spot): connected regions above the threshold.
//!
//! The threshold is `level + max(k · noise, min_contrast)`; regions are found on every
//! `row_step`-th row: a row is scanned in 64-pixel chunks whose maximum the compiler vectorises,
//! and only chunks above the threshold are looked at pixel by pixel. Above-threshold pixels form
//! runs; runs that overlap (8-connectivity, one pixel of slack for noise) on consecutive scanned
//! rows are merged with a union–find over a fixed-capacity table ([`MAX_REGIONS`]). In the coarse
//! pass a pixel counts only if a horizontal neighbour is above the threshold too
//! ([`RegionSearch::pair_filter`]), which removes isolated hot pixels.

use super::error::SpotError;
use crate::image::{ImageView, Pixel};

/// Capacity of the region table of one search.
pub const MAX_REGIONS: usize = 64;
/// Capacity of the above-threshold runs on one scanned row.
pub const MAX_RUNS: usize = 64;
/// Chunk of a row whose maximum decides whether to look at its pixels.
const CHUNK: usize = 64;
/// Gap (off pixels) bridged within a row and between rows.
const GAP: usize = 1;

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
    pub(crate) fn brightest(&self, min_pixels: u32) -> Option<usize> {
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
/// overflows. Public as a stable building block: the spot benchmark times this stage alone and
/// the property tests call it on any view.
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
