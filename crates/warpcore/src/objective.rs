//! The per-sample training objective of docs/design.md "Objective", with every switch.
//!
//! For each scale `s ∈ {0, 1, 2}`: `D_s = disp_s / mean(disp_s)`, `Z_s = upsample(1 / D_s)`,
//! `tau_s,i = upsample(trans_s[3i..3i+3])` (bilinear, `align_corners=False`, to full size), and
//! with the full-resolution `K`:
//!
//! * `inverse/s`: `e_i = photometric_error(inverse_warp(I_i, Z_s, T_i, K, tau_s,i), I_t)`, `+inf`
//!   where invalid; `"min"`: `2 · mean` of `min_i e_i` over the pixels where it is finite;
//!   `"avg"`: `Σ_i` mean of `e_i` over its finite pixels;
//! * `forward/s`: `Σ_i` mean over `weight > 0` of
//!   `photometric_error(forward_warp(I_t, Z_s, T_i, K, tau_s,i, z_temperature), I_i)` (0 when off);
//! * `smooth_disp/s = w_s · smoothness(D_s)`, `smooth_tau/s = w_s · smoothness(trans_s)`,
//!   `sparse_tau/s = w_s · mean|trans_s|` (both 0 without `taus`), `w_s = 0.01 / 2^s`;
//! * `total/s` is the sum of those five; the unsuffixed keys sum over scales.
//!
//! Options beyond the paper (the defaults are the paper):
//!
//! * `automask` (monodepth2's auto-masking): with `id_i = photometric_error(I_i, I_t)` (the
//!   source left unwarped), `"min"` keeps only the pixels where `min_i e_i < min_i id_i` and
//!   `"avg"` only those where `e_i < id_i`, per source; the forward term is unchanged;
//! * `tau_weight` multiplies `smooth_tau/s` and `sparse_tau/s` (1 = the paper);
//! * `smooth_weight` multiplies `smooth_disp/s` (1 = the paper);
//! * `tau_form` ([`TauForm`]): the warps move a point by `(1 + tau) ⊙ X` (the paper) or
//!   `X + tau`;
//! * `tau_sparsity` ([`TauSparsity`]): `sparse_tau/s = w_s · mean|trans_s|` (the paper) or
//!   `w_s · sqrt_sparsity(trans_s)` (Li et al. 2020: mean of `2 m_c sqrt(|f_c| / m_c + 1)`);
//! * `tau_smoothness` ([`TauSmoothness`]): `smooth_tau/s = w_s · smoothness(trans_s)` (the
//!   paper) or `w_s · group_smoothness(trans_s, 3)` (the total variation of each source's
//!   3-vector, [`TAU_GROUP`]);
//! * `tau_gate`: the field acts only where the rigid motion explains a pixel worse than no
//!   motion: per scale and source the warps use `tau_s,i · g_i`, with the 0/1 gate
//!   `g_i = valid_rigid_i ∧ (e_rigid_i > id_i)`, `e_rigid_i` the photometric error of
//!   `inverse_warp(I_i, Z_s, T_i, K)` without tau (valid where `valid_rigid_i`) and `id_i` as
//!   for `automask` (which it does not switch on). The regularisers see the ungated `trans_s`.
//!   With `tau_gate_both` both sources' warps use `tau_s,i · g_0 · g_1`: the field acts only
//!   where neither rigid warp explains the pixel better than no motion (a mover, not a far
//!   static pixel that one source happens to explain no better).
//!
//! A mean over an empty pixel set is 0 (that term then contributes nothing).

use crate::batch::Exec;
use crate::camera::{pose_mat_f64, TauForm};
use crate::error::{parse_option, Error, Result};
use crate::photometric::Photometric;
use crate::shape::{fmt_shape, View};
use crate::smooth::{group_smoothness_sample, smoothness_sample, sqrt_sparsity_sample, SMOOTH_BETA};
use crate::splat::forward_warp_into;
use crate::torch_resize::{normalize_one, resize_one};
use crate::warp::inverse_warp_into;
use crate::SSIM_WEIGHT;

/// Number of scales (full, 1/2, 1/4).
pub const NUM_SCALES: usize = 3;
/// Regulariser weight at scale 0; `w_s = REG_WEIGHT / 2^s` (the paper's 0.01).
pub const REG_WEIGHT: f64 = 0.01;
/// Names of the terms, in the order of [`ObjectiveTerms::entries`].
pub const OBJECTIVE_TERMS: [&str; 6] = ["total", "inverse", "forward", "smooth_disp", "smooth_tau", "sparse_tau"];
/// Channels of one source's translation vector: the group of [`TauSmoothness::Group`].
pub const TAU_GROUP: usize = 3;

/// The sparsity penalty `sparse_tau` of the translation field (torch's `TAU_SPARSITIES`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum TauSparsity {
    /// `mean|trans_s|` (the paper; `"l1"`).
    #[default]
    L1,
    /// [`sqrt_sparsity`](crate::sqrt_sparsity) of `trans_s` (Li et al. 2020; `"sqrt"`).
    Sqrt,
}

impl TauSparsity {
    /// The penalties by their Python names, in the order of torch's `TAU_SPARSITIES`.
    pub const NAMES: [(&'static str, TauSparsity); 2] = [("l1", TauSparsity::L1), ("sqrt", TauSparsity::Sqrt)];
}

impl std::str::FromStr for TauSparsity {
    type Err = Error;

    /// `"l1"` or `"sqrt"`; anything else is [`Error::InvalidValue`] naming `tau_sparsity`.
    fn from_str(s: &str) -> Result<Self> {
        parse_option("tau_sparsity", s, &Self::NAMES)
    }
}

/// The smoothness penalty `smooth_tau` of the translation field (torch's `TAU_SMOOTHNESSES`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum TauSmoothness {
    /// [`smoothness`](crate::smoothness) of `trans_s`, second order (the paper; `"paper"`).
    #[default]
    Paper,
    /// [`group_smoothness`](crate::group_smoothness) of `trans_s` with groups of
    /// [`TAU_GROUP`] channels: one norm per source's 3-vector (Li et al. 2020; `"group"`).
    Group,
}

impl TauSmoothness {
    /// The penalties by their Python names, in the order of torch's `TAU_SMOOTHNESSES`.
    pub const NAMES: [(&'static str, TauSmoothness); 2] =
        [("paper", TauSmoothness::Paper), ("group", TauSmoothness::Group)];
}

impl std::str::FromStr for TauSmoothness {
    type Err = Error;

    /// `"paper"` or `"group"`; anything else is [`Error::InvalidValue`] naming `tau_smoothness`.
    fn from_str(s: &str) -> Result<Self> {
        parse_option("tau_smoothness", s, &Self::NAMES)
    }
}

/// How the inverse-warp errors of the two sources are combined.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reduction {
    /// Per-pixel minimum over the sources, times 2 (the paper's best; default).
    Min,
    /// Sum over the sources of each one's mean over its valid pixels.
    Avg,
}

/// One sample's inputs (shapes as in docs/design.md "Interfaces").
#[derive(Debug, Clone, Copy)]
pub struct ObjectiveInput<'a> {
    /// Target frame `(3, H, W)`, H and W divisible by 4.
    pub img_tgt: View<'a>,
    /// Source frames `(2, 3, H, W)`, ordered `[t−1, t+1]`.
    pub img_srcs: View<'a>,
    /// Raw disparities `(H, W)`, `(H/2, W/2)`, `(H/4, W/4)`.
    pub disps: [View<'a>; 3],
    /// Pose vectors `T_src_tgt` `(2, 6)` for `[t−1, t+1]`.
    pub poses: View<'a>,
    /// Translation fields `(6, H_s, W_s)` per scale (channels 0–2 for `t−1`), or `None`.
    pub taus: Option<[View<'a>; 3]>,
    /// Full-resolution intrinsics `(3, 3)`.
    pub k: View<'a>,
    /// Inverse-term reduction.
    pub reduction: Reduction,
    /// Include the forward-warp term.
    pub forward: bool,
    /// Soft z-buffer temperature of the splat, or `None`.
    pub z_temperature: Option<f32>,
    /// monodepth2's auto-masking of the inverse term (beyond the paper; `false` = the paper).
    pub automask: bool,
    /// Factor on the translation regularisers (`1.0` = the paper).
    pub tau_weight: f64,
    /// Factor on the disparity smoothness (`1.0` = the paper).
    pub smooth_weight: f64,
    /// How `tau` moves a point in the warps (the paper: [`TauForm::Multiplicative`]).
    pub tau_form: TauForm,
    /// `sparse_tau`'s penalty (the paper: [`TauSparsity::L1`]).
    pub tau_sparsity: TauSparsity,
    /// `smooth_tau`'s penalty (the paper: [`TauSmoothness::Paper`]).
    pub tau_smoothness: TauSmoothness,
    /// Gate the field by the rigid residual (module doc; `false` = the paper).
    pub tau_gate: bool,
    /// With `tau_gate`: the field of each source acts only where both sources' gates are on
    /// (module doc; needs `tau_gate`).
    pub tau_gate_both: bool,
}

/// The five weighted terms of one scale; `total` is their sum.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ScaleTerms {
    /// Inverse-warp photometric term.
    pub inverse: f64,
    /// Forward-warp (splat) photometric term.
    pub forward: f64,
    /// `w_s · smoothness(D_s)`.
    pub smooth_disp: f64,
    /// `w_s · smoothness(trans_s)` (or its [`TauSmoothness`]).
    pub smooth_tau: f64,
    /// `w_s · mean|trans_s|` (or its [`TauSparsity`]).
    pub sparse_tau: f64,
}

impl ScaleTerms {
    fn total(&self) -> f64 {
        self.inverse + self.forward + self.smooth_disp + self.smooth_tau + self.sparse_tau
    }

    fn get(&self, name: &str) -> f64 {
        match name {
            "inverse" => self.inverse,
            "forward" => self.forward,
            "smooth_disp" => self.smooth_disp,
            "smooth_tau" => self.smooth_tau,
            "sparse_tau" => self.sparse_tau,
            _ => self.total(),
        }
    }
}

/// Terms of every scale.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObjectiveTerms {
    /// Per scale, full resolution first.
    pub scales: [ScaleTerms; 3],
}

impl ObjectiveTerms {
    /// `(name, value)` pairs: `total`, `inverse`, …, `sparse_tau` (summed over scales), then
    /// `<term>/<s>` for every term and scale.
    pub fn entries(&self) -> Vec<(String, f64)> {
        let mut out = Vec::new();
        for name in OBJECTIVE_TERMS {
            out.push((name.to_string(), self.scales.iter().map(|s| s.get(name)).sum()));
        }
        for name in OBJECTIVE_TERMS {
            for (s, t) in self.scales.iter().enumerate() {
                out.push((format!("{name}/{s}"), t.get(name)));
            }
        }
        out
    }
}

fn expect(what: &str, v: &View<'_>, shape: &[usize]) -> Result<()> {
    crate::shape::check_len(what, *v)?;
    if v.shape != shape {
        return Err(Error::ShapeMismatch {
            what: what.to_string(),
            expected: fmt_shape(shape),
            got: fmt_shape(v.shape),
        });
    }
    Ok(())
}

/// The objective of one sample. `exec` only decides whether the three scales run in parallel
/// (the result is the same either way).
pub fn objective(inp: &ObjectiveInput<'_>, exec: Exec) -> Result<ObjectiveTerms> {
    if inp.img_tgt.shape.len() != 3 || inp.img_tgt.shape[0] != 3 {
        return Err(Error::ShapeMismatch {
            what: "img_tgt must have shape (3, H, W)".to_string(),
            expected: "(3, H, W)".to_string(),
            got: fmt_shape(inp.img_tgt.shape),
        });
    }
    crate::shape::check_len("img_tgt", inp.img_tgt)?;
    let (h, w) = (inp.img_tgt.shape[1], inp.img_tgt.shape[2]);
    if h % 4 != 0 || w % 4 != 0 || h < 12 || w < 12 {
        return Err(Error::TooSmall {
            what: "img_tgt".to_string(),
            got: fmt_shape(inp.img_tgt.shape),
            why: "H and W must be divisible by 4 (three scales) and at least 12".to_string(),
        });
    }
    expect("img_srcs must have shape (2, 3, H, W) like img_tgt", &inp.img_srcs, &[2, 3, h, w])?;
    expect("poses must have shape (2, 6)", &inp.poses, &[2, 6])?;
    expect("K must have shape (3, 3)", &inp.k, &[3, 3])?;
    for s in 0..NUM_SCALES {
        expect(&format!("disps[{s}] must have shape (H/2^s, W/2^s)"), &inp.disps[s], &[h >> s, w >> s])?;
        if let Some(taus) = &inp.taus {
            expect(&format!("taus[{s}] must have shape (6, H/2^s, W/2^s)"), &taus[s], &[6, h >> s, w >> s])?;
        }
    }
    crate::photometric::check_weight(SSIM_WEIGHT)?;
    if let Some(t) = inp.z_temperature {
        if !(t.is_finite() && t > 0.0) {
            return Err(Error::InvalidValue {
                what: "z_temperature".to_string(),
                value: t.to_string(),
                why: "must be a finite number > 0, or None".to_string(),
            });
        }
    }
    for (what, value) in [("tau_weight", inp.tau_weight), ("smooth_weight", inp.smooth_weight)] {
        if !(value.is_finite() && value >= 0.0) {
            return Err(Error::InvalidValue {
                what: what.to_string(),
                value: value.to_string(),
                why: "must be a finite number >= 0".to_string(),
            });
        }
    }
    if inp.tau_gate_both && !inp.tau_gate {
        return Err(Error::InvalidValue {
            what: "tau_gate_both".to_string(),
            value: "true".to_string(),
            why: "needs tau_gate".to_string(),
        });
    }
    let poses: [[f32; 16]; 2] = [0, 1].map(|i| pose_mat_f64(&inp.poses.data[6 * i..6 * i + 6]).map(|x| x as f32));
    let run = |s: usize| scale_terms(inp, s, h, w, &poses);
    let scales = match exec {
        Exec::Serial => [run(0)?, run(1)?, run(2)?],
        Exec::Parallel => {
            let (a, (b, c)) = rayon::join(|| run(0), || rayon::join(|| run(1), || run(2)));
            [a?, b?, c?]
        }
    };
    Ok(ObjectiveTerms { scales })
}

/// Mean of `values` where `mask`; 0 for an empty mask. `f64` sum in raster order.
fn masked_mean(values: &[f32], mask: impl Fn(usize) -> bool) -> f64 {
    let (mut sum, mut count) = (0.0f64, 0usize);
    for (i, &v) in values.iter().enumerate() {
        if mask(i) {
            sum += v as f64;
            count += 1;
        }
    }
    if count == 0 {
        0.0
    } else {
        sum / count as f64
    }
}

fn scale_terms(inp: &ObjectiveInput<'_>, s: usize, h: usize, w: usize, poses: &[[f32; 16]; 2]) -> Result<ScaleTerms> {
    let (hs, ws) = (h >> s, w >> s);
    let hw = h * w;
    let weight_s = REG_WEIGHT / (1u32 << s) as f64;
    let mut disp_norm = vec![0.0f32; hs * ws];
    normalize_one(inp.disps[s].data, &mut disp_norm, s).map_err(|e| match e {
        Error::InvalidValue { value, why, .. } => Error::InvalidValue { what: format!("disps[{s}]"), value, why },
        other => other,
    })?;
    let inv_depth: Vec<f32> = disp_norm.iter().map(|&d| 1.0 / d).collect();
    let mut depth = vec![0.0f32; hw];
    resize_one(&inv_depth, hs, ws, h, w, &mut depth);
    let tau_full: Option<Vec<f32>> = inp.taus.as_ref().map(|taus| {
        let mut t = vec![0.0f32; 6 * hw];
        for ch in 0..6 {
            resize_one(&taus[s].data[ch * hs * ws..(ch + 1) * hs * ws], hs, ws, h, w, &mut t[ch * hw..(ch + 1) * hw]);
        }
        t
    });
    let depth_shape = [h, w];
    let img_shape = [3, h, w];
    let tau_shape = [3, h, w];
    let k4 = [4usize, 4];
    let depth_v = View { data: &depth, shape: &depth_shape };
    let tgt = inp.img_tgt;
    let mut pe = Photometric::new(3, h, w);
    // The error of each source left where it is (no warp at all): auto-masking's reference, and
    // the gate's.
    let gate = inp.tau_gate && tau_full.is_some();
    let identity: Option<[Vec<f32>; 2]> = (inp.automask || gate).then(|| {
        [0, 1].map(|i| {
            let mut id = vec![0.0f32; hw];
            pe.error(&inp.img_srcs.data[i * 3 * hw..(i + 1) * 3 * hw], tgt.data, SSIM_WEIGHT, &mut id);
            id
        })
    });
    let mut errors = [vec![0.0f32; hw], vec![0.0f32; hw]];
    let mut forward = 0.0f64;
    let mut warped = vec![0.0f32; 3 * hw];
    let mut valid = vec![false; hw];
    let mut weight = vec![0.0f32; hw];
    // The 0/1 gate of each source: its rigid warp (no tau) is valid and explains the target
    // worse than the unwarped source; with `tau_gate_both`, both sources' gates multiplied.
    let mut gates: [Vec<f32>; 2] = [Vec::new(), Vec::new()];
    if let (true, Some(id)) = (gate, &identity) {
        for (i, g_i) in gates.iter_mut().enumerate() {
            let src_v = View { data: &inp.img_srcs.data[i * 3 * hw..(i + 1) * 3 * hw], shape: &img_shape };
            let t_v = View { data: &poses[i], shape: &k4 };
            inverse_warp_into(src_v, depth_v, t_v, inp.k, None, inp.tau_form, &mut warped, &mut valid, Exec::Serial)?;
            pe.error(&warped, tgt.data, SSIM_WEIGHT, &mut errors[i]);
            *g_i = (0..hw).map(|j| if valid[j] && errors[i][j] > id[i][j] { 1.0f32 } else { 0.0 }).collect();
        }
        if inp.tau_gate_both {
            let both: Vec<f32> = gates[0].iter().zip(&gates[1]).map(|(&a, &b)| a * b).collect();
            gates = [both.clone(), both];
        }
    }
    let mut gated = if gate { vec![0.0f32; 3 * hw] } else { Vec::new() };
    for i in 0..2 {
        let src = &inp.img_srcs.data[i * 3 * hw..(i + 1) * 3 * hw];
        let src_v = View { data: src, shape: &img_shape };
        let t_v = View { data: &poses[i], shape: &k4 };
        let mut tau_i = tau_full.as_ref().map(|t| &t[3 * i * hw..3 * (i + 1) * hw]);
        if let Some(tau) = tau_i.filter(|_| gate) {
            // tau · g with g = 1.0 or 0.0, as torch's `tau * gate` (so a NaN tau stays NaN even
            // where the gate is off).
            for (j, &g) in gates[i].iter().enumerate() {
                for ch in 0..3 {
                    gated[ch * hw + j] = tau[ch * hw + j] * g;
                }
            }
            tau_i = Some(&gated);
        }
        let tau_v = tau_i.map(|t| View { data: t, shape: &tau_shape });
        inverse_warp_into(src_v, depth_v, t_v, inp.k, tau_v, inp.tau_form, &mut warped, &mut valid, Exec::Serial)?;
        pe.error(&warped, tgt.data, SSIM_WEIGHT, &mut errors[i]);
        for (e, &ok) in errors[i].iter_mut().zip(&valid) {
            if !ok {
                *e = f32::INFINITY;
            }
        }
        if inp.forward {
            forward_warp_into(
                tgt,
                depth_v,
                t_v,
                inp.k,
                tau_v,
                inp.tau_form,
                inp.z_temperature,
                &mut warped,
                &mut weight,
                Exec::Serial,
            )?;
            let mut fe = vec![0.0f32; hw];
            pe.error(&warped, src, SSIM_WEIGHT, &mut fe);
            forward += masked_mean(&fe, |j| weight[j] > 0.0);
        }
    }
    // Auto-masking compares with the unwarped error only when asked (the gate needs it too).
    let identity = identity.filter(|_| inp.automask);
    let inverse = match inp.reduction {
        Reduction::Min => {
            let best: Vec<f32> = errors[0]
                .iter()
                .zip(&errors[1])
                .map(|(&a, &b)| if a.is_nan() || b.is_nan() { f32::NAN } else { a.min(b) })
                .collect();
            match &identity {
                None => 2.0 * masked_mean(&best, |j| best[j].is_finite()),
                Some(id) => 2.0 * masked_mean(&best, |j| best[j].is_finite() && best[j] < id[0][j].min(id[1][j])),
            }
        }
        Reduction::Avg => errors
            .iter()
            .enumerate()
            .map(|(i, e)| match &identity {
                None => masked_mean(e, |j| e[j].is_finite()),
                Some(id) => masked_mean(e, |j| e[j].is_finite() && e[j] < id[i][j]),
            })
            .sum(),
    };
    let beta = SMOOTH_BETA as f64;
    let smooth_disp = inp.smooth_weight * weight_s * smoothness_sample(&disp_norm, 1, hs, ws, beta);
    let (smooth_tau, sparse_tau) = match &inp.taus {
        Some(taus) => {
            let t = taus[s].data;
            let smooth = match inp.tau_smoothness {
                TauSmoothness::Paper => smoothness_sample(t, 6, hs, ws, beta),
                TauSmoothness::Group => group_smoothness_sample(t, 6 / TAU_GROUP, TAU_GROUP, hs, ws),
            };
            let sparse = match inp.tau_sparsity {
                TauSparsity::L1 => t.iter().map(|&x| (x as f64).abs()).sum::<f64>() / t.len() as f64,
                TauSparsity::Sqrt => sqrt_sparsity_sample(t, 6, hs * ws),
            };
            let w = inp.tau_weight * weight_s;
            (w * smooth, w * sparse)
        }
        None => (0.0, 0.0),
    };
    Ok(ScaleTerms { inverse, forward, smooth_disp, smooth_tau, sparse_tau })
}
