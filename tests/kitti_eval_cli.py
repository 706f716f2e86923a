"""Running the ``kitti-eval`` command in tests (shared by ``tests/kitti`` and ``tests/robustness``).

The command is ``$KITTI_EVAL_BIN`` when set (e.g. ``target/release/kitti-eval``), else the
``kitti-eval`` console script of this environment, else ``python -m warpcore.kitti`` (the same
Rust code through ``warpcore``). ``tests/`` is on ``sys.path`` because it holds the root
``conftest.py`` (pytest's default ``prepend`` import mode).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path


def kitti_eval_cmd() -> list[str]:
    """The command under test (see the module docstring)."""
    if os.environ.get("KITTI_EVAL_BIN"):
        return [os.environ["KITTI_EVAL_BIN"]]
    script = Path(sys.executable).with_name("kitti-eval")
    return [str(script)] if script.is_file() else [sys.executable, "-m", "warpcore.kitti"]


def run(*args: object) -> subprocess.CompletedProcess[str]:
    """``kitti-eval ARGS…`` with captured text output (two minutes at most)."""
    return subprocess.run([*kitti_eval_cmd(), *map(str, args)], capture_output=True, text=True, timeout=120)


def fails_with(res: subprocess.CompletedProcess[str], *needles: str) -> None:
    """The run failed the way every user error must: exit 1, one ``kitti-eval: error:`` message
    naming the problem (each of `needles` in it), no panic."""
    assert res.returncode == 1, (res.returncode, res.stderr)
    assert res.stderr.startswith("kitti-eval: error: "), res.stderr
    assert "panicked" not in res.stderr, res.stderr
    for n in needles:
        assert n in res.stderr, (n, res.stderr)
