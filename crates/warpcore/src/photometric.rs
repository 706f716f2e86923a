//! Photometric error (docs/design.md "Losses"): mean over channels of
//! `α · clamp((1 − SSIM)/2, 0, 1) + (1 − α) · |x − y|`, `α = 0.85` (the paper's code, like
//! Monodepth).
//!
//! Read [`reference`] first: the formula over the reference SSIM. The public functions run the
//! fast kernel (the fast SSIM with reused scratch, AVX2 when the CPU has it), held to the
//! reference bit for bit by the tests at the end of this file.

use crate::batch::{each1_with, Exec};
use crate::error::{Error, Result};
use crate::shape::{check_out, Array, View};
use crate::simd::with_avx2;
use crate::ssim::{check as ssim_check, ssim_plane_body, Scratch};

/// The reference kernel: the photometric error written as the formula, over
/// [`ssim::reference`](crate::ssim::reference): per pixel, `d = clamp((1 − SSIM)/2, 0, 1)` and
/// `|x − y|` in `f32` (from the `f32` SSIM map and inputs), the weighted channel terms summed in
/// `f64` in channel order, divided by `C`, rounded to `f32` once. Only the tests call it.
#[cfg_attr(not(test), allow(dead_code))]
pub(crate) mod reference {
    use crate::ssim::reference::ssim_plane;

    /// One sample `x, y (C, H, W)` → error map `(H, W)`.
    pub(crate) fn photometric_error_sample(
        x: &[f32],
        y: &[f32],
        (c, h, w): (usize, usize, usize),
        ssim_weight: f32,
    ) -> Vec<f32> {
        let hw = h * w;
        let alpha = ssim_weight as f64;
        let mut sum = vec![0.0f64; hw];
        for ch in 0..c {
            let (xc, yc) = (&x[ch * hw..(ch + 1) * hw], &y[ch * hw..(ch + 1) * hw]);
            let ssim = ssim_plane(xc, yc, h, w);
            for i in 0..hw {
                let dssim = ((1.0 - ssim[i]) / 2.0).clamp(0.0, 1.0) as f64;
                let l1 = (xc[i] - yc[i]).abs() as f64;
                sum[i] += alpha * dssim + (1.0 - alpha) * l1;
            }
        }
        sum.iter().map(|&s| (s / c as f64) as f32).collect()
    }
}

// ---- The fast kernel ----

/// Default weight `α` of the SSIM term.
pub const SSIM_WEIGHT: f32 = 0.85;

/// Photometric error of `x` and `y` (same shape `(…, C, H, W)`) → `(…, H, W)`.
pub fn photometric_error(x: View<'_>, y: View<'_>, ssim_weight: f32, exec: Exec) -> Result<Array<f32>> {
    let shape = ssim_check(x, y)?;
    let out_shape = out_shape(&shape);
    let mut out = Array::filled(out_shape, 0.0f32);
    photometric_error_into(x, y, ssim_weight, &mut out.data, exec)?;
    Ok(out)
}

fn out_shape(shape: &[usize]) -> Vec<usize> {
    let nd = shape.len();
    let mut s = shape[..nd - 3].to_vec();
    s.extend_from_slice(&shape[nd - 2..]);
    s
}

pub(crate) fn check_weight(ssim_weight: f32) -> Result<()> {
    if !(0.0..=1.0).contains(&ssim_weight) {
        return Err(Error::InvalidValue {
            what: "ssim_weight".to_string(),
            value: ssim_weight.to_string(),
            why: "must lie in [0, 1]".to_string(),
        });
    }
    Ok(())
}

/// [`photometric_error`] into a caller buffer `(…, H, W)`.
pub fn photometric_error_into(x: View<'_>, y: View<'_>, ssim_weight: f32, out: &mut [f32], exec: Exec) -> Result<()> {
    check_weight(ssim_weight)?;
    let shape = ssim_check(x, y)?;
    check_out("photometric_error", out, &out_shape(&shape))?;
    let nd = shape.len();
    let (c, h, w) = (shape[nd - 3], shape[nd - 2], shape[nd - 1]);
    let n = out.len() / (h * w);
    let len = c * h * w;
    each1_with(
        exec,
        n,
        out,
        h * w,
        || Photometric::new(c, h, w),
        |pe, b, o| {
            pe.error(&x.data[b * len..(b + 1) * len], &y.data[b * len..(b + 1) * len], ssim_weight, o);
            Ok(())
        },
    )
}

/// Reusable buffers for the photometric error of one `(C, H, W)` sample.
pub(crate) struct Photometric {
    c: usize,
    h: usize,
    w: usize,
    scratch: Scratch,
    ssim: Vec<f32>,
    acc: Vec<f64>,
}

impl Photometric {
    pub fn new(c: usize, h: usize, w: usize) -> Self {
        Photometric { c, h, w, scratch: Scratch::new(h, w), ssim: vec![0.0; h * w], acc: vec![0.0; h * w] }
    }

    /// Error map `(H, W)` of one sample; channel terms summed in `f64`, then divided by `C`.
    pub fn error(&mut self, x: &[f32], y: &[f32], ssim_weight: f32, out: &mut [f32]) {
        let Photometric { c, h, w, scratch, ssim, acc } = self;
        sample_error(x, y, ssim_weight, [*c, *h, *w], scratch, ssim, acc, out);
    }
}

with_avx2! {
    /// [`Photometric::error`] with AVX2 when the CPU has it (bit-identical either way).
    #[allow(clippy::too_many_arguments)]
    fn sample_error => sample_error_body(
        x: &[f32],
        y: &[f32],
        ssim_weight: f32,
        chw: [usize; 3],
        scratch: &mut Scratch,
        ssim: &mut [f32],
        acc: &mut [f64],
        out: &mut [f32],
    );
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn sample_error_body(
    x: &[f32],
    y: &[f32],
    ssim_weight: f32,
    [c, h, w]: [usize; 3],
    scratch: &mut Scratch,
    ssim: &mut [f32],
    acc: &mut [f64],
    out: &mut [f32],
) {
    let hw = h * w;
    let a = ssim_weight as f64;
    let (ssim, acc, out) = (&mut ssim[..hw], &mut acc[..hw], &mut out[..hw]);
    acc.fill(0.0);
    for ch in 0..c {
        let (xc, yc) = (&x[ch * hw..(ch + 1) * hw], &y[ch * hw..(ch + 1) * hw]);
        ssim_plane_body(xc, yc, h, w, scratch, ssim);
        for i in 0..hw {
            let d = ((1.0 - ssim[i]) / 2.0).clamp(0.0, 1.0) as f64;
            let l1 = (xc[i] - yc[i]).abs() as f64;
            acc[i] += a * d + (1.0 - a) * l1;
        }
    }
    let n_channels = c as f64;
    for i in 0..hw {
        out[i] = (acc[i] / n_channels) as f32;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ssim::tests::plane;

    #[test]
    fn dispatched_error_is_bit_identical_to_the_baseline_copy() {
        // As for SSIM (ssim.rs): `Photometric::error` runs the AVX2 copy where the CPU has it,
        // `sample_error_body` called here is the baseline copy; same operations, same bits.
        for &(c, h, w) in &[(1, 2, 2), (3, 5, 17), (2, 12, 416)] {
            let x: Vec<f32> = (0..c).flat_map(|k| plane(h, w, 10 + k as u64)).collect();
            let y: Vec<f32> = (0..c).flat_map(|k| plane(h, w, 20 + k as u64)).collect();
            let (mut a, mut b) = (vec![0.0f32; h * w], vec![0.0f32; h * w]);
            Photometric::new(c, h, w).error(&x, &y, 0.85, &mut a);
            let (mut s, mut ss, mut acc) = (Scratch::new(h, w), vec![0.0; h * w], vec![0.0; h * w]);
            sample_error_body(&x, &y, 0.85, [c, h, w], &mut s, &mut ss, &mut acc, &mut b);
            let bits = |v: &[f32]| v.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&a), bits(&b), "c = {c}, h = {h}, w = {w}");
            assert!(a[h * w - 1].is_nan());
        }
    }
}

/// The fast kernel held to [`reference`] bit for bit (the same operations in the same order,
/// over SSIM kernels that agree bit for bit, see `ssim.rs`), for every thread count.
#[cfg(test)]
mod fast_vs_reference {
    use super::*;
    use crate::ssim::tests::plane;
    use crate::testing::{for_each_exec, same_f32};
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]

        #[test]
        fn fast_kernel_is_the_reference_bit_for_bit(
            n in 1usize..3, c in 1usize..4, h in 2usize..10, w in 2usize..200, seed in 0u64..1_000_000,
            ssim_weight in prop_oneof![Just(0.0f32), Just(SSIM_WEIGHT), Just(1.0), 0.0f32..1.0],
        ) {
            let (chw, hw) = ((c, h, w), h * w);
            let x: Vec<f32> = (0..n * c).flat_map(|p| plane(h, w, seed + 2 * p as u64)).collect();
            let y: Vec<f32> = (0..n * c).flat_map(|p| plane(h, w, seed + 2 * p as u64 + 1)).collect();
            let want: Vec<f32> = (0..n)
                .flat_map(|b| reference::photometric_error_sample(&x[b * c * hw..(b + 1) * c * hw], &y[b * c * hw..(b + 1) * c * hw], chw, ssim_weight))
                .collect();
            let shape = [n, c, h, w];
            let (vx, vy) = (View { data: &x, shape: &shape }, View { data: &y, shape: &shape });
            for_each_exec(|exec| {
                let got = photometric_error(vx, vy, ssim_weight, exec).unwrap();
                let mut got_into = vec![f32::NAN; n * hw];
                photometric_error_into(vx, vy, ssim_weight, &mut got_into, exec).unwrap();
                for got in [&got.data, &got_into] {
                    let bad = got.iter().zip(&want).position(|(g, r)| !same_f32(*g, *r));
                    assert!(bad.is_none(), "{exec:?}, {n}×{c}×{h}×{w}, element {bad:?}: fast ≠ reference");
                }
            });
        }
    }
}
