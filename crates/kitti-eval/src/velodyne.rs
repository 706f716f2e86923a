//! Ground truth from velodyne scans (spec §4.1): projection, the one-pixel shift, duplicates.

use std::path::Path;

use crate::calib::CameraCalib;
use crate::error::{Error, Result};

/// Which depth a LiDAR ground-truth pixel stores.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GtDepth {
    /// The raw LiDAR forward coordinate `x_velo` (the legacy `vel_depth=True` of every
    /// reference evaluator; about 0.27 m too deep).
    Lidar,
    /// The camera depth `w = z_rect + P[2,3]` (corrected).
    Camera,
}

/// Reads a velodyne `.bin` scan: little-endian f32 rows (x, y, z, reflectance).
pub fn read_scan(path: &Path) -> Result<Vec<[f32; 4]>> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    scan_from_bytes(path, &bytes)
}

/// Parses the bytes of a velodyne scan; `path` only names the file in errors.
pub fn scan_from_bytes(path: &Path, bytes: &[u8]) -> Result<Vec<[f32; 4]>> {
    if bytes.len() % 16 != 0 {
        return Err(Error::format(
            path,
            format!("truncated or corrupt velodyne scan: {} bytes is not a multiple of 16 (4 float32 per point)", bytes.len()),
        ));
    }
    Ok(bytes
        .chunks_exact(16)
        .map(|c| {
            let f = |i: usize| f32::from_le_bytes([c[i], c[i + 1], c[i + 2], c[i + 3]]);
            [f(0), f(4), f(8), f(12)]
        })
        .collect())
}

/// Projects velodyne points into a depth map `(H, W)` row-major, exactly as spec §4.1.
///
/// Points with `x < 0` are dropped; pixel = round-half-even(u, v) − 1; last write wins, then every
/// group of points sharing a key gets the group minimum written at its first point's pixel. The
/// key is `row·W + col` (per-pixel minimum) or, with `legacy_sub2ind`, the reference code's
/// `row·(W−1) + col − 1`, which also joins pixel (r, 0) with (r−1, W−1). Negative depths become 0.
pub fn depth_map_from_scan(
    points: &[[f32; 4]],
    calib: &CameraCalib,
    gt_depth: GtDepth,
    legacy_sub2ind: bool,
) -> Vec<f32> {
    let (w, h) = (calib.width, calib.height);
    let m = &calib.velo_to_image;
    let mut depth = vec![0f64; w * h];
    // Per key: number of points, group minimum, first point's pixel.
    let nkeys = if legacy_sub2ind { h * (w - 1) + w + 1 } else { w * h };
    let mut count = vec![0u32; nkeys];
    let mut gmin = vec![f64::INFINITY; nkeys];
    let mut first = vec![0u32; nkeys];
    let mut any_dupe = false;
    for p in points {
        if !(p[0] >= 0.0) {
            continue;
        }
        let (x, y, z) = (p[0] as f64, p[1] as f64, p[2] as f64);
        let a = m[0] * x + m[1] * y + m[2] * z + m[3];
        let b = m[4] * x + m[5] * y + m[6] * z + m[7];
        let c = m[8] * x + m[9] * y + m[10] * z + m[11];
        let col = (a / c).round_ties_even() - 1.0;
        let row = (b / c).round_ties_even() - 1.0;
        // NaN fails every comparison and is dropped here.
        if !(col >= 0.0 && row >= 0.0 && col < w as f64 && row < h as f64) {
            continue;
        }
        let (col, row) = (col as usize, row as usize);
        let d = match gt_depth {
            GtDepth::Lidar => x,
            GtDepth::Camera => c,
        };
        let pix = row * w + col;
        depth[pix] = d;
        // Legacy key + 1 so that (0, 0) -> key -1 fits an unsigned index.
        let key = if legacy_sub2ind { row * (w - 1) + col } else { pix };
        if count[key] == 0 {
            first[key] = pix as u32;
        } else {
            any_dupe = true;
        }
        count[key] += 1;
        if d < gmin[key] {
            gmin[key] = d;
        }
    }
    if any_dupe {
        for key in 0..nkeys {
            if count[key] > 1 {
                depth[first[key] as usize] = gmin[key];
            }
        }
    }
    depth.into_iter().map(|d| if d < 0.0 { 0.0 } else { d as f32 }).collect()
}
