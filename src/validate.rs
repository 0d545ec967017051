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

/// A 6 × 6 covariance (`tx, ty, tz` mm², `rx, ry, rz` rad²) a comparison can use: finite,
/// symmetric, non-negative variances and positive semi-definite (no direction with a negative
/// variance, which would make an expanded uncertainty NaN or silently 0). `what` names the
/// entry (`poses[2].cov_a`).
pub fn covariance6(cov: &acv_core::uncertainty::Cov6, what: &str) -> Result<(), String> {
    if cov.iter().any(|v| !v.is_finite()) {
        return Err(format!("{what}: not finite"));
    }
    let scale = cov.amax();
    if (cov - cov.transpose()).amax() > 1e-9 * scale {
        return Err(format!("{what}: not symmetric"));
    }
    if let Some(i) = (0..6).find(|&i| cov[(i, i)] < 0.0) {
        return Err(format!("{what}: variance [{i}][{i}] = {:e} < 0", cov[(i, i)]));
    }
    // Scale each DOF to unit variance first, so mm² and rad² are compared fairly.
    let d: Vec<f64> = (0..6)
        .map(|i| {
            if cov[(i, i)] > 0.0 {
                1.0 / cov[(i, i)].sqrt()
            } else {
                1.0
            }
        })
        .collect();
    let corr = acv_core::uncertainty::Cov6::from_fn(|i, j| cov[(i, j)] * d[i] * d[j]);
    let ev = acv_core::nalgebra::SymmetricEigen::new(0.5 * (corr + corr.transpose())).eigenvalues;
    let min = ev.iter().copied().fold(f64::INFINITY, f64::min);
    if min < -1e-9 {
        return Err(format!(
            "{what}: not positive semi-definite (its correlation matrix has eigenvalue {min:.3e} < 0)"
        ));
    }
    Ok(())
}

/// A correlation coefficient `rho` in `[-1, 1]`, `what` naming it.
pub fn correlation(rho: f64, what: &str) -> Result<f64, String> {
    if (-1.0..=1.0).contains(&rho) {
        Ok(rho)
    } else {
        Err(format!("{what} = {rho}; a correlation must be in [-1, 1]"))
    }
}

/// The inputs of a resection case a fit can use, the first one that is not named with its key:
/// `sigma_px` (finite, > 0), every point and pixel finite, no two pixels identical (one pixel
/// cannot see two corners), the pixels not all on one line, the constraint's `sigma_arcsec`
/// finite and > 0. The core refuses most of these too, but as "did not converge (NonFinite)".
pub fn resect_case(case: &crate::resect::Case) -> Result<(), String> {
    let s = case.sigma_px;
    if !(s.is_finite() && s > 0.0) {
        return Err(format!("sigma_px = {s}; must be finite and > 0 px"));
    }
    if let Some(k) = &case.constraint {
        let s = k.sigma_arcsec;
        if !(s.is_finite() && s > 0.0) {
            return Err(format!("constraint.sigma_arcsec = {s}; must be finite and > 0"));
        }
    }
    if let Some(i) = case.points_mm.iter().position(|p| !p.iter().all(|v| v.is_finite())) {
        return Err(format!("points_mm[{i}] = {:?} is not finite", case.points_mm[i]));
    }
    if let Some(i) = case.pixels.iter().position(|p| !p.iter().all(|v| v.is_finite())) {
        return Err(format!("pixels[{i}] = {:?} is not finite", case.pixels[i]));
    }
    let mut order: Vec<usize> = (0..case.pixels.len()).collect();
    let key = |k: usize| case.pixels[k].map(|v| if v == 0.0 { 0u64 } else { v.to_bits() });
    order.sort_by_key(|&k| key(k));
    if let Some(w) = order.windows(2).find(|w| key(w[0]) == key(w[1])) {
        let (a, b) = (w[0].min(w[1]), w[0].max(w[1]));
        return Err(format!(
            "pixels[{a}] and pixels[{b}] are the same pixel {:?}: one pixel cannot image two points (a correspondence error)",
            case.pixels[a]
        ));
    }
    if case.pixels.len() >= 3 {
        let px: Vec<[f64; 3]> = case.pixels.iter().map(|p| [p[0], p[1], 0.0]).collect();
        if acv_core::relative::spread_rank(&px) < 2 {
            return Err("pixels: all on one line (or one point); no pose explains them".into());
        }
    }
    Ok(())
}

/// Why a resection that failed to converge failed, when the inputs say it: the pixels do not
/// follow the points' geometry (shuffled or mislabelled correspondences). Decided by the best
/// affine camera `pixel = A·X + b` (least squares): at any real distance its residual is a few
/// per cent of the pixels' spread, for shuffled correspondences it is most of it.
pub fn resect_failure_cause(case: &crate::resect::Case) -> Option<String> {
    use acv_core::nalgebra::{Matrix3, Vector3};
    let n = case.points_mm.len().min(case.pixels.len());
    if n < 4 {
        return None;
    }
    let nf = n as f64;
    let mut xm = Vector3::zeros();
    let (mut um, mut vm) = (0.0, 0.0);
    for k in 0..n {
        xm += Vector3::from(case.points_mm[k]);
        um += case.pixels[k][0];
        vm += case.pixels[k][1];
    }
    xm /= nf;
    um /= nf;
    vm /= nf;
    let mut m = Matrix3::zeros();
    let (mut ru, mut rv) = (Vector3::zeros(), Vector3::zeros());
    let mut spread = 0.0;
    for k in 0..n {
        let x = Vector3::from(case.points_mm[k]) - xm;
        let (du, dv) = (case.pixels[k][0] - um, case.pixels[k][1] - vm);
        m += x * x.transpose();
        ru += x * du;
        rv += x * dv;
        spread += du * du + dv * dv;
    }
    let svd = m.svd(true, true);
    let eps = 1e-12 * svd.singular_values.max();
    let (au, av) = (svd.solve(&ru, eps).ok()?, svd.solve(&rv, eps).ok()?);
    let mut res = 0.0;
    for k in 0..n {
        let x = Vector3::from(case.points_mm[k]) - xm;
        let (du, dv) = (case.pixels[k][0] - um, case.pixels[k][1] - vm);
        res += (du - au.dot(&x)).powi(2) + (dv - av.dot(&x)).powi(2);
    }
    let ratio = (res / spread.max(f64::MIN_POSITIVE)).sqrt();
    (ratio > 0.5).then(|| {
        format!(
            "the pixels do not follow the points' geometry (the best affine camera leaves {:.0} % of their spread): shuffled or mislabelled correspondences",
            100.0 * ratio
        )
    })
}
