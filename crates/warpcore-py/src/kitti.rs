//! Bindings of the `kitti-eval` crate: the submodule `warpcore._native.kitti`.
//!
//! Glue only: argument parsing, numpy ↔ `Vec`, the GIL released around compute (`compute`), and
//! `kitti_eval::Error` mapped in `errors.rs` (the binding's own refusals are `kitti_eval::Error`s
//! too, so every exception is built there). The Python facade is `python/warpcore/kitti.py`.

use std::path::PathBuf;

use numpy::{PyArray1, PyArrayMethods, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use kitti_eval::choice::{parse_choice, Choice};
use kitti_eval::evaluate::{EvalOptions, Mode, Protocol};
use kitti_eval::gt::{GtFrame, GtRequest};
use kitti_eval::opencv_resize::Coords;
use kitti_eval::pose::{pose_json, read_gt_poses, read_kitti_poses, GtFormat};
use kitti_eval::predictions::{PredFrame, Predictions};
use kitti_eval::protocol::{evaluate_frame, Crop, PredKind};
use kitti_eval::request::{EvalRequest, GtInput, PredInput};
use kitti_eval::velodyne::GtDepth;

use crate::errors::{compute, is_serial, kitti_not_contiguous, KittiError, KittiEvalError};

/// Registers the evaluator functions on the `kitti` submodule.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(run_cli, m)?)?;
    m.add_function(wrap_pyfunction!(gt_depth_from_velodyne, m)?)?;
    m.add_function(wrap_pyfunction!(gt_depth_from_png, m)?)?;
    m.add_function(wrap_pyfunction!(frame_metrics, m)?)?;
    m.add_function(wrap_pyfunction!(evaluate, m)?)?;
    m.add_function(wrap_pyfunction!(convert_gt, m)?)?;
    m.add_function(wrap_pyfunction!(evaluate_pose, m)?)?;
    m.add_function(wrap_pyfunction!(poses_from_oxts, m)?)?;
    m.add_function(wrap_pyfunction!(read_split, m)?)?;
    m.add_function(wrap_pyfunction!(rect_intrinsics, m)?)?;
    m.add("KittiEvalError", m.py().get_type::<KittiEvalError>())?;
    Ok(())
}

/// A refusal of the binding itself (`KittiEvalError`).
fn invalid(what: &str, why: &str) -> PyErr {
    KittiError(kitti_eval::Error::Invalid { what: what.into(), why: why.into() }).into()
}

/// A choice argument (`protocol`, `crop`, …) by the command line's names, or a `KittiEvalError`
/// listing them.
fn choice<T: Choice>(what: &str, s: &str) -> PyResult<T> {
    Ok(parse_choice(what, s).map_err(KittiError)?)
}

/// The evaluation options shared by `frame_metrics` and `evaluate`, from Python's strings.
/// `median` is Python's name for median scaling: `False` is the command line's `--no-median`,
/// `None` the preset's default, `True` (asking for it) an error with `mode='stereo'`.
#[allow(clippy::too_many_arguments)]
fn options(
    protocol: &str,
    pred_kind: Option<&str>,
    mode: &str,
    scale: Option<f64>,
    median: Option<bool>,
    crop: Option<&str>,
    min_depth: Option<f64>,
    max_depth: Option<f64>,
    resize_coords: &str,
) -> PyResult<EvalOptions> {
    let protocol: Protocol = choice("protocol", protocol)?;
    let pred_kind: Option<PredKind> = pred_kind.map(|k| choice("pred_kind", k)).transpose()?;
    let mode: Mode = choice("mode", mode)?;
    let crop: Option<Crop> = crop.map(|c| choice("crop", c)).transpose()?;
    let coords: Coords = choice("resize_coords", resize_coords)?;
    if median == Some(true) && mode == Mode::Stereo {
        return Err(invalid("median=True", "contradicts mode='stereo' (stereo disables median scaling)"));
    }
    Ok(EvalOptions {
        protocol,
        pred_kind,
        mode,
        scale,
        no_median: median == Some(false),
        crop,
        min_depth,
        max_depth,
        coords,
        ..EvalOptions::default()
    })
}

/// Runs the `kitti-eval` command line (`argv[0]` is the program name); returns the exit code.
#[pyfunction]
fn run_cli(py: Python<'_>, argv: Vec<String>) -> PyResult<i32> {
    compute(py, || Ok::<_, PyErr>(kitti_eval::cli::run(argv)))
}

/// Converts monodepth2's `gt_depths.npz` into an `export-gt` folder; returns `(n_frames, n_pixels)`.
#[pyfunction]
fn convert_gt(py: Python<'_>, npz: PathBuf, out: PathBuf) -> PyResult<(usize, usize)> {
    compute(py, || -> Result<_, KittiError> {
        let s = kitti_eval::gt::convert_gt(&npz, &out)?;
        Ok((s.n_frames, s.n_pixels))
    })
}

/// Scores a KITTI-format trajectory file against ground truth; returns the JSON of `kitti-eval pose --json`.
#[pyfunction]
#[pyo3(signature = (pred, gt, gt_format="kitti", calib=None))]
fn evaluate_pose(
    py: Python<'_>,
    pred: PathBuf,
    gt: PathBuf,
    gt_format: &str,
    calib: Option<PathBuf>,
) -> PyResult<String> {
    let format: GtFormat = choice("gt_format", gt_format)?;
    compute(py, move || -> Result<String, KittiError> {
        let gt_poses = read_gt_poses(&gt, format, calib.as_deref())?;
        let pred_poses = read_kitti_poses(&pred)?;
        let metrics = kitti_eval::pose::evaluate_pose(&gt_poses, &pred_poses)?;
        Ok(pose_json(&metrics, format))
    })
}

/// Camera-2 camera-to-world poses `(N, 4, 4)` float64 of a KITTI raw drive's OXTS, first = identity.
#[pyfunction]
#[pyo3(signature = (drive, calib=None))]
fn poses_from_oxts<'py>(py: Python<'py>, drive: PathBuf, calib: Option<PathBuf>) -> PyResult<Bound<'py, PyAny>> {
    let poses =
        compute(py, move || -> Result<_, KittiError> { Ok(read_gt_poses(&drive, GtFormat::Oxts, calib.as_deref())?) })?;
    let n = poses.len();
    let flat: Vec<f64> = poses.iter().flatten().flatten().copied().collect();
    Ok(PyArray1::from_vec(py, flat).reshape([n, 4, 4])?.into_any())
}

/// Ground truth `(H, W)` float32 of one velodyne scan (`docs/design.md` "Evaluation"; spec §4.1).
#[pyfunction]
#[pyo3(signature = (velo_path, calib_dir, cam=2, gt_depth="lidar", legacy_sub2ind=false))]
fn gt_depth_from_velodyne<'py>(
    py: Python<'py>,
    velo_path: PathBuf,
    calib_dir: PathBuf,
    cam: u8,
    gt_depth: &str,
    legacy_sub2ind: bool,
) -> PyResult<Bound<'py, PyAny>> {
    let gt_depth = choice::<GtDepth>("gt_depth", gt_depth)?;
    let (map, h, w) = compute(py, || -> Result<_, KittiError> {
        let calib = kitti_eval::calib::camera_calib(&calib_dir, cam)?;
        let mut scratch = kitti_eval::velodyne::GtScratch::new();
        let map = scratch.read_gt_frame(&velo_path, &calib, gt_depth, legacy_sub2ind)?.to_dense();
        Ok((map, calib.height, calib.width))
    })?;
    Ok(PyArray1::from_vec(py, map).reshape([h, w])?.into_any())
}

/// Depth `(H, W)` float32 of a KITTI 16-bit PNG (value / 256, 0 = none).
#[pyfunction]
fn gt_depth_from_png<'py>(py: Python<'py>, path: PathBuf) -> PyResult<Bound<'py, PyAny>> {
    let img = compute(py, || -> Result<_, KittiError> { Ok(kitti_eval::png16::read(&path)?) })?;
    let depth = kitti_eval::png16::depth_from_png16(&img);
    Ok(PyArray1::from_vec(py, depth).reshape([img.height, img.width])?.into_any())
}

fn frame_of(name: &str, a: &PyReadonlyArray2<'_, f32>) -> PyResult<(usize, usize, Vec<f32>)> {
    let shape = a.shape();
    let data = a.as_slice().map_err(|_| kitti_not_contiguous(name))?.to_vec();
    Ok((shape[0], shape[1], data))
}

fn result_dict<'py>(py: Python<'py>, r: &kitti_eval::protocol::FrameResult) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    for (name, v) in kitti_eval::metrics::METRIC_NAMES.iter().zip(r.metrics.to_array()) {
        d.set_item(name, v)?;
    }
    d.set_item("n_valid", r.n_valid)?;
    d.set_item("ratio", r.ratio)?;
    Ok(d)
}

/// The protocol on one frame: dense `gt (H, W)` metres (0 = none), `pred (h, w)`.
#[pyfunction]
#[pyo3(signature = (gt, pred, protocol="monodepth2", eval_split="eigen", pred_kind=None, mode="mono", scale=None,
                    median=None, crop=None, min_depth=None, max_depth=None, resize_coords="f32"))]
#[allow(clippy::too_many_arguments)]
fn frame_metrics<'py>(
    py: Python<'py>,
    gt: PyReadonlyArray2<'py, f32>,
    pred: PyReadonlyArray2<'py, f32>,
    protocol: &str,
    eval_split: &str,
    pred_kind: Option<&str>,
    mode: &str,
    scale: Option<f64>,
    median: Option<bool>,
    crop: Option<&str>,
    min_depth: Option<f64>,
    max_depth: Option<f64>,
    resize_coords: &str,
) -> PyResult<Bound<'py, PyDict>> {
    let opts = EvalOptions {
        eval_split: choice("eval_split", eval_split)?,
        ..options(protocol, pred_kind, mode, scale, median, crop, min_depth, max_depth, resize_coords)?
    };
    let (gh, gw, gdata) = frame_of("gt", &gt)?;
    let (ph, pw, pdata) = frame_of("pred", &pred)?;
    let result = compute(py, || -> Result<_, KittiError> {
        let proto = opts.resolve()?;
        let frames = Predictions::Frames(vec![PredFrame { height: ph, width: pw, data: pdata }]);
        let (pf, _) = frames.frame(0, "pred")?;
        let gt = GtFrame::from_dense(gh, gw, &gdata);
        Ok(evaluate_frame(gt.view(), &pf.data, pf.height, pf.width, &proto)
            .map_err(|e| kitti_eval::Error::Invalid { what: "frame".into(), why: e.to_string() })?)
    })?;
    result_dict(py, &result)
}

fn frames_from_list(name: &str, list: Vec<PyReadonlyArray2<'_, f32>>) -> PyResult<Vec<PredFrame>> {
    list.iter()
        .enumerate()
        .map(|(i, a)| {
            let (height, width, data) = frame_of(&format!("{name}[{i}]"), a)?;
            Ok(PredFrame { height, width, data })
        })
        .collect()
}

/// Evaluates a split; returns the JSON document of `kitti-eval eval --json`.
///
/// `pred_path` / `gt_path` name files or folders as on the command line; `pred_frames` /
/// `gt_frames` give the maps directly (lists of 2-D float32 arrays); `regions` is `--regions`.
#[pyfunction]
#[pyo3(signature = (pred_path=None, pred_frames=None, gt_path=None, gt_frames=None, split=None, protocol="monodepth2",
                    eval_split=None, pred_kind=None, mode="mono", scale=None, median=None, crop=None,
                    min_depth=None, max_depth=None, resize_coords="f32", eigen_to_benchmark=false, threads=0,
                    gt_depth=None, legacy_sub2ind=None, annotated_root=None, regions=None))]
#[allow(clippy::too_many_arguments)]
fn evaluate(
    py: Python<'_>,
    pred_path: Option<PathBuf>,
    pred_frames: Option<Vec<PyReadonlyArray2<'_, f32>>>,
    gt_path: Option<PathBuf>,
    gt_frames: Option<Vec<PyReadonlyArray2<'_, f32>>>,
    split: Option<PathBuf>,
    protocol: &str,
    eval_split: Option<&str>,
    pred_kind: Option<&str>,
    mode: &str,
    scale: Option<f64>,
    median: Option<bool>,
    crop: Option<&str>,
    min_depth: Option<f64>,
    max_depth: Option<f64>,
    resize_coords: &str,
    eigen_to_benchmark: bool,
    threads: usize,
    gt_depth: Option<&str>,
    legacy_sub2ind: Option<bool>,
    annotated_root: Option<PathBuf>,
    regions: Option<PathBuf>,
) -> PyResult<String> {
    let mut options = options(protocol, pred_kind, mode, scale, median, crop, min_depth, max_depth, resize_coords)?;
    options.eigen_to_benchmark = eigen_to_benchmark;
    options.regions = regions;
    kitti_eval::evaluate::check_threads(threads).map_err(KittiError)?;
    // rayon's threads do not survive fork: a forked child evaluates serially.
    options.threads = if is_serial() { 1 } else { threads };
    // Options not given (None) are the ground-truth folder's, or the defaults.
    let ground_truth = GtRequest {
        eval_split: eval_split.map(|s| choice("eval_split", s)).transpose()?,
        gt_depth: gt_depth.map(|d| choice::<GtDepth>("gt_depth", d)).transpose()?,
        legacy_sub2ind,
        annotated_root,
    };
    let pred = match (pred_path, pred_frames) {
        (Some(p), None) => PredInput::Path(p),
        (None, Some(l)) => PredInput::Frames(frames_from_list("pred", l)?),
        _ => return Err(invalid("pred_path, pred_frames", "give exactly one")),
    };
    let gt = match (gt_path, gt_frames) {
        (Some(p), None) => GtInput::Path(p),
        (None, Some(l)) => GtInput::Frames(
            frames_from_list("gt", l)?.into_iter().map(|f| GtFrame::from_dense(f.height, f.width, &f.data)).collect(),
        ),
        _ => return Err(invalid("gt_path, gt_frames", "give exactly one")),
    };
    let request = EvalRequest { pred, gt, split, options, ground_truth, outputs: Vec::new() };
    compute(py, move || -> Result<String, KittiError> { Ok(kitti_eval::report_format::json(&request.run()?)) })
}

/// `(width, height)` in pixels.
type ImageSize = (usize, usize);

/// One split line as Python sees it: `(drive, frame, side, line_no)`.
type SplitRow = (String, u32, char, usize);

/// A split file's entries as `(drive, frame, side, line_no)`: the parser `kitti-eval` uses, so
/// training, prediction and evaluation accept and refuse the same lines.
#[pyfunction]
fn read_split(py: Python<'_>, path: PathBuf) -> PyResult<Vec<SplitRow>> {
    compute(py, move || -> Result<_, KittiError> {
        let entries = kitti_eval::split::read_split(&path)?;
        Ok(entries.into_iter().map(|e| (e.drive, e.frame, e.side, e.line_no)).collect())
    })
}

/// `(K as 9 row-major floats, (width, height) or None)` of camera `cam` from
/// `calib_cam_to_cam.txt` (`P_rect_0c`, `S_rect_0c`).
#[pyfunction]
#[pyo3(signature = (path, cam=2))]
fn rect_intrinsics(py: Python<'_>, path: PathBuf, cam: u8) -> PyResult<(Vec<f64>, Option<ImageSize>)> {
    compute(py, move || -> Result<_, KittiError> {
        let r = kitti_eval::calib::rect_intrinsics(&path, cam)?;
        Ok((r.k.to_vec(), r.size))
    })
}
