//! Range checks that match what the instrument can use, shared by `system.toml`, the spot-only
//! JSON and the commands: each returns a one-line reason naming the key as the file writes it
//! and its allowed range (`spot.row_step = 0; must be 1..=8`), never a shared "out of range".
//!
//! The core checks what would make its arithmetic fail (NaN, a singular coupling); these
//! checks refuse what is finite but absurd for an autocollimator or a board, where the core
//! would return a confident wrong number (a focal length of 1e-300 px turns every spot into a
//! tilt of exactly 0 ± 0).

use acv_core::autocollimation::Autocollimator;
use acv_core::spot::SpotConfig;

/// Focal length of the autocollimation channel, px: 10 px (a 1 mm lens on 100 µm pixels) to
/// 10^7 px (a 10 m lens on 1 µm pixels) covers every real channel; the instrument's is 14 493.
pub const FOCAL_PX_RANGE: (f64, f64) = (10.0, 1e7);

/// Largest `|zero_px|` component, px: the zero is where the beam returns from a square mirror,
/// on (or near) the sensor; twice the core's largest image side.
pub const ZERO_PX_MAX: f64 = 2.0 * acv_core::image::MAX_DIMENSION as f64;

/// Largest `|coupling|` element: the coupling corrects the spot offset for scale and axis
/// errors found in characterisation, close to the identity.
pub const COUPLING_MAX: f64 = 10.0;

/// `|det(coupling)|` range: outside it the correction scales the tilts by more than 10x.
pub const COUPLING_DET_RANGE: (f64, f64) = (0.01, 100.0);

/// The autocollimation channel's geometry is one a real channel can have. `prefix` is the
/// key prefix of the file (`autocollimator.` for system.toml, empty for the spot JSON).
pub fn autocollimator_geometry(ac: &Autocollimator, prefix: &str) -> Result<(), String> {
    let (lo, hi) = FOCAL_PX_RANGE;
    let f = ac.focal_px;
    if !(f.is_finite() && (lo..=hi).contains(&f)) {
        return Err(format!("{prefix}focal_px = {f:e}; must be {lo:e}..={hi:e} px"));
    }
    for (k, z) in [ac.zero_px.x, ac.zero_px.y].into_iter().enumerate() {
        if !(z.is_finite() && z.abs() <= ZERO_PX_MAX) {
            return Err(format!(
                "{prefix}zero_px[{k}] = {z:e}; must be within ±{ZERO_PX_MAX} px"
            ));
        }
    }
    let c = &ac.coupling;
    for (k, v) in c.transpose().iter().enumerate() {
        if !(v.is_finite() && v.abs() <= COUPLING_MAX) {
            return Err(format!(
                "{prefix}coupling[{}][{}] = {v:e}; each element must be within ±{COUPLING_MAX}",
                k / 2,
                k % 2
            ));
        }
    }
    let d = c.determinant().abs();
    let (dlo, dhi) = COUPLING_DET_RANGE;
    if !(dlo..=dhi).contains(&d) {
        return Err(format!(
            "{prefix}coupling has |det| = {d:e}; must be {dlo}..={dhi} (a correction near the identity)"
        ));
    }
    Ok(())
}

/// Every spot-finder setting in its documented range ([`SpotConfig`]), the first one outside
/// named with its key (`spot.` prefix as in system.toml, or `prefix`) and range.
pub fn spot_settings(c: &SpotConfig, prefix: &str) -> Result<(), String> {
    let bad = |key: &str, value: String, range: &str| Err(format!("{prefix}{key} = {value}; must be {range}"));
    if !(c.threshold_sigmas.is_finite() && c.threshold_sigmas > 0.0) {
        return bad("threshold_sigmas", c.threshold_sigmas.to_string(), "finite and > 0");
    }
    if !(c.min_contrast_dn.is_finite() && c.min_contrast_dn >= 0.0) {
        return bad("min_contrast_dn", c.min_contrast_dn.to_string(), "finite and >= 0 DN");
    }
    if !(1..=8).contains(&c.row_step) {
        return bad("row_step", c.row_step.to_string(), "1..=8");
    }
    if !(c.ambiguity_ratio > 0.0 && c.ambiguity_ratio <= 1.0) {
        return bad("ambiguity_ratio", c.ambiguity_ratio.to_string(), "in (0, 1]");
    }
    if !(1..=10_000).contains(&c.min_pixels) {
        return bad("min_pixels", c.min_pixels.to_string(), "1..=10000");
    }
    if !(3.0..=8.0).contains(&c.window_sigmas) {
        return bad("window_sigmas", c.window_sigmas.to_string(), "3..=8 spot widths");
    }
    if let Some(s) = c.saturation_dn
        && s < 1
    {
        return bad("saturation_dn", s.to_string(), ">= 1 DN");
    }
    if let Some(g) = c.gain_dn_per_e
        && !(g.is_finite() && g >= 0.0)
    {
        return bad("gain_dn_per_e", g.to_string(), "finite and >= 0 DN/e-");
    }
    if c.max_reduced_chi2.is_nan() || c.max_reduced_chi2 <= 0.0 {
        return bad("max_reduced_chi2", c.max_reduced_chi2.to_string(), "> 0 (inf: any)");
    }
    // Anything the core still refuses (a setting added to the core later) keeps a message.
    c.validate()
        .map_err(|e| format!("{prefix}: the core refuses the settings ({e:?})"))
}

/// Largest `|coordinate|` of a board corner, mm (1 km): past it the resection's squares
/// overflow long before a real artefact is that large.
pub const POINT_MM_MAX: f64 = 1e6;

/// The board's corner coordinates can carry a pose: all finite, no two identical, not all on
/// one line (a resection needs a plane's worth of spread). `what` names the source (the key).
pub fn board_points(points_mm: &[[f64; 3]], cols: usize, what: &str) -> Result<(), String> {
    if let Some(k) = points_mm.iter().position(|p| !p.iter().all(|v| v.is_finite())) {
        return Err(format!(
            "{what}: corner ({}, {}) has non-finite coordinates {:?}",
            k % cols,
            k / cols,
            points_mm[k]
        ));
    }
    if let Some(k) = points_mm.iter().position(|p| p.iter().any(|v| v.abs() > POINT_MM_MAX)) {
        return Err(format!(
            "{what}: corner ({}, {}) at {:?} mm; coordinates must be within ±{POINT_MM_MAX:e} mm",
            k % cols,
            k / cols,
            points_mm[k]
        ));
    }
    let mut order: Vec<usize> = (0..points_mm.len()).collect();
    let key = |k: usize| points_mm[k].map(|v| if v == 0.0 { 0.0f64.to_bits() } else { v.to_bits() });
    order.sort_by_key(|&k| key(k));
    if let Some(w) = order.windows(2).find(|w| key(w[0]) == key(w[1])) {
        let (a, b) = (w[0].min(w[1]), w[0].max(w[1]));
        return Err(format!(
            "{what}: corners ({}, {}) and ({}, {}) are the same point",
            a % cols,
            a / cols,
            b % cols,
            b / cols
        ));
    }
    if acv_core::relative::spread_rank(points_mm) < 2 {
        return Err(format!(
            "{what}: the corners are (nearly) collinear; a board must span a plane"
        ));
    }
    Ok(())
}
