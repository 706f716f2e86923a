//! Library-level checks of the protocol: resize against an independent two-pass implementation,
//! median semantics inside a frame, the eigen → eigen_benchmark map.

use kitti_eval::evaluate::{evaluate, EvalOptions};
use kitti_eval::gt::{GtFrame, GtSource};
use kitti_eval::opencv_resize::{Coords, Resizer};
use kitti_eval::predictions::{PredFrame, Predictions};
use kitti_eval::protocol::{evaluate_frame, Crop, FrameProtocol, GtMask, PredKind};
use kitti_eval::split::EvalSplit;
use kitti_eval::split::{eigen_to_benchmark_ids, EIGEN_DROPPED_FOR_BENCHMARK};

/// Spec §9's pseudo-code, written out as a whole-image two-pass resize (horizontal then vertical).
fn opencv_generic(src: &[f32], sh: usize, sw: usize, dh: usize, dw: usize) -> Vec<f32> {
    let sx_scale = sw as f64 / dw as f64;
    let sy_scale = sh as f64 / dh as f64;
    let mut tmp = vec![0f32; sh * dw];
    for dx in 0..dw {
        let mut fx = ((dx as f64 + 0.5) * sx_scale - 0.5) as f32;
        let mut sx = fx.floor() as i64;
        fx -= sx as f32;
        if sx < 0 {
            sx = 0;
            fx = 0.0;
        }
        if sx >= sw as i64 - 1 {
            sx = sw as i64 - 1;
            fx = 0.0;
        }
        let sx = sx as usize;
        let sx1 = (sx + 1).min(sw - 1);
        for y in 0..sh {
            tmp[y * dw + dx] = src[y * sw + sx] * (1.0 - fx) + src[y * sw + sx1] * fx;
        }
    }
    let mut out = vec![0f32; dh * dw];
    for dy in 0..dh {
        let mut fy = ((dy as f64 + 0.5) * sy_scale - 0.5) as f32;
        let sy = fy.floor() as i64;
        fy -= sy as f32;
        let r0 = sy.clamp(0, sh as i64 - 1) as usize;
        let r1 = (sy + 1).clamp(0, sh as i64 - 1) as usize;
        for x in 0..dw {
            out[dy * dw + x] = tmp[r0 * dw + x] * (1.0 - fy) + tmp[r1 * dw + x] * fy;
        }
    }
    out
}

#[test]
fn resize_matches_two_pass_reference_at_kitti_sizes() {
    // 192×640 → 375×1242 (monodepth2) and 128×416 → 370×1226 (SfMLearner), plus a downscale.
    for (sh, sw, dh, dw) in [(192, 640, 375, 1242), (128, 416, 370, 1226), (50, 70, 23, 31)] {
        let src: Vec<f32> = (0..sh * sw).map(|i| ((i * 7919) % 1000) as f32 / 100.0 + 0.01).collect();
        let fast = Resizer::new(sh, sw, dh, dw, Coords::F32).resize(&src);
        assert_eq!(fast, opencv_generic(&src, sh, sw, dh, dw), "{sh}x{sw} -> {dh}x{dw}");
    }
}

fn proto(median: bool) -> FrameProtocol {
    FrameProtocol {
        pred_kind: PredKind::Depth,
        crop: Crop::None,
        gt_mask: GtMask::Range { min: 1e-3, max: 80.0 },
        scale: 1.0,
        median_scaling: median,
        clamp_min: 1e-3,
        clamp_max: 80.0,
        coords: Coords::F32,
    }
}

#[test]
fn median_ratio_uses_numpy_even_count_semantics() {
    // Four GT pixels 1, 2, 3, 10 and a constant prediction 1: NumPy's median(g) = (2 + 3)/2 = 2.5
    // (torch's lower median would give 2), median(p) = 1, so the ratio is 2.5.
    let gt = GtFrame { height: 2, width: 2, pixels: vec![0, 1, 2, 3], depth: vec![1.0, 2.0, 3.0, 10.0] };
    let r = evaluate_frame(gt.view(), &[1.0; 4], 2, 2, &proto(true)).unwrap();
    assert_eq!(r.ratio, Some(2.5));
    assert_eq!(r.n_valid, 4);
    // p = 2.5 everywhere: abs_rel = mean(1.5/1, 0.5/2, 0.5/3, 7.5/10).
    let expected = (1.5 + 0.25 + 0.5 / 3.0 + 0.75) / 4.0;
    assert!((r.metrics.abs_rel - expected).abs() < 1e-15);
}

#[test]
fn clamp_after_scaling() {
    // p = 200 m scaled by 1 (no median) is clamped to 80 before the metrics: abs_rel = |40 − 80|/40 = 1.
    let gt = GtFrame { height: 1, width: 2, pixels: vec![0, 1], depth: vec![40.0, 40.0] };
    let r = evaluate_frame(gt.view(), &[200.0, 200.0], 1, 2, &proto(false)).unwrap();
    assert_eq!(r.metrics.abs_rel, 1.0);
    assert_eq!(r.ratio, None);
}

#[test]
fn eigen_predictions_select_the_benchmark_frames() {
    // 697 predictions, 652 ground-truth frames. Prediction i holds depth 1 + i/20 (constant map,
    // below the 80 m clamp) and GT frame j holds 1 + ids[j]/20, so only the eigen → benchmark map pairs them exactly (abs_rel 0
    // without median scaling); without the flag the count mismatch names the remedy.
    let ids = eigen_to_benchmark_ids();
    let preds = Predictions::Frames(
        (0..697).map(|i| PredFrame { height: 2, width: 2, data: vec![1.0 + i as f32 / 20.0; 4] }).collect(),
    );
    let gt = GtSource::InMemory(
        ids.iter()
            .map(|&i| GtFrame { height: 2, width: 2, pixels: vec![0, 1, 2, 3], depth: vec![1.0 + i as f32 / 20.0; 4] })
            .collect(),
    );
    let mut opts = EvalOptions {
        eval_split: EvalSplit::EigenBenchmark,
        pred_kind: Some(PredKind::Depth),
        no_median: true,
        threads: 2,
        ..Default::default()
    };
    let err = evaluate(&preds, &gt, None, &opts).unwrap_err().to_string();
    assert!(err.contains("697 predictions vs 652") && err.contains("--eigen-to-benchmark"), "{err}");
    opts.eigen_to_benchmark = true;
    let report = evaluate(&preds, &gt, None, &opts).unwrap();
    assert_eq!(report.frames.len(), 652);
    assert_eq!(report.mean.abs_rel, 0.0);
    assert_eq!(EIGEN_DROPPED_FOR_BENCHMARK.len(), 45);
}
