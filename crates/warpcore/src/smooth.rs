//! Regularisers of the disparity and of the translation field.
//!
//! * [`smoothness`], second order (docs/design.md "Losses"), forward differences, not edge-aware:
//!   `β (mean|∂x f| + mean|∂y f|) + (1 − β)(mean|∂xx f| + mean|∂xy f| + mean|∂yx f| + mean|∂yy f|)`,
//!   each mean over its own elements and over channels.
//! * [`group_smoothness`] (beyond the paper, Li et al. 2020): the total variation of vector
//!   fields, mean over groups of `G` channels and the `(H−1) × (W−1)` pixels that have both
//!   forward differences of `sqrt(Σ_{c ∈ group} (∂x f_c)² + (∂y f_c)² + ε)`.
//! * [`sqrt_sparsity`] (beyond the paper, Li et al. 2020): mean over channels and pixels of
//!   `2 m_c sqrt(|f_c| / (m_c + ε) + 1)`, `m_c` the channel's mean `|f_c|`.
//!
//! `∂x f[y, x] = f[y, x+1] − f[y, x]` (`(C, H, W−1)`), `∂y f[y, x] = f[y+1, x] − f[y, x]`
//! (`(C, H−1, W)`), `∂xx = ∂x ∂x f`, `∂xy = ∂y ∂x f`, `∂yx = ∂x ∂y f`, `∂yy = ∂y ∂y f`;
//! `ε` = [`SQRT_EPS`]. Every value is one `f64` per sample, sums in raster order.

use crate::batch::{each1, Exec};
use crate::error::{Error, Result};
use crate::shape::{batch_shape, check_min_hw, Arg, Array, View};

/// Default weight `β` of the first-order terms.
pub const SMOOTH_BETA: f32 = 0.25;
/// `ε` inside the square roots of [`group_smoothness`] and [`sqrt_sparsity`], which keeps their
/// gradients finite at 0 (torch's `losses.smoothness.SQRT_EPS`; Li et al. 2020 use the same).
pub const SQRT_EPS: f64 = 1e-24;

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

/// The total variation of vector fields `f (…, C, H, W)` whose channels come in groups of
/// `group` (`C` a multiple of it; a 3-vector translation per source in the objective), `H, W ≥ 2`
/// → one `f64` per sample, shape `(…)`:
///
/// `mean over groups g and pixels (y, x) ∈ [0, H−1) × [0, W−1) of
/// sqrt(Σ_{c ∈ g} (f_c[y, x+1] − f_c[y, x])² + (f_c[y+1, x] − f_c[y, x])² + ε)`.
///
/// The norm is over a group's channels and both directions at once, so a field that is constant
/// over an object and jumps at its border costs only the border, once per vector (not once per
/// component and direction as `|∂x| + |∂y|` would). `ε` = [`SQRT_EPS`].
pub fn group_smoothness(f: View<'_>, group: usize, exec: Exec) -> Result<Array<f64>> {
    if group == 0 {
        return Err(Error::InvalidValue {
            what: "group".to_string(),
            value: group.to_string(),
            why: "must be at least 1 (channels per vector)".to_string(),
        });
    }
    let arg = Arg::new("f", f, vec![None, None, None], "C, H, W");
    let batch = batch_shape(&[&arg])?;
    let core = arg.core_dims();
    let (c, h, w) = (core[0], core[1], core[2]);
    if c == 0 || c % group != 0 {
        return Err(Error::ShapeMismatch {
            what: format!("f must have a positive number of channels divisible by group = {group}"),
            expected: format!("(…, {group}·k, H, W)"),
            got: crate::shape::fmt_shape(f.shape),
        });
    }
    check_min_hw(&arg, h, w, 2, "forward differences in x and y need 2 pixels")?;
    let mut out = Array::filled(batch.clone(), 0.0f64);
    let n = out.data.len();
    each1(exec, n, &mut out.data, 1, |b, o| {
        o[0] = group_smoothness_sample(arg.sample(b), c / group, group, h, w);
        Ok(())
    })?;
    Ok(out)
}

/// Group smoothness of one `(groups · group, H, W)` sample. Differences are formed in `f32`
/// (like the torch twin and [`smoothness_sample`]), squares, sums, roots and the mean in `f64`;
/// the group's channels are summed in channel order, the norms in group-major raster order.
pub(crate) fn group_smoothness_sample(f: &[f32], groups: usize, group: usize, h: usize, w: usize) -> f64 {
    let hw = h * w;
    let mut sq = vec![0.0f64; w - 1];
    let mut total = 0.0f64;
    for g in 0..groups {
        for y in 0..h - 1 {
            sq.fill(0.0);
            for ch in g * group..(g + 1) * group {
                let row = &f[ch * hw + y * w..ch * hw + (y + 1) * w];
                let below = &f[ch * hw + (y + 1) * w..ch * hw + (y + 2) * w];
                for (x, s) in sq.iter_mut().enumerate() {
                    let dx = (row[x + 1] - row[x]) as f64;
                    let dy = (below[x] - row[x]) as f64;
                    *s += dx * dx + dy * dy;
                }
            }
            total += sq.iter().map(|&s| (s + SQRT_EPS).sqrt()).sum::<f64>();
        }
    }
    total / (groups * (h - 1) * (w - 1)) as f64
}

/// Li et al. (2020)'s L1/2-like sparsity of `f (…, C, H, W)` → one `f64` per sample, shape `(…)`:
/// mean over channels and pixels of `2 m_c sqrt(|f_c| / (m_c + ε) + 1)`, `m_c = mean |f_c|` over the
/// channel's `H × W` pixels, `ε` = [`SQRT_EPS`].
///
/// Where `|f| ≪ m` the penalty grows like `2m + |f|` (L1's slope 1), where `|f| ≫ m` like
/// `2 sqrt(m |f|)`: a field that is zero on most pixels and large on a few (the movers) costs
/// less than the same total spread thinly. An all-zero channel costs exactly 0 (`m_c = 0`).
/// (The torch twin holds `m_c` constant for the gradient; warpcore has only values.)
pub fn sqrt_sparsity(f: View<'_>, exec: Exec) -> Result<Array<f64>> {
    let arg = Arg::new("f", f, vec![None, None, None], "C, H, W");
    let batch = batch_shape(&[&arg])?;
    let core = arg.core_dims();
    let (c, h, w) = (core[0], core[1], core[2]);
    if c == 0 || h == 0 || w == 0 {
        return Err(Error::TooSmall {
            what: "f".to_string(),
            got: crate::shape::fmt_shape(f.shape),
            why: "needs at least one channel and one pixel (a mean over them)".to_string(),
        });
    }
    let mut out = Array::filled(batch.clone(), 0.0f64);
    let n = out.data.len();
    each1(exec, n, &mut out.data, 1, |b, o| {
        o[0] = sqrt_sparsity_sample(arg.sample(b), c, h * w);
        Ok(())
    })?;
    Ok(out)
}

/// [`sqrt_sparsity`] of one `(C, H·W)` sample, in `f64`: each channel's mean `m` first, then the
/// penalty summed over all channels and pixels in raster order.
pub(crate) fn sqrt_sparsity_sample(f: &[f32], c: usize, hw: usize) -> f64 {
    let mut total = 0.0f64;
    for plane in f[..c * hw].chunks_exact(hw) {
        let m = plane.iter().map(|&x| (x as f64).abs()).sum::<f64>() / hw as f64;
        let scale = m + SQRT_EPS;
        total += plane.iter().map(|&x| 2.0 * m * ((x as f64).abs() / scale + 1.0).sqrt()).sum::<f64>();
    }
    total / (c * hw) as f64
}

/// Hand-computed values of the translation-field regularisers (the smoothness has its own in
/// `tests/losses.rs`). Inputs are small integers, so every difference and square is exact and
/// the expected values follow by hand.
#[cfg(test)]
mod tests {
    use super::*;

    fn group_tv(f: &[f32], c: usize, h: usize, w: usize, group: usize) -> f64 {
        group_smoothness(View { data: f, shape: &[c, h, w] }, group, Exec::Serial).unwrap().data[0]
    }

    fn sparsity(f: &[f32], c: usize, h: usize, w: usize) -> f64 {
        sqrt_sparsity(View { data: f, shape: &[c, h, w] }, Exec::Serial).unwrap().data[0]
    }

    /// Fields `f_c(y, x) = a_c x + b_c y` have `∂x f_c = a_c`, `∂y f_c = b_c` at every pixel, so the
    /// group norm is `|(a, b)|` everywhere: group 0 with `a = (1, 2, 2)`, `b = 0` has norm 3, group
    /// 1 with `a = 0`, `b = (3, 0, 4)` has norm 5, and the mean over both groups is 4 (`ε = 1e-24`
    /// vanishes next to 9 and 25 in `f64`).
    #[test]
    fn group_smoothness_of_linear_fields_is_the_norm_of_their_slopes() {
        let (h, w) = (4usize, 5usize);
        let (a, b) = ([1.0f32, 2.0, 2.0, 0.0, 0.0, 0.0], [0.0f32, 0.0, 0.0, 3.0, 0.0, 4.0]);
        let f: Vec<f32> = (0..6 * h * w)
            .map(|i| (i / (h * w), (i / w) % h, i % w))
            .map(|(c, y, x)| a[c] * x as f32 + b[c] * y as f32)
            .collect();
        assert_eq!(group_tv(&f, 6, h, w, 3), 4.0);
        // Per channel (group = 1) the same field costs the mean of |a_c, b_c| over 6 channels:
        // (1 + 2 + 2 + 3 + 0 + 4) / 6 = 2, less than grouped: the group norm is not a sum.
        assert!((group_tv(&f, 6, h, w, 1) - (12.0 + 1e-12) / 6.0).abs() < 1e-15);
    }

    /// An object: a 3-vector field that is 0 for `x < 3` and `(3, 4, 0)` from `x = 3` on. Only the
    /// `H − 1` pixels of column 2 (whose `∂x` reaches over the border) have a difference, of norm
    /// 5; the other pixels cost `sqrt(ε) = 1e-12`. Over the `(H − 1) × (W − 1)` pixels that is
    /// `5 / (W − 1) + (W − 2) / (W − 1) · 1e-12` = `1 + 0.8e-12` at `W = 6`, where the
    /// per-component total variation would be `(3 + 4) / (W − 1) = 1.4`.
    #[test]
    fn group_smoothness_of_a_piecewise_constant_field_costs_its_border_once() {
        let (h, w) = (4usize, 6usize);
        let jump = [3.0f32, 4.0, 0.0];
        let f: Vec<f32> = (0..3 * h * w).map(|i| if i % w >= 3 { jump[i / (h * w)] } else { 0.0 }).collect();
        let want = 5.0 / (w - 1) as f64 + (w - 2) as f64 / (w - 1) as f64 * 1e-12;
        assert!((group_tv(&f, 3, h, w, 3) - want).abs() < 1e-15, "{}", group_tv(&f, 3, h, w, 3));
    }

    /// The domain is the `(H − 1) × (W − 1)` pixels with both forward differences: a value at
    /// the bottom-right pixel enters only `∂x` of the last row and `∂y` of the last column, both
    /// outside it, so it costs nothing beyond `sqrt(ε)`; a value `a` at the top-left pixel gives
    /// `∂x = ∂y = −a` there, one isotropic norm `√2 · a` (not `2a`) over `(H − 1)(W − 1) = 12`.
    #[test]
    fn group_smoothness_is_isotropic_over_the_pixels_with_both_differences() {
        let (h, w) = (4usize, 5usize);
        let mut f = vec![0.0f32; h * w];
        f[h * w - 1] = 7.0;
        assert!((group_tv(&f, 1, h, w, 1) - 1e-12).abs() < 1e-27);
        let mut f = vec![0.0f32; h * w];
        f[0] = 3.0;
        let want = (3.0 * 2f64.sqrt() + 11.0 * 1e-12) / 12.0;
        assert!((group_tv(&f, 1, h, w, 1) - want).abs() < 1e-15);
    }

    /// `2 m sqrt(|f| / m + 1)` with `m = mean |f|` per channel: `(0, 0, 0, 4)` has `m = 1`, so
    /// `(3 · 2 + 2 √5) / 4 = (3 + √5) / 2 ≈ 2.618`; the same L1 mass spread as `(1, 1, 1, 1)` costs
    /// `2 √2 ≈ 2.828`: concentrated motion is cheaper. Signs do not matter (`|f|`), a second,
    /// all-zero channel costs exactly 0 (its `m = 0`) and halves the mean, and scaling the field
    /// scales the penalty (`m` and `|f|` scale alike).
    #[test]
    fn sqrt_sparsity_prefers_concentrated_fields() {
        let sparse = sparsity(&[0.0, 0.0, 0.0, 4.0], 1, 1, 4);
        assert!((sparse - (3.0 + 5f64.sqrt()) / 2.0).abs() < 1e-15);
        assert!((sparsity(&[1.0, -1.0, 1.0, 1.0], 1, 2, 2) - 2.0 * 2f64.sqrt()).abs() < 1e-15);
        assert!(sparse < 2.0 * 2f64.sqrt());
        assert_eq!(sparsity(&[0.0; 8], 2, 2, 2), 0.0);
        assert!((sparsity(&[0.0, 0.0, 0.0, -4.0, 0.0, 0.0, 0.0, 0.0], 2, 1, 4) - sparse / 2.0).abs() < 1e-15);
        let f = [0.25f32, -0.5, 0.0, 0.125, 1.5, -0.75];
        let twice: Vec<f32> = f.iter().map(|x| 2.0 * x).collect();
        assert!((sparsity(&twice, 2, 1, 3) - 2.0 * sparsity(&f, 2, 1, 3)).abs() < 1e-15);
    }
}
