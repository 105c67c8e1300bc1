"""The time-to-trigger study: envs x perceivers x sensors x policies on the same seeded episodes.

Every cell (env, perception, sensor, policy) runs the same seeds, so cells are paired. Perception
runs once per (env, perception, sensor) into perception banks, one bank per chunk of seeds; every
policy then replays it in the env (the world is stepped live, so the visibility facts of
`precrash_env.timing` are known). A cell therefore equals `precrash evaluate` of the same cell,
episode for episode. Chunks are stored as they finish, so the same command into the same folder
resumes and recomputes nothing; more (or fewer) envs, perceivers, sensors or policies into a used
folder compute only the new cells; any other change of the grid is refused. The tasks are pure
functions of their arguments on one thread each, so the results do not depend on the backend (a
local process pool or Ray) or the worker count.

    DIR/study.json                         the grid
    DIR/banks/<group>/<first seed>.h5      perception, per chunk of seeds
    DIR/chunks/<cell>/<first seed>.json    episode records, per chunk
    DIR/episodes.csv                       one row per cell and episode
    DIR/summary.csv, DIR/summary.md        per cell: rates and mean reward with paired bootstrap
                                           intervals, and the paired difference to the reference perceiver
    DIR/plots/*.png                        lead-time ECDFs, outcome bars, trigger against first-visible time
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Mapping, Sequence

import numpy as np

from perception.atomic import write_text_atomic
from perception.evaluation.plots import save_png
from policies.compare import STATISTICS, Comparison, compare, format_interval
from policies.evaluate import EpisodeRecord, run_episodes, summarise, with_policy_config
from policies.seeds import HELD_OUT_SEED  # the shipped policies never saw these seeds

STUDY_FORMAT = "precrash-study"
STUDY_FORMAT_VERSION = 1
BACKENDS = ("local", "ray")
OUTCOMES = ("protected", "late", "early", "unprotected", "false_fire", "correct_rejection", "undecided")
_OWN_KEYS = ("perception", "sensor", "fidelity", "bank")


@dataclass(frozen=True)
class Cell:
    env: str
    perception: str
    sensor: str
    policy: str

    @property
    def group(self) -> tuple[str, str, str]:
        return self.env, self.perception, self.sensor


@dataclass(frozen=True)
class StudyGrid:
    """What a study runs: every combination, on seeds seed .. seed + episodes - 1."""

    envs: tuple[str, ...]
    perceptions: tuple[str, ...]
    policies: tuple[str, ...]
    sensors: tuple[str, ...] = ("srr",)
    fidelity: str = "detection"
    episodes: int = 200
    seed: int = HELD_OUT_SEED
    config: Mapping[str, Any] = field(default_factory=dict)  # more env config, the same for every cell
    env_configs: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)  # env id -> its own config over it
    chunk: int = 25  # episodes per task
    reference: str | None = None  # the perceiver differences are taken against (default: oracle, else the first)

    def __post_init__(self) -> None:
        for name in ("envs", "perceptions", "policies", "sensors"):
            v = getattr(self, name)
            if isinstance(v, str) or not isinstance(v, Sequence) or not v or not all(isinstance(x, str) and x for x in v):
                raise ValueError(f"{name} must be a non-empty list of names, got {v!r}")
            if len(set(v)) != len(v):
                raise ValueError(f"{name} must not repeat a name, got {list(v)}")
            object.__setattr__(self, name, tuple(v))
        for name, lo in (("episodes", 1), ("seed", 0), ("chunk", 1)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                raise ValueError(f"{name} must be an int >= {lo}, got {v!r}")
        if not isinstance(self.config, Mapping):
            raise ValueError(f"config must be a dict of env config, got {type(self.config).__name__}")
        own = sorted(set(_OWN_KEYS) & set(self.config))
        if own:
            raise ValueError(f"config must not set {own}: they are the grid's axes")
        if not isinstance(self.env_configs, Mapping):
            raise ValueError(f"env_configs must be a dict env id -> env config, got {type(self.env_configs).__name__}")
        for env_id, cfg in self.env_configs.items():
            if env_id not in self.envs:
                raise ValueError(f"env_configs names {env_id!r}, which is not one of envs {list(self.envs)}")
            if not isinstance(cfg, Mapping):
                raise ValueError(f"env_configs[{env_id!r}] must be a dict of env config, got {type(cfg).__name__}")
            own = sorted(set(_OWN_KEYS) & set(cfg))
            if own:
                raise ValueError(f"env_configs[{env_id!r}] must not set {own}: they are the grid's axes")
        if self.reference is not None and self.reference not in self.perceptions:
            raise ValueError(f"reference must be one of perceptions {list(self.perceptions)}, got {self.reference!r}")

    @property
    def reference_perception(self) -> str:
        return self.reference or ("oracle" if "oracle" in self.perceptions else self.perceptions[0])

    @property
    def seeds(self) -> list[int]:
        return list(range(self.seed, self.seed + self.episodes))

    def chunks(self) -> list[list[int]]:
        s = self.seeds
        return [s[i:i + self.chunk] for i in range(0, len(s), self.chunk)]

    def groups(self) -> list[tuple[str, str, str]]:
        return [(e, p, s) for e in self.envs for s in self.sensors for p in self.perceptions]

    def cells(self) -> list[Cell]:
        return [Cell(e, p, s, q) for e, p, s in self.groups() for q in self.policies]

    def env_config(self, env_id: str, perception: str, sensor: str) -> dict[str, Any]:
        """The env config of one group: config, the env's own config merged over it as `env.configure` does,
        and the axes."""
        from precrash_env.envs.base import merge_config

        cfg = merge_config(json.loads(json.dumps(dict(self.config))),
                           json.loads(json.dumps(dict(self.env_configs.get(env_id, {})))))
        return {**cfg, "perception": perception, "sensor": sensor, "fidelity": self.fidelity}

    def to_json(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d.update({k: list(d[k]) for k in ("envs", "perceptions", "policies", "sensors")}, config=dict(self.config),
                 env_configs={k: dict(v) for k, v in self.env_configs.items()})
        if not d["env_configs"]:
            del d["env_configs"]  # the folders of grids without it stay valid
        return {"format": STUDY_FORMAT, "format_version": STUDY_FORMAT_VERSION, **json.loads(json.dumps(d))}


def check_grid(grid: StudyGrid) -> dict[tuple[str, str, str], tuple[dict, np.ndarray, Any]]:
    """Every name and config of the grid checked before any work (ValueError naming the bad value);
    per group: the bank config, the ego box and the env settings."""
    import gymnasium as gym

    import precrash_env
    from perception.radar import FIDELITIES
    from perception.sensors import get_sensor
    from policies.registry import load_policy
    from precrash_env.bank import bank_config
    from precrash_env.perceivers import perceiver_names

    for env_id in grid.envs:
        if env_id not in precrash_env.ENV_IDS:
            raise ValueError(f"unknown env {env_id!r}; known: {list(precrash_env.ENV_IDS)}")
    for p in grid.perceptions:
        if p not in perceiver_names():
            raise ValueError(f"unknown perception {p!r}; known: {perceiver_names()}")
    for s in grid.sensors:
        get_sensor(s)
    if grid.fidelity not in FIDELITIES:
        raise ValueError(f"fidelity must be one of {list(FIDELITIES)}, got {grid.fidelity!r}")
    for name in grid.policies:
        load_policy(name)  # ValueError for an unknown name or file
    out = {}
    for env_id, perception, sensor in grid.groups():
        env = gym.make(env_id, config=grid.env_config(env_id, perception, sensor))
        try:
            base = env.unwrapped
            if base.settings.observation.type != "objects":
                raise ValueError("a study replays 'objects' observations; config['observation']['type'] must be "
                                 "'objects'")
            # the perceiver's identity (e.g. its weights' digest): a missing weights file fails here
            out[(env_id, perception, sensor)] = (bank_config(base.settings), base.ego_box_sensor_frame(),
                                                 base.settings)
        finally:
            env.close()
    return out


# --- tasks (top-level functions: they run in pool workers and on Ray) -------------------------------

def perceive_chunk(env_id: str, config: dict, seeds: list[int]) -> list[Any]:
    """Bank episodes of the seeds (the perceiver run once, idle actions)."""
    from precrash_env.bank import record_episode

    return [record_episode(env_id, config, s) for s in seeds]


def evaluate_chunk(env_id: str, config: dict, policy_name: str, seeds: list[int]) -> list[dict]:
    """Records of the policy on the seeds, perception replayed from config['bank'], as dicts."""
    from policies.registry import load_policy
    from precrash_env.pool import single_threaded

    policy = load_policy(policy_name)
    # one torch thread where the policy is a network (loading it imported torch); rules need none
    with single_threaded(torch="torch" in sys.modules):
        records = run_episodes(env_id, policy, seeds=seeds, config=with_policy_config(config, policy),
                               progress=False)
    return [dataclasses.asdict(r) for r in records]


def _call(task: tuple[Callable, tuple]) -> Any:
    fn, args = task
    return fn(*args)


class _Backend:
    """Runs task lists on a local process pool or on Ray, started once for all the study's phases."""

    def __init__(self, backend: str, workers: int, ray_address: str | None) -> None:
        self.backend, self.workers, self.ray_address = backend, workers, ray_address
        self._pool: Any = None
        self._ray_started = False

    def __enter__(self) -> "_Backend":
        if self.backend == "local":
            from precrash_env.pool import OrderedPool

            self._pool = OrderedPool(self.workers).__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        if self._pool is not None:
            self._pool.__exit__(*exc)
        if self._ray_started:
            import ray

            ray.shutdown()

    def run(self, tasks: list[tuple[Callable, tuple]]) -> Iterator[tuple[int, Any]]:
        """(task index, result) for every task: in task order on the local pool, as they finish on Ray."""
        if not tasks:
            return
        if self._pool is not None:
            yield from enumerate(self._pool.map(_call, tasks))
            return
        import ray

        if not ray.is_initialized():
            address = self.ray_address or os.environ.get("RAY_ADDRESS") or None
            kwargs = {} if address else {"num_cpus": self.workers}
            ray.init(address=address, include_dashboard=False, log_to_driver=False, **kwargs)
            self._ray_started = True
        remote = ray.remote(num_cpus=1)(_call)
        refs = {remote.remote(t): i for i, t in enumerate(tasks)}
        while refs:
            done, _ = ray.wait(list(refs), num_returns=1)
            for ref in done:
                yield refs.pop(ref), ray.get(ref)


# --- files ------------------------------------------------------------------------------------------

def _key(text: str) -> str:
    """A file-name-safe key of a name (a policy may be a path)."""
    safe = re.sub(r"[^A-Za-z0-9._-]+", "_", text).strip("._") or "x"
    return safe if safe == text else f"{safe}-{hashlib.sha256(text.encode()).hexdigest()[:8]}"


def _bank_path(out: Path, group: tuple[str, str, str], first: int) -> Path:
    return out / "banks" / _key("__".join(group)) / f"{first}.h5"


def _chunk_path(out: Path, cell: Cell, first: int) -> Path:
    return out / "chunks" / _key("__".join((cell.env, cell.perception, cell.sensor, cell.policy))) / f"{first}.json"


_AXES = ("envs", "perceptions", "policies", "sensors")


def _open_folder(out: Path, grid: StudyGrid) -> None:
    """Start the folder, or take it over: the same grid resumes; a grid that differs only in its axes
    (envs, perceptions, policies, sensors) extends or narrows it, the stored cells staying valid because
    seeds, chunks and config are the same; an env's own config (env_configs) may not change once the env has
    been in the folder (its stored cells hold it), which the folder remembers; anything else is refused."""
    spec = out / "study.json"
    want = grid.to_json()
    used = {e: want.get("env_configs", {}).get(e, {}) for e in want["envs"]}
    if spec.exists():
        try:
            have = json.loads(spec.read_text())
            seen = have.pop("env_configs_used", None) or {e: have.get("env_configs", {}).get(e, {})
                                                          for e in have.get("envs", [])}
        except (OSError, json.JSONDecodeError, AttributeError, TypeError) as err:
            raise ValueError(f"{spec} is not a study file ({err}); use an empty folder") from None
        if have == want:
            return
        diff = [f"{k}: folder {have.get(k)!r}, now {want.get(k)!r}" for k in sorted(set(have) | set(want))
                if have.get(k) != want.get(k) and k not in (*_AXES, "env_configs")]
        diff += [f"env_configs of {e}: folder {seen[e]!r}, now {used[e]!r}" for e in want["envs"]
                 if e in seen and seen[e] != used[e]]
        if diff:
            raise ValueError(f"{out} holds another study ({'; '.join(diff)}); only envs, perceptions, policies "
                             f"and sensors may change in a used folder, and an env's own config never once used; "
                             f"use a new folder for another grid")
        used = {**seen, **used}
    elif out.exists() and any(out.iterdir()):
        raise ValueError(f"{out} is not empty and holds no study.json; use a new or empty folder")
    out.mkdir(parents=True, exist_ok=True)
    keep = {**want, "env_configs_used": used} if any(used.values()) else want
    write_text_atomic(spec, lambda fh: json.dump(keep, fh, indent=1, sort_keys=True))


# --- the study ----------------------------------------------------------------------------------------

@dataclass
class StudyResult:
    grid: StudyGrid
    out: Path
    records: dict[Cell, list[EpisodeRecord]]
    comparisons: dict[tuple[str, str, str], Comparison]  # (env, sensor, policy) -> perceivers compared
    computed: dict[str, int]  # chunks computed by this call: {"perception": n, "evaluation": n}


def run_study(grid: StudyGrid, out: str | os.PathLike[str], workers: int = 1, backend: str = "local",
              ray_address: str | None = None, progress: bool = True, bootstrap: int = 2000) -> StudyResult:
    """Run (or resume) the study into the folder `out` and write its tables and plots."""
    from tqdm import tqdm

    from precrash_env.bank import write_bank

    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {list(BACKENDS)}, got {backend!r}")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an int >= 1, got {workers!r}")
    if not isinstance(out, (str, os.PathLike)) or not os.fspath(out) or Path(out).is_file():
        raise ValueError(f"out must be a folder path, got {out!r}")
    groups = check_grid(grid)
    out = Path(out)
    _open_folder(out, grid)
    chunks = grid.chunks()
    computed = {"perception": 0, "evaluation": 0}

    with _Backend(backend, workers, ray_address) as runner:
        todo = [(g, c) for g in grid.groups() for c in chunks if not _bank_path(out, g, c[0]).exists()]
        tasks = [(perceive_chunk, (g[0], grid.env_config(*g), c)) for g, c in todo]
        with tqdm(total=sum(len(c) for _, c in todo), desc="study: perception", unit="episode",
                  disable=not progress or not todo) as bar:
            for i, episodes in runner.run(tasks):
                g, c = todo[i]
                bcfg, ego_box, _ = groups[g]
                path = _bank_path(out, g, c[0])
                path.parent.mkdir(parents=True, exist_ok=True)
                write_bank(path, g[0], bcfg, ego_box, episodes)
                computed["perception"] += 1
                bar.update(len(c))

        todo_cells = [(cell, c) for cell in grid.cells() for c in chunks if not _chunk_path(out, cell, c[0]).exists()]
        tasks = [(evaluate_chunk, (cell.env, {**grid.env_config(*cell.group),
                                              "bank": os.fspath(_bank_path(out, cell.group, c[0]))}, cell.policy, c))
                 for cell, c in todo_cells]
        with tqdm(total=sum(len(c) for _, c in todo_cells), desc="study: policies", unit="episode",
                  disable=not progress or not todo_cells) as bar:
            for i, rows in runner.run(tasks):
                cell, c = todo_cells[i]
                path = _chunk_path(out, cell, c[0])
                path.parent.mkdir(parents=True, exist_ok=True)
                write_text_atomic(path, lambda fh: json.dump(rows, fh, sort_keys=True))
                computed["evaluation"] += 1
                bar.update(len(c))

    records = {cell: [EpisodeRecord(**row) for c in chunks
                      for row in json.loads(_chunk_path(out, cell, c[0]).read_text())] for cell in grid.cells()}
    for cell, recs in records.items():
        if [r.seed for r in recs] != grid.seeds:
            raise ValueError(f"{out}: the stored records of {cell} are not the grid's seeds (a damaged folder?)")
    comparisons = {}
    ref = grid.reference_perception
    for env_id in grid.envs:
        for sensor in grid.sensors:
            for policy in grid.policies:
                by_perc = {p: records[Cell(env_id, p, sensor, policy)] for p in grid.perceptions}
                comparisons[(env_id, sensor, policy)] = compare(by_perc, ref, n=bootstrap, seed=0)
    result = StudyResult(grid, out, records, comparisons, computed)
    write_episodes_csv(result, out / "episodes.csv")
    rows = summary_rows(result)
    write_summary_csv(rows, out / "summary.csv")
    window = groups[grid.groups()[0]][2].restraints.irreversible_window_s
    write_text_atomic(out / "summary.md", lambda fh: fh.write(summary_markdown(result, rows, window)))
    write_plots(result, out / "plots", window)
    return result


# --- tables ---------------------------------------------------------------------------------------------

def _f(v: float | None, scale: float = 1.0) -> float:
    return math.nan if v is None else float(v) * scale


EPISODE_COLUMNS = ("env", "perception", "sensor", "fidelity", "policy", "seed", "family", "outcome", "reward",
                   "collision", "collision_time_s", "delta_v_mps", "reversible_on_time_s", "irreversible_time_s",
                   "lead_time_ms", "subject_id", "first_visible_time_s", "first_reported_time_s",
                   "time_to_trigger_ms")


def write_episodes_csv(result: StudyResult, path: Path) -> Path:
    from perception.evaluation.io import write_csv

    cols: dict[str, list] = {c: [] for c in EPISODE_COLUMNS}
    for cell, recs in result.records.items():
        for r in recs:
            row = (cell.env, cell.perception, cell.sensor, result.grid.fidelity, cell.policy, r.seed, r.family,
                   r.outcome, r.reward, int(r.collision), _f(r.collision_time), _f(r.delta_v),
                   _f(r.reversible_on_time), _f(r.irreversible_time), _f(r.lead_time, 1000.0),
                   -1 if r.subject_id is None else r.subject_id, _f(r.first_visible_time),
                   _f(r.first_reported_time), _f(r.time_to_trigger, 1000.0))
            for c, v in zip(EPISODE_COLUMNS, row):
                cols[c].append(v)
    return write_csv(path, cols)


def _median(values: Iterable[float | None], scale: float = 1.0) -> float:
    v = [x * scale for x in values if x is not None]
    return float(np.median(v)) if v else math.nan


def summary_rows(result: StudyResult) -> list[dict[str, Any]]:
    """One row per cell: counts, each statistic with its interval, the paired difference to the
    reference perceiver (empty for the reference), lead-time percentiles and median timing facts."""
    ref = result.grid.reference_perception
    rows = []
    for cell, recs in result.records.items():
        comp = result.comparisons[(cell.env, cell.sensor, cell.policy)]
        s = summarise(recs)
        row: dict[str, Any] = {"env": cell.env, "perception": cell.perception, "sensor": cell.sensor,
                               "fidelity": result.grid.fidelity, "policy": cell.policy, "episodes": s.episodes,
                               "collisions": s.collisions, "false_fires": s.false_fires, "undecided": s.undecided}
        for stat in STATISTICS:
            est, lo, hi = comp.intervals[cell.perception][stat]
            row.update({stat: est, f"{stat}_ci_low": lo, f"{stat}_ci_high": hi})
        for stat in STATISTICS:
            est, lo, hi = comp.differences.get(cell.perception, {}).get(stat, (math.nan,) * 3)
            row.update({f"{stat}_minus_{_key(ref)}": est, f"{stat}_minus_{_key(ref)}_ci_low": lo,
                        f"{stat}_minus_{_key(ref)}_ci_high": hi})
        row.update(lead_time_ms_median=_f(s.lead_time_ms_median), lead_time_ms_p5=_f(s.lead_time_ms_p5),
                   lead_time_ms_p95=_f(s.lead_time_ms_p95),
                   time_to_trigger_ms_median=_median((r.time_to_trigger for r in recs), 1000.0),
                   report_delay_ms_median=_median(
                       (None if r.first_reported_time is None or r.first_visible_time is None
                        else r.first_reported_time - r.first_visible_time for r in recs), 1000.0))
        rows.append(row)
    return rows


def write_summary_csv(rows: list[dict[str, Any]], path: Path) -> Path:
    from perception.evaluation.io import write_csv

    return write_csv(path, {k: [r[k] for r in rows] for k in rows[0]})


def cell_interval(row: Mapping[str, Any], stat: str, percent: bool = True, signed: bool = False) -> str:
    """A summary row's `stat` with its interval, as `policies.compare.format_interval` writes it."""
    return format_interval((row[stat], row[f"{stat}_ci_low"], row[f"{stat}_ci_high"]), percent, signed)


def lead_time_cell(row: Mapping[str, Any]) -> str:
    """"p5 / median / p95" lead time (ms) of a summary row, "-" without a fire in a collision."""
    if not math.isfinite(row["lead_time_ms_median"]):
        return "-"
    return f"{row['lead_time_ms_p5']:.0f} / {row['lead_time_ms_median']:.0f} / {row['lead_time_ms_p95']:.0f}"


def summary_markdown(result: StudyResult, rows: list[dict[str, Any]], window: Sequence[float]) -> str:
    g = result.grid
    ref = g.reference_perception
    d = f"_minus_{_key(ref)}"
    lines = [f"# Time-to-trigger study\n",
             f"{g.episodes} paired episodes per cell (seeds {g.seed}..{g.seed + g.episodes - 1}), fidelity "
             f"{g.fidelity}, irreversible window {1000 * window[0]:.0f}-{1000 * window[1]:.0f} ms before contact; "
             f"95 % paired bootstrap intervals; differences are perceiver - {ref} on the same episodes.\n"]
    for env_id in g.envs:
        for sensor in g.sensors:
            for policy in g.policies:
                lines += [f"## {env_id}, {sensor}, policy {policy}\n",
                          "| perception | collisions | in-window % | late % | early % | miss % | false-fire % | "
                          f"mean reward | lead ms p5 / median / p95 | in-window pts vs {ref} | "
                          f"false-fire pts vs {ref} | reward vs {ref} |",
                          "|---|---|---|---|---|---|---|---|---|---|---|---|"]
                for r in rows:
                    if (r["env"], r["sensor"], r["policy"]) != (env_id, sensor, policy):
                        continue
                    lead = lead_time_cell(r)
                    diff = (["-"] * 3 if r["perception"] == ref else
                            [cell_interval(r, f"in_window_rate{d}", signed=True),
                             cell_interval(r, f"false_fire_rate{d}", signed=True),
                             cell_interval(r, f"mean_reward{d}", percent=False, signed=True)])
                    stats = [cell_interval(r, k) for k in ("in_window_rate", "late_rate", "early_rate", "miss_rate",
                                                           "false_fire_rate")]
                    lines.append(f"| {r['perception']} | {r['collisions']} | " + " | ".join(stats)
                                 + f" | {cell_interval(r, 'mean_reward', percent=False)} | {lead} | "
                                 + " | ".join(diff) + " |")
                lines.append("")
    return "\n".join(lines)


# --- plots ----------------------------------------------------------------------------------------------

def _panel_figure(plt: Any, n: int) -> tuple[Any, Any]:
    ncol = min(3, n)
    nrow = math.ceil(n / ncol)
    return plt.subplots(nrow, ncol, figsize=(4.2 * ncol, 3.2 * nrow), squeeze=False)


def _finish(plt: Any, fig: Any, axes: Any, used: int, path: Path) -> Path:
    """Blank the unused panels, one legend (where the first panel has labelled artists), save (atomically) and
    close."""
    for ax in axes.flat[used:]:
        ax.axis("off")
    if axes.flat[0].get_legend_handles_labels()[0]:
        axes.flat[0].legend(fontsize=7)
    fig.tight_layout()
    save_png(fig, path)
    plt.close(fig)
    return path


def write_plots(result: StudyResult, folder: Path, window: Sequence[float]) -> list[Path]:
    """lead_time_ecdf.png, outcomes.png, trigger_vs_visible.png (one panel per env, sensor and policy where some
    perceiver fired: on a collision for the lead times, at all for the fire times)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    g = result.grid
    every = [(e, s, q) for e in g.envs for s in g.sensors for q in g.policies]

    def fired(test: Callable[[EpisodeRecord], bool]) -> list[tuple[str, str, str]]:
        kept = [k for k in every if any(test(r) for p in g.perceptions for r in result.records[Cell(k[0], p, k[1], k[2])])]
        return kept or every[:1]  # (an empty panel rather than no file)

    panels = fired(lambda r: r.lead_time is not None)
    paths = []

    fig, axes = _panel_figure(plt, len(panels))
    for ax, (e, s, q) in zip(axes.flat, panels):
        ax.axvspan(1000 * window[0], 1000 * window[1], color="0.88", label="irreversible window")
        for p in g.perceptions:
            recs = result.records[Cell(e, p, s, q)]
            leads = np.sort([1000 * r.lead_time for r in recs if r.lead_time is not None])
            cols = sum(r.collision for r in recs)
            if leads.size and cols:
                ax.step(leads, np.arange(1, leads.size + 1) / cols, where="post", label=p)
        ax.set(title=f"{e.removeprefix('PreCrash-')}, {s}, {q}", xlabel="lead time (ms)",
               ylabel="share of collisions fired", ylim=(0, 1.02))
    paths.append(_finish(plt, fig, axes, len(panels), folder / "lead_time_ecdf.png"))

    cells = g.cells()
    fig, ax = plt.subplots(figsize=(8, 0.28 * len(cells) + 1.2))
    left = np.zeros(len(cells))
    for o in OUTCOMES:
        share = np.array([sum(r.outcome == o for r in result.records[c]) / g.episodes for c in cells])
        ax.barh(range(len(cells)), share, left=left, label=o.replace("_", " "))
        left += share
    ax.set_yticks(range(len(cells)), [f"{c.env.removeprefix('PreCrash-')} {c.sensor} {c.perception} {c.policy}"
                                      for c in cells], fontsize=6)
    ax.invert_yaxis()
    ax.set(xlabel="share of episodes", xlim=(0, 1))
    ax.legend(fontsize=7, ncol=4, loc="upper center", bbox_to_anchor=(0.5, -0.12 if len(cells) > 8 else -0.25))
    fig.tight_layout()
    paths.append(folder / "outcomes.png")
    save_png(fig, paths[-1])
    plt.close(fig)

    panels = fired(lambda r: r.irreversible_time is not None)
    fig, axes = _panel_figure(plt, len(panels))
    for ax, (e, s, q) in zip(axes.flat, panels):
        for p in g.perceptions:
            pts = [(r.first_visible_time, r.irreversible_time) for r in result.records[Cell(e, p, s, q)]
                   if r.irreversible_time is not None and r.first_visible_time is not None]
            if pts:
                x, y = np.array(pts).T
                ax.scatter(x, y, s=6, label=p)
        ax.set(title=f"{e.removeprefix('PreCrash-')}, {s}, {q}", xlabel="first visible (s)", ylabel="fire (s)")
    paths.append(_finish(plt, fig, axes, len(panels), folder / "trigger_vs_visible.png"))
    return paths
