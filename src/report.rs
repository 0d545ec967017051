//! What the host's reports share, in one place: the six degrees of freedom with their units
//! (the key table behind every JSON, CSV and text output), the standard uncertainties and
//! correlations of a pose covariance as JSON, the expanded uncertainty `U = k·u`, and the
//! `acv resect` result object.
//!
//! The reports of `acv resect`, `acv measure` and `acv compare` are read by one another
//! (`acv compare` takes the poses JSON that `acv measure --json` writes), so their keys and
//! units must agree; defining them here once keeps them agreeing.

use acv_core::resection::Resection;
use acv_core::uncertainty::{Cov6, correlation, expanded, standard_uncertainties};
use serde_json::{Value, json};

/// The degrees of freedom in report order with their value unit and their U unit (`tx`, `ty`,
/// `tz` in mm with U in µm; `rx`, `ry`, `rz` in arc-seconds).
pub const DOFS: [(&str, &str, &str); 6] = [
    ("tx", "mm", "um"),
    ("ty", "mm", "um"),
    ("tz", "mm", "um"),
    ("rx", "arcsec", "arcsec"),
    ("ry", "arcsec", "arcsec"),
    ("rz", "arcsec", "arcsec"),
];

/// The keys of a six-DOF object of standard uncertainties, expanded uncertainties or
/// differences (`std_a`, `u_k2_a`, `diff_a`, …): µm for the translations, arc-seconds for the
/// rotations, in report order.
pub const STD_KEYS: [&str; 6] = ["tx_um", "ty_um", "tz_um", "rx_arcsec", "ry_arcsec", "rz_arcsec"];

/// The coverage factor of every expanded uncertainty the host reports (`u_k2_*`, `U (k = 2)`).
pub const K: f64 = 2.0;

/// A number for JSON: non-finite values (undefined correlations, an impossible variance)
/// become `null`, which JSON can represent and a reader cannot mistake for a value.
pub fn num(x: f64) -> Value {
    if x.is_finite() { json!(x) } else { Value::Null }
}

/// Standard uncertainties in report units, order tx, ty, tz (µm), rx, ry, rz (arcsec).
pub fn std6(cov: &Cov6) -> [f64; 6] {
    standard_uncertainties(cov).to_array()
}

/// The expanded uncertainty at [`K`] = 2 in report units: what `u_k2_*` and the text reports
/// print.
pub fn u_k2(cov: &Cov6) -> [f64; 6] {
    expanded(std6(cov), K)
}

/// Six values in report order as an object keyed by [`STD_KEYS`] (non-finite as `null`).
pub fn keyed(v: &[f64; 6]) -> Value {
    let mut o = serde_json::Map::new();
    for (k, x) in STD_KEYS.iter().zip(v) {
        o.insert(k.to_string(), num(*x));
    }
    Value::Object(o)
}

/// `{"tx_um", "ty_um", "tz_um", "rx_arcsec", "ry_arcsec", "rz_arcsec"}` of a covariance.
pub fn std_json(cov: &Cov6) -> Value {
    keyed(&std6(cov))
}

/// A 6×6 correlation matrix as nested arrays (undefined entries as `null`).
pub fn correlation_json(cov: &Cov6) -> Value {
    let c = correlation(cov);
    Value::Array(
        (0..6)
            .map(|i| Value::Array((0..6).map(|j| num(c[(i, j)])).collect()))
            .collect(),
    )
}

/// The result object of the `acv resect` contract.
pub fn resection_json(r: &Resection) -> Value {
    let rm = &r.pose.r;
    let mode = r.mode.name();
    json!({
        "R": (0..3).map(|i| (0..3).map(|j| rm[(i, j)]).collect::<Vec<_>>()).collect::<Vec<_>>(),
        "t_mm": [r.pose.t_mm.x, r.pose.t_mm.y, r.pose.t_mm.z],
        "mode": mode,
        "rms_px": r.rms_px,
        "chi2": r.chi2,
        "dof": r.dof,
        "iterations": r.iterations,
        "termination": format!("{:?}", r.termination),
        "ambiguity_ratio": r.ambiguity_ratio.map(num).unwrap_or(Value::Null),
        "std_a": std_json(&r.covariance.frame_a),
        "std_b": std_json(&r.covariance.frame_b),
        "correlation_a": correlation_json(&r.covariance.frame_a),
        "correlation_b": correlation_json(&r.covariance.frame_b),
    })
}
