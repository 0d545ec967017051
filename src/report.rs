//! What the host's reports share, in one place: the six degrees of freedom with their units
//! (the key table behind every JSON, CSV and text output), the standard uncertainties and
//! correlations of a pose covariance as JSON, the expanded uncertainty `U = k·u`, and the
//! `acv resect` result object.
//!
//! The reports of `acv resect`, `acv measure` and `acv compare` are read by one another
//! (`acv compare` takes the poses JSON that `acv measure --json` writes), so their keys and
//! units must agree; defining them here once keeps them agreeing.

use acv_core::chessboard::CornerQuality;
use acv_core::consistency::{Chi2Test, DEFAULT_ALPHA, TiltAgreement};
use acv_core::conventions::ARCSEC_PER_RAD;
use acv_core::resection::linearity::{AMBIGUITY_DELTA_CHI2, MAX_SIGMA_GROWTH};
use acv_core::resection::{CornerStatus, Resection, Screening};
use acv_core::rotation::angle_between;
use acv_core::uncertainty::PoseCovariance;
use acv_core::uncertainty::{Cov6, correlation, expanded, standard_uncertainties};
use serde_json::{Value, json};

use crate::resect::Solved;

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

/// The result object of the `acv resect` contract, U (`std_a`, `std_b`) scaled as the verdict
/// says ([`Verdict::u_scale`]).
pub fn resection_json(solved: &Solved) -> Value {
    let r = &solved.resection;
    let rm = &r.pose.r;
    let mode = r.mode.name();
    let (scale, _) = solved.verdict.u_scale();
    let cov_a = r.covariance.frame_a * (scale * scale);
    let cov_b = r.covariance.frame_b * (scale * scale);
    let corners: Vec<Value> = solved
        .status
        .iter()
        .zip(&solved.flags)
        .enumerate()
        .map(|(k, (s, f))| {
            let mut v = corner_status_json(s, *f);
            v["index"] = json!(k);
            v
        })
        .collect();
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
        "linearisation": linearisation_status(r),
        "linearisation_test": linearisation_json(r),
        "std_a": std_json(&cov_a),
        "std_b": std_json(&cov_b),
        "correlation_a": correlation_json(&r.covariance.frame_a),
        "correlation_b": correlation_json(&r.covariance.frame_b),
        "screening": screening_json(&solved.screening),
        "corners": corners,
        "consistency": solved.verdict.json(),
    })
}

/// `"valid"` when the first-order covariance is the reported U, `"invalid"` when the
/// linearisation test ([`acv_core::resection::linearity`]) found that it would not cover and U
/// was widened.
pub fn linearisation_status(r: &Resection) -> &'static str {
    if r.linearisation.valid() { "valid" } else { "invalid" }
}

/// The reasons of an invalid linearisation, as they appear in `"reasons"`.
fn linearisation_reasons(r: &Resection) -> Vec<&'static str> {
    let l = &r.linearisation;
    let mut v = Vec::new();
    if l.ambiguous {
        v.push("ambiguity");
    }
    if l.curved {
        v.push("curvature");
    }
    v
}

/// The linearisation test's object: its statistics, the other planar solution when it enters
/// U, and the first-order standard uncertainties that U replaced.
pub fn linearisation_json(r: &Resection) -> Value {
    let l = &r.linearisation;
    let first = PoseCovariance::from_frame_a(l.local_frame_a, &r.pose);
    let other = l.other.map(|o| {
        json!({
            "R": (0..3).map(|i| (0..3).map(|j| o.pose.r[(i, j)]).collect::<Vec<_>>()).collect::<Vec<_>>(),
            "t_mm": [o.pose.t_mm.x, o.pose.t_mm.y, o.pose.t_mm.z],
            "chi2": num(o.chi2),
            "angle_arcsec": num(angle_between(&o.pose.r, &r.pose.r) * ARCSEC_PER_RAD),
            "std_a": std_json(&o.covariance.frame_a),
            "std_b": std_json(&o.covariance.frame_b),
        })
    });
    json!({
        "verdict": linearisation_status(r),
        "reasons": linearisation_reasons(r),
        "sigma_growth": num(l.sigma_growth),
        "max_sigma_growth": MAX_SIGMA_GROWTH,
        "curvature_ratio": num(l.curvature_ratio),
        "delta_chi2": l.delta_chi2.map(num).unwrap_or(Value::Null),
        "ambiguity_delta_chi2": AMBIGUITY_DELTA_CHI2,
        "other": other.unwrap_or(Value::Null),
        "std_first_order_a": std_json(&first.frame_a),
        "std_first_order_b": std_json(&first.frame_b),
        "note": linearisation_note(r),
    })
}

/// What the test found, in words.
fn linearisation_note(r: &Resection) -> String {
    let l = &r.linearisation;
    if l.valid() {
        return "the cost is quadratic over U: the first-order covariance is U".into();
    }
    let mut parts = Vec::new();
    if let (true, Some(o)) = (l.ambiguous, l.other) {
        parts.push(format!(
            "the other planar solution ({:.0} arcsec away) has chi2 only {:.3} above this one (< {AMBIGUITY_DELTA_CHI2}): U covers both",
            angle_between(&o.pose.r, &r.pose.r) * ARCSEC_PER_RAD,
            o.chi2 - r.chi2
        ));
    }
    if l.curved {
        parts.push(format!(
            "the cost is flatter than quadratic: an axis's sigma grows {:.2}x (> {MAX_SIGMA_GROWTH}) and U with it",
            l.sigma_growth
        ));
    }
    format!(
        "first-order covariance not valid: {}; the pose is the better minimum, its U the covering one",
        parts.join("; ")
    )
}

/// One line for the text reports: `linearisation: valid` or `linearisation: INVALID (…)`.
pub fn linearisation_text(r: &Resection) -> String {
    if r.linearisation.valid() {
        format!(
            "linearisation: valid (sigma growth {:.3} <= {MAX_SIGMA_GROWTH}; the first-order U)",
            r.linearisation.sigma_growth
        )
    } else {
        format!("linearisation: INVALID ({})", linearisation_note(r))
    }
}

/// The message of a result refused for its linearisation (`--refuse-nonlinear`).
pub fn linearisation_message(r: &Resection) -> String {
    format!(
        "LinearisationInvalid: {} ({}) (without --refuse-nonlinear it is reported with the covering U)",
        linearisation_reasons(r).join(", "),
        linearisation_note(r)
    )
}

/// `Err(message)` when `refuse` and the linearisation is invalid.
pub fn enforce_linearisation(r: &Resection, refuse: bool) -> Result<(), String> {
    if refuse && !r.linearisation.valid() {
        Err(linearisation_message(r))
    } else {
        Ok(())
    }
}

/// The names of the detector's quality bits ([`CornerQuality`]), in bit order: what
/// `quality_flags` lists.
pub const QUALITY_FLAGS: [(u8, &str); 5] = [
    (CornerQuality::FIT_MISMATCH, "fit_mismatch"),
    (CornerQuality::OFF_LATTICE, "off_lattice"),
    (CornerQuality::EDGE_DIRECTION, "edge_direction"),
    (CornerQuality::LABEL, "label"),
    (CornerQuality::FALLBACK, "fallback"),
];

/// The names of the bits set in `flags` (unknown bits as `"bit<k>"`).
pub fn flag_names(flags: u8) -> Vec<String> {
    (0..8)
        .filter(|k| flags & (1 << k) != 0)
        .map(|k| {
            QUALITY_FLAGS
                .iter()
                .find(|(b, _)| *b == 1 << k)
                .map(|(_, n)| n.to_string())
                .unwrap_or_else(|| format!("bit{k}"))
        })
        .collect()
}

/// One corner's screening outcome with the detector's flags: residual (observed −
/// reprojected, px), the sigma and relative weight it entered with, the test value in sigmas,
/// whether it was used and why not.
pub fn corner_status_json(s: &CornerStatus, flags: u8) -> Value {
    json!({
        "residual_px": [num(s.residual_px[0]), num(s.residual_px[1])],
        "sigma_used_px": num(s.sigma_px),
        "weight": num(s.weight),
        "normalised_sigmas": num(s.normalised),
        "used": s.used(),
        "rejected": s.rejected.map(|r| json!(r.name())).unwrap_or(Value::Null),
        "quality_flags": flag_names(flags),
    })
}

/// The screening summary.
pub fn screening_json(s: &Screening) -> Value {
    json!({
        "used": s.used,
        "rejected": s.rejected,
        "excluded": s.excluded,
        "down_weighted": s.down_weighted,
        "limit_sigmas": num(s.limit_sigmas),
        "worst_sigmas": num(s.worst_sigmas),
        "robust_scale": num(s.robust_scale),
        "screened": s.screened,
    })
}

/// Whether a failed test can be explained by random noise larger than declared (then U scaled
/// by the Birge ratio is honest) or points at a systematic error (then no scaling is).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TestKind {
    /// A fit's χ² against its degrees of freedom.
    Fit,
    /// A disagreement between two independent instruments or with a calibration: a bias.
    Systematic,
}

/// One named test of a verdict.
#[derive(Clone, Debug)]
pub struct NamedTest {
    /// Its key in `consistency.tests`.
    pub name: String,
    /// Random or systematic.
    pub kind: TestKind,
    /// The statistic.
    pub test: Chi2Test,
    /// What the message says besides the statistic (`"image tilt 720 arcsec from the measured
    /// one"`).
    pub summary: String,
    /// Extra keys of its JSON object.
    pub detail: Value,
}

/// The consistency verdict of a result: its tests at significance `alpha` each. See
/// [`acv_core::consistency`] for the statistics.
#[derive(Clone, Debug)]
pub struct Verdict {
    /// Significance of each test.
    pub alpha: f64,
    /// The tests; the first is the one the top-level `chi2`, `dof`, `p_value` report.
    pub tests: Vec<NamedTest>,
    /// Tests that could not be made, and why (`"notes"` in the JSON).
    pub notes: Vec<String>,
}

impl Verdict {
    /// The verdict of a resection: the fit's χ² test and, when there is a measured tilt, the
    /// agreement of the image's own tilt with it.
    pub fn new(fit: Chi2Test, agreement: Option<TiltAgreement>) -> Verdict {
        let mut tests = vec![NamedTest {
            name: "fit".into(),
            kind: TestKind::Fit,
            test: fit,
            summary: format!("Birge ratio {:.3}", fit.birge_ratio()),
            detail: json!({"birge_ratio": num(fit.birge_ratio())}),
        }];
        if let Some(a) = agreement {
            let arc = ARCSEC_PER_RAD;
            tests.push(NamedTest {
                name: "tilt_agreement".into(),
                kind: TestKind::Systematic,
                test: a.test,
                summary: format!(
                    "the image's own tilt is {:.1} arcsec from the measured one; sigma image {:.2} / {:.2}, measured {:.2} arcsec",
                    a.angle_rad * arc,
                    a.sigma_image_rad[0] * arc,
                    a.sigma_image_rad[1] * arc,
                    a.sigma_measured_rad * arc
                ),
                detail: json!({
                    "diff_arcsec": [num(a.diff_rad[0] * arc), num(a.diff_rad[1] * arc)],
                    "angle_arcsec": num(a.angle_rad * arc),
                    "sigma_image_arcsec": [num(a.sigma_image_rad[0] * arc), num(a.sigma_image_rad[1] * arc)],
                    "sigma_measured_arcsec": num(a.sigma_measured_rad * arc),
                }),
            });
        }
        Verdict {
            alpha: DEFAULT_ALPHA,
            tests,
            notes: Vec::new(),
        }
    }

    /// [`Verdict::new`] for a result with a measured tilt: a missing agreement (its 6-DOF fit
    /// failed: too few corners for 6 DOF, degenerate geometry) is noted, not silently dropped.
    pub fn with_tilt(fit: Chi2Test, agreement: Option<TiltAgreement>) -> Verdict {
        let mut v = Verdict::new(fit, agreement);
        if agreement.is_none() {
            v.notes.push(
                "tilt_agreement not tested: the 6-DOF fit for the image's own tilt failed on these corners".into(),
            );
        }
        v
    }

    /// The tests that fail.
    pub fn failures(&self) -> impl Iterator<Item = &NamedTest> {
        self.tests.iter().filter(|t| !t.test.passes(self.alpha))
    }

    /// True when every test passes.
    pub fn ok(&self) -> bool {
        self.failures().next().is_none()
    }

    /// The factor U is reported with and why: the Birge ratio when only fit tests fail (the
    /// excess is then explained by noise larger than declared, and U scaled by it is honest),
    /// else 1 (consistent, or a systematic disagreement that no scaling of U covers).
    pub fn u_scale(&self) -> (f64, &'static str) {
        let mut failing = self.failures().peekable();
        if failing.peek().is_none() {
            return (1.0, "consistent: U as computed");
        }
        if self.failures().any(|t| t.kind == TestKind::Systematic) {
            return (
                1.0,
                "U not scaled: a systematic disagreement is not covered by scaling U; the result is not valid within U",
            );
        }
        let b = self
            .failures()
            .map(|t| t.test.birge_ratio())
            .fold(1.0f64, |a, x| if x.is_finite() { a.max(x) } else { a });
        (
            b,
            "U scaled by the Birge ratio sqrt(chi2/dof): honest only if the excess is random noise larger than declared",
        )
    }

    /// The one-line message of an inconsistent result: every failing test with its numbers.
    pub fn message(&self) -> String {
        let parts: Vec<String> = self
            .failures()
            .map(|t| {
                format!(
                    "{}: chi2 {:.4} on {} dof, p = {:.3e} < {} ({})",
                    t.name, t.test.chi2, t.test.dof, t.test.p_value, self.alpha, t.summary
                )
            })
            .collect();
        format!("Inconsistent: {} (--keep-inconsistent reports it)", parts.join("; "))
    }

    /// `Err(message)` for an inconsistent result unless `keep`.
    pub fn enforce(&self, keep: bool) -> Result<(), String> {
        if keep || self.ok() { Ok(()) } else { Err(self.message()) }
    }

    /// `{"chi2", "dof", "p_value", "alpha", "tests": {...}, "verdict", "u_scale", "u_scale_note"}`.
    pub fn json(&self) -> Value {
        let mut tests = serde_json::Map::new();
        for t in &self.tests {
            let mut o = json!({
                "chi2": num(t.test.chi2),
                "dof": t.test.dof,
                "p_value": num(t.test.p_value),
                "pass": t.test.passes(self.alpha),
            });
            if let (Value::Object(o), Value::Object(d)) = (&mut o, &t.detail) {
                for (k, v) in d {
                    o.insert(k.clone(), v.clone());
                }
            }
            tests.insert(t.name.clone(), o);
        }
        let first = self.tests.first().map(|t| t.test);
        let (scale, note) = self.u_scale();
        json!({
            "chi2": first.map(|t| num(t.chi2)).unwrap_or(Value::Null),
            "dof": first.map(|t| json!(t.dof)).unwrap_or(Value::Null),
            "p_value": first.map(|t| num(t.p_value)).unwrap_or(Value::Null),
            "alpha": self.alpha,
            "tests": tests,
            "verdict": if self.ok() { "ok" } else { "inconsistent" },
            "u_scale": num(scale),
            "u_scale_note": note,
            "notes": self.notes,
        })
    }

    /// One line for the text reports: `consistency: ok (fit chi2 … p …; tilt_agreement …)`.
    pub fn text(&self) -> String {
        let parts: Vec<String> = self
            .tests
            .iter()
            .map(|t| {
                format!(
                    "{} chi2 {:.2}/{} p {:.3}",
                    t.name, t.test.chi2, t.test.dof, t.test.p_value
                )
            })
            .collect();
        let (scale, note) = self.u_scale();
        let mut s = format!(
            "consistency: {} ({}; alpha {} per test)",
            if self.ok() { "ok" } else { "INCONSISTENT" },
            parts.join("; "),
            self.alpha
        );
        if !self.ok() {
            s += &format!(
                "
  {}; {note} (x{scale:.3})",
                self.message()
            );
        }
        s
    }
}
