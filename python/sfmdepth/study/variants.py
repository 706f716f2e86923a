"""The study's variants: named ``TrainConfig`` overrides (:data:`VARIANTS`), ad-hoc ones from the
command line (``name:key=value;key=value``), and the defaults of a study."""

from __future__ import annotations

from typing import Any, Sequence


from ..config import parse_overrides
from ..demo import DEMO_WORLD

# name -> TrainConfig overrides. Add a variant per new config option, e.g.
#     "tau-warmup": {"translation_warmup": 100},
VARIANTS: dict[str, dict[str, Any]] = {
    "full": {},
    "no-forward": {"forward": False},
    "no-translation": {"translation": False},
    "avg": {"reduction": "avg"},
    "no-forward-no-translation": {"forward": False, "translation": False},
    # Options beyond the paper (docs/recipes.md); each one changes one thing.
    "pose-scale-paper": {"pose_scale": 0.01},
    "pose-scale-0.1": {"pose_scale": 0.1},
    "automask": {"automask": True},
    "tau-warmup": {"translation_warmup": 100},
    "pose-width-1": {"pose_width": 1.0},
    "zero-head": {"disp_head_init": "zero"},
    "smooth-10": {"smooth_weight": 10.0},
    # Translation-field forms (docs/recipes.md "Moving objects"); on top of a preset without the
    # field (cpu-synth, cpu-real), each switches the field on in one form.
    "no-field": {"translation": False},
    "field-paper": {"translation": True},
    "field-additive": {"translation": True, "tau_form": "additive"},
    "field-sqrt": {"translation": True, "tau_sparsity": "sqrt"},
    "field-group": {"translation": True, "tau_smoothness": "group"},
    "field-gate": {"translation": True, "tau_gate": True},
    "field-gate-detach": {"translation": True, "tau_gate": True, "tau_gate_detach": True},
    "field-gate-detach-both": {
        "translation": True,
        "tau_gate": True,
        "tau_gate_detach": True,
        "tau_gate_detach_both": True,
    },
    "field-gate-both": {"translation": True, "tau_gate": True, "tau_gate_detach": True, "tau_gate_both": True},
    "field-gate-additive": {"translation": True, "tau_gate": True, "tau_form": "additive"},
    "field-li2020": {"translation": True, "tau_form": "additive", "tau_sparsity": "sqrt", "tau_smoothness": "group"},
    # Not an ablation: the same depth net trained on the true depth (docs/recipes.md "Supervised
    # ceiling"), what the data can teach at this budget.
    "supervised": {"supervision": "depth"},
}
# What a variant is, where its name does not say it (shown in study.md's variant list).
VARIANT_LABELS: dict[str, str] = {
    "supervised": "supervised ceiling (true depth, scale-invariant log loss)",
}
DEFAULT_VARIANTS = ("full", "no-forward", "no-translation", "avg")
DEFAULT_SEEDS = (0, 1, 2)
# The demo's synthetic set: 2 training drives + 1 test drive of 50 frames, seed 0, texture grain 4.
DEFAULT_SYNTH: dict[str, Any] = dict(DEMO_WORLD)
# Config fields the study sets itself: a variant or --set must not change them.
RESERVED_KEYS = ("dataset", "data", "split", "steps", "seed", "checkpoint_every", "preset")


# --------------------------------------------------------------------------------- arguments
def parse_variant(spec: str) -> tuple[str, dict[str, Any]]:
    """A variant name from :data:`VARIANTS`, or an ad-hoc ``name:key=value;key=value``.

    Returns:
        ``(name, overrides)``.
    """
    spec = spec.strip()
    name, sep, rest = spec.partition(":")
    name = name.strip()
    if not sep:
        if name not in VARIANTS:
            raise ValueError(
                f"unknown variant {name!r}; known variants: {', '.join(VARIANTS)} "
                f"(or define one ad hoc as name:key=value;key=value)"
            )
        return name, dict(VARIANTS[name])
    if not name or "/" in name or name.startswith("."):
        raise ValueError(f"bad ad-hoc variant name {name!r} in {spec!r} (it becomes a folder name)")
    if name in VARIANTS:
        raise ValueError(
            f"ad-hoc variant {spec!r} reuses the name of the built-in variant {name!r}; choose another name"
        )
    items = [s for s in rest.split(";") if s.strip()]
    if not items:
        raise ValueError(f"ad-hoc variant {spec!r} has no key=value overrides")
    return name, parse_overrides(items, what=f"variant {name!r}", reserved=RESERVED_KEYS, owner="the study")


def split_list(text: str) -> list[str]:
    """Split a comma-separated list, leaving commas inside brackets/braces/quotes alone."""
    parts: list[str] = []
    cur: list[str] = []
    depth, quote = 0, ""
    for ch in text:
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch in "[{(":
            depth += 1
        elif ch in "]})":
            depth -= 1
        elif ch == "," and depth == 0:
            parts.append("".join(cur))
            cur = []
            continue
        cur.append(ch)
    parts.append("".join(cur))
    return [p.strip() for p in parts if p.strip()]


def resolve_variants(specs: Sequence[str | tuple[str, dict[str, Any]]]) -> dict[str, dict[str, Any]]:
    """Names / ad-hoc specs / ``(name, overrides)`` pairs -> ordered ``{name: overrides}``."""
    out: dict[str, dict[str, Any]] = {}
    for spec in specs:
        name, overrides = (spec[0], dict(spec[1])) if isinstance(spec, tuple) else parse_variant(spec)
        if name in out:
            raise ValueError(f"variant {name!r} is given twice")
        bad = sorted(set(overrides) & set(RESERVED_KEYS))
        if bad:
            raise ValueError(f"variant {name!r} overrides {bad}, which the study sets itself")
        out[name] = overrides
    if not out:
        raise ValueError("no variants given")
    return out
