//! Split files (spec §3): `<date>/<drive> <frame> <side>` lines (monodepth2; frame padded or
//! not) or SfMLearner's `<date>/<drive>/image_02/data/<frame>.png` lines.
//!
//! A UTF-8 byte-order mark at the very start of the file is stripped (Windows editors save one;
//! the user means the path without it). Anywhere else an invisible character (a control
//! character, a byte-order mark, a zero-width space) is an error naming the line, since it would
//! silently become part of a path.

use std::path::{Path, PathBuf};

use crate::error::{Error, Result};

/// One line of a split file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SplitEntry {
    /// `<date>/<drive>`, e.g. `2011_09_26/2011_09_26_drive_0013_sync`.
    pub drive: String,
    /// Frame number inside the drive.
    pub frame: u32,
    /// `'l'` (camera 2) or `'r'` (camera 3).
    pub side: char,
    /// 1-based line number in the split file.
    pub line_no: usize,
}

impl SplitEntry {
    /// The date folder (`2011_09_26`).
    pub fn date(&self) -> &str {
        self.drive.split('/').next().unwrap_or(&self.drive)
    }

    /// The drive folder name (`2011_09_26_drive_0013_sync`).
    pub(crate) fn drive_name(&self) -> &str {
        self.drive.rsplit('/').next().unwrap_or(&self.drive)
    }

    /// Camera number: 2 for `l`, 3 for `r`.
    pub fn cam(&self) -> u8 {
        if self.side == 'r' {
            3
        } else {
            2
        }
    }

    /// The velodyne scan of this frame under a KITTI raw root.
    pub fn velodyne_path(&self, raw: &Path) -> PathBuf {
        raw.join(&self.drive).join("velodyne_points/data").join(format!("{:010}.bin", self.frame))
    }

    /// Candidate paths of the annotated depth map: merged into the raw tree (monodepth2's layout)
    /// or in the KITTI depth layout `<ann>/{train,val}/<drive>/proj_depth/groundtruth/image_0c/`.
    pub(crate) fn annotated_candidates(&self, raw: &Path, annotated_root: Option<&Path>) -> Vec<PathBuf> {
        let rel = format!("proj_depth/groundtruth/image_0{}/{:010}.png", self.cam(), self.frame);
        let mut out = vec![raw.join(&self.drive).join(&rel)];
        let default_ann = raw.join("data_depth_annotated");
        for root in [annotated_root, Some(default_ann.as_path())].into_iter().flatten() {
            for part in ["train", "val"] {
                out.push(root.join(part).join(self.drive_name()).join(&rel));
            }
        }
        out
    }

    /// `date/drive frame side`, the identity printed in messages.
    pub(crate) fn label(&self) -> String {
        format!("{} {:010} {}", self.drive, self.frame, self.side)
    }
}

/// Characters that print as nothing and would end up inside a path.
fn is_invisible(c: char) -> bool {
    (c.is_control() && c != '\t' && c != '\r')
        || matches!(c, '\u{feff}' | '\u{200b}'..='\u{200d}' | '\u{2060}' | '\u{00ad}')
}

fn parse_line(path: &Path, line_no: usize, line: &str) -> Result<SplitEntry> {
    let bad =
        |m: &str| Error::format(path, format!("line {line_no}: {m}: {:?}", line.chars().take(100).collect::<String>()));
    if let Some(c) = line.chars().find(|&c| is_invisible(c)) {
        return Err(bad(&format!("invisible character U+{:04X} in the line", c as u32)));
    }
    let parts: Vec<&str> = line.split_whitespace().collect();
    match parts.as_slice() {
        [drive, frame, side] => {
            // Digits only: `u32::from_str` would also take `+5`.
            if !frame.bytes().all(|b| b.is_ascii_digit()) {
                return Err(bad("frame is not a non-negative integer"));
            }
            let frame: u32 = frame.parse().map_err(|_| bad("frame number is too large"))?;
            let side = match *side {
                "l" => 'l',
                "r" => 'r',
                _ => return Err(bad("side must be `l` or `r`")),
            };
            // `<date>/<drive>`, both parts present; slashes around it are not part of the name.
            let parts: Vec<&str> = drive.trim_matches('/').split('/').collect();
            if parts.len() != 2 || parts.iter().any(|p| p.is_empty()) {
                return Err(bad("the drive must be `<date>/<date>_drive_NNNN_sync`"));
            }
            Ok(SplitEntry { drive: parts.join("/"), frame, side, line_no })
        }
        [single] => {
            // SfMLearner: <date>/<drive>/image_0c/data/<frame>.<ext>
            let segs: Vec<&str> = single.split('/').collect();
            if segs.len() != 5 || segs[3] != "data" {
                return Err(bad(
                    "expected `<date>/<drive> <frame> <side>` or `<date>/<drive>/image_02/data/<frame>.png`",
                ));
            }
            let side = match segs[2] {
                "image_02" => 'l',
                "image_03" => 'r',
                _ => return Err(bad("camera folder must be image_02 or image_03")),
            };
            if segs[0].is_empty() || segs[1].is_empty() {
                return Err(bad("the drive must be `<date>/<date>_drive_NNNN_sync`"));
            }
            let stem = segs[4].split('.').next().unwrap_or("");
            if stem.is_empty() || !stem.bytes().all(|b| b.is_ascii_digit()) {
                return Err(bad("frame is not a non-negative integer"));
            }
            let frame: u32 = stem.parse().map_err(|_| bad("frame number is too large"))?;
            Ok(SplitEntry { drive: format!("{}/{}", segs[0], segs[1]), frame, side, line_no })
        }
        _ => Err(bad("expected `<date>/<drive> <frame> <side>`")),
    }
}

/// Parses split-file text (blank lines are skipped); `path` only names the file in errors.
pub fn parse_split(path: &Path, text: &str) -> Result<Vec<SplitEntry>> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        out.push(parse_line(path, i + 1, line)?);
    }
    if out.is_empty() {
        return Err(Error::format(path, "no entries (the split file is empty or blank)"));
    }
    Ok(out)
}

/// Reads a split file.
pub fn read_split(path: &Path) -> Result<Vec<SplitEntry>> {
    let bytes = crate::input::read(path)?;
    let text = std::str::from_utf8(&bytes).map_err(|_| Error::format(path, "split file is not UTF-8 text"))?;
    parse_split(path, text)
}

/// Number of lines of the Eigen test split.
pub(crate) const EIGEN_LEN: usize = 697;
/// Number of lines of monodepth2's `eigen_benchmark` split.
pub(crate) const EIGEN_BENCHMARK_LEN: usize = 652;

/// The 45 Eigen indices (0-based) without annotated ground truth (spec §3.2). Dropping them from
/// the 697-line Eigen split gives the 652-line `eigen_benchmark` split.
pub const EIGEN_DROPPED_FOR_BENCHMARK: [usize; 45] = [
    7, 11, 12, 18, 25, 58, 68, 75, 82, 83, 142, 153, 175, 193, 200, 224, 225, 226, 227, 228, 229, 242, 243, 244, 245,
    246, 268, 269, 270, 298, 316, 327, 397, 422, 517, 525, 535, 549, 556, 580, 591, 617, 641, 671, 676,
];

/// monodepth2's `eigen_to_benchmark_ids`: the 652 kept Eigen indices in ascending order.
pub fn eigen_to_benchmark_ids() -> Vec<usize> {
    (0..EIGEN_LEN).filter(|i| EIGEN_DROPPED_FOR_BENCHMARK.binary_search(i).is_err()).collect()
}

crate::choice::choice_enum! {
    /// Which split's masks apply (spec §6.1).
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
    pub enum EvalSplit {
        /// LiDAR ground truth: `min < g < max` and the Garg crop.
        Eigen = "eigen" [default],
        /// Annotated ground truth: monodepth2 uses `g > 0`, no crop.
        EigenBenchmark = "eigen_benchmark" | "eigen-benchmark",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn benchmark_map_has_652_entries() {
        // 697 − 45 = 652 (spec §3.2), and the list is sorted so binary_search is valid.
        let ids = eigen_to_benchmark_ids();
        assert_eq!(ids.len(), EIGEN_BENCHMARK_LEN);
        assert!(EIGEN_DROPPED_FOR_BENCHMARK.windows(2).all(|w| w[0] < w[1]));
        assert_eq!(&ids[..8], &[0, 1, 2, 3, 4, 5, 6, 8]);
        assert_eq!(*ids.last().unwrap(), 696);
    }

    #[test]
    fn both_line_forms_parse_to_the_same_entry() {
        // Spec §3.2: SfMLearner's line form converts to monodepth2's.
        let p = Path::new("s.txt");
        let a = parse_split(p, "2011_09_26/2011_09_26_drive_0002_sync 0000000069 l\n").unwrap();
        let b = parse_split(p, "2011_09_26/2011_09_26_drive_0002_sync/image_02/data/0000000069.png\n").unwrap();
        let c = parse_split(p, "2011_09_26/2011_09_26_drive_0002_sync 69 l\n").unwrap();
        assert_eq!(a, b);
        assert_eq!(a, c);
        assert_eq!(a[0].frame, 69);
    }

    #[test]
    fn drive_and_frame_are_checked_by_one_rule() {
        // The rule sfmdepth's training and prediction use too (through warpcore.kitti): a drive is
        // two non-empty folder names (slashes around it dropped), a frame is digits only.
        let p = Path::new("s.txt");
        let e = parse_split(p, "/2011_09_26/2011_09_26_drive_0002_sync/ 5 r\n").unwrap();
        assert_eq!((e[0].drive.as_str(), e[0].frame, e[0].side), ("2011_09_26/2011_09_26_drive_0002_sync", 5, 'r'));
        for (line, why) in [
            ("2011_09_26/ 5 l", "the drive must be"),
            ("a/b/c 5 l", "the drive must be"),
            ("a/b +5 l", "frame is not a non-negative integer"),
            ("a/b -5 l", "frame is not a non-negative integer"),
            ("a/b 99999999999 l", "frame number is too large"),
            ("a/b 5 x", "side must be"),
            ("a/b/image_02/data/x5.png", "frame is not a non-negative integer"),
        ] {
            let err = parse_split(p, line).unwrap_err().to_string();
            assert!(err.contains("line 1") && err.contains(why), "{line}: {err}");
        }
    }

    #[test]
    fn bad_lines_name_the_line() {
        let e = parse_split(Path::new("s.txt"), "a/b 1 l\na/b x l\n").unwrap_err().to_string();
        assert!(e.contains("s.txt") && e.contains("line 2"), "{e}");
    }
}
