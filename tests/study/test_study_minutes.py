"""``sfmdepth study --minutes``: a budget of training minutes per run (issue 31 item 2).

The runs are ``cpu-tiny`` on the 2-drive × 12-frame synthetic set of the other study tests, with a
budget of 0.05 minutes (3 s; a step takes 0.1-0.4 s here) and a step cap of 1000 that is never
reached. What is asserted is the budget's logic, never a speed: no step starts once the run's
training seconds (``Trainer.train_seconds``, persisted in its checkpoints) reach the budget, so the
recorded seconds end within one step of it; a resumed run continues with the seconds it had spent.
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import time
from pathlib import Path

import pytest
import torch

from sfmdepth import cli, study, train
from sfmdepth.checkpoint import load_checkpoint_file
from sfmdepth.study.budget import MINUTES_NOTE, eval_steps
from sfmdepth.study.plots import minutes_curves

warpcore_kitti = pytest.importorskip("warpcore.kitti", reason="kitti-eval Python module not built")

SYNTH = {"seed": 0, "num_drives": 2, "frames_per_drive": 12}
MINUTES, CAP, EVAL_EVERY = 0.05, 1000, 4
RESUME_MINUTES = 0.1
BUDGET_S = 60.0 * MINUTES
VARIANTS = ("full", "no-translation")


@pytest.fixture(autouse=True)
def _one_thread(one_torch_thread):
    yield


def _run_study(out: Path, variants=VARIANTS, seeds=(0, 1), **kw) -> dict:
    kw = {"steps": CAP, "minutes": MINUTES, "eval_every": EVAL_EVERY, **kw}
    return study.run_study(
        out, list(variants), list(seeds), preset="cpu-tiny", synth=dict(SYNTH), threads=1, progress=False, **kw
    )


def _step_entries(monkeypatch) -> list[tuple[int, float]]:
    """Record (step, the trainer's training seconds) as each training step starts."""
    entries: list[tuple[int, float]] = []
    real = train.Trainer.train_step

    def recorded(self, batch):
        entries.append((self.step, self.train_seconds))
        return real(self, batch)

    monkeypatch.setattr(train.Trainer, "train_step", recorded)
    return entries


def _metrics(out: Path, variant: str, seed: int) -> dict:
    return json.loads((out / "runs" / variant / f"seed{seed}" / "metrics.json").read_text())


@pytest.fixture(scope="module")
def minutes_study(tmp_path_factory) -> tuple[Path, dict, dict]:
    """2 variants × 2 seeds at 0.05 minutes; also the (step, seconds) at each step's start, per run."""
    out = tmp_path_factory.mktemp("minutes") / "s"
    mp = pytest.MonkeyPatch()
    entries = _step_entries(mp)
    per_run: dict[tuple[str, int], list[tuple[int, float]]] = {}
    real_train_run = study.runs._train_run

    def split_by_run(run, budget, bar):
        start = len(entries)
        final = real_train_run(run, budget, bar)
        per_run[(run.variant, run.seed)] = entries[start:]
        return final

    mp.setattr(study.runner, "_train_run", split_by_run)
    old = torch.get_num_threads()
    try:
        doc = _run_study(out)
    finally:
        mp.undo()
        torch.set_num_threads(old)
    yield out, doc, per_run
    shutil.rmtree(out / "runs", ignore_errors=True)  # ~190 MB per checkpoint


@pytest.mark.slow
def test_a_minutes_budget_stops_each_run_within_one_step_of_it(minutes_study):
    out, doc, per_run = minutes_study
    for (variant, seed), entries in per_run.items():
        m = _metrics(out, variant, seed)
        final, seconds = m["final_step"], m["train_seconds"]
        assert 0 < final < CAP
        assert [s for s, _ in entries] == list(range(final))  # every step once, from 0
        # The last step started with budget left; the run's seconds are that start plus its own time.
        last_start = entries[-1][1]
        last_step_s = seconds - last_start
        assert (
            last_start
            < BUDGET_S
            <= seconds + max(b - a for (_, a), (_, b) in zip(entries, [*entries[1:], (final, seconds)]))
        )
        assert seconds <= BUDGET_S + last_step_s
        # The evaluated checkpoints: every EVAL_EVERY steps and the step the budget ended at, each
        # with the run's seconds when it was written (0 for the untrained net), as recorded in
        # the checkpoint itself (the final one is kept).
        assert [c["step"] for c in m["checkpoints"]] == eval_steps(final, EVAL_EVERY)
        assert sorted(m["steps"], key=int) == [str(s) for s in eval_steps(final, EVAL_EVERY)]
        at = {c["step"]: c["train_seconds"] for c in m["checkpoints"]}
        assert at[0] == 0.0 and all(at[a] < at[b] for a, b in zip(sorted(at), sorted(at)[1:]))
        assert at[final] == seconds
        kept = load_checkpoint_file(out / "runs" / variant / f"seed{seed}" / "checkpoints" / f"step_{final:07d}.pt")
        assert kept["step"] == final and kept["train_seconds"] == seconds
        assert m["minutes"] == MINUTES and m["seconds_per_step"] == pytest.approx(seconds / final)


@pytest.mark.slow
def test_the_report_gives_each_runs_steps_and_training_time(minutes_study):
    out, doc, _ = minutes_study
    assert doc["complete"] and doc["minutes"] == MINUTES and doc["steps"] == CAP
    assert doc["reproducible_steps"] is False
    assert doc["budget"] == f"{MINUTES:g} training minutes or {CAP} steps, whichever came first"
    assert json.loads((out / "study.json").read_text()) == doc
    rows = {(r["variant"], r["seed"]): r for r in doc["runs"]}
    assert set(rows) == {(v, s) for v in VARIANTS for s in (0, 1)}
    for (variant, seed), r in rows.items():
        m = _metrics(out, variant, seed)
        assert r["steps"] == m["final_step"] and r["train_seconds"] == m["train_seconds"]
    # Each variant's table row is over its seeds' final checkpoints (different steps per seed).
    for variant in VARIANTS:
        finals = [_metrics(out, variant, s) for s in (0, 1)]
        v = doc["variants"][variant]
        assert v["final"]["abs_rel"]["values"] == [m["steps"][str(m["final_step"])]["abs_rel"] for m in finals]
        assert v["final_steps"]["values"] == [float(m["final_step"]) for m in finals]
        # The per-step statistics hold the steps both seeds reached.
        assert set(v["steps"]) == set.intersection(*(set(m["steps"]) for m in finals))
    md = (out / "study.md").read_text()
    assert md.startswith(f"# sfmdepth study — kitti-eval after {doc['budget']}")
    assert MINUTES_NOTE.format(minutes=MINUTES) in md
    table = md.split("## Training time per run", 1)[1].split("## ", 1)[0]
    for (variant, seed), r in rows.items():
        assert (
            f"| {variant} | {seed} | {r['steps']} | {r['train_seconds']:.1f} | {r['seconds_per_step']:.3f} |" in table
        )
    # The CSV: one row per evaluated checkpoint, with the run's seconds then.
    csv_rows = list(csv.DictReader((out / "study.csv").read_text().splitlines()))
    for row in csv_rows:
        m = _metrics(out, row["variant"], int(row["seed"]))
        at = {c["step"]: c["train_seconds"] for c in m["checkpoints"]}
        assert float(row["train_seconds"]) == at[int(row["step"])]
    assert len(csv_rows) == sum(len(_metrics(out, v, s)["checkpoints"]) for v in VARIANTS for s in (0, 1))


@pytest.mark.slow
def test_minutes_plot_has_one_line_per_variant_on_common_minutes(minutes_study):
    out, doc, _ = minutes_study
    assert (out / "minutes.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    metrics = {v: [_metrics(out, v, s) for s in (0, 1)] for v in VARIANTS}
    curves = minutes_curves(metrics)
    # The synthetic set has moving-object masks: all three panels.
    assert list(curves) == ["abs_rel", "moving/abs_rel", "static/abs_rel"]
    for per_variant in curves.values():
        assert list(per_variant) == list(VARIANTS)
        for variant, c in per_variant.items():
            seconds = [[ck["train_seconds"] for ck in m["checkpoints"]] for m in metrics[variant]]
            # The grid: the seeds' checkpoint minutes up to the shortest seed's end, from 0.
            end = min(s[-1] for s in seconds) / 60.0
            assert c["minutes"] == sorted({t / 60.0 for s in seconds for t in s if t / 60.0 <= end})
            assert c["n_seeds"] == 2 and len(c["mean"]) == len(c["std"]) == len(c["minutes"])
    # At 0 minutes every seed is its untrained net: the mean is the step-0 mean.
    for variant in VARIANTS:
        assert curves["abs_rel"][variant]["mean"][0] == pytest.approx(
            doc["variants"][variant]["steps"]["0"]["abs_rel"]["mean"]
        )


def test_minutes_curves_interpolate_each_seed_onto_the_common_grid():
    # Two seeds with checkpoints at different minutes: seed 0 at 0, 1, 3 min, seed 1 at 0, 2, 4 min
    # (AbsRel falling linearly between). The grid is {0, 1, 2, 3} (seed 1's 4 lies past seed 0's
    # end); seed 0 at 2 min is halfway between 0.6 and 0.2, seed 1 at 1 and 3 min halfway too.
    def run(seed, points):
        return {
            "seed": seed,
            # A kitti-eval report without region rows; v stands for every metric.
            "steps": {str(i): {k: v for k in study.METRICS} for i, (_, v) in enumerate(points)},
            "checkpoints": [{"step": i, "train_seconds": 60.0 * t} for i, (t, _) in enumerate(points)],
        }

    metrics = {"a": [run(0, [(0, 1.0), (1, 0.6), (3, 0.2)]), run(1, [(0, 1.0), (2, 0.5), (4, 0.3)])]}
    c = minutes_curves(metrics)["abs_rel"]["a"]
    assert c["minutes"] == [0.0, 1.0, 2.0, 3.0]
    seed0, seed1 = [1.0, 0.6, 0.4, 0.2], [1.0, 0.75, 0.5, 0.4]
    assert c["mean"] == pytest.approx([(a + b) / 2 for a, b in zip(seed0, seed1)])
    assert c["std"] == pytest.approx([abs(a - b) / 2**0.5 for a, b in zip(seed0, seed1)])  # ddof = 1
    # No region rows, no region panels; a run without recorded seconds leaves its variant out.
    assert list(minutes_curves(metrics)) == ["abs_rel"]
    metrics["a"][1]["checkpoints"][1]["train_seconds"] = None
    assert minutes_curves(metrics) == {}


@pytest.mark.slow
def test_an_interrupted_minutes_run_resumes_with_the_seconds_it_spent(minutes_study, tmp_path, monkeypatch):
    # SIGINT during the 6th step (the trainer finishes it, writes last.pt and stops: exit 130), then
    # the same study again: the run continues from last.pt with the seconds it had spent, and the
    # first chunk's deadline is what the budget has left, not a fresh budget.
    # A budget of 6 s here: 6 steps of 0.1-0.4 s fit in it with time left.
    out, budget_s = tmp_path / "s", 60.0 * RESUME_MINUTES
    shutil.copytree(minutes_study[0] / "data", out / "data")
    real_step = train.Trainer.train_step

    def interrupt(self, batch):
        if self.step == 5:
            os.kill(os.getpid(), signal.SIGINT)
        return real_step(self, batch)

    monkeypatch.setattr(train.Trainer, "train_step", interrupt)
    with pytest.raises(study.StudyStopped) as info:
        _run_study(out, ["full"], [0], minutes=RESUME_MINUTES)
    assert info.value.rc == 128 + signal.SIGINT
    last = load_checkpoint_file(out / "runs" / "full" / "seed0" / "checkpoints" / "last.pt")
    assert last["step"] == 6 and 0 < last["train_seconds"] < budget_s

    monkeypatch.setattr(train.Trainer, "train_step", real_step)
    entries = _step_entries(monkeypatch)
    real_train = train.Trainer.train
    calls = []

    def record(self, steps=None, deadline=None, **kw):
        calls.append((self.step, self.train_seconds, deadline - time.monotonic()))
        return real_train(self, steps, deadline=deadline, **kw)

    monkeypatch.setattr(train.Trainer, "train", record)
    doc = _run_study(out, ["full"], [0], minutes=RESUME_MINUTES)
    assert doc["complete"]
    step, spent, left = calls[0]
    assert (step, spent) == (6, last["train_seconds"])
    assert left <= budget_s - spent
    m = _metrics(out, "full", 0)
    assert entries[0] == (6, last["train_seconds"]) and [s for s, _ in entries] == list(range(6, m["final_step"]))
    assert entries[-1][1] < budget_s <= m["train_seconds"] + max(b - a for (_, a), (_, b) in zip(entries, entries[1:]))
    assert [c["step"] for c in m["checkpoints"]] == eval_steps(m["final_step"], EVAL_EVERY)
    # The budget is part of the run: another --minutes on its folder is refused by name.
    with pytest.raises(ValueError, match=r"--minutes 0.1 there, 0.2 now"):
        _run_study(out, ["full"], [0], minutes=0.2)
    shutil.rmtree(out / "runs")


@pytest.mark.slow
def test_steps_come_first_when_they_run_out_before_the_minutes(minutes_study, tmp_path):
    out = tmp_path / "s"
    shutil.copytree(minutes_study[0] / "data", out / "data")
    doc = _run_study(out, ["full"], [0], steps=2, minutes=10.0, eval_every=2)
    m = _metrics(out, "full", 0)
    assert m["final_step"] == 2 and m["train_seconds"] < 600.0
    assert doc["budget"] == "10 training minutes or 2 steps, whichever came first"
    # --report-only rewrites the report from the finished run, training nothing.
    (out / "minutes.png").unlink()
    again = study.run_study(
        out, ["full"], [0], 2, 2, preset="cpu-tiny", synth=dict(SYNTH), minutes=10.0, report_only=True, progress=False
    )
    assert again["runs"] == doc["runs"] and (out / "minutes.png").is_file()
    shutil.rmtree(out / "runs")


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--minutes", "1"], "--minutes without --steps needs --eval-every"),
        (["--minutes", "0", "--eval-every", "2"], "minutes must be > 0"),
        (["--minutes", "1", "--eval-every", "2", "--set", "lr_schedule=cosine"], "schedule's length is --steps"),
        (["--report-only"], "holds no study"),
    ],
)
def test_bad_minutes_arguments_exit_2(tmp_path, capsys, argv, message):
    assert cli.main(["study", "--out", str(tmp_path / "s"), "--preset", "cpu-tiny", *argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith("sfmdepth study: error:") and message in err
    assert not (tmp_path / "s").exists()
