//! The evaluation protocol of one frame (`docs/design.md` "Evaluation", "Per frame"; spec
//! §6.1/§6.2): resize, mask, scale, median, clamp.

pub use crate::gt::{GtFrame, GtView};
use crate::metrics::{compute_errors, median, Metrics};
use crate::opencv_resize::{Coords, Resizer};

crate::choice::choice_enum! {
    /// What the prediction maps hold.
    #[derive(Debug, Clone, Copy, PartialEq, Eq)]
    pub enum PredKind {
        /// Disparity (monodepth2's `pred_disps.npy`): resized as disparity, depth = 1/disp.
        Disp = "disp",
        /// Depth (SfMLearner): resized as depth.
        Depth = "depth",
    }
}

crate::choice::choice_enum! {
    /// Image crop applied to the ground truth.
    #[derive(Debug, Clone, Copy, PartialEq, Eq)]
    pub enum Crop {
        /// Garg et al. (ECCV 2016), used by monodepth2 and SfMLearner.
        Garg = "garg",
        /// Eigen et al. (monodepth v1 `--eigen_crop`).
        Eigen = "eigen",
        /// The whole image.
        None = "none",
    }
}

/// Garg crop fractions `[r0, r1, c0, c1]` (truncated decimals of the references; do not "fix").
pub(crate) const GARG_CROP: [f64; 4] = [0.40810811, 0.99189189, 0.03594771, 0.96405229];
/// Eigen crop fractions `[r0, r1, c0, c1]`.
pub(crate) const EIGEN_CROP: [f64; 4] = [0.3324324, 0.91351351, 0.0359477, 0.96405229];

/// Half-open crop bounds `(r0, r1, c0, c1)` for an `h × w` image: `fraction · size` in f64,
/// truncated (NumPy `astype(np.int32)`), as spec §7.
pub(crate) fn crop_bounds(crop: Crop, h: usize, w: usize) -> (usize, usize, usize, usize) {
    let f = match crop {
        Crop::Garg => GARG_CROP,
        Crop::Eigen => EIGEN_CROP,
        Crop::None => return (0, h, 0, w),
    };
    let t = |frac: f64, size: usize| ((frac * size as f64) as usize).min(size);
    (t(f[0], h), t(f[1], h), t(f[2], w), t(f[3], w))
}

/// Which ground-truth pixels count.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum GtMask {
    /// `min < g < max` (both strict; the `eigen` split).
    Range {
        /// Lower bound, metres.
        min: f64,
        /// Upper bound, metres.
        max: f64,
    },
    /// `g > 0` only (monodepth2's `eigen_benchmark`: no upper bound).
    Positive,
}

/// The per-frame protocol, every preset resolved.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameProtocol {
    /// Disparity or depth input.
    pub pred_kind: PredKind,
    /// Crop of the ground truth.
    pub crop: Crop,
    /// Ground-truth mask.
    pub gt_mask: GtMask,
    /// Factor applied to the predicted depth before the median (1, or 5.4 for stereo).
    pub scale: f64,
    /// Per-image median scaling.
    pub median_scaling: bool,
    /// Clamp of the scaled prediction, metres.
    pub clamp_min: f64,
    /// Clamp of the scaled prediction, metres.
    pub clamp_max: f64,
    /// Resize coordinate precision.
    pub coords: Coords,
}

/// Result of one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameResult {
    /// The metrics.
    pub metrics: Metrics,
    /// Number of ground-truth pixels used.
    pub n_valid: usize,
    /// `median(g) / median(p)` when median scaling is on.
    pub ratio: Option<f64>,
}

/// Why a frame could not be evaluated.
#[derive(Debug, Clone, PartialEq)]
pub enum FrameError {
    /// No ground-truth pixel survives the crop and the mask.
    NoValidGt,
    /// The median-scaling ratio is not a positive finite number.
    BadRatio {
        /// median(g)
        median_gt: f64,
        /// median(p)
        median_pred: f64,
    },
}

impl std::fmt::Display for FrameError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            FrameError::NoValidGt => write!(f, "no valid ground-truth pixel inside the crop and depth range"),
            FrameError::BadRatio { median_gt, median_pred } => write!(
                f,
                "median scaling ratio is undefined (median gt {median_gt}, median predicted depth {median_pred}); \
                 are the predictions disparities given as --pred-kind depth or the reverse?"
            ),
        }
    }
}

/// The scored pixels of one frame: those inside the crop and the mask, with the prediction
/// scaled (fixed factor, then the median ratio of all of them) and clamped.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct ScaledFrame {
    /// Flat pixel indices `row·width + col` of the ground-truth map, ascending.
    pub(crate) pixels: Vec<u32>,
    /// Ground truth at those pixels, metres.
    pub(crate) gt: Vec<f64>,
    /// Scaled and clamped predicted depth at those pixels, metres.
    pub(crate) pred: Vec<f64>,
    /// `median(g) / median(p)` when median scaling is on.
    pub(crate) ratio: Option<f64>,
    /// When median scaling is off: `median(g) / median(p)` of the prediction as scored (after the
    /// fixed factor, before the clamp, where median scaling would have taken it), how far its
    /// metric scale is off (1 = right); `None` with median scaling or where it is not a positive
    /// finite number (a reported figure, never applied).
    pub(crate) scale_ratio: Option<f64>,
}

/// Evaluates one frame: `pred` is row-major `pred_h × pred_w` (finite), `gt` its ground truth.
pub fn evaluate_frame(
    gt: GtView<'_>,
    pred: &[f32],
    pred_h: usize,
    pred_w: usize,
    proto: &FrameProtocol,
) -> Result<FrameResult, FrameError> {
    scaled_frame(gt, pred, pred_h, pred_w, proto).map(|s| s.result())
}

impl ScaledFrame {
    /// The metrics over all the scored pixels.
    pub(crate) fn result(&self) -> FrameResult {
        FrameResult { metrics: compute_errors(&self.gt, &self.pred), n_valid: self.gt.len(), ratio: self.ratio }
    }
}

/// The protocol of [`evaluate_frame`] up to the metrics: resize, crop, mask, scale, median, clamp.
pub(crate) fn scaled_frame(
    gt: GtView<'_>,
    pred: &[f32],
    pred_h: usize,
    pred_w: usize,
    proto: &FrameProtocol,
) -> Result<ScaledFrame, FrameError> {
    let (h, w) = (gt.height, gt.width);
    let resizer = Resizer::new(pred_h, pred_w, h, w, proto.coords);
    let (r0, r1, c0, c1) = crop_bounds(proto.crop, h, w);
    let mut pixels = Vec::with_capacity(gt.pixels.len());
    let mut g = Vec::with_capacity(gt.pixels.len());
    let mut p = Vec::with_capacity(gt.pixels.len());
    for (&pix, &d) in gt.pixels.iter().zip(gt.depth) {
        let (row, col) = (pix as usize / w, pix as usize % w);
        if row < r0 || row >= r1 || col < c0 || col >= c1 {
            continue;
        }
        let keep = match proto.gt_mask {
            GtMask::Range { min, max } => (d as f64) > min && (d as f64) < max,
            GtMask::Positive => d > 0.0,
        };
        if !keep {
            continue;
        }
        let x = resizer.at(pred, row, col) as f64;
        let depth = match proto.pred_kind {
            PredKind::Disp => 1.0 / x,
            PredKind::Depth => x,
        };
        pixels.push(pix);
        g.push(d as f64);
        p.push(depth * proto.scale);
    }
    if g.is_empty() {
        return Err(FrameError::NoValidGt);
    }
    let median_gt = median(&mut g.clone());
    let median_pred = median(&mut p.clone());
    let ratio = median_gt / median_pred;
    let defined = ratio.is_finite() && ratio > 0.0;
    let (ratio, scale_ratio) = if proto.median_scaling {
        if !defined {
            return Err(FrameError::BadRatio { median_gt, median_pred });
        }
        for v in &mut p {
            *v *= ratio;
        }
        (Some(ratio), None)
    } else {
        // Only reported: an undefined ratio is not an error of an evaluation that does not use it.
        (None, defined.then_some(ratio))
    };
    for v in &mut p {
        // NaN cannot occur: predictions are checked finite and ≥ 0 before this point.
        *v = v.clamp(proto.clamp_min, proto.clamp_max);
    }
    Ok(ScaledFrame { pixels, gt: g, pred: p, ratio, scale_ratio })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crop_table_of_spec_section_7() {
        // Every KITTI image size with its Garg and Eigen bounds, copied from spec §7 (computed
        // there from the truncated decimal fractions; 370-px images give 366/43 on purpose).
        let rows = [
            (375, 1242, (153, 371, 44, 1197), (124, 342, 44, 1197)),
            (370, 1224, (151, 366, 43, 1180), (122, 337, 43, 1180)),
            (374, 1238, (152, 370, 44, 1193), (124, 341, 44, 1193)),
            (370, 1226, (151, 366, 44, 1181), (122, 337, 44, 1181)),
            (376, 1241, (153, 372, 44, 1196), (124, 343, 44, 1196)),
        ];
        for (h, w, garg, eigen) in rows {
            assert_eq!(crop_bounds(Crop::Garg, h, w), garg, "garg {h}x{w}");
            assert_eq!(crop_bounds(Crop::Eigen, h, w), eigen, "eigen {h}x{w}");
            assert_eq!(crop_bounds(Crop::None, h, w), (0, h, 0, w));
        }
        // Pixel counts of the Garg crop, also from §7.
        let (r0, r1, c0, c1) = crop_bounds(Crop::Garg, 375, 1242);
        assert_eq!((r1 - r0) * (c1 - c0), 251_354);
    }
}
