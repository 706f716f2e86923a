//! Pose vectors, back-projection and projection (docs/design.md "Conventions", "Image formation").
//!
//! For a target pixel `p = (u, v)` with depth `d` and optional translation `tau`:
//! `X = d · K⁻¹ (u, v, 1)ᵀ`, then the object motion `X = (1 + tau) ⊙ X` ([`TauForm::Multiplicative`],
//! the paper) or `X = X + tau` ([`TauForm::Additive`], beyond the paper: a displacement in scene
//! units), then `X' = R X + t`, `(a, b, z) = K X'`, `u' = a / z`, `v' = b / z`. All of it in `f64`,
//! per pixel. Without `tau` the two forms are the same rigid projection.
//!
//! [`reference`] is that formula as written. The kernels use [`Projector::project`], the same
//! algebra arranged as a displacement from the pixel so that the identity motion is exact (see
//! there), and its row form [`RigidRow`] with `K (R − I) K⁻¹` folded per sample; the tests at
//! the end of this file bound how far each arrangement is from the formula. The 3×3 and 4×4
//! algebra is nalgebra's fixed-size types (its products sum in the order these loops did, so
//! every result is bit for bit what the hand-written products gave); the inverse of `K` is our
//! own ([`mat3_inverse`] says why).

use crate::batch::{each1, Exec};
use crate::error::{parse_option, Error, Result};
use crate::expm::ROUND_MAGIC;
use crate::shape::{batch_shape, check_out, check_same, concat, fmt_shape, Arg, Array, View};
use nalgebra::{Matrix3, Matrix4, Vector3};

/// How the per-pixel translation `tau` moves a back-projected target point `X` before the rigid
/// motion (docs/design.md "Image formation"; Python's `tau_form`, torch's `geometry.camera.TAU_FORMS`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum TauForm {
    /// `X ← (1 + tau) ⊙ X`: `tau` is relative, so the displacement grows with the depth (the
    /// paper; `"multiplicative"`).
    #[default]
    Multiplicative,
    /// `X ← X + tau`: `tau` is a displacement in scene (depth) units, whatever the depth
    /// (`"additive"`; beyond the paper).
    Additive,
}

impl TauForm {
    /// The forms by their Python names, in the order of torch's `TAU_FORMS`.
    pub const NAMES: [(&'static str, TauForm); 2] =
        [("multiplicative", TauForm::Multiplicative), ("additive", TauForm::Additive)];
}

impl std::str::FromStr for TauForm {
    type Err = Error;

    /// `"multiplicative"` or `"additive"`; anything else is [`Error::InvalidValue`] naming
    /// `tau_form`.
    fn from_str(s: &str) -> Result<Self> {
        parse_option("tau_form", s, &Self::NAMES)
    }
}

/// The projection of docs/design.md "Image formation" written as the formula, in `f64`. The kernels
/// do not call it (they use [`Projector::project`]); the tests bound the distance.
#[cfg_attr(not(test), allow(dead_code))]
pub(crate) mod reference {
    use super::TauForm;
    use nalgebra::{Matrix3, Vector3};

    /// `(u', v', z)` of target pixel `(u, v)` with depth `d`: `X = d K⁻¹ (u, v, 1)ᵀ`,
    /// `X = (1 + tau) ⊙ X` or `X = X + tau` (`form`), `X' = R X + t`, `(a, b, z) = K X'`,
    /// `u' = a / z`, `v' = b / z`.
    pub(crate) fn project_pixel(
        k: &Matrix3<f64>,
        r: &Matrix3<f64>,
        t: &Vector3<f64>,
        (u, v, d): (f64, f64, f64),
        tau: Option<[f64; 3]>,
        form: TauForm,
    ) -> [f64; 3] {
        let k_inv = k.try_inverse().expect("an invertible K");
        let mut x = k_inv * Vector3::new(u, v, 1.0) * d;
        if let Some(tau) = tau {
            x = match form {
                TauForm::Multiplicative => (Vector3::repeat(1.0) + Vector3::from(tau)).component_mul(&x),
                TauForm::Additive => x + Vector3::from(tau),
            };
        }
        let abz = k * (r * x + t);
        [abz[0] / abz[2], abz[1] / abz[2], abz[2]]
    }
}

/// `R = Rx(rx) · Ry(ry) · Rz(rz)` (applies `Rz` first), angles in radians.
pub(crate) fn rotation(rx: f64, ry: f64, rz: f64) -> Matrix3<f64> {
    let (sx, cx) = rx.sin_cos();
    let (sy, cy) = ry.sin_cos();
    let (sz, cz) = rz.sin_cos();
    // `Matrix3::new` takes its entries row by row.
    let m_x = Matrix3::new(1.0, 0.0, 0.0, 0.0, cx, -sx, 0.0, sx, cx);
    let m_y = Matrix3::new(cy, 0.0, sy, 0.0, 1.0, 0.0, -sy, 0.0, cy);
    let m_z = Matrix3::new(cz, -sz, 0.0, sz, cz, 0.0, 0.0, 0.0, 1.0);
    m_x * m_y * m_z
}

/// The 4×4 `T = [R | t; 0 0 0 1]` of one pose vector `(tx, ty, tz, rx, ry, rz)`, angles clamped
/// to `[−π, π]` ([`rotation`]), as a row-major array.
pub(crate) fn pose_mat_f64(vec: &[f32]) -> [f64; 16] {
    let pi = std::f64::consts::PI;
    let ang = |x: f32| (x as f64).clamp(-pi, pi);
    let mut m = Matrix4::identity();
    m.fixed_view_mut::<3, 3>(0, 0).copy_from(&rotation(ang(vec[3]), ang(vec[4]), ang(vec[5])));
    m.fixed_view_mut::<3, 1>(0, 3).copy_from(&Vector3::new(vec[0] as f64, vec[1] as f64, vec[2] as f64));
    // nalgebra stores columns: the transpose's storage is `m` row by row.
    m.transpose().as_slice().try_into().expect("16 entries")
}

/// Pose vectors `(…, 6)` → matrices `(…, 4, 4)` (`T_src_tgt`, row-major).
pub fn pose_vec_to_mat(vec: View<'_>) -> Result<Array<f32>> {
    let arg = Arg::new("vec", vec, vec![Some(6)], "6");
    let batch = batch_shape(&[&arg])?;
    let n: usize = batch.iter().product();
    let mut out = Array::filled(concat(&batch, &[4, 4]), 0.0f32);
    for b in 0..n {
        let m = pose_mat_f64(arg.sample(b));
        for (o, x) in out.data[16 * b..16 * (b + 1)].iter_mut().zip(m) {
            *o = x as f32;
        }
    }
    Ok(out)
}

/// Intrinsics, their inverse, a rigid motion in `f64`, and how `tau` moves a point.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Projector {
    tau_form: TauForm,
    k: Matrix3<f64>,
    k_inv: Matrix3<f64>,
    /// `R − I`, exactly 0 for the identity rotation.
    r_minus_i: Matrix3<f64>,
    t: Vector3<f64>,
    /// `K (R − I) K⁻¹` (exactly 0 for the identity rotation) and `K t`: without `tau`,
    /// `q = K δ = d · A p̃ + b`.
    a: Matrix3<f64>,
    b: Vector3<f64>,
}

/// The rigid (no `tau`) projection along one image row `v`: `A p̃ = u · A[:, 0] + (v · A[:, 1] + A[:, 2])`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct RigidRow {
    v: f64,
    col: [f64; 3],
    base: [f64; 3],
    b: [f64; 3],
}

impl RigidRow {
    /// `(u', v', z)` of pixel `(u, v)` with depth `d`, as [`Projector::project`] without `tau`.
    #[inline(always)]
    pub fn project(&self, u: f64, d: f64) -> [f64; 3] {
        let q0 = d * (self.base[0] + u * self.col[0]) + self.b[0];
        let q1 = d * (self.base[1] + u * self.col[1]) + self.b[1];
        let q2 = d * (self.base[2] + u * self.col[2]) + self.b[2];
        let z = d + q2;
        [u + (q0 - u * q2) / z, self.v + (q1 - self.v * q2) / z, z]
    }
}

impl Projector {
    /// `(u', v', z)` of every pixel of row `y` (depths `d`, optional `tau` planes of the sample)
    /// into `uvz` (`3 × w`: u', then v', then z). Without `tau` the loop is branch-free, so it
    /// vectorises; the values are those of [`Projector::project`] bit for bit.
    pub fn project_row(&self, y: usize, w: usize, d: &[f32], tau: Option<&[f32]>, hw: usize, uvz: &mut [f64]) {
        let (ur, rest) = uvz.split_at_mut(w);
        let (vr, zr) = rest.split_at_mut(w);
        let d = &d[y * w..(y + 1) * w];
        match tau {
            None => {
                let row = self.rigid_row(y as f64);
                for x in 0..w {
                    let [u, v, z] = row.project(x as f64, d[x] as f64);
                    ur[x] = u;
                    vr[x] = v;
                    zr[x] = z;
                }
            }
            Some(_) => {
                for x in 0..w {
                    let i = y * w + x;
                    let [u, v, z] = self.project(x as f64, y as f64, d[x] as f64, GeomArgs::tau_at(tau, i, hw));
                    ur[x] = u;
                    vr[x] = v;
                    zr[x] = z;
                }
            }
        }
    }
}

/// `⌊x⌋` for `|x| < 2⁵¹` without a libm call (x86-64 baseline has no `roundsd`) and without an
/// integer conversion (AVX2 has no packed `f64 → i64`), so loops of it vectorise: adding and
/// subtracting [`ROUND_MAGIC`] rounds to the nearest integer exactly, then one step down where
/// that rounded up. Callers check the range first (`u ∈ [−1, W)`); outside it the value is
/// unspecified, never undefined behaviour.
#[inline(always)]
pub(crate) fn floor_in_range(x: f64) -> f64 {
    let t = (x + ROUND_MAGIC) - ROUND_MAGIC;
    if t > x {
        t - 1.0
    } else {
        t
    }
}

impl Projector {
    /// From a row-major 3×3 `K` and a 4×4 `T_src_tgt` (only its top 3×4 rows are used), with
    /// the paper's [`TauForm::Multiplicative`] (see [`Projector::with_tau_form`]).
    pub fn new(k: &[f32], t_src_tgt: Option<&[f32]>) -> Result<Self> {
        let k = Matrix3::from_fn(|i, j| k[3 * i + j] as f64);
        let k_inv = mat3_inverse(&k)?;
        let (r, t) = match t_src_tgt {
            Some(m) => (Matrix3::from_fn(|i, j| m[4 * i + j] as f64), Vector3::from_fn(|i, _| m[4 * i + 3] as f64)),
            None => (Matrix3::identity(), Vector3::zeros()),
        };
        let r_minus_i = r - Matrix3::identity();
        Ok(Projector { tau_form: TauForm::Multiplicative, k, k_inv, r_minus_i, t, a: k * r_minus_i * k_inv, b: k * t })
    }

    /// The same projector with `tau` applied in `form` (no effect on the rigid projection).
    pub fn with_tau_form(self, tau_form: TauForm) -> Self {
        Projector { tau_form, ..self }
    }

    /// The rigid projection of row `v` (see [`RigidRow`]).
    #[inline(always)]
    pub fn rigid_row(&self, v: f64) -> RigidRow {
        let a = &self.a;
        RigidRow {
            v,
            col: [a[(0, 0)], a[(1, 0)], a[(2, 0)]],
            base: [0, 1, 2].map(|i| v * a[(i, 1)] + a[(i, 2)]),
            b: self.b.into(),
        }
    }

    /// `d · K⁻¹ (u, v, 1)ᵀ`.
    #[inline(always)]
    pub fn back_project(&self, u: f64, v: f64, d: f64) -> Vector3<f64> {
        self.k_inv * Vector3::new(u, v, 1.0) * d
    }

    /// `(u', v', z)` of target pixel `(u, v)` with depth `d` and optional `tau`.
    ///
    /// Computed as a displacement from the pixel, which is mathematically the formula of the
    /// module doc but exact where it should be: with `X0 = d K⁻¹ p̃`, `p̃ = (u, v, 1)`, and the
    /// object motion `m = tau ⊙ X0` (multiplicative: `(1 + tau) ⊙ X0 = X0 + m`) or `m = tau`
    /// (additive), we have `K X' = d p̃ + K δ` with `δ = m + (R − I)(X0 + m) + t`, so
    /// `z = d + q₂`, `u' = u + (q₀ − u q₂) / z`, `v' = v + (q₁ − v q₂) / z` for `q = K δ`.
    /// The identity motion gives `δ = 0` and so `u' = u`, `z = d` bit for bit (a plain
    /// `K K⁻¹` round trip lands 1e-13 off, which flips `floor` and the border tests).
    ///
    /// Without `tau` the displacement is `q = d · K (R − I) K⁻¹ p̃ + K t` ([`RigidRow`]).
    #[inline(always)]
    pub fn project(&self, u: f64, v: f64, d: f64, tau: Option<[f64; 3]>) -> [f64; 3] {
        let Some(tau) = tau else {
            return self.rigid_row(v).project(u, d);
        };
        let x0 = self.back_project(u, v, d);
        let moved = match self.tau_form {
            TauForm::Multiplicative => Vector3::from(tau).component_mul(&x0), // tau ⊙ X0
            TauForm::Additive => Vector3::from(tau),
        };
        let delta = self.t + moved + self.r_minus_i * (x0 + moved);
        let q = self.k * delta;
        let z = d + q[2];
        [u + (q[0] - u * q[2]) / z, v + (q[1] - v * q[2]) / z, z]
    }
}

/// Inverse of a 3×3 matrix by cofactors times `1 / det`; fails when it is singular or not finite
/// (a NaN or infinite entry would turn every back-projected point into NaN). Not nalgebra's `try_inverse`, which divides each cofactor by `det`:
/// that differs in the last bit for about half of all `K` (measured on 200 000 random
/// intrinsics), and warpcore's results would change with it.
fn mat3_inverse(m: &Matrix3<f64>) -> Result<Matrix3<f64>> {
    let c00 = m[(1, 1)] * m[(2, 2)] - m[(1, 2)] * m[(2, 1)];
    let c01 = m[(1, 2)] * m[(2, 0)] - m[(1, 0)] * m[(2, 2)];
    let c02 = m[(1, 0)] * m[(2, 1)] - m[(1, 1)] * m[(2, 0)];
    let det = m[(0, 0)] * c00 + m[(0, 1)] * c01 + m[(0, 2)] * c02;
    if det == 0.0 || !det.is_finite() {
        return Err(Error::InvalidValue {
            what: "K".to_string(),
            value: format!("{:?}", m.transpose().as_slice().iter().map(|&x| x as f32).collect::<Vec<_>>()),
            why: format!("K must be invertible and finite (determinant is {det})"),
        });
    }
    let inv_det = 1.0 / det;
    // The adjugate (transposed cofactors), row by row.
    let adj = Matrix3::new(
        c00,
        m[(0, 2)] * m[(2, 1)] - m[(0, 1)] * m[(2, 2)],
        m[(0, 1)] * m[(1, 2)] - m[(0, 2)] * m[(1, 1)],
        c01,
        m[(0, 0)] * m[(2, 2)] - m[(0, 2)] * m[(2, 0)],
        m[(0, 2)] * m[(1, 0)] - m[(0, 0)] * m[(1, 2)],
        c02,
        m[(0, 1)] * m[(2, 0)] - m[(0, 0)] * m[(2, 1)],
        m[(0, 0)] * m[(1, 1)] - m[(0, 1)] * m[(1, 0)],
    );
    Ok(adj * inv_det)
}

/// The shape check of both warps: image `img (…, C, H, W)` (named `img_name` in messages) and
/// the geometry `depth_tgt (…, H, W)`, `T_src_tgt`, `K`, `tau` of [`GeomArgs`], the image's
/// `(H, W)` equal to the depth's → (batch shape, C, H, W).
pub(crate) fn check_warp_args(
    img_name: &'static str,
    img: View<'_>,
    depth_tgt: View<'_>,
    t_src_tgt: View<'_>,
    k: View<'_>,
    tau: Option<View<'_>>,
) -> Result<(Vec<usize>, usize, usize, usize)> {
    let g = GeomArgs::new("depth_tgt", depth_tgt, Some(t_src_tgt), k, tau, TauForm::default());
    let img = Arg::new(img_name, img, vec![None, None, None], "C, H, W");
    let (batch, h, w) = g.check(&[&img])?;
    check_same(&img, 1, &[h, w], &g.depth, "(H, W)")?;
    let c = img.core_dims()[0];
    if c == 0 {
        // The warps' kernels run per channel plane and per pixel; with no plane they would not
        // visit the pixels (and an image of no channel has nothing to warp).
        return Err(Error::TooSmall {
            what: img_name.to_string(),
            got: fmt_shape(img.view.shape),
            why: "an image needs at least one channel".to_string(),
        });
    }
    Ok((batch, c, h, w))
}

/// The arguments shared by project / warps: depth `(…, H, W)`, `T (…, 4, 4)`, `K (…, 3, 3)`,
/// `tau (…, 3, H, W)` and its form. Returns (batch, H, W) after checking every shape.
pub(crate) struct GeomArgs<'a> {
    pub depth: Arg<'a>,
    pub t: Option<Arg<'a>>,
    pub k: Arg<'a>,
    pub tau: Option<Arg<'a>>,
    pub tau_form: TauForm,
}

impl<'a> GeomArgs<'a> {
    pub fn new(
        depth_name: &'static str,
        depth: View<'a>,
        t: Option<View<'a>>,
        k: View<'a>,
        tau: Option<View<'a>>,
        tau_form: TauForm,
    ) -> Self {
        GeomArgs {
            depth: Arg::new(depth_name, depth, vec![None, None], "H, W"),
            t: t.map(|t| Arg::new("T_src_tgt", t, vec![Some(4), Some(4)], "4, 4")),
            k: Arg::new("K", k, vec![Some(3), Some(3)], "3, 3"),
            tau: tau.map(|t| Arg::new("tau", t, vec![Some(3), None, None], "3, H, W")),
            tau_form,
        }
    }

    /// All arguments (plus `extra`), for the batch check.
    pub fn check(&self, extra: &[&Arg<'_>]) -> Result<(Vec<usize>, usize, usize)> {
        let mut all: Vec<&Arg<'_>> = vec![&self.depth, &self.k];
        if let Some(t) = &self.t {
            all.push(t);
        }
        if let Some(t) = &self.tau {
            all.push(t);
        }
        all.extend_from_slice(extra);
        let batch = batch_shape(&all)?;
        let hw = self.depth.core_dims();
        let (h, w) = (hw[0], hw[1]);
        if let Some(tau) = &self.tau {
            check_same(tau, 1, hw, &self.depth, "(H, W)")?;
        }
        if h == 0 || w == 0 {
            return Err(Error::TooSmall {
                what: self.depth.name.to_string(),
                got: fmt_shape(self.depth.view.shape),
                why: "H and W must be at least 1".to_string(),
            });
        }
        Ok((batch, h, w))
    }

    /// The projector of sample `b` (with the arguments' `tau` form).
    pub fn projector(&self, b: usize) -> Result<Projector> {
        Ok(Projector::new(self.k.sample(b), self.t.as_ref().map(|t| t.sample(b)))?.with_tau_form(self.tau_form))
    }

    /// `tau` of sample `b` at pixel index `i` (plane size `hw`).
    #[inline(always)]
    pub fn tau_at(tau: Option<&[f32]>, i: usize, hw: usize) -> Option<[f64; 3]> {
        tau.map(|t| [t[i] as f64, t[hw + i] as f64, t[2 * hw + i] as f64])
    }
}

/// Back-projects every pixel: depth `(…, H, W)`, `K (…, 3, 3)` → points `(…, 3, H, W)`
/// (camera frame, rows X, Y, Z).
pub fn points_from_depth(depth: View<'_>, k: View<'_>, exec: Exec) -> Result<Array<f32>> {
    let g = GeomArgs::new("depth", depth, None, k, None, TauForm::default());
    let (batch, h, w) = g.check(&[])?;
    let mut out = Array::filled(concat(&batch, &[3, h, w]), 0.0f32);
    points_from_depth_into(depth, k, &mut out.data, exec)?;
    Ok(out)
}

/// [`points_from_depth`] into a caller buffer of `(…, 3, H, W)` elements.
pub fn points_from_depth_into(depth: View<'_>, k: View<'_>, out: &mut [f32], exec: Exec) -> Result<()> {
    let g = GeomArgs::new("depth", depth, None, k, None, TauForm::default());
    let (batch, h, w) = g.check(&[])?;
    check_out("points", out, &concat(&batch, &[3, h, w]))?;
    let n = batch.iter().product();
    let hw = h * w;
    each1(exec, n, out, 3 * hw, |b, o| {
        let p = g.projector(b)?;
        let d = g.depth.sample(b);
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                let xyz = p.back_project(x as f64, y as f64, d[i] as f64);
                o[i] = xyz[0] as f32;
                o[hw + i] = xyz[1] as f32;
                o[2 * hw + i] = xyz[2] as f32;
            }
        }
        Ok(())
    })
}

/// Projected coordinates of every target pixel, each `(…, H, W)`.
#[derive(Debug, Clone, PartialEq)]
pub struct Projection {
    /// Source column `u' = a / z` (pixels; `inf`/NaN where `z = 0`).
    pub u: Array<f32>,
    /// Source row `v' = b / z` (pixels).
    pub v: Array<f32>,
    /// Depth in the source camera (scene units).
    pub z: Array<f32>,
}

/// Projects every target pixel into the source view: depth `(…, H, W)`, `T_src_tgt (…, 4, 4)`,
/// `K (…, 3, 3)`, optional `tau (…, 3, H, W)` applied in `tau_form` (ignored without `tau`).
pub fn project(
    depth: View<'_>,
    t_src_tgt: View<'_>,
    k: View<'_>,
    tau: Option<View<'_>>,
    tau_form: TauForm,
    exec: Exec,
) -> Result<Projection> {
    let g = GeomArgs::new("depth", depth, Some(t_src_tgt), k, tau, tau_form);
    let (batch, h, w) = g.check(&[])?;
    let shape = concat(&batch, &[h, w]);
    let n: usize = batch.iter().product();
    let hw = h * w;
    // One buffer (…, 3, H, W) filled per sample, split into u, v, z afterwards.
    let mut uvz = vec![0.0f32; n * 3 * hw];
    each1(exec, n, &mut uvz, 3 * hw, |b, o| {
        let p = g.projector(b)?;
        let d = g.depth.sample(b);
        let tau = g.tau.as_ref().map(|t| t.sample(b));
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                let q = p.project(x as f64, y as f64, d[i] as f64, GeomArgs::tau_at(tau, i, hw));
                o[i] = q[0] as f32;
                o[hw + i] = q[1] as f32;
                o[2 * hw + i] = q[2] as f32;
            }
        }
        Ok(())
    })?;
    let mut u = Vec::with_capacity(n * hw);
    let mut v = Vec::with_capacity(n * hw);
    let mut z = Vec::with_capacity(n * hw);
    for s in uvz.chunks(3 * hw) {
        u.extend_from_slice(&s[..hw]);
        v.extend_from_slice(&s[hw..2 * hw]);
        z.extend_from_slice(&s[2 * hw..]);
    }
    Ok(Projection {
        u: Array { data: u, shape: shape.clone() },
        v: Array { data: v, shape: shape.clone() },
        z: Array { data: z, shape },
    })
}

/// The kernels' arrangements of the projection against [`reference`], and the vectorisable
/// floor against `f64::floor`.
#[cfg(test)]
mod arrangements_vs_reference {
    use super::*;
    use crate::testing::{k_for, noise, random_pose};

    /// `floor_in_range` is `f64::floor`, bit for bit, on the range the kernels call it with
    /// (`[−1, W)`): integers, half-integers and their neighbouring doubles, random values. The
    /// one exception is `−0.0`, whose floor comes out `+0.0`: equal as a value, and the kernels
    /// only use the floor as an index and in `u − ⌊u⌋` (then `±0`, a zero weight either way).
    #[test]
    fn floor_in_range_is_floor() {
        assert_eq!(floor_in_range(-0.0).to_bits(), 0.0f64.to_bits());
        let mut xs: Vec<f64> = vec![-1.0, 0.0, f64::from_bits(4096.0f64.to_bits() - 1)];
        for k in -1..2000 {
            for base in [k as f64, k as f64 + 0.5] {
                let next = |x: f64, up: bool| {
                    if (x > 0.0) == up {
                        f64::from_bits(x.to_bits() + 1)
                    } else {
                        f64::from_bits(x.to_bits() - 1)
                    }
                };
                if base != 0.0 {
                    xs.extend([base, next(base, false), next(base, true)]);
                }
            }
        }
        xs.extend(noise(100_000, 3, -1.0, 4096.0).iter().map(|&x| x as f64 * 1.000_000_1));
        for x in xs.into_iter().filter(|x| (-1.0..4096.0).contains(x)) {
            assert_eq!(floor_in_range(x).to_bits(), x.floor().to_bits(), "floor({x:e})");
        }
    }

    /// How far `Projector::project` (the displacement form, without tau and with tau in both
    /// forms) and its row form are from the formula as written, over random scenes at the
    /// training size.
    ///
    /// Not bit-exact, by design: the arrangements differ from the formula in the order of
    /// about 30 `f64` roundings (relative 2⁻⁵³ each) and the formula goes through `K⁻¹ · K`,
    /// which multiplies each rounding by up to ‖K‖‖K⁻¹‖ ≈ f ≈ 330 here. So the bound is
    /// `2⁻⁵³ · 30 · 330 · (1 + |u'|) ≈ 1.1e-12 · (1 + |u'|)` px for `u', v'` and the same relative
    /// to `z`; rounding to `f32` (ulp ≥ 6e-8 at 1 px) hides it except where a value sits that
    /// close to an `f32` rounding boundary or to an integer (a floor flip), which is why the
    /// displacement form, exact for the identity motion, is the one the oracle uses.
    #[test]
    fn displacement_and_row_forms_are_the_formula_to_rounding() {
        let (h, w) = (128usize, 416usize);
        let kf = k_for(w, h);
        let k = Matrix3::from_fn(|i, j| kf[3 * i + j] as f64);
        let bound = 30.0 * 330.0 * f64::EPSILON / 2.0;
        let mut worst = 0.0f64;
        for (seed, form) in (0..40u64).flat_map(|s| [(s, TauForm::Multiplicative), (s, TauForm::Additive)]) {
            let t = random_pose(seed, 0.5, 0.1);
            let p = Projector::new(&kf, Some(&t)).unwrap().with_tau_form(form);
            let r = Matrix3::from_fn(|i, j| t[4 * i + j] as f64);
            let tv = Vector3::from_fn(|i, _| t[4 * i + 3] as f64);
            let (us, vs) = (noise(500, seed + 1, 0.0, w as f32), noise(500, seed + 2, 0.0, h as f32));
            let (ds, taus) = (noise(500, seed + 3, 0.5, 80.0), noise(1500, seed + 4, -0.2, 0.2));
            for i in 0..500 {
                let (u, v, d) = (us[i].floor() as f64, vs[i].floor() as f64, ds[i] as f64);
                let tau = [0, 1, 2].map(|c| taus[3 * i + c] as f64);
                for tau in [None, Some(tau), Some([0.0; 3])] {
                    let want = reference::project_pixel(&k, &r, &tv, (u, v, d), tau, form);
                    let got = p.project(u, v, d, tau);
                    for c in 0..3 {
                        let err = (got[c] - want[c]).abs() / (1.0 + want[c].abs());
                        worst = worst.max(err);
                        assert!(err <= bound, "{form:?}, seed {seed}, pixel {i}, coordinate {c}: {got:?} vs {want:?}");
                    }
                }
            }
        }
        assert!(worst > 0.0, "the forms agreed exactly everywhere: the bound is not exercised");
        // The identity motion: the displacement form is exact, the formula is not.
        let p = Projector::new(&kf, None).unwrap();
        for (u, v) in [(0.0, 0.0), (415.0, 127.0), (207.0, 64.0)] {
            assert_eq!(p.project(u, v, 7.3, None), [u, v, 7.3]);
        }
    }

    /// `tau = 0` moves no point in either form: the object motion `m` of the displacement form
    /// is `0 ⊙ X0 = ±0` or `0`, and `t + (±0) = t`, `X0 + (±0) = X0` exactly, so both forms give
    /// the same coordinates (as values: a `−0` may differ in sign only). And an additive tau
    /// that is the same at every pixel is a rigid motion: `R (X + tau) + t = R X + (t + R tau)`,
    /// so it projects like the pose `[R | t + R tau]` without tau, to the rounding of the two
    /// arrangements (the bound of the test above).
    #[test]
    fn tau_zero_is_the_same_in_both_forms_and_constant_additive_tau_is_a_translation() {
        let (h, w) = (128usize, 416usize);
        let kf = k_for(w, h);
        let bound = 30.0 * 330.0 * f64::EPSILON / 2.0;
        for seed in 0..10u64 {
            let t = random_pose(seed, 0.5, 0.1);
            let mult = Projector::new(&kf, Some(&t)).unwrap();
            let add = mult.with_tau_form(TauForm::Additive);
            let tau = [0, 1, 2].map(|c| noise(3, seed + 7, -0.3, 0.3)[c] as f64);
            let r = Matrix3::from_fn(|i, j| t[4 * i + j] as f64);
            let moved_t = Vector3::from_fn(|i, _| t[4 * i + 3] as f64) + r * Vector3::from(tau);
            let mut shifted = t.clone();
            for i in 0..3 {
                shifted[4 * i + 3] = moved_t[i] as f32;
            }
            // `shifted` holds t + R tau rounded to f32: compare against the exact f64 translation.
            let rigid = Projector { t: moved_t, b: mult.k * moved_t, ..Projector::new(&kf, Some(&shifted)).unwrap() };
            let (us, vs, ds) = (
                noise(300, seed + 1, 0.0, w as f32),
                noise(300, seed + 2, 0.0, h as f32),
                noise(300, seed + 3, 0.5, 80.0),
            );
            for i in 0..300 {
                let (u, v, d) = (us[i].floor() as f64, vs[i].floor() as f64, ds[i] as f64);
                assert_eq!(mult.project(u, v, d, Some([0.0; 3])), add.project(u, v, d, Some([0.0; 3])));
                let (got, want) = (add.project(u, v, d, Some(tau)), rigid.project(u, v, d, None));
                for c in 0..3 {
                    assert!((got[c] - want[c]).abs() <= bound * (1.0 + want[c].abs()), "{got:?} vs {want:?}");
                }
            }
        }
    }

    /// The Python names of the forms (torch's `TAU_FORMS`), and the error naming the switch.
    #[test]
    fn tau_forms_parse_from_their_names() {
        assert_eq!("multiplicative".parse::<TauForm>(), Ok(TauForm::Multiplicative));
        assert_eq!("additive".parse::<TauForm>(), Ok(TauForm::Additive));
        assert_eq!(TauForm::default(), TauForm::Multiplicative);
        let err = "Additive".parse::<TauForm>().unwrap_err().to_string();
        assert_eq!(err, r#"tau_form: invalid value "Additive": must be one of "multiplicative", "additive""#);
    }
}
