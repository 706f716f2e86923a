//! Eigen et al. depth metrics (spec §8), NumPy's median, and the mean over images.

/// The seven Eigen metrics of one image (or their mean over images). Serialized as its fields, in
/// [`METRIC_NAMES`] order (the reports' JSON).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct Metrics {
    /// mean(|g − p| / g)
    pub abs_rel: f64,
    /// mean((g − p)² / g) (Eigen's definition: divided by g, not g²)
    pub sq_rel: f64,
    /// sqrt(mean((g − p)²)), metres
    pub rmse: f64,
    /// sqrt(mean((ln g − ln p)²))
    pub rmse_log: f64,
    /// fraction with max(g/p, p/g) < 1.25
    pub a1: f64,
    /// fraction with max(g/p, p/g) < 1.25²
    pub a2: f64,
    /// fraction with max(g/p, p/g) < 1.25³
    pub a3: f64,
}

/// Names in output order (monodepth2's table).
pub const METRIC_NAMES: [&str; 7] = ["abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3"];

impl Metrics {
    /// The values in [`METRIC_NAMES`] order.
    pub fn to_array(&self) -> [f64; 7] {
        [self.abs_rel, self.sq_rel, self.rmse, self.rmse_log, self.a1, self.a2, self.a3]
    }

    /// Builds from values in [`METRIC_NAMES`] order.
    pub(crate) fn from_array(v: [f64; 7]) -> Metrics {
        Metrics { abs_rel: v[0], sq_rel: v[1], rmse: v[2], rmse_log: v[3], a1: v[4], a2: v[5], a3: v[6] }
    }
}

/// The metrics over paired ground truth `gt` and prediction `pred` (metres, both > 0, same length ≥ 1).
pub(crate) fn compute_errors(gt: &[f64], pred: &[f64]) -> Metrics {
    assert_eq!(gt.len(), pred.len(), "compute_errors: paired slices");
    let n = gt.len() as f64;
    let (mut abs_rel, mut sq_rel, mut sq, mut sq_log) = (0f64, 0f64, 0f64, 0f64);
    let (mut a1, mut a2, mut a3) = (0usize, 0usize, 0usize);
    // 1.25, 1.25² and 1.25³ are exact in binary.
    const T1: f64 = 1.25;
    const T2: f64 = 1.25 * 1.25;
    const T3: f64 = 1.25 * 1.25 * 1.25;
    for (&g, &p) in gt.iter().zip(pred) {
        let q = g / p;
        let thresh = q.max(p / g);
        a1 += (thresh < T1) as usize;
        a2 += (thresh < T2) as usize;
        a3 += (thresh < T3) as usize;
        let e = g - p;
        abs_rel += e.abs() / g;
        sq_rel += e * e / g;
        sq += e * e;
        // ln g − ln p as one logarithm (equal to within an ulp or two of the difference).
        let el = q.ln();
        sq_log += el * el;
    }
    Metrics {
        abs_rel: abs_rel / n,
        sq_rel: sq_rel / n,
        rmse: (sq / n).sqrt(),
        rmse_log: (sq_log / n).sqrt(),
        a1: a1 as f64 / n,
        a2: a2 as f64 / n,
        a3: a3 as f64 / n,
    }
}

/// NumPy's median: the middle element for odd counts, the mean of the two middle elements for
/// even counts. Reorders `values`. NaN for an empty slice or any NaN input.
pub fn median(values: &mut [f64]) -> f64 {
    let n = values.len();
    if n == 0 || values.iter().any(|v| v.is_nan()) {
        return f64::NAN;
    }
    let cmp = |a: &f64, b: &f64| a.partial_cmp(b).expect("no NaN");
    let mid = n / 2;
    let (lower, upper, _) = values.select_nth_unstable_by(mid, cmp);
    let upper = *upper;
    if n % 2 == 1 {
        upper
    } else {
        let lower_max = lower.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        (lower_max + upper) / 2.0
    }
}

/// Population standard deviation (NumPy `std`, ddof = 0).
pub(crate) fn std_population(values: &[f64]) -> f64 {
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    (values.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / n).sqrt()
}

/// Mean over images of per-image metrics, summed in the given (split) order.
pub(crate) fn mean_metrics(per_image: &[Metrics]) -> Metrics {
    let mut acc = [0f64; 7];
    for m in per_image {
        for (a, v) in acc.iter_mut().zip(m.to_array()) {
            *a += v;
        }
    }
    let n = per_image.len() as f64;
    Metrics::from_array(acc.map(|a| a / n))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_follows_numpy() {
        // np.median([3, 1, 2]) = 2; np.median([4, 1, 3, 2]) = (2 + 3) / 2 = 2.5 (torch would give 2).
        assert_eq!(median(&mut [3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&mut [4.0, 1.0, 3.0, 2.0]), 2.5);
        assert_eq!(median(&mut [7.0]), 7.0);
        assert!(median(&mut []).is_nan());
        assert!(median(&mut [1.0, f64::NAN]).is_nan());
    }

    #[test]
    fn hand_computed_metrics() {
        // g = (2, 4), p = (1, 4): |e|/g = (0.5, 0) → abs_rel 0.25; e²/g = (0.5, 0) → sq_rel 0.25;
        // rmse = sqrt(1/2); rmse_log = sqrt(ln(2)²/2) = ln 2/√2; ratios max(g/p,p/g) = (2, 1), and
        // 2 is above every threshold (1.25, 1.5625, 1.953125) while 1 is below all: a1 = a2 = a3 = 1/2.
        let m = compute_errors(&[2.0, 4.0], &[1.0, 4.0]);
        assert!((m.abs_rel - 0.25).abs() < 1e-15);
        assert!((m.sq_rel - 0.25).abs() < 1e-15);
        assert!((m.rmse - 0.5f64.sqrt()).abs() < 1e-15);
        assert!((m.rmse_log - std::f64::consts::LN_2 / 2f64.sqrt()).abs() < 1e-15);
        assert_eq!((m.a1, m.a2, m.a3), (0.5, 0.5, 0.5));
    }

    #[test]
    fn thresholds_are_strict() {
        // A ratio of exactly 1.25 is not "< 1.25" (spec §8), but it is < 1.5625.
        let m = compute_errors(&[1.25], &[1.0]);
        assert_eq!((m.a1, m.a2, m.a3), (0.0, 1.0, 1.0));
    }
}
