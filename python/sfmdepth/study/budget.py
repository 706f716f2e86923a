"""A study's budget per run: ``--steps N``, ``--minutes M`` or both (a run stops at whichever comes
first), and the steps whose checkpoints are evaluated.

Minutes count the run's own training steps (``Trainer.train_seconds``: the batch fetched, forward,
backward, optimiser, EMA, log), never the evaluation or the checkpoint writes, and they persist in
the run's checkpoints, so a resumed run spends only what is left. The stop itself is the
trainer's rule for ``fit --minutes``: no step starts after the deadline (``Trainer.train``); a
chunk's deadline is its start plus the budget left. A minutes run's length follows the machine's
speed, so unlike a steps run it does not repeat step for step on another machine or load.
"""

from __future__ import annotations

import dataclasses

#: ``cfg.steps`` of a run budgeted in minutes only: its length is the budget's, not a step count.
UNBOUNDED_STEPS = 10**9

#: What the report says of a study budgeted in minutes.
MINUTES_NOTE = (
    "A run's budget was {minutes:g} training minutes (its steps' own time, without evaluation or "
    "checkpoint writes), so the steps it reached follow this machine's speed and load: the runs do not "
    "repeat step for step on another machine (a --steps study does, at one thread count)."
)


def eval_steps(final: int, eval_every: int) -> list[int]:
    """The evaluated steps of a run that ended at ``final``: 0, ``eval_every``, 2·``eval_every``, … and
    ``final`` itself (a minutes run ends between two of them)."""
    steps = list(range(0, final + 1, eval_every))
    return steps if steps[-1] == final else [*steps, final]


@dataclasses.dataclass(frozen=True)
class Budget:
    """Per run: at most ``steps`` steps (None: unbounded) and ``minutes`` training minutes (None:
    unbounded); one of the two is given. Checkpoints every ``eval_every`` steps."""

    steps: int | None
    minutes: float | None
    eval_every: int

    @classmethod
    def from_options(cls, steps: int | None, minutes: float | None, eval_every: int | None) -> "Budget":
        """Check the options (the messages name them) and fill ``eval_every``'s default (``steps / 4``
        when 4 divides ``steps``, else ``steps``; required with minutes alone)."""
        if steps is None and minutes is None:
            raise ValueError("give a budget: --steps, --minutes or both")
        if steps is not None and steps < 1:
            raise ValueError(f"steps must be >= 1; got {steps}")
        if minutes is not None and not minutes > 0:
            raise ValueError(f"minutes must be > 0; got {minutes}")
        if eval_every is None:
            if steps is None:
                raise ValueError("--minutes without --steps needs --eval-every (steps between evaluated checkpoints)")
            eval_every = steps // 4 if steps % 4 == 0 else steps
        if eval_every < 1 or (steps is not None and steps % eval_every):
            raise ValueError(f"eval_every must be a divisor of steps ({steps}); got {eval_every}")
        return cls(steps, None if minutes is None else float(minutes), eval_every)

    @property
    def cap(self) -> int:
        """The run's ``cfg.steps``: the step budget, or :data:`UNBOUNDED_STEPS`."""
        return UNBOUNDED_STEPS if self.steps is None else self.steps

    @property
    def seconds(self) -> float | None:
        """The training seconds of a run, or None without a minutes budget."""
        return None if self.minutes is None else 60.0 * self.minutes

    def describe(self) -> str:
        """``"300 steps"``, ``"5 training minutes"``, ``"5 training minutes or 300 steps, whichever came first"``."""
        if self.minutes is None:
            return f"{self.steps} steps"
        text = f"{self.minutes:g} training minutes"
        return text if self.steps is None else f"{text} or {self.steps} steps, whichever came first"
