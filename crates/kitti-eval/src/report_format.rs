//! Output: monodepth2's text block (exact spacing), SfMLearner's table, JSON and per-image CSV.
//!
//! Every report records the protocol it used, ground-truth options included: the JSON under
//! `"protocol"`, the printed report in two `kitti-eval protocol:` / `kitti-eval ground truth:`
//! lines after the reference block (which stays first and byte-exact, for diffing).
//!
//! With region metrics (`--regions`, [`crate::regions`]) each output gains them and loses nothing:
//! the JSON a top-level `"regions"` object and a `"regions"` entry in each `"per_image"` object,
//! the printed report a region table between the reference block and the protocol lines, the CSV
//! per-region columns after the existing ones. Without `--regions` every output is what it was.
//!
//! Without median scaling (`--no-median`, `--mode stereo`) each output also reports the scale of
//! the predictions ([`crate::evaluate::ScaleRatios`]), again only adding: the JSON a top-level
//! `"scale_ratios"` object and a `"scale_ratio"` in each `"per_image"` object, the printed report a
//! `kitti-eval scale:` line right after the reference block, the CSV a last `scale_ratio` column.
//! With median scaling (the default) every output is what it was.

use crate::choice::Choice;
use serde::Serialize;

use crate::evaluate::{EvalReport, Mode, Protocol, ScaleRatios};
use crate::metrics::{Metrics, METRIC_NAMES};
use crate::opencv_resize::Coords;
use crate::protocol::{Crop, GtMask, PredKind};
use crate::regions::{FrameRegions, Region, RegionFrame, RegionReport, RegionSummary};
use crate::split::EvalSplit;
use crate::velodyne::GtDepth;

/// Python's `"{: W.Pf}".format(x)`: a space where the sign would be, right-aligned to `width`.
fn py_space_float(x: f64, width: usize, prec: usize) -> String {
    let body = if x.is_sign_negative() && x != 0.0 { format!("{x:.prec$}") } else { format!(" {x:.prec$}") };
    format!("{body:>width$}")
}

/// The text the reference evaluator prints: monodepth2's block (or SfMLearner's table for that preset).
pub fn text_block(report: &EvalReport) -> String {
    let m = report.mean.to_array();
    let mut out = String::new();
    match report.options.protocol {
        Protocol::Monodepth2 => {
            if report.options.mode == Mode::Stereo && report.options.scale.is_none() && !report.protocol.median_scaling
            {
                out.push_str(&format!(
                    "   Stereo evaluation - disabling median scaling, scaling by {}\n",
                    report.protocol.scale
                ));
            } else if report.protocol.median_scaling {
                out.push_str("   Mono evaluation - using median scaling\n");
            } else {
                out.push_str(&format!("   Evaluation - no median scaling, scaling by {}\n", report.protocol.scale));
            }
            if let (Some(med), Some(std)) = (report.ratio_median, report.ratio_std) {
                out.push_str(&format!(" Scaling ratios | med: {med:.3} | std: {std:.3}\n"));
            }
            out.push_str("\n  ");
            for name in METRIC_NAMES {
                out.push_str(&format!("{name:>8} | "));
            }
            out.push('\n');
            for v in m {
                out.push_str(&format!("&{}  ", py_space_float(v, 8, 3)));
            }
            out.push_str("\\\\\n");
        }
        Protocol::Sfmlearner => {
            let names = ["abs_rel", "sq_rel", "rms", "log_rms", "d1_all", "a1", "a2", "a3"];
            let vals = [m[0], m[1], m[2], m[3], 0.0, m[4], m[5], m[6]];
            out.push_str(&names.iter().map(|n| format!("{n:>10}")).collect::<Vec<_>>().join(", "));
            out.push('\n');
            out.push_str(&vals.iter().map(|v| format!("{v:10.4}")).collect::<Vec<_>>().join(", "));
            out.push('\n');
        }
    }
    if let Some(s) = &report.scale_ratios {
        out.push_str(&scale_line(s));
        if report.ground_truth.gt_depth == Some(GtDepth::Lidar) {
            out.push_str(LIDAR_DEPTH_NOTE);
        }
    }
    if let Some(regions) = &report.regions {
        out.push_str(&region_table(report, regions));
    }
    out.push_str(&protocol_lines(report));
    out
}

/// Printed under the scale line when the ground truth stores the LiDAR's forward distance: KITTI's
/// velodyne sits 0.27 m behind the cameras (`calib_velo_to_cam.txt`, `T_z`), so `x_velo` is about
/// 0.27 m more than the camera's depth `w` and a metric depth that is right in the camera's frame
/// scores `med` above 1 by about 0.27 m over the scene's depth (3 % at 9 m).
const LIDAR_DEPTH_NOTE: &str = "kitti-eval scale: the ground truth is the LiDAR's forward distance \
     (--gt-depth lidar, the legacy default), about 0.27 m deeper than the camera's depth: a right metric \
     depth scores med above 1 by about 0.27 m over the scene's depth; --gt-depth camera measures metres\n";

/// The `kitti-eval scale:` line of [`text_block`] (without median scaling): the per-frame ratios
/// `median(gt)/median(pred)` summarised with monodepth2's three decimals, `-` where undefined.
fn scale_line(s: &ScaleRatios) -> String {
    let f = |v: f64| if v.is_finite() { format!("{v:.3}") } else { "-".into() };
    format!(
        "kitti-eval scale: frames={} med={} std={} std/med={} min={} max={} \
         (per frame median(gt)/median(pred), no median scaling; 1 = metric scale right)\n",
        s.n_frames,
        f(s.median),
        f(s.std),
        f(s.std_over_median),
        f(s.min),
        f(s.max)
    )
}

/// A metric cell of the region table: monodepth2's `{: 8.3f}`, or `-` where undefined.
fn region_cell(v: f64) -> String {
    if v.is_finite() {
        py_space_float(v, 8, 3)
    } else {
        format!("{:>8}", "-")
    }
}

/// The region table of [`text_block`]: a line saying where the masks are and the median-once
/// rule, a header, then the all-pixel row and one row per region.
fn region_table(report: &EvalReport, regions: &RegionReport) -> String {
    let mut out = format!(
        "\nkitti-eval regions: masks={} (each frame's prediction is scaled once, on all its valid pixels; \
         every row scores that same prediction)\n",
        regions.root.display()
    );
    out.push_str("  region |");
    for name in METRIC_NAMES {
        out.push_str(&format!(" {name:>8} |"));
    }
    out.push_str("   frames |  skipped |     pixels |  pred/gt\n");
    let row = |name: &str, mean: &Metrics, frames: usize, skipped: usize, pixels: usize, pred_over_gt: f64| {
        let mut line = format!("{name:>8} |");
        for v in mean.to_array() {
            line.push_str(&format!(" {} |", region_cell(v)));
        }
        line.push_str(&format!(" {frames:>8} | {skipped:>8} | {pixels:>10} | {}\n", region_cell(pred_over_gt)));
        line
    };
    let pixels_all = report.frames.iter().map(|f| f.result.n_valid).sum();
    out.push_str(&row("all", &report.mean, report.frames.len(), 0, pixels_all, f64::NAN));
    for region in Region::ALL {
        let s = regions.get(region);
        out.push_str(&row(region.name(), &s.mean, s.frames, s.frames_skipped, s.pixels, s.pred_over_gt));
    }
    out
}

fn mask_text(mask: GtMask) -> String {
    match mask {
        GtMask::Range { min, max } => format!("{min}<gt<{max}"),
        GtMask::Positive => "gt>0".into(),
    }
}

/// The protocol and ground truth of `report`, two lines of `key=value` pairs (the end of
/// [`text_block`]).
pub fn protocol_lines(report: &EvalReport) -> String {
    let (o, p, g) = (&report.options, &report.protocol, &report.ground_truth);
    let mut out = format!(
        "kitti-eval protocol: preset={} eval_split={} pred_kind={} mode={} crop={} mask={} median_scaling={} scale={} clamp=[{}, {}] resize_coords={} eigen_to_benchmark={}\n",
        o.protocol.name(),
        o.eval_split.name(),
        p.pred_kind.name(),
        o.mode.name(),
        p.crop.name(),
        mask_text(p.gt_mask),
        p.median_scaling,
        p.scale,
        p.clamp_min,
        p.clamp_max,
        p.coords.name(),
        o.eigen_to_benchmark,
    );
    out.push_str(&format!("kitti-eval ground truth: type={} {}", g.kind, g.options_text()));
    if let Some(path) = &g.path {
        out.push_str(&format!(" path={}", path.display()));
    }
    out.push('\n');
    out
}

/// The `--json` document (the binding's `evaluate` returns it parsed): its fields, in file order.
#[derive(Serialize)]
struct ReportDoc<'a> {
    /// The mean metrics, as top-level fields.
    #[serde(flatten)]
    mean: &'a Metrics,
    ratio_median: Option<f64>,
    ratio_std: Option<f64>,
    n_frames: usize,
    /// Only without median scaling (the document with it is unchanged).
    #[serde(skip_serializing_if = "Option::is_none")]
    scale_ratios: Option<ScaleRatiosDoc>,
    /// Only with `--regions` (the document without it is unchanged).
    #[serde(skip_serializing_if = "Option::is_none")]
    regions: Option<RegionsDoc<'a>>,
    protocol: ProtocolDoc<'a>,
    per_image: Vec<FrameDoc<'a>>,
}

/// `"scale_ratios"`: [`ScaleRatios`] (values `null` when no frame has a defined ratio).
#[derive(Serialize)]
struct ScaleRatiosDoc {
    median: f64,
    std: f64,
    std_over_median: f64,
    min: f64,
    max: f64,
    n_frames: usize,
}

impl From<&ScaleRatios> for ScaleRatiosDoc {
    fn from(s: &ScaleRatios) -> Self {
        ScaleRatiosDoc {
            median: s.median,
            std: s.std,
            std_over_median: s.std_over_median,
            min: s.min,
            max: s.max,
            n_frames: s.n_frames,
        }
    }
}

/// `"regions"`: one summary per region, then the masks' root.
#[derive(Serialize)]
struct RegionsDoc<'a> {
    moving: RegionSummaryDoc<'a>,
    #[serde(rename = "static")]
    still: RegionSummaryDoc<'a>,
    /// Lossy for a path that is not UTF-8 (JSON strings are).
    root: String,
}

/// One region of `"regions"` (means are `null` when no frame has a pixel of the region).
#[derive(Serialize)]
struct RegionSummaryDoc<'a> {
    #[serde(flatten)]
    mean: &'a Metrics,
    frames: usize,
    frames_skipped: usize,
    pixels: usize,
    pred_over_gt: f64,
}

impl<'a> From<&'a RegionSummary> for RegionSummaryDoc<'a> {
    fn from(s: &'a RegionSummary) -> Self {
        RegionSummaryDoc {
            mean: &s.mean,
            frames: s.frames,
            frames_skipped: s.frames_skipped,
            pixels: s.pixels,
            pred_over_gt: s.pred_over_gt,
        }
    }
}

/// A `"per_image"` entry's `"regions"`: each region's result, `null` where the frame has no
/// valid pixel of it.
#[derive(Serialize)]
struct FrameRegionsDoc<'a> {
    moving: Option<RegionFrameDoc<'a>>,
    #[serde(rename = "static")]
    still: Option<RegionFrameDoc<'a>>,
}

/// One region of one frame.
#[derive(Serialize)]
struct RegionFrameDoc<'a> {
    #[serde(flatten)]
    metrics: &'a Metrics,
    pixels: usize,
    pred_over_gt: f64,
}

impl<'a> From<&'a RegionFrame> for RegionFrameDoc<'a> {
    fn from(r: &'a RegionFrame) -> Self {
        RegionFrameDoc { metrics: &r.metrics, pixels: r.pixels, pred_over_gt: r.pred_over_gt }
    }
}

impl<'a> From<&'a FrameRegions> for FrameRegionsDoc<'a> {
    fn from(r: &'a FrameRegions) -> Self {
        FrameRegionsDoc { moving: r.get(Region::Moving).map(Into::into), still: r.get(Region::Static).map(Into::into) }
    }
}

/// `"protocol"`: the resolved protocol and the ground truth's options.
#[derive(Serialize)]
struct ProtocolDoc<'a> {
    preset: Protocol,
    eval_split: EvalSplit,
    pred_kind: PredKind,
    crop: Crop,
    median_scaling: bool,
    scale: f64,
    min_depth: f64,
    max_depth: f64,
    mode: Mode,
    mask: &'static str,
    mask_min: Option<f64>,
    mask_max: Option<f64>,
    resize_coords: Coords,
    eigen_to_benchmark: bool,
    ground_truth: GroundTruthDoc<'a>,
}

/// `"ground_truth"`: what [`crate::gt::GtInfo`] records.
#[derive(Serialize)]
struct GroundTruthDoc<'a> {
    #[serde(rename = "type")]
    kind: &'a str,
    /// Lossy for a path that is not UTF-8 (JSON strings are).
    path: Option<String>,
    source: Option<&'static str>,
    gt_depth: Option<GtDepth>,
    legacy_sub2ind: Option<bool>,
}

/// One `"per_image"` entry; `drive`, `frame` and `side` only when the split is known.
#[derive(Serialize)]
struct FrameDoc<'a> {
    index: usize,
    #[serde(flatten)]
    entry: Option<EntryDoc<'a>>,
    #[serde(flatten)]
    metrics: &'a Metrics,
    n_valid: usize,
    ratio: Option<f64>,
    /// Only without median scaling; `null` where the frame's ratio is undefined.
    #[serde(skip_serializing_if = "Option::is_none")]
    scale_ratio: Option<Option<f64>>,
    /// Only with `--regions`.
    #[serde(skip_serializing_if = "Option::is_none")]
    regions: Option<FrameRegionsDoc<'a>>,
}

/// The split line of a frame.
#[derive(Serialize)]
struct EntryDoc<'a> {
    drive: &'a str,
    frame: u32,
    side: char,
}

/// The JSON document: mean metrics, ratio summary, `n_frames`, options, and `per_image`
/// (non-finite values are `null`).
pub fn json(report: &EvalReport) -> String {
    let (p, o, g) = (&report.protocol, &report.options, &report.ground_truth);
    let (mask, mask_min, mask_max) = match p.gt_mask {
        GtMask::Range { min, max } => ("range", Some(min), Some(max)),
        GtMask::Positive => ("positive", None, None),
    };
    let doc = ReportDoc {
        mean: &report.mean,
        ratio_median: report.ratio_median,
        ratio_std: report.ratio_std,
        n_frames: report.frames.len(),
        scale_ratios: report.scale_ratios.as_ref().map(Into::into),
        regions: report.regions.as_ref().map(|r| RegionsDoc {
            moving: r.get(Region::Moving).into(),
            still: r.get(Region::Static).into(),
            root: r.root.to_string_lossy().into_owned(),
        }),
        protocol: ProtocolDoc {
            preset: o.protocol,
            eval_split: o.eval_split,
            pred_kind: p.pred_kind,
            crop: p.crop,
            median_scaling: p.median_scaling,
            scale: p.scale,
            min_depth: p.clamp_min,
            max_depth: p.clamp_max,
            mode: o.mode,
            mask,
            mask_min,
            mask_max,
            resize_coords: p.coords,
            eigen_to_benchmark: o.eigen_to_benchmark,
            ground_truth: GroundTruthDoc {
                kind: g.kind,
                path: g.path.as_ref().map(|p| p.to_string_lossy().into_owned()),
                source: g.source.map(|s| s.name()),
                gt_depth: g.gt_depth,
                legacy_sub2ind: g.legacy_sub2ind,
            },
        },
        per_image: report
            .frames
            .iter()
            .map(|f| FrameDoc {
                index: f.index,
                entry: f.entry.as_ref().map(|e| EntryDoc { drive: &e.drive, frame: e.frame, side: e.side }),
                metrics: &f.result.metrics,
                n_valid: f.result.n_valid,
                ratio: f.result.ratio,
                scale_ratio: report.scale_ratios.map(|_| f.scale_ratio),
                regions: f.regions.as_ref().map(Into::into),
            })
            .collect(),
    };
    crate::json_layout::to_text(&doc, true)
}

/// Per-image CSV: `index,drive,frame,side,n_valid,ratio,abs_rel,…,a3` (full precision); with
/// regions then, per region (`moving`, `static`), `<region>_pixels,<region>_pred_over_gt,
/// <region>_abs_rel,…,<region>_a3`: the pixel count (0 when the frame has no valid pixel of the
/// region) and the rest empty for such a frame; without median scaling, last, `scale_ratio`
/// (empty where undefined).
pub fn per_image_csv(report: &EvalReport) -> String {
    let mut out = String::from("index,drive,frame,side,n_valid,ratio");
    for name in METRIC_NAMES {
        out.push(',');
        out.push_str(name);
    }
    if report.regions.is_some() {
        for region in Region::ALL {
            let r = region.name();
            out.push_str(&format!(",{r}_pixels,{r}_pred_over_gt"));
            for name in METRIC_NAMES {
                out.push_str(&format!(",{r}_{name}"));
            }
        }
    }
    if report.scale_ratios.is_some() {
        out.push_str(",scale_ratio");
    }
    out.push('\n');
    for f in &report.frames {
        let (drive, frame, side) = match &f.entry {
            Some(e) => (e.drive.clone(), e.frame.to_string(), e.side.to_string()),
            None => (String::new(), String::new(), String::new()),
        };
        out.push_str(&format!(
            "{},{drive},{frame},{side},{},{}",
            f.index,
            f.result.n_valid,
            f.result.ratio.map(|r| r.to_string()).unwrap_or_default()
        ));
        for v in f.result.metrics.to_array() {
            out.push_str(&format!(",{v}"));
        }
        if let Some(regions) = &f.regions {
            for region in Region::ALL {
                match regions.get(region) {
                    Some(r) => {
                        out.push_str(&format!(",{},{}", r.pixels, r.pred_over_gt));
                        for v in r.metrics.to_array() {
                            out.push_str(&format!(",{v}"));
                        }
                    }
                    // No valid pixel of the region: 0 pixels, nothing to report.
                    None => out.push_str(&format!(",0{}", ",".repeat(1 + METRIC_NAMES.len()))),
                }
            }
        }
        if report.scale_ratios.is_some() {
            out.push_str(&format!(",{}", f.scale_ratio.map(|r| r.to_string()).unwrap_or_default()));
        }
        out.push('\n');
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn python_space_sign_format() {
        // Python: "{: 8.3f}".format(0.4031) == '   0.403', (-1.5) -> '  -1.500', 1234.5678 -> ' 1234.568'.
        assert_eq!(py_space_float(0.4031, 8, 3), "   0.403");
        assert_eq!(py_space_float(-1.5, 8, 3), "  -1.500");
        assert_eq!(py_space_float(1234.5678, 8, 3), " 1234.568");
    }
}
