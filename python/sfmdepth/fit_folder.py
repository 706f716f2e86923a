"""The fit folder (``sfmdepth fit --out``): its record ``fit.json``, what in it is fit's, and the
folder policy (docs/design.md "Fitting a clip").

One ownership rule: only a folder with a ``fit.json`` holds a fit. Without one, every entry is the
user's whatever its name; with one, fit owns the files it writes, by name (the record, the
intrinsics, the trainer's files in ``run/``, infer's outputs and the confidence maps in
``depth/``), and ``--force`` removes exactly those.
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path
from typing import Any, Optional

from .checkpoint import LAST_CHECKPOINT, existing_checkpoints, load_checkpoint_file
from .files import TEMP_SUFFIX, write_text_atomic
from .predict import is_infer_output  # the same rule as infer --overwrite

FIT_FILE = "fit.json"
INTRINSICS_FILE = "intrinsics.json"
RUN_DIR = "run"
DEPTH_DIR = "depth"
#: The record's status from the first write until training begins: a fit stopped then (a kill
#: while the synthetic start is built or the step time measured) is started again by the same
#: command, without --force.
STARTING = "starting"
CONF_SUFFIX = "_conf.png"


def read_record(out: Path) -> Optional[dict[str, Any]]:
    path = out / FIT_FILE
    if not path.is_file():
        return None
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"{path} cannot be read ({exc}); it is not a fit record") from None
    if not isinstance(record, dict) or "status" not in record:
        raise ValueError(f"{path} is not a record of sfmdepth fit (no status)")
    return record


def write_record(out: Path, record: dict[str, Any]) -> None:
    write_text_atomic(out / FIT_FILE, json.dumps(record, indent=1, sort_keys=True) + "\n")


#: The files fit writes inside ``run/`` (the trainer's) and ``depth/`` (infer's and the confidence
#: maps), by name: what ``--force`` removes there. Anything else in those folders is the user's.
_RUN_FILES = ("config.json", ".lock")
_RUN_GLOBS = ("checkpoints/*.pt", f"checkpoints/.*{TEMP_SUFFIX}", "tb/events.out.tfevents.*")


def owned_files(out: Path) -> list[Path]:
    """The files of a fit folder (one with a ``fit.json``) that fit wrote, by their names."""
    found = [out / name for name in (FIT_FILE, INTRINSICS_FILE) if (out / name).is_file()]
    run, depth = out / RUN_DIR, out / DEPTH_DIR
    found += [run / name for name in _RUN_FILES if (run / name).is_file()]
    for pattern in _RUN_GLOBS:
        found += sorted(p for p in run.glob(pattern) if p.is_file())
    if depth.is_dir():
        found += sorted(
            p for p in depth.iterdir() if p.is_file() and (is_infer_output(p) or p.name.endswith(CONF_SUFFIX))
        )
    return found


def remove_owned(out: Path) -> None:
    """``--force`` and an undone start: remove what fit wrote into ``out`` and nothing else (its
    folders only where they are empty then)."""
    for p in owned_files(out):
        p.unlink()
    shutil.rmtree(out / ".probe", ignore_errors=True)
    for folder in (out / RUN_DIR / "checkpoints", out / RUN_DIR / "tb", out / RUN_DIR, out / DEPTH_DIR):
        if folder.is_dir() and not any(folder.iterdir()):
            folder.rmdir()


def user_entries(out: Path) -> list[str]:
    """The entries of ``out`` that no fit record accounts for (hidden names aside: .lock, .DS_Store)."""
    return sorted(p.name for p in out.iterdir() if not p.name.startswith(".")) if out.is_dir() else []


def check_folder(out: Path, resume: bool, force: bool) -> Optional[dict[str, Any]]:
    """The output-folder policy (module docstring); returns the record to resume, if any.

    Only a folder with a ``fit.json`` holds a fit: without one, every entry is the user's, whatever
    its name (a ``run/`` or ``depth/`` of their own is not overwritten)."""
    if out.exists() and not out.is_dir():
        raise FileExistsError(f"--out {out} is a file, not a folder")
    record = read_record(out) if out.is_dir() else None
    if resume:
        if record is None:
            raise FileNotFoundError(f"--resume: {out / FIT_FILE} not found: {out} holds no fit to continue")
        if record["status"] == STARTING:
            raise ValueError(
                f"--resume: the fit in {out} was stopped before its training began; run it again without --resume"
            )
        return record
    if record is None:
        others = user_entries(out)
        if others:
            raise FileExistsError(
                f"--out {out} is not empty and holds no fit ({', '.join(others[:3])} …); choose an empty or new folder"
            )
        return None
    if record["status"] == STARTING:  # stopped before it trained: fit's own files, replaced without --force
        remove_owned(out)
        return None
    if not force:
        if record["status"] == "done":
            raise FileExistsError(
                f"--out {out} already holds a finished fit ({FIT_FILE}: {record.get('steps')} steps on "
                f"{record.get('input')}); pass --force to fit again (replacing it) or choose another folder"
            )
        raise FileExistsError(
            f"--out {out} holds an unfinished fit (status {record['status']!r}); continue it with --resume, or pass "
            "--force to start over"
        )
    remove_owned(out)
    kept = [p for p in out.rglob("*") if p.is_file() and not p.name.startswith(".")]
    if kept:
        print(
            f"sfmdepth fit: --force kept {len(kept)} files that fit did not write ({kept[0].relative_to(out)} …)",
            file=sys.stderr,
        )
    return None


def newest_checkpoint(run_dir: Path) -> tuple[Optional[Path], Optional[dict[str, Any]]]:
    """The checkpoint of ``run_dir`` with the highest step, loaded (``last.pt`` or a numbered one: a
    kill may come after a numbered checkpoint and before the next ``last.pt``); a numbered file's
    step is in its name, so each file is read at most once."""
    found = existing_checkpoints(run_dir)
    last = next((p for p in found if p.name == LAST_CHECKPOINT), None)
    numbered = [p for p in found if p is not last]
    ckpt = load_checkpoint_file(last) if last is not None else None
    if numbered and (ckpt is None or int(numbered[-1].stem.split("_")[1]) > int(ckpt["step"])):
        return numbered[-1], load_checkpoint_file(numbered[-1])
    return last, ckpt
