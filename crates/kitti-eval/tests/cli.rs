//! The command line end to end on small synthetic fixtures: text block, JSON, CSV, and every
//! bad-input case of the issue (clear message naming the file, exit code 1, no panic).
// Spec §4.1/§12.4 values are copied verbatim (9 significant digits round-trip f32 exactly).
#![allow(clippy::excessive_precision)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use kitti_eval::npy;

const H: usize = 24;
const W: usize = 40;
const N: usize = 3;

/// Ground truth of frame `i`: integer depths 5..24 m on a third of the pixels, 0 elsewhere.
fn gt_value(i: usize, r: usize, c: usize) -> f32 {
    if (r + c + i) % 3 == 0 {
        (5 + (r * 7 + c * 3 + i) % 20) as f32
    } else {
        0.0
    }
}

fn gt_map(i: usize) -> Vec<f32> {
    (0..H * W).map(|p| gt_value(i, p / W, p % W)).collect()
}

struct Fixture {
    dir: tempfile::TempDir,
}

impl Fixture {
    /// Dense GT folder `gt/00000i.npy`, split file, and depth predictions `pred/00000i.npy` = factor · gt
    /// (holes filled with 7 m so the prediction is dense).
    fn new(factor: f32) -> Fixture {
        let dir = tempfile::tempdir().unwrap();
        let f = Fixture { dir };
        std::fs::create_dir(f.p("gt")).unwrap();
        std::fs::create_dir(f.p("pred")).unwrap();
        let mut split = String::new();
        for i in 0..N {
            let g = gt_map(i);
            npy::write(&f.p("gt").join(format!("{i:06}.npy")), &[H, W], &g).unwrap();
            let p: Vec<f32> = g.iter().map(|&d| if d > 0.0 { d * factor } else { 7.0 }).collect();
            npy::write(&f.p("pred").join(format!("{i:06}.npy")), &[H, W], &p).unwrap();
            split.push_str(&format!("2011_09_26/2011_09_26_drive_0001_sync {} l\n", 10 + i));
        }
        std::fs::write(f.p("split.txt"), split).unwrap();
        f
    }

    fn p(&self, name: &str) -> PathBuf {
        self.dir.path().join(name)
    }
}

fn run(args: &[&str], paths: &[(&str, &Path)]) -> Output {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_kitti-eval"));
    cmd.args(args);
    for (flag, path) in paths {
        cmd.arg(flag).arg(path);
    }
    cmd.output().unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn fails_with(o: &Output, needles: &[&str]) {
    let e = stderr(o);
    assert_eq!(o.status.code(), Some(1), "exit code; stderr: {e}");
    assert!(e.starts_with("kitti-eval: error: "), "{e}");
    assert!(!e.contains("panicked"), "{e}");
    for n in needles {
        assert!(e.contains(n), "stderr lacks {n:?}: {e}");
    }
}

#[test]
fn median_scaling_undoes_a_global_factor_text_and_json() {
    // p = 2·g exactly (×2 is exact in f32), so ratio = median(g)/median(2g) = 0.5 exactly and the
    // scaled prediction equals g: every error is 0, every threshold 1.
    let f = Fixture::new(2.0);
    let json = f.p("r.json");
    let csv = f.p("r.csv");
    let o = run(
        &["eval", "--pred-kind", "depth", "--crop", "none"],
        &[
            ("--pred", &f.p("pred")),
            ("--gt", &f.p("gt")),
            ("--split", &f.p("split.txt")),
            ("--json", &json),
            ("--per-image", &csv),
        ],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    // monodepth2's block, spacing exact (spec §11).
    let expected = "   Mono evaluation - using median scaling\n \
                    Scaling ratios | med: 0.500 | std: 0.000\n\n   \
                    abs_rel |   sq_rel |     rmse | rmse_log |       a1 |       a2 |       a3 | \n\
                    &   0.000  &   0.000  &   0.000  &   0.000  &   1.000  &   1.000  &   1.000  \\\\\n";
    // Then the protocol record (the block stays first and exact, for diffing against monodepth2).
    let text = String::from_utf8(o.stdout).unwrap();
    assert!(text.starts_with(expected), "{text}");
    let rest: Vec<&str> = text[expected.len()..].lines().collect();
    assert_eq!(rest.len(), 2, "{text}");
    assert!(
        rest[0]
            .starts_with("kitti-eval protocol: preset=monodepth2 eval_split=eigen pred_kind=depth mode=mono crop=none"),
        "{text}"
    );
    assert!(rest[1].starts_with("kitti-eval ground truth: type=dense-maps"), "{text}");
    let doc = std::fs::read_to_string(&json).unwrap();
    for key in
        ["\"abs_rel\": 0.0,", "\"a1\": 1.0,", "\"ratio_median\": 0.5,", "\"ratio_std\": 0.0,", "\"n_frames\": 3,"]
    {
        assert!(doc.contains(key), "{key} missing in {doc}");
    }
    assert!(doc.contains("\"drive\": \"2011_09_26/2011_09_26_drive_0001_sync\", \"frame\": 11"), "{doc}");
    let csv = std::fs::read_to_string(&csv).unwrap();
    assert_eq!(csv.lines().count(), 1 + N);
    assert!(csv.lines().nth(2).unwrap().starts_with("1,2011_09_26/2011_09_26_drive_0001_sync,11,l,"), "{csv}");
}

#[test]
fn fixed_scale_without_median_gives_the_hand_computed_metrics() {
    // p = 1.25·g (exact in f32 for integer g): |g−p|/g = 0.25 → abs_rel 0.25; (g−p)²/g = g/16 →
    // sq_rel = mean(g)/16; rmse = sqrt(mean(g²))/4; rmse_log = ln 1.25; max(g/p, p/g) = 1.25 exactly,
    // which is not < 1.25 (strict), so a1 = 0 while a2 = a3 = 1. Means over images of the per-image values.
    let f = Fixture::new(1.25);
    let json = f.p("r.json");
    let o = run(
        &["eval", "--pred-kind", "depth", "--crop", "none", "--no-median"],
        &[("--pred", &f.p("pred")), ("--gt", &f.p("gt")), ("--json", &json)],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let (mut sq_rel, mut rmse) = (0.0, 0.0);
    for i in 0..N {
        let g: Vec<f64> = gt_map(i).into_iter().filter(|&d| d > 0.0).map(f64::from).collect();
        let n = g.len() as f64;
        sq_rel += g.iter().sum::<f64>() / n / 16.0 / N as f64;
        rmse += (g.iter().map(|v| v * v).sum::<f64>() / n).sqrt() / 4.0 / N as f64;
    }
    let text = String::from_utf8(o.stdout).unwrap();
    let values = format!(
        "&{:>8.3}  &{:>8.3}  &{:>8.3}  &{:>8.3}  &   0.000  &   1.000  &   1.000  \\\\",
        0.25,
        sq_rel,
        rmse,
        1.25f64.ln()
    );
    assert!(text.contains(&values), "{text}\nexpected {values}");
    assert!(!text.contains("Scaling ratios"), "{text}");
    let doc = std::fs::read_to_string(&json).unwrap();
    assert!(doc.contains("\"abs_rel\": 0.25,") && doc.contains("\"ratio_median\": null"), "{doc}");
}

#[test]
fn stereo_mode_scales_by_5_4_without_median() {
    // p = g / 5.4 (rounded to f32), so 5.4·p = g up to f32 rounding: errors ~1e-7, thresholds 1.
    let f = Fixture::new(1.0 / 5.4);
    let o = run(
        &["eval", "--pred-kind", "depth", "--crop", "none", "--mode", "stereo"],
        &[("--pred", &f.p("pred")), ("--gt", &f.p("gt"))],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let text = String::from_utf8(o.stdout).unwrap();
    assert!(text.starts_with("   Stereo evaluation - disabling median scaling, scaling by 5.4\n\n"), "{text}");
    assert!(
        text.contains("&   0.000  &   0.000  &   0.000  &   0.000  &   1.000  &   1.000  &   1.000  \\\\"),
        "{text}"
    );
}

#[test]
fn results_do_not_depend_on_the_thread_count() {
    let f = Fixture::new(1.7);
    let mut docs = Vec::new();
    for t in ["1", "3"] {
        let json = f.p(&format!("r{t}.json"));
        let o = run(
            &["eval", "--pred-kind", "depth", "--threads", t],
            &[("--pred", &f.p("pred")), ("--gt", &f.p("gt")), ("--json", &json)],
        );
        assert!(o.status.success(), "{}", stderr(&o));
        docs.push(std::fs::read_to_string(&json).unwrap());
    }
    assert_eq!(docs[0], docs[1]);
}

#[test]
fn missing_prediction_names_the_file_and_split_line() {
    let f = Fixture::new(2.0);
    std::fs::remove_file(f.p("pred").join("000001.npy")).unwrap();
    let o = run(
        &["eval", "--pred-kind", "depth"],
        &[("--pred", &f.p("pred")), ("--gt", &f.p("gt")), ("--split", &f.p("split.txt"))],
    );
    fails_with(&o, &["000001.npy", "split line 2", "2011_09_26_drive_0001_sync 0000000011 l"]);
}

#[test]
fn count_mismatch_says_both_counts() {
    let f = Fixture::new(2.0);
    let data = vec![0.1f32; 5 * H * W];
    let stack = f.p("stack.npy");
    npy::write(&stack, &[5, H, W], &data).unwrap();
    let o = run(&["eval"], &[("--pred", &stack), ("--gt", &f.p("gt"))]);
    fails_with(&o, &["5 predictions vs 3 ground-truth frames", "one prediction per split line"]);
}

#[test]
fn stack_shape_mismatch() {
    let f = Fixture::new(2.0);
    let stack = f.p("stack.npy");
    npy::write(&stack, &[3, H * W], &vec![0.1f32; 3 * H * W]).unwrap();
    let o = run(&["eval"], &[("--pred", &stack), ("--gt", &f.p("gt"))]);
    fails_with(&o, &["stack.npy", "shape [3, 960]", "expected (N, h, w)"]);
}

#[test]
fn nan_and_inf_in_predictions() {
    for (bad, word) in [(f32::NAN, "NaN"), (f32::INFINITY, "infinite")] {
        let f = Fixture::new(2.0);
        let mut p = gt_map(2);
        p[5 * W + 7] = bad;
        npy::write(&f.p("pred").join("000002.npy"), &[H, W], &p).unwrap();
        let o = run(&["eval", "--pred-kind", "depth"], &[("--pred", &f.p("pred")), ("--gt", &f.p("gt"))]);
        fails_with(&o, &["000002.npy", word, "row 5, col 7"]);
    }
}

#[test]
fn frame_without_valid_ground_truth() {
    let f = Fixture::new(2.0);
    // All ground truth beyond the 80 m cap: nothing survives the eigen mask.
    npy::write(&f.p("gt").join("000001.npy"), &[H, W], &vec![90.0f32; H * W]).unwrap();
    let o = run(
        &["eval", "--pred-kind", "depth"],
        &[("--pred", &f.p("pred")), ("--gt", &f.p("gt")), ("--split", &f.p("split.txt"))],
    );
    fails_with(&o, &["split line 2", "no valid ground-truth pixel"]);
}

#[test]
fn truncated_npy_and_pickled_object_npy() {
    let f = Fixture::new(2.0);
    let path = f.p("pred").join("000000.npy");
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() - 10]).unwrap();
    let o = run(&["eval"], &[("--pred", &f.p("pred")), ("--gt", &f.p("gt"))]);
    fails_with(&o, &["000000.npy", "truncated .npy"]);

    // An object array, as numpy writes monodepth2's ragged gt_depths (payload: a pickle).
    let mut obj = npy::header_bytes("|O", &[697]);
    obj.extend_from_slice(b"\x80\x02cnumpy.core.multiarray\n_reconstruct\nq\x00.");
    std::fs::write(&path, obj).unwrap();
    let o = run(&["eval"], &[("--pred", &f.p("pred")), ("--gt", &f.p("gt"))]);
    fails_with(&o, &["000000.npy", "pickle"]);
}

#[test]
fn gt_npz_that_is_not_a_zip_is_named() {
    let f = Fixture::new(2.0);
    let npz = f.p("gt_depths.npz");
    std::fs::write(&npz, b"PK\x03\x04 not really").unwrap();
    let o = run(&["eval"], &[("--pred", &f.p("pred")), ("--gt", &npz)]);
    fails_with(&o, &["gt_depths.npz", "not a valid .npz"]);
}

#[test]
fn corrupt_png_ground_truth() {
    let f = Fixture::new(2.0);
    std::fs::remove_file(f.p("gt").join("000001.npy")).unwrap();
    let png = kitti_eval::png16::encode(W, H, &vec![256u16 * 10; H * W]);
    std::fs::write(f.p("gt").join("000001.png"), &png[..png.len() / 2]).unwrap();
    let o = run(&["eval", "--pred-kind", "depth"], &[("--pred", &f.p("pred")), ("--gt", &f.p("gt"))]);
    fails_with(&o, &["000001.png", "PNG"]);
    // An 8-bit PNG is not a KITTI depth map.
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, 4, 4);
        enc.set_color(png::ColorType::Grayscale);
        enc.set_depth(png::BitDepth::Eight);
        enc.write_header().unwrap().write_image_data(&[1u8; 16]).unwrap();
    }
    std::fs::write(f.p("gt").join("000001.png"), out).unwrap();
    let o = run(&["eval", "--pred-kind", "depth"], &[("--pred", &f.p("pred")), ("--gt", &f.p("gt"))]);
    fails_with(&o, &["000001.png", "16-bit grayscale"]);
}

/// `doc` with its `"ground_truth": {…}` object (one line, no nested braces) removed.
fn without_ground_truth(doc: &str) -> String {
    let start = doc.find("\"ground_truth\": {").expect("ground_truth recorded");
    let end = start + doc[start..].find('}').expect("closed");
    format!("{}{}", &doc[..start], &doc[end + 1..])
}

/// A raw tree with calibration A of spec §12.4 and two scans (drive 0001 frames 0 and 1).
fn raw_fixture(dir: &Path) -> PathBuf {
    let date = dir.join("raw/2011_09_26");
    let velo = date.join("2011_09_26_drive_0001_sync/velodyne_points/data");
    std::fs::create_dir_all(&velo).unwrap();
    std::fs::write(date.join("calib_velo_to_cam.txt"), "R: 0 -1 0 0 0 -1 1 0 0\nT: 0 -0.08 -0.27\n").unwrap();
    std::fs::write(
        date.join("calib_cam_to_cam.txt"),
        "calib_time: 09-Jan-2012 13:57:47\nS_rect_02: 1.200000e+03 3.600000e+02\nR_rect_00: 1 0 0 0 1 0 0 0 1\nP_rect_02: 700 0 600 45 0 700 180 0.2 0 0 1 0.003\n",
    )
    .unwrap();
    // Point 11 of §12.4 lands at (179, 599) inside the Garg crop; point 6 at (59, 0) outside it.
    let pts: [[f32; 4]; 2] =
        [[50.2669983, 0.0617142841, -0.0804857165, 0.5], [30.2670002, 25.7331429, 5.06237125, 0.5]];
    let bytes: Vec<u8> = pts.iter().flatten().flat_map(|v| v.to_le_bytes()).collect();
    for frame in 0..2 {
        std::fs::write(velo.join(format!("{frame:010}.bin")), &bytes).unwrap();
    }
    std::fs::write(
        dir.join("split.txt"),
        "2011_09_26/2011_09_26_drive_0001_sync 0000000000 l\n2011_09_26/2011_09_26_drive_0001_sync 1 l\n",
    )
    .unwrap();
    dir.join("raw")
}

#[test]
fn export_gt_and_raw_root_agree_on_a_synthetic_tree() {
    let tmp = tempfile::tempdir().unwrap();
    let raw = raw_fixture(tmp.path());
    let split = tmp.path().join("split.txt");
    let gt = tmp.path().join("gt");
    let o = run(&["export-gt"], &[("--raw", &raw), ("--split", &split), ("--out", &gt)]);
    assert!(o.status.success(), "{}", stderr(&o));
    let exported = kitti_eval::gt::ExportedGt::load(&gt).unwrap();
    // §12.4: (179, 599) = 50.2669983 and (59, 0) = 30.2670002 (LiDAR x).
    assert_eq!(exported.frame(1).pixels, vec![59 * 1200, 179 * 1200 + 599]);
    assert_eq!(exported.frame(1).depth, vec![30.2670002, 50.2669983]);
    // A prediction of constant disparity 0.05 (20 m) evaluated against both forms of --gt.
    let pred = tmp.path().join("pred.npy");
    npy::write(&pred, &[2, 8, 16], &vec![0.05f32; 2 * 8 * 16]).unwrap();
    let mut docs = Vec::new();
    for (k, g) in [&gt, &raw].into_iter().enumerate() {
        let json = tmp.path().join(format!("r{k}.json"));
        let o =
            run(&["eval", "--no-median"], &[("--pred", &pred), ("--gt", g), ("--split", &split), ("--json", &json)]);
        assert!(o.status.success(), "{}", stderr(&o));
        docs.push(std::fs::read_to_string(&json).unwrap());
    }
    // Identical but for the record of where the ground truth came from (both: LiDAR x, correct key).
    let (a, b) = (without_ground_truth(&docs[0]), without_ground_truth(&docs[1]));
    assert_eq!(a, b);
    assert!(docs[0].contains("\"ground_truth\": {\"type\": \"export-gt\""), "{}", docs[0]);
    assert!(docs[1].contains("\"ground_truth\": {\"type\": \"kitti-raw\""), "{}", docs[1]);
    for d in &docs {
        assert!(d.contains("\"source\": \"velodyne\", \"gt_depth\": \"lidar\", \"legacy_sub2ind\": false}"), "{d}");
    }
    // Only the pixel inside the Garg crop counts: g = 50.267, p = 1/0.05 (f32 0.05 → 19.99999955…).
    let p = 1.0 / (0.05f32 as f64);
    let g = 50.2669983f32 as f64;
    assert!(docs[0].contains(&format!("\"abs_rel\": {},", (g - p).abs() / g)), "{}", docs[0]);
    assert!(docs[0].contains("\"n_valid\": 1,"), "{}", docs[0]);
}

#[test]
fn truncated_scan_and_corrupt_calibration() {
    let tmp = tempfile::tempdir().unwrap();
    let raw = raw_fixture(tmp.path());
    let split = tmp.path().join("split.txt");
    let scan = raw.join("2011_09_26/2011_09_26_drive_0001_sync/velodyne_points/data/0000000001.bin");
    std::fs::write(&scan, [0u8; 15]).unwrap();
    let o = run(&["export-gt"], &[("--raw", &raw), ("--split", &split), ("--out", &tmp.path().join("gt"))]);
    fails_with(&o, &["0000000001.bin", "not a multiple of 16"]);
    let cam = raw.join("2011_09_26/calib_cam_to_cam.txt");
    std::fs::write(&cam, "S_rect_02: 1200 360\nR_rect_00: 1 0 0 0 1 0 0 0 1\nP_rect_02: 700 0 600\n").unwrap();
    let o = run(&["export-gt"], &[("--raw", &raw), ("--split", &split), ("--out", &tmp.path().join("gt"))]);
    fails_with(&o, &["calib_cam_to_cam.txt", "P_rect_02", "3 numbers, expected 12"]);
}

#[test]
fn usage_errors_exit_2() {
    let o = run(&["eval", "--pred-kind", "nonsense"], &[]);
    assert_eq!(o.status.code(), Some(2));
    let o = run(&["--help"], &[]);
    assert_eq!(o.status.code(), Some(0));
    assert!(String::from_utf8_lossy(&o.stdout).contains("offsets.npy"));
}

#[test]
fn sfmlearner_preset_prints_its_table() {
    // SfMLearner's eval_depth.py format: "{:>10}, " headers and "{:10.4f}, " values, d1_all = 0
    // for Eigen. Depth input (the preset's default), p = 2·g → median scaling gives exact zeros.
    let f = Fixture::new(2.0);
    let o =
        run(&["eval", "--protocol", "sfmlearner", "--crop", "none"], &[("--pred", &f.p("pred")), ("--gt", &f.p("gt"))]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = String::from_utf8(o.stdout).unwrap();
    let expected =
        "   abs_rel,     sq_rel,        rms,    log_rms,     d1_all,         a1,         a2,         a3\n    \
                    0.0000,     0.0000,     0.0000,     0.0000,     0.0000,     1.0000,     1.0000,     1.0000\n";
    // The reference table first, exactly; then the protocol record.
    assert!(text.starts_with(expected), "{text}");
    let rest: Vec<&str> = text[expected.len()..].lines().collect();
    assert_eq!(rest.len(), 2, "{text}");
    assert!(
        rest[0]
            .starts_with("kitti-eval protocol: preset=sfmlearner eval_split=eigen pred_kind=depth mode=mono crop=none"),
        "{text}"
    );
    assert!(rest[1].starts_with("kitti-eval ground truth: type=dense-maps source=unknown"), "{text}");
}

#[test]
fn eigen_benchmark_split_uses_positive_mask_without_crop() {
    // monodepth2's eigen_benchmark: mask g > 0, no crop, no 80 m cap on the ground truth; a GT
    // pixel at 90 m then still counts (the prediction is clamped to 80): |90 − 80|/90 enters abs_rel.
    let f = Fixture::new(1.0);
    let mut g = gt_map(0);
    g[0] = 90.0;
    npy::write(&f.p("gt").join("000000.npy"), &[H, W], &g).unwrap();
    let mut p = g.clone();
    p.iter_mut().for_each(|v| {
        if *v == 0.0 {
            *v = 7.0
        }
    });
    npy::write(&f.p("pred").join("000000.npy"), &[H, W], &p).unwrap();
    let json = f.p("r.json");
    let o = run(
        &["eval", "--eval-split", "eigen_benchmark", "--pred-kind", "depth", "--no-median"],
        &[("--pred", &f.p("pred")), ("--gt", &f.p("gt")), ("--json", &json)],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let doc = std::fs::read_to_string(&json).unwrap();
    assert!(doc.contains("\"eval_split\": \"eigen_benchmark\"") && doc.contains("\"crop\": \"none\""), "{doc}");
    let n0 = gt_map(0).iter().filter(|&&d| d > 0.0).count() + usize::from(gt_map(0)[0] == 0.0);
    let abs_rel_0 = (10.0 / 90.0) / n0 as f64;
    let expected = abs_rel_0 / N as f64;
    let got: f64 = doc.split("\"abs_rel\": ").nth(1).unwrap().split(',').next().unwrap().parse().unwrap();
    assert!((got - expected).abs() < 1e-12, "{got} vs {expected}");
}

#[test]
fn export_gt_is_independent_of_the_thread_count_and_matches_the_library() {
    // 24 scans of 6000 points (more than one 4096-point read chunk each) with duplicates, written
    // with --threads 1 and --threads 3: the folders must be byte-identical (frames are computed
    // independently and written in split order), and each frame must equal the library's
    // `depth_map_from_scan` on the parsed points (a different read path: whole file, no streaming).
    let tmp = tempfile::tempdir().unwrap();
    let raw = raw_fixture(tmp.path());
    let velo = raw.join("2011_09_26/2011_09_26_drive_0001_sync/velodyne_points/data");
    let calib = kitti_eval::calib::camera_calib(&raw.join("2011_09_26"), 2).unwrap();
    let mut split = String::new();
    let mut scans = Vec::new();
    for frame in 0..24u32 {
        let pts: Vec<[f32; 4]> = (0..6000u32)
            .map(|i| {
                let k = i.wrapping_mul(2654435761).wrapping_add(frame * 97);
                let x = 2.0 + (k % 4000) as f32 / 100.0 - 3.0; // some x < 0 (dropped)
                let (u, v) = ((k >> 7) % 1300, (k >> 17) % 400); // some off-image
                                                                 // Calibration A: u ≈ 600 − 700·y/x, v ≈ 180 − 700·z/x (+ small offsets).
                [x, (600.0 - u as f32) * x / 700.0, (180.0 - v as f32) * x / 700.0, 0.5]
            })
            .collect();
        let bytes: Vec<u8> = pts.iter().flatten().flat_map(|v| v.to_le_bytes()).collect();
        std::fs::write(velo.join(format!("{frame:010}.bin")), &bytes).unwrap();
        split.push_str(&format!("2011_09_26/2011_09_26_drive_0001_sync {frame} l\n"));
        scans.push(pts);
    }
    let split_path = tmp.path().join("split24.txt");
    std::fs::write(&split_path, split).unwrap();
    for legacy in [false, true] {
        let mut outs = Vec::new();
        for threads in ["1", "3"] {
            let gt = tmp.path().join(format!("gt_{legacy}_{threads}"));
            let mut args = vec!["export-gt", "--threads", threads];
            if legacy {
                args.push("--legacy-sub2ind");
            }
            let o = run(&args, &[("--raw", &raw), ("--split", &split_path), ("--out", &gt)]);
            assert!(o.status.success(), "{}", stderr(&o));
            outs.push(gt);
        }
        for name in ["offsets.npy", "shapes.npy", "pixels.npy", "depth.npy", "index.tsv", "kitti_gt.json"] {
            assert_eq!(
                std::fs::read(outs[0].join(name)).unwrap(),
                std::fs::read(outs[1].join(name)).unwrap(),
                "{name}"
            );
        }
        let exported = kitti_eval::gt::ExportedGt::load(&outs[0]).unwrap();
        for (i, pts) in scans.iter().enumerate() {
            let expected =
                kitti_eval::velodyne::depth_map_from_scan(pts, &calib, kitti_eval::velodyne::GtDepth::Lidar, legacy);
            assert!(expected.iter().filter(|&&d| d > 0.0).count() > 1000, "frame {i} too sparse to test");
            assert_eq!(exported.frame(i).to_dense(), expected, "frame {i}, legacy {legacy}");
        }
    }
}
