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

import contextlib
import dataclasses
import hashlib
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Sequence

import torch
from tqdm import tqdm


from .. import config, train
from ..config import TrainConfig
from ..data import synth as synth_mod
from ..demo import DEFAULT_STEPS
from ..evaluation import (
    METRICS,
    kitti_eval,
    regions_root,
    write_constant,
    write_true_depth,
)
from ..files import lock_folder
from ..predict import predict_split
from ..train import CHECKPOINT_DIR, LAST_CHECKPOINT, load_checkpoint_file
from ..version import git_commit
from .report import (
    BASELINE_CONSTANT,
    BASELINE_TRUE,
    STD_NOTE,
    _expected_steps,
    _stats_of_reports,
    _write_json,
    _write_report,
    summarize,
)
from .variants import DEFAULT_SEEDS, DEFAULT_SYNTH, DEFAULT_VARIANTS, RESERVED_KEYS, resolve_variants

_SYNTH_MARKER = ".sfmdepth-study-synth.json"
_STUDY_TOKEN = "$STUDY"


class StudyStopped(Exception):
    """A signal stopped a training run (its ``last.pt`` is written); ``rc`` is the exit code."""

    def __init__(self, rc: int, run_dir: Path) -> None:
        super().__init__(f"stopped during {run_dir} (exit code {rc}); run the same command again to resume")
        self.rc = rc
        self.run_dir = run_dir


# --------------------------------------------------------------------------------- helpers


def _json_ready(d: Any) -> Any:
    return json.loads(json.dumps(d))


def _comparable(cfg: dict[str, Any], out: Path) -> dict[str, Any]:
    """A config dict for comparison: keys missing from an older file at their defaults (as
    ``TrainConfig.from_dict`` reads it), paths inside the study folder relative (a moved study still matches)."""

    cfg = _json_ready(TrainConfig.from_dict(cfg).to_dict())
    for key in ("data", "split"):
        value = cfg.get(key)
        if value:
            try:
                cfg[key] = f"{_STUDY_TOKEN}/{Path(value).resolve().relative_to(out).as_posix()}"
            except ValueError:
                pass
    return cfg


#: Config fields the study sets from its own options: a difference there is named by the option
#: the user types, not by the internal field (``checkpoint_every`` is ``--eval-every``).
_OPTION_OF_FIELD = {"checkpoint_every": "--eval-every", "steps": "--steps", "data": "--data", "split": "--train-split"}


def _config_difference(saved: dict[str, Any], now: dict[str, Any]) -> str:
    """Each field in which a saved config differs from this study's, as ``name <saved> there,
    <now> now`` (``--eval-every 2 there, 4 now``), sorted by name."""
    parts = []
    for k in sorted(set(saved) | set(now)):
        a, b = saved.get(k, "<absent>"), now.get(k, "<absent>")
        if a != b:
            parts.append(f"{_OPTION_OF_FIELD.get(k, k)} {json.dumps(a)} there, {json.dumps(b)} now")
    return "; ".join(parts)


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
    pred = scratch / "pred"
    if pred.exists():
        shutil.rmtree(pred)
    predict_split(ckpt, data_root, test_split, pred, device="cpu")
    return _evaluate(pred, data_root, test_split)


# --------------------------------------------------------------------------------- data
def _prepare_synth(out: Path, synth: dict[str, Any]) -> Path:
    """Render the synthetic set into ``out/data`` once; reuse a complete one with the same arguments."""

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

        return self.run_dir / CHECKPOINT_DIR / f"step_{step:07d}.pt"


def _run_state(run: _Run, out: Path, steps: int, eval_every: int, with_regions: bool) -> tuple[str, int]:
    """``("done" | "partial" | "new", steps already trained)``; raises when the folder holds another config.

    A run evaluated without region rows counts as trained but not evaluated when the study's test
    data has moving-object masks (``with_regions``).
    """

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
