//! Inputs and runners shared by the unit tests that hold each fast kernel to its reference
//! kernel (`warp.rs`, `splat.rs`, `ssim.rs`, `photometric.rs`).

use crate::batch::Exec;
use crate::camera::{pose_mat_f64, Projector, TauForm};
use crate::shape::View;
use std::sync::OnceLock;

// `noise` and `k_for` are shared with the integration tests (`tests/common/`): one file, two users.
#[path = "../tests/common/inputs.rs"]
mod inputs;
pub(crate) use inputs::{k_for, noise};

/// `T_src_tgt` (row-major 4×4, f32) of a random pose vector: translations up to `t_max`,
/// rotations up to `r_max` radians.
pub(crate) fn random_pose(seed: u64, t_max: f32, r_max: f32) -> Vec<f32> {
    let mut v = noise(6, seed, -t_max, t_max);
    for a in &mut v[3..] {
        *a *= r_max / t_max.max(f32::MIN_POSITIVE);
    }
    pose_mat_f64(&v).map(|x| x as f32).to_vec()
}

/// Depths in `[lo, hi)`, with invalid ones mixed in when asked (0, negative, NaN, +inf: one
/// pixel in ten).
pub(crate) fn depths(n: usize, seed: u64, lo: f32, hi: f32, with_invalid: bool) -> Vec<f32> {
    let mut d = noise(n, seed, lo, hi);
    if with_invalid {
        let pick = noise(n, seed ^ 0x5555, 0.0, 1.0);
        for (d, p) in d.iter_mut().zip(pick) {
            *d = match (p * 40.0) as u32 {
                0 => 0.0,
                1 => -1.5,
                2 => f32::NAN,
                3 => f32::INFINITY,
                _ => *d,
            };
        }
    }
    d
}

/// Runs `f` serially and on rayon pools of 1, 2 and 8 threads (the project rule: results are
/// bit-identical for any thread count), passing the execution mode.
pub(crate) fn for_each_exec(mut f: impl FnMut(Exec) + Send) {
    static POOLS: OnceLock<Vec<rayon::ThreadPool>> = OnceLock::new();
    let pools = POOLS.get_or_init(|| {
        [1, 2, 8]
            .map(|threads| rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("a rayon pool"))
            .into()
    });
    f(Exec::Serial);
    for pool in pools {
        pool.install(|| f(Exec::Parallel));
    }
}

/// The same `f32` bits, or both NaN (a NaN's payload is not part of any contract here).
pub(crate) fn same_f32(a: f32, b: f32) -> bool {
    a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan())
}

/// Distance in ulp between two finite `f32` of the same sign (their bit patterns are ordered);
/// 0 for two NaNs, `u32::MAX` for NaN against a number.
pub(crate) fn ulps_f32(a: f32, b: f32) -> u32 {
    match (a.is_nan(), b.is_nan()) {
        (true, true) => 0,
        (false, false) if a == b => 0,
        (false, false) if a.is_sign_negative() == b.is_sign_negative() => a.to_bits().abs_diff(b.to_bits()),
        _ => u32::MAX,
    }
}

/// A batch of warp inputs: `n` samples of `(C, H, W)` images, depths, poses, one shared `K`
/// and an optional `tau`, applied in `tau_form`.
pub(crate) struct Scene {
    pub chw: (usize, usize, usize),
    pub n: usize,
    pub img: Vec<f32>,
    pub depth: Vec<f32>,
    pub t: Vec<f32>,
    pub k: [f32; 9],
    pub tau: Option<Vec<f32>>,
    pub tau_form: TauForm,
    shapes: [Vec<usize>; 5],
}

/// The views of a [`Scene`] in the warps' argument order: image, depth, `T_src_tgt`, `K`, tau.
pub(crate) type SceneViews<'a> = (View<'a>, View<'a>, View<'a>, View<'a>, Option<View<'a>>);

impl Scene {
    /// Noise images in `[0, 1)`, depths in `[0.5, 20)` (with invalid ones when `invalid`),
    /// translations up to `t_max` and rotations up to 0.1 rad, tau in `[−0.2, 0.2)`, the
    /// multiplicative form (set `tau_form` for the other).
    pub fn random(n: usize, chw: (usize, usize, usize), seed: u64, t_max: f32, with_tau: bool, invalid: bool) -> Self {
        let (c, h, w) = chw;
        let hw = h * w;
        Scene {
            chw,
            n,
            img: noise(n * c * hw, seed, 0.0, 1.0),
            depth: depths(n * hw, seed + 1, 0.5, 20.0, invalid),
            t: (0..n).flat_map(|b| random_pose(seed + 2 + b as u64, t_max, 0.1)).collect(),
            k: k_for(w, h),
            tau: with_tau.then(|| noise(n * 3 * hw, seed + 99, -0.2, 0.2)),
            tau_form: TauForm::Multiplicative,
            shapes: [vec![n, c, h, w], vec![n, h, w], vec![n, 4, 4], vec![3, 3], vec![n, 3, h, w]],
        }
    }

    /// The whole batch as views.
    pub fn views(&self) -> SceneViews<'_> {
        let [si, sd, st, sk, stau] = &self.shapes;
        (
            View { data: &self.img, shape: si },
            View { data: &self.depth, shape: sd },
            View { data: &self.t, shape: st },
            View { data: &self.k, shape: sk },
            self.tau.as_ref().map(|t| View { data: t, shape: stau }),
        )
    }

    /// Sample `b`: its projector (with `tau_form`), depth `(H, W)`, tau `(3, H, W)` and image
    /// `(C, H, W)`.
    pub fn sample(&self, b: usize) -> (Projector, &[f32], Option<&[f32]>, &[f32]) {
        let (c, h, w) = self.chw;
        let hw = h * w;
        let p = Projector::new(&self.k, Some(&self.t[16 * b..16 * (b + 1)])).expect("an invertible K");
        let p = p.with_tau_form(self.tau_form);
        let tau = self.tau.as_ref().map(|t| &t[3 * hw * b..3 * hw * (b + 1)]);
        (p, &self.depth[hw * b..hw * (b + 1)], tau, &self.img[c * hw * b..c * hw * (b + 1)])
    }

    /// Sets every sample's pose to the pure translation `(tx, ty, 0)`.
    pub fn translate(&mut self, tx: f32, ty: f32) {
        let m = [1.0, 0.0, 0.0, tx, 0.0, 1.0, 0.0, ty, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0];
        self.t = (0..self.n).flat_map(|_| m).collect();
    }
}
