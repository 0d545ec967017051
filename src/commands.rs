//! The commands whose work lives entirely in another module (`acv resect`, `config`, `camera`,
//! `compare`): each function here takes the parsed arguments, reads the files, calls that
//! module and returns the text for stdout or the one-line message for stderr. Here rather than
//! in `main.rs`, so that a test or another program can run a command without a process.

use std::path::Path;

use crate::camera_files::{self as cf, CameraFormat};
use crate::compare as cmp;
use crate::config::SystemConfig;

/// `acv resect CASE [--keep-inconsistent] [--refuse-nonlinear]`: the result object of the case
/// (see [`crate::resect`]). An inconsistent result is an error naming the failing test unless
/// `keep_inconsistent`; a result whose first-order covariance is not valid is reported with the
/// covering U unless `refuse_nonlinear` (then a `LinearisationInvalid` error).
pub fn resect(case: &Path, keep_inconsistent: bool, refuse_nonlinear: bool) -> Result<String, String> {
    let text = crate::limits::read_to_string(case).map_err(|e| format!("cannot read {}: {e}", case.display()))?;
    let c = crate::resect::parse_case(&text).map_err(|e| e.to_string())?;
    crate::validate::resect_case(&c).map_err(|m| format!("invalid case file: {m}"))?;
    // A failure says which input caused it when the inputs tell (see validate).
    let r = crate::resect::solve(&c).map_err(|e| {
        use acv_core::resection::ResectError as E;
        let fit_failed = matches!(
            e,
            crate::resect::ResectCliError::Resect(
                E::NotConverged { .. } | E::BadFit { .. } | E::DegenerateImage | E::PointBehindCamera
            )
        );
        match crate::validate::resect_failure_cause(&c).filter(|_| fit_failed) {
            Some(cause) => format!("{e}: {cause}"),
            None => e.to_string(),
        }
    })?;
    r.verdict
        .enforce(keep_inconsistent)
        .map_err(|m| crate::resect::ResectCliError::Inconsistent(m).to_string())?;
    crate::report::enforce_linearisation(&r.resection, refuse_nonlinear)
        .map_err(|m| crate::resect::ResectCliError::LinearisationInvalid(m).to_string())?;
    Ok(crate::report::resection_json(&r).to_string())
}

/// `acv config FILE`: the configuration as the instrument will use it (JSON).
pub fn config(file: &Path) -> Result<String, String> {
    SystemConfig::load(file)
        .map(|c| c.summary_json().to_string())
        .map_err(|e| format!("config: {e}"))
}

/// `acv camera import FILE [--format F]`: the `[camera]` section (TOML) of a camera file.
pub fn camera_import(file: &Path, format: Option<CameraFormat>) -> Result<String, String> {
    cf::read_camera_file(file, format)
        .map(|c| crate::config::camera_section_toml(&c).trim_end().to_string())
        .map_err(|e| format!("camera import: {e}"))
}

/// `acv camera export --config FILE --format F [--name N]`: the camera of a system.toml as
/// OpenCV or ROS YAML.
pub fn camera_export(config: &Path, format: CameraFormat, name: &str) -> Result<String, String> {
    SystemConfig::load(config)
        .map(|s| cf::write_camera(&s.camera, format, name).trim_end().to_string())
        .map_err(|e| format!("camera export: {e}"))
}

/// `acv compare`: the comparison as CSV (or JSON with `json`). `reference` is a relative CSV;
/// `ref_nests` with `config` are tracker nest readings and the system.toml naming the nests.
pub fn compare(
    acv: &Path,
    reference: Option<&Path>,
    ref_nests: Option<&Path>,
    config: Option<&Path>,
    json: bool,
    keep_inconsistent: bool,
) -> Result<String, String> {
    compare_inner(acv, reference, ref_nests, config, json, keep_inconsistent).map_err(|e| format!("compare: {e}"))
}

fn compare_inner(
    acv: &Path,
    reference: Option<&Path>,
    ref_nests: Option<&Path>,
    config: Option<&Path>,
    json: bool,
    keep_inconsistent: bool,
) -> Result<String, String> {
    let read = |p: &Path| crate::limits::read_to_string(p).map_err(|e| format!("Io: {}: {e}", p.display()));
    let text = read(acv)?;
    let acv_rows = if acv.extension().is_some_and(|e| e == "json") {
        cmp::relatives_from_poses(&cmp::read_poses_json(&text).map_err(|e| e.to_string())?)
    } else {
        cmp::read_relative_csv(&text, "acv")
    }
    .map_err(|e| e.to_string())?;
    let mut verdict = None;
    let ref_rows = match (reference, ref_nests, config) {
        (Some(r), _, _) => cmp::read_relative_csv(&read(r)?, "ref").map_err(|e| e.to_string())?,
        (None, Some(n), Some(c)) => {
            let cfg = SystemConfig::load(c).map_err(|e| e.to_string())?;
            if cfg.nests.is_empty() {
                return Err(format!("Nests: {} has no [[artefact.nests]]", c.display()));
            }
            let readings = cmp::read_nests_csv(&read(n)?).map_err(|e| e.to_string())?;
            let rows = cmp::reference_from_nests(&cfg.nests, &readings).map_err(|e| e.to_string())?;
            let checks = cmp::nest_checks(&cfg.nests, &readings, acv_core::consistency::DEFAULT_ALPHA)
                .map_err(|e| e.to_string())?;
            let v = cmp::nests_verdict(&checks);
            v.enforce(keep_inconsistent)?;
            verdict = Some(v);
            rows
        }
        _ => return Err("give --ref, or --ref-nests with --config".into()),
    };
    let rows = cmp::compare(&acv_rows, &ref_rows).map_err(|e| e.to_string())?;
    Ok(if json {
        let mut v = cmp::comparison_json(&rows);
        if let Some(verdict) = &verdict {
            v["consistency"] = verdict.json();
        }
        v.to_string()
    } else {
        cmp::comparison_csv_with(&rows, verdict.as_ref()).trim_end().to_string()
    })
}
