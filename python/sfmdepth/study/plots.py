"""The study's figures: ``study.png`` (AbsRel against the training step) and ``minutes.png``
(AbsRel of all, moving and static pixels against the training minutes), written atomically into
the study folder with the report.

Minutes. A checkpoint's minutes are the run's training seconds when it was written (its steps'
own time, :mod:`.budget`), so the seeds of one variant have their checkpoints at different
minutes. :func:`minutes_curves` puts them on one grid: the union of the seeds' checkpoint minutes
that every seed reached (from 0 to the shortest seed's last checkpoint), each seed's curve linearly
interpolated onto it (``numpy.interp`` between its own checkpoints, never extrapolated); the mean
and the sample std over seeds are taken at each grid point.

matplotlib is optional here: without it the study writes no figure and says so.
"""

from __future__ import annotations

import io
import sys
from pathlib import Path
from typing import Any

import numpy as np

from ..evaluation import flat_metrics, region_key
from ..files import write_atomic

#: The panels of minutes.png: the whole image, then the regions where the data has moving masks.
MINUTES_PANELS = (
    ("abs_rel", "AbsRel, all pixels"),
    (region_key("moving", "abs_rel"), "AbsRel, moving pixels"),
    (region_key("static", "abs_rel"), "AbsRel, static pixels"),
)


def _pyplot() -> Any:
    """``matplotlib.pyplot`` on the Agg backend, or None (said on stderr) without matplotlib."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as exc:
        print(f"sfmdepth study: no plot ({exc}); install matplotlib", file=sys.stderr)
        return None
    return plt


def _save_png(plt: Any, fig: Any, path: Path) -> None:
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    write_atomic(path, lambda f: f.write(buf.getvalue()))


def _baseline_lines(ax: Any, baselines: dict[str, Any] | None, key: str) -> None:
    for i, (name, rep) in enumerate((baselines or {}).items()):
        flat = flat_metrics(rep)
        if key in flat:
            ax.axhline(flat[key], ls="--", lw=1, color=f"C{7 + i}", label=name)


def plot_steps(doc: dict[str, Any], path: Path) -> bool:
    """AbsRel vs step per variant (mean, min–max band over seeds), baselines dashed; False without matplotlib."""
    plt = _pyplot()
    if plt is None:
        return False
    moving = region_key("moving", "abs_rel")
    panels = [("abs_rel", "AbsRel (kitti-eval, lower is better)")]
    if all(moving in stats for v in doc["variants"].values() for stats in v["steps"].values()):
        panels.append((moving, "moving-pixel AbsRel"))
    fig, axes = plt.subplots(1, len(panels), figsize=(7 * len(panels), 4.5), dpi=120, squeeze=False)
    for ax, (key, ylabel) in zip(axes[0], panels):
        for name, v in doc["variants"].items():
            xs = sorted(int(s) for s in v["steps"])
            stats = [v["steps"][str(s)][key] for s in xs]
            mean = [s["mean"] for s in stats]
            (line,) = ax.plot(xs, mean, marker="o", ms=3, label=f"{name} (n={v['n_seeds']})")
            if v["n_seeds"] > 1:
                ax.fill_between(
                    xs, [s["min"] for s in stats], [s["max"] for s in stats], color=line.get_color(), alpha=0.2, lw=0
                )
        _baseline_lines(ax, doc.get("baselines"), key)
        ax.set_xlabel("training step")
        ax.set_ylabel(ylabel)
        ax.set_title("mean over seeds; band: min–max over seeds", fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    _save_png(plt, fig, path)
    return True


def _run_curve(m: dict[str, Any], key: str) -> tuple[np.ndarray, np.ndarray] | None:
    """One run's (minutes, metric) at its evaluated checkpoints, or None when a checkpoint lacks
    its training seconds (a run evaluated before they were recorded) or the metric."""
    points = []
    for c in sorted(m.get("checkpoints") or [], key=lambda c: c["step"]):
        flat = flat_metrics(m["steps"][str(c["step"])])
        if c["train_seconds"] is None or key not in flat:
            return None
        points.append((c["train_seconds"] / 60.0, flat[key]))
    if len(points) < 2:
        return None
    minutes, values = np.asarray(points, dtype=np.float64).T
    return minutes, values


def minutes_curves(metrics: dict[str, list[dict[str, Any]]]) -> dict[str, dict[str, dict[str, Any]]]:
    """Per metric of :data:`MINUTES_PANELS`, per variant: ``minutes`` (the common grid), ``mean``,
    ``std`` (None for one seed), ``n_seeds`` and ``seeds``; a variant is left out of a metric when one
    of its runs lacks it (no moving masks, no recorded seconds), a metric when no variant has it."""
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for key, _ in MINUTES_PANELS:
        per_variant: dict[str, dict[str, Any]] = {}
        for variant, runs in metrics.items():
            runs = sorted(runs, key=lambda m: m["seed"])
            curves = [_run_curve(m, key) for m in runs]
            if not runs or any(c is None for c in curves):
                continue
            end = min(c[0][-1] for c in curves)
            grid = np.unique(np.concatenate([c[0][c[0] <= end] for c in curves]))
            values = np.stack([np.interp(grid, c[0], c[1]) for c in curves])
            per_variant[variant] = {
                "minutes": grid.tolist(),
                "mean": values.mean(axis=0).tolist(),
                "std": values.std(axis=0, ddof=1).tolist() if len(runs) >= 2 else None,
                "n_seeds": len(runs),
                "seeds": [m["seed"] for m in runs],
            }
        if per_variant:
            out[key] = per_variant
    return out


def plot_minutes(
    metrics: dict[str, list[dict[str, Any]]], baselines: dict[str, Any] | None, path: Path
) -> dict[str, dict[str, dict[str, Any]]] | None:
    """``minutes.png``: per panel of :func:`minutes_curves` one line per variant, the band mean ± std
    over seeds, baselines dashed. Returns the curves drawn (None: nothing to draw, or no matplotlib)."""
    curves = minutes_curves(metrics)
    if not curves:
        return None
    plt = _pyplot()
    if plt is None:
        return None
    titles = dict(MINUTES_PANELS)
    fig, axes = plt.subplots(1, len(curves), figsize=(6 * len(curves), 4.5), dpi=120, squeeze=False)
    for ax, (key, per_variant) in zip(axes[0], curves.items()):
        for name, c in per_variant.items():
            xs, mean = np.asarray(c["minutes"]), np.asarray(c["mean"])
            (line,) = ax.plot(xs, mean, marker="o", ms=3, label=f"{name} (n={c['n_seeds']})")
            if c["std"] is not None:
                std = np.asarray(c["std"])
                ax.fill_between(xs, mean - std, mean + std, color=line.get_color(), alpha=0.2, lw=0)
        _baseline_lines(ax, baselines, key)
        ax.set_xlabel("training minutes (the steps' own time)")
        ax.set_ylabel(titles[key])
        ax.set_title("mean over seeds; band: ± std; seeds interpolated onto common minutes", fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    _save_png(plt, fig, path)
    return curves
