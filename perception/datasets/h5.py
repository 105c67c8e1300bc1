"""Recorded runs of radar frames in HDF5 (h5py): format "precrash-radar-runs", version 2.

A file holds whole runs (episodes). Layout::

    /                         attrs: format        = "precrash-radar-runs"
                                     format_version = 2 (1 is read too)
                                     sensor         = sensor name ("rdl", "srr", ...)
                                     sensor_json    = json of dataclasses.asdict(sensor)
                                     fidelity       = radar fidelity ("signal", "detection", ...)
                                     created_by     = precrash package version, or "unknown"
    /runs/<run_id:06d>        attrs: family, seed (int), scenario_json (json of the
                                     scenario parameter dict), split ("train" | "test")
        frame_time   (n_frames,)     float64, s
        frame_offset (n_frames + 1,) int64, CSR offsets: frame i is
                                     detections[frame_offset[i]:frame_offset[i + 1]]
        detections   (n_detections,) POINT_DTYPE, all frames concatenated,
                                     gzip level 4, chunked
        truth        (n_frames,)     TRUTH_DTYPE: x, y, heading, speed, length, width
                                     (float64, SI) of the target box centre in the sensor
                                     frame; NaN where not valid
        truth_valid  (n_frames,)     bool, False where there is no target truth
        ego_motion   (n_frames, 3)   float64, optional (version 2): the ego's vx, vy (m/s)
                                     and yaw rate (rad/s) in its own frame at each frame, as
                                     the env's perceivers get them; absent: unknown (Run.
                                     ego_motion None), e.g. every version-1 file

Writing is atomic (`perception.atomic.atomic_path`: temporary file in the target directory, fsync,
`os.replace`): a failure leaves no partial file and an existing target untouched. Reading a file that is
not HDF5, is truncated, or carries another format or a newer version raises
`DatasetError` (a `ValueError`) naming the path and the problem.

The scenario dict goes through JSON: numpy scalars and arrays are stored as Python
numbers and lists, tuples come back as lists.
"""

from __future__ import annotations

import dataclasses
import json
import numbers
import os
from dataclasses import dataclass
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping, Sequence

import h5py
import numpy as np

from perception.atomic import atomic_path
from perception.sensors import FIDELITIES, SENSORS, RadarSensor, get_sensor
from perception.types import POINT_DTYPE, PointCloud, VehicleState

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "SPLITS",
    "TRUTH_DTYPE",
    "DatasetError",
    "Run",
    "iter_runs",
    "open_info",
    "read_runs",
    "split_runs",
    "truth_from_states",
    "write_runs",
]

FORMAT = "precrash-radar-runs"
FORMAT_VERSION = 2  # 2: optional per-run ego_motion
SPLITS = ("train", "test")
DETECTIONS_GZIP_LEVEL = 4
_CHUNK_ROWS = 16384  # ~1 MB of POINT_DTYPE rows per chunk at most

TRUTH_DTYPE = np.dtype(
    [
        ("x", np.float64),  # m, sensor frame, box centre
        ("y", np.float64),  # m
        ("heading", np.float64),  # rad
        ("speed", np.float64),  # m/s
        ("length", np.float64),  # m
        ("width", np.float64),  # m
    ]
)

# What h5py raises when the HDF5 library fails on a damaged file: OSError (unreadable,
# truncated), KeyError (an object header that cannot be opened), RuntimeError (a link or
# attribute table that cannot be walked). Names are checked before lookup, so a KeyError
# here always comes from the library.
_H5_ERRORS = (OSError, KeyError, RuntimeError)

_ROOT_ATTRS = ("format", "format_version", "sensor", "sensor_json", "fidelity", "created_by")
_RUN_ATTRS = ("family", "seed", "scenario_json", "split")
_RUN_DATASETS = ("frame_time", "frame_offset", "detections", "truth", "truth_valid")


class DatasetError(ValueError):
    """A dataset file is unreadable, truncated, of another format or of a newer version."""


@dataclass(eq=False)
class Run:
    """One recorded run (episode): its frames, target truth per frame and provenance.

    `frames[i].t == frame_time[i]`; `truth` has dtype `TRUTH_DTYPE`, shape (n_frames,);
    `truth_valid` is a bool array, shape (n_frames,). `ego_motion` (n_frames, 3): the ego's
    vx, vy m/s and yaw rate rad/s in its own frame per frame, or None where unknown.
    """

    run_id: int
    family: str
    seed: int
    scenario: dict[str, Any]
    split: str
    frame_time: np.ndarray
    frames: list[PointCloud]
    truth: np.ndarray
    truth_valid: np.ndarray
    ego_motion: np.ndarray | None = None

    @property
    def n_frames(self) -> int:
        return len(self.frames)


def truth_from_states(states: Sequence[VehicleState | None]) -> tuple[np.ndarray, np.ndarray]:
    """(truth, truth_valid) arrays from one target state (sensor frame) or None per frame."""
    truth = np.full(len(states), np.nan, dtype=TRUTH_DTYPE)
    valid = np.zeros(len(states), dtype=bool)
    for i, state in enumerate(states):
        if state is not None:
            truth[i] = tuple(state.as_dict()[name] for name in TRUTH_DTYPE.names)
            valid[i] = True
    return truth, valid


def _package_version() -> str:
    try:
        return version("precrash")
    except PackageNotFoundError:
        return "unknown"


def _json_default(value: object) -> object:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


# --- writing -----------------------------------------------------------------------------

def _check_ego_motion(ego: Any, n: int, where: str, error: type[ValueError] = ValueError) -> np.ndarray | None:
    if ego is None:
        return None
    arr = np.asarray(ego, dtype=np.float64)
    if arr.shape != (n, 3):
        raise error(f"{where}: ego_motion must be None or an (n_frames, 3) = ({n}, 3) array of vx, vy m/s "
                    f"and yaw rate rad/s, got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise error(f"{where}: ego_motion holds non-finite values (rows {np.flatnonzero(~np.isfinite(arr).all(1))[:5].tolist()})")
    return arr


def _validate_run(run: Run) -> tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                     np.ndarray | None]:
    """Check one run; return (run_id, frame_time, frame_offset, detections, truth, truth_valid, ego_motion)."""
    if not isinstance(run, Run):
        raise TypeError(f"runs must yield perception.datasets.Run objects, got {type(run).__name__}")
    if isinstance(run.run_id, bool) or not isinstance(run.run_id, numbers.Integral) or run.run_id < 0:
        raise ValueError(f"run_id must be an integer >= 0, got {run.run_id!r}")
    run_id = int(run.run_id)
    where = f"run {run_id}"
    if not isinstance(run.family, str) or not run.family:
        raise ValueError(f"{where}: family must be a non-empty string, got {run.family!r}")
    if isinstance(run.seed, bool) or not isinstance(run.seed, numbers.Integral):
        raise ValueError(f"{where}: seed must be an integer, got {run.seed!r}")
    if not isinstance(run.scenario, Mapping):
        raise ValueError(f"{where}: scenario must be a dict of parameters, got {type(run.scenario).__name__}")
    if run.split not in SPLITS:
        raise ValueError(f"{where}: split must be one of {SPLITS}, got {run.split!r}")
    frames = list(run.frames)
    n = len(frames)
    bad = [i for i, f in enumerate(frames) if not isinstance(f, PointCloud)]
    if bad:
        raise ValueError(f"{where}: frames must be PointClouds; frame {bad[0]} is {type(frames[bad[0]]).__name__}")
    frame_time = np.asarray(run.frame_time, dtype=np.float64)
    if frame_time.shape != (n,):
        raise ValueError(f"{where}: frame_time must have shape ({n},) (one per frame), got {frame_time.shape}")
    if not np.all(np.isfinite(frame_time)) or np.any(np.diff(frame_time) <= 0):
        raise ValueError(f"{where}: frame_time must be finite and strictly increasing")
    t_frames = np.array([f.t for f in frames], dtype=np.float64)
    mismatch = np.flatnonzero(t_frames != frame_time)
    if mismatch.size:
        i = int(mismatch[0])
        raise ValueError(f"{where}: frames[{i}].t = {t_frames[i]} differs from frame_time[{i}] = {frame_time[i]}")
    truth = np.asarray(run.truth)
    if truth.dtype != TRUTH_DTYPE:
        if truth.dtype.names is None or set(TRUTH_DTYPE.names) - set(truth.dtype.names):
            raise ValueError(f"{where}: truth must be a structured array with fields {list(TRUTH_DTYPE.names)}")
        converted = np.empty(truth.shape, dtype=TRUTH_DTYPE)
        for name in TRUTH_DTYPE.names:
            converted[name] = truth[name]
        truth = converted
    if truth.shape != (n,):
        raise ValueError(f"{where}: truth must have shape ({n},) (one per frame), got {truth.shape}")
    truth_valid = np.asarray(run.truth_valid)
    if truth_valid.shape != (n,) or truth_valid.dtype != np.bool_:
        raise ValueError(
            f"{where}: truth_valid must be a bool array of shape ({n},), got {truth_valid.dtype} {truth_valid.shape}"
        )
    sizes = np.array([len(f) for f in frames], dtype=np.int64)
    frame_offset = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(sizes, out=frame_offset[1:])
    detections = np.concatenate([f.data for f in frames]) if n else np.zeros(0, dtype=POINT_DTYPE)
    ego_motion = _check_ego_motion(run.ego_motion, n, where)
    return run_id, frame_time, frame_offset, detections, truth, truth_valid, ego_motion


def _write_run(runs_group: h5py.Group, run: Run) -> int:
    run_id, frame_time, frame_offset, detections, truth, truth_valid, ego_motion = _validate_run(run)
    name = f"{run_id:06d}"
    if name in runs_group:
        raise ValueError(f"duplicate run_id {run_id}")
    scenario_json = json.dumps(dict(run.scenario), sort_keys=True, default=_json_default)
    g = runs_group.create_group(name)
    g.attrs["family"] = run.family
    g.attrs["seed"] = np.int64(run.seed)
    g.attrs["scenario_json"] = scenario_json
    g.attrs["split"] = run.split
    g.create_dataset("frame_time", data=frame_time)
    g.create_dataset("frame_offset", data=frame_offset)
    chunk = (max(1, min(detections.shape[0], _CHUNK_ROWS)),)
    g.create_dataset(
        "detections",
        data=detections,
        maxshape=(None,),  # lets an empty run have a chunk shape on every h5py version
        chunks=chunk,
        compression="gzip",
        compression_opts=DETECTIONS_GZIP_LEVEL,
    )
    g.create_dataset("truth", data=truth)
    g.create_dataset("truth_valid", data=truth_valid)
    if ego_motion is not None:
        g.create_dataset("ego_motion", data=ego_motion)
    return run_id


def write_runs(
    path: str | os.PathLike[str],
    runs: Iterable[Run],
    sensor: RadarSensor | str,
    fidelity: str,
) -> int:
    """Write `runs` to `path` atomically; returns the number of runs written.

    `sensor` is a `RadarSensor` or a preset name (`get_sensor`). Runs are validated as
    they come (unique run ids, consistent shapes); any exception, including one raised by
    the `runs` iterable, removes the temporary file and leaves `path` as it was.
    """
    if isinstance(sensor, str):
        sensor = get_sensor(sensor)
    if not isinstance(sensor, RadarSensor):
        raise ValueError(f"sensor must be a RadarSensor or a preset name, got {type(sensor).__name__}")
    if sensor.name not in SENSORS:  # readers rebuild the sensor from its name
        raise ValueError(f"sensor {sensor.name!r} is not one of the known sensors {sorted(SENSORS)}")
    if fidelity not in FIDELITIES:
        raise ValueError(f"fidelity must be one of {list(FIDELITIES)}, got {fidelity!r}")
    target = Path(path)
    count = 0
    with atomic_path(target) as tmp, h5py.File(tmp, "w") as f:
        f.attrs["format"] = FORMAT
        f.attrs["format_version"] = np.int64(FORMAT_VERSION)
        f.attrs["sensor"] = sensor.name
        f.attrs["sensor_json"] = json.dumps(dataclasses.asdict(sensor), sort_keys=True)
        f.attrs["fidelity"] = fidelity
        f.attrs["created_by"] = _package_version()
        runs_group = f.create_group("runs")
        for run in runs:
            _write_run(runs_group, run)
            count += 1
    return count


# --- reading -----------------------------------------------------------------------------

def _open(path: str | os.PathLike[str]) -> h5py.File:
    try:
        return h5py.File(path, "r")
    except FileNotFoundError:
        raise
    except OSError as exc:
        raise DatasetError(f"{os.fspath(path)}: not a readable HDF5 file (truncated or not HDF5?): {exc}") from exc


def _attr_str(attrs: h5py.AttributeManager, key: str, where: str) -> str:
    value = attrs[key]
    if isinstance(value, bytes):
        value = value.decode("utf-8")
    if not isinstance(value, str):
        raise DatasetError(f"{where}: attribute {key!r} must be a string, got {type(value).__name__}")
    return value


def _attr_int(attrs: h5py.AttributeManager, key: str, where: str) -> int:
    value = attrs[key]
    if isinstance(value, np.ndarray) and value.shape == ():
        value = value[()]
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (numbers.Integral, np.integer)):
        raise DatasetError(f"{where}: attribute {key!r} must be an integer, got {value!r}")
    return int(value)


def _check_header(f: h5py.File, path: str) -> dict[str, Any]:
    missing = [k for k in _ROOT_ATTRS if k not in f.attrs]
    if "format" in missing:
        raise DatasetError(f"{path}: no 'format' attribute; not a {FORMAT!r} file")
    fmt = _attr_str(f.attrs, "format", path)
    if fmt != FORMAT:
        raise DatasetError(f"{path}: format is {fmt!r}, expected {FORMAT!r}")
    if "format_version" in missing:
        raise DatasetError(f"{path}: no 'format_version' attribute")
    file_version = _attr_int(f.attrs, "format_version", path)
    if file_version > FORMAT_VERSION:
        raise DatasetError(
            f"{path}: format_version {file_version} is newer than this reader ({FORMAT_VERSION}); upgrade precrash"
        )
    if file_version < 1:
        raise DatasetError(f"{path}: invalid format_version {file_version}")
    if missing:
        raise DatasetError(f"{path}: missing root attributes {missing}")
    if "runs" not in f or not isinstance(f["runs"], h5py.Group):
        raise DatasetError(f"{path}: no 'runs' group")
    sensor, fidelity = _attr_str(f.attrs, "sensor", path), _attr_str(f.attrs, "fidelity", path)
    if sensor not in SENSORS:
        raise DatasetError(f"{path}: sensor {sensor!r} is not one of the known sensors {sorted(SENSORS)}")
    if fidelity not in FIDELITIES:
        raise DatasetError(f"{path}: fidelity {fidelity!r} is not one of {list(FIDELITIES)}")
    return {
        "format": fmt,
        "format_version": file_version,
        "sensor": _attr_str(f.attrs, "sensor", path),
        "sensor_json": _attr_str(f.attrs, "sensor_json", path),
        "fidelity": _attr_str(f.attrs, "fidelity", path),
        "created_by": _attr_str(f.attrs, "created_by", path),
    }


def _check_split(split: str | None) -> None:
    if split is not None and split not in SPLITS:
        raise ValueError(f"split must be None or one of {SPLITS}, got {split!r}")


def _run_names(runs_group: h5py.Group, path: str) -> list[tuple[int, str]]:
    names = []
    for name in runs_group:
        if not name.isdigit():
            raise DatasetError(f"{path}: unexpected entry 'runs/{name}' (run groups are named by their id)")
        names.append((int(name), name))
    return sorted(names)


def _to_point_dtype(arr: np.ndarray, where: str) -> np.ndarray:
    if arr.dtype == POINT_DTYPE:
        return arr
    names = arr.dtype.names or ()
    missing = [n for n in POINT_DTYPE.names if n not in names]
    if missing:
        raise DatasetError(f"{where}: detections lack fields {missing}")
    out = np.empty(arr.shape, dtype=POINT_DTYPE)
    for n in POINT_DTYPE.names:
        out[n] = arr[n]
    return out


def _read_run(g: h5py.Group, run_id: int, where: str, split: str) -> Run:
    missing = [k for k in _RUN_DATASETS if k not in g]
    if missing:
        raise DatasetError(f"{where}: missing datasets {missing}")
    frame_time = np.asarray(g["frame_time"][()], dtype=np.float64)
    offsets = np.asarray(g["frame_offset"][()], dtype=np.int64)
    detections = _to_point_dtype(g["detections"][()], where)
    truth = g["truth"][()]
    truth_valid = np.asarray(g["truth_valid"][()])
    n = frame_time.shape[0]
    if frame_time.ndim != 1 or offsets.shape != (n + 1,):
        raise DatasetError(f"{where}: frame_offset has shape {offsets.shape}, expected ({n + 1},)")
    if not np.all(np.isfinite(frame_time)) or np.any(np.diff(frame_time) <= 0):
        raise DatasetError(f"{where}: frame_time must be finite and strictly increasing")
    if offsets[0] != 0 or offsets[-1] != detections.shape[0] or np.any(np.diff(offsets) < 0):
        raise DatasetError(f"{where}: frame_offset is not a valid CSR index into {detections.shape[0]} detections")
    if truth.shape != (n,) or truth_valid.shape != (n,):
        raise DatasetError(f"{where}: truth / truth_valid must have shape ({n},)")
    if truth.dtype != TRUTH_DTYPE:
        names = truth.dtype.names or ()
        lacking = [k for k in TRUTH_DTYPE.names if k not in names]
        if lacking:
            raise DatasetError(f"{where}: truth lacks fields {lacking}")
        converted = np.empty(n, dtype=TRUTH_DTYPE)
        for k in TRUTH_DTYPE.names:
            converted[k] = truth[k]
        truth = converted
    ego_motion = _check_ego_motion(g["ego_motion"][()], n, where, DatasetError) if "ego_motion" in g else None
    try:
        scenario = json.loads(_attr_str(g.attrs, "scenario_json", where))
    except json.JSONDecodeError as exc:
        raise DatasetError(f"{where}: scenario_json is not valid JSON: {exc}") from exc
    if not isinstance(scenario, dict):
        raise DatasetError(f"{where}: scenario_json must hold a JSON object")
    detections.flags.writeable = False  # frames are read-only views, no copy per frame
    frames = [PointCloud(detections[offsets[i] : offsets[i + 1]], frame_time[i]) for i in range(n)]
    return Run(
        run_id=run_id,
        family=_attr_str(g.attrs, "family", where),
        seed=_attr_int(g.attrs, "seed", where),
        scenario=scenario,
        split=split,
        frame_time=frame_time,
        frames=frames,
        truth=truth,
        truth_valid=truth_valid.astype(bool, copy=False),
        ego_motion=ego_motion,
    )


def _generate(path: str | os.PathLike[str], split: str | None) -> Iterator[Run]:
    spath = os.fspath(path)
    with _open(path) as f:
        try:
            _check_header(f, spath)
            runs_group = f["runs"]
            for run_id, name in _run_names(runs_group, spath):
                g = runs_group[name]
                where = f"{spath}: run {run_id}"
                if not isinstance(g, h5py.Group):
                    raise DatasetError(f"{where}: 'runs/{name}' is not a group")
                missing = [k for k in _RUN_ATTRS if k not in g.attrs]
                if missing:
                    raise DatasetError(f"{where}: missing attributes {missing}")
                run_split = _attr_str(g.attrs, "split", where)
                if run_split not in SPLITS:
                    raise DatasetError(f"{where}: split is {run_split!r}, expected one of {SPLITS}")
                if split is not None and run_split != split:
                    continue
                yield _read_run(g, run_id, where, run_split)
        except _H5_ERRORS as exc:
            raise DatasetError(f"{spath}: corrupt or truncated dataset: {exc}") from exc


def iter_runs(path: str | os.PathLike[str], split: str | None = None) -> Iterator[Run]:
    """Yield the runs of `path` in run_id order, only those of `split` when given.

    The header is checked now (bad files raise `DatasetError` at the call); the runs
    are read one at a time as the iterator advances.
    """
    _check_split(split)
    open_info(path)
    return _generate(path, split)


def read_runs(path: str | os.PathLike[str], split: str | None = None) -> list[Run]:
    """All runs of `path` (of `split` when given), in run_id order."""
    _check_split(split)
    return list(_generate(path, split))


def open_info(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The root attributes of a dataset file (format, format_version, sensor, ...), checked."""
    spath = os.fspath(path)
    with _open(path) as f:
        try:
            return _check_header(f, spath)
        except _H5_ERRORS as exc:
            raise DatasetError(f"{spath}: corrupt or truncated dataset: {exc}") from exc


# --- splitting ---------------------------------------------------------------------------

def split_runs(run_ids: Iterable[int], test_fraction: float = 0.3, seed: int = 0) -> dict[int, str]:
    """Assign whole runs to "train" / "test": exactly round(test_fraction * n) test runs.

    Deterministic: the ids are sorted, permuted by `numpy.random.default_rng(seed)`, and
    the first round(test_fraction * n) (Python rounding, half to even) become "test". The
    result depends on the set of ids and the seed, not on their order. Returns a dict in
    ascending id order.
    """
    ids = [int(i) for i in run_ids]
    if len(set(ids)) != len(ids):
        raise ValueError("run_ids must be unique")
    if not isinstance(test_fraction, numbers.Real) or not 0.0 <= float(test_fraction) <= 1.0:
        raise ValueError(f"test_fraction must be in [0, 1], got {test_fraction!r}")
    ids.sort()
    n_test = round(float(test_fraction) * len(ids))
    order = np.random.default_rng(seed).permutation(len(ids))
    test = {ids[i] for i in order[:n_test]}
    return {i: ("test" if i in test else "train") for i in ids}
