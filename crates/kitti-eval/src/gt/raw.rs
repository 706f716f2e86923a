//! Ground truth generated from KITTI raw: projected velodyne scans or annotated 16-bit maps,
//! frame by frame ([`raw_gt_frame`]) or for a whole split into an `export-gt` folder ([`export_gt`]).

use std::cell::RefCell;
use std::collections::HashMap;
use std::path::Path;

use rayon::prelude::*;

use super::export::write_gt_folder;
use super::{ExportSummary, GtFrame, GtOrigin, RawGtOptions};
use crate::calib::{camera_calib, CameraCalib};
use crate::error::{Error, Result};
use crate::png16;
use crate::progress::Progress;
use crate::split::{EvalSplit, SplitEntry};
use crate::velodyne::GtScratch;

crate::choice::choice_enum! {
    /// Where ground truth comes from when generated from KITTI raw.
    #[derive(Debug, Clone, Copy, PartialEq, Eq)]
    pub enum RawGtKind {
        /// Projected velodyne scans (the `eigen` split).
        Velodyne = "velodyne",
        /// Annotated 16-bit PNG maps (the `eigen_benchmark` split).
        Annotated = "annotated",
    }
}

impl RawGtKind {
    /// The ground truth an evaluation split reads from a KITTI raw root.
    pub(crate) fn of_eval_split(split: EvalSplit) -> RawGtKind {
        match split {
            EvalSplit::Eigen => RawGtKind::Velodyne,
            EvalSplit::EigenBenchmark => RawGtKind::Annotated,
        }
    }
}

/// Generates the ground truth of one split entry from KITTI raw.
pub(crate) fn raw_gt_frame(
    root: &Path,
    entry: &SplitEntry,
    options: &RawGtOptions,
    calib: Option<&CameraCalib>,
) -> Result<GtFrame> {
    match options.kind {
        RawGtKind::Velodyne => {
            let owned;
            let calib = match calib {
                Some(c) => c,
                None => {
                    owned = camera_calib(&root.join(entry.date()), entry.cam())?;
                    &owned
                }
            };
            // One set of projection buffers per thread, reused across frames (velodyne docs).
            thread_local! {
                static SCRATCH: RefCell<GtScratch> = RefCell::new(GtScratch::new());
            }
            SCRATCH.with(|s| {
                s.borrow_mut().read_gt_frame(
                    &entry.velodyne_path(root),
                    calib,
                    options.gt_depth,
                    options.legacy_sub2ind,
                )
            })
        }
        RawGtKind::Annotated => {
            let cands = entry.annotated_candidates(root, options.annotated_root.as_deref());
            let Some(path) = cands.iter().find(|p| p.is_file()) else {
                return Err(Error::NotFound {
                    path: cands[0].clone(),
                    hint: format!(
                        "; no annotated depth map for {} (looked in the raw tree and under {}/{{train,val}}; \
                         pass --annotated-root DIR for the KITTI depth tree)",
                        entry.label(),
                        options.annotated_root.as_deref().unwrap_or(&root.join("data_depth_annotated")).display()
                    ),
                });
            };
            let img = png16::read(path)?;
            Ok(GtFrame::from_dense(img.height, img.width, &png16::depth_from_png16(&img)))
        }
    }
}

pub(super) fn calibs_for(root: &Path, split: &[SplitEntry]) -> Result<HashMap<(String, u8), CameraCalib>> {
    let mut calibs = HashMap::new();
    for e in split {
        let key = (e.date().to_string(), e.cam());
        if let std::collections::hash_map::Entry::Vacant(slot) = calibs.entry(key) {
            slot.insert(camera_calib(&root.join(e.date()), e.cam())?);
        }
    }
    Ok(calibs)
}

/// Generates ground truth for every split line and writes an `export-gt` folder (format in the
/// module docs). Every file is written atomically (`crate::output_files`); `kitti_gt.json` last.
pub fn export_gt(root: &Path, split: &[SplitEntry], options: &RawGtOptions, out: &Path) -> Result<ExportSummary> {
    let calibs = if options.kind == RawGtKind::Velodyne { calibs_for(root, split)? } else { HashMap::new() };
    let progress = Progress::new(split.len(), true);
    let frames: Vec<Result<GtFrame>> = split
        .par_iter()
        .map(|e| {
            let f = raw_gt_frame(root, e, options, calibs.get(&(e.date().to_string(), e.cam())));
            progress.tick();
            f
        })
        .collect();
    let gts = frames.into_iter().collect::<Result<Vec<_>>>()?;
    let origin = GtOrigin::Raw(options.kind);
    let velodyne = options.kind == RawGtKind::Velodyne;
    let gt_depth = velodyne.then_some(options.gt_depth);
    write_gt_folder(out, &gts, Some(split), origin, gt_depth, options.legacy_sub2ind && velodyne)
}
