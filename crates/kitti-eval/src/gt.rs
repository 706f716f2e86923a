//! Ground-truth sources: the `export-gt` folder, dense per-frame maps, or a KITTI raw root
//! (generated on the fly), and the `export-gt` writer.
//!
//! # The `export-gt` folder (format `kitti-eval-gt` version 1)
//!
//! All arrays are plain little-endian `.npy` files (no pickle), loadable with `numpy.load`:
//!
//! ```text
//! GT/kitti_gt.json   {"format": "kitti-eval-gt", "version": 1, "n_frames": N, "source": ..., ...}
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

use std::cell::RefCell;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

use rayon::prelude::*;

use crate::calib::{camera_calib, CameraCalib};
use crate::error::{Error, Result};
use crate::protocol::{GtFrame, GtView};
use crate::split::SplitEntry;
use crate::velodyne::{GtDepth, GtScratch};
use crate::{npy, png16};

/// Where ground truth comes from when generated from KITTI raw.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum RawGtKind {
    /// Projected velodyne scans (the `eigen` split).
    Velodyne,
    /// Annotated 16-bit PNG maps (the `eigen_benchmark` split).
    Annotated,
}

impl RawGtKind {
    fn name(self) -> &'static str {
        match self {
            RawGtKind::Velodyne => "velodyne",
            RawGtKind::Annotated => "annotated",
        }
    }
}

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
    /// Maps given by the caller.
    InMemory(Vec<GtFrame>),
}

/// A loaded `export-gt` folder.
#[derive(Debug)]
pub struct ExportedGt {
    /// The folder.
    pub dir: PathBuf,
    /// Split entries recorded in `index.tsv`.
    pub entries: Vec<SplitEntry>,
    offsets: Vec<i64>,
    shapes: Vec<(usize, usize)>,
    pixels: Vec<u32>,
    depth: Vec<f32>,
}

/// The marker file of an `export-gt` folder.
pub const EXPORT_MARKER: &str = "kitti_gt.json";

fn read_u32_npy(path: &Path) -> Result<Vec<u32>> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let mut cur = std::io::Cursor::new(&bytes[..]);
    let h = npy::read_header(path, &mut cur)?;
    if h.dtype != (npy::DType::UInt { bytes: 4, little: true }) || h.shape.len() != 1 {
        return Err(Error::format(path, "expected a 1-D <u4 array"));
    }
    let body = bytes.get(h.data_offset..).unwrap_or(&[]);
    if body.len() < h.len() * 4 {
        return Err(Error::format(path, "truncated .npy file"));
    }
    Ok(body[..h.len() * 4].chunks_exact(4).map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect())
}

impl ExportedGt {
    /// Loads an `export-gt` folder.
    pub fn load(dir: &Path) -> Result<ExportedGt> {
        let index_path = dir.join("index.tsv");
        let text = std::fs::read_to_string(&index_path).map_err(|e| Error::io(&index_path, e))?;
        let mut entries = Vec::new();
        for (i, line) in text.lines().enumerate().skip(1) {
            if line.trim().is_empty() {
                continue;
            }
            let cols: Vec<&str> = line.split('\t').collect();
            let bad = || Error::format(&index_path, format!("line {}: malformed row {line:?}", i + 1));
            if cols.len() < 4 {
                return Err(bad());
            }
            let frame: u32 = cols[2].parse().map_err(|_| bad())?;
            let side = match cols[3] {
                "l" => 'l',
                "r" => 'r',
                _ => return Err(bad()),
            };
            entries.push(SplitEntry { drive: cols[1].to_string(), frame, side, line_no: entries.len() + 1 });
        }
        let (oshape, offsets) = npy::read_i64(&dir.join("offsets.npy"))?;
        let (sshape, shapes_flat) = npy::read_i64(&dir.join("shapes.npy"))?;
        let pixels = read_u32_npy(&dir.join("pixels.npy"))?;
        let depth_arr = npy::read_f32(&dir.join("depth.npy"))?;
        let n = entries.len();
        let inconsistent = |m: String| Error::format(dir, format!("inconsistent export-gt folder: {m}"));
        if oshape != vec![n + 1] || sshape != vec![n, 2] {
            return Err(inconsistent(format!("index.tsv has {n} frames but offsets {oshape:?}, shapes {sshape:?}")));
        }
        if depth_arr.data.len() != pixels.len() || offsets[0] != 0 || *offsets.last().unwrap_or(&0) as usize != pixels.len() {
            return Err(inconsistent("pixels/depth/offsets lengths disagree".into()));
        }
        if offsets.windows(2).any(|w| w[1] < w[0]) {
            return Err(inconsistent("offsets are not ascending".into()));
        }
        let shapes: Vec<(usize, usize)> = shapes_flat.chunks_exact(2).map(|c| (c[0].max(0) as usize, c[1].max(0) as usize)).collect();
        for (i, &(h, w)) in shapes.iter().enumerate() {
            let (a, b) = (offsets[i] as usize, offsets[i + 1] as usize);
            if h == 0 || w == 0 || pixels[a..b].iter().any(|&p| p as usize >= h * w) {
                return Err(inconsistent(format!("frame {i} has pixels outside its {h}x{w} image")));
            }
        }
        Ok(ExportedGt { dir: dir.to_path_buf(), entries, offsets, shapes, pixels, depth: depth_arr.data })
    }

    /// Frame `i` (borrowed).
    pub fn frame(&self, i: usize) -> GtView<'_> {
        let (a, b) = (self.offsets[i] as usize, self.offsets[i + 1] as usize);
        let (height, width) = self.shapes[i];
        GtView { height, width, pixels: &self.pixels[a..b], depth: &self.depth[a..b] }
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
        return Err(Error::format(path, format!("ground truth has an infinite value at pixel (row {}, col {})", pos / w, pos % w)));
    }
    Ok(GtFrame::from_dense(h, w, &arr.data))
}

fn dense_file(dir: &Path, i: usize) -> Option<PathBuf> {
    ["npy", "png"].iter().map(|ext| dir.join(format!("{i:06}.{ext}"))).find(|p| p.is_file())
}

/// Generates the ground truth of one split entry from KITTI raw.
pub fn raw_gt_frame(root: &Path, entry: &SplitEntry, options: &RawGtOptions, calib: Option<&CameraCalib>) -> Result<GtFrame> {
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
                s.borrow_mut().read_gt_frame(&entry.velodyne_path(root), calib, options.gt_depth, options.legacy_sub2ind)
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

impl GtSource {
    /// Opens `path` as ground truth: an `export-gt` folder, a KITTI raw root (needs `split`), or a
    /// folder of dense maps named by index.
    pub fn open(path: &Path, split: Option<&[SplitEntry]>, raw_options: RawGtOptions) -> Result<GtSource> {
        if !path.is_dir() {
            if path.exists() {
                let hint = if path.extension().and_then(|e| e.to_str()) == Some("npz") {
                    " (monodepth2's gt_depths.npz holds pickled object arrays, which kitti-eval never loads: \
                     run `kitti-eval export-gt --raw KITTI_RAW --split FILE --out GT` instead)"
                } else {
                    ""
                };
                return Err(Error::format(
                    path,
                    format!("--gt must be a folder (export-gt output, dense maps 000000.npy/png, or a KITTI raw root){hint}"),
                ));
            }
            return Err(Error::io(path, std::io::Error::from(std::io::ErrorKind::NotFound)));
        }
        if path.join(EXPORT_MARKER).is_file() {
            return Ok(GtSource::Exported(ExportedGt::load(path)?));
        }
        let is_raw = split.is_some_and(|s| s.iter().any(|e| path.join(e.date()).join("calib_cam_to_cam.txt").is_file()));
        if is_raw {
            let split = split.expect("checked");
            let calibs = if raw_options.kind == RawGtKind::Velodyne { calibs_for(path, split)? } else { HashMap::new() };
            return Ok(GtSource::Raw { root: path.to_path_buf(), options: raw_options, calibs });
        }
        // Dense maps named by index.
        let mut n = 0;
        while dense_file(path, n).is_some() {
            n += 1;
        }
        if n == 0 {
            let what = if split.is_none() {
                " (a KITTI raw root also needs --split)"
            } else {
                ""
            };
            return Err(Error::format(
                path,
                format!("not a ground-truth folder: no {EXPORT_MARKER}, no 000000.npy/000000.png, no calibration for the split's dates{what}"),
            ));
        }
        Ok(GtSource::Dense { dir: path.to_path_buf(), n })
    }

    /// Number of frames, when the source knows it (a raw root follows the split).
    pub fn n_frames(&self) -> Option<usize> {
        match self {
            GtSource::Exported(e) => Some(e.entries.len()),
            GtSource::Dense { n, .. } => Some(*n),
            GtSource::Raw { .. } => None,
            GtSource::InMemory(v) => Some(v.len()),
        }
    }

    /// Split entries recorded with the ground truth (an `export-gt` folder).
    pub fn entries(&self) -> Option<&[SplitEntry]> {
        match self {
            GtSource::Exported(e) => Some(&e.entries),
            _ => None,
        }
    }

    /// Ground truth of frame `i` (`entry` is its split line, required for a raw root).
    pub fn frame(&self, i: usize, entry: Option<&SplitEntry>) -> Result<GtRef<'_>> {
        let owned = match self {
            GtSource::Exported(e) => return Ok(GtRef::Borrowed(e.frame(i))),
            GtSource::InMemory(v) => return Ok(GtRef::Borrowed(v[i].view())),
            GtSource::Dense { dir, .. } => {
                let path = dense_file(dir, i).ok_or_else(|| Error::NotFound {
                    path: dir.join(format!("{i:06}.npy")),
                    hint: String::new(),
                })?;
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
/// module docs). Every file is written atomically; `kitti_gt.json` is written last.
pub fn export_gt(root: &Path, split: &[SplitEntry], options: &RawGtOptions, out: &Path) -> Result<ExportSummary> {
    let calibs = if options.kind == RawGtKind::Velodyne { calibs_for(root, split)? } else { HashMap::new() };
    let progress = crate::evaluate::Progress::new(split.len(), true);
    let frames: Vec<Result<GtFrame>> = split
        .par_iter()
        .map(|e| {
            let f = raw_gt_frame(root, e, options, calibs.get(&(e.date().to_string(), e.cam())));
            progress.tick();
            f
        })
        .collect();
    let mut gts = Vec::with_capacity(split.len());
    let mut offsets = vec![0i64];
    let mut shapes = Vec::with_capacity(split.len() * 2);
    let mut index = String::from("index\tdrive\tframe\tside\theight\twidth\tstart\tcount\n");
    for (i, (f, e)) in frames.into_iter().zip(split).enumerate() {
        let f = f?;
        if f.pixels.is_empty() {
            return Err(Error::Invalid(format!("{}: frame {i} has no ground-truth pixel", e.label())));
        }
        let start = *offsets.last().expect("starts with 0");
        index.push_str(&format!(
            "{i}\t{}\t{}\t{}\t{}\t{}\t{}\t{}\n",
            e.drive,
            e.frame,
            e.side,
            f.height,
            f.width,
            start,
            f.pixels.len()
        ));
        shapes.push(f.height as i64);
        shapes.push(f.width as i64);
        offsets.push(start + f.pixels.len() as i64);
        gts.push(f);
    }
    let n_pixels = *offsets.last().expect("starts with 0") as usize;
    std::fs::create_dir_all(out).map_err(|e| Error::io(out, e))?;
    // A folder being rewritten is not a valid export until its marker is back.
    let _ = std::fs::remove_file(out.join(EXPORT_MARKER));
    let n = split.len();
    npy::write(&out.join("offsets.npy"), &[n + 1], &offsets)?;
    npy::write(&out.join("shapes.npy"), &[n, 2], &shapes)?;
    // Streamed from the per-frame arrays (no concatenated copy).
    npy::write_parts(&out.join("pixels.npy"), &[n_pixels], gts.iter().map(|f| &f.pixels[..]))?;
    npy::write_parts(&out.join("depth.npy"), &[n_pixels], gts.iter().map(|f| &f.depth[..]))?;
    npy::write_atomic(&out.join("index.tsv"), index.as_bytes())?;
    let gt_depth = match (options.kind, options.gt_depth) {
        (RawGtKind::Annotated, _) => "null",
        (_, GtDepth::Lidar) => "\"lidar\"",
        (_, GtDepth::Camera) => "\"camera\"",
    };
    let json = format!(
        "{{\"format\": \"kitti-eval-gt\", \"version\": 1, \"n_frames\": {n}, \"n_pixels\": {}, \"source\": \"{}\", \"gt_depth\": {gt_depth}, \"legacy_sub2ind\": {}}}\n",
        n_pixels,
        options.kind.name(),
        options.legacy_sub2ind && options.kind == RawGtKind::Velodyne
    );
    npy::write_atomic(&out.join(EXPORT_MARKER), json.as_bytes())?;
    Ok(ExportSummary { n_frames: n, n_pixels })
}
