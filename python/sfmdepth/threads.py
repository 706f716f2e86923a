"""``--threads``: the one definition of the torch CPU thread option (train, infer, fit, study, demo, …)."""

from __future__ import annotations

import argparse

#: Upper bound of --threads: more torch threads than this is a typo, not a machine.
MAX_THREADS = 1024
THREADS_HELP = (
    "torch CPU threads (0 = torch's default, one per core). Use 1 when another process shares the "
    "cores: 2-thread torch slows down by an order of magnitude when it competes for a core"
)


def add_threads_option(p: argparse.ArgumentParser) -> None:
    """Add ``--threads N`` (default 0 = torch's default)."""
    p.add_argument("--threads", type=int, default=0, help=THREADS_HELP)


def check_threads(n: int) -> int:
    """``n`` if it is a valid ``--threads`` value; a ValueError naming the range otherwise."""
    if not 0 <= n <= MAX_THREADS:
        raise ValueError(f"--threads must be between 0 (torch's default) and {MAX_THREADS}, got {n}")
    return n


def apply_threads(n: int) -> None:
    """``torch.set_num_threads(n)`` unless ``n`` is 0 (checked first)."""
    if check_threads(n or 0):
        import torch  # here, so that building a parser does not import torch

        torch.set_num_threads(n)
