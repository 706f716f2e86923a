//! Ground-truth sources: the `export-gt` folder, dense per-frame maps, or a KITTI raw root
//! (generated on the fly), and the `export-gt` writer.
//!
//! # The `export-gt` folder (format `kitti-eval-gt` version 1)
//!
//! All arrays are plain little-endian `.npy` files (no pickle), loadable with `numpy.load`:
//!
//! ```text
//! GT/kitti_gt.json   {"format": "kitti-eval-gt", "version": 1, "n_frames": N, "n_pixels": P,
//!                     "source": "velodyne"|"annotated"|"npz", "gt_depth": "lidar"|"camera"|null,
//!                     "legacy_sub2ind": true|false|null}
//! GT/index.tsv       header + one line per frame: index, drive, frame, side, height, width, start, count
//! GT/offsets.npy     <i8 (N+1,)   frame i owns entries offsets[i] .. offsets[i+1]
//! GT/shapes.npy      <i8 (N, 2)   (height, width) of frame i
//! GT/pixels.npy      <u4 (total,) flat pixel index row*width + col, ascending within a frame
//! GT/depth.npy       <f4 (total,) depth in metres (> 0) at those pixels
//! ```
//!
//! Dense map of frame `i` in NumPy:
//! `gt = np.zeros(shapes[i], np.float32); gt.flat[pixels[o[i]:o[i+1]]] = depth[o[i]:o[i+1]]`.
//! Only pixels with depth > 0 are stored (LiDAR ground truth is about 5 % dense), so 697 frames
//! take about 100 MB and load in a fraction of a second.
//!
//! `source` `"npz"` marks a folder written by `convert-gt` from monodepth2's `gt_depths.npz`: the
//! maps record neither a split nor how they were made, so `drive`, `frame` and `side` are `-` in
//! `index.tsv`, and `gt_depth` and `legacy_sub2ind` are `null` (unknown).
//!
//! `kitti_gt.json` is validated in full on load: every field present, once, with its type; no
//! unknown field; the version this reader knows; counts equal to the folder's files. It records
//! how the ground truth was made, and that is what an evaluation uses: a ground-truth option
//! given explicitly ([`GtRequest`]) that disagrees with it is an error, never silently ignored.
//!
//! The module's parts: the data type of one frame's ground truth ([`GtFrame`], [`GtView`]) and
//! what a source records ([`GtOrigin`], [`GtInfo`]) here; the `export-gt` format (reader, writer,
//! `kitti_gt.json`) in `export.rs`; the sources an evaluation reads and the reconciliation of
//! ground-truth options with them in `source.rs`; generation from KITTI raw in `raw.rs`; and
//! `convert-gt` in `convert.rs`.

use std::path::PathBuf;

use crate::choice::Choice;
use crate::velodyne::GtDepth;

mod convert;
mod export;
pub mod frame;
mod raw;
mod source;

pub use convert::convert_gt;
pub(crate) use export::EXPORT_MARKER;
pub use export::{parse_export_meta, ExportMeta, ExportSummary, ExportedGt, EXPORT_VERSION};
pub use frame::{GtFrame, GtView};
pub use raw::{export_gt, RawGtKind};
pub use source::{read_dense_gt, GtRef, GtRequest, GtSource, RawGtOptions};

/// Where the ground truth of a folder or an evaluation comes from: `kitti_gt.json`'s `source`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GtOrigin {
    /// Generated from KITTI raw (velodyne scans or annotated maps).
    Raw(RawGtKind),
    /// Read from monodepth2's `gt_depths.npz` (`--gt gt_depths.npz`, or a `convert-gt` folder):
    /// the maps record no generation options.
    Npz,
}

impl GtOrigin {
    /// The name in `kitti_gt.json` and in reports: `velodyne`, `annotated` or `npz`.
    pub fn name(self) -> &'static str {
        match self {
            GtOrigin::Raw(k) => k.name(),
            GtOrigin::Npz => "npz",
        }
    }
}

pub(crate) const VELODYNE: GtOrigin = GtOrigin::Raw(RawGtKind::Velodyne);
pub(crate) const ANNOTATED: GtOrigin = GtOrigin::Raw(RawGtKind::Annotated);

/// What the ground truth of an evaluation is and how it was made; every report records it.
#[derive(Debug, Clone, PartialEq)]
pub struct GtInfo {
    /// `"export-gt"`, `"kitti-raw"`, `"npz"`, `"dense-maps"` or `"in-memory"`.
    pub kind: &'static str,
    /// The folder (or `.npz` file), when there is one.
    pub path: Option<PathBuf>,
    /// Velodyne scans, annotated maps or an npz; `None` when the source does not say (dense maps).
    pub source: Option<GtOrigin>,
    /// LiDAR or camera depth (velodyne ground truth only).
    pub gt_depth: Option<GtDepth>,
    /// The legacy duplicate key (velodyne ground truth only).
    pub legacy_sub2ind: Option<bool>,
}

impl GtInfo {
    /// `source=velodyne gt_depth=lidar legacy_sub2ind=false`, the form of the printed report.
    pub(crate) fn options_text(&self) -> String {
        let opt = |v: Option<&str>| v.unwrap_or("unknown").to_string();
        let mut s = format!("source={}", opt(self.source.map(GtOrigin::name)));
        if self.source != Some(ANNOTATED) {
            s.push_str(&format!(
                " gt_depth={} legacy_sub2ind={}",
                opt(self.gt_depth.map(GtDepth::name)),
                opt(self.legacy_sub2ind.map(|b| if b { "true" } else { "false" }))
            ));
        }
        s
    }
}
