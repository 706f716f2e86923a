//! Property tests (proptest): splat of a constant image, objective terms on random inputs, and
//! bit-identical results for any thread count.

mod common;
use common::{k_for, noise, view};
use proptest::prelude::*;
use warpcore::{
    forward_warp, group_smoothness, inverse_warp, mean_normalize, objective, photometric_error, pose_vec_to_mat,
    project, resize_bilinear, smoothness, sqrt_sparsity, ssim, Exec, ObjectiveInput, Reduction, TauForm, TauSmoothness,
    TauSparsity,
};

/// Random pose `T_src_tgt` (4×4) from a seed: small rotations, translations up to `t_max`.
fn random_pose(seed: u64, t_max: f32) -> Vec<f32> {
    let mut v = noise(6, seed, -t_max, t_max);
    for a in &mut v[3..] {
        *a *= 0.2;
    }
    pose_vec_to_mat(view(&v, &[6])).unwrap().data
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    /// Σ w·c / Σ w = c for a constant colour c, whatever the geometry: wherever some weight
    /// landed, the splat is c (to rounding), and 0 elsewhere.
    #[test]
    fn splat_of_a_constant_image_is_that_constant_where_weight_is_positive(
        h in 2usize..12, w in 2usize..12, seed in 0u64..1_000_000, colour in 0.0f32..1.0,
        with_tau in any::<bool>(), z_temperature in proptest::option::of(0.5f32..8.0),
    ) {
        let k = k_for(w, h);
        let img = vec![colour; 2 * h * w];
        let depth = noise(h * w, seed, 0.5, 20.0);
        let t = random_pose(seed + 1, 0.5);
        let tau = noise(3 * h * w, seed + 2, -0.2, 0.2);
        let tau_shape = [3, h, w];
        let (splat, weight) = forward_warp(
            view(&img, &[2, h, w]), view(&depth, &[h, w]), view(&t, &[4, 4]), view(&k, &[3, 3]),
            with_tau.then(|| view(&tau, &tau_shape)), TauForm::Multiplicative, z_temperature, Exec::Serial,
        ).unwrap();
        for ch in 0..2 {
            for j in 0..h * w {
                let s = splat.data[ch * h * w + j];
                if weight.data[j] > 0.0 {
                    prop_assert!((s - colour).abs() <= 1e-6, "splat {} vs colour {}", s, colour);
                } else {
                    prop_assert_eq!(s, 0.0);
                }
            }
        }
    }

    /// Every term is a mean of non-negative errors, a weighted mean of absolute values or of
    /// square roots, so it is finite and ≥ 0 for any valid input and any option.
    #[test]
    fn objective_terms_are_finite_and_non_negative(
        hq in 3usize..6, wq in 3usize..7, seed in 0u64..1_000_000, with_tau in any::<bool>(),
        avg in any::<bool>(), forward in any::<bool>(), z_temperature in proptest::option::of(0.5f32..8.0),
        automask in any::<bool>(), additive in any::<bool>(), sqrt in any::<bool>(), group in any::<bool>(),
        tau_gate in any::<bool>(), gate_both in any::<bool>(),
    ) {
        let (h, w) = (4 * hq, 4 * wq);
        let tgt = noise(3 * h * w, seed, 0.0, 1.0);
        let srcs = noise(6 * h * w, seed + 1, 0.0, 1.0);
        let disps: Vec<Vec<f32>> = (0..3).map(|s| noise((h >> s) * (w >> s), seed + 2 + s as u64, 0.01, 10.0)).collect();
        let taus: Vec<Vec<f32>> = (0..3).map(|s| noise(6 * (h >> s) * (w >> s), seed + 5 + s as u64, -0.3, 0.3)).collect();
        let poses = noise(12, seed + 8, -0.3, 0.3);
        let k = k_for(w, h);
        let shapes: Vec<[usize; 2]> = (0..3).map(|s| [h >> s, w >> s]).collect();
        let tshapes: Vec<[usize; 3]> = (0..3).map(|s| [6, h >> s, w >> s]).collect();
        let (st, ss) = ([3, h, w], [2, 3, h, w]);
        let inp = ObjectiveInput {
            img_tgt: view(&tgt, &st),
            img_srcs: view(&srcs, &ss),
            disps: [0, 1, 2].map(|s| view(&disps[s], &shapes[s])),
            poses: view(&poses, &[2, 6]),
            taus: with_tau.then(|| [0, 1, 2].map(|s| view(&taus[s], &tshapes[s]))),
            k: view(&k, &[3, 3]),
            reduction: if avg { Reduction::Avg } else { Reduction::Min },
            forward,
            z_temperature,
            automask,
            tau_weight: 1.0,
            smooth_weight: 1.0,
            tau_form: if additive { TauForm::Additive } else { TauForm::Multiplicative },
            tau_sparsity: if sqrt { TauSparsity::Sqrt } else { TauSparsity::L1 },
            tau_smoothness: if group { TauSmoothness::Group } else { TauSmoothness::Paper },
            tau_gate,
            tau_gate_both: tau_gate && gate_both,
        };
        let terms = objective(&inp, Exec::Serial).unwrap();
        for (name, value) in terms.entries() {
            prop_assert!(value.is_finite() && value >= 0.0, "{} = {}", name, value);
        }
        // Parallel scales give the same numbers.
        prop_assert_eq!(objective(&inp, Exec::Parallel).unwrap(), terms);
    }
}

/// Every batched op on a batch of 6, as flat outputs, so runs can be compared bit for bit.
fn all_ops(exec: Exec) -> Vec<Vec<u32>> {
    let (n, c, h, w) = (6usize, 3usize, 20usize, 28usize);
    let k = k_for(w, h);
    let img = noise(n * c * h * w, 21, 0.0, 1.0);
    let img2 = noise(n * c * h * w, 22, 0.0, 1.0);
    let depth = noise(n * h * w, 23, 0.5, 30.0);
    let tau = noise(n * 3 * h * w, 24, -0.1, 0.1);
    let t: Vec<f32> = (0..n).flat_map(|b| random_pose(30 + b as u64, 1.0)).collect();
    let (si, sd, st, sk, stau) = ([n, c, h, w], [n, h, w], [n, 4, 4], [3, 3], [n, 3, h, w]);
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<u32>>();
    let mut out = Vec::new();
    let (s, wt) = forward_warp(
        view(&img, &si),
        view(&depth, &sd),
        view(&t, &st),
        view(&k, &sk),
        Some(view(&tau, &stau)),
        TauForm::Multiplicative,
        Some(4.0),
        exec,
    )
    .unwrap();
    out.push(bits(&s.data));
    out.push(bits(&wt.data));
    let (wp, valid) = inverse_warp(
        view(&img, &si),
        view(&depth, &sd),
        view(&t, &st),
        view(&k, &sk),
        Some(view(&tau, &stau)),
        TauForm::Multiplicative,
        exec,
    )
    .unwrap();
    out.push(bits(&wp.data));
    out.push(valid.data.iter().map(|&b| b as u32).collect());
    let p = project(view(&depth, &sd), view(&t, &st), view(&k, &sk), None, TauForm::Multiplicative, exec).unwrap();
    out.push(bits(&p.u.data));
    // The additive form, through the projection and both warps.
    let tau_v = Some(view(&tau, &stau));
    let p = project(view(&depth, &sd), view(&t, &st), view(&k, &sk), tau_v, TauForm::Additive, exec).unwrap();
    out.push(bits(&p.u.data));
    let (g, v, kk) = (view(&depth, &sd), view(&t, &st), view(&k, &sk));
    let (wp, _) = inverse_warp(view(&img, &si), g, v, kk, tau_v, TauForm::Additive, exec).unwrap();
    out.push(bits(&wp.data));
    let (s, wt) = forward_warp(view(&img, &si), g, v, kk, tau_v, TauForm::Additive, None, exec).unwrap();
    out.push(bits(&s.data));
    out.push(bits(&wt.data));
    let bits64 = |v: &[f64]| v.iter().flat_map(|x| [x.to_bits() as u32, (x.to_bits() >> 32) as u32]).collect();
    out.push(bits64(&group_smoothness(view(&img, &si), 3, exec).unwrap().data));
    out.push(bits64(&sqrt_sparsity(view(&tau, &stau), exec).unwrap().data));
    out.push(bits(&ssim(view(&img, &si), view(&img2, &si), exec).unwrap().data));
    out.push(bits(&photometric_error(view(&img, &si), view(&img2, &si), 0.85, exec).unwrap().data));
    out.push(
        smoothness(view(&img, &si), 0.25, exec)
            .unwrap()
            .data
            .iter()
            .map(|x| x.to_bits() as u32 ^ (x.to_bits() >> 32) as u32)
            .collect(),
    );
    out.push(bits(&resize_bilinear(view(&depth, &sd), 7, 9, exec).unwrap().data));
    out.push(bits(&mean_normalize(view(&depth, &sd), exec).unwrap().data));
    out
}

#[test]
fn results_are_bit_identical_for_1_2_and_8_threads() {
    // Each sample is one task computed serially, so how rayon splits the batch cannot change a
    // single bit; the serial path must agree too.
    let serial = all_ops(Exec::Serial);
    for threads in [1, 2, 8] {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        let par = pool.install(|| all_ops(Exec::Parallel));
        assert!(par == serial, "results differ with {threads} threads");
    }
}
