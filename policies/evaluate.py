"""Evaluation harness: run a policy over seeded episodes and summarise how early and how reliably it fires."""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from typing import Any, Protocol, Sequence

import gymnasium as gym
import numpy as np
from tqdm import tqdm

import precrash_env  # noqa: F401  (registers the ids)
from perception.atomic import write_text_atomic

RESULTS_FORMAT = "precrash-evaluation/1"


class Policy(Protocol):
    """What the harness needs: SB3's `predict` (any SB3 model qualifies). `reset()`, where a
    policy has it, is called before each episode; `state` is passed back in as SB3 does."""

    def predict(self, observation: np.ndarray, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[Any, Any]: ...


@dataclass
class EpisodeRecord:
    seed: int
    family: str
    steps: int
    reward: float
    collision: bool
    collision_time: float | None
    delta_v: float | None
    reversible_on_time: float | None
    irreversible_time: float | None
    lead_time: float | None
    outcome: str
    scenario: dict = field(default_factory=dict)
    # timing facts (precrash_env.timing; None offline from a bank, which holds no world)
    subject_id: int | None = None
    first_visible_time: float | None = None
    first_reported_time: float | None = None
    time_to_trigger: float | None = None


@dataclass
class Summary:
    episodes: int
    collisions: int
    triggered: int  # collisions with an irreversible fire
    in_window: int  # collisions fired inside the window ("protected")
    late: int
    early: int
    misses: int  # collisions without a fire
    false_fires: int  # fires without a collision
    undecided: int  # cut by max_duration_s before the scenario's end: in no rate
    trigger_rate: float
    in_window_rate: float
    false_fire_rate: float  # per non-collision episode
    lead_time_ms_median: float | None
    lead_time_ms_p5: float | None
    lead_time_ms_p95: float | None
    mean_reward: float


def summarise(records: list[EpisodeRecord]) -> Summary:
    col = [r for r in records if r.collision]
    non = [r for r in records if not r.collision and r.outcome != "undecided"]
    leads = np.array([r.lead_time for r in col if r.lead_time is not None]) * 1000.0
    count = lambda o: sum(r.outcome == o for r in records)  # noqa: E731
    pct = lambda q: float(np.percentile(leads, q)) if leads.size else None  # noqa: E731
    return Summary(
        episodes=len(records),
        collisions=len(col),
        triggered=int(leads.size),
        in_window=count("protected"),
        late=count("late"),
        early=count("early"),
        misses=count("unprotected"),
        false_fires=count("false_fire"),
        undecided=count("undecided"),
        trigger_rate=leads.size / len(col) if col else math.nan,
        in_window_rate=count("protected") / len(col) if col else math.nan,
        false_fire_rate=count("false_fire") / len(non) if non else math.nan,
        lead_time_ms_median=pct(50),
        lead_time_ms_p5=pct(5),
        lead_time_ms_p95=pct(95),
        mean_reward=float(np.mean([r.reward for r in records])) if records else math.nan,
    )


def run_episodes(env_id: str, policy: Policy, episodes: int | None = None, seed: int = 0,
                 config: dict | None = None, progress: bool = True,
                 seeds: Sequence[int] | None = None) -> list[EpisodeRecord]:
    """Run `policy` (deterministic) over seeded episodes: seed + i for i < episodes, or the given `seeds`,
    so any single episode can be replayed alone. A policy with `needs_contact_time` (`HindsightPolicy`)
    is told each episode's contact time from a dry run with oracle perception (the same world)."""
    seeds = _episode_seeds(episodes, seed, seeds)
    if not callable(getattr(policy, "predict", None)):
        raise TypeError(f"policy must have a predict(observation, state, episode_start, deterministic) method, "
                        f"got {type(policy).__name__}")
    config = dict(config or {})
    env = gym.make(env_id, config=config)
    records = []
    try:
        cycle = env.unwrapped.settings.sensor.cycle_time_s
        for s in tqdm(seeds, desc=env_id, disable=not progress, leave=False):
            if getattr(policy, "needs_contact_time", False):
                policy.begin_episodes([contact_time(env_id, config, s)], cycle)
            obs, info = env.reset(seed=s)
            if callable(getattr(policy, "reset", None)):
                policy.reset()
            total, steps, done, first, state = 0.0, 0, False, True, None
            while not done:
                action, state = policy.predict(obs, state=state, episode_start=np.array([first]), deterministic=True)
                first = False
                obs, reward, terminated, truncated, info = env.step(_scalar_action(action))
                total += reward
                steps += 1
                done = terminated or truncated
            records.append(record_from_info(s, steps, total, info))
    finally:
        env.close()
    return records


def with_policy_config(config: dict, policy: Any) -> dict:
    """`config` with the env config a learned policy was trained with (its `env_config`); ValueError where
    the two disagree."""
    out = dict(config)
    for key, value in getattr(policy, "env_config", {}).items():
        if key in out and out[key] != value:
            raise ValueError(f"the policy was trained with config[{key!r}] = {value!r}, the env has {out[key]!r}")
        out[key] = value
    return out


def record_from_info(seed: int, steps: int, reward: float, info: dict) -> EpisodeRecord:
    """The record of a finished episode from the env's last `info`."""
    return EpisodeRecord(
        seed=seed, family=info["family"], steps=steps, reward=reward, collision=info["collision"],
        collision_time=info["collision_time"], delta_v=info["delta_v"],
        reversible_on_time=info["reversible_on_time"], irreversible_time=info["irreversible_time"],
        lead_time=info["lead_time"], outcome=info["outcome"], scenario=info["scenario"],
        subject_id=info["subject_id"], first_visible_time=info["first_visible_time"],
        first_reported_time=info["first_reported_time"], time_to_trigger=info["time_to_trigger"],
    )


def contact_time(env_id: str, config: dict, seed: int) -> float | None:
    """The first contact time of a seeded episode (None: none), from an idle run with oracle perception:
    actions never change the world, so this is the contact time under any policy and perceiver."""
    dry = {k: v for k, v in config.items() if k not in ("perception", "bank")}
    dry["perception"] = "oracle"
    env = gym.make(env_id, config=dry)
    try:
        env.reset(seed=seed)
        done, info = False, {}
        while not done:
            _, _, terminated, truncated, info = env.step(0)
            done = terminated or truncated
    finally:
        env.close()
    return info["collision_time"]


def _episode_seeds(episodes: int | None, seed: int, seeds: Sequence[int] | None) -> list[int]:
    if seeds is not None:
        if episodes is not None:
            raise ValueError("give either episodes (with seed) or seeds, not both")
        out = list(seeds)
        if not out or any(isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0 for v in out):
            raise ValueError(f"seeds must be a non-empty sequence of ints >= 0, got {seeds!r}")
        return [int(v) for v in out]
    if isinstance(episodes, bool) or not (isinstance(episodes, int) and episodes >= 1):
        raise ValueError(f"episodes must be an int >= 1, got {episodes!r}")
    if isinstance(seed, bool) or not (isinstance(seed, int) and seed >= 0):
        raise ValueError(f"seed must be an int >= 0, got {seed!r}")
    return list(range(seed, seed + episodes))


def _scalar_action(action: Any) -> int:
    a = np.asarray(action)
    if a.size != 1:
        raise ValueError(f"the policy returned {a.size} actions for one observation")
    return int(a.reshape(()))


def format_summary(env_id: str, s: Summary) -> str:
    def ms(v: float | None) -> str:
        return "-" if v is None else f"{v:.0f}"

    def rate(v: float) -> str:
        return "-" if math.isnan(v) else f"{100 * v:.1f} %"

    return "\n".join([
        f"{env_id}",
        f"  episodes           {s.episodes}",
        f"  collisions         {s.collisions}",
        f"  trigger rate       {rate(s.trigger_rate)}  ({s.triggered} of {s.collisions} collisions fired)",
        f"  in-window rate     {rate(s.in_window_rate)}  (late {s.late}, early {s.early})",
        f"  lead time (ms)     median {ms(s.lead_time_ms_median)}  p5 {ms(s.lead_time_ms_p5)}  p95 {ms(s.lead_time_ms_p95)}",
        f"  misses             {s.misses}",
        f"  false fires        {s.false_fires}  ({rate(s.false_fire_rate)} of non-collision episodes)",
        *([f"  undecided          {s.undecided}  (cut by max_duration_s; in no rate)"] if s.undecided else []),
        f"  mean reward        {s.mean_reward:.3f}",
    ])


def write_json_atomic(path: str, payload: dict) -> None:
    """Write JSON via a temporary file and rename, so an interruption leaves no half file
    (`perception.atomic.write_text_atomic`)."""
    write_text_atomic(path, lambda fh: json.dump(payload, fh, indent=1, default=_json_default))


def _json_default(o: Any) -> Any:
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def results_payload(env_id: str, policy_name: str, config: dict, seed: int, records: list[EpisodeRecord]) -> dict:
    def clean(d: dict) -> dict:
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in d.items()}

    return {
        "format": RESULTS_FORMAT,
        "env": env_id,
        "policy": policy_name,
        "config": config,
        "seed": seed,
        "summary": clean(asdict(summarise(records))),
        "episodes": [asdict(r) for r in records],
    }
