//! Prediction readers: one `.npy` stack `(N, h, w)` / `(N, 1, h, w)` in split order, or a folder
//! with one file per split index (`000000.npy` float32 `(h, w)`, or `000000.png` 16-bit
//! depth×256). Files are paired with split lines by their index, never by listing order.

use std::borrow::Cow;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};
use crate::{npy, png16};

/// One prediction map, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct PredFrame {
    /// Height.
    pub height: usize,
    /// Width.
    pub width: usize,
    /// Values (disparity or depth).
    pub data: Vec<f32>,
}

/// A set of predictions, indexed by split position.
#[derive(Debug)]
pub enum Predictions {
    /// All frames in one array (`path` names it in errors).
    Stack {
        /// Source file, if any.
        path: Option<PathBuf>,
        /// Number of frames.
        n: usize,
        /// Height of each map.
        height: usize,
        /// Width of each map.
        width: usize,
        /// `n · height · width` values.
        data: StackData,
    },
    /// Frames given one by one (sizes may differ).
    Frames(Vec<PredFrame>),
    /// One file per frame.
    Folder {
        /// The folder.
        dir: PathBuf,
        /// Index → file.
        files: BTreeMap<usize, PathBuf>,
    },
}

/// The values of a stack: in memory, or a read-only memory map of a little-endian `<f4` `.npy`.
pub enum StackData {
    /// Values in memory.
    Owned(Vec<f32>),
    /// The file's data section, mapped (`len` floats from byte `offset`, 4-byte aligned).
    Mapped {
        /// The mapping.
        map: memmap2::Mmap,
        /// Byte offset of the data.
        offset: usize,
        /// Number of floats.
        len: usize,
    },
}

impl std::fmt::Debug for StackData {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            StackData::Owned(v) => write!(f, "Owned({} values)", v.len()),
            StackData::Mapped { len, .. } => write!(f, "Mapped({len} values)"),
        }
    }
}

impl StackData {
    /// The values.
    pub fn as_slice(&self) -> &[f32] {
        match self {
            StackData::Owned(v) => v,
            // `map_stack` checked that the bytes are 4-byte aligned (the mapping is page-aligned,
            // the offset a multiple of 4) and hold `len` little-endian f32 on a little-endian
            // target, so the cast cannot fail.
            StackData::Mapped { map, offset, len } => bytemuck::cast_slice(&map[*offset..*offset + *len * 4]),
        }
    }
}

/// Maps a `<f4` C-order `.npy` stack read-only, or `None` when it must be read and converted.
fn map_stack(path: &Path) -> Result<Option<(Vec<usize>, StackData)>> {
    if cfg!(target_endian = "big") {
        return Ok(None);
    }
    let file = crate::input::open(path)?;
    let header = npy::read_header(path, &mut std::io::BufReader::new(&file))?;
    if header.dtype != (npy::DType::Float { bytes: 4, little: true }) || header.fortran_order {
        return Ok(None);
    }
    let len = header.len();
    let file_len = file.metadata().map_err(|e| Error::io(path, e))?.len() as usize;
    if file_len < header.data_offset + len * 4 {
        return Err(Error::format(
            path,
            format!(
                "truncated .npy file: shape {:?} needs {} data bytes, the file has {}",
                header.shape,
                len * 4,
                file_len.saturating_sub(header.data_offset)
            ),
        ));
    }
    if len == 0 || header.data_offset % 4 != 0 {
        return Ok(None);
    }
    // SAFETY: the mapping is read-only; like every reader of the file we assume nobody truncates
    // or rewrites it while the evaluation runs (the CLI and `evaluate` hold it for one call).
    let map = unsafe { memmap2::MmapOptions::new().populate().map(&file) }.map_err(|e| Error::io(path, e))?;
    Ok(Some((header.shape, StackData::Mapped { map, offset: header.data_offset, len })))
}

/// Strips a leading singleton channel (`(1, h, w)`) or trailing one (`(h, w, 1)`).
fn map_shape(path: &Path, shape: &[usize]) -> Result<(usize, usize)> {
    match shape {
        [h, w] | [1, h, w] | [h, w, 1] => Ok((*h, *w)),
        _ => {
            Err(Error::format(path, format!("prediction has shape {shape:?}; expected (h, w), (1, h, w) or (h, w, 1)")))
        }
    }
}

/// Parses `000123.npy` / `0000000123.png` into (index, extension).
fn index_of(name: &str) -> Option<(usize, &str)> {
    let (stem, ext) = name.rsplit_once('.')?;
    if !(ext == "npy" || ext == "png")
        || !(stem.len() == 6 || stem.len() == 10)
        || !stem.bytes().all(|b| b.is_ascii_digit())
    {
        return None;
    }
    Some((stem.parse().ok()?, ext))
}

impl Predictions {
    /// Opens a `.npy` stack or a folder of per-frame files.
    pub fn open(path: &Path) -> Result<Predictions> {
        let meta = std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
        if meta.is_dir() {
            let mut files = BTreeMap::new();
            let rd = std::fs::read_dir(path).map_err(|e| Error::io(path, e))?;
            for entry in rd {
                let entry = entry.map_err(|e| Error::io(path, e))?;
                let name = entry.file_name().to_string_lossy().into_owned();
                if let Some((i, _)) = index_of(&name) {
                    if let Some(prev) = files.insert(i, entry.path()) {
                        return Err(Error::Mismatch {
                            what: path.display().to_string(),
                            why: format!(
                                "two prediction files for index {i}: {} and {name}",
                                prev.file_name().unwrap_or_default().to_string_lossy()
                            ),
                        });
                    }
                }
            }
            if files.is_empty() {
                return Err(Error::format(
                    path,
                    "no prediction files: expected one file per split line named by index (000000.npy or 000000.png)",
                ));
            }
            return Ok(Predictions::Folder { dir: path.to_path_buf(), files });
        }
        if path.extension().and_then(|e| e.to_str()) != Some("npy") {
            return Err(Error::format(
                path,
                "predictions must be a .npy stack (N, h, w) or a folder of per-frame files",
            ));
        }
        let (shape, data) = match map_stack(path)? {
            Some(mapped) => mapped,
            None => {
                let arr = npy::read_f32(path)?;
                (arr.shape, StackData::Owned(arr.data))
            }
        };
        let (n, height, width) = match shape.as_slice() {
            [n, h, w] | [n, 1, h, w] | [n, h, w, 1] => (*n, *h, *w),
            s => {
                return Err(Error::format(
                    path,
                    format!("prediction stack has shape {s:?}; expected (N, h, w) or (N, 1, h, w)"),
                ))
            }
        };
        Predictions::stack_from(Some(path.to_path_buf()), n, height, width, data)
    }

    fn stack_from(
        path: Option<PathBuf>,
        n: usize,
        height: usize,
        width: usize,
        data: StackData,
    ) -> Result<Predictions> {
        let name = path.as_ref().map(|p| p.display().to_string()).unwrap_or_else(|| "predictions".into());
        if n == 0 || height < 2 || width < 2 {
            return Err(Error::Mismatch {
                what: name,
                why: format!("prediction stack of shape ({n}, {height}, {width}) is empty or degenerate"),
            });
        }
        if data.as_slice().len() != n * height * width {
            return Err(Error::Mismatch {
                what: name,
                why: format!("{} values for shape ({n}, {height}, {width})", data.as_slice().len()),
            });
        }
        Ok(Predictions::Stack { path, n, height, width, data })
    }

    /// Number of frames (for a folder: the number of indexed files).
    pub fn len(&self) -> usize {
        match self {
            Predictions::Stack { n, .. } => *n,
            Predictions::Frames(v) => v.len(),
            Predictions::Folder { files, .. } => files.len(),
        }
    }

    /// True when there is no frame.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Where the predictions come from, for messages.
    pub(crate) fn describe(&self) -> String {
        match self {
            Predictions::Stack { path: Some(p), .. } => p.display().to_string(),
            Predictions::Stack { path: None, .. } | Predictions::Frames(_) => "predictions".into(),
            Predictions::Folder { dir, .. } => dir.display().to_string(),
        }
    }

    /// Frame `i`; `label` (the split line) is used in messages. The values are checked: NaN, inf
    /// or negative values are errors.
    pub fn frame(&self, i: usize, label: &str) -> Result<(PredRef<'_>, String)> {
        let (frame, source) = match self {
            Predictions::Stack { n, height, width, data, .. } => {
                if i >= *n {
                    return Err(Error::Mismatch {
                        what: self.describe(),
                        why: format!("no prediction {i} for {label}"),
                    });
                }
                let sz = height * width;
                (
                    PredRef {
                        height: *height,
                        width: *width,
                        data: Cow::Borrowed(&data.as_slice()[i * sz..(i + 1) * sz]),
                    },
                    format!("{} [frame {i}]", self.describe()),
                )
            }
            Predictions::Frames(v) => {
                let f = v.get(i).ok_or_else(|| Error::Mismatch {
                    what: self.describe(),
                    why: format!("no prediction {i} for {label}"),
                })?;
                (
                    PredRef { height: f.height, width: f.width, data: Cow::Borrowed(&f.data) },
                    format!("predictions[{i}]"),
                )
            }
            Predictions::Folder { dir, files } => {
                let Some(path) = files.get(&i) else {
                    return Err(Error::NotFound {
                        path: dir.join(format!("{i:06}.npy")),
                        hint: format!(
                            "; missing prediction for split line {label} (expected {i:06}.npy or {i:06}.png)"
                        ),
                    });
                };
                let f = read_frame_file(path)?;
                (PredRef { height: f.height, width: f.width, data: Cow::Owned(f.data) }, path.display().to_string())
            }
        };
        check_values(&frame, &source, label)?;
        Ok((frame, source))
    }
}

/// Reads one per-frame prediction file (`.npy` or 16-bit `.png` = depth·256).
pub fn read_frame_file(path: &Path) -> Result<PredFrame> {
    if path.extension().and_then(|e| e.to_str()) == Some("png") {
        let img = png16::read(path)?;
        let zeros = img.data.iter().filter(|&&v| v == 0).count();
        if zeros > 0 {
            return Err(Error::format(
                path,
                format!("PNG prediction has {zeros} pixels with value 0 (no depth); predictions must be dense"),
            ));
        }
        let data = png16::depth_from_png16(&img);
        return Ok(PredFrame { height: img.height, width: img.width, data });
    }
    let arr = npy::read_f32(path)?;
    let (height, width) = map_shape(path, &arr.shape)?;
    if height < 2 || width < 2 {
        return Err(Error::format(path, format!("prediction of shape {:?} is too small", arr.shape)));
    }
    Ok(PredFrame { height, width, data: arr.data })
}

/// A prediction map borrowed from a loaded stack or read for the call.
#[derive(Debug, Clone, PartialEq)]
pub struct PredRef<'a> {
    /// Height.
    pub height: usize,
    /// Width.
    pub width: usize,
    /// Values.
    pub data: Cow<'a, [f32]>,
}

fn check_values(frame: &PredRef<'_>, source: &str, label: &str) -> Result<()> {
    // Branch-free integer scan (vectorises): a finite non-negative f32 has bits below those of
    // +inf; −0.0 (sign bit only) counts as 0; NaN, inf and negatives are all above.
    let max_bits = frame.data.iter().fold(0u32, |m, &v| {
        let b = v.to_bits();
        m.max(if b == 0x8000_0000 { 0 } else { b })
    });
    let all_ok = max_bits < 0x7f80_0000;
    if all_ok {
        return Ok(());
    }
    if let Some(pos) = frame.data.iter().position(|v| !v.is_finite() || *v < 0.0) {
        let v = frame.data[pos];
        let what = if v.is_nan() {
            "NaN"
        } else if v.is_infinite() {
            "an infinite value"
        } else {
            "a negative value"
        };
        let count = frame.data.iter().filter(|v| !v.is_finite() || **v < 0.0).count();
        return Err(Error::Invalid {
            what: source.to_string(),
            why: format!(
                "prediction for {label} contains {what} at pixel (row {}, col {}) ({count} bad values in all)",
                pos / frame.width,
                pos % frame.width
            ),
        });
    }
    Ok(())
}
