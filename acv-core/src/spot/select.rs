//! Stage 3 of [`find_spot`](super::find_spot): the spot among the regions.
//!
//! The region with the largest background-subtracted flux is the spot. A frame is refused with a
//! typed error rather than measured wrongly: [`SpotError::NoSpot`], [`SpotError::SeveralSpots`]
//! (a second region with at least `ambiguity_ratio` of the flux — a ghost from a glass mirror's
//! second surface, a second reflector), [`SpotError::TouchesBorder`] (a truncated spot has a
//! biased centre), [`SpotError::Saturated`] (a clipped profile has a biased centre and no usable
//! model). Around the chosen region the search is repeated on every row at full resolution
//! ([`fine_stage`]), which separates spots the coarse pass ([`coarse_stage`]) merged.

use super::config::SpotConfig;
use super::error::SpotError;
use super::regions::{Region, RegionSearch, find_regions};
use crate::image::{ImageView, Pixel, Roi};

/// Largest side of the full-resolution search window around the coarse region, px.
pub const MAX_SEARCH_SIDE: usize = 256;

/// Whether a region found on every `row_step`-th row reaches the edge of the view (a truncated
/// spot has a biased centre).
fn touches_border<P: Pixel>(r: &Region, img: &ImageView<'_, P>, row_step: usize) -> bool {
    r.x_min == 0
        || r.y_min < row_step as u32
        || r.x_max as usize + 1 >= img.width()
        || r.y_max as usize + row_step >= img.height()
}

/// The coarse search over the whole view: the spot's search box, or why there is none.
#[inline(never)]
pub(crate) fn coarse_stage<P: Pixel>(
    img: &ImageView<'_, P>,
    search: &RegionSearch,
    cfg: &SpotConfig,
) -> Result<Roi, SpotError> {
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
pub(crate) fn fine_stage<P: Pixel>(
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

/// Pixels of `roi` (cut to the view) at or above `saturation`.
pub(crate) fn count_saturated<P: Pixel>(img: &ImageView<'_, P>, roi: Roi, saturation: u32) -> u32 {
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
