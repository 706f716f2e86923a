"""Region metrics (``evaluate(..., regions=ROOT)``, ``kitti-eval eval --regions ROOT``) against a
plain numpy computation written here from spec §6.1/§7/§8 and the rules of the module docs of
``warpcore.kitti``: Garg crop, 1e-3 < gt < 80, the per-frame median ratio computed once on all valid
pixels, clamp to [1e-3, 80], the seven metrics per frame, means over frames (per region: over the
frames with a pixel of it).

The data are hand-made (no generator): four frames of dense ground truth, disparity predictions at
the ground truth's size, and uint16 masks written with PIL, in the KITTI layout that ``sfmdepth
synth`` writes (``<date>/<drive>/moving_0{2|3}/data/<frame:010d>.png``).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Optional

import numpy as np
import pytest
from PIL import Image

import warpcore.kitti as kitti
from kitti_eval_cli import fails_with, run

DRIVE = "2011_09_26/2011_09_26_drive_0009_sync"
H, W = 40, 96
METRICS = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")
# (frame, side) of the split lines.
LINES = [(3, "l"), (4, "r"), (5, "l"), (6, "l")]
# Garg crop rows/cols of a 40×96 map (spec §7: truncated fraction · size): rows 16..39, cols 3..92.
GARG = (0.40810811, 0.99189189, 0.03594771, 0.96405229)

# Both sides agree to rounding only: numpy sums with pairwise summation and takes log(g) − log(p),
# kitti-eval sums in order and takes ln(g/p); both are float64, so the difference is ~1e-15
# relative per frame, far below this bound, while any protocol difference (another ratio, a
# pixel more or less, another crop) moves the numbers by more than 1e-3.
REL = 1e-9


def mask_path(root: Path, frame: int, side: str) -> Path:
    return root / DRIVE / f"moving_0{2 if side == 'l' else 3}" / "data" / f"{frame:010d}.png"


def write_mask(root: Path, frame: int, side: str, ids: np.ndarray) -> Path:
    path = mask_path(root, frame, side)
    path.parent.mkdir(parents=True, exist_ok=True)
    img = Image.fromarray(ids.astype(np.uint16))
    assert img.mode == "I;16"  # a 16-bit grey PNG, the mask format
    img.save(path)
    return path


def make_masks() -> list[np.ndarray]:
    """Frame 0: two cars in the crop (ids 1 and 300, above 8 bits); frame 1: one car straddling the
    crop's top edge; frame 2: no mover; frame 3: a mover entirely above the crop (rows < 16), so
    no *valid* moving pixel: frames 2 and 3 are skipped for ``moving``."""
    masks = [np.zeros((H, W), np.uint16) for _ in LINES]
    masks[0][20:30, 10:25] = 1
    masks[0][25:38, 60:80] = 300
    masks[1][10:24, 40:70] = 7
    masks[3][2:12, 30:50] = 2
    return masks


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """``gt/`` (dense maps), ``pred.npy`` (disparity stack), ``split.txt``, ``masks/`` and the arrays."""
    tmp = tmp_path_factory.mktemp("regions")
    rng = np.random.default_rng(11)
    masks = make_masks()
    (tmp / "gt").mkdir()
    gts, disps = [], []
    for i, mask in enumerate(masks):
        # About 60 % of pixels with depth 1..95 m (some above the 80 m cap), 0 elsewhere.
        gt = np.where(rng.random((H, W)) < 0.6, rng.uniform(1.0, 95.0, (H, W)), 0).astype(np.float32)
        # A prediction off by a random ±20 %, and movers 1.6× too far (pred_over_gt clearly > 1).
        depth = np.where(gt > 0, gt, rng.uniform(5, 50, (H, W))) * rng.uniform(0.8, 1.2, (H, W))
        depth = np.where(mask > 0, 1.6 * depth, depth) * (3.0 + i)  # an unknown global scale
        np.save(tmp / "gt" / f"{i:06d}.npy", gt)
        gts.append(gt)
        disps.append((1.0 / depth).astype(np.float32))
        write_mask(tmp / "masks", *LINES[i], mask)
    np.save(tmp / "pred.npy", np.stack(disps))
    (tmp / "split.txt").write_text("".join(f"{DRIVE} {f} {s}\n" for f, s in LINES))
    return {"root": tmp, "gts": gts, "disps": disps, "masks": masks}


# ---------------------------------------------------------------- the numpy reference


def metrics(g: np.ndarray, p: np.ndarray) -> dict[str, float]:
    thresh = np.maximum(g / p, p / g)
    return {
        "abs_rel": np.mean(np.abs(g - p) / g),
        "sq_rel": np.mean((g - p) ** 2 / g),
        "rmse": np.sqrt(np.mean((g - p) ** 2)),
        "rmse_log": np.sqrt(np.mean((np.log(g) - np.log(p)) ** 2)),
        "a1": np.mean(thresh < 1.25),
        "a2": np.mean(thresh < 1.25**2),
        "a3": np.mean(thresh < 1.25**3),
    }


def reference_frame(gt: np.ndarray, disp: np.ndarray, mask: np.ndarray) -> dict[str, Any]:
    """One frame: the all-pixel metrics and, per region, its metrics, pixels and pred_over_gt (None
    without a valid pixel). The prediction has the ground truth's size, so the protocol's bilinear
    resize is the identity (source coordinate (d + 0.5)·1 − 0.5 = d, weight 0 on the neighbour)."""
    g64 = gt.astype(np.float64)  # compared in float64, as kitti-eval does (1e-3 is not a float32)
    r0, r1, c0, c1 = (np.array(GARG) * np.array([H, H, W, W])).astype(np.int32)
    crop = np.zeros((H, W), bool)
    crop[r0:r1, c0:c1] = True
    valid = crop & (g64 > 1e-3) & (g64 < 80)
    depth = 1.0 / disp.astype(np.float64)
    ratio = np.median(g64[valid]) / np.median(depth[valid])  # once, on all valid pixels
    scaled = np.clip(depth * ratio, 1e-3, 80)
    out: dict[str, Any] = {"all": metrics(g64[valid], scaled[valid]), "n_valid": int(valid.sum()), "ratio": ratio}
    for name, in_region in (("moving", mask > 0), ("static", mask == 0)):
        sel = valid & in_region
        if not sel.any():
            out[name] = None
            continue
        g, p = g64[sel], scaled[sel]
        out[name] = {**metrics(g, p), "pixels": int(sel.sum()), "pred_over_gt": np.median(p / g)}
    return out


def reference(data: dict[str, Any]) -> dict[str, Any]:
    frames = [reference_frame(*f) for f in zip(data["gts"], data["disps"], data["masks"])]
    out: dict[str, Any] = {"frames": frames, "all": {m: np.mean([f["all"][m] for f in frames]) for m in METRICS}}
    for name in ("moving", "static"):
        used = [f[name] for f in frames if f[name] is not None]
        out[name] = {
            **{m: np.mean([u[m] for u in used]) for m in METRICS},
            "frames": len(used),
            "frames_skipped": len(frames) - len(used),
            "pixels": sum(u["pixels"] for u in used),
            "pred_over_gt": np.mean([u["pred_over_gt"] for u in used]),
        }
    return out


def close(got: dict[str, Any], want: dict[str, Any], keys: tuple[str, ...], what: str) -> None:
    for k in keys:
        assert got[k] == pytest.approx(want[k], rel=REL, abs=1e-15), f"{what}: {k}"


def evaluate(data: dict[str, Any], regions: Optional[Path]) -> dict[str, Any]:
    root = data["root"]
    return kitti.evaluate(root / "pred.npy", root / "gt", split=root / "split.txt", regions=regions)


def without_regions(doc: dict[str, Any]) -> dict[str, Any]:
    """`doc` less every key region metrics add."""
    out = {k: v for k, v in doc.items() if k != "regions"}
    out["per_image"] = [{k: v for k, v in f.items() if k != "regions"} for f in doc["per_image"]]
    return out


# ---------------------------------------------------------------- tests


def test_regions_match_numpy(data: dict[str, Any]) -> None:
    res = evaluate(data, data["root"] / "masks")
    ref = reference(data)
    # The fixture does what it claims: frames 2 and 3 have no valid moving pixel.
    assert [f["moving"] is None for f in ref["frames"]] == [False, False, True, True]
    regions = res["regions"]
    assert list(regions) == ["moving", "static", "root"] and regions["root"] == str(data["root"] / "masks")
    for name in ("moving", "static"):
        got, want = regions[name], ref[name]
        assert list(got) == [*METRICS, "frames", "frames_skipped", "pixels", "pred_over_gt"]
        assert (got["frames"], got["frames_skipped"], got["pixels"]) == (
            want["frames"],
            want["frames_skipped"],
            want["pixels"],
        )
        close(got, want, (*METRICS, "pred_over_gt"), name)
    assert (regions["moving"]["frames"], regions["moving"]["frames_skipped"]) == (2, 2)
    # Movers were predicted 1.6× too far relative to the rest; the frame's one ratio, fitted mostly
    # on static pixels, leaves them too far (> 1) and the static ones near 1.
    assert regions["moving"]["pred_over_gt"] > 1.3 and abs(regions["static"]["pred_over_gt"] - 1) < 0.1
    # All pixels: the top-level numbers, which the regions split (pixel counts add up).
    close(res, ref["all"], METRICS, "all")
    for got, want in zip(res["per_image"], ref["frames"]):
        assert got["n_valid"] == want["n_valid"] == sum(want[r]["pixels"] for r in ("moving", "static") if want[r])
        assert got["ratio"] == pytest.approx(want["ratio"], rel=REL)
        for name in ("moving", "static"):
            if want[name] is None:
                assert got["regions"][name] is None
            else:
                assert got["regions"][name]["pixels"] == want[name]["pixels"]
                close(got["regions"][name], want[name], (*METRICS, "pred_over_gt"), f"frame {got['index']} {name}")


def test_without_regions_nothing_changes(data: dict[str, Any]) -> None:
    # The all-pixel numbers do not depend on the masks (median once, on all pixels), and the
    # document without `regions` is the one with it less the added keys; it has no new key.
    plain = evaluate(data, None)
    assert "regions" not in plain and all("regions" not in f for f in plain["per_image"])
    assert plain == without_regions(evaluate(data, data["root"] / "masks"))


def test_wrong_size_mask_is_named(data: dict[str, Any], tmp_path: Path) -> None:
    masks = tmp_path / "masks"
    for (frame, side), m in zip(LINES, data["masks"]):
        write_mask(masks, frame, side, m)
    bad = write_mask(masks, *LINES[1], np.zeros((H, W - 1), np.uint16))
    with pytest.raises(kitti.KittiEvalError, match=rf"is {H}x{W - 1} \(HxW\) but its ground truth is {H}x{W}") as e:
        evaluate(data, masks)
    assert str(bad) in str(e.value) and "split line 2" in str(e.value)
    # An RGB PNG is refused by its colour type.
    Image.fromarray(np.zeros((H, W, 3), np.uint8)).save(bad)
    with pytest.raises(kitti.KittiEvalError, match="grayscale PNG"):
        evaluate(data, masks)


def test_missing_mask_names_path_and_split_line(data: dict[str, Any], tmp_path: Path) -> None:
    masks = tmp_path / "masks"
    for (frame, side), m in list(zip(LINES, data["masks"]))[:2]:
        write_mask(masks, frame, side, m)
    missing = mask_path(masks, *LINES[2])
    with pytest.raises(FileNotFoundError, match="split line 3") as e:
        evaluate(data, masks)
    assert str(missing) in str(e.value) and f"{DRIVE} {LINES[2][0]:010d} l" in str(e.value)


def test_regions_need_split_lines(data: dict[str, Any]) -> None:
    # Maps given in memory without a split name no frames: there is no mask to look up.
    with pytest.raises(kitti.KittiEvalError, match="needs --split"):
        kitti.evaluate(data["disps"], data["gts"], regions=data["root"] / "masks")
    # With the split they do, and give the same numbers as the files.
    doc = kitti.evaluate(data["disps"], data["gts"], split=data["root"] / "split.txt", regions=data["root"] / "masks")
    assert doc["regions"] == evaluate(data, data["root"] / "masks")["regions"]


def test_cli_writes_the_same_document(data: dict[str, Any], tmp_path: Path) -> None:
    root = data["root"]
    out, csv = tmp_path / "out.json", tmp_path / "per_image.csv"
    args = ["eval", "--pred", root / "pred.npy", "--gt", root / "gt", "--split", root / "split.txt"]
    res = run(*args, "--regions", root / "masks", "--json", out, "--per-image", csv)
    assert res.returncode == 0, res.stderr
    assert json.loads(out.read_text()) == evaluate(data, root / "masks")
    lines = res.stdout.splitlines()
    k = lines.index(next(line for line in lines if line.startswith("kitti-eval regions: ")))
    assert [line.split("|")[0].strip() for line in lines[k + 2 : k + 5]] == ["all", "moving", "static"]
    # moving: 2 frames averaged, 2 skipped.
    assert [c.strip() for c in lines[k + 3].split("|")[8:10]] == ["2", "2"]
    rows = csv.read_text().splitlines()
    header = rows[0].split(",")
    assert header[13:15] == ["moving_pixels", "moving_pred_over_gt"] and len(header) == 13 + 2 * 9
    frame2 = rows[3].split(",")
    assert frame2[13:22] == ["0"] + [""] * 8  # no moving pixel: 0 pixels, empty metrics
    fails_with(run(*args[:5], "--regions", root / "masks"), "needs --split")
    fails_with(run(*args, "--regions", tmp_path / "nowhere"), "nowhere", "--regions must be the folder")
