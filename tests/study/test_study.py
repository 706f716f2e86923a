"""``sfmdepth study``: the ablation harness end to end at a toy size, resume, and bad arguments.

One small study (``cpu-tiny``, 2 variants × 1 seed, 4 steps evaluated every 2, on a 2-drive × 12-frame
synthetic set) is run once through the CLI and shared by the tests marked slow (about 45 s in
all on one thread); the argument tests are fast.
"""

from __future__ import annotations

import csv
import json
import shutil
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from sfmdepth import cli, predict, study, train

warpcore_kitti = pytest.importorskip("warpcore.kitti", reason="kitti-eval Python module not built")

VARIANTS = ("full", "no-translation")
STEPS, EVAL_EVERY = 4, 2
SYNTH = {"seed": 0, "num_drives": 2, "frames_per_drive": 12}  # test lines: frames 5 and 10 of drive 2


def _argv(out: Path, *extra: str) -> list[str]:
    return [
        "study",
        "--out",
        str(out),
        "--variants",
        ",".join(VARIANTS),
        "--seeds",
        "0",
        "--steps",
        str(STEPS),
        "--eval-every",
        str(EVAL_EVERY),
        "--preset",
        "cpu-tiny",
        "--synth-drives",
        str(SYNTH["num_drives"]),
        "--synth-frames",
        str(SYNTH["frames_per_drive"]),
        "--threads",
        "1",
        "--no-progress",
        *extra,
    ]


def _run_study(out: Path, variants=VARIANTS, **kw) -> dict:
    return study.run_study(
        out,
        list(variants),
        [0],
        STEPS,
        EVAL_EVERY,
        preset="cpu-tiny",
        synth=dict(SYNTH),
        threads=1,
        progress=False,
        **kw,
    )


@pytest.fixture(autouse=True)
def _one_thread(one_torch_thread):
    yield


@pytest.fixture(scope="module")
def study_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("study") / "s"
    old = torch.get_num_threads()
    try:
        assert cli.main(_argv(out)) == 0
    finally:
        torch.set_num_threads(old)
    yield out
    shutil.rmtree(out / "runs", ignore_errors=True)  # ~190 MB per checkpoint: do not leave them in /tmp


def _mtimes(out: Path) -> dict[str, int]:
    return {str(p.relative_to(out)): p.stat().st_mtime_ns for p in sorted(out.glob("runs/*/*/checkpoints/*.pt"))}


@pytest.mark.slow
def test_report_files(study_dir):
    doc = json.loads((study_dir / "study.json").read_text())
    assert doc["complete"] and doc["runs_done"] == doc["runs_total"] == 2
    assert list(doc["variants"]) == list(VARIANTS)
    assert doc["eval_steps"] == [0, 2, 4]
    assert doc["command"].startswith("sfmdepth study --out ")
    assert doc["git_commit"]
    assert doc["data"]["n_test"] == 2 and doc["data"]["synth"] == {**study.DEFAULT_SYNTH, **SYNTH}
    assert set(doc["baselines"]) == {study.BASELINE_CONSTANT, study.BASELINE_TRUE}
    assert doc["baselines"][study.BASELINE_TRUE]["abs_rel"] < 0.05
    for v in doc["variants"].values():
        assert v["n_seeds"] == 1 and v["seeds"] == [0]
        for step in ("0", "2", "4"):
            for k in study.METRICS:
                s = v["steps"][step][k]
                assert s["values"] == [s["mean"]] and s["std"] is None
    # The untrained net depends on the seed only: both variants start from the same step-0 score.
    a, b = (doc["variants"][n]["steps"]["0"]["abs_rel"]["mean"] for n in VARIANTS)
    assert a == b

    rows = list(csv.DictReader((study_dir / "study.csv").read_text().splitlines()))
    assert [(r["variant"], r["seed"], r["step"]) for r in rows] == [
        (v, "0", s) for v in VARIANTS for s in ("0", "2", "4")
    ]
    assert all(float(r["seconds_per_step"]) > 0 for r in rows)

    # Region rows: the synthetic set has moving-object masks (sfmdepth synth), so every report
    # carries the moving/static metrics and the table, CSV and JSON show them.
    for v in doc["variants"].values():
        for k in ("moving/abs_rel", "static/abs_rel", "moving/pred_over_gt"):
            assert k in v["steps"]["4"], k
    assert "moving/abs_rel" in rows[0] and all(float(r["moving/abs_rel"]) > 0 for r in rows)

    md = (study_dir / "study.md").read_text()
    assert "| variant | seeds | AbsRel |" in md and "AbsRel at every evaluated step" in md
    assert "## Moving objects" in md and "moving pred/true" in md
    # Every evaluated step (a study's budgets) shows the regions too, from the same JSON values.
    per_step = md.split("## Moving-pixel AbsRel at every evaluated step", 1)[1].split("## ", 1)[0]
    first = doc["variants"][VARIANTS[0]]["steps"]
    want = " | ".join(f"{first[s]['moving/abs_rel']['mean']:.4f} ± n/a" for s in ("0", "2", "4"))
    assert f"| {VARIANTS[0]} | {want} |" in per_step
    assert "## Static-pixel AbsRel at every evaluated step" in md
    for name in (*VARIANTS, study.BASELINE_CONSTANT, study.BASELINE_TRUE):
        assert name in md
    assert "sample standard deviation" in md and doc["command"] in md and doc["git_commit"] in md
    assert (study_dir / "study.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.slow
def test_runs_match_independent_evaluation(study_dir, tmp_path):
    doc = json.loads((study_dir / "study.json").read_text())
    rows = list(csv.DictReader((study_dir / "study.csv").read_text().splitlines()))
    data = study_dir / "data"
    for variant in VARIANTS:
        run = study_dir / "runs" / variant / "seed0"
        m = json.loads((run / "metrics.json").read_text())
        assert m["variant"] == variant and m["seed"] == 0
        assert sorted(m["steps"], key=int) == ["0", "2", "4"]
        assert m["config"]["steps"] == STEPS and m["config"]["checkpoint_every"] == EVAL_EVERY
        assert m["config"]["translation"] == (variant != "no-translation")
        assert m["torch_threads"] == 1 and m["seconds_per_step"] > 0 and m["git_commit"]
        # Only last.pt and the final checkpoint are kept after evaluation.
        assert sorted(p.name for p in (run / "checkpoints").iterdir()) == ["last.pt", "step_0000004.pt"]
        # Re-evaluate the final checkpoint here, independently of the study.
        pred = tmp_path / variant
        predict.predict_split(
            run / "checkpoints" / "step_0000004.pt", data, data / "test_files.txt", pred, device="cpu"
        )
        # The synthetic data has moving-object masks: the study scores moving/static pixels too.
        report = warpcore_kitti.evaluate(pred, data, split=data / "test_files.txt", pred_kind="depth", regions=data)
        assert m["steps"]["4"] == report  # the whole kitti-eval report is kept
        assert m["regions"] is True
        row = next(r for r in rows if r["variant"] == variant and r["step"] == "4")
        for k in study.METRICS:
            assert doc["variants"][variant]["steps"]["4"][k]["values"] == [report[k]]
            assert float(row[k]) == report[k]


@pytest.mark.slow
def test_second_invocation_does_not_retrain(study_dir, monkeypatch):
    before = _mtimes(study_dir)
    metrics_before = {v: (study_dir / "runs" / v / "seed0" / "metrics.json").stat().st_mtime_ns for v in VARIANTS}

    def no_trainer(*a, **k):
        raise AssertionError("a finished run was retrained")

    monkeypatch.setattr(train, "Trainer", no_trainer)
    t0 = time.perf_counter()
    assert cli.main(_argv(study_dir)) == 0
    assert time.perf_counter() - t0 < 10
    assert _mtimes(study_dir) == before
    assert {
        v: (study_dir / "runs" / v / "seed0" / "metrics.json").stat().st_mtime_ns for v in VARIANTS
    } == metrics_before


@pytest.mark.slow
def test_heldout_split_scores_finished_runs_without_retraining(study_dir, tmp_path, monkeypatch):
    # A held-out split added to the finished study: two frames of training drive 1 (a split the
    # study does not test on). Each run's report must be kitti-eval's report of its final
    # checkpoint on those frames, computed here independently, and no run is retrained.
    data = study_dir / "data"
    drive = next(line.split()[0] for line in (data / "train_files.txt").read_text().splitlines())
    split = tmp_path / "heldout.txt"
    split.write_text(f"{drive} 0000000004 l\n{drive} 0000000007 l\n")
    before = _mtimes(study_dir)

    def no_trainer(*a, **k):
        raise AssertionError("a finished run was retrained")

    monkeypatch.setattr(train, "Trainer", no_trainer)
    assert cli.main(_argv(study_dir, "--heldout-split", str(split))) == 0
    assert _mtimes(study_dir) == before
    doc = json.loads((study_dir / "study.json").read_text())
    ho = doc["heldout"]
    assert ho["split"] == str(split.resolve()) and ho["root"] == str(data.resolve()) and ho["n_test"] == 2
    for variant in VARIANTS:
        run = study_dir / "runs" / variant / "seed0"
        pred = tmp_path / variant
        predict.predict_split(run / "checkpoints" / "step_0000004.pt", data, split, pred, device="cpu")
        # The held-out frames have moving-object masks too: region rows as on the test split.
        report = warpcore_kitti.evaluate(pred, data, split=split, pred_kind="depth", regions=data)
        assert json.loads((run / "heldout.json").read_text())["report"] == report
        for k in study.METRICS:
            assert ho["variants"][variant]["metrics"][k]["values"] == [report[k]]
        # The test split's numbers are untouched by the held-out split.
        assert doc["variants"][variant]["steps"]["4"]["abs_rel"]["values"] == [
            json.loads((run / "metrics.json").read_text())["steps"]["4"]["abs_rel"]
        ]
    # The constant depth: ones of the prediction's shape, median-scaled by kitti-eval.
    const = tmp_path / "const"
    const.mkdir()
    for f in sorted((tmp_path / VARIANTS[0]).glob("*.npy")):
        np.save(const / f.name, np.ones_like(np.load(f)))
    want = warpcore_kitti.evaluate(const, data, split=split, pred_kind="depth", regions=data)
    assert ho["baselines"][study.BASELINE_CONSTANT] == want
    md = (study_dir / "study.md").read_text()
    assert "## Held-out split" in md and f"{ho['variants'][VARIANTS[0]]['metrics']['abs_rel']['mean']:.4f}" in md
    # Asked again, the cached reports are reused.
    stamps = {v: (study_dir / "runs" / v / "seed0" / "heldout.json").stat().st_mtime_ns for v in VARIANTS}
    assert cli.main(_argv(study_dir, "--heldout-split", str(split))) == 0
    assert {v: (study_dir / "runs" / v / "seed0" / "heldout.json").stat().st_mtime_ns for v in VARIANTS} == stamps


@pytest.mark.slow
def test_changed_config_is_an_error_naming_the_run(study_dir, capsys):
    assert cli.main(_argv(study_dir, "--set", "lr=0.001")) == 2
    err = capsys.readouterr().err
    assert "sfmdepth study: error:" in err
    assert str(study_dir.resolve() / "runs" / "full" / "seed0") in err and "lr" in err


@pytest.mark.slow
def test_interrupted_run_resumes_exactly(study_dir, tmp_path, monkeypatch):
    # A new study of one variant on a copy of the data (not re-rendered); Ctrl-C after the
    # first chunk (steps 1-2), then the same call again: it continues from last.pt and ends with
    # the numbers of the uninterrupted run.
    out = tmp_path / "s"
    shutil.copytree(study_dir / "data", out / "data")
    data_mtime = (out / "data" / "train_files.txt").stat().st_mtime_ns
    real_train = train.Trainer.train
    calls = []

    def interrupt_second_chunk(self, steps=None):
        calls.append(self.step)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real_train(self, steps)

    monkeypatch.setattr(train.Trainer, "train", interrupt_second_chunk)
    with pytest.raises(KeyboardInterrupt):
        _run_study(out, ["full"], keep_checkpoints=True)
    ckpts = out / "runs" / "full" / "seed0" / "checkpoints"
    assert sorted(p.name for p in ckpts.iterdir()) == ["last.pt", "step_0000000.pt", "step_0000002.pt"]
    assert not (out / "runs" / "full" / "seed0" / "metrics.json").exists()
    kept = {p.name: p.stat().st_mtime_ns for p in ckpts.glob("step_*.pt")}
    resumed_at = []

    def record(self, steps=None):
        resumed_at.append(self.step)
        return real_train(self, steps)

    monkeypatch.setattr(train.Trainer, "train", record)
    doc = _run_study(out, ["full"], keep_checkpoints=True)
    assert doc["complete"]
    assert resumed_at == [2]  # one chunk, from the step of last.pt
    assert (out / "data" / "train_files.txt").stat().st_mtime_ns == data_mtime
    assert {p.name: p.stat().st_mtime_ns for p in ckpts.glob("step_*.pt") if p.name in kept} == kept
    assert (ckpts / "step_0000004.pt").is_file()
    resumed = json.loads((out / "runs" / "full" / "seed0" / "metrics.json").read_text())
    original = json.loads((study_dir / "runs" / "full" / "seed0" / "metrics.json").read_text())
    for step in ("0", "2", "4"):
        for k in study.METRICS:
            assert resumed["steps"][step][k] == pytest.approx(original["steps"][step][k], rel=1e-6), (step, k)
    shutil.rmtree(out / "runs")


def test_unknown_variant_names_the_known_ones(tmp_path, capsys):
    out = tmp_path / "s"
    assert cli.main(["study", "--out", str(out), "--variants", "full,nope"]) == 2
    err = capsys.readouterr().err
    assert "unknown variant 'nope'" in err
    for name in study.VARIANTS:
        assert name in err
    assert not out.exists()
    with pytest.raises(ValueError, match="known variants: full, no-forward"):
        study.parse_variant("nope")


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--steps", "5", "--eval-every", "2"], "must be a divisor of steps"),
        (["--set", "nonsense=1"], "unknown config key 'nonsense'"),
        (["--set", "steps=3"], "set by the study itself"),
        (["--variants", "x:seed=3"], "set by the study itself"),
        (["--variants", "full:lr=0.1"], "reuses the name of the built-in variant"),
        (["--variants", "full,full"], "given twice"),
        (["--data", "somewhere"], "--data needs both --train-split and --test-split"),
        (["--train-split", "a.txt"], "need --data"),
        (["--variants", "x:reduction=median"], "reduction must be one of"),
        (["--heldout-data", "somewhere"], "--heldout-data needs --heldout-split"),
        (["--heldout-split", "no/such/split.txt"], "held-out split file"),
    ],
)
def test_bad_arguments_exit_2(tmp_path, capsys, argv, message):
    assert cli.main(["study", "--out", str(tmp_path / "s"), *argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith("sfmdepth study: error:") and message in err


def test_ad_hoc_variants_parse():
    assert study.parse_variant("lr3:lr=0.003") == ("lr3", {"lr": 0.003})
    assert study.parse_variant("x:forward=false;reduction=avg;z_temperature=null") == (
        "x",
        {"forward": False, "reduction": "avg", "z_temperature": None},
    )
    assert study.parse_variant("no-forward") == ("no-forward", {"forward": False})
    assert study.split_list("full,b:betas=[0.9,0.99];lr=0.001, avg") == ["full", "b:betas=[0.9,0.99];lr=0.001", "avg"]
    assert study.parse_variant("b:betas=[0.9,0.99]") == ("b", {"betas": [0.9, 0.99]})
    assert study.parse_overrides(["lr=0.001", "width-mult=0.5", "encoder=resnet18"]) == {
        "lr": 0.001,
        "width_mult": 0.5,
        "encoder": "resnet18",
    }
    with pytest.raises(ValueError, match="expected key=value"):
        study.parse_variant("x:lr")
    # VARIANTS is a plain dict: a new entry is usable by name at once.
    study.VARIANTS["tmp-test"] = {"lr": 0.01}
    try:
        assert study.resolve_variants(["tmp-test", "y:lr=0.1"]) == {"tmp-test": {"lr": 0.01}, "y": {"lr": 0.1}}
    finally:
        del study.VARIANTS["tmp-test"]


@pytest.mark.slow
def test_runs_scored_without_regions_are_scored_again_not_retrained(study_dir, monkeypatch):
    # A study evaluated before its data had moving-object masks (or before kitti-eval had
    # regions): strip the region rows from one run's metrics.json. The next invocation scores the
    # kept checkpoint (the final one) again with regions, keeps the earlier report of the steps
    # whose checkpoints were pruned, and retrains nothing. (On the shared study itself: a study
    # folder cannot be copied, its configs name its own path; this leaves it as it found it.)
    out = study_dir
    path = out / "runs" / VARIANTS[0] / "seed0" / "metrics.json"
    m = json.loads(path.read_text())
    for rep in m["steps"].values():
        rep.pop("regions")
    m["regions"] = False
    path.write_text(json.dumps(m))
    before = _mtimes(out)

    def no_trainer(*a, **k):
        raise AssertionError("a finished run was retrained")

    monkeypatch.setattr(train, "Trainer", no_trainer)
    assert cli.main(_argv(out)) == 0
    assert _mtimes(out) == before
    again = json.loads(path.read_text())
    assert again["regions"] is True and "regions" in again["steps"][str(STEPS)]
    assert all("regions" not in again["steps"][s] for s in ("0", "2"))  # pruned: the old reports stay
    assert again["steps"]["0"] == m["steps"]["0"]
    doc = json.loads((out / "study.json").read_text())
    assert "moving/abs_rel" in doc["variants"][VARIANTS[0]]["steps"][str(STEPS)]
    assert "moving/abs_rel" not in doc["variants"][VARIANTS[0]]["steps"]["0"]
