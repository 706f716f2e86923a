"""Scoring a study with kitti-eval: every evaluated checkpoint of a run (``metrics.json``), the
baselines (constant depth, true depth) and the held-out split. kitti-eval is the single source of
the protocol; the moving/static rows are added wherever the data has moving-object masks."""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path
from typing import Any

from ..checkpoint import load_checkpoint_file
from ..evaluation import kitti_eval, regions_root, write_constant, write_true_depth
from ..predict import predict_split
from ..version import git_commit
from .folder import _read_json, _test_set_id
from .budget import eval_steps
from .report import BASELINE_CONSTANT, BASELINE_TRUE, _write_json
from .runs import _Run


def _evaluate(pred_dir: Path, data_root: Path, test_split: Path) -> dict[str, Any]:
    """kitti-eval, with the moving/static rows wherever the data has moving-object masks."""
    return kitti_eval(pred_dir, data_root, test_split, regions_root(data_root, test_split))


def _eval_checkpoint(ckpt: Path, data_root: Path, test_split: Path, scratch: Path) -> dict[str, Any]:
    pred = scratch / "pred"
    if pred.exists():
        shutil.rmtree(pred)
    predict_split(ckpt, data_root, test_split, pred, device="cpu")
    return _evaluate(pred, data_root, test_split)


def _evaluate_run(
    run: _Run,
    final_step: int,
    eval_every: int,
    data_root: Path,
    test_split: Path,
    threads: int,
    minutes: float | None = None,
) -> dict[str, Any]:
    """Score every evaluated step's checkpoint of a run that ended at ``final_step``; write and return
    ``metrics.json`` (with the test set it was scored on, ``_test_set_id``, and per checkpoint its
    step and the run's training seconds then, read from the checkpoint).

    A run evaluated before (without region rows) keeps its earlier report for the steps whose
    checkpoint was pruned after that evaluation; the kept checkpoints (the final one always) are
    scored again. ``regions`` records whether the final step has region rows.
    """
    before = _read_json(run.metrics_path) if run.metrics_path.is_file() else {}
    previous = before.get("steps", {})
    previous_seconds = {str(c["step"]): c["train_seconds"] for c in before.get("checkpoints", [])}
    reports: dict[str, Any] = {}
    seconds: dict[str, float | None] = {}
    with tempfile.TemporaryDirectory(prefix=".eval-", dir=run.run_dir) as scratch:
        for step in eval_steps(final_step, eval_every):
            ckpt = run.checkpoint(step)
            if ckpt.is_file():
                reports[str(step)] = _eval_checkpoint(ckpt, data_root, test_split, Path(scratch))
                seconds[str(step)] = load_checkpoint_file(ckpt).get("train_seconds")
            elif str(step) in previous:
                reports[str(step)] = previous[str(step)]
                seconds[str(step)] = previous_seconds.get(str(step))
            else:
                raise FileNotFoundError(
                    f"{run.run_dir}: checkpoint {ckpt.name} is missing; delete the run folder to retrain it"
                )
    final_seconds = seconds[str(final_step)]
    with_regions = "regions" in reports[str(final_step)]
    metrics = {
        "variant": run.variant,
        "seed": run.seed,
        "config": run.cfg.to_dict(),
        "git_commit": git_commit(),
        "minutes": minutes,
        "final_step": final_step,
        "steps": reports,
        "checkpoints": [{"step": int(k), "train_seconds": v} for k, v in seconds.items()],
        "regions": with_regions,
        "train_seconds": final_seconds,
        "seconds_per_step": final_seconds / final_step if final_seconds is not None and final_step else None,
        "torch_threads": threads,
        # The study folder holds runs/<variant>/seed<N>.
        "test_set": _test_set_id(run.run_dir.parents[2], data_root, test_split),
    }
    _write_json(run.metrics_path, metrics)
    return metrics


# --------------------------------------------------------------------------------- held-out split
def _heldout_id(heldout: tuple[Path, Path]) -> dict[str, Any]:
    """What a cached held-out report was made from (a report without region rows is stale once
    the held-out data has moving-object masks)."""
    return {"root": str(heldout[0]), "split": str(heldout[1]), "regions": regions_root(*heldout) is not None}


def _evaluate_heldout(run: _Run, final_step: int, heldout: tuple[Path, Path]) -> dict[str, Any]:
    """The run's final checkpoint on the held-out split, cached in ``heldout.json`` (per split)."""
    path, want = run.run_dir / "heldout.json", _heldout_id(heldout)
    if path.is_file():
        saved = _read_json(path)
        if saved.get("split") == want and saved.get("step") == final_step:
            return saved["report"]
    ckpt = run.checkpoint(final_step)
    if not ckpt.is_file():
        raise FileNotFoundError(
            f"{run.run_dir}: the final checkpoint {ckpt.name}, needed for the held-out split, is missing"
        )
    with tempfile.TemporaryDirectory(prefix=".heldout-", dir=run.run_dir) as scratch:
        report = _eval_checkpoint(ckpt, heldout[0], heldout[1], Path(scratch))
    _write_json(path, {"split": want, "step": final_step, "report": report})
    return report


def _heldout_baselines(out: Path, heldout: tuple[Path, Path], pred_like_ckpt: Path) -> dict[str, Any]:
    """The constant depth on the held-out split, cached in ``heldout_baselines.json``."""
    path, want = out / "heldout_baselines.json", _heldout_id(heldout)
    if path.is_file():
        saved = _read_json(path)
        if saved.get("split") == want:
            return saved["baselines"]
    result = _baseline_reports(out, heldout[0], heldout[1], pred_like_ckpt, true_depth=False)
    _write_json(path, {"split": want, "baselines": result})
    return result


# --------------------------------------------------------------------------------- baselines
def _baseline_reports(
    out: Path, data_root: Path, split: Path, pred_like_ckpt: Path, true_depth: bool
) -> dict[str, Any]:
    """kitti-eval of a constant depth (of the predictions' shape) and, if asked and present, the true depth."""

    result: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix=".baselines-", dir=out) as scratch:
        s = Path(scratch)
        predict_split(pred_like_ckpt, data_root, split, s / "pred", device="cpu")
        write_constant(s / "pred", s / "constant")
        result[BASELINE_CONSTANT] = _evaluate(s / "constant", data_root, split)
        if true_depth and write_true_depth(data_root, split, s / "true"):
            result[BASELINE_TRUE] = _evaluate(s / "true", data_root, split)
    return result


def _baselines(
    out: Path, data_root: Path, test_split: Path, data_id: dict[str, Any], pred_like_ckpt: Path | None
) -> dict[str, Any] | None:
    """Constant depth and true depth on the test split, cached in ``baselines.json``."""
    path = out / "baselines.json"
    if path.is_file():
        saved = _read_json(path)
        if saved.get("data") == data_id:
            return saved["baselines"]
    if pred_like_ckpt is None:
        return None
    result = _baseline_reports(out, data_root, test_split, pred_like_ckpt, true_depth=True)
    _write_json(path, {"data": data_id, "baselines": result})
    return result
