//! Input files: every reader of the crate opens its file here, so that something that is not a
//! regular file — a FIFO, a character device, a socket — given where a file is read is refused by
//! name instead of blocking the evaluation forever (opening a FIFO waits for a writer), and a
//! folder is named as one instead of failing with `EISDIR` halfway through a read.
//!
//! Symlinks are followed (a link to a regular file is a regular file).

use std::fs::File;
use std::io::Read;
use std::path::Path;

use crate::error::{Error, Result};

/// Opens `path` for reading once it is known to be a regular file.
pub(crate) fn open(path: &Path) -> Result<File> {
    let meta = std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
    if meta.is_dir() {
        return Err(Error::format(path, "is a folder; a file was expected here"));
    }
    if !meta.is_file() {
        return Err(Error::format(
            path,
            "is not a regular file (a FIFO, a device or a socket); inputs must be regular files",
        ));
    }
    File::open(path).map_err(|e| Error::io(path, e))
}

/// The whole content of the regular file `path` ([`open`]).
pub(crate) fn read(path: &Path) -> Result<Vec<u8>> {
    let mut file = open(path)?;
    let mut bytes = Vec::new();
    file.read_to_end(&mut bytes).map_err(|e| Error::io(path, e))?;
    Ok(bytes)
}
