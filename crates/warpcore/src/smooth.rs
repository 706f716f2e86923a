//! Second-order smoothness (docs/design.md "Losses"), forward differences, not edge-aware:
//! `β (mean|∂x f| + mean|∂y f|) + (1 − β)(mean|∂xx f| + mean|∂xy f| + mean|∂yx f| + mean|∂yy f|)`,
//! each mean over its own elements and over channels.
//!
//! `∂x f[y, x] = f[y, x+1] − f[y, x]` (`(C, H, W−1)`), `∂y f[y, x] = f[y+1, x] − f[y, x]`
//! (`(C, H−1, W)`), `∂xx = ∂x ∂x f`, `∂xy = ∂y ∂x f`, `∂yx = ∂x ∂y f`, `∂yy = ∂y ∂y f`.

use crate::batch::{each1, Exec};
use crate::error::{Error, Result};
use crate::shape::{batch_shape, check_min_hw, Arg, Array, View};

/// Default weight `β` of the first-order terms.
pub const SMOOTH_BETA: f32 = 0.25;

/// Smoothness of `f (…, C, H, W)` (`H, W ≥ 3`) → one `f64` per sample, shape `(…)`.
pub fn smoothness(f: View<'_>, beta: f32, exec: Exec) -> Result<Array<f64>> {
    if !(0.0..=1.0).contains(&beta) {
        return Err(Error::InvalidValue {
            what: "beta".to_string(),
            value: beta.to_string(),
            why: "must lie in [0, 1]".to_string(),
        });
    }
    let arg = Arg::new("f", f, vec![None, None, None], "C, H, W");
    let batch = batch_shape(&[&arg])?;
    let core = arg.core_dims();
    let (c, h, w) = (core[0], core[1], core[2]);
    check_min_hw(&arg, h, w, 3, "second differences need 3 pixels")?;
    if c == 0 {
        return Err(Error::TooSmall {
            what: "f".to_string(),
            got: crate::shape::fmt_shape(f.shape),
            why: "needs at least one channel".to_string(),
        });
    }
    let mut out = Array::filled(batch.clone(), 0.0f64);
    let n = out.data.len();
    each1(exec, n, &mut out.data, 1, |b, o| {
        o[0] = smoothness_sample(arg.sample(b), c, h, w, beta as f64);
        Ok(())
    })?;
    Ok(out)
}

/// Smoothness of one `(C, H, W)` sample. First differences are formed in `f32` (like the torch
/// twin), second differences and every mean in `f64`, sums in raster order per term.
pub(crate) fn smoothness_sample(f: &[f32], c: usize, h: usize, w: usize, beta: f64) -> f64 {
    let (mut sdx, mut sdy, mut sxx, mut sxy, mut syx, mut syy) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    // Row buffers of the first differences of the current (`dx0`, `dy0`) and next row (`dx1`).
    let mut dx0 = vec![0.0f64; w - 1];
    let mut dx1 = vec![0.0f64; w - 1];
    let mut dy0 = vec![0.0f64; w];
    let mut dy1 = vec![0.0f64; w];
    let diff_x = |row: &[f32], out: &mut [f64]| {
        for (o, p) in out.iter_mut().zip(row.windows(2)) {
            *o = (p[1] - p[0]) as f64;
        }
    };
    let diff_y = |a: &[f32], b: &[f32], out: &mut [f64]| {
        for ((o, &x0), &x1) in out.iter_mut().zip(a).zip(b) {
            *o = (x1 - x0) as f64;
        }
    };
    for ch in 0..c {
        let plane = &f[ch * h * w..(ch + 1) * h * w];
        let row = |y: usize| &plane[y * w..(y + 1) * w];
        diff_x(row(0), &mut dx0);
        diff_y(row(0), row(1), &mut dy0);
        for y in 0..h {
            sdx += dx0.iter().map(|d| d.abs()).sum::<f64>();
            sxx += dx0.windows(2).map(|p| (p[1] - p[0]).abs()).sum::<f64>();
            if y + 1 < h {
                sdy += dy0.iter().map(|d| d.abs()).sum::<f64>();
                diff_x(row(y + 1), &mut dx1);
                sxy += dx0.iter().zip(&dx1).map(|(a, b)| (b - a).abs()).sum::<f64>();
                syx += dy0.windows(2).map(|p| (p[1] - p[0]).abs()).sum::<f64>();
                if y + 2 < h {
                    diff_y(row(y + 1), row(y + 2), &mut dy1);
                    syy += dy0.iter().zip(&dy1).map(|(a, b)| (b - a).abs()).sum::<f64>();
                }
                std::mem::swap(&mut dx0, &mut dx1);
                std::mem::swap(&mut dy0, &mut dy1);
            }
        }
    }
    let (c, h, w) = (c as f64, h as f64, w as f64);
    let first = sdx / (c * h * (w - 1.0)) + sdy / (c * (h - 1.0) * w);
    let second = sxx / (c * h * (w - 2.0))
        + sxy / (c * (h - 1.0) * (w - 1.0))
        + syx / (c * (h - 1.0) * (w - 1.0))
        + syy / (c * (h - 2.0) * w);
    beta * first + (1.0 - beta) * second
}
