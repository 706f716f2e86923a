"""``sfmdepth study``: an ablation harness — a grid of variants × seeds, evaluated with kitti-eval.

One call trains every (variant, seed) run on one dataset to its budget (``steps``, ``minutes`` of
training or both: :mod:`.budget`), evaluates each run's checkpoints at step 0 (the untrained net),
``eval_every``, 2·``eval_every``, … and the step it ended at with ``kitti-eval`` (the single source
of the protocol), and writes a report into the study folder::

    DIR/data/                       the synthetic set (without --data), rendered once
    DIR/runs/<variant>/seed<s>/     a training run (config.json, budget.json, checkpoints/, tb/) +
                                    metrics.json (after evaluation only last.pt and the final
                                    step_*.pt are kept unless keep_checkpoints)
    DIR/baselines.json              constant depth and true depth (when the data has it), once
    DIR/study.json|csv|md|png       the report, refreshed after every finished run (study.png:
    DIR/minutes.png                 AbsRel against steps; minutes.png: against training minutes)
    DIR/runs/<variant>/seed<s>/heldout.json, DIR/heldout_baselines.json
                                    with a held-out split: the final checkpoint of every run and
                                    the constant depth scored on frames the study neither trains
                                    nor tunes on (e.g. another drive); added to finished runs too

Everything resumes: a finished run (its ``metrics.json`` holds the final step and the same
config) is skipped, a partly trained run continues from ``checkpoints/last.pt`` (with the training
seconds it has spent), and a run folder made with a different config or budget is an error
(results are never silently mixed).

This module runs the grid; :mod:`.runs` trains one run (and says when it is done), :mod:`.scoring`
scores checkpoints, baselines and the held-out split with kitti-eval, :mod:`.folder` keeps the
study folder's identity (configs, the test set, the synthetic data), :mod:`.report` writes the
report.

Variants are :data:`VARIANTS` (name → ``TrainConfig`` overrides; add new ones there) or ad hoc on
the command line as ``name:key=value;key=value`` (values parsed as JSON, else kept as strings).
"""

from __future__ import annotations

import contextlib
import os
import sys
from pathlib import Path
from typing import Any, Sequence

import torch
from tqdm import tqdm

from .. import config
from ..demo import DEFAULT_STEPS
from ..evaluation import METRICS, regions_root
from ..files import lock_folder
from ..version import git_commit
from .folder import _check_test_set, _json_ready, _n_lines, _prepare_synth, _read_json, _test_set_id
from .budget import Budget
from .report import STD_NOTE, _heldout_summary, _write_report, run_rows, study_eval_steps, summarize
from .runs import StudyStopped, _prune_checkpoints, _Run, _run_state, _train_run  # noqa: F401 (StudyStopped re-exported)
from .scoring import _baselines, _evaluate_heldout, _evaluate_run, _heldout_baselines, _heldout_id
from .variants import DEFAULT_SEEDS, DEFAULT_SYNTH, DEFAULT_VARIANTS, RESERVED_KEYS, resolve_variants


# --------------------------------------------------------------------------------- the study
def run_study(
    out_dir: str | os.PathLike,
    variants: Sequence[str | tuple[str, dict[str, Any]]] = DEFAULT_VARIANTS,
    seeds: Sequence[int] = DEFAULT_SEEDS,
    steps: int | None = DEFAULT_STEPS,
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
    minutes: float | None = None,
    report_only: bool = False,
) -> dict[str, Any]:
    """Train and evaluate every (variant, seed); returns the content of ``study.json``.

    Args:
        out_dir: Study folder (created; an existing one is resumed).
        variants: Names in :data:`VARIANTS`, ad-hoc ``name:key=value;key=value`` specs, or
            ``(name, overrides)`` pairs.
        seeds: Training seeds (each run's ``cfg.seed``).
        steps: Training steps per run (None: unbounded, with ``minutes``).
        eval_every: Steps between evaluated checkpoints; must divide ``steps`` (None: ``steps / 4``
            when 4 divides ``steps``, else ``steps``; required with ``minutes`` alone).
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
        minutes: Training minutes per run (its steps' own time, ``Trainer.train_seconds``: not the
            evaluation, not the checkpoint writes); with ``steps`` a run stops at whichever comes
            first. Such a run does not repeat step for step on another machine (:mod:`.budget`).
        report_only: Train and score no run: write the report of the runs already finished (the
            baselines and a held-out split are scored if the report lacks them).
    """

    out = Path(out_dir).resolve()
    chosen = resolve_variants(variants)
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ValueError("no seeds given")
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"seeds must be distinct; got {seeds}")
    budget = Budget.from_options(steps, minutes, eval_every)
    eval_every = budget.eval_every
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
                    steps=budget.cap,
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
            if budget.steps is None and cfg.lr_schedule != "constant":
                raise ValueError(
                    f"variant {name!r}: the {cfg.lr_schedule} schedule's length is --steps; a --minutes study "
                    "without --steps has none (give --steps too, or train each budget as its own study)"
                )
            runs.append(_Run(name, seed, cfg, out / "runs" / name / f"seed{seed}"))
    if report_only and not (test_path.is_file() and (out / "runs").is_dir()):
        raise FileNotFoundError(f"--report-only: {out} holds no study (no runs/ or no test split)")
    out.mkdir(parents=True, exist_ok=True)
    # The study folder is locked for the whole study: a second study on it (the same command
    # twice) would train the same runs and delete the other's checkpoint temporaries.
    held = contextlib.ExitStack()
    held.enter_context(lock_folder(out, "sfmdepth study"))
    try:
        _check_test_set(out, runs, _test_set_id(out, data_root, test_path))
        # A synthetic set not rendered yet has no finished runs either: nothing to re-evaluate.
        with_regions = test_path.is_file() and regions_root(data_root, test_path) is not None
        states = [_run_state(r, out, budget.cap, eval_every, with_regions, budget.minutes) for r in runs]
    except BaseException:
        held.close()
        raise

    old_threads = torch.get_num_threads()
    if threads:
        torch.set_num_threads(threads)
    try:
        if data is None:
            if not report_only:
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
        finals: dict[Path, int] = {}  # run folder -> the step its training ended at

        def add_heldout(run: _Run) -> None:
            nonlocal heldout_base
            if heldout is None:
                return
            final = finals[run.run_dir]
            heldout_reports[run.variant].append((run.seed, _evaluate_heldout(run, final, heldout)))
            if heldout_base is None:
                heldout_base = _heldout_baselines(out, heldout, run.checkpoint(final))

        def report() -> dict[str, Any]:
            summary = summarize(metrics, chosen)
            done = sum(len(v) for v in metrics.values())
            doc = {
                "complete": done == len(runs),
                "runs_done": done,
                "runs_total": len(runs),
                "metrics": list(METRICS),
                "std": STD_NOTE,
                "preset": preset,
                "steps": budget.steps,
                "minutes": budget.minutes,
                "budget": budget.describe(),
                "reproducible_steps": budget.minutes is None,
                "eval_every": eval_every,
                "eval_steps": study_eval_steps(summary),
                "runs": run_rows(metrics),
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
                f"steps={steps}, minutes={minutes}, eval_every={eval_every}, preset={preset!r})",
                "git_commit": git_commit(),
            }
            _write_report(out, doc, metrics)
            return doc

        initial = sum(done for _, done in states)
        bar = tqdm(
            total=None if budget.steps is None else len(runs) * budget.steps,
            initial=initial,
            desc="study",
            unit="step",
            dynamic_ncols=True,
            disable=not progress or report_only,
            mininterval=1.0,
            file=sys.stderr,
        )
        try:
            for run, (state, done) in zip(runs, states):
                if state == "done":
                    finals[run.run_dir] = done
                    metrics[run.variant].append(_read_json(run.metrics_path))
                    add_heldout(run)
                    continue
                if report_only:
                    continue
                bar.set_postfix_str(f"{run.variant} seed {run.seed}", refresh=False)
                final = done if state == "trained" else _train_run(run, budget, bar)
                finals[run.run_dir] = final
                metrics[run.variant].append(
                    _evaluate_run(run, final, eval_every, data_root, test_path, n_threads, budget.minutes)
                )
                if not keep_checkpoints:
                    _prune_checkpoints(run, final)
                add_heldout(run)
                if baselines is None:
                    baselines = _baselines(out, data_root, test_path, data_id, run.checkpoint(final))
                report()
        finally:
            bar.close()
        if baselines is None and finals:
            first = next(r for r in runs if r.run_dir in finals)
            baselines = _baselines(out, data_root, test_path, data_id, first.checkpoint(finals[first.run_dir]))
        return report()
    finally:
        torch.set_num_threads(old_threads)
        held.close()
