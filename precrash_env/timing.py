"""Per-episode timing facts: when the subject of an episode became visible, when the policy was first told
about it, and how long the trigger took from first visibility.

The *subject* is the object the ego hits, or, in an episode without contact, the object that came
closest (centre to centre). Objects are numbered as in the sensor-frame truth: 1, 2, ... in the order
of `world.others` (1 is the scenario's target).

- first_visible_time: the first observation time at which some part of the subject is in a sensor's
  field of view, within range and not hidden (`World.visible_fraction` > 0).
- first_reported_time: the first observation time at which an estimate the policy sees (after the
  perception latency) lies within `REPORT_GATE_M` of the subject's centre at the time of the frame
  that estimate describes.
- time_to_trigger: irreversible fire time minus first_visible_time (None: no fire or never visible).
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

from perception.evaluation.matching import DEFAULT_GATE_M
from perception.types import ObjectEstimate

REPORT_GATE_M = DEFAULT_GATE_M  # an estimate this close to the subject's centre reports it


class TimingFacts:
    """Accumulates the facts over one episode's observations (`observe` once per observation)."""

    def __init__(self, latency_cycles: int) -> None:
        self.first_visible: dict[int, float] = {}
        self.first_reported: dict[int, float] = {}
        self.closest: dict[int, float] = {}
        self._frames: deque[dict[int, tuple[float, float]]] = deque(maxlen=latency_cycles + 1)
        self._others: list = []

    def observe(self, env: Any, seen: list[ObjectEstimate]) -> None:
        t, w, sensor = env.time, env.world, env.settings.sensor
        ex, ey = w.ego.position
        self._others = w.others
        frame = {}
        for i, obj in enumerate(w.others, start=1):
            st = w.to_sensor_frame(sensor, obj, i)
            frame[i] = (st.x, st.y)
            d = math.hypot(obj.position[0] - ex, obj.position[1] - ey)
            self.closest[i] = min(self.closest.get(i, math.inf), d)
            if i not in self.first_visible and w.visible_fraction(sensor, obj) > 0.0:
                self.first_visible[i] = t
        self._frames.append(frame)
        if seen and len(self._frames) == self._frames.maxlen:
            described = self._frames[0]  # the frame the estimates seen now were made from
            for i, (x, y) in described.items():
                if i not in self.first_reported and any(
                        math.hypot(e.x - x, e.y - y) <= REPORT_GATE_M for e in seen):
                    self.first_reported[i] = t

    def facts(self, collided_with: Any, irreversible_time: float | None) -> dict[str, Any]:
        """The facts so far (final once the episode is over), as the env's `info` carries them."""
        if collided_with is not None:
            subject = self._others.index(collided_with) + 1
        else:
            subject = min(self.closest, key=lambda i: (self.closest[i], i)) if self.closest else None
        visible = self.first_visible.get(subject)
        return {
            "subject_id": subject,
            "first_visible_time": visible,
            "first_reported_time": self.first_reported.get(subject),
            "time_to_trigger": None if visible is None or irreversible_time is None else irreversible_time - visible,
        }
