//! Inverse warping: bilinear sampling of the source image at the projected coordinates
//! (DESIGN.md "Inverse warp"; equal to `grid_sample(bilinear, zeros, align_corners=True)`).

use crate::batch::{each2, Exec};
use crate::camera::{check_warp_args, floor_in_range, GeomArgs};
use crate::error::Result;
use crate::shape::{check_out, concat, Arg, Array, View};
use crate::Z_MIN;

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
    let mut warped = Array::filled(concat(&batch, &[c, h, w]), 0.0f32);
    let mut valid = Array::filled(concat(&batch, &[h, w]), false);
    inverse_warp_into(img_src, depth_tgt, t_src_tgt, k, tau, &mut warped.data, &mut valid.data, exec)?;
    Ok((warped, valid))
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
    let g = GeomArgs::new("depth_tgt", depth_tgt, Some(t_src_tgt), k, tau);
    let img = Arg::new("img_src", img_src, vec![None, None, None], "C, H, W");
    let n: usize = batch.iter().product();
    let hw = h * w;
    let (wmax, hmax) = ((w - 1) as f64, (h - 1) as f64);
    each2(exec, n, warped, c * hw, valid, hw, |b, out, ok| {
        let p = g.projector(b)?;
        let d = g.depth.sample(b);
        let tau = g.tau.as_ref().map(|t| t.sample(b));
        let src = img.sample(b);
        let mut taps = [(0usize, 0.0f64); 4];
        let mut uvz = vec![0.0f64; 3 * w];
        for y in 0..h {
            p.project_row(y, w, d, tau, hw, &mut uvz);
            for x in 0..w {
                let i = y * w + x;
                let (u, v, z) = (uvz[x], uvz[w + x], uvz[2 * w + x]);
                ok[i] = z > Z_MIN && (0.0..=wmax).contains(&u) && (0.0..=hmax).contains(&v);
                // Some tap inside ⟺ u ∈ [−1, W) and v ∈ [−1, H); NaN fails too.
                let reaches = u >= -1.0 && u < w as f64 && v >= -1.0 && v < h as f64;
                if !reaches {
                    let fill = if u.is_nan() || v.is_nan() { f32::NAN } else { 0.0 };
                    for ch in 0..c {
                        out[ch * hw + i] = fill;
                    }
                    continue;
                }
                let (x0, y0) = (floor_in_range(u), floor_in_range(v));
                let (fx, fy) = (u - x0, v - y0);
                let (xi, yi) = (x0 as isize, y0 as isize);
                if xi >= 0 && yi >= 0 && ((xi + 1) as usize) < w && ((yi + 1) as usize) < h {
                    // All four taps inside (the common case): no per-tap tests.
                    let j = yi as usize * w + xi as usize;
                    let (w00, w01) = ((1.0 - fx) * (1.0 - fy), fx * (1.0 - fy));
                    let (w10, w11) = ((1.0 - fx) * fy, fx * fy);
                    for ch in 0..c {
                        let plane = &src[ch * hw..(ch + 1) * hw];
                        let (top, bot) = (&plane[j..j + 2], &plane[j + w..j + w + 2]);
                        let acc = w00 * top[0] as f64 + w01 * top[1] as f64 + w10 * bot[0] as f64 + w11 * bot[1] as f64;
                        out[ch * hw + i] = acc as f32;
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
                    out[ch * hw + i] = acc as f32;
                }
            }
        }
        Ok(())
    })
}
