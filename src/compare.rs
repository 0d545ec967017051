//! `acv compare`: relative 6-DOF motion between artefact positions, measured by ACVISION and by a
//! reference (a laser tracker), and their differences with the normalised error
//!
//! ```text
//! E_n = |ACV − ref| / √(U_acv² + U_ref²)        (U expanded, k = 2)
//! ```
//!
//! per degree of freedom, in the paper's units (Tx, Ty, Tz in mm with U in µm; Rx, Ry, Rz in
//! arcsec). The first position is the reference position; each further position `k` gives the
//! transform `D = P0⁻¹ ∘ Pk` (the artefact at k in the artefact frame at 0, see
//! [`acv_core::relative`]), reported as `t_D` and the Euler angles of `R_D`
//! (`R = Rz Ry Rx`, [`acv_core::rotation::euler_xyz`]).
//!
//! ## Formats
//! **Relative CSV** (both sides; `#` comments allowed), one row per position after the first:
//!
//! ```text
//! position,tx_mm,ty_mm,tz_mm,rx_arcsec,ry_arcsec,rz_arcsec,u_tx_um,u_ty_um,u_tz_um,u_rx_arcsec,u_ry_arcsec,u_rz_arcsec
//! ```
//!
//! with `u_*` the expanded uncertainties (k = 2).
//!
//! **Poses JSON** (the ACVISION side as measured): an array with one object per position, first
//! the reference position, each `{"position", "R" (3×3), "t_mm", "cov_a" (6×6, mm² / rad²)}` or,
//! instead of `cov_a`, `acv resect`'s `"std_a"` (µm / arcsec) and `"correlation_a"` (nulls, for a
//! zero variance, read as 0). The covariance is frame A (see docs/conventions.md). With
//! `acv measure`'s `"calibration_jacobian"` on every entry (the same sources: one calibration),
//! the calibration errors are common to all positions: the covariance between positions k and l
//! is `Σ_s g_k,s g_l,sᵀ`, and the relative motion gets its cross terms (they partly cancel).
//!
//! **Nests CSV** (the tracker side as measured):
//!
//! ```text
//! position,nest,x_mm,y_mm,z_mm,u_um
//! ```
//!
//! every nest's centre in the tracker frame with its expanded uncertainty (k = 2) per coordinate.
//! Positions appear in order, the first is the reference; nests are matched by name to the
//! `[[artefact.nests]]` of `system.toml`, at least 3 per position. Each position's artefact pose
//! in the tracker frame comes from [`acv_core::relative::fit_rigid`] (weights `1/σ²`), and the
//! relative transforms and their U from [`acv_core::relative::relative_pose`].
//!
//! **Output**: CSV, one row per position, columns `position`, then for each of
//! `tx_mm, ty_mm, tz_mm, rx_arcsec, ry_arcsec, rz_arcsec` the groups `acv_*`, `ref_*`, `diff_*`
//! (ACV − ref), then `u_acv_*` and `u_ref_*` (`*_um` for translations), then `en_tx … en_rz`
//! (empty when both U are 0). `--json` gives the same as
//! `{"rows": [{"position", "acv": {..}, "ref": {..}, "diff": {..}, "u_acv": {..}, "u_ref": {..}, "en": {..}}]}`.

use acv_core::conventions::{ARCSEC_PER_RAD, UM_PER_MM};
use acv_core::math::{Mat3, Vec3};
use acv_core::pose::Pose;
use acv_core::relative::{RelativeError, RelativeReport, RigidFit, fit_rigid, relative_pose};
use acv_core::uncertainty::Cov6;
use serde_json::{Value, json};

use acv_core::consistency::{Chi2Test, DEFAULT_ALPHA};

use crate::config::Nest;
use crate::report::{DOFS, NamedTest, STD_KEYS, TestKind, Verdict};

/// Why a comparison could not be made.
#[derive(Debug, thiserror::Error)]
pub enum CompareError {
    /// A file is malformed (the message says where).
    #[error("Format: {0}")]
    Format(String),
    /// The two sides do not list the same positions.
    #[error("Positions: {0}")]
    Positions(String),
    /// A nest is missing, unknown or duplicated.
    #[error("Nests: {0}")]
    Nests(String),
    /// The core refused a transform or fit.
    #[error("Relative: {position}: {error:?}")]
    Relative {
        /// The position.
        position: String,
        /// The core's error.
        error: RelativeError,
    },
}

/// One relative transform in report units with its expanded uncertainty (k = 2).
#[derive(Clone, Debug, PartialEq)]
pub struct RelativeRow {
    /// Position label.
    pub position: String,
    /// `tx, ty, tz` (mm), `rx, ry, rz` (arcsec).
    pub value: [f64; 6],
    /// U (k = 2): `tx, ty, tz` (µm), `rx, ry, rz` (arcsec).
    pub u_k2: [f64; 6],
}

impl RelativeRow {
    /// From the core's report form: U (k = 2) of the diagonal through [`crate::report::u_k2`]
    /// (a negative or NaN variance gives a NaN U, never 0).
    pub fn from_report(position: &str, r: &RelativeReport) -> Self {
        let mut value = [0.0; 6];
        for k in 0..3 {
            value[k] = r.t_mm[k];
            value[k + 3] = r.euler_rad[k] * ARCSEC_PER_RAD;
        }
        RelativeRow {
            position: position.to_string(),
            value,
            u_k2: crate::report::u_k2(&r.cov),
        }
    }
}

fn csv_reader(text: &str) -> csv::Reader<&[u8]> {
    csv::ReaderBuilder::new()
        .comment(Some(b'#'))
        .trim(csv::Trim::All)
        .from_reader(text.as_bytes())
}

/// Read a table: check the header, give each row's fields (line numbers in messages).
fn read_table(text: &str, what: &str, expected: &[&str]) -> Result<Vec<(usize, Vec<String>)>, CompareError> {
    let mut rdr = csv_reader(text);
    let header: Vec<String> = rdr
        .headers()
        .map_err(|e| CompareError::Format(format!("{what}: {e}")))?
        .iter()
        .map(str::to_string)
        .collect();
    if header != expected {
        return Err(CompareError::Format(format!(
            "{what}: header {header:?}, expected {}",
            expected.join(",")
        )));
    }
    let mut out = Vec::new();
    for rec in rdr.records() {
        let rec = rec.map_err(|e| CompareError::Format(format!("{what}: {e}")))?;
        let line = rec.position().map_or(0, |p| p.line() as usize);
        if rec.len() != expected.len() {
            return Err(CompareError::Format(format!(
                "{what}: line {line}: {} fields, expected {}",
                rec.len(),
                expected.len()
            )));
        }
        out.push((line, rec.iter().map(str::to_string).collect()));
    }
    Ok(out)
}

fn num(what: &str, line: usize, s: &str) -> Result<f64, CompareError> {
    let v: f64 = s
        .parse()
        .map_err(|_| CompareError::Format(format!("{what}: line {line}: {s:?} is not a number")))?;
    if v.is_finite() {
        Ok(v)
    } else {
        Err(CompareError::Format(format!("{what}: line {line}: {s} is not finite")))
    }
}

fn nonneg(what: &str, line: usize, s: &str) -> Result<f64, CompareError> {
    let v = num(what, line, s)?;
    if v >= 0.0 {
        Ok(v)
    } else {
        Err(CompareError::Format(format!(
            "{what}: line {line}: uncertainty {v} < 0"
        )))
    }
}

/// The relative CSV header.
pub const RELATIVE_HEADER: [&str; 13] = [
    "position",
    "tx_mm",
    "ty_mm",
    "tz_mm",
    "rx_arcsec",
    "ry_arcsec",
    "rz_arcsec",
    "u_tx_um",
    "u_ty_um",
    "u_tz_um",
    "u_rx_arcsec",
    "u_ry_arcsec",
    "u_rz_arcsec",
];

fn unique_positions(rows: &[RelativeRow], what: &str) -> Result<(), CompareError> {
    // A set, not a scan of the rows before: linear in the positions (100 000 rows took 193 s).
    let mut seen = std::collections::HashSet::with_capacity(rows.len());
    for r in rows.iter() {
        if r.position.is_empty() {
            return Err(CompareError::Format(format!("{what}: empty position label")));
        }
        if !seen.insert(r.position.as_str()) {
            return Err(CompareError::Format(format!("{what}: position {:?} twice", r.position)));
        }
    }
    Ok(())
}

/// Read a relative CSV.
pub fn read_relative_csv(text: &str, what: &str) -> Result<Vec<RelativeRow>, CompareError> {
    let mut rows = Vec::new();
    for (line, f) in read_table(text, what, &RELATIVE_HEADER)? {
        let mut value = [0.0; 6];
        let mut u = [0.0; 6];
        for k in 0..6 {
            value[k] = num(what, line, &f[1 + k])?;
            u[k] = nonneg(what, line, &f[7 + k])?;
        }
        rows.push(RelativeRow {
            position: f[0].clone(),
            value,
            u_k2: u,
        });
    }
    if rows.is_empty() {
        return Err(CompareError::Format(format!("{what}: no rows")));
    }
    unique_positions(&rows, what)?;
    Ok(rows)
}

/// Write a relative CSV (floats round-trip exactly).
pub fn write_relative_csv(rows: &[RelativeRow]) -> String {
    let mut s = RELATIVE_HEADER.join(",") + "\n";
    for r in rows {
        let vals: Vec<String> = r.value.iter().chain(&r.u_k2).map(|v| format!("{v:?}")).collect();
        s += &format!("{},{}\n", crate::csv_out::field(&r.position), vals.join(","));
    }
    s
}

/// The paper's Tables 1 and 2 as stored in `fixtures/compare/paper-table{1,2}.csv`
/// (`position,tx_mm,u_tx_um,ty_mm,u_ty_um,tz_mm,u_tz_um` and
/// `position,rx_deg,u_rx_arcsec,ry_deg,u_ry_arcsec,rz_deg,u_rz_arcsec`, the paper's columns and
/// units) as relative rows (degrees converted to arcsec).
pub fn read_paper_tables(table1: &str, table2: &str) -> Result<Vec<RelativeRow>, CompareError> {
    let t = read_table(
        table1,
        "table 1",
        &["position", "tx_mm", "u_tx_um", "ty_mm", "u_ty_um", "tz_mm", "u_tz_um"],
    )?;
    let r = read_table(
        table2,
        "table 2",
        &[
            "position",
            "rx_deg",
            "u_rx_arcsec",
            "ry_deg",
            "u_ry_arcsec",
            "rz_deg",
            "u_rz_arcsec",
        ],
    )?;
    if t.len() != r.len() || t.iter().zip(&r).any(|(a, b)| a.1[0] != b.1[0]) {
        return Err(CompareError::Positions(
            "tables 1 and 2 list different positions".into(),
        ));
    }
    let mut rows = Vec::new();
    for ((lt, ft), (lr, fr)) in t.iter().zip(&r) {
        let mut value = [0.0; 6];
        let mut u = [0.0; 6];
        for k in 0..3 {
            value[k] = num("table 1", *lt, &ft[1 + 2 * k])?;
            u[k] = nonneg("table 1", *lt, &ft[2 + 2 * k])?;
            value[k + 3] = num("table 2", *lr, &fr[1 + 2 * k])? * 3600.0;
            u[k + 3] = nonneg("table 2", *lr, &fr[2 + 2 * k])?;
        }
        rows.push(RelativeRow {
            position: ft[0].clone(),
            value,
            u_k2: u,
        });
    }
    unique_positions(&rows, "tables 1 and 2")?;
    Ok(rows)
}

/// One measured pose with its frame-A covariance.
#[derive(Clone, Debug, PartialEq)]
pub struct PoseEntry {
    /// Position label.
    pub position: String,
    /// The pose (artefact → observer).
    pub pose: Pose,
    /// Frame-A covariance, mm² / rad² (the total: statistical and calibration parts).
    pub cov_a: Cov6,
    /// `acv measure`'s `"calibration_jacobian"` when present: the names of the calibration's
    /// independent unit sources and, per source, the frame-A pose change for +1σ of it (mm,
    /// rad). Positions measured with one calibration share these sources, so the covariance
    /// between positions k and l is `Σ_s g_k,s g_l,sᵀ`.
    pub calibration: Option<(Vec<String>, Vec<[f64; 6]>)>,
}

/// The `"calibration_jacobian"` of a poses entry: sources and their frame-A columns in SI.
fn read_calibration(v: &Value, what: &str) -> Result<(Vec<String>, Vec<[f64; 6]>), CompareError> {
    let bad = |m: &str| CompareError::Format(format!("{what}.calibration_jacobian: {m}"));
    let names: Vec<String> = v
        .get("sources")
        .and_then(Value::as_array)
        .ok_or_else(|| bad("\"sources\" (an array of names) missing"))?
        .iter()
        .map(|x| {
            x.as_str()
                .map(str::to_string)
                .ok_or_else(|| bad("a source name is not a string"))
        })
        .collect::<Result<_, _>>()?;
    let cols = v
        .get("a")
        .and_then(Value::as_array)
        .filter(|a| a.len() == names.len())
        .ok_or_else(|| bad("\"a\" must have one column of six values per source"))?;
    let mut out = Vec::with_capacity(cols.len());
    for (s, c) in cols.iter().enumerate() {
        let c = c
            .as_array()
            .filter(|a| a.len() == 6)
            .ok_or_else(|| bad(&format!("a[{s}] must have six values")))?;
        let mut g = [0.0; 6];
        for (k, x) in c.iter().enumerate() {
            let x = json_f64(x, &format!("{what}.calibration_jacobian.a[{s}][{k}]"))?;
            g[k] = if k < 3 { x / UM_PER_MM } else { x / ARCSEC_PER_RAD };
        }
        out.push(g);
    }
    Ok((names, out))
}

fn json_f64(v: &Value, what: &str) -> Result<f64, CompareError> {
    v.as_f64()
        .filter(|x| x.is_finite())
        .ok_or_else(|| CompareError::Format(format!("{what}: not a finite number")))
}

fn json_matrix<const R: usize, const C: usize>(v: &Value, what: &str) -> Result<[[f64; C]; R], CompareError> {
    let rows = v
        .as_array()
        .filter(|a| a.len() == R)
        .ok_or_else(|| CompareError::Format(format!("{what}: expected {R} rows")))?;
    let mut m = [[0.0; C]; R];
    for (i, row) in rows.iter().enumerate() {
        let cols = row
            .as_array()
            .filter(|a| a.len() == C)
            .ok_or_else(|| CompareError::Format(format!("{what}: row {i}: expected {C} values")))?;
        for (j, x) in cols.iter().enumerate() {
            m[i][j] = json_f64(x, &format!("{what}[{i}][{j}]"))?;
        }
    }
    Ok(m)
}

/// Read a poses JSON file (see the module docs).
pub fn read_poses_json(text: &str) -> Result<Vec<PoseEntry>, CompareError> {
    let v: Value = serde_json::from_str(text).map_err(|e| CompareError::Format(format!("poses: {e}")))?;
    let arr = v
        .as_array()
        .ok_or_else(|| CompareError::Format("poses: expected an array of positions".into()))?;
    let mut out: Vec<PoseEntry> = Vec::new();
    let mut seen = std::collections::HashSet::new();
    for (k, e) in arr.iter().enumerate() {
        let what = format!("poses[{k}]");
        let obj = e
            .as_object()
            .ok_or_else(|| CompareError::Format(format!("{what}: not an object")))?;
        let position = obj
            .get("position")
            .and_then(Value::as_str)
            .filter(|s| !s.is_empty())
            .ok_or_else(|| CompareError::Format(format!("{what}: \"position\" (a non-empty string) missing")))?
            .to_string();
        if !seen.insert(position.clone()) {
            return Err(CompareError::Format(format!("{what}: position {position:?} twice")));
        }
        let r = json_matrix::<3, 3>(obj.get("R").unwrap_or(&Value::Null), &format!("{what}.R"))?;
        let r = Mat3::from_fn(|i, j| r[i][j]);
        if (r.transpose() * r - Mat3::identity()).amax() > 1e-9 || r.determinant() <= 0.0 {
            return Err(CompareError::Format(format!("{what}.R is not a rotation")));
        }
        let t = json_matrix::<1, 3>(
            &Value::Array(vec![obj.get("t_mm").cloned().unwrap_or(Value::Null)]),
            &format!("{what}.t_mm"),
        )?[0];
        let cov_a = match (obj.get("cov_a"), obj.get("std_a"), obj.get("correlation_a")) {
            (Some(c), None, None) => {
                let c = json_matrix::<6, 6>(c, &format!("{what}.cov_a"))?;
                Cov6::from_fn(|i, j| c[i][j])
            }
            (None, Some(s), Some(c)) => cov_from_std_corr(s, c, &what)?,
            _ => {
                return Err(CompareError::Format(format!(
                    "{what}: give either cov_a or std_a with correlation_a"
                )));
            }
        };
        if (cov_a - cov_a.transpose()).amax() > 1e-9 * cov_a.amax() || (0..6).any(|i| cov_a[(i, i)] < 0.0) {
            return Err(CompareError::Format(format!(
                "{what}: covariance not symmetric or negative variance"
            )));
        }
        crate::validate::covariance6(&cov_a, &format!("{what}.cov_a")).map_err(CompareError::Format)?;
        let calibration = obj
            .get("calibration_jacobian")
            .map(|c| read_calibration(c, &what))
            .transpose()?;
        out.push(PoseEntry {
            position,
            pose: Pose { r, t_mm: Vec3::from(t) },
            cov_a,
            calibration,
        });
    }
    if out.len() < 2 {
        return Err(CompareError::Format(
            "poses: need the reference position and at least one more".into(),
        ));
    }
    // The calibration is common to all positions or to none: one position with another
    // calibration (other sources), or without one, would make the joint covariance a guess.
    let first = out[0].calibration.as_ref().map(|(n, _)| n);
    for (k, e) in out.iter().enumerate().skip(1) {
        if e.calibration.as_ref().map(|(n, _)| n) != first {
            return Err(CompareError::Format(format!(
                "poses[{k}]: calibration_jacobian sources differ from poses[0]'s: every position must be measured with the same system.toml (or none carry one)"
            )));
        }
    }
    Ok(out)
}

fn cov_from_std_corr(s: &Value, c: &Value, what: &str) -> Result<Cov6, CompareError> {
    let mut sd = [0.0; 6];
    for (k, key) in STD_KEYS.iter().enumerate() {
        let v = json_f64(s.get(key).unwrap_or(&Value::Null), &format!("{what}.std_a.{key}"))?;
        if v < 0.0 {
            return Err(CompareError::Format(format!(
                "{what}.std_a.{key} = {v}; a standard uncertainty must be >= 0"
            )));
        }
        sd[k] = if k < 3 { v / UM_PER_MM } else { v / ARCSEC_PER_RAD };
    }
    let rows = c
        .as_array()
        .filter(|a| a.len() == 6)
        .ok_or_else(|| CompareError::Format(format!("{what}.correlation_a: expected 6 rows")))?;
    let mut cov = Cov6::zeros();
    for (i, row) in rows.iter().enumerate() {
        let row = row
            .as_array()
            .filter(|a| a.len() == 6)
            .ok_or_else(|| CompareError::Format(format!("{what}.correlation_a[{i}]: expected 6 values")))?;
        for (j, x) in row.iter().enumerate() {
            let rho = if x.is_null() {
                0.0
            } else {
                let key = format!("{what}.correlation_a[{i}][{j}]");
                crate::validate::correlation(json_f64(x, &key)?, &key).map_err(CompareError::Format)?
            };
            cov[(i, j)] = rho * sd[i] * sd[j];
        }
    }
    for i in 0..6 {
        cov[(i, i)] = sd[i] * sd[i];
    }
    Ok(cov)
}

/// One position for [`relative_rows`]: label, pose, frame-A covariance, calibration columns.
type Entry<'a> = (String, Pose, Cov6, Option<&'a [[f64; 6]]>);

fn relative_rows(entries: &[Entry<'_>]) -> Result<Vec<RelativeRow>, CompareError> {
    let (_, p0, c0, g0) = &entries[0];
    entries[1..]
        .iter()
        .map(|(name, pk, ck, gk)| {
            let err = |error| CompareError::Relative {
                position: name.clone(),
                error,
            };
            let mut rel = relative_pose(p0, c0, pk, ck).map_err(err)?;
            if let (Some(g0), Some(gk)) = (g0, gk) {
                // The calibration's share is common: cov(P0, Pk) = Σ_s g0_s gk_sᵀ enters
                // D = P0⁻¹ ∘ Pk as J0 C0k Jkᵀ + Jk Ck0 J0ᵀ, and cancels where the motion
                // leaves the calibration's effect unchanged.
                let mut c0k = Cov6::zeros();
                for (a, b) in g0.iter().zip(gk.iter()) {
                    c0k += acv_core::nalgebra::Vector6::from(*a) * acv_core::nalgebra::Vector6::from(*b).transpose();
                }
                let (j0, jk) = acv_core::relative::relative_jacobians(p0, pk);
                let cross = j0 * c0k * jk.transpose();
                let cov = rel.cov + cross + cross.transpose();
                rel.cov = (cov + cov.transpose()) * 0.5;
            }
            let rep = rel.report().map_err(err)?;
            Ok(RelativeRow::from_report(name, &rep))
        })
        .collect()
}

/// Relative transforms (first position as reference) from measured poses.
pub fn relatives_from_poses(poses: &[PoseEntry]) -> Result<Vec<RelativeRow>, CompareError> {
    if poses.len() < 2 {
        return Err(CompareError::Positions("need at least two positions".into()));
    }
    let e: Vec<Entry<'_>> = poses
        .iter()
        .map(|p| {
            (
                p.position.clone(),
                p.pose,
                p.cov_a,
                p.calibration.as_ref().map(|(_, g)| g.as_slice()),
            )
        })
        .collect();
    relative_rows(&e)
}

/// One tracker reading of one nest.
#[derive(Clone, Debug, PartialEq)]
pub struct NestReading {
    /// Position label.
    pub position: String,
    /// Nest name (as in `system.toml`).
    pub nest: String,
    /// Centre in the tracker frame, mm.
    pub xyz_mm: [f64; 3],
    /// Expanded uncertainty (k = 2) per coordinate, µm.
    pub u_um: f64,
}

/// The nests CSV header.
pub const NESTS_HEADER: [&str; 6] = ["position", "nest", "x_mm", "y_mm", "z_mm", "u_um"];

/// Read a nests CSV.
pub fn read_nests_csv(text: &str) -> Result<Vec<NestReading>, CompareError> {
    let what = "nests";
    let mut out: Vec<NestReading> = Vec::new();
    for (line, f) in read_table(text, what, &NESTS_HEADER)? {
        let u = num(what, line, &f[5])?;
        if !(u > 0.0) {
            return Err(CompareError::Format(format!("{what}: line {line}: u_um must be > 0")));
        }
        let r = NestReading {
            position: f[0].clone(),
            nest: f[1].clone(),
            xyz_mm: [
                num(what, line, &f[2])?,
                num(what, line, &f[3])?,
                num(what, line, &f[4])?,
            ],
            u_um: u,
        };
        if out.iter().any(|o| o.position == r.position && o.nest == r.nest) {
            return Err(CompareError::Nests(format!(
                "nest {:?} twice at position {:?}",
                r.nest, r.position
            )));
        }
        out.push(r);
    }
    Ok(out)
}

/// Write a nests CSV (floats round-trip exactly).
pub fn write_nests_csv(readings: &[NestReading]) -> String {
    let mut s = NESTS_HEADER.join(",") + "\n";
    for r in readings {
        s += &format!(
            "{},{},{:?},{:?},{:?},{:?}\n",
            crate::csv_out::field(&r.position),
            crate::csv_out::field(&r.nest),
            r.xyz_mm[0],
            r.xyz_mm[1],
            r.xyz_mm[2],
            r.u_um
        );
    }
    s
}

/// Each position's artefact pose in the tracker frame from the nests (positions in order of
/// first appearance).
pub fn fit_positions(nests: &[Nest], readings: &[NestReading]) -> Result<Vec<(String, RigidFit)>, CompareError> {
    // Readings grouped by position in one pass (linear in the readings), positions in order.
    let mut positions: Vec<String> = Vec::new();
    let mut by_position: std::collections::HashMap<&str, Vec<&NestReading>> = std::collections::HashMap::new();
    for r in readings {
        let group = by_position.entry(r.position.as_str()).or_default();
        if group.is_empty() {
            positions.push(r.position.clone());
        }
        group.push(r);
    }
    let by_name: std::collections::HashMap<&str, &Nest> = nests.iter().map(|n| (n.name.as_str(), n)).collect();
    let mut out = Vec::new();
    for p in positions {
        let (mut x, mut y, mut s) = (Vec::new(), Vec::new(), Vec::new());
        for r in by_position[p.as_str()].iter().copied() {
            let n = by_name.get(r.nest.as_str()).ok_or_else(|| {
                CompareError::Nests(format!("position {p:?}: nest {:?} is not in the config", r.nest))
            })?;
            x.push(n.xyz_mm);
            y.push(r.xyz_mm);
            s.push(0.5 * r.u_um / UM_PER_MM);
        }
        if x.len() < 3 {
            return Err(CompareError::Nests(format!(
                "position {p:?}: {} nests, need at least 3",
                x.len()
            )));
        }
        let fit = fit_rigid(&x, &y, &s).map_err(|error| CompareError::Relative {
            position: p.clone(),
            error,
        })?;
        out.push((p, fit));
    }
    Ok(out)
}

/// The consistency of one position's rigid fit of the nests: its χ² on `3N − 6` degrees of
/// freedom, the worst nest, and whether a swap of two labels explains a failure.
#[derive(Clone, Debug, PartialEq)]
pub struct NestCheck {
    /// Position label.
    pub position: String,
    /// `χ² = Σ |y − R x − t|² / σ²` of the fit and its p-value.
    pub test: Chi2Test,
    /// The nest with the largest normalised residual.
    pub worst_nest: String,
    /// Its residual vector's length over its σ.
    pub worst_sigmas: f64,
    /// Its residual vector, µm (tracker frame).
    pub worst_residual_um: [f64; 3],
    /// When the fit fails: the two nests whose labels, swapped, make it pass (the labels are
    /// then most likely swapped in the nests file).
    pub swapped: Option<(String, String)>,
}

/// The rigid fit of `x` → `y` with `s` and the index and normalised length of the worst residual.
fn fit_with_worst(
    x: &[[f64; 3]],
    y: &[[f64; 3]],
    s: &[f64],
) -> Result<(RigidFit, usize, f64, [f64; 3]), RelativeError> {
    let fit = fit_rigid(x, y, s)?;
    let mut worst = (0, -1.0, [0.0; 3]);
    for (i, ((xi, yi), si)) in x.iter().zip(y).zip(s).enumerate() {
        let e = Vec3::from(*yi) - fit.pose.transform(&Vec3::from(*xi));
        let d = e.norm() / si;
        if d > worst.1 {
            worst = (i, d, [e.x * UM_PER_MM, e.y * UM_PER_MM, e.z * UM_PER_MM]);
        }
    }
    Ok((fit, worst.0, worst.1, worst.2))
}

/// Check every position's rigid fit of the nests at significance `alpha` (see [`NestCheck`]):
/// a nest reading off by more than its U, or two swapped labels, fail it.
pub fn nest_checks(nests: &[Nest], readings: &[NestReading], alpha: f64) -> Result<Vec<NestCheck>, CompareError> {
    let mut positions: Vec<String> = Vec::new();
    for r in readings {
        if !positions.contains(&r.position) {
            positions.push(r.position.clone());
        }
    }
    let mut out = Vec::new();
    for p in positions {
        let (mut x, mut y, mut s, mut names) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for r in readings.iter().filter(|r| r.position == p) {
            let n = nests.iter().find(|n| n.name == r.nest).ok_or_else(|| {
                CompareError::Nests(format!("position {p:?}: nest {:?} is not in the config", r.nest))
            })?;
            x.push(n.xyz_mm);
            y.push(r.xyz_mm);
            s.push(0.5 * r.u_um / UM_PER_MM);
            names.push(r.nest.clone());
        }
        let err = |error| CompareError::Relative {
            position: p.clone(),
            error,
        };
        let (fit, wi, wd, we) = fit_with_worst(&x, &y, &s).map_err(err)?;
        let dof = (3 * x.len()).saturating_sub(6);
        let test = Chi2Test::new(fit.chi2, dof);
        let mut swapped = None;
        if !test.passes(alpha) {
            'search: for i in 0..x.len() {
                for j in i + 1..x.len() {
                    let mut ys = y.clone();
                    ys.swap(i, j);
                    let mut ss = s.clone();
                    ss.swap(i, j);
                    if let Ok(f) = fit_rigid(&x, &ys, &ss)
                        && Chi2Test::new(f.chi2, dof).passes(alpha)
                    {
                        swapped = Some((names[i].clone(), names[j].clone()));
                        break 'search;
                    }
                }
            }
        }
        out.push(NestCheck {
            position: p,
            test,
            worst_nest: names[wi].clone(),
            worst_sigmas: wd,
            worst_residual_um: we,
            swapped,
        });
    }
    Ok(out)
}

/// The verdict of the tracker's nest fits: one test per position (systematic: a nest error or
/// a label is a bias, no scaling of U covers it); the top-level χ² is their sum.
pub fn nests_verdict(checks: &[NestCheck]) -> Verdict {
    let (chi2, dof) = checks
        .iter()
        .fold((0.0, 0), |(c, d), k| (c + k.test.chi2, d + k.test.dof));
    let mut tests = vec![NamedTest {
        name: "nests".into(),
        kind: TestKind::Systematic,
        test: Chi2Test::new(chi2, dof),
        summary: "all positions' rigid fits of the tracker nests together".into(),
        detail: json!({}),
    }];
    for k in checks {
        let labels = match &k.swapped {
            Some((a, b)) => format!("swapped {a} <-> {b}"),
            None if k.test.passes(DEFAULT_ALPHA) => "ok".into(),
            None => "no swap of two labels explains the fit".into(),
        };
        tests.push(NamedTest {
            name: format!("nests:{}", k.position),
            kind: TestKind::Systematic,
            test: k.test,
            summary: format!(
                "position {:?}: worst nest {} at {:.1} sigma ({:.1}, {:.1}, {:.1}) um; labels: {labels}",
                k.position,
                k.worst_nest,
                k.worst_sigmas,
                k.worst_residual_um[0],
                k.worst_residual_um[1],
                k.worst_residual_um[2]
            ),
            detail: json!({
                "position": k.position,
                "worst_nest": k.worst_nest,
                "worst_sigmas": crate::report::num(k.worst_sigmas),
                "worst_residual_um": k.worst_residual_um.map(crate::report::num),
                "labels": labels,
            }),
        });
    }
    Verdict {
        alpha: DEFAULT_ALPHA,
        tests,
        notes: Vec::new(),
    }
}

/// Reference relative transforms from tracker nest readings.
pub fn reference_from_nests(nests: &[Nest], readings: &[NestReading]) -> Result<Vec<RelativeRow>, CompareError> {
    let fits = fit_positions(nests, readings)?;
    if fits.len() < 2 {
        return Err(CompareError::Positions(
            "the nests file needs at least two positions".into(),
        ));
    }
    let e: Vec<Entry<'_>> = fits.into_iter().map(|(p, f)| (p, f.pose, f.cov, None)).collect();
    relative_rows(&e)
}

/// One position of the comparison.
#[derive(Clone, Debug, PartialEq)]
pub struct ComparisonRow {
    /// Position label.
    pub position: String,
    /// ACVISION's values (mm, arcsec).
    pub acv: [f64; 6],
    /// The reference's values.
    pub reference: [f64; 6],
    /// ACV − reference.
    pub diff: [f64; 6],
    /// ACVISION's U (k = 2): µm, arcsec.
    pub u_acv: [f64; 6],
    /// The reference's U (k = 2).
    pub u_ref: [f64; 6],
    /// `E_n` (NaN when both U are 0).
    pub e_n: [f64; 6],
}

/// Compare two lists of relative transforms position by position (same labels, same order).
pub fn compare(acv: &[RelativeRow], reference: &[RelativeRow]) -> Result<Vec<ComparisonRow>, CompareError> {
    let names = |r: &[RelativeRow]| r.iter().map(|x| x.position.clone()).collect::<Vec<_>>();
    if names(acv) != names(reference) {
        return Err(CompareError::Positions(format!(
            "ACVISION lists {:?}, the reference {:?}",
            names(acv),
            names(reference)
        )));
    }
    for (side, rows) in [("ACVISION", acv), ("reference", reference)] {
        for r in rows {
            if let Some(k) = (0..6).find(|&k| !r.value[k].is_finite() || !r.u_k2[k].is_finite()) {
                return Err(CompareError::Format(format!(
                    "{side} position {:?}: {} = {}, U = {}: not finite (an invalid covariance); refused rather than printed",
                    r.position, DOFS[k].0, r.value[k], r.u_k2[k]
                )));
            }
        }
    }
    Ok(acv
        .iter()
        .zip(reference)
        .map(|(a, r)| {
            let mut row = ComparisonRow {
                position: a.position.clone(),
                acv: a.value,
                reference: r.value,
                diff: [0.0; 6],
                u_acv: a.u_k2,
                u_ref: r.u_k2,
                e_n: [0.0; 6],
            };
            for k in 0..6 {
                row.diff[k] = a.value[k] - r.value[k];
                // U in µm for translations, values in mm.
                let scale = if k < 3 { 1.0 / UM_PER_MM } else { 1.0 };
                let u = (a.u_k2[k].powi(2) + r.u_k2[k].powi(2)).sqrt() * scale;
                row.e_n[k] = if u > 0.0 { row.diff[k].abs() / u } else { f64::NAN };
            }
            row
        })
        .collect())
}

/// The comparison CSV header (see the module docs).
pub fn comparison_header() -> Vec<String> {
    let mut h = vec!["position".to_string()];
    for g in ["acv", "ref", "diff"] {
        for (d, unit, _) in DOFS {
            h.push(format!("{g}_{d}_{unit}"));
        }
    }
    for g in ["u_acv", "u_ref"] {
        for (d, _, unit) in DOFS {
            h.push(format!("{g}_{d}_{unit}"));
        }
    }
    for (d, _, _) in DOFS {
        h.push(format!("en_{d}"));
    }
    h.push("nests_p_value".into());
    h.push("consistency".into());
    h
}

/// The comparison as CSV, without a nest-fit verdict (`--ref`): the two verdict columns
/// (`nests_p_value`, `consistency`) are empty.
pub fn comparison_csv(rows: &[ComparisonRow]) -> String {
    comparison_csv_with(rows, None)
}

/// The comparison as CSV with the verdict of the tracker's nest fits (`--ref-nests`, see
/// [`nests_verdict`]): per row the p-value of its position's rigid fit (`nests_p_value`) and the
/// verdict of the whole reference (`consistency`: `ok` or `inconsistent`; every row's relative
/// motion shares the first position's fit, so one failing fit makes every row suspect).
pub fn comparison_csv_with(rows: &[ComparisonRow], verdict: Option<&Verdict>) -> String {
    let mut s = comparison_header().join(",") + "\n";
    for r in rows {
        let mut f = vec![crate::csv_out::field(&r.position).into_owned()];
        for g in [&r.acv, &r.reference, &r.diff, &r.u_acv, &r.u_ref] {
            f.extend(g.iter().map(|v| format!("{v:?}")));
        }
        f.extend(
            r.e_n
                .iter()
                .map(|v| if v.is_finite() { format!("{v:?}") } else { String::new() }),
        );
        match verdict {
            Some(v) => {
                let name = format!("nests:{}", r.position);
                let p = v.tests.iter().find(|t| t.name == name).map(|t| t.test.p_value);
                f.push(
                    p.filter(|x| x.is_finite())
                        .map(|x| format!("{x:?}"))
                        .unwrap_or_default(),
                );
                f.push(if v.ok() { "ok" } else { "inconsistent" }.into());
            }
            None => f.extend([String::new(), String::new()]),
        }
        s += &(f.join(",") + "\n");
    }
    s
}

/// The comparison as JSON.
pub fn comparison_json(rows: &[ComparisonRow]) -> Value {
    let group = |v: &[f64; 6], u: bool| {
        let mut m = serde_json::Map::new();
        for (k, (d, vu, uu)) in DOFS.iter().enumerate() {
            let x = if v[k].is_finite() { json!(v[k]) } else { Value::Null };
            m.insert(format!("{d}_{}", if u { uu } else { vu }), x);
        }
        Value::Object(m)
    };
    let en = |v: &[f64; 6]| {
        let mut m = serde_json::Map::new();
        for (k, (d, _, _)) in DOFS.iter().enumerate() {
            m.insert(d.to_string(), if v[k].is_finite() { json!(v[k]) } else { Value::Null });
        }
        Value::Object(m)
    };
    json!({
        "rows": rows.iter().map(|r| json!({
            "position": r.position,
            "acv": group(&r.acv, false),
            "ref": group(&r.reference, false),
            "diff": group(&r.diff, false),
            "u_acv": group(&r.u_acv, true),
            "u_ref": group(&r.u_ref, true),
            "en": en(&r.e_n),
        })).collect::<Vec<_>>()
    })
}
