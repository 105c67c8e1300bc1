"""`PreCrashEnv`: the closed-loop pre-crash environment (one policy step = one radar cycle)."""

from __future__ import annotations

import copy
import math
import os
from collections import deque
from dataclasses import dataclass, fields, replace
from typing import Any, Mapping

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from highway_env.envs.common.abstract import AbstractEnv

from perception.radar import FIDELITIES, RadarSimulator, VehicleTarget
from perception.sensors import RadarSensor, get_sensor
from perception.types import ObjectEstimate, PointCloud, VehicleState
from precrash_env.bank import BankReplay, PerceptionBank, bank_config, load_bank
from precrash_env.collision import time_to_collision
from precrash_env.impact import BodyState, ImpactParams, resolve_impact
from precrash_env.observation import (ObservationConfig, build_observation, build_pointcloud_observation,
                                      observation_space)
from precrash_env.perceivers import PerceptionContext, perceiver_spec
from precrash_env.restraints import RestraintConfig, Restraints
from precrash_env.reward import RewardConfig, classify, contact_rewards, no_contact_rewards, zero_rewards
from precrash_env.timing import TimingFacts
from precrash_env.scenarios import (EGO_LENGTH_DEFAULT, EGO_WIDTH_DEFAULT, Scenario, sample_scenario,
                                    validate_scenario_config)
from precrash_env.world import ScriptedVehicle, World

# Keys highway-env's viewer and helpers read; accepted and passed through.
RENDER_DEFAULTS: dict[str, Any] = {
    "screen_width": 640,  # px
    "screen_height": 480,  # px
    "scaling": 14.0,  # px per m
    "centering_position": [0.5, 0.5],
    "real_time_rendering": False,
    "offscreen_rendering": None,
    "show_fov": True,
}
_DERIVED = ("policy_frequency", "simulation_frequency")
MAX_LATENCY_CYCLES = 20


@dataclass(frozen=True)
class EgoConfig:
    length: float = EGO_LENGTH_DEFAULT
    width: float = EGO_WIDTH_DEFAULT

    def __post_init__(self) -> None:
        for name in ("length", "width"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and 0.5 <= v <= 20):
                raise ValueError(f"ego[{name!r}] must be a number in [0.5, 20] m, got {v!r}")


@dataclass(frozen=True)
class Settings:
    """The validated configuration."""

    family: str
    scenario: Mapping[str, Any]
    sensor: RadarSensor
    fidelity: str
    perception: str
    observation: ObservationConfig
    restraints: RestraintConfig
    reward: RewardConfig
    impact: ImpactParams
    ego: EgoConfig
    max_duration_s: float
    perception_latency_cycles: int = 1  # radar cycles between a frame and its estimates reaching the policy
    bank: PerceptionBank | None = None  # replay the estimates from a perception bank


def _dataclass_from(cls: type, key: str, given: Any) -> Any:
    if not isinstance(given, Mapping):
        raise ValueError(f"config[{key!r}] must be a dict, got {type(given).__name__}")
    names = {f.name for f in fields(cls)}
    unknown = set(given) - names
    if unknown:
        raise ValueError(f"unknown keys {sorted(unknown)} in config[{key!r}]; allowed: {sorted(names)}")
    for f in fields(cls):
        v = given.get(f.name)
        if isinstance(v, (bool, np.bool_)) and not isinstance(f.default, bool):
            raise ValueError(f"config[{key!r}][{f.name!r}] must be a number, got {v!r}")
    try:
        return cls(**given)
    except ValueError as err:
        msg = str(err)
        raise ValueError(msg if key in msg else f"config[{key!r}]: {msg}") from None
    except TypeError as err:
        raise ValueError(f"config[{key!r}]: {err}") from None


def _validate_render(cfg: Mapping[str, Any]) -> None:
    """The viewer's settings, checked with the rest (not first when render() runs)."""
    for key in ("screen_width", "screen_height"):
        v = cfg[key]
        if isinstance(v, bool) or not (isinstance(v, (int, np.integer)) and 1 <= v <= 16384):
            raise ValueError(f"config[{key!r}] must be an int in [1, 16384] px, got {v!r}")
    v = cfg["scaling"]
    if isinstance(v, bool) or not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
        raise ValueError(f"config['scaling'] must be a number > 0 (px per m), got {v!r}")
    c = cfg["centering_position"]
    if (not isinstance(c, (list, tuple)) or len(c) != 2
            or not all(isinstance(x, (int, float)) and not isinstance(x, bool) and 0 <= x <= 1 for x in c)):
        raise ValueError(f"config['centering_position'] must be [x, y] with both in [0, 1], got {c!r}")
    for key in ("real_time_rendering", "show_fov"):
        if not isinstance(cfg[key], bool):
            raise ValueError(f"config[{key!r}] must be True or False, got {cfg[key]!r}")
    if cfg["offscreen_rendering"] is not None and not isinstance(cfg["offscreen_rendering"], bool):
        raise ValueError(f"config['offscreen_rendering'] must be True, False or None, got {cfg['offscreen_rendering']!r}")


def merge_config(base: Mapping, update: Mapping) -> dict:
    """`update` over `base`: nested dicts key by key, except `scenario`, which is replaced whole (a new
    scenario is a new draw)."""
    out = dict(base)
    for k, v in update.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), Mapping) and k != "scenario":
            out[k] = merge_config(dict(out[k]), v)
        else:
            out[k] = copy.deepcopy(v)
    return out


class PreCrashEnv(AbstractEnv):
    """Restraint activation before a crash, with exact contact timing and pymunk crash severity.

    Action `Discrete(3)`: 0 idle (releases the reversible pretensioner),
    1 reversible pretensioner on, 2 fire the irreversible restraints (latched,
    implies 1). Observation: see `precrash_env.observation`. Terminates right
    after the first contact or when the scenario is over without one (both real
    ends of the task); truncates only when `max_duration_s` cuts the scenario
    short (outcome "undecided", nothing scored).
    """

    FAMILY = "mixed"
    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 20}

    def __init__(self, config: dict | None = None, render_mode: str | None = None) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.metadata = dict(self.metadata)  # highway-env writes render_fps into it
        self._root_seq: np.random.SeedSequence | None = None
        self._bank_episode = None
        self.episode_seed: int | None = None
        self._renderer = None
        super().__init__(config, render_mode)  # highway-env resets once here
        self._user_reset = False  # step() needs a reset() of the caller's

    @property
    def settings(self) -> Settings:
        """The validated configuration (read-only)."""
        return self._settings

    # --- configuration (highway-env conventions) -----------------------
    @classmethod
    def default_config(cls) -> dict:
        return {
            "scenario": {},  # family parameters, see README / precrash_env.scenarios
            "sensor": "srr",  # "srr" (four corners, 50 ms) or "rdl" (front, 30.72 ms)
            "fidelity": "detection",  # radar model when something consumes radar frames: "detection" or "signal"
            "perception": "oracle",
            "observation": {f.name: f.default for f in fields(ObservationConfig)},
            "restraints": {f.name: f.default for f in fields(RestraintConfig)},
            "reward": {f.name: f.default for f in fields(RewardConfig)},
            "impact": {f.name: f.default for f in fields(ImpactParams)},
            "ego": {f.name: f.default for f in fields(EgoConfig)},
            "max_duration_s": 20.0,
            # cycles from a radar frame to its estimates reaching the policy, the same for every perceiver
            "perception_latency_cycles": 1,
            "bank": None,  # path of a perception bank (precrash_env.bank) to replay the estimates from
            **copy.deepcopy(RENDER_DEFAULTS),
            "policy_frequency": 1.0 / get_sensor("srr").cycle_time_s,
            "simulation_frequency": 1.0 / get_sensor("srr").cycle_time_s,
        }

    def configure(self, config: dict | None) -> None:
        if config is not None and not isinstance(config, Mapping):
            raise ValueError(f"config must be a dict, got {type(config).__name__}")
        merged = merge_config(self.config, config or {})
        allowed = set(self.default_config())
        unknown = set(merged) - allowed
        if unknown:
            raise ValueError(f"unknown config keys {sorted(unknown)}; allowed: {sorted(allowed)}")
        self._settings = self._validate(merged, config or {})
        rate = 1.0 / self._settings.sensor.cycle_time_s
        merged["policy_frequency"] = merged["simulation_frequency"] = rate
        if merged["offscreen_rendering"] is None:
            merged["offscreen_rendering"] = self.render_mode != "human"
        self.config = merged

    def _validate(self, cfg: Mapping[str, Any], given: Mapping[str, Any]) -> Settings:
        if not isinstance(cfg["sensor"], str):
            raise ValueError(f"config['sensor'] must be a string, got {cfg['sensor']!r}")
        sensor = get_sensor(cfg["sensor"])
        for key in _DERIVED:
            if key in given and not math.isclose(float(given[key]), 1.0 / sensor.cycle_time_s):
                raise ValueError(f"config[{key!r}] is set by config['sensor'] (the radar cycle); do not set it")
        perceiver_spec(cfg["perception"])
        if cfg["fidelity"] not in FIDELITIES:
            raise ValueError(f"config['fidelity'] must be one of {list(FIDELITIES)}, got {cfg['fidelity']!r}")
        validate_scenario_config(self.FAMILY, cfg["scenario"])
        _validate_render(cfg)
        dur = cfg["max_duration_s"]
        if isinstance(dur, bool) or not (isinstance(dur, (int, float)) and math.isfinite(dur) and dur > 0):
            raise ValueError(f"config['max_duration_s'] must be a number > 0, got {dur!r}")
        lat = cfg["perception_latency_cycles"]
        if isinstance(lat, (bool, np.bool_)) or not (isinstance(lat, (int, np.integer)) and 0 <= lat <= MAX_LATENCY_CYCLES):
            raise ValueError(f"config['perception_latency_cycles'] must be an int in [0, {MAX_LATENCY_CYCLES}] "
                             f"(radar cycles), got {lat!r}")
        settings = Settings(
            family=self.FAMILY,
            scenario=copy.deepcopy(dict(cfg["scenario"])),
            sensor=sensor,
            fidelity=cfg["fidelity"],
            perception=cfg["perception"],
            observation=_dataclass_from(ObservationConfig, "observation", cfg["observation"]),
            restraints=_dataclass_from(RestraintConfig, "restraints", cfg["restraints"]),
            reward=_dataclass_from(RewardConfig, "reward", cfg["reward"]),
            impact=_dataclass_from(ImpactParams, "impact", cfg["impact"]),
            ego=_dataclass_from(EgoConfig, "ego", cfg["ego"]),
            max_duration_s=float(dur),
            perception_latency_cycles=int(lat),
        )
        if cfg["bank"] is not None:
            if not isinstance(cfg["bank"], (str, os.PathLike)):
                raise ValueError(f"config['bank'] must be a file path or None, got {cfg['bank']!r}")
            if settings.observation.type != "objects":
                raise ValueError("config['bank'] replays object estimates: config['observation']['type'] must be "
                                 f"'objects', got {settings.observation.type!r}")
            bank = load_bank(cfg["bank"])
            bank.check_matches(bank_config(settings))
            settings = replace(settings, bank=bank)
        return settings

    def define_spaces(self) -> None:
        self.action_space = spaces.Discrete(3)
        self.observation_space = observation_space(self._settings.observation)
        # the estimates' TTC is computed for every observation type (info["estimated_ttc"])
        self._objects_space = observation_space(replace(self._settings.observation, type="objects"))

    # --- episode ----------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        if seed is not None:
            if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)):
                raise TypeError(f"seed must be an int >= 0 or None, got {type(seed).__name__}")
            if seed < 0:
                raise ValueError(f"seed must be an int >= 0 or None, got {seed}")
            seed = int(seed)  # numpy integers too
        gym.Env.reset(self, seed=seed)
        if options:
            unknown = set(options) - {"config"}
            if unknown:
                raise ValueError(f"unknown reset options {sorted(unknown)}; allowed: ['config']")
            if "config" in options:
                self.configure(options["config"])
        self._user_reset = True
        self.update_metadata()
        self.define_spaces()
        bank = self._settings.bank
        if bank is not None:
            # a banked episode is an integer seed: unseeded resets draw one of the bank's
            seed = int(bank.seeds[int(self.np_random.integers(len(bank.seeds)))]) if seed is None else seed
            self._bank_episode = bank.episode(seed)
        # the integer seed of this episode (None: a seed derived from the last one, by an unseeded reset)
        self.episode_seed = None if seed is None else int(seed)
        if seed is not None:
            self._root_seq = np.random.SeedSequence(seed)
        elif self._root_seq is None:
            self._root_seq = np.random.SeedSequence(int(self.np_random.integers(2**63)))
        scenario_seq, radar_seq, perception_seq = self._root_seq.spawn(1)[0].spawn(3)
        self.scenario_rng = np.random.default_rng(scenario_seq)
        self.radar_rng = np.random.default_rng(radar_seq)
        self.perception_rng = np.random.default_rng(perception_seq)
        self._reset()
        obs = self._observe()
        info = self._info(obs)
        if self.render_mode == "human":
            self.render()
        return obs, info

    def _reset(self) -> None:
        s = self._settings
        self.time = 0.0
        self.steps = 0
        self.done = False
        self.scenario: Scenario = sample_scenario(
            s.family, s.scenario, self.scenario_rng, s.sensor, s.ego.length, s.ego.width)
        self.world: World = self.scenario.build_world()
        self.road = self.world.road
        self.controlled_vehicles = [self.world.ego]
        self.restraints = Restraints(s.restraints)
        spec = perceiver_spec(s.perception)
        # the radar runs only when something consumes its frames (it is the expensive part)
        self.radar = (RadarSimulator(s.sensor, s.fidelity, seed=self.radar_rng)
                      if s.bank is None and (spec.needs_pointcloud or s.observation.type == "pointcloud") else None)
        self.pointcloud = PointCloud.empty(0.0)
        if s.bank is not None:
            self.perceiver = BankReplay(s.bank, self._bank_episode)
        else:
            self.perceiver = spec.factory(PerceptionContext(
                s.sensor, self.perception_rng, self._visible_truth, self._scene_truth, ego_motion=self.ego_motion))
        self.perceiver.reset()
        self.collision_time: float | None = None
        self.collided_with: ScriptedVehicle | None = None
        self.impact = None
        self.rewards = zero_rewards()
        self.outcome = "pending"
        self.estimates: list[ObjectEstimate] = []  # what the policy sees now (after the latency)
        self.raw_estimates: list[ObjectEstimate] = []  # the perceiver's output for this cycle's frame
        self._in_flight: deque[list[ObjectEstimate]] = deque()
        self.estimated_ttc = np.zeros(0)
        self.timing = TimingFacts(s.perception_latency_cycles)

    def ego_motion(self) -> tuple[float, float, float]:
        """(vx, vy) m/s and yaw rate rad/s of the ego in its own frame, as the radar gets them from
        the vehicle bus: speed along the ego heading, no side slip."""
        return float(self.world.ego.speed), 0.0, float(self.world.ego.yaw_rate)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        if not self._user_reset:
            raise RuntimeError("call reset() before step()")
        if self.done:
            raise RuntimeError("the episode is over: call reset() before step()")
        a = _as_action(action)
        s = self._settings
        self.restraints.apply(a, self.time)
        t_end = min(self.scenario.horizon_s, s.max_duration_s)
        t_next = self.time + s.sensor.cycle_time_s
        hit = self.world.advance(min(t_next, t_end))
        self.steps += 1
        terminated = truncated = False
        self.rewards = zero_rewards()
        self.time = self.world.time
        if hit is not None:
            self.collision_time = self.time
            self.collided_with = hit
            self._resolve_contact(hit)
            terminated = True
        elif self.time >= t_end - 1e-12:
            if self.scenario.horizon_s <= s.max_duration_s:
                # the scenario is over without contact: a real end of the task (no value to bootstrap)
                self._score_no_contact()
                terminated = True
            else:
                # cut by max_duration_s: the outcome is unknown, nothing is scored
                self.outcome = "undecided"
                truncated = True
        self.done = terminated or truncated
        reward = float(sum(self.rewards.values()))
        obs = self._observe()
        info = self._info(obs)
        if self.render_mode == "human":
            self.render()
        return obs, reward, terminated, truncated, info

    # --- contact and scoring ------------------------------------------------
    def _resolve_contact(self, hit: ScriptedVehicle) -> None:
        s = self._settings
        self.impact = resolve_impact(_body(self.world.ego), _body(hit), s.impact)
        self.rewards = contact_rewards(self.restraints, self.time, self.impact.delta_v, s.reward)
        self.outcome = classify(True, self._lead_time(), self.restraints.fired, s.restraints.irreversible_window_s)

    def _score_no_contact(self) -> None:
        s = self._settings
        self.rewards = no_contact_rewards(self.restraints, s.reward)
        self.outcome = classify(False, None, self.restraints.fired, s.restraints.irreversible_window_s)

    def _lead_time(self) -> float | None:
        if self.collision_time is None or self.restraints.irreversible_time is None:
            return None
        return self.collision_time - self.restraints.irreversible_time

    # --- perception and observation -------------------------------------
    def _visible_truth(self) -> list[tuple[VehicleState, tuple[float, float]]]:
        return self._scene_truth(visible_only=True)

    def _scene_truth(self, visible_only: bool = False) -> list[tuple[VehicleState, tuple[float, float]]]:
        """Objects in the sensor frame with their velocity relative to the ego; object_id 1 is the target."""
        sensor = self._settings.sensor
        out = []
        for i, obj in enumerate(self.world.others, start=1):
            if not visible_only or self.world.visible_fraction(sensor, obj) > 0.0:
                out.append((self.world.to_sensor_frame(sensor, obj, i), self.world.relative_velocity(sensor, obj)))
        return out

    def ego_box_sensor_frame(self) -> np.ndarray:
        """The ego box in the sensor fusion frame."""
        ego = self.world.ego
        return np.array([-self._settings.sensor.frame_origin_x(ego.LENGTH), 0.0, 0.0, ego.LENGTH, ego.WIDTH])

    def _radar_frame(self) -> PointCloud:
        """This cycle's radar frame of the scene (empty when no radar runs)."""
        if self.radar is None:
            return PointCloud.empty(self.time)
        targets = [VehicleTarget(st.x, st.y, st.heading, st.speed, st.length, st.width, st.yaw_rate, st.object_id)
                   for st, _ in self._scene_truth()]
        return self.radar.scan(targets, self.time, ego_velocity=(float(self.world.ego.speed), 0.0))

    def _observe(self) -> np.ndarray:
        self.pointcloud = self._radar_frame()
        self.raw_estimates = self.perceiver.update(self.pointcloud, self.time)
        self.estimates = self._delayed(self.raw_estimates)
        self.timing.observe(self, self.estimates)
        r = self.restraints
        s = self._settings
        ego_speed = float(self.world.ego.speed)
        actuators = (float(r.reversible_on), r.reversible_readiness(self.time), float(r.fired))
        obs, self.estimated_ttc = build_observation(
            s.observation if s.observation.type == "objects" else replace(s.observation, type="objects"),
            self._objects_space, self.estimates, self.ego_box_sensor_frame(), ego_speed, actuators)
        if s.observation.type == "pointcloud":
            obs = build_pointcloud_observation(s.observation, self.observation_space, self.pointcloud, ego_speed,
                                               actuators)
        return obs

    def _delayed(self, raw: list[ObjectEstimate]) -> list[ObjectEstimate]:
        """The estimates of the frame `perception_latency_cycles` cycles ago (none before the first)."""
        self._in_flight.append(raw)
        if len(self._in_flight) > self._settings.perception_latency_cycles:
            return self._in_flight.popleft()
        return []

    def true_ttc(self) -> float:
        """Box-based time to collision with any object if all keep their velocities (inf if none)."""
        w = self.world
        e = w.ego
        if not w.others:
            return math.inf
        boxes = np.array([o.box() for o in w.others])
        vels = np.array([o.velocity for o in w.others])
        return float(time_to_collision(e.box(), e.velocity, boxes, vels).min())

    def _info(self, obs: np.ndarray, action: Any = None) -> dict:
        w = self.world
        e, t = w.ego, w.target
        dx, dy = t.position[0] - e.position[0], t.position[1] - e.position[1]
        dvx, dvy = t.velocity - e.velocity
        dist = math.hypot(dx, dy)
        r = self.restraints
        return {
            "time": self.time,
            "family": self.scenario.family,
            "scenario": dict(self.scenario.params),
            "ego": e.truth().as_dict(),
            "target": t.truth().as_dict(),
            "ttc": 0.0 if self.collision_time is not None else self.true_ttc(),
            "collision": self.collision_time is not None,
            "collision_time": self.collision_time,
            "delta_v": None if self.impact is None else self.impact.delta_v,
            "closing_speed": -(dx * dvx + dy * dvy) / dist if dist > 0 else 0.0,
            "reversible_on_time": r.first_reversible_time,
            "irreversible_time": r.irreversible_time,
            "lead_time": self._lead_time(),
            "outcome": self.outcome,
            "rewards": dict(self.rewards),
            "estimated_ttc": float(self.estimated_ttc.min()) if self.estimated_ttc.size else math.inf,
            "n_estimates": len(self.estimates),
            "perception_latency_s": self._settings.perception_latency_cycles * self._settings.sensor.cycle_time_s,
            **self.timing.facts(self.collided_with, r.irreversible_time),
        }

    # --- rendering --------------------------------------------------------
    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array' or 'human' to gym.make")
            return None
        from precrash_env.render import Renderer, view_of  # pygame only when rendering

        if self._renderer is None:
            self._renderer = Renderer(self.config, self.render_mode)
        return self._renderer.draw(view_of(self))

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        self.done = True


def _as_action(action: Any) -> int:
    if isinstance(action, np.ndarray):
        if action.size != 1:
            raise ValueError(f"action must be a single integer in {{0, 1, 2}}, got array of shape {action.shape}")
        action = action.reshape(()).item()
    if isinstance(action, (bool, np.bool_)) or not isinstance(action, (int, np.integer)):
        raise TypeError(f"action must be an integer in {{0, 1, 2}}, got {type(action).__name__}")
    a = int(action)
    if a not in (0, 1, 2):
        raise ValueError(f"action must be 0 (idle), 1 (reversible) or 2 (fire), got {a}")
    return a


def _body(v: ScriptedVehicle) -> BodyState:
    vx, vy = v.velocity
    return BodyState(float(v.position[0]), float(v.position[1]), float(v.heading),
                     float(vx), float(vy), v.yaw_rate, v.LENGTH, v.WIDTH)
