"""Perception bank: run a perceiver over seeded episodes once, replay its estimates exactly.

Restraint actions never change the world, so for a seeded episode the perceiver's
estimates do not depend on the policy. A bank stores them, step by step, with the world
facts a policy is scored on (contact time, ego delta-v), so that any number of policies,
training runs and studies replay radar perception at the cost of the oracle:

- in the env: `config["bank"] = path` steps the world live and takes the estimates from
  the bank (bit-identical to live perception; a step whose time differs from the bank's
  raises `BankError`);
- offline: `policies.offline.rollout` scores a policy on banked episodes without the world.

File (HDF5, format "precrash-perception-bank", version 1), all episodes in flat arrays::

    /   attrs: format, format_version, created_by, env_id, config_json (the
               perception-relevant config, `bank_config`), fingerprint (sha256 of it),
               perception, sensor, fidelity, family, ego_box (5,)
    episodes    (n_episodes,)  EPISODE_DTYPE: seed, first_obs, n_obs, collision_time
                               and delta_v (NaN: none), end (0 contact, 1 scenario end,
                               2 cut by max_duration_s)
    family      (n_episodes,)  str, the episode's sampled family
    scenario    (n_episodes,)  str, json of the sampled scenario parameters
    time        (n_obs_total,) float64 s, time of each observation (reset first)
    ego_speed   (n_obs_total,) float64 m/s, ego speed at each observation
    est_offset  (n_obs_total + 1,) int64, CSR: observation i has
                               estimates[est_offset[i]:est_offset[i + 1]]
    estimates   (n_est_total,) ESTIMATE_DTYPE, the perceiver's ObjectEstimates of each
                               observation's frame, before the env's perception latency
                               (so one bank serves every `perception_latency_cycles`)

Written atomically; the same arguments give identical bytes for any worker count.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import h5py
import numpy as np

from perception.atomic import atomic_path
from perception.types import ObjectEstimate, PointCloud

FORMAT = "precrash-perception-bank"
FORMAT_VERSION = 1
ESTIMATE_FIELDS = ("x", "y", "vx", "vy", "heading", "length", "width", "speed", "score")
ESTIMATE_DTYPE = np.dtype([(f, np.float64) for f in ESTIMATE_FIELDS] + [("track_id", np.int64)])
EPISODE_DTYPE = np.dtype([("seed", np.int64), ("first_obs", np.int64), ("n_obs", np.int64),
                          ("collision_time", np.float64), ("delta_v", np.float64), ("end", np.int8)])
ENDS = ("contact", "scenario_end", "max_duration")
_DATASETS = ("episodes", "family", "scenario", "time", "ego_speed", "est_offset", "estimates")
_STR = h5py.string_dtype("utf-8")


class BankError(ValueError):
    """A bank file that cannot be read, or that does not match the env asking for it."""


# --- what a bank depends on ------------------------------------------------------------------

def bank_config(settings: Any) -> dict[str, Any]:
    """The part of an env's validated settings that the perceiver's estimates depend on.

    Observation, restraints, reward and impact are not in it: they act after perception,
    so one bank serves every reward or observation variant.
    """
    from precrash_env.perceivers import perceiver_spec

    spec = perceiver_spec(settings.perception)
    return _jsonable({
        "family": settings.family,
        "scenario": dict(settings.scenario),
        "sensor": settings.sensor.name,
        "sensor_params": dataclasses.asdict(settings.sensor),
        "fidelity": settings.fidelity,
        "perception": settings.perception,
        "perceiver": spec.identity(settings.sensor) if spec.identity is not None else {},
        "ego": dataclasses.asdict(settings.ego),
        "max_duration_s": settings.max_duration_s,
    })


def _jsonable(value: Any) -> Any:
    return json.loads(json.dumps(value, sort_keys=True, default=_json_default))


def _json_default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def fingerprint(config: Mapping[str, Any]) -> str:
    return hashlib.sha256(json.dumps(config, sort_keys=True).encode()).hexdigest()


def config_differences(bank: Mapping[str, Any], env: Mapping[str, Any]) -> list[str]:
    """Human-readable differences between a bank's config and an env's, key by key."""
    out = []
    for key in sorted(set(bank) | set(env)):
        a, b = bank.get(key), env.get(key)
        if a == b:
            continue
        if isinstance(a, Mapping) and isinstance(b, Mapping):
            sub = [k for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]
            out.append(f"{key} ({', '.join(f'{k}: bank {a.get(k)!r}, env {b.get(k)!r}' for k in sub)})")
        else:
            out.append(f"{key}: bank {a!r}, env {b!r}")
    return out


# --- one banked episode ------------------------------------------------------------------------

@dataclass(frozen=True)
class BankEpisode:
    """The perceiver's output and the world facts of one seeded episode."""

    seed: int
    family: str
    scenario: dict[str, Any]
    time: np.ndarray  # (n_obs,) s
    ego_speed: np.ndarray  # (n_obs,) m/s
    est_offset: np.ndarray  # (n_obs + 1,) into `estimates`
    estimates: np.ndarray  # ESTIMATE_DTYPE
    collision_time: float | None
    delta_v: float | None
    end: str  # one of ENDS

    @property
    def n_obs(self) -> int:
        return int(self.time.shape[0])

    @property
    def steps(self) -> int:
        return self.n_obs - 1

    def estimates_at(self, k: int) -> list[ObjectEstimate]:
        rows = self.estimates[self.est_offset[k]:self.est_offset[k + 1]]
        return [ObjectEstimate(*r[:len(ESTIMATE_FIELDS)], track_id=r[-1]) for r in rows.tolist()]


def record_episode(env_id: str, config: Mapping[str, Any], seed: int) -> BankEpisode:
    """Run one seeded episode with idle actions and keep every estimate the perceiver returned."""
    import gymnasium as gym

    import precrash_env  # noqa: F401  (registers the ids)
    from precrash_env.perceivers import perceiver_spec

    if config.get("bank") is not None:
        raise ValueError("config['bank'] must be None when recording a bank")
    spec = perceiver_spec(config.get("perception", "oracle"))
    from precrash_env.pool import single_threaded

    with single_threaded(torch=spec.uses_torch):
        env = gym.make(env_id, config=dict(config))
        try:
            base = env.unwrapped
            times, speeds, rows, offsets = [], [], [], [0]

            def capture() -> None:
                times.append(base.time)
                speeds.append(float(base.world.ego.speed))
                rows.extend(_estimate_row(e) for e in base.raw_estimates)
                offsets.append(len(rows))

            _, info = env.reset(seed=seed)
            capture()
            done = terminated = False
            while not done:
                _, _, terminated, truncated, info = env.step(0)
                capture()
                done = terminated or truncated
            end = "contact" if info["collision"] else ("scenario_end" if terminated else "max_duration")
        finally:
            env.close()
    return BankEpisode(
        seed=int(seed), family=str(info["family"]), scenario=_jsonable(info["scenario"]),
        time=np.array(times, np.float64), ego_speed=np.array(speeds, np.float64),
        est_offset=np.array(offsets, np.int64), estimates=np.array(rows, dtype=ESTIMATE_DTYPE),
        collision_time=info["collision_time"], delta_v=info["delta_v"], end=end)


def _estimate_row(e: ObjectEstimate) -> tuple:
    return (*(float(getattr(e, f)) for f in ESTIMATE_FIELDS), int(e.track_id))


def _record_task(args: tuple[str, dict, int]) -> BankEpisode:
    return record_episode(*args)


# --- a whole bank --------------------------------------------------------------------------------

@dataclass(frozen=True)
class PerceptionBank:
    """A bank file in memory: header, config and every episode, by seed."""

    path: str
    env_id: str
    config: dict[str, Any]
    fingerprint: str
    created_by: str
    ego_box: np.ndarray
    episodes: dict[int, BankEpisode]

    @property
    def perception(self) -> str:
        return self.config["perception"]

    @property
    def seeds(self) -> list[int]:
        return list(self.episodes)

    def describe_seeds(self) -> str:
        s = self.seeds
        if s == list(range(s[0], s[0] + len(s))):
            return f"seeds {s[0]}..{s[-1]}"
        return f"{len(s)} seeds from {min(s)} to {max(s)}"

    def episode(self, seed: int) -> BankEpisode:
        try:
            return self.episodes[int(seed)]
        except KeyError:
            raise BankError(f"seed {seed} is not in the bank {self.path} ({self.describe_seeds()}, "
                            f"{len(self.episodes)} episodes); build one that holds it with `precrash bank`") from None

    def check_matches(self, config: Mapping[str, Any]) -> None:
        """BankError naming every difference between this bank's config and an env's (`bank_config`)."""
        diff = config_differences(self.config, config)
        if diff:
            raise BankError(f"the bank {self.path} does not match this env: " + "; ".join(diff))


def build_bank(env_id: str, config: Mapping[str, Any] | None, seed: int, episodes: int, out: str | os.PathLike[str],
               workers: int = 1, progress: bool = True) -> Path:
    """Record episodes seed .. seed + episodes - 1 of `env_id` (its `config`) into the bank `out`."""
    import gymnasium as gym
    from tqdm import tqdm

    import precrash_env
    from precrash_env.pool import ordered_map

    if env_id not in precrash_env.ENV_IDS:
        raise ValueError(f"env must be one of {list(precrash_env.ENV_IDS)}, got {env_id!r}")
    for name, v, lo in (("seed", seed, 0), ("episodes", episodes, 1), ("workers", workers, 1)):
        if isinstance(v, bool) or not isinstance(v, int) or v < lo:
            raise ValueError(f"{name} must be an int >= {lo}, got {v!r}")
    if not isinstance(out, (str, os.PathLike)) or not os.fspath(out) or Path(out).is_dir():
        raise ValueError(f"out must be a file path, got {out!r}")
    config = dict(config or {})
    if config.get("bank") is not None:
        raise ValueError("config['bank'] must be None when building a bank")
    probe = gym.make(env_id, config=config)  # validates the config before any work
    try:
        base = probe.unwrapped
        if base.settings.observation.type != "objects":
            raise ValueError("a bank replays 'objects' observations; config['observation']['type'] must be 'objects'")
        bcfg = bank_config(base.settings)
        ego_box = np.asarray(base.ego_box_sensor_frame(), np.float64)
    finally:
        probe.close()
    tasks = [(env_id, config, seed + i) for i in range(episodes)]
    eps = []
    with tqdm(total=episodes, desc=f"bank {env_id}/{bcfg['perception']}/{bcfg['sensor']}", unit="episode",
              disable=not progress) as bar:
        for ep in ordered_map(_record_task, tasks, min(workers, episodes)):
            eps.append(ep)
            bar.update(1)
    return write_bank(out, env_id, bcfg, ego_box, eps)


def write_bank(out: str | os.PathLike[str], env_id: str, config: Mapping[str, Any], ego_box: np.ndarray,
               episodes: Sequence[BankEpisode]) -> Path:
    """Write banked episodes (in the given order) atomically."""
    seeds = [e.seed for e in episodes]
    if len(set(seeds)) != len(seeds):
        raise ValueError("episodes must have distinct seeds")
    table = np.zeros(len(episodes), EPISODE_DTYPE)
    first = 0
    for i, e in enumerate(episodes):
        table[i] = (e.seed, first, e.n_obs, _nan(e.collision_time), _nan(e.delta_v), ENDS.index(e.end))
        first += e.n_obs
    offsets = [np.zeros(1, np.int64)]
    base = 0
    for e in episodes:
        offsets.append(e.est_offset[1:] + base)
        base += int(e.est_offset[-1])
    with atomic_path(out) as tmp:
        with h5py.File(tmp, "w") as f:
            f.attrs["format"] = FORMAT
            f.attrs["format_version"] = np.int64(FORMAT_VERSION)
            f.attrs["created_by"] = _package_version()
            f.attrs["env_id"] = env_id
            f.attrs["config_json"] = json.dumps(config, sort_keys=True)
            f.attrs["fingerprint"] = fingerprint(config)
            for key in ("perception", "sensor", "fidelity", "family"):
                f.attrs[key] = str(config[key])
            f.attrs["ego_box"] = np.asarray(ego_box, np.float64)
            f.create_dataset("episodes", data=table)
            f.create_dataset("family", data=np.array([e.family for e in episodes], dtype=object), dtype=_STR)
            f.create_dataset("scenario", data=np.array([json.dumps(e.scenario, sort_keys=True) for e in episodes],
                                                       dtype=object), dtype=_STR)
            f.create_dataset("time", data=_cat([e.time for e in episodes], np.float64))
            f.create_dataset("ego_speed", data=_cat([e.ego_speed for e in episodes], np.float64))
            f.create_dataset("est_offset", data=np.concatenate(offsets))
            f.create_dataset("estimates", data=_cat([e.estimates for e in episodes], ESTIMATE_DTYPE))
    return Path(out)


def _cat(arrays: list[np.ndarray], dtype: Any) -> np.ndarray:
    return np.concatenate(arrays).astype(dtype, copy=False) if arrays else np.zeros(0, dtype)


def _nan(v: float | None) -> float:
    return math.nan if v is None else float(v)


def _package_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("precrash")
    except PackageNotFoundError:
        return "unknown"


# --- reading -------------------------------------------------------------------------------------

_CACHE: dict[tuple[str, int, int], PerceptionBank] = {}


def load_bank(path: str | os.PathLike[str]) -> PerceptionBank:
    """Read a bank (cached per process while the file is unchanged); BankError for a foreign or broken file."""
    if not isinstance(path, (str, os.PathLike)) or not os.fspath(path):
        raise BankError(f"bank must be a file path, got {path!r}")
    p = os.path.realpath(os.fspath(path))
    try:
        st = os.stat(p)
    except FileNotFoundError:
        raise BankError(f"bank file {os.fspath(path)} does not exist; build it with `precrash bank`") from None
    key = (p, st.st_mtime_ns, st.st_size)
    if key not in _CACHE:
        _CACHE.clear()  # one bank per process at a time is the common case; keep memory bounded
        _CACHE[key] = _read(os.fspath(path))
    return _CACHE[key]


def _read(path: str) -> PerceptionBank:
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise BankError(f"{path}: not a readable HDF5 file (truncated or not HDF5?): {exc}") from None
    with f:
        fmt = _attr(f, "format", path)
        if fmt != FORMAT:
            raise BankError(f"{path}: format is {fmt!r}, expected {FORMAT!r} (a perception bank from `precrash bank`)")
        version = f.attrs.get("format_version")
        if version is None or int(version) != FORMAT_VERSION:
            raise BankError(f"{path}: format_version {version!r}; this reader reads version {FORMAT_VERSION}")
        missing = [k for k in _DATASETS if k not in f]
        if missing:
            raise BankError(f"{path}: missing datasets {missing}")
        try:
            config = json.loads(_attr(f, "config_json", path))
            data = {k: f[k][()] for k in _DATASETS}
            ego_box = np.asarray(f.attrs["ego_box"], np.float64)
            env_id, created_by, stored_fp = (_attr(f, k, path) for k in ("env_id", "created_by", "fingerprint"))
        except (OSError, KeyError, ValueError) as exc:
            raise BankError(f"{path}: unreadable bank ({type(exc).__name__}: {exc})") from None
    if fingerprint(config) != stored_fp:
        raise BankError(f"{path}: the stored fingerprint does not match its config (a modified file?)")
    return PerceptionBank(path, env_id, config, stored_fp, created_by, ego_box, _episodes(path, data))


def _attr(f: h5py.File, key: str, path: str) -> str:
    if key not in f.attrs:
        raise BankError(f"{path}: no {key!r} attribute; not a perception bank")
    v = f.attrs[key]
    return v.decode() if isinstance(v, bytes) else str(v)


def _episodes(path: str, d: dict[str, np.ndarray]) -> dict[int, BankEpisode]:
    table = d["episodes"]
    n_obs_total = d["time"].shape[0]
    off = d["est_offset"]
    if (table.dtype != EPISODE_DTYPE or d["estimates"].dtype != ESTIMATE_DTYPE or d["ego_speed"].shape != (n_obs_total,)
            or off.shape != (n_obs_total + 1,) or d["family"].shape != table.shape or d["scenario"].shape != table.shape):
        raise BankError(f"{path}: inconsistent dataset shapes or types (a truncated or foreign file?)")
    if n_obs_total and (off[0] != 0 or off[-1] != d["estimates"].shape[0] or np.any(np.diff(off) < 0)):
        raise BankError(f"{path}: estimate offsets are not a valid index")
    out: dict[int, BankEpisode] = {}
    expected_first = 0
    for i, row in enumerate(table):
        first, n = int(row["first_obs"]), int(row["n_obs"])
        if first != expected_first or n < 1 or first + n > n_obs_total or not 0 <= row["end"] < len(ENDS):
            raise BankError(f"{path}: episode table row {i} is not consistent with the arrays")
        expected_first = first + n
        seed = int(row["seed"])
        if seed in out:
            raise BankError(f"{path}: seed {seed} appears twice")
        e_lo, e_hi = int(off[first]), int(off[first + n])
        out[seed] = BankEpisode(
            seed=seed, family=_s(d["family"][i]), scenario=json.loads(_s(d["scenario"][i])),
            time=d["time"][first:first + n], ego_speed=d["ego_speed"][first:first + n],
            est_offset=off[first:first + n + 1] - e_lo, estimates=d["estimates"][e_lo:e_hi],
            collision_time=None if math.isnan(row["collision_time"]) else float(row["collision_time"]),
            delta_v=None if math.isnan(row["delta_v"]) else float(row["delta_v"]), end=ENDS[int(row["end"])])
    if expected_first != n_obs_total:
        raise BankError(f"{path}: the episode table does not cover the arrays")
    if not out:
        raise BankError(f"{path}: the bank holds no episode")
    return out


def _s(v: Any) -> str:
    return v.decode() if isinstance(v, bytes) else str(v)


# --- replay in the env ---------------------------------------------------------------------------

class BankReplay:
    """A perceiver that returns a banked episode's estimates, step by step, checking the step times."""

    def __init__(self, bank: PerceptionBank, episode: BankEpisode) -> None:
        self.bank, self.episode = bank, episode
        self._k = 0

    def reset(self) -> None:
        self._k = 0

    def update(self, pointcloud: PointCloud, t: float) -> list[ObjectEstimate]:
        ep, k = self.episode, self._k
        if k >= ep.n_obs or ep.time[k] != t:
            have = f"t = {ep.time[k]!r} s" if k < ep.n_obs else f"only {ep.n_obs} observations"
            raise BankError(f"bank {self.bank.path}, seed {ep.seed}: observation {k} of the live world is at "
                            f"t = {t!r} s but the bank has {have}; the bank was built by another version "
                            f"({self.bank.created_by}) or world")
        self._k += 1
        return ep.estimates_at(k)
