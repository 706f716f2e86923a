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

/// Horizontally filtered rows of x, y, x², y², xy: a ring of three rows (the vertical window),
/// so a plane is filtered in one pass with ~50 KB of scratch for W = 416.
pub(crate) struct Scratch {
    w: usize,
    /// `ring[slot][q]`, `q` = x, y, x², y², xy; row `r` lives in slot `r % 3`.
    ring: Vec<f64>,
}

impl Scratch {
    pub fn new(_h: usize, w: usize) -> Self {
        Scratch { w, ring: vec![0.0; 3 * 5 * w] }
    }

    fn row_mut(&mut self, r: usize) -> &mut [f64] {
        let n = 5 * self.w;
        let slot = r % 3;
        &mut self.ring[slot * n..(slot + 1) * n]
    }

    fn row(&self, r: usize) -> &[f64] {
        let n = 5 * self.w;
        let slot = r % 3;
        &self.ring[slot * n..(slot + 1) * n]
    }
}

/// Horizontal 3-tap filter of one row of x and y into `out` (5 consecutive rows of `w`):
/// `out[c] = ge·in[c−1] + gc·in[c] + ge·in[c+1]`, reflected at both ends.
fn filter_row(xr: &[f32], yr: &[f32], w: usize, out: &mut [f64]) {
    let ge = SSIM_WINDOW_1D[0];
    let gc = SSIM_WINDOW_1D[1];
    let (hx, rest) = out.split_at_mut(w);
    let (hy, rest) = rest.split_at_mut(w);
    let (hxx, rest) = rest.split_at_mut(w);
    let (hyy, hxy) = rest.split_at_mut(w);
    let tap = |l: usize, c: usize, r: usize| {
        let (xl, xc, xrr) = (xr[l] as f64, xr[c] as f64, xr[r] as f64);
        let (yl, yc, yrr) = (yr[l] as f64, yr[c] as f64, yr[r] as f64);
        [
            ge * xl + gc * xc + ge * xrr,
            ge * yl + gc * yc + ge * yrr,
            ge * (xl * xl) + gc * (xc * xc) + ge * (xrr * xrr),
            ge * (yl * yl) + gc * (yc * yc) + ge * (yrr * yrr),
            ge * (xl * yl) + gc * (xc * yc) + ge * (xrr * yrr),
        ]
    };
    let mut put = |c: usize, v: [f64; 5]| {
        hx[c] = v[0];
        hy[c] = v[1];
        hxx[c] = v[2];
        hyy[c] = v[3];
        hxy[c] = v[4];
    };
    // Borders: reflect (−1 → 1, w → w − 2).
    put(0, tap(1, 0, 1));
    put(w - 1, tap(w - 2, w - 1, w - 2));
    // Interior as fixed-length slices, so the loop has no bounds checks and vectorises.
    let m = w - 2;
    let (xl, xc, xrr) = (&xr[..m], &xr[1..m + 1], &xr[2..]);
    let (yl, yc, yrr) = (&yr[..m], &yr[1..m + 1], &yr[2..]);
    let (ox, oy, oxx, oyy, oxy) = (&mut hx[1..m + 1], &mut hy[1..m + 1], &mut hxx[1..m + 1], &mut hyy[1..m + 1], &mut hxy[1..m + 1]);
    for i in 0..m {
        let (a0, a1, a2) = (xl[i] as f64, xc[i] as f64, xrr[i] as f64);
        let (b0, b1, b2) = (yl[i] as f64, yc[i] as f64, yrr[i] as f64);
        ox[i] = ge * a0 + gc * a1 + ge * a2;
        oy[i] = ge * b0 + gc * b1 + ge * b2;
        oxx[i] = ge * (a0 * a0) + gc * (a1 * a1) + ge * (a2 * a2);
        oyy[i] = ge * (b0 * b0) + gc * (b1 * b1) + ge * (b2 * b2);
        oxy[i] = ge * (a0 * b0) + gc * (a1 * b1) + ge * (a2 * b2);
    }
}

/// Quantity `k` of a filtered ring row.
#[inline(always)]
fn part(row: &[f64], k: usize, w: usize) -> &[f64] {
    &row[k * w..(k + 1) * w]
}

/// SSIM of one plane `h × w` (`h, w ≥ 2`).
pub(crate) fn ssim_plane(x: &[f32], y: &[f32], h: usize, w: usize, s: &mut Scratch, out: &mut [f32]) {
    let ge = SSIM_WINDOW_1D[0];
    let gc = SSIM_WINDOW_1D[1];
    let (c1, c2) = (SSIM_C1, SSIM_C2);
    let filter = |s: &mut Scratch, r: usize| filter_row(&x[r * w..(r + 1) * w], &y[r * w..(r + 1) * w], w, s.row_mut(r));
    filter(s, 0);
    filter(s, 1);
    for r in 0..h {
        if r >= 1 && r + 1 < h {
            filter(s, r + 1);
        }
        // Rows r − 1, r, r + 1 (reflected) occupy three distinct ring slots.
        let up = if r == 0 { 1 } else { r - 1 };
        let dn = if r + 1 == h { h - 2 } else { r + 1 };
        let (ru, rm, rd) = (s.row(up), s.row(r), s.row(dn));
        let orow = &mut out[r * w..(r + 1) * w];
        let (ux, mx_, dx) = (part(ru, 0, w), part(rm, 0, w), part(rd, 0, w));
        let (uy, my_, dy) = (part(ru, 1, w), part(rm, 1, w), part(rd, 1, w));
        let (uxx, mxx, dxx) = (part(ru, 2, w), part(rm, 2, w), part(rd, 2, w));
        let (uyy, myy, dyy) = (part(ru, 3, w), part(rm, 3, w), part(rd, 3, w));
        let (uxy, mxy, dxy) = (part(ru, 4, w), part(rm, 4, w), part(rd, 4, w));
        for c in 0..w {
            let mx = ge * ux[c] + gc * mx_[c] + ge * dx[c];
            let my = ge * uy[c] + gc * my_[c] + ge * dy[c];
            let sxx = (ge * uxx[c] + gc * mxx[c] + ge * dxx[c]) - mx * mx;
            let syy = (ge * uyy[c] + gc * myy[c] + ge * dyy[c]) - my * my;
            let sxy = (ge * uxy[c] + gc * mxy[c] + ge * dxy[c]) - mx * my;
            let num = (2.0 * (mx * my) + c1) * (2.0 * sxy + c2);
            let den = (mx * mx + my * my + c1) * (sxx + syy + c2);
            orow[c] = (num / den) as f32;
        }
    }
}
