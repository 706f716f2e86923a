//! Bindings of the `warpcore` crate: the top-level functions of `warpcore._native`.
//!
//! Input arrays are borrowed zero-copy: they must be `numpy.ndarray` of dtype float32 and
//! C-contiguous (a non-contiguous array is a `ShapeError` saying so, rather than copied behind
//! the caller's back). Outputs are new float32 (bool for `valid`) C-contiguous arrays. Shapes are
//! checked by the core crate; its errors become `ShapeError` / `InvalidValueError` (both
//! `ValueError`s), a wrong dtype is a `TypeError` naming float32. Every exception is built in
//! `errors.rs`.

use numpy::{
    dtype, PyArray1, PyArrayDescrMethods, PyArrayDyn, PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArray,
    PyUntypedArrayMethods,
};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList, PyTuple};

use warpcore::View;

use crate::errors::{
    compute, exec, invalid_value, is_serial, not_borrowable, not_contiguous, set_serial, shape_error, wrong_type,
    WarpError,
};

/// Registers the warpcore functions at the top level of `m`.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(pose_vec_to_mat, m)?)?;
    m.add_function(wrap_pyfunction!(points_from_depth, m)?)?;
    m.add_function(wrap_pyfunction!(project, m)?)?;
    m.add_function(wrap_pyfunction!(inverse_warp, m)?)?;
    m.add_function(wrap_pyfunction!(forward_warp, m)?)?;
    m.add_function(wrap_pyfunction!(ssim, m)?)?;
    m.add_function(wrap_pyfunction!(photometric_error, m)?)?;
    m.add_function(wrap_pyfunction!(smoothness, m)?)?;
    m.add_function(wrap_pyfunction!(group_smoothness, m)?)?;
    m.add_function(wrap_pyfunction!(sqrt_sparsity, m)?)?;
    m.add_function(wrap_pyfunction!(resize_bilinear, m)?)?;
    m.add_function(wrap_pyfunction!(mean_normalize, m)?)?;
    m.add_function(wrap_pyfunction!(objective, m)?)?;
    m.add_function(wrap_pyfunction!(scale_invariant_log_loss, m)?)?;
    m.add_function(wrap_pyfunction!(supervised_objective, m)?)?;
    m.add_function(wrap_pyfunction!(_set_serial, m)?)?;
    m.add_function(wrap_pyfunction!(_is_serial, m)?)?;
    m.add("Z_MIN", warpcore::Z_MIN)?;
    m.add("GT_MIN_DEPTH", warpcore::GT_MIN_DEPTH)?;
    m.add("GT_MAX_DEPTH", warpcore::GT_MAX_DEPTH)?;
    Ok(())
}

/// Borrows `obj` as a C-contiguous float32 array, or explains why not.
fn borrow<'py>(name: &str, obj: &Bound<'py, PyAny>) -> PyResult<PyReadonlyArrayDyn<'py, f32>> {
    let py = obj.py();
    let untyped = obj.downcast::<PyUntypedArray>().map_err(|_| {
        let ty = obj.get_type().name().map(|n| n.to_string()).unwrap_or_else(|_| "?".to_string());
        wrong_type(format!("{name} must be a numpy.ndarray of dtype float32, got {ty}"))
    })?;
    let dt = untyped.dtype();
    if !dt.is_equiv_to(&dtype::<f32>(py)) {
        return Err(wrong_type(format!("{name} must have dtype float32, got {} (use .astype(np.float32))", dt.str()?)));
    }
    if !untyped.is_c_contiguous() {
        return Err(not_contiguous(name));
    }
    let arr = untyped.downcast::<PyArrayDyn<f32>>()?;
    arr.try_readonly().map_err(|e| not_borrowable(name, e))
}

/// A borrowed float32 input argument: the read-only array, its name (for messages) and shape.
/// Borrow every input first ([`Input::new`]), then take their [`View`]s for the compute.
struct Input<'py> {
    name: String,
    array: PyReadonlyArrayDyn<'py, f32>,
    shape: Vec<usize>,
}

impl<'py> Input<'py> {
    /// Borrows argument `name` (see [`borrow`] for what is checked).
    fn new(name: &str, obj: &Bound<'py, PyAny>) -> PyResult<Self> {
        let array = borrow(name, obj)?;
        let shape = array.shape().to_vec();
        Ok(Input { name: name.to_string(), array, shape })
    }

    /// An optional argument: `None` when absent or Python `None`.
    fn opt(name: &str, obj: Option<&Bound<'py, PyAny>>) -> PyResult<Option<Self>> {
        match obj {
            Some(o) if !o.is_none() => Ok(Some(Self::new(name, o)?)),
            _ => Ok(None),
        }
    }

    /// The data and shape (valid while the borrow lives).
    fn view(&self) -> PyResult<View<'_>> {
        let data = self.array.as_slice().map_err(|_| not_contiguous(&self.name))?;
        Ok(View { data, shape: &self.shape })
    }
}

/// [`Input::view`] of an optional input.
fn opt_view<'a>(input: &'a Option<Input<'_>>) -> PyResult<Option<View<'a>>> {
    input.as_ref().map(Input::view).transpose()
}

fn to_numpy<'py, T: numpy::Element>(py: Python<'py>, a: warpcore::Array<T>) -> PyResult<Bound<'py, PyArrayDyn<T>>> {
    PyArray1::from_vec(py, a.data).reshape(a.shape)
}

/// Pose vectors `(…, 6)` `(tx, ty, tz, rx, ry, rz)` → `T_src_tgt` `(…, 4, 4)`, `R = Rx·Ry·Rz`.
#[pyfunction]
fn pose_vec_to_mat<'py>(py: Python<'py>, vec: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
    let vec = Input::new("vec", vec)?;
    let vec = vec.view()?;
    let out = compute(py, || warpcore::pose_vec_to_mat(vec).map_err(WarpError))?;
    to_numpy(py, out)
}

/// Back-projects depth `(…, H, W)` with `K (…, 3, 3)` → points `(…, 3, H, W)`.
#[pyfunction]
#[pyo3(name = "points_from_depth", signature = (depth, K))]
#[allow(non_snake_case)]
fn points_from_depth<'py>(
    py: Python<'py>,
    depth: &Bound<'py, PyAny>,
    K: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
    let (depth, K) = (Input::new("depth", depth)?, Input::new("K", K)?);
    let (depth, K) = (depth.view()?, K.view()?);
    let ex = exec();
    let out = compute(py, || warpcore::points_from_depth(depth, K, ex).map_err(WarpError))?;
    to_numpy(py, out)
}

/// A string switch (`tau_form`, `tau_sparsity`, …) parsed by the core crate: a bad name is its
/// `InvalidValue` error (→ `InvalidValueError`), naming the switch and the allowed names.
fn option<T: std::str::FromStr<Err = warpcore::Error>>(s: &str) -> PyResult<T> {
    s.parse().map_err(|e| WarpError(e).into())
}

/// Projects every target pixel: `→ (u, v, z)`, each `(…, H, W)`.
#[pyfunction]
#[pyo3(signature = (depth, T_src_tgt, K, tau=None, tau_form="multiplicative"))]
#[allow(non_snake_case)]
fn project<'py>(
    py: Python<'py>,
    depth: &Bound<'py, PyAny>,
    T_src_tgt: &Bound<'py, PyAny>,
    K: &Bound<'py, PyAny>,
    tau: Option<&Bound<'py, PyAny>>,
    tau_form: &str,
) -> PyResult<Bound<'py, PyTuple>> {
    let tau_form: warpcore::TauForm = option(tau_form)?;
    let (depth, T_src_tgt, K) = (Input::new("depth", depth)?, Input::new("T_src_tgt", T_src_tgt)?, Input::new("K", K)?);
    let tau = Input::opt("tau", tau)?;
    let (depth, T_src_tgt, K, tau) = (depth.view()?, T_src_tgt.view()?, K.view()?, opt_view(&tau)?);
    let ex = exec();
    let p = compute(py, || warpcore::project(depth, T_src_tgt, K, tau, tau_form, ex).map_err(WarpError))?;
    PyTuple::new(py, [to_numpy(py, p.u)?, to_numpy(py, p.v)?, to_numpy(py, p.z)?])
}

/// Inverse warp: `→ (warped (…, C, H, W), valid (…, H, W) bool)`.
#[pyfunction]
#[pyo3(signature = (img_src, depth_tgt, T_src_tgt, K, tau=None, tau_form="multiplicative"))]
#[allow(non_snake_case)]
fn inverse_warp<'py>(
    py: Python<'py>,
    img_src: &Bound<'py, PyAny>,
    depth_tgt: &Bound<'py, PyAny>,
    T_src_tgt: &Bound<'py, PyAny>,
    K: &Bound<'py, PyAny>,
    tau: Option<&Bound<'py, PyAny>>,
    tau_form: &str,
) -> PyResult<Bound<'py, PyTuple>> {
    let tau_form: warpcore::TauForm = option(tau_form)?;
    let img_src = Input::new("img_src", img_src)?;
    let (depth_tgt, T_src_tgt, K) =
        (Input::new("depth_tgt", depth_tgt)?, Input::new("T_src_tgt", T_src_tgt)?, Input::new("K", K)?);
    let tau = Input::opt("tau", tau)?;
    let img_src = img_src.view()?;
    let (depth_tgt, T_src_tgt, K, tau) = (depth_tgt.view()?, T_src_tgt.view()?, K.view()?, opt_view(&tau)?);
    let ex = exec();
    let (warped, valid) =
        compute(py, || warpcore::inverse_warp(img_src, depth_tgt, T_src_tgt, K, tau, tau_form, ex).map_err(WarpError))?;
    let w = to_numpy(py, warped)?.into_any();
    let v = to_numpy(py, valid)?.into_any();
    PyTuple::new(py, [w, v])
}

/// Forward warp (splat): `→ (splat (…, C, H, W), weight (…, H, W))`.
#[pyfunction]
#[pyo3(signature = (img_tgt, depth_tgt, T_src_tgt, K, tau=None, z_temperature=None, tau_form="multiplicative"))]
#[allow(non_snake_case, clippy::too_many_arguments)]
fn forward_warp<'py>(
    py: Python<'py>,
    img_tgt: &Bound<'py, PyAny>,
    depth_tgt: &Bound<'py, PyAny>,
    T_src_tgt: &Bound<'py, PyAny>,
    K: &Bound<'py, PyAny>,
    tau: Option<&Bound<'py, PyAny>>,
    z_temperature: Option<f32>,
    tau_form: &str,
) -> PyResult<Bound<'py, PyTuple>> {
    let tau_form: warpcore::TauForm = option(tau_form)?;
    let img_tgt = Input::new("img_tgt", img_tgt)?;
    let (depth_tgt, T_src_tgt, K) =
        (Input::new("depth_tgt", depth_tgt)?, Input::new("T_src_tgt", T_src_tgt)?, Input::new("K", K)?);
    let tau = Input::opt("tau", tau)?;
    let img_tgt = img_tgt.view()?;
    let (depth_tgt, T_src_tgt, K, tau) = (depth_tgt.view()?, T_src_tgt.view()?, K.view()?, opt_view(&tau)?);
    let ex = exec();
    let (splat, weight) = compute(py, || {
        warpcore::forward_warp(img_tgt, depth_tgt, T_src_tgt, K, tau, tau_form, z_temperature, ex).map_err(WarpError)
    })?;
    PyTuple::new(py, [to_numpy(py, splat)?, to_numpy(py, weight)?])
}

/// SSIM map of `x`, `y` `(…, C, H, W)` → `(…, C, H, W)`.
#[pyfunction]
fn ssim<'py>(py: Python<'py>, x: &Bound<'py, PyAny>, y: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
    let (x, y) = (Input::new("x", x)?, Input::new("y", y)?);
    let (x, y) = (x.view()?, y.view()?);
    let ex = exec();
    let out = compute(py, || warpcore::ssim(x, y, ex).map_err(WarpError))?;
    to_numpy(py, out)
}

/// Photometric error `(…, C, H, W)` ×2 → `(…, H, W)`.
#[pyfunction]
#[pyo3(signature = (x, y, ssim_weight=warpcore::SSIM_WEIGHT))]
fn photometric_error<'py>(
    py: Python<'py>,
    x: &Bound<'py, PyAny>,
    y: &Bound<'py, PyAny>,
    ssim_weight: f32,
) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
    let (x, y) = (Input::new("x", x)?, Input::new("y", y)?);
    let (x, y) = (x.view()?, y.view()?);
    let ex = exec();
    let out = compute(py, || warpcore::photometric_error(x, y, ssim_weight, ex).map_err(WarpError))?;
    to_numpy(py, out)
}

/// Smoothness of `f (…, C, H, W)`: a float, or a float64 array `(…)` with batch dims.
#[pyfunction]
#[pyo3(signature = (f, beta=warpcore::SMOOTH_BETA))]
fn smoothness<'py>(py: Python<'py>, f: &Bound<'py, PyAny>, beta: f32) -> PyResult<Bound<'py, PyAny>> {
    let f = Input::new("f", f)?;
    let f = f.view()?;
    let ex = exec();
    let out = compute(py, || warpcore::smoothness(f, beta, ex).map_err(WarpError))?;
    per_sample(py, out)
}

/// One value per sample: a float for a single sample, else a float64 array of the batch shape.
fn per_sample<'py>(py: Python<'py>, out: warpcore::Array<f64>) -> PyResult<Bound<'py, PyAny>> {
    if out.shape.is_empty() {
        Ok(out.data[0].into_pyobject(py)?.into_any())
    } else {
        Ok(to_numpy(py, out)?.into_any())
    }
}

/// Total variation of the vector fields of `f (…, C, H, W)`, channels in groups of `group`:
/// a float, or a float64 array `(…)` with batch dims.
#[pyfunction]
#[pyo3(signature = (f, group=3))]
fn group_smoothness<'py>(py: Python<'py>, f: &Bound<'py, PyAny>, group: i64) -> PyResult<Bound<'py, PyAny>> {
    let group = positive("group", group)?;
    let f = Input::new("f", f)?;
    let f = f.view()?;
    let ex = exec();
    let out = compute(py, || warpcore::group_smoothness(f, group, ex).map_err(WarpError))?;
    per_sample(py, out)
}

/// Li et al. (2020)'s sqrt sparsity of `f (…, C, H, W)`: a float, or a float64 array `(…)`.
#[pyfunction]
fn sqrt_sparsity<'py>(py: Python<'py>, f: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>> {
    let f = Input::new("f", f)?;
    let f = f.view()?;
    let ex = exec();
    let out = compute(py, || warpcore::sqrt_sparsity(f, ex).map_err(WarpError))?;
    per_sample(py, out)
}

fn positive(name: &str, v: i64) -> PyResult<usize> {
    if v < 1 {
        return Err(invalid_value(format!("{name} must be a positive integer, got {v}")));
    }
    Ok(v as usize)
}

/// Bilinear resize of `x (…, H, W)` to `(…, height, width)` (`align_corners=False`).
#[pyfunction]
fn resize_bilinear<'py>(
    py: Python<'py>,
    x: &Bound<'py, PyAny>,
    height: i64,
    width: i64,
) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
    let (height, width) = (positive("height", height)?, positive("width", width)?);
    let x = Input::new("x", x)?;
    let x = x.view()?;
    let ex = exec();
    let out = compute(py, || warpcore::resize_bilinear(x, height, width, ex).map_err(WarpError))?;
    to_numpy(py, out)
}

/// `disp / mean(disp)` over the last two dims.
#[pyfunction]
fn mean_normalize<'py>(py: Python<'py>, disp: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
    let disp = Input::new("disp", disp)?;
    let disp = disp.view()?;
    let ex = exec();
    let out = compute(py, || warpcore::mean_normalize(disp, ex).map_err(WarpError))?;
    to_numpy(py, out)
}

/// Three arrays from a list/tuple argument, borrowed as `name[0]`, `name[1]`, `name[2]`.
fn three<'py>(name: &str, obj: &Bound<'py, PyAny>) -> PyResult<Vec<Input<'py>>> {
    let items: Vec<Bound<'py, PyAny>> = if let Ok(l) = obj.downcast::<PyList>() {
        l.iter().collect()
    } else if let Ok(t) = obj.downcast::<PyTuple>() {
        t.iter().collect()
    } else {
        let ty = obj.get_type().name().map(|n| n.to_string()).unwrap_or_default();
        return Err(shape_error(format!("{name} must be a list of 3 arrays (one per scale), got {ty}")));
    };
    if items.len() != 3 {
        return Err(shape_error(format!(
            "{name} must be a list of 3 arrays (one per scale), got {} items",
            items.len()
        )));
    }
    items.iter().enumerate().map(|(s, o)| Input::new(&format!("{name}[{s}]"), o)).collect()
}

/// The [`View`]s of the three inputs of [`three`].
fn views3<'a>(inputs: &'a [Input<'_>]) -> PyResult<[View<'a>; 3]> {
    Ok([inputs[0].view()?, inputs[1].view()?, inputs[2].view()?])
}

/// The per-sample objective of docs/design.md: a dict of floats.
#[pyfunction]
#[pyo3(signature = (img_tgt, img_srcs, disps, poses, taus, K, reduction="min", forward=true, z_temperature=None, automask=false, tau_weight=1.0, smooth_weight=1.0, tau_form="multiplicative", tau_sparsity="l1", tau_smoothness="paper", tau_gate=false, tau_gate_both=false))]
#[allow(non_snake_case, clippy::too_many_arguments)]
fn objective<'py>(
    py: Python<'py>,
    img_tgt: &Bound<'py, PyAny>,
    img_srcs: &Bound<'py, PyAny>,
    disps: &Bound<'py, PyAny>,
    poses: &Bound<'py, PyAny>,
    taus: Option<&Bound<'py, PyAny>>,
    K: &Bound<'py, PyAny>,
    reduction: &str,
    forward: bool,
    z_temperature: Option<f32>,
    automask: bool,
    tau_weight: f64,
    smooth_weight: f64,
    tau_form: &str,
    tau_sparsity: &str,
    tau_smoothness: &str,
    tau_gate: bool,
    tau_gate_both: bool,
) -> PyResult<Bound<'py, PyDict>> {
    let reduction = match reduction {
        "min" => warpcore::Reduction::Min,
        "avg" => warpcore::Reduction::Avg,
        other => return Err(invalid_value(format!("reduction must be 'min' or 'avg', got {other:?}"))),
    };
    let (tau_form, tau_sparsity, tau_smoothness) = (option(tau_form)?, option(tau_sparsity)?, option(tau_smoothness)?);
    let img_tgt = Input::new("img_tgt", img_tgt)?;
    let img_srcs = Input::new("img_srcs", img_srcs)?;
    let poses = Input::new("poses", poses)?;
    let K = Input::new("K", K)?;
    let disps = three("disps", disps)?;
    let taus = match taus {
        Some(t) if !t.is_none() => Some(three("taus", t)?),
        _ => None,
    };
    let input = warpcore::ObjectiveInput {
        img_tgt: img_tgt.view()?,
        img_srcs: img_srcs.view()?,
        disps: views3(&disps)?,
        poses: poses.view()?,
        taus: taus.as_deref().map(views3).transpose()?,
        k: K.view()?,
        reduction,
        forward,
        z_temperature,
        automask,
        tau_weight,
        smooth_weight,
        tau_form,
        tau_sparsity,
        tau_smoothness,
        tau_gate,
        tau_gate_both,
    };
    let ex = exec();
    let terms = compute(py, || warpcore::objective(&input, ex).map_err(WarpError))?;
    let out = PyDict::new(py);
    for (name, value) in terms.entries() {
        out.set_item(name, value)?;
    }
    Ok(out)
}

/// Scale-invariant log loss of `depth_pred` against `depth_gt` `(…, H, W)`: a float, or a float64
/// array `(…)` with batch dims.
#[pyfunction]
fn scale_invariant_log_loss<'py>(
    py: Python<'py>,
    depth_pred: &Bound<'py, PyAny>,
    depth_gt: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyAny>> {
    let (depth_pred, depth_gt) = (Input::new("depth_pred", depth_pred)?, Input::new("depth_gt", depth_gt)?);
    let (depth_pred, depth_gt) = (depth_pred.view()?, depth_gt.view()?);
    let ex = exec();
    let out = compute(py, || warpcore::scale_invariant_log_loss(depth_pred, depth_gt, ex).map_err(WarpError))?;
    if out.shape.is_empty() {
        Ok(out.data[0].into_pyobject(py)?.into_any())
    } else {
        Ok(to_numpy(py, out)?.into_any())
    }
}

/// The per-sample supervised objective (the ceiling): a dict of floats.
#[pyfunction]
fn supervised_objective<'py>(
    py: Python<'py>,
    disps: &Bound<'py, PyAny>,
    depth_gt: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyDict>> {
    let disps = three("disps", disps)?;
    let depth_gt = Input::new("depth_gt", depth_gt)?;
    let (disps, depth_gt) = (views3(&disps)?, depth_gt.view()?);
    let ex = exec();
    let terms = compute(py, || warpcore::supervised_objective(disps, depth_gt, ex).map_err(WarpError))?;
    let out = PyDict::new(py);
    for (name, value) in terms.entries() {
        out.set_item(name, value)?;
    }
    Ok(out)
}

/// Internal: switch serial execution on/off (set in forked children by `warpcore/__init__.py`).
#[pyfunction]
fn _set_serial(serial: bool) {
    set_serial(serial);
}

/// Internal: whether calls run serially (True in a forked child).
#[pyfunction]
fn _is_serial() -> bool {
    is_serial()
}
