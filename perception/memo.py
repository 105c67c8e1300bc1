"""`by_identity`: a cache keyed by the objects passed, not by their hash (frozen configs with many fields hash
in ~1-2 us, more than the per-frame functions that look them up)."""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import TypeVar

import numpy as np

T = TypeVar("T")

_SCALARS = (int, float, str, bool, type(None), np.integer, np.floating, np.bool_)


def by_identity(fn: Callable[..., T]) -> Callable[..., T]:
    """Cache fn's result per argument tuple, objects compared by identity and scalars by value (and type: 1,
    1.0 and True are three keys; 0.0 and -0.0 two). The arguments are kept alive with the result, so an id is never reused for
    another object while cached; at most 256 entries (then the cache starts again)."""
    cache: dict[tuple, tuple[tuple, T]] = {}

    @functools.wraps(fn)
    def cached(*args):
        # an object's key is its id, a scalar's a tuple (a float's with its sign: 0.0 == -0.0): the two never
        # collide; a list, not a generator: faster
        key = tuple([(type(a), a, math.copysign(1.0, a)) if isinstance(a, (float, np.floating)) else
                     (type(a), a) if isinstance(a, _SCALARS) else id(a) for a in args])
        hit = cache.get(key)
        if hit is not None:
            return hit[1]
        value = fn(*args)
        if len(cache) >= 256:
            cache.clear()
        cache[key] = (args, value)
        return value

    cached.cache_clear = cache.clear  # type: ignore[attr-defined]
    return cached
