"""Training with SB3 (tiny budgets): the CLI run directory, reproducibility, resume, and loading without pickle."""

import json
import zipfile

import gymnasium as gym
import numpy as np
import pytest
import torch

import precrash_env  # noqa: F401
from policies import load_policy
from policies.learned import LearnedPolicy, ObsNormalizer, PolicyFileError, arm_mask, masked_action
from policies.rl import TrainingWrapper, TrainSpec, train
from precrash_cli.main import main
from precrash_env.restraints import FIRE, IDLE, REVERSIBLE

ENV = "PreCrash-Mixed-v0"
TINY = {"model": {"n_steps": 128, "batch_size": 64, "n_epochs": 2}}
VAL = (1_000_000, 1_000_008)

pytestmark = pytest.mark.usefixtures("torch_one_thread")


def _spec(**kw) -> TrainSpec:
    base = dict(env_id=ENV, timesteps=512, n_envs=1, eval_freq=256, val_seeds=VAL, overrides=TINY)
    return TrainSpec(**{**base, **kw})


def _params(run) -> dict:
    from stable_baselines3.common.save_util import load_from_zip_file

    return load_from_zip_file(run / "policy.zip", load_data=False)[1]["policy"]


def test_cli_training_run_that_evaluate_loads(tmp_path, capsys):
    out = tmp_path / "run"
    rc = main(["train-policy", "--env", ENV, "--timesteps", "512", "--n-envs", "1", "--eval-freq", "256",
               "--val-seeds", f"{VAL[0]}:{VAL[1]}", "--hyperparams", json.dumps(TINY), "--out", str(out),
               "--no-progress"])
    assert rc == 0
    for name in ("metadata.json", "policy.zip", "normalizer.json", "val-bank.h5", "last/model.zip",
                 "last/state.json", "logs/progress.csv"):
        assert (out / name).is_file(), name
    assert any(p.name.startswith("events.out.tfevents") for p in (out / "logs").iterdir())
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["spec"]["timesteps"] == 512 and meta["spec"]["seed"] == 0
    assert [h["timesteps"] for h in meta["validation"]][:2] == [256, 512]
    assert meta["best"]["mean_reward"] == max(h["mean_reward"] for h in meta["validation"])
    assert meta["command"].startswith("precrash train-policy") and "stable-baselines3" in meta["versions"]
    assert "best validation mean reward" in capsys.readouterr().out
    rc = main(["evaluate", "--env", ENV, "--policy", str(out), "--episodes", "3", "--seed", "2000000", "--no-progress"])
    assert rc == 0 and "episodes           3" in capsys.readouterr().out
    # the exported copy: no optimizer state, the same actions
    rc = main(["export-policy", "--run", str(out), "--out", str(tmp_path / "export")])
    assert rc == 0 and sorted(p.name for p in (tmp_path / "export").iterdir()) == [
        "metadata.json", "normalizer.json", "policy.zip"]
    with zipfile.ZipFile(tmp_path / "export" / "policy.zip") as z:
        assert "policy.optimizer.pth" not in z.namelist()
    a, b = load_policy(str(out)), load_policy(str(tmp_path / "export"))
    obs = np.stack([gym.make(ENV).reset(seed=s)[0] for s in range(4)])
    assert np.array_equal(a.predict(obs)[0], b.predict(obs)[0])


def test_training_is_reproducible_for_a_seed_and_n_envs(tmp_path):
    a = train(_spec(n_envs=2), tmp_path / "a", progress=False)
    b = train(_spec(n_envs=2), tmp_path / "b", progress=False)
    pa, pb = _params(a), _params(b)
    assert pa.keys() == pb.keys() and all(torch.equal(pa[k], pb[k]) for k in pa)
    ha = json.loads((a / "metadata.json").read_text())["validation"]
    assert ha == json.loads((b / "metadata.json").read_text())["validation"]
    c = train(_spec(n_envs=2, seed=1), tmp_path / "c", progress=False)
    assert not all(torch.equal(pa[k], _params(c)[k]) for k in pa)


def test_resume_continues_an_interrupted_run(tmp_path, monkeypatch):
    import policies.rl as rl

    calls = {"n": 0}
    real = rl.rollout

    def interrupted(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(rl, "rollout", interrupted)
    with pytest.raises(KeyboardInterrupt):
        train(_spec(timesteps=768), tmp_path / "run", progress=False)
    state = json.loads((tmp_path / "run" / "last" / "state.json").read_text())
    assert [h["timesteps"] for h in state["history"]] == [256]  # the checkpoint before the interruption
    monkeypatch.setattr(rl, "rollout", real)
    train(_spec(timesteps=768), tmp_path / "run", resume=True, progress=False)
    meta = json.loads((tmp_path / "run" / "metadata.json").read_text())
    steps = [h["timesteps"] for h in meta["validation"]]
    assert steps[0] == 256 and steps[-1] >= 768 and steps == sorted(steps)


def test_warm_start_clones_the_teacher_before_rl(tmp_path):
    warm = {"training": {"warm_start": {"teacher": "ttc", "steps": 3000, "epochs": 30}}}
    run = train(_spec(timesteps=256, eval_freq=256, overrides={**TINY, **warm}), tmp_path / "run", progress=False)
    meta = json.loads((run / "metadata.json").read_text())
    ws = meta["warm_start"]
    assert ws["teacher"] == "ttc" and ws["steps"] == 3000 and ws["fires"] > 0
    first = meta["validation"][0]
    assert first["timesteps"] == 0  # the cloned policy, validated before any RL update
    # the clone acts like its teacher: it fires in the validation collisions (an idle policy misses them all)
    from precrash_env.bank import load_bank

    collisions = sum(e.end == "contact" for e in load_bank(run / "val-bank.h5").episodes.values())
    assert collisions > 0 and first["misses"] < collisions


def test_resume_and_reuse_are_checked(tmp_path):
    train(_spec(), tmp_path / "run", progress=False)
    with pytest.raises(ValueError, match="already holds a training run"):
        train(_spec(), tmp_path / "run", progress=False)
    with pytest.raises(ValueError, match="other settings: seed 0 \\(now 3\\)"):
        train(_spec(seed=3), tmp_path / "run", resume=True, progress=False)
    with pytest.raises(ValueError, match="holds no training run"):
        train(_spec(), tmp_path / "empty", resume=True, progress=False)


def test_bad_specs_are_refused():
    with pytest.raises(ValueError, match="algo must be one of"):
        TrainSpec(algo="sac")
    with pytest.raises(ValueError, match="overlap"):
        TrainSpec(train_seeds=(0, 10), val_seeds=(5, 15))
    with pytest.raises(ValueError, match="timesteps must be an int >= 1"):
        TrainSpec(timesteps=0)


def test_learned_policy_reproduces_the_training_pipeline():
    """VecNormalize (frozen) + VecFrameStack + masks, as SB3 builds them, against LearnedPolicy's own."""
    from sb3_contrib import MaskablePPO
    from sb3_contrib.common.maskable.utils import get_action_masks
    from stable_baselines3.common.vec_env import DummyVecEnv, VecFrameStack, VecNormalize

    def make():
        return TrainingWrapper(gym.make(ENV), (0, 100), 0.5, 1.5, 1.0, (0.25, 1.0))

    norm = VecNormalize(DummyVecEnv([make, make]), norm_reward=False, clip_obs=10.0)
    env = VecFrameStack(norm, 3)
    env.seed(5)
    model = MaskablePPO("MlpPolicy", env, n_steps=64, batch_size=64, seed=0, device="cpu")
    model.learn(128)  # some statistics and some weights
    norm.training = False
    policy = LearnedPolicy(model.policy, norm.observation_space.shape[0], ObsNormalizer.from_vec_normalize(norm), 3,
                           0.5, maskable=True, pre_arm_ttc_s=1.5, ttc_kernels_s=(0.25, 1.0))
    stacked = env.reset()
    state, start, fired = None, np.array([True, True]), 0
    for _ in range(200):
        raw = np.stack([w._obs for w in norm.venv.envs])  # the env's own observations, before the features
        action, state = policy.predict(raw, state=state, episode_start=start)
        assert np.array_equal(state, stacked)
        expected, _ = model.predict(stacked, deterministic=True, action_masks=get_action_masks(env))
        assert np.array_equal(action, expected)
        stacked, _, done, _ = env.step(action)
        start = done
        fired += int(np.sum(action == FIRE))
    env.close()


def test_arm_mask_and_masked_actions():
    from precrash_env.observation import EGO_FEATURES, OBJECT_FEATURES

    nf, k = len(OBJECT_FEATURES), 4
    obs = np.zeros((4, k * nf + len(EGO_FEATURES)), np.float32)
    obs[:, 0], obs[:, OBJECT_FEATURES.index("ttc")] = 1.0, [5.0, 1.0, 0.3, 5.0]
    obs[3, -1] = 1.0  # fired
    m = arm_mask(obs, 0.5, 1.5)
    assert m.tolist() == [[True, False, False], [True, True, False], [True, True, True], [True, True, True]]
    assert arm_mask(obs, None, None).all()
    acts = masked_action(np.array([FIRE, FIRE, FIRE, REVERSIBLE]), m)
    assert acts.tolist() == [IDLE, REVERSIBLE, FIRE, REVERSIBLE]


def test_training_wrapper_draws_only_from_its_pool():
    env = TrainingWrapper(gym.make(ENV), [7, 9, 11], None, None, 1.0)
    env.reset(seed=3)
    seen = {env.unwrapped.episode_seed}
    for _ in range(10):
        env.reset()
        seen.add(env.unwrapped.episode_seed)
    assert seen <= {7, 9, 11} and len(seen) > 1


def test_curriculum_draws_only_its_families_for_its_steps():
    env = TrainingWrapper(gym.make(ENV), (0, 10_000), None, None, 1.0, curriculum_families=["crossing"],
                          curriculum_steps=150)
    env.reset(seed=0)
    families, steps = [], 0
    while steps < 600:
        _, info = env.reset()
        families.append((steps, info["family"]))
        done = False
        while not done:
            _, _, te, tr, info = env.step(0)
            steps += 1
            done = te or tr
    early = {f for k, f in families if k < 150}
    late = {f for k, f in families if k >= 150}
    assert early == {"crossing"} and len(late) > 1


def test_a_bare_sb3_zip_loads_and_predicts_like_sb3(tmp_path):
    from stable_baselines3 import PPO

    model = PPO("MlpPolicy", gym.make(ENV), n_steps=64, batch_size=32, seed=0, device="cpu",
                policy_kwargs={"net_arch": [16]})
    model.learn(64)
    model.save(tmp_path / "m.zip")
    policy = load_policy(str(tmp_path / "m.zip"))
    obs = np.stack([gym.make(ENV).reset(seed=s)[0] for s in range(5)])
    assert np.array_equal(policy.predict(obs)[0], model.predict(obs, deterministic=True)[0])


def test_the_harness_takes_an_sb3_model_as_it_is():
    from stable_baselines3 import PPO

    from policies.evaluate import run_episodes

    model = PPO("MlpPolicy", gym.make(ENV), n_steps=64, batch_size=32, seed=0, device="cpu")
    records = run_episodes(ENV, model, 2, 2_000_000, progress=False)  # no reset(), SB3's own predict
    assert [r.seed for r in records] == [2_000_000, 2_000_001] and all(r.outcome != "pending" for r in records)


def test_pickled_policy_kwargs_are_refused(tmp_path):
    from stable_baselines3 import PPO

    model = PPO("MlpPolicy", gym.make(ENV), n_steps=64, seed=0, device="cpu",
                policy_kwargs={"activation_fn": torch.nn.ReLU})
    model.save(tmp_path / "m.zip")
    with pytest.raises(PolicyFileError, match="pickled object"):
        load_policy(str(tmp_path / "m.zip"))


def test_foreign_files_are_refused(tmp_path):
    bad = tmp_path / "x.zip"
    bad.write_bytes(b"not a zip")
    with pytest.raises(PolicyFileError, match="not a zip"):
        load_policy(str(bad))
    with zipfile.ZipFile(tmp_path / "y.zip", "w") as z:
        z.writestr("hello.txt", "hi")
    with pytest.raises(PolicyFileError, match="not a stable-baselines3 model"):
        load_policy(str(tmp_path / "y.zip"))
    (tmp_path / "dir").mkdir()
    with pytest.raises(PolicyFileError, match="not a training run directory"):
        load_policy(str(tmp_path / "dir"))
