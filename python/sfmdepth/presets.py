"""The training presets: named sets of :class:`sfmdepth.config.TrainConfig` overrides.

* ``paper`` — docs/design.md "Training" / Luo (2019) §4: ResNet-50 encoder, 128×416, batch 8, NAdam
  lr 1e-4, betas (0.9, 0.999), eps 1e-8, EMA 0.9997, three scales, a checkpoint every 5100 steps.
* ``cpu-small`` — the same objective on a CPU budget: ResNet-18, decoder width 0.25, 64×224,
  batch 4, lr 5e-4 (short runs). ``encoder=resnet18-w0.5`` halves every encoder width (a quarter
  of its arithmetic); no preset uses it yet.
* ``cpu-recipe`` — ``cpu-small`` with the study's recipe (pose output factor 0.1, see
  ``docs/recipes.md``): what to train on a CPU.
* ``cpu-real`` — ``cpu-recipe`` with the disparity heads starting at zero, without the
  translation field and with monodepth2's auto-masking: what the real-video studies support
  (docs/studies.md).
* ``cpu-synth`` — ``cpu-real`` without auto-masking and with the avg reduction: what the
  synthetic-world studies support (the demo's preset; docs/studies.md).
* ``cpu-synth-field`` — ``cpu-synth`` with the paper's translation field on, gated by the rigid
  residual of both sources (``tau_gate``, ``tau_gate_both``), and no photometric gradient into
  the depth of gated pixels (``tau_gate_detach``): for clips with moving objects; at 900 steps
  the movers −12 %, −46 % and −24 % on three worlds, the whole image level or better than
  without the field (docs/studies.md, thirteenth round).
* ``cpu-tiny`` — for tests and smoke runs: ResNet-18, width 0.125, 32×64, batch 2.

Each preset is a plain dict of field values (no torch, no config import), so ``config`` builds a
:class:`TrainConfig` from it and the studies can extend it (``study/variants.py``).
"""

from __future__ import annotations

from typing import Any

# cpu-small: the paper's objective on a CPU budget.
# 64x224, not 64x208: the width must divide by 32 (aspect 3.5 vs KITTI's 3.3).
# lr 5e-4, not the paper's 1e-4: a CPU run has hundreds of steps, not 10^5. Measured on the
# synthetic set (AbsRel after 100/200/300 steps): 1e-4 -> 0.78/0.96/0.83, 5e-4 -> 0.95/0.68/0.52.
_CPU_SMALL: dict[str, Any] = dict(
    # The full ResNet-18 (2/3 of the depth net's arithmetic). resnet18-w0.5 does a quarter of its
    # encoder's (a step 0.61-0.70x as long) but is no better at equal minutes on the demo's world
    # (docs/studies.md, ninth round, 3 seeds: 0.229 +- 0.021 at 450 steps against 0.220 +- 0.008).
    encoder="resnet18",
    width_mult=0.25,
    height=64,
    width=224,
    batch_size=4,
    lr=5e-4,
    checkpoint_every=500,
    log_every=10,
    image_every=100,
    num_workers=0,
    device="cpu",
    # Channels-last layout: the same numbers (to float rounding), a faster step on two cores
    # (issue 22, bench/bench_step_compare.py on the 2-core VM: cpu-synth 736 against 839 ms,
    # cpu-real 802 against 897 ms at two threads).
    channels_last=True,
)
# cpu-small with the pose head's output factor 0.1 instead of the paper's 0.01 (docs/recipes.md;
# the study behind it: docs/studies.md).
_CPU_RECIPE: dict[str, Any] = {**_CPU_SMALL, "pose_scale": 0.1}

PRESETS: dict[str, dict[str, Any]] = {
    "paper": {},
    "cpu-small": _CPU_SMALL,
    "cpu-recipe": _CPU_RECIPE,
    # Real video on a CPU (docs/studies.md, real drive 0013, 3 seeds each): cpu-recipe with the
    # disparity heads starting at zero (a flat map), without the translation field and with
    # auto-masking: three changes, each of which lowered AbsRel on real video against the same
    # seeds without it. (Smoothness x10 on top lowers the training drive's AbsRel by < 0.01 and
    # raises a held-out frame's by 0.03, so the paper's smoothness stays.)
    "cpu-real": {**_CPU_RECIPE, "disp_head_init": "zero", "translation": False, "automask": True},
    # The synthetic world (the demo; docs/studies.md, fourth round, 3 seeds each): cpu-real
    # without auto-masking, which let one seed of three settle on a sideways camera motion (the
    # side it cannot explain is masked away: AbsRel 0.683 against 0.206 without it), and with the
    # avg reduction (0.213 +- 0.005 against 0.232 +- 0.029 for min).
    "cpu-synth": {**_CPU_RECIPE, "disp_head_init": "zero", "translation": False, "reduction": "avg"},
    # Moving objects on the synthetic world (docs/studies.md, fifth round, 3 seeds each): cpu-synth
    # with the paper's translation field switched on and gated by the rigid residual (the field only
    # where the ego-motion warp explains a pixel worse than no motion): moving-car AbsRel 0.318 +-
    # 0.080 against 0.540 +- 0.112 without the field, lower on every seed, static pixels 0.201 +-
    # 0.008 against 0.210 +- 0.004. The ungated field made the moving cars worse (0.858 +- 0.264).
    # After the objective rewrite (seventh round, 4 seeds) the gate alone gave moving 0.329 +- 0.069
    # against 0.405 +- 0.038 at 300 steps, 0.256 against 0.282 at 900 (within the spread). With the
    # depth gradient stopped on gated pixels (tau_gate_detach; eighth round, 4 seeds, 300 steps):
    # moving 0.242 +- 0.014 against 0.434 +- 0.168 without the field (-44 %, lower on every seed, the
    # ranges apart), static 0.207 +- 0.004 against 0.206 +- 0.005, whole image 0.217 against 0.220.
    # At 900 steps the per-source gate kept the movers' gain (-16 %) but compressed the far range
    # (RMSE 6.70 against 6.22); gated by both sources (thirteenth round: the demo's world, 4 seeds,
    # worlds 7 and 23, 2 seeds each) the movers are -12 % / -46 % / -24 %, the whole image 0.199 /
    # 0.097 / 0.203 against 0.202 / 0.103 / 0.211, RMSE 6.18 against 6.22 on the demo's world (the
    # per-source gate is better on world 23's movers and whole image). Opt-in (not measured on real
    # video, where fit's contact bound does the movers' work; 13 % slower a step).
    "cpu-synth-field": {
        **_CPU_RECIPE,
        "disp_head_init": "zero",
        "translation": True,
        "tau_gate": True,
        "tau_gate_both": True,
        "tau_gate_detach": True,
        "reduction": "avg",
    },
    "cpu-tiny": dict(
        encoder="resnet18",
        width_mult=0.125,
        height=32,
        width=64,
        batch_size=2,
        checkpoint_every=50,
        log_every=5,
        image_every=0,
        num_workers=0,
        device="cpu",
    ),
}
