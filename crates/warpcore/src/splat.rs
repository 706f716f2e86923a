//! Forward warping (splatting), the paper's eq. 6 (docs/design.md "Forward warp").
//!
//! Every valid target pixel (`z > Z_MIN`) scatters its colour to the up-to-four integer pixels
//! `(⌊u'⌋ + i, ⌊v'⌋ + j)` inside the image with weight
//! `w = exp(−((x − u')² + (y − v')²) / 2) · g(z)`, `g = 1` or `exp(−clamp(z / z_temperature, 0, 10))`;
//! `splat = Σ w·colour / Σ w` per destination pixel (0 where `Σ w = 0`), `weight = Σ w`.
//!
//! Summation order is fixed: each sample is scattered serially, source pixels in raster order
//! (row by row, left to right), the four taps of one pixel in the order (x0, y0), (x0 + 1, y0),
//! (x0, y0 + 1), (x0 + 1, y0 + 1), into `f64` accumulators. So the result never depends on the
//! thread count, and a torch `index_add_`/`scatter_add_` in the same order matches it to float
//! rounding.
//!
//! Read [`reference`] first: the formula, one source pixel at a time, with libm's `exp`. The
//! public functions run the fast kernel below it: `exp` is warpcore's own (`expm.rs`: within
//! 2 ulp of libm, the same bits on every instruction set), so each row's weights are computed
//! in one vectorised pass before that row is scattered; the accumulators are interleaved
//! (`C + 1` per pixel, one cache line per tap) and reused across samples, AVX2 is used when the
//! CPU has it, and outputs stay uninitialised until written. An interior pixel of an identity
//! warp still weighs exactly `exp(0) = 1`. The tests at the end of this file hold the fast
//! kernel to the reference: bit for bit when the reference is given warpcore's `exp`, and
//! within 1 `f32` ulp with libm's (see there why).

use crate::batch::{each2_with, Exec};
use crate::camera::{check_warp_args, floor_in_range, GeomArgs, Projector, TauForm};
use crate::error::{Error, Result};
use crate::expm::exp_nonpositive_in_place;
use crate::shape::{as_uninit, check_out, concat, new_arrays, Arg, Array, View};
use crate::simd::with_avx2;
use crate::Z_MIN;
use std::mem::MaybeUninit;

/// The reference kernel: docs/design.md's forward warp written as the formula, one source pixel at a
/// time in raster order, `f64` throughout, rounded to `f32` once. No SIMD, no scratch reuse, no
/// uninitialised memory. Only the tests call it (it is the specification they hold the fast kernel
/// to).
#[cfg_attr(not(test), allow(dead_code))]
pub(crate) mod reference {
    use super::Z_TEMPERATURE_CLAMP;
    use crate::camera::{GeomArgs, Projector};
    use crate::Z_MIN;

    /// One sample: `img_tgt (C, H, W)`, `depth_tgt (H, W)`, optional `tau (3, H, W)`, the
    /// projector `p` of `K` and `T_src_tgt`, optional `z_temperature` →
    /// `(splat (C, H, W), weight (H, W))`. `exp` is the exponential used for the weights
    /// (`f64::exp` is the formula; the tests also pass warpcore's own to tie the fast kernel
    /// to the bit).
    pub(crate) fn forward_warp_sample(
        p: &Projector,
        depth_tgt: &[f32],
        tau: Option<&[f32]>,
        img_tgt: &[f32],
        (c, h, w): (usize, usize, usize),
        z_temperature: Option<f64>,
        exp: fn(f64) -> f64,
    ) -> (Vec<f32>, Vec<f32>) {
        let hw = h * w;
        let mut num = vec![0.0f64; c * hw]; // Σ w · colour
        let mut den = vec![0.0f64; hw]; // Σ w
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                let [u, v, z] = p.project(x as f64, y as f64, depth_tgt[i] as f64, GeomArgs::tau_at(tau, i, hw));
                let valid = z > Z_MIN; // false for NaN z too
                if !valid {
                    continue; // an invalid pixel scatters nothing
                }
                // g(z) = 1, or the soft z-buffer exp(−clamp(z / z_temperature, 0, 10)).
                let g = match z_temperature {
                    None => 1.0,
                    Some(t) => exp(-(z / t).clamp(0.0, Z_TEMPERATURE_CLAMP)),
                };
                let (x0, y0) = (u.floor(), v.floor());
                for (xn, yn) in [(x0, y0), (x0 + 1.0, y0), (x0, y0 + 1.0), (x0 + 1.0, y0 + 1.0)] {
                    // Compared as f64, so NaN and ±inf coordinates find no neighbour.
                    let inside = 0.0 <= xn && xn < w as f64 && 0.0 <= yn && yn < h as f64;
                    if !inside {
                        continue; // out-of-image neighbours are dropped
                    }
                    let j = yn as usize * w + xn as usize;
                    let (dx, dy) = (xn - u, yn - v);
                    let wt = exp(-(dx * dx + dy * dy) / 2.0) * g;
                    den[j] += wt;
                    for ch in 0..c {
                        num[ch * hw + j] += wt * img_tgt[ch * hw + i] as f64;
                    }
                }
            }
        }
        let mut splat = vec![0.0f32; c * hw];
        for j in 0..hw {
            for ch in 0..c {
                if den[j] > 0.0 {
                    splat[ch * hw + j] = (num[ch * hw + j] / den[j]) as f32;
                }
            }
        }
        (splat, den.iter().map(|&d| d as f32).collect())
    }
}

// ---- The fast kernel ----

/// Upper clamp of `z / z_temperature` in the soft z-buffer `g(z)` (the paper's code).
pub const Z_TEMPERATURE_CLAMP: f64 = 10.0;

/// Splats the target image into the source view: `img_tgt (…, C, H, W)`, `depth_tgt (…, H, W)`,
/// `T_src_tgt (…, 4, 4)`, `K (…, 3, 3)`, optional `tau (…, 3, H, W)` applied in `tau_form`
/// (ignored without `tau`), optional soft z-buffer temperature (> 0) →
/// `(splat (…, C, H, W), weight (…, H, W))`.
#[allow(clippy::too_many_arguments)]
pub fn forward_warp(
    img_tgt: View<'_>,
    depth_tgt: View<'_>,
    t_src_tgt: View<'_>,
    k: View<'_>,
    tau: Option<View<'_>>,
    tau_form: TauForm,
    z_temperature: Option<f32>,
    exec: Exec,
) -> Result<(Array<f32>, Array<f32>)> {
    let (batch, c, h, w) = check(img_tgt, depth_tgt, t_src_tgt, k, tau, z_temperature)?;
    let args = (img_tgt, depth_tgt, t_src_tgt, k, tau, tau_form, z_temperature);
    // SAFETY: on `Ok`, `run` has written every element of both buffers (its contract).
    unsafe {
        new_arrays(concat(&batch, &[c, h, w]), concat(&batch, &[h, w]), |splat, weight| {
            run(args, (&batch, c, h, w), splat, weight, exec)
        })
    }
}

/// [`check_warp_args`], after checking the soft z-buffer temperature.
fn check(
    img_tgt: View<'_>,
    depth_tgt: View<'_>,
    t_src_tgt: View<'_>,
    k: View<'_>,
    tau: Option<View<'_>>,
    z_temperature: Option<f32>,
) -> Result<(Vec<usize>, usize, usize, usize)> {
    if let Some(t) = z_temperature {
        if !(t.is_finite() && t > 0.0) {
            return Err(Error::InvalidValue {
                what: "z_temperature".to_string(),
                value: t.to_string(),
                why: "must be a finite number > 0, or None for no soft z-buffer".to_string(),
            });
        }
    }
    check_warp_args("img_tgt", img_tgt, depth_tgt, t_src_tgt, k, tau)
}

/// [`forward_warp`] into caller buffers `splat (…, C, H, W)` and `weight (…, H, W)`.
#[allow(clippy::too_many_arguments)]
pub fn forward_warp_into(
    img_tgt: View<'_>,
    depth_tgt: View<'_>,
    t_src_tgt: View<'_>,
    k: View<'_>,
    tau: Option<View<'_>>,
    tau_form: TauForm,
    z_temperature: Option<f32>,
    splat: &mut [f32],
    weight: &mut [f32],
    exec: Exec,
) -> Result<()> {
    let (batch, c, h, w) = check(img_tgt, depth_tgt, t_src_tgt, k, tau, z_temperature)?;
    check_out("splat", splat, &concat(&batch, &[c, h, w]))?;
    check_out("weight", weight, &concat(&batch, &[h, w]))?;
    let args = (img_tgt, depth_tgt, t_src_tgt, k, tau, tau_form, z_temperature);
    // SAFETY: the kernels only store initialised values (`MaybeUninit::new`).
    let (splat, weight) = unsafe { (as_uninit(splat), as_uninit(weight)) };
    run(args, (&batch, c, h, w), splat, weight, exec)
}

/// The arguments of [`forward_warp`], in its order.
type SplatArgs<'a> = (View<'a>, View<'a>, View<'a>, View<'a>, Option<View<'a>>, TauForm, Option<f32>);

/// The splat of checked arguments with batch shape `batch` and `(C ≥ 1, H, W)` into
/// `splat (…, C, H, W)` and `weight (…, H, W)`. Contract: on `Ok`, every element of both
/// buffers has been written (each sample's finaliser writes all of its `C·H·W` and `H·W`
/// outputs, and the samples tile the buffers exactly).
fn run(
    (img_tgt, depth_tgt, t_src_tgt, k, tau, tau_form, z_temperature): SplatArgs<'_>,
    (batch, c, h, w): (&[usize], usize, usize, usize),
    splat: &mut [MaybeUninit<f32>],
    weight: &mut [MaybeUninit<f32>],
    exec: Exec,
) -> Result<()> {
    assert!(c >= 1 && splat.len() == batch.iter().product::<usize>() * c * h * w && weight.len() * c == splat.len());
    let g = GeomArgs::new("depth_tgt", depth_tgt, Some(t_src_tgt), k, tau, tau_form);
    let img = Arg::new("img_tgt", img_tgt, vec![None, None, None], "C, H, W");
    let n: usize = batch.iter().product();
    let hw = h * w;
    let z_temp = z_temperature.map(|t| t as f64);
    let stride = c + 1;
    // Scratch per rayon split: the accumulators (left zeroed by the finaliser for the next
    // sample, which saves a 1.7 MB memset per 128×416 sample) and the row buffers.
    let init = || (vec![0.0f64; stride * hw], RowScratch::new(w));
    each2_with(exec, n, splat, c * hw, weight, hw, init, |(acc, rows), b, out, wsum| {
        let p = g.projector(b)?;
        let d = g.depth.sample(b);
        let tau = g.tau.as_ref().map(|t| t.sample(b));
        let src = img.sample(b);
        // Interleaved accumulators: acc[j·(C+1)] = Σ w, acc[j·(C+1) + 1 + ch] = Σ w·colour, so
        // one tap touches one cache line.
        if stride == 4 {
            accumulate4(&p, d, tau, src, h, w, z_temp, rows, acc);
            finalise4(acc, out, wsum);
        } else {
            let mut colour = vec![0.0f64; stride];
            accumulate(&p, d, tau, src, c, h, w, z_temp, rows, &mut colour, acc);
            finalise(acc, c, out, wsum);
        }
        Ok(())
    })
}

/// One image row's projections and tap weights, computed before the row is scattered: these
/// loops have no data-dependent branches and vectorise (the `exp`s above all, see `expm.rs`),
/// while the scatter itself cannot.
struct RowScratch {
    /// `(u', v', z)` of the row, `3 × W` (see [`Projector::project_row`]).
    uvz: Vec<f64>,
    /// The four tap weights of each pixel in tap order, pixel-major (`4 × W`).
    wt: Vec<f64>,
    /// The soft z-buffer factor `g(z)` of each pixel (`W`; unused without a temperature).
    gz: Vec<f64>,
    /// `⌊u'⌋`, `⌊v'⌋` of each pixel, pixel-major (`2 × W`).
    origin: Vec<f64>,
    /// Whether the pixel scatters at all: `z > Z_MIN` and `(u', v') ∈ [−1, W) × [−1, H)`.
    valid: Vec<bool>,
}

impl RowScratch {
    fn new(w: usize) -> Self {
        RowScratch {
            uvz: vec![0.0; 3 * w],
            wt: vec![0.0; 4 * w],
            gz: vec![0.0; w],
            origin: vec![0.0; 2 * w],
            valid: vec![false; w],
        }
    }

    /// Fills `wt`, `gz`, `origin` and `valid` from `uvz`. Tap `(x₀ + i, y₀ + j)` (tap index
    /// `2j + i`) weighs `exp(−(dxᵢ² + dyⱼ²) / 2) · g(z)` with `dxᵢ = (x₀ + i) − u'`,
    /// `dyⱼ = (y₀ + j) − v'`. A pixel that does not scatter gets the coordinates (0, 0) and
    /// `g = 1` here, so every `exp` argument stays in `[−10, 0]` (NaN and inf never reach it).
    #[inline(always)]
    fn weigh_row(&mut self, h: usize, w: usize, z_temp: Option<f64>) {
        let (ur, rest) = self.uvz.split_at(w);
        let (vr, zr) = rest.split_at(w);
        let (wt, origin, valid, gz) =
            (&mut self.wt[..4 * w], &mut self.origin[..2 * w], &mut self.valid[..w], &mut self.gz[..w]);
        for x in 0..w {
            let (u, v, z) = (ur[x], vr[x], zr[x]);
            // NaN z or NaN/inf coordinates fail these tests: the pixel scatters nothing.
            let ok = z > Z_MIN && u >= -1.0 && u < w as f64 && v >= -1.0 && v < h as f64;
            let (u, v) = if ok { (u, v) } else { (0.0, 0.0) };
            let (xf, yf) = (floor_in_range(u), floor_in_range(v));
            let (dx0, dx1) = (xf - u, (xf + 1.0) - u);
            let (dy0, dy1) = (yf - v, (yf + 1.0) - v);
            wt[4 * x] = -(dx0 * dx0 + dy0 * dy0) / 2.0;
            wt[4 * x + 1] = -(dx1 * dx1 + dy0 * dy0) / 2.0;
            wt[4 * x + 2] = -(dx0 * dx0 + dy1 * dy1) / 2.0;
            wt[4 * x + 3] = -(dx1 * dx1 + dy1 * dy1) / 2.0;
            origin[2 * x] = xf;
            origin[2 * x + 1] = yf;
            valid[x] = ok;
        }
        exp_nonpositive_in_place(wt);
        // A separate loop, not an `if let` in the one above: LLVM would evaluate `z / t` there
        // for every pixel even without a temperature, on whatever bits `None` leaves in `t`
        // (denormal operands made the division a microcode assist: a third of the splat's time).
        if let Some(t) = z_temp {
            for ((g, &z), &ok) in gz.iter_mut().zip(zr).zip(valid.iter()) {
                *g = if ok { -(z / t).clamp(0.0, Z_TEMPERATURE_CLAMP) } else { 0.0 };
            }
            exp_nonpositive_in_place(gz);
            for (cell, g) in wt.chunks_exact_mut(4).zip(gz.iter()) {
                for a in cell {
                    *a *= g;
                }
            }
        }
    }
}

with_avx2! {
    /// [`accumulate_body`] for `C = 3` (one accumulator cell = four `f64`, one AVX2 register),
    /// with AVX2 when the CPU has it (bit-identical either way, see `simd.rs`).
    #[allow(clippy::too_many_arguments)]
    fn accumulate4 => accumulate4_body(p: &Projector, d: &[f32], tau: Option<&[f32]>, src: &[f32], h: usize, w: usize, z_temp: Option<f64>, rows: &mut RowScratch, acc: &mut [f64]);
}

with_avx2! {
    /// [`accumulate_body`] for any `C`, with AVX2 when the CPU has it.
    #[allow(clippy::too_many_arguments)]
    fn accumulate => accumulate_body(p: &Projector, d: &[f32], tau: Option<&[f32]>, src: &[f32], c: usize, h: usize, w: usize, z_temp: Option<f64>, rows: &mut RowScratch, colour: &mut [f64], acc: &mut [f64]);
}

/// [`accumulate_body`] with the cell width fixed at 4 (`C = 3`) so the tap update is one
/// fixed-size vector operation.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn accumulate4_body(
    p: &Projector,
    d: &[f32],
    tau: Option<&[f32]>,
    src: &[f32],
    h: usize,
    w: usize,
    z_temp: Option<f64>,
    rows: &mut RowScratch,
    acc: &mut [f64],
) {
    let mut colour = [1.0f64; 4];
    splat_taps::<4>(p, d, tau, src, 3, h, w, z_temp, rows, &mut colour, acc);
}

/// Scatters one sample into the interleaved accumulators `acc` (`(C + 1)` `f64` per pixel, all
/// zero on entry: fresh, or left so by the previous sample's finaliser); `colour` is scratch of
/// length `C + 1`.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn accumulate_body(
    p: &Projector,
    d: &[f32],
    tau: Option<&[f32]>,
    src: &[f32],
    c: usize,
    h: usize,
    w: usize,
    z_temp: Option<f64>,
    rows: &mut RowScratch,
    colour: &mut [f64],
    acc: &mut [f64],
) {
    colour[0] = 1.0;
    splat_taps::<0>(p, d, tau, src, c, h, w, z_temp, rows, colour, acc);
}

/// The scatter loop. `colour[0] = 1`, so `cell[k] += wt · colour[k]` adds `wt` (exactly:
/// `wt · 1 = wt`) to the weight sum and `wt · colour` to each channel sum. `S` is the cell width
/// when fixed at compile time (`S = C + 1`), or 0 for a run-time width `C + 1`.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn splat_taps<const S: usize>(
    p: &Projector,
    d: &[f32],
    tau: Option<&[f32]>,
    src: &[f32],
    c: usize,
    h: usize,
    w: usize,
    z_temp: Option<f64>,
    rows: &mut RowScratch,
    colour: &mut [f64],
    acc: &mut [f64],
) {
    let hw = h * w;
    let stride = if S == 0 { c + 1 } else { S };
    assert!(colour.len() == stride && acc.len() == stride * hw && rows.uvz.len() == 3 * w && src.len() >= c * hw);
    for y in 0..h {
        p.project_row(y, w, d, tau, hw, &mut rows.uvz);
        rows.weigh_row(h, w, z_temp);
        for x in 0..w {
            if !rows.valid[x] {
                continue;
            }
            let i = y * w + x;
            for ch in 0..c {
                colour[1 + ch] = src[ch * hw + i] as f64;
            }
            let wts: &[f64; 4] = rows.wt[4 * x..4 * x + 4].try_into().unwrap();
            let (x0, y0) = (rows.origin[2 * x] as i64, rows.origin[2 * x + 1] as i64);
            if x0 >= 0 && y0 >= 0 && ((x0 + 1) as usize) < w && ((y0 + 1) as usize) < h {
                // All four taps inside (the common case), in the documented tap order.
                let j = y0 as usize * w + x0 as usize;
                for (jj, wt) in [j, j + 1, j + w, j + w + 1].into_iter().zip(wts) {
                    add_tap::<S>(acc, stride, jj, *wt, colour);
                }
                continue;
            }
            let taps = [(x0, y0), (x0 + 1, y0), (x0, y0 + 1), (x0 + 1, y0 + 1)];
            for ((tx, ty), wt) in taps.into_iter().zip(wts) {
                if tx >= 0 && ty >= 0 && tx < w as i64 && ty < h as i64 {
                    add_tap::<S>(acc, stride, ty as usize * w + tx as usize, *wt, colour);
                }
            }
        }
    }
}

/// `acc[j·stride + k] += wt · colour[k]` for every `k` (a plain function, not a closure, so it
/// inlines into the AVX2 copy; see `simd.rs`).
#[inline(always)]
fn add_tap<const S: usize>(acc: &mut [f64], stride: usize, j: usize, wt: f64, colour: &[f64]) {
    if S == 0 {
        for (a, col) in acc[j * stride..(j + 1) * stride].iter_mut().zip(colour) {
            *a += wt * col;
        }
    } else {
        let cell: &mut [f64; S] = (&mut acc[j * S..(j + 1) * S]).try_into().unwrap();
        let col: &[f64; S] = colour.try_into().unwrap();
        for (a, col) in cell.iter_mut().zip(col) {
            *a += wt * col;
        }
    }
}

with_avx2! {
    /// `weight = Σ w`, `splat = Σ w·colour / Σ w` (0 where `Σ w = 0`) from the interleaved
    /// accumulators, which it leaves zeroed, with AVX2 when the CPU has it (bit-identical either
    /// way, see `simd.rs`).
    fn finalise => finalise_body(acc: &mut [f64], c: usize, out: &mut [MaybeUninit<f32>], wsum: &mut [MaybeUninit<f32>]);
}

/// [`finalise`], inlined into each instruction-set copy.
#[inline(always)]
fn finalise_body(acc: &mut [f64], c: usize, out: &mut [MaybeUninit<f32>], wsum: &mut [MaybeUninit<f32>]) {
    let stride = c + 1;
    let hw = wsum.len();
    assert!(acc.len() == stride * hw && out.len() == c * hw);
    for (j, (cell, ws)) in acc.chunks_exact_mut(stride).zip(wsum.iter_mut()).enumerate() {
        let den = cell[0];
        *ws = MaybeUninit::new(den as f32);
        for ch in 0..c {
            out[ch * hw + j] = MaybeUninit::new(if den > 0.0 { (cell[1 + ch] / den) as f32 } else { 0.0 });
        }
        cell.fill(0.0);
    }
}

with_avx2! {
    /// [`finalise`] for `C = 3`: the four lanes of a cell divided by `Σ w` at once (lane 0,
    /// `Σ w / Σ w`, is discarded), with AVX2 when the CPU has it.
    fn finalise4 => finalise4_body(acc: &mut [f64], out: &mut [MaybeUninit<f32>], wsum: &mut [MaybeUninit<f32>]);
}

/// [`finalise4`], inlined into each instruction-set copy.
#[inline(always)]
fn finalise4_body(acc: &mut [f64], out: &mut [MaybeUninit<f32>], wsum: &mut [MaybeUninit<f32>]) {
    let hw = wsum.len();
    assert!(acc.len() == 4 * hw && out.len() == 3 * hw);
    let (out0, rest) = out.split_at_mut(hw);
    let (out1, out2) = rest.split_at_mut(hw);
    for (j, cell) in acc.chunks_exact_mut(4).enumerate() {
        let cell: &mut [f64; 4] = cell.try_into().unwrap();
        let den = cell[0];
        let q = cell.map(|a| a / den);
        wsum[j] = MaybeUninit::new(den as f32);
        let pos = den > 0.0;
        out0[j] = MaybeUninit::new(if pos { q[1] as f32 } else { 0.0 });
        out1[j] = MaybeUninit::new(if pos { q[2] as f32 } else { 0.0 });
        out2[j] = MaybeUninit::new(if pos { q[3] as f32 } else { 0.0 });
        *cell = [0.0; 4];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The dispatched (AVX2 where available) kernels, the baseline copies and the run-time-width
    /// path must agree to the bit: they perform the same IEEE operations in the same order
    /// (`simd.rs`), so any difference is a bug in the specialisation, not rounding.
    #[test]
    fn instruction_set_copies_and_widths_are_bit_identical() {
        let (h, w, c) = (9usize, 13usize, 3usize);
        let hw = h * w;
        let mut s = 12345u64;
        let mut rnd = || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 40) as f32 / (1u64 << 24) as f32
        };
        let src: Vec<f32> = (0..c * hw).map(|_| rnd()).collect();
        let d: Vec<f32> = (0..hw).map(|_| 0.5 + 5.0 * rnd()).collect();
        let tau: Vec<f32> = (0..3 * hw).map(|_| rnd() - 0.5).collect();
        let k = [8.0f32, 0.0, 6.5, 0.0, 7.0, 4.5, 0.0, 0.0, 1.0];
        let t = [1.0f32, 0.01, -0.02, 0.3, -0.01, 1.0, 0.015, -0.1, 0.02, -0.015, 1.0, 0.2, 0.0, 0.0, 0.0, 1.0];
        let p = Projector::new(&k, Some(&t)).unwrap();
        for (tau, z_temp) in [(None, None), (Some(&tau[..]), Some(2.5f64))] {
            let mut rows = RowScratch::new(w);
            let mut colour = vec![0.0; 4];
            let mut acc_a = vec![0.0; 4 * hw];
            let mut acc_b = vec![0.0; 4 * hw];
            let mut acc_c = vec![0.0; 4 * hw];
            accumulate4(&p, &d, tau, &src, h, w, z_temp, &mut rows, &mut acc_a);
            accumulate4_body(&p, &d, tau, &src, h, w, z_temp, &mut rows, &mut acc_b);
            accumulate(&p, &d, tau, &src, c, h, w, z_temp, &mut rows, &mut colour, &mut acc_c);
            assert!(acc_a.iter().any(|&a| a > 0.0), "nothing was splatted: the test is vacuous");
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&acc_a), bits(&acc_b));
            assert_eq!(bits(&acc_a), bits(&acc_c));
            let (mut o1, mut w1) = (vec![0.0f32; c * hw], vec![0.0f32; hw]);
            let (mut o2, mut w2) = (vec![0.0f32; c * hw], vec![0.0f32; hw]);
            let (mut o3, mut w3) = (vec![0.0f32; c * hw], vec![0.0f32; hw]);
            let (mut acc1, mut acc2, mut acc3) = (acc_a.clone(), acc_a.clone(), acc_a.clone());
            // SAFETY: the finalisers only store initialised values.
            unsafe {
                finalise4(&mut acc1, as_uninit(&mut o1), as_uninit(&mut w1));
                finalise4_body(&mut acc2, as_uninit(&mut o2), as_uninit(&mut w2));
                finalise(&mut acc3, c, as_uninit(&mut o3), as_uninit(&mut w3));
            }
            for a in [&acc1, &acc2, &acc3] {
                assert!(a.iter().all(|&x| x.to_bits() == 0), "the finaliser must leave the accumulators zeroed");
            }
            let bits32 = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits32(&o1), bits32(&o2));
            assert_eq!(bits32(&o1), bits32(&o3));
            assert_eq!(bits32(&w1), bits32(&w2));
            assert_eq!(bits32(&w1), bits32(&w3));
        }
    }
}

/// The fast kernel held to [`reference`], for every thread count.
///
/// * Given warpcore's `exp` (`expm::exp_nonpositive`), the reference performs the fast kernel's
///   `f64` operations in the same order (same taps, same weights, accumulators in source raster
///   order, the same division), so every output bit must agree.
/// * With libm's `exp` (the formula as written), each weight differs by at most 2 ulp per `exp`
///   (the bound `expm.rs` tests), a few `2⁻⁵³` relative in all, and the sums of non-negative
///   terms and their ratio keep that relative bound up to the sums' own roundings: about 1e-14
///   relative, far below half an `f32` ulp (3e-8). Rounding to `f32` can then differ by at most
///   1 ulp (where the `f64` value sits that close to a rounding boundary), so the bound is
///   1 `f32` ulp for `weight` and, colours being in `[0, 1]`, for `splat`; holes (`weight = 0`)
///   are the same pixels exactly (the taps do not depend on `exp`).
#[cfg(test)]
mod fast_vs_reference {
    use super::*;
    use crate::expm::exp_nonpositive;
    use crate::testing::{for_each_exec, same_f32, ulps_f32, Scene};
    use proptest::prelude::*;

    /// The public entry points (fast kernel), allocating and into NaN-filled caller buffers,
    /// against the reference with warpcore's `exp` (bit for bit) and with libm's (1 `f32` ulp),
    /// sample by sample, under every execution mode.
    fn assert_fast_is_reference(scene: &Scene, z_temperature: Option<f32>) {
        let ((c, h, w), n) = (scene.chw, scene.n);
        let hw = h * w;
        let z_temp = z_temperature.map(|t| t as f64);
        let reference_with = |exp: fn(f64) -> f64| -> Vec<(Vec<f32>, Vec<f32>)> {
            (0..n)
                .map(|b| {
                    let (p, depth, tau, img) = scene.sample(b);
                    reference::forward_warp_sample(&p, depth, tau, img, scene.chw, z_temp, exp)
                })
                .collect()
        };
        let (same_exp, libm_exp) = (reference_with(exp_nonpositive), reference_with(f64::exp));
        for_each_exec(|exec| {
            let (i, d, t, k, tau) = scene.views();
            let (splat, weight) = forward_warp(i, d, t, k, tau, scene.tau_form, z_temperature, exec).unwrap();
            let (mut splat_into, mut weight_into) = (vec![f32::NAN; n * c * hw], vec![f32::NAN; n * hw]);
            let form = scene.tau_form;
            forward_warp_into(i, d, t, k, tau, form, z_temperature, &mut splat_into, &mut weight_into, exec).unwrap();
            for b in 0..n {
                let (cs, ws) = (c * hw * b..c * hw * (b + 1), hw * b..hw * (b + 1));
                for (got_s, got_w) in [(&splat.data, &weight.data), (&splat_into, &weight_into)] {
                    let pairs =
                        [(&got_s[cs.clone()], &same_exp[b].0, "splat"), (&got_w[ws.clone()], &same_exp[b].1, "weight")];
                    for (got, want, what) in pairs {
                        let bad = got.iter().zip(want).position(|(g, r)| !same_f32(*g, *r));
                        assert!(bad.is_none(), "{exec:?}, sample {b}, {what} {bad:?}: fast ≠ reference (same exp)");
                    }
                    let pairs =
                        [(&got_s[cs.clone()], &libm_exp[b].0, "splat"), (&got_w[ws.clone()], &libm_exp[b].1, "weight")];
                    for (got, want, what) in pairs {
                        let worst = got.iter().zip(want).map(|(g, r)| ulps_f32(*g, *r)).max().unwrap_or(0);
                        assert!(worst <= 1, "{exec:?}, sample {b}: {what} {worst} ulp from the reference (libm exp)");
                    }
                    let holes = |v: &[f32]| v.iter().map(|&x| x == 0.0).collect::<Vec<_>>();
                    assert_eq!(holes(&got_w[ws.clone()]), holes(&libm_exp[b].1), "{exec:?}, sample {b}: holes");
                }
            }
        });
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]

        /// Random sizes (down to 1 pixel), channel counts (the `C = 3` specialisation and the
        /// run-time width), batches, poses from gentle to far off-image, with and without tau
        /// (in either form) and the soft z-buffer, with invalid depths mixed in.
        #[test]
        fn fast_kernel_is_the_reference(
            n in 1usize..4, c in 1usize..5, h in 1usize..20, w in 1usize..24, seed in 0u64..1_000_000,
            t_max in prop_oneof![Just(0.05f32), Just(0.5), Just(5.0)], with_tau in any::<bool>(),
            additive in any::<bool>(), invalid in any::<bool>(), z_temperature in proptest::option::of(0.5f32..8.0),
        ) {
            let mut scene = Scene::random(n, (c, h, w), seed, t_max, with_tau, invalid);
            if additive {
                scene.tau_form = TauForm::Additive;
            }
            assert_fast_is_reference(&scene, z_temperature);
        }
    }

    /// Exact borders and holes: the identity motion (every pixel onto itself, weight exactly
    /// `exp(0) = 1`), and pure translations of exactly ±1, ±½ and −2 pixels (`f · tx / d` with
    /// `f = 4`, `d = 2`), which put points exactly on `u' = −1`, `0`, `W − 1`, `W` and leave
    /// columns of holes; the soft z-buffer on and off.
    #[test]
    fn fast_kernel_is_the_reference_on_exact_borders_and_holes() {
        let (c, h, w) = (3usize, 5usize, 7usize);
        let mut scene = Scene::random(1, (c, h, w), 7, 0.0, false, false);
        scene.k = [4.0, 0.0, 3.0, 0.0, 4.0, 2.0, 0.0, 0.0, 1.0];
        scene.depth = vec![2.0; h * w];
        for z_temperature in [None, Some(4.0)] {
            for (tx, ty) in [(0.0f32, 0.0f32), (0.5, 0.0), (-0.5, 0.25), (0.25, -0.5), (-1.0, 0.5), (0.125, 0.125)] {
                scene.translate(tx, ty);
                assert_fast_is_reference(&scene, z_temperature);
            }
        }
        // A shift of exactly one pixel to the right leaves column 0 a hole; column 1 receives
        // its left neighbour's centre tap (weight 1) and more.
        scene.translate(0.5, 0.0);
        let (p, depth, _, img) = scene.sample(0);
        let (_, weight) = reference::forward_warp_sample(&p, depth, None, img, (c, h, w), None, f64::exp);
        assert!((0..h).all(|y| weight[y * w] == 0.0 && weight[y * w + 1] >= 1.0));
    }
}
