//! Python bindings: the private module `warpcore._native`, behind `python/warpcore/`.
//!
//! Thin glue only: shape/dtype checks, the GIL released around compute, and errors mapped to
//! Python exceptions in one place (`errors.rs`). No maths lives here.

use pyo3::prelude::*;

mod errors;
mod kitti;
mod warp;

/// The export list is the public surface: `warp` functions at the top level, the evaluator
/// under `warpcore._native.kitti`.
#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    warp::register(m)?;
    let kitti_module = PyModule::new(m.py(), "kitti")?;
    kitti::register(&kitti_module)?;
    m.add_submodule(&kitti_module)?;
    errors::register(m)?;
    Ok(())
}
