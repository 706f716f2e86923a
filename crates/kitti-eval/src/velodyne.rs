//! Ground truth from velodyne scans (`docs/design.md` "Evaluation"; spec §4.1): projection,
//! the one-pixel shift, duplicates.
//!
//! The projection is exactly spec §4.1 in f64. For speed (`export-gt` on 697 scans of ~120k
//! points), a scan is streamed from its file in 64 KiB chunks read straight into point buffers; a
//! vectorised division-free test (AVX2 when the CPU has it) first rules out the points that
//! cannot land in the image, only the rest are projected exactly (bit-identical results); and
//! the duplicate rule ("last write, then the group minimum at the first point's pixel") is applied
//! to the kept points (about a sixth of a scan) with stable radix sorts, so the cost does not
//! depend on the image size and nothing per pixel is touched. The buffers live in a
//! [`GtScratch`] that a worker thread reuses from frame to frame.

use std::io::Read;
use std::path::Path;

use crate::calib::CameraCalib;
use crate::error::{Error, Result};
use crate::gt::frame::GtFrame;

crate::choice::choice_enum! {
    /// Which depth a LiDAR ground-truth pixel stores.
    #[derive(Debug, Clone, Copy, PartialEq, Eq)]
    pub enum GtDepth {
        /// The raw LiDAR forward coordinate `x_velo` (the legacy `vel_depth=True` of every
        /// reference evaluator; about 0.27 m too deep).
        Lidar = "lidar",
        /// The camera depth `w = z_rect + P[2,3]` (corrected).
        Camera = "camera",
    }
}

/// Reads a velodyne `.bin` scan: little-endian f32 rows (x, y, z, reflectance).
pub fn read_scan(path: &Path) -> Result<Vec<[f32; 4]>> {
    let bytes = crate::input::read(path)?;
    scan_from_bytes(path, &bytes)
}

fn check_scan_len(path: &Path, n_bytes: usize) -> Result<()> {
    if n_bytes % 16 != 0 {
        return Err(Error::format(
            path,
            format!(
                "truncated or corrupt velodyne scan: {n_bytes} bytes is not a multiple of 16 (4 float32 per point)"
            ),
        ));
    }
    Ok(())
}

#[inline(always)]
fn point_from_le(c: &[u8]) -> [f32; 4] {
    let f = |i: usize| f32::from_le_bytes([c[i], c[i + 1], c[i + 2], c[i + 3]]);
    [f(0), f(4), f(8), f(12)]
}

/// Parses the bytes of a velodyne scan; `path` only names the file in errors.
pub fn scan_from_bytes(path: &Path, bytes: &[u8]) -> Result<Vec<[f32; 4]>> {
    check_scan_len(path, bytes.len())?;
    Ok(bytes.chunks_exact(16).map(point_from_le).collect())
}

/// Projects velodyne points into a dense depth map `(H, W)` row-major, exactly as spec §4.1
/// (see `gt_frame_from_scan`; 0 where no point lands).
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
/// (absent). Allocates its buffers; [`GtScratch::gt_frame_from_points`] reuses them.
pub(crate) fn gt_frame_from_scan(
    points: &[[f32; 4]],
    calib: &CameraCalib,
    gt_depth: GtDepth,
    legacy_sub2ind: bool,
) -> GtFrame {
    GtScratch::default().gt_frame_from_points(points, calib, gt_depth, legacy_sub2ind)
}

/// `x.round_ties_even()` without a libm call (the x86-64 baseline has no `roundsd`, and `rint`
/// was 8 % of `export-gt`). For |x| < 2⁵², `|x| + 2⁵²` lies where f64 spacing is 1, so the
/// IEEE addition itself rounds half to even (2⁵² is even), and subtracting 2⁵² is exact; larger
/// values are already integers; NaN and ±inf pass through; the sign restores −0.
#[inline(always)]
fn round_ties_even(x: f64) -> f64 {
    const TWO_52: f64 = 4_503_599_627_370_496.0;
    let a = x.abs();
    if a < TWO_52 {
        ((a + TWO_52) - TWO_52).copysign(x)
    } else {
        x
    }
}

/// The bytes of a point buffer, for reading a file straight into it.
fn as_bytes_mut(points: &mut [[f32; 4]]) -> &mut [u8] {
    bytemuck::cast_slice_mut(points)
}

/// Bytes read at a time by [`GtScratch::read_gt_frame`] (4096 points).
const READ_CHUNK: usize = 1 << 16;

/// Points per word of candidate bits.
const BLOCK: usize = 64;

/// Spec §4.1 steps 3–4 for one point: `(x, a, b, c) = (x_velo, M·(x, y, z, 1))` in f64,
/// `M = P_rect · R_rect · Tv`. The one formula of both passes below (so both see the same bits).
#[inline(always)]
fn image_coords(p: [f32; 4], m: &[f64; 12]) -> (f64, f64, f64, f64) {
    let (x, y, z) = (p[0] as f64, p[1] as f64, p[2] as f64);
    let a = m[0] * x + m[1] * y + m[2] * z + m[3];
    let b = m[4] * x + m[5] * y + m[6] * z + m[7];
    let c = m[8] * x + m[9] * y + m[10] * z + m[11];
    (x, a, b, c)
}

/// Below this `|c|`, [`may_land`] does not judge (a scaled `c` could lose bits to underflow).
const TINY_C: f64 = 1e-300;

/// A division-free superset of "pixel `round(a / c) − 1` lies in `[0, n)`": that needs
/// `a / c ∈ [0.5, n + 0.5]`, and this accepts `a / c ∈ [0.25, n + 0.75]` up to rounding.
/// Conservative: with `c` normal, `0.25·c` is exact and `(n + 0.75)·c` is off by one rounding, far
/// inside the 0.25 margins (n < 2²³), so no point the exact test keeps is refused; NaN is refused
/// here and there.
#[inline(always)]
fn may_land(a: f64, c: f64, n: f64) -> bool {
    let (lo, hi) = (0.25 * c, (n + 0.75) * c);
    ((c > 0.0) & (a >= lo) & (a <= hi)) | ((c < 0.0) & (a >= hi) & (a <= lo)) | (c.abs() < TINY_C)
}

/// Bit `i % 64` of `bits[i / 64]` set for every point `i` that may land in the image (`x ≥ 0`
/// and [`may_land`] for both coordinates): arithmetic and comparisons only, no division and no
/// data-dependent branch, so it vectorises. On x86-64 a second copy is compiled with AVX2 and
/// used when the CPU has it (the bits are the same: plain IEEE operations, no FMA contraction).
/// One call covers a whole chunk (a call per 64 points cost a third of the pass).
fn candidates(points: &[[f32; 4]], m: &[f64; 12], wf: f64, hf: f64, bits: &mut Vec<u64>) {
    #[inline(always)]
    fn block(pts: &[[f32; 4]; BLOCK], m: &[f64; 12], wf: f64, hf: f64) -> u64 {
        // A real scan is recorded ring by ring as the LiDAR turns, so about half of its blocks lie
        // wholly behind it (x < 0; NaN counts as behind): one cheap pass over x skips them.
        if !pts.iter().fold(false, |any, p| any | (p[0] >= 0.0)) {
            return 0;
        }
        let mut may = [false; BLOCK];
        for (flag, &p) in may.iter_mut().zip(pts) {
            let (x, a, b, c) = image_coords(p, m);
            *flag = (x >= 0.0) & may_land(a, c, wf) & may_land(b, c, hf);
        }
        let mut word = 0u64;
        for (i, &f) in may.iter().enumerate() {
            word |= (f as u64) << i;
        }
        word
    }
    #[inline(always)]
    fn body(points: &[[f32; 4]], m: &[f64; 12], wf: f64, hf: f64, bits: &mut Vec<u64>) {
        bits.clear();
        let blocks = points.chunks_exact(BLOCK);
        let rest = blocks.remainder();
        for b in blocks {
            bits.push(block(b.try_into().expect("exact chunks"), m, wf, hf));
        }
        if !rest.is_empty() {
            // The last partial block, padded with points behind the LiDAR (never candidates).
            let mut tail = [[-1f32, 0.0, 0.0, 0.0]; BLOCK];
            tail[..rest.len()].copy_from_slice(rest);
            bits.push(block(&tail, m, wf, hf));
        }
    }
    #[cfg(target_arch = "x86_64")]
    {
        #[target_feature(enable = "avx2")]
        unsafe fn avx2(points: &[[f32; 4]], m: &[f64; 12], wf: f64, hf: f64, bits: &mut Vec<u64>) {
            body(points, m, wf, hf, bits)
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the running CPU supports AVX2 (checked just above).
            return unsafe { avx2(points, m, wf, hf, bits) };
        }
    }
    body(points, m, wf, hf, bits)
}

/// Calls `f(pixel, legacy key + 1, depth)` for every point that lands in the image, in file order
/// (spec §4.1 steps 5–8). `pixel = row·W + col`; the key is `row·(W−1) + col` (the reference's
/// sub2ind plus one, so that pixel (0, 0) fits an unsigned integer).
///
/// A chunk of points at a time, [`candidates`] rules out without dividing the points that cannot
/// land (behind the LiDAR, outside the field of view: most of a 360° scan); only the rest get the
/// exact projection (two divisions, round-half-even, the keep tests), visited by their set bits
/// in file order.
#[inline(always)]
fn for_each_kept(points: &[[f32; 4]], calib: &CameraCalib, gt_depth: GtDepth, mut f: impl FnMut(usize, usize, f64)) {
    let (w, h) = (calib.width, calib.height);
    let (wf, hf) = (w as f64, h as f64);
    let m = &calib.velo_to_image;
    let camera = gt_depth == GtDepth::Camera;
    let mut bits = Vec::with_capacity(READ_CHUNK / 16 / BLOCK);
    // A chunk at a time, so the points are still in cache for the exact pass.
    for chunk in points.chunks(READ_CHUNK / 16) {
        candidates(chunk, m, wf, hf, &mut bits);
        for (wi, &word) in bits.iter().enumerate() {
            let mut word = word;
            while word != 0 {
                let i = wi * BLOCK + word.trailing_zeros() as usize;
                word &= word - 1;
                let (x, a, b, c) = image_coords(chunk[i], m);
                let (col, row) = (round_ties_even(a / c) - 1.0, round_ties_even(b / c) - 1.0);
                if (x >= 0.0) & (col >= 0.0) & (row >= 0.0) & (col < wf) & (row < hf) {
                    let (col, row) = (col as usize, row as usize);
                    f(row * w + col, row * (w - 1) + col, if camera { c } else { x });
                }
            }
        }
    }
}

/// Reusable buffers of the velodyne projection (one per worker thread; see the module docs).
#[derive(Debug, Default)]
pub struct GtScratch {
    /// The points of the chunk of the scan being read.
    chunk: Vec<[f32; 4]>,
    /// The kept points in file order: (key, pixel, depth as f32). f32 is exact for the rule: the
    /// f64 → f32 cast is monotone, so the minimum of the cast depths is the cast of the minimum,
    /// and the map is stored as f32 (spec §4.1 step 10). Without the legacy key, key = pixel.
    kept: Vec<Kept>,
    /// Sorting buffer.
    tmp: Vec<Kept>,
    /// Legacy key: (pixel of the group's first point, group minimum), one per key.
    firsts: Vec<Kept>,
}

/// A kept point: (key, pixel, depth).
type Kept = (u32, u32, f32);

impl GtScratch {
    /// Empty buffers (they grow to the first scan's needs).
    pub fn new() -> GtScratch {
        GtScratch::default()
    }

    /// Reads the scan at `path` and projects it (`gt_frame_from_scan`), reusing the buffers.
    /// The file is streamed in chunks of `READ_CHUNK` bytes (they stay in L2 between the
    /// kernel's copy and the projection), read straight into the scratch points (no parsing
    /// copy) and put in host byte order in place.
    pub fn read_gt_frame(
        &mut self,
        path: &Path,
        calib: &CameraCalib,
        gt_depth: GtDepth,
        legacy_sub2ind: bool,
    ) -> Result<GtFrame> {
        let mut file = crate::input::open(path)?;
        self.kept.clear();
        let mut buf = std::mem::take(&mut self.chunk);
        buf.resize(READ_CHUNK / 16, [0.0; 4]);
        let (mut filled, mut total) = (0usize, 0usize);
        let res = loop {
            match file.read(&mut as_bytes_mut(&mut buf)[filled..]) {
                Ok(0) => break Ok(()),
                Ok(k) => {
                    filled += k;
                    total += k;
                    let whole = filled / 16;
                    for p in &mut buf[..whole] {
                        *p = p.map(|v| f32::from_bits(u32::from_le(v.to_bits())));
                    }
                    self.feed(&buf[..whole], calib, gt_depth, legacy_sub2ind);
                    // A partial point (after a short read) moves to the front.
                    as_bytes_mut(&mut buf).copy_within(whole * 16..filled, 0);
                    filled -= whole * 16;
                }
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                Err(e) => break Err(e),
            }
        };
        self.chunk = buf;
        res.map_err(|e| Error::io(path, e))?;
        check_scan_len(path, total)?;
        Ok(self.finish(calib, legacy_sub2ind))
    }

    /// Projects a scan given as its file bytes (little-endian f32 rows x, y, z, reflectance);
    /// `path` only names the file in errors. Parsed a chunk at a time into the scratch points.
    pub fn gt_frame_from_bytes(
        &mut self,
        path: &Path,
        bytes: &[u8],
        calib: &CameraCalib,
        gt_depth: GtDepth,
        legacy_sub2ind: bool,
    ) -> Result<GtFrame> {
        check_scan_len(path, bytes.len())?;
        self.kept.clear();
        let mut chunk = std::mem::take(&mut self.chunk);
        for part in bytes.chunks(READ_CHUNK) {
            chunk.clear();
            chunk.extend(part.chunks_exact(16).map(point_from_le));
            self.feed(&chunk, calib, gt_depth, legacy_sub2ind);
        }
        self.chunk = chunk;
        Ok(self.finish(calib, legacy_sub2ind))
    }

    /// Projects parsed points ([`gt_frame_from_scan`]), reusing the buffers.
    pub(crate) fn gt_frame_from_points(
        &mut self,
        points: &[[f32; 4]],
        calib: &CameraCalib,
        gt_depth: GtDepth,
        legacy_sub2ind: bool,
    ) -> GtFrame {
        self.kept.clear();
        self.feed(points, calib, gt_depth, legacy_sub2ind);
        self.finish(calib, legacy_sub2ind)
    }

    /// Appends the points that land, in file order.
    fn feed(&mut self, points: &[[f32; 4]], calib: &CameraCalib, gt_depth: GtDepth, legacy: bool) {
        // `calib::image_size` refuses larger images; a hand-made `CameraCalib` must too.
        assert!(
            calib.width * calib.height <= u32::MAX as usize,
            "an image of {}×{} pixels cannot be indexed with u32",
            calib.width,
            calib.height
        );
        let kept = &mut self.kept;
        for_each_kept(points, calib, gt_depth, |pix, key, d| {
            // Pixel and key indices are < W·H ≤ u32::MAX (asserted above).
            kept.push((if legacy { key } else { pix } as u32, pix as u32, d as f32));
        });
    }

    /// Spec §4.1 step 9 on the kept points: every pixel takes its last write, then every key
    /// group its minimum at the pixel of its first point in file order (without the legacy key,
    /// key = pixel: each pixel its minimum). Stable radix sorts keep file order within equal
    /// keys, so "first" and "last" survive the sorting. Pixels come out ascending.
    fn finish(&mut self, calib: &CameraCalib, legacy: bool) -> GtFrame {
        let bits = usize::BITS - (calib.width * calib.height).leading_zeros();
        let GtScratch { kept, tmp, firsts, .. } = self;
        let mut frame = GtFrame { height: calib.height, width: calib.width, pixels: Vec::new(), depth: Vec::new() };
        radix_sort_by(kept, tmp, bits, |k| k.0);
        if !legacy {
            frame.pixels.reserve(kept.len());
            frame.depth.reserve(kept.len());
            for group in kept.chunk_by(|a, b| a.0 == b.0) {
                push_positive(&mut frame, group[0].1, group_min(group));
            }
            return frame;
        }
        // (first pixel, group minimum) per key; distinct keys have distinct pixels (the key is a
        // function of the pixel), so sorting these by pixel leaves no ties.
        firsts.clear();
        firsts.extend(kept.chunk_by(|a, b| a.0 == b.0).map(|g| (g[0].1, 0, group_min(g))));
        radix_sort_by(firsts, tmp, bits, |f| f.0);
        radix_sort_by(kept, tmp, bits, |k| k.1);
        let mut firsts = firsts.iter().peekable();
        for same_pixel in kept.chunk_by(|a, b| a.1 == b.1) {
            let pix = same_pixel[0].1;
            let last = same_pixel[same_pixel.len() - 1].2;
            let d = firsts.next_if(|f| f.0 == pix).map_or(last, |f| f.2);
            push_positive(&mut frame, pix, d);
        }
        frame
    }
}

/// The smallest depth of a group (`<` keeps the first of equal values; NaN never reaches here).
fn group_min(group: &[Kept]) -> f32 {
    group.iter().map(|k| k.2).fold(f32::INFINITY, |m, d| if d < m { d } else { m })
}

/// Spec §4.1 step 10: negative depths become 0 (absent), so only positive ones are stored.
fn push_positive(frame: &mut GtFrame, pix: u32, d: f32) {
    if d > 0.0 {
        frame.pixels.push(pix);
        frame.depth.push(d);
    }
}

/// Stable LSD radix sort of `items` by `key` (values below 2^`bits`), 11 bits a pass, with `tmp`
/// as the second buffer: linear in the number of items (a frame keeps ~20k points).
fn radix_sort_by<T: Copy>(items: &mut Vec<T>, tmp: &mut Vec<T>, bits: u32, key: impl Fn(&T) -> u32) {
    const RADIX: u32 = 11;
    let mut shift = 0;
    while shift < bits {
        let digit = |t: &T| ((key(t) >> shift) & ((1 << RADIX) - 1)) as usize;
        let mut start = [0usize; 1 << RADIX];
        for t in items.iter() {
            start[digit(t)] += 1;
        }
        let mut sum = 0;
        for s in start.iter_mut() {
            (*s, sum) = (sum, sum + *s);
        }
        tmp.clear();
        tmp.extend_from_slice(items); // any values: every slot is overwritten below
        for t in items.iter() {
            let d = digit(t);
            tmp[start[d]] = *t;
            start[d] += 1;
        }
        std::mem::swap(items, tmp);
        shift += RADIX;
    }
}

#[cfg(test)]
mod tests {
    use std::collections::HashMap;

    use proptest::prelude::*;

    use super::*;

    /// Spec §4.1 written out literally, as monodepth2's `generate_depth_map` does it: a dense f64
    /// map, fancy assignment in file order, then for every duplicated key the group minimum at the
    /// first point's pixel, then negatives to 0, cast to f32. Independent of the buffers above
    /// (it uses `f64::round_ties_even` and a hash map of groups).
    fn reference(points: &[[f32; 4]], calib: &CameraCalib, gt_depth: GtDepth, legacy: bool) -> Vec<f32> {
        let (w, h) = (calib.width, calib.height);
        let m = &calib.velo_to_image;
        let mut kept = Vec::new(); // (row, col, depth)
        for p in points.iter().filter(|p| p[0] >= 0.0) {
            let (x, y, z) = (p[0] as f64, p[1] as f64, p[2] as f64);
            let a = m[0] * x + m[1] * y + m[2] * z + m[3];
            let b = m[4] * x + m[5] * y + m[6] * z + m[7];
            let c = m[8] * x + m[9] * y + m[10] * z + m[11];
            let col = (a / c).round_ties_even() - 1.0;
            let row = (b / c).round_ties_even() - 1.0;
            if col >= 0.0 && row >= 0.0 && col < w as f64 && row < h as f64 {
                kept.push((row as i64, col as i64, if gt_depth == GtDepth::Lidar { x } else { c }));
            }
        }
        let mut depth = vec![0f64; w * h];
        for &(r, c, d) in &kept {
            depth[r as usize * w + c as usize] = d;
        }
        let mut groups: HashMap<i64, Vec<usize>> = HashMap::new();
        for (i, &(r, c, _)) in kept.iter().enumerate() {
            let key = if legacy { r * (w as i64 - 1) + c - 1 } else { r * w as i64 + c };
            groups.entry(key).or_default().push(i);
        }
        for members in groups.values().filter(|g| g.len() > 1) {
            let (r0, c0, _) = kept[members[0]];
            depth[r0 as usize * w + c0 as usize] = members.iter().map(|&i| kept[i].2).fold(f64::INFINITY, f64::min);
        }
        depth.iter().map(|&d| if d < 0.0 { 0.0 } else { d as f32 }).collect()
    }

    /// A small image with the identity-like projection of spec §12.4 B (u = −y/x, v = −z/x), so
    /// that generated points land on chosen pixels, duplicates and legacy collisions included.
    fn calib(w: usize, h: usize, p23: f64) -> CameraCalib {
        CameraCalib {
            velo_to_image: [0.0, -1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0, 0.0, p23],
            width: w,
            height: h,
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(300))]

        /// The scratch pass (from points and from file bytes) and the literal reference agree
        /// exactly, for both keys and both depths, on scans dense in duplicates: points on few
        /// pixels (columns 0 and W−1 often, where the legacy key collides), negative x and depth,
        /// NaN, off-image. Widths up to 2100 make the pixel indices need two radix passes.
        #[test]
        fn scratch_pass_matches_the_literal_spec(
            w in prop_oneof![1usize..9, 2040usize..2100], h in 1usize..6, p23 in prop_oneof![Just(0.0), -3.0f64..3.0],
            raw in proptest::collection::vec((-2.0f32..30.0, 0usize..12, 0usize..8, -0.6f32..0.6, 0u8..20), 0..60),
        ) {
            let c = calib(w, h, p23);
            let points: Vec<[f32; 4]> = raw.iter().map(|&(x, col, row, jitter, kind)| {
                // Pixel (row, col) ← u = col + 1 (+ jitter), v = row + 1, at depth x (so y = −u·x).
                let col = match kind { 0..=4 => 0, 5..=9 => w - 1, _ => col } as f32;
                let (u, v) = (col + 1.0 + jitter, row as f32 + 1.0);
                match kind {
                    19 => [f32::NAN, 0.0, 0.0, 0.0],
                    18 => [x, f32::NAN, -v * x, 0.0],
                    _ => [x, -u * x, -v * x, 0.0],
                }
            }).collect();
            for gt_depth in [GtDepth::Lidar, GtDepth::Camera] {
                for legacy in [false, true] {
                    let expected = reference(&points, &c, gt_depth, legacy);
                    let mut scratch = GtScratch::new();
                    // Twice with the same scratch: the buffers must come back clean.
                    for _ in 0..2 {
                        let got = scratch.gt_frame_from_points(&points, &c, gt_depth, legacy).to_dense();
                        prop_assert_eq!(&got, &expected, "buffered, {:?} legacy {}", gt_depth, legacy);
                    }
                    let bytes: Vec<u8> = points.iter().flatten().flat_map(|v| v.to_le_bytes()).collect();
                    let from_bytes = scratch.gt_frame_from_bytes(Path::new("scan.bin"), &bytes, &c, gt_depth, legacy).unwrap().to_dense();
                    prop_assert_eq!(&from_bytes, &expected, "from bytes, {:?} legacy {}", gt_depth, legacy);
                }
            }
        }

        /// The division-free pre-test never refuses a coordinate that the exact test keeps: `c`
        /// of either sign over the whole range (denormal to 1e300), `a/c` at and around the
        /// boundaries 0.5 and n + 0.5 (where round-half-even decides) and anywhere in between.
        #[test]
        fn may_land_is_a_superset_of_the_exact_test(
            n in prop_oneof![Just(1usize), 1usize..5000, Just(1242)],
            c_mag in prop_oneof![Just(5e-324f64), 1e-310f64..1e-290, 1e-3f64..1e3, 1e290f64..1e300],
            c_neg: bool,
            q_kind in 0u8..5, q_frac in 0.0f64..1.0, ulps in -4i64..5,
        ) {
            let c = if c_neg { -c_mag } else { c_mag };
            let nf = n as f64;
            let q = match q_kind { 0 => 0.5, 1 => nf + 0.5, 2 => 0.25 + q_frac * (nf + 0.5), 3 => q_frac, _ => nf + q_frac };
            let q = f64::from_bits((q.to_bits() as i64 + ulps) as u64);
            let a = q * c;
            let col = round_ties_even(a / c) - 1.0;
            if col >= 0.0 && col < nf {
                prop_assert!(may_land(a, c, nf), "refused a = {a:e}, c = {c:e}, a/c = {}, n = {n}", a / c);
            }
        }

        /// The addition trick equals `f64::round_ties_even` (ties, near-integers, huge, tiny values).
        #[test]
        fn round_ties_even_matches_std(i in -5000i64..5000, frac in prop_oneof![Just(0.5), Just(0.0), Just(0.49999999999999994), 0.0f64..1.0], scale in prop_oneof![Just(1.0), Just(1e-300), Just(1e15), Just(1e300)]) {
            let x = (i as f64 + frac) * scale;
            prop_assert_eq!(round_ties_even(x).to_bits(), x.round_ties_even().to_bits(), "x = {}", x);
        }
    }

    #[test]
    fn round_ties_even_special_values() {
        // IEEE: ties go to the even neighbour; ±0, ±inf pass; NaN stays NaN; 2^52 ± 0.5 region.
        for x in [
            0.5,
            1.5,
            2.5,
            -0.5,
            -1.5,
            -2.5,
            0.0,
            -0.0,
            -0.3,
            4503599627370495.5,
            4503599627370496.0,
            9007199254740993.0,
            f64::MAX,
            f64::MIN_POSITIVE,
            f64::INFINITY,
            f64::NEG_INFINITY,
        ] {
            assert_eq!(round_ties_even(x).to_bits(), x.round_ties_even().to_bits(), "x = {x}");
        }
        assert!(round_ties_even(f64::NAN).is_nan());
    }

    #[test]
    fn streamed_file_reads_match_the_reference_and_survive_a_truncated_file() {
        // 10 000 points (> 4096 per read chunk) on a 40 × 20 image, many duplicates; the streamed
        // read must equal the literal spec on the same points, a truncated file must fail naming
        // the file, and the scratch must be clean afterwards (same result again).
        let c = calib(40, 20, 0.5);
        let points: Vec<[f32; 4]> = (0..10_000u32)
            .map(|i| {
                let x = 1.0 + (i * 7919 % 997) as f32 / 50.0 - 2.0; // some x < 0
                let (u, v) = ((i * 31 % 43) as f32 + 0.7, (i * 17 % 23) as f32 + 0.2);
                [x, -u * x, -v * x, 0.0]
            })
            .collect();
        let dir = tempfile::tempdir().unwrap();
        let good = dir.path().join("good.bin");
        let bytes: Vec<u8> = points.iter().flatten().flat_map(|v| v.to_le_bytes()).collect();
        std::fs::write(&good, &bytes).unwrap();
        let bad = dir.path().join("bad.bin");
        std::fs::write(&bad, &bytes[..bytes.len() - 5]).unwrap();
        let mut scratch = GtScratch::new();
        for legacy in [false, true] {
            let expected = reference(&points, &c, GtDepth::Lidar, legacy);
            assert!(expected.iter().filter(|&&d| d > 0.0).count() > 100);
            assert_eq!(scratch.read_gt_frame(&good, &c, GtDepth::Lidar, legacy).unwrap().to_dense(), expected);
            let err = scratch.read_gt_frame(&bad, &c, GtDepth::Lidar, legacy).unwrap_err().to_string();
            assert!(err.contains("bad.bin") && err.contains("not a multiple of 16"), "{err}");
            assert_eq!(scratch.read_gt_frame(&good, &c, GtDepth::Lidar, legacy).unwrap().to_dense(), expected);
        }
        let err =
            scratch.read_gt_frame(&dir.path().join("missing.bin"), &c, GtDepth::Lidar, false).unwrap_err().to_string();
        assert!(err.contains("missing.bin"), "{err}");
    }

    /// Three radix passes (a 3000 × 1500 image needs 23 bits), points spread over the whole
    /// image with duplicates, against the literal spec.
    #[test]
    fn a_large_image_sorts_in_three_passes_like_the_spec() {
        let c = calib(3000, 1500, 0.0);
        let points: Vec<[f32; 4]> = (0..20_000u32)
            .map(|i| {
                let x = 1.0 + (i % 97) as f32 / 10.0;
                let (u, v) =
                    ((i * 7919 % 3000) as f32 + 1.0, ((i.wrapping_mul(2_654_435_761) >> 8) % 1500) as f32 + 1.0);
                [x, -u * x, -v * x, 0.0]
            })
            .collect();
        let mut scratch = GtScratch::new();
        for legacy in [false, true] {
            let expected = reference(&points, &c, GtDepth::Lidar, legacy);
            let got = scratch.gt_frame_from_points(&points, &c, GtDepth::Lidar, legacy);
            assert!(got.pixels.windows(2).all(|p| p[0] < p[1]), "pixels must come out ascending");
            assert!(
                got.pixels.len() > 5_000 && got.pixels.iter().any(|&p| p >= 1 << 22),
                "the test must reach the third pass: {} pixels, max {:?}",
                got.pixels.len(),
                got.pixels.last()
            );
            assert_eq!(got.to_dense(), expected, "legacy {legacy}");
        }
    }

    #[test]
    fn a_frame_of_another_size_after_a_large_one_is_clean() {
        // The scratch is reused across dates of different image sizes (spec §2 table).
        let mut scratch = GtScratch::new();
        let big = calib(8, 5, 0.0);
        let small = calib(3, 2, 0.0);
        let pts = [[2.0, -2.0, -2.0, 0.0], [3.0, -24.0, -15.0, 0.0], [1.0, -3.0, -2.0, 0.0]];
        for legacy in [false, true] {
            let _ = scratch.gt_frame_from_points(&pts, &big, GtDepth::Lidar, legacy);
            let got = scratch.gt_frame_from_points(&pts, &small, GtDepth::Lidar, legacy).to_dense();
            assert_eq!(got, reference(&pts, &small, GtDepth::Lidar, legacy));
        }
    }
}
