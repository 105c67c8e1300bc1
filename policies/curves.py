"""Operating curves: in-window rate against false-fire rate as a policy's fire threshold moves.

A safety engineer picks an operating point, not one reward. For one perceiver's bank this sweeps
the TTC rule's irreversible threshold (every other rule parameter fixed) and, for a fitted-stopping
policy, its fire margin (`StoppingPolicy.fire_margin`: fire only where the fitted advantage exceeds
it); `trained_curve` puts policies trained at several values of a parameter (the reward's false-fire
cost) on the same axes. Every point is scored offline on the same banked episodes
(`policies.offline.rollout`), with paired bootstrap intervals from `policies.compare`.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

from policies.compare import compare
from policies.offline import rollout
from policies.rules import TTCThresholdPolicy


@dataclass(frozen=True)
class CurvePoint:
    curve: str  # e.g. "ttc rule" or "rl-mixed-imm-eot margin"
    parameter: str  # the swept parameter
    value: float
    in_window_rate: tuple[float, float, float]  # estimate, low, high
    false_fire_rate: tuple[float, float, float]
    mean_reward: tuple[float, float, float]
    collisions: int
    false_fires: int


def _check_values(values: Sequence[float], name: str) -> list[float]:
    out = list(values)
    if not out or any(isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0
                      for v in out):
        raise ValueError(f"{name} must be a non-empty list of finite numbers >= 0, got {values!r}")
    return [float(v) for v in out]


def _points(curve: str, parameter: str, values: list[float], policies: list[Any], env_id: str, config: dict,
            bootstrap: int) -> list[CurvePoint]:
    records = {str(i): rollout(p, env_id, config) for i, p in enumerate(policies)}
    c = compare(records, "0", n=bootstrap, seed=0)
    out = []
    for i, v in enumerate(values):
        recs = records[str(i)]
        iv = c.intervals[str(i)]
        out.append(CurvePoint(curve, parameter, v, iv["in_window_rate"], iv["false_fire_rate"], iv["mean_reward"],
                              sum(r.collision for r in recs), sum(r.outcome == "false_fire" for r in recs)))
    return out


def rule_curve(env_id: str, config: dict, thresholds: Sequence[float], rule: TTCThresholdPolicy | None = None,
               bootstrap: int = 2000) -> list[CurvePoint]:
    """The TTC rule (default: `TTCThresholdPolicy()`) at each irreversible TTC threshold (s), on the bank of
    config['bank']."""
    values = _check_values(thresholds, "thresholds")
    base = (rule or TTCThresholdPolicy()).params
    policies = [TTCThresholdPolicy(**{**base, "irreversible_ttc_s": v}) for v in values]
    return _points("ttc rule", "irreversible_ttc_s", values, policies, env_id, config, bootstrap)


def margin_curve(env_id: str, config: dict, policy: Any, margins: Sequence[float], name: str = "stopping",
                 bootstrap: int = 2000) -> list[CurvePoint]:
    """A fitted-stopping policy at each fire margin (reward points), on the bank of config['bank']."""
    from policies.stopping import StoppingPolicy

    if not isinstance(policy, StoppingPolicy):
        raise TypeError(f"policy must be a StoppingPolicy (precrash train-stopping), got {type(policy).__name__}")
    values = _check_values(margins, "margins")
    policies = []
    for m in values:
        p = copy.copy(policy)
        p.fire_margin = m
        p.reset()
        policies.append(p)
    return _points(f"{name} margin", "fire_margin", values, policies, env_id, config, bootstrap)


def trained_curve(env_id: str, config: dict, policies: Mapping[float, Any], parameter: str = "false_irreversible_cost",
                  name: str = "stopping", bootstrap: int = 2000) -> list[CurvePoint]:
    """One point per policy trained at a value of a training parameter (e.g. the reward's false-fire cost),
    in increasing order of the value, on the bank of config['bank']."""
    if not isinstance(policies, Mapping) or not policies:
        raise ValueError(f"policies must be a non-empty dict value -> policy, got {policies!r}")
    values = sorted(_check_values(list(policies), "policies' values"))
    return _points(f"{name} trained at {parameter}", parameter, values, [policies[v] for v in values], env_id,
                   config, bootstrap)
