"""`perception.memo.by_identity`: cached per object, never across distinct objects."""

from dataclasses import dataclass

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
