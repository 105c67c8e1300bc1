"""Score a policy on banked episodes without stepping the world: the fast path of tuning and studies.

A perception bank (`precrash_env.bank`) holds, per seeded episode, the perceiver's estimates,
the ego speed and the step times, and the world facts a policy is scored on (contact time,
ego delta-v), none of which depend on the policy. `rollout` builds each observation with the
env's own `build_observation`, drives the env's `Restraints` with the policy's actions and
scores with the env's `contact_rewards` / `no_contact_rewards`, all episodes of a batch at
once (one `predict` call per step for the whole batch). The records equal
`policies.evaluate.run_episodes` on the same config and seeds, field for field (tested), but for
the visibility facts (`precrash_env.timing`), which need the world and are None here.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any, Sequence

import gymnasium as gym
import numpy as np
from tqdm import tqdm

import precrash_env  # noqa: F401  (registers the ids)
from policies.evaluate import EpisodeRecord, Policy
from precrash_env.bank import BankEpisode, PerceptionBank
from precrash_env.observation import ObservationConfig, build_observation, observation_space
from precrash_env.restraints import Restraints
from precrash_env.reward import classify, contact_rewards, no_contact_rewards, zero_rewards

_BASE_CACHE: dict[tuple, dict[int, np.ndarray]] = {}


def banked_settings(env_id: str, config: dict) -> Any:
    """The env's validated settings for `config` (which must name a bank that matches it)."""
    if not config or config.get("bank") is None:
        raise ValueError("config['bank'] must name a perception bank (`precrash bank`) for an offline rollout")
    env = gym.make(env_id, config=dict(config))
    try:
        return env.unwrapped.settings
    finally:
        env.close()


def base_observations(bank: PerceptionBank, obs_cfg: ObservationConfig, episode: BankEpisode,
                      latency_cycles: int) -> np.ndarray:
    """(n_obs, obs_dim) float32: the episode's observations with the actuator features zero; observation k
    holds the estimates of frame k - latency_cycles (none before the first), as the env delays them."""
    key = (bank.fingerprint, bank.path, obs_cfg, latency_cycles)
    cache = _BASE_CACHE.setdefault(key, {})
    if len(_BASE_CACHE) > 4:
        _BASE_CACHE.pop(next(iter(_BASE_CACHE)))
    if episode.seed not in cache:
        cfg = replace(obs_cfg, type="objects")
        space = observation_space(cfg)
        cache[episode.seed] = np.stack([
            build_observation(cfg, space, episode.estimates_at(k - latency_cycles) if k >= latency_cycles else [],
                              bank.ego_box, float(episode.ego_speed[k]), (0.0, 0.0, 0.0))[0]
            for k in range(episode.n_obs)])
    return cache[episode.seed]


def rollout(policy: Policy, env_id: str, config: dict, seeds: Sequence[int] | None = None,
            progress: bool = False, batch_size: int = 4096) -> list[EpisodeRecord]:
    """Records of `policy` (deterministic) on the banked episodes `seeds` (default: all of the bank's).

    The policy must accept a batch of observations (n, obs_dim), as SB3 models and this
    package's policies do; `state` is passed back in, `episode_start` is True at step 0.
    """
    if not callable(getattr(policy, "predict", None)):
        raise TypeError(f"policy must have a predict method, got {type(policy).__name__}")
    settings = banked_settings(env_id, config)
    bank = settings.bank
    seeds = bank.seeds if seeds is None else [int(s) for s in seeds]
    episodes = [bank.episode(s) for s in seeds]
    out: list[EpisodeRecord] = []
    with tqdm(total=len(episodes), desc=f"rollout {env_id}", unit="episode", disable=not progress) as bar:
        for lo in range(0, len(episodes), batch_size):
            out.extend(_rollout_batch(policy, settings, episodes[lo:lo + batch_size]))
            bar.update(min(batch_size, len(episodes) - lo))
    return out


def _rollout_batch(policy: Policy, settings: Any, episodes: list[BankEpisode]) -> list[EpisodeRecord]:
    bank = settings.bank
    base = [base_observations(bank, settings.observation, ep, settings.perception_latency_cycles) for ep in episodes]
    n = len(episodes)
    restraints = [Restraints(settings.restraints) for _ in episodes]
    if getattr(policy, "needs_contact_time", False):
        policy.begin_episodes([ep.collision_time for ep in episodes], settings.sensor.cycle_time_s)
    if callable(getattr(policy, "reset", None)):
        policy.reset()
    obs = np.stack([b[0] for b in base])
    totals = [0.0] * n
    rewards: list[dict[str, float]] = [zero_rewards() for _ in episodes]
    outcomes = ["pending"] * n
    state = None
    for k in range(max(ep.steps for ep in episodes)):
        start = np.full(n, k == 0)
        actions, state = policy.predict(obs, state=state, episode_start=start, deterministic=True)
        actions = np.asarray(actions).reshape(n)
        for i, ep in enumerate(episodes):
            if k >= ep.steps:
                continue  # finished: its row keeps its last observation, its action is ignored
            r = restraints[i]
            r.apply(int(actions[i]), float(ep.time[k]))
            t = float(ep.time[k + 1])
            if k + 1 == ep.steps:  # the episode ends with this step
                rewards[i], outcomes[i] = score_episode(settings, ep, r)
            step_reward = float(sum(rewards[i].values())) if k + 1 == ep.steps else 0.0
            totals[i] += step_reward
            row = base[i][k + 1].copy()
            row[-3:] = (float(r.reversible_on), r.reversible_readiness(t), float(r.fired))
            obs[i] = row
    records = []
    for i, ep in enumerate(episodes):
        r = restraints[i]
        ct = ep.collision_time
        lead = None if ct is None or r.irreversible_time is None else ct - r.irreversible_time
        records.append(EpisodeRecord(
            seed=ep.seed, family=ep.family, steps=ep.steps, reward=totals[i], collision=ep.end == "contact",
            collision_time=ct, delta_v=ep.delta_v, reversible_on_time=r.first_reversible_time,
            irreversible_time=r.irreversible_time, lead_time=lead, outcome=outcomes[i], scenario=ep.scenario))
    return records


def score_episode(settings: Any, ep: BankEpisode, r: Restraints) -> tuple[dict[str, float], str]:
    """Reward components and outcome of a banked episode under the restraints' history (as the env scores)."""
    window = settings.restraints.irreversible_window_s
    if ep.end == "contact":
        lead = None if r.irreversible_time is None else ep.collision_time - r.irreversible_time
        return (contact_rewards(r, ep.collision_time, ep.delta_v, settings.reward),
                classify(True, lead, r.fired, window))
    if ep.end == "scenario_end":
        return no_contact_rewards(r, settings.reward), classify(False, None, r.fired, window)
    return zero_rewards(), "undecided"
