"""Which code made a result: the git commit of the checkout that holds the sfmdepth package.

Recorded in study reports, ``fit.json`` and exported models, so a figure can be traced to its code.
"""

from __future__ import annotations

import subprocess
from pathlib import Path


def git_commit() -> str:
    """``git rev-parse HEAD`` of the checkout holding the sfmdepth package (+ ``-dirty`` when the
    work tree has changes), or ``unknown`` outside a git checkout (an installed wheel)."""
    where = Path(__file__).resolve().parent
    try:
        head = subprocess.run(
            ["git", "-C", str(where), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=30
        )
        if head.returncode != 0:
            return "unknown"
        status = subprocess.run(
            ["git", "-C", str(where), "status", "--porcelain"], capture_output=True, text=True, timeout=60
        )
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    commit = head.stdout.strip()
    return commit + ("-dirty" if status.returncode != 0 or status.stdout.strip() else "")
