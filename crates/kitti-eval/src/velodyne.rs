//! Ground truth from velodyne scans (spec §4.1): projection, the one-pixel shift, duplicates.

use std::path::Path;

use crate::calib::CameraCalib;
use crate::error::{Error, Result};
use crate::protocol::GtFrame;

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

/// Projects velodyne points into a dense depth map `(H, W)` row-major, exactly as spec §4.1
/// (see [`gt_frame_from_scan`]; 0 where no point lands).
pub fn depth_map_from_scan(
    points: &[[f32; 4]],
    calib: &CameraCalib,
    gt_depth: GtDepth,
    legacy_sub2ind: bool,
) -> Vec<f32> {
    gt_frame_from_scan(points, calib, gt_depth, legacy_sub2ind).to_dense()
}

/// Projects velodyne points into sparse ground truth, exactly as spec §4.1.
///
/// Points with `x < 0` are dropped; pixel = round-half-even(u, v) − 1; last write wins, then every
/// group of points sharing a key gets the group minimum written at its first point's pixel. The
/// key is `row·W + col` (per-pixel minimum) or, with `legacy_sub2ind`, the reference code's
/// `row·(W−1) + col − 1`, which also joins pixel (r, 0) with (r−1, W−1). Negative depths become 0
/// (absent). Works on the kept points only (sorted by key), never on dense per-pixel tables.
pub fn gt_frame_from_scan(points: &[[f32; 4]], calib: &CameraCalib, gt_depth: GtDepth, legacy_sub2ind: bool) -> GtFrame {
    let (w, h) = (calib.width, calib.height);
    let m = &calib.velo_to_image;
    // (key, file order, pixel, depth) of every kept point.
    let mut kept: Vec<(u64, u32, u32, f64)> = Vec::with_capacity(points.len() / 4);
    for (order, p) in points.iter().enumerate() {
        // `x >= 0` keeps the point; NaN (incomparable) is dropped with the negatives.
        if matches!(p[0].partial_cmp(&0.0), None | Some(std::cmp::Ordering::Less)) {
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
        // Legacy key + 1, so that pixel (0, 0) (key −1) fits an unsigned integer.
        let key = if legacy_sub2ind { row * (w - 1) + col } else { pix };
        kept.push((key as u64, order as u32, pix as u32, d));
    }
    kept.sort_unstable_by_key(|k| (k.0, k.1));
    let mut out: Vec<(u32, f64)> = Vec::with_capacity(kept.len());
    for group in kept.chunk_by(|a, b| a.0 == b.0) {
        if group.len() == 1 {
            out.push((group[0].2, group[0].3));
            continue;
        }
        let first_pix = group[0].2;
        let gmin = group.iter().map(|k| k.3).fold(f64::INFINITY, f64::min);
        // A key covers at most two pixels; each keeps its last write (file order), and the first
        // point's pixel then takes the group minimum.
        let mut seen: [Option<u32>; 2] = [None, None];
        for k in group.iter().rev() {
            if seen.contains(&Some(k.2)) {
                continue;
            }
            if seen[0].is_none() {
                seen[0] = Some(k.2);
            } else {
                seen[1] = Some(k.2);
            }
            out.push((k.2, if k.2 == first_pix { gmin } else { k.3 }));
        }
    }
    out.sort_unstable_by_key(|e| e.0);
    let mut frame = GtFrame { height: h, width: w, pixels: Vec::with_capacity(out.len()), depth: Vec::with_capacity(out.len()) };
    for (pix, d) in out {
        let d = d as f32;
        if d > 0.0 {
            frame.pixels.push(pix);
            frame.depth.push(d);
        }
    }
    frame
}
