"""Restraint actuators: a reversible belt pretensioner and the irreversible restraints (airbags, pyro pretensioner).

Timing defaults are [EST] (../shared/REFERENCE.md, "Restraint timing"):
reversible electric pretensioners take up belt slack in 100-300 ms; an
airbag is triggered within ~15 ms and inflated ~35 ms later, an external
side airbag needs ~150 ms, and a fired bag vents again, so the irreversible
fire helps only inside a lead-time window before contact.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

IDLE, REVERSIBLE, FIRE = 0, 1, 2


@dataclass(frozen=True)
class RestraintConfig:
    reversible_takeup_s: float = 0.2  # [EST] slack take-up time of the reversible pretensioner
    irreversible_window_s: tuple[float, float] = (0.03, 0.25)  # [EST] (min_lead, max_lead) of a fully effective fire
    irreversible_decay_s: float = 0.1  # [EST] e-folding time of the effect fired earlier than max_lead (bag venting)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.reversible_takeup_s) and self.reversible_takeup_s > 0):
            raise ValueError(f"restraints['reversible_takeup_s'] must be > 0 s, got {self.reversible_takeup_s!r}")
        w = self.irreversible_window_s
        if (not isinstance(w, (tuple, list)) or len(w) != 2
                or not all(isinstance(v, (int, float)) and math.isfinite(v) for v in w) or not 0 <= w[0] < w[1]):
            raise ValueError(f"restraints['irreversible_window_s'] must be (min_lead, max_lead) with 0 <= min_lead < max_lead, got {w!r}")
        object.__setattr__(self, "irreversible_window_s", (float(w[0]), float(w[1])))
        if not (math.isfinite(self.irreversible_decay_s) and self.irreversible_decay_s > 0):
            raise ValueError(f"restraints['irreversible_decay_s'] must be > 0 s, got {self.irreversible_decay_s!r}")


class Restraints:
    """State machine driven by the Discrete(3) action: 0 idle (release), 1 reversible on, 2 fire (latched)."""

    def __init__(self, config: RestraintConfig) -> None:
        self.config = config
        self.reset()

    def reset(self) -> None:
        self.reversible_on_time: float | None = None  # start of the current reversible activation
        self.first_reversible_time: float | None = None
        self.irreversible_time: float | None = None
        self.reversible_activations = 0

    @property
    def reversible_on(self) -> bool:
        return self.reversible_on_time is not None

    @property
    def fired(self) -> bool:
        return self.irreversible_time is not None

    def apply(self, action: int, t: float) -> None:
        if action not in (IDLE, REVERSIBLE, FIRE):
            raise ValueError(f"action must be 0, 1 or 2, got {action!r}")
        if action == FIRE and not self.fired:
            self.irreversible_time = t
        want_reversible = action != IDLE or self.fired  # firing implies the reversible stage
        if want_reversible and not self.reversible_on:
            self.reversible_on_time = t
            self.reversible_activations += 1
            if self.first_reversible_time is None:
                self.first_reversible_time = t
        elif not want_reversible and self.reversible_on:
            self.reversible_on_time = None

    def reversible_readiness(self, t: float) -> float:
        """Share of belt slack taken up at time t (linear take-up)."""
        if self.reversible_on_time is None:
            return 0.0
        return min(1.0, max(0.0, (t - self.reversible_on_time) / self.config.reversible_takeup_s))

    def irreversible_readiness(self, t_contact: float) -> float:
        """Effect of the irreversible fire at contact: 1 inside the window, ramp up before min_lead, decay after max_lead."""
        if self.irreversible_time is None:
            return 0.0
        lead = t_contact - self.irreversible_time
        lo, hi = self.config.irreversible_window_s
        if lead < lo:
            return max(0.0, lead / lo) if lo > 0 else 1.0
        if lead <= hi:
            return 1.0
        return math.exp(-(lead - hi) / self.config.irreversible_decay_s)
