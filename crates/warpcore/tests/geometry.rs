//! Pose, back-projection, projection and the two warps on inputs whose answer is known exactly.

mod common;
use common::{k_for, noise, view, EYE4};
use warpcore::{forward_warp, inverse_warp, points_from_depth, pose_vec_to_mat, project, Error, Exec, TauForm};

fn pose(v: [f32; 6]) -> Vec<f32> {
    pose_vec_to_mat(view(&v, &[6])).unwrap().data
}

fn apply(m: &[f32], x: [f32; 3]) -> [f32; 3] {
    std::array::from_fn(|i| m[4 * i] * x[0] + m[4 * i + 1] * x[1] + m[4 * i + 2] * x[2] + m[4 * i + 3])
}

#[test]
fn zero_pose_vector_is_the_identity_matrix() {
    // cos 0 = 1, sin 0 = 0 exactly, and t = 0: every entry is exact.
    assert_eq!(pose([0.0; 6]), EYE4.to_vec());
}

#[test]
fn rotation_order_is_rx_ry_rz() {
    // With all three angles π/2: Rz e_x = e_y, Ry e_y = e_y, Rx e_y = e_z, so Rx·Ry·Rz e_x = e_z.
    // The opposite order Rz·Ry·Rx would give −e_z, so this pins the composition order.
    let h = std::f32::consts::FRAC_PI_2;
    let m = pose([0.0, 0.0, 0.0, h, h, h]);
    let e = apply(&m, [1.0, 0.0, 0.0]);
    for (got, want) in e.iter().zip([0.0, 0.0, 1.0]) {
        assert!((got - want).abs() < 1e-6, "{e:?}");
    }
    // Translation goes to the last column, rows 0..3; the last row is (0, 0, 0, 1).
    let m = pose([1.0, -2.0, 3.0, 0.0, 0.0, 0.0]);
    assert_eq!([m[3], m[7], m[11]], [1.0, -2.0, 3.0]);
    assert_eq!(&m[12..], &[0.0, 0.0, 0.0, 1.0]);
}

#[test]
fn angles_are_clamped_to_pi() {
    // docs/design.md: angles clamped to [−π, π], so 4 rad and 100 rad both act as π.
    assert_eq!(pose([0.0, 0.0, 0.0, 4.0, 0.0, 0.0]), pose([0.0, 0.0, 0.0, 100.0, 0.0, 0.0]));
    assert_eq!(pose([0.0, 0.0, 0.0, 0.0, -5.0, 0.0]), pose([0.0, 0.0, 0.0, 0.0, -std::f32::consts::PI, 0.0]));
}

#[test]
fn batched_pose_vectors_keep_their_batch_shape() {
    let v = noise(2 * 3 * 6, 1, -0.5, 0.5);
    let m = pose_vec_to_mat(view(&v, &[2, 3, 6])).unwrap();
    assert_eq!(m.shape, vec![2, 3, 4, 4]);
    for b in 0..6 {
        // Each sample equals the unbatched call on its own vector.
        assert_eq!(&m.data[16 * b..16 * (b + 1)], pose(v[6 * b..6 * b + 6].try_into().unwrap()).as_slice());
    }
}

#[test]
fn back_projection_of_the_principal_point_and_one_focal_length_off() {
    // K⁻¹ (cx, cy, 1) = (0, 0, 1), K⁻¹ (cx + fx, cy, 1) = (1, 0, 1): scaled by depth d.
    let k = [10.0f32, 0.0, 2.0, 0.0, 10.0, 1.0, 0.0, 0.0, 1.0];
    let (h, w) = (3usize, 13usize);
    let depth = vec![4.0f32; h * w];
    let pts = points_from_depth(view(&depth, &[h, w]), view(&k, &[3, 3]), Exec::Serial).unwrap();
    assert_eq!(pts.shape, vec![3, h, w]);
    let at = |c: usize, y: usize, x: usize| pts.data[(c * h + y) * w + x];
    assert_eq!([at(0, 1, 2), at(1, 1, 2), at(2, 1, 2)], [0.0, 0.0, 4.0]);
    assert_eq!([at(0, 1, 12), at(1, 1, 12), at(2, 1, 12)], [4.0, 0.0, 4.0]);
}

#[test]
fn identity_projection_returns_the_pixel_grid_and_depth() {
    let (h, w) = (7usize, 9usize);
    let k = k_for(w, h);
    let depth = noise(h * w, 2, 0.5, 20.0);
    let p = project(
        view(&depth, &[h, w]),
        view(&EYE4, &[4, 4]),
        view(&k, &[3, 3]),
        None,
        TauForm::Multiplicative,
        Exec::Serial,
    )
    .unwrap();
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            // The identity motion has zero displacement, and warpcore projects as "pixel plus
            // displacement", so the grid and the depth come back bit for bit.
            assert_eq!((p.u.data[i], p.v.data[i], p.z.data[i]), (x as f32, y as f32, depth[i]));
        }
    }
}

#[test]
fn tau_scales_the_point_before_the_motion() {
    // tau = (0, 0, 1) doubles Z only: X = (0, 0, 2d) at the principal point, so with
    // t = (1, 0, 0) the point lands at u' = cx + fx · 1 / (2d).
    let (h, w) = (5usize, 5usize);
    let k = [10.0f32, 0.0, 2.0, 0.0, 10.0, 2.0, 0.0, 0.0, 1.0];
    let depth = vec![5.0f32; h * w];
    let mut tau = vec![0.0f32; 3 * h * w];
    tau[2 * h * w..].iter_mut().for_each(|t| *t = 1.0);
    let mut t = EYE4;
    t[3] = 1.0;
    let p = project(
        view(&depth, &[h, w]),
        view(&t, &[4, 4]),
        view(&k, &[3, 3]),
        Some(view(&tau, &[3, h, w])),
        TauForm::Multiplicative,
        Exec::Serial,
    )
    .unwrap();
    let centre = 2 * w + 2;
    assert!((p.u.data[centre] - (2.0 + 10.0 / 10.0)).abs() < 1e-6);
    assert!((p.z.data[centre] - 10.0).abs() < 1e-6);
}

#[test]
fn additive_tau_adds_to_the_point_before_the_motion() {
    // The scene of the test above: at the principal point X = (0, 0, 5). Additive tau = (0, 0, 5)
    // gives X + tau = (0, 0, 10), the same point as multiplicative tau = (0, 0, 1) (2 · X), so with
    // t = (1, 0, 0) it lands at u' = cx + fx · 1 / 10 = 3, z = 10. Off the principal point the
    // forms differ: at pixel (0, 2), X = (−1, 0, 5); additive tau = (0.5, 0, 0) gives
    // (−0.5, 0, 5) + t = (0.5, 0, 5) → u' = 2 + 10 · 0.5 / 5 = 3, while multiplicative 0.5 would
    // give (−1.5, 0, 5) + t = (−0.5, 0, 5) → u' = 1.
    let (h, w) = (5usize, 5usize);
    let k = [10.0f32, 0.0, 2.0, 0.0, 10.0, 2.0, 0.0, 0.0, 1.0];
    let depth = vec![5.0f32; h * w];
    let centre = 2 * w + 2;
    let left = 2 * w;
    let mut tau = vec![0.0f32; 3 * h * w];
    tau[2 * h * w + centre] = 5.0;
    tau[left] = 0.5;
    let mut t = EYE4;
    t[3] = 1.0;
    let run = |form| {
        project(
            view(&depth, &[h, w]),
            view(&t, &[4, 4]),
            view(&k, &[3, 3]),
            Some(view(&tau, &[3, h, w])),
            form,
            Exec::Serial,
        )
        .unwrap()
    };
    let (add, mul) = (run(TauForm::Additive), run(TauForm::Multiplicative));
    assert!((add.u.data[centre] - 3.0).abs() < 1e-6 && (add.z.data[centre] - 10.0).abs() < 1e-6);
    assert!((add.u.data[left] - 3.0).abs() < 1e-6 && (mul.u.data[left] - 1.0).abs() < 1e-6);
    // Where tau = 0 both forms are the rigid motion: X + t = (x + 1, y, 5) → u' = u + 2.
    for i in [0, 7, 24] {
        assert!((add.u.data[i] - ((i % w) as f32 + 2.0)).abs() < 1e-5 && add.u.data[i] == mul.u.data[i]);
    }
}

#[test]
fn identity_inverse_warp_returns_the_image_and_is_valid_everywhere() {
    let (c, h, w) = (3usize, 6usize, 8usize);
    let img = noise(c * h * w, 3, 0.0, 1.0);
    let depth = noise(h * w, 4, 1.0, 10.0);
    let k = k_for(w, h);
    let (warped, valid) = inverse_warp(
        view(&img, &[c, h, w]),
        view(&depth, &[h, w]),
        view(&EYE4, &[4, 4]),
        view(&k, &[3, 3]),
        None,
        TauForm::Multiplicative,
        Exec::Serial,
    )
    .unwrap();
    // Each pixel samples itself at u' = u exactly: weight 1 on it, 0 on the other taps.
    assert_eq!(warped.data, img);
    // Including the last column and row (u' = W−1, v' = H−1): the paper's sampler gets those wrong.
    assert!(valid.data.iter().all(|&v| v));
}

#[test]
fn whole_pixel_translation_shifts_the_image() {
    // Constant depth d and t = (k·d/fx, 0, 0): u' = u + k exactly, v' = v (fronto-parallel plane).
    let (c, h, w, shift) = (2usize, 5usize, 10usize, 3usize);
    let k = k_for(w, h);
    let d = 4.0f32;
    let img = noise(c * h * w, 5, 0.0, 1.0);
    let depth = vec![d; h * w];
    let mut t = EYE4;
    t[3] = shift as f32 * d / k[0];
    let (warped, valid) = inverse_warp(
        view(&img, &[c, h, w]),
        view(&depth, &[h, w]),
        view(&t, &[4, 4]),
        view(&k, &[3, 3]),
        None,
        TauForm::Multiplicative,
        Exec::Serial,
    )
    .unwrap();
    for ch in 0..c {
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                if x + shift < w {
                    assert!(valid.data[i]);
                    let want = img[(ch * h + y) * w + x + shift];
                    assert!((warped.data[ch * h * w + i] - want).abs() < 1e-5, "({ch},{y},{x})");
                } else {
                    // Beyond the right border: invalid.
                    assert!(!valid.data[i], "({y},{x}) should be invalid");
                }
            }
        }
    }
}

#[test]
fn points_behind_the_camera_are_invalid() {
    // t_z = −10 moves every point of depth 5 behind the source camera (z = −5 < Z_MIN).
    let (h, w) = (4usize, 4usize);
    let k = k_for(w, h);
    let img = vec![0.5f32; h * w];
    let depth = vec![5.0f32; h * w];
    let mut t = EYE4;
    t[11] = -10.0;
    let (_, valid) = inverse_warp(
        view(&img, &[1, h, w]),
        view(&depth, &[h, w]),
        view(&t, &[4, 4]),
        view(&k, &[3, 3]),
        None,
        TauForm::Multiplicative,
        Exec::Serial,
    )
    .unwrap();
    assert!(valid.data.iter().all(|&v| !v));
    let (_, weight) = forward_warp(
        view(&img, &[1, h, w]),
        view(&depth, &[h, w]),
        view(&t, &[4, 4]),
        view(&k, &[3, 3]),
        None,
        TauForm::Multiplicative,
        None,
        Exec::Serial,
    )
    .unwrap();
    assert!(weight.data.iter().all(|&v| v == 0.0), "nothing behind the camera may be splatted");
}

/// Splat of a single valid pixel at `(px, py)` under the identity pose (depth 0 elsewhere:
/// z = 0 ≤ Z_MIN, so those pixels scatter nothing).
fn single_pixel_splat(px: usize, py: usize, depth_value: f32, z_temperature: Option<f32>) -> (Vec<f32>, Vec<f32>) {
    let (h, w) = (5usize, 6usize);
    let k = k_for(w, h);
    let mut depth = vec![0.0f32; h * w];
    depth[py * w + px] = depth_value;
    let img: Vec<f32> = (0..h * w).map(|i| i as f32 / 100.0).collect();
    let (splat, weight) = forward_warp(
        view(&img, &[1, h, w]),
        view(&depth, &[h, w]),
        view(&EYE4, &[4, 4]),
        view(&k, &[3, 3]),
        None,
        TauForm::Multiplicative,
        z_temperature,
        Exec::Serial,
    )
    .unwrap();
    (splat.data, weight.data)
}

#[test]
fn identity_splat_taps_have_weights_one_e_half_and_e_minus_one() {
    // The pixel lands on itself (u' = u): taps (x, y), (x+1, y), (x, y+1), (x+1, y+1) at squared
    // distances 0, 1, 1, 2 → weights exp(0) = 1, exp(−0.5), exp(−0.5), exp(−1). Nothing else.
    let (px, py, w) = (2usize, 1usize, 6usize);
    let (splat, weight) = single_pixel_splat(px, py, 3.0, None);
    let mut want = vec![0.0f32; weight.len()];
    want[py * w + px] = 1.0;
    want[py * w + px + 1] = (-0.5f64).exp() as f32;
    want[(py + 1) * w + px] = (-0.5f64).exp() as f32;
    want[(py + 1) * w + px + 1] = (-1.0f64).exp() as f32;
    for (i, (g, e)) in weight.iter().zip(&want).enumerate() {
        assert!((g - e).abs() < 1e-6, "weight[{i}] = {g}, want {e}");
    }
    // Each reached pixel gets the one colour (w·c / w); the others stay 0.
    let colour = (py * w + px) as f32 / 100.0;
    for (s, e) in splat.iter().zip(&want) {
        assert!(if *e > 0.0 { (s - colour).abs() < 1e-6 } else { *s == 0.0 });
    }
}

#[test]
fn splat_taps_outside_the_image_are_dropped() {
    // The bottom-right pixel keeps only its own tap (the other three fall outside).
    let (splat, weight) = single_pixel_splat(5, 4, 3.0, None);
    let nonzero: Vec<usize> = (0..weight.len()).filter(|&i| weight[i] > 0.0).collect();
    assert_eq!(nonzero, vec![4 * 6 + 5]);
    assert!((weight[29] - 1.0).abs() < 1e-6 && (splat[29] - 0.29).abs() < 1e-6);
}

#[test]
fn soft_z_buffer_scales_weights_by_exp_of_minus_clamped_z_over_temperature() {
    // g(z) = exp(−clamp(z/T, 0, 10)): z = 2, T = 4 → e^−0.5; z = 100, T = 4 → clamp → e^−10.
    let (_, w1) = single_pixel_splat(2, 1, 2.0, None);
    let (_, w2) = single_pixel_splat(2, 1, 2.0, Some(4.0));
    let (_, w3) = single_pixel_splat(2, 1, 100.0, Some(4.0));
    for i in 0..w1.len() {
        assert!((w2[i] as f64 - w1[i] as f64 * (-0.5f64).exp()).abs() < 1e-6);
        assert!((w3[i] as f64 - w1[i] as f64 * (-10.0f64).exp()).abs() < 1e-9);
    }
}

#[test]
fn nearer_points_win_with_the_soft_z_buffer() {
    // Two pixels landing on the same destination: with g = 1 their colours mix 50/50 at the
    // shared tap; with T small the nearer one (z = 1) dominates: weight ratio e^(−1/T)/e^(−4/T).
    let (h, w) = (1usize, 4usize);
    let k = [1.0f32, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
    // Column 1 (depth 1) and column 2 (depth 4) shifted by half a pixel towards each other by
    // tau is awkward; instead: translate so both land at u' = 1.5 is impossible with one T, so
    // check the blend at destination 2 from source pixels 1 (tap x0+1) and 2 (tap x0).
    let depth = vec![0.0, 1.0, 4.0, 0.0];
    let img = vec![0.0, 1.0, 0.0, 0.0];
    let run = |zt| {
        forward_warp(
            view(&img, &[1, h, w]),
            view(&depth, &[h, w]),
            view(&EYE4, &[4, 4]),
            view(&k, &[3, 3]),
            None,
            TauForm::Multiplicative,
            zt,
            Exec::Serial,
        )
        .unwrap()
        .0
        .data
    };
    // g = 1: destination 2 = (e^−0.5 · 1 + 1 · 0) / (e^−0.5 + 1).
    let e = (-0.5f64).exp();
    assert!((run(None)[2] as f64 - e / (e + 1.0)).abs() < 1e-6);
    // T = 0.5: weights e^−0.5·e^−2 (near, colour 1) and 1·e^−8 (far, colour 0).
    let (a, b) = (e * (-2.0f64).exp(), (-8.0f64).exp());
    assert!((run(Some(0.5))[2] as f64 - a / (a + b)).abs() < 1e-6);
}

#[test]
fn bad_input_is_an_error_naming_the_shapes() {
    let k = k_for(4, 4);
    let img = vec![0.0f32; 3 * 4 * 4];
    let depth = vec![1.0f32; 4 * 5];
    let err = inverse_warp(
        view(&img, &[3, 4, 4]),
        view(&depth, &[4, 5]),
        view(&EYE4, &[4, 4]),
        view(&k, &[3, 3]),
        None,
        TauForm::Multiplicative,
        Exec::Serial,
    )
    .unwrap_err();
    let msg = err.to_string();
    assert!(matches!(err, Error::ShapeMismatch { .. }));
    assert!(msg.contains("(3, 4, 4)") && msg.contains("(4, 5)"), "{msg}");
    // Singular K.
    let zero_k = [0.0f32; 9];
    let d = vec![1.0f32; 16];
    let err = project(
        view(&d, &[4, 4]),
        view(&EYE4, &[4, 4]),
        view(&zero_k, &[3, 3]),
        None,
        TauForm::Multiplicative,
        Exec::Serial,
    )
    .unwrap_err();
    assert!(matches!(err, Error::InvalidValue { .. }), "{err}");
    // Non-positive temperature.
    let err = forward_warp(
        view(&img[..16], &[1, 4, 4]),
        view(&d, &[4, 4]),
        view(&EYE4, &[4, 4]),
        view(&k, &[3, 3]),
        None,
        TauForm::Multiplicative,
        Some(0.0),
        Exec::Serial,
    )
    .unwrap_err();
    assert!(err.to_string().contains("z_temperature"), "{err}");
    // Batch dims that disagree.
    let d2 = vec![1.0f32; 2 * 16];
    let t3 = [EYE4; 3].concat();
    let err = project(
        view(&d2, &[2, 4, 4]),
        view(&t3, &[3, 4, 4]),
        view(&k, &[3, 3]),
        None,
        TauForm::Multiplicative,
        Exec::Serial,
    )
    .unwrap_err();
    assert!(err.to_string().contains("(3, 4, 4)") && err.to_string().contains("(2, 4, 4)"), "{err}");
    // A buffer that does not match its shape: refused by `View::new`, and by every function
    // when the view was built field by field (no panic on a short buffer).
    assert!(matches!(warpcore::View::new("x", &d, &[3, 3]), Err(Error::BufferLength { .. })));
    let short = warpcore::View { data: &d[..10], shape: &[4, 4] };
    let err = project(short, view(&EYE4, &[4, 4]), view(&k, &[3, 3]), None, TauForm::Multiplicative, Exec::Serial)
        .unwrap_err();
    assert!(matches!(err, Error::BufferLength { len: 10, .. }), "{err}");
    assert!(matches!(warpcore::ssim(short, short, Exec::Serial), Err(Error::BufferLength { .. })));
}

/// Both warps write their outputs without zero-filling them first, pixel by pixel inside each
/// channel plane; an image of zero channels would leave `valid` / `weight` unwritten, so it is
/// refused with an error that names the argument.
#[test]
fn warps_refuse_an_image_without_channels() {
    let (h, w) = (4usize, 5usize);
    let depth = noise(h * w, 4, 1.0, 10.0);
    let k = k_for(w, h);
    let (img_shape, depth_shape) = ([0, h, w], [h, w]);
    let (img, d, t, kk) = (view(&[], &img_shape), view(&depth, &depth_shape), view(&EYE4, &[4, 4]), view(&k, &[3, 3]));
    for err in [
        inverse_warp(img, d, t, kk, None, TauForm::Multiplicative, Exec::Serial).map(|_| ()),
        forward_warp(img, d, t, kk, None, TauForm::Multiplicative, None, Exec::Serial).map(|_| ()),
    ] {
        match err {
            Err(Error::TooSmall { what, got, .. }) => {
                assert!(what == "img_src" || what == "img_tgt", "{what}");
                assert_eq!(got, "(0, 4, 5)");
            }
            other => panic!("expected TooSmall, got {other:?}"),
        }
    }
}
