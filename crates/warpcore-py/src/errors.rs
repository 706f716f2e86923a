//! The one place where Rust errors become Python exceptions, and the one GIL helper.

use pyo3::prelude::*;

/// Registers the exception types on the module.
pub fn register(_m: &Bound<'_, PyModule>) -> PyResult<()> {
    Ok(())
}

// ---- warpcore errors (owned by the warpcore bindings) ----

// ---- kitti-eval errors (owned by the kitti bindings) ----
