"""Train activation policies with stable-baselines3 / sb3-contrib (`precrash train-policy`).

What makes the task learnable (docs/policies.md says why each is there):
- episodes that end at the scenario's horizon are terminated (a real end), not truncated;
- the learner sees normalised observations (VecNormalize) of the last few frames
  (VecFrameStack), so closing acceleration and track changes are visible;
- the fire action is masked until the estimated TTC is below `arm_ttc_s` (MaskablePPO; other
  algorithms get fire replaced by the reversible stage while unarmed), and the policy starts
  near idle (`idle_bias`): a uniform policy would fire in the first steps of every episode and
  learn suppression before timing;
- episodes are drawn from a fixed pool of training seeds (or a perception bank's), never from
  the validation or held-out seeds; validation runs on a perception bank of validation seeds
  with the env's true reward, and the best validated policy is kept.

A run directory holds metadata.json (command, seeds, versions, validation history),
policy.zip + normalizer.json (the best validated policy; `policies.load_policy(DIR)`),
last/ (the latest checkpoint, for `--resume`), logs/ (progress.csv, TensorBoard) and, when
built here, val-bank.h5.
"""

from __future__ import annotations

import json
import math
import os
import platform
import shlex
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Sequence

import gymnasium as gym
import numpy as np
import yaml

import precrash_env  # noqa: F401  (registers the ids)
from perception.atomic import atomic_path, write_text_atomic
from policies.evaluate import summarise
from policies.learned import RUN_METADATA, LearnedPolicy, ObsNormalizer, arm_mask, masked_action, policy_features
from policies.offline import rollout
from policies.seeds import HELD_OUT_SEED, TRAIN_SEEDS, VAL_SEEDS  # noqa: F401  (names of this module too)

HYPERPARAMS = Path(__file__).resolve().parent / "hyperparams.yml"
RUN_FORMAT = "precrash-policy-run"


def algorithms() -> dict[str, type]:
    from sb3_contrib import QRDQN, MaskablePPO
    from stable_baselines3 import A2C, DQN, PPO

    return {"maskable-ppo": MaskablePPO, "ppo": PPO, "a2c": A2C, "dqn": DQN, "qrdqn": QRDQN}


ALGO_NAMES = ("maskable-ppo", "ppo", "a2c", "dqn", "qrdqn")


def parse_seed_range(text: str, name: str = "seeds") -> tuple[int, int]:
    """'A:B' -> (A, B), the seeds A .. B-1."""
    try:
        lo, hi = (int(v) for v in str(text).split(":"))
    except ValueError:
        raise ValueError(f"{name} must be 'A:B' (seeds A to B-1), got {text!r}") from None
    if not 0 <= lo < hi:
        raise ValueError(f"{name} must satisfy 0 <= A < B, got {text!r}")
    return lo, hi


def load_hyperparams(algo: str) -> dict[str, Any]:
    if algo not in ALGO_NAMES:
        raise ValueError(f"algo must be one of {list(ALGO_NAMES)}, got {algo!r}")
    return yaml.safe_load(HYPERPARAMS.read_text())[algo]


@dataclass
class TrainSpec:
    """Everything that defines a training run (saved in metadata.json; `--resume` checks it)."""

    env_id: str = "PreCrash-Mixed-v0"
    perception: str = "oracle"
    sensor: str = "srr"
    fidelity: str = "detection"
    bank: str | None = None  # training episodes from this bank (its seeds); None: live, TRAIN_SEEDS
    val_bank: str | None = None  # None: built in the run directory from val_seeds
    algo: str = "maskable-ppo"
    timesteps: int = 200_000
    seed: int = 0
    n_envs: int = 2
    train_seeds: tuple[int, int] = TRAIN_SEEDS
    val_seeds: tuple[int, int] = VAL_SEEDS
    eval_freq: int = 50_000  # timesteps between validations
    env_config: dict[str, Any] = field(default_factory=dict)  # more env config (e.g. reward costs)
    overrides: dict[str, Any] = field(default_factory=dict)  # over the hyperparams.yml preset, per section

    def __post_init__(self) -> None:
        if self.env_id not in precrash_env.ENV_IDS:
            raise ValueError(f"env must be one of {list(precrash_env.ENV_IDS)}, got {self.env_id!r}")
        if self.algo not in ALGO_NAMES:
            raise ValueError(f"algo must be one of {list(ALGO_NAMES)}, got {self.algo!r}")
        for name in ("timesteps", "n_envs", "eval_freq"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be an int >= 1, got {v!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be an int >= 0, got {self.seed!r}")
        for name in ("train_seeds", "val_seeds"):
            lo, hi = getattr(self, name)
            setattr(self, name, (int(lo), int(hi)))
        t, v = self.train_seeds, self.val_seeds
        if self.bank is None and t[0] < v[1] and v[0] < t[1]:
            raise ValueError(f"train_seeds {t} and val_seeds {v} overlap")
        if not isinstance(self.env_config, dict) or {"perception", "sensor", "fidelity", "bank"} & set(self.env_config):
            raise ValueError("env_config must be a dict without perception / sensor / fidelity / bank (own options)")
        if not isinstance(self.overrides, dict) or set(self.overrides) - {"pipeline", "training", "model"}:
            raise ValueError("overrides must be a dict with keys from ['model', 'pipeline', 'training']")

    def config(self, bank: str | None) -> dict[str, Any]:
        return {**self.env_config, "perception": self.perception, "sensor": self.sensor, "fidelity": self.fidelity,
                "bank": bank}

    def hyperparams(self) -> dict[str, Any]:
        hp = load_hyperparams(self.algo)
        for section, values in self.overrides.items():
            hp[section] = {**hp.get(section, {}), **values}
        return hp


# --- the training env --------------------------------------------------------------------------

class TrainingWrapper(gym.Wrapper):
    """Seeds from a fixed pool, the arm mask (action_masks for MaskablePPO, fire -> reversible while
    unarmed for the others), the training-only reward scale and curriculum: for this env's first
    `curriculum_steps` steps, only episodes of the `curriculum_families` (drawn from the pool, others
    skipped)."""

    def __init__(self, env: gym.Env, seeds: Sequence[int] | tuple[int, int], arm_ttc_s: float | None,
                 pre_arm_ttc_s: float | None, reward_scale: float, ttc_kernels_s: Sequence[float] = (),
                 curriculum_families: Sequence[str] = (), curriculum_steps: int = 0) -> None:
        super().__init__(env)
        self.curriculum_families, self.curriculum_steps = frozenset(curriculum_families), int(curriculum_steps)
        self._steps = 0
        self.ttc_kernels_s = tuple(ttc_kernels_s)
        if self.ttc_kernels_s:
            n = self.observation_space.shape[0] + len(self.ttc_kernels_s) * _object_rows(self.observation_space)
            self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(n,), dtype=np.float32)
        self._pool = seeds
        self._rng = np.random.default_rng(0)
        self.arm_ttc_s, self.pre_arm_ttc_s, self.reward_scale = arm_ttc_s, pre_arm_ttc_s, float(reward_scale)
        self._obs: np.ndarray | None = None

    def _draw(self) -> int:
        if isinstance(self._pool, tuple):
            return int(self._rng.integers(self._pool[0], self._pool[1]))
        return int(self._pool[int(self._rng.integers(len(self._pool)))])

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        if seed is not None:  # SB3 seeds each env once (seed + rank): it seeds the pool's draws
            self._rng = np.random.default_rng(seed)
        obs, info = self.env.reset(seed=self._draw(), options=options)
        if self.curriculum_families and self._steps < self.curriculum_steps:
            for _ in range(10_000):
                if info["family"] in self.curriculum_families:
                    break
                obs, info = self.env.reset(seed=self._draw(), options=options)
            else:
                raise ValueError(f"curriculum: no episode of {sorted(self.curriculum_families)} in 10,000 draws")
        self._obs = obs
        return policy_features(obs, self.ttc_kernels_s)[0], info

    def action_masks(self) -> np.ndarray:
        return arm_mask(self._obs, self.arm_ttc_s, self.pre_arm_ttc_s)[0]

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        a = masked_action(np.asarray(action).reshape(1), self.action_masks()[None])[0]
        obs, reward, terminated, truncated, info = self.env.step(int(a))
        self._obs = obs
        self._steps += 1
        return policy_features(obs, self.ttc_kernels_s)[0], reward * self.reward_scale, terminated, truncated, info


def _object_rows(space: gym.spaces.Box) -> int:
    from precrash_env.observation import EGO_FEATURES, OBJECT_FEATURES

    return (space.shape[0] - len(EGO_FEATURES)) // len(OBJECT_FEATURES)


def _make_env(env_id: str, config: dict, seeds: Any, pipe: dict, tr: dict, steps_per_env: int) -> Any:
    cur = tr.get("curriculum") or {}

    def make() -> gym.Env:
        from stable_baselines3.common.monitor import Monitor

        env = Monitor(gym.make(env_id, config=config))  # episode reward before the training-only scale
        return TrainingWrapper(env, seeds, pipe.get("arm_ttc_s"), pipe.get("pre_arm_ttc_s"), tr.get("reward_scale", 1.0),
                               pipe.get("ttc_kernels_s") or (), cur.get("families", ()),
                               int(float(cur.get("fraction", 0.0)) * steps_per_env))

    return make


# --- the run directory ---------------------------------------------------------------------------

def _save_model(model: Any, path: Path) -> None:
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            model.save(fh)


def _write_json(path: Path, payload: dict) -> None:
    write_text_atomic(path, lambda fh: json.dump(payload, fh, indent=1, sort_keys=True))


def _versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": platform.python_version()}
    for pkg in ("precrash", "stable-baselines3", "sb3-contrib", "torch", "gymnasium", "numpy"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            out[pkg] = "unknown"
    return out


def learned_from_model(model: Any, normalizer: ObsNormalizer | None, hp: dict, meta: dict | None = None
                       ) -> LearnedPolicy:
    """The inference wrapper around a model being trained (shares its network)."""
    pipe = hp["pipeline"]
    stack = int(pipe.get("frame_stack", 1))
    dim = model.observation_space.shape[0] // stack
    return LearnedPolicy(model.policy, dim, normalizer, stack, pipe.get("arm_ttc_s"),
                         maskable="maskable" in type(model.policy).__module__, metadata=meta,
                         pre_arm_ttc_s=pipe.get("pre_arm_ttc_s"), ttc_kernels_s=pipe.get("ttc_kernels_s") or ())


def _idle_bias(model: Any, bias: float) -> None:
    import torch

    if not bias:
        return
    pol = model.policy
    layer = getattr(pol, "action_net", None)
    if layer is None:  # DQN / QR-DQN: the last linear layer of the Q (quantile) network
        net = getattr(pol, "q_net", None) or getattr(pol, "quantile_net")
        layer = [m for m in net.modules() if isinstance(m, torch.nn.Linear)][-1]
        n_out = layer.bias.shape[0]
        with torch.no_grad():
            layer.bias.view(-1, 3)[:, 0] += bias if n_out % 3 == 0 else 0.0
        return
    with torch.no_grad():
        layer.bias[0] += bias


def behaviour_clone(model: Any, env: Any, teacher: Any, steps: int, epochs: int, gamma: float, seed: int) -> dict:
    """Warm start (training only): step the training envs with `teacher`'s actions for `steps` steps, then fit
    the actor to those actions (cross-entropy, masks applied) and the critic to their discounted returns,
    so that RL starts from the teacher's behaviour with a critic that values it. Returns a few figures."""
    import torch

    if not hasattr(model.policy, "evaluate_actions"):
        raise ValueError(f"a warm start needs an actor-critic algorithm, not {type(model).__name__}")
    n = env.num_envs
    obs = env.reset()
    start = np.ones(n, dtype=bool)
    xs, acts, masks, rews, dones = [], [], [], [], []
    if callable(getattr(teacher, "reset", None)):
        teacher.reset()
    for _ in range(max(1, steps // n)):
        raw = np.stack(env.get_attr("_obs"))
        action, _ = teacher.predict(raw, episode_start=start, deterministic=True)
        m = np.stack(env.env_method("action_masks"))
        action = masked_action(np.asarray(action).reshape(n), m)
        xs.append(obs.copy())
        acts.append(action)
        masks.append(m)
        obs, reward, done, _ = env.step(action)
        rews.append(reward)
        dones.append(done)
        start = done
    x = np.concatenate(xs).astype(np.float32)
    a, m = np.concatenate(acts), np.concatenate(masks)
    # discounted returns per env, backwards, cut at episode ends (the last partial episodes bootstrap 0)
    r, d = np.array(rews), np.array(dones)
    g = np.zeros_like(r)
    acc = np.zeros(n)
    for t in range(r.shape[0] - 1, -1, -1):
        acc = r[t] + gamma * acc * (1.0 - d[t])
        g[t] = acc
    g = g.reshape(-1).astype(np.float32)
    pol = model.policy
    pol.set_training_mode(True)
    rng = np.random.default_rng(seed)
    batch = 512
    maskable = "maskable" in type(pol).__module__
    for _ in range(epochs):
        order = rng.permutation(x.shape[0])
        for lo in range(0, x.shape[0], batch):
            idx = order[lo:lo + batch]
            ox, oa = torch.as_tensor(x[idx]), torch.as_tensor(a[idx])
            if maskable:
                values, logp, _ = pol.evaluate_actions(ox, oa, action_masks=torch.as_tensor(m[idx]))
            else:
                values, logp, _ = pol.evaluate_actions(ox, oa)
            loss = -logp.mean() + 0.5 * torch.mean((values.flatten() - torch.as_tensor(g[idx])) ** 2)
            pol.optimizer.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(pol.parameters(), 0.5)
            pol.optimizer.step()
    pol.set_training_mode(False)
    return {"steps": int(x.shape[0]), "episodes": int(d.sum()), "fires": int(np.sum(a == 2)),
            "mean_return": float(g.mean())}


def train(spec: TrainSpec, out: str | os.PathLike[str], resume: bool = False, progress: bool = True,
          workers: int | None = None, command: str | None = None) -> Path:
    """Train (or continue) the run `out`; returns the run directory. See the module docstring."""
    import torch
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.utils import set_random_seed
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecFrameStack, VecNormalize

    from precrash_env.bank import build_bank, load_bank

    out = Path(out)
    meta_path = out / RUN_METADATA
    if meta_path.exists() and not resume:
        raise ValueError(f"{out} already holds a training run; pass --resume to continue it or choose another --out")
    if resume:
        if not meta_path.exists():
            raise ValueError(f"--resume: {out} holds no training run ({RUN_METADATA} missing)")
        previous = json.loads(meta_path.read_text())
        was = {k: v for k, v in previous["spec"].items() if k != "timesteps"}
        now = {k: v for k, v in _jsonable(asdict(spec)).items() if k != "timesteps"}
        diff = sorted(k for k in set(was) | set(now) if was.get(k) != now.get(k))
        if diff:
            raise ValueError(f"--resume: the run in {out} was started with other settings: "
                             + ", ".join(f"{k} {was.get(k)!r} (now {now.get(k)!r})" for k in diff))
    out.mkdir(parents=True, exist_ok=True)
    hp = spec.hyperparams()
    pipe, tr = hp["pipeline"], hp["training"]
    torch.set_num_threads(1)  # a deterministic learner; the env workers use the other cores
    set_random_seed(spec.seed)

    val_bank = spec.val_bank
    if val_bank is None:
        val_bank = os.fspath(out / "val-bank.h5")
        if not Path(val_bank).exists():
            lo, hi = spec.val_seeds
            build_bank(spec.env_id, spec.config(None), lo, hi - lo, val_bank, workers=workers or spec.n_envs,
                       progress=progress)
    val_config = spec.config(val_bank)
    val_seeds = load_bank(val_bank).seeds

    pool: Any = tuple(spec.train_seeds)
    if spec.bank is not None:
        pool = load_bank(spec.bank).seeds
        overlap = set(pool) & set(val_seeds)
        if overlap:
            raise ValueError(f"the training bank and the validation bank share {len(overlap)} seeds")
    fns = [_make_env(spec.env_id, spec.config(spec.bank), pool, pipe, tr, spec.timesteps // spec.n_envs)
           for _ in range(spec.n_envs)]
    venv = SubprocVecEnv(fns) if spec.n_envs > 1 else DummyVecEnv(fns)
    norm = VecNormalize(venv, norm_obs=bool(pipe.get("normalize", True)), norm_reward=False, clip_obs=10.0)
    env = VecFrameStack(norm, int(pipe.get("frame_stack", 1))) if pipe.get("frame_stack", 1) > 1 else norm
    env.seed(spec.seed)

    algo = algorithms()[spec.algo]
    model = algo("MlpPolicy", env, seed=spec.seed, verbose=0, device="cpu", **hp["model"])
    state = {"num_timesteps": 0, "best_mean_reward": None, "history": []}
    if resume and (out / "last" / "model.zip").exists():
        model.set_parameters(os.fspath(out / "last" / "model.zip"), exact_match=True, device="cpu")
        state = json.loads((out / "last" / "state.json").read_text())
        saved = ObsNormalizer.from_json(json.loads((out / "last" / "normalizer.json").read_text()), "last/normalizer")
        norm.obs_rms.mean, norm.obs_rms.var, norm.obs_rms.count = saved.mean.copy(), saved.var.copy(), saved.count
        model.num_timesteps = int(state["num_timesteps"])
    else:
        _idle_bias(model, float(tr.get("idle_bias", 0.0)))
        if tr.get("warm_start"):
            from policies.registry import load_policy

            w = tr["warm_start"]
            state["warm_start"] = {"teacher": w["teacher"], **behaviour_clone(
                model, env, load_policy(w["teacher"]), int(w.get("steps", 100_000)), int(w.get("epochs", 10)),
                float(hp["model"].get("gamma", 0.99)), spec.seed)}
    model.set_logger(configure(os.fspath(out / "logs"), ["csv", "tensorboard"]))

    meta = {
        "format": RUN_FORMAT,
        "spec": _jsonable(asdict(spec)),
        "hyperparams": hp,
        "pipeline": {"normalize": bool(pipe.get("normalize", True)), "frame_stack": int(pipe.get("frame_stack", 1)),
                     "arm_ttc_s": pipe.get("arm_ttc_s"), "pre_arm_ttc_s": pipe.get("pre_arm_ttc_s"),
                     "ttc_kernels_s": list(pipe.get("ttc_kernels_s") or [])},
        "env_config_for_policy": {k: v for k, v in spec.env_config.items() if k == "observation"},
        "val_bank": os.path.relpath(val_bank, out) if Path(val_bank).is_relative_to(out) else val_bank,
        "val_seeds": [min(val_seeds), max(val_seeds)],
        "bank_fingerprints": {"train": None if spec.bank is None else load_bank(spec.bank).fingerprint,
                              "val": load_bank(val_bank).fingerprint},
        "command": command or " ".join(shlex.quote(a) for a in sys.argv),
        "versions": _versions(),
    }

    def validate() -> None:
        normalizer = ObsNormalizer.from_vec_normalize(norm) if pipe.get("normalize", True) else None
        policy = learned_from_model(model, normalizer, hp)
        s = summarise(rollout(policy, spec.env_id, val_config, val_seeds))
        entry = {"timesteps": int(model.num_timesteps), "mean_reward": s.mean_reward,
                 "in_window_rate": None if math.isnan(s.in_window_rate) else s.in_window_rate,
                 "false_fires": s.false_fires, "early": s.early, "late": s.late, "misses": s.misses}
        state["history"].append(entry)
        model.logger.record("validation/mean_reward", s.mean_reward)
        model.logger.record("validation/false_fires", s.false_fires)
        model.logger.dump(model.num_timesteps)
        best = state["best_mean_reward"]
        if best is None or s.mean_reward > best:
            state["best_mean_reward"] = s.mean_reward
            state["best_timesteps"] = int(model.num_timesteps)
            _save_model(model, out / "policy.zip")
            if normalizer is not None:
                _write_json(out / "normalizer.json", normalizer.to_json())
        (out / "last").mkdir(exist_ok=True)
        _save_model(model, out / "last" / "model.zip")
        _write_json(out / "last" / "normalizer.json", ObsNormalizer.from_vec_normalize(norm).to_json())
        state["num_timesteps"] = int(model.num_timesteps)
        _write_json(out / "last" / "state.json", state)
        _write_json(meta_path, {**meta, "validation": state["history"], "warm_start": state.get("warm_start"),
                                "best": {"mean_reward": state["best_mean_reward"],
                                         "timesteps": state.get("best_timesteps")}})

    callback = _Callbacks(validate, spec.eval_freq, spec.timesteps, progress)
    try:
        if state.get("warm_start") and not state["history"]:
            validate()  # the warm-started policy, before any RL update
        remaining = spec.timesteps - int(model.num_timesteps)
        if remaining > 0:
            model.learn(total_timesteps=remaining, callback=callback, reset_num_timesteps=not resume)
        if not state["history"] or state["history"][-1]["timesteps"] != model.num_timesteps:
            validate()
    finally:
        callback.close()
        env.close()
    return out


def _jsonable(value: Any) -> Any:
    return json.loads(json.dumps(value, default=lambda o: list(o) if isinstance(o, tuple) else str(o)))


class _Callbacks:
    """SB3 callback (built lazily): validation every `eval_freq` timesteps and a tqdm bar."""

    def __new__(cls, validate: Any, eval_freq: int, total: int, progress: bool) -> Any:
        from stable_baselines3.common.callbacks import BaseCallback
        from tqdm import tqdm

        class Callback(BaseCallback):
            def __init__(self) -> None:
                super().__init__()
                self.bar = tqdm(total=total, desc="train-policy", unit="step", disable=not progress)
                self.next_eval = None

            def _on_training_start(self) -> None:
                self.bar.n = int(self.model.num_timesteps)
                self.bar.refresh()
                self.next_eval = (int(self.model.num_timesteps) // eval_freq + 1) * eval_freq

            def _on_step(self) -> bool:
                self.bar.update(int(self.model.num_timesteps) - self.bar.n)
                if self.model.num_timesteps >= self.next_eval:
                    validate()
                    self.next_eval += eval_freq
                return True

            def close(self) -> None:
                self.bar.close()

        return Callback()
