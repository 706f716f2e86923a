//! The scale report of evaluations without median scaling (issue 30): per frame
//! `r = median(gt) / median(pred)` over the scored pixels, and its median, spread and frame count
//! in the printed report, the JSON and the per-image CSV. With median scaling nothing changes
//! (this file checks the absence of every new field; `report_goldens.rs` holds the bytes).

use std::path::{Path, PathBuf};
use std::process::Command;

use kitti_eval::npy;

const H: usize = 30;
const W: usize = 48;
/// Garg crop of a 30×48 map, `[r0, r1) × [c0, c1)`: 0.40810811·30 = 12.2 → 12, 0.99189189·30 =
/// 29.8 → 29, 0.03594771·48 = 1.7 → 1, 0.96405229·48 = 46.3 → 46 (truncated, spec §7).
const CROP: (usize, usize, usize, usize) = (12, 29, 1, 46);
/// Ground truth above the 80 m cap: masked out, like the pixels outside the crop.
const BEYOND_CAP: f32 = 85.0;
/// The prediction wherever the ground truth is not scored. Far from every scored value, so a
/// ratio (or a metric) that took in one of those pixels would move.
const DECOY: f32 = 1.0;

/// Ground truth of frame `i` on half the pixels: multiples of 5 m from 5 to 75 (so 4/5 and 1/2 of
/// them are exact in f32), and 85 m (beyond the cap) on every 11th column.
fn gt_value(i: usize, r: usize, c: usize) -> f32 {
    if (r + c) % 2 != 0 {
        0.0
    } else if c % 11 == 0 {
        BEYOND_CAP
    } else {
        (5 * (1 + (r * 7 + c * 3 + i) % 15)) as f32
    }
}

fn scored(r: usize, c: usize, g: f32) -> bool {
    let (r0, r1, c0, c1) = CROP;
    (r0..r1).contains(&r) && (c0..c1).contains(&c) && g > 0.0 && g < 80.0
}

/// Writes `gt/00000i.npy`, depth predictions `pred/00000i.npy` = `num/den · gt` on the scored
/// pixels (computed in f64: exact in f32 for these ground-truth values) and [`DECOY`] elsewhere,
/// and `split.txt`, one frame per factor.
fn fixture(factors: &[(f64, f64)]) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    let p = |name: &str| dir.path().join(name);
    std::fs::create_dir(p("gt")).unwrap();
    std::fs::create_dir(p("pred")).unwrap();
    let mut split = String::new();
    for (i, &(num, den)) in factors.iter().enumerate() {
        let gt: Vec<f32> = (0..H * W).map(|k| gt_value(i, k / W, k % W)).collect();
        let pred: Vec<f32> = gt
            .iter()
            .enumerate()
            .map(|(k, &g)| if scored(k / W, k % W, g) { (g as f64 * num / den) as f32 } else { DECOY })
            .collect();
        npy::write(&p("gt").join(format!("{i:06}.npy")), &[H, W], &gt).unwrap();
        npy::write(&p("pred").join(format!("{i:06}.npy")), &[H, W], &pred).unwrap();
        split.push_str(&format!("2011_09_26/2011_09_26_drive_0001_sync {} l\n", 10 + i));
    }
    std::fs::write(p("split.txt"), split).unwrap();
    dir
}

/// `kitti-eval eval --pred-kind depth` (default Garg crop and 1e-3 < gt < 80) with `extra`;
/// returns `(stdout, json, csv)`.
fn eval(dir: &Path, extra: &[&str]) -> (String, String, String) {
    let p = |name: &str| -> PathBuf { dir.join(name) };
    let out = Command::new(env!("CARGO_BIN_EXE_kitti-eval"))
        .args(["eval", "--pred-kind", "depth", "--threads", "1"])
        .arg("--pred")
        .arg(p("pred"))
        .arg("--gt")
        .arg(p("gt"))
        .arg("--split")
        .arg(p("split.txt"))
        .arg("--json")
        .arg(p("r.json"))
        .arg("--per-image")
        .arg(p("r.csv"))
        .args(extra)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let read = |name: &str| std::fs::read_to_string(p(name)).unwrap();
    (String::from_utf8(out.stdout).unwrap(), read("r.json"), read("r.csv"))
}

/// The `"scale_ratios"` object of a report, parsed.
fn scale_ratios(doc: &str) -> serde_json::Value {
    let v: serde_json::Value = serde_json::from_str(doc).unwrap();
    v["scale_ratios"].clone()
}

#[test]
fn no_median_reports_the_known_per_frame_scales() {
    // Frame 0 predicts 0.5·g and frame 1 0.8·g (= 4g/5, exact) on exactly the scored pixels, so
    // r = median(g)/median(p) is 2 and 1.25 exactly: p is g times a constant, the order of the
    // pixels and NumPy's even-count mean of the two middles carry over, and the f64 quotient of
    // two exact values is the correctly rounded 2 and 1.25. Over the two frames: median
    // (2 + 1.25)/2 = 1.625, population std |2 − 1.25|/2 = 0.375 (exact), std/med = 0.375/1.625 =
    // 3/13, min 1.25, max 2. The decoys (1 m) outside the crop and beyond the cap would change
    // median(p) if those pixels were taken in.
    let dir = fixture(&[(1.0, 2.0), (4.0, 5.0)]);
    let (text, doc, csv) = eval(dir.path(), &["--no-median"]);

    let s = scale_ratios(&doc);
    assert_eq!(s["median"], 1.625, "{doc}");
    assert_eq!(s["std"], 0.375, "{doc}");
    assert!((s["std_over_median"].as_f64().unwrap() - 3.0 / 13.0).abs() < 1e-15, "{doc}");
    assert_eq!((s["min"].as_f64(), s["max"].as_f64()), (Some(1.25), Some(2.0)), "{doc}");
    assert_eq!(s["n_frames"], 2, "{doc}");
    // In file order, right after the top-level n_frames; the mono-mode fields stay null.
    assert!(
        doc.contains(
            "  \"ratio_median\": null,\n  \"ratio_std\": null,\n  \"n_frames\": 2,\n  \"scale_ratios\": {\"median\": 1.625, \"std\": 0.375, \"std_over_median\": "
        ),
        "{doc}"
    );
    assert!(doc.contains("\"ratio\": null, \"scale_ratio\": 2.0}"), "{doc}");
    assert!(doc.contains("\"ratio\": null, \"scale_ratio\": 1.25}"), "{doc}");
    // Scored without median scaling: abs_rel = |g − p|/g = 0.5 and 0.2 on every pixel, mean 0.35.
    let abs_rel = serde_json::from_str::<serde_json::Value>(&doc).unwrap()["abs_rel"].as_f64().unwrap();
    assert!((abs_rel - 0.35).abs() < 1e-12, "{abs_rel}");

    // The printed line comes right after monodepth2's block, before the protocol record.
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines[0], "   Evaluation - no median scaling, scaling by 1", "{text}");
    assert_eq!(
        lines[4],
        "kitti-eval scale: frames=2 med=1.625 std=0.375 std/med=0.231 min=1.250 max=2.000 \
         (per frame median(gt)/median(pred), no median scaling; 1 = metric scale right)",
        "{text}"
    );
    assert!(lines[5].starts_with("kitti-eval protocol: ") && lines.len() == 7, "{text}");
    // monodepth2's own ratio line belongs to median scaling only.
    assert!(!text.contains("Scaling ratios"), "{text}");

    // The CSV's per-frame r is its last column.
    let rows: Vec<&str> = csv.lines().collect();
    assert!(rows[0].ends_with(",a3,scale_ratio"), "{csv}");
    assert!(rows[1].ends_with(",2") && rows[2].ends_with(",1.25"), "{csv}");
}

#[test]
fn median_mode_outputs_have_no_scale_report() {
    // The default (median scaling) writes what it always wrote: no new field, line or column.
    let dir = fixture(&[(1.0, 2.0), (4.0, 5.0)]);
    let (text, doc, csv) = eval(dir.path(), &[]);
    assert!(!doc.contains("scale_ratio"), "{doc}");
    assert!(!text.contains("kitti-eval scale:"), "{text}");
    assert!(csv.lines().next().unwrap().ends_with(",a3"), "{csv}");
    // The applied ratios are the same r: median scaling makes both frames exact.
    assert!(doc.contains("\"ratio_median\": 1.625,"), "{doc}");
}

#[test]
fn stereo_ratio_is_taken_before_the_clamp() {
    // Predictions p = g, scaled by stereo's 5.4: r = 1/5.4 per frame (to rounding), however far
    // beyond the 80 m clamp 5.4·g lies. Taken after the clamp, r would be near median(g)/80 ≈ 0.5.
    let dir = fixture(&[(1.0, 1.0), (1.0, 1.0)]);
    let (text, doc, csv) = eval(dir.path(), &["--mode", "stereo"]);
    let s = scale_ratios(&doc);
    for key in ["median", "min", "max"] {
        assert!((s[key].as_f64().unwrap() - 1.0 / 5.4).abs() < 1e-12, "{key}: {doc}");
    }
    assert!(s["std"].as_f64().unwrap() < 1e-12 && s["n_frames"] == 2, "{doc}");
    assert!(
        text.contains("kitti-eval scale: frames=2 med=0.185 std=0.000 std/med=0.000 min=0.185 max=0.185 "),
        "{text}"
    );
    assert!(csv.lines().next().unwrap().ends_with(",scale_ratio"), "{csv}");
}

#[test]
fn a_frame_without_a_defined_ratio_is_left_out_and_null() {
    // Frame 1 predicts 0 m on every scored pixel (clamped to 1e-3 m for its metrics): median(p) =
    // 0, r = ∞, undefined. It is still scored, its r is null, and the summary is frame 0's r = 2.
    let dir = fixture(&[(1.0, 2.0), (0.0, 1.0)]);
    let (text, doc, csv) = eval(dir.path(), &["--no-median"]);
    let s = scale_ratios(&doc);
    assert_eq!(
        (s["median"].as_f64(), s["std"].as_f64(), s["n_frames"].as_u64()),
        (Some(2.0), Some(0.0), Some(1)),
        "{doc}"
    );
    assert!(doc.contains("\"n_frames\": 2,") && doc.contains("\"scale_ratio\": null}"), "{doc}");
    assert!(
        text.contains("kitti-eval scale: frames=1 med=2.000 std=0.000 std/med=0.000 min=2.000 max=2.000 "),
        "{text}"
    );
    let rows: Vec<&str> = csv.lines().collect();
    assert!(rows[1].ends_with(",2") && rows[2].ends_with(','), "{csv}");
}
