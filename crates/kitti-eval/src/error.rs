//! The one error type of the crate: every variant names the file (or frame) it is about.

use std::path::PathBuf;

/// Why an evaluation, a ground-truth export or a reader failed.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The operating system refused to read or write a file.
    #[error("{path}: {source}")]
    Io {
        /// File or folder concerned.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A required file is absent.
    #[error("{path}: file not found{hint}")]
    NotFound {
        /// The missing file.
        path: PathBuf,
        /// Extra advice (starts with "; " when present).
        hint: String,
    },
    /// A file exists but its content is not what the format requires.
    #[error("{path}: {message}")]
    Format {
        /// The offending file.
        path: PathBuf,
        /// What is wrong with it.
        message: String,
    },
    /// Inputs that are fine one by one but do not fit together: counts (predictions against
    /// ground-truth frames, poses against poses), shapes, a split against the ground-truth folder
    /// made for another, an option against what a ground-truth folder records.
    #[error("{what}: {why}")]
    Mismatch {
        /// What disagrees: the inputs with what each holds (`697 predictions vs 652 ground-truth
        /// frames (…)`), or the file whose content disagrees with another input.
        what: String,
        /// How they disagree, and what to do.
        why: String,
    },
    /// A value refused on its own: an option out of its range (`--threads 2000`) or not
    /// applicable to the input (`--gt-depth` with annotated maps), or one that makes the
    /// evaluation meaningless (NaN, a frame without ground truth).
    #[error("{what}: {why}")]
    Invalid {
        /// What is refused: the option with its value, the argument, the frame or the output.
        what: String,
        /// Why, and what to do instead.
        why: String,
    },
    /// A named option (`protocol`, `crop`, …; the Python binding's strings) given a name it does
    /// not have.
    #[error("{option} must be one of {choices}, got '{value}'")]
    UnknownChoice {
        /// The option (its Python keyword: `eval_split`).
        option: String,
        /// The name given.
        value: String,
        /// The names it has, quoted and comma-separated.
        choices: String,
    },
    /// A moving-object mask (`--regions`) whose size is not its ground-truth map's.
    #[error(
        "{path}: the moving-object mask of {frame} is {height_px}x{width_px} (HxW) but its ground truth is \
         {expected_height_px}x{expected_width_px}; a mask must have the size of the ground-truth map"
    )]
    MaskSize {
        /// The mask file.
        path: PathBuf,
        /// The split line it belongs to (`split line N (<drive> <frame> <side>)`).
        frame: String,
        /// Height of the ground-truth map, pixels.
        expected_height_px: usize,
        /// Width of the ground-truth map, pixels.
        expected_width_px: usize,
        /// Height of the mask, pixels.
        height_px: usize,
        /// Width of the mask, pixels.
        width_px: usize,
    },
    /// `--regions` with ground truth whose frames have no split line to find their masks by.
    #[error(
        "--regions {} needs --split: masks are found by split line \
         (<date>/<drive>/moving_0{{2|3}}/data/<frame:010>.png), and the ground truth ({gt_kind}) names no frames",
        regions_root.display()
    )]
    RegionsNeedSplit {
        /// The `--regions` root.
        regions_root: PathBuf,
        /// What the ground truth is (`npz`, `dense-maps`, …).
        gt_kind: &'static str,
    },
}

/// Result alias of the crate.
pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    /// A [`Error::Format`] for `path`.
    pub fn format(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        Error::Format { path: path.into(), message: message.into() }
    }

    /// Maps an I/O error on `path`, turning "not found" into [`Error::NotFound`].
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        let path = path.into();
        if source.kind() == std::io::ErrorKind::NotFound {
            Error::NotFound { path, hint: String::new() }
        } else {
            Error::Io { path, source }
        }
    }
}
