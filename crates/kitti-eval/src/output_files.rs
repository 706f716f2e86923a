//! Output files (`--json`, `--per-image`, the `export-gt` folder), written so that a failure never
//! leaves a half-written or destroyed file behind.
//!
//! * A regular file (new or existing) is written atomically: a temporary file in the folder of
//!   the final file (`tempfile`), flushed and fsynced, then renamed over it. A new file gets the
//!   user's umask (mode `0666 & !umask`, like `>` in a shell), a replaced one keeps its mode.
//! * A symlink is followed: its final target is written (atomically, in the target's folder) and
//!   the link is kept. A dangling link creates its target.
//! * A character or block device or a FIFO (`/dev/null`, `/dev/stdout`, a named pipe) is never
//!   renamed over: the bytes are written through it, and a write error such as `ENOSPC` from
//!   `/dev/full` is reported with the path. A path under `/dev` or `/proc` that leads to a
//!   regular file (`/dev/stdout` redirected to a file) is appended to, not replaced: replacing it
//!   would detach the shell's redirection.
//! * A directory or a socket is refused.
//!
//! A command with several outputs [`stage`]s them all first and then [`Staged::commit`]s them, so
//! an error while writing any of them leaves none (only what went through a device or FIFO
//! cannot be taken back).

use std::fs::{File, OpenOptions, Permissions};
use std::io::{BufWriter, Write};
use std::os::unix::fs::{FileTypeExt, PermissionsExt};
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};

/// Symlinks followed before giving up (Linux's own limit is 40).
const MAX_LINK_HOPS: usize = 40;

/// An output written to a temporary file (or through a device) and not yet in place.
#[derive(Debug)]
#[must_use = "a staged output is discarded unless committed"]
pub struct Staged {
    /// The path as given, for messages.
    path: PathBuf,
    /// Where the file goes (symlinks resolved).
    target: PathBuf,
    /// The temporary file, `None` when the bytes already went through a device or FIFO.
    temp: Option<tempfile::NamedTempFile>,
}

impl Staged {
    /// Moves the file into place (a rename in its folder), then fsyncs the folder.
    pub fn commit(self) -> Result<()> {
        let Some(temp) = self.temp else { return Ok(()) };
        temp.persist(&self.target).map_err(|e| Error::io(&self.path, e.error))?;
        // The rename is durable once the folder is synced; a folder that cannot be synced (some
        // network file systems) still has the file.
        if let Some(dir) = folder_of(&self.target).and_then(|d| File::open(d).ok()) {
            let _ = dir.sync_all();
        }
        Ok(())
    }
}

/// What a path names once symlinks are followed.
enum Target {
    /// A regular file (or nothing yet): written atomically at `path`; `mode` of an existing file.
    Regular { path: PathBuf, mode: Option<u32> },
    /// A character or block device or a FIFO (or `/dev/stdout` and the like): written through,
    /// appending when it is a regular file.
    Special { append: bool },
}

fn folder_of(path: &Path) -> Option<&Path> {
    match path.parent() {
        Some(p) if p.as_os_str().is_empty() => Some(Path::new(".")),
        other => other,
    }
}

/// Follows the symlink chain starting at `path` (also a dangling one) to the path it ends at.
fn follow_links(path: &Path) -> Result<PathBuf> {
    let mut p = path.to_path_buf();
    for _ in 0..MAX_LINK_HOPS {
        match std::fs::symlink_metadata(&p) {
            Ok(m) if m.file_type().is_symlink() => {
                let link = std::fs::read_link(&p).map_err(|e| Error::io(path, e))?;
                p = if link.is_absolute() { link } else { folder_of(&p).unwrap_or(Path::new(".")).join(link) };
            }
            _ => return Ok(p),
        }
    }
    Err(Error::format(path, format!("more than {MAX_LINK_HOPS} levels of symbolic links; cannot write the output")))
}

fn resolve(path: &Path) -> Result<Target> {
    let magic = path.starts_with("/dev") || path.starts_with("/proc");
    match std::fs::metadata(path) {
        Ok(m) if m.is_file() && magic => Ok(Target::Special { append: true }),
        Ok(m) if m.is_file() => {
            Ok(Target::Regular { path: follow_links(path)?, mode: Some(m.permissions().mode() & 0o7777) })
        }
        Ok(m) if m.is_dir() => Err(Error::format(path, "is a directory; the output must be a file name")),
        Ok(m) => {
            let t = m.file_type();
            if t.is_char_device() || t.is_block_device() || t.is_fifo() {
                Ok(Target::Special { append: false })
            } else {
                Err(Error::format(path, "is a socket or another special file that cannot hold the output"))
            }
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            Ok(Target::Regular { path: follow_links(path)?, mode: None })
        }
        Err(e) => Err(Error::io(path, e)),
    }
}

/// Writes the output at `path` with `fill` into a temporary file (or through a device or FIFO)
/// and returns it staged; nothing is in place until [`Staged::commit`]. On error nothing is left.
pub fn stage(path: &Path, fill: impl FnOnce(&mut dyn Write) -> std::io::Result<()>) -> Result<Staged> {
    if path.as_os_str().is_empty() {
        return Err(Error::Invalid { what: "an output path".into(), why: "empty".into() });
    }
    match resolve(path)? {
        Target::Special { append } => {
            // No create, no truncate: the device or FIFO is written as it is.
            let file = OpenOptions::new().write(true).append(append).open(path).map_err(|e| Error::io(path, e))?;
            let mut w = BufWriter::with_capacity(1 << 16, file);
            fill(&mut w).and_then(|_| w.flush()).map_err(|e| Error::io(path, e))?;
            Ok(Staged { path: path.to_path_buf(), target: path.to_path_buf(), temp: None })
        }
        Target::Regular { path: target, mode } => {
            let dir = folder_of(&target).unwrap_or(Path::new("."));
            let Some(name) = target.file_name() else {
                return Err(Error::format(path, "does not name a file"));
            };
            let prefix = format!(".{}.", name.to_string_lossy());
            // open(2) applies the umask to 0666, as for any new file; a replaced file's mode is
            // restored below (fchmod is not masked).
            let mut temp = tempfile::Builder::new()
                .prefix(&prefix)
                .suffix(".tmp")
                .permissions(Permissions::from_mode(0o666))
                .tempfile_in(dir)
                .map_err(|e| match e.kind() {
                    std::io::ErrorKind::NotFound => Error::NotFound {
                        path: dir.to_path_buf(),
                        hint: format!("; the folder of the output {} does not exist", path.display()),
                    },
                    _ => Error::io(path, e),
                })?;
            let res = (|| {
                if let Some(mode) = mode {
                    temp.as_file().set_permissions(Permissions::from_mode(mode))?;
                }
                let mut w = BufWriter::with_capacity(1 << 16, temp.as_file_mut());
                fill(&mut w)?;
                w.flush()?;
                drop(w);
                temp.as_file().sync_all()
            })();
            // On error `temp` is dropped here, which deletes the temporary file.
            res.map_err(|e| Error::io(path, e))?;
            Ok(Staged { path: path.to_path_buf(), target, temp: Some(temp) })
        }
    }
}

/// Writes `bytes` to `path` ([`stage`] then [`Staged::commit`]); the command line's single outputs.
#[cfg(feature = "cli")]
pub fn write_file(path: &Path, bytes: &[u8]) -> Result<()> {
    stage(path, |w| w.write_all(bytes))?.commit()
}

/// Commits staged outputs in order (the last one is the one whose presence marks success).
pub fn commit_all(staged: impl IntoIterator<Item = Staged>) -> Result<()> {
    staged.into_iter().try_for_each(Staged::commit)
}

/// Where an output lands, for comparing it with the inputs and the other outputs: `None` for a
/// device or FIFO (written through, so two outputs or an input may share it), else the absolute
/// path of the regular file after symlinks, with its (device, inode) when it exists.
fn landing(path: &Path) -> Result<Option<Landing>> {
    use std::os::unix::fs::MetadataExt;

    let target = follow_links(path)?;
    match std::fs::metadata(&target) {
        Ok(m) if !m.is_file() && !m.is_dir() => Ok(None),
        Ok(m) => Ok(Some(Landing { path: absolute(&target), id: Some((m.dev(), m.ino())) })),
        Err(_) => Ok(Some(Landing { path: absolute(&target), id: None })),
    }
}

/// A file's identity: (device, inode).
type FileId = (u64, u64);

/// Where an output lands: the absolute path of the regular file after symlinks, with its
/// identity when it exists.
struct Landing {
    path: PathBuf,
    id: Option<FileId>,
}

/// `path` made absolute with its folder's symlinks resolved (the folder may not exist yet).
fn absolute(path: &Path) -> PathBuf {
    let dir = folder_of(path).unwrap_or(Path::new("."));
    match (std::fs::canonicalize(dir), path.file_name()) {
        (Ok(d), Some(name)) => d.join(name),
        _ => std::path::absolute(path).unwrap_or_else(|_| path.to_path_buf()),
    }
}

/// Refuses, before anything is computed or written, outputs that would destroy an input or each
/// other: two outputs on one file (the second would replace the first), an output that is one of
/// `input_files`, or one inside one of `input_folders` (folders read as a whole: a prediction
/// folder, a ground-truth folder). Devices and FIFOs are exempt (they are written through).
pub fn check_outputs(
    outputs: &[(&str, &Path)],
    input_files: &[(&str, &Path)],
    input_folders: &[(&str, &Path)],
) -> Result<()> {
    use std::os::unix::fs::MetadataExt;

    let mut seen: Vec<(&str, &Path, Landing)> = Vec::new();
    for &(flag, path) in outputs {
        let Some(here) = landing(path)? else { continue };
        let (abs, id) = (&here.path, here.id);
        if let Some((other, other_path, _)) =
            seen.iter().find(|(_, _, l)| l.path == *abs || (id.is_some() && l.id == id))
        {
            return Err(Error::Invalid {
                what: format!("{flag} {} and {other} {} are the same file", path.display(), other_path.display()),
                why: "the second output would replace the first; give each its own path".into(),
            });
        }
        if let Some(id) = id {
            for &(iflag, input) in input_files {
                let same = std::fs::metadata(input).is_ok_and(|m| (m.dev(), m.ino()) == id);
                if same {
                    return Err(Error::Invalid {
                        what: format!("{flag} {} is the input {iflag} {}", path.display(), input.display()),
                        why: "writing it would destroy the input; write the output elsewhere".into(),
                    });
                }
            }
        }
        for &(iflag, folder) in input_folders {
            if let Ok(dir) = std::fs::canonicalize(folder) {
                if abs.starts_with(&dir) {
                    return Err(Error::Invalid {
                        what: format!(
                            "{flag} {} is inside the input folder {iflag} {}",
                            path.display(),
                            folder.display()
                        ),
                        why: "it could replace a file the evaluation reads; write the output outside it".into(),
                    });
                }
            }
        }
        seen.push((flag, path, here));
    }
    Ok(())
}
