"""Rule-based activation policies with stable-baselines3's `predict` interface.

- `IdlePolicy`: never activates anything, the floor of every comparison;
- `TTCThresholdPolicy`: fire each restraint when the estimated TTC stays below its threshold;
  its parameters load from and save to a JSON rule file (`precrash tune-rule` writes them);
- `HindsightPolicy`: knows the episode's contact time (not causal), the upper bound.
"""

from __future__ import annotations

import json
import math
import numbers
import os
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from precrash_env.observation import EGO_FEATURES, OBJECT_FEATURES
from precrash_env.restraints import FIRE, IDLE, REVERSIBLE

_NF = len(OBJECT_FEATURES)
_PRESENT, _TTC = OBJECT_FEATURES.index("present"), OBJECT_FEATURES.index("ttc")
_X, _Y, _VX, _VY = (OBJECT_FEATURES.index(f) for f in ("x", "y", "vx", "vy"))
_FIRED = EGO_FEATURES.index("irreversible_fired") - len(EGO_FEATURES)  # counted from the observation's end
RULE_FORMAT = "precrash-rule"
RULE_FORMAT_VERSION = 1


def as_batch(observation: Any) -> tuple[np.ndarray, bool]:
    """(n, obs_dim) float64 view of one observation or a batch, and whether it was one."""
    obs = np.asarray(observation, dtype=np.float64)
    single = obs.ndim == 1
    batch = obs[None] if single else obs
    if batch.ndim != 2:
        raise ValueError(f"observation must have shape (obs_dim,) or (n_envs, obs_dim), got {obs.shape}")
    return batch, single


class IdlePolicy:
    """Never activates anything: the baseline of every comparison."""

    def reset(self) -> None:
        pass

    def predict(self, observation: np.ndarray, state: object = None, episode_start: np.ndarray | None = None,
                deterministic: bool = True) -> tuple[Any, None]:
        batch, single = as_batch(observation)
        action = np.full(batch.shape[0], IDLE, dtype=np.int64)
        return (action[0] if single else action), None


class TTCThresholdPolicy:
    """Fire each restraint when the estimated TTC stays below its threshold for N frames.

    The TTC is read from the "objects" observation only (the perceiver's
    estimate, never ground truth). Defaults fit the default actuator timing:
    the reversible pretensioner needs 0.2 s, so it goes on at 1.0 s; the
    irreversible window is 30-250 ms before contact, and with one cycle of
    perception latency plus N = 2 confirming frames a 0.25 s threshold fires
    ~90-190 ms before contact at 30-50 ms cycles.
    """

    def __init__(self, reversible_ttc_s: float = 1.0, irreversible_ttc_s: float = 0.25,
                 confirm_frames: int = 2, min_closing_speed_mps: float = 0.0) -> None:
        for name, v in (("reversible_ttc_s", reversible_ttc_s), ("irreversible_ttc_s", irreversible_ttc_s),
                        ("min_closing_speed_mps", min_closing_speed_mps)):
            if isinstance(v, bool) or not (isinstance(v, numbers.Real) and math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")
        if reversible_ttc_s == 0:
            raise ValueError("reversible_ttc_s must be > 0 s, got 0")
        if not (isinstance(confirm_frames, numbers.Integral) and not isinstance(confirm_frames, bool)
                and confirm_frames >= 1):
            raise ValueError(f"confirm_frames must be an int >= 1, got {confirm_frames!r}")
        self.reversible_ttc_s = float(reversible_ttc_s)
        self.irreversible_ttc_s = float(irreversible_ttc_s)  # 0: the irreversible stage never fires
        self.confirm_frames = int(confirm_frames)
        # gate: objects closing slower than this (m/s, range rate to the sensor frame's origin) are ignored;
        # an estimated box that overlaps the ego (TTC 0) while it hardly approaches is a perception artefact
        self.min_closing_speed_mps = float(min_closing_speed_mps)
        self.reset()

    @property
    def params(self) -> dict[str, float | int]:
        return {"reversible_ttc_s": self.reversible_ttc_s, "irreversible_ttc_s": self.irreversible_ttc_s,
                "confirm_frames": self.confirm_frames, "min_closing_speed_mps": self.min_closing_speed_mps}

    def __repr__(self) -> str:
        return f"TTCThresholdPolicy({', '.join(f'{k}={v!r}' for k, v in self.params.items())})"

    def reset(self) -> None:
        self._rev = np.zeros(0, dtype=np.int64)
        self._irr = np.zeros(0, dtype=np.int64)
        self._fired = np.zeros(0, dtype=bool)

    @staticmethod
    def min_ttc(obs: np.ndarray, min_closing_speed_mps: float = 0.0) -> np.ndarray:
        """Smallest estimated TTC over present objects, per row of a (n, obs_dim) batch (inf if none); with
        `min_closing_speed_mps` > 0 only over objects whose range rate closes at least that fast."""
        k = (obs.shape[1] - len(EGO_FEATURES)) // _NF
        if k < 1 or k * _NF + len(EGO_FEATURES) != obs.shape[1]:
            raise ValueError(f"observation of size {obs.shape[1]} is not an 'objects' observation")
        rows = obs[:, : k * _NF].reshape(obs.shape[0], k, _NF)
        keep = rows[..., _PRESENT] > 0.5
        if min_closing_speed_mps > 0:
            x, y, vx, vy = (rows[..., i] for i in (_X, _Y, _VX, _VY))
            r = np.maximum(np.hypot(x, y), 1e-6)
            keep &= -(x * vx + y * vy) / r >= min_closing_speed_mps
        ttc = np.where(keep, rows[..., _TTC], np.inf)
        return ttc.min(axis=1)

    def predict(self, observation: np.ndarray, state: object = None, episode_start: np.ndarray | None = None,
                deterministic: bool = True) -> tuple[np.ndarray, None]:
        batch, single = as_batch(observation)
        n = batch.shape[0]
        if self._rev.shape[0] != n:
            self._rev, self._irr, self._fired = np.zeros(n, np.int64), np.zeros(n, np.int64), np.zeros(n, bool)
        if episode_start is not None:
            start = np.asarray(episode_start, dtype=bool).reshape(n)
            self._rev[start], self._irr[start], self._fired[start] = 0, 0, False
        # a latched fire that the observation does not show (its irreversible_fired flag is 0) belongs to
        # an earlier episode: a new one began without reset() or episode_start, so start it afresh
        stale = self._fired & (batch[:, _FIRED] < 0.5)
        self._rev[stale], self._irr[stale], self._fired[stale] = 0, 0, False
        ttc = self.min_ttc(batch, self.min_closing_speed_mps)
        self._rev = np.where(ttc < self.reversible_ttc_s, self._rev + 1, 0)
        self._irr = np.where(ttc < self.irreversible_ttc_s, self._irr + 1, 0)
        self._fired |= self._irr >= self.confirm_frames
        action = np.where(self._fired, FIRE, np.where(self._rev >= self.confirm_frames, REVERSIBLE, IDLE))
        return (action[0] if single else action), None

    # --- rule files ------------------------------------------------------------------------
    def to_json(self, **provenance: Any) -> dict[str, Any]:
        return {"format": RULE_FORMAT, "format_version": RULE_FORMAT_VERSION, "rule": "ttc-threshold",
                "params": self.params, **provenance}

    @classmethod
    def from_json(cls, payload: Any, where: str = "rule") -> "TTCThresholdPolicy":
        if not isinstance(payload, dict) or payload.get("format") != RULE_FORMAT:
            raise ValueError(f"{where}: not a rule file (format {RULE_FORMAT!r} expected)")
        if payload.get("format_version") != RULE_FORMAT_VERSION or payload.get("rule") != "ttc-threshold":
            raise ValueError(f"{where}: rule {payload.get('rule')!r} version {payload.get('format_version')!r} is not "
                             f"a 'ttc-threshold' rule of version {RULE_FORMAT_VERSION}")
        params = payload.get("params")
        allowed = {"reversible_ttc_s", "irreversible_ttc_s", "confirm_frames", "min_closing_speed_mps"}
        if not isinstance(params, dict) or set(params) - allowed:
            raise ValueError(f"{where}: 'params' must be a dict with keys from {sorted(allowed)}, got {params!r}")
        try:
            return cls(**params)
        except ValueError as err:
            raise ValueError(f"{where}: {err}") from None

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> "TTCThresholdPolicy":
        try:
            payload = json.loads(Path(path).read_text())
        except json.JSONDecodeError as err:
            raise ValueError(f"{os.fspath(path)}: not JSON ({err})") from None
        return cls.from_json(payload, os.fspath(path))


class HindsightPolicy:
    """The upper bound, not causal: told each episode's contact time, it switches the reversible
    stage on `reversible_lead_s` and fires `irreversible_lead_s` before it (never without contact).

    The harness calls `begin_episodes(contact_times, cycle_time_s)` before the first step
    (`policies.evaluate.run_episodes` from a dry run, `policies.offline.rollout` from the
    bank); step k of row i is at k * cycle_time_s.
    """

    needs_contact_time = True

    def __init__(self, irreversible_lead_s: float = 0.25, reversible_lead_s: float = 1.0) -> None:
        for name, v in (("irreversible_lead_s", irreversible_lead_s), ("reversible_lead_s", reversible_lead_s)):
            if isinstance(v, bool) or not (isinstance(v, numbers.Real) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0 s, got {v!r}")
        self.irreversible_lead_s = float(irreversible_lead_s)
        self.reversible_lead_s = float(reversible_lead_s)
        self._contact = np.zeros(0)
        self._k = np.zeros(0, np.int64)
        self._dt = math.nan

    def reset(self) -> None:
        self._k[:] = 0

    def begin_episodes(self, contact_times: Sequence[float | None], cycle_time_s: float) -> None:
        self._contact = np.array([math.inf if t is None else float(t) for t in contact_times])
        self._k = np.zeros(len(self._contact), np.int64)
        self._dt = float(cycle_time_s)

    def predict(self, observation: np.ndarray, state: object = None, episode_start: np.ndarray | None = None,
                deterministic: bool = True) -> tuple[Any, None]:
        batch, single = as_batch(observation)
        if batch.shape[0] != self._contact.shape[0]:
            raise RuntimeError(f"HindsightPolicy: {batch.shape[0]} observation rows but contact times for "
                               f"{self._contact.shape[0]}; call begin_episodes() before the episode")
        if episode_start is not None:
            self._k[np.asarray(episode_start, dtype=bool).reshape(-1)] = 0
        lead = self._contact - self._k * self._dt
        self._k += 1
        action = np.where(lead <= self.irreversible_lead_s + 1e-9, FIRE,
                          np.where(lead <= self.reversible_lead_s + 1e-9, REVERSIBLE, IDLE))
        return (action[0] if single else action), None
