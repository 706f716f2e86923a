//! `kitti_eval::pose`: the trajectory metrics on cases whose value is known by construction or by
//! hand, the pose-file reader's errors, OXTS conversion (synthetic records and the real sample),
//! and `kitti-eval pose` end to end.

use std::path::{Path, PathBuf};
use std::process::Command;

use kitti_eval::pose::{
    evaluate_pose, identity, mul, parse_kitti_poses, poses_from_oxts, rigid_inverse, sim3_ate, snippet_ate, Mat4,
    EARTH_RADIUS_M,
};

fn rot_z(a: f64) -> Mat4 {
    let (s, c) = a.sin_cos();
    let mut m = identity();
    m[0][0] = c;
    m[0][1] = -s;
    m[1][0] = s;
    m[1][1] = c;
    m
}

fn rot_y(a: f64) -> Mat4 {
    let (s, c) = a.sin_cos();
    let mut m = identity();
    m[0][0] = c;
    m[0][2] = s;
    m[2][0] = -s;
    m[2][2] = c;
    m
}

fn with_t(mut m: Mat4, t: [f64; 3]) -> Mat4 {
    for i in 0..3 {
        m[i][3] = t[i];
    }
    m
}

/// A curving, climbing camera path: yaw turns by 0.05 rad a frame, forward steps of ~1 m.
fn curved(n: usize) -> Vec<Mat4> {
    let mut c = identity();
    let mut out = vec![c];
    for k in 1..n {
        let step = with_t(mul(&rot_y(0.05), &rot_z(0.01 * (k as f64).sin())), [0.1, -0.02 * k as f64 % 0.3, 1.0]);
        c = mul(&c, &step);
        out.push(c);
    }
    out
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol
}

#[test]
fn identical_trajectories_score_zero() {
    // Every snippet's scaled positions equal the ground truth's (s = 1), and the identity
    // similarity fits the positions exactly: both errors are 0 up to rounding.
    let gt = curved(20);
    let m = evaluate_pose(&gt, &gt).unwrap();
    assert_eq!(m.snippet_ate.len(), 16);
    assert!(m.snippet_ate_mean < 1e-12 && m.snippet_ate_std < 1e-12, "{m:?}");
    assert!(m.ate_rmse < 1e-9 && close(m.sim3_scale, 1.0, 1e-9), "{m:?}");
}

#[test]
fn a_trajectory_scaled_by_a_constant_scores_zero() {
    // Scaling every camera position by c scales every relative translation C_i^-1 C_j by c
    // (rotations unchanged), so the per-snippet factor is 1/c and the Sim(3) scale is 1/c:
    // both errors vanish.
    let gt = curved(12);
    let c = 0.037;
    let pred: Vec<Mat4> = gt.iter().map(|m| with_t(*m, [c * m[0][3], c * m[1][3], c * m[2][3]])).collect();
    let m = evaluate_pose(&gt, &pred).unwrap();
    assert!(m.snippet_ate_mean < 1e-9, "{m:?}");
    assert!(m.ate_rmse < 1e-9, "{m:?}");
    assert!(close(m.sim3_scale, 1.0 / c, 1e-6), "{m:?}");
}

#[test]
fn a_rotated_shifted_scaled_copy_scores_zero_in_any_world_frame() {
    // pred_k = W · gt_k with W a rigid change of world, positions then scaled by 3: relative poses
    // are unchanged by W, and positions differ by a similarity, so both metrics are 0.
    let gt = curved(10);
    let w = with_t(mul(&rot_z(0.7), &rot_y(-1.1)), [5.0, -2.0, 9.0]);
    let pred: Vec<Mat4> = gt
        .iter()
        .map(|m| {
            let p = mul(&w, m);
            with_t(p, [3.0 * p[0][3], 3.0 * p[1][3], 3.0 * p[2][3]])
        })
        .collect();
    let m = evaluate_pose(&gt, &pred).unwrap();
    assert!(m.snippet_ate_mean < 1e-9 && m.ate_rmse < 1e-9, "{m:?}");
    assert!(close(m.sim3_scale, 1.0 / 3.0, 1e-9), "{m:?}");
}

#[test]
fn snippet_ate_by_hand() {
    // One 5-frame snippet, no rotation, positions along x: gt 0,1,2,3,4 and pred 0,1,2,3,5.
    // s = Σ g·p / Σ p·p = (0+1+4+9+20) / (0+1+4+9+25) = 34/39; residuals g − s·p =
    // 0, 5/39, 10/39, 15/39, −14/39, squares sum to 546/1521, so ATE = sqrt(546 / 1521 / 5).
    let at = |x: f64| with_t(identity(), [x, 0.0, 0.0]);
    let gt: Vec<Mat4> = [0.0, 1.0, 2.0, 3.0, 4.0].map(at).to_vec();
    let pred: Vec<Mat4> = [0.0, 1.0, 2.0, 3.0, 5.0].map(at).to_vec();
    let ate = snippet_ate(&gt, &pred).unwrap();
    assert_eq!(ate.len(), 1);
    assert!(close(ate[0], (546.0f64 / 1521.0 / 5.0).sqrt(), 1e-14), "{ate:?}");
    // Shifting the prediction's origin changes nothing (each snippet is taken relative to its
    // first frame): pred 10,11,12,13,15 scores the same.
    let shifted: Vec<Mat4> = [10.0, 11.0, 12.0, 13.0, 15.0].map(at).to_vec();
    assert!(close(snippet_ate(&gt, &shifted).unwrap()[0], ate[0], 1e-14));
}

#[test]
fn snippets_use_each_windows_own_frame() {
    // The camera turns 90° about y between frames 0 and 1 and then drives "forward" along its own
    // z: in world x. Relative to frame 1, the later positions are along +z. A prediction that
    // drives along world z (no turn) is right for the window starting at frame 1 only if
    // positions are taken relative to that window's first pose — its rotation included.
    let turn = rot_y(std::f64::consts::FRAC_PI_2);
    let gt: Vec<Mat4> =
        (0..6).map(|k| if k == 0 { identity() } else { with_t(turn, [(k - 1) as f64, 0.0, 0.0]) }).collect();
    let pred: Vec<Mat4> =
        (0..6).map(|k| if k == 0 { identity() } else { with_t(identity(), [0.0, 0.0, (k - 1) as f64]) }).collect();
    let ate = snippet_ate(&gt, &pred).unwrap();
    assert_eq!(ate.len(), 2);
    assert!(ate[1] < 1e-12, "{ate:?}");
}

#[test]
fn sim3_by_hand() {
    // gt ±x, ±y unit points; pred the same with the y points at ±2. Centroids are 0, the
    // cross-covariance is diag(2, 4, 0), so the best rotation is the identity and
    // s = trace / Σ|p|² = (2 + 4) / (1 + 1 + 4 + 4) = 0.6. Residuals: x points 1 − 0.6 = 0.4,
    // y points 1 − 1.2 = −0.2; mean square (2·0.16 + 2·0.04) / 4 = 0.1.
    let gt = [[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, -1.0, 0.0]];
    let pred = [[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, -2.0, 0.0]];
    let (rmse, s) = sim3_ate(&gt, &pred).unwrap();
    assert!(close(s, 0.6, 1e-12), "{s}");
    assert!(close(rmse, 0.1f64.sqrt(), 1e-12), "{rmse}");
    // The same prediction rotated by 1 rad about z and moved: the similarity absorbs both.
    let r = rot_z(1.0);
    let moved: Vec<[f64; 3]> = pred
        .iter()
        .map(|p| [0, 1, 2].map(|i| r[i][0] * p[0] + r[i][1] * p[1] + r[i][2] * p[2] + [7.0, -3.0, 2.0][i]))
        .collect();
    let (rmse2, s2) = sim3_ate(&gt, &moved).unwrap();
    assert!(close(s2, 0.6, 1e-12) && close(rmse2, rmse, 1e-12), "{rmse2} {s2}");
}

#[test]
fn sim3_never_uses_a_reflection() {
    // pred is gt mirrored in x (a reflection, no rotation maps one onto the other). The best
    // proper fit of the four points (±1, 0, 0), (0, ±1, 0) to their mirror images is a rotation
    // by 180° about y (or x) — x is flipped, z too, but z is 0 — so the error is 0 only because
    // the points are planar. With a point off the plane the error must be positive.
    let gt = [[1.0, 0.0, 0.0], [-2.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, -1.0, 1.0]];
    let pred: Vec<[f64; 3]> = gt.iter().map(|p| [-p[0], p[1], p[2]]).collect();
    let (rmse, _) = sim3_ate(&gt, &pred).unwrap();
    assert!(rmse > 0.1, "a reflection would fit exactly; a rotation cannot: {rmse}");
}

#[test]
fn counts_must_match_and_snippets_need_five_frames() {
    let gt = curved(6);
    let err = evaluate_pose(&gt, &gt[..5]).unwrap_err().to_string();
    assert!(err.contains("5 poses") && err.contains("6"), "{err}");
    let err = evaluate_pose(&gt[..4], &gt[..4]).unwrap_err().to_string();
    assert!(err.contains("at least 5"), "{err}");
}

#[test]
fn pose_file_errors_name_the_line() {
    let p = Path::new("traj.txt");
    let one = "1 0 0 0 0 1 0 0 0 0 1 0\n";
    assert_eq!(parse_kitti_poses(p, &format!("{one}\n{one}")).unwrap().len(), 2);
    let err = parse_kitti_poses(p, &format!("{one}1 0 0 0 0 1 0 0 0 0 1\n")).unwrap_err().to_string();
    assert!(err.contains("traj.txt") && err.contains("line 2") && err.contains("11 numbers"), "{err}");
    let err = parse_kitti_poses(p, "1 0 0 0 0 1 0 0 0 0 x 0\n").unwrap_err().to_string();
    assert!(err.contains("line 1") && err.contains("\"x\""), "{err}");
    let err = parse_kitti_poses(p, "2 0 0 0 0 1 0 0 0 0 1 0\n").unwrap_err().to_string();
    assert!(err.contains("not a rotation"), "{err}");
    let err = parse_kitti_poses(p, "nan 0 0 0 0 1 0 0 0 0 1 0\n").unwrap_err().to_string();
    assert!(err.contains("finite"), "{err}");
}

fn write(path: &Path, text: &str) {
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    std::fs::write(path, text).unwrap();
}

/// A date folder whose calibration makes camera 2 = IMU, except the axes: velodyne = IMU
/// (identity), camera 0 from velodyne by the KITTI axis swap (x right = −y_velo, y down = −z_velo,
/// z forward = x_velo), identity rectification, P_rect_02 without baseline.
fn identity_calib(dir: &Path) {
    write(&dir.join("calib_imu_to_velo.txt"), "R: 1 0 0 0 1 0 0 0 1\nT: 0 0 0\n");
    write(&dir.join("calib_velo_to_cam.txt"), "R: 0 -1 0 0 0 -1 1 0 0\nT: 0 0 0\n");
    write(
        &dir.join("calib_cam_to_cam.txt"),
        "R_rect_00: 1 0 0 0 1 0 0 0 1\nP_rect_02: 700 0 600 0 0 700 180 0 0 0 1 0\n",
    );
}

#[test]
fn oxts_north_and_up_moves_map_to_camera_axes() {
    // The IMU (x forward, y left, z up) faces east (yaw 0) and its camera, through the axis swap,
    // looks east: z_cam = east, x_cam = south, y_cam = down. Moving 1e-5° of latitude north is
    // er · 1e-5 · π/180 m of Mercator y at scale cos(lat0) (d/dlat ln tan(π/4 + lat/2) = 1/cos),
    // to first order: camera x = −that. Climbing 2 m is camera y = −2. Turning yaw by +90° (to the
    // north) makes the camera look north.
    let tmp = tempfile::tempdir().unwrap();
    let date = tmp.path().join("2011_01_01");
    identity_calib(&date);
    let drive = date.join("2011_01_01_drive_0001_sync");
    let lat = 49.0;
    let d = 1e-5;
    let rows = [
        format!("{lat} 8.4 100 0 0 0 1 2 3"),
        format!("{} 8.4 100 0 0 0", lat + d),
        format!("{lat} 8.4 102 0 0 0"),
        format!("{lat} 8.4 100 0 0 {}", std::f64::consts::FRAC_PI_2),
    ];
    for (i, r) in rows.iter().enumerate() {
        write(&drive.join(format!("oxts/data/{i:010}.txt")), r);
    }
    let poses = poses_from_oxts(&drive, &date).unwrap();
    assert_eq!(poses.len(), 4);
    assert_eq!(poses[0], identity());
    let north = EARTH_RADIUS_M * d * std::f64::consts::PI / 180.0;
    assert!(
        close(poses[1][0][3], -north, 1e-4) && poses[1][1][3].abs() < 1e-6 && poses[1][2][3].abs() < 1e-6,
        "{:?}",
        poses[1]
    );
    assert!(close(poses[2][1][3], -2.0, 1e-9) && poses[2][0][3].abs() < 1e-9, "{:?}", poses[2]);
    // Looking north = camera x of frame 0 negated (x_cam0 is south): R's third column = (−1, 0, 0).
    let z_axis = [poses[3][0][2], poses[3][1][2], poses[3][2][2]];
    assert!(close(z_axis[0], -1.0, 1e-12) && z_axis[1].abs() < 1e-12 && z_axis[2].abs() < 1e-12, "{z_axis:?}");

    // A gap in the frame numbers is an error naming both frames.
    std::fs::remove_file(drive.join("oxts/data/0000000002.txt")).unwrap();
    let err = poses_from_oxts(&drive, &date).unwrap_err().to_string();
    assert!(err.contains("frames 1 and 3"), "{err}");
    // A drive without oxts/data says what --gt-format oxts wants.
    let err = poses_from_oxts(&date, &date).unwrap_err().to_string();
    assert!(err.contains("oxts/data"), "{err}");
}

fn sample() -> Option<PathBuf> {
    let root = std::env::var_os("SFMDEPTH_KITTI_SAMPLE")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/data/kitti_sample")));
    if root.join("2011_09_26/2011_09_26_drive_0013_sync/oxts/data").is_dir() {
        Some(root)
    } else {
        eprintln!("skipping: real KITTI sample not found at {} (set SFMDEPTH_KITTI_SAMPLE)", root.display());
        None
    }
}

#[test]
fn real_drive_0013_drives_forward_along_camera_z() {
    // Drive 0013 is a car driving down a road for 7.1 s: relative to the first camera-2 frame the
    // car moves mostly forward (+z), stays on the ground (|y| small: y is down), and the camera
    // rotations stay orthonormal through the calibration chain.
    let Some(root) = sample() else { return };
    let date = root.join("2011_09_26");
    let poses = poses_from_oxts(&date.join("2011_09_26_drive_0013_sync"), &date).unwrap();
    assert_eq!(poses.len(), 72);
    let last = poses[71];
    let (x, y, z) = (last[0][3], last[1][3], last[2][3]);
    assert!(z > 20.0 && z > 5.0 * x.abs() && y.abs() < 0.1 * z, "{x} {y} {z}");
    let first = poses[0];
    for i in 0..4 {
        for j in 0..4 {
            assert!(close(first[i][j], identity()[i][j], 1e-9), "{first:?}");
        }
    }
    let back = mul(&rigid_inverse(&last), &last);
    assert!((0..4).all(|i| close(back[i][i], 1.0, 1e-9)));
}

fn kitti_line(m: &Mat4) -> String {
    let v: Vec<String> = (0..3).flat_map(|r| (0..4).map(move |c| format!("{:.17e}", m[r][c]))).collect();
    v.join(" ") + "\n"
}

#[test]
fn cli_pose_prints_and_writes_json() {
    // The binary on a scaled copy (both metrics 0) and on a count mismatch (exit 1, message).
    let tmp = tempfile::tempdir().unwrap();
    let gt = curved(8);
    let pred: Vec<Mat4> = gt.iter().map(|m| with_t(*m, [2.0 * m[0][3], 2.0 * m[1][3], 2.0 * m[2][3]])).collect();
    let (gt_path, pred_path, json) =
        (tmp.path().join("gt.txt"), tmp.path().join("pred.txt"), tmp.path().join("r.json"));
    std::fs::write(&gt_path, gt.iter().map(kitti_line).collect::<String>()).unwrap();
    std::fs::write(&pred_path, pred.iter().map(kitti_line).collect::<String>()).unwrap();
    let bin = env!("CARGO_BIN_EXE_kitti-eval");
    let out = Command::new(bin)
        .args(["pose", "--pred"])
        .arg(&pred_path)
        .arg("--gt")
        .arg(&gt_path)
        .arg("--json")
        .arg(&json)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout} {}", String::from_utf8_lossy(&out.stderr));
    assert!(stdout.contains("4 snippets") && stdout.contains("0.0000 ± 0.0000"), "{stdout}");
    let doc = std::fs::read_to_string(&json).unwrap();
    assert!(doc.contains("\"n_snippets\": 4") && doc.contains("\"ate_rmse\": "), "{doc}");
    let scale: f64 = doc.split("\"sim3_scale\": ").nth(1).unwrap().split(',').next().unwrap().parse().unwrap();
    assert!(close(scale, 0.5, 1e-12), "{doc}");

    std::fs::write(&pred_path, pred[..7].iter().map(kitti_line).collect::<String>()).unwrap();
    let out = Command::new(bin).args(["pose", "--pred"]).arg(&pred_path).arg("--gt").arg(&gt_path).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("7 poses, the ground truth 8"), "{stderr}");
}
