//! Checks on the real KITTI sample (`shared/data/kitti_sample`, or `SFMDEPTH_KITTI_SAMPLE`);
//! each test prints a message and passes vacuously when the sample is absent.
// Spec §4.1/§12.4 values are copied verbatim (9 significant digits round-trip f32 exactly).
#![allow(clippy::excessive_precision)]

use std::path::PathBuf;

use kitti_eval::calib::camera_calib;
use kitti_eval::png16;
use kitti_eval::velodyne::{depth_map_from_scan, read_scan, GtDepth};

fn sample() -> Option<PathBuf> {
    let root = std::env::var_os("SFMDEPTH_KITTI_SAMPLE")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/data/kitti_sample")));
    if root.join("2011_09_26/calib_cam_to_cam.txt").is_file() {
        Some(root)
    } else {
        eprintln!("skipping: real KITTI sample not found at {} (set SFMDEPTH_KITTI_SAMPLE)", root.display());
        None
    }
}

#[test]
fn calibration_2011_09_26_matches_the_spec_sanity_value() {
    let Some(root) = sample() else { return };
    let c = camera_calib(&root.join("2011_09_26"), 2).unwrap();
    assert_eq!((c.width, c.height), (1242, 375));
    // M = P_rect_02 · R_rect_00 · Tv of spec §4.1 (9 significant digits there).
    let expected = [
        6.09695409e+02,
        -7.21421597e+02,
        -1.25125855e+00,
        -1.23041806e+02,
        1.80384202e+02,
        7.64479802e+00,
        -7.19651474e+02,
        -1.01016688e+02,
        9.99945389e-01,
        1.24365378e-04,
        1.04513030e-02,
        -2.69386912e-01,
    ];
    for (i, (&a, &e)) in c.velo_to_image.iter().zip(&expected).enumerate() {
        assert!((a - e).abs() <= 1e-8 * e.abs().max(1e-3) + 1e-12, "M[{i}] = {a}, expected {e}");
    }
    // Spec §4.1: velo (10, 0, −1) → col 614, row 248; (20, 2, −1.5) → col 538, row 232.
    let map = depth_map_from_scan(&[[10.0, 0.0, -1.0, 1.0], [20.0, 2.0, -1.5, 1.0]], &c, GtDepth::Lidar, false);
    assert_eq!(map[248 * 1242 + 614], 10.0);
    assert_eq!(map[232 * 1242 + 538], 20.0);
    assert_eq!(map.iter().filter(|&&d| d != 0.0).count(), 2);
}

#[test]
fn camera_depth_lidar_map_agrees_with_the_annotated_map() {
    // Drive 0001 frame 5: the annotated map (Uhrig et al.) is built from accumulated LiDAR in camera
    // depth at the geometrically correct pixel; our map is one pixel up-left (round − 1, §4.1).
    // Where both exist, camera depth must agree to a median relative difference below 1 %; the
    // legacy LiDAR-x depth is ~0.27 m too deep, so it must disagree more (the test discriminates).
    let Some(root) = sample() else { return };
    let calib = camera_calib(&root.join("2011_09_26"), 2).unwrap();
    let scan =
        read_scan(&root.join("2011_09_26/2011_09_26_drive_0001_sync/velodyne_points/data/0000000005.bin")).unwrap();
    let ann =
        png16::read(&root.join(
            "data_depth_annotated/train/2011_09_26_drive_0001_sync/proj_depth/groundtruth/image_02/0000000005.png",
        ))
        .unwrap();
    assert_eq!((ann.width, ann.height), (calib.width, calib.height));
    let ann = png16::depth_from_png16(&ann);
    let w = calib.width;
    let median_rel = |gt_depth| {
        let map = depth_map_from_scan(&scan, &calib, gt_depth, false);
        let mut rel = Vec::new();
        for r in 0..calib.height - 1 {
            for c in 0..w - 1 {
                let (l, a) = (map[r * w + c], ann[(r + 1) * w + c + 1]);
                if l > 0.0 && a > 0.0 {
                    rel.push(((l - a).abs() / a) as f64);
                }
            }
        }
        assert!(rel.len() > 5000, "only {} overlapping pixels", rel.len());
        kitti_eval::metrics::median(&mut rel)
    };
    let camera = median_rel(GtDepth::Camera);
    let lidar = median_rel(GtDepth::Lidar);
    assert!(camera < 0.01, "camera-depth median relative difference {camera}");
    assert!(lidar > camera, "lidar {lidar} vs camera {camera}");
}

#[test]
fn export_then_eval_on_the_three_eigen_frames() {
    // Predicting the ground truth itself (as depth, at full size) must give abs_rel = 0 and
    // a1 = 1 with ratio 1: the pairing, the crop and the mask then only select pixels.
    let Some(root) = sample() else { return };
    let split_text = std::fs::read_to_string(root.join("splits/eigen/test_files.txt")).unwrap();
    let lines: Vec<&str> = split_text
        .lines()
        .filter(|l| {
            l.starts_with("2011_09_26/2011_09_26_drive_0013_sync ")
                && ["0000000000", "0000000005", "0000000010"].iter().any(|f| l.contains(f))
        })
        .collect();
    assert_eq!(lines.len(), 3);
    let tmp = tempfile::tempdir().unwrap();
    let split = tmp.path().join("split.txt");
    std::fs::write(&split, lines.join("\n") + "\n").unwrap();
    let gt_dir = tmp.path().join("gt");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_kitti-eval"))
        .args(["export-gt", "--raw"])
        .arg(&root)
        .arg("--split")
        .arg(&split)
        .arg("--out")
        .arg(&gt_dir)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let gt = kitti_eval::gt::ExportedGt::load(&gt_dir).unwrap();
    let entries = gt.entries.as_ref().expect("an export-gt folder records its split");
    assert_eq!(entries.len(), 3);
    // Each frame equals the direct projection of its scan.
    let calib = camera_calib(&root.join("2011_09_26"), 2).unwrap();
    let pred_dir = tmp.path().join("pred");
    std::fs::create_dir(&pred_dir).unwrap();
    for (i, e) in entries.iter().enumerate() {
        let scan = read_scan(&e.velodyne_path(&root)).unwrap();
        let dense = depth_map_from_scan(&scan, &calib, GtDepth::Lidar, false);
        assert_eq!(gt.frame(i).to_dense(), dense, "frame {i}");
        // Fill holes so the prediction is dense and positive.
        let pred: Vec<f32> = dense.iter().map(|&d| if d > 0.0 { d } else { 10.0 }).collect();
        kitti_eval::npy::write(&pred_dir.join(format!("{i:06}.npy")), &[375, 1242], &pred).unwrap();
    }
    let json = tmp.path().join("r.json");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_kitti-eval"))
        .args(["eval", "--pred-kind", "depth", "--pred"])
        .arg(&pred_dir)
        .arg("--gt")
        .arg(&gt_dir)
        .arg("--split")
        .arg(&split)
        .arg("--json")
        .arg(&json)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(
        text.contains("&   0.000  &   0.000  &   0.000  &   0.000  &   1.000  &   1.000  &   1.000  \\\\"),
        "{text}"
    );
    assert!(text.contains(" Scaling ratios | med: 1.000 | std: 0.000"), "{text}");
    let doc = std::fs::read_to_string(&json).unwrap();
    assert!(doc.contains("\"n_frames\": 3"), "{doc}");
}
