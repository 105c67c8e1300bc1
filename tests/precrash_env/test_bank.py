"""Perception bank: exact replay for any action sequence, identical bytes for any worker count, clear refusals."""

import dataclasses
import filecmp
import json

import gymnasium as gym
import h5py
import numpy as np
import pytest

import precrash_env  # noqa: F401
from precrash_env.bank import BankError, build_bank, load_bank

ENV = "PreCrash-Mixed-v0"


@pytest.fixture(scope="module")
def oracle_bank(tmp_path_factory):
    path = tmp_path_factory.mktemp("bank") / "oracle.h5"
    build_bank(ENV, {"perception": "oracle"}, 100, 12, path, workers=1, progress=False)
    return path


def _episode(config: dict, seed: int, actions: np.ndarray, env_id: str = ENV):
    env = gym.make(env_id, config=config)
    obs, info = env.reset(seed=seed)
    observations, rewards, k, done = [obs], [], 0, False
    while not done:
        obs, r, terminated, truncated, info = env.step(int(actions[k % len(actions)]))
        observations.append(obs)
        rewards.append(r)
        k += 1
        done = terminated or truncated
    env.close()
    return np.array(observations), rewards, (terminated, truncated), info


def _same_episode(live, replay) -> None:
    assert live[0].shape == replay[0].shape and np.array_equal(live[0], replay[0])  # every observation, bit for bit
    assert live[1] == replay[1] and live[2] == replay[2]
    keep = ("collision_time", "delta_v", "reversible_on_time", "irreversible_time", "lead_time", "outcome", "rewards",
            "estimated_ttc", "n_estimates", "time")
    assert {k: live[3][k] for k in keep} == {k: replay[3][k] for k in keep}


def _random_actions(rng: np.random.Generator) -> np.ndarray:
    return rng.choice(3, size=300, p=[0.85, 0.12, 0.03])


def test_oracle_replay_equals_live_for_random_actions(oracle_bank):
    rng = np.random.default_rng(7)
    for seed in range(100, 112):
        acts = _random_actions(rng)
        _same_episode(_episode({"perception": "oracle"}, seed, acts),
                      _episode({"perception": "oracle", "bank": str(oracle_bank)}, seed, acts))


def test_one_bank_serves_every_reward_and_restraint_config(oracle_bank):
    extra = {"reward": {"false_irreversible_cost": 5.0}, "restraints": {"reversible_takeup_s": 0.3}}
    acts = _random_actions(np.random.default_rng(3))
    _same_episode(_episode({"perception": "oracle", **extra}, 105, acts),
                  _episode({"perception": "oracle", "bank": str(oracle_bank), **extra}, 105, acts))


@pytest.mark.parametrize("perception, sensor, env_id, seeds", [
    ("standard", "srr", "PreCrash-Overlap-v0", (0, 1)),
    ("imm-eot", "srr", "PreCrash-Crossing-v0", (0,)),
    ("complexyolo", "rdl", "PreCrash-Overlap-v0", (3,)),
])
def test_radar_replay_equals_live(tmp_path, perception, sensor, env_id, seeds):
    config = {"perception": perception, "sensor": sensor}
    if perception == "complexyolo":  # a short episode: the detector costs ~25 ms a frame
        config["scenario"] = {"time_to_contact_s": 1.2, "approach": "front"}
    path = tmp_path / "bank.h5"
    build_bank(env_id, config, seeds[0], len(seeds), path, workers=1, progress=False)
    rng = np.random.default_rng(11)
    for seed in seeds:
        acts = _random_actions(rng)
        live = _episode(config, seed, acts, env_id)
        assert live[3]["n_estimates"] >= 0
        _same_episode(live, _episode({**config, "bank": str(path)}, seed, acts, env_id))


def test_identical_bytes_for_any_worker_count(tmp_path):
    a, b = tmp_path / "a.h5", tmp_path / "b.h5"
    build_bank("PreCrash-Sudden-v0", {"perception": "standard"}, 5, 3, a, workers=1, progress=False)
    build_bank("PreCrash-Sudden-v0", {"perception": "standard"}, 5, 3, b, workers=2, progress=False)
    assert filecmp.cmp(a, b, shallow=False)


def test_bank_contents(oracle_bank):
    bank = load_bank(oracle_bank)
    assert bank.seeds == list(range(100, 112)) and bank.perception == "oracle"
    assert bank.config["family"] == "mixed" and bank.config["sensor"] == "srr"
    for seed in bank.seeds:
        ep = bank.episode(seed)
        assert ep.time[0] == 0.0 and np.all(np.diff(ep.time) > 0)
        assert ep.est_offset[0] == 0 and ep.est_offset[-1] == len(ep.estimates)
        assert (ep.end == "contact") == (ep.collision_time is not None) == (ep.delta_v is not None)
        if ep.end == "contact":
            assert ep.time[-1] == ep.collision_time
    assert any(bank.episode(s).end == "contact" for s in bank.seeds)
    assert any(bank.episode(s).end == "scenario_end" for s in bank.seeds)


def test_unseeded_reset_draws_a_bank_episode(oracle_bank):
    env = gym.make(ENV, config={"perception": "oracle", "bank": str(oracle_bank)})
    env.reset(seed=100)
    seen = set()
    for _ in range(8):
        env.reset()
        seen.add(env.unwrapped.episode_seed)
    env.close()
    assert seen <= set(range(100, 112)) and len(seen) > 1


# --- refusals ------------------------------------------------------------------------------------

@pytest.mark.parametrize("config, env_id, message", [
    ({"perception": "standard"}, ENV, "perception: bank 'oracle', env 'standard'"),
    ({"perception": "oracle", "sensor": "rdl"}, ENV, "sensor: bank 'srr', env 'rdl'"),
    ({"perception": "oracle", "fidelity": "signal"}, ENV, "fidelity: bank 'detection', env 'signal'"),
    ({"perception": "oracle"}, "PreCrash-Evasive-v0", "family: bank 'mixed', env 'evasive'"),
    ({"perception": "oracle", "scenario": {"weights": {"overlap": 1.0}}}, ENV, "scenario (weights"),
    ({"perception": "oracle", "max_duration_s": 3.0}, ENV, "max_duration_s: bank 20.0, env 3.0"),
    ({"perception": "oracle", "ego": {"length": 4.0}}, ENV, "ego (length: bank 4.5, env 4.0)"),
])
def test_mismatch_is_refused_naming_the_difference(oracle_bank, config, env_id, message):
    with pytest.raises(BankError, match="does not match this env") as err:
        gym.make(env_id, config={**config, "bank": str(oracle_bank)})
    assert message in str(err.value)


def test_seed_outside_the_bank(oracle_bank):
    env = gym.make(ENV, config={"perception": "oracle", "bank": str(oracle_bank)})
    with pytest.raises(BankError, match=r"seed 99 is not in the bank .*seeds 100\.\.111"):
        env.reset(seed=99)


def test_pointcloud_observation_is_refused(oracle_bank):
    with pytest.raises(ValueError, match="'objects'"):
        gym.make(ENV, config={"perception": "oracle", "bank": str(oracle_bank), "observation": {"type": "pointcloud"}})


def test_missing_truncated_and_foreign_files(tmp_path, oracle_bank):
    with pytest.raises(BankError, match="does not exist"):
        load_bank(tmp_path / "none.h5")
    raw = oracle_bank.read_bytes()
    cut = tmp_path / "cut.h5"
    cut.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(BankError, match="not a readable HDF5 file"):
        load_bank(cut)
    foreign = tmp_path / "foreign.h5"
    with h5py.File(foreign, "w") as f:
        f.attrs["format"] = "precrash-radar-runs"
    with pytest.raises(BankError, match="format is 'precrash-radar-runs'"):
        load_bank(foreign)
    with pytest.raises(ValueError, match="bank"):
        gym.make(ENV, config={"perception": "oracle", "bank": str(foreign)})


def test_a_modified_bank_is_refused(tmp_path, oracle_bank):
    edited = tmp_path / "edited.h5"
    edited.write_bytes(oracle_bank.read_bytes())
    with h5py.File(edited, "a") as f:
        cfg = json.loads(f.attrs["config_json"])
        cfg["perception"] = "imm-eot"
        f.attrs["config_json"] = json.dumps(cfg, sort_keys=True)
    with pytest.raises(BankError, match="fingerprint"):
        load_bank(edited)


def test_a_world_that_differs_from_the_bank_is_caught(tmp_path, oracle_bank):
    # the same bank header, the episode's step times shifted: the live world no longer matches
    edited = tmp_path / "shifted.h5"
    edited.write_bytes(oracle_bank.read_bytes())
    with h5py.File(edited, "a") as f:
        n = int(f["episodes"][0]["n_obs"])  # seed 100's observations come first
        t = f["time"][()]
        t[1:n] += 1e-9
        f["time"][...] = t
    env = gym.make(ENV, config={"perception": "oracle", "bank": str(edited)})
    env.reset(seed=100)
    with pytest.raises(BankError, match="observation 1 of the live world"):
        env.step(0)


def test_build_arguments_are_checked(tmp_path):
    with pytest.raises(ValueError, match="env must be one of"):
        build_bank("PreCrash-Nope-v0", {}, 0, 1, tmp_path / "x.h5", progress=False)
    with pytest.raises(ValueError, match="episodes must be an int >= 1"):
        build_bank(ENV, {}, 0, 0, tmp_path / "x.h5", progress=False)
    with pytest.raises(ValueError, match="unknown perception"):
        build_bank(ENV, {"perception": "nope"}, 0, 1, tmp_path / "x.h5", progress=False)
    assert not (tmp_path / "x.h5").exists()


def test_interrupted_build_leaves_no_file(tmp_path, monkeypatch):
    import precrash_env.bank as bank_mod

    calls = {"n": 0}
    real = bank_mod.record_episode

    def failing(*args):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt
        return real(*args)

    monkeypatch.setattr(bank_mod, "record_episode", failing)
    with pytest.raises(KeyboardInterrupt):
        build_bank(ENV, {}, 0, 3, tmp_path / "x.h5", progress=False)
    assert list(tmp_path.iterdir()) == []


def test_estimates_round_trip_exactly(oracle_bank):
    bank = load_bank(oracle_bank)
    ep = bank.episode(100)
    env = gym.make(ENV, config={"perception": "oracle"})
    env.reset(seed=100)
    live = [list(env.unwrapped.raw_estimates)]
    done = False
    while not done:
        _, _, te, tr, _ = env.step(0)
        live.append(list(env.unwrapped.raw_estimates))
        done = te or tr
    assert len(live) == ep.n_obs
    for k, est in enumerate(live):
        assert [dataclasses.astuple(e) for e in est] == [dataclasses.astuple(e) for e in ep.estimates_at(k)]


def test_an_oracle_bank_that_delayed_its_own_output_is_refused(tmp_path, oracle_bank):
    """Before the env's perception latency the oracle delayed itself (identity {}): such a bank would
    replay one cycle too late under the latency, so the oracle's identity refuses it."""
    from precrash_env.bank import write_bank

    bank = load_bank(oracle_bank)
    old = dict(bank.config, perceiver={})
    path = tmp_path / "old-oracle.h5"
    write_bank(path, bank.env_id, old, bank.ego_box, list(bank.episodes.values()))
    with pytest.raises(BankError, match="perceiver .*reports: bank None, env 'the current frame'"):
        gym.make(ENV, config={"perception": "oracle", "bank": str(path)})
