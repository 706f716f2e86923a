//! Pose vectors, back-projection and projection (DESIGN.md "Conventions", "Image formation").
//!
//! For a target pixel `p = (u, v)` with depth `d` and optional translation `tau`:
//! `X = d · K⁻¹ (u, v, 1)ᵀ`, `X = (1 + tau) ⊙ X`, `X' = R X + t`, `(a, b, z) = K X'`,
//! `u' = a / z`, `v' = b / z`. All of it in `f64`, per pixel.

use crate::batch::{each1, Exec};
use crate::error::{Error, Result};
use crate::expm::ROUND_MAGIC;
use crate::shape::{batch_shape, check_out, check_same, concat, fmt_shape, Arg, Array, View};

/// `R = Rx(rx) · Ry(ry) · Rz(rz)`, angles clamped to `[−π, π]`; the 4×4 `[R | t; 0 0 0 1]`
/// (row-major) of one pose vector `(tx, ty, tz, rx, ry, rz)`.
pub(crate) fn pose_mat_f64(vec: &[f32]) -> [f64; 16] {
    let pi = std::f64::consts::PI;
    let ang = |x: f32| (x as f64).clamp(-pi, pi);
    let (rx, ry, rz) = (ang(vec[3]), ang(vec[4]), ang(vec[5]));
    let (sx, cx) = rx.sin_cos();
    let (sy, cy) = ry.sin_cos();
    let (sz, cz) = rz.sin_cos();
    let m_x = [1.0, 0.0, 0.0, 0.0, cx, -sx, 0.0, sx, cx];
    let m_y = [cy, 0.0, sy, 0.0, 1.0, 0.0, -sy, 0.0, cy];
    let m_z = [cz, -sz, 0.0, sz, cz, 0.0, 0.0, 0.0, 1.0];
    // `Rx · Ry · Rz` applies Rz first.
    let r = mat3_mul(&mat3_mul(&m_x, &m_y), &m_z);
    [
        r[0],
        r[1],
        r[2],
        vec[0] as f64, //
        r[3],
        r[4],
        r[5],
        vec[1] as f64, //
        r[6],
        r[7],
        r[8],
        vec[2] as f64, //
        0.0,
        0.0,
        0.0,
        1.0,
    ]
}

pub(crate) fn mat3_mul(a: &[f64; 9], b: &[f64; 9]) -> [f64; 9] {
    let mut out = [0.0; 9];
    for i in 0..3 {
        for j in 0..3 {
            out[3 * i + j] = (0..3).map(|k| a[3 * i + k] * b[3 * k + j]).sum();
        }
    }
    out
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

/// Intrinsics, their inverse and a rigid motion, in `f64`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Projector {
    k: [f64; 9],
    k_inv: [f64; 9],
    /// `R − I`, exactly 0 for the identity rotation.
    r_minus_i: [f64; 9],
    t: [f64; 3],
    /// `K (R − I) K⁻¹` (exactly 0 for the identity rotation) and `K t`: without `tau`,
    /// `q = K δ = d · A p̃ + b`.
    a: [f64; 9],
    b: [f64; 3],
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
    /// From a row-major 3×3 `K` and a 4×4 `T_src_tgt` (only its top 3×4 rows are used).
    pub fn new(k: &[f32], t_src_tgt: Option<&[f32]>) -> Result<Self> {
        let k: [f64; 9] = std::array::from_fn(|i| k[i] as f64);
        let k_inv = mat3_inverse(&k)?;
        let (r, t) = match t_src_tgt {
            Some(m) => (
                [m[0], m[1], m[2], m[4], m[5], m[6], m[8], m[9], m[10]].map(|x| x as f64),
                [m[3], m[7], m[11]].map(|x| x as f64),
            ),
            None => ([1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0], [0.0; 3]),
        };
        let mut r_minus_i = r;
        for i in 0..3 {
            r_minus_i[4 * i] -= 1.0;
        }
        let a = mat3_mul(&mat3_mul(&k, &r_minus_i), &k_inv);
        let b = [0, 1, 2].map(|i| k[3 * i] * t[0] + k[3 * i + 1] * t[1] + k[3 * i + 2] * t[2]);
        Ok(Projector { k, k_inv, r_minus_i, t, a, b })
    }

    /// The rigid projection of row `v` (see [`RigidRow`]).
    #[inline(always)]
    pub fn rigid_row(&self, v: f64) -> RigidRow {
        let a = &self.a;
        RigidRow { v, col: [a[0], a[3], a[6]], base: [v * a[1] + a[2], v * a[4] + a[5], v * a[7] + a[8]], b: self.b }
    }

    /// `d · K⁻¹ (u, v, 1)ᵀ`.
    #[inline(always)]
    pub fn back_project(&self, u: f64, v: f64, d: f64) -> [f64; 3] {
        let ki = &self.k_inv;
        [d * (ki[0] * u + ki[1] * v + ki[2]), d * (ki[3] * u + ki[4] * v + ki[5]), d * (ki[6] * u + ki[7] * v + ki[8])]
    }

    /// `(u', v', z)` of target pixel `(u, v)` with depth `d` and optional `tau`.
    ///
    /// Computed as a displacement from the pixel, which is mathematically the formula of the
    /// module doc but exact where it should be: with `X0 = d K⁻¹ p̃`, `p̃ = (u, v, 1)`, we have
    /// `K X' = d p̃ + K δ` with `δ = tau ⊙ X0 + (R − I)(X0 + tau ⊙ X0) + t`, so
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
        let mut delta = self.t;
        let mut x = x0;
        for i in 0..3 {
            let e = tau[i] * x0[i];
            delta[i] += e;
            x[i] += e;
        }
        let rm = &self.r_minus_i;
        delta[0] += rm[0] * x[0] + rm[1] * x[1] + rm[2] * x[2];
        delta[1] += rm[3] * x[0] + rm[4] * x[1] + rm[5] * x[2];
        delta[2] += rm[6] * x[0] + rm[7] * x[1] + rm[8] * x[2];
        let k = &self.k;
        let q0 = k[0] * delta[0] + k[1] * delta[1] + k[2] * delta[2];
        let q1 = k[3] * delta[0] + k[4] * delta[1] + k[5] * delta[2];
        let q2 = k[6] * delta[0] + k[7] * delta[1] + k[8] * delta[2];
        let z = d + q2;
        [u + (q0 - u * q2) / z, v + (q1 - v * q2) / z, z]
    }
}

/// Inverse of a 3×3 matrix; fails when it is singular (NaN entries pass through as NaN).
fn mat3_inverse(m: &[f64; 9]) -> Result<[f64; 9]> {
    let c00 = m[4] * m[8] - m[5] * m[7];
    let c01 = m[5] * m[6] - m[3] * m[8];
    let c02 = m[3] * m[7] - m[4] * m[6];
    let det = m[0] * c00 + m[1] * c01 + m[2] * c02;
    if det == 0.0 {
        return Err(Error::InvalidValue {
            what: "K".to_string(),
            value: format!("{:?}", m.map(|x| x as f32)),
            why: "K must be invertible (determinant is 0)".to_string(),
        });
    }
    let inv_det = 1.0 / det;
    Ok([
        c00 * inv_det,
        (m[2] * m[7] - m[1] * m[8]) * inv_det,
        (m[1] * m[5] - m[2] * m[4]) * inv_det,
        c01 * inv_det,
        (m[0] * m[8] - m[2] * m[6]) * inv_det,
        (m[2] * m[3] - m[0] * m[5]) * inv_det,
        c02 * inv_det,
        (m[1] * m[6] - m[0] * m[7]) * inv_det,
        (m[0] * m[4] - m[1] * m[3]) * inv_det,
    ])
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
    let g = GeomArgs::new("depth_tgt", depth_tgt, Some(t_src_tgt), k, tau);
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
/// `tau (…, 3, H, W)`. Returns (batch, H, W) after checking every shape.
pub(crate) struct GeomArgs<'a> {
    pub depth: Arg<'a>,
    pub t: Option<Arg<'a>>,
    pub k: Arg<'a>,
    pub tau: Option<Arg<'a>>,
}

impl<'a> GeomArgs<'a> {
    pub fn new(
        depth_name: &'static str,
        depth: View<'a>,
        t: Option<View<'a>>,
        k: View<'a>,
        tau: Option<View<'a>>,
    ) -> Self {
        GeomArgs {
            depth: Arg::new(depth_name, depth, vec![None, None], "H, W"),
            t: t.map(|t| Arg::new("T_src_tgt", t, vec![Some(4), Some(4)], "4, 4")),
            k: Arg::new("K", k, vec![Some(3), Some(3)], "3, 3"),
            tau: tau.map(|t| Arg::new("tau", t, vec![Some(3), None, None], "3, H, W")),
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

    /// The projector of sample `b`.
    pub fn projector(&self, b: usize) -> Result<Projector> {
        Projector::new(self.k.sample(b), self.t.as_ref().map(|t| t.sample(b)))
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
    let g = GeomArgs::new("depth", depth, None, k, None);
    let (batch, h, w) = g.check(&[])?;
    let mut out = Array::filled(concat(&batch, &[3, h, w]), 0.0f32);
    points_from_depth_into(depth, k, &mut out.data, exec)?;
    Ok(out)
}

/// [`points_from_depth`] into a caller buffer of `(…, 3, H, W)` elements.
pub fn points_from_depth_into(depth: View<'_>, k: View<'_>, out: &mut [f32], exec: Exec) -> Result<()> {
    let g = GeomArgs::new("depth", depth, None, k, None);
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
/// `K (…, 3, 3)`, optional `tau (…, 3, H, W)`.
pub fn project(
    depth: View<'_>,
    t_src_tgt: View<'_>,
    k: View<'_>,
    tau: Option<View<'_>>,
    exec: Exec,
) -> Result<Projection> {
    let g = GeomArgs::new("depth", depth, Some(t_src_tgt), k, tau);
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
