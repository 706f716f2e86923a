//! Region metrics (`eval --regions ROOT`): the seven metrics over the moving and the static
//! pixels of each frame, from per-frame moving-object masks.
//!
//! **Mask format.** For the split line `<date>/<drive> <frame> l|r`, a grayscale PNG (16-bit, or
//! 8-bit) at `ROOT/<date>/<drive>/moving_02/data/<frame:010>.png` (`moving_03` for `r`), the
//! size of the ground-truth map: the value is a moving-object instance id, 0 = static.
//! `sfmdepth synth` writes them beside `image_02/`.
//!
//! **Rows.** `moving` holds the valid ground-truth pixels (inside the crop and the depth range)
//! whose mask value is > 0, `static` those whose value is 0; the two split the pixels of the
//! all-pixel row. The frame's median-scaling ratio is computed **once**, on all its valid
//! pixels, exactly as without masks, and the same scaled and clamped prediction is scored in
//! every row: the all-pixel row stays comparable with published tables, and a region row says
//! how that same prediction does on those pixels (a ratio fitted to the movers alone would hide a
//! scale error on them).
//!
//! **Means.** A region's metrics are means over the frames with at least one valid pixel in the
//! region; the others are skipped and counted (`frames_skipped`). `pred_over_gt` is, per frame,
//! the median over the region's pixels of scaled prediction / ground truth, averaged over the same
//! frames: above 1, the region is predicted too far; below 1, too near.

use std::path::{Path, PathBuf};

use crate::error::{Error, Result};
use crate::metrics::{compute_errors, mean_metrics, median, Metrics};
use crate::protocol::ScaledFrame;
use crate::split::SplitEntry;

/// A region of the image: the pixels of moving objects, or the rest.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Region {
    /// Mask value > 0 (a moving-object instance).
    Moving,
    /// Mask value 0.
    Static,
}

impl Region {
    /// Both regions, in report order.
    pub const ALL: [Region; 2] = [Region::Moving, Region::Static];

    /// The name in reports (`moving`, `static`).
    pub fn name(self) -> &'static str {
        match self {
            Region::Moving => "moving",
            Region::Static => "static",
        }
    }

    /// Whether a pixel with mask value `id` belongs to the region.
    fn holds(self, id: u16) -> bool {
        match self {
            Region::Moving => id > 0,
            Region::Static => id == 0,
        }
    }

    fn index(self) -> usize {
        self as usize
    }
}

/// A moving-object mask: an instance id per pixel, row-major, 0 = static.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MovingMask {
    /// Height in pixels.
    pub height: usize,
    /// Width in pixels.
    pub width: usize,
    /// Instance ids, `height · width` of them.
    pub ids: Vec<u16>,
}

/// `ROOT/<date>/<drive>/moving_0{2|3}/data/<frame:010>.png`, the mask of split line `entry`.
pub fn mask_path(root: &Path, entry: &SplitEntry) -> PathBuf {
    root.join(&entry.drive).join(format!("moving_0{}/data", entry.cam())).join(format!("{:010}.png", entry.frame))
}

/// Reads the mask of split line `entry` under `root`, which must be `expected_height_px ×
/// expected_width_px` (its ground truth's size).
pub fn read_mask(
    root: &Path,
    entry: &SplitEntry,
    expected_height_px: usize,
    expected_width_px: usize,
) -> Result<MovingMask> {
    let path = mask_path(root, entry);
    let bytes = crate::input::read(&path).map_err(|e| match e {
        Error::NotFound { path, .. } => Error::NotFound {
            hint: format!(
                "; no moving-object mask for split line {} ({}); --regions ROOT reads \
                 ROOT/<date>/<drive>/moving_0{{2|3}}/data/<frame:010>.png for every split line",
                entry.line_no,
                entry.label()
            ),
            path,
        },
        e => e,
    })?;
    let img = crate::png16::decode_grey_8_or_16(
        &path,
        &bytes,
        "expected a 16-bit (or 8-bit) grayscale PNG (moving-object instance id, 0 = static)",
    )?;
    if (img.height, img.width) != (expected_height_px, expected_width_px) {
        return Err(Error::MaskSize {
            path,
            frame: format!("split line {} ({})", entry.line_no, entry.label()),
            expected_height_px,
            expected_width_px,
            height_px: img.height,
            width_px: img.width,
        });
    }
    Ok(MovingMask { height: img.height, width: img.width, ids: img.data })
}

/// One frame's metrics over one region.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RegionFrame {
    /// The seven metrics over the region's valid pixels.
    pub metrics: Metrics,
    /// Valid ground-truth pixels in the region (≥ 1).
    pub pixels: usize,
    /// Median over those pixels of scaled prediction / ground truth.
    pub pred_over_gt: f64,
}

/// One frame's regions; `None` where the frame has no valid pixel of that region.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FrameRegions {
    by_region: [Option<RegionFrame>; 2],
}

impl FrameRegions {
    /// The frame's result for `region` (`None`: no valid pixel there; the frame is skipped).
    pub fn get(&self, region: Region) -> Option<&RegionFrame> {
        self.by_region[region.index()].as_ref()
    }
}

/// Splits a frame's scored pixels (`scaled`: after the crop, the mask, the median ratio of all
/// its valid pixels and the clamp) by `mask`, whose size is the ground truth's.
pub(crate) fn frame_regions(scaled: &ScaledFrame, mask: &MovingMask) -> FrameRegions {
    let mut by_region = [None; 2];
    for region in Region::ALL {
        let (mut g, mut p) = (Vec::new(), Vec::new());
        for ((&pix, &gv), &pv) in scaled.pixels.iter().zip(&scaled.gt).zip(&scaled.pred) {
            if region.holds(mask.ids[pix as usize]) {
                g.push(gv);
                p.push(pv);
            }
        }
        if g.is_empty() {
            continue;
        }
        let mut pred_over_gt: Vec<f64> = p.iter().zip(&g).map(|(p, g)| p / g).collect();
        by_region[region.index()] = Some(RegionFrame {
            metrics: compute_errors(&g, &p),
            pixels: g.len(),
            pred_over_gt: median(&mut pred_over_gt),
        });
    }
    FrameRegions { by_region }
}

/// One region over the split.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RegionSummary {
    /// Mean over the frames with ≥ 1 valid pixel in the region (NaN when there is none).
    pub mean: Metrics,
    /// Frames averaged.
    pub frames: usize,
    /// Frames without a valid pixel in the region (left out of the means).
    pub frames_skipped: usize,
    /// Valid ground-truth pixels in the region, all frames together.
    pub pixels: usize,
    /// Mean over the averaged frames of the per-frame median of scaled prediction / ground truth.
    pub pred_over_gt: f64,
}

/// The region rows of an evaluation.
#[derive(Debug, Clone, PartialEq)]
pub struct RegionReport {
    /// The `--regions` root the masks were read from.
    pub root: PathBuf,
    by_region: [RegionSummary; 2],
}

impl RegionReport {
    /// The summary of `region`.
    pub fn get(&self, region: Region) -> &RegionSummary {
        &self.by_region[region.index()]
    }
}

/// Means of the per-frame results, in split order.
pub(crate) fn summarize<'a>(root: &Path, frames: impl Iterator<Item = &'a FrameRegions> + Clone) -> RegionReport {
    let by_region = Region::ALL.map(|region| {
        let used: Vec<&RegionFrame> = frames.clone().filter_map(|f| f.get(region)).collect();
        let per_frame: Vec<Metrics> = used.iter().map(|r| r.metrics).collect();
        let skipped = frames.clone().count() - used.len();
        RegionSummary {
            mean: mean_metrics(&per_frame),
            frames: used.len(),
            frames_skipped: skipped,
            pixels: used.iter().map(|r| r.pixels).sum(),
            pred_over_gt: used.iter().map(|r| r.pred_over_gt).sum::<f64>() / used.len() as f64,
        }
    });
    RegionReport { root: root.to_path_buf(), by_region }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gt::GtFrame;
    use crate::opencv_resize::Coords;
    use crate::protocol::{scaled_frame, Crop, FrameProtocol, GtMask, PredKind};

    fn proto() -> FrameProtocol {
        FrameProtocol {
            pred_kind: PredKind::Depth,
            crop: Crop::None,
            gt_mask: GtMask::Range { min: 1e-3, max: 80.0 },
            scale: 1.0,
            median_scaling: true,
            clamp_min: 1e-3,
            clamp_max: 80.0,
            coords: Coords::F32,
        }
    }

    #[test]
    fn one_frame_splits_exactly_with_the_all_pixel_ratio() {
        // 1×5 frame, GT (10, 10, 10, 20, 0) m, predicted depth (5, 5, 5, 20, 9); mask (0, 0, 3, 7, 1).
        // Pixel 4 has no GT, so its mask value (moving) is never looked at. The median ratio of
        // all 4 valid pixels is median(10, 10, 10, 20) / median(5, 5, 5, 20) = 10 / 5 = 2, so the
        // scaled prediction is (10, 10, 10, 40): static pixels 0, 1 are exact (every error 0,
        // pred/gt 1); moving pixels 2 (10 vs 10) and 3 (40 vs 20) give abs_rel (0 + 1)/2 = 0.5,
        // rmse sqrt((0 + 400)/2) = sqrt(200), a1 = 1/2 (ratio 2 fails every threshold), and
        // pred/gt median(1, 2) = 1.5. A ratio fitted to the movers alone (median(10, 20) /
        // median(5, 20) = 15 / 12.5 = 1.2) would give other numbers: the test pins "median once".
        let gt = GtFrame::from_dense(1, 5, &[10.0, 10.0, 10.0, 20.0, 0.0]);
        let scaled = scaled_frame(gt.view(), &[5.0, 5.0, 5.0, 20.0, 9.0], 1, 5, &proto()).unwrap();
        assert_eq!(scaled.ratio, Some(2.0));
        let mask = MovingMask { height: 1, width: 5, ids: vec![0, 0, 3, 7, 1] };
        let r = frame_regions(&scaled, &mask);
        let st = r.get(Region::Static).unwrap();
        assert_eq!((st.pixels, st.pred_over_gt), (2, 1.0));
        assert_eq!(st.metrics, Metrics { a1: 1.0, a2: 1.0, a3: 1.0, ..Metrics::default() });
        let mv = r.get(Region::Moving).unwrap();
        assert_eq!((mv.pixels, mv.pred_over_gt), (2, 1.5));
        assert_eq!(mv.metrics.abs_rel, 0.5);
        assert_eq!(mv.metrics.sq_rel, (400.0 / 20.0) / 2.0);
        assert_eq!(mv.metrics.rmse, 200f64.sqrt());
        assert_eq!(mv.metrics.rmse_log, (0.5f64.ln().powi(2) / 2.0).sqrt());
        assert_eq!((mv.metrics.a1, mv.metrics.a2, mv.metrics.a3), (0.5, 0.5, 0.5));
    }

    #[test]
    fn a_frame_without_movers_is_skipped_and_counted() {
        // Frame 0 has one moving pixel, frame 1 none: `moving` averages frame 0 alone (1 frame,
        // 1 skipped), `static` both frames; pixel counts add up over the frames used.
        let gt = GtFrame::from_dense(1, 3, &[10.0, 10.0, 10.0]);
        let scaled = scaled_frame(gt.view(), &[5.0, 5.0, 10.0], 1, 3, &proto()).unwrap();
        let with = frame_regions(&scaled, &MovingMask { height: 1, width: 3, ids: vec![0, 0, 2] });
        let without = frame_regions(&scaled, &MovingMask { height: 1, width: 3, ids: vec![0; 3] });
        assert!(without.get(Region::Moving).is_none());
        let report = summarize(Path::new("m"), [with, without].iter());
        let mv = report.get(Region::Moving);
        assert_eq!((mv.frames, mv.frames_skipped, mv.pixels), (1, 1, 1));
        // Ratio median(10, 10, 10)/median(5, 5, 10) = 2: the moving pixel is predicted 20 m for 10 m.
        assert_eq!((mv.mean.abs_rel, mv.pred_over_gt), (1.0, 2.0));
        let st = report.get(Region::Static);
        assert_eq!((st.frames, st.frames_skipped, st.pixels), (2, 0, 5));
    }

    #[test]
    fn a_region_with_no_frame_has_nan_means() {
        // No frame to average: the means are undefined (NaN, `null` in JSON), not 0.
        let report = summarize(Path::new("m"), [FrameRegions::default()].iter());
        let mv = report.get(Region::Moving);
        assert_eq!((mv.frames, mv.frames_skipped, mv.pixels), (0, 1, 0));
        assert!(mv.mean.abs_rel.is_nan() && mv.pred_over_gt.is_nan());
    }

    #[test]
    fn mask_path_follows_the_camera() {
        let e = SplitEntry { drive: "2011_09_26/2011_09_26_drive_0001_sync".into(), frame: 42, side: 'r', line_no: 1 };
        assert_eq!(
            mask_path(Path::new("/d"), &e),
            Path::new("/d/2011_09_26/2011_09_26_drive_0001_sync/moving_03/data/0000000042.png")
        );
    }
}
