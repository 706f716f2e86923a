//! The ground-truth sources of an evaluation ([`GtSource`]: an `export-gt` folder, monodepth2's
//! `gt_depths.npz`, dense maps, a KITTI raw root, maps in memory) and the reconciliation of the
//! ground-truth options given ([`GtRequest`]) with what a source records or can honour.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use super::raw::{calibs_for, raw_gt_frame, RawGtKind};
use super::{ExportedGt, GtFrame, GtInfo, GtOrigin, GtView, ANNOTATED, EXPORT_MARKER, VELODYNE};
use crate::calib::CameraCalib;
use crate::choice::Choice;
use crate::error::{Error, Result};
use crate::split::{EvalSplit, SplitEntry};
use crate::velodyne::GtDepth;
use crate::{npy, npz, png16};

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
                    return Err(Error::Invalid {
                        what: format!("--gt-depth {} (gt_depth)", d.name()),
                        why: format!("applies only to velodyne ground truth, but {why}"),
                    });
                }
                if let Some(v) = request.legacy_sub2ind {
                    return Err(Error::Invalid {
                        what: format!("{} (legacy_sub2ind)", legacy_flag(v)),
                        why: format!("applies only to velodyne ground truth, but {why}"),
                    });
                }
            }
            RawGtKind::Velodyne => {
                if request.annotated_root.is_some() {
                    return Err(Error::Invalid {
                        what: "--annotated-root (annotated_root)".into(),
                        why: format!("applies only to annotated ground truth, but {why}"),
                    });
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

impl ExportedGt {
    /// Refuses an explicitly given option that contradicts `kitti_gt.json`.
    fn check_request(&self, request: &GtRequest) -> Result<()> {
        let marker = self.dir.join(EXPORT_MARKER);
        let m = &self.meta;
        let conflict = |what: String, remedy: &str| Error::Mismatch {
            what: marker.display().to_string(),
            why: format!("{what}; drop the option to use the folder's, or {remedy}"),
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
            return Err(Error::Invalid {
                what: "--annotated-root (annotated_root)".into(),
                why: format!(
                    "applies only to a KITTI raw root; {} is an export-gt folder whose ground truth is already made",
                    self.dir.display()
                ),
            });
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

/// Refuses generation options for ground truth given as maps (`what` says which), which record
/// none: a requested `gt_depth` could not be honoured.
fn refuse_options_for_maps(request: &GtRequest, what: &str) -> Result<()> {
    let given = [
        request.gt_depth.map(|d| format!("--gt-depth {} (gt_depth)", d.name())),
        request.legacy_sub2ind.map(|v| format!("{} (legacy_sub2ind)", legacy_flag(v))),
        request.annotated_root.as_ref().map(|_| "--annotated-root (annotated_root)".to_string()),
    ];
    if let Some(opt) = given.into_iter().flatten().next() {
        return Err(Error::Invalid {
            what: opt,
            why: format!(
                "cannot be honoured: {what}, which records no ground-truth options; \
                 generate the ground truth with `kitti-eval export-gt` or evaluate against a KITTI raw root"
            ),
        });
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
                let entry = entry.ok_or_else(|| Error::Invalid {
                    what: "--gt".into(),
                    why: "a KITTI raw root needs --split".into(),
                })?;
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
