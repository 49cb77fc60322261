//! Payload files: written to a temporary name, flushed to disk, then renamed into place, so a
//! file under `datasets/` or `policies/` is always complete.

use std::io::Write;
use std::path::Path;

use sha2::{Digest, Sha256};

use super::{file_error, StoreError};

/// Write `bytes` to `path` atomically (temp file, fsync, rename) and return its SHA-256 (hex).
/// The temporary name is unique, so two writers of one path (a worker whose lease was taken
/// over and the job's new holder, both writing its checkpoint) never mix their bytes.
pub fn write_atomically(path: &Path, bytes: &[u8]) -> Result<String, StoreError> {
    let tmp = path.with_extension(format!("{}.tmp", uuid::Uuid::new_v4().simple()));
    let mut f = std::fs::File::create(&tmp).map_err(file_error(&tmp))?;
    f.write_all(bytes).map_err(file_error(&tmp))?;
    f.sync_all().map_err(file_error(&tmp))?;
    drop(f);
    std::fs::rename(&tmp, path).map_err(file_error(path))?;
    Ok(hex(&Sha256::digest(bytes)))
}

/// Lower-case hex of a digest.
pub fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// Whether the file at `path` was last modified at least `age` ago (a zero age: always; a file
/// whose time cannot be read counts as old).
pub fn is_older(path: &Path, age: std::time::Duration) -> bool {
    age.is_zero()
        || std::fs::metadata(path)
            .and_then(|m| m.modified())
            .map_or(true, |t| t.elapsed().is_ok_and(|e| e >= age))
}

/// Remove uploads a crash left half-written (those at least `min_age` old: on a shared payload
/// directory a younger one may be another server's upload in flight).
pub fn remove_stale_uploads(dir: &Path, min_age: std::time::Duration) -> Result<(), StoreError> {
    for entry in std::fs::read_dir(dir).map_err(file_error(dir))? {
        let path = entry.map_err(file_error(dir))?.path();
        if path.is_file() && is_older(&path, min_age) {
            std::fs::remove_file(&path).map_err(file_error(&path))?;
        }
    }
    Ok(())
}
