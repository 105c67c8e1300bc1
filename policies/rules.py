"""Rule-based activation policies with stable-baselines3's `predict` interface."""

from __future__ import annotations

import math
import numbers

import numpy as np

from precrash_env.observation import EGO_FEATURES, OBJECT_FEATURES
from precrash_env.restraints import FIRE, IDLE, REVERSIBLE

_NF = len(OBJECT_FEATURES)
_PRESENT, _TTC = OBJECT_FEATURES.index("present"), OBJECT_FEATURES.index("ttc")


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
                 confirm_frames: int = 2) -> None:
        for name, v in (("reversible_ttc_s", reversible_ttc_s), ("irreversible_ttc_s", irreversible_ttc_s)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0 s, got {v!r}")
        if not (isinstance(confirm_frames, numbers.Integral) and not isinstance(confirm_frames, bool)
                and confirm_frames >= 1):
            raise ValueError(f"confirm_frames must be an int >= 1, got {confirm_frames!r}")
        self.reversible_ttc_s = float(reversible_ttc_s)
        self.irreversible_ttc_s = float(irreversible_ttc_s)
        self.confirm_frames = int(confirm_frames)
        self.reset()

    def reset(self) -> None:
        self._rev = np.zeros(0, dtype=np.int64)
        self._irr = np.zeros(0, dtype=np.int64)
        self._fired = np.zeros(0, dtype=bool)

    @staticmethod
    def min_ttc(obs: np.ndarray) -> np.ndarray:
        """Smallest estimated TTC over present objects, per row of a (n, obs_dim) batch (inf if none)."""
        k = (obs.shape[1] - len(EGO_FEATURES)) // _NF
        if k < 1 or k * _NF + len(EGO_FEATURES) != obs.shape[1]:
            raise ValueError(f"observation of size {obs.shape[1]} is not an 'objects' observation")
        rows = obs[:, : k * _NF].reshape(obs.shape[0], k, _NF)
        ttc = np.where(rows[..., _PRESENT] > 0.5, rows[..., _TTC], np.inf)
        return ttc.min(axis=1)

    def predict(self, observation: np.ndarray, state: object = None, episode_start: np.ndarray | None = None,
                deterministic: bool = True) -> tuple[np.ndarray, None]:
        obs = np.asarray(observation, dtype=np.float64)
        single = obs.ndim == 1
        batch = obs[None] if single else obs
        if batch.ndim != 2:
            raise ValueError(f"observation must have shape (obs_dim,) or (n_envs, obs_dim), got {obs.shape}")
        n = batch.shape[0]
        if self._rev.shape[0] != n:
            self._rev, self._irr, self._fired = np.zeros(n, np.int64), np.zeros(n, np.int64), np.zeros(n, bool)
        if episode_start is not None:
            start = np.asarray(episode_start, dtype=bool).reshape(n)
            self._rev[start], self._irr[start], self._fired[start] = 0, 0, False
        ttc = self.min_ttc(batch)
        self._rev = np.where(ttc < self.reversible_ttc_s, self._rev + 1, 0)
        self._irr = np.where(ttc < self.irreversible_ttc_s, self._irr + 1, 0)
        self._fired |= self._irr >= self.confirm_frames
        action = np.where(self._fired, FIRE, np.where(self._rev >= self.confirm_frames, REVERSIBLE, IDLE))
        return (action[0] if single else action), None
