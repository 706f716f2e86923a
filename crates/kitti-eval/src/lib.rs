//! `kitti-eval`: the KITTI Eigen-split monocular depth evaluator (protocol: `docs/design.md` "Evaluation").
//!
//! Ground truth from velodyne scans ([`velodyne`], spec §4.1) or annotated 16-bit maps
//! ([`png16`], §4.2) or monodepth2's `gt_depths.npz` ([`npz`], §4.3, through the restricted
//! `pickle` reader), and the ground-truth sources and folder format ([`gt`]); split files
//! ([`split`]); prediction readers ([`predictions`], [`npy`]); the per-frame protocol
//! ([`protocol`]: OpenCV-style resize ([`opencv_resize`]), crops, masks, median scaling, clamp)
//! and metrics ([`metrics`]); whole-split evaluation ([`mod@evaluate`]), and one evaluation run as
//! the command line and the Python module ask for it ([`request`]); metrics over moving and
//! static pixels from moving-object masks ([`regions`]); output ([`report_format`]; files are
//! written atomically and symlink- and device-safe by the private `output_files` module); camera
//! trajectories ([`pose`]: KITTI pose files, OXTS, snippet and Sim(3) ATE); the option names
//! ([`choice`]); and, with the default feature `cli`, the command line (`cli`), shared by the
//! binary and the Python module.
//!
//! The public surface is what the binary, the Python bindings (`crates/warpcore-py`) and the
//! integration tests use; everything else is `pub(crate)`.
//!
//! Libraries: `serde_json` for every JSON file, `tempfile` for atomic writes, `zip` for `.npz`,
//! `memmap2` + `bytemuck` for mapped prediction stacks, `thiserror` for [`Error`]. Two of the
//! field's crates are not used, on purpose:
//!
//! * `image` for PNG: it decodes PNG with the `png` crate, which [`png16`] calls directly, so it
//!   would add a layer, not a decoder. Reading the header first lets an 8-bit, RGB or palette
//!   file be refused by name (annotated depth must be 16-bit grey) before a pixel is decoded.
//! * `ndarray` (and `ndarray-npy` for `.npy`): maps are flat row-major `Vec<f32>` with their
//!   `(height, width)`, read row by row; why the `.npy` reader stays our own (duplicate header
//!   keys, f16 and f64 stacks without a second copy, pickled object arrays, messages that name
//!   the file) is at the top of [`npy`].
#![deny(missing_docs)]

pub mod calib;
pub mod choice;
#[cfg(feature = "cli")]
pub mod cli;
mod error;
pub mod evaluate;
pub mod gt;
mod input;
mod json_layout;
mod mat4;
pub mod metrics;
pub mod npy;
pub mod npz;
pub mod opencv_resize;
mod output_files;
mod pickle;
pub mod png16;
pub mod pose;
pub mod predictions;
mod progress;
pub mod protocol;
pub mod regions;
pub mod report_format;
pub mod request;
pub mod split;
pub mod velodyne;

pub use choice::{parse_choice, Choice};
pub use error::{Error, Result};
pub use evaluate::{evaluate, EvalOptions, EvalReport, Mode, Protocol};
pub use gt::{ExportedGt, GtSource};
pub use opencv_resize::Coords;
pub use predictions::Predictions;
pub use protocol::{Crop, PredKind};
pub use request::{EvalRequest, GtInput, PredInput};
pub use split::{read_split, EvalSplit};
pub use velodyne::GtDepth;
