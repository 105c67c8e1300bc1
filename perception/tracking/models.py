"""Motion models on one shared state [x, y, vx, vy, ax, ay, omega] (m, m/s, m/s^2, rad/s).

Every model maps the full 7-vector, so an IMM can mix them without state augmentation:
components a model does not use are carried unchanged, without process noise.

- `CVModel`: constant velocity, white-noise acceleration of spectral density `q_accel`.
- `CAModel`: constant acceleration, white-noise jerk of density `q_jerk`.
- `CTModel`: coordinated turn at rate omega (speed constant, velocity rotating), linearised
  (EKF) around the current state; white-noise acceleration `q_accel` plus a random-walk turn
  rate of density `q_omega`.

`predict(x, P, dt)` takes one state (7,) and covariance (7, 7) or a batch (..., 7) /
(..., 7, 7) and returns the predicted pair.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

__all__ = ["IAX", "IAY", "IVX", "IVY", "IW", "IX", "IY", "STATE_DIM", "CAModel", "CTModel", "CVModel", "LinearModel", "MotionModel"]

STATE_DIM = 7
IX, IY, IVX, IVY, IAX, IAY, IW = range(7)


def _check_dt(dt: float) -> float:
    dt = float(dt)
    if not np.isfinite(dt) or dt < 0:
        raise ValueError(f"dt must be finite and >= 0 (s), got {dt}")
    return dt


def _wna_block(dt: float, q: float) -> np.ndarray:
    """Discrete white-noise-acceleration covariance of one (position, velocity) pair."""
    return q * np.array([[dt ** 3 / 3.0, dt ** 2 / 2.0], [dt ** 2 / 2.0, dt]])


class MotionModel(ABC):
    """A motion model on the shared state [x, y, vx, vy, ax, ay, omega]."""

    name = "base"

    def cached_matrix(self, dt: float) -> np.ndarray:
        """`matrix(dt)` of a linear model, cached for the last dt."""
        cache = self.__dict__.get("_matrix_cache")
        if cache is None or cache[0] != dt:
            cache = (dt, self.matrix(dt))
            object.__setattr__(self, "_matrix_cache", cache)
        return cache[1]

    def cached_noise(self, dt: float) -> np.ndarray:
        """`noise(dt)`, cached for the last dt (frames come at a constant cycle time)."""
        cache = self.__dict__.get("_noise_cache")
        if cache is None or cache[0] != dt:
            cache = (dt, self.noise(dt))
            object.__setattr__(self, "_noise_cache", cache)
        return cache[1]

    @abstractmethod
    def transition(self, x: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """(f(x), Jacobian F) for states (..., 7): F has shape (..., 7, 7)."""

    @abstractmethod
    def noise(self, dt: float) -> np.ndarray:
        """(7, 7) process noise covariance over a step dt."""

    def predict(self, x: np.ndarray, P: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        dt = _check_dt(dt)
        fx, F = self.transition(np.asarray(x, dtype=np.float64), dt)
        P = F @ P @ np.swapaxes(F, -1, -2) + self.cached_noise(dt)
        return fx, 0.5 * (P + np.swapaxes(P, -1, -2))


class LinearModel(MotionModel):
    """A model with a constant transition matrix per dt: f(x) = F x."""

    @abstractmethod
    def matrix(self, dt: float) -> np.ndarray:
        """(7, 7) transition matrix over a step dt."""

    def transition(self, x, dt):
        F = np.broadcast_to(self.cached_matrix(dt), x.shape[:-1] + (STATE_DIM, STATE_DIM))
        return (F @ x[..., None])[..., 0], F


@dataclass(frozen=True)
class CVModel(LinearModel):
    q_accel: float = 1.0  # (m/s^2)^2 / Hz
    name: str = "CV"

    def matrix(self, dt):
        F = np.eye(STATE_DIM)
        F[IX, IVX] = F[IY, IVY] = dt
        return F

    def noise(self, dt):
        Q = np.zeros((STATE_DIM, STATE_DIM))
        b = _wna_block(dt, self.q_accel)
        Q[np.ix_([IX, IVX], [IX, IVX])] = b
        Q[np.ix_([IY, IVY], [IY, IVY])] = b
        return Q


@dataclass(frozen=True)
class CAModel(LinearModel):
    q_jerk: float = 10.0  # (m/s^3)^2 / Hz
    name: str = "CA"

    def matrix(self, dt):
        F = np.eye(STATE_DIM)
        F[IX, IVX] = F[IY, IVY] = dt
        F[IX, IAX] = F[IY, IAY] = 0.5 * dt * dt
        F[IVX, IAX] = F[IVY, IAY] = dt
        return F

    def noise(self, dt):
        q = self.q_jerk
        b = q * np.array([[dt ** 5 / 20, dt ** 4 / 8, dt ** 3 / 6],
                          [dt ** 4 / 8, dt ** 3 / 3, dt ** 2 / 2],
                          [dt ** 3 / 6, dt ** 2 / 2, dt]])
        Q = np.zeros((STATE_DIM, STATE_DIM))
        Q[np.ix_([IX, IVX, IAX], [IX, IVX, IAX])] = b
        Q[np.ix_([IY, IVY, IAY], [IY, IVY, IAY])] = b
        return Q


@dataclass(frozen=True)
class CTModel(MotionModel):
    q_accel: float = 0.5  # (m/s^2)^2 / Hz
    q_omega: float = 0.2  # (rad/s)^2 / Hz
    name: str = "CT"

    def transition(self, x, dt):
        vx, vy, w = x[..., IVX], x[..., IVY], x[..., IW]
        wt = w * dt
        s, c = np.sin(wt), np.cos(wt)
        small = np.abs(w) < 1e-6
        w_safe = np.where(small, 1.0, w)
        # sin(wT)/w and (1 - cos(wT))/w, with their small-omega limits
        a = np.where(small, dt, s / w_safe)
        b = np.where(small, 0.5 * w * dt * dt, (1.0 - c) / w_safe)
        fx = x.copy()
        fx[..., IX] = x[..., IX] + a * vx - b * vy
        fx[..., IY] = x[..., IY] + b * vx + a * vy
        fx[..., IVX] = c * vx - s * vy
        fx[..., IVY] = s * vx + c * vy
        da = np.where(small, -w * dt ** 3 / 3.0, (dt * c) / w_safe - s / w_safe ** 2)  # d/dw sin(wT)/w
        db = np.where(small, 0.5 * dt * dt, (dt * s) / w_safe - (1.0 - c) / w_safe ** 2)  # d/dw (1-cos)/w
        F = np.broadcast_to(np.eye(STATE_DIM), x.shape[:-1] + (STATE_DIM, STATE_DIM)).copy()
        F[..., IX, IVX], F[..., IX, IVY], F[..., IX, IW] = a, -b, da * vx - db * vy
        F[..., IY, IVX], F[..., IY, IVY], F[..., IY, IW] = b, a, db * vx + da * vy
        F[..., IVX, IVX], F[..., IVX, IVY], F[..., IVX, IW] = c, -s, -dt * (s * vx + c * vy)
        F[..., IVY, IVX], F[..., IVY, IVY], F[..., IVY, IW] = s, c, dt * (c * vx - s * vy)
        return fx, F

    def noise(self, dt):
        Q = np.zeros((STATE_DIM, STATE_DIM))
        b = _wna_block(dt, self.q_accel)
        Q[np.ix_([IX, IVX], [IX, IVX])] = b
        Q[np.ix_([IY, IVY], [IY, IVY])] = b
        Q[IW, IW] = self.q_omega * dt
        return Q
