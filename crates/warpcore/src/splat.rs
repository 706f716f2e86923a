//! Forward warping (splatting), the paper's eq. 6 (DESIGN.md "Forward warp").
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

use crate::batch::{each2, Exec};
use crate::camera::{check_warp_args, floor_in_range, GeomArgs, Projector};
use crate::error::{Error, Result};
use crate::simd::with_avx2;
use crate::shape::{check_out, concat, Arg, Array, View};
use crate::Z_MIN;

/// Upper clamp of `z / z_temperature` in the soft z-buffer `g(z)` (the paper's code).
pub const Z_TEMPERATURE_CLAMP: f64 = 10.0;

/// Splats the target image into the source view: `img_tgt (…, C, H, W)`, `depth_tgt (…, H, W)`,
/// `T_src_tgt (…, 4, 4)`, `K (…, 3, 3)`, optional `tau (…, 3, H, W)`, optional soft z-buffer
/// temperature (> 0) → `(splat (…, C, H, W), weight (…, H, W))`.
pub fn forward_warp(
    img_tgt: View<'_>,
    depth_tgt: View<'_>,
    t_src_tgt: View<'_>,
    k: View<'_>,
    tau: Option<View<'_>>,
    z_temperature: Option<f32>,
    exec: Exec,
) -> Result<(Array<f32>, Array<f32>)> {
    let (batch, c, h, w) = check(img_tgt, depth_tgt, t_src_tgt, k, tau, z_temperature)?;
    let mut splat = Array::filled(concat(&batch, &[c, h, w]), 0.0f32);
    let mut weight = Array::filled(concat(&batch, &[h, w]), 0.0f32);
    forward_warp_into(
        img_tgt, depth_tgt, t_src_tgt, k, tau, z_temperature, &mut splat.data, &mut weight.data, exec,
    )?;
    Ok((splat, weight))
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
    z_temperature: Option<f32>,
    splat: &mut [f32],
    weight: &mut [f32],
    exec: Exec,
) -> Result<()> {
    let (batch, c, h, w) = check(img_tgt, depth_tgt, t_src_tgt, k, tau, z_temperature)?;
    check_out("splat", splat, &concat(&batch, &[c, h, w]))?;
    check_out("weight", weight, &concat(&batch, &[h, w]))?;
    let g = GeomArgs::new("depth_tgt", depth_tgt, Some(t_src_tgt), k, tau);
    let img = Arg::new("img_tgt", img_tgt, vec![None, None, None], "C, H, W");
    let n: usize = batch.iter().product();
    let hw = h * w;
    let z_temp = z_temperature.map(|t| t as f64);
    let stride = c + 1;
    each2(exec, n, splat, c * hw, weight, hw, |b, out, wsum| {
        let p = g.projector(b)?;
        let d = g.depth.sample(b);
        let tau = g.tau.as_ref().map(|t| t.sample(b));
        let src = img.sample(b);
        // Interleaved accumulators: acc[j·(C+1)] = Σ w, acc[j·(C+1) + 1 + ch] = Σ w·colour, so
        // one tap touches one cache line.
        let mut acc = vec![0.0f64; stride * hw];
        let mut uvz = vec![0.0f64; 3 * w];
        if stride == 4 {
            accumulate4(&p, d, tau, src, h, w, z_temp, &mut uvz, &mut acc);
        } else {
            let mut colour = vec![0.0f64; stride];
            accumulate(&p, d, tau, src, c, h, w, z_temp, &mut uvz, &mut colour, &mut acc);
        }
        if stride == 4 {
            finalise4(&acc, out, wsum);
        } else {
            finalise(&acc, c, out, wsum);
        }
        Ok(())
    })
}

with_avx2! {
    /// [`accumulate_body`] for `C = 3` (one accumulator cell = four `f64`, one AVX2 register),
    /// with AVX2 when the CPU has it (bit-identical either way, see `simd.rs`).
    #[allow(clippy::too_many_arguments)]
    fn accumulate4 => accumulate4_body(p: &Projector, d: &[f32], tau: Option<&[f32]>, src: &[f32], h: usize, w: usize, z_temp: Option<f64>, uvz: &mut [f64], acc: &mut [f64]);
}

with_avx2! {
    /// [`accumulate_body`] for any `C`, with AVX2 when the CPU has it.
    #[allow(clippy::too_many_arguments)]
    fn accumulate => accumulate_body(p: &Projector, d: &[f32], tau: Option<&[f32]>, src: &[f32], c: usize, h: usize, w: usize, z_temp: Option<f64>, uvz: &mut [f64], colour: &mut [f64], acc: &mut [f64]);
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
    uvz: &mut [f64],
    acc: &mut [f64],
) {
    let mut colour = [1.0f64; 4];
    splat_taps::<4>(p, d, tau, src, 3, h, w, z_temp, uvz, &mut colour, acc);
}

/// Scatters one sample into the interleaved accumulators `acc` (`(C + 1)` `f64` per pixel,
/// zeroed by the caller); `colour` is scratch of length `C + 1`.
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
    uvz: &mut [f64],
    colour: &mut [f64],
    acc: &mut [f64],
) {
    colour[0] = 1.0;
    splat_taps::<0>(p, d, tau, src, c, h, w, z_temp, uvz, colour, acc);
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
    uvz: &mut [f64],
    colour: &mut [f64],
    acc: &mut [f64],
) {
    let hw = h * w;
    let stride = if S == 0 { c + 1 } else { S };
    assert!(colour.len() == stride && acc.len() == stride * hw && uvz.len() == 3 * w && src.len() >= c * hw);
    for y in 0..h {
        p.project_row(y, w, d, tau, hw, uvz);
        for x in 0..w {
            let i = y * w + x;
            let (u, v, z) = (uvz[x], uvz[w + x], uvz[2 * w + x]);
            // NaN z or NaN/inf coordinates fail these tests: the pixel scatters nothing.
            let in_front = z > Z_MIN;
            let reaches = u >= -1.0 && u < w as f64 && v >= -1.0 && v < h as f64;
            if !(in_front && reaches) {
                continue;
            }
            let gz = match z_temp {
                Some(t) => (-(z / t).clamp(0.0, Z_TEMPERATURE_CLAMP)).exp(),
                None => 1.0,
            };
            for ch in 0..c {
                colour[1 + ch] = src[ch * hw + i] as f64;
            }
            let (xf, yf) = (floor_in_range(u), floor_in_range(v));
            let (x0, y0) = (xf as i64, yf as i64);
            if x0 >= 0 && y0 >= 0 && ((x0 + 1) as usize) < w && ((y0 + 1) as usize) < h {
                // All four taps inside (the common case), in the documented tap order.
                let j = y0 as usize * w + x0 as usize;
                let (dx0, dy0) = (xf - u, yf - v);
                let (dx1, dy1) = (dx0 + 1.0, dy0 + 1.0);
                let taps = [(j, dx0, dy0), (j + 1, dx1, dy0), (j + w, dx0, dy1), (j + w + 1, dx1, dy1)];
                // The four weights first (they do not depend on `acc`), then the four
                // accumulations in tap order: the same operations, fewer register spills.
                let wts = taps.map(|(_, dx, dy)| (-(dx * dx + dy * dy) / 2.0).exp() * gz);
                for ((jj, _, _), wt) in taps.into_iter().zip(wts) {
                    add_tap::<S>(acc, stride, jj, wt, colour);
                }
                continue;
            }
            for ty in [y0, y0 + 1] {
                if ty < 0 || ty >= h as i64 {
                    continue;
                }
                let dy = ty as f64 - v;
                for tx in [x0, x0 + 1] {
                    if tx < 0 || tx >= w as i64 {
                        continue;
                    }
                    let dx = tx as f64 - u;
                    let wt = (-(dx * dx + dy * dy) / 2.0).exp() * gz;
                    add_tap::<S>(acc, stride, ty as usize * w + tx as usize, wt, colour);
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
    /// accumulators, with AVX2 when the CPU has it (bit-identical either way, see `simd.rs`).
    fn finalise => finalise_body(acc: &[f64], c: usize, out: &mut [f32], wsum: &mut [f32]);
}

/// [`finalise`], inlined into each instruction-set copy.
#[inline(always)]
fn finalise_body(acc: &[f64], c: usize, out: &mut [f32], wsum: &mut [f32]) {
    let stride = c + 1;
    let hw = wsum.len();
    assert!(acc.len() == stride * hw && out.len() == c * hw);
    for (j, (cell, ws)) in acc.chunks_exact(stride).zip(wsum.iter_mut()).enumerate() {
        let den = cell[0];
        *ws = den as f32;
        for ch in 0..c {
            out[ch * hw + j] = if den > 0.0 { (cell[1 + ch] / den) as f32 } else { 0.0 };
        }
    }
}

with_avx2! {
    /// [`finalise`] for `C = 3`: the four lanes of a cell divided by `Σ w` at once (lane 0,
    /// `Σ w / Σ w`, is discarded), with AVX2 when the CPU has it.
    fn finalise4 => finalise4_body(acc: &[f64], out: &mut [f32], wsum: &mut [f32]);
}

/// [`finalise4`], inlined into each instruction-set copy.
#[inline(always)]
fn finalise4_body(acc: &[f64], out: &mut [f32], wsum: &mut [f32]) {
    let hw = wsum.len();
    assert!(acc.len() == 4 * hw && out.len() == 3 * hw);
    let (out0, rest) = out.split_at_mut(hw);
    let (out1, out2) = rest.split_at_mut(hw);
    for (j, cell) in acc.chunks_exact(4).enumerate() {
        let cell: &[f64; 4] = cell.try_into().unwrap();
        let den = cell[0];
        let q = cell.map(|a| a / den);
        wsum[j] = den as f32;
        let pos = den > 0.0;
        out0[j] = if pos { q[1] as f32 } else { 0.0 };
        out1[j] = if pos { q[2] as f32 } else { 0.0 };
        out2[j] = if pos { q[3] as f32 } else { 0.0 };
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
            let mut uvz = vec![0.0; 3 * w];
            let mut colour = vec![0.0; 4];
            let mut acc_a = vec![0.0; 4 * hw];
            let mut acc_b = vec![0.0; 4 * hw];
            let mut acc_c = vec![0.0; 4 * hw];
            accumulate4(&p, &d, tau, &src, h, w, z_temp, &mut uvz, &mut acc_a);
            accumulate4_body(&p, &d, tau, &src, h, w, z_temp, &mut uvz, &mut acc_b);
            accumulate(&p, &d, tau, &src, c, h, w, z_temp, &mut uvz, &mut colour, &mut acc_c);
            assert!(acc_a.iter().any(|&a| a > 0.0), "nothing was splatted: the test is vacuous");
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&acc_a), bits(&acc_b));
            assert_eq!(bits(&acc_a), bits(&acc_c));
            let (mut o1, mut w1) = (vec![0.0f32; c * hw], vec![0.0f32; hw]);
            let (mut o2, mut w2) = (vec![0.0f32; c * hw], vec![0.0f32; hw]);
            let (mut o3, mut w3) = (vec![0.0f32; c * hw], vec![0.0f32; hw]);
            finalise4(&acc_a, &mut o1, &mut w1);
            finalise4_body(&acc_a, &mut o2, &mut w2);
            finalise(&acc_a, c, &mut o3, &mut w3);
            let bits32 = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits32(&o1), bits32(&o2));
            assert_eq!(bits32(&o1), bits32(&o3));
            assert_eq!(bits32(&w1), bits32(&w2));
            assert_eq!(bits32(&w1), bits32(&w3));
        }
    }
}
