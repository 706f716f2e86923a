//! SSIM, photometric error, smoothness, resizing, normalisation and the objective on inputs
//! whose answer is known exactly.

mod common;
use common::{k_for, noise, view};
use warpcore::{
    group_smoothness, mean_normalize, objective, photometric_error, resize_bilinear, smoothness, sqrt_sparsity, ssim,
    Error, Exec, ObjectiveInput, Reduction, TauForm, TauSmoothness, TauSparsity, SSIM_C1, SSIM_C2, SSIM_WINDOW_1D,
};

#[test]
fn the_window_is_the_normalised_gaussian_of_sigma_one_and_a_half() {
    // 1-D taps exp(−k²/(2·1.5²)) for k = −1, 0, 1, normalised; docs/design.md gives the 2-D values
    // to four decimals: centre 0.1478, edge 0.1183, corner 0.0947.
    let e = (-1.0f64 / 4.5).exp();
    let s = 1.0 + 2.0 * e;
    assert!((SSIM_WINDOW_1D[0] - e / s).abs() < 1e-15 && (SSIM_WINDOW_1D[1] - 1.0 / s).abs() < 1e-15);
    let (g0, g1) = (SSIM_WINDOW_1D[0], SSIM_WINDOW_1D[1]);
    assert_eq!(format!("{:.4}", g1 * g1), "0.1478");
    assert_eq!(format!("{:.4}", g1 * g0), "0.1183");
    assert_eq!(format!("{:.4}", g0 * g0), "0.0947");
    assert!((g0 * 2.0 + g1 - 1.0).abs() < 1e-15);
}

#[test]
fn ssim_of_an_image_with_itself_is_exactly_one() {
    // x = y makes numerator and denominator the same floating-point expression (2ab = a² + a²
    // exactly), so the ratio is 1.0 bit for bit.
    let x = noise(2 * 3 * 9 * 11, 7, 0.0, 1.0);
    let m = ssim(view(&x, &[2, 3, 9, 11]), view(&x, &[2, 3, 9, 11]), Exec::Serial).unwrap();
    assert!(m.data.iter().all(|&v| v == 1.0));
}

/// SSIM restated in the test: direct 3×3 window with reflect indices, all in f64.
fn ssim_reference(x: &[f32], y: &[f32], h: usize, w: usize) -> Vec<f64> {
    let g = SSIM_WINDOW_1D;
    let refl = |i: isize, n: usize| -> usize {
        if i < 0 {
            1
        } else if i as usize >= n {
            n - 2
        } else {
            i as usize
        }
    };
    let mut out = vec![0.0; h * w];
    for r in 0..h {
        for c in 0..w {
            let (mut mx, mut my, mut xx, mut yy, mut xy) = (0.0, 0.0, 0.0, 0.0, 0.0);
            for dr in -1isize..=1 {
                for dc in -1isize..=1 {
                    let wt = g[(dr + 1) as usize] * g[(dc + 1) as usize];
                    let j = refl(r as isize + dr, h) * w + refl(c as isize + dc, w);
                    let (a, b) = (x[j] as f64, y[j] as f64);
                    mx += wt * a;
                    my += wt * b;
                    xx += wt * a * a;
                    yy += wt * b * b;
                    xy += wt * a * b;
                }
            }
            let (c1, c2) = (SSIM_C1, SSIM_C2);
            let (sx, sy, sxy) = (xx - mx * mx, yy - my * my, xy - mx * my);
            out[r * w + c] = (2.0 * mx * my + c1) * (2.0 * sxy + c2) / ((mx * mx + my * my + c1) * (sx + sy + c2));
        }
    }
    out
}

#[test]
fn ssim_matches_a_direct_windowed_restatement() {
    // 6×7 fits in one column strip of the kernel; 5×300 is cut into strips (of ≤ 128 columns),
    // so strip edges that are not image borders are covered too.
    for (k, &(h, w)) in [(6usize, 7usize), (5, 300)].iter().enumerate() {
        let x = noise(h * w, 8 + 2 * k as u64, 0.0, 1.0);
        let y = noise(h * w, 9 + 2 * k as u64, 0.0, 1.0);
        let got = ssim(view(&x, &[1, h, w]), view(&y, &[1, h, w]), Exec::Serial).unwrap();
        for (g, r) in got.data.iter().zip(ssim_reference(&x, &y, h, w)) {
            // f64 separable filtering vs f64 direct sums, rounded to f32 once: float32 rounding.
            assert!((*g as f64 - r).abs() < 1e-6, "{h}×{w}: {g} vs {r}");
        }
    }
}

#[test]
fn photometric_error_of_constant_images_follows_the_formula() {
    // Constant x = a, y = b: σ = 0, so SSIM = (2ab + C1)/(a² + b² + C1) and |x − y| = |a − b|.
    let (a, b) = (0.3f64, 0.7f64);
    let (c1, c2) = (SSIM_C1, SSIM_C2);
    let s = (2.0 * a * b + c1) / (a * a + b * b + c1) * (c2 / c2);
    let want = 0.85 * ((1.0 - s) / 2.0) + 0.15 * (b - a);
    let x = vec![a as f32; 3 * 4 * 5];
    let y = vec![b as f32; 3 * 4 * 5];
    let pe = photometric_error(view(&x, &[3, 4, 5]), view(&y, &[3, 4, 5]), 0.85, Exec::Serial).unwrap();
    assert_eq!(pe.shape, vec![4, 5]);
    assert!(pe.data.iter().all(|&v| (v as f64 - want).abs() < 1e-6), "{:?} vs {want}", pe.data[0]);
    // Identical images: SSIM = 1 and |x − y| = 0, so the error is exactly 0.
    let pe = photometric_error(view(&x, &[3, 4, 5]), view(&x, &[3, 4, 5]), 0.85, Exec::Serial).unwrap();
    assert!(pe.data.iter().all(|&v| v == 0.0));
    assert!(matches!(
        photometric_error(view(&x, &[3, 4, 5]), view(&y, &[3, 4, 5]), 1.5, Exec::Serial),
        Err(Error::InvalidValue { .. })
    ));
}

#[test]
fn smoothness_of_ramps_and_parabolas() {
    let (h, w) = (4usize, 6usize);
    // f = 2x: ∂x = 2 everywhere, every other difference 0 → β · 2.
    let ramp: Vec<f32> = (0..h * w).map(|i| 2.0 * (i % w) as f32).collect();
    let s = smoothness(view(&ramp, &[1, h, w]), 0.25, Exec::Serial).unwrap();
    assert!((s.data[0] - 0.5).abs() < 1e-12, "{}", s.data[0]);
    // f = y²: ∂y = 2y + 1 (mean over y = 0..H−2 of 2y + 1 = H − 1 = 3), ∂yy = 2, rest 0
    // → β · 3 + (1 − β) · 2 = 0.75 + 1.5.
    let par: Vec<f32> = (0..h * w).map(|i| ((i / w) as f32).powi(2)).collect();
    let s = smoothness(view(&par, &[1, h, w]), 0.25, Exec::Serial).unwrap();
    assert!((s.data[0] - 2.25).abs() < 1e-12, "{}", s.data[0]);
    // f = x·y: ∂x = y, ∂y = x; ∂xy = ∂yx = 1; ∂xx = ∂yy = 0.
    // mean ∂x over y ∈ 0..H = 1.5, mean ∂y over x ∈ 0..W = 2.5 → β·4 + (1 − β)·2.
    let xy: Vec<f32> = (0..h * w).map(|i| ((i / w) * (i % w)) as f32).collect();
    let s = smoothness(view(&xy, &[1, h, w]), 0.25, Exec::Serial).unwrap();
    assert!((s.data[0] - (0.25 * 4.0 + 0.75 * 2.0)).abs() < 1e-12, "{}", s.data[0]);
    assert!(matches!(smoothness(view(&ramp[..8], &[1, 2, 4]), 0.25, Exec::Serial), Err(Error::TooSmall { .. })));
}

#[test]
fn resize_follows_torch_align_corners_false() {
    // Halving: src = 2j + 0.5, so out[j] = (x[2j] + x[2j+1]) / 2 per axis.
    let x: Vec<f32> = (0..16).map(|i| i as f32).collect();
    let r = resize_bilinear(view(&x, &[4, 4]), 2, 2, Exec::Serial).unwrap();
    assert_eq!(r.data, vec![2.5, 4.5, 10.5, 12.5]);
    // Doubling [a, b]: src = (j + 0.5)/2 − 0.5 = −0.25 (clamped to 0), 0.25, 0.75, 1.25 (i1 clamped)
    // → a, 0.75a + 0.25b, 0.25a + 0.75b, b.
    let r = resize_bilinear(view(&[0.0, 4.0], &[1, 2]), 1, 4, Exec::Serial).unwrap();
    assert_eq!(r.data, vec![0.0, 1.0, 3.0, 4.0]);
    // Same size: the identity.
    let r = resize_bilinear(view(&x, &[2, 2, 4]), 2, 4, Exec::Serial).unwrap();
    assert_eq!(r.data, x);
}

#[test]
fn mean_normalisation_gives_mean_one() {
    let d = noise(2 * 5 * 7, 10, 0.1, 3.0);
    let n = mean_normalize(view(&d, &[2, 5, 7]), Exec::Serial).unwrap();
    for s in n.data.chunks(35) {
        let mean: f64 = s.iter().map(|&v| v as f64).sum::<f64>() / 35.0;
        assert!((mean - 1.0).abs() < 1e-6);
    }
    let zeros = vec![0.0f32; 4];
    assert!(matches!(mean_normalize(view(&zeros, &[2, 2]), Exec::Serial), Err(Error::InvalidValue { .. })));
}

struct Sample {
    h: usize,
    w: usize,
    tgt: Vec<f32>,
    srcs: Vec<f32>,
    disps: [Vec<f32>; 3],
    taus: [Vec<f32>; 3],
    poses: Vec<f32>,
    k: [f32; 9],
}

fn sample(seed: u64, same_frames: bool) -> Sample {
    let (h, w) = (16usize, 24usize);
    let tgt = noise(3 * h * w, seed, 0.0, 1.0);
    let srcs = if same_frames { [tgt.clone(), tgt.clone()].concat() } else { noise(2 * 3 * h * w, seed + 1, 0.0, 1.0) };
    let disps = [0, 1, 2].map(|s| noise((h >> s) * (w >> s), seed + 2 + s as u64, 0.1, 2.0));
    let taus = [0, 1, 2].map(|s| noise(6 * (h >> s) * (w >> s), seed + 5 + s as u64, -0.05, 0.05));
    let poses = noise(12, seed + 9, -0.05, 0.05);
    Sample { h, w, tgt, srcs, disps, taus, poses, k: k_for(w, h) }
}

fn run(
    s: &Sample,
    poses: &[f32],
    disps: Option<&[Vec<f32>; 3]>,
    taus: bool,
    reduction: Reduction,
    forward: bool,
) -> Vec<(String, f64)> {
    run_with(s, poses, disps, taus, reduction, forward, false, 1.0)
}

#[allow(clippy::too_many_arguments)]
fn run_with(
    s: &Sample,
    poses: &[f32],
    disps: Option<&[Vec<f32>; 3]>,
    taus: bool,
    reduction: Reduction,
    forward: bool,
    automask: bool,
    tau_weight: f64,
) -> Vec<(String, f64)> {
    run_weighted(s, poses, disps, taus, reduction, forward, automask, tau_weight, 1.0)
}

/// [`run_with`] with the disparity-smoothness factor as well.
#[allow(clippy::too_many_arguments)]
fn run_weighted(
    s: &Sample,
    poses: &[f32],
    disps: Option<&[Vec<f32>; 3]>,
    taus: bool,
    reduction: Reduction,
    forward: bool,
    automask: bool,
    tau_weight: f64,
    smooth_weight: f64,
) -> Vec<(String, f64)> {
    run_custom(s, poses, disps, taus, |inp| {
        inp.reduction = reduction;
        inp.forward = forward;
        inp.automask = automask;
        inp.tau_weight = tau_weight;
        inp.smooth_weight = smooth_weight;
    })
}

/// The objective of `s` with the paper's settings (min, forward on), changed by `tweak`.
fn run_custom(
    s: &Sample,
    poses: &[f32],
    disps: Option<&[Vec<f32>; 3]>,
    taus: bool,
    tweak: impl FnOnce(&mut ObjectiveInput<'_>),
) -> Vec<(String, f64)> {
    try_custom(s, poses, disps, taus, tweak).unwrap().entries()
}

/// [`run_custom`]'s objective, its error kept.
fn try_custom(
    s: &Sample,
    poses: &[f32],
    disps: Option<&[Vec<f32>; 3]>,
    taus: bool,
    tweak: impl FnOnce(&mut ObjectiveInput<'_>),
) -> warpcore::Result<warpcore::ObjectiveTerms> {
    let (h, w) = (s.h, s.w);
    let shapes = [[h, w], [h / 2, w / 2], [h / 4, w / 4]];
    let tshapes = [[6, h, w], [6, h / 2, w / 2], [6, h / 4, w / 4]];
    let disps = disps.unwrap_or(&s.disps);
    let (st, ss) = ([3, h, w], [2, 3, h, w]);
    let mut inp = ObjectiveInput {
        img_tgt: view(&s.tgt, &st),
        img_srcs: view(&s.srcs, &ss),
        disps: [0, 1, 2].map(|i| view(&disps[i], &shapes[i])),
        poses: view(poses, &[2, 6]),
        taus: if taus { Some([0, 1, 2].map(|i| view(&s.taus[i], &tshapes[i]))) } else { None },
        k: view(&s.k, &[3, 3]),
        reduction: Reduction::Min,
        forward: true,
        z_temperature: None,
        automask: false,
        tau_weight: 1.0,
        smooth_weight: 1.0,
        tau_form: TauForm::Multiplicative,
        tau_sparsity: TauSparsity::L1,
        tau_smoothness: TauSmoothness::Paper,
        tau_gate: false,
        tau_gate_both: false,
    };
    tweak(&mut inp);
    objective(&inp, Exec::Serial)
}

fn get(terms: &[(String, f64)], name: &str) -> f64 {
    terms.iter().find(|(n, _)| n == name).map(|(_, v)| *v).expect("term present")
}

#[test]
fn objective_of_a_static_scene_with_constant_depth() {
    // Identical frames, zero poses, constant disparity: every inverse warp is the identity, so
    // e_i = 0 → inverse = 0; D_s = 1 is flat → smooth_disp = 0; no taus → tau terms 0. The
    // forward term is the blur of the splat and must be > 0.
    let s = sample(11, true);
    let flat = [0, 1, 2].map(|sc: usize| vec![0.7f32; (s.h >> sc) * (s.w >> sc)]);
    let t = run(&s, &[0.0; 12], Some(&flat), false, Reduction::Min, true);
    for name in ["inverse", "smooth_disp", "smooth_tau", "sparse_tau"] {
        assert_eq!(get(&t, name), 0.0, "{name}");
    }
    assert!(get(&t, "forward") > 0.0);
    // Switching the forward term off leaves exactly 0.
    let t = run(&s, &[0.0; 12], Some(&flat), false, Reduction::Min, false);
    assert_eq!(get(&t, "total"), 0.0);
}

#[test]
fn objective_totals_are_sums_of_their_terms() {
    let s = sample(12, false);
    for reduction in [Reduction::Min, Reduction::Avg] {
        let t = run(&s, &s.poses, None, true, reduction, true);
        let terms = ["inverse", "forward", "smooth_disp", "smooth_tau", "sparse_tau"];
        for sc in 0..3 {
            let sum: f64 = terms.iter().map(|n| get(&t, &format!("{n}/{sc}"))).sum();
            assert!((get(&t, &format!("total/{sc}")) - sum).abs() < 1e-12);
        }
        for n in terms {
            let sum: f64 = (0..3).map(|sc| get(&t, &format!("{n}/{sc}"))).sum();
            assert!((get(&t, n) - sum).abs() < 1e-12);
        }
        // The sparsity term is w_s · mean|tau_s| — restated here from the inputs.
        for sc in 0..3 {
            let mean: f64 = s.taus[sc].iter().map(|&v| (v as f64).abs()).sum::<f64>() / s.taus[sc].len() as f64;
            assert!((get(&t, &format!("sparse_tau/{sc}")) - 0.01 / (1 << sc) as f64 * mean).abs() < 1e-12);
        }
    }
}

#[test]
fn min_reduction_is_at_most_twice_the_average() {
    // Where both sources are valid, 2·min(e0, e1) ≤ e0 + e1, pixel by pixel. With poses 0 both
    // sources are valid everywhere (identity), so inverse(min) ≤ inverse(avg).
    let s = sample(13, false);
    let tmin = run(&s, &[0.0; 12], None, false, Reduction::Min, false);
    let tavg = run(&s, &[0.0; 12], None, false, Reduction::Avg, false);
    assert!(get(&tmin, "inverse") <= get(&tavg, "inverse") + 1e-12);
    assert!(get(&tmin, "inverse") > 0.0);
}

#[test]
fn automask_drops_pixels_that_the_unwarped_source_explains() {
    // Identical frames: the unwarped source has error 0 everywhere, and automask keeps a pixel
    // only where the warped error is strictly lower, so no pixel is kept and inverse = 0 for any
    // pose; without automask the same moving poses give a positive inverse term.
    let s = sample(15, true);
    for reduction in [Reduction::Min, Reduction::Avg] {
        let masked = run_with(&s, &s.poses, None, false, reduction, false, true, 1.0);
        let plain = run_with(&s, &s.poses, None, false, reduction, false, false, 1.0);
        assert_eq!(get(&masked, "inverse"), 0.0, "{reduction:?}");
        assert!(get(&plain, "inverse") > 0.0, "{reduction:?}");
        // Only the inverse term changes.
        for name in ["smooth_disp", "smooth_tau", "sparse_tau"] {
            assert_eq!(get(&masked, name), get(&plain, name), "{name}");
        }
    }
    // Different frames, zero poses: the warp is the identity, so e_i = id_i exactly and again
    // nothing is strictly better than leaving the source where it is.
    let s = sample(16, false);
    let t = run_with(&s, &[0.0; 12], None, false, Reduction::Min, false, true, 1.0);
    assert_eq!(get(&t, "inverse"), 0.0);
}

#[test]
fn tau_weight_scales_only_the_translation_regularisers() {
    let s = sample(17, false);
    let one = run_with(&s, &s.poses, None, true, Reduction::Min, true, false, 1.0);
    let three = run_with(&s, &s.poses, None, true, Reduction::Min, true, false, 3.0);
    for name in ["smooth_tau", "sparse_tau"] {
        assert!(get(&one, name) > 0.0);
        assert!((get(&three, name) - 3.0 * get(&one, name)).abs() < 1e-12, "{name}");
    }
    for name in ["inverse", "forward", "smooth_disp"] {
        assert_eq!(get(&three, name), get(&one, name), "{name}");
    }
}

#[test]
fn smooth_weight_scales_only_the_disparity_smoothness() {
    // smooth_disp/s = smooth_weight · w_s · smoothness(D_s): linear in the factor, nothing else moves.
    let s = sample(18, false);
    let one = run_weighted(&s, &s.poses, None, true, Reduction::Min, true, false, 1.0, 1.0);
    let ten = run_weighted(&s, &s.poses, None, true, Reduction::Min, true, false, 1.0, 10.0);
    assert!(get(&one, "smooth_disp") > 0.0);
    assert!((get(&ten, "smooth_disp") - 10.0 * get(&one, "smooth_disp")).abs() < 1e-12);
    for name in ["inverse", "forward", "smooth_tau", "sparse_tau"] {
        assert_eq!(get(&ten, name), get(&one, name), "{name}");
    }
    let zero = run_weighted(&s, &s.poses, None, true, Reduction::Min, true, false, 1.0, 0.0);
    assert_eq!(get(&zero, "smooth_disp"), 0.0);
}

#[test]
fn objective_rejects_bad_shapes() {
    let s = sample(14, false);
    let (h, w) = (s.h, s.w);
    let wrong = [[h, w], [h / 2, w / 2], [h / 2, w / 2]];
    let (st, ss) = ([3, h, w], [2, 3, h, w]);
    let inp = ObjectiveInput {
        img_tgt: view(&s.tgt, &st),
        img_srcs: view(&s.srcs, &ss),
        disps: [view(&s.disps[0], &wrong[0]), view(&s.disps[1], &wrong[1]), view(&s.disps[1], &wrong[2])],
        poses: view(&s.poses, &[2, 6]),
        taus: None,
        k: view(&s.k, &[3, 3]),
        reduction: Reduction::Min,
        forward: true,
        z_temperature: None,
        automask: false,
        tau_weight: 1.0,
        smooth_weight: 1.0,
        tau_form: TauForm::Multiplicative,
        tau_sparsity: TauSparsity::L1,
        tau_smoothness: TauSmoothness::Paper,
        tau_gate: false,
        tau_gate_both: false,
    };
    let err = objective(&inp, Exec::Serial).unwrap_err().to_string();
    assert!(err.contains("disps[2]") && err.contains("(4, 6)") && err.contains("(8, 12)"), "{err}");
}

#[test]
fn group_smoothness_and_sqrt_sparsity_follow_their_formulas_per_sample() {
    // Batched: one value per sample, each the value of that sample alone (a shared helper must
    // not pool the samples' pixels).
    let (n, c, h, w) = (3usize, 6usize, 5usize, 7usize);
    let f = noise(n * c * h * w, 40, -0.1, 0.1);
    let g = group_smoothness(view(&f, &[n, c, h, w]), 3, Exec::Serial).unwrap();
    let q = sqrt_sparsity(view(&f, &[n, c, h, w]), Exec::Serial).unwrap();
    assert_eq!((g.shape.clone(), q.shape.clone()), (vec![n], vec![n]));
    for b in 0..n {
        let one = &f[b * c * h * w..(b + 1) * c * h * w];
        let gb = group_smoothness(view(one, &[c, h, w]), 3, Exec::Serial).unwrap();
        let qb = sqrt_sparsity(view(one, &[c, h, w]), Exec::Serial).unwrap();
        assert_eq!((gb.data[0], qb.data[0]), (g.data[b], q.data[b]));
        // sqrt_sparsity restated directly: per channel m, then the mean of 2 m sqrt(|f|/m + 1).
        let mut want = 0.0;
        for plane in one.chunks(h * w) {
            let m = plane.iter().map(|x| x.abs() as f64).sum::<f64>() / (h * w) as f64;
            want += plane.iter().map(|x| 2.0 * m * (x.abs() as f64 / m + 1.0).sqrt()).sum::<f64>();
        }
        assert!((q.data[b] - want / (c * h * w) as f64).abs() < 1e-15, "{} vs {}", q.data[b], want);
    }
    // Channels not in whole groups, a group of 0, too small a field, no channel: errors that
    // name the argument.
    assert!(matches!(
        group_smoothness(view(&f[..5 * h * w], &[5, h, w]), 3, Exec::Serial),
        Err(Error::ShapeMismatch { .. })
    ));
    assert!(matches!(
        group_smoothness(view(&f[..c * h * w], &[c, h, w]), 0, Exec::Serial),
        Err(Error::InvalidValue { .. })
    ));
    let err = group_smoothness(view(&f[..3 * w], &[3, 1, w]), 3, Exec::Serial).unwrap_err();
    assert!(matches!(err, Error::TooSmall { .. }) && err.to_string().starts_with("f:"), "{err}");
    assert!(matches!(sqrt_sparsity(view(&[], &[0, h, w]), Exec::Serial), Err(Error::TooSmall { .. })));
}

/// `tau_sparsity`, `tau_smoothness`: only the regulariser they name changes, and it is the
/// function of the crate applied to `trans_s` (restated here as `w_s ·` that value).
#[test]
fn tau_regulariser_options_change_only_their_term() {
    let s = sample(19, false);
    let paper = run_custom(&s, &s.poses, None, true, |_| {});
    let sqrt = run_custom(&s, &s.poses, None, true, |inp| inp.tau_sparsity = TauSparsity::Sqrt);
    let group = run_custom(&s, &s.poses, None, true, |inp| inp.tau_smoothness = TauSmoothness::Group);
    for sc in 0..3 {
        let (hs, ws) = (s.h >> sc, s.w >> sc);
        let w_s = 0.01 / (1 << sc) as f64;
        let shape = [6, hs, ws];
        let field = view(&s.taus[sc], &shape);
        let want_sqrt = w_s * sqrt_sparsity(field, Exec::Serial).unwrap().data[0];
        let want_group = w_s * group_smoothness(field, 3, Exec::Serial).unwrap().data[0];
        assert_eq!(get(&sqrt, &format!("sparse_tau/{sc}")), want_sqrt);
        assert_eq!(get(&group, &format!("smooth_tau/{sc}")), want_group);
        assert!(want_sqrt != get(&paper, &format!("sparse_tau/{sc}")));
        assert!(want_group != get(&paper, &format!("smooth_tau/{sc}")));
    }
    for name in ["inverse", "forward", "smooth_disp", "smooth_tau"] {
        assert_eq!(get(&sqrt, name), get(&paper, name), "{name}");
    }
    for name in ["inverse", "forward", "smooth_disp", "sparse_tau"] {
        assert_eq!(get(&group, name), get(&paper, name), "{name}");
    }
}

/// `tau_form` changes the warps only; with every field zero the two forms are the same warp.
#[test]
fn tau_form_changes_only_the_photometric_terms() {
    let s = sample(20, false);
    let mult = run_custom(&s, &s.poses, None, true, |_| {});
    let add = run_custom(&s, &s.poses, None, true, |inp| inp.tau_form = TauForm::Additive);
    for name in ["inverse", "forward"] {
        assert!(get(&add, name) != get(&mult, name), "{name}");
    }
    for name in ["smooth_disp", "smooth_tau", "sparse_tau"] {
        assert_eq!(get(&add, name), get(&mult, name), "{name}");
    }
    let mut zero = sample(20, false);
    zero.taus = [0, 1, 2].map(|sc| vec![0.0f32; 6 * (zero.h >> sc) * (zero.w >> sc)]);
    let mult = run_custom(&zero, &zero.poses, None, true, |_| {});
    let add = run_custom(&zero, &zero.poses, None, true, |inp| inp.tau_form = TauForm::Additive);
    assert_eq!(mult, add);
}

/// The gate `valid_rigid ∧ (e_rigid > id)`, at both ends. Identical frames make the unwarped
/// error `id = 0` everywhere; a pure forward translation `t_z > 0` of the source camera pulls
/// every point towards the principal point (`u' − cx = fx X / (Z + t_z)`), so the rigid warp is
/// valid everywhere, and since `(cx, cy)` is no pixel centre no pixel stays put: `e_rigid > 0`
/// everywhere, the gate is on everywhere and the result is the ungated one. With zero poses the
/// rigid warp is the identity, `e_rigid = id` bit for bit, the gate is off everywhere and the
/// photometric terms are those without any field. And the gate does not switch auto-masking on.
#[test]
fn tau_gate_is_the_rigid_residual_test_and_leaves_automask_off() {
    let s = sample(21, true);
    let forward = [0.0, 0.0, 0.05, 0.0, 0.0, 0.0, 0.0, 0.0, 0.08, 0.0, 0.0, 0.0];
    let plain = run_custom(&s, &forward, None, true, |_| {});
    let gated = run_custom(&s, &forward, None, true, |inp| inp.tau_gate = true);
    assert_eq!(gated, plain);
    let zero = [0.0f32; 12];
    let no_tau = run_custom(&s, &zero, None, false, |_| {});
    let gated = run_custom(&s, &zero, None, true, |inp| inp.tau_gate = true);
    let plain = run_custom(&s, &zero, None, true, |_| {});
    for name in ["inverse", "forward"] {
        assert_eq!(get(&gated, name), get(&no_tau, name), "{name}: gate off everywhere = no field");
        assert!(get(&plain, name) != get(&no_tau, name), "{name}: the field must matter ungated");
    }
    for name in ["smooth_tau", "sparse_tau"] {
        assert!(get(&gated, name) > 0.0);
        assert_eq!(get(&gated, name), get(&plain, name), "{name}: the regularisers see the ungated field");
    }
    // Different frames: auto-masking drops pixels (its inverse term differs); the gate must not.
    let s = sample(22, false);
    let plain = run_custom(&s, &s.poses, None, false, |_| {});
    let masked = run_custom(&s, &s.poses, None, false, |inp| inp.automask = true);
    assert!(get(&masked, "inverse") != get(&plain, "inverse"));
    assert_eq!(run_custom(&s, &s.poses, None, false, |inp| inp.tau_gate = true), plain, "no field: nothing to gate");
    let gated = run_custom(&s, &s.poses, None, true, |inp| inp.tau_gate = true);
    let gated_masked = run_custom(&s, &s.poses, None, true, |inp| {
        inp.tau_gate = true;
        inp.automask = true;
    });
    assert!(get(&gated, "inverse") != get(&gated_masked, "inverse"), "tau_gate must not imply automask");
}

/// `tau_gate_both`: each source's warps use the field times both sources' gates. On identical
/// frames (as above) a zero pose puts source 0's gate off everywhere and a forward translation
/// puts source 1's on everywhere: per source, source 1 keeps its field (its terms differ from no
/// field); with both, neither source has one, so the photometric terms are those without any
/// field, and the regularisers still see the ungated field. Where both gates are on everywhere
/// (a forward translation of both) the rule changes nothing. Without `tau_gate` it is refused.
#[test]
fn tau_gate_both_needs_both_sources_gates() {
    let s = sample(21, true);
    let mixed = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.08, 0.0, 0.0, 0.0];
    // The avg reduction: with min, source 0's exact zero error would hide source 1's inverse term.
    let no_tau = run_custom(&s, &mixed, None, false, |inp| inp.reduction = Reduction::Avg);
    let per_source = run_custom(&s, &mixed, None, true, |inp| {
        inp.reduction = Reduction::Avg;
        inp.tau_gate = true;
    });
    let both = run_custom(&s, &mixed, None, true, |inp| {
        inp.reduction = Reduction::Avg;
        inp.tau_gate = true;
        inp.tau_gate_both = true;
    });
    for name in ["inverse", "forward"] {
        assert!(get(&per_source, name) != get(&no_tau, name), "{name}: source 1's field must matter per source");
        assert_eq!(get(&both, name), get(&no_tau, name), "{name}: one source's gate off = no field anywhere");
    }
    for name in ["smooth_tau", "sparse_tau"] {
        assert!(get(&both, name) > 0.0);
        assert_eq!(get(&both, name), get(&per_source, name), "{name}: the regularisers see the ungated field");
    }
    let forward = [0.0, 0.0, 0.05, 0.0, 0.0, 0.0, 0.0, 0.0, 0.08, 0.0, 0.0, 0.0];
    let plain = run_custom(&s, &forward, None, true, |_| {});
    let both = run_custom(&s, &forward, None, true, |inp| {
        inp.tau_gate = true;
        inp.tau_gate_both = true;
    });
    assert_eq!(both, plain, "both gates on everywhere: the ungated result");
}

#[test]
fn tau_gate_both_without_tau_gate_is_refused() {
    let s = sample(21, true);
    let err = try_custom(&s, &s.poses, None, true, |inp| inp.tau_gate_both = true).unwrap_err().to_string();
    assert!(err.contains("tau_gate_both") && err.contains("needs tau_gate"), "{err}");
}
