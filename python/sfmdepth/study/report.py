"""The study's report: statistics over seeds, ``study.md``, ``study.csv`` and the figures of
:mod:`.plots` (``study.png``, ``minutes.png``), written by :func:`sfmdepth.study.runner.run_study`
after every finished run."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path
from typing import Any

import numpy as np

from ..evaluation import (
    LABELS,
    METRICS,
    RATIO,
    REGION_KEYS,
    flat_metrics,
    region_key,
)
from ..files import write_text_atomic
from .budget import MINUTES_NOTE
from .plots import plot_minutes, plot_steps
from .variants import VARIANT_LABELS

BASELINE_CONSTANT = "constant depth"
BASELINE_TRUE = "true depth (ceiling)"
STD_NOTE = "mean ± std over seeds; std is the sample standard deviation (ddof = 1), shown as n/a for a single seed"


def _write_json(path: Path, obj: Any) -> None:
    write_text_atomic(path, json.dumps(obj, indent=1) + "\n")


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


def _final_step(m: dict[str, Any]) -> int:
    """The step a run's training ended at (``metrics.json`` before minutes budgets: its last step)."""
    return int(m.get("final_step", max(int(k) for k in m["steps"])))


def summarize(
    metrics: dict[str, list[dict[str, Any]]], overrides: dict[str, dict[str, Any]] | None = None
) -> dict[str, Any]:
    """Per variant: seeds, per evaluated step the mean/std/min/max and per-seed values of every
    metric, and the same at each run's final checkpoint (``final``; under a minutes budget the seeds
    end at different steps, so ``steps`` holds only the steps every seed reached).

    Args:
        metrics: variant -> the ``metrics.json`` documents of its finished runs.
        overrides: variant -> its config overrides (recorded as given).
    """
    out: dict[str, Any] = {}
    for variant, runs in metrics.items():
        if not runs:
            continue
        runs = sorted(runs, key=lambda m: m["seed"])
        common = set.intersection(*(set(m["steps"]) for m in runs))
        per_step = {key: _stats_of_reports([m["steps"][key] for m in runs]) for key in sorted(common, key=int)}
        sps = [m["seconds_per_step"] for m in runs if m.get("seconds_per_step") is not None]
        seconds = [m["train_seconds"] for m in runs if m.get("train_seconds") is not None]
        out[variant] = {
            "n_seeds": len(runs),
            "seeds": [m["seed"] for m in runs],
            "overrides": (overrides or {}).get(variant),
            "seconds_per_step": _stats(sps) if sps else None,
            "final_steps": _stats([float(_final_step(m)) for m in runs]),
            "train_seconds": _stats(seconds) if len(seconds) == len(runs) else None,
            "final": _stats_of_reports([m["steps"][str(_final_step(m))] for m in runs]),
            "steps": per_step,
        }
    return out


def study_eval_steps(summary: dict[str, Any]) -> list[int]:
    """The evaluated steps of the report's per-step tables: every step some variant's seeds all reached."""
    return sorted({int(k) for v in summary.values() for k in v["steps"]})


def run_rows(metrics: dict[str, list[dict[str, Any]]]) -> list[dict[str, Any]]:
    """Per run: variant, seed, the step it ended at, its training seconds (its steps' own time) and
    per evaluated checkpoint its step and the training seconds then."""
    return [
        {
            "variant": variant,
            "seed": m["seed"],
            "steps": _final_step(m),
            "train_seconds": m.get("train_seconds"),
            "seconds_per_step": m.get("seconds_per_step"),
            "checkpoints": m.get("checkpoints"),
        }
        for variant, runs in metrics.items()
        for m in sorted(runs, key=lambda m: m["seed"])
    ]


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


def _region_markdown(doc: dict[str, Any]) -> list[str]:
    """The moving-objects table (each run's final checkpoint), when the reports have region rows."""
    key = region_key("moving", "abs_rel")
    if not any(key in v["final"] for v in doc["variants"].values()):
        return []
    cols = ["variant", "seeds"] + [label for label, _ in _REGION_COLUMNS]
    lines = [
        "## Moving objects: the same checkpoints on the moving and on the static pixels",
        "",
        "| " + " | ".join(cols) + " |",
        "|" + "---|" * len(cols),
    ]
    for name, v in doc["variants"].items():
        stats = v["final"]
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


#: The per-step tables: whole image always, the regions when every report has them.
_PER_STEP = (
    ("AbsRel", "abs_rel"),
    ("Moving-pixel AbsRel", region_key("moving", "abs_rel")),
    ("Static-pixel AbsRel", region_key("static", "abs_rel")),
)


def _per_step_markdown(doc: dict[str, Any]) -> list[str]:
    """One table per metric of ``_PER_STEP``: variants × evaluated steps (a study's budgets)."""
    eval_steps = [str(s) for s in doc["eval_steps"]]
    lines: list[str] = []
    for title, key in _PER_STEP:
        # A step some variant's seeds did not all reach (a minutes budget) is a "–" cell.
        if not all(key in v["steps"][s] for v in doc["variants"].values() for s in eval_steps if s in v["steps"]):
            continue
        lines += [
            f"## {title} at every evaluated step",
            "",
            "| variant | " + " | ".join(f"step {s}" for s in eval_steps) + " |",
            "|" + "---|" * (len(eval_steps) + 1),
        ]
        for name, v in doc["variants"].items():
            lines.append(f"| {name} | " + " | ".join(_fmt(v["steps"].get(s, {}).get(key)) for s in eval_steps) + " |")
        lines.append("")
    return lines[:-1]


def _runs_markdown(doc: dict[str, Any]) -> list[str]:
    """Per run: the step its training ended at and its training time (its steps' own time, without
    evaluation and checkpoint writes)."""
    lines = [
        "",
        "## Training time per run",
        "",
        "| variant | seed | steps | training seconds | s/step |",
        "|---|---|---|---|---|",
    ]
    for r in doc["runs"]:
        seconds, sps = r.get("train_seconds"), r.get("seconds_per_step")
        cells = [r["variant"], str(r["seed"]), str(r["steps"])]
        cells += ["–" if seconds is None else f"{seconds:.1f}", "–" if sps is None else f"{sps:.3f}"]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def _markdown(doc: dict[str, Any]) -> str:
    cols = ["variant", "seeds"] + [LABELS[k] for k in METRICS]
    lines = [f"# sfmdepth study — kitti-eval after {doc['budget']}", ""]
    if not doc["complete"]:
        lines += [f"_In progress: {doc['runs_done']} of {doc['runs_total']} runs finished._", ""]
    lines += ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for name, v in doc["variants"].items():
        cells = [name, str(v["n_seeds"])] + [_fmt(v["final"][k]) for k in METRICS]
        lines.append("| " + " | ".join(cells) + " |")
    for name, rep in (doc.get("baselines") or {}).items():
        cells = [f"_{name}_", "–"] + [f"{rep[k]:.4f}" for k in METRICS]
        lines.append("| " + " | ".join(cells) + " |")
    if doc.get("minutes") is not None:
        lines += ["", MINUTES_NOTE.format(minutes=doc["minutes"])]
    lines += [
        "",
        f"Values are {STD_NOTE}. AbsRel, SqRel, RMSE, RMSElog: lower is better; δ: higher is "
        f"better. kitti-eval with median scaling (`pred_kind=depth`) on {doc['data']['n_test']} test "
        f"frames; baselines (italic) are evaluated once on the same split.",
        "",
    ]
    lines += _region_markdown(doc)
    lines += _per_step_markdown(doc)
    lines += _runs_markdown(doc)
    ho = doc.get("heldout")
    if ho:
        lines += [
            "",
            "## Held-out split: each run's final checkpoint on frames outside training and tuning",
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


def _csv(metrics: dict[str, list[dict[str, Any]]]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    reports = [rep for runs in metrics.values() for m in runs for rep in m["steps"].values()]
    region_cols = [k for k in REGION_KEYS if any(k in flat_metrics(r) for r in reports)]
    w.writerow(["variant", "seed", "step", *METRICS, *region_cols, "n_frames", "seconds_per_step", "train_seconds"])
    for variant, runs in metrics.items():
        for m in sorted(runs, key=lambda m: m["seed"]):
            seconds = {str(c["step"]): c["train_seconds"] for c in m.get("checkpoints") or []}
            for step in sorted(m["steps"], key=int):
                rep = m["steps"][step]
                flat = flat_metrics(rep)
                sps = m.get("seconds_per_step")
                at = seconds.get(step)
                w.writerow(
                    [
                        variant,
                        m["seed"],
                        step,
                        *(repr(flat[k]) for k in METRICS),
                        *(repr(flat[k]) if k in flat else "" for k in region_cols),
                        rep.get("n_frames", ""),
                        "" if sps is None else repr(float(sps)),
                        "" if at is None else repr(float(at)),
                    ]
                )
    return buf.getvalue()


def _write_report(out: Path, doc: dict[str, Any], metrics: dict[str, list[dict[str, Any]]]) -> None:
    _write_json(out / "study.json", doc)
    write_text_atomic(out / "study.csv", _csv(metrics))
    write_text_atomic(out / "study.md", _markdown(doc))
    if doc["variants"]:
        plot_steps(doc, out / "study.png")
        plot_minutes(metrics, doc.get("baselines"), out / "minutes.png")
