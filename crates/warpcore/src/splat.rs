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
use crate::camera::{check_warp_args, floor_in_range, GeomArgs};
use crate::error::{Error, Result};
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
        let mut colour = vec![0.0f64; c];
        let mut uvz = vec![0.0f64; 3 * w];
        for y in 0..h {
            p.project_row(y, w, d, tau, hw, &mut uvz);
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
                for (ch, col) in colour.iter_mut().enumerate() {
                    *col = src[ch * hw + i] as f64;
                }
                let (xf, yf) = (floor_in_range(u), floor_in_range(v));
                let (x0, y0) = (xf as i64, yf as i64);
                if x0 >= 0 && y0 >= 0 && ((x0 + 1) as usize) < w && ((y0 + 1) as usize) < h {
                    // All four taps inside (the common case), in the documented tap order.
                    let j = y0 as usize * w + x0 as usize;
                    let (dx0, dy0) = (xf - u, yf - v);
                    let (dx1, dy1) = (dx0 + 1.0, dy0 + 1.0);
                    let taps = [(j, dx0, dy0), (j + 1, dx1, dy0), (j + w, dx0, dy1), (j + w + 1, dx1, dy1)];
                    for (jj, dx, dy) in taps {
                        let wt = (-(dx * dx + dy * dy) / 2.0).exp() * gz;
                        let cell = &mut acc[jj * stride..(jj + 1) * stride];
                        cell[0] += wt;
                        for (a, col) in cell[1..].iter_mut().zip(&colour) {
                            *a += wt * col;
                        }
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
                        let j = ty as usize * w + tx as usize;
                        let cell = &mut acc[j * stride..(j + 1) * stride];
                        cell[0] += wt;
                        for (a, col) in cell[1..].iter_mut().zip(&colour) {
                            *a += wt * col;
                        }
                    }
                }
            }
        }
        for j in 0..hw {
            let cell = &acc[j * stride..(j + 1) * stride];
            let den = cell[0];
            wsum[j] = den as f32;
            for ch in 0..c {
                out[ch * hw + j] = if den > 0.0 { (cell[1 + ch] / den) as f32 } else { 0.0 };
            }
        }
        Ok(())
    })
}
