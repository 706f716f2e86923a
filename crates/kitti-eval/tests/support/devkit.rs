//! The KITTI depth-prediction devkit's metrics (spec §6.4), in f64: a reference the golden tests
//! (`tests/goldens.rs`) check, not part of the library (kitti-eval reports monodepth2's metrics,
//! `src/metrics.rs`).

/// The nine devkit metrics of one image, raw units (metres, 1/m).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DevkitMetrics {
    /// mean |g − p|
    pub mae: f64,
    /// sqrt(mean (g − p)²)
    pub rmse: f64,
    /// mean |1/g − 1/p|
    pub imae: f64,
    /// sqrt(mean (1/g − 1/p)²)
    pub irmse: f64,
    /// mean |ln g − ln p|
    pub log_mae: f64,
    /// sqrt(mean (ln g − ln p)²)
    pub log_rmse: f64,
    /// sqrt(mean(d²) − mean(d)²), d = ln g − ln p
    pub silog: f64,
    /// mean |g − p| / g
    pub abs_rel: f64,
    /// mean (g − p)² / g²
    pub sq_rel: f64,
    /// Number of valid ground-truth pixels.
    pub n_valid: usize,
}

/// The devkit's `interpolateBackground`: fills invalid (< 0) pixels of a row-major `h × w` map.
///
/// Per row, each interior run of invalid pixels with a valid neighbour on both sides (not touching
/// the row ends) takes the smaller neighbour; then extrapolation left of the first and right of the
/// last valid pixel. Then per column, extrapolation above the first and below the last valid pixel.
pub(crate) fn interpolate_background(depth: &mut [f64], w: usize, h: usize) {
    let valid = |d: f64| d >= 0.0;
    for v in 0..h {
        let row = &mut depth[v * w..(v + 1) * w];
        let mut count = 0usize;
        for u in 0..w {
            if valid(row[u]) {
                if count >= 1 {
                    let u1 = u - count;
                    let u2 = u - 1;
                    if u1 > 0 && u2 < w - 1 {
                        let d = row[u1 - 1].min(row[u2 + 1]);
                        row[u1..=u2].fill(d);
                    }
                }
                count = 0;
            } else {
                count += 1;
            }
        }
        if let Some(u) = (0..w).find(|&u| valid(row[u])) {
            let d = row[u];
            row[..u].fill(d);
        }
        if let Some(u) = (0..w).rev().find(|&u| valid(row[u])) {
            let d = row[u];
            row[u + 1..].fill(d);
        }
    }
    for u in 0..w {
        if let Some(v) = (0..h).find(|&v| valid(depth[v * w + u])) {
            let d = depth[v * w + u];
            for v2 in 0..v {
                depth[v2 * w + u] = d;
            }
        }
        if let Some(v) = (0..h).rev().find(|&v| valid(depth[v * w + u])) {
            let d = depth[v * w + u];
            for v2 in v + 1..h {
                depth[v2 * w + u] = d;
            }
        }
    }
}

/// Devkit metrics of a 16-bit prediction against a 16-bit ground truth (both `h × w`, value/256,
/// 0 = invalid). `None` when the ground truth has no valid pixel (the devkit's error case).
pub fn devkit_metrics(gt16: &[u16], pred16: &[u16], w: usize, h: usize) -> Option<DevkitMetrics> {
    let decode = |v: u16| if v == 0 { -1.0 } else { v as f64 / 256.0 };
    let mut pred: Vec<f64> = pred16.iter().map(|&v| decode(v)).collect();
    interpolate_background(&mut pred, w, h);
    let (mut s_ae, mut s_se, mut s_iae, mut s_ise, mut s_lae, mut s_lse, mut s_l, mut s_rel, mut s_sqrel) =
        (0f64, 0f64, 0f64, 0f64, 0f64, 0f64, 0f64, 0f64, 0f64);
    let mut n = 0usize;
    // The devkit visits pixels column by column; only the f32 rounding of its sums depends on it.
    for u in 0..w {
        for v in 0..h {
            let g = decode(gt16[v * w + u]);
            if g < 0.0 {
                continue;
            }
            let p = pred[v * w + u];
            let e = g - p;
            let ie = 1.0 / g - 1.0 / p;
            let le = g.ln() - p.ln();
            s_ae += e.abs();
            s_se += e * e;
            s_iae += ie.abs();
            s_ise += ie * ie;
            s_lae += le.abs();
            s_lse += le * le;
            s_l += le;
            s_rel += e.abs() / g;
            s_sqrel += e * e / (g * g);
            n += 1;
        }
    }
    if n == 0 {
        return None;
    }
    let nf = n as f64;
    Some(DevkitMetrics {
        mae: s_ae / nf,
        rmse: (s_se / nf).sqrt(),
        imae: s_iae / nf,
        irmse: (s_ise / nf).sqrt(),
        log_mae: s_lae / nf,
        log_rmse: (s_lse / nf).sqrt(),
        silog: (s_lse / nf - (s_l / nf) * (s_l / nf)).sqrt(),
        abs_rel: s_rel / nf,
        sq_rel: s_sqrel / nf,
        n_valid: n,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spec_row_example() {
        // Spec §6.4: [-1,5,-1,-1,3,-1,7,-1] → [5,5,3,3,3,3,7,7].
        let mut row = vec![-1.0, 5.0, -1.0, -1.0, 3.0, -1.0, 7.0, -1.0];
        interpolate_background(&mut row, 8, 1);
        assert_eq!(row, vec![5.0, 5.0, 3.0, 3.0, 3.0, 3.0, 7.0, 7.0]);
    }
}
