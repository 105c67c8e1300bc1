"""TTCThresholdPolicy on hand-built "objects" observations (layout of precrash_env.observation)."""

import numpy as np
import pytest

from policies.rules import TTCThresholdPolicy
from precrash_env.observation import EGO_FEATURES, OBJECT_FEATURES, ObservationConfig
from precrash_env.restraints import FIRE, IDLE, REVERSIBLE

NF = len(OBJECT_FEATURES)
K = 4
SIZE = K * NF + len(EGO_FEATURES)
P, TTC = OBJECT_FEATURES.index("present"), OBJECT_FEATURES.index("ttc")


def test_layout_assumptions():
    assert NF == 11 and len(EGO_FEATURES) == 4
    assert ObservationConfig().max_objects == K
    assert ObservationConfig().size == SIZE == 48
    assert (IDLE, REVERSIBLE, FIRE) == (0, 1, 2)


def obs(*objects: tuple[float, float], ego_speed: float = 0.0) -> np.ndarray:
    """objects: (present, ttc) per row; other features filled with plausible values."""
    o = np.zeros(SIZE, dtype=np.float32)
    for k, (present, ttc) in enumerate(objects):
        row = o[k * NF:(k + 1) * NF]
        row[:] = (present, 5.0, 1.0, -8.0, 0.0, -1.0, 0.0, 4.5, 1.8, 0.9, ttc)
    o[K * NF] = ego_speed
    return o


def ttc_obs(ttc: float, fired: bool = False) -> np.ndarray:
    o = obs((1.0, ttc))
    o[-1] = float(fired)  # the env's irreversible_fired flag: set from the step after a fire
    return o


def run(policy: TTCThresholdPolicy, ttcs, episode_start: bool = True) -> list[int]:
    """Actions over a TTC sequence; as in the env, the observation shows the fire from the step after it."""
    out, fired = [], False
    for i, t in enumerate(ttcs):
        o = ttc_obs(t)
        o[-1] = float(fired)
        a, state = policy.predict(o, episode_start=np.array([i == 0]) if episode_start else None)
        assert state is None
        out.append(int(a))
        fired |= int(a) == FIRE
    return out


def test_defaults():
    p = TTCThresholdPolicy()
    assert p.reversible_ttc_s == 1.0
    assert p.irreversible_ttc_s == 0.25
    assert p.confirm_frames == 2


def test_reference_sequence():
    # rev counter: 0 1 2 3 4 5 -> REVERSIBLE from frame 2; irr counter: 0 0 0 0 1 2 -> FIRE at frame 5.
    assert run(TTCThresholdPolicy(), [2.0, 0.9, 0.8, 0.3, 0.2, 0.15]) == [0, 0, 1, 1, 1, 2]


def test_single_frame_below_threshold_is_not_enough():
    # a one-frame dip resets the count
    assert run(TTCThresholdPolicy(), [0.9, 2.0, 0.9, 2.0, 0.2, 2.0, 0.2, 2.0]) == [0] * 8


def test_reversible_releases_when_ttc_rises():
    assert run(TTCThresholdPolicy(), [0.9, 0.9, 0.9, 5.0, 0.9]) == [0, 1, 1, 0, 0]


def test_fire_is_latched():
    acts = run(TTCThresholdPolicy(), [0.2, 0.2, 5.0, 10.0, 10.0, 0.9])
    assert acts == [0, 2, 2, 2, 2, 2]


def test_irreversible_counter_independent_of_reversible():
    # The irreversible count needs its own N consecutive frames below 0.25 s: below 1.0 s alone never fires.
    assert run(TTCThresholdPolicy(), [0.5] * 10) == [0] + [1] * 9
    assert run(TTCThresholdPolicy(), [0.24, 0.26, 0.24, 0.26, 0.24]) == [0, 1, 1, 1, 1]


def test_confirm_frames_three():
    p = TTCThresholdPolicy(reversible_ttc_s=1.0, irreversible_ttc_s=0.25, confirm_frames=3)
    assert run(p, [0.9, 0.8, 0.7, 0.2, 0.2, 0.2]) == [0, 0, 1, 1, 1, 2]


def test_confirm_frames_one_reacts_immediately():
    p = TTCThresholdPolicy(confirm_frames=1)
    assert run(p, [2.0, 0.9, 0.2]) == [0, 1, 2]


def test_threshold_is_strict():
    # "below" the threshold: exactly 1.0 s does not count
    p = TTCThresholdPolicy()
    assert run(p, [1.0, 1.0, 1.0]) == [0, 0, 0]


def test_absent_objects_ignored():
    p = TTCThresholdPolicy()
    # row 0 is absent with a tiny TTC column; row 1 is present and far away in time
    o = obs((0.0, 0.01), (1.0, 8.0))
    acts = [int(p.predict(o, episode_start=np.array([i == 0]))[0]) for i in range(5)]
    assert acts == [0] * 5
    # no object at all
    p.reset()
    empty = obs()
    assert [int(p.predict(empty)[0]) for _ in range(4)] == [0] * 4


def test_min_ttc_over_present_objects():
    b = np.stack([
        obs((1.0, 3.0), (1.0, 0.4), (0.0, 0.01)),
        obs((0.0, 0.1)),
        obs((1.0, 9.0), (1.0, 7.0), (1.0, 2.0), (1.0, 5.0)),
    ]).astype(np.float64)
    m = TTCThresholdPolicy.min_ttc(b)
    assert m[0] == pytest.approx(0.4)
    assert m[1] == np.inf
    assert m[2] == pytest.approx(2.0)


def test_any_present_row_counts():
    # the closest-in-time object may sit in any row, not only row 0
    p = TTCThresholdPolicy()
    o = obs((1.0, 9.0), (1.0, 8.0), (1.0, 7.0), (1.0, 0.1))
    assert [int(p.predict(o)[0]) for _ in range(2)] == [0, 2]


def test_batch_predict_keeps_per_row_counters():
    p = TTCThresholdPolicy()
    seqs = [
        [2.0, 0.9, 0.8, 0.3, 0.2, 0.15],
        [5.0, 5.0, 5.0, 5.0, 5.0, 5.0],
        [0.2, 0.2, 0.9, 0.9, 3.0, 3.0],
    ]
    expected = [
        [0, 0, 1, 1, 1, 2],
        [0, 0, 0, 0, 0, 0],
        [0, 2, 2, 2, 2, 2],
    ]
    got, fired = [], [False] * 3
    for step in range(6):
        b = np.stack([ttc_obs(s[step], f) for s, f in zip(seqs, fired)])
        assert b.shape == (3, 48)
        a, _ = p.predict(b, episode_start=np.array([step == 0] * 3))
        fired = [f or int(x) == 2 for f, x in zip(fired, a)]
        assert a.shape == (3,)
        got.append(a.tolist())
    assert np.array(got).T.tolist() == expected


def test_batch_matches_single_env_runs():
    rng = np.random.default_rng(1)
    seqs = rng.uniform(0.0, 1.5, size=(5, 30))
    batch_policy = TTCThresholdPolicy()
    fired = np.zeros(seqs.shape[0], bool)
    cols = []
    for i in range(seqs.shape[1]):
        a = batch_policy.predict(np.stack([ttc_obs(t, f) for t, f in zip(seqs[:, i], fired)]))[0]
        fired |= a == 2
        cols.append(a)
    batch_actions = np.stack(cols, axis=1)
    for r in range(seqs.shape[0]):
        assert batch_actions[r].tolist() == run(TTCThresholdPolicy(), seqs[r])


def test_episode_start_resets_only_that_row():
    p = TTCThresholdPolicy()
    b = np.stack([ttc_obs(0.1), ttc_obs(0.1)])
    p.predict(b)
    a, _ = p.predict(b)
    assert a.tolist() == [2, 2]
    # new episode in row 1 only: its latch and counters clear, row 0 stays fired
    b2 = np.stack([ttc_obs(5.0, fired=True), ttc_obs(0.1)])
    a, _ = p.predict(b2, episode_start=np.array([False, True]))
    assert a.tolist() == [2, 0]
    a, _ = p.predict(b2, episode_start=np.array([False, False]))
    assert a.tolist() == [2, 2]
    # reset of row 0 with a safe TTC
    b3 = np.stack([ttc_obs(5.0), ttc_obs(5.0, fired=True)])
    a, _ = p.predict(b3, episode_start=np.array([True, False]))
    assert a.tolist() == [0, 2]


def test_episode_start_clears_partial_counts():
    p = TTCThresholdPolicy()
    assert int(p.predict(ttc_obs(0.2))[0]) == 0  # one confirming frame
    # a new episode must not inherit it
    assert int(p.predict(ttc_obs(0.2), episode_start=np.array([True]))[0]) == 0
    assert int(p.predict(ttc_obs(0.2))[0]) == 2


def test_reset_clears_latch():
    p = TTCThresholdPolicy()
    assert run(p, [0.1, 0.1]) == [0, 2]
    assert int(p.predict(ttc_obs(5.0, fired=True))[0]) == 2
    p.reset()
    assert int(p.predict(ttc_obs(5.0))[0]) == 0
    assert int(p.predict(ttc_obs(0.1))[0]) == 0


def test_single_observation_returns_scalar():
    a, _ = TTCThresholdPolicy().predict(ttc_obs(5.0))
    assert np.ndim(a) == 0
    assert int(a) == IDLE


@pytest.mark.parametrize(
    "kwargs",
    [
        {"reversible_ttc_s": -1.0},
        {"irreversible_ttc_s": -0.25},
        {"reversible_ttc_s": 0.0},
        {"irreversible_ttc_s": float("nan")},
        {"reversible_ttc_s": float("inf")},
        {"confirm_frames": 0},
        {"confirm_frames": -2},
        {"confirm_frames": 1.5},
    ],
)
def test_bad_params_raise(kwargs):
    with pytest.raises(ValueError):
        TTCThresholdPolicy(**kwargs)


@pytest.mark.parametrize("size", [47, 49, 11, 3, 37 + 1])
def test_wrong_observation_size_raises(size):
    with pytest.raises(ValueError):
        TTCThresholdPolicy().predict(np.zeros(size, dtype=np.float32))


def test_wrong_observation_rank_raises():
    with pytest.raises(ValueError):
        TTCThresholdPolicy().predict(np.zeros((2, 3, 48), dtype=np.float32))


def test_other_max_objects_accepted():
    # 2 objects + ego = 26 features: a valid "objects" observation
    o = np.zeros(2 * NF + len(EGO_FEATURES), dtype=np.float32)
    o[NF + P], o[NF + TTC] = 1.0, 0.1
    p = TTCThresholdPolicy()
    assert [int(p.predict(o)[0]) for _ in range(2)] == [0, 2]


def test_irreversible_threshold_zero_never_fires():
    p = TTCThresholdPolicy(irreversible_ttc_s=0.0)
    assert run(p, [0.9, 0.5, 0.1, 0.0, 0.0, 0.0]) == [0, 1, 1, 1, 1, 1]


def test_closing_speed_gate_ignores_a_box_that_does_not_approach():
    def at(x, vx, ttc):
        o = obs((1.0, ttc))
        o[1], o[3] = x, vx  # x (m) and vx (m/s) of row 0, y = 1 m, vy = 0
        return o

    gated = TTCThresholdPolicy(min_closing_speed_mps=1.0)
    plain = TTCThresholdPolicy()
    phantom = [at(2.0, 0.2, 0.0)] * 4  # overlapping the ego box (TTC 0) but closing at ~0.2 m/s
    threat = [at(2.0, -8.0, 0.2)] * 4  # closing at ~7 m/s
    for policy, frames, expected in ((plain, phantom, 2), (gated, phantom, 0), (gated, threat, 2)):
        acts = [int(policy.predict(f, episode_start=np.array([i == 0]))[0]) for i, f in enumerate(frames)]
        assert acts[-1] == expected
    with pytest.raises(ValueError, match="min_closing_speed_mps must be a finite number >= 0"):
        TTCThresholdPolicy(min_closing_speed_mps=-1.0)


def test_a_reused_policy_carries_no_fire_into_the_next_episode():
    # no reset() and no episode_start: the first observation of the new episode shows no fire
    p = TTCThresholdPolicy()
    assert run(p, [0.2, 0.2, 0.1], episode_start=False) == [0, 2, 2]
    assert run(p, [5.0, 5.0, 0.9, 0.9], episode_start=False) == [0, 0, 0, 1]
