//! SSIM map (docs/design.md "Losses"): 3×3 Gaussian window (σ = 1.5, normalised), reflect padding by
//! one pixel, `C1 = 0.01²`, `C2 = 0.03²`, per channel.
//!
//! Read [`reference`] first: the formula, one pixel at a time. The window is separable (`g gᵀ`),
//! so each local mean is a weighted sum of three row sums; `σ² = E[x²] − μ²` as in the usual
//! conv2d formulation. Computed in `f64` (`E[x²] − μ²` cancels badly in `f32` on flat patches,
//! up to 1e-5 in the error map), rounded to `f32` once.
//!
//! The public functions run the fast kernel below it, which performs the same operations in the
//! same order: each plane serially, in vertical strips that keep the scratch in L1, each in one
//! pass over its rows (a ring of three horizontally filtered rows), the loops written over
//! fixed-length slices so they vectorise (with AVX2 when the CPU has it). The tests at the end of
//! this file hold it to the reference bit for bit.

use crate::batch::{each1_with, Exec};
use crate::error::{Error, Result};
use crate::shape::{batch_shape, check_min_hw, check_out, fmt_shape, Arg, Array, View};
use crate::simd::with_avx2;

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

/// The reference kernel: docs/design.md's SSIM written as the formula, pixel by pixel, in `f64`,
/// rounded to `f32` once. No SIMD, no scratch, no strips. Only the tests call it (it is the
/// specification they hold the fast kernel to).
#[cfg_attr(not(test), allow(dead_code))]
pub(crate) mod reference {
    use super::{SSIM_C1, SSIM_C2, SSIM_WINDOW_1D};

    /// Reflect padding by one pixel (torch `"reflect"`): index −1 is 1, index `n` is `n − 2`.
    fn reflect(i: isize, n: usize) -> usize {
        if i < 0 {
            1
        } else if i as usize >= n {
            n - 2
        } else {
            i as usize
        }
    }

    /// `g₀ q₀ + g₁ q₁ + g₂ q₂`, left to right: one row (or column) of the window.
    fn window3(q: [f64; 3]) -> f64 {
        let g = SSIM_WINDOW_1D;
        g[0] * q[0] + g[1] * q[1] + g[2] * q[2]
    }

    /// SSIM of one plane `h × w` (`h, w ≥ 2`). The local mean of a quantity `q` (x, y, x², y²,
    /// xy, each formed in `f64`) is `Σᵢ gᵢ (Σⱼ gⱼ q[r + i − 1, c + j − 1])`: the 3×3 window
    /// `g gᵀ`, summed row by row.
    pub(crate) fn ssim_plane(x: &[f32], y: &[f32], h: usize, w: usize) -> Vec<f32> {
        let mut out = vec![0.0f32; h * w];
        for r in 0..h {
            for c in 0..w {
                let mean = |q: &dyn Fn(f64, f64) -> f64| {
                    window3([-1isize, 0, 1].map(|di| {
                        let rr = reflect(r as isize + di, h);
                        window3([-1isize, 0, 1].map(|dj| {
                            let j = rr * w + reflect(c as isize + dj, w);
                            q(x[j] as f64, y[j] as f64)
                        }))
                    }))
                };
                let (mu_x, mu_y) = (mean(&|a, _| a), mean(&|_, b| b));
                let var_x = mean(&|a, _| a * a) - mu_x * mu_x;
                let var_y = mean(&|_, b| b * b) - mu_y * mu_y;
                let cov = mean(&|a, b| a * b) - mu_x * mu_y;
                let num = (2.0 * (mu_x * mu_y) + SSIM_C1) * (2.0 * cov + SSIM_C2);
                let den = (mu_x * mu_x + mu_y * mu_y + SSIM_C1) * (var_x + var_y + SSIM_C2);
                out[r * w + c] = (num / den) as f32;
            }
        }
        out
    }
}

// ---- The fast kernel ----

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
    each1_with(
        exec,
        planes,
        out,
        hw,
        || Scratch::new(h, w),
        |scratch, p, o| {
            ssim_plane(&x.data[p * hw..(p + 1) * hw], &y.data[p * hw..(p + 1) * hw], h, w, scratch, o);
            Ok(())
        },
    )
}

/// Columns per strip: a plane is processed in vertical strips of at most this width, so that the
/// ring of filtered rows (`3 · 5 · STRIP` f64 = 15 KB) stays in the L1 cache. Each output pixel
/// is computed by the same operations whatever the strip width.
const STRIP: usize = 128;

/// Scratch of one plane: for the current strip of `s ≤ STRIP` columns, a ring of three
/// horizontally filtered rows of x, y, x², y², xy (the vertical window), and the unfiltered
/// quantities of the row being filtered.
pub(crate) struct Scratch {
    /// `ring[slot][q][j]`, `q` = x, y, x², y², xy, `j < s`; row `r` lives in slot `r % 3`.
    ring: Vec<f64>,
    /// `prod[q][k]` for columns `c0 − 1 + k`, `k < s + 2`, reflected at the plane borders.
    prod: Vec<f64>,
}

impl Scratch {
    pub fn new(_h: usize, w: usize) -> Self {
        let s = w.min(STRIP);
        Scratch { ring: vec![0.0; 3 * 5 * s], prod: vec![0.0; 5 * (s + 2)] }
    }
}

/// The five quantities of one ring row (`s` each) as separate slices.
#[inline(always)]
fn parts(row: &[f64], s: usize) -> [&[f64]; 5] {
    let row = &row[..5 * s];
    [&row[..s], &row[s..2 * s], &row[2 * s..3 * s], &row[3 * s..4 * s], &row[4 * s..5 * s]]
}

/// Horizontal 3-tap filter of columns `c0 .. c0 + s` of one row of x and y (width `w`) into
/// `out` (5 consecutive rows of `s`): `out[c] = ge·in[c−1] + gc·in[c] + ge·in[c+1]`, reflected at
/// the plane borders (−1 → 1, w → w − 2), for `in` = x, y, x², y², xy (formed once per column in
/// `prod`, in `f64`).
#[inline(always)]
fn filter_row(xr: &[f32], yr: &[f32], w: usize, c0: usize, s: usize, prod: &mut [f64], out: &mut [f64]) {
    let ge = SSIM_WINDOW_1D[0];
    let gc = SSIM_WINDOW_1D[1];
    let (xr, yr) = (&xr[..w], &yr[..w]);
    let n = s + 2;
    {
        let (px, rest) = prod[..5 * n].split_at_mut(n);
        let (py, rest) = rest.split_at_mut(n);
        let (pxx, rest) = rest.split_at_mut(n);
        let (pyy, pxy) = rest.split_at_mut(n);
        let mut put = |k: usize, a: f64, b: f64| {
            px[k] = a;
            py[k] = b;
            pxx[k] = a * a;
            pyy[k] = b * b;
            pxy[k] = a * b;
        };
        // The two edge columns (reflected at the plane borders), then the strip itself.
        let left = if c0 == 0 { 1 } else { c0 - 1 };
        let right = if c0 + s == w { w - 2 } else { c0 + s };
        put(0, xr[left] as f64, yr[left] as f64);
        put(n - 1, xr[right] as f64, yr[right] as f64);
        let (xs, ys) = (&xr[c0..c0 + s], &yr[c0..c0 + s]);
        let (px, py, pxx, pyy, pxy) =
            (&mut px[1..n - 1], &mut py[1..n - 1], &mut pxx[1..n - 1], &mut pyy[1..n - 1], &mut pxy[1..n - 1]);
        for i in 0..s {
            let (a, b) = (xs[i] as f64, ys[i] as f64);
            px[i] = a;
            py[i] = b;
            pxx[i] = a * a;
            pyy[i] = b * b;
            pxy[i] = a * b;
        }
    }
    for (p, o) in prod[..5 * n].chunks_exact(n).zip(out[..5 * s].chunks_exact_mut(s)) {
        // Fixed-length slices, so the loop has no bounds checks and vectorises.
        let (l, c, r) = (&p[..s], &p[1..s + 1], &p[2..s + 2]);
        for i in 0..s {
            o[i] = ge * l[i] + gc * c[i] + ge * r[i];
        }
    }
}

with_avx2! {
    /// SSIM of one plane `h × w` (`h, w ≥ 2`) into `out`, with AVX2 when the CPU has it
    /// (bit-identical either way, see `simd.rs`).
    pub(crate) fn ssim_plane => ssim_plane_body(x: &[f32], y: &[f32], h: usize, w: usize, s: &mut Scratch, out: &mut [f32]);
}

/// [`ssim_plane`], inlined into each instruction-set copy.
#[inline(always)]
pub(crate) fn ssim_plane_body(x: &[f32], y: &[f32], h: usize, w: usize, scratch: &mut Scratch, out: &mut [f32]) {
    assert!(x.len() >= h * w && y.len() >= h * w && out.len() >= h * w);
    assert!(scratch.ring.len() >= 3 * 5 * w.min(STRIP));
    // Strips of equal width (±1), each at most STRIP columns.
    let n_strips = w.div_ceil(STRIP);
    for k in 0..n_strips {
        let (c0, c1) = (k * w / n_strips, (k + 1) * w / n_strips);
        ssim_strip(x, y, h, w, c0, c1 - c0, scratch, out);
    }
}

/// Columns `c0 .. c0 + s` of [`ssim_plane`]: one pass over the rows, filtering row `r + 1`
/// horizontally into the ring, then the vertical filter and the SSIM formula for row `r`.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn ssim_strip(x: &[f32], y: &[f32], h: usize, w: usize, c0: usize, s: usize, scratch: &mut Scratch, out: &mut [f32]) {
    let ge = SSIM_WINDOW_1D[0];
    let gc = SSIM_WINDOW_1D[1];
    let (c1, c2) = (SSIM_C1, SSIM_C2);
    let n = 5 * s;
    let Scratch { ring, prod } = scratch;
    // No closures here: a closure would not inherit the caller's `target_feature`.
    for r in 0..2 {
        let slot = r % 3;
        filter_row(&x[r * w..(r + 1) * w], &y[r * w..(r + 1) * w], w, c0, s, prod, &mut ring[slot * n..(slot + 1) * n]);
    }
    for r in 0..h {
        if r >= 1 && r + 1 < h {
            let (q, slot) = (r + 1, (r + 1) % 3);
            filter_row(
                &x[q * w..(q + 1) * w],
                &y[q * w..(q + 1) * w],
                w,
                c0,
                s,
                prod,
                &mut ring[slot * n..(slot + 1) * n],
            );
        }
        // Rows r − 1, r, r + 1 (reflected) occupy three distinct ring slots.
        let up = if r == 0 { 1 } else { r - 1 };
        let dn = if r + 1 == h { h - 2 } else { r + 1 };
        let (su, sm, sd) = (up % 3, r % 3, dn % 3);
        let [ux, uy, uxx, uyy, uxy] = parts(&ring[su * n..(su + 1) * n], s);
        let [mx_, my_, mxx, myy, mxy] = parts(&ring[sm * n..(sm + 1) * n], s);
        let [dx, dy, dxx, dyy, dxy] = parts(&ring[sd * n..(sd + 1) * n], s);
        let orow = &mut out[r * w + c0..r * w + c0 + s];
        for c in 0..s {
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

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// Uniform values in [0, 1) from a xorshift generator, with a flat patch and one NaN.
    pub(crate) fn plane(h: usize, w: usize, seed: u64) -> Vec<f32> {
        let mut s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        let mut v: Vec<f32> = (0..h * w)
            .map(|_| {
                s ^= s << 13;
                s ^= s >> 7;
                s ^= s << 17;
                (s >> 40) as f32 / (1u64 << 24) as f32
            })
            .collect();
        // A flat 3×3 patch (σ = 0: the cancellation case) and a NaN (propagates to its window).
        for r in 0..h.min(3) {
            for c in 0..w.min(3) {
                v[r * w + c] = 0.5;
            }
        }
        let last = v.len() - 1;
        v[last] = f32::NAN;
        v
    }

    #[test]
    fn dispatched_kernel_is_bit_identical_to_the_baseline_copy() {
        // `ssim_plane` runs the AVX2 copy on a CPU that has AVX2; calling `ssim_plane_body` from
        // this (non-AVX2) test function compiles the baseline copy. Both must perform the same
        // f64 operations (simd.rs), so every output bit must agree, NaN included. Widths cover
        // the border-only row (w = 2), odd remainders of the 2- and 4-lane loops, uneven column
        // strips (w = 129) and W = 416.
        for (k, &(h, w)) in [(2, 2), (3, 5), (7, 3), (5, 17), (9, 31), (4, 129), (12, 416)].iter().enumerate() {
            let (x, y) = (plane(h, w, 2 * k as u64 + 1), plane(h, w, 2 * k as u64 + 2));
            let (mut a, mut b) = (vec![0.0f32; h * w], vec![0.0f32; h * w]);
            ssim_plane(&x, &y, h, w, &mut Scratch::new(h, w), &mut a);
            ssim_plane_body(&x, &y, h, w, &mut Scratch::new(h, w), &mut b);
            let bits = |v: &[f32]| v.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&a), bits(&b), "h = {h}, w = {w}");
            // The inputs do exercise both special cases: the NaN reaches its own pixel, and away
            // from it the flat corner (identical in x and y) has SSIM exactly 1.
            assert!(a[h * w - 1].is_nan());
            if h >= 5 && w >= 5 {
                assert_eq!(a[0], 1.0);
            }
        }
    }
}

/// The fast kernel held to [`reference`]: the same `f64` operations in the same order (the
/// horizontal 3-tap sums, then the vertical ones, then the formula), so the tolerance is zero:
/// every output bit must agree (NaN against NaN), for every thread count, whatever the strip
/// cut (`W` past [`STRIP`] columns).
#[cfg(test)]
mod fast_vs_reference {
    use super::*;
    use crate::testing::{for_each_exec, same_f32};
    use proptest::prelude::*;
    use tests::plane;

    /// `n × c` planes of `h × w` (noise, a flat 3×3 corner, a NaN in the last pixel; `y` is `x`
    /// itself in some planes), through `ssim` and `ssim_into`, against the reference.
    fn assert_fast_is_reference(n: usize, c: usize, h: usize, w: usize, seed: u64) {
        let hw = h * w;
        let x: Vec<f32> = (0..n * c).flat_map(|p| plane(h, w, seed + 2 * p as u64)).collect();
        let y: Vec<f32> = (0..n * c)
            .flat_map(
                |p| if p % 3 == 2 { plane(h, w, seed + 2 * p as u64) } else { plane(h, w, seed + 2 * p as u64 + 1) },
            )
            .collect();
        let want: Vec<f32> = (0..n * c)
            .flat_map(|p| reference::ssim_plane(&x[p * hw..(p + 1) * hw], &y[p * hw..(p + 1) * hw], h, w))
            .collect();
        let shape = [n, c, h, w];
        let (vx, vy) = (View { data: &x, shape: &shape }, View { data: &y, shape: &shape });
        for_each_exec(|exec| {
            let got = ssim(vx, vy, exec).unwrap();
            let mut got_into = vec![f32::NAN; n * c * hw];
            ssim_into(vx, vy, &mut got_into, exec).unwrap();
            for got in [&got.data, &got_into] {
                let bad = got.iter().zip(&want).position(|(g, r)| !same_f32(*g, *r));
                assert!(bad.is_none(), "{exec:?}, {n}×{c}×{h}×{w}, element {bad:?}: fast ≠ reference");
            }
        });
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 32, ..ProptestConfig::default() })]

        /// Random sizes from the 2×2 minimum (every pixel a border) to three column strips.
        #[test]
        fn fast_kernel_is_the_reference_bit_for_bit(
            n in 1usize..3, c in 1usize..4, h in 2usize..12, w in 2usize..300, seed in 0u64..1_000_000,
        ) {
            assert_fast_is_reference(n, c, h, w, seed);
        }
    }

    /// The edges of the strip cut and of the vector loops: exactly one and two strips, one
    /// column past, and the training width.
    #[test]
    fn fast_kernel_is_the_reference_at_strip_edges() {
        for (k, w) in [2, 3, 4, 5, STRIP - 1, STRIP, STRIP + 1, 2 * STRIP, 2 * STRIP + 1, 416].into_iter().enumerate() {
            assert_fast_is_reference(1, 1, 5, w, 100 + k as u64);
        }
    }
}
