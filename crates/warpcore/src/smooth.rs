//! Second-order smoothness (DESIGN.md "Losses"), forward differences, not edge-aware:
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

/// Smoothness of one `(C, H, W)` sample; every mean is an `f64` sum in raster order.
pub(crate) fn smoothness_sample(f: &[f32], c: usize, h: usize, w: usize, beta: f64) -> f64 {
    // First differences are formed in f32 (like the torch twin), accumulated in f64.
    let dx = |ch: usize, y: usize, x: usize| (f[(ch * h + y) * w + x + 1] - f[(ch * h + y) * w + x]) as f64;
    let dy = |ch: usize, y: usize, x: usize| (f[(ch * h + y + 1) * w + x] - f[(ch * h + y) * w + x]) as f64;
    let (mut sdx, mut sdy, mut sxx, mut sxy, mut syx, mut syy) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    for ch in 0..c {
        for y in 0..h {
            for x in 0..w {
                if x + 1 < w {
                    sdx += dx(ch, y, x).abs();
                }
                if y + 1 < h {
                    sdy += dy(ch, y, x).abs();
                }
                if x + 2 < w {
                    sxx += (dx(ch, y, x + 1) - dx(ch, y, x)).abs();
                }
                if y + 1 < h && x + 1 < w {
                    sxy += (dx(ch, y + 1, x) - dx(ch, y, x)).abs();
                    syx += (dy(ch, y, x + 1) - dy(ch, y, x)).abs();
                }
                if y + 2 < h {
                    syy += (dy(ch, y + 1, x) - dy(ch, y, x)).abs();
                }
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
