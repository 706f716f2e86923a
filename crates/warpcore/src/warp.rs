//! Inverse warping: bilinear sampling of the source image at the projected coordinates
//! (DESIGN.md "Inverse warp"; equal to `grid_sample(bilinear, zeros, align_corners=True)`).

use crate::batch::{each2_with, Exec};
use crate::camera::{check_warp_args, floor_in_range, GeomArgs};
use crate::error::Result;
use crate::shape::{as_uninit, check_out, concat, new_arrays, Arg, Array, View};
use crate::simd::with_avx2;
use crate::Z_MIN;
use std::mem::MaybeUninit;

/// Bilinear taps of a sample at `(u, v)` in an `h × w` grid: up to four `(index, weight)`
/// pairs in the order (x0, y0), (x0 + 1, y0), (x0, y0 + 1), (x0 + 1, y0 + 1); taps outside the
/// grid are left out (they contribute 0). `u`, `v` must not be NaN.
#[inline(always)]
fn bilinear_taps(u: f64, v: f64, h: usize, w: usize, taps: &mut [(usize, f64); 4]) -> usize {
    // Entirely outside (this also catches ±inf): no tap.
    let reaches = u >= -1.0 && u < w as f64 && v >= -1.0 && v < h as f64;
    if !reaches {
        return 0;
    }
    let (x0, y0) = (floor_in_range(u), floor_in_range(v));
    let fx = u - x0;
    let fy = v - y0;
    let (x0, y0) = (x0 as i64, y0 as i64);
    let mut k = 0;
    for (dy, wy) in [(0i64, 1.0 - fy), (1, fy)] {
        let y = y0 + dy;
        if y < 0 || y >= h as i64 {
            continue;
        }
        for (dx, wx) in [(0i64, 1.0 - fx), (1, fx)] {
            let x = x0 + dx;
            if x < 0 || x >= w as i64 {
                continue;
            }
            taps[k] = (y as usize * w + x as usize, wx * wy);
            k += 1;
        }
    }
    k
}

/// Warps the source image into the target view: `img_src (…, C, H, W)`, `depth_tgt (…, H, W)`,
/// `T_src_tgt (…, 4, 4)`, `K (…, 3, 3)`, optional `tau (…, 3, H, W)` →
/// `(warped (…, C, H, W), valid (…, H, W))`.
///
/// `warped` is the bilinear sample wherever the point projects (also where it is invalid);
/// `valid = z > Z_MIN and 0 ≤ u' ≤ W−1 and 0 ≤ v' ≤ H−1`.
pub fn inverse_warp(
    img_src: View<'_>,
    depth_tgt: View<'_>,
    t_src_tgt: View<'_>,
    k: View<'_>,
    tau: Option<View<'_>>,
    exec: Exec,
) -> Result<(Array<f32>, Array<bool>)> {
    let (batch, c, h, w) = check_warp_args("img_src", img_src, depth_tgt, t_src_tgt, k, tau)?;
    let args = (img_src, depth_tgt, t_src_tgt, k, tau);
    // SAFETY: on `Ok`, `run` has written every element of both buffers (its contract).
    unsafe {
        new_arrays(concat(&batch, &[c, h, w]), concat(&batch, &[h, w]), |warped, valid| {
            run(args, (&batch, c, h, w), warped, valid, exec)
        })
    }
}

/// [`inverse_warp`] into caller buffers `warped (…, C, H, W)` and `valid (…, H, W)`.
#[allow(clippy::too_many_arguments)]
pub fn inverse_warp_into(
    img_src: View<'_>,
    depth_tgt: View<'_>,
    t_src_tgt: View<'_>,
    k: View<'_>,
    tau: Option<View<'_>>,
    warped: &mut [f32],
    valid: &mut [bool],
    exec: Exec,
) -> Result<()> {
    let (batch, c, h, w) = check_warp_args("img_src", img_src, depth_tgt, t_src_tgt, k, tau)?;
    check_out("warped", warped, &concat(&batch, &[c, h, w]))?;
    check_out("valid", valid, &concat(&batch, &[h, w]))?;
    // SAFETY: the kernel only stores initialised values (`MaybeUninit::new`).
    let (warped, valid) = unsafe { (as_uninit(warped), as_uninit(valid)) };
    run((img_src, depth_tgt, t_src_tgt, k, tau), (&batch, c, h, w), warped, valid, exec)
}

/// The arguments of [`inverse_warp`], in its order.
type WarpArgs<'a> = (View<'a>, View<'a>, View<'a>, View<'a>, Option<View<'a>>);

/// The warp of checked arguments (batch shape `batch`, `(C ≥ 1, H, W)`) into `warped` and
/// `valid`. Contract: on `Ok`, every element of both buffers has been written (each row of each
/// sample writes all of its `C·W` samples and `W` flags, and the samples tile the buffers).
fn run(
    (img_src, depth_tgt, t_src_tgt, k, tau): WarpArgs<'_>,
    (batch, c, h, w): (&[usize], usize, usize, usize),
    warped: &mut [MaybeUninit<f32>],
    valid: &mut [MaybeUninit<bool>],
    exec: Exec,
) -> Result<()> {
    assert!(c >= 1 && warped.len() == batch.iter().product::<usize>() * c * h * w && valid.len() * c == warped.len());
    let g = GeomArgs::new("depth_tgt", depth_tgt, Some(t_src_tgt), k, tau);
    let img = Arg::new("img_src", img_src, vec![None, None, None], "C, H, W");
    let n: usize = batch.iter().product();
    let hw = h * w;
    let init = || (vec![0.0f64; 3 * w], RowScratch::new(w));
    each2_with(exec, n, warped, c * hw, valid, hw, init, |(uvz, rows), b, out, ok| {
        let p = g.projector(b)?;
        let d = g.depth.sample(b);
        let tau = g.tau.as_ref().map(|t| t.sample(b));
        let src = img.sample(b);
        for y in 0..h {
            p.project_row(y, w, d, tau, hw, uvz);
            sample_row(uvz, y, h, w, c, src, out, ok, rows);
        }
        Ok(())
    })
}

with_avx2! {
    /// Samples row `y` of the output at the projected coordinates `uvz` (`3 × W`), with AVX2 when
    /// the CPU has it (bit-identical either way, see `simd.rs`).
    #[allow(clippy::too_many_arguments)]
    fn sample_row => sample_row_body(uvz: &[f64], y: usize, h: usize, w: usize, c: usize, src: &[f32], out: &mut [MaybeUninit<f32>], ok: &mut [MaybeUninit<bool>], rows: &mut RowScratch);
}

/// [`sample_row`], inlined into each instruction-set copy. Two passes: the first, branch-free
/// (it vectorises), finds each pixel's validity, whether all four taps are inside, the top-left
/// tap and the bilinear weights; the second gathers.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn sample_row_body(
    uvz: &[f64],
    y: usize,
    h: usize,
    w: usize,
    c: usize,
    src: &[f32],
    out: &mut [MaybeUninit<f32>],
    ok: &mut [MaybeUninit<bool>],
    rows: &mut RowScratch,
) {
    let hw = h * w;
    let (wf, hf) = (w as f64, h as f64);
    let (wmax, hmax) = ((w - 1) as f64, (h - 1) as f64);
    let (ur, rest) = uvz.split_at(w);
    let (vr, zr) = rest.split_at(w);
    let (wts, first, inner, okr) =
        (&mut rows.wts[..4 * w], &mut rows.first[..w], &mut rows.inner[..w], &mut ok[y * w..(y + 1) * w]);
    for x in 0..w {
        let (u, v, z) = (ur[x], vr[x], zr[x]);
        okr[x] = MaybeUninit::new((z > Z_MIN) & (u >= 0.0) & (u <= wmax) & (v >= 0.0) & (v <= hmax));
        // All four taps inside ⟺ u ∈ [0, W−1) and v ∈ [0, H−1) (then ⌊u⌋ + 1 ≤ W − 1); NaN fails.
        let interior = (u >= 0.0) & (u < wmax) & (v >= 0.0) & (v < hmax);
        let (u, v) = if interior { (u, v) } else { (0.0, 0.0) };
        let (x0, y0) = (floor_in_range(u), floor_in_range(v));
        let (fx, fy) = (u - x0, v - y0);
        wts[4 * x] = (1.0 - fx) * (1.0 - fy);
        wts[4 * x + 1] = fx * (1.0 - fy);
        wts[4 * x + 2] = (1.0 - fx) * fy;
        wts[4 * x + 3] = fx * fy;
        first[x] = y0 * wf + x0;
        inner[x] = interior;
    }
    let mut taps = [(0usize, 0.0f64); 4];
    for x in 0..w {
        let i = y * w + x;
        if inner[x] {
            let j = first[x] as usize;
            let [w00, w01, w10, w11]: [f64; 4] = wts[4 * x..4 * x + 4].try_into().unwrap();
            for ch in 0..c {
                let plane = &src[ch * hw..(ch + 1) * hw];
                let (top, bot) = (&plane[j..j + 2], &plane[j + w..j + w + 2]);
                let acc = w00 * top[0] as f64 + w01 * top[1] as f64 + w10 * bot[0] as f64 + w11 * bot[1] as f64;
                out[ch * hw + i] = MaybeUninit::new(acc as f32);
            }
            continue;
        }
        let (u, v) = (ur[x], vr[x]);
        // Some tap inside ⟺ u ∈ [−1, W) and v ∈ [−1, H); NaN fails too.
        let reaches = u >= -1.0 && u < wf && v >= -1.0 && v < hf;
        if !reaches {
            let fill = if u.is_nan() || v.is_nan() { f32::NAN } else { 0.0 };
            for ch in 0..c {
                out[ch * hw + i] = MaybeUninit::new(fill);
            }
            continue;
        }
        let nt = bilinear_taps(u, v, h, w, &mut taps);
        for ch in 0..c {
            let plane = &src[ch * hw..(ch + 1) * hw];
            let mut acc = 0.0f64;
            for &(j, wt) in &taps[..nt] {
                acc += wt * plane[j] as f64;
            }
            out[ch * hw + i] = MaybeUninit::new(acc as f32);
        }
    }
}

/// Per-row buffers of [`sample_row`].
struct RowScratch {
    /// The bilinear weights of each interior pixel in tap order, pixel-major (`4 × W`).
    wts: Vec<f64>,
    /// The flat index of each interior pixel's top-left tap, as an exact f64.
    first: Vec<f64>,
    /// Whether all four taps of the pixel are inside the image.
    inner: Vec<bool>,
}

impl RowScratch {
    fn new(w: usize) -> Self {
        RowScratch { wts: vec![0.0; 4 * w], first: vec![0.0; w], inner: vec![false; w] }
    }
}
