//! Output: monodepth2's text block (exact spacing), SfMLearner's table, JSON and per-image CSV.
//!
//! Every report records the protocol it used, ground-truth options included: the JSON under
//! `"protocol"`, the printed report in two `kitti-eval protocol:` / `kitti-eval ground truth:`
//! lines after the reference block (which stays first and byte-exact, for diffing).

use crate::choice::Choice;
use serde::Serialize;

use crate::evaluate::{EvalReport, Mode, Protocol};
use crate::metrics::{Metrics, METRIC_NAMES};
use crate::protocol::{Crop, GtMask, PredKind};
use crate::resize::Coords;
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
    out.push_str(&protocol_lines(report));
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
    protocol: ProtocolDoc<'a>,
    per_image: Vec<FrameDoc<'a>>,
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
            })
            .collect(),
    };
    crate::json::to_text(&doc, true)
}

/// Per-image CSV: `index,drive,frame,side,n_valid,ratio,abs_rel,…,a3` (full precision).
pub fn per_image_csv(report: &EvalReport) -> String {
    let mut out = String::from("index,drive,frame,side,n_valid,ratio");
    for name in METRIC_NAMES {
        out.push(',');
        out.push_str(name);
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
