//! Output: monodepth2's text block (exact spacing), SfMLearner's table, JSON and per-image CSV.
//!
//! Every report records the protocol it used, ground-truth options included: the JSON under
//! `"protocol"`, the printed report in two `kitti-eval protocol:` / `kitti-eval ground truth:`
//! lines after the reference block (which stays first and byte-exact, for diffing).

use crate::choice::Choice;
use crate::evaluate::{EvalReport, Mode, Protocol};
use crate::metrics::METRIC_NAMES;
use crate::protocol::GtMask;

/// Python's `"{: W.Pf}".format(x)`: a space where the sign would be, right-aligned to `width`.
fn py_space_float(x: f64, width: usize, prec: usize) -> String {
    let body = if x.is_sign_negative() && x != 0.0 { format!("{x:.prec$}") } else { format!(" {x:.prec$}") };
    format!("{body:>width$}")
}

/// The text the reference evaluator prints: monodepth2's block (or SfMLearner's table for that preset).
pub(crate) fn text_block(report: &EvalReport) -> String {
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
pub(crate) fn protocol_lines(report: &EvalReport) -> String {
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

fn json_f64(v: f64) -> String {
    if v.is_finite() {
        let s = format!("{v}");
        // JSON numbers: `1` is fine, but keep floats recognisable as floats.
        if s.contains('.') || s.contains('e') || s.contains("inf") {
            s
        } else {
            format!("{s}.0")
        }
    } else {
        "null".into()
    }
}

fn json_opt(v: Option<f64>) -> String {
    v.map(json_f64).unwrap_or_else(|| "null".into())
}

fn json_str(s: &str) -> String {
    let mut out = String::from("\"");
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            c if (c as u32) < 0x20 => out.push_str(&format!("\\u{:04x}", c as u32)),
            c => out.push(c),
        }
    }
    out.push('"');
    out
}

/// The JSON document: mean metrics, ratio summary, `n_frames`, options, and `per_image`.
pub fn json(report: &EvalReport) -> String {
    let mut out = String::from("{\n");
    for (name, v) in METRIC_NAMES.iter().zip(report.mean.to_array()) {
        out.push_str(&format!("  \"{name}\": {},\n", json_f64(v)));
    }
    out.push_str(&format!("  \"ratio_median\": {},\n", json_opt(report.ratio_median)));
    out.push_str(&format!("  \"ratio_std\": {},\n", json_opt(report.ratio_std)));
    out.push_str(&format!("  \"n_frames\": {},\n", report.frames.len()));
    let (p, o, g) = (&report.protocol, &report.options, &report.ground_truth);
    let name = json_str;
    let null_or = |v: Option<String>| v.unwrap_or_else(|| "null".into());
    let (mask, mask_min, mask_max) = match p.gt_mask {
        GtMask::Range { min, max } => ("range", json_f64(min), json_f64(max)),
        GtMask::Positive => ("positive", "null".into(), "null".into()),
    };
    let ground_truth = format!(
        "{{\"type\": {}, \"path\": {}, \"source\": {}, \"gt_depth\": {}, \"legacy_sub2ind\": {}}}",
        json_str(g.kind),
        null_or(g.path.as_ref().map(|p| json_str(&p.to_string_lossy()))),
        null_or(g.source.map(|s| json_str(s.name()))),
        null_or(g.gt_depth_name().map(json_str)),
        null_or(g.legacy_sub2ind.map(|b| b.to_string())),
    );
    out.push_str(&format!(
        "  \"protocol\": {{\"preset\": {}, \"eval_split\": {}, \"pred_kind\": {}, \"crop\": {}, \"median_scaling\": {}, \"scale\": {}, \
         \"min_depth\": {}, \"max_depth\": {}, \"mode\": {}, \"mask\": \"{mask}\", \"mask_min\": {mask_min}, \"mask_max\": {mask_max}, \
         \"resize_coords\": {}, \"eigen_to_benchmark\": {}, \"ground_truth\": {ground_truth}}},\n",
        name(o.protocol.name()),
        name(o.eval_split.name()),
        name(p.pred_kind.name()),
        name(p.crop.name()),
        p.median_scaling,
        json_f64(p.scale),
        json_f64(p.clamp_min),
        json_f64(p.clamp_max),
        name(o.mode.name()),
        name(p.coords.name()),
        o.eigen_to_benchmark,
    ));
    out.push_str("  \"per_image\": [");
    for (k, f) in report.frames.iter().enumerate() {
        out.push_str(if k == 0 { "\n    {" } else { ",\n    {" });
        out.push_str(&format!("\"index\": {}", f.index));
        if let Some(e) = &f.entry {
            out.push_str(&format!(
                ", \"drive\": {}, \"frame\": {}, \"side\": \"{}\"",
                json_str(&e.drive),
                e.frame,
                e.side
            ));
        }
        for (name, v) in METRIC_NAMES.iter().zip(f.result.metrics.to_array()) {
            out.push_str(&format!(", \"{name}\": {}", json_f64(v)));
        }
        out.push_str(&format!(", \"n_valid\": {}, \"ratio\": {}}}", f.result.n_valid, json_opt(f.result.ratio)));
    }
    out.push_str(if report.frames.is_empty() { "]\n}\n" } else { "\n  ]\n}\n" });
    out
}

/// Per-image CSV: `index,drive,frame,side,n_valid,ratio,abs_rel,…,a3` (full precision).
pub(crate) fn per_image_csv(report: &EvalReport) -> String {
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
