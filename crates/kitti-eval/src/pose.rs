//! Camera trajectories: KITTI odometry pose files, KITTI raw OXTS converted to camera-2 poses,
//! and the two trajectory metrics of `kitti-eval pose`.
//!
//! A trajectory is a list of 4×4 **camera-to-world** matrices `C_k` (`X_world = C_k · X_cam_k`),
//! one per frame, in the camera frame of docs/design.md (x right, y down, z forward). The world is
//! arbitrary; every metric here is invariant to it.
//!
//! Metrics ([`evaluate_pose`]):
//!
//! * **Snippet ATE** (SfMLearner's odometry protocol, Zhou et al. 2017): for every window of
//!   [`SNIPPET_LEN`] consecutive frames `i … i+4`, both trajectories are expressed relative to the
//!   window's first frame (`C_i⁻¹ C_{i+j}`), the predicted positions `p_j` are scaled by the least
//!   squares factor `s = Σ g·p / Σ p·p` onto the ground-truth positions `g_j`, and
//!   `ATE = sqrt(mean_j |g_j − s·p_j|²)`; reported as mean ± population standard deviation over
//!   the windows. (SfMLearner's script divides `sqrt(Σ_j |…|²)` by the window length instead,
//!   i.e. its figures are ours divided by `sqrt(5)`.)
//! * **Whole-trajectory ATE**: the RMSE of the positions after the similarity transform
//!   (rotation, translation and scale; Umeyama 1991) that best maps the predicted positions onto
//!   the ground truth. The rotation is found with Horn's (1987) quaternion method, which gives
//!   the same proper rotation as Umeyama's reflection-corrected SVD.
//!
//! Both align scale, so a trajectory known only up to scale (monocular depth) is scored fairly.

// Small fixed-size matrix code reads as the formulas with explicit row/column indices.
#![allow(clippy::needless_range_loop)]

use std::path::{Path, PathBuf};

use crate::calib::CalibFile;
use crate::error::{Error, Result};
use crate::mat4::{affine_inverse, orthonormality_error, rigid, translation, with_translation};
pub use crate::mat4::{identity, mul, rigid_inverse, Mat4};

/// Frames per snippet of SfMLearner's odometry protocol.
pub const SNIPPET_LEN: usize = 5;
/// Equatorial earth radius in metres (WGS84), the devkit's `er` of `convertOxtsToPose`.
pub const EARTH_RADIUS_M: f64 = 6_378_137.0;
/// Largest entry of `|RᵀR − I|` accepted in a pose file: KITTI's own files carry ~7 significant
/// digits (≈1e-6); anything far beyond is not a rotation.
pub(crate) const ROTATION_TOLERANCE: f64 = 1e-3;
/// How many numbers of an OXTS line are read: lat (deg), lon (deg), alt (m), roll, pitch, yaw (rad).
const OXTS_FIELDS: usize = 6;

crate::choice::choice_enum! {
    /// Where ground-truth poses come from (`--gt-format`).
    #[derive(Debug, Clone, Copy, PartialEq, Eq)]
    pub enum GtFormat {
        /// KITTI odometry pose file: 12 numbers per line, the first 3 rows of camera-to-world.
        Kitti = "kitti",
        /// A KITTI raw drive folder: `<drive>/oxts/data/*.txt` with the date folder's calibration.
        Oxts = "oxts",
    }
}

/// Parses a KITTI odometry pose file: one pose per non-blank line, 12 finite numbers, the first
/// three rows of the 4×4 matrix, row-major. `path` only names the file in errors.
pub fn parse_kitti_poses(path: &Path, text: &str) -> Result<Vec<Mat4>> {
    let mut poses = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line_no = i + 1;
        if line.trim().is_empty() {
            continue;
        }
        let mut nums = Vec::with_capacity(12);
        for tok in line.split_whitespace() {
            let v: f64 = tok.parse().map_err(|_| {
                Error::format(
                    path,
                    format!("line {line_no}: {:?} is not a number", tok.chars().take(40).collect::<String>()),
                )
            })?;
            if !v.is_finite() {
                return Err(Error::format(path, format!("line {line_no}: {tok} is not a finite number")));
            }
            nums.push(v);
        }
        if nums.len() != 12 {
            return Err(Error::format(
                path,
                format!(
                    "line {line_no}: {} numbers, expected 12 (KITTI pose format: the first 3 rows of the 4x4 \
                     camera-to-world matrix, row-major)",
                    nums.len()
                ),
            ));
        }
        let mut m = identity();
        for (r, row) in m.iter_mut().take(3).enumerate() {
            row.copy_from_slice(&nums[r * 4..r * 4 + 4]);
        }
        let err = orthonormality_error(&m);
        if err > ROTATION_TOLERANCE {
            return Err(Error::format(
                path,
                format!("line {line_no}: the 3x3 block is not a rotation (|R^T R - I| reaches {err:.3e})"),
            ));
        }
        poses.push(m);
    }
    Ok(poses)
}

/// Reads a KITTI odometry pose file (see [`parse_kitti_poses`]).
pub fn read_kitti_poses(path: &Path) -> Result<Vec<Mat4>> {
    let bytes = crate::input::read(path)?;
    let text = std::str::from_utf8(&bytes).map_err(|_| Error::format(path, "pose file is not UTF-8 text"))?;
    parse_kitti_poses(path, text)
}

/// `T_world_imu` of one OXTS record, after the KITTI devkit's `convertOxtsToPose`: Mercator
/// position with `scale = cos(lat₀)` of the drive's first latitude (x east, y north, z up, metres)
/// and orientation `Rz(yaw) · Ry(pitch) · Rx(roll)`.
pub(crate) fn world_from_oxts(lat_deg: f64, lon_deg: f64, alt_m: f64, rpy: [f64; 3], mercator_scale: f64) -> Mat4 {
    let pi = std::f64::consts::PI;
    let tx = mercator_scale * lon_deg * pi * EARTH_RADIUS_M / 180.0;
    let ty = mercator_scale * EARTH_RADIUS_M * ((90.0 + lat_deg) * pi / 360.0).tan().ln();
    let (sr, cr) = rpy[0].sin_cos();
    let (sp, cp) = rpy[1].sin_cos();
    let (sy, cy) = rpy[2].sin_cos();
    let rx = rigid(&[1.0, 0.0, 0.0, 0.0, cr, -sr, 0.0, sr, cr], &[0.0; 3]);
    let ry = rigid(&[cp, 0.0, sp, 0.0, 1.0, 0.0, -sp, 0.0, cp], &[0.0; 3]);
    let rz = rigid(&[cy, -sy, 0.0, sy, cy, 0.0, 0.0, 0.0, 1.0], &[0.0; 3]);
    let mut m = mul(&rz, &mul(&ry, &rx));
    m[0][3] = tx;
    m[1][3] = ty;
    m[2][3] = alt_m;
    m
}

/// `T_cam2_imu` (IMU points → rectified camera-2 points) from a date folder's calibration:
///
/// `T_cam2_imu = T_cam2_rect · R_rect_00 · T_cam0_velo · T_velo_imu`
///
/// with `T_velo_imu = [R | T]` of `calib_imu_to_velo.txt`, `T_cam0_velo = [R | T]` of
/// `calib_velo_to_cam.txt`, `R_rect_00` of `calib_cam_to_cam.txt` (unrectified camera 0 →
/// rectified frame), and `T_cam2_rect = [I | b]`, `b = K⁻¹ · P_rect_02[:, 3]` with `K` the left
/// 3×3 block of `P_rect_02` — the offset of camera 2 from the rectified camera 0 (≈ 6 cm along x).
pub(crate) fn cam2_from_imu(calib_dir: &Path) -> Result<Mat4> {
    let imu_path = calib_dir.join("calib_imu_to_velo.txt");
    let velo_path = calib_dir.join("calib_velo_to_cam.txt");
    let cam_path = calib_dir.join("calib_cam_to_cam.txt");
    let imu = CalibFile::read(&imu_path)?;
    let velo = CalibFile::read(&velo_path)?;
    let cam = CalibFile::read(&cam_path)?;
    let velo_imu = rigid(&imu.get(&imu_path, "R", 9)?, &imu.get(&imu_path, "T", 3)?);
    let cam0_velo = rigid(&velo.get(&velo_path, "R", 9)?, &velo.get(&velo_path, "T", 3)?);
    let rect = rigid(&cam.get(&cam_path, "R_rect_00", 9)?, &[0.0; 3]);
    let p = cam.get(&cam_path, "P_rect_02", 12)?;
    // K is upper triangular: solve K b = p4 by back substitution.
    let (fx, s, cx, fy, cy, k22) = (p[0], p[1], p[2], p[5], p[6], p[10]);
    if fx == 0.0 || fy == 0.0 || k22 == 0.0 || p[4] != 0.0 || p[8] != 0.0 || p[9] != 0.0 {
        return Err(Error::format(&cam_path, "P_rect_02's left 3x3 block is not an upper-triangular camera matrix"));
    }
    let bz = p[11] / k22;
    let by = (p[7] - cy * bz) / fy;
    let bx = (p[3] - s * by - cx * bz) / fx;
    let cam2_rect = rigid(&[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0], &[bx, by, bz]);
    let m = mul(&cam2_rect, &mul(&rect, &mul(&cam0_velo, &velo_imu)));
    for (path, t) in [(&imu_path, &velo_imu), (&velo_path, &cam0_velo), (&cam_path, &rect)] {
        let err = orthonormality_error(t);
        if err > ROTATION_TOLERANCE {
            return Err(Error::format(path, format!("rotation is not orthonormal (|R^T R - I| reaches {err:.3e})")));
        }
    }
    Ok(m)
}

fn read_oxts_record(path: &Path) -> Result<([f64; 3], [f64; 3])> {
    let text = String::from_utf8(crate::input::read(path)?)
        .map_err(|_| Error::format(path, "an OXTS record is not UTF-8 text"))?;
    let mut v = [0.0; OXTS_FIELDS];
    let mut toks = text.split_whitespace();
    for (i, slot) in v.iter_mut().enumerate() {
        let tok = toks.next().ok_or_else(|| {
            Error::format(path, format!("{i} numbers, expected at least {OXTS_FIELDS} (lat lon alt roll pitch yaw …)"))
        })?;
        *slot = tok
            .parse::<f64>()
            .ok()
            .filter(|x| x.is_finite())
            .ok_or_else(|| Error::format(path, format!("field {}: {tok:?} is not a finite number", i + 1)))?;
    }
    // The Mercator projection of `world_from_oxts` is finite only strictly inside the poles.
    if !(v[0] > -90.0 && v[0] < 90.0) {
        return Err(Error::format(path, format!("latitude {} (field 1) is outside (-90, 90) degrees", v[0])));
    }
    if !(-180.0..=180.0).contains(&v[1]) {
        return Err(Error::format(path, format!("longitude {} (field 2) is outside [-180, 180] degrees", v[1])));
    }
    Ok(([v[0], v[1], v[2]], [v[3], v[4], v[5]]))
}

/// The OXTS files of a drive, `<drive>/oxts/data/NNNNNNNNNN.txt`, in frame order; the frame
/// numbers must be consecutive (each pose pairs with one prediction line).
pub(crate) fn oxts_files(drive: &Path) -> Result<Vec<PathBuf>> {
    let dir = drive.join("oxts").join("data");
    let entries = std::fs::read_dir(&dir).map_err(|e| match Error::io(&dir, e) {
        Error::NotFound { path, .. } => Error::NotFound {
            path,
            hint: " (--gt-format oxts wants a KITTI raw drive folder with oxts/data/*.txt)".into(),
        },
        other => other,
    })?;
    let mut frames: Vec<(u64, PathBuf)> = Vec::new();
    for entry in entries {
        let path = entry.map_err(|e| Error::io(&dir, e))?.path();
        if path.extension().and_then(|e| e.to_str()) != Some("txt") {
            continue;
        }
        let stem = path.file_stem().and_then(|s| s.to_str()).unwrap_or("");
        let n: u64 = stem
            .parse()
            .map_err(|_| Error::format(&path, "OXTS files must be named by frame number (0000000000.txt)"))?;
        frames.push((n, path));
    }
    frames.sort();
    if frames.is_empty() {
        return Err(Error::format(&dir, "no OXTS files (*.txt)"));
    }
    for w in frames.windows(2) {
        if w[1].0 != w[0].0 + 1 {
            return Err(Error::format(
                &dir,
                format!("frames {} and {} are not consecutive: a pose would pair with the wrong frame", w[0].0, w[1].0),
            ));
        }
    }
    Ok(frames.into_iter().map(|(_, p)| p).collect())
}

/// Camera-2 camera-to-world poses of a KITTI raw drive from its OXTS records, relative to the
/// first frame (whose pose is the identity):
///
/// `C_k = T_cam2_imu · T_world_imu(0)⁻¹ · T_world_imu(k) · T_cam2_imu⁻¹`
///
/// with `T_world_imu` of `world_from_oxts` (Mercator scale from frame 0's latitude) and
/// `T_cam2_imu` of `cam2_from_imu` read from `calib_dir` (the date folder).
pub fn poses_from_oxts(drive: &Path, calib_dir: &Path) -> Result<Vec<Mat4>> {
    let files = oxts_files(drive)?;
    let cam2_imu = cam2_from_imu(calib_dir)?;
    let imu_cam2 = affine_inverse(&cam2_imu);
    let records = files.iter().map(|p| read_oxts_record(p)).collect::<Result<Vec<_>>>()?;
    let scale = (records[0].0[0] * std::f64::consts::PI / 180.0).cos();
    let world_imu: Vec<Mat4> = records.iter().map(|(p, rpy)| world_from_oxts(p[0], p[1], p[2], *rpy, scale)).collect();
    // W_0⁻¹ W_k with the translations subtracted first: Mercator coordinates are ~10⁶ m, and
    // −R_0ᵀ t_0 + R_0ᵀ t_k would leave ~1e-10 m of rounding even in frame 0.
    let w0 = world_imu[0];
    let rel = |w: &Mat4| -> Mat4 {
        let mut d = *w;
        for row in d.iter_mut().take(3) {
            row[3] = 0.0;
        }
        let mut r = mul(&rigid_inverse(&with_translation(&w0, [0.0; 3])), &d);
        let dt = [w[0][3] - w0[0][3], w[1][3] - w0[1][3], w[2][3] - w0[2][3]];
        for (i, row) in r.iter_mut().take(3).enumerate() {
            row[3] = (0..3).map(|k| w0[k][i] * dt[k]).sum();
        }
        r
    };
    // C_0 = A · A⁻¹ = I up to rounding.
    Ok(world_imu.iter().map(|w| mul(&cam2_imu, &mul(&rel(w), &imu_cam2))).collect())
}

/// Reads ground-truth poses: a KITTI pose file, or a drive folder's OXTS (`calib`: the date
/// folder; default the drive's parent).
pub fn read_gt_poses(gt: &Path, format: GtFormat, calib: Option<&Path>) -> Result<Vec<Mat4>> {
    match format {
        GtFormat::Kitti => {
            if calib.is_some() {
                return Err(Error::Invalid {
                    what: "--calib".into(),
                    why: "only for --gt-format oxts; a KITTI pose file needs none".into(),
                });
            }
            read_kitti_poses(gt)
        }
        GtFormat::Oxts => {
            let default = gt.parent().map(Path::to_path_buf).unwrap_or_default();
            poses_from_oxts(gt, calib.unwrap_or(&default))
        }
    }
}

/// Scores of one predicted trajectory against ground truth.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseMetrics {
    /// Frames in each trajectory.
    pub n_frames: usize,
    /// ATE of every 5-frame snippet, in metres (ground-truth units), by first frame.
    pub snippet_ate: Vec<f64>,
    /// Mean of `snippet_ate`, metres.
    pub snippet_ate_mean: f64,
    /// Population standard deviation of `snippet_ate`, metres.
    pub snippet_ate_std: f64,
    /// Position RMSE after the Sim(3) alignment, metres.
    pub ate_rmse: f64,
    /// Scale of that alignment (ground-truth units per prediction unit).
    pub sim3_scale: f64,
}

/// Least-squares scale `s = Σ g·p / Σ p·p` of `p` onto `g`; 0 when every `p` is zero (then
/// `s·p = 0` whatever `s`, so the error does not depend on the choice).
fn ls_scale(g: &[[f64; 3]], p: &[[f64; 3]]) -> f64 {
    let num: f64 = g.iter().zip(p).map(|(a, b)| dot(a, b)).sum();
    let den: f64 = p.iter().map(|b| dot(b, b)).sum();
    if den > 0.0 {
        num / den
    } else {
        0.0
    }
}

fn dot(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn dist2(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    (0..3).map(|i| (a[i] - b[i]).powi(2)).sum()
}

fn check_pair(gt: &[Mat4], pred: &[Mat4], min: usize) -> Result<()> {
    if gt.len() != pred.len() {
        return Err(Error::Mismatch {
            what: format!("the prediction has {} poses, the ground truth {}", pred.len(), gt.len()),
            why: "one pose per frame of the same frames is needed".into(),
        });
    }
    if gt.len() < min {
        return Err(Error::Invalid {
            what: format!("{} poses", gt.len()),
            why: format!("the snippet ATE needs at least {min}"),
        });
    }
    Ok(())
}

/// ATE of every [`SNIPPET_LEN`]-frame window (see the module docs), by first frame.
pub fn snippet_ate(gt: &[Mat4], pred: &[Mat4]) -> Result<Vec<f64>> {
    check_pair(gt, pred, SNIPPET_LEN)?;
    let rel = |poses: &[Mat4]| -> Vec<[f64; 3]> {
        let inv = rigid_inverse(&poses[0]);
        poses.iter().map(|c| translation(&mul(&inv, c))).collect()
    };
    Ok((0..=gt.len() - SNIPPET_LEN)
        .map(|i| {
            let g = rel(&gt[i..i + SNIPPET_LEN]);
            let p = rel(&pred[i..i + SNIPPET_LEN]);
            let s = ls_scale(&g, &p);
            let sp: Vec<[f64; 3]> = p.iter().map(|v| [s * v[0], s * v[1], s * v[2]]).collect();
            (g.iter().zip(&sp).map(|(a, b)| dist2(a, b)).sum::<f64>() / SNIPPET_LEN as f64).sqrt()
        })
        .collect())
}

/// Eigen-decomposition of a symmetric 4×4 matrix by cyclic Jacobi rotations; returns the
/// largest eigenvalue and its unit eigenvector.
fn largest_eigen_sym4(mut a: [[f64; 4]; 4]) -> (f64, [f64; 4]) {
    let mut v = identity();
    let norm: f64 = a.iter().flatten().map(|x| x * x).sum::<f64>().sqrt();
    for _sweep in 0..100 {
        let off: f64 = (0..4)
            .flat_map(|i| (0..4).filter(move |&j| j != i).map(move |j| (i, j)))
            .map(|(i, j)| a[i][j].powi(2))
            .sum();
        if off.sqrt() <= 1e-15 * norm || off == 0.0 {
            break;
        }
        for p in 0..3 {
            for q in p + 1..4 {
                if a[p][q] == 0.0 {
                    continue;
                }
                // Rotation angle that zeroes a[p][q] (Golub & Van Loan, symmetric Schur).
                let tau = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
                let t = tau.signum() / (tau.abs() + (1.0 + tau * tau).sqrt());
                let c = 1.0 / (1.0 + t * t).sqrt();
                let s = t * c;
                for k in 0..4 {
                    let (akp, akq) = (a[k][p], a[k][q]);
                    a[k][p] = c * akp - s * akq;
                    a[k][q] = s * akp + c * akq;
                }
                for k in 0..4 {
                    let (apk, aqk) = (a[p][k], a[q][k]);
                    a[p][k] = c * apk - s * aqk;
                    a[q][k] = s * apk + c * aqk;
                }
                for row in v.iter_mut() {
                    let (vp, vq) = (row[p], row[q]);
                    row[p] = c * vp - s * vq;
                    row[q] = s * vp + c * vq;
                }
            }
        }
    }
    let best = (0..4).max_by(|&i, &j| a[i][i].total_cmp(&a[j][j])).unwrap_or(0);
    (a[best][best], [v[0][best], v[1][best], v[2][best], v[3][best]])
}

/// The similarity `y ≈ s·R·x + t` that minimises `Σ |y_i − (s R x_i + t)|²` (Umeyama 1991, with
/// Horn's quaternion rotation); returns `(rmse, s)`. When every `x_i` is the same point the
/// scale is 0 and `y` is fitted by its mean.
pub fn sim3_ate(gt: &[[f64; 3]], pred: &[[f64; 3]]) -> Result<(f64, f64)> {
    if gt.len() != pred.len() || gt.is_empty() {
        return Err(Error::Mismatch {
            what: format!("{} predicted and {} ground-truth positions", pred.len(), gt.len()),
            why: "the alignment needs the same number, at least one".into(),
        });
    }
    let n = gt.len() as f64;
    let mean = |ps: &[[f64; 3]]| -> [f64; 3] {
        let mut m = [0.0; 3];
        for p in ps {
            for i in 0..3 {
                m[i] += p[i] / n;
            }
        }
        m
    };
    let (mx, my) = (mean(pred), mean(gt));
    let xc: Vec<[f64; 3]> = pred.iter().map(|p| [p[0] - mx[0], p[1] - mx[1], p[2] - mx[2]]).collect();
    let yc: Vec<[f64; 3]> = gt.iter().map(|p| [p[0] - my[0], p[1] - my[1], p[2] - my[2]]).collect();
    // S[a][b] = Σ x_a y_b (x: prediction, y: ground truth).
    let mut s = [[0.0; 3]; 3];
    for (x, y) in xc.iter().zip(&yc) {
        for a in 0..3 {
            for b in 0..3 {
                s[a][b] += x[a] * y[b];
            }
        }
    }
    let [[sxx, sxy, sxz], [syx, syy, syz], [szx, szy, szz]] = s;
    let nmat = [
        [sxx + syy + szz, syz - szy, szx - sxz, sxy - syx],
        [syz - szy, sxx - syy - szz, sxy + syx, szx + sxz],
        [szx - sxz, sxy + syx, -sxx + syy - szz, syz + szy],
        [sxy - syx, szx + sxz, syz + szy, -sxx - syy + szz],
    ];
    let (lambda, q) = largest_eigen_sym4(nmat);
    let var_x: f64 = xc.iter().map(|x| dot(x, x)).sum();
    let scale = if var_x > 0.0 { lambda / var_x } else { 0.0 };
    let [w, qx, qy, qz] = q;
    let r = [
        [w * w + qx * qx - qy * qy - qz * qz, 2.0 * (qx * qy - w * qz), 2.0 * (qx * qz + w * qy)],
        [2.0 * (qx * qy + w * qz), w * w - qx * qx + qy * qy - qz * qz, 2.0 * (qy * qz - w * qx)],
        [2.0 * (qx * qz - w * qy), 2.0 * (qy * qz + w * qx), w * w - qx * qx - qy * qy + qz * qz],
    ];
    let sse: f64 = xc
        .iter()
        .zip(&yc)
        .map(|(x, y)| {
            let fit = [0, 1, 2].map(|i| scale * (r[i][0] * x[0] + r[i][1] * x[1] + r[i][2] * x[2]));
            dist2(&fit, y)
        })
        .sum();
    Ok(((sse / n).sqrt(), scale))
}

/// `pred` with its translations divided by a power of two that brings the largest to [0.5, 1)
/// (exact in floating point), and that factor. Both metrics align scale, so they are the same for
/// the rescaled trajectory; without it, translations near 1e300 overflow `Σ p·p` and a moving
/// camera would be scored as standing still.
fn with_unit_translations(pred: &[Mat4]) -> (Vec<Mat4>, f64) {
    let largest = pred.iter().flat_map(|m| (0..3).map(move |i| m[i][3].abs())).fold(0.0f64, f64::max);
    if !(largest > 0.0 && largest.is_finite()) {
        return (pred.to_vec(), 1.0);
    }
    // largest = f · 2^e with f in [0.5, 1): divide by 2^e.
    let e = largest.log2().floor() as i32 + 1;
    let factor = 2f64.powi(-e.clamp(-1000, 1000));
    let scaled = pred
        .iter()
        .map(|m| {
            let mut m = *m;
            for row in m.iter_mut().take(3) {
                row[3] *= factor;
            }
            m
        })
        .collect();
    (scaled, factor)
}

/// Both metrics of the module docs for two trajectories of the same frames.
pub fn evaluate_pose(gt: &[Mat4], pred: &[Mat4]) -> Result<PoseMetrics> {
    let (pred, factor) = with_unit_translations(pred);
    let pred = &pred[..];
    let snippets = snippet_ate(gt, pred)?;
    let k = snippets.len() as f64;
    let mean = snippets.iter().sum::<f64>() / k;
    let std = (snippets.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / k).sqrt();
    let gt_xyz: Vec<[f64; 3]> = gt.iter().map(translation).collect();
    let pred_xyz: Vec<[f64; 3]> = pred.iter().map(translation).collect();
    let (ate_rmse, sim3_scale) = sim3_ate(&gt_xyz, &pred_xyz)?;
    // The scale found for the rescaled prediction, in units of the prediction as given.
    let sim3_scale = sim3_scale * factor;
    if !(mean.is_finite() && std.is_finite() && ate_rmse.is_finite()) {
        let largest = gt.iter().flat_map(|m| (0..3).map(move |i| m[i][3].abs())).fold(0.0f64, f64::max);
        return Err(Error::Invalid {
            what: format!("the trajectory metrics are not finite (snippet ATE {mean}, trajectory ATE {ate_rmse})"),
            why: format!("the ground truth's largest translation is {largest:e}, too large to square"),
        });
    }
    Ok(PoseMetrics {
        n_frames: gt.len(),
        snippet_ate: snippets,
        snippet_ate_mean: mean,
        snippet_ate_std: std,
        ate_rmse,
        sim3_scale,
    })
}

/// The JSON document of `kitti-eval pose --json` (and `warpcore.kitti.evaluate_pose`).
pub fn pose_json(m: &PoseMetrics, gt_format: GtFormat) -> String {
    /// The document's fields, in file order.
    #[derive(serde::Serialize)]
    struct PoseDoc<'a> {
        format: &'static str,
        gt_format: GtFormat,
        n_frames: usize,
        snippet_len: usize,
        n_snippets: usize,
        snippet_ate_mean: f64,
        snippet_ate_std: f64,
        ate_rmse: f64,
        sim3_scale: f64,
        snippet_ate: &'a [f64],
    }
    crate::json_layout::to_text(
        &PoseDoc {
            format: "kitti-eval-pose v1",
            gt_format,
            n_frames: m.n_frames,
            snippet_len: SNIPPET_LEN,
            n_snippets: m.snippet_ate.len(),
            snippet_ate_mean: m.snippet_ate_mean,
            snippet_ate_std: m.snippet_ate_std,
            ate_rmse: m.ate_rmse,
            sim3_scale: m.sim3_scale,
            snippet_ate: &m.snippet_ate,
        },
        true,
    )
}

/// The text block `kitti-eval pose` prints.
pub fn pose_text(m: &PoseMetrics) -> String {
    format!(
        "frames: {}\n\
         snippet ATE ({SNIPPET_LEN}-frame, {} snippets, scale per snippet): {:.4} ± {:.4} m\n\
         trajectory ATE (Sim(3)-aligned RMSE, scale {:.4}): {:.4} m\n",
        m.n_frames,
        m.snippet_ate.len(),
        m.snippet_ate_mean,
        m.snippet_ate_std,
        m.sim3_scale,
        m.ate_rmse
    )
}
