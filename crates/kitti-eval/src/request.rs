//! One evaluation run, as the command line (`kitti-eval eval`) and the Python binding
//! (`warpcore.kitti.evaluate`) both ask for it: the inputs and options in an [`EvalRequest`], run
//! by [`EvalRequest::run`] (ground truth, predictions and, with `regions`, the masks are read, the
//! split is evaluated, the report returned). The callers only fill the request and format the
//! report (`crate::report_format`).

use std::path::{Path, PathBuf};

use crate::error::Result;
use crate::evaluate::{check_threads, evaluate, EvalOptions, EvalReport};
use crate::gt::{GtFrame, GtRequest, GtSource};
use crate::output_files;
use crate::predictions::{PredFrame, Predictions};
use crate::split::read_split;

/// Where the predictions of a run come from.
#[derive(Debug, Clone, PartialEq)]
pub enum PredInput {
    /// A `.npy` stack or a folder of `000000.npy` / `000000.png` (`--pred`).
    Path(PathBuf),
    /// Maps given by the caller, in split order.
    Frames(Vec<PredFrame>),
}

/// Where the ground truth of a run comes from.
#[derive(Debug, Clone, PartialEq)]
pub enum GtInput {
    /// An `export-gt` folder, monodepth2's `gt_depths.npz`, a folder of dense maps or a KITTI raw
    /// root (`--gt`; see [`GtSource::open`]).
    Path(PathBuf),
    /// Dense maps given by the caller, in split order.
    Frames(Vec<GtFrame>),
}

/// The inputs and options of one evaluation run.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalRequest {
    /// The predictions (`--pred`).
    pub pred: PredInput,
    /// The ground truth (`--gt`).
    pub gt: GtInput,
    /// The split file (`--split`): required for a KITTI raw root, checked against an `export-gt`
    /// folder, and what finds the `regions` masks.
    pub split: Option<PathBuf>,
    /// The evaluation options. Their `eval_split` is set by [`EvalRequest::run`]: the one given in
    /// `ground_truth.eval_split`, else the ground truth's ([`GtSource::eval_split`]).
    pub options: EvalOptions,
    /// The ground-truth options as given (`--eval-split`, `--gt-depth`, `--legacy-sub2ind`,
    /// `--annotated-root`; `None` = not given: the `export-gt` folder's, or the default).
    pub ground_truth: GtRequest,
    /// The files the caller will write from the report, with their option names (`("--json",
    /// path)`): one that is an input, lies inside a prediction or ground-truth folder, or is
    /// another output's file is refused before anything is read (`output_files::check_outputs`).
    pub outputs: Vec<(&'static str, PathBuf)>,
}

impl EvalRequest {
    /// A request for `pred` against `gt` with the default options and nothing else given.
    pub fn new(pred: PredInput, gt: GtInput) -> EvalRequest {
        EvalRequest {
            pred,
            gt,
            split: None,
            options: EvalOptions::default(),
            ground_truth: GtRequest::default(),
            outputs: Vec::new(),
        }
    }

    /// Runs the evaluation: checks the options (bad numbers fail before any file is read) and the
    /// outputs, reads the split, opens the ground truth and the predictions, and evaluates.
    pub fn run(self) -> Result<EvalReport> {
        let EvalRequest { pred, gt, split: split_path, mut options, ground_truth, outputs } = self;
        check_threads(options.threads)?;
        let split = split_path.as_deref().map(read_split).transpose()?;
        options.eval_split = ground_truth.eval_split.unwrap_or_default();
        options.resolve()?;
        let outputs: Vec<(&str, &Path)> = outputs.iter().map(|(flag, p)| (*flag, p.as_path())).collect();
        // Outputs that would replace an input or each other are refused before any work.
        let mut files: Vec<(&str, &Path)> = Vec::new();
        if let PredInput::Path(p) = &pred {
            files.push(("--pred", p));
        }
        if let GtInput::Path(p) = &gt {
            files.push(("--gt", p));
        }
        files.extend(split_path.as_deref().map(|s| ("--split", s)));
        let pred_folder: Vec<(&str, &Path)> = match &pred {
            PredInput::Path(p) if p.is_dir() => vec![("--pred", p.as_path())],
            _ => Vec::new(),
        };
        output_files::check_outputs(&outputs, &files, &pred_folder)?;
        let gt = match gt {
            GtInput::Path(path) => {
                let source = GtSource::open(&path, split.as_deref(), &ground_truth)?;
                // A folder of ground-truth maps is read as a whole (a KITTI raw root is not: only its scans).
                if matches!(source, GtSource::Exported(_) | GtSource::Dense { .. }) {
                    output_files::check_outputs(&outputs, &[], &[("--gt", &path)])?;
                }
                source
            }
            GtInput::Frames(frames) => GtSource::in_memory(frames, &ground_truth)?,
        };
        options.eval_split = gt.eval_split(ground_truth.eval_split);
        let preds = match pred {
            PredInput::Path(path) => Predictions::open(&path)?,
            PredInput::Frames(frames) => Predictions::Frames(frames),
        };
        evaluate(&preds, &gt, split.as_deref(), &options)
    }
}
