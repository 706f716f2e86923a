"""The binding's contract on bad input, for every function: wrong dtype → TypeError naming
float32; non-arrays → TypeError; non-contiguous → ShapeError saying so; wrong or mismatched
shapes → ShapeError (a ValueError) naming the shapes; bad values → InvalidValueError; NaN
propagates as documented in ``warpcore.__doc__``."""

from __future__ import annotations

import numpy as np
import pytest

import warpcore as wc

H, W = 12, 16
K = np.array([[10, 0, 8], [0, 10, 6], [0, 0, 1]], np.float32)
EYE = np.eye(4, dtype=np.float32)
IMG = np.random.default_rng(0).uniform(0, 1, (3, H, W)).astype(np.float32)
DEPTH = np.full((H, W), 5.0, np.float32)
TAU = np.zeros((3, H, W), np.float32)
DISPS = [np.ones((H >> s, W >> s), np.float32) for s in range(3)]
POSES = np.zeros((2, 6), np.float32)

# Every function with a valid argument list (positional), so each argument can be spoiled in turn.
CALLS = {
    "pose_vec_to_mat": (wc.pose_vec_to_mat, [np.zeros(6, np.float32)]),
    "points_from_depth": (wc.points_from_depth, [DEPTH, K]),
    "project": (wc.project, [DEPTH, EYE, K, TAU]),
    "inverse_warp": (wc.inverse_warp, [IMG, DEPTH, EYE, K, TAU]),
    "forward_warp": (wc.forward_warp, [IMG, DEPTH, EYE, K, TAU]),
    "ssim": (wc.ssim, [IMG, IMG]),
    "photometric_error": (wc.photometric_error, [IMG, IMG]),
    "smoothness": (wc.smoothness, [IMG]),
    "group_smoothness": (wc.group_smoothness, [IMG]),
    "sqrt_sparsity": (wc.sqrt_sparsity, [IMG]),
    "resize_bilinear": (wc.resize_bilinear, [DEPTH, 4, 6]),
    "mean_normalize": (wc.mean_normalize, [DEPTH]),
    "objective": (wc.objective, [IMG, np.stack([IMG, IMG]), DISPS, POSES, None, K]),
}
ARRAY_ARGS = [(name, i) for name, (_, args) in CALLS.items() for i, a in enumerate(args) if isinstance(a, np.ndarray)]


@pytest.mark.parametrize("name", CALLS)
def test_valid_calls_succeed(name):
    fn, args = CALLS[name]
    fn(*args)


@pytest.mark.parametrize("name,i", ARRAY_ARGS)
def test_float64_input_is_a_type_error_naming_float32(name, i):
    fn, args = CALLS[name]
    bad = list(args)
    bad[i] = args[i].astype(np.float64)
    with pytest.raises(TypeError, match="float32"):
        fn(*bad)


@pytest.mark.parametrize("name,i", ARRAY_ARGS)
def test_a_list_instead_of_an_array_is_a_type_error(name, i):
    fn, args = CALLS[name]
    bad = list(args)
    bad[i] = args[i].tolist()
    with pytest.raises(TypeError, match="numpy.ndarray of dtype float32"):
        fn(*bad)


@pytest.mark.parametrize("name,i", ARRAY_ARGS)
def test_non_contiguous_input_is_rejected_with_a_hint(name, i):
    fn, args = CALLS[name]
    bad = list(args)
    # Same shape and values, but a strided view (every other element of a doubled array).
    doubled = np.repeat(args[i], 2, axis=-1)
    bad[i] = doubled[..., ::2]
    assert not bad[i].flags.c_contiguous
    with pytest.raises(ValueError, match="must be C-contiguous; use np.ascontiguousarray"):
        fn(*bad)


@pytest.mark.parametrize("name,i", ARRAY_ARGS)
def test_non_contiguous_input_is_a_shape_error(name, i):
    # The layout is refused as a shape is (warpcore.ShapeError, a ValueError), for every array
    # argument of every function, transposed views included.
    fn, args = CALLS[name]
    bad = list(args)
    bad[i] = np.repeat(args[i], 2, axis=-1)[..., ::2]
    with pytest.raises(wc.ShapeError, match="must be C-contiguous; use np.ascontiguousarray"):
        fn(*bad)
    if args[i].ndim >= 2:
        bad[i] = np.ascontiguousarray(np.swapaxes(args[i], -1, -2)).swapaxes(-1, -2)
        assert not bad[i].flags.c_contiguous and bad[i].shape == args[i].shape
        with pytest.raises(wc.ShapeError, match="must be C-contiguous"):
            fn(*bad)


@pytest.mark.parametrize("name,i", ARRAY_ARGS)
def test_wrong_rank_is_a_shape_error_naming_the_shape(name, i):
    fn, args = CALLS[name]
    bad = list(args)
    # A 1-D array of 5: too few dims for every argument, and not the 6 of a pose vector.
    bad[i] = np.ones(5, np.float32)
    with pytest.raises(wc.ShapeError, match=r"\(5,\)"):
        fn(*bad)


# Arguments whose size must agree with another argument, or with a fixed core (4×4, 3×3, 6).
AGREEING = [
    (n, i)
    for n, i in ARRAY_ARGS
    if n not in ("smoothness", "group_smoothness", "sqrt_sparsity", "mean_normalize", "resize_bilinear")
    and (n, i) != ("points_from_depth", 0)
]


@pytest.mark.parametrize("name,i", AGREEING)
def test_one_column_short_is_a_shape_error_naming_the_shape(name, i):
    fn, args = CALLS[name]
    bad = list(args)
    bad[i] = np.ascontiguousarray(args[i][..., :-1])
    with pytest.raises(wc.ShapeError) as info:
        fn(*bad)
    shape_txt = "(" + ", ".join(str(d) for d in bad[i].shape) + ("," if bad[i].ndim == 1 else "") + ")"
    assert shape_txt in str(info.value), f"{info.value} should name the shape {shape_txt}"


def test_mismatched_shapes_name_both_arrays():
    with pytest.raises(wc.ShapeError) as info:
        wc.inverse_warp(IMG, np.ones((H, W + 1), np.float32), EYE, K)
    msg = str(info.value)
    assert "(3, 12, 16)" in msg and "(12, 17)" in msg and "img_src" in msg and "depth_tgt" in msg
    with pytest.raises(wc.ShapeError) as info:
        wc.ssim(IMG, IMG[:2].copy())
    assert "(3, 12, 16)" in str(info.value) and "(2, 12, 16)" in str(info.value)
    # Leading dims must agree (or be absent).
    with pytest.raises(wc.ShapeError, match=r"\(2, 12, 16\)"):
        wc.project(np.ones((2, H, W), np.float32), np.stack([EYE] * 3), K)


def test_bad_values_are_invalid_value_errors():
    with pytest.raises(wc.InvalidValueError, match="K must be invertible"):
        wc.project(DEPTH, EYE, np.zeros((3, 3), np.float32))
    for t in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(wc.InvalidValueError, match="z_temperature"):
            wc.forward_warp(IMG, DEPTH, EYE, K, None, t)
    with pytest.raises(wc.InvalidValueError, match="ssim_weight"):
        wc.photometric_error(IMG, IMG, ssim_weight=1.5)
    with pytest.raises(wc.InvalidValueError, match="beta"):
        wc.smoothness(IMG, beta=-0.1)
    with pytest.raises(wc.InvalidValueError, match="mean disparity"):
        wc.mean_normalize(np.zeros((H, W), np.float32))
    with pytest.raises(wc.InvalidValueError, match="height must be a positive integer"):
        wc.resize_bilinear(DEPTH, -3, 4)
    with pytest.raises(wc.InvalidValueError, match="reduction must be 'min' or 'avg'"):
        wc.objective(*CALLS["objective"][1], reduction="max")
    # String options: an InvalidValueError naming the option, the string and every choice, also
    # where no field is given (the option is checked before anything else).
    forms = 'tau_form: invalid value "Additive": must be one of "multiplicative", "additive"'
    for name in ("project", "inverse_warp", "forward_warp", "objective"):
        fn, args = CALLS[name]
        for tau in (TAU, None):
            spoilt = [tau if a is TAU else a for a in args]
            with pytest.raises(wc.InvalidValueError, match=forms):
                fn(*spoilt, tau_form="Additive")
    with pytest.raises(wc.InvalidValueError, match='tau_sparsity: invalid value "L1": must be one of "l1", "sqrt"'):
        wc.objective(*CALLS["objective"][1], tau_sparsity="L1")
    with pytest.raises(wc.InvalidValueError, match='tau_smoothness: .*"tv".*"paper", "group"'):
        wc.objective(*CALLS["objective"][1], tau_smoothness="tv")
    with pytest.raises(ValueError, match="group must be a positive integer"):
        wc.group_smoothness(IMG, group=0)
    with pytest.raises(wc.ShapeError, match=r"divisible by group = 2.*\(3, 12, 16\)"):
        wc.group_smoothness(IMG, group=2)
    with pytest.raises(ValueError, match="disps must be a list of 3"):
        wc.objective(IMG, np.stack([IMG, IMG]), DISPS[:2], POSES, None, K)
    with pytest.raises(wc.ShapeError, match="H and W must be divisible by 4"):
        wc.objective(IMG[:, :6].copy(), np.stack([IMG, IMG])[:, :, :6].copy(), DISPS, POSES, None, K)
    with pytest.raises(wc.ShapeError, match="reflect padding"):
        wc.ssim(IMG[:, :1].copy(), IMG[:, :1].copy())


def test_read_only_and_zero_copy_inputs_are_accepted_and_left_unchanged():
    img = IMG.copy()
    img.flags.writeable = False
    before = img.copy()
    wc.inverse_warp(img, DEPTH, EYE, K)
    np.testing.assert_array_equal(img, before)


def test_nan_propagates_as_documented():
    depth = DEPTH.copy()
    depth[2, 3] = np.nan
    warped, valid = wc.inverse_warp(IMG, depth, EYE, K)
    # NaN depth → NaN coordinates → NaN colours, invalid; every other pixel is untouched.
    assert np.isnan(warped[:, 2, 3]).all() and not valid[2, 3]
    assert np.isfinite(np.delete(warped.reshape(3, -1), 2 * W + 3, axis=1)).all()
    u, v, z = wc.project(depth, EYE, K)
    assert np.isnan(u[2, 3]) and np.isnan(z[2, 3])
    # The forward warp drops that pixel: it scatters nothing, no NaN appears.
    splat, weight = wc.forward_warp(IMG, depth, EYE, K)
    assert np.isfinite(splat).all() and np.isfinite(weight).all()
    # A NaN colour reaches the pixels whose bilinear taps read it (identity: only itself) …
    img = IMG.copy()
    img[1, 4, 5] = np.nan
    warped, _ = wc.inverse_warp(img, DEPTH, EYE, K)
    assert np.isnan(warped[1]).sum() == 1 + 3, "itself plus the 3 pixels whose weight-0 taps read it"
    # … and the splat destinations it lands on.
    splat, _ = wc.forward_warp(img, DEPTH, EYE, K)
    assert np.isnan(splat[1, 4:6, 5:7]).all() and np.isnan(splat[1]).sum() == 4
    # SSIM follows IEEE arithmetic: the 3×3 neighbourhood of the NaN.
    assert np.isnan(wc.ssim(img, IMG)[1]).sum() == 9
    assert np.isnan(wc.smoothness(img))
