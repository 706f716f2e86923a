//! The `kitti-eval` command line, shared by the binary and `warpcore.kitti.main`.

use std::ffi::OsString;
use std::io::Write;
use std::path::{Path, PathBuf};

use clap::builder::PossibleValue;
use clap::{Parser, Subcommand, ValueEnum};

use crate::choice::Choice;
use crate::error::{Error, Result};
use crate::evaluate::{check_threads, with_pool, worker_threads, EvalOptions, Mode, Protocol};
use crate::gt::{convert_gt, export_gt, GtRequest, RawGtKind, RawGtOptions};
use crate::opencv_resize::Coords;
use crate::output_files;
use crate::pose::{evaluate_pose, pose_json, pose_text, read_gt_poses, read_kitti_poses, GtFormat};
use crate::protocol::{Crop, PredKind};
use crate::report_format::{json, per_image_csv, text_block};
use crate::request::{EvalRequest, GtInput, PredInput};
use crate::split::{read_split, EvalSplit};
use crate::velodyne::GtDepth;

const GT_HELP: &str = "\
GROUND-TRUTH FOLDER (written by `export-gt`, format kitti-eval-gt v1; plain .npy, no pickle):
  kitti_gt.json  format marker and options
  index.tsv      index, drive, frame, side, height, width, start, count (one row per split line)
  offsets.npy    <i8 (N+1,)   frame i owns entries offsets[i]..offsets[i+1]
  shapes.npy     <i8 (N, 2)   (height, width) of frame i
  pixels.npy     <u4 (total,) flat pixel index row*width+col
  depth.npy      <f4 (total,) depth in metres
  NumPy: gt = np.zeros(shapes[i], np.float32); gt.flat[pixels[o[i]:o[i+1]]] = depth[o[i]:o[i+1]]

--gt also accepts monodepth2's gt_depths.npz (np.savez_compressed(path, data=gt_depths): a zip whose
data.npy is a pickled object array of 2-D float maps, or a plain (N, H, W) float stack). It is read by
a restricted reader that understands only numpy arrays and dtypes and executes nothing; any other
Python object in the pickle (os.system, eval, ...) is an error. `convert-gt gt_depths.npz --out GT`
writes the same maps as a ground-truth folder (source npz; no split recorded: pass --split to eval
to name frames), which evaluates to exactly the same numbers.

--gt also accepts a folder of dense maps named by split index (000000.npy float32 metres, or
000000.png uint16 = depth*256, 0 = none), or a KITTI raw root together with --split (ground truth
generated on the fly: velodyne for --eval-split eigen, annotated maps for eigen_benchmark).

PREDICTIONS: one .npy stack (N, h, w) or (N, 1, h, w) in split order (monodepth2's pred_disps.npy),
or a folder with one file per split index: 000000.npy (float32 (h, w)) or 000000.png (16-bit
depth*256). Files pair with split lines by index, never by listing order.

GROUND-TRUTH OPTIONS (--gt-depth, --legacy-sub2ind / --no-legacy-sub2ind, --eval-split,
--annotated-root): with an export-gt folder, those not given are the folder's (its kitti_gt.json),
and one given that disagrees with the folder is an error. Every report (JSON and text) records the
protocol and the ground truth's options it used.

OUTPUTS (--json, --per-image, export-gt files): written atomically (a temporary in the same
folder, fsynced, renamed); a symlink's target is written and the link kept; a device or FIFO
(/dev/stdout, a pipe) is written through; a directory is refused. Nothing is left on error.
An output that is an input (--pred, --gt, --split), lies inside a prediction or ground-truth
folder, or is the other output's file is refused before anything is read.

INPUTS: every file read must be a regular file (or a symlink to one); a FIFO, device or socket is
refused by name rather than waited on.";

#[derive(Parser, Debug)]
#[command(
    name = "kitti-eval",
    version,
    about = "KITTI Eigen-split monocular depth evaluation (monodepth2 and SfMLearner protocols)",
    after_help = GT_HELP
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Generate ground truth for a split from KITTI raw and write a ground-truth folder.
    #[command(after_help = GT_HELP)]
    ExportGt(ExportArgs),
    /// Convert monodepth2's gt_depths.npz into a ground-truth folder (no pickle code is executed).
    #[command(after_help = GT_HELP)]
    ConvertGt(ConvertArgs),
    /// Evaluate predictions against ground truth and print monodepth2's table.
    #[command(after_help = GT_HELP)]
    Eval(EvalArgs),
    /// Score a camera trajectory: SfMLearner's 5-frame snippet ATE and the Sim(3)-aligned ATE.
    #[command(after_help = POSE_HELP)]
    Pose(PoseArgs),
}

const POSE_HELP: &str = "\
TRAJECTORIES: one camera-to-world pose per frame, in frame order. KITTI pose format: 12 numbers a
line, the first 3 rows of the 4x4 matrix, row-major (what `sfmdepth poses --format kitti` writes).
--gt-format oxts: --gt is a KITTI raw drive folder; its oxts/data/*.txt (lat lon alt roll pitch yaw)
become camera-2 poses through IMU -> velodyne (calib_imu_to_velo.txt) -> camera 0
(calib_velo_to_cam.txt) -> rectified (R_rect_00) -> camera 2 (P_rect_02's baseline), with the
devkit's Mercator projection (scale from the first latitude); the first pose is the identity.

METRICS (both align scale, so a monocular trajectory known up to scale is scored fairly):
  snippet ATE     every 5-frame window expressed relative to its first frame, predicted positions
                  scaled by s = sum(g.p)/sum(p.p), ATE = sqrt(mean |g - s p|^2); mean and population
                  std over windows (SfMLearner's script reports sqrt(sum)/5, i.e. ours / sqrt(5))
  trajectory ATE  position RMSE after the best similarity (rotation, translation, scale; Umeyama)";

#[derive(clap::Args, Debug)]
struct RawGtArgs {
    /// Depth stored by LiDAR ground truth [default: lidar; with an export-gt folder: the folder's].
    #[arg(long, value_enum)]
    gt_depth: Option<GtDepth>,
    /// Reproduce monodepth2's buggy duplicate key (row*(W-1)+col-1; changes only columns 0 and W-1),
    /// to match its gt_depths.npz bit for bit. Without it, the closest point per pixel wins
    /// [default: off; with an export-gt folder: the folder's].
    #[arg(long, conflicts_with = "no_legacy_sub2ind")]
    legacy_sub2ind: bool,
    /// The correct per-pixel key, explicitly (an error with a folder exported with --legacy-sub2ind).
    #[arg(long)]
    no_legacy_sub2ind: bool,
    /// Root of the KITTI depth tree (<root>/{train,val}/<drive>/proj_depth/groundtruth/), when the
    /// annotated maps are not merged into the raw tree.
    #[arg(long, value_name = "DIR")]
    annotated_root: Option<PathBuf>,
}

#[derive(clap::Args, Debug)]
struct ExportArgs {
    /// KITTI raw root (<raw>/<date>/calib_*.txt, <raw>/<date>/<drive>/velodyne_points/...).
    #[arg(long, value_name = "KITTI_RAW")]
    raw: PathBuf,
    /// Split file (`<date>/<drive> <frame> <side>` lines).
    #[arg(long, value_name = "FILE")]
    split: PathBuf,
    /// Ground-truth source.
    #[arg(long, value_enum, default_value = "velodyne")]
    source: RawGtKind,
    #[command(flatten)]
    raw_gt: RawGtArgs,
    /// Output folder.
    #[arg(long, short = 'o', value_name = "GT")]
    out: PathBuf,
    /// Worker threads (0 = all cores; at most 1024).
    #[arg(long, default_value_t = 0)]
    threads: usize,
}

#[derive(clap::Args, Debug)]
struct ConvertArgs {
    /// monodepth2's gt_depths.npz (frames are kept in file order).
    #[arg(value_name = "GT_DEPTHS.npz")]
    npz: PathBuf,
    /// Output folder (format kitti-eval-gt v1, like export-gt).
    #[arg(long, short = 'o', value_name = "GT")]
    out: PathBuf,
}

#[derive(clap::Args, Debug)]
struct EvalArgs {
    /// Predictions: a .npy stack (N, h, w) in split order, or a folder of 000000.npy / 000000.png.
    #[arg(long, value_name = "PRED")]
    pred: PathBuf,
    /// Ground truth: an export-gt folder, monodepth2's gt_depths.npz, a folder of dense maps, or a
    /// KITTI raw root (with --split).
    #[arg(long, value_name = "GT")]
    gt: PathBuf,
    /// Split file; required for a KITTI raw root, checked against an export-gt folder.
    #[arg(long, value_name = "FILE")]
    split: Option<PathBuf>,
    /// What the predictions hold [default: disp for monodepth2, depth for sfmlearner].
    #[arg(long, value_enum)]
    pred_kind: Option<PredKind>,
    /// Masks of the split: eigen = 1e-3 < gt < 80 + Garg crop; eigen_benchmark (monodepth2) = gt > 0,
    /// no crop. From a KITTI raw root, eigen reads velodyne scans, eigen_benchmark annotated maps
    /// [default: eigen; with an export-gt folder of annotated maps: eigen_benchmark].
    #[arg(long, value_enum)]
    eval_split: Option<EvalSplit>,
    /// Preset: monodepth2 (disparity resized) or sfmlearner (depth resized; the paper's evaluator).
    #[arg(long, value_enum, default_value = "monodepth2")]
    protocol: Protocol,
    /// mono = per-image median scaling; stereo = x5.4, no median.
    #[arg(long, value_enum, default_value = "mono")]
    mode: Mode,
    /// Fixed factor applied to the predicted depth (before any median scaling).
    #[arg(long, value_name = "F")]
    scale: Option<f64>,
    /// Disable per-image median scaling; each frame's median(gt)/median(pred) is then reported
    /// (the `kitti-eval scale:` line, JSON `scale_ratios`), not applied.
    #[arg(long)]
    no_median: bool,
    /// Crop of the ground truth [default: garg, none for monodepth2 eigen_benchmark].
    #[arg(long, value_enum)]
    crop: Option<Crop>,
    /// Lower depth bound in metres (mask and clamp) [default: 1e-3].
    #[arg(long)]
    min_depth: Option<f64>,
    /// Upper depth bound in metres (mask and clamp) [default: 80].
    #[arg(long)]
    max_depth: Option<f64>,
    /// Select the 652 eigen_benchmark frames from 697 Eigen predictions (monodepth2 --eval_eigen_to_benchmark).
    #[arg(long)]
    eigen_to_benchmark: bool,
    /// Resize coordinates: f32 = OpenCV's generic path; f64 = close to IPP-enabled OpenCV wheels.
    #[arg(long, value_enum, default_value = "f32")]
    resize_coords: Coords,
    #[command(flatten)]
    raw_gt: RawGtArgs,
    /// Write the results as JSON (means, ratios, per-image metrics).
    #[arg(long, value_name = "FILE")]
    json: Option<PathBuf>,
    /// Write per-image metrics as CSV.
    #[arg(long, value_name = "FILE.csv")]
    per_image: Option<PathBuf>,
    /// Also report the metrics over moving and static pixels, from the masks under ROOT (needs --split).
    ///
    /// Masks: for the split line `<date>/<drive> <frame> l|r`, a 16-bit (or 8-bit) grayscale PNG at
    /// ROOT/<date>/<drive>/moving_02/data/<frame:010>.png (moving_03 for `r`), the size of the
    /// ground-truth map; value = moving-object instance id, 0 = static (`sfmdepth synth` writes them
    /// beside image_02/). A missing mask, or one of another size, is an error.
    ///
    /// Rows: `all` (every valid pixel, exactly as without --regions), `moving` (valid pixels with
    /// mask > 0) and `static` (mask = 0). Each frame's median-scaling ratio is computed once, on all
    /// its valid pixels, and every row scores that same scaled and clamped prediction, so `all`
    /// stays comparable with published tables. A region's means are over the frames with at least
    /// one valid pixel in it (the others are counted as skipped); `pred/gt` (`pred_over_gt`) is the
    /// mean over those frames of the per-frame median of scaled prediction / ground truth: above 1
    /// the region is predicted too far, below 1 too near. In the JSON: `"regions"` (and a
    /// `"regions"` entry per image); in the CSV: `moving_*` and `static_*` columns.
    #[arg(long, value_name = "ROOT", verbatim_doc_comment)]
    regions: Option<PathBuf>,
    /// Worker threads (0 = all cores; at most 1024, never more than frames); results do not depend on it.
    #[arg(long, default_value_t = 0)]
    threads: usize,
}

#[derive(clap::Args, Debug)]
struct PoseArgs {
    /// Predicted trajectory, KITTI pose format (12 numbers a line).
    #[arg(long, value_name = "TRAJ.txt")]
    pred: PathBuf,
    /// Ground truth: a KITTI pose file, or with --gt-format oxts a KITTI raw drive folder.
    #[arg(long, value_name = "GT")]
    gt: PathBuf,
    /// Format of --gt.
    #[arg(long, value_enum, default_value = "kitti")]
    gt_format: GtFormat,
    /// Date folder with calib_{imu_to_velo,velo_to_cam,cam_to_cam}.txt (--gt-format oxts)
    /// [default: the drive folder's parent].
    #[arg(long, value_name = "DATE_DIR")]
    calib: Option<PathBuf>,
    /// Write the results as JSON (both metrics and the ATE of every snippet).
    #[arg(long, value_name = "FILE")]
    json: Option<PathBuf>,
}

impl RawGtArgs {
    /// The options as given (`None` = not given).
    fn request(&self, eval_split: Option<EvalSplit>) -> GtRequest {
        let legacy_sub2ind = match (self.legacy_sub2ind, self.no_legacy_sub2ind) {
            (true, _) => Some(true),
            (_, true) => Some(false),
            _ => None,
        };
        GtRequest { eval_split, gt_depth: self.gt_depth, legacy_sub2ind, annotated_root: self.annotated_root.clone() }
    }
}

fn run_export(a: &ExportArgs) -> Result<()> {
    check_threads(a.threads)?;
    let split = read_split(&a.split)?;
    let kind = a.source;
    if !a.raw.is_dir() {
        return Err(Error::NotFound { path: a.raw.clone(), hint: " (--raw must be a KITTI raw root)".into() });
    }
    let why = format!("--source {} was given", kind.name());
    let opts = RawGtOptions::from_request(kind, &a.raw_gt.request(None), &why)?;
    let threads = worker_threads(a.threads, split.len())?;
    let summary = with_pool(threads, || export_gt(&a.raw, &split, &opts, &a.out))??;
    eprintln!(
        "kitti-eval: wrote ground truth for {} frames ({} pixels) to {}",
        summary.n_frames,
        summary.n_pixels,
        a.out.display()
    );
    Ok(())
}

fn run_convert(a: &ConvertArgs) -> Result<()> {
    let summary = convert_gt(&a.npz, &a.out)?;
    eprintln!(
        "kitti-eval: converted {} frames ({} pixels) from {} to {}",
        summary.n_frames,
        summary.n_pixels,
        a.npz.display(),
        a.out.display()
    );
    Ok(())
}

impl EvalArgs {
    /// The evaluation run these arguments ask for.
    fn request(&self) -> EvalRequest {
        let outputs = [("--json", &self.json), ("--per-image", &self.per_image)]
            .into_iter()
            .filter_map(|(flag, p)| p.clone().map(|p| (flag, p)))
            .collect();
        EvalRequest {
            pred: PredInput::Path(self.pred.clone()),
            gt: GtInput::Path(self.gt.clone()),
            split: self.split.clone(),
            options: EvalOptions {
                protocol: self.protocol,
                // Set by the run: --eval-split, else the ground truth's.
                eval_split: EvalSplit::default(),
                pred_kind: self.pred_kind,
                mode: self.mode,
                scale: self.scale,
                no_median: self.no_median,
                crop: self.crop,
                min_depth: self.min_depth,
                max_depth: self.max_depth,
                coords: self.resize_coords,
                eigen_to_benchmark: self.eigen_to_benchmark,
                threads: self.threads,
                progress: true,
                regions: self.regions.clone(),
            },
            ground_truth: self.raw_gt.request(self.eval_split),
            outputs,
        }
    }
}

fn run_eval(a: &EvalArgs, stdout: &mut dyn Write) -> Result<()> {
    let report = a.request().run()?;
    // Both outputs are staged before either is put in place: a failure leaves neither.
    let mut staged = Vec::new();
    if let Some(path) = &a.json {
        let doc = json(&report);
        staged.push(output_files::stage(path, |w| w.write_all(doc.as_bytes()))?);
    }
    if let Some(path) = &a.per_image {
        let csv = per_image_csv(&report);
        staged.push(output_files::stage(path, |w| w.write_all(csv.as_bytes()))?);
    }
    output_files::commit_all(staged)?;
    stdout
        .write_all(text_block(&report).as_bytes())
        .and_then(|_| stdout.flush())
        .map_err(|e| Error::io(Path::new("<stdout>"), e))?;
    Ok(())
}

fn run_pose(a: &PoseArgs, stdout: &mut dyn Write) -> Result<()> {
    if let Some(json) = &a.json {
        let folders: Vec<(&str, &Path)> = match a.gt_format {
            GtFormat::Oxts => vec![("--gt", &a.gt)],
            GtFormat::Kitti => Vec::new(),
        };
        output_files::check_outputs(&[("--json", json)], &[("--pred", &a.pred), ("--gt", &a.gt)], &folders)?;
    }
    let gt = read_gt_poses(&a.gt, a.gt_format, a.calib.as_deref())?;
    let pred = read_kitti_poses(&a.pred)?;
    let metrics = evaluate_pose(&gt, &pred)?;
    if let Some(path) = &a.json {
        let doc = pose_json(&metrics, a.gt_format);
        output_files::write_file(path, doc.as_bytes())?;
    }
    stdout
        .write_all(pose_text(&metrics).as_bytes())
        .and_then(|_| stdout.flush())
        .map_err(|e| Error::io(Path::new("<stdout>"), e))?;
    Ok(())
}

/// Runs the command line `args` (the first item is the program name) and returns the exit code:
/// 0 on success, 1 on an evaluation error, 2 on a usage error. Errors go to stderr as
/// `kitti-eval: error: <message>`.
pub fn run<I, T>(args: I) -> i32
where
    I: IntoIterator<Item = T>,
    T: Into<OsString> + Clone,
{
    let cli = match Cli::try_parse_from(args) {
        Ok(c) => c,
        Err(e) => {
            let code = e.exit_code();
            let _ = e.print();
            return code;
        }
    };
    let res = match &cli.command {
        Command::ExportGt(a) => run_export(a),
        Command::ConvertGt(a) => run_convert(a),
        Command::Eval(a) => run_eval(a, &mut std::io::stdout().lock()),
        Command::Pose(a) => run_pose(a, &mut std::io::stdout().lock()),
    };
    match res {
        Ok(()) => 0,
        Err(e) => {
            eprintln!("kitti-eval: error: {e}");
            1
        }
    }
}

/// A choice's value for clap: its name, aliases and, as help, its doc comment the way clap's
/// derive writes one (lines joined, the final period dropped).
fn possible_value<T: Choice>(v: T) -> PossibleValue {
    let mut help = v.doc().iter().map(|l| l.trim()).collect::<Vec<_>>().join(" ");
    if help.ends_with('.') && !help.ends_with("..") {
        help.pop();
    }
    PossibleValue::new(v.name()).aliases(v.aliases().iter().copied()).help(help)
}

/// `clap::ValueEnum` of the choice enums, from their [`Choice`] table (the names live there once).
macro_rules! value_enum {
    ($($t:ty),+ $(,)?) => {$(
        impl ValueEnum for $t {
            fn value_variants<'a>() -> &'a [Self] {
                <$t as Choice>::ALL
            }

            fn to_possible_value(&self) -> Option<PossibleValue> {
                Some(possible_value(*self))
            }
        }
    )+};
}

value_enum!(Protocol, EvalSplit, Mode, PredKind, Crop, Coords, GtDepth, RawGtKind, GtFormat);
