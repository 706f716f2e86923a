//! The crate's one 4×4 matrix type ([`Mat4`], row-major `[[f64; 4]; 4]`) and its few operations:
//! the calibration chain of ground-truth projection (`calib::camera_calib`) and the camera
//! trajectories of [`crate::pose`]. Plain arrays, no linear-algebra dependency: the matrices are
//! few and fixed-size, and each product keeps the reference code's order of operations.

// Small fixed-size matrix code reads as the formulas with explicit row/column indices.
#![allow(clippy::needless_range_loop)]

/// A 4×4 transform, row-major (`m[row][col]`): rigid or affine, or a 3×4 projection padded
/// with the row `0 0 0 1`.
pub type Mat4 = [[f64; 4]; 4];

/// The identity transform.
pub fn identity() -> Mat4 {
    let mut m = [[0.0; 4]; 4];
    for (i, row) in m.iter_mut().enumerate() {
        row[i] = 1.0;
    }
    m
}

/// `a · b` (applies `b` first).
pub fn mul(a: &Mat4, b: &Mat4) -> Mat4 {
    let mut m = [[0.0; 4]; 4];
    for (i, row) in m.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = (0..4).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    m
}

/// Inverse of a rigid transform `[R | t]`: `[Rᵀ | −Rᵀ t]`.
pub fn rigid_inverse(m: &Mat4) -> Mat4 {
    let mut inv = identity();
    for i in 0..3 {
        for j in 0..3 {
            inv[i][j] = m[j][i];
        }
        inv[i][3] = -(0..3).map(|k| m[k][i] * m[k][3]).sum::<f64>();
    }
    inv
}

/// Inverse of an affine transform `[M | t]` (`M` invertible): `[M⁻¹ | −M⁻¹ t]`. The calibration
/// rotations are orthonormal only to ~1e-7 (7 printed digits); inverting them exactly keeps the
/// first OXTS pose the identity to rounding instead of to 1e-7.
pub(crate) fn affine_inverse(m: &Mat4) -> Mat4 {
    let a = |i: usize, j: usize| m[i][j];
    let det = a(0, 0) * (a(1, 1) * a(2, 2) - a(1, 2) * a(2, 1)) - a(0, 1) * (a(1, 0) * a(2, 2) - a(1, 2) * a(2, 0))
        + a(0, 2) * (a(1, 0) * a(2, 1) - a(1, 1) * a(2, 0));
    let mut inv = identity();
    for i in 0..3 {
        for j in 0..3 {
            // Cofactor of (j, i) over det: the adjugate's (i, j) entry.
            let (r0, r1) = ((j + 1) % 3, (j + 2) % 3);
            let (c0, c1) = ((i + 1) % 3, (i + 2) % 3);
            inv[i][j] = (a(r0, c0) * a(r1, c1) - a(r0, c1) * a(r1, c0)) / det;
        }
    }
    for i in 0..3 {
        inv[i][3] = -(0..3).map(|k| inv[i][k] * m[k][3]).sum::<f64>();
    }
    inv
}

/// The 4×4 matrix `[R | t; 0 0 0 1]` of a row-major 3×3 `r` and a 3-vector `t`.
pub(crate) fn rigid(r: &[f64], t: &[f64]) -> Mat4 {
    let mut m = identity();
    for i in 0..3 {
        for j in 0..3 {
            m[i][j] = r[i * 3 + j];
        }
        m[i][3] = t[i];
    }
    m
}

/// `m` with its translation replaced by `t`.
pub(crate) fn with_translation(m: &Mat4, t: [f64; 3]) -> Mat4 {
    let mut out = *m;
    for (row, v) in out.iter_mut().zip(t) {
        row[3] = v;
    }
    out
}

/// The translation column of `m`.
pub(crate) fn translation(m: &Mat4) -> [f64; 3] {
    [m[0][3], m[1][3], m[2][3]]
}

/// Largest entry of `|RᵀR − I|` of the rotation block.
pub(crate) fn orthonormality_error(m: &Mat4) -> f64 {
    let mut worst = 0.0f64;
    for i in 0..3 {
        for j in 0..3 {
            let dot: f64 = (0..3).map(|k| m[k][i] * m[k][j]).sum();
            let want = if i == j { 1.0 } else { 0.0 };
            worst = worst.max((dot - want).abs());
        }
    }
    worst
}

/// A row-major 3×4 matrix `p` (a camera projection `P_rect`) padded with the row `0 0 0 1`, so
/// that the first three rows of its products are the 3×4 products.
pub(crate) fn from_3x4(p: &[f64]) -> Mat4 {
    let mut m = identity();
    for i in 0..3 {
        for j in 0..4 {
            m[i][j] = p[i * 4 + j];
        }
    }
    m
}
