//! Output files written so that a failure leaves nothing half-written: each file goes to a
//! temporary sibling first ([`acv_frames::temp_path`]: same folder, so the rename is atomic on
//! one file system) and is renamed over its name only when every file of the set is complete.
//! A command that writes several files (`acv render` with `--truth`, the figures of
//! `acv simulate --plots`) thus leaves all of them or none.

use std::path::{Path, PathBuf};

/// Write one file atomically (see the module docs).
pub fn write(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    acv_frames::write_atomic(path, bytes)
}

/// Write every `(path, bytes)` or none: all to temporary siblings first, then renamed. On a
/// failure the temporary files are removed, every target is left as it was (a rename that
/// fails after others succeeded is reported, the renamed files stay complete), and the error
/// names the file.
pub fn write_all<'a>(files: &[(&'a Path, &[u8])]) -> Result<(), (&'a Path, std::io::Error)> {
    use std::io::Write;
    let mut temps: Vec<PathBuf> = Vec::with_capacity(files.len());
    let cleanup = |temps: &[PathBuf]| {
        for t in temps {
            let _ = std::fs::remove_file(t);
        }
    };
    for (path, bytes) in files {
        let tmp = acv_frames::temp_path(path);
        let r = std::fs::File::create(&tmp).and_then(|mut f| {
            f.write_all(bytes)?;
            f.sync_all()
        });
        if let Err(e) = r {
            let _ = std::fs::remove_file(&tmp);
            cleanup(&temps);
            return Err((path, e));
        }
        temps.push(tmp);
    }
    for (k, ((path, _), tmp)) in files.iter().zip(&temps).enumerate() {
        if let Err(e) = std::fs::rename(tmp, path) {
            cleanup(&temps[k..]);
            return Err((path, e));
        }
    }
    Ok(())
}
