//! Ground-truth sources: the `export-gt` folder, dense per-frame maps, or a KITTI raw root
//! (generated on the fly), and the `export-gt` writer.
//!
//! # The `export-gt` folder (format `kitti-eval-gt` version 1)
//!
//! All arrays are plain little-endian `.npy` files (no pickle), loadable with `numpy.load`:
//!
//! ```text
//! GT/kitti_gt.json   {"format": "kitti-eval-gt", "version": 1, "n_frames": N, "n_pixels": P,
//!                     "source": "velodyne"|"annotated"|"npz", "gt_depth": "lidar"|"camera"|null,
//!                     "legacy_sub2ind": true|false|null}
//! GT/index.tsv       header + one line per frame: index, drive, frame, side, height, width, start, count
//! GT/offsets.npy     <i8 (N+1,)   frame i owns entries offsets[i] .. offsets[i+1]
//! GT/shapes.npy      <i8 (N, 2)   (height, width) of frame i
//! GT/pixels.npy      <u4 (total,) flat pixel index row*width + col, ascending within a frame
//! GT/depth.npy       <f4 (total,) depth in metres (> 0) at those pixels
//! ```
//!
//! Dense map of frame `i` in NumPy:
//! `gt = np.zeros(shapes[i], np.float32); gt.flat[pixels[o[i]:o[i+1]]] = depth[o[i]:o[i+1]]`.
//! Only pixels with depth > 0 are stored (LiDAR ground truth is about 5 % dense), so 697 frames
//! take about 100 MB and load in a fraction of a second.
//!
//! `source` `"npz"` marks a folder written by `convert-gt` from monodepth2's `gt_depths.npz`: the
//! maps record neither a split nor how they were made, so `drive`, `frame` and `side` are `-` in
//! `index.tsv`, and `gt_depth` and `legacy_sub2ind` are `null` (unknown).
//!
//! `kitti_gt.json` is validated in full on load: every field present, once, with its type; no
//! unknown field; the version this reader knows; counts equal to the folder's files. It records
//! how the ground truth was made, and that is what an evaluation uses: a ground-truth option
//! given explicitly ([`GtRequest`]) that disagrees with it is an error, never silently ignored.

use std::cell::RefCell;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

use rayon::prelude::*;
use serde_json::Value;

use crate::calib::{camera_calib, CameraCalib};
use crate::choice::Choice;
use crate::error::{Error, Result};
use crate::progress::Progress;
use crate::protocol::{GtFrame, GtView};
use crate::split::{EvalSplit, SplitEntry};
use crate::velodyne::{GtDepth, GtScratch};
use crate::{npy, npz, output, png16};

crate::choice::choice_enum! {
    /// Where ground truth comes from when generated from KITTI raw.
    #[derive(Debug, Clone, Copy, PartialEq, Eq)]
    pub enum RawGtKind {
        /// Projected velodyne scans (the `eigen` split).
        Velodyne = "velodyne",
        /// Annotated 16-bit PNG maps (the `eigen_benchmark` split).
        Annotated = "annotated",
    }
}

impl RawGtKind {
    /// The ground truth an evaluation split reads from a KITTI raw root.
    pub(crate) fn of_eval_split(split: EvalSplit) -> RawGtKind {
        match split {
            EvalSplit::Eigen => RawGtKind::Velodyne,
            EvalSplit::EigenBenchmark => RawGtKind::Annotated,
        }
    }
}

/// Where the ground truth of a folder or an evaluation comes from: `kitti_gt.json`'s `source`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GtOrigin {
    /// Generated from KITTI raw (velodyne scans or annotated maps).
    Raw(RawGtKind),
    /// Read from monodepth2's `gt_depths.npz` (`--gt gt_depths.npz`, or a `convert-gt` folder):
    /// the maps record no generation options.
    Npz,
}

impl GtOrigin {
    /// The name in `kitti_gt.json` and in reports: `velodyne`, `annotated` or `npz`.
    pub fn name(self) -> &'static str {
        match self {
            GtOrigin::Raw(k) => k.name(),
            GtOrigin::Npz => "npz",
        }
    }
}

const VELODYNE: GtOrigin = GtOrigin::Raw(RawGtKind::Velodyne);
const ANNOTATED: GtOrigin = GtOrigin::Raw(RawGtKind::Annotated);

/// Options of ground-truth generation from KITTI raw.
#[derive(Debug, Clone, PartialEq)]
pub struct RawGtOptions {
    /// Velodyne or annotated maps.
    pub kind: RawGtKind,
    /// LiDAR x or camera depth (velodyne only).
    pub gt_depth: GtDepth,
    /// Reproduce the reference's buggy duplicate key (velodyne only).
    pub legacy_sub2ind: bool,
    /// Root of the KITTI depth (annotated) tree, when not merged into the raw tree.
    pub annotated_root: Option<PathBuf>,
}

/// Ground-truth options as the user gave them: `None` = not given, so the ground-truth folder's
/// recorded option (or the default: LiDAR depth, correct key, `eigen`) applies. A given option the
/// source cannot honour, or that contradicts what an `export-gt` folder was made with, is an error.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct GtRequest {
    /// `--eval-split`: from a raw root, `eigen` reads velodyne scans and `eigen_benchmark` annotated maps.
    pub eval_split: Option<EvalSplit>,
    /// `--gt-depth` (velodyne only).
    pub gt_depth: Option<GtDepth>,
    /// `--legacy-sub2ind` (`Some(true)`) / `--no-legacy-sub2ind` (`Some(false)`) (velodyne only).
    pub legacy_sub2ind: Option<bool>,
    /// `--annotated-root` (annotated maps from a raw root only).
    pub annotated_root: Option<PathBuf>,
}

fn legacy_flag(v: bool) -> &'static str {
    if v {
        "--legacy-sub2ind"
    } else {
        "--no-legacy-sub2ind"
    }
}

impl RawGtOptions {
    /// The generation options of `kind` from `request` (defaults: LiDAR depth, correct key).
    /// `why` says how `kind` was chosen (e.g. "--eval-split eigen_benchmark reads annotated maps"),
    /// for the error when a velodyne-only option is given with annotated maps or the reverse.
    pub fn from_request(kind: RawGtKind, request: &GtRequest, why: &str) -> Result<RawGtOptions> {
        match kind {
            RawGtKind::Annotated => {
                if let Some(d) = request.gt_depth {
                    return Err(Error::Invalid(format!(
                        "--gt-depth {} (gt_depth) applies only to velodyne ground truth, but {why}",
                        d.name()
                    )));
                }
                if let Some(v) = request.legacy_sub2ind {
                    return Err(Error::Invalid(format!(
                        "{} (legacy_sub2ind) applies only to velodyne ground truth, but {why}",
                        legacy_flag(v)
                    )));
                }
            }
            RawGtKind::Velodyne => {
                if request.annotated_root.is_some() {
                    return Err(Error::Invalid(format!(
                        "--annotated-root (annotated_root) applies only to annotated ground truth, but {why}"
                    )));
                }
            }
        }
        Ok(RawGtOptions {
            kind,
            gt_depth: request.gt_depth.unwrap_or(GtDepth::Lidar),
            legacy_sub2ind: request.legacy_sub2ind.unwrap_or(false),
            annotated_root: request.annotated_root.clone(),
        })
    }
}

/// What the ground truth of an evaluation is and how it was made; every report records it.
#[derive(Debug, Clone, PartialEq)]
pub struct GtInfo {
    /// `"export-gt"`, `"kitti-raw"`, `"npz"`, `"dense-maps"` or `"in-memory"`.
    pub kind: &'static str,
    /// The folder (or `.npz` file), when there is one.
    pub path: Option<PathBuf>,
    /// Velodyne scans, annotated maps or an npz; `None` when the source does not say (dense maps).
    pub source: Option<GtOrigin>,
    /// LiDAR or camera depth (velodyne ground truth only).
    pub gt_depth: Option<GtDepth>,
    /// The legacy duplicate key (velodyne ground truth only).
    pub legacy_sub2ind: Option<bool>,
}

impl GtInfo {
    /// `source=velodyne gt_depth=lidar legacy_sub2ind=false`, the form of the printed report.
    pub(crate) fn options_text(&self) -> String {
        let opt = |v: Option<&str>| v.unwrap_or("unknown").to_string();
        let mut s = format!("source={}", opt(self.source.map(GtOrigin::name)));
        if self.source != Some(ANNOTATED) {
            s.push_str(&format!(
                " gt_depth={} legacy_sub2ind={}",
                opt(self.gt_depth.map(GtDepth::name)),
                opt(self.legacy_sub2ind.map(|b| if b { "true" } else { "false" }))
            ));
        }
        s
    }
}

/// Ground truth for a split, frame by frame.
#[derive(Debug)]
pub enum GtSource {
    /// An `export-gt` folder, loaded.
    Exported(ExportedGt),
    /// A folder of dense maps named by split index (`000000.npy` f32 metres or `000000.png` u16·256).
    Dense {
        /// The folder.
        dir: PathBuf,
        /// Number of frames found (indices 0 .. n-1, checked contiguous).
        n: usize,
    },
    /// A KITTI raw root: ground truth generated on the fly for the split.
    Raw {
        /// The root.
        root: PathBuf,
        /// Generation options.
        options: RawGtOptions,
        /// Calibration per (date, camera).
        calibs: HashMap<(String, u8), CameraCalib>,
    },
    /// monodepth2's `gt_depths.npz`, read ([`npz`]).
    Npz {
        /// The file.
        path: PathBuf,
        /// Its maps, in file order.
        frames: Vec<GtFrame>,
    },
    /// Maps given by the caller.
    InMemory(Vec<GtFrame>),
}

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
    let fields = crate::json::object_fields(text).map_err(|e| bad(format!("not valid JSON ({e})")))?;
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
    crate::json::to_text(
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

    /// Refuses an explicitly given option that contradicts `kitti_gt.json`.
    fn check_request(&self, request: &GtRequest) -> Result<()> {
        let marker = self.dir.join(EXPORT_MARKER);
        let m = &self.meta;
        let conflict = |what: String, remedy: &str| {
            Error::Mismatch(format!("{}: {what}; drop the option to use the folder's, or {remedy}", marker.display()))
        };
        if let (Some(split), GtOrigin::Raw(source)) = (request.eval_split, m.source) {
            let wants = RawGtKind::of_eval_split(split);
            if wants != source {
                return Err(conflict(
                    format!(
                        "the ground truth was exported from {} data (source '{}'), but --eval-split {} (eval_split) evaluates {} ground truth",
                        m.source.name(),
                        m.source.name(),
                        split.name(),
                        wants.name()
                    ),
                    "evaluate a folder exported with the matching --source",
                ));
            }
        }
        if request.annotated_root.is_some() {
            return Err(Error::Invalid(format!(
                "--annotated-root (annotated_root) applies only to a KITTI raw root; {} is an export-gt folder whose ground truth is already made",
                self.dir.display()
            )));
        }
        match m.source {
            VELODYNE => {
                if let (Some(want), Some(have)) = (request.gt_depth, m.gt_depth) {
                    if want != have {
                        return Err(conflict(
                            format!(
                                "the ground truth was exported with gt_depth '{}', but --gt-depth '{}' was requested",
                                have.name(),
                                want.name()
                            ),
                            &format!("export the ground truth again with --gt-depth {}", want.name()),
                        ));
                    }
                }
                if let Some(want) = request.legacy_sub2ind {
                    if want != m.legacy_sub2ind {
                        return Err(conflict(
                            format!(
                                "the ground truth was exported with legacy_sub2ind {}, but {} was requested",
                                m.legacy_sub2ind,
                                legacy_flag(want)
                            ),
                            &format!("export the ground truth again with {}", legacy_flag(want)),
                        ));
                    }
                }
            }
            GtOrigin::Npz => refuse_options_for_maps(
                request,
                &format!("{} was converted from an npz (kitti_gt.json source 'npz')", self.dir.display()),
            )?,
            ANNOTATED => {
                let why =
                    format!("{} holds annotated ground truth (kitti_gt.json source 'annotated')", self.dir.display());
                RawGtOptions::from_request(
                    RawGtKind::Annotated,
                    &GtRequest { annotated_root: None, ..request.clone() },
                    &why,
                )?;
            }
        }
        Ok(())
    }
}

/// Reads one dense ground-truth map (`.npy` float32 metres, or `.png` uint16 = depth·256).
pub fn read_dense_gt(path: &Path) -> Result<GtFrame> {
    if path.extension().and_then(|e| e.to_str()) == Some("png") {
        let img = png16::read(path)?;
        return Ok(GtFrame::from_dense(img.height, img.width, &png16::depth_from_png16(&img)));
    }
    let arr = npy::read_f32(path)?;
    let (h, w) = match arr.shape.as_slice() {
        [h, w] | [1, h, w] | [h, w, 1] => (*h, *w),
        s => return Err(Error::format(path, format!("ground truth has shape {s:?}; expected (H, W)"))),
    };
    if let Some(pos) = arr.data.iter().position(|v| v.is_infinite()) {
        return Err(Error::format(
            path,
            format!("ground truth has an infinite value at pixel (row {}, col {})", pos / w, pos % w),
        ));
    }
    Ok(GtFrame::from_dense(h, w, &arr.data))
}

fn dense_file(dir: &Path, i: usize) -> Option<PathBuf> {
    ["npy", "png"].iter().map(|ext| dir.join(format!("{i:06}.{ext}"))).find(|p| p.is_file())
}

/// Generates the ground truth of one split entry from KITTI raw.
pub(crate) fn raw_gt_frame(
    root: &Path,
    entry: &SplitEntry,
    options: &RawGtOptions,
    calib: Option<&CameraCalib>,
) -> Result<GtFrame> {
    match options.kind {
        RawGtKind::Velodyne => {
            let owned;
            let calib = match calib {
                Some(c) => c,
                None => {
                    owned = camera_calib(&root.join(entry.date()), entry.cam())?;
                    &owned
                }
            };
            // One set of projection buffers per thread, reused across frames (velodyne docs).
            thread_local! {
                static SCRATCH: RefCell<GtScratch> = RefCell::new(GtScratch::new());
            }
            SCRATCH.with(|s| {
                s.borrow_mut().read_gt_frame(
                    &entry.velodyne_path(root),
                    calib,
                    options.gt_depth,
                    options.legacy_sub2ind,
                )
            })
        }
        RawGtKind::Annotated => {
            let cands = entry.annotated_candidates(root, options.annotated_root.as_deref());
            let Some(path) = cands.iter().find(|p| p.is_file()) else {
                return Err(Error::NotFound {
                    path: cands[0].clone(),
                    hint: format!(
                        "; no annotated depth map for {} (looked in the raw tree and under {}/{{train,val}}; \
                         pass --annotated-root DIR for the KITTI depth tree)",
                        entry.label(),
                        options.annotated_root.as_deref().unwrap_or(&root.join("data_depth_annotated")).display()
                    ),
                });
            };
            let img = png16::read(path)?;
            Ok(GtFrame::from_dense(img.height, img.width, &png16::depth_from_png16(&img)))
        }
    }
}

fn calibs_for(root: &Path, split: &[SplitEntry]) -> Result<HashMap<(String, u8), CameraCalib>> {
    let mut calibs = HashMap::new();
    for e in split {
        let key = (e.date().to_string(), e.cam());
        if let std::collections::hash_map::Entry::Vacant(slot) = calibs.entry(key) {
            slot.insert(camera_calib(&root.join(e.date()), e.cam())?);
        }
    }
    Ok(calibs)
}

/// Refuses generation options for ground truth given as maps (`what` says which), which record
/// none: a requested `gt_depth` could not be honoured.
fn refuse_options_for_maps(request: &GtRequest, what: &str) -> Result<()> {
    let given = [
        request.gt_depth.map(|d| format!("--gt-depth {} (gt_depth)", d.name())),
        request.legacy_sub2ind.map(|v| format!("{} (legacy_sub2ind)", legacy_flag(v))),
        request.annotated_root.as_ref().map(|_| "--annotated-root (annotated_root)".to_string()),
    ];
    if let Some(opt) = given.into_iter().flatten().next() {
        return Err(Error::Invalid(format!(
            "{opt} cannot be honoured: {what}, which records no ground-truth options; \
             generate the ground truth with `kitti-eval export-gt` or evaluate against a KITTI raw root"
        )));
    }
    Ok(())
}

impl GtSource {
    /// Opens `path` as ground truth: an `export-gt` folder, a KITTI raw root (needs `split`), or a
    /// folder of dense maps named by index. Options in `request` that the source cannot honour,
    /// or that contradict an `export-gt` folder's `kitti_gt.json`, are errors.
    pub fn open(path: &Path, split: Option<&[SplitEntry]>, request: &GtRequest) -> Result<GtSource> {
        if !path.is_dir() {
            if path.is_file() && path.extension().and_then(|e| e.to_str()) == Some("npz") {
                // Options are refused before the (large) file is read.
                refuse_options_for_maps(request, &format!("{} is monodepth2's gt_depths.npz", path.display()))?;
                return Ok(GtSource::Npz { path: path.to_path_buf(), frames: npz::read_gt_npz(path)? });
            }
            if path.exists() {
                return Err(Error::format(
                    path,
                    "--gt must be a folder (export-gt output, dense maps 000000.npy/png, or a KITTI raw root) \
                     or monodepth2's gt_depths.npz (a file named *.npz)",
                ));
            }
            return Err(Error::io(path, std::io::Error::from(std::io::ErrorKind::NotFound)));
        }
        if path.join(EXPORT_MARKER).exists() {
            let exported = ExportedGt::load(path)?;
            exported.check_request(request)?;
            return Ok(GtSource::Exported(exported));
        }
        let is_raw =
            split.is_some_and(|s| s.iter().any(|e| path.join(e.date()).join("calib_cam_to_cam.txt").is_file()));
        if is_raw {
            let split = split.expect("checked");
            let eval_split = request.eval_split.unwrap_or_default();
            let kind = RawGtKind::of_eval_split(eval_split);
            let why = format!(
                "--eval-split {} reads {} ground truth from the KITTI raw root",
                eval_split.name(),
                kind.name()
            );
            let options = RawGtOptions::from_request(kind, request, &why)?;
            let calibs = if options.kind == RawGtKind::Velodyne { calibs_for(path, split)? } else { HashMap::new() };
            return Ok(GtSource::Raw { root: path.to_path_buf(), options, calibs });
        }
        // Dense maps named by index.
        let mut n = 0;
        while dense_file(path, n).is_some() {
            n += 1;
        }
        if n == 0 {
            let what = if split.is_none() { " (a KITTI raw root also needs --split)" } else { "" };
            return Err(Error::format(
                path,
                format!("not a ground-truth folder: no {EXPORT_MARKER}, no 000000.npy/000000.png, no calibration for the split's dates{what}"),
            ));
        }
        refuse_options_for_maps(request, &format!("{} is a folder of dense maps", path.display()))?;
        Ok(GtSource::Dense { dir: path.to_path_buf(), n })
    }

    /// Ground truth given as maps (`InMemory`); `request` must not ask for generation options.
    pub fn in_memory(frames: Vec<GtFrame>, request: &GtRequest) -> Result<GtSource> {
        refuse_options_for_maps(request, "the ground truth is given as dense maps (in memory)")?;
        Ok(GtSource::InMemory(frames))
    }

    /// The evaluation split: the one requested, else the folder's (`eigen_benchmark` for an
    /// export of annotated maps), else `eigen`.
    pub fn eval_split(&self, requested: Option<EvalSplit>) -> EvalSplit {
        match (requested, self) {
            (Some(s), _) => s,
            (None, GtSource::Exported(e)) if e.meta.source == ANNOTATED => EvalSplit::EigenBenchmark,
            (None, _) => EvalSplit::default(),
        }
    }

    /// What the ground truth is and how it was made, for the report.
    pub(crate) fn info(&self) -> GtInfo {
        match self {
            GtSource::Exported(e) => GtInfo {
                kind: "export-gt",
                path: Some(e.dir.clone()),
                source: Some(e.meta.source),
                gt_depth: e.meta.gt_depth,
                legacy_sub2ind: (e.meta.source == VELODYNE).then_some(e.meta.legacy_sub2ind),
            },
            GtSource::Raw { root, options, .. } => {
                let velodyne = options.kind == RawGtKind::Velodyne;
                GtInfo {
                    kind: "kitti-raw",
                    path: Some(root.clone()),
                    source: Some(GtOrigin::Raw(options.kind)),
                    gt_depth: velodyne.then_some(options.gt_depth),
                    legacy_sub2ind: velodyne.then_some(options.legacy_sub2ind),
                }
            }
            GtSource::Dense { dir, .. } => GtInfo {
                kind: "dense-maps",
                path: Some(dir.clone()),
                source: None,
                gt_depth: None,
                legacy_sub2ind: None,
            },
            GtSource::Npz { path, .. } => GtInfo {
                kind: "npz",
                path: Some(path.clone()),
                source: Some(GtOrigin::Npz),
                gt_depth: None,
                legacy_sub2ind: None,
            },
            GtSource::InMemory(_) => {
                GtInfo { kind: "in-memory", path: None, source: None, gt_depth: None, legacy_sub2ind: None }
            }
        }
    }

    /// Number of frames, when the source knows it (a raw root follows the split).
    pub fn n_frames(&self) -> Option<usize> {
        match self {
            GtSource::Exported(e) => Some(e.meta.n_frames),
            GtSource::Npz { frames, .. } => Some(frames.len()),
            GtSource::Dense { n, .. } => Some(*n),
            GtSource::Raw { .. } => None,
            GtSource::InMemory(v) => Some(v.len()),
        }
    }

    /// Split entries recorded with the ground truth (an `export-gt` folder).
    pub fn entries(&self) -> Option<&[SplitEntry]> {
        match self {
            GtSource::Exported(e) => e.entries.as_deref(),
            _ => None,
        }
    }

    /// Ground truth of frame `i` (`entry` is its split line, required for a raw root).
    pub fn frame(&self, i: usize, entry: Option<&SplitEntry>) -> Result<GtRef<'_>> {
        let owned = match self {
            GtSource::Exported(e) => return Ok(GtRef::Borrowed(e.frame(i))),
            GtSource::InMemory(v) | GtSource::Npz { frames: v, .. } => return Ok(GtRef::Borrowed(v[i].view())),
            GtSource::Dense { dir, .. } => {
                let path = dense_file(dir, i)
                    .ok_or_else(|| Error::NotFound { path: dir.join(format!("{i:06}.npy")), hint: String::new() })?;
                read_dense_gt(&path)
            }
            GtSource::Raw { root, options, calibs } => {
                let entry = entry.ok_or_else(|| Error::Invalid("a KITTI raw root needs --split".into()))?;
                raw_gt_frame(root, entry, options, calibs.get(&(entry.date().to_string(), entry.cam())))
            }
        };
        owned.map(GtRef::Owned)
    }
}

/// Ground truth of one frame, borrowed from a loaded source or generated for the call.
#[derive(Debug)]
pub enum GtRef<'a> {
    /// A view into loaded data.
    Borrowed(GtView<'a>),
    /// Read or generated for this frame.
    Owned(GtFrame),
}

impl GtRef<'_> {
    /// The view.
    pub fn view(&self) -> GtView<'_> {
        match self {
            GtRef::Borrowed(v) => *v,
            GtRef::Owned(f) => f.view(),
        }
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

/// Generates ground truth for every split line and writes an `export-gt` folder (format in the
/// module docs). Every file is written atomically (`crate::output`); `kitti_gt.json` last.
pub fn export_gt(root: &Path, split: &[SplitEntry], options: &RawGtOptions, out: &Path) -> Result<ExportSummary> {
    let calibs = if options.kind == RawGtKind::Velodyne { calibs_for(root, split)? } else { HashMap::new() };
    let progress = Progress::new(split.len(), true);
    let frames: Vec<Result<GtFrame>> = split
        .par_iter()
        .map(|e| {
            let f = raw_gt_frame(root, e, options, calibs.get(&(e.date().to_string(), e.cam())));
            progress.tick();
            f
        })
        .collect();
    let gts = frames.into_iter().collect::<Result<Vec<_>>>()?;
    let origin = GtOrigin::Raw(options.kind);
    let velodyne = options.kind == RawGtKind::Velodyne;
    let gt_depth = velodyne.then_some(options.gt_depth);
    write_gt_folder(out, &gts, Some(split), origin, gt_depth, options.legacy_sub2ind && velodyne)
}

/// Converts monodepth2's `gt_depths.npz` ([`npz`]) into an `export-gt` folder (`source` `"npz"`,
/// frames in file order, no split recorded), written like [`export_gt`]: nothing is written
/// unless the whole file was read.
pub fn convert_gt(npz_path: &Path, out: &Path) -> Result<ExportSummary> {
    let gts = npz::read_gt_npz(npz_path)?;
    write_gt_folder(out, &gts, None, GtOrigin::Npz, None, false).map_err(|e| match e {
        Error::Invalid(m) => Error::Invalid(format!("{}: {m}", npz_path.display())),
        e => e,
    })
}

/// Writes the frames `gts` (of the split `entries`, when known) as an `export-gt` folder.
fn write_gt_folder(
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
            return Err(Error::Invalid(format!("{label}frame {i} has no ground-truth pixel")));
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
        output::stage(&out.join("index.tsv"), |w| w.write_all(index.as_bytes()))?,
    ];
    let marker = output::stage(&out.join(EXPORT_MARKER), |w| w.write_all(export_meta_json(meta).as_bytes()))?;
    let old_marker = out.join(EXPORT_MARKER);
    // (A symlinked marker is kept: its target is replaced last, like every output.)
    if std::fs::symlink_metadata(&old_marker).is_ok_and(|m| m.is_file()) {
        std::fs::remove_file(&old_marker).map_err(|e| Error::io(&old_marker, e))?;
    }
    output::commit_all(staged.into_iter().chain([marker]))
}
