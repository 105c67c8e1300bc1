"""Learned policies for inference: an SB3 network with the observation pipeline it was trained behind.

`LearnedPolicy.predict` reproduces the training-time pipeline of `policies.rl` exactly:
`policy_features` (the observation and TTC kernels), VecNormalize's observation normalisation (statistics frozen, from `normalizer.json`), then
VecFrameStack's stacking (newest frame last, zeros at an episode's start; the stack is the
SB3 `state`, passed back in as for recurrent policies), then the network, with the fire
action masked until the estimated TTC is below `arm_ttc_s` (`arm_mask`).

Loading never unpickles: the zip's parameters load with `torch.load(weights_only=True)`
(SB3's `load_from_zip_file(load_data=False)`), the network is rebuilt from the zip's JSON
(spaces' shapes, `policy_kwargs`) and refused where those hold pickled objects.
"""

from __future__ import annotations

import json
import math
import os
import zipfile
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from policies.rules import TTCThresholdPolicy
from precrash_env.observation import EGO_FEATURES, OBJECT_FEATURES
from precrash_env.restraints import FIRE, IDLE, REVERSIBLE

NORMALIZER_FORMAT = "precrash-obs-normalizer"
RUN_METADATA = "metadata.json"
_NF = len(OBJECT_FEATURES)
_PRESENT, _TTC = OBJECT_FEATURES.index("present"), OBJECT_FEATURES.index("ttc")
_FIRED, _REV_ON = -1, -3  # indices of the "irreversible_fired" and "reversible_on" ego features
assert EGO_FEATURES[_FIRED] == "irreversible_fired" and EGO_FEATURES[_REV_ON] == "reversible_on"


class PolicyFileError(ValueError):
    """A policy file or run directory that cannot be loaded safely."""


# --- the arm mask --------------------------------------------------------------------------

def arm_mask(obs: np.ndarray, arm_ttc_s: float | None, pre_arm_ttc_s: float | None = None) -> np.ndarray:
    """(n, 3) bool action masks of raw "objects" observations (n, obs_dim). Idle is always allowed; fire
    once armed: an estimated TTC below `arm_ttc_s` (or already fired); the reversible stage once pre-armed:
    an estimated TTC below `pre_arm_ttc_s` (or already on, or fired). None: that action is never masked.

    Why it is justified (default actuator model): a fire more than ~0.5 s before contact is worth at
    most exp(-(0.5 - 0.25) / 0.1) = 8 % of an in-window fire, and a latched fire without contact costs
    20 points; the pretensioner is fully ready 0.2 s after it goes on, so switching it on earlier than
    ~1.5 s before a predicted contact adds nothing. A policy loses nothing by waiting while its own
    perception predicts no contact that soon, and the mask spares it learning that first: outside a
    threat it has no decision to make, so the returns of ordinary driving carry no exploration noise.
    """
    obs = np.atleast_2d(np.asarray(obs, np.float64))
    masks = np.ones((obs.shape[0], 3), dtype=bool)
    if arm_ttc_s is None and pre_arm_ttc_s is None:
        return masks
    ttc = TTCThresholdPolicy.min_ttc(obs)
    fired = obs[:, _FIRED] > 0.5
    if arm_ttc_s is not None:
        masks[:, FIRE] = (ttc < arm_ttc_s) | fired
    if pre_arm_ttc_s is not None:
        masks[:, REVERSIBLE] = (ttc < pre_arm_ttc_s) | fired | (obs[:, _REV_ON] > 0.5)
    return masks


def policy_features(obs: np.ndarray, ttc_kernels_s: Sequence[float] = ()) -> np.ndarray:
    """(n, obs_dim + K * len(ttc_kernels_s)) float32: the raw "objects" observations (n, obs_dim) and, per
    object row k and kernel tau, exp(-ttc_k / tau) (0 for an absent row). Why: after normalisation the raw
    TTC of 0.2 s and of 0.45 s differ by ~0.1 standard deviations (most frames see no threat, TTC at its
    10 s clip), while the restraint window is decided between them; the kernels resolve that range."""
    obs = np.atleast_2d(np.asarray(obs, np.float32))
    if not len(ttc_kernels_s):
        return obs
    k = (obs.shape[1] - len(EGO_FEATURES)) // _NF
    rows = obs[:, : k * _NF].reshape(obs.shape[0], k, _NF)
    present = rows[..., _PRESENT] > 0.5
    ttc = rows[..., _TTC].astype(np.float64)
    extra = [np.where(present, np.exp(-ttc / tau), 0.0) for tau in ttc_kernels_s]
    return np.concatenate([obs, np.concatenate(extra, axis=1).astype(np.float32)], axis=1)


def masked_action(action: np.ndarray, masks: np.ndarray) -> np.ndarray:
    """The action an algorithm without masks gets executed: a masked fire becomes the reversible stage
    (or idle where that is masked too), a masked reversible stage becomes idle."""
    a = np.asarray(action, dtype=np.int64).copy()
    rows = np.arange(a.shape[0])
    a = np.where(~masks[rows, a] & (a == FIRE), REVERSIBLE, a)
    return np.where(~masks[rows, a], IDLE, a)


# --- observation normaliser ------------------------------------------------------------------

class ObsNormalizer:
    """VecNormalize's observation transform with frozen statistics: clip((x - mean) / sqrt(var + eps))."""

    def __init__(self, mean: np.ndarray, var: np.ndarray, count: float, clip_obs: float, epsilon: float) -> None:
        self.mean, self.var = np.array(mean, np.float64), np.array(var, np.float64)
        if self.mean.ndim != 1 or self.mean.shape != self.var.shape or np.any(self.var < 0) \
                or not (np.all(np.isfinite(self.mean)) and np.all(np.isfinite(self.var))):
            raise PolicyFileError("normaliser: mean and var must be finite 1-D arrays of one length, var >= 0")
        self.count, self.clip_obs, self.epsilon = float(count), float(clip_obs), float(epsilon)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return np.clip((obs - self.mean) / np.sqrt(self.var + self.epsilon), -self.clip_obs, self.clip_obs)

    def to_json(self) -> dict[str, Any]:
        return {"format": NORMALIZER_FORMAT, "mean": self.mean.tolist(), "var": self.var.tolist(),
                "count": self.count, "clip_obs": self.clip_obs, "epsilon": self.epsilon}

    @classmethod
    def from_json(cls, payload: Any, where: str) -> "ObsNormalizer":
        if not isinstance(payload, dict) or payload.get("format") != NORMALIZER_FORMAT:
            raise PolicyFileError(f"{where}: not an observation normaliser ({NORMALIZER_FORMAT!r})")
        try:
            return cls(payload["mean"], payload["var"], payload["count"], payload["clip_obs"], payload["epsilon"])
        except (KeyError, TypeError, ValueError) as err:
            raise PolicyFileError(f"{where}: {err}") from None

    @classmethod
    def from_vec_normalize(cls, venv: Any) -> "ObsNormalizer":
        rms = venv.obs_rms
        return cls(rms.mean, rms.var, rms.count, venv.clip_obs, venv.epsilon)


# --- the policy ---------------------------------------------------------------------------------

class LearnedPolicy:
    """An SB3 policy network behind its normaliser, frame stack and arm mask (see the module doc)."""

    def __init__(self, net: Any, obs_dim: int, normalizer: ObsNormalizer | None = None, frame_stack: int = 1,
                 arm_ttc_s: float | None = None, maskable: bool = False, metadata: dict | None = None,
                 pre_arm_ttc_s: float | None = None, ttc_kernels_s: Sequence[float] = ()) -> None:
        if not isinstance(frame_stack, int) or frame_stack < 1:
            raise ValueError(f"frame_stack must be an int >= 1, got {frame_stack!r}")
        if normalizer is not None and normalizer.mean.shape != (obs_dim,):
            raise PolicyFileError(f"the normaliser is for observations of size {normalizer.mean.shape[0]}, the "
                                  f"network for {obs_dim} (x {frame_stack} frames)")
        self.net, self.obs_dim, self.normalizer = net, int(obs_dim), normalizer
        self.frame_stack, self.arm_ttc_s, self.maskable = frame_stack, arm_ttc_s, maskable
        self.pre_arm_ttc_s, self.ttc_kernels_s = pre_arm_ttc_s, tuple(float(t) for t in ttc_kernels_s)
        self.metadata = dict(metadata or {})

    @property
    def env_config(self) -> dict[str, Any]:
        """The env config keys the policy was trained with that its input depends on (the observation)."""
        return dict(self.metadata.get("env_config_for_policy", {}))

    def reset(self) -> None:
        """Nothing to reset: the frame stack travels in SB3's `state`."""

    def predict(self, observation: np.ndarray, state: np.ndarray | None = None,
                episode_start: np.ndarray | None = None, deterministic: bool = True) -> tuple[Any, np.ndarray | None]:
        raw = np.asarray(observation, dtype=np.float32)
        single = raw.ndim == 1
        batch = raw[None] if single else raw
        feats = policy_features(batch, self.ttc_kernels_s) if batch.ndim == 2 else batch
        if batch.ndim != 2 or feats.shape[1] != self.obs_dim:
            raise ValueError(f"observation of shape {raw.shape} does not fit this policy (its features: {self.obs_dim} "
                             f"values per frame); it was trained with env config {self.env_config}")
        n = batch.shape[0]
        x = self.normalizer(feats) if self.normalizer is not None else feats
        stack = np.zeros((n, self.obs_dim * self.frame_stack), np.float32) if state is None \
            else np.array(state, dtype=np.float32, copy=True)
        if stack.shape != (n, self.obs_dim * self.frame_stack):
            raise ValueError(f"state must be the stack this policy returned, shape {(n, self.obs_dim * self.frame_stack)},"
                             f" got {stack.shape}")
        if episode_start is not None:
            stack[np.asarray(episode_start, dtype=bool).reshape(n)] = 0.0
        stack = np.roll(stack, -self.obs_dim, axis=1)
        stack[:, -self.obs_dim:] = x
        masks = arm_mask(batch, self.arm_ttc_s, self.pre_arm_ttc_s)
        if self.maskable:
            action, _ = self.net.predict(stack, deterministic=deterministic, action_masks=masks)
        else:
            action, _ = self.net.predict(stack, deterministic=deterministic)
        action = masked_action(np.asarray(action, dtype=np.int64).reshape(n), masks)
        out_state = stack if self.frame_stack > 1 else None
        return (action[0] if single else action), out_state


# --- loading -----------------------------------------------------------------------------------

def _zip_data(path: Path) -> dict[str, Any]:
    try:
        with zipfile.ZipFile(path) as z:
            if "data" not in z.namelist() or "policy.pth" not in z.namelist():
                raise PolicyFileError(f"{path}: not a stable-baselines3 model zip (no 'data' or 'policy.pth')")
            return json.loads(z.read("data"))
    except zipfile.BadZipFile as err:
        raise PolicyFileError(f"{path}: not a zip file ({err})") from None
    except json.JSONDecodeError as err:
        raise PolicyFileError(f"{path}: its 'data' entry is not JSON ({err})") from None


def _plain(value: Any, where: str) -> Any:
    """`value` if it holds no pickled object, else PolicyFileError."""
    if isinstance(value, dict):
        if ":serialized:" in value:
            raise PolicyFileError(f"{where} holds a pickled object ({value.get(':type:', '?')}); refusing to unpickle it. "
                                  "Load a trusted file yourself with stable-baselines3 and pass the model instead")
        return {k: _plain(v, where) for k, v in value.items()}
    if isinstance(value, list):
        return [_plain(v, where) for v in value]
    return value


def load_network(path: str | os.PathLike[str]) -> tuple[Any, int, bool]:
    """(SB3 policy network, observation size, maskable) of an SB3 model zip, without unpickling anything."""
    import gymnasium as gym
    from stable_baselines3.common.save_util import load_from_zip_file

    path = Path(path)
    data = _zip_data(path)
    try:
        shape = data["observation_space"]["_shape"]
        n_actions = int(data["action_space"]["n"])
    except (KeyError, TypeError, ValueError):
        raise PolicyFileError(f"{path}: needs a Box observation space and a Discrete action space") from None
    if not (isinstance(shape, list) and len(shape) == 1 and isinstance(shape[0], int)):
        raise PolicyFileError(f"{path}: observation shape {shape!r} is not one vector")
    if n_actions != 3:
        raise PolicyFileError(f"{path}: the model has {n_actions} actions; the env has 3")
    kwargs = _plain(data.get("policy_kwargs") or {}, f"{path}: policy_kwargs")
    module = str(data.get("policy_class", {}).get("__module__", ""))
    _, params, _ = load_from_zip_file(path, device="cpu", load_data=False)
    state = params.get("policy")
    if not isinstance(state, dict):
        raise PolicyFileError(f"{path}: no policy parameters")
    obs_space = gym.spaces.Box(-np.inf, np.inf, shape=(shape[0],), dtype=np.float32)
    act_space = gym.spaces.Discrete(3)
    maskable = "maskable" in module
    if "action_net.weight" in state:
        if maskable:
            from sb3_contrib.common.maskable.policies import MaskableActorCriticPolicy as cls
        else:
            from stable_baselines3.common.policies import ActorCriticPolicy as cls
    elif any(k.startswith("quantile_net.") for k in state):
        from sb3_contrib.qrdqn.policies import QRDQNPolicy as cls
    elif any(k.startswith("q_net.") for k in state):
        from stable_baselines3.dqn.policies import DQNPolicy as cls
    else:
        raise PolicyFileError(f"{path}: unknown policy network (parameters {sorted(state)[:4]} ...)")
    try:
        net = cls(obs_space, act_space, lambda _: 0.0, **kwargs)
        net.load_state_dict(state)
    except (RuntimeError, TypeError, ValueError) as err:
        raise PolicyFileError(f"{path}: the parameters do not fit a {cls.__name__} with policy_kwargs {kwargs}: "
                              f"{str(err).splitlines()[0]}") from None
    net.set_training_mode(False)
    return net, shape[0], maskable


def load_learned(path: str | os.PathLike[str]) -> LearnedPolicy:
    """A run directory of `precrash train-policy` (metadata.json, policy.zip, normalizer.json) or a bare
    SB3 model zip (no normaliser, frame stack or mask)."""
    path = Path(path)
    if path.is_dir():
        meta_path = path / RUN_METADATA
        if not meta_path.is_file():
            raise PolicyFileError(f"{path}: not a training run directory (no {RUN_METADATA})")
        try:
            meta = json.loads(meta_path.read_text())
        except json.JSONDecodeError as err:
            raise PolicyFileError(f"{meta_path}: not JSON ({err})") from None
        pipe = meta.get("pipeline") if isinstance(meta, dict) else None
        if not isinstance(pipe, dict):
            raise PolicyFileError(f"{meta_path}: no 'pipeline' entry")
        zip_path = path / "policy.zip"
        if not zip_path.is_file():
            raise PolicyFileError(f"{path}: no policy.zip (the run has not evaluated a policy yet)")
        net, dim_stacked, maskable = load_network(zip_path)
        normalizer = None
        if pipe.get("normalize"):
            norm_path = path / "normalizer.json"
            try:
                normalizer = ObsNormalizer.from_json(json.loads(norm_path.read_text()), os.fspath(norm_path))
            except (OSError, json.JSONDecodeError) as err:
                raise PolicyFileError(f"{norm_path}: {err}") from None
        stack = pipe.get("frame_stack", 1)
        arm, pre_arm = pipe.get("arm_ttc_s"), pipe.get("pre_arm_ttc_s")
        if not isinstance(stack, int) or stack < 1 or dim_stacked % stack:
            raise PolicyFileError(f"{meta_path}: frame_stack {stack!r} does not divide the network input {dim_stacked}")
        kernels = pipe.get("ttc_kernels_s") or []
        for name, v in (("arm_ttc_s", arm), ("pre_arm_ttc_s", pre_arm), *(("ttc_kernels_s", t) for t in kernels)):
            if v is not None and not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise PolicyFileError(f"{meta_path}: {name} must be a number > 0 or null, got {v!r}")
        return LearnedPolicy(net, dim_stacked // stack, normalizer, stack, arm, maskable, meta, pre_arm, kernels)
    if path.suffix == ".zip" and path.is_file():
        net, dim, maskable = load_network(path)
        return LearnedPolicy(net, dim, maskable=maskable, metadata={"source": os.fspath(path)})
    raise PolicyFileError(f"{path}: neither a training run directory nor an SB3 .zip file")


def export_run(run: str | os.PathLike[str], out: str | os.PathLike[str]) -> Path:
    """Copy what inference needs of a training run (metadata.json, normalizer.json, policy.zip without the
    optimizer state) into the directory `out`, each file atomically; returns `out`. The copy loads as the
    run does (`load_learned`) and is a few hundred kB (shipped policies)."""
    from perception.atomic import atomic_path

    run, out = Path(run), Path(out)
    load_learned(run)  # a complete, loadable run
    out.mkdir(parents=True, exist_ok=True)
    for name in (RUN_METADATA, "normalizer.json"):
        if (run / name).is_file():
            with atomic_path(out / name) as tmp:
                tmp.write_bytes((run / name).read_bytes())
    with zipfile.ZipFile(run / "policy.zip") as src, atomic_path(out / "policy.zip") as tmp:
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as dst:
            for info in src.infolist():
                if info.filename != "policy.optimizer.pth":
                    dst.writestr(info.filename, src.read(info.filename))
    return out
