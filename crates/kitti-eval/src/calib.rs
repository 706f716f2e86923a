//! KITTI calibration text files (`calib_cam_to_cam.txt`, `calib_velo_to_cam.txt`).
//!
//! One `key: values` pair per line, split at the first `:`; numbers are split on whitespace.
//! Parsing is strict, and every error names the file, the line and the key:
//!
//! * a key given twice is an error (the reference loaders silently keep the last value);
//! * a line without `:` or with an empty key is an error;
//! * values are kept as text and read as numbers only when asked for ([`CalibFile::get`]): a
//!   text entry nobody needs (`calib_time: 09-Jan-2012 13:57:47`) is fine, but a wanted entry
//!   with a token that is not a finite number (`6O0`, `1.2.3`, `nan`) is an error naming the
//!   token, not "missing";
//! * a UTF-8 byte-order mark at the very start of the file is ignored (editors on Windows write
//!   one; it is not part of the first key).

use std::collections::HashMap;
use std::path::Path;

use crate::error::{Error, Result};
use crate::mat4;

/// One `key: value` line.
#[derive(Debug, Clone)]
struct CalibEntry {
    /// 1-based line number.
    line: usize,
    /// The text after the first `:`, trimmed.
    value: String,
}

/// The entries of a calibration file, key → text value (numbers read on demand).
#[derive(Debug, Clone, Default)]
pub struct CalibFile {
    values: HashMap<String, CalibEntry>,
}

impl CalibFile {
    /// Parses calibration text; `path` only names the file in errors.
    pub fn parse(path: &Path, text: &str) -> Result<CalibFile> {
        let text = text.strip_prefix('\u{feff}').unwrap_or(text);
        let mut values: HashMap<String, CalibEntry> = HashMap::new();
        for (i, line) in text.lines().enumerate() {
            let line_no = i + 1;
            if line.trim().is_empty() {
                continue;
            }
            let Some((key, rest)) = line.split_once(':') else {
                return Err(Error::format(
                    path,
                    format!("line {line_no}: expected `key: values`, got {:?}", clip(line)),
                ));
            };
            let key = key.trim();
            if key.is_empty() {
                return Err(Error::format(path, format!("line {line_no}: empty key before ':' in {:?}", clip(line))));
            }
            if let Some(first) = values.get(key) {
                return Err(Error::format(
                    path,
                    format!(
                        "line {line_no}: key `{}` appears twice (first on line {}); each key must be given once",
                        clip(key),
                        first.line
                    ),
                ));
            }
            values.insert(key.to_string(), CalibEntry { line: line_no, value: rest.trim().to_string() });
        }
        Ok(CalibFile { values })
    }

    /// Reads and parses a calibration file.
    pub fn read(path: &Path) -> Result<CalibFile> {
        let bytes = crate::input::read(path)?;
        let text =
            std::str::from_utf8(&bytes).map_err(|_| Error::format(path, "calibration file is not UTF-8 text"))?;
        Self::parse(path, text)
    }

    /// Whether the file has an entry `key`.
    pub fn has(&self, key: &str) -> bool {
        self.values.contains_key(key)
    }

    /// The values of `key` as numbers; there must be exactly `n`, each a finite number.
    pub fn get(&self, path: &Path, key: &str, n: usize) -> Result<Vec<f64>> {
        let Some(entry) = self.values.get(key) else {
            return Err(Error::format(path, format!("no entry `{key}`")));
        };
        let line = entry.line;
        let mut nums = Vec::with_capacity(n);
        for tok in entry.value.split_whitespace() {
            let v: f64 = tok.parse().map_err(|_| {
                Error::format(path, format!("line {line}: `{key}` has {:?}, which is not a number", clip(tok)))
            })?;
            if !v.is_finite() {
                return Err(Error::format(
                    path,
                    format!("line {line}: `{key}` has {:?}, which is not a finite number", clip(tok)),
                ));
            }
            nums.push(v);
        }
        if nums.len() != n {
            return Err(Error::format(path, format!("line {line}: `{key}` has {} numbers, expected {n}", nums.len())));
        }
        Ok(nums)
    }
}

fn clip(s: &str) -> String {
    s.chars().take(60).collect()
}

/// What ground-truth projection needs from one date's calibration folder.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraCalib {
    /// `M = P_rect_0c · R_rect_00 · Tv` (3×4, row-major, f64): velodyne → image (homogeneous).
    pub velo_to_image: [f64; 12],
    /// Image width in pixels, from `S_rect_0c`.
    pub width: usize,
    /// Image height in pixels, from `S_rect_0c`.
    pub height: usize,
}

/// Image size `(width, height)` of camera `cam` from `calib_cam_to_cam.txt` (`S_rect_0c`).
pub(crate) fn image_size(cam_file: &Path, cam_calib: &CalibFile, cam: u8) -> Result<(usize, usize)> {
    let s = cam_calib.get(cam_file, &format!("S_rect_0{cam}"), 2)?;
    let ok = |v: f64| (1.0..=100_000.0).contains(&v) && v.fract() == 0.0;
    if !ok(s[0]) || !ok(s[1]) {
        return Err(Error::format(cam_file, format!("S_rect_0{cam} = {} {} is not an image size", s[0], s[1])));
    }
    // Ground-truth pixels are stored as 32-bit flat indices (`pixels.npy` is <u4).
    if s[0] * s[1] > u32::MAX as f64 {
        return Err(Error::format(
            cam_file,
            format!(
                "S_rect_0{cam} = {} {} is {} pixels, more than the 2^32 that ground truth can index",
                s[0],
                s[1],
                s[0] * s[1]
            ),
        ));
    }
    Ok((s[0] as usize, s[1] as usize))
}

/// The pinhole intrinsics of a rectified camera, what training and prediction need.
#[derive(Debug, Clone, PartialEq)]
pub struct RectIntrinsics {
    /// `K` (3×3, row-major): the left 3×3 block of `P_rect_0c`.
    pub k: [f64; 9],
    /// `(width, height)` from `S_rect_0c`, `None` when the file has no such line.
    pub size: Option<(usize, usize)>,
}

/// Reads the intrinsics of camera `cam` (0–3) from `calib_cam_to_cam.txt`: `K` from
/// `P_rect_0c`, which must be a pinhole projection (`fx, fy > 0`, last row `0 0 1`), and the size
/// from `S_rect_0c` when present. The one reader of these for `sfmdepth` (through `warpcore.kitti`)
/// and for ground truth, so a file is accepted or refused by the same rule everywhere.
pub fn rect_intrinsics(cam_file: &Path, cam: u8) -> Result<RectIntrinsics> {
    if cam > 3 {
        return Err(Error::Invalid { what: format!("camera {cam}"), why: "must be 0, 1, 2 or 3".into() });
    }
    let calib = CalibFile::read(cam_file)?;
    let key = format!("P_rect_0{cam}");
    let p = calib.get(cam_file, &key, 12)?;
    let k = [p[0], p[1], p[2], p[4], p[5], p[6], p[8], p[9], p[10]];
    if !(k[0] > 0.0 && k[4] > 0.0 && k[6] == 0.0 && k[7] == 0.0 && k[8] == 1.0) {
        let line = calib.values.get(&key).map_or(0, |e| e.line);
        return Err(Error::format(
            cam_file,
            format!("line {line}: `{key}` is not a pinhole projection (fx, fy > 0, last row 0 0 1): K = {k:?}"),
        ));
    }
    let size = if calib.has(&format!("S_rect_0{cam}")) { Some(image_size(cam_file, &calib, cam)?) } else { None };
    Ok(RectIntrinsics { k, size })
}

/// Loads `calib_cam_to_cam.txt` and `calib_velo_to_cam.txt` from `calib_dir` (a date folder) and
/// composes the velodyne → image matrix of camera `cam` (2 = left colour, 3 = right colour).
pub fn camera_calib(calib_dir: &Path, cam: u8) -> Result<CameraCalib> {
    if cam != 2 && cam != 3 {
        return Err(Error::Invalid { what: format!("camera {cam}"), why: "must be 2 or 3".into() });
    }
    let cam_path = calib_dir.join("calib_cam_to_cam.txt");
    let velo_path = calib_dir.join("calib_velo_to_cam.txt");
    let cam_calib = CalibFile::read(&cam_path)?;
    let velo_calib = CalibFile::read(&velo_path)?;
    let r = velo_calib.get(&velo_path, "R", 9)?;
    let t = velo_calib.get(&velo_path, "T", 3)?;
    let r_rect = cam_calib.get(&cam_path, "R_rect_00", 9)?;
    let p = cam_calib.get(&cam_path, &format!("P_rect_0{cam}"), 12)?;
    let (width, height) = image_size(&cam_path, &cam_calib, cam)?;
    // Tv = [R | T; 0 0 0 1], Rr = diag(R_rect_00, 1).
    let tv = mat4::rigid(&r, &t);
    let rr = mat4::rigid(&r_rect, &[0.0; 3]);
    // (P · Rr) · Tv, the association order of the reference code (P padded to 4×4: its first
    // three rows are the 3×4 products).
    let prr_tv = mat4::mul(&mat4::mul(&mat4::from_3x4(&p), &rr), &tv);
    let mut m = [0f64; 12];
    for (i, row) in prr_tv.iter().take(3).enumerate() {
        m[i * 4..i * 4 + 4].copy_from_slice(row);
    }
    if m.iter().any(|v| !v.is_finite()) {
        return Err(Error::format(&cam_path, "calibration gives a non-finite projection matrix"));
    }
    Ok(CameraCalib { velo_to_image: m, width, height })
}

#[cfg(test)]
mod tests {
    use super::*;

    const P2: &str = "P_rect_02: 7.215377e+02 0 6.095593e+02 4.485728e+01 0 7.215377e+02 1.728540e+02 2.163791e-01 0 0 1 2.745884e-03\n";

    fn write(dir: &Path, text: &str) -> std::path::PathBuf {
        let path = dir.join("calib_cam_to_cam.txt");
        std::fs::write(&path, text).unwrap();
        path
    }

    #[test]
    fn rect_intrinsics_reads_k_from_p_rect_and_the_size_when_given() {
        // KITTI 2011_09_26's camera 2 (the values of the sample's calibration file): K is the left
        // 3x3 block of P_rect_02, the size is S_rect_02.
        let dir = tempfile::tempdir().unwrap();
        let path = write(dir.path(), &format!("S_rect_02: 1.242000e+03 3.750000e+02\n{P2}"));
        let r = rect_intrinsics(&path, 2).unwrap();
        assert_eq!(r.k, [721.5377, 0.0, 609.5593, 0.0, 721.5377, 172.854, 0.0, 0.0, 1.0]);
        assert_eq!(r.size, Some((1242, 375)));
        let no_size = write(dir.path(), P2);
        assert_eq!(rect_intrinsics(&no_size, 2).unwrap().size, None);
    }

    #[test]
    fn rect_intrinsics_refuses_what_is_not_a_pinhole_camera() {
        let dir = tempfile::tempdir().unwrap();
        let path = write(dir.path(), &P2.replace("0 0 1 2.745884e-03", "0 1 1 2.745884e-03"));
        let err = rect_intrinsics(&path, 2).unwrap_err().to_string();
        assert!(err.contains("line 1") && err.contains("not a pinhole"), "{err}");
        let missing = rect_intrinsics(&path, 3).unwrap_err().to_string();
        assert!(missing.contains("P_rect_03"), "{missing}");
        assert!(rect_intrinsics(&path, 4).is_err());
    }

    #[test]
    fn image_size_rejects_sizes_beyond_32_bit_pixel_indices() {
        // 100000 × 50000 = 5e9 > 2^32 − 1 = 4 294 967 295: each side is allowed, the product not;
        // 65536 × 65535 = 2^32 − 65536 still fits.
        let p = Path::new("calib_cam_to_cam.txt");
        let big = CalibFile::parse(p, "S_rect_02: 100000 50000\n").unwrap();
        let err = image_size(p, &big, 2).unwrap_err().to_string();
        assert!(err.contains("5000000000 pixels") && err.contains("calib_cam_to_cam.txt"), "{err}");
        let ok = CalibFile::parse(p, "S_rect_02: 65536 65535\n").unwrap();
        assert_eq!(image_size(p, &ok, 2).unwrap(), (65536, 65535));
    }
}
