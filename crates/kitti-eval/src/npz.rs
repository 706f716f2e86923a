//! monodepth2's `gt_depths.npz` (`docs/design.md` "File formats"; spec §4.3),
//! read without Python and without executing anything.
//!
//! `np.savez_compressed(path, data=np.array(gt_depths))` writes a zip (deflate) whose one member
//! `data.npy` is either
//!
//! * an object array `|O` of shape `(N,)` when the maps differ in size (KITTI frames are
//!   1242×375, 1241×376, 1224×370, …): its data is a Python pickle, read here by the restricted
//!   interpreter of `crate::pickle`, which accepts only numpy arrays and dtypes; or
//! * a plain float array `(N, H, W)` when every map has the same size (no pickle), read with
//!   [`crate::npy`].
//!
//! Each map must be 2-D little-endian float (`<f4`, or `<f8` / `<f2`, converted to f32), metres,
//! 0 = no depth; anything else is a named error.

use std::io::{BufReader, Read};
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};
use crate::gt::frame::GtFrame;
use crate::npy::{self, AnyHeader, DType};
use crate::pickle::{self, RawArray};

/// The one member of monodepth2's `gt_depths.npz` (`np.savez_compressed(path, data=...)`).
pub(crate) const NPZ_MEMBER: &str = "data.npy";
/// Largest image side of a map (as for the other ground-truth readers).
const MAX_SIDE: usize = 100_000;
/// Largest map, pixels: 2^24 (4096 x 4096), 36 times a KITTI frame (1242 x 375). With it the
/// header's shape bounds what the member may inflate to before any of it is inflated.
pub const MAX_MAP_PIXELS: usize = 1 << 24;
/// Largest element of a map, bytes (`<f8`).
const MAX_ITEM_BYTES: u64 = 8;
/// Pickle bytes besides the maps' data, per map (dtype codes, `b'b'` of `_reconstruct`) and in all.
const PICKLE_OVERHEAD_PER_MAP: u64 = 256;
const PICKLE_OVERHEAD: u64 = 1 << 16;

fn describe_descr(descr: &str) -> &'static str {
    match (descr.as_bytes().first(), descr.as_bytes().get(1)) {
        (_, Some(b'i')) => "signed integers",
        (_, Some(b'u')) => "unsigned integers",
        (_, Some(b'b')) => "booleans",
        (_, Some(b'c')) => "complex numbers",
        (Some(b'>'), Some(b'f')) => "big-endian floats",
        _ => "not a float type",
    }
}

/// The frame of map `i` (`h`×`w`, C order), refusing infinite depths as the dense readers do.
fn frame_from_dense(member: &Path, i: usize, h: usize, w: usize, data: &[f32]) -> Result<GtFrame> {
    if let Some(pos) = data.iter().position(|v| v.is_infinite()) {
        return Err(Error::format(
            member,
            format!("map {i} has an infinite depth at pixel (row {}, col {})", pos / w, pos % w),
        ));
    }
    Ok(GtFrame::from_dense(h, w, data))
}

fn check_side(member: &Path, i: usize, shape: &[usize]) -> Result<(usize, usize)> {
    match shape {
        [h, w] if (1..=MAX_SIDE).contains(h) && (1..=MAX_SIDE).contains(w) && h * w > MAX_MAP_PIXELS => {
            Err(Error::format(
                member,
                format!("map {i} has shape ({h}, {w}): beyond the largest depth map read ({MAX_MAP_PIXELS} pixels)"),
            ))
        }
        [h, w] if (1..=MAX_SIDE).contains(h) && (1..=MAX_SIDE).contains(w) => Ok((*h, *w)),
        [h, w] => Err(Error::format(member, format!("map {i} has shape ({h}, {w}), not an image size"))),
        s => Err(Error::format(
            member,
            format!("map {i} has shape {s:?} ({} dimensions); expected a 2-D depth map (H, W)", s.len()),
        )),
    }
}

/// One element of the object array as a ground-truth frame.
fn frame_from_raw(member: &Path, i: usize, a: RawArray) -> Result<GtFrame> {
    let size = match a.descr.as_str() {
        "<f2" => 2,
        "<f4" => 4,
        "<f8" => 8,
        d => {
            return Err(Error::format(
                member,
                format!(
                "map {i} has dtype '{d}' ({}); expected float32 depth in metres ('<f4'; '<f8' and '<f2' are converted)",
                describe_descr(d)
            ),
            ))
        }
    };
    let (h, w) = check_side(member, i, &a.shape)?;
    let data = npy::f32_from_le_floats(size, &a.data, &a.shape, a.fortran_order);
    frame_from_dense(member, i, h, w, &data)
}

fn zip_error(path: &Path, e: impl std::fmt::Display) -> Error {
    Error::format(path, format!("not a valid .npz file (np.savez_compressed writes a zip archive): {e}"))
}

/// Reads the member's remaining bytes; a read error (a bad deflate stream, a wrong CRC-32) names
/// the file as corrupt.
fn read_rest(path: &Path, r: &mut impl Read, out: &mut Vec<u8>) -> Result<()> {
    r.read_to_end(out).map(|_| ()).map_err(|e| Error::format(path, format!("corrupt .npz member {NPZ_MEMBER}: {e}")))
}

/// Reads monodepth2's `gt_depths.npz` as ground-truth frames, in file order (module docs).
pub fn read_gt_npz(path: &Path) -> Result<Vec<GtFrame>> {
    let file = crate::input::open(path)?;
    let mut archive = zip::ZipArchive::new(BufReader::new(file)).map_err(|e| zip_error(path, e))?;
    let names: Vec<String> = archive.file_names().map(str::to_string).collect();
    if names != [NPZ_MEMBER] {
        let list = names.iter().map(|n| format!("'{n}'")).collect::<Vec<_>>().join(", ");
        return Err(Error::format(
            path,
            format!(
                "expected exactly one array, '{NPZ_MEMBER}' (np.savez_compressed(path, data=gt_depths)); the archive holds [{list}]"
            ),
        ));
    }
    let member: PathBuf = path.join(NPZ_MEMBER);
    let entry = archive.by_name(NPZ_MEMBER).map_err(|e| zip_error(path, e))?;
    let mut r = BufReader::with_capacity(1 << 16, entry);
    let header = npy::read_any_header(&member, &mut r).map_err(|e| match e {
        // A read error inside the member is a bad deflate stream or CRC-32.
        Error::Io { source, .. } => Error::format(path, format!("corrupt .npz member {NPZ_MEMBER}: {source}")),
        e => e,
    })?;
    let frames = match header {
        AnyHeader::Object { shape, .. } => {
            // What N maps can hold at most: a larger string in the pickle is refused before it is
            // inflated, and a map beyond the header's count as soon as it is built.
            let n = shape[0] as u64;
            let bound = n
                .saturating_mul(MAX_MAP_PIXELS as u64 * MAX_ITEM_BYTES + PICKLE_OVERHEAD_PER_MAP)
                .saturating_add(PICKLE_OVERHEAD);
            let convert = |i: usize, a: RawArray| {
                if i >= shape[0] {
                    return Err(Error::format(
                        &member,
                        format!("the header says {} maps, the pickle holds more", shape[0]),
                    ));
                }
                frame_from_raw(&member, i, a)
            };
            let frames = match pickle::read_object_array(&member, &mut r, bound, convert) {
                Ok(f) => f,
                Err(e) => {
                    // Damaged compressed data can decode to nonsense before the CRC-32 at the end
                    // says so: report the corruption rather than the nonsense.
                    std::io::copy(&mut r, &mut std::io::sink())
                        .map_err(|c| Error::format(path, format!("corrupt .npz member {NPZ_MEMBER}: {c}")))?;
                    return Err(e);
                }
            };
            if frames.len() != shape[0] {
                return Err(Error::format(
                    &member,
                    format!("the header says {} maps, the pickle holds {}", shape[0], frames.len()),
                ));
            }
            // Reading to the end also checks the member's CRC-32; numpy writes nothing after STOP.
            let mut rest = Vec::new();
            read_rest(path, &mut (&mut r).take(1), &mut rest)?;
            if !rest.is_empty() {
                return Err(Error::format(&member, "data after the pickle's STOP opcode"));
            }
            frames
        }
        AnyHeader::Numeric(h) => {
            let DType::Float { bytes: size, little: true } = h.dtype else {
                return Err(Error::format(
                    &member,
                    format!(
                        "dtype of {}: expected a float32 depth stack (N, H, W) in metres ('<f4'; '<f8' and '<f2' are converted)",
                        match h.dtype {
                            DType::Int { .. } => "signed integers",
                            DType::UInt { .. } => "unsigned integers",
                            DType::Bool => "booleans",
                            DType::Float { .. } => "big-endian floats",
                        }
                    ),
                ));
            };
            let [n, rows, cols] = h.shape[..] else {
                return Err(Error::format(
                    &member,
                    format!("shape {:?}; expected (N, H, W) maps (or an object array of 2-D maps)", h.shape),
                ));
            };
            check_side(&member, 0, &[rows, cols])?;
            // The data is read as it arrives: a header claiming an absurd shape allocates nothing
            // beyond the bytes actually present.
            let need = h.len() * size;
            let mut data = Vec::new();
            read_rest(path, &mut (&mut r).take(need as u64 + 1), &mut data)?;
            if data.len() != need {
                return Err(Error::format(
                    &member,
                    format!(
                        "shape {:?} needs {need} data bytes, the member holds {}{}",
                        h.shape,
                        data.len(),
                        if data.len() < need { " (truncated)" } else { " or more" }
                    ),
                ));
            }
            read_rest(path, &mut r, &mut Vec::new())?;
            let dense = npy::f32_from_le_floats(size, &data, &h.shape, h.fortran_order);
            drop(data);
            let plane = rows * cols;
            (0..n)
                .map(|i| frame_from_dense(&member, i, rows, cols, &dense[i * plane..(i + 1) * plane]))
                .collect::<Result<_>>()?
        }
    };
    if frames.is_empty() {
        return Err(Error::format(&member, "holds no depth maps"));
    }
    Ok(frames)
}
