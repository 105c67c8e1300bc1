"""Learned fire timing: fitted policy iteration for optimal stopping on a perception bank, boosted trees.

The fire is a stopping decision (latched, once), and the restraints do not change the world, so for a
banked episode the reward of firing at *any* step is known exactly, not only for the action a behaviour
policy happened to take. That turns the fire into regression, the least-squares Monte Carlo scheme of
optimal stopping (Longstaff & Schwartz 2001; Tsitsiklis & Van Roy 2001) with gradient-boosted trees as
the regressor:

1. every armed step (the estimated TTC below `arm_ttc_s`, not fired) of every training episode gives
   features x (`stopping_features`: the nearest-TTC object, its change over three frames, how long it
   has been armed) and R_fire, the exact episode reward of firing then (the env's reward functions);
2. start from "never fire" and repeat: G = the realised value of waiting (the reward of the first later
   armed step at which the current policy fires, else of never firing), fit A(x) ~ E[R_fire - G | x]
   (squared error), fire where A(x) > 0. Validation episodes pick the iteration.
3. optionally, a false-fire constraint on validation episodes of another family (e.g. Passing): fire
   only where A(x) > m, m the smallest margin that keeps their false fires at or under a count.

The reversible stage is a TTC rule's (its irreversible stage is switched off); firing implies it.
The model is a JSON file of plain numbers (trees as arrays), loaded without unpickling.
"""

from __future__ import annotations

import copy
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from policies.rules import TTCThresholdPolicy, as_batch
from precrash_env.observation import EGO_FEATURES, OBJECT_FEATURES
from precrash_env.restraints import FIRE, Restraints

STOPPING_FORMAT = "precrash-stopping-policy"
STOPPING_FORMAT_VERSION = 1
LAGS = 3  # frames of history in the features
_NF = len(OBJECT_FEATURES)
_FIRED = -1
_EGO_SPEED = -len(EGO_FEATURES)
_ROW = ("x", "y", "vx", "vy", "cos_h", "sin_h", "length", "width", "score", "ttc")
FEATURE_NAMES = (
    *_ROW, "exp_ttc_0.1", "exp_ttc_0.25", "closing_speed", "ego_speed",
    *(f"{name}_lag{lag}" for lag in range(1, LAGS + 1) for name in ("dx", "dy", "dvx", "dvy", "dttc")),
    "armed_frames", "second_present", "second_ttc")
DEFAULT_TREES = {"n_estimators": 200, "learning_rate": 0.05, "max_depth": 3, "min_samples_leaf": 40,
                 "subsample": 0.8}


class StoppingFileError(ValueError):
    """A stopping-policy file that cannot be loaded."""


# --- features ----------------------------------------------------------------------------------

def _min_ttc(obs: np.ndarray, ttc_max_s: float) -> np.ndarray:
    return np.minimum(TTCThresholdPolicy.min_ttc(obs), ttc_max_s)


def stopping_features(cur: np.ndarray, hist: np.ndarray, armed_frames: np.ndarray,
                      ttc_max_s: float = 10.0) -> np.ndarray:
    """(n, len(FEATURE_NAMES)) float32 features of raw "objects" observations `cur` (n, d) with the
    `LAGS` previous observations `hist` (n, LAGS, d), newest first (an episode's first observation
    stands in for frames before it), and the count of consecutive armed frames up to now (n,).
    Object features are row 0's, the object with the smallest estimated TTC; the changes over the
    last frames are what tells a braking or turning-away target from one still closing."""
    cur = np.atleast_2d(np.asarray(cur, np.float64))
    hist = np.asarray(hist, np.float64).reshape(cur.shape[0], LAGS, cur.shape[1])
    row = cur[:, 1:_NF]
    x, y, vx, vy = row[:, 0], row[:, 1], row[:, 2], row[:, 3]
    ttc = _min_ttc(cur, ttc_max_s)
    cols = [row, np.exp(-ttc / 0.1)[:, None], np.exp(-ttc / 0.25)[:, None],
            (-(x * vx + y * vy) / np.maximum(np.hypot(x, y), 1e-6))[:, None], cur[:, _EGO_SPEED][:, None]]
    for lag in range(LAGS):
        prev = hist[:, lag]
        cols.append(row[:, :4] - prev[:, 1:5])
        cols.append((_min_ttc(prev, ttc_max_s) - ttc)[:, None])
    second = cur[:, _NF] > 0.5
    cols += [np.asarray(armed_frames, np.float64).reshape(-1, 1), second[:, None].astype(np.float64),
             np.where(second, cur[:, _NF + 10], ttc_max_s)[:, None]]
    return np.concatenate(cols, axis=1).astype(np.float32)


# --- boosted trees as plain arrays -----------------------------------------------------------------

@dataclass(frozen=True)
class BoostedTrees:
    """A squared-error gradient-boosting regressor: init + learning_rate * sum of trees. Each tree is
    (left, right, feature, threshold, value) arrays; a leaf has left == -1. Inputs are float32, compared
    `x <= threshold` as scikit-learn's trees do, so predictions equal the fitted model's."""

    init: float
    learning_rate: float
    trees: tuple[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray], ...]
    n_features: int

    @classmethod
    def from_sklearn(cls, model: Any) -> "BoostedTrees":
        trees = []
        for est in model.estimators_[:, 0]:
            t = est.tree_
            trees.append((t.children_left.astype(np.int64), t.children_right.astype(np.int64),
                          t.feature.astype(np.int64), t.threshold.astype(np.float64),
                          t.value[:, 0, 0].astype(np.float64)))
        return cls(float(np.ravel(model.init_.constant_)[0]), float(model.learning_rate), tuple(trees),
                   int(model.n_features_in_))

    def predict(self, x: np.ndarray) -> np.ndarray:
        x = np.atleast_2d(np.asarray(x, np.float32)).astype(np.float64)
        if x.shape[1] != self.n_features:
            raise ValueError(f"features must have {self.n_features} columns, got {x.shape[1]}")
        rows = np.arange(x.shape[0])
        total = np.zeros(x.shape[0])
        for left, right, feat, thr, value in self.trees:
            node = np.zeros(x.shape[0], dtype=np.int64)
            while True:
                inner = left[node] >= 0
                if not inner.any():
                    break
                f = np.where(inner, feat[node], 0)
                go_left = x[rows, f] <= thr[node]
                node = np.where(inner, np.where(go_left, left[node], right[node]), node)
            total += value[node]
        return self.init + self.learning_rate * total

    def to_json(self) -> dict[str, Any]:
        return {"init": self.init, "learning_rate": self.learning_rate, "n_features": self.n_features,
                "trees": [{"left": t[0].tolist(), "right": t[1].tolist(), "feature": t[2].tolist(),
                           "threshold": t[3].tolist(), "value": t[4].tolist()} for t in self.trees]}

    @classmethod
    def from_json(cls, payload: Any, where: str) -> "BoostedTrees":
        try:
            n_features = int(payload["n_features"])
            trees = []
            for i, t in enumerate(payload["trees"]):
                left, right, feat = (np.asarray(t[k], dtype=np.int64) for k in ("left", "right", "feature"))
                thr, value = (np.asarray(t[k], dtype=np.float64) for k in ("threshold", "value"))
                n = len(left)
                if not (n >= 1 and all(len(a) == n for a in (right, feat, thr, value))):
                    raise ValueError(f"tree {i}: arrays of different lengths")
                inner = left >= 0
                if (np.any(left[inner] >= n) or np.any(right[inner] < 0) or np.any(right[inner] >= n)
                        or np.any(left[inner] <= np.flatnonzero(inner)) or np.any(right[inner] <= np.flatnonzero(inner))
                        or np.any(feat[inner] < 0) or np.any(feat[inner] >= n_features)
                        or not np.all(np.isfinite(value))):
                    raise ValueError(f"tree {i}: node indices, features or values out of range")
                trees.append((left, right, feat, thr, value))
            model = cls(float(payload["init"]), float(payload["learning_rate"]), tuple(trees), n_features)
        except (KeyError, TypeError, ValueError) as err:
            raise StoppingFileError(f"{where}: not a valid boosted-trees model ({err})") from None
        if not (math.isfinite(model.init) and math.isfinite(model.learning_rate)):
            raise StoppingFileError(f"{where}: init and learning_rate must be finite")
        return model


# --- the policy ------------------------------------------------------------------------------------

class StoppingPolicy:
    """Reversible stage from a TTC rule; fire at the first armed step where the fitted advantage of
    firing over waiting exceeds `fire_margin` (0, or the validation false-fire constraint's). SB3's interface: `state` carries the last `LAGS` observations and
    the armed-frame count (None or `episode_start` begins an episode)."""

    def __init__(self, model: BoostedTrees, reversible: Mapping[str, Any], arm_ttc_s: float = 0.5,
                 ttc_max_s: float = 10.0, metadata: Mapping[str, Any] | None = None, fire_margin: float = 0.0) -> None:
        if model.n_features != len(FEATURE_NAMES):
            raise ValueError(f"model must take {len(FEATURE_NAMES)} features, got {model.n_features}")
        if isinstance(arm_ttc_s, bool) or not (isinstance(arm_ttc_s, (int, float)) and 0 < arm_ttc_s <= ttc_max_s):
            raise ValueError(f"arm_ttc_s must be in (0, {ttc_max_s}] s, got {arm_ttc_s!r}")
        if isinstance(fire_margin, bool) or not (isinstance(fire_margin, (int, float)) and 0 <= fire_margin < math.inf):
            raise ValueError(f"fire_margin must be a finite number >= 0 (reward points), got {fire_margin!r}")
        self.fire_margin = float(fire_margin)
        self.model = model
        self.reversible = reversible_params(reversible)
        self.arm_ttc_s = float(arm_ttc_s)
        self.ttc_max_s = float(ttc_max_s)
        self.metadata = dict(metadata or {})
        self.reset()

    def __repr__(self) -> str:
        return (f"StoppingPolicy({len(self.model.trees)} trees, arm_ttc_s={self.arm_ttc_s}, "
                f"reversible={self.reversible})")

    def reset(self) -> None:
        self._rule = TTCThresholdPolicy(**self.reversible)

    def advantage(self, cur: np.ndarray, hist: np.ndarray, armed_frames: np.ndarray) -> np.ndarray:
        return self.model.predict(stopping_features(cur, hist, armed_frames, self.ttc_max_s))

    def predict(self, observation: np.ndarray, state: Any = None, episode_start: np.ndarray | None = None,
                deterministic: bool = True) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray]]:
        batch, single = as_batch(observation)
        n = batch.shape[0]
        if state is None or np.asarray(state[0]).shape[0] != n:
            hist, count = np.repeat(batch[:, None], LAGS, axis=1), np.zeros(n, np.int64)
            start = np.ones(n, dtype=bool)
        else:
            hist, count = np.array(state[0], np.float32), np.array(state[1], np.int64)
            start = (np.zeros(n, dtype=bool) if episode_start is None
                     else np.asarray(episode_start, dtype=bool).reshape(n))
            hist[start] = batch[start, None]
            count[start] = 0
        rev, _ = self._rule.predict(batch, episode_start=start)
        count = np.where(_min_ttc(batch, self.ttc_max_s) < self.arm_ttc_s, count + 1, 0)
        fire = batch[:, _FIRED] > 0.5
        ask = (count > 0) & ~fire
        if ask.any():
            fire[ask] = self.advantage(batch[ask], hist[ask], count[ask]) > self.fire_margin
        action = np.where(fire, FIRE, np.asarray(rev).reshape(n))
        new_state = (np.concatenate([batch[:, None], hist[:, :-1]], axis=1), count)
        return (action[0] if single else action), new_state

    # --- files -------------------------------------------------------------------------------------
    def to_json(self) -> dict[str, Any]:
        return {"format": STOPPING_FORMAT, "format_version": STOPPING_FORMAT_VERSION,
                "features": list(FEATURE_NAMES), "arm_ttc_s": self.arm_ttc_s, "ttc_max_s": self.ttc_max_s,
                "fire_margin": self.fire_margin, "reversible": self.reversible, **self.metadata, "model": self.model.to_json()}

    def save(self, path: str | os.PathLike[str]) -> Path:
        from perception.atomic import write_text_atomic

        return write_text_atomic(path, lambda fh: json.dump(self.to_json(), fh, separators=(",", ":")))

    @classmethod
    def from_json(cls, payload: Any, where: str = "stopping policy") -> "StoppingPolicy":
        if not isinstance(payload, dict) or payload.get("format") != STOPPING_FORMAT:
            raise StoppingFileError(f"{where}: not a {STOPPING_FORMAT} file")
        if payload.get("format_version") != STOPPING_FORMAT_VERSION:
            raise StoppingFileError(f"{where}: format_version {payload.get('format_version')!r} is not "
                                    f"{STOPPING_FORMAT_VERSION}")
        if payload.get("features") != list(FEATURE_NAMES):
            raise StoppingFileError(f"{where}: its features differ from this version's {list(FEATURE_NAMES)}")
        model = BoostedTrees.from_json(payload.get("model"), where)
        meta = {k: v for k, v in payload.items()
                if k not in ("format", "format_version", "features", "arm_ttc_s", "ttc_max_s", "fire_margin", "reversible",
                             "model")}
        try:
            return cls(model, payload["reversible"], payload["arm_ttc_s"], payload.get("ttc_max_s", 10.0), meta,
                       payload.get("fire_margin", 0.0))
        except (KeyError, TypeError, ValueError) as err:
            raise StoppingFileError(f"{where}: {err}") from None

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> "StoppingPolicy":
        try:
            payload = json.loads(Path(path).read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
            raise StoppingFileError(f"{path}: cannot read a stopping policy ({err})") from None
        return cls.from_json(payload, str(path))


def reversible_params(rule: Mapping[str, Any] | TTCThresholdPolicy) -> dict[str, Any]:
    """A TTC rule's parameters with its irreversible stage switched off (the reversible stage only)."""
    params = dict(rule.params if isinstance(rule, TTCThresholdPolicy) else rule)
    params["irreversible_ttc_s"] = 0.0
    return TTCThresholdPolicy(**params).params


# --- fitting ---------------------------------------------------------------------------------------

@dataclass
class StoppingData:
    """The armed steps of a set of banked episodes: features, exact fire rewards, and per episode the
    reward of never firing (reversible stage only)."""

    x: np.ndarray  # (m, F) float32
    fire_reward: np.ndarray  # (m,)
    episode: np.ndarray  # (m,) index into `seeds`, steps in time order within an episode
    never_reward: np.ndarray  # (n_episodes,)
    seeds: list[int] = field(default_factory=list)
    no_contact: np.ndarray | None = None  # (n_episodes,) bool: the scenario ended without contact

    def realised_wait(self, fire: np.ndarray) -> np.ndarray:
        """(m,) the reward of waiting at each armed step under `fire` decisions: the fire reward of the
        episode's first later armed step that fires, else the never-fire reward."""
        out = np.empty(len(self.fire_reward))
        nxt, last = 0.0, -1
        for i in range(len(out) - 1, -1, -1):
            if self.episode[i] != last:
                last = int(self.episode[i])
                nxt = float(self.never_reward[last])
            out[i] = nxt
            if fire[i]:
                nxt = float(self.fire_reward[i])
        return out

    def false_fires(self, fire: np.ndarray) -> int:
        """Episodes without contact in which some armed step fires."""
        owners = np.unique(self.episode[np.asarray(fire, dtype=bool)])
        return int(self.no_contact[owners].sum()) if self.no_contact is not None else 0

    def margin_for(self, advantage: np.ndarray, max_false_fires: int = 0) -> float:
        """The smallest fire margin m >= 0 with at most `max_false_fires` false fires when firing at
        advantage > m: an episode without contact fires iff its largest armed advantage exceeds m."""
        if self.no_contact is None or not len(advantage):
            return 0.0
        peak = np.full(len(self.never_reward), -np.inf)
        np.maximum.at(peak, self.episode, advantage)
        peaks = np.sort(peak[self.no_contact & np.isfinite(peak)])[::-1]
        return float(max(0.0, peaks[max_false_fires])) if len(peaks) > max_false_fires else 0.0

    def mean_reward(self, fire: np.ndarray) -> float:
        """Mean episode reward of firing at each episode's first armed step with `fire` True."""
        reward = self.never_reward.copy()
        idx = np.flatnonzero(fire)
        first = np.unique(self.episode[idx], return_index=True)
        reward[first[0]] = self.fire_reward[idx[first[1]]]
        return float(reward.mean())


def stopping_data(env_id: str, config: Mapping[str, Any], reversible: Mapping[str, Any],
                  arm_ttc_s: float = 0.5, progress: bool = False) -> StoppingData:
    """`StoppingData` of every episode of the bank named by config["bank"]."""
    from tqdm import tqdm

    from policies.offline import banked_settings, score_episode, base_observations

    settings = banked_settings(env_id, dict(config))
    bank, ttc_max = settings.bank, settings.observation.ttc_max_s
    xs, rewards, owners, never, no_contact = [], [], [], [], []
    for e, seed in enumerate(tqdm(bank.seeds, desc="armed steps", unit="episode", disable=not progress)):
        ep = bank.episode(seed)
        obs = base_observations(bank, settings.observation, ep, settings.perception_latency_cycles)[: ep.steps]
        rule = TTCThresholdPolicy(**reversible_params(reversible))
        acts = [int(np.asarray(rule.predict(obs[k:k + 1], episode_start=np.array([k == 0]))[0]).reshape(-1)[0])
                for k in range(ep.steps)]
        r = Restraints(settings.restraints)
        for k in range(ep.steps):
            r.apply(acts[k], float(ep.time[k]))
        never.append(sum(score_episode(settings, ep, r)[0].values()))
        no_contact.append(ep.end == "scenario_end")
        ttc = _min_ttc(obs, ttc_max)
        armed = ttc < arm_ttc_s
        if not armed.any():
            continue
        count = np.zeros(ep.steps, np.int64)
        for k in range(ep.steps):
            count[k] = count[k - 1] + 1 if armed[k] and k > 0 else int(armed[k])
        ks = np.flatnonzero(armed)
        hist = np.stack([obs[np.maximum(ks - lag, 0)] for lag in range(1, LAGS + 1)], axis=1)
        xs.append(stopping_features(obs[ks], hist, count[ks], ttc_max))
        before, done = Restraints(settings.restraints), 0  # the rule's history up to each armed step
        for k in ks:
            for j in range(done, k):
                before.apply(acts[j], float(ep.time[j]))
            done = k
            r = copy.copy(before)
            r.apply(FIRE, float(ep.time[k]))
            rewards.append(sum(score_episode(settings, ep, r)[0].values()))
            owners.append(e)
    x = np.concatenate(xs) if xs else np.zeros((0, len(FEATURE_NAMES)), np.float32)
    return StoppingData(x, np.asarray(rewards, np.float64), np.asarray(owners, np.int64),
                        np.asarray(never, np.float64), list(bank.seeds), np.asarray(no_contact, dtype=bool))


@dataclass(frozen=True)
class StoppingFit:
    policy: StoppingPolicy
    history: list[dict[str, float]]  # per iteration: train and validation mean reward
    best_iteration: int


def fit_stopping(train: StoppingData, val: StoppingData, reversible: Mapping[str, Any], arm_ttc_s: float = 0.5,
                 iterations: int = 5, trees: Mapping[str, Any] | None = None, seed: int = 0,
                 ttc_max_s: float = 10.0, metadata: Mapping[str, Any] | None = None,
                 constraint: StoppingData | None = None, max_false_fires: int = 0) -> StoppingFit:
    """Fitted policy iteration (module docstring); the iteration with the best validation mean reward
    is kept (the earliest on a tie). With `constraint` (validation episodes of, say, a passing family),
    each iteration fires above the smallest margin that leaves at most `max_false_fires` false fires
    there, and is scored on `val` with it. Deterministic for a seed."""
    from sklearn.ensemble import GradientBoostingRegressor

    if isinstance(iterations, bool) or not (isinstance(iterations, int) and iterations >= 1):
        raise ValueError(f"iterations must be an int >= 1, got {iterations!r}")
    if isinstance(max_false_fires, bool) or not (isinstance(max_false_fires, int) and max_false_fires >= 0):
        raise ValueError(f"max_false_fires must be an int >= 0, got {max_false_fires!r}")
    params = {**DEFAULT_TREES, **dict(trees or {})}
    unknown = set(params) - set(DEFAULT_TREES)
    if unknown:
        raise ValueError(f"trees: unknown keys {sorted(unknown)}; allowed {sorted(DEFAULT_TREES)}")
    if len(train.fire_reward) < 2 * int(params["min_samples_leaf"]):
        raise ValueError(f"the training bank has {len(train.fire_reward)} armed steps: too few to fit trees with "
                         f"min_samples_leaf={params['min_samples_leaf']}; use a larger bank")
    fire = np.zeros(len(train.fire_reward), dtype=bool)
    history, best, best_value, best_it, best_margin = [], None, -math.inf, 0, 0.0
    for it in range(1, iterations + 1):
        target = train.fire_reward - train.realised_wait(fire)
        reg = GradientBoostingRegressor(loss="squared_error", random_state=seed, **params)
        reg.fit(train.x, target)
        model = BoostedTrees.from_sklearn(reg)
        fire = model.predict(train.x) > 0
        margin = 0.0
        row: dict[str, float] = {"iteration": it}
        if constraint is not None:
            adv = model.predict(constraint.x) if len(constraint.x) else np.zeros(0)
            margin = constraint.margin_for(adv, max_false_fires)
            row.update(constraint_false_fires_at_0=constraint.false_fires(adv > 0), fire_margin=margin,
                       constraint_false_fires=constraint.false_fires(adv > margin))
        val_fire = model.predict(val.x) > margin if len(val.x) else np.zeros(0, dtype=bool)
        row.update(train_mean_reward=train.mean_reward(fire), val_mean_reward=val.mean_reward(val_fire),
                   train_fire_share=float(fire.mean()))
        history.append(row)
        if row["val_mean_reward"] > best_value:
            best, best_value, best_it, best_margin = model, row["val_mean_reward"], it, margin
    meta = {**dict(metadata or {}), "trees": params, "iterations": iterations, "best_iteration": best_it,
            "history": history, "seed": seed}
    if constraint is not None:
        meta["max_false_fires"] = max_false_fires
    return StoppingFit(StoppingPolicy(best, reversible, arm_ttc_s, ttc_max_s, meta, best_margin), history, best_it)


def describe(history: Sequence[Mapping[str, float]]) -> str:
    margin = any("fire_margin" in h for h in history)
    lines = ["iteration  train mean reward  val mean reward  train fire share"
             + ("  fire margin  constraint false fires (at 0)" if margin else "")]
    lines += [f"{h['iteration']:>9}  {h['train_mean_reward']:>17.4f}  {h['val_mean_reward']:>15.4f}  "
              f"{h['train_fire_share']:>16.3f}"
              + (f"  {h['fire_margin']:>11.3f}  {h['constraint_false_fires']:>3} ({h['constraint_false_fires_at_0']})"
                 if margin else "") for h in history]
    return "\n".join(lines)
