"""``sfmdepth study``: an ablation harness — a grid of variants × seeds, evaluated with kitti-eval.

:mod:`.variants` says what a variant is (named and ad-hoc ``TrainConfig`` overrides);
:mod:`.runner` runs the grid, resuming (its docstring describes the study folder); :mod:`.runs`
trains one run in chunks; :mod:`.scoring` evaluates its checkpoints, the baselines and the
held-out split; :mod:`.folder` holds the folder's identity (configs, test set, synthetic data);
:mod:`.report` turns the metrics into statistics over seeds and ``study.md|csv|png``;
:mod:`.command` is the command line.
"""

from ..config import parse_overrides
from ..evaluation import METRICS
from .command import add_arguments, run_from_args
from .report import BASELINE_CONSTANT, BASELINE_TRUE, STD_NOTE, summarize
from .folder import _test_set_id
from .runner import StudyStopped, run_study
from .variants import (
    DEFAULT_SEEDS,
    DEFAULT_SYNTH,
    DEFAULT_VARIANTS,
    RESERVED_KEYS,
    VARIANT_LABELS,
    VARIANTS,
    parse_variant,
    resolve_variants,
    split_list,
)

__all__ = [
    "BASELINE_CONSTANT",
    "BASELINE_TRUE",
    "DEFAULT_SEEDS",
    "DEFAULT_SYNTH",
    "DEFAULT_VARIANTS",
    "METRICS",
    "RESERVED_KEYS",
    "STD_NOTE",
    "StudyStopped",
    "VARIANTS",
    "VARIANT_LABELS",
    "_test_set_id",
    "add_arguments",
    "parse_overrides",
    "parse_variant",
    "resolve_variants",
    "run_from_args",
    "run_study",
    "split_list",
    "summarize",
]
