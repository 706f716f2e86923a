//! warpcore: the deterministic CPU reference of sfmdepth's image formation and losses.
//!
//! Every formula here is the one of `docs/design.md` ("Conventions", "Image formation", "Losses"),
//! or of an option beyond the paper that the torch code in `sfmdepth` offers (the translation
//! field's [`TauForm`], [`TauSparsity`], [`TauSmoothness`] and gate); the torch code is tested
//! against it. Exactness comes first:
//!
//! * geometry (back-projection, rigid motion, projection, bilinear and splat weights) is computed
//!   per pixel in `f64` and rounded to `f32` once, at the output;
//! * sums (splat accumulators, means) are `f64` and run in a fixed order: the forward warp
//!   accumulates each destination pixel in source-pixel raster order;
//! * leading batch dimensions are processed in parallel with rayon, one sample per task, each
//!   sample serially, so results are bit-identical for any thread count.
//!
//! # How to read this crate
//!
//! Each operation with a fast path has two kernels in its file. The **reference kernel** comes
//! first, in a `reference` module: docs/design.md's formula as plain scalar loops, one pixel at a
//! time, `f64` where the contract says so, libm's `exp`, fresh zeroed buffers
//! (`warp::reference`, `splat::reference`, `ssim::reference`, `photometric::reference`, and
//! `camera::reference` for the projection). The **fast kernel** follows: what the public
//! functions run, with the tricks (row passes that vectorise, AVX2 copies chosen at run time
//! (`simd.rs`), warpcore's own `exp` (`expm.rs`), the vectorisable floor, the folded rigid
//! projection, uninitialised outputs, reused and interleaved scratch, column strips). A
//! `fast_vs_reference` test module at the end of each file holds the fast kernel to the
//! reference through the public functions (in `camera.rs`, `arrangements_vs_reference`; in
//! `expm.rs`, the own `exp` against libm's, ≤ 2 ulp), on proptest inputs and on edge cases
//! (exact borders, invalid depths, NaN, holes), serially and on rayon pools of 1, 2 and 8
//! threads: **bit for bit** where the arithmetic is the same (inverse warp, SSIM, photometric
//! error, and the splat given warpcore's `exp`), and within a stated bound where it is not (the
//! splat with libm's `exp`: 1 `f32` ulp; the projection's arrangements against the formula as
//! written: `1.1e-12 · (1 + |u'|)`); each test says why its bound is what it is. Resizing, mean
//! normalisation, the regularisers (smoothness, group smoothness, sqrt sparsity) and the objective
//! have no fast path: their kernels are already the plain loops, and so is the scale-invariant log
//! loss of the supervised ceiling (`supervised.rs`, beyond the paper).
//!
//! The 3×3 / 4×4 camera algebra (K, K⁻¹, poses, the pose-vector map) uses nalgebra's
//! fixed-size types, whose products sum in the order of the loops they replaced, so results are
//! bit for bit unchanged; the inverse of `K` stays warpcore's own (cofactors times `1 / det`),
//! because nalgebra's `try_inverse` divides by `det` and differs in the last bit for about half
//! of all `K`. The row kernel of the rigid projection keeps plain arrays (it vectorises).
//!
//! Arrays are flat, C-contiguous (row-major) `f32` slices with an explicit shape ([`View`]);
//! images are planar `(…, C, H, W)`, maps `(…, H, W)`. Pixel centres sit at integers. Not
//! `ndarray`: every kernel walks whole rows of one plane, which a slice and its shape say as
//! plainly, and the binding hands numpy's buffers over without a copy either way; `ndarray`
//! lives at that boundary (the binding's `numpy` crate).
//!
//! NaN handling (documented once here, tested in the bindings): NaN in a depth, pose, `K` or `tau`
//! makes the projected coordinates NaN; the inverse warp then returns NaN colours and
//! `valid = false`, the forward warp drops that pixel (it scatters nothing). NaN colours
//! propagate to every output pixel whose formula reads them (including taps of weight 0, as in
//! `grid_sample`). SSIM, the photometric error, smoothness and resizing propagate NaN like IEEE
//! arithmetic does.
#![deny(missing_docs)]

mod batch;
mod camera;
mod error;
mod expm;
mod objective;
mod photometric;
mod shape;
mod simd;
mod smooth;
mod splat;
mod ssim;
mod supervised;
#[cfg(test)]
mod testing;
mod torch_resize;
mod warp;

pub use batch::Exec;
pub use camera::{points_from_depth, points_from_depth_into, pose_vec_to_mat, project, Projection, TauForm};
pub use error::{Error, Result};
pub use objective::{
    objective, ObjectiveInput, ObjectiveTerms, Reduction, ScaleTerms, TauSmoothness, TauSparsity, NUM_SCALES,
    OBJECTIVE_TERMS, REG_WEIGHT, TAU_GROUP,
};
pub use photometric::{photometric_error, photometric_error_into, SSIM_WEIGHT};
pub use shape::{Array, View};
pub use smooth::{group_smoothness, smoothness, sqrt_sparsity, SMOOTH_BETA, SQRT_EPS};
pub use splat::{forward_warp, forward_warp_into, Z_TEMPERATURE_CLAMP};
pub use ssim::{ssim, ssim_into, SSIM_C1, SSIM_C2, SSIM_WINDOW_1D};
pub use supervised::{
    scale_invariant_log_loss, supervised_objective, SupervisedTerms, GT_MAX_DEPTH, GT_MIN_DEPTH, SUPERVISED_TERMS,
};
pub use torch_resize::{mean_normalize, mean_normalize_into, resize_bilinear, resize_bilinear_into};
pub use warp::{inverse_warp, inverse_warp_into};

/// Smallest valid source depth (scene units): a projected point with `z <= Z_MIN` is invalid.
pub const Z_MIN: f64 = 1e-3;
