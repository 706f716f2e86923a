"""sfmdepth (torch) held to warpcore (the Rust oracle), op by op and for the full objective.

Two precisions of the torch side, on the same float32 inputs:

* float64 torch: warpcore computes geometry and SSIM moments in f64 and rounds once to f32, so
  after rounding the torch result to f32 the two agree to 1e-5 absolute everywhere, except the
  pixel coordinates u', v' (up to ~416), compared to one f32 ulp of max(H, W) (3.05e-5 px at 416)
  because a value that close to a rounding boundary may round either way (observed: bit-identical
  geometry, warps and SSIM; ≤ 2e-7 for the objective).
* float32 torch (what training runs): 1e-5 absolute for every op whose outputs are O(1) values
  computed from O(1) values. The exceptions are the ops driven by pixel coordinates. A float32
  ``u'`` in [256, 512) is only resolved to 3.05e-5 px (one ulp); the chain K⁻¹ → R, t → K → a/z
  in float32 costs a few ulp, while warpcore rounds an f64 result once. So:
  - ``project``: u', v' to ``COORD_TOL`` = 8 ulp of max(W, H) (2.4e-4 px at W = 416; observed
    9e-5), z to 1e-5;
  - ``inverse_warp``: a coordinate error δ moves a bilinear sample by at most
    δ·(|∂x I| + |∂y I|) ≤ 2δ·L, L the largest neighbour difference of the image, so the
    tolerance is 1e-5 + 2·COORD_TOL·L (observed 8e-5 on noise images, L ≈ 1);
  - ``forward_warp``: the same bound holds for the tap weights, except where ⌊u'⌋ or ⌊v'⌋ itself
    differs (a coordinate within COORD_TOL of an integer): there the point feeds another 2×2
    block. Destination pixels reachable from source pixels whose floors differ between the two
    sides are excluded (and counted: < 0.5 % of the image; observed ≈ 0.1 %), the rest must match
    to 1e-5 + 2·COORD_TOL·L.
  - ``ssim``: warpcore computes the moments in f64; torch's float32 ``E[x²] − μ²`` loses a few
    ulp of the centred second moments (≤ 0.25, ulp 3e-8), and in flat patches (KITTI sky, road)
    that error is divided by ``σ_x² + σ_y² + C2 ≈ C2 = 9e-4``: tolerance ``SSIM32_TOL`` =
    8·ulp(0.25)/C2 = 2.6e-4 (observed 9.5e-5 on KITTI, 6e-7 on noise); the photometric error
    carries 0.85/2 of it, averaged over channels: ``SSIM32_TOL / 2``.
  - the objective averages all this over the image and matches to 1e-5 (observed ≤ 4e-6),
    except ``forward`` and ``total`` at 128×416, where the float32 floor flips of the splat move
    the masked means: ``FORWARD32_TOL`` = 5e-5 (observed 1.1e-5; float64 torch: 2e-7).

The translation-field options (``tau_form``, ``tau_sparsity``, ``tau_smoothness``,
``tau_gate``) are held to the same bounds: the additive form goes through the same projection
chain (one addition instead of a product: the same coordinate errors, observed), the group
smoothness and the sqrt sparsity are means of O(0.01–1) square roots (1e-5). The gate is a
per-pixel comparison of two errors, like auto-masking: held on the random scenes, where no pixel
ties, not on KITTI, where flat patches tie at ``id = 0`` (``_tau_option_cases`` says which
combination runs where, and why the small scene's float32 cases leave the splat out).

Inputs: random scenes (noise images, random depth, small poses, random tau) and real frames
4, 5, 6 of KITTI drive 0013 (``kitti_sample`` fixture) at 128×416 with random depth and tau.
"""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest
import torch

from sfmdepth import geometry as G
from sfmdepth import losses as L
from sfmdepth.losses.objective import TAU_SMOOTHNESSES, TAU_SPARSITIES, rigid_gate
from sfmdepth.models import depth_from_disps

wc = pytest.importorskip("warpcore")
if not hasattr(wc, "objective"):
    pytest.skip("warpcore bindings not built (run `make dev`)", allow_module_level=True)

F32, F64 = torch.float32, torch.float64
TOL = 1e-5
SSIM32_TOL = 8 * float(np.spacing(np.float32(0.25))) / 0.03**2
FORWARD32_TOL = 5e-5
SLOW = pytest.mark.slow
DTYPES = [pytest.param(F64, id="torch64"), pytest.param(F32, id="torch32")]
DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
#: The translation field of a warp: none, or ``scene.tau`` in one of the forms.
TAU_CASES = [None, *G.TAU_FORMS]
TAU_IDS = ["no_tau", *G.TAU_FORMS]


def tau_args(scene, tau_form):
    """``(torch tau, numpy tau, tau_form)`` of a warp case (``tau_form=None``: no field)."""
    if tau_form is None:
        return None, None, "multiplicative"
    return scene.tau, npy(scene.tau), tau_form


def coord_tol(h: int, w: int) -> float:
    return 8 * float(np.spacing(np.float32(max(h, w))))


def npy(t: torch.Tensor) -> np.ndarray:
    return np.ascontiguousarray(t.detach().cpu().float().numpy())


def lipschitz(img: torch.Tensor) -> float:
    """Largest absolute difference between horizontal or vertical neighbours."""
    return max(
        (img[..., 1:] - img[..., :-1]).abs().max().item(), (img[..., 1:, :] - img[..., :-1, :]).abs().max().item()
    )


class Scene:
    """A batch of float32 inputs (torch and numpy views of the same values)."""

    def __init__(self, img_tgt, img_srcs, depth, poses, tau, K, disps, taus):
        self.img_tgt, self.img_srcs, self.depth, self.poses = img_tgt, img_srcs, depth, poses
        self.tau, self.K, self.disps, self.taus = tau, K, disps, taus
        self.b, _, self.h, self.w = img_tgt.shape
        # T_src_tgt of source t−1 from warpcore (f64 inside, rounded to f32): both sides then
        # warp with the very same matrix.
        self.T = torch.from_numpy(wc.pose_vec_to_mat(npy(poses[:, 0])))


def random_fields(gen, b, h, w):
    # Smooth random depth (coarse noise, upsampled) in [0.5, 5]; small poses; tau ±0.02.
    coarse = torch.rand(b, 1, max(h // 8, 2), max(w // 8, 2), generator=gen)
    depth = 0.5 + 4.5 * torch.nn.functional.interpolate(coarse, size=(h, w), mode="bilinear", align_corners=False)
    depth = depth + 0.05 * torch.rand(b, 1, h, w, generator=gen)
    poses = (torch.rand(b, 2, 6, generator=gen) - 0.5) * torch.tensor([0.1, 0.05, 0.1, 0.02, 0.02, 0.02])
    tau = (torch.rand(b, 3, h, w, generator=gen) - 0.5) * 0.04
    disps = [0.3 + torch.rand(b, 1, h >> s, w >> s, generator=gen) for s in range(3)]
    taus = [(torch.rand(b, 6, h >> s, w >> s, generator=gen) - 0.5) * 0.04 for s in range(3)]
    return depth, poses, tau, disps, taus


def random_scene(seed: int, b: int, h: int, w: int) -> Scene:
    gen = torch.Generator().manual_seed(seed)
    img_tgt = torch.rand(b, 3, h, w, generator=gen)
    img_srcs = (img_tgt[:, None] + 0.3 * (torch.rand(b, 2, 3, h, w, generator=gen) - 0.5)).clamp(0, 1)
    depth, poses, tau, disps, taus = random_fields(gen, b, h, w)
    K = torch.tensor([[0.58 * w, 0, 0.49 * w], [0, 1.92 * h, 0.46 * h], [0, 0, 1]]).expand(b, 3, 3).contiguous()
    return Scene(img_tgt, img_srcs, depth, poses, tau, K, disps, taus)


def load_frame(path: Path, h: int, w: int) -> torch.Tensor:
    from PIL import Image

    with Image.open(path) as im:
        arr = np.asarray(im.convert("RGB").resize((w, h), Image.BILINEAR), dtype=np.float32) / 255.0
    return torch.from_numpy(arr).permute(2, 0, 1).contiguous()


def kitti_intrinsics(calib: Path, h: int, w: int) -> torch.Tensor:
    """P_rect_02[:3, :3] scaled from the raw size S_rect_02 to w×h (docs/design.md "Conventions")."""
    rows = dict(line.split(":", 1) for line in calib.read_text().splitlines() if ":" in line)
    P = np.array(rows["P_rect_02"].split(), dtype=np.float64).reshape(3, 4)
    w0, h0 = np.array(rows["S_rect_02"].split(), dtype=np.float64)
    K = P[:, :3].copy()
    K[0] *= w / w0
    K[1] *= h / h0
    return torch.from_numpy(K).float()


@pytest.fixture(scope="module")
def kitti_scene(kitti_sample) -> Scene:
    h, w = 128, 416
    drive = kitti_sample / "2011_09_26" / "2011_09_26_drive_0013_sync" / "image_02" / "data"
    frames = [load_frame(drive / f"{i:010d}.png", h, w) for i in (4, 5, 6)]
    gen = torch.Generator().manual_seed(7)
    depth, poses, tau, disps, taus = random_fields(gen, 1, h, w)
    K = kitti_intrinsics(kitti_sample / "2011_09_26" / "calib_cam_to_cam.txt", h, w)[None]
    return Scene(frames[1][None], torch.stack([frames[0], frames[2]])[None], depth, poses, tau, K, disps, taus)


@pytest.fixture(scope="module")
def scenes(request) -> dict[str, Scene]:
    return {"small": random_scene(0, 2, 24, 36), "train": random_scene(1, 1, 128, 416)}


SCENE_IDS = {"small": "random24x36", "train": "random128x416", "kitti": "kitti128x416"}


def scene_params():
    return [pytest.param(name, id=label) for name, label in SCENE_IDS.items()]


def grid(values: dict[str, list], fast) -> list:
    """Cartesian product of ``values`` as pytest params; combinations for which ``fast(**combo)``
    is false are marked slow (run by ``make test``, left out by ``make test-fast``)."""
    names = list(values)
    out = []
    for combo in itertools.product(*values.values()):
        kw = dict(zip(names, combo))
        label = "-".join(
            SCENE_IDS.get(v, str(v)) if isinstance(v, str) else (v.__name__ if callable(v) else str(v)) for v in combo
        )
        marks = () if fast(**kw) else (SLOW,)
        out.append(pytest.param(*combo, id=label, marks=marks))
    return out


@pytest.fixture
def scene(request, scenes) -> Scene:
    if request.param == "kitti":
        return request.getfixturevalue("kitti_scene")
    return scenes[request.param]


def to(t, dtype, device):
    return None if t is None else t.to(device=device, dtype=dtype)


def assert_close(name, got: torch.Tensor, ref: np.ndarray, tol: float):
    # warpcore returns float32: round the torch result the same way before comparing.
    got = got.detach().cpu().float().double().numpy()
    ref = np.asarray(ref, dtype=np.float64)
    assert got.shape == ref.shape, f"{name}: shape {got.shape} vs warpcore {ref.shape}"
    err = np.abs(got - ref).max() if got.size else 0.0
    assert err <= tol, f"{name}: max |torch − warpcore| = {err:.3g} > {tol:.3g}"


# ----------------------------------------------------------------------------- geometry


@pytest.mark.parametrize("dtype", DTYPES)
def test_pose_vec_to_mat(dtype):
    gen = torch.Generator().manual_seed(3)
    vec = (torch.rand(16, 6, generator=gen) - 0.5) * 8.0  # also angles beyond ±π (clamped)
    assert_close("pose_vec_to_mat", G.pose_vec_to_mat(vec.to(dtype)), wc.pose_vec_to_mat(npy(vec)), TOL)


@pytest.mark.parametrize("scene", scene_params(), indirect=True)
@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("device", DEVICES)
def test_points_from_depth_and_project(scene, dtype, device):
    depth, K, T, tau = (to(x, dtype, device) for x in (scene.depth, scene.K, scene.T, scene.tau))
    assert_close(
        "points_from_depth",
        G.points_from_depth(depth, K),
        wc.points_from_depth(npy(scene.depth[:, 0]), npy(scene.K)),
        TOL,
    )
    # float64: both sides round an f64 coordinate to float32, so they agree to one f32 ulp of the
    # coordinate (3.05e-5 px for u' ≥ 256), not to 1e-5 (observed: bit-identical almost always).
    ulp = float(np.spacing(np.float32(max(scene.h, scene.w))))
    ctol = max(TOL, ulp) if dtype == F64 else coord_tol(scene.h, scene.w)
    for tau_form in TAU_CASES:
        _, tau_np, form = tau_args(scene, tau_form)
        uvz = G.project(depth, T, K, None if tau_form is None else tau, form)
        u, v, z = wc.project(npy(scene.depth[:, 0]), npy(scene.T), npy(scene.K), tau_np, tau_form=form)
        assert_close(f"project u ({tau_form})", uvz[:, 0], u, ctol)
        assert_close(f"project v ({tau_form})", uvz[:, 1], v, ctol)
        assert_close(f"project z ({tau_form})", uvz[:, 2], z, TOL)
    # The forms differ (tau ±0.02: the additive one moves points by 0.02 depth units, the other by
    # 2 % of their depth), so the loop above compared two different projections.
    u_mul = wc.project(npy(scene.depth[:, 0]), npy(scene.T), npy(scene.K), npy(scene.tau))[0]
    u_add = wc.project(npy(scene.depth[:, 0]), npy(scene.T), npy(scene.K), npy(scene.tau), tau_form="additive")[0]
    assert np.abs(u_mul - u_add).max() > 0.05


@pytest.mark.parametrize("scene", scene_params(), indirect=True)
@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("tau_form", TAU_CASES, ids=TAU_IDS)
def test_inverse_warp(scene, dtype, device, tau_form):
    img_src = scene.img_srcs[:, 0]
    tau, tau_np, form = tau_args(scene, tau_form)
    warped, valid = G.inverse_warp(
        *(to(x, dtype, device) for x in (img_src, scene.depth, scene.T, scene.K, tau)), tau_form=form
    )
    ref_w, ref_valid = wc.inverse_warp(
        npy(img_src), npy(scene.depth[:, 0]), npy(scene.T), npy(scene.K), tau_np, tau_form=form
    )
    u, v, z = wc.project(npy(scene.depth[:, 0]), npy(scene.T), npy(scene.K), tau_np, tau_form=form)
    ok_z = z > wc.Z_MIN  # where z ≤ Z_MIN torch returns 0 and warpcore samples anyway: both invalid
    ctol = coord_tol(scene.h, scene.w) if dtype == F32 else 0.0
    tol = TOL + 2 * ctol * lipschitz(img_src)
    got = warped.detach().cpu().double().numpy().transpose(1, 0, 2, 3)
    np.testing.assert_array_less(np.abs(got[:, ok_z] - ref_w.transpose(1, 0, 2, 3)[:, ok_z]), tol + 1e-12)
    mismatch = valid[:, 0].cpu().numpy() != ref_valid
    if dtype == F64:
        assert not mismatch.any()
    else:  # validity may differ only within the coordinate tolerance of the image border
        near = (
            (np.abs(u) <= ctol)
            | (np.abs(u - (scene.w - 1)) <= ctol)
            | (np.abs(v) <= ctol)
            | (np.abs(v - (scene.h - 1)) <= ctol)
        )
        assert not (mismatch & ~near).any()
    assert 0.5 < ref_valid.mean() < 1.0  # the scenes have in- and out-of-view pixels


FW_GRID = grid(
    {
        "scene": list(SCENE_IDS),
        "dtype": [F32, F64],
        "device": DEVICES,
        "tau_form": TAU_CASES,
        "z_temperature": [None, 4.0, 0.5],
    },
    # All switches on the small scene; at 128×416 float32 (what trains) with three switch pairs
    # (either form), float64 two.
    fast=lambda scene, dtype, device, tau_form, z_temperature: scene == "small"
    or (tau_form, z_temperature) in (("multiplicative", 4.0), ("additive", None), (None, None))
    and (dtype == F32 or tau_form is not None),
)


@pytest.mark.parametrize("scene, dtype, device, tau_form, z_temperature", FW_GRID, indirect=["scene"])
def test_forward_warp(scene, dtype, device, tau_form, z_temperature):
    tau, tau_np, form = tau_args(scene, tau_form)
    splat, weight = G.forward_warp(
        *(to(x, dtype, device) for x in (scene.img_tgt, scene.depth, scene.T, scene.K, tau)), z_temperature, form
    )
    ref_s, ref_w = wc.forward_warp(
        npy(scene.img_tgt), npy(scene.depth[:, 0]), npy(scene.T), npy(scene.K), tau_np, z_temperature, form
    )
    assert (ref_w == 0).any() and (ref_w > 0).mean() > 0.5  # holes and covered pixels both occur
    if dtype == F64:
        assert_close("splat", splat, ref_s, TOL)
        assert_close("weight", weight[:, 0], ref_w, TOL)
        return
    ctol = coord_tol(scene.h, scene.w)
    u, v, _ = wc.project(npy(scene.depth[:, 0]), npy(scene.T), npy(scene.K), tau_np, form)
    uvz = G.project(*(to(x, dtype, device) for x in (scene.depth, scene.T, scene.K, tau)), form).cpu().numpy()
    # Source pixels whose floor differs between the two sides (torch's float32 ⌊u'⌋ vs warpcore's,
    # whose returned u' is the f32 rounding of its f64 value: within one ulp of an integer it is
    # ambiguous too), and every destination pixel they reach under either floor.
    ulp = float(np.spacing(np.float32(max(scene.h, scene.w))))
    ambiguous = (np.floor(uvz[:, 0]) != np.floor(u)) | (np.floor(uvz[:, 1]) != np.floor(v))
    ambiguous |= (np.abs(u - np.round(u)) <= ulp) | (np.abs(v - np.round(v)) <= ulp)
    excluded = np.zeros_like(ref_w, dtype=bool)
    for bi, yi, xi in zip(*np.nonzero(ambiguous)):
        x0, y0 = int(np.floor(u[bi, yi, xi])), int(np.floor(v[bi, yi, xi]))
        excluded[bi, max(y0 - 1, 0) : max(y0 + 3, 0), max(x0 - 1, 0) : max(x0 + 3, 0)] = True
    assert excluded.mean() < 0.005, f"{excluded.mean():.2%} of the destination pixels excluded"
    keep = ~excluded
    tol = TOL + 2 * ctol * max(lipschitz(scene.img_tgt), 1.0)
    got_w = weight[:, 0].detach().cpu().double().numpy()
    got_s = splat.detach().cpu().double().numpy().transpose(1, 0, 2, 3)
    assert np.abs(got_w[keep] - ref_w[keep]).max() <= tol
    assert np.abs(got_s[:, keep] - ref_s.transpose(1, 0, 2, 3)[:, keep]).max() <= tol
    np.testing.assert_array_equal(got_w[keep] > 0, ref_w[keep] > 0)  # same holes


# ----------------------------------------------------------------------------- losses


@pytest.mark.parametrize("scene", scene_params(), indirect=True)
@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("device", DEVICES)
def test_ssim_photometric_smoothness(scene, dtype, device):
    x, y = scene.img_tgt, scene.img_srcs[:, 1]
    xt, yt = to(x, dtype, device), to(y, dtype, device)
    ssim_tol = TOL if dtype == F64 else SSIM32_TOL
    assert_close("ssim", L.ssim(xt, yt), wc.ssim(npy(x), npy(y)), ssim_tol)
    assert_close("ssim (identical)", L.ssim(xt, xt), wc.ssim(npy(x), npy(x)), ssim_tol)
    for weight in (0.85, 0.5):
        pe_tol = TOL if dtype == F64 else max(TOL, SSIM32_TOL / 2)
        assert_close(
            "photometric_error",
            L.photometric_error(xt, yt, weight)[:, 0],
            wc.photometric_error(npy(x), npy(y), weight),
            pe_tol,
        )
    for f in (x, scene.taus[1], scene.disps[0]):
        for beta in (0.25, 0.7):
            assert_close("smoothness", L.smoothness(to(f, dtype, device), beta), wc.smoothness(npy(f), beta), TOL)


@pytest.mark.parametrize("scene", scene_params(), indirect=True)
@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("device", DEVICES)
def test_group_smoothness_and_sqrt_sparsity(scene, dtype, device):
    # Means of O(0.01–1) square roots: float32 torch rounds each to ~6e-8 relative, so 1e-5 holds
    # with room (as for smoothness). The fields: every scale of the translation field (the
    # objective's inputs, ±0.02), the images (O(1) differences, 3 channels = one group), and a
    # field that is zero but on a block (sqrt_sparsity's m_c ≪ the block's |f|; group norms of
    # exactly 0, i.e. sqrt(ε), away from the block).
    block = torch.zeros(scene.b, 6, scene.h, scene.w)
    block[:, :, 3:9, 4:12] = torch.linspace(-0.5, 0.5, 6)[:, None, None]
    fields = [*scene.taus, scene.img_tgt, block]
    for f in fields:
        ft = to(f, dtype, device)
        for group in (3, 1):
            assert_close(
                f"group_smoothness (group {group})",
                L.group_smoothness(ft, group),
                wc.group_smoothness(npy(f), group),
                TOL,
            )
        assert_close("sqrt_sparsity", L.sqrt_sparsity(ft), wc.sqrt_sparsity(npy(f)), TOL)
    # Single samples give a float, the batch a float64 array of one value per sample.
    assert isinstance(wc.group_smoothness(npy(scene.taus[0][0])), float)
    assert wc.sqrt_sparsity(npy(scene.taus[0])).shape == (scene.b,)


@pytest.mark.parametrize("dtype", DTYPES)
def test_resize_mean_normalize_and_fusion(dtype):
    gen = torch.Generator().manual_seed(5)
    disps = [0.2 + torch.rand(3, 1, 32 >> s, 104 >> s, generator=gen) for s in range(3)]
    for d in disps:
        for size in ((128, 416), (32, 104), (20, 50)):
            assert_close(
                "resize_bilinear",
                G.resize_bilinear(d.to(dtype), *size)[:, 0],
                wc.resize_bilinear(npy(d[:, 0]), *size),
                TOL,
            )
        assert_close("mean_normalize", G.mean_normalize(d.to(dtype))[:, 0], wc.mean_normalize(npy(d[:, 0])), TOL)
    # The prediction fusion, composed from warpcore's own resize and normalisation.
    ref = np.mean([wc.resize_bilinear(1.0 / wc.mean_normalize(npy(d[:, 0])), 128, 416) for d in disps], 0)
    assert_close("depth_from_disps", depth_from_disps([d.to(dtype) for d in disps], 128, 416)[:, 0], ref, TOL)


# ----------------------------------------------------------------------------- objective

OBJ_GRID = grid(
    {
        "scene": list(SCENE_IDS),
        "dtype": [F32, F64],
        "reduction": ["min", "avg"],
        "forward": [True, False],
        "with_tau": [True, False],
        "z_temperature": [None, 4.0],
    },
    # Every switch combination on the small scene; on KITTI float32 four combinations that toggle
    # every switch, on the random 128×416 scene the default; the rest of the grid is slow.
    fast=lambda scene, dtype, reduction, forward, with_tau, z_temperature: scene == "small"
    or (
        scene == "kitti"
        and dtype == F32
        and (reduction, forward, with_tau, z_temperature)
        in (
            ("min", True, True, None),
            ("avg", True, False, 4.0),
            ("min", False, True, 4.0),
            ("avg", False, False, None),
        )
    )
    or (dtype == F64 and scene == "kitti" and (reduction, forward, with_tau, z_temperature) == ("min", True, True, 4.0))
    or (
        scene == "train" and dtype == F32 and (reduction, forward, with_tau, z_temperature) == ("min", True, True, None)
    ),
)


@pytest.mark.parametrize("scene, dtype, reduction, forward, with_tau, z_temperature", OBJ_GRID, indirect=["scene"])
def test_objective(scene, dtype, reduction, forward, with_tau, z_temperature):
    _compare_objective(scene, dtype, with_tau, reduction=reduction, forward=forward, z_temperature=z_temperature)


# Auto-masking is a per-pixel comparison of two float32 errors that torch and warpcore compute to
# ~1e-7 of each other: a pixel where the warped and the unwarped error tie that closely may fall on
# either side, and on the 128×416 KITTI scene a handful do (moving the mean by ~2e-4). So the mask
# is held to warpcore on the small scene, where no pixel is that close; the KITTI scene checks the
# regulariser weight, which has no such threshold.
OPTION_CASES = [
    (scene, reduction, automask, tau_weight, smooth_weight)
    for reduction in ("min", "avg")
    for scene, automask, tau_weight, smooth_weight in (
        ("small", True, 1.0, 1.0),
        ("small", True, 0.0, 1.0),
        ("small", False, 2.5, 1.0),
        ("small", False, 1.0, 10.0),
        ("kitti", False, 2.5, 1.0),
        ("kitti", False, 0.0, 1.0),
        ("kitti", False, 1.0, 10.0),
        ("kitti", False, 1.0, 0.0),
    )
]


@pytest.mark.parametrize("scene, reduction, automask, tau_weight, smooth_weight", OPTION_CASES, indirect=["scene"])
def test_objective_options_beyond_the_paper(scene, reduction, automask, tau_weight, smooth_weight):
    # The options of docs/recipes.md (auto-masking, the regulariser weights) are held to
    # warpcore's twin like the paper's switches.
    _compare_objective(
        scene,
        F32,
        True,
        reduction=reduction,
        forward=True,
        z_temperature=None,
        automask=automask,
        tau_weight=tau_weight,
        smooth_weight=smooth_weight,
    )


def _tau_option_cases():
    """The translation-field options with the reduction, the forward term and auto-masking.

    * Small scene, float64 torch: every combination (128), all terms to ``TOL`` (observed ≤ 2e-8);
      the quarter with auto-masking and the avg reduction is marked slow.
    * Small scene, float32 torch (what trains): every combination without the forward term. The
      splat's float32 floor flips (see the module doc) are averaged over only 24×36 pixels here:
      one flip (the additive form has one at scale 1) moves ``forward/1`` by 4e-5, so the
      forward term in float32 is held at 128×416 only, where ``FORWARD32_TOL`` covers it.
    * Random 128×416 scene, float32: four combinations that toggle every option, the gate included.
    * KITTI, float32: four combinations that toggle every option but the gate, without
      auto-masking. Real frames have flat and saturated patches where the source and the target
      agree exactly (``id = 0``) and so does the rigid warp up to rounding: the gate's
      ``e_rigid > id`` is decided by rounding there (40 of 53 248 pixels differ between float32
      and float64 torch), the same near-ties as auto-masking's (see OPTION_CASES); float64 one
      combination (slow).
    """
    names = ("tau_form", "tau_sparsity", "tau_smoothness", "tau_gate", "reduction", "forward", "automask")
    values = (
        G.TAU_FORMS,
        TAU_SPARSITIES,
        TAU_SMOOTHNESSES,
        (False, True),
        ("min", "avg"),
        (True, False),
        (False, True),
    )

    def label(kw):
        words = [kw["tau_form"][:4], kw["tau_sparsity"], kw["tau_smoothness"], "gate" if kw["tau_gate"] else "nogate"]
        words += [kw["reduction"], "fwd" if kw["forward"] else "nofwd"] + (["automask"] if kw["automask"] else [])
        return "-".join(words)

    cases = []
    for combo in itertools.product(*values):
        kw = dict(zip(names, combo))
        slow = (SLOW,) if kw["automask"] and kw["reduction"] == "avg" else ()
        cases.append(pytest.param("small", F64, kw, id=f"random24x36-torch64-{label(kw)}", marks=slow))
        if not kw["forward"]:
            cases.append(pytest.param("small", F32, kw, id=f"random24x36-torch32-{label(kw)}"))
    toggles = [
        ("additive", "sqrt", "group", True, "min", True, False),
        ("additive", "l1", "paper", False, "avg", False, False),
        ("multiplicative", "sqrt", "paper", True, "avg", True, False),
        ("multiplicative", "l1", "group", True, "min", True, True),
    ]
    for scene, gate_ok in (("train", True), ("kitti", False)):
        for combo in toggles:
            kw = dict(zip(names, combo))
            if not gate_ok:
                kw["tau_gate"] = kw["automask"] = False
            cases.append(pytest.param(scene, F32, kw, id=f"{SCENE_IDS[scene]}-torch32-{label(kw)}"))
    kw = dict(zip(names, ("additive", "sqrt", "group", False, "min", True, False)))
    cases.append(pytest.param("kitti", F64, kw, id=f"kitti128x416-torch64-{label(kw)}", marks=(SLOW,)))
    return cases


def _gate_fractions(scene) -> list[float]:
    """Fraction of the pixels where ``objective(tau_gate=True)`` keeps the field, per scale and
    source (torch's own gate, float64)."""
    img_tgt, img_srcs, K = scene.img_tgt.double(), scene.img_srcs.double(), scene.K.double()
    fractions = []
    for disp in scene.disps:
        depth = G.resize_bilinear(1.0 / G.mean_normalize(disp.double()), scene.h, scene.w)
        for i in range(2):
            T = G.pose_vec_to_mat(scene.poses[:, i].double())
            identity = L.photometric_error(img_srcs[:, i], img_tgt)
            fractions.append(rigid_gate(img_srcs[:, i], img_tgt, depth, T, K, identity).mean().item())
    return fractions


def _both_gate_fractions(scene) -> list[tuple[float, float]]:
    """Per scale: the fraction of the pixels where both sources' gates are on, and the smaller of
    the two sources' own fractions (torch's own gates, float64)."""
    per_source = _gate_fractions(scene)
    img_tgt, img_srcs, K = scene.img_tgt.double(), scene.img_srcs.double(), scene.K.double()
    out = []
    for s, disp in enumerate(scene.disps):
        depth = G.resize_bilinear(1.0 / G.mean_normalize(disp.double()), scene.h, scene.w)
        gates = []
        for i in range(2):
            T = G.pose_vec_to_mat(scene.poses[:, i].double())
            identity = L.photometric_error(img_srcs[:, i], img_tgt)
            gates.append(rigid_gate(img_srcs[:, i], img_tgt, depth, T, K, identity))
        out.append(((gates[0] * gates[1]).mean().item(), min(per_source[2 * s], per_source[2 * s + 1])))
    return out


@pytest.mark.parametrize(
    "scene, dtype, options",
    [
        pytest.param("small", F64, dict(reduction="min", forward=True), id="random24x36-torch64-min-fwd"),
        pytest.param(
            "small", F64, dict(reduction="avg", forward=True, tau_form="additive"), id="random24x36-torch64-avg-add"
        ),
        pytest.param("small", F32, dict(reduction="avg", forward=False), id="random24x36-torch32-avg-nofwd"),
        pytest.param("train", F32, dict(reduction="avg", forward=True), id="random128x416-torch32-avg-fwd"),
    ],
    indirect=["scene"],
)
def test_objective_tau_gate_both(scene, dtype, options):
    # tau_gate_both (each source's field times both sources' gates) held to warpcore's twin. The
    # scenes must make the rule matter: both gates on for some pixels and off for others, and on
    # for fewer pixels than either source's own gate (else this would test the per-source gate).
    # The random scenes' gates are off mostly where a warp leaves the image, so one source's gate
    # holds the other's; moving the two sources sideways in opposite directions (x ± 0.15) puts
    # each one's out-of-view strip on another side.
    shift = torch.tensor([0.15, 0.0, 0.0, 0.0, 0.0, 0.0])
    poses = scene.poses + torch.stack([shift, -shift])[None]
    scene = Scene(scene.img_tgt, scene.img_srcs, scene.depth, poses, scene.tau, scene.K, scene.disps, scene.taus)
    for both, each in _both_gate_fractions(scene):
        assert 0.01 < both < 0.99 and both < each - 0.01, (both, each)
    _compare_objective(scene, dtype, True, z_temperature=None, tau_gate=True, tau_gate_both=True, **options)


def test_objective_tau_gate_both_needs_tau_gate_in_warpcore(scenes):
    # The twin refuses the option alone, naming it, as torch and the config do.
    scene = scenes["small"]
    with pytest.raises(wc.InvalidValueError, match="tau_gate_both"):
        wc.objective(
            npy(scene.img_tgt[0]),
            npy(scene.img_srcs[0]),
            [npy(d[0, 0]) for d in scene.disps],
            npy(scene.poses[0]),
            [npy(t[0]) for t in scene.taus],
            npy(scene.K[0]),
            tau_gate_both=True,
        )


@pytest.mark.parametrize("scene, dtype, options", _tau_option_cases(), indirect=["scene"])
def test_objective_translation_field_options(scene, dtype, options):
    # The options of the translation field (tau_form, tau_sparsity, tau_smoothness, tau_gate), on
    # their own and with the paper's switches and auto-masking, held to warpcore's twin.
    if options["tau_gate"]:
        # A gate that is on (or off) everywhere would test the ungated field (or no field): the
        # scenes must gate some pixels and not others (at least 1 % each way), at every scale and
        # for both sources (observed: 0.90–0.93 on at 24×36, 0.92–0.98 at 128×416).
        fractions = _gate_fractions(scene)
        assert all(0.01 < f < 0.99 for f in fractions), fractions
    _compare_objective(scene, dtype, True, z_temperature=None, **options)


def _compare_objective(scene, dtype, with_tau, **kw):
    taus = scene.taus if with_tau else None
    forward = kw["forward"]
    out = L.objective(
        scene.img_tgt.to(dtype),
        scene.img_srcs.to(dtype),
        [d.to(dtype) for d in scene.disps],
        scene.poses.to(dtype),
        None if taus is None else [t.to(dtype) for t in taus],
        scene.K.to(dtype),
        **kw,
    )
    per_sample = [
        wc.objective(
            npy(scene.img_tgt[i]),
            npy(scene.img_srcs[i]),
            [npy(d[i, 0]) for d in scene.disps],
            npy(scene.poses[i]),
            None if taus is None else [npy(t[i]) for t in taus],
            npy(scene.K[i]),
            **kw,
        )
        for i in range(scene.b)
    ]
    assert set(out) == set(per_sample[0])
    for key in out:  # torch averages over the batch; warpcore is per sample
        ref = float(np.mean([r[key] for r in per_sample]))
        flips = dtype == F32 and scene.h >= 128 and key.split("/")[0] in ("forward", "total")
        tol = FORWARD32_TOL if flips else TOL
        assert abs(out[key].item() - ref) <= tol, f"{key}: torch {out[key].item():.8g} vs warpcore {ref:.8g}"
    if forward:
        assert out["forward"].item() > 0
    assert (out["smooth_tau"].item() > 0) == (with_tau and kw.get("tau_weight", 1.0) > 0)
