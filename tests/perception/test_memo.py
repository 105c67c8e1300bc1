"""`perception.memo.by_identity`: cached per object, never across distinct objects."""

import math
from dataclasses import dataclass

import numpy as np

from perception.memo import by_identity


@dataclass(frozen=True)
class _Config:
    a: float


def test_results_are_cached_per_object_and_scalar():
    calls = []

    @by_identity
    def f(cfg: _Config, k: float) -> float:
        calls.append((cfg, k))
        return cfg.a * k

    one, same_values = _Config(2.0), _Config(2.0)
    assert f(one, 3.0) == 6.0 and f(one, 3.0) == 6.0
    assert len(calls) == 1  # the second call was a hit
    assert f(one, 4.0) == 8.0 and len(calls) == 2  # scalars by value
    assert f(same_values, 3.0) == 6.0 and len(calls) == 3  # an equal but distinct object is another key


def test_results_stay_right_past_the_cache_bound():
    @by_identity
    def g(cfg: _Config) -> float:
        return cfg.a

    configs = [_Config(float(i)) for i in range(600)]
    assert [g(c) for c in configs] == [c.a for c in configs]
    assert g(configs[-1]) == configs[-1].a


def test_scalars_are_keyed_by_type_and_value():
    @by_identity
    def kind(x) -> str:
        return type(x).__name__

    # 1 == 1.0 == True, but a cached result must not answer for another type (e.g. an int count for a float)
    assert [kind(1), kind(1.0), kind(True), kind(1)] == ["int", "float", "bool", "int"]
    # numpy scalars are keyed by value too: fresh objects of the same value hit
    calls = []

    @by_identity
    def half(x: float) -> float:
        calls.append(x)
        return 0.5 * x

    assert half(np.float64(3.0)) == half(np.float64(3.0)) == 1.5 and len(calls) == 1
    assert half(np.int64(4)) == half(np.int64(4)) == 2.0 and len(calls) == 2
    # 0.0 == -0.0, but a result may depend on the sign (atan2, copysign, 1 / x)
    assert [kind_sign(0.0), kind_sign(-0.0)] == [1.0, -1.0]
    assert [kind_sign(np.float32(0.0)), kind_sign(np.float32(-0.0))] == [1.0, -1.0]  # numpy floats too


@by_identity
def kind_sign(x: float) -> float:
    return math.copysign(1.0, x)
