//! The supervised ceiling (beyond the paper, `docs/recipes.md` "Supervised ceiling"): the depth
//! net trained on the true depth with the scale-invariant log loss of Eigen et al. (2014), λ = 1.
//!
//! For one sample, with `g = ln(pred) − ln(gt)` over the valid pixels
//! (`GT_MIN_DEPTH < gt < GT_MAX_DEPTH`, the evaluation protocol's range), `n` of them:
//!
//! ```text
//! silog = mean(g²) − (mean g)² = mean((g − ḡ)²)        0 when n = 0
//! ```
//!
//! the variance of the log ratio. Multiplying `pred` by any `k > 0` adds `ln k` to every `g` and
//! leaves the variance unchanged: the loss asks for depth up to one global scale, which is what a
//! median-scaled evaluation measures. It is computed in the centred form (two passes, `f64`,
//! raster order), which equals the first form exactly in real arithmetic and, unlike it, cannot
//! cancel to a negative number.
//!
//! The objective ([`supervised_objective`]) applies it to each scale's depth as the prediction
//! uses it (docs/design.md "Objective"): `D_s = disp_s / mean(disp_s)`, `Z_s = upsample(1 / D_s)`
//! (bilinear, `align_corners=False`, to the size of `gt`), and sums over the three scales.

use crate::batch::{each1, Exec};
use crate::error::{Error, Result};
use crate::objective::NUM_SCALES;
use crate::shape::{batch_shape, check_same, fmt_shape, Arg, Array, View};
use crate::torch_resize::{normalize_one, resize_one};

/// Smallest valid true depth (metres, exclusive): the evaluation protocol's `1e-3 < gt`
/// (`specs/kitti-eval.md`, Eigen split).
pub const GT_MIN_DEPTH: f64 = 1e-3;
/// Largest valid true depth (metres, exclusive): the evaluation protocol's `gt < 80`.
pub const GT_MAX_DEPTH: f64 = 80.0;
/// Names of the supervised terms, in the order of [`SupervisedTerms::entries`].
pub const SUPERVISED_TERMS: [&str; 2] = ["total", "silog"];

/// Whether a true depth value takes part in the loss.
fn is_valid_gt(gt: f32) -> bool {
    let g = gt as f64;
    g > GT_MIN_DEPTH && g < GT_MAX_DEPTH
}

/// Scale-invariant log loss of one `(H, W)` sample; `b` names the sample in errors.
fn silog_sample(pred: &[f32], gt: &[f32], what: &str, b: usize) -> Result<f64> {
    let mut n = 0usize;
    let mut sum = 0.0f64;
    for (i, (&p, &t)) in pred.iter().zip(gt).enumerate() {
        if !is_valid_gt(t) {
            continue;
        }
        if p <= 0.0 {
            return Err(Error::InvalidValue {
                what: format!("{what} (sample {b}, pixel {i})"),
                value: p.to_string(),
                why: "predicted depth must be > 0 where the true depth is valid (its log is taken)".to_string(),
            });
        }
        sum += (p as f64).ln() - (t as f64).ln();
        n += 1;
    }
    if n == 0 {
        return Ok(0.0);
    }
    let mean = sum / n as f64;
    let mut var = 0.0f64;
    for (&p, &t) in pred.iter().zip(gt) {
        if is_valid_gt(t) {
            let d = (p as f64).ln() - (t as f64).ln() - mean;
            var += d * d;
        }
    }
    Ok(var / n as f64)
}

/// Scale-invariant log loss of `depth_pred (…, H, W)` against `depth_gt (…, H, W)` → one `f64`
/// per sample, shape `(…)` (module docs). Either argument may be shared by every sample (no
/// leading dims). Fails when a predicted depth at a valid pixel is `≤ 0`; NaN propagates.
pub fn scale_invariant_log_loss(depth_pred: View<'_>, depth_gt: View<'_>, exec: Exec) -> Result<Array<f64>> {
    let pred = Arg::new("depth_pred", depth_pred, vec![None, None], "H, W");
    let gt = Arg::new("depth_gt", depth_gt, vec![None, None], "H, W");
    let batch = batch_shape(&[&pred, &gt])?;
    check_same(&gt, 0, pred.core_dims(), &pred, "H, W")?;
    let mut out = Array::filled(batch, 0.0f64);
    let n = out.data.len();
    each1(exec, n, &mut out.data, 1, |b, o| {
        o[0] = silog_sample(pred.sample(b), gt.sample(b), "depth_pred", b)?;
        Ok(())
    })?;
    Ok(out)
}

/// The supervised loss of each scale; `total` is their sum.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SupervisedTerms {
    /// `silog(Z_s, gt)` per scale, full resolution first.
    pub scales: [f64; NUM_SCALES],
}

impl SupervisedTerms {
    /// `(name, value)` pairs: `total`, `silog` (both the sum over scales), then `<term>/<s>` for
    /// both terms and every scale (`total/s == silog/s`: the objective has one term).
    pub fn entries(&self) -> Vec<(String, f64)> {
        let sum: f64 = self.scales.iter().sum();
        let mut out: Vec<(String, f64)> = SUPERVISED_TERMS.iter().map(|n| (n.to_string(), sum)).collect();
        for name in SUPERVISED_TERMS {
            for (s, v) in self.scales.iter().enumerate() {
                out.push((format!("{name}/{s}"), *v));
            }
        }
        out
    }
}

/// The supervised objective of one sample: raw disparities `(H, W)`, `(H/2, W/2)`, `(H/4, W/4)`
/// and the true depth `(H, W)`, H and W divisible by 4. `exec` only decides whether the three
/// scales run in parallel (the result is the same either way).
pub fn supervised_objective(disps: [View<'_>; 3], depth_gt: View<'_>, exec: Exec) -> Result<SupervisedTerms> {
    crate::shape::check_len("depth_gt", depth_gt)?;
    if depth_gt.shape.len() != 2 {
        return Err(Error::ShapeMismatch {
            what: "depth_gt must have shape (H, W)".to_string(),
            expected: "(H, W)".to_string(),
            got: fmt_shape(depth_gt.shape),
        });
    }
    let (h, w) = (depth_gt.shape[0], depth_gt.shape[1]);
    if h % 4 != 0 || w % 4 != 0 || h == 0 || w == 0 {
        return Err(Error::TooSmall {
            what: "depth_gt".to_string(),
            got: fmt_shape(depth_gt.shape),
            why: "H and W must be positive and divisible by 4 (three scales)".to_string(),
        });
    }
    for (s, d) in disps.iter().enumerate() {
        crate::shape::check_len(&format!("disps[{s}]"), *d)?;
        let expected = [h >> s, w >> s];
        if d.shape != expected {
            return Err(Error::ShapeMismatch {
                what: format!("disps[{s}] must have shape (H/2^s, W/2^s) for depth_gt {}", fmt_shape(depth_gt.shape)),
                expected: fmt_shape(&expected),
                got: fmt_shape(d.shape),
            });
        }
    }
    let run = |s: usize| scale_loss(disps[s], depth_gt.data, s, h, w);
    let scales = match exec {
        Exec::Serial => [run(0)?, run(1)?, run(2)?],
        Exec::Parallel => {
            let (a, (b, c)) = rayon::join(|| run(0), || rayon::join(|| run(1), || run(2)));
            [a?, b?, c?]
        }
    };
    Ok(SupervisedTerms { scales })
}

/// `silog(upsample(1 / (disp_s / mean(disp_s))), gt)` of scale `s`.
fn scale_loss(disp: View<'_>, gt: &[f32], s: usize, h: usize, w: usize) -> Result<f64> {
    let (hs, ws) = (h >> s, w >> s);
    let mut disp_norm = vec![0.0f32; hs * ws];
    normalize_one(disp.data, &mut disp_norm, s).map_err(|e| match e {
        Error::InvalidValue { value, why, .. } => Error::InvalidValue { what: format!("disps[{s}]"), value, why },
        other => other,
    })?;
    let inv_depth: Vec<f32> = disp_norm.iter().map(|&d| 1.0 / d).collect();
    let mut depth = vec![0.0f32; h * w];
    resize_one(&inv_depth, hs, ws, h, w, &mut depth);
    silog_sample(&depth, gt, &format!("depth of disps[{s}]"), 0)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn view<'a>(data: &'a [f32], shape: &'a [usize]) -> View<'a> {
        View { data, shape }
    }

    /// Deterministic values in `[lo, hi)` (a small LCG; the tests need variety, not quality).
    fn values(n: usize, seed: u64, lo: f32, hi: f32) -> Vec<f32> {
        let mut x = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (0..n)
            .map(|_| {
                x = x.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                lo + (hi - lo) * ((x >> 40) as f32 / (1u64 << 24) as f32)
            })
            .collect()
    }

    #[test]
    fn equals_the_variance_of_the_log_ratio_written_out() {
        // Two valid pixels with log ratios a = ln 2 and b = −ln 2 (pred 2, gt 1; pred 1, gt 2):
        // mean 0, so mean(g²) − (mean g)² = ln²2; the third pixel (gt 0 = no data) and the fourth
        // (gt 80, the protocol's exclusive upper bound) do not count.
        let pred = [2.0f32, 1.0, 7.0, 3.0];
        let gt = [1.0f32, 2.0, 0.0, 80.0];
        let out = scale_invariant_log_loss(view(&pred, &[2, 2]), view(&gt, &[2, 2]), Exec::Serial).unwrap();
        assert!(out.shape.is_empty());
        let ln2 = 2.0f64.ln();
        assert!((out.data[0] - ln2 * ln2).abs() < 1e-15, "{}", out.data[0]);
    }

    #[test]
    fn a_global_scale_of_the_prediction_changes_nothing() {
        // silog(k·pred) = silog(pred): every g moves by ln k, the variance does not. Powers of two
        // keep k·pred exact in f32, so the f64 results agree to the rounding of the logs.
        let (h, w) = (6, 9);
        let pred = values(h * w, 1, 0.5, 30.0);
        let gt = values(h * w, 2, 0.0, 90.0); // some invalid above 80, some near 0
        let base = scale_invariant_log_loss(view(&pred, &[h, w]), view(&gt, &[h, w]), Exec::Serial).unwrap();
        for k in [0.25f32, 0.5, 2.0, 1024.0] {
            let scaled: Vec<f32> = pred.iter().map(|p| p * k).collect();
            let out = scale_invariant_log_loss(view(&scaled, &[h, w]), view(&gt, &[h, w]), Exec::Serial).unwrap();
            assert!((out.data[0] - base.data[0]).abs() < 1e-12, "k = {k}: {} vs {}", out.data[0], base.data[0]);
        }
        assert!(base.data[0] > 0.01);
    }

    #[test]
    fn the_true_depth_times_a_scale_scores_zero_and_no_valid_pixel_scores_zero() {
        // pred = 4·gt (exact in f32) gives g = ln 4 everywhere: variance 0 (to f64 rounding). A sample whose gt is
        // all invalid (0 or ≥ 80) has nothing to average: 0 by definition, not NaN.
        let gt = values(20, 3, 1.0, 60.0);
        let pred: Vec<f32> = gt.iter().map(|g| 4.0 * g).collect();
        let empty = [0.0f32, 80.0, 100.0, 0.0005].repeat(5);
        let pred2 = [pred.clone(), pred.clone()].concat();
        let gt2 = [gt.clone(), empty].concat();
        let out = scale_invariant_log_loss(view(&pred2, &[2, 4, 5]), view(&gt2, &[2, 4, 5]), Exec::Serial).unwrap();
        assert_eq!(out.shape, vec![2]);
        assert!(out.data[0].abs() < 1e-12, "{}", out.data[0]);
        assert_eq!(out.data[1], 0.0);
    }

    #[test]
    fn batches_and_a_shared_gt_give_the_per_sample_values() {
        let (b, h, w) = (3, 4, 5);
        let pred = values(b * h * w, 4, 0.2, 20.0);
        let gt = values(h * w, 5, 0.5, 50.0);
        for exec in [Exec::Serial, Exec::Parallel] {
            let out = scale_invariant_log_loss(view(&pred, &[b, h, w]), view(&gt, &[h, w]), exec).unwrap();
            assert_eq!(out.shape, vec![b]);
            for i in 0..b {
                let one = &pred[i * h * w..(i + 1) * h * w];
                let r = scale_invariant_log_loss(view(one, &[h, w]), view(&gt, &[h, w]), exec).unwrap();
                assert_eq!(out.data[i], r.data[0]);
            }
        }
    }

    #[test]
    fn bad_shapes_and_non_positive_depths_are_refused_by_name() {
        let a = [1.0f32; 12];
        let e = scale_invariant_log_loss(view(&a, &[3, 4]), view(&a, &[4, 3]), Exec::Serial).unwrap_err();
        assert!(matches!(e, Error::ShapeMismatch { .. }) && e.to_string().contains("depth_gt"), "{e}");
        let e = scale_invariant_log_loss(view(&a, &[12]), view(&a, &[12]), Exec::Serial).unwrap_err();
        assert!(matches!(e, Error::ShapeMismatch { .. }), "{e}");
        let mut p = [1.0f32; 12];
        p[5] = 0.0;
        let e = scale_invariant_log_loss(view(&p, &[3, 4]), view(&a, &[3, 4]), Exec::Serial).unwrap_err();
        assert!(matches!(e, Error::InvalidValue { .. }) && e.to_string().contains("pixel 5"), "{e}");
        // A non-positive prediction where the truth is invalid is never read.
        let mut g = a;
        g[5] = 0.0;
        assert!(scale_invariant_log_loss(view(&p, &[3, 4]), view(&g, &[3, 4]), Exec::Serial).is_ok());
    }

    #[test]
    fn the_objective_is_the_loss_of_each_scales_fused_depth_summed() {
        // Scale s by hand: normalise, invert, upsample with the crate's resize, then the loss.
        let (h, w) = (8, 12);
        let disps: Vec<Vec<f32>> = (0..3).map(|s| values((h >> s) * (w >> s), 10 + s as u64, 0.1, 2.0)).collect();
        let shapes: Vec<[usize; 2]> = (0..3).map(|s| [h >> s, w >> s]).collect();
        let gt = values(h * w, 20, 0.0, 85.0);
        let views = [0, 1, 2].map(|s| view(&disps[s], &shapes[s]));
        let terms = supervised_objective(views, view(&gt, &[h, w]), Exec::Parallel).unwrap();
        for s in 0..3 {
            let norm = crate::mean_normalize(views[s], Exec::Serial).unwrap();
            let inv: Vec<f32> = norm.data.iter().map(|d| 1.0 / d).collect();
            let z = crate::resize_bilinear(view(&inv, &shapes[s]), h, w, Exec::Serial).unwrap();
            let want = scale_invariant_log_loss(view(&z.data, &[h, w]), view(&gt, &[h, w]), Exec::Serial).unwrap();
            assert_eq!(terms.scales[s], want.data[0], "scale {s}");
        }
        let entries = terms.entries();
        let get = |k: &str| entries.iter().find(|(n, _)| n == k).map(|(_, v)| *v).unwrap();
        assert_eq!(get("total"), terms.scales.iter().sum::<f64>());
        assert_eq!((get("silog/1"), get("total/2")), (terms.scales[1], terms.scales[2]));
        assert_eq!(supervised_objective(views, view(&gt, &[h, w]), Exec::Serial).unwrap(), terms);
    }

    #[test]
    fn the_objective_checks_its_shapes() {
        let gt = [1.0f32; 8 * 12];
        let d0 = [1.0f32; 8 * 12];
        let d1 = [1.0f32; 4 * 6];
        let d2 = [1.0f32; 2 * 3];
        let ok = [view(&d0, &[8, 12]), view(&d1, &[4, 6]), view(&d2, &[2, 3])];
        assert!(supervised_objective(ok, view(&gt, &[8, 12]), Exec::Serial).is_ok());
        let bad = [view(&d0, &[8, 12]), view(&d1, &[4, 6]), view(&d1, &[4, 6])];
        let e = supervised_objective(bad, view(&gt, &[8, 12]), Exec::Serial).unwrap_err();
        assert!(e.to_string().contains("disps[2]"), "{e}");
        let e = supervised_objective(ok, view(&gt[..90], &[6, 15]), Exec::Serial).unwrap_err();
        assert!(matches!(e, Error::TooSmall { .. }), "{e}");
        let zero = [0.0f32; 4 * 6];
        let z = [view(&d0, &[8, 12]), view(&zero, &[4, 6]), view(&d2, &[2, 3])];
        let e = supervised_objective(z, view(&gt, &[8, 12]), Exec::Serial).unwrap_err();
        assert!(e.to_string().contains("disps[1]"), "{e}");
    }
}
