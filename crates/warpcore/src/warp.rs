//! Inverse warping: bilinear sampling of the source image at the projected coordinates
//! (docs/design.md "Inverse warp"; equal to `grid_sample(bilinear, zeros, align_corners=True)`).
//!
//! Read [`reference`] first: the formula, one pixel at a time. The public functions run the fast
//! kernel below it (a vectorisable projection per row, a branch-free first pass over the row,
//! AVX2 when the CPU has it, output buffers left uninitialised until written); the tests at the
//! end of this file hold it to the reference bit for bit, for every thread count.

use crate::batch::{each2_with, Exec};
use crate::camera::{check_warp_args, floor_in_range, GeomArgs, TauForm};
use crate::error::Result;
use crate::shape::{as_uninit, check_out, concat, new_arrays, Arg, Array, View};
use crate::simd::with_avx2;
use crate::Z_MIN;
use std::mem::MaybeUninit;

/// The reference kernel: docs/design.md's inverse warp written as the formula, pixel by pixel, in
/// `f64`, rounded to `f32` once. No SIMD, no scratch, no uninitialised memory. Only the tests
/// call it (it is the specification they hold the fast kernel to).
#[cfg_attr(not(test), allow(dead_code))]
pub(crate) mod reference {
    use crate::camera::{GeomArgs, Projector};
    use crate::Z_MIN;

    /// One sample: `img_src (C, H, W)`, `depth_tgt (H, W)`, optional `tau (3, H, W)`, the
    /// projector `p` of `K` and `T_src_tgt` → `(warped (C, H, W), valid (H, W))`.
    pub(crate) fn inverse_warp_sample(
        p: &Projector,
        depth_tgt: &[f32],
        tau: Option<&[f32]>,
        img_src: &[f32],
        (c, h, w): (usize, usize, usize),
    ) -> (Vec<f32>, Vec<bool>) {
        let hw = h * w;
        let mut warped = vec![0.0f32; c * hw];
        let mut valid = vec![false; hw];
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                let [u, v, z] = p.project(x as f64, y as f64, depth_tgt[i] as f64, GeomArgs::tau_at(tau, i, hw));
                valid[i] = z > Z_MIN && 0.0 <= u && u <= (w - 1) as f64 && 0.0 <= v && v <= (h - 1) as f64;
                for ch in 0..c {
                    warped[ch * hw + i] = bilinear(&img_src[ch * hw..(ch + 1) * hw], h, w, u, v) as f32;
                }
            }
        }
        (warped, valid)
    }

    /// Bilinear sample of one `h × w` plane at `(u, v)`: the four neighbours
    /// `(⌊u⌋ + i, ⌊v⌋ + j)`, weights `(1 − fx or fx) · (1 − fy or fy)`, summed in the order
    /// (x0, y0), (x0 + 1, y0), (x0, y0 + 1), (x0 + 1, y0 + 1); a neighbour outside the plane
    /// contributes 0 (`padding_mode="zeros"`). NaN coordinates give NaN.
    pub(crate) fn bilinear(plane: &[f32], h: usize, w: usize, u: f64, v: f64) -> f64 {
        if u.is_nan() || v.is_nan() {
            return f64::NAN;
        }
        let (x0, y0) = (u.floor(), v.floor());
        let (fx, fy) = (u - x0, v - y0);
        let mut sum = 0.0;
        for (yn, wy) in [(y0, 1.0 - fy), (y0 + 1.0, fy)] {
            for (xn, wx) in [(x0, 1.0 - fx), (x0 + 1.0, fx)] {
                // Compared as f64, so ±inf coordinates simply find no neighbour.
                if 0.0 <= xn && xn < w as f64 && 0.0 <= yn && yn < h as f64 {
                    sum += wx * wy * plane[yn as usize * w + xn as usize] as f64;
                }
            }
        }
        sum
    }
}

// ---- The fast kernel ----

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
/// `T_src_tgt (…, 4, 4)`, `K (…, 3, 3)`, optional `tau (…, 3, H, W)` applied in `tau_form`
/// (ignored without `tau`) → `(warped (…, C, H, W), valid (…, H, W))`.
///
/// `warped` is the bilinear sample wherever the point projects (also where it is invalid);
/// `valid = z > Z_MIN and 0 ≤ u' ≤ W−1 and 0 ≤ v' ≤ H−1`.
pub fn inverse_warp(
    img_src: View<'_>,
    depth_tgt: View<'_>,
    t_src_tgt: View<'_>,
    k: View<'_>,
    tau: Option<View<'_>>,
    tau_form: TauForm,
    exec: Exec,
) -> Result<(Array<f32>, Array<bool>)> {
    let (batch, c, h, w) = check_warp_args("img_src", img_src, depth_tgt, t_src_tgt, k, tau)?;
    let args = (img_src, depth_tgt, t_src_tgt, k, tau, tau_form);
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
    tau_form: TauForm,
    warped: &mut [f32],
    valid: &mut [bool],
    exec: Exec,
) -> Result<()> {
    let (batch, c, h, w) = check_warp_args("img_src", img_src, depth_tgt, t_src_tgt, k, tau)?;
    check_out("warped", warped, &concat(&batch, &[c, h, w]))?;
    check_out("valid", valid, &concat(&batch, &[h, w]))?;
    // SAFETY: the kernel only stores initialised values (`MaybeUninit::new`).
    let (warped, valid) = unsafe { (as_uninit(warped), as_uninit(valid)) };
    run((img_src, depth_tgt, t_src_tgt, k, tau, tau_form), (&batch, c, h, w), warped, valid, exec)
}

/// The arguments of [`inverse_warp`], in its order.
type WarpArgs<'a> = (View<'a>, View<'a>, View<'a>, View<'a>, Option<View<'a>>, TauForm);

/// The warp of checked arguments (batch shape `batch`, `(C ≥ 1, H, W)`) into `warped` and
/// `valid`. Contract: on `Ok`, every element of both buffers has been written (each row of each
/// sample writes all of its `C·W` samples and `W` flags, and the samples tile the buffers).
fn run(
    (img_src, depth_tgt, t_src_tgt, k, tau, tau_form): WarpArgs<'_>,
    (batch, c, h, w): (&[usize], usize, usize, usize),
    warped: &mut [MaybeUninit<f32>],
    valid: &mut [MaybeUninit<bool>],
    exec: Exec,
) -> Result<()> {
    assert!(c >= 1 && warped.len() == batch.iter().product::<usize>() * c * h * w && valid.len() * c == warped.len());
    let g = GeomArgs::new("depth_tgt", depth_tgt, Some(t_src_tgt), k, tau, tau_form);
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

/// The fast kernel held to [`reference`]. Both compute the same `f64` operations in the same
/// order (the projection is [`Projector::project`](crate::camera::Projector::project) in both;
/// the row pass only hoists the weights and the floor), so the tolerance is zero: every output
/// bit must agree (NaN against NaN), for every thread count. What is compared is the contract's
/// output, `f64` rounded once to `f32`: a wrong tap, weight, border or validity shows, while an
/// `f64` re-association would show only where it crosses an `f32` rounding boundary.
#[cfg(test)]
mod fast_vs_reference {
    use super::*;
    use crate::testing::{for_each_exec, same_f32, Scene};
    use proptest::prelude::*;

    /// The public entry points (fast kernel), allocating and into NaN-filled caller buffers,
    /// against the reference, sample by sample, under every execution mode (the scene's
    /// `tau_form` reaches both through their projector).
    fn assert_fast_is_reference(scene: &Scene) {
        let ((c, h, w), n) = (scene.chw, scene.n);
        let hw = h * w;
        let want: Vec<(Vec<f32>, Vec<bool>)> = (0..n)
            .map(|b| {
                let (p, depth, tau, img) = scene.sample(b);
                reference::inverse_warp_sample(&p, depth, tau, img, scene.chw)
            })
            .collect();
        for_each_exec(|exec| {
            let (i, d, t, k, tau) = scene.views();
            let (warped, valid) = inverse_warp(i, d, t, k, tau, scene.tau_form, exec).unwrap();
            let (mut warped_into, mut valid_into) = (vec![f32::NAN; n * c * hw], vec![true; n * hw]);
            inverse_warp_into(i, d, t, k, tau, scene.tau_form, &mut warped_into, &mut valid_into, exec).unwrap();
            for (b, (want_w, want_v)) in want.iter().enumerate() {
                for got in [&warped.data, &warped_into] {
                    let got = &got[c * hw * b..c * hw * (b + 1)];
                    let bad = got.iter().zip(want_w).position(|(g, r)| !same_f32(*g, *r));
                    assert!(bad.is_none(), "{exec:?}, sample {b}, element {bad:?}: fast ≠ reference");
                }
                assert_eq!(&valid.data[hw * b..hw * (b + 1)], &want_v[..], "{exec:?}, sample {b}: valid");
                assert_eq!(&valid_into[hw * b..hw * (b + 1)], &want_v[..], "{exec:?}, sample {b}: valid");
            }
        });
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]

        /// Random sizes (down to 1 pixel wide), channel counts, batches, poses from gentle to
        /// far off-image, with and without tau (in either form), with invalid depths mixed in.
        #[test]
        fn fast_kernel_is_the_reference_bit_for_bit(
            n in 1usize..4, c in 1usize..5, h in 1usize..20, w in 1usize..24, seed in 0u64..1_000_000,
            t_max in prop_oneof![Just(0.05f32), Just(0.5), Just(5.0)], with_tau in any::<bool>(),
            additive in any::<bool>(), invalid in any::<bool>(),
        ) {
            let mut scene = Scene::random(n, (c, h, w), seed, t_max, with_tau, invalid);
            if additive {
                scene.tau_form = TauForm::Additive;
            }
            assert_fast_is_reference(&scene);
        }
    }

    /// Exact borders: the identity motion gives `u' = u` bit for bit (the last column sits at
    /// `u' = W − 1` exactly, sampled by the kernel's border path), and pure translations of
    /// exactly ±1, ±½ and −2 pixels (`f · tx / d` with `f = 4`, `d = 2`: every value exact) put
    /// points exactly on `u' = −1`, `0`, `W − 1`, `W`. NaN colours reach their neighbours, taps of
    /// weight 0 included.
    #[test]
    fn fast_kernel_is_the_reference_on_exact_borders_and_nan_colours() {
        let (c, h, w) = (2usize, 5usize, 7usize);
        let mut scene = Scene::random(1, (c, h, w), 7, 0.0, false, false);
        scene.k = [4.0, 0.0, 3.0, 0.0, 4.0, 2.0, 0.0, 0.0, 1.0];
        scene.depth = vec![2.0; h * w];
        scene.img[3 * w + 4] = f32::NAN;
        for (tx, ty) in [(0.0f32, 0.0f32), (0.5, 0.0), (-0.5, 0.25), (0.25, -0.5), (-1.0, 0.5), (0.125, 0.125)] {
            scene.translate(tx, ty);
            assert_fast_is_reference(&scene);
        }
        // The identity warp is the image itself, except that the NaN at (4, 3) is also read, with
        // weight 0, by the pixels whose 2×2 block contains it: (3, 2), (4, 2), (3, 3).
        scene.translate(0.0, 0.0);
        let (p, depth, _, img) = scene.sample(0);
        let (warped, valid) = reference::inverse_warp_sample(&p, depth, None, img, (c, h, w));
        let mut want = scene.img.clone();
        for i in [2 * w + 3, 2 * w + 4, 3 * w + 3] {
            want[i] = f32::NAN;
        }
        assert!(warped.iter().zip(&want).all(|(a, b)| same_f32(*a, *b)) && valid.iter().all(|&v| v));
    }
}
