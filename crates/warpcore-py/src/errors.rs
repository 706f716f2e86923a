//! The one place where Rust errors become Python exceptions, and the one GIL helper.

use std::sync::atomic::{AtomicBool, Ordering};

use pyo3::create_exception;
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;

/// Registers the exception types on the module.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add("ShapeError", py.get_type::<ShapeError>())?;
    m.add("InvalidValueError", py.get_type::<InvalidValueError>())?;
    Ok(())
}

/// Set in forked children (`os.register_at_fork`, see `python/warpcore/__init__.py`): rayon's
/// global pool, whose threads do not survive `fork`, must not be touched there, so every call
/// runs serially on the calling thread.
static SERIAL: AtomicBool = AtomicBool::new(false);

/// Switches batched calls between rayon (`false`, the default) and serial execution (`true`).
pub fn set_serial(serial: bool) {
    SERIAL.store(serial, Ordering::SeqCst);
}

/// Whether calls run serially.
pub fn is_serial() -> bool {
    SERIAL.load(Ordering::SeqCst)
}

/// The execution mode of a call: serial after fork, else parallel over the batch.
pub fn exec() -> warpcore::Exec {
    if is_serial() {
        warpcore::Exec::Serial
    } else {
        warpcore::Exec::Parallel
    }
}

/// Runs `f` with the GIL released, then turns a pending Ctrl-C into `KeyboardInterrupt` and a
/// Rust error into its Python exception. (Signals are seen when the compute returns: a call
/// takes milliseconds to seconds, so it is not interrupted half-way.)
///
/// A panic in `f` (a bug: every input error is a `Result`) becomes a `RuntimeError` naming it,
/// never pyo3's `PanicException`, which derives from `BaseException` and so escapes
/// `except Exception`.
pub fn compute<T, E, F>(py: Python<'_>, f: F) -> PyResult<T>
where
    T: Send,
    E: Send + Into<PyErr>,
    F: FnOnce() -> Result<T, E> + Send,
{
    // Unwind safety: `f` owns or borrows its inputs immutably; after a panic nothing it touched
    // is used again (the error is returned at once).
    let result = py.allow_threads(|| std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)));
    py.check_signals()?;
    match result {
        Ok(r) => r.map_err(Into::into),
        Err(payload) => Err(internal_error(payload.as_ref())),
    }
}

/// The `RuntimeError` of a caught panic, with its message.
fn internal_error(payload: &(dyn std::any::Any + Send)) -> PyErr {
    let msg = payload
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "unknown panic".to_string());
    PyRuntimeError::new_err(format!("internal error in warpcore (a bug; please report it): {msg}"))
}

// ---- warpcore errors (owned by the warpcore bindings) ----

create_exception!(
    warpcore,
    ShapeError,
    PyValueError,
    "An array has the wrong shape, is too small, or disagrees with another argument."
);
create_exception!(
    warpcore,
    InvalidValueError,
    PyValueError,
    "A scalar or matrix argument is outside its domain (e.g. a singular K)."
);

/// `warpcore::Error` → Python: every variant maps to a named `ValueError` subclass.
pub struct WarpError(pub warpcore::Error);

impl From<warpcore::Error> for WarpError {
    fn from(e: warpcore::Error) -> Self {
        WarpError(e)
    }
}

impl From<WarpError> for PyErr {
    fn from(e: WarpError) -> PyErr {
        use warpcore::Error as E;
        let msg = e.0.to_string();
        match e.0 {
            E::ShapeMismatch { .. } | E::BufferLength { .. } | E::TooSmall { .. } => ShapeError::new_err(msg),
            E::InvalidValue { .. } => InvalidValueError::new_err(msg),
        }
    }
}

// ---- kitti-eval errors (owned by the kitti bindings) ----

create_exception!(
    warpcore.kitti,
    KittiEvalError,
    PyValueError,
    "kitti-eval refused its input: a corrupt or mismatched file, a count or shape mismatch, NaN, or a frame without ground truth. The message names the file."
);

/// `kitti_eval::Error` → Python: missing files are `FileNotFoundError`, other I/O failures
/// `OSError`, everything else `KittiEvalError` (a `ValueError`).
pub struct KittiError(pub kitti_eval::Error);

impl From<kitti_eval::Error> for KittiError {
    fn from(e: kitti_eval::Error) -> Self {
        KittiError(e)
    }
}

impl From<KittiError> for PyErr {
    fn from(e: KittiError) -> PyErr {
        use kitti_eval::Error as E;
        let msg = e.0.to_string();
        match e.0 {
            E::NotFound { .. } => pyo3::exceptions::PyFileNotFoundError::new_err(msg),
            E::Io { .. } => pyo3::exceptions::PyOSError::new_err(msg),
            E::Format { .. } | E::Mismatch(_) | E::Invalid(_) | E::MaskSize { .. } | E::RegionsNeedSplit { .. } => {
                KittiEvalError::new_err(msg)
            }
        }
    }
}
