"""Injury risk, restraint benefit, false-activation cost and episode outcome.

Risk model [EST]: MAIS3+ probability of the ego occupant as a logistic curve of
the ego delta-v, p = 1 / (1 + exp(-(b0 + b1 * dv_kmh))), the shape used by
delta-v based risk curves from crash databases (see REFERENCE.md). Defaults
b0 = -5.0, b1 = 0.1 per km/h: 1.8 % at 10 km/h, 12 % at 30 km/h, 50 % at 50 km/h.
Benefit = scale * risk * reduction, with reduction = 1 - (1 - e_r r_r)(1 - e_i r_i)
from the readiness r of each restraint at contact and its effectiveness e.
Rewards are in percentage points of MAIS3+ risk (scale = 100).

`contact_rewards` and `no_contact_rewards` score a finished episode from the restraints'
history; the env and the offline replay of a perception bank (`policies.offline`) both
call them, so both score alike.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from precrash_env.restraints import Restraints

# "undecided": cut by config["max_duration_s"] before the scenario's end, neither a crash nor a rejection
OUTCOMES = ("protected", "late", "early", "unprotected", "false_fire", "correct_rejection", "undecided", "pending")


@dataclass(frozen=True)
class RewardConfig:
    risk_b0: float = -5.0  # [EST]
    risk_b1_per_kmh: float = 0.1  # [EST]
    reversible_effectiveness: float = 0.15  # [EST] risk reduction of a fully tensioned belt
    irreversible_effectiveness: float = 0.4  # [EST] risk reduction of airbags fired in the window
    false_reversible_cost: float = 0.05  # [EST] per activation without a crash (comfort, trust)
    false_irreversible_cost: float = 20.0  # [EST] a fire without a crash (injury by the bag, repair)
    scale: float = 100.0  # reward units: percentage points of risk

    def __post_init__(self) -> None:
        for name in ("reversible_effectiveness", "irreversible_effectiveness"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0.0 <= v <= 1.0):
                raise ValueError(f"reward[{name!r}] must be in [0, 1], got {v!r}")
        for name in ("false_reversible_cost", "false_irreversible_cost", "scale", "risk_b1_per_kmh"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"reward[{name!r}] must be a finite number >= 0, got {v!r}")
        if not (isinstance(self.risk_b0, (int, float)) and math.isfinite(self.risk_b0)):
            raise ValueError(f"reward['risk_b0'] must be finite, got {self.risk_b0!r}")


def injury_risk(delta_v_mps: float, config: RewardConfig) -> float:
    """MAIS3+ probability for an ego delta-v (m/s)."""
    z = config.risk_b0 + config.risk_b1_per_kmh * delta_v_mps * 3.6
    return 1.0 / (1.0 + math.exp(-z))


def risk_reduction(reversible_readiness: float, irreversible_readiness: float, config: RewardConfig) -> float:
    return 1.0 - (1.0 - config.reversible_effectiveness * reversible_readiness) * (
        1.0 - config.irreversible_effectiveness * irreversible_readiness
    )


def contact_rewards(restraints: "Restraints", t_contact: float, delta_v: float, config: RewardConfig) -> dict[str, float]:
    """Reward components at the first contact: the injury risk removed by the restraints' readiness then."""
    out = zero_rewards()
    risk = injury_risk(delta_v, config)
    out["injury_reduction"] = config.scale * risk * risk_reduction(
        restraints.reversible_readiness(t_contact), restraints.irreversible_readiness(t_contact), config)
    return out


def no_contact_rewards(restraints: "Restraints", config: RewardConfig) -> dict[str, float]:
    """Reward components of a scenario that ended without contact: the cost of every activation."""
    out = zero_rewards()
    out["false_reversible"] = -config.false_reversible_cost * restraints.reversible_activations
    if restraints.fired:
        out["false_irreversible"] = -config.false_irreversible_cost
    return out


def classify(collision: bool, lead_time: float | None, fired: bool, window: tuple[float, float]) -> str:
    """Outcome of a finished episode."""
    if collision:
        if not fired or lead_time is None:
            return "unprotected"
        if lead_time < window[0]:
            return "late"
        if lead_time > window[1]:
            return "early"
        return "protected"
    return "false_fire" if fired else "correct_rejection"


def zero_rewards() -> dict[str, float]:
    return {"injury_reduction": 0.0, "false_reversible": 0.0, "false_irreversible": 0.0}
