//! Evaluation of a whole split: presets, pairing by index, parallel frames, summary.

use std::path::PathBuf;

use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::gt::{GtInfo, GtSource};
use crate::metrics::{mean_metrics, median, std_population, Metrics};
use crate::opencv_resize::Coords;
use crate::predictions::Predictions;
use crate::progress::Progress;
use crate::protocol::{scaled_frame, Crop, FrameProtocol, FrameResult, GtMask, PredKind};
use crate::regions::{frame_regions, read_mask, summarize, FrameRegions, RegionReport};
use crate::split::{eigen_to_benchmark_ids, EvalSplit, SplitEntry, EIGEN_BENCHMARK_LEN, EIGEN_LEN};

crate::choice::choice_enum! {
    /// Reference evaluator whose defaults apply.
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
    pub enum Protocol {
        /// monodepth2 `evaluate_depth.py` (disparity input, resized as disparity).
        Monodepth2 = "monodepth2" [default],
        /// SfMLearner `kitti_eval/eval_depth.py` (depth input, resized as depth); the paper's evaluator.
        Sfmlearner = "sfmlearner",
    }
}

crate::choice::choice_enum! {
    /// Mono (median scaling) or stereo (×5.4, no median).
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
    pub enum Mode {
        /// Per-image median scaling.
        Mono = "mono" [default],
        /// monodepth2's stereo factor 5.4, no median scaling.
        Stereo = "stereo",
    }
}

/// monodepth2's `STEREO_SCALE_FACTOR`: its stereo models train with a 0.1 baseline against KITTI's 0.54 m.
pub(crate) const STEREO_SCALE_FACTOR: f64 = 5.4;
/// Default lower depth bound, metres (monodepth2 `MIN_DEPTH`).
pub(crate) const MIN_DEPTH: f64 = 1e-3;
/// Default upper depth bound, metres (monodepth2 `MAX_DEPTH`).
pub(crate) const MAX_DEPTH: f64 = 80.0;
/// Most worker threads `--threads` may ask for. Frames are independent and a few hundred at most,
/// so more threads than this is a typo (`--threads 100000` used to spawn them all).
pub const MAX_THREADS: usize = 1024;

/// Refuses `--threads` above [`MAX_THREADS`] (0 = one per core).
pub fn check_threads(requested: usize) -> Result<()> {
    if requested > MAX_THREADS {
        return Err(Error::Invalid {
            what: format!("--threads {requested}"),
            why: format!("more than the limit of {MAX_THREADS} worker threads (0 = one per core)"),
        });
    }
    Ok(())
}

/// The worker threads for `n_items` independent items: `requested` (0 = one per core), never
/// more than there are items; an error above [`MAX_THREADS`].
pub(crate) fn worker_threads(requested: usize, n_items: usize) -> Result<usize> {
    check_threads(requested)?;
    let base = if requested == 0 { std::thread::available_parallelism().map_or(1, |n| n.get()) } else { requested };
    Ok(base.min(n_items).max(1))
}

/// Runs `f` on a pool of `threads` workers (its parallel iterators use exactly those).
pub(crate) fn with_pool<T: Send>(threads: usize, f: impl FnOnce() -> T + Send) -> Result<T> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| Error::Invalid { what: format!("cannot start {threads} threads"), why: e.to_string() })?;
    Ok(pool.install(f))
}

/// Options of an evaluation; `None` means "the preset's default".
#[derive(Debug, Clone, PartialEq, Default)]
pub struct EvalOptions {
    /// Preset.
    pub protocol: Protocol,
    /// Split whose masks apply.
    pub eval_split: EvalSplit,
    /// Input kind (monodepth2: disp, sfmlearner: depth).
    pub pred_kind: Option<PredKind>,
    /// Mono or stereo.
    pub mode: Mode,
    /// Fixed factor on the predicted depth (stereo: 5.4).
    pub scale: Option<f64>,
    /// Disable per-image median scaling.
    pub no_median: bool,
    /// Crop (eigen: Garg; monodepth2 eigen_benchmark: none).
    pub crop: Option<Crop>,
    /// Lower depth bound (mask and clamp).
    pub min_depth: Option<f64>,
    /// Upper depth bound (mask and clamp).
    pub max_depth: Option<f64>,
    /// Resize coordinate precision.
    pub coords: Coords,
    /// Select the 652 eigen_benchmark frames out of 697 Eigen predictions.
    pub eigen_to_benchmark: bool,
    /// Worker threads (0 = all cores; at most [`MAX_THREADS`], never more than frames).
    pub threads: usize,
    /// Progress on stderr (only drawn when stderr is a terminal).
    pub progress: bool,
    /// Root of the moving-object masks: also report the metrics over moving and static pixels
    /// ([`crate::regions`]; needs split lines).
    pub regions: Option<PathBuf>,
}

impl EvalOptions {
    /// Resolves the preset into the per-frame protocol.
    pub fn resolve(&self) -> Result<FrameProtocol> {
        let min = self.min_depth.unwrap_or(MIN_DEPTH);
        let max = self.max_depth.unwrap_or(MAX_DEPTH);
        if !(min.is_finite() && max.is_finite() && min > 0.0 && max > min) {
            return Err(Error::Invalid {
                what: format!("--min-depth {min} / --max-depth {max}"),
                why: "need 0 < min < max".into(),
            });
        }
        let scale = match (self.scale, self.mode) {
            (Some(s), _) => s,
            (None, Mode::Stereo) => STEREO_SCALE_FACTOR,
            (None, Mode::Mono) => 1.0,
        };
        if !(scale.is_finite() && scale > 0.0) {
            return Err(Error::Invalid { what: format!("--scale {scale}"), why: "must be a positive number".into() });
        }
        let median_scaling = !(self.no_median || self.mode == Mode::Stereo);
        let (pred_kind, crop, gt_mask) = match (self.protocol, self.eval_split) {
            (Protocol::Monodepth2, EvalSplit::Eigen) => (PredKind::Disp, Crop::Garg, GtMask::Range { min, max }),
            (Protocol::Monodepth2, EvalSplit::EigenBenchmark) => (PredKind::Disp, Crop::None, GtMask::Positive),
            (Protocol::Sfmlearner, _) => (PredKind::Depth, Crop::Garg, GtMask::Range { min, max }),
        };
        Ok(FrameProtocol {
            pred_kind: self.pred_kind.unwrap_or(pred_kind),
            crop: self.crop.unwrap_or(crop),
            gt_mask,
            scale,
            median_scaling,
            clamp_min: min,
            clamp_max: max,
            coords: self.coords,
        })
    }
}

/// One evaluated frame.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameRecord {
    /// Position in the split (ground-truth index).
    pub index: usize,
    /// The split line, when known.
    pub entry: Option<SplitEntry>,
    /// Metrics, pixel count, ratio.
    pub result: FrameResult,
    /// The frame's moving and static pixels (with `regions` only).
    pub regions: Option<FrameRegions>,
    /// Without median scaling: `median(g) / median(p)` over the scored pixels, the prediction
    /// taken after the fixed factor and before the clamp (1 = metric scale right); `None` with
    /// median scaling, or where it is not a positive finite number.
    pub scale_ratio: Option<f64>,
}

/// How far the metric scale of predictions scored without median scaling is off: the spread of
/// the per-frame ratios `r = median(g) / median(p)` ([`FrameRecord::scale_ratio`]), as monodepth2
/// prints its scaling ratios. 1 means the scale is right; above 1 the predictions are too near.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScaleRatios {
    /// Median of r (NumPy's; NaN when no frame has a defined r).
    pub median: f64,
    /// Population std of r (NumPy `std`, ddof = 0).
    pub std: f64,
    /// Population std of r / median(r): monodepth2's printed `std`, and [`EvalReport::ratio_std`]'s
    /// definition in mono mode.
    pub std_over_median: f64,
    /// Smallest r.
    pub min: f64,
    /// Largest r.
    pub max: f64,
    /// Frames with a defined r (a positive finite number); the others are left out.
    pub n_frames: usize,
}

impl ScaleRatios {
    /// The summary of the defined per-frame ratios `ratios` (NaN everywhere when empty: the
    /// median and the std of nothing are NaN, and so are min and max here).
    pub(crate) fn from_ratios(ratios: &[f64]) -> ScaleRatios {
        let median = median(&mut ratios.to_vec());
        let normed: Vec<f64> = ratios.iter().map(|r| r / median).collect();
        let extreme = |pick: fn(f64, f64) -> f64| ratios.iter().copied().reduce(pick).unwrap_or(f64::NAN);
        ScaleRatios {
            median,
            std: std_population(ratios),
            std_over_median: std_population(&normed),
            min: extreme(f64::min),
            max: extreme(f64::max),
            n_frames: ratios.len(),
        }
    }
}

/// The result of an evaluation.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalReport {
    /// Options as given.
    pub options: EvalOptions,
    /// The resolved protocol.
    pub protocol: FrameProtocol,
    /// Mean over images.
    pub mean: Metrics,
    /// Median of the per-image scaling ratios (median scaling only).
    pub ratio_median: Option<f64>,
    /// Population std of ratios / ratio_median.
    pub ratio_std: Option<f64>,
    /// The per-frame scale ratios' summary when median scaling is off (`--no-median`, stereo).
    pub scale_ratios: Option<ScaleRatios>,
    /// Per-image results in split order.
    pub frames: Vec<FrameRecord>,
    /// The ground truth and the options it was made with.
    pub ground_truth: GtInfo,
    /// The moving and static rows (with `regions` only).
    pub regions: Option<RegionReport>,
}

fn label_of(i: usize, entry: Option<&SplitEntry>) -> String {
    match entry {
        Some(e) => format!("split line {} ({})", e.line_no, e.label()),
        None => format!("frame {i}"),
    }
}

/// Evaluates `preds` against `gt`. `split` (when given) names frames and, for a raw root,
/// generates the ground truth; predictions pair with ground truth by split index.
pub fn evaluate(
    preds: &Predictions,
    gt: &GtSource,
    split: Option<&[SplitEntry]>,
    options: &EvalOptions,
) -> Result<EvalReport> {
    let protocol = options.resolve()?;
    check_threads(options.threads)?;
    // The authoritative list of frames.
    let entries: Option<Vec<SplitEntry>> = match (split, gt.entries()) {
        (Some(s), Some(g)) => {
            if s.len() != g.len() {
                return Err(Error::Mismatch {
                    what: format!(
                        "the split has {} lines but the ground-truth folder was exported for {} frames",
                        s.len(),
                        g.len()
                    ),
                    why: "export it again with this split (kitti-eval export-gt) or pass the split it was made from"
                        .into(),
                });
            }
            if let Some((a, b)) =
                s.iter().zip(g).find(|(a, b)| a.drive != b.drive || a.frame != b.frame || a.side != b.side)
            {
                return Err(Error::Mismatch {
                    what: format!(
                        "split line {} is {} but the ground-truth folder has {} at that index",
                        a.line_no,
                        a.label(),
                        b.label()
                    ),
                    why: "it was exported for another split".into(),
                });
            }
            Some(s.to_vec())
        }
        (Some(s), None) => Some(s.to_vec()),
        (None, Some(g)) => Some(g.to_vec()),
        (None, None) => None,
    };
    let n_gt = match (gt.n_frames(), &entries) {
        (Some(n), Some(e)) if n != e.len() => {
            return Err(Error::Mismatch {
                what: format!("{n} ground-truth maps vs {} split lines", e.len()),
                why: "the dense ground-truth folder must hold one map per split line".into(),
            })
        }
        (Some(n), _) => n,
        (None, Some(e)) => e.len(),
        (None, None) => {
            return Err(Error::Invalid {
                what: "--gt".into(),
                why: "ground truth from a KITTI raw root needs --split".into(),
            })
        }
    };
    if let Some(root) = &options.regions {
        if entries.is_none() {
            return Err(Error::RegionsNeedSplit { regions_root: root.clone(), gt_kind: gt.info().kind });
        }
        if !root.is_dir() {
            return Err(Error::NotFound {
                path: root.clone(),
                hint: " (--regions must be the folder holding <date>/<drive>/moving_0{2|3}/data/)".into(),
            });
        }
    }
    let n_pred = preds.len();
    if let (Predictions::Folder { dir, files }, false) = (preds, options.eigen_to_benchmark) {
        // Name the first split line without a file before talking about counts.
        if let Some(i) = (0..n_gt).find(|i| !files.contains_key(i)) {
            let entry = entries.as_ref().map(|e| &e[i]);
            return Err(Error::NotFound {
                path: dir.join(format!("{i:06}.npy")),
                hint: format!(
                    "; missing prediction for {} (expected {i:06}.npy or {i:06}.png; {} prediction files for {n_gt} split lines)",
                    label_of(i, entry),
                    files.len()
                ),
            });
        }
    }
    let pred_index: Vec<usize> = if options.eigen_to_benchmark {
        if n_pred != EIGEN_LEN || n_gt != EIGEN_BENCHMARK_LEN {
            return Err(Error::Mismatch {
                what: "--eigen-to-benchmark".into(),
                why: format!(
                    "maps {EIGEN_LEN} Eigen predictions onto {EIGEN_BENCHMARK_LEN} eigen_benchmark frames, \
                     but there are {n_pred} predictions and {n_gt} ground-truth frames"
                ),
            });
        }
        eigen_to_benchmark_ids()
    } else {
        if n_pred != n_gt {
            let remedy = if n_pred == EIGEN_LEN && n_gt == EIGEN_BENCHMARK_LEN {
                "these look like Eigen-split predictions: pass --eigen-to-benchmark to select the 652 frames that have annotated ground truth"
                    .to_string()
            } else if n_pred > n_gt {
                format!(
                    "give exactly one prediction per split line, in split order (extra predictions in {})",
                    preds.describe()
                )
            } else {
                "give exactly one prediction per split line, in split order".to_string()
            };
            return Err(Error::Mismatch {
                what: format!("{n_pred} predictions vs {n_gt} ground-truth frames ({})", preds.describe()),
                why: remedy,
            });
        }
        (0..n_gt).collect()
    };
    if let Predictions::Folder { dir, files } = preds {
        if let Some(extra) = files.keys().find(|&&k| k >= n_pred.max(n_gt)) {
            return Err(Error::Mismatch {
                what: dir.display().to_string(),
                why: format!("prediction file for index {extra} but the split has {n_gt} lines"),
            });
        }
    }

    let progress = Progress::new(n_gt, options.progress);
    let eval_one = |i: usize| -> Result<FrameRecord> {
        let entry = entries.as_ref().map(|e| &e[i]);
        let label = label_of(i, entry);
        let gt_frame = gt.frame(i, entry)?;
        let (pred, source) = preds.frame(pred_index[i], &label)?;
        let gt_view = gt_frame.view();
        // The mask is read (and its size checked) before the frame is scored.
        let mask = match (&options.regions, entry) {
            (Some(root), Some(e)) => Some(read_mask(root, e, gt_view.height, gt_view.width)?),
            _ => None,
        };
        let scaled = scaled_frame(gt_view, &pred.data, pred.height, pred.width, &protocol)
            .map_err(|e| Error::Invalid { what: format!("{source}: {label}"), why: e.to_string() })?;
        // One scaled prediction per frame (median ratio of all its valid pixels) for every row.
        let regions = mask.map(|m| frame_regions(&scaled, &m));
        progress.tick();
        Ok(FrameRecord {
            index: i,
            entry: entry.cloned(),
            result: scaled.result(),
            regions,
            scale_ratio: scaled.scale_ratio,
        })
    };
    let threads = worker_threads(options.threads, n_gt)?;
    let results: Vec<Result<FrameRecord>> = if threads == 1 {
        (0..n_gt).map(eval_one).collect()
    } else {
        with_pool(threads, || (0..n_gt).into_par_iter().map(eval_one).collect())?
    };
    let frames = results.into_iter().collect::<Result<Vec<_>>>()?;
    let per_image: Vec<Metrics> = frames.iter().map(|f| f.result.metrics).collect();
    let mean = mean_metrics(&per_image);
    let (ratio_median, ratio_std) = if protocol.median_scaling {
        let ratios: Vec<f64> = frames.iter().filter_map(|f| f.result.ratio).collect();
        let med = median(&mut ratios.clone());
        let normed: Vec<f64> = ratios.iter().map(|r| r / med).collect();
        (Some(med), Some(std_population(&normed)))
    } else {
        (None, None)
    };
    let scale_ratios = (!protocol.median_scaling)
        .then(|| ScaleRatios::from_ratios(&frames.iter().filter_map(|f| f.scale_ratio).collect::<Vec<_>>()));
    let regions =
        options.regions.as_deref().map(|root| summarize(root, frames.iter().filter_map(|f| f.regions.as_ref())));
    Ok(EvalReport {
        options: options.clone(),
        protocol,
        mean,
        ratio_median,
        ratio_std,
        scale_ratios,
        frames,
        ground_truth: gt.info(),
        regions,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scale_ratios_of_no_frame_are_undefined() {
        // Every frame's ratio undefined: nothing to summarise, NaN (JSON null, text "-"), not 0 or ±∞.
        let s = ScaleRatios::from_ratios(&[]);
        assert_eq!(s.n_frames, 0);
        assert!([s.median, s.std, s.std_over_median, s.min, s.max].iter().all(|v| v.is_nan()), "{s:?}");
        // Three ratios 1, 2, 4: median 2, min 1, max 4; mean 7/3, so the population std is
        // sqrt(((5/3)² + (4/3)² + (1/3)²)/3) = sqrt(14/9); std/med is the std of (0.5, 1, 2).
        let s = ScaleRatios::from_ratios(&[4.0, 1.0, 2.0]);
        assert_eq!((s.median, s.min, s.max, s.n_frames), (2.0, 1.0, 4.0, 3));
        assert!((s.std - (14.0f64 / 9.0).sqrt()).abs() < 1e-15, "{s:?}");
        assert!((s.std_over_median - s.std / 2.0).abs() < 1e-15, "{s:?}");
    }
}
