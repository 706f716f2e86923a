//! Spec §12.4 (velodyne → depth map, synthetic calibrations A and B) and §12.5 (devkit metrics).
// Spec §4.1/§12.4 values are copied verbatim (9 significant digits round-trip f32 exactly).
#![allow(clippy::excessive_precision)]

use std::path::Path;

use kitti_eval::calib::camera_calib;
use kitti_eval::velodyne::{depth_map_from_scan, GtDepth};

// The devkit metrics are a test reference, not part of the library.
#[path = "support/devkit.rs"]
mod devkit;
use devkit::devkit_metrics;

fn write_calib(dir: &Path, r: &str, t: &str, r_rect: &str, p: &str, size: &str) {
    std::fs::write(
        dir.join("calib_velo_to_cam.txt"),
        format!("calib_time: 15-Mar-2012 11:37:16\nR: {r}\nT: {t}\ndelta_f: 0 0\ndelta_c: 0 0\n"),
    )
    .unwrap();
    std::fs::write(
        dir.join("calib_cam_to_cam.txt"),
        format!("calib_time: 09-Jan-2012 13:57:47\ncorner_dist: 9.950000e-02\nS_rect_02: {size}\nR_rect_00: {r_rect}\nP_rect_02: {p}\n"),
    )
    .unwrap();
}

fn nonzero(map: &[f32], w: usize) -> Vec<(usize, usize, f32)> {
    map.iter().enumerate().filter(|(_, &d)| d != 0.0).map(|(i, &d)| (i / w, i % w, d)).collect()
}

/// Calibration A points of spec §12.4, in file order (x y z r as float32).
const POINTS_A: [[f32; 4]; 13] = [
    [10.2670002, 7.20457125, -0.3662, 0.5],
    [12.2670002, 8.62800026, -0.426771432, 0.5],
    [8.2670002, 5.77371407, -0.307914287, 0.5],
    [20.2670002, 17.1902866, 3.63380003, 0.5],
    [21.2670002, 18.0167141, 3.81951427, 0.5],
    [22.2670002, 18.8402863, 4.00522852, 0.5],
    [30.2670002, 25.7331429, 5.06237125, 0.5],
    [40.2669983, 34.290287, 6.83379984, 0.5],
    [5.2670002, -4.22399998, 0.790942848, 0.5],
    [9.2670002, -7.65771437, -2.39991426, 0.5],
    [9.2670002, -7.66028595, 0.948085725, 0.5],
    [50.2669983, 0.0617142841, -0.0804857165, 0.5],
    [-5.0, 0.0, 0.0, 0.5],
];

fn calib_a() -> kitti_eval::calib::CameraCalib {
    let dir = tempfile::tempdir().unwrap();
    write_calib(
        dir.path(),
        "0 -1 0 0 0 -1 1 0 0",
        "0 -0.08 -0.27",
        "1 0 0 0 1 0 0 0 1",
        "700 0 600 45 0 700 180 0.2 0 0 1 0.003",
        "1.200000e+03 3.600000e+02",
    );
    camera_calib(dir.path(), 2).unwrap()
}

#[test]
fn calibration_a_lidar_depth_legacy_and_correct_key() {
    // Expected pixels and values copied from spec §12.4 (computed there in f64 from the formulas).
    let c = calib_a();
    assert_eq!((c.width, c.height), (1200, 360));
    let legacy = nonzero(&depth_map_from_scan(&POINTS_A, &c, GtDepth::Lidar, true), 1200);
    assert_eq!(
        legacy,
        vec![
            (49, 1, 21.2670002),
            (57, 1199, 5.2670002),
            (58, 0, 5.2670002), // false duplicate of (57, 1199) under the buggy key: its min is written here
            (59, 0, 30.2670002),
            (179, 599, 50.2669983),
            (199, 99, 8.2670002),
            (359, 1199, 9.2670002),
        ]
    );
    let correct = nonzero(&depth_map_from_scan(&POINTS_A, &c, GtDepth::Lidar, false), 1200);
    let mut expected = legacy.clone();
    expected[2] = (58, 0, 40.2669983);
    assert_eq!(correct, expected);
}

#[test]
fn calibration_a_camera_depth() {
    // Spec §12.4: the points were built so that w = z_cam + 0.003 is 21, 5, 5 / 40, 30, 50, 8, 9
    // to f32 precision.
    let c = calib_a();
    for (legacy, third) in [(true, 5.0f32), (false, 40.0)] {
        let got = nonzero(&depth_map_from_scan(&POINTS_A, &c, GtDepth::Camera, legacy), 1200);
        let pixels: Vec<(usize, usize)> = got.iter().map(|&(r, c, _)| (r, c)).collect();
        assert_eq!(pixels, vec![(49, 1), (57, 1199), (58, 0), (59, 0), (179, 599), (199, 99), (359, 1199)]);
        let expected = [21.0f32, 5.0, third, 30.0, 50.0, 8.0, 9.0];
        for (&(_, _, d), e) in got.iter().zip(expected) {
            assert!((d - e).abs() <= 4e-6 * e, "{d} vs {e} (legacy {legacy})");
        }
    }
}

#[test]
fn calibration_b_ties_round_half_even() {
    // Spec §12.4 B: (300.5, 100.5) twice → round-half-even 300, 100 → minus one → (99, 299),
    // min(1, 2) = 1; (301.5, 101.5) → 302, 102 → (101, 301); (0.5, 0.5) → 0 → −1 → dropped.
    let dir = tempfile::tempdir().unwrap();
    write_calib(dir.path(), "0 -1 0 0 0 -1 1 0 0", "0 0 0", "1 0 0 0 1 0 0 0 1", "1 0 0 0 0 1 0 0 0 0 1 0", "640 480");
    let c = camera_calib(dir.path(), 2).unwrap();
    let pts =
        [[1.0, -300.5, -100.5, 0.0], [2.0, -601.0, -201.0, 0.0], [1.0, -301.5, -101.5, 0.0], [4.0, -2.0, -2.0, 0.0]];
    for legacy in [true, false] {
        let got = nonzero(&depth_map_from_scan(&pts, &c, GtDepth::Lidar, legacy), 640);
        assert_eq!(got, vec![(99, 299, 1.0), (101, 301, 1.0)]);
    }
}

#[test]
fn devkit_golden_of_spec_12_5() {
    // GT and prediction patterns and the f64 reference values are those of spec §12.5.
    let (w, h) = (20usize, 12usize);
    let mut g16 = vec![0u16; w * h];
    let mut p16 = vec![0u16; w * h];
    for r in 0..h {
        for c in 0..w {
            if (r * 5 + c * 3) % 4 == 0 {
                g16[r * w + c] = (256 * (5 + (r * c) % 30) + (r * 7 + c) % 256) as u16;
            }
            let mut p = (256 * (6 + (r + c) % 25) + (r * 3 + c * 11) % 256) as u16;
            if (r * 2 + c) % 7 == 0 || r == 0 {
                p = 0;
            }
            p16[r * w + c] = p;
        }
    }
    let m = devkit_metrics(&g16, &p16, w, h).unwrap();
    assert_eq!(m.n_valid, 60);
    let close = |a: f64, b: f64, name: &str| assert!((a - b).abs() <= 1e-8 * b.abs().max(1.0), "{name}: {a} vs {b}");
    close(m.mae, 7.802018229, "mae");
    close(m.rmse, 9.817250146, "rmse");
    close(m.imae, 0.04391443951, "imae");
    close(m.irmse, 0.0626314775, "irmse");
    close(m.log_mae, 0.5279991433, "log_mae");
    close(m.log_rmse, 0.6838923893, "log_rmse");
    close(m.silog, 0.6230574991, "silog");
    close(m.abs_rel, 0.8016516044, "abs_rel");
    close(m.sq_rel, 1.5144061, "sq_rel");
}
