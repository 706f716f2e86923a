"""The study folder: its identity and its data.

Paths inside the study folder are recorded relative to it (``$STUDY/...``), so a moved study is
the same study; a run's config is compared with the one its folder holds (a difference is named
by the option the user types); the test set a study is scored on is part of its identity; the
synthetic set is rendered into ``<out>/data`` once.
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path
from typing import Any, Sequence

from ..config import TrainConfig
from ..data import synth as synth_mod
from .report import _write_json

_SYNTH_MARKER = ".sfmdepth-study-synth.json"
_STUDY_TOKEN = "$STUDY"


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


def _check_test_set(out: Path, runs: Sequence[Any], test_set: dict[str, Any] | None) -> None:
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
