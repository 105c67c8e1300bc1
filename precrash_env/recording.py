"""Record radar runs of the pre-crash environments into HDF5 datasets (`perception.datasets.h5`).

A *catalogue* maps a run index to an exact case: `(env id, scenario dict, seed)`. The
scenario dict holds the explicit values that define the case (fixed numbers, choices,
`[low, high]` ranges); every parameter it leaves out is drawn by the env's own seeded
sampling, so the run seed (`base seed + run index`) fixes those too. The scenario
parameters as drawn (`info["scenario"]`) are stored with each run, so a recorded case is
reproduced by passing them as `config["scenario"]` of the family's env with the run's
seed.

A catalogue is a list of *groups* (the kinds of run), each a list of *variants* (explicit
cases). Run `i` takes group `i % G` and, within it, variant `(i // G) % len(group)`: any N
runs cover the groups evenly (each gets floor or ceil of N / G runs) and each group's
variants evenly. Catalogues:

``paper-rdl`` -- the paper's RDL database (REFERENCE.md: stationary research radar in the
    centre of the test area, target car at 20 km/h; passing, overlap, diagonal, braking
    and curve-avoidance runs). Native sensor ``rdl``; the ego stands still
    (``ego_speed_kmh`` 0) and the target drives at 20 km/h in every group:

    - ``passing``: near misses with lateral clearance 0.5 / 1.0 / 1.5 / 2.0 m, in both
      directions (``oncoming``: driving towards the radar; ``same``: coming from behind
      and driving away), alternating left and right sides (16 variants);
    - ``overlap``: head-on into the ego front on the Euro NCAP overlap grid
      100 / 75 / 50 / 25 / 0 / -25 / -50 / -75 / -100 % (9 variants);
    - ``braking``: head-on (front approach) targets that brake hard late (evasive family,
      manoeuvre ``brake``), overlap 100 / 50 / 0 / -50 / -100 %; deceleration and
      manoeuvre start sampled (5 variants);
    - ``crossing``: the paper's starting angles -- diagonal approaches at 30 / 45 / 60 deg
      off the radar's boresight from the front left or right, i.e. crossing family
      ``angle_deg`` 150 / 135 / 120 with ``impact_position`` 0.5 (the target's track meets
      the ego's front corner; 6 variants). Crossing angles of 30-90 deg (or 120 deg into
      the side) would keep the target outside the RDL's +-60 deg field of view for the
      whole run -- no target frame at all -- so they are left to ``paper-srr``;
    - ``avoidance``: the paper's curve-avoidance runs -- head-on targets that swerve
      (lane change) or turn away late (evasive family; 2 variants).

``paper-srr`` -- the paper's SRR database (series short-range radars at the four corners,
    10-30 km/h; overtaking, overlapping and diagonal approaches). Native sensor ``srr``;
    ego standing still, target speed 10 / 20 / 30 km/h in every group:

    - ``overtaking``: passing family, direction ``same`` (the target comes from behind
      and overtakes), left / right side, clearance sampled (6 variants);
    - ``overlapping``: overlap family, approach ``front`` / ``rear``, overlap sampled
      over -100..100 % (6 variants);
    - ``diagonal``: crossing family, angle 30 / 45 / 60 deg, left / right side
      (18 variants).

``overlap``, ``passing``, ``crossing``, ``sudden``, ``evasive``, ``mixed`` -- that family's
    env with its own documented sampling ranges (one variant, empty scenario dict; for
    ``mixed`` the family is drawn per run and stored as the run's family). Native sensor
    ``srr``.

``random-poses``, ``random-poses-near``, ``random-poses-edge`` (`POSE_CATALOGUES`) -- not env
    catalogues: one car per frame at an independent random pose before a standing sensor
    (`_random_pose_raw`), centres 4-19 m within +-52 deg, 2-7 m within +-80 deg (cars beside
    the sensor), or 6-20 m at 48-72 deg (cars at the edge of the RDL's view), simulated
    directly; native sensor ``rdl``. `catalogue_entry` and `get_catalogue` do not
    know them; `record`, `record_run` and `default_sensor` do.

The sensor set-up is chosen separately (`record(..., sensor=...)`); `Catalogue.sensor`
is the set-up the catalogue mirrors, the CLI's default.

Recording is bit-reproducible: the same arguments give identical datasets for any
number of worker processes (results are ordered by run index; every run is seeded by its
own index; BLAS runs single-threaded in every recording process so the numerics do not
depend on the process layout -- parallelism comes from the workers).
"""

from __future__ import annotations

import itertools
import numbers
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, Mapping, Sequence

import gymnasium as gym
import numpy as np
from threadpoolctl import threadpool_limits
from tqdm import tqdm

import precrash_env  # noqa: F401  (registers the env ids)
from perception.datasets.h5 import (
    Run,
    iter_runs,
    open_info,
    split_runs,
    truth_from_states,
    write_runs,
)
from perception.radar import FIDELITIES, RadarSimulator, VehicleTarget
from perception.sensors import get_sensor
from perception.types import POINT_DTYPE, PointCloud, VehicleState
from precrash_env.collision import point_box_distance
from precrash_env.envs import ENV_IDS
from precrash_env.pool import ordered_map
from precrash_env.scenarios import FAMILIES

__all__ = [
    "CATALOGUES",
    "RANDOM_POSES",
    "RANDOM_POSES_NEAR",
    "RANDOM_POSES_EDGE",
    "POSE_CATALOGUES",
    "PoseCatalogue",
    "SENSORS",
    "TEST_FRACTION",
    "Catalogue",
    "Variant",
    "catalogue_entry",
    "catalogue_names",
    "dataset_summary",
    "default_sensor",
    "get_catalogue",
    "record",
    "record_run",
]

SENSORS = ("rdl", "srr")
TEST_FRACTION = 0.3  # the paper: 70 % train / 30 % test, by whole runs
_FAMILY_ENV = {cls.FAMILY: env_id for env_id, cls in ENV_IDS.items()}


@dataclass(frozen=True)
class Variant:
    """One explicit case of a catalogue: env id and the scenario values it fixes."""

    env_id: str
    scenario: Mapping[str, Any]


@dataclass(frozen=True)
class Catalogue:
    """Named groups of variants; run index -> variant by round-robin over groups, then variants."""

    name: str
    sensor: str  # the sensor set-up it mirrors (the CLI default)
    description: str
    groups: tuple[tuple[str, tuple[Variant, ...]], ...]

    @property
    def n_variants(self) -> int:
        return sum(len(v) for _, v in self.groups)

    def variant(self, index: int) -> tuple[str, Variant]:
        """(group name, variant) of run `index`."""
        group, variants = self.groups[index % len(self.groups)]
        return group, variants[(index // len(self.groups)) % len(variants)]


def _grid(env_id: str, fixed: Mapping[str, Any], **axes: Sequence[Any]) -> tuple[Variant, ...]:
    """Variants for the product of `axes` (last axis fastest), each with `fixed` added."""
    names = list(axes)
    return tuple(Variant(env_id, {**fixed, **dict(zip(names, values))})
                 for values in itertools.product(*(axes[n] for n in names)))


def _paper_rdl() -> Catalogue:
    still = {"ego_speed_kmh": 0.0, "target_speed_kmh": 20.0}
    ev = _FAMILY_ENV["evasive"]
    return Catalogue(
        "paper-rdl", "rdl",
        "paper RDL runs: stationary radar, target at 20 km/h; passing, overlap, braking, crossing, avoidance",
        (
            ("passing", _grid(_FAMILY_ENV["passing"], still, clearance_m=(0.5, 1.0, 1.5, 2.0),
                              direction=("oncoming", "same"), side=("left", "right"))),
            ("overlap", _grid(_FAMILY_ENV["overlap"], {**still, "approach": "front"},
                              overlap_pct=(100.0, 75.0, 50.0, 25.0, 0.0, -25.0, -50.0, -75.0, -100.0))),
            ("braking", _grid(ev, {**still, "approach": "front", "manoeuvre": "brake"},
                              overlap_pct=(100.0, 50.0, 0.0, -50.0, -100.0))),
            # starting angles 30 / 45 / 60 deg off the radar boresight: crossing angle_deg 150 / 135 / 120
            # meeting the ego's front corner (angles <= 120 deg into the side are outside the +-60 deg view)
            ("crossing", _grid(_FAMILY_ENV["crossing"], {**still, "impact_position": 0.5},
                               angle_deg=(150.0, 135.0, 120.0), side=("left", "right"))),
            ("avoidance", _grid(ev, {**still, "approach": "front"}, manoeuvre=("swerve", "turn"))),
        ),
    )


def _paper_srr() -> Catalogue:
    still = {"ego_speed_kmh": 0.0}
    speeds = (10.0, 20.0, 30.0)
    return Catalogue(
        "paper-srr", "srr",
        "paper SRR runs: four corner radars, target at 10-30 km/h; overtaking, overlapping, diagonal",
        (
            ("overtaking", _grid(_FAMILY_ENV["passing"], {**still, "direction": "same"},
                                 side=("left", "right"), target_speed_kmh=speeds)),
            ("overlapping", _grid(_FAMILY_ENV["overlap"], still, approach=("front", "rear"),
                                  target_speed_kmh=speeds)),
            ("diagonal", _grid(_FAMILY_ENV["crossing"], still, angle_deg=(30.0, 45.0, 60.0),
                               side=("left", "right"), target_speed_kmh=speeds)),
        ),
    )


def _family(name: str) -> Catalogue:
    return Catalogue(name, "srr", f"the {name!r} family with its own sampling ranges",
                     ((name, (Variant(_FAMILY_ENV[name], {}),)),))


CATALOGUES: dict[str, Catalogue] = {
    c.name: c for c in (_paper_rdl(), _paper_srr(), *(_family(f) for f in (*FAMILIES, "mixed")))
}


# Not env catalogues: one car per frame at an independent random pose before a standing sensor, the poses
# the paper catalogues lack (broadside and receding cars anywhere in view; turning cars beside the sensor;
# cars entering the field of view at its edge), simulated directly; `record --catalog random-poses` writes
# them like any catalogue.
@dataclass(frozen=True)
class PoseCatalogue:
    """Random single-car poses: centre range uniform in `range_m`, bearing uniform in +-`azimuth_rad` (or, with
    `min_azimuth_rad` > 0, its magnitude uniform in [min_azimuth_rad, azimuth_rad], either side), any heading,
    speed uniform in 0..`max_speed_mps`, 4-5 m x 1.7-2 m; a pose whose box comes nearer than
    `min_clearance_m` to the sensor, or holds it, is drawn again. `salt` keeps the catalogues'
    random streams apart."""

    name: str
    range_m: tuple[float, float]
    azimuth_rad: float
    max_speed_mps: float
    min_clearance_m: float
    salt: int
    min_azimuth_rad: float = 0.0

    def __post_init__(self) -> None:
        lo, hi = self.range_m
        if not 0.0 < lo <= hi:
            raise ValueError(f"range_m must be (low, high) with 0 < low <= high, got {self.range_m!r}")
        if not 0.0 <= self.min_azimuth_rad <= self.azimuth_rad <= np.pi:
            raise ValueError(f"need 0 <= min_azimuth_rad <= azimuth_rad <= pi, got {self.min_azimuth_rad!r}, "
                             f"{self.azimuth_rad!r}")
        if self.max_speed_mps < 0.0:
            raise ValueError(f"max_speed_mps must be >= 0, got {self.max_speed_mps!r}")
        # the largest car (5 m x 2 m) at the far range edge clears the sensor whatever its heading: draw terminates
        if not 0.0 <= self.min_clearance_m < hi - 0.5 * np.hypot(5.0, 2.0):
            raise ValueError(f"min_clearance_m must be in [0, {hi - 0.5 * np.hypot(5.0, 2.0):.2f}) for range_m "
                             f"{self.range_m!r}, got {self.min_clearance_m!r}")

    def draw(self, rng: np.random.Generator) -> VehicleTarget:
        """One car (object id 1) at a pose of this catalogue."""
        while True:
            r = rng.uniform(*self.range_m)
            if self.min_azimuth_rad > 0.0:
                az = rng.uniform(self.min_azimuth_rad, self.azimuth_rad) * rng.choice((-1.0, 1.0))
            else:
                az = rng.uniform(-self.azimuth_rad, self.azimuth_rad)
            car = VehicleTarget(x=r * np.cos(az), y=r * np.sin(az), heading=rng.uniform(-np.pi, np.pi),
                                speed=rng.uniform(0.0, self.max_speed_mps), length=rng.uniform(4.0, 5.0),
                                width=rng.uniform(1.7, 2.0), object_id=1)
            box = (car.x, car.y, car.heading, car.length, car.width)
            if point_box_distance((0.0, 0.0), box) >= self.min_clearance_m:
                return car


POSE_FRAMES_PER_RUN = 40
POSE_CATALOGUES = {c.name: c for c in (
    PoseCatalogue("random-poses", (4.0, 19.0), 0.9, 8.0, 0.0, 17),  # +-52 deg of boresight
    # the near field: centres 2-7 m out to +-80 deg, so cars beside the sensor, half out of view, as the
    # evasive turns bring them (where most near-field heading error of the catalogue-trained weights lies)
    PoseCatalogue("random-poses-near", (2.0, 7.0), 1.4, 8.0, 0.5, 18),
    # the edge of the RDL's +-60 deg view, 6-20 m out: centres at 48-72 deg, cars partly in view, as a
    # crossing car enters it (the catalogue-trained weights missed most of those frames)
    PoseCatalogue("random-poses-edge", (6.0, 20.0), 1.25, 8.0, 0.5, 19, min_azimuth_rad=0.84),
)}
RANDOM_POSES, RANDOM_POSES_NEAR, RANDOM_POSES_EDGE = POSE_CATALOGUES


def catalogue_names() -> list[str]:
    return list(CATALOGUES)


def get_catalogue(name: str) -> Catalogue:
    if not isinstance(name, str) or name not in CATALOGUES:
        hint = f" ({name!r} is recorded directly, not an env catalogue)" if name in POSE_CATALOGUES else ""
        raise ValueError(f"unknown catalogue {name!r}; known: {catalogue_names()}{hint}")
    return CATALOGUES[name]


def default_sensor(catalog: str) -> str:
    """The sensor set-up `catalog` mirrors (the CLI's default): `Catalogue.sensor`, "rdl" for the pose catalogues."""
    return "rdl" if catalog in POSE_CATALOGUES else get_catalogue(catalog).sensor


def _check_catalogue(name: str) -> None:
    if name not in POSE_CATALOGUES:
        get_catalogue(name)


def _random_pose_raw(index: int, sensor: str, fidelity: str, seed: int, poses: PoseCatalogue) -> _RawRun:
    """Run `index` of the pose catalogue `poses`: `POSE_FRAMES_PER_RUN` frames, each one car at a pose drawn
    as `PoseCatalogue` says; truth valid where the car has a detection. Run seed `seed + index` fixes poses
    and radar."""
    run_seed = seed + index
    rng = np.random.default_rng([run_seed, poses.salt])
    set_up = get_sensor(sensor)
    sim = RadarSimulator(set_up, fidelity, seed=run_seed)
    frames, states = [], []
    for k in range(POSE_FRAMES_PER_RUN):
        car = poses.draw(rng)
        pc = sim.scan([car], t=k * set_up.cycle_time_s)
        frames.append(pc)
        states.append(VehicleState(car.x, car.y, car.heading, car.speed, car.length, car.width, object_id=1)
                      if np.any(pc.object_id == 1) else None)
    scenario = {"poses": "random", "range_m": list(poses.range_m), "azimuth_deg": float(np.degrees(poses.azimuth_rad)),
                "min_azimuth_deg": float(np.degrees(poses.min_azimuth_rad)), "max_speed_mps": poses.max_speed_mps,
                "min_clearance_m": poses.min_clearance_m, "ego_speed_kmh": 0.0}
    return _RawRun.of(index, poses.name, run_seed, scenario, frames, states, np.zeros((len(frames), 3)))


def _check_int(name: str, value: Any, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _check_sensor_fidelity(sensor: Any, fidelity: Any) -> None:
    if sensor not in SENSORS:
        raise ValueError(f"sensor must be one of {list(SENSORS)}, got {sensor!r}")
    if fidelity not in FIDELITIES:
        raise ValueError(f"fidelity must be one of {list(FIDELITIES)}, got {fidelity!r}")


def catalogue_entry(catalog: str, index: int, seed: int = 0) -> tuple[str, dict[str, Any], int]:
    """(env id, scenario dict of explicit values, run seed = seed + index) of run `index`."""
    cat = get_catalogue(catalog)
    index = _check_int("index", index, 0)
    seed = _check_int("seed", seed, 0)
    _, variant = cat.variant(index)
    return variant.env_id, dict(variant.scenario), seed + index


# --- one run -------------------------------------------------------------------------------

@dataclass
class _RawRun:
    """A run as plain arrays (PointCloud does not pickle): what a worker sends back."""

    run_id: int
    family: str
    seed: int
    scenario: dict[str, Any]
    frame_time: np.ndarray
    frame_offset: np.ndarray
    detections: np.ndarray
    truth: np.ndarray
    truth_valid: np.ndarray
    ego_motion: np.ndarray

    @classmethod
    def of(cls, run_id: int, family: str, seed: int, scenario: dict[str, Any], frames: list[PointCloud],
           states: list[VehicleState | None], ego_motion: np.ndarray) -> _RawRun:
        """The raw run of `frames` with the target state (or None) of each."""
        truth, valid = truth_from_states(states)
        offsets = np.zeros(len(frames) + 1, dtype=np.int64)
        np.cumsum([len(f) for f in frames], out=offsets[1:])
        detections = np.concatenate([f.data for f in frames]) if frames else np.zeros(0, dtype=POINT_DTYPE)
        return cls(run_id, family, seed, scenario, np.array([f.t for f in frames], dtype=np.float64), offsets,
                   detections, truth, valid, ego_motion)

    def to_run(self, split: str) -> Run:
        o = self.frame_offset
        frames = [PointCloud(self.detections[o[i]:o[i + 1]], t) for i, t in enumerate(self.frame_time)]
        return Run(self.run_id, self.family, self.seed, self.scenario, split, self.frame_time, frames,
                   self.truth, self.truth_valid, self.ego_motion)


def _record_raw(catalog: str, index: int, sensor: str, fidelity: str, seed: int) -> _RawRun:
    if catalog in POSE_CATALOGUES:
        return _random_pose_raw(index, sensor, fidelity, seed, POSE_CATALOGUES[catalog])
    env_id, scenario, run_seed = catalogue_entry(catalog, index, seed)
    config = {"sensor": sensor, "fidelity": fidelity, "observation": {"type": "pointcloud"}, "scenario": scenario}
    env = gym.make(env_id, config=config)
    try:
        base = env.unwrapped
        set_up = base._settings.sensor
        frames: list[PointCloud] = []
        states = []
        ego_motion: list[tuple[float, float, float]] = []

        def capture() -> None:
            frames.append(base.pointcloud)
            ego_motion.append(base.ego_motion())
            world = base.world
            visible = world.visible_fraction(set_up, world.target) > 0.0
            target = next((st for st, _ in base._scene_truth() if st.object_id == 1), None)
            states.append(target if visible else None)

        with threadpool_limits(limits=1, user_api="blas"):
            _, info = env.reset(seed=run_seed)
            capture()
            done = False
            while not done:
                _, _, terminated, truncated, info = env.step(0)
                capture()
                done = terminated or truncated
    finally:
        env.close()
    return _RawRun.of(index, str(info["family"]), run_seed, dict(info["scenario"]), frames, states,
                      np.array(ego_motion, dtype=np.float64).reshape(-1, 3))


def record_run(catalog: str, index: int, sensor: str, fidelity: str, seed: int = 0, split: str = "train") -> Run:
    """Record run `index` of `catalog` (run seed `seed + index`) with action 0 (idle) until done.

    One frame per radar cycle, the reset frame included: the radar PointCloud (fusion
    frame, t = env time) and the target truth in the sensor frame; truth is not valid
    where the target is outside the set-up's view (visible_fraction == 0); the ego motion
    per frame (`Run.ego_motion`, the env's `ego_motion()`). `split` is only a label here;
    `record` assigns the real split.
    """
    _check_catalogue(catalog)
    _check_sensor_fidelity(sensor, fidelity)
    return _record_raw(catalog, _check_int("index", index, 0), sensor, fidelity, _check_int("seed", seed, 0)
                       ).to_run(split)


def _task(args: tuple[str, int, str, str, int]) -> _RawRun:
    return _record_raw(*args)


# --- many runs -----------------------------------------------------------------------------

def _raw_runs(catalog: str, sensor: str, fidelity: str, runs: int, seed: int, workers: int) -> Iterator[_RawRun]:
    """The runs in index order, computed on `workers` spawned processes (in-process for 1)."""
    return ordered_map(_task, [(catalog, i, sensor, fidelity, seed) for i in range(runs)], workers)


def record(
    catalog: str,
    sensor: str,
    fidelity: str,
    runs: int,
    out: str | os.PathLike[str],
    seed: int = 0,
    workers: int = 2,
    progress: bool = True,
) -> Path:
    """Record `runs` runs of `catalog` into the HDF5 dataset `out` (written atomically); returns its path.

    Run i is `catalogue_entry(catalog, i, seed)` (for a pose catalogue: `_random_pose_raw` with run
    seed `seed + i`); runs are assigned to train / test by
    `split_runs(range(runs), 0.3, seed)`. The same arguments give a bit-identical dataset
    for any `workers`. Missing parent directories of `out` are created.
    """
    _check_catalogue(catalog)
    _check_sensor_fidelity(sensor, fidelity)
    runs = _check_int("runs", runs, 1)
    workers = _check_int("workers", workers, 1)
    seed = _check_int("seed", seed, 0)
    if not isinstance(out, (str, os.PathLike)) or not os.fspath(out):
        raise ValueError(f"out must be a file path, got {out!r}")
    path = Path(out)
    if path.is_dir():
        raise ValueError(f"out must be a file path, got the directory {os.fspath(out)!r}")
    path.parent.mkdir(parents=True, exist_ok=True)
    splits = split_runs(range(runs), TEST_FRACTION, seed)
    workers = min(workers, runs)

    def stream() -> Iterator[Run]:
        with tqdm(total=runs, desc=f"record {catalog}/{sensor}/{fidelity}", unit="run", disable=not progress) as bar:
            for raw in _raw_runs(catalog, sensor, fidelity, runs, seed, workers):
                bar.update(1)
                yield raw.to_run(splits[raw.run_id])

    write_runs(path, stream(), sensor, fidelity)
    return path


def dataset_summary(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Counts of a dataset file, read run by run: runs, frames, detections, splits, families."""
    info = open_info(path)
    n_runs = n_frames = n_det = n_valid = 0
    splits = {"train": 0, "test": 0}
    families: dict[str, int] = {}
    for run in iter_runs(path):
        n_runs += 1
        n_frames += run.n_frames
        n_det += sum(len(f) for f in run.frames)
        n_valid += int(run.truth_valid.sum())
        splits[run.split] += 1
        families[run.family] = families.get(run.family, 0) + 1
    return {
        "path": os.fspath(path),
        "sensor": info["sensor"],
        "fidelity": info["fidelity"],
        "runs": n_runs,
        "frames": n_frames,
        "detections": n_det,
        "detections_per_frame": n_det / n_frames if n_frames else 0.0,
        "frames_with_truth": n_valid,
        "train": splits["train"],
        "test": splits["test"],
        "families": dict(sorted(families.items())),
    }

