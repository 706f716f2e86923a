//! `kitti-eval`: the KITTI Eigen-split monocular depth evaluator (spec: `shared/specs/kitti-eval.md`).
//!
//! Ground truth from velodyne scans ([`velodyne`], spec §4.1) or annotated 16-bit maps
//! ([`png16`], §4.2) or monodepth2's `gt_depths.npz` ([`npz`], §4.3, through the restricted
//! [`pickle`] reader); split files ([`split`]); prediction readers ([`predictions`], [`npy`]);
//! the per-frame protocol ([`protocol`]: OpenCV-style resize, crops, masks, median scaling,
//! clamp) and metrics ([`metrics`], [`devkit`]); whole-split evaluation ([`evaluate`]); output
//! ([`report`], [`output`]: atomic, symlink- and device-safe files); camera trajectories
//! ([`pose`]: KITTI pose files, OXTS, snippet and Sim(3) ATE); and the command line ([`cli`]),
//! shared by the binary and the Python module.
#![deny(missing_docs)]

pub mod calib;
pub mod choice;
#[cfg(feature = "cli")]
pub mod cli;
pub mod devkit;
pub mod error;
pub mod evaluate;
pub mod gt;
pub mod metrics;
pub mod npy;
pub mod npz;
pub mod output;
pub mod pickle;
pub mod png16;
pub mod pose;
pub mod predictions;
mod progress;
pub mod protocol;
pub mod report;
pub mod resize;
pub mod split;
pub mod velodyne;

pub use error::{Error, Result};
