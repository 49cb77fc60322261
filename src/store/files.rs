//! Payload files: written to a temporary name, flushed to disk, then renamed into place, so a
//! file under `datasets/` or `policies/` is always complete.

use std::io::Write;
use std::path::Path;

use sha2::{Digest, Sha256};

use super::{file_error, StoreError};

/// Write `bytes` to `path` atomically (temp file, fsync, rename) and return its SHA-256 (hex).
pub fn write_atomically(path: &Path, bytes: &[u8]) -> Result<String, StoreError> {
    let tmp = path.with_extension("tmp");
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

/// Remove uploads a crash left half-written.
pub fn remove_stale_uploads(dir: &Path) -> Result<(), StoreError> {
    for entry in std::fs::read_dir(dir).map_err(file_error(dir))? {
        let path = entry.map_err(file_error(dir))?.path();
        if path.is_file() {
            std::fs::remove_file(&path).map_err(file_error(&path))?;
        }
    }
    Ok(())
}
