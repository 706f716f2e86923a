//! The one place where Rust errors become Python exceptions, and the one GIL helper.
//!
//! `warp.rs` and `kitti.rs` build no exception themselves: a core crate's error goes through
//! [`WarpError`] / [`KittiError`], and the binding's own refusals (an array that is not
//! C-contiguous, an integer out of range, a switch with an unknown name) through the functions
//! below, each of which names the exception class it raises.

use std::sync::atomic::{AtomicBool, Ordering};

use pyo3::create_exception;
use pyo3::exceptions::{PyRuntimeError, PyTypeError, PyValueError};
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

/// The message of an array argument `name` that is not C-contiguous.
fn contiguous_message(name: &str) -> String {
    format!("{name} must be C-contiguous; use np.ascontiguousarray({name})")
}

/// A warpcore array argument that is not C-contiguous: [`ShapeError`] (its layout is refused, as
/// a shape is; nothing is copied behind the caller's back).
pub fn not_contiguous(name: &str) -> PyErr {
    ShapeError::new_err(contiguous_message(name))
}

/// A warpcore array argument of the wrong type (not an `ndarray`, not float32): a `TypeError`.
pub fn wrong_type(message: String) -> PyErr {
    PyTypeError::new_err(message)
}

/// A warpcore array argument that numpy will not lend (another borrow is writing it): a `ValueError`.
pub fn not_borrowable(name: &str, why: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(format!("{name} cannot be borrowed: {why}"))
}

/// A warpcore argument that is not the arrays the function takes (`disps` not a list of three
/// arrays): [`ShapeError`].
pub fn shape_error(message: String) -> PyErr {
    ShapeError::new_err(message)
}

/// A warpcore scalar or switch argument outside its domain (`height` < 1, an unknown
/// `reduction`): [`InvalidValueError`].
pub fn invalid_value(message: String) -> PyErr {
    InvalidValueError::new_err(message)
}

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

/// A kitti-eval array argument (a ground-truth or prediction map) that is not C-contiguous:
/// [`KittiEvalError`] (the facade `warpcore.kitti` makes its maps contiguous; this is for direct
/// calls of `warpcore._native.kitti`).
pub fn kitti_not_contiguous(name: &str) -> PyErr {
    KittiEvalError::new_err(contiguous_message(name))
}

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
            E::Format { .. }
            | E::Mismatch { .. }
            | E::Invalid { .. }
            | E::UnknownChoice { .. }
            | E::MaskSize { .. }
            | E::RegionsNeedSplit { .. } => KittiEvalError::new_err(msg),
        }
    }
}
