//! The `export-gt` folder (format in the [module docs](super)): `kitti_gt.json` (parsed and
//! validated in full, and written), the loader of a folder and its writer.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use serde_json::Value;

use super::{GtFrame, GtOrigin, GtView, ANNOTATED, VELODYNE};
use crate::error::{Error, Result};
use crate::split::SplitEntry;
use crate::velodyne::GtDepth;
use crate::{npy, output_files};

/// What `kitti_gt.json` records (format `kitti-eval-gt`, version [`EXPORT_VERSION`]).
#[derive(Debug, Clone, PartialEq)]
pub struct ExportMeta {
    /// Frames (lines of the split it was exported for).
    pub n_frames: usize,
    /// Ground-truth pixels in all.
    pub n_pixels: usize,
    /// Velodyne scans, annotated maps, or converted from an npz.
    pub source: GtOrigin,
    /// LiDAR or camera depth (`None` for annotated maps and an npz).
    pub gt_depth: Option<GtDepth>,
    /// The legacy duplicate key (always false for annotated maps; false, written `null` = unknown, for an npz).
    pub legacy_sub2ind: bool,
}

/// A loaded `export-gt` folder.
#[derive(Debug)]
pub struct ExportedGt {
    /// The folder.
    pub dir: PathBuf,
    /// How the ground truth was made (`kitti_gt.json`).
    pub meta: ExportMeta,
    /// Split entries recorded in `index.tsv` (`None` for a folder converted from an npz).
    pub entries: Option<Vec<SplitEntry>>,
    offsets: Vec<i64>,
    shapes: Vec<(usize, usize)>,
    pixels: Vec<u32>,
    depth: Vec<f32>,
}

/// The marker file of an `export-gt` folder.
pub(crate) const EXPORT_MARKER: &str = "kitti_gt.json";
/// The `format` of `kitti_gt.json`.
pub(crate) const EXPORT_FORMAT: &str = "kitti-eval-gt";
/// The one `version` of `kitti_gt.json` this crate reads and writes.
pub const EXPORT_VERSION: u64 = 1;

/// Parses and validates the text of `kitti_gt.json` (`path` names it in errors).
pub fn parse_export_meta(path: &Path, text: &str) -> Result<ExportMeta> {
    let bad = |m: String| Error::format(path, m);
    let fields = crate::json_layout::object_fields(text).map_err(|e| bad(format!("not valid JSON ({e})")))?;
    const KNOWN: [&str; 7] = ["format", "version", "n_frames", "n_pixels", "source", "gt_depth", "legacy_sub2ind"];
    let mut map: HashMap<&str, &Value> = HashMap::new();
    for (k, v) in &fields {
        if !KNOWN.contains(&k.as_str()) {
            return Err(bad(format!(
                "unknown field {k:?} (kitti_gt.json version {EXPORT_VERSION} holds {})",
                KNOWN.join(", ")
            )));
        }
        if map.insert(k.as_str(), v).is_some() {
            return Err(bad(format!("field {k:?} appears twice")));
        }
    }
    let field = |k: &str| map.get(k).copied().ok_or_else(|| bad(format!("missing field {k:?}")));
    let count = |k: &str| -> Result<usize> {
        let v = field(k)?;
        v.as_u64()
            .and_then(|n| usize::try_from(n).ok())
            .ok_or_else(|| bad(format!("field {k:?} must be a non-negative integer, got {v}")))
    };
    match field("format")? {
        Value::String(f) if f == EXPORT_FORMAT => {}
        v => {
            return Err(bad(format!("field \"format\" is {v}, not {EXPORT_FORMAT:?}: not an export-gt folder marker")))
        }
    }
    match field("version")? {
        Value::Number(n) if n.as_u64() == Some(EXPORT_VERSION) => {}
        Value::Number(n) => {
            return Err(bad(format!(
                "format version {n} is not supported: this kitti-eval reads version {EXPORT_VERSION} \
                 (export the ground truth again with this kitti-eval)"
            )))
        }
        v => return Err(bad(format!("field \"version\" must be an integer, got {v}"))),
    }
    let n_frames = count("n_frames")?;
    let n_pixels = count("n_pixels")?;
    let source = match field("source")? {
        Value::String(s) if s == "velodyne" => VELODYNE,
        Value::String(s) if s == "annotated" => ANNOTATED,
        Value::String(s) if s == "npz" => GtOrigin::Npz,
        v => return Err(bad(format!("field \"source\" is {v}; expected \"velodyne\", \"annotated\" or \"npz\""))),
    };
    let gt_depth = match (source, field("gt_depth")?) {
        (VELODYNE, Value::String(s)) if s == "lidar" => Some(GtDepth::Lidar),
        (VELODYNE, Value::String(s)) if s == "camera" => Some(GtDepth::Camera),
        (ANNOTATED | GtOrigin::Npz, Value::Null) => None,
        (_, v) => {
            return Err(bad(format!(
                "field \"gt_depth\" is {v}; expected \"lidar\" or \"camera\" (velodyne) or null (annotated, npz), source is {:?}",
                source.name()
            )))
        }
    };
    let legacy_sub2ind = match (source, field("legacy_sub2ind")?) {
        (GtOrigin::Npz, Value::Null) => false,
        (GtOrigin::Npz, v) => {
            return Err(bad(format!(
                "field \"legacy_sub2ind\" is {v}, but a folder converted from an npz records null (unknown)"
            )))
        }
        (ANNOTATED, Value::Bool(true)) => {
            return Err(bad("field \"legacy_sub2ind\" is true, but annotated maps have no duplicate key".into()))
        }
        (_, Value::Bool(b)) => *b,
        (_, v) => return Err(bad(format!("field \"legacy_sub2ind\" must be true or false, got {v}"))),
    };
    Ok(ExportMeta { n_frames, n_pixels, source, gt_depth, legacy_sub2ind })
}

/// The text of `kitti_gt.json` for `meta` (read back by [`parse_export_meta`]), on one line.
pub(crate) fn export_meta_json(meta: &ExportMeta) -> String {
    /// The marker's fields, in file order.
    #[derive(serde::Serialize)]
    struct MetaDoc {
        format: &'static str,
        version: u64,
        n_frames: usize,
        n_pixels: usize,
        source: &'static str,
        gt_depth: Option<GtDepth>,
        /// `null` (unknown) for a folder converted from an npz.
        legacy_sub2ind: Option<bool>,
    }
    crate::json_layout::to_text(
        &MetaDoc {
            format: EXPORT_FORMAT,
            version: EXPORT_VERSION,
            n_frames: meta.n_frames,
            n_pixels: meta.n_pixels,
            source: meta.source.name(),
            gt_depth: meta.gt_depth,
            legacy_sub2ind: (meta.source != GtOrigin::Npz).then_some(meta.legacy_sub2ind),
        },
        false,
    )
}

/// Largest image side of ground truth (`calib::image_size` allows no more).
const MAX_SIDE: usize = 100_000;

impl ExportedGt {
    /// Loads an `export-gt` folder, validating `kitti_gt.json` and every array against it.
    pub fn load(dir: &Path) -> Result<ExportedGt> {
        let marker = dir.join(EXPORT_MARKER);
        let bytes = crate::input::read(&marker)?;
        let text =
            std::str::from_utf8(&bytes).map_err(|_| Error::format(&marker, "not valid JSON (not UTF-8 text)"))?;
        let meta = parse_export_meta(&marker, text)?;
        let index_path = dir.join("index.tsv");
        let bytes = crate::input::read(&index_path)?;
        let text = std::str::from_utf8(&bytes).map_err(|_| Error::format(&index_path, "not UTF-8 text"))?;
        let from_npz = meta.source == GtOrigin::Npz;
        let mut entries = Vec::new();
        let mut n = 0;
        for (i, line) in text.lines().enumerate().skip(1) {
            if line.trim().is_empty() {
                continue;
            }
            let cols: Vec<&str> = line.split('\t').collect();
            let bad = || {
                Error::format(
                    &index_path,
                    format!("line {}: malformed row {:?}", i + 1, line.chars().take(100).collect::<String>()),
                )
            };
            if cols.len() < 4 {
                return Err(bad());
            }
            n += 1;
            if from_npz {
                // No split is known: the row names no frame.
                if cols[1..4] != ["-", "-", "-"] {
                    return Err(bad());
                }
                continue;
            }
            let frame: u32 = cols[2].parse().map_err(|_| bad())?;
            let side = match cols[3] {
                "l" => 'l',
                "r" => 'r',
                _ => return Err(bad()),
            };
            entries.push(SplitEntry { drive: cols[1].to_string(), frame, side, line_no: entries.len() + 1 });
        }
        if meta.n_frames != n {
            return Err(Error::format(
                &marker,
                format!(
                    "records {} frames but index.tsv lists {n}: the folder is incomplete or was edited",
                    meta.n_frames
                ),
            ));
        }
        let (oshape, offsets) = npy::read_i64(&dir.join("offsets.npy"))?;
        let (sshape, shapes_flat) = npy::read_i64(&dir.join("shapes.npy"))?;
        let pixels = npy::read_u32(&dir.join("pixels.npy"))?;
        let depth_arr = npy::read_f32(&dir.join("depth.npy"))?;
        let inconsistent = |m: String| Error::format(dir, format!("inconsistent export-gt folder: {m}"));
        if oshape != vec![n + 1] || sshape != vec![n, 2] {
            return Err(inconsistent(format!("index.tsv has {n} frames but offsets {oshape:?}, shapes {sshape:?}")));
        }
        if meta.n_pixels != pixels.len() {
            return Err(Error::format(
                &marker,
                format!(
                    "records {} pixels but pixels.npy holds {}: the folder is incomplete or was edited",
                    meta.n_pixels,
                    pixels.len()
                ),
            ));
        }
        if depth_arr.data.len() != pixels.len()
            || offsets[0] != 0
            || offsets.last().copied() != Some(pixels.len() as i64)
        {
            return Err(inconsistent("pixels/depth/offsets lengths disagree".into()));
        }
        if offsets.windows(2).any(|w| w[1] < w[0]) {
            return Err(inconsistent("offsets are not ascending".into()));
        }
        let mut shapes = Vec::with_capacity(n);
        for (i, c) in shapes_flat.chunks_exact(2).enumerate() {
            let side = |v: i64| usize::try_from(v).ok().filter(|s| (1..=MAX_SIDE).contains(s));
            let (Some(h), Some(w)) = (side(c[0]), side(c[1])) else {
                return Err(inconsistent(format!("frame {i} has shape {}x{}, not an image size", c[0], c[1])));
            };
            let (a, b) = (offsets[i] as usize, offsets[i + 1] as usize);
            if pixels[a..b].iter().any(|&p| p as usize >= h * w) {
                return Err(inconsistent(format!("frame {i} has pixels outside its {h}x{w} image")));
            }
            shapes.push((h, w));
        }
        let entries = (!from_npz).then_some(entries);
        Ok(ExportedGt { dir: dir.to_path_buf(), meta, entries, offsets, shapes, pixels, depth: depth_arr.data })
    }

    /// Frame `i` (borrowed).
    pub fn frame(&self, i: usize) -> GtView<'_> {
        let (a, b) = (self.offsets[i] as usize, self.offsets[i + 1] as usize);
        let (height, width) = self.shapes[i];
        GtView { height, width, pixels: &self.pixels[a..b], depth: &self.depth[a..b] }
    }
}

/// What `export-gt` wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct ExportSummary {
    /// Frames written.
    pub n_frames: usize,
    /// Ground-truth pixels written.
    pub n_pixels: usize,
}

/// Writes the frames `gts` (of the split `entries`, when known) as an `export-gt` folder.
pub(super) fn write_gt_folder(
    out: &Path,
    gts: &[GtFrame],
    entries: Option<&[SplitEntry]>,
    source: GtOrigin,
    gt_depth: Option<GtDepth>,
    legacy_sub2ind: bool,
) -> Result<ExportSummary> {
    let n = gts.len();
    let mut offsets = vec![0i64];
    let mut shapes = Vec::with_capacity(n * 2);
    let mut index = String::from("index\tdrive\tframe\tside\theight\twidth\tstart\tcount\n");
    for (i, f) in gts.iter().enumerate() {
        let entry = entries.map(|e| &e[i]);
        if f.pixels.is_empty() {
            let label = entry.map(|e| format!("{}: ", e.label())).unwrap_or_default();
            return Err(Error::Invalid { what: format!("{label}frame {i}"), why: "no ground-truth pixel".into() });
        }
        let start = *offsets.last().expect("starts with 0");
        let (drive, frame, side) = match entry {
            Some(e) => (e.drive.clone(), e.frame.to_string(), e.side.to_string()),
            None => ("-".into(), "-".into(), "-".into()),
        };
        index.push_str(&format!(
            "{i}\t{drive}\t{frame}\t{side}\t{}\t{}\t{}\t{}\n",
            f.height,
            f.width,
            start,
            f.pixels.len()
        ));
        shapes.push(f.height as i64);
        shapes.push(f.width as i64);
        offsets.push(start + f.pixels.len() as i64);
    }
    let n_pixels = *offsets.last().expect("starts with 0") as usize;
    let meta = ExportMeta { n_frames: n, n_pixels, source, gt_depth, legacy_sub2ind };
    let created = !out.exists();
    std::fs::create_dir_all(out).map_err(|e| Error::io(out, e))?;
    let res = write_gt_files(out, gts, &offsets, &shapes, &index, &meta);
    if res.is_err() && created {
        // A folder this call created and could not fill goes again (it is empty: staged files
        // are removed on error); a folder that was already there is left as it was.
        let _ = std::fs::remove_dir(out);
    }
    res.map(|()| ExportSummary { n_frames: n, n_pixels })
}

fn write_gt_files(
    out: &Path,
    gts: &[GtFrame],
    offsets: &[i64],
    shapes: &[i64],
    index: &str,
    meta: &ExportMeta,
) -> Result<()> {
    let (n, n_pixels) = (meta.n_frames, meta.n_pixels);
    // Every file is staged (written to a temporary and fsynced) before any is put in place, so a
    // failed export leaves the previous folder as it was. Then the old marker goes (a folder being
    // rewritten is not a valid export), the arrays are renamed into place, and the marker last.
    let staged = [
        npy::stage_parts(&out.join("offsets.npy"), &[n + 1], [offsets])?,
        npy::stage_parts(&out.join("shapes.npy"), &[n, 2], [shapes])?,
        // Streamed from the per-frame arrays (no concatenated copy).
        npy::stage_parts(&out.join("pixels.npy"), &[n_pixels], gts.iter().map(|f| &f.pixels[..]))?,
        npy::stage_parts(&out.join("depth.npy"), &[n_pixels], gts.iter().map(|f| &f.depth[..]))?,
        output_files::stage(&out.join("index.tsv"), |w| w.write_all(index.as_bytes()))?,
    ];
    let marker = output_files::stage(&out.join(EXPORT_MARKER), |w| w.write_all(export_meta_json(meta).as_bytes()))?;
    let old_marker = out.join(EXPORT_MARKER);
    // (A symlinked marker is kept: its target is replaced last, like every output.)
    if std::fs::symlink_metadata(&old_marker).is_ok_and(|m| m.is_file()) {
        std::fs::remove_file(&old_marker).map_err(|e| Error::io(&old_marker, e))?;
    }
    output_files::commit_all(staged.into_iter().chain([marker]))
}
