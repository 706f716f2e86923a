"""``sfmdepth study``: an ablation harness — a grid of variants × seeds, evaluated with kitti-eval.

One call trains every (variant, seed) run on one dataset, evaluates each run's checkpoints at
step 0 (the untrained net), ``eval_every``, 2·``eval_every``, …, ``steps`` with ``kitti-eval``
(the single source of the protocol), and writes a report into the study folder::

    DIR/data/                       the synthetic set (without --data), rendered once
    DIR/runs/<variant>/seed<s>/     a training run (config.json, checkpoints/, tb/) + metrics.json
                                    (after evaluation only last.pt and the final step_*.pt are kept
                                    unless keep_checkpoints)
    DIR/baselines.json              constant depth and true depth (when the data has it), once
    DIR/study.json|csv|md|png       the report, refreshed after every finished run
    DIR/runs/<variant>/seed<s>/heldout.json, DIR/heldout_baselines.json
                                    with a held-out split: the final checkpoint of every run and
                                    the constant depth scored on frames the study neither trains
                                    nor tunes on (e.g. another drive); added to finished runs too

Everything resumes: a finished run (its ``metrics.json`` holds the final step and the same
config) is skipped, a partly trained run continues from ``checkpoints/last.pt``, and a run folder
made with a different config is an error (results are never silently mixed).

Variants are :data:`VARIANTS` (name → ``TrainConfig`` overrides; add new ones there) or ad hoc on
the command line as ``name:key=value;key=value`` (values parsed as JSON, else kept as strings).
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import dataclasses
import io
import json
import os
import shlex
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from .config import parse_overrides
from .demo import DEFAULT_DRIVES, DEFAULT_FRAMES, DEFAULT_STEPS, DEFAULT_TEXTURE_GRAIN
from .evaluation import (
    LABELS,
    METRICS,
    RATIO,
    REGION_KEYS,
    flat_metrics,
    kitti_eval,
    region_key,
    regions_root,
    write_constant,
    write_true_depth,
)
from .files import lock_folder, write_text_atomic
from .version import git_commit

# name -> TrainConfig overrides. Add a variant per new config option, e.g.
#     "tau-warmup": {"translation_warmup": 100},
VARIANTS: dict[str, dict[str, Any]] = {
    "full": {},
    "no-forward": {"forward": False},
    "no-translation": {"translation": False},
    "avg": {"reduction": "avg"},
    "no-forward-no-translation": {"forward": False, "translation": False},
    # Options beyond the paper (docs/recipes.md); each one changes one thing.
    "pose-scale-paper": {"pose_scale": 0.01},
    "pose-scale-0.1": {"pose_scale": 0.1},
    "automask": {"automask": True},
    "tau-warmup": {"translation_warmup": 100},
    "pose-width-1": {"pose_width": 1.0},
    "zero-head": {"disp_head_init": "zero"},
    "smooth-10": {"smooth_weight": 10.0},
    # Translation-field forms (docs/recipes.md "Moving objects"); on top of a preset without the
    # field (cpu-synth, cpu-real), each switches the field on in one form.
    "no-field": {"translation": False},
    "field-paper": {"translation": True},
    "field-additive": {"translation": True, "tau_form": "additive"},
    "field-sqrt": {"translation": True, "tau_sparsity": "sqrt"},
    "field-group": {"translation": True, "tau_smoothness": "group"},
    "field-gate": {"translation": True, "tau_gate": True},
    "field-gate-detach": {"translation": True, "tau_gate": True, "tau_gate_detach": True},
    "field-gate-additive": {"translation": True, "tau_gate": True, "tau_form": "additive"},
    "field-li2020": {"translation": True, "tau_form": "additive", "tau_sparsity": "sqrt", "tau_smoothness": "group"},
    # Not an ablation: the same depth net trained on the true depth (docs/recipes.md "Supervised
    # ceiling"), what the data can teach at this budget.
    "supervised": {"supervision": "depth"},
}
# What a variant is, where its name does not say it (shown in study.md's variant list).
VARIANT_LABELS: dict[str, str] = {
    "supervised": "supervised ceiling (true depth, scale-invariant log loss)",
}
DEFAULT_VARIANTS = ("full", "no-forward", "no-translation", "avg")
DEFAULT_SEEDS = (0, 1, 2)
# The demo's synthetic set: 2 training drives + 1 test drive of 50 frames, seed 0, texture grain 4.
DEFAULT_SYNTH: dict[str, Any] = {
    "seed": 0,
    "num_drives": DEFAULT_DRIVES,
    "frames_per_drive": DEFAULT_FRAMES,
    "texture_grain": DEFAULT_TEXTURE_GRAIN,
}
# Config fields the study sets itself: a variant or --set must not change them.
RESERVED_KEYS = ("dataset", "data", "split", "steps", "seed", "checkpoint_every", "preset")
BASELINE_CONSTANT = "constant depth"
BASELINE_TRUE = "true depth (ceiling)"
STD_NOTE = "mean ± std over seeds; std is the sample standard deviation (ddof = 1), shown as n/a for a single seed"
_SYNTH_MARKER = ".sfmdepth-study-synth.json"
_STUDY_TOKEN = "$STUDY"


class StudyStopped(Exception):
    """A signal stopped a training run (its ``last.pt`` is written); ``rc`` is the exit code."""

    def __init__(self, rc: int, run_dir: Path) -> None:
        super().__init__(f"stopped during {run_dir} (exit code {rc}); run the same command again to resume")
        self.rc = rc
        self.run_dir = run_dir


# --------------------------------------------------------------------------------- arguments
def parse_variant(spec: str) -> tuple[str, dict[str, Any]]:
    """A variant name from :data:`VARIANTS`, or an ad-hoc ``name:key=value;key=value``.

    Returns:
        ``(name, overrides)``.
    """
    spec = spec.strip()
    name, sep, rest = spec.partition(":")
    name = name.strip()
    if not sep:
        if name not in VARIANTS:
            raise ValueError(
                f"unknown variant {name!r}; known variants: {', '.join(VARIANTS)} "
                f"(or define one ad hoc as name:key=value;key=value)"
            )
        return name, dict(VARIANTS[name])
    if not name or "/" in name or name.startswith("."):
        raise ValueError(f"bad ad-hoc variant name {name!r} in {spec!r} (it becomes a folder name)")
    if name in VARIANTS:
        raise ValueError(
            f"ad-hoc variant {spec!r} reuses the name of the built-in variant {name!r}; choose another name"
        )
    items = [s for s in rest.split(";") if s.strip()]
    if not items:
        raise ValueError(f"ad-hoc variant {spec!r} has no key=value overrides")
    return name, parse_overrides(items, what=f"variant {name!r}", reserved=RESERVED_KEYS)


def split_list(text: str) -> list[str]:
    """Split a comma-separated list, leaving commas inside brackets/braces/quotes alone."""
    parts: list[str] = []
    cur: list[str] = []
    depth, quote = 0, ""
    for ch in text:
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch in "[{(":
            depth += 1
        elif ch in "]})":
            depth -= 1
        elif ch == "," and depth == 0:
            parts.append("".join(cur))
            cur = []
            continue
        cur.append(ch)
    parts.append("".join(cur))
    return [p.strip() for p in parts if p.strip()]


def resolve_variants(specs: Sequence[str | tuple[str, dict[str, Any]]]) -> dict[str, dict[str, Any]]:
    """Names / ad-hoc specs / ``(name, overrides)`` pairs -> ordered ``{name: overrides}``."""
    out: dict[str, dict[str, Any]] = {}
    for spec in specs:
        name, overrides = (spec[0], dict(spec[1])) if isinstance(spec, tuple) else parse_variant(spec)
        if name in out:
            raise ValueError(f"variant {name!r} is given twice")
        bad = sorted(set(overrides) & set(RESERVED_KEYS))
        if bad:
            raise ValueError(f"variant {name!r} overrides {bad}, which the study sets itself")
        out[name] = overrides
    if not out:
        raise ValueError("no variants given")
    return out


# --------------------------------------------------------------------------------- helpers


def _json_ready(d: Any) -> Any:
    return json.loads(json.dumps(d))


def _comparable(cfg: dict[str, Any], out: Path) -> dict[str, Any]:
    """A config dict for comparison: keys missing from an older file at their defaults (as
    ``TrainConfig.from_dict`` reads it), paths inside the study folder relative (a moved study still matches)."""
    from .config import TrainConfig

    cfg = _json_ready(TrainConfig.from_dict(cfg).to_dict())
    for key in ("data", "split"):
        value = cfg.get(key)
        if value:
            try:
                cfg[key] = f"{_STUDY_TOKEN}/{Path(value).resolve().relative_to(out).as_posix()}"
            except ValueError:
                pass
    return cfg


def _config_difference(a: dict[str, Any], b: dict[str, Any]) -> list[str]:
    return sorted(k for k in set(a) | set(b) if a.get(k, "<absent>") != b.get(k, "<absent>"))


def _write_json(path: Path, obj: Any) -> None:
    write_text_atomic(path, json.dumps(obj, indent=1) + "\n")


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"cannot read {path}: {exc}") from exc


def _test_set_id(out: Path, data_root: Path, test_split: Path) -> dict[str, Any] | None:
    """What a run is scored on: part of the study's identity (a re-run with another test split
    must not put runs and baselines scored on different frames in one table). Paths inside the
    study folder are kept relative to it (a moved study is the same study); None while the split
    does not exist (a synthetic set not rendered yet)."""
    import hashlib

    if not test_split.is_file():
        return None

    def where(path: Path) -> str:
        try:
            return f"{_STUDY_TOKEN}/{path.resolve().relative_to(out).as_posix()}"
        except ValueError:
            return str(path)

    sha = hashlib.sha256(test_split.read_bytes()).hexdigest()
    return {"root": where(data_root), "split": where(test_split), "sha256": sha, "n_test": _n_lines(test_split)}


def _check_test_set(out: Path, runs: Sequence["_Run"], test_set: dict[str, Any] | None) -> None:
    """Refuse a study folder whose report or runs were scored on another test set (a report
    written before the identity was recorded is compared by its number of test lines)."""
    if test_set is None:
        return
    saved: list[tuple[Path, Any]] = []
    if (out / "study.json").is_file():
        data = _read_json(out / "study.json").get("data") or {}
        have = data.get("test_set") or {"split": data.get("test_split"), "n_test": data.get("n_test")}
        saved.append((out / "study.json", have))
    saved += [(r.metrics_path, _read_json(r.metrics_path).get("test_set")) for r in runs if r.metrics_path.is_file()]
    for path, have in saved:
        keys = ("root", "split", "sha256") if have and "sha256" in have else ("n_test",)
        if have and any(have.get(k) is not None and have[k] != test_set[k] for k in keys):
            raise ValueError(
                f"{out} was scored on another test set ({path.name}: {have.get('split')}, "
                f"{have.get('n_test')} lines); this study asks for {test_set['split']} of {test_set['root']} "
                f"({test_set['n_test']} lines). The test set is part of a study: use another --out"
            )


def _n_lines(path: Path) -> int:
    return sum(1 for line in path.read_text().splitlines() if line.strip())


def _evaluate(pred_dir: Path, data_root: Path, test_split: Path) -> dict[str, Any]:
    """kitti-eval, with the moving/static rows wherever the data has moving-object masks."""
    return kitti_eval(pred_dir, data_root, test_split, regions_root(data_root, test_split))


def _eval_checkpoint(ckpt: Path, data_root: Path, test_split: Path, scratch: Path) -> dict[str, Any]:
    from .predict import predict_split

    pred = scratch / "pred"
    if pred.exists():
        shutil.rmtree(pred)
    predict_split(ckpt, data_root, test_split, pred, device="cpu")
    return _evaluate(pred, data_root, test_split)


# --------------------------------------------------------------------------------- data
def _prepare_synth(out: Path, synth: dict[str, Any]) -> Path:
    """Render the synthetic set into ``out/data`` once; reuse a complete one with the same arguments."""
    from .data import synth as synth_mod

    root = out / "data"
    marker = root / _SYNTH_MARKER
    if marker.is_file():
        saved = _read_json(marker)
        if saved != _json_ready(synth):
            raise ValueError(
                f"{root} was rendered with {saved}, this study asks for {_json_ready(synth)}; "
                f"use another --out or matching --synth-* options"
            )
        if (root / "train_files.txt").is_file() and (root / "test_files.txt").is_file():
            return root
    print(f"sfmdepth study: rendering a synthetic data set into {root}", file=sys.stderr, flush=True)
    # A folder without the marker is a render that did not finish: the generator overwrites it.
    synth_mod.synthesize(root, overwrite=True, **synth)
    _write_json(marker, _json_ready(synth))
    return root


# --------------------------------------------------------------------------------- one run
@dataclasses.dataclass
class _Run:
    variant: str
    seed: int
    cfg: Any  # TrainConfig
    run_dir: Path

    @property
    def metrics_path(self) -> Path:
        return self.run_dir / "metrics.json"

    def checkpoint(self, step: int) -> Path:
        """The numbered checkpoint of ``step`` (step 0 is the untrained net)."""
        from .train import CHECKPOINT_DIR

        return self.run_dir / CHECKPOINT_DIR / f"step_{step:07d}.pt"


def _expected_steps(steps: int, eval_every: int) -> list[int]:
    return list(range(0, steps + 1, eval_every))


def _run_state(run: _Run, out: Path, steps: int, eval_every: int, with_regions: bool) -> tuple[str, int]:
    """``("done" | "partial" | "new", steps already trained)``; raises when the folder holds another config.

    A run evaluated without region rows counts as trained but not evaluated when the study's test
    data has moving-object masks (``with_regions``).
    """
    from .train import CHECKPOINT_DIR, LAST_CHECKPOINT, load_checkpoint_file

    want = _comparable(run.cfg.to_dict(), out)

    def check(saved: dict[str, Any], what: str) -> None:
        try:
            have = _comparable(saved, out)
        except (ValueError, TypeError) as exc:
            raise ValueError(f"{run.run_dir}: cannot read the config of its {what}: {exc}") from exc
        if have != want:
            raise ValueError(
                f"{run.run_dir} holds a {what} with a different config (differs in "
                f"{_config_difference(have, want)}); use another --out or delete that folder"
            )

    if run.metrics_path.is_file():
        m = _read_json(run.metrics_path)
        check(m.get("config", {}), "metrics.json")
        if all(str(s) in m.get("steps", {}) for s in _expected_steps(steps, eval_every)):
            if m.get("regions", False) or not with_regions:
                return "done", steps
            # Evaluated before the data had moving-object masks (or before kitti-eval had
            # regions): trained, to be evaluated again from its checkpoints.
            return "partial", steps
    saved = run.run_dir / "config.json"
    if saved.is_file():
        check(_read_json(saved), "training run (config.json)")
    last = run.run_dir / CHECKPOINT_DIR / LAST_CHECKPOINT
    if last.is_file():
        return "partial", int(load_checkpoint_file(last)["step"])
    return "new", 0


def _train_run(run: _Run, steps: int, eval_every: int, bar: Any, done: int) -> dict[str, Any]:
    """Train (or continue from ``done`` steps) one run to ``steps``, updating ``bar`` per chunk; returns its timing."""
    from . import train

    timing_path = run.run_dir / "timing.json"
    timing = _read_json(timing_path) if timing_path.is_file() else {"train_seconds": 0.0, "steps_timed": 0}
    if done >= steps:  # trained, not yet evaluated
        return timing
    trainer = train.Trainer(run.cfg, run.run_dir, progress=False)
    last = run.run_dir / train.CHECKPOINT_DIR / train.LAST_CHECKPOINT
    if last.is_file():
        trainer.resume()
    else:
        trainer.save_checkpoint(f"step_{0:07d}.pt")  # the untrained net is step 0
        timing = {"train_seconds": 0.0, "steps_timed": 0}
    while trainer.step < steps:
        k = min(eval_every - trainer.step % eval_every, steps - trainer.step)
        before = trainer.step
        t0 = time.perf_counter()
        rc = trainer.train(steps=k)
        timing["train_seconds"] += time.perf_counter() - t0
        timing["steps_timed"] += trainer.step - before
        _write_json(timing_path, timing)
        if bar is not None:
            bar.update(trainer.step - before)
        if rc != 0:
            raise StudyStopped(rc, run.run_dir)
    return timing


def _evaluate_run(
    run: _Run, steps: int, eval_every: int, data_root: Path, test_split: Path, timing: dict[str, Any], threads: int
) -> dict[str, Any]:
    """Score every evaluated step's checkpoint; write and return ``metrics.json`` (with the test set it
    was scored on, ``_test_set_id``).

    A run evaluated before (without region rows) keeps its earlier report for the steps whose
    checkpoint was pruned after that evaluation; the kept checkpoints (the final one always) are
    scored again. ``regions`` records whether the final step has region rows.
    """
    previous = _read_json(run.metrics_path).get("steps", {}) if run.metrics_path.is_file() else {}
    reports: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix=".eval-", dir=run.run_dir) as scratch:
        for step in _expected_steps(steps, eval_every):
            ckpt = run.checkpoint(step)
            if ckpt.is_file():
                reports[str(step)] = _eval_checkpoint(ckpt, data_root, test_split, Path(scratch))
            elif str(step) in previous:
                reports[str(step)] = previous[str(step)]
            else:
                raise FileNotFoundError(
                    f"{run.run_dir}: checkpoint {ckpt.name} is missing; delete the run folder to retrain it"
                )
    n = timing.get("steps_timed", 0)
    with_regions = "regions" in reports[str(steps)]
    metrics = {
        "variant": run.variant,
        "seed": run.seed,
        "config": run.cfg.to_dict(),
        "git_commit": git_commit(),
        "steps": reports,
        "regions": with_regions,
        "train_seconds": timing.get("train_seconds", 0.0),
        "seconds_per_step": timing["train_seconds"] / n if n else None,
        "torch_threads": threads,
        # The study folder holds runs/<variant>/seed<N>.
        "test_set": _test_set_id(run.run_dir.parents[2], data_root, test_split),
    }
    _write_json(run.metrics_path, metrics)
    return metrics


def _prune_checkpoints(run: _Run, steps: int) -> None:
    """Delete the numbered checkpoints of an evaluated run except the final one (``last.pt`` stays)."""
    from .train import CHECKPOINT_DIR

    final = f"step_{steps:07d}.pt"
    for p in (run.run_dir / CHECKPOINT_DIR).glob("step_*.pt"):
        if p.name != final:
            p.unlink()


# --------------------------------------------------------------------------------- held-out split
def _heldout_id(heldout: tuple[Path, Path]) -> dict[str, Any]:
    """What a cached held-out report was made from (a report without region rows is stale once
    the held-out data has moving-object masks)."""
    return {"root": str(heldout[0]), "split": str(heldout[1]), "regions": regions_root(*heldout) is not None}


def _evaluate_heldout(run: _Run, steps: int, heldout: tuple[Path, Path]) -> dict[str, Any]:
    """The run's final checkpoint on the held-out split, cached in ``heldout.json`` (per split)."""
    path, want = run.run_dir / "heldout.json", _heldout_id(heldout)
    if path.is_file():
        saved = _read_json(path)
        if saved.get("split") == want and saved.get("step") == steps:
            return saved["report"]
    ckpt = run.checkpoint(steps)
    if not ckpt.is_file():
        raise FileNotFoundError(
            f"{run.run_dir}: the final checkpoint {ckpt.name}, needed for the held-out split, is missing"
        )
    with tempfile.TemporaryDirectory(prefix=".heldout-", dir=run.run_dir) as scratch:
        report = _eval_checkpoint(ckpt, heldout[0], heldout[1], Path(scratch))
    _write_json(path, {"split": want, "step": steps, "report": report})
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


def _heldout_summary(reports: dict[str, list[tuple[int, dict[str, Any]]]]) -> dict[str, Any]:
    """Per variant: seeds and the mean/std/min/max over seeds of every metric on the held-out split."""
    out: dict[str, Any] = {}
    for variant, runs in reports.items():
        if runs:
            runs = sorted(runs, key=lambda r: r[0])
            out[variant] = {
                "n_seeds": len(runs),
                "seeds": [seed for seed, _ in runs],
                "metrics": _stats_of_reports([rep for _, rep in runs]),
            }
    return out


# --------------------------------------------------------------------------------- baselines
def _baseline_reports(
    out: Path, data_root: Path, split: Path, pred_like_ckpt: Path, true_depth: bool
) -> dict[str, Any]:
    """kitti-eval of a constant depth (of the predictions' shape) and, if asked and present, the true depth."""
    from .predict import predict_split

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


# --------------------------------------------------------------------------------- report
def _stats(values: list[float]) -> dict[str, Any]:
    a = np.asarray(values, dtype=np.float64)
    return {
        "mean": float(a.mean()),
        "std": float(a.std(ddof=1)) if a.size >= 2 else None,
        "min": float(a.min()),
        "max": float(a.max()),
        "values": [float(v) for v in a],
    }


def _stats_of_reports(reports: list[dict[str, Any]]) -> dict[str, Any]:
    """mean/std/min/max over ``reports`` of the seven metrics and of every region metric that
    each report has (``evaluation.flat_metrics``)."""
    flats = [flat_metrics(r) for r in reports]
    keys = [k for k in (*METRICS, *REGION_KEYS) if all(k in f for f in flats)]
    return {k: _stats([f[k] for f in flats]) for k in keys}


def summarize(
    metrics: dict[str, list[dict[str, Any]]],
    steps: int,
    eval_every: int,
    overrides: dict[str, dict[str, Any]] | None = None,
) -> dict[str, Any]:
    """Per variant: seeds, and per step the mean/std/min/max and per-seed values of every metric.

    Args:
        metrics: variant -> the ``metrics.json`` documents of its finished runs.
        steps: Training steps of the runs.
        eval_every: Steps between evaluated checkpoints.
        overrides: variant -> its config overrides (recorded as given).
    """
    out: dict[str, Any] = {}
    for variant, runs in metrics.items():
        if not runs:
            continue
        runs = sorted(runs, key=lambda m: m["seed"])
        per_step = {}
        for step in _expected_steps(steps, eval_every):
            key = str(step)
            per_step[key] = _stats_of_reports([m["steps"][key] for m in runs])
        sps = [m["seconds_per_step"] for m in runs if m.get("seconds_per_step") is not None]
        out[variant] = {
            "n_seeds": len(runs),
            "seeds": [m["seed"] for m in runs],
            "overrides": (overrides or {}).get(variant),
            "seconds_per_step": _stats(sps) if sps else None,
            "steps": per_step,
        }
    return out


def _fmt(stat: dict[str, Any] | None, digits: int = 4) -> str:
    if stat is None:
        return "–"
    s = f"{stat['mean']:.{digits}f}"
    return s + (f" ± {stat['std']:.{digits}f}" if stat["std"] is not None else " ± n/a")


#: The columns of the study's moving-objects table.
_REGION_COLUMNS = (
    ("AbsRel", "abs_rel"),
    ("moving AbsRel", region_key("moving", "abs_rel")),
    ("static AbsRel", region_key("static", "abs_rel")),
    ("moving δ<1.25", region_key("moving", "a1")),
    ("static δ<1.25", region_key("static", "a1")),
    ("moving pred/true", region_key("moving", RATIO)),
)


def _region_markdown(doc: dict[str, Any], final: str) -> list[str]:
    """The moving-objects table (final step), when the reports have region rows."""
    key = region_key("moving", "abs_rel")
    if not any(key in v["steps"][final] for v in doc["variants"].values()):
        return []
    cols = ["variant", "seeds"] + [label for label, _ in _REGION_COLUMNS]
    lines = [
        "## Moving objects: the same checkpoints on the moving and on the static pixels",
        "",
        "| " + " | ".join(cols) + " |",
        "|" + "---|" * len(cols),
    ]
    for name, v in doc["variants"].items():
        stats = v["steps"][final]
        lines.append(
            "| " + " | ".join([name, str(v["n_seeds"])] + [_fmt(stats.get(k)) for _, k in _REGION_COLUMNS]) + " |"
        )
    for name, rep in (doc.get("baselines") or {}).items():
        flat = flat_metrics(rep)
        cells = [f"_{name}_", "–"] + [f"{flat[k]:.4f}" if k in flat else "–" for _, k in _REGION_COLUMNS]
        lines.append("| " + " | ".join(cells) + " |")
    any_report = next(iter((doc.get("baselines") or {}).values()), None)
    moving = (any_report or {}).get("regions", {}).get("moving", {})
    counted = (
        f" Moving pixels are in {moving['frames']} of {moving['frames'] + moving['frames_skipped']} test frames "
        f"({moving['pixels']} LiDAR pixels); a region's mean is over the frames that have it."
        if moving.get("frames") is not None
        else ""
    )
    lines += [
        "",
        "kitti-eval `--regions`: the per-frame median scale is taken once on all valid pixels and applied "
        "to both regions, so the rows compare with the whole-image table. pred/true: the mean over frames "
        "of the median of scaled prediction / truth on the moving pixels (> 1: too far, < 1: too near)." + counted,
        "",
    ]
    return lines


def _markdown(doc: dict[str, Any]) -> str:
    steps, final = doc["steps"], str(doc["steps"])
    cols = ["variant", "seeds"] + [LABELS[k] for k in METRICS]
    lines = [f"# sfmdepth study — kitti-eval after {steps} steps", ""]
    if not doc["complete"]:
        lines += [f"_In progress: {doc['runs_done']} of {doc['runs_total']} runs finished._", ""]
    lines += ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for name, v in doc["variants"].items():
        cells = [name, str(v["n_seeds"])] + [_fmt(v["steps"][final][k]) for k in METRICS]
        lines.append("| " + " | ".join(cells) + " |")
    for name, rep in (doc.get("baselines") or {}).items():
        cells = [f"_{name}_", "–"] + [f"{rep[k]:.4f}" for k in METRICS]
        lines.append("| " + " | ".join(cells) + " |")
    lines += [
        "",
        f"Values are {STD_NOTE}. AbsRel, SqRel, RMSE, RMSElog: lower is better; δ: higher is "
        f"better. kitti-eval with median scaling (`pred_kind=depth`) on {doc['data']['n_test']} test "
        f"frames; baselines (italic) are evaluated once on the same split.",
        "",
    ]
    lines += _region_markdown(doc, final)
    eval_steps = [str(s) for s in doc["eval_steps"]]
    lines += [
        "## AbsRel at every evaluated step",
        "",
        "| variant | " + " | ".join(f"step {s}" for s in eval_steps) + " |",
        "|" + "---|" * (len(eval_steps) + 1),
    ]
    for name, v in doc["variants"].items():
        lines.append(f"| {name} | " + " | ".join(_fmt(v["steps"][s]["abs_rel"]) for s in eval_steps) + " |")
    ho = doc.get("heldout")
    if ho:
        lines += [
            "",
            f"## Held-out split: the final checkpoint (step {steps}) on frames outside training and tuning",
            "",
            "| " + " | ".join(cols) + " |",
            "|" + "---|" * len(cols),
        ]
        for name, v in ho["variants"].items():
            cells = [name, str(v["n_seeds"])] + [_fmt(v["metrics"][k]) for k in METRICS]
            lines.append("| " + " | ".join(cells) + " |")
        for name, rep in (ho.get("baselines") or {}).items():
            cells = [f"_{name}_", "–"] + [f"{rep[k]:.4f}" for k in METRICS]
            lines.append("| " + " | ".join(cells) + " |")
        lines += ["", f"{ho['n_test']} frames: split `{ho['split']}` of `{ho['root']}`."]
    lines += ["", "## Variants", ""]
    for name, v in doc["variants"].items():
        sps = v.get("seconds_per_step")
        label = f" ({VARIANT_LABELS[name]})" if name in VARIANT_LABELS else ""
        lines.append(
            f"- `{name}`{label}: overrides `{json.dumps(v['overrides'])}`, seeds {v['seeds']}"
            + (f", {sps['mean']:.3f} s/step" if sps else "")
        )
    lines += [
        "",
        f"- preset `{doc['preset']}`, common overrides `{json.dumps(doc['overrides'])}`, "
        f"torch threads {doc['torch_threads']}",
        f"- data: {doc['data']['description']}",
        f"- command: `{doc['command']}`",
        f"- commit: `{doc['git_commit']}`",
        "",
    ]
    return "\n".join(lines)


def _csv(metrics: dict[str, list[dict[str, Any]]], steps: int, eval_every: int) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    reports = [rep for runs in metrics.values() for m in runs for rep in m["steps"].values()]
    region_cols = [k for k in REGION_KEYS if any(k in flat_metrics(r) for r in reports)]
    w.writerow(["variant", "seed", "step", *METRICS, *region_cols, "n_frames", "seconds_per_step"])
    for variant, runs in metrics.items():
        for m in sorted(runs, key=lambda m: m["seed"]):
            for step in _expected_steps(steps, eval_every):
                rep = m["steps"][str(step)]
                flat = flat_metrics(rep)
                sps = m.get("seconds_per_step")
                w.writerow(
                    [
                        variant,
                        m["seed"],
                        step,
                        *(repr(flat[k]) for k in METRICS),
                        *(repr(flat[k]) if k in flat else "" for k in region_cols),
                        rep.get("n_frames", ""),
                        "" if sps is None else repr(float(sps)),
                    ]
                )
    return buf.getvalue()


def _plot(doc: dict[str, Any], path: Path) -> bool:
    """AbsRel vs step per variant (mean, min–max band over seeds), baselines dashed; False without matplotlib."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as exc:
        print(f"sfmdepth study: no plot ({exc}); install matplotlib", file=sys.stderr)
        return False
    xs = doc["eval_steps"]
    moving = region_key("moving", "abs_rel")
    panels = [("abs_rel", "AbsRel (kitti-eval, lower is better)")]
    if all(moving in v["steps"][str(s)] for v in doc["variants"].values() for s in xs):
        panels.append((moving, "moving-pixel AbsRel"))
    fig, axes = plt.subplots(1, len(panels), figsize=(7 * len(panels), 4.5), dpi=120, squeeze=False)
    for ax, (key, ylabel) in zip(axes[0], panels):
        for name, v in doc["variants"].items():
            stats = [v["steps"][str(s)][key] for s in xs]
            mean = [s["mean"] for s in stats]
            (line,) = ax.plot(xs, mean, marker="o", ms=3, label=f"{name} (n={v['n_seeds']})")
            if v["n_seeds"] > 1:
                ax.fill_between(
                    xs, [s["min"] for s in stats], [s["max"] for s in stats], color=line.get_color(), alpha=0.2, lw=0
                )
        for i, (name, rep) in enumerate((doc.get("baselines") or {}).items()):
            flat = flat_metrics(rep)
            if key in flat:
                ax.axhline(flat[key], ls="--", lw=1, color=f"C{7 + i}", label=name)
        ax.set_xlabel("training step")
        ax.set_ylabel(ylabel)
        ax.set_title("mean over seeds; band: min–max over seeds", fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    from .files import write_atomic

    write_atomic(path, lambda f: f.write(buf.getvalue()))
    return True


def _write_report(
    out: Path, doc: dict[str, Any], metrics: dict[str, list[dict[str, Any]]], steps: int, eval_every: int
) -> None:
    _write_json(out / "study.json", doc)
    write_text_atomic(out / "study.csv", _csv(metrics, steps, eval_every))
    write_text_atomic(out / "study.md", _markdown(doc))
    if doc["variants"]:
        _plot(doc, out / "study.png")


# --------------------------------------------------------------------------------- the study
def run_study(
    out_dir: str | os.PathLike,
    variants: Sequence[str | tuple[str, dict[str, Any]]] = DEFAULT_VARIANTS,
    seeds: Sequence[int] = DEFAULT_SEEDS,
    steps: int = DEFAULT_STEPS,
    eval_every: int | None = None,
    preset: str = "cpu-small",
    data: str | os.PathLike | None = None,
    train_split: str | os.PathLike | None = None,
    test_split: str | os.PathLike | None = None,
    synth: dict[str, Any] | None = None,
    overrides: dict[str, Any] | None = None,
    threads: int = 0,
    progress: bool = True,
    command: str | None = None,
    keep_checkpoints: bool = False,
    heldout_split: str | os.PathLike | None = None,
    heldout_data: str | os.PathLike | None = None,
) -> dict[str, Any]:
    """Train and evaluate every (variant, seed); returns the content of ``study.json``.

    Args:
        out_dir: Study folder (created; an existing one is resumed).
        variants: Names in :data:`VARIANTS`, ad-hoc ``name:key=value;key=value`` specs, or
            ``(name, overrides)`` pairs.
        seeds: Training seeds (each run's ``cfg.seed``).
        steps: Training steps per run.
        eval_every: Steps between evaluated checkpoints; must divide ``steps`` (None: ``steps / 4``
            when 4 divides ``steps``, else ``steps``).
        preset: Training preset (``sfmdepth.config.PRESETS``).
        data: KITTI-layout root; None renders a synthetic set into ``out_dir/data``.
        train_split: Training split (required with ``data``).
        test_split: Test split (required with ``data``).
        synth: ``synthesize`` arguments without ``data`` (defaults: :data:`DEFAULT_SYNTH`; any
            other keyword of ``sfmdepth.data.synth.synthesize`` may be added, e.g. ``width``).
        overrides: Config overrides for every variant (applied after the variant's own).
        threads: ``torch.set_num_threads`` (0 = torch's default).
        progress: One tqdm bar (stderr) over the training steps of all runs.
        command: The command line, for the report.
        keep_checkpoints: Keep every numbered checkpoint of an evaluated run. By default only
            ``last.pt`` and the final ``step_<steps>.pt`` stay (a checkpoint holds the full-width
            ResNet encoder, its EMA and NAdam state: ~190 MB even for ``cpu-tiny``).
        heldout_split: A split scored with every run's final checkpoint and reported apart from
            the test split: frames the study neither trains on nor is tuned on (another drive).
            Added to finished runs without retraining.
        heldout_data: KITTI-layout root of ``heldout_split`` (default: the study's data root).
    """
    import torch
    from tqdm import tqdm

    from . import config

    out = Path(out_dir).resolve()
    chosen = resolve_variants(variants)
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ValueError("no seeds given")
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"seeds must be distinct; got {seeds}")
    if steps < 1:
        raise ValueError(f"steps must be >= 1; got {steps}")
    if eval_every is None:
        eval_every = steps // 4 if steps % 4 == 0 else steps
    if eval_every < 1 or steps % eval_every:
        raise ValueError(f"eval_every must be a divisor of steps ({steps}); got {eval_every}")
    if preset not in config.PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose from {sorted(config.PRESETS)}")
    common = dict(overrides or {})
    bad = sorted(set(common) & set(RESERVED_KEYS))
    if bad:
        raise ValueError(f"overrides {bad} are set by the study itself")

    if data is None:
        if train_split is not None or test_split is not None:
            raise ValueError("train_split / test_split need data (a KITTI-layout root)")
        synth_args = {**DEFAULT_SYNTH, **(synth or {})}
        data_root = out / "data"
        train_path, test_path = data_root / "train_files.txt", data_root / "test_files.txt"
    else:
        if synth:
            raise ValueError("synthetic-data options cannot be combined with data")
        if train_split is None or test_split is None:
            raise ValueError("with data (a KITTI-layout root) both train_split and test_split are required")
        data_root, train_path, test_path = (Path(p).resolve() for p in (data, train_split, test_split))
        if not data_root.is_dir():
            raise FileNotFoundError(f"data root {data_root} is not a folder")
        for p in (train_path, test_path):
            if not p.is_file():
                raise FileNotFoundError(f"split file {p} not found")

    heldout: tuple[Path, Path] | None = None
    if heldout_split is not None:
        ho_root = Path(heldout_data).resolve() if heldout_data is not None else data_root
        ho_split = Path(heldout_split).resolve()
        if not ho_split.is_file():
            raise FileNotFoundError(f"held-out split file {ho_split} not found")
        if heldout_data is not None and not ho_root.is_dir():
            raise FileNotFoundError(f"held-out data root {ho_root} is not a folder")
        heldout = (ho_root, ho_split)
    elif heldout_data is not None:
        raise ValueError("heldout_data needs heldout_split")

    # Every config is built (and validated) before any work.
    runs: list[_Run] = []
    for seed in seeds:  # seed-major: after the first pass every variant has one result
        for name, variant_overrides in chosen.items():
            merged = {**variant_overrides, **common}
            try:
                cfg = config.config_from_preset(
                    preset,
                    dataset="kitti",
                    data=str(data_root),
                    split=str(train_path),
                    steps=steps,
                    seed=seed,
                    device="cpu",
                    image_every=0,
                    checkpoint_every=eval_every,
                    **merged,
                )
            except TypeError as exc:
                raise ValueError(f"variant {name!r}: bad overrides {merged}: {exc}") from exc
            except ValueError as exc:
                raise ValueError(f"variant {name!r}: {exc}") from exc
            runs.append(_Run(name, seed, cfg, out / "runs" / name / f"seed{seed}"))
    out.mkdir(parents=True, exist_ok=True)
    # The study folder is locked for the whole study: a second study on it (the same command
    # twice) would train the same runs and delete the other's checkpoint temporaries.
    held = contextlib.ExitStack()
    held.enter_context(lock_folder(out, "sfmdepth study"))
    try:
        _check_test_set(out, runs, _test_set_id(out, data_root, test_path))
        # A synthetic set not rendered yet has no finished runs either: nothing to re-evaluate.
        with_regions = test_path.is_file() and regions_root(data_root, test_path) is not None
        states = [_run_state(r, out, steps, eval_every, with_regions) for r in runs]
    except BaseException:
        held.close()
        raise

    old_threads = torch.get_num_threads()
    if threads:
        torch.set_num_threads(threads)
    try:
        if data is None:
            _prepare_synth(out, synth_args)
            data_id = {"kind": "synthetic", "synth": _json_ready(synth_args)}
            description = (
                f"synthetic ({synth_args['num_drives']} drives × {synth_args['frames_per_drive']} frames, "
                f"seed {synth_args['seed']}"
                + (f", texture grain {synth_args['texture_grain']}" if synth_args.get("texture_grain") else "")
                + f") in {data_root}"
            )
        else:
            data_id = {
                "kind": "folder",
                "root": str(data_root),
                "train_split": str(train_path),
                "test_split": str(test_path),
            }
            description = f"{data_root}, train {train_path}, test {test_path}"
        # Baselines evaluated before the data had moving-object masks are evaluated again.
        data_id["regions"] = regions_root(data_root, test_path) is not None
        n_train, n_test = _n_lines(train_path), _n_lines(test_path)
        data_doc = {
            **data_id,
            "test_set": _test_set_id(out, data_root, test_path),
            "root": str(data_root),
            "train_split": str(train_path),
            "test_split": str(test_path),
            "n_train": n_train,
            "n_test": n_test,
            "description": f"{description}; {n_train} training and {n_test} test lines",
        }
        n_threads = torch.get_num_threads()

        metrics: dict[str, list[dict[str, Any]]] = {name: [] for name in chosen}
        baselines = _baselines(out, data_root, test_path, data_id, None)
        heldout_reports: dict[str, list[tuple[int, dict[str, Any]]]] = {name: [] for name in chosen}
        heldout_base: dict[str, Any] | None = None

        def add_heldout(run: _Run) -> None:
            nonlocal heldout_base
            if heldout is None:
                return
            heldout_reports[run.variant].append((run.seed, _evaluate_heldout(run, steps, heldout)))
            if heldout_base is None:
                heldout_base = _heldout_baselines(out, heldout, run.checkpoint(steps))

        def report() -> dict[str, Any]:
            summary = summarize(metrics, steps, eval_every, chosen)
            done = sum(len(v) for v in metrics.values())
            doc = {
                "complete": done == len(runs),
                "runs_done": done,
                "runs_total": len(runs),
                "metrics": list(METRICS),
                "std": STD_NOTE,
                "preset": preset,
                "steps": steps,
                "eval_every": eval_every,
                "eval_steps": _expected_steps(steps, eval_every),
                "seeds": seeds,
                "overrides": common,
                "torch_threads": n_threads,
                "variants": summary,
                "baselines": baselines,
                "data": data_doc,
                "heldout": None
                if heldout is None
                else {
                    **_heldout_id(heldout),
                    "n_test": _n_lines(heldout[1]),
                    "variants": _heldout_summary(heldout_reports),
                    "baselines": heldout_base,
                },
                "command": command
                or f"run_study({str(out)!r}, variants={list(chosen)}, seeds={seeds}, "
                f"steps={steps}, eval_every={eval_every}, preset={preset!r})",
                "git_commit": git_commit(),
            }
            _write_report(out, doc, metrics, steps, eval_every)
            return doc

        initial = sum(done for _, done in states)
        bar = tqdm(
            total=len(runs) * steps,
            initial=initial,
            desc="study",
            unit="step",
            dynamic_ncols=True,
            disable=not progress,
            mininterval=1.0,
            file=sys.stderr,
        )
        try:
            for run, (state, done) in zip(runs, states):
                if state == "done":
                    metrics[run.variant].append(_read_json(run.metrics_path))
                    add_heldout(run)
                    continue
                bar.set_postfix_str(f"{run.variant} seed {run.seed}", refresh=False)
                timing = _train_run(run, steps, eval_every, bar, done)
                metrics[run.variant].append(
                    _evaluate_run(run, steps, eval_every, data_root, test_path, timing, n_threads)
                )
                if not keep_checkpoints:
                    _prune_checkpoints(run, steps)
                add_heldout(run)
                if baselines is None:
                    baselines = _baselines(out, data_root, test_path, data_id, run.checkpoint(steps))
                report()
        finally:
            bar.close()
        if baselines is None:
            baselines = _baselines(out, data_root, test_path, data_id, runs[0].checkpoint(steps))
        return report()
    finally:
        torch.set_num_threads(old_threads)
        held.close()


# --------------------------------------------------------------------------------- command line
def add_arguments(p: argparse.ArgumentParser) -> None:
    """The ``sfmdepth study`` options."""
    from . import config

    p.add_argument("--out", required=True, help="study folder (an existing one is resumed)")
    p.add_argument(
        "--variants",
        action="append",
        default=None,
        metavar="LIST",
        help=f"comma-separated variants (repeatable): {', '.join(VARIANTS)}, or ad hoc "
        f"'name:key=value;key=value' (default: {','.join(DEFAULT_VARIANTS)})",
    )
    p.add_argument(
        "--seeds",
        default=",".join(map(str, DEFAULT_SEEDS)),
        help="comma-separated training seeds (default: %(default)s)",
    )
    p.add_argument("--steps", type=int, default=DEFAULT_STEPS, help="training steps per run (default: %(default)s)")
    p.add_argument(
        "--eval-every",
        type=int,
        default=None,
        help="steps between evaluated checkpoints, a divisor of --steps (default: steps/4 when "
        "4 divides steps, else steps); step 0 (untrained) is always evaluated",
    )
    p.add_argument("--preset", default="cpu-small", choices=sorted(config.PRESETS), help="training preset")
    g = p.add_argument_group("data (default: a synthetic set rendered into <out>/data)")
    g.add_argument("--data", help="KITTI-layout root (e.g. KITTI raw)")
    g.add_argument("--train-split", help="training split file (with --data)")
    g.add_argument("--test-split", help="test split file (with --data)")
    g.add_argument("--synth-drives", type=int, help=f"synthetic drives, the last is test (default {DEFAULT_DRIVES})")
    g.add_argument("--synth-frames", type=int, help=f"frames per synthetic drive (default {DEFAULT_FRAMES})")
    g.add_argument("--synth-seed", type=int, help="seed of the synthetic set (default 0)")
    g.add_argument(
        "--synth-texture-grain",
        type=float,
        help=f"fine texture grain of the synthetic world (sfmdepth synth --texture-grain; default {DEFAULT_TEXTURE_GRAIN})",
    )
    h = p.add_argument_group("held-out split (scored apart: frames the study neither trains nor is tuned on)")
    h.add_argument("--heldout-split", help="split file scored with every run's final checkpoint")
    h.add_argument("--heldout-data", help="KITTI-layout root of --heldout-split (default: the study's data)")
    p.add_argument("--threads", type=int, default=0, help="torch CPU threads (0 = torch's default)")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="config override for every variant (repeatable; value parsed as JSON, else a string)",
    )
    p.add_argument(
        "--keep-checkpoints",
        action="store_true",
        help="keep every numbered checkpoint (default: after evaluation only last.pt and the final "
        "step_<steps>.pt stay; each is ~190 MB)",
    )
    p.add_argument("--no-progress", action="store_true", help="no tqdm bar")


def run_from_args(args: argparse.Namespace) -> int:
    """The body of ``sfmdepth study``."""
    specs = [s for item in (args.variants or [",".join(DEFAULT_VARIANTS)]) for s in split_list(item)]
    try:
        seeds = [int(s) for s in split_list(args.seeds)]
    except ValueError as exc:
        raise ValueError(f"--seeds must be comma-separated integers; got {args.seeds!r}") from exc
    synth = {
        k: v
        for k, v in (
            ("num_drives", args.synth_drives),
            ("frames_per_drive", args.synth_frames),
            ("seed", args.synth_seed),
            ("texture_grain", args.synth_texture_grain),
        )
        if v is not None
    }
    if args.data is None and (args.train_split or args.test_split):
        raise ValueError("--train-split / --test-split need --data")
    if args.data is not None and synth:
        raise ValueError("--synth-* options cannot be combined with --data")
    if args.heldout_data is not None and args.heldout_split is None:
        raise ValueError("--heldout-data needs --heldout-split")
    if args.data is not None and not (args.train_split and args.test_split):
        raise ValueError("--data needs both --train-split and --test-split")
    argv = getattr(args, "argv", None)
    command = "sfmdepth " + shlex.join(argv) if argv is not None else None
    try:
        doc = run_study(
            args.out,
            specs,
            seeds,
            args.steps,
            args.eval_every,
            preset=args.preset,
            data=args.data,
            train_split=args.train_split,
            test_split=args.test_split,
            synth=synth or None,
            overrides=parse_overrides(args.overrides, reserved=RESERVED_KEYS),
            threads=args.threads,
            progress=not args.no_progress,
            command=command,
            keep_checkpoints=args.keep_checkpoints,
            heldout_split=args.heldout_split,
            heldout_data=args.heldout_data,
        )
    except StudyStopped as exc:
        print(f"sfmdepth study: {exc}", file=sys.stderr)
        return exc.rc
    out = Path(args.out)
    print((out / "study.md").read_text())
    print(f"wrote {out / 'study.md'}, study.json, study.csv" + (", study.png" if (out / "study.png").exists() else ""))
    return 0 if doc["complete"] else 1
