//! SSIM map (DESIGN.md "Losses"): 3×3 Gaussian window (σ = 1.5, normalised), reflect padding by
//! one pixel, `C1 = 0.01²`, `C2 = 0.03²`, per channel.
//!
//! The window is separable (`g gᵀ`), so each local mean is a horizontal then a vertical 3-tap
//! filter; `σ² = E[x²] − μ²` as in the usual conv2d formulation. Computed in `f64` (`E[x²] − μ²`
//! cancels badly in `f32` on flat patches, up to 1e-5 in the error map), rounded to `f32` once;
//! each plane serially.

use crate::batch::{each1, Exec};
use crate::error::{Error, Result};
use crate::shape::{batch_shape, check_min_hw, check_out, fmt_shape, Arg, Array, View};

/// `C1 = (0.01 · L)²` with dynamic range `L = 1`.
pub const SSIM_C1: f64 = 0.01 * 0.01;
/// `C2 = (0.03 · L)²` with dynamic range `L = 1`.
pub const SSIM_C2: f64 = 0.03 * 0.03;

/// The 1-D window `g` (edge, centre, edge): `exp(−k²/(2σ²))`, `k ∈ {−1, 0, 1}`, `σ = 1.5`,
/// normalised to sum 1. The 3×3 window is `g gᵀ`: centre 0.1478, edge 0.1183, corner 0.0947.
pub const SSIM_WINDOW_1D: [f64; 3] = {
    // exp(-1 / 4.5) = 0.800737402916808 (σ = 1.5); const fn exp is unavailable, so the value is
    // written out and checked against `f64::exp` in the tests.
    let e = 0.800_737_402_916_808_f64;
    let s = 1.0 + 2.0 * e;
    [e / s, 1.0 / s, e / s]
};

/// Reflect index `i ∈ [−1, n]` into `[0, n)` (torch `"reflect"`: the border pixel is not repeated).
#[inline(always)]
fn reflect(i: isize, n: usize) -> usize {
    if i < 0 {
        (-i) as usize
    } else if i as usize >= n {
        2 * n - 2 - i as usize
    } else {
        i as usize
    }
}

/// SSIM map of `x` and `y`, both `(…, C, H, W)` with the same shape; `H, W ≥ 2`.
pub fn ssim(x: View<'_>, y: View<'_>, exec: Exec) -> Result<Array<f32>> {
    let shape = check(x, y)?;
    let mut out = Array::filled(shape, 0.0f32);
    ssim_into(x, y, &mut out.data, exec)?;
    Ok(out)
}

pub(crate) fn check(x: View<'_>, y: View<'_>) -> Result<Vec<usize>> {
    let ax = Arg::new("x", x, vec![None, None, None], "C, H, W");
    let ay = Arg::new("y", y, vec![None, None, None], "C, H, W");
    batch_shape(&[&ax, &ay])?;
    if x.shape != y.shape {
        return Err(Error::ShapeMismatch {
            what: format!("x {} and y must have the same shape", fmt_shape(x.shape)),
            expected: fmt_shape(x.shape),
            got: fmt_shape(y.shape),
        });
    }
    let core = ax.core_dims();
    check_min_hw(&ax, core[1], core[2], 2, "reflect padding needs 2 pixels")?;
    Ok(x.shape.to_vec())
}

/// [`ssim`] into a caller buffer of the same shape as `x`.
pub fn ssim_into(x: View<'_>, y: View<'_>, out: &mut [f32], exec: Exec) -> Result<()> {
    let shape = check(x, y)?;
    check_out("ssim", out, &shape)?;
    let nd = shape.len();
    let (h, w) = (shape[nd - 2], shape[nd - 1]);
    let hw = h * w;
    let planes = out.len() / hw;
    each1(exec, planes, out, hw, |p, o| {
        let mut scratch = Scratch::new(h, w);
        ssim_plane(&x.data[p * hw..(p + 1) * hw], &y.data[p * hw..(p + 1) * hw], h, w, &mut scratch, o);
        Ok(())
    })
}

/// Horizontally filtered planes of x, y, x², y², xy.
pub(crate) struct Scratch {
    hx: Vec<f64>,
    hy: Vec<f64>,
    hxx: Vec<f64>,
    hyy: Vec<f64>,
    hxy: Vec<f64>,
}

impl Scratch {
    pub fn new(h: usize, w: usize) -> Self {
        let z = || vec![0.0f64; h * w];
        Scratch { hx: z(), hy: z(), hxx: z(), hyy: z(), hxy: z() }
    }
}

/// SSIM of one plane `h × w` (`h, w ≥ 2`).
pub(crate) fn ssim_plane(x: &[f32], y: &[f32], h: usize, w: usize, s: &mut Scratch, out: &mut [f32]) {
    let ge = SSIM_WINDOW_1D[0];
    let gc = SSIM_WINDOW_1D[1];
    let (c1, c2) = (SSIM_C1, SSIM_C2);
    // Horizontal pass: out[c] = ge·in[c−1] + gc·in[c] + ge·in[c+1] (reflected at the borders).
    for r in 0..h {
        let xr = &x[r * w..(r + 1) * w];
        let yr = &y[r * w..(r + 1) * w];
        let hx = &mut s.hx[r * w..(r + 1) * w];
        let hy = &mut s.hy[r * w..(r + 1) * w];
        let hxx = &mut s.hxx[r * w..(r + 1) * w];
        let hyy = &mut s.hyy[r * w..(r + 1) * w];
        let hxy = &mut s.hxy[r * w..(r + 1) * w];
        for c in 0..w {
            let l = reflect(c as isize - 1, w);
            let rr = reflect(c as isize + 1, w);
            let (xl, xc, xrr) = (xr[l] as f64, xr[c] as f64, xr[rr] as f64);
            let (yl, yc, yrr) = (yr[l] as f64, yr[c] as f64, yr[rr] as f64);
            hx[c] = ge * xl + gc * xc + ge * xrr;
            hy[c] = ge * yl + gc * yc + ge * yrr;
            hxx[c] = ge * (xl * xl) + gc * (xc * xc) + ge * (xrr * xrr);
            hyy[c] = ge * (yl * yl) + gc * (yc * yc) + ge * (yrr * yrr);
            hxy[c] = ge * (xl * yl) + gc * (xc * yc) + ge * (xrr * yrr);
        }
    }
    // Vertical pass and the SSIM formula.
    for r in 0..h {
        let up = reflect(r as isize - 1, h) * w;
        let dn = reflect(r as isize + 1, h) * w;
        let me = r * w;
        let orow = &mut out[me..me + w];
        let v = |b: &[f64], c: usize| ge * b[up + c] + gc * b[me + c] + ge * b[dn + c];
        for (c, o) in orow.iter_mut().enumerate() {
            let mx = v(&s.hx, c);
            let my = v(&s.hy, c);
            let sxx = v(&s.hxx, c) - mx * mx;
            let syy = v(&s.hyy, c) - my * my;
            let sxy = v(&s.hxy, c) - mx * my;
            let num = (2.0 * (mx * my) + c1) * (2.0 * sxy + c2);
            let den = (mx * mx + my * my + c1) * (sxx + syy + c2);
            *o = (num / den) as f32;
        }
    }
}
