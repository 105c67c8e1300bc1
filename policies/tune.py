"""Tune the TTC rule for mean episode reward on training seeds: an exhaustive grid on a perception bank.

Every grid point is scored by `policies.offline.rollout` on the same banked episodes, so the
search costs ~1 s per point for 2,000 episodes whatever the perceiver; the best point
(first in grid order on ties) wins, so the result is deterministic.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np
from tqdm import tqdm

from policies.evaluate import summarise
from policies.offline import banked_settings, rollout
from policies.rules import TTCThresholdPolicy

DEFAULT_GRID: dict[str, tuple[float, ...]] = {
    "reversible_ttc_s": (0.4, 1.0),
    # 0: never fire (the reversible stage alone), a candidate where the perceiver's TTC is too noisy
    "irreversible_ttc_s": (0.0, 0.05, 0.1, 0.15, 0.175, 0.2, 0.25, 0.3),
    "confirm_frames": (1, 2, 3, 4, 6, 8, 12),
    "min_closing_speed_mps": (0.0, 1.0, 2.0),  # gate: 0 off
}


@dataclass
class TuningResult:
    best: TTCThresholdPolicy
    best_reward: float
    default_reward: float
    rows: list[dict[str, Any]] = field(default_factory=list)  # every grid point: params, mean reward, rates

    def table(self, top: int = 10) -> str:
        rows = sorted(self.rows, key=lambda r: -r["mean_reward"])[:top]
        head = (f"{'rev s':>6} {'irr s':>6} {'N':>2} {'gate':>4} {'mean reward':>11} {'in-window %':>11} "
                f"{'false fires':>11}")
        lines = [head]
        for r in rows:
            iw = "-" if math.isnan(r["in_window_rate"]) else f"{100 * r['in_window_rate']:.1f}"
            lines.append(f"{r['reversible_ttc_s']:6.3f} {r['irreversible_ttc_s']:6.3f} {r['confirm_frames']:2d} "
                         f"{r['min_closing_speed_mps']:4.1f} "
                         f"{r['mean_reward']:11.4f} {iw:>11} {r['false_fires']:11d}")
        return "\n".join(lines)


def check_grid(grid: dict[str, Sequence[Any]]) -> dict[str, tuple]:
    allowed = set(DEFAULT_GRID)
    if not isinstance(grid, dict) or set(grid) - allowed or not grid:
        raise ValueError(f"grid must be a dict with keys from {sorted(allowed)}, got {grid!r}")
    out = {k: tuple(grid.get(k, (TTCThresholdPolicy().params[k],))) for k in DEFAULT_GRID}
    for k, values in out.items():
        if not values:
            raise ValueError(f"grid[{k!r}] is empty")
        for v in values:  # the constructor's checks, value by value
            TTCThresholdPolicy(**{**TTCThresholdPolicy().params, k: v})
    return out


def tune_rule(env_id: str, config: dict, seeds: Sequence[int] | None = None,
              grid: dict[str, Sequence[Any]] | None = None, progress: bool = True) -> TuningResult:
    """Grid search of `TTCThresholdPolicy` for mean reward over the banked episodes `seeds` of `config["bank"]`."""
    grid = check_grid(grid or DEFAULT_GRID)
    settings = banked_settings(env_id, config)
    seeds = settings.bank.seeds if seeds is None else [int(s) for s in seeds]
    points = list(itertools.product(*grid.values()))
    rows = []
    for values in tqdm(points, desc="tune-rule", unit="point", disable=not progress):
        params = dict(zip(grid, values))
        s = summarise(rollout(TTCThresholdPolicy(**params), env_id, config, seeds))
        rows.append({**params, "mean_reward": s.mean_reward, "in_window_rate": s.in_window_rate,
                     "false_fires": s.false_fires, "early": s.early, "late": s.late, "misses": s.misses})
    rewards = np.array([r["mean_reward"] for r in rows])
    best = rows[int(np.argmax(rewards))]
    default = summarise(rollout(TTCThresholdPolicy(), env_id, config, seeds)).mean_reward
    policy = TTCThresholdPolicy(**{k: best[k] for k in grid})
    return TuningResult(policy, float(best["mean_reward"]), float(default), rows)
