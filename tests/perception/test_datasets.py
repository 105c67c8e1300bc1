"""The HDF5 run format: round trip, atomic writes, bad files, splits."""

import json
import os

import h5py
import numpy as np
import pytest

from perception.datasets import (
    FORMAT,
    FORMAT_VERSION,
    TRUTH_DTYPE,
    DatasetError,
    Run,
    iter_runs,
    open_info,
    read_runs,
    split_runs,
    truth_from_states,
    write_runs,
)
from perception.sensors import RDL, SRR
from perception.types import POINT_DTYPE, Part, PointCloud, VehicleState


def random_frame(rng: np.random.Generator, n: int, t: float) -> PointCloud:
    data = np.zeros(n, dtype=POINT_DTYPE)
    for name in ("x", "y", "range", "azimuth", "doppler", "rcs", "snr"):
        data[name] = rng.normal(size=n)
    data["object_id"] = rng.integers(-1, 3, size=n)
    data["part"] = rng.integers(int(Part.UNKNOWN), int(Part.CLUTTER) + 1, size=n)
    data["wheel_index"] = rng.integers(-1, 4, size=n)
    return PointCloud(data, t)


def make_run(run_id: int, sizes: list[int], split: str = "train", seed: int = 0) -> Run:
    rng = np.random.default_rng(run_id)
    dt = 0.05
    frame_time = np.arange(len(sizes)) * dt
    frames = [random_frame(rng, n, t) for n, t in zip(sizes, frame_time)]
    states = [
        None if i % 3 == 2 else VehicleState(x=10.0 - i, y=0.5, heading=3.1, speed=8.0, length=4.5, width=1.8)
        for i in range(len(sizes))
    ]
    truth, valid = truth_from_states(states)
    return Run(
        run_id=run_id,
        family="overlap",
        seed=seed + run_id,
        scenario={"ego_speed": 13.9, "overlap": 0.5, "name": "S1", "lanes": [1, 2], "n": np.int64(3)},
        split=split,
        frame_time=frame_time,
        frames=frames,
        truth=truth,
        truth_valid=valid,
    )


def assert_runs_equal(a: Run, b: Run) -> None:
    assert (a.run_id, a.family, a.seed, a.split) == (b.run_id, b.family, b.seed, b.split)
    assert len(a.frames) == len(b.frames)
    np.testing.assert_array_equal(a.frame_time, b.frame_time)
    for fa, fb in zip(a.frames, b.frames):
        assert fb.data.dtype == POINT_DTYPE
        assert fa.data.tobytes() == fb.data.tobytes()  # bit-identical, labels included
        assert fa.t == fb.t
    assert b.truth.dtype == TRUTH_DTYPE
    assert a.truth.tobytes() == b.truth.tobytes()
    np.testing.assert_array_equal(a.truth_valid, b.truth_valid)
    if a.ego_motion is None:
        assert b.ego_motion is None
    else:
        assert np.asarray(a.ego_motion, dtype=np.float64).tobytes() == b.ego_motion.tobytes()


def test_ego_motion_round_trip_and_version_1_files(tmp_path):
    path = tmp_path / "runs.h5"
    moving = make_run(0, [3, 1, 2])
    moving.ego_motion = np.array([[10.0, 0.0, 0.0], [9.5, 0.0, 0.05], [3.0, 0.2, 0.4]])
    still = make_run(1, [2, 2])  # unknown ego motion: stored as absent, read as None
    write_runs(path, [moving, still], RDL, "detection")
    back = read_runs(path)
    assert_runs_equal(moving, back[0])
    assert_runs_equal(still, back[1])
    with h5py.File(path, "a") as f:  # a version-1 file has no ego_motion datasets
        f.attrs["format_version"] = 1
        del f["runs/000000/ego_motion"]
    assert read_runs(path)[0].ego_motion is None


@pytest.mark.parametrize("ego", [np.zeros((2, 3)), np.zeros((3, 2)), np.full((3, 3), np.nan)])
def test_bad_ego_motion_is_rejected(tmp_path, ego):
    run = make_run(0, [1, 1, 1])
    run.ego_motion = ego
    with pytest.raises(ValueError, match="ego_motion"):
        write_runs(tmp_path / "x.h5", [run], RDL, "detection")
    assert not (tmp_path / "x.h5").exists()


def test_round_trip(tmp_path):
    path = tmp_path / "runs.h5"
    runs = [make_run(0, [5, 0, 7, 3], "train"), make_run(1, [2, 2], "test"), make_run(2, [], "train")]
    assert write_runs(path, runs, RDL, "detection") == 3
    back = read_runs(path)
    assert [r.run_id for r in back] == [0, 1, 2]
    for a, b in zip(runs, back):
        assert_runs_equal(a, b)
    # JSON: numpy scalars become Python numbers, values are kept.
    assert back[0].scenario == {"ego_speed": 13.9, "overlap": 0.5, "name": "S1", "lanes": [1, 2], "n": 3}
    # Frames read back are read-only PointClouds.
    with pytest.raises(ValueError):
        back[0].frames[0].data["x"][0] = 1.0


def test_empty_frames_and_zero_frame_run(tmp_path):
    path = tmp_path / "runs.h5"
    runs = [make_run(3, [0, 0, 4, 0]), make_run(4, []), make_run(5, [0])]
    write_runs(path, runs, SRR, "signal")
    back = read_runs(path)
    assert [len(f) for f in back[0].frames] == [0, 0, 4, 0]
    assert back[1].frames == [] and back[1].frame_time.shape == (0,) and back[1].truth.shape == (0,)
    assert [len(f) for f in back[2].frames] == [0]
    for a, b in zip(runs, back):
        assert_runs_equal(a, b)


def test_truth_invalid_frames_are_nan():
    run = make_run(0, [1, 1, 1])
    assert list(run.truth_valid) == [True, True, False]
    assert np.isnan(run.truth["x"][2]) and run.truth["x"][0] == 10.0


def test_layout_and_info(tmp_path):
    path = tmp_path / "runs.h5"
    write_runs(path, [make_run(7, [3])], "srr", "detection")
    info = open_info(path)
    assert info["format"] == FORMAT and info["format_version"] == FORMAT_VERSION
    assert info["sensor"] == "srr" and info["fidelity"] == "detection"
    assert json.loads(info["sensor_json"])["name"] == "srr"
    assert isinstance(info["created_by"], str) and info["created_by"]
    with h5py.File(path, "r") as f:
        g = f["runs/000007"]
        assert g["detections"].compression == "gzip" and g["detections"].compression_opts == 4
        assert g["frame_offset"][()].tolist() == [0, 3]
        assert g.attrs["split"] == "train"


def test_iter_runs_and_split_filter(tmp_path):
    path = tmp_path / "runs.h5"
    splits = split_runs(range(10), test_fraction=0.3, seed=1)
    write_runs(path, (make_run(i, [2, 1], s) for i, s in splits.items()), RDL, "detection")
    test_ids = sorted(i for i, s in splits.items() if s == "test")
    assert [r.run_id for r in read_runs(path, split="test")] == test_ids
    assert [r.run_id for r in iter_runs(path, split="train")] == sorted(set(range(10)) - set(test_ids))
    assert all(r.split == "test" for r in read_runs(path, "test"))
    with pytest.raises(ValueError, match="split"):
        read_runs(path, split="val")


def test_atomic_write_when_iterable_raises(tmp_path):
    path = tmp_path / "runs.h5"

    def failing():
        yield make_run(0, [3])
        raise RuntimeError("simulator crashed")

    with pytest.raises(RuntimeError, match="simulator crashed"):
        write_runs(path, failing(), RDL, "detection")
    assert list(tmp_path.iterdir()) == []

    write_runs(path, [make_run(1, [2])], RDL, "detection")
    before = path.read_bytes()
    with pytest.raises(RuntimeError):
        write_runs(path, failing(), RDL, "detection")
    assert path.read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == ["runs.h5"]


def test_invalid_runs_rejected_atomically(tmp_path):
    path = tmp_path / "runs.h5"
    with pytest.raises(ValueError, match="duplicate run_id"):
        write_runs(path, [make_run(1, [1]), make_run(1, [1])], RDL, "detection")
    bad = make_run(2, [1, 1])
    bad.frame_time = np.array([0.0])
    with pytest.raises(ValueError, match="frame_time"):
        write_runs(path, [bad], RDL, "detection")
    bad = make_run(3, [1])
    bad.split = "validation"
    with pytest.raises(ValueError, match="split"):
        write_runs(path, [bad], RDL, "detection")
    assert list(tmp_path.iterdir()) == []


def test_truncated_file(tmp_path):
    path = tmp_path / "runs.h5"
    write_runs(path, [make_run(i, [50] * 20) for i in range(4)], RDL, "detection")
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(DatasetError, match="runs.h5"):
        read_runs(path)
    with pytest.raises(DatasetError):
        open_info(path)


def test_random_bytes_file(tmp_path):
    path = tmp_path / "noise.h5"
    path.write_bytes(np.random.default_rng(0).bytes(4096))
    with pytest.raises(DatasetError, match="noise.h5"):
        read_runs(path)
    with pytest.raises(DatasetError):
        iter_runs(path)


def test_missing_file_is_file_not_found(tmp_path):
    with pytest.raises(FileNotFoundError):
        read_runs(tmp_path / "absent.h5")


def test_wrong_format_attr(tmp_path):
    path = tmp_path / "other.h5"
    with h5py.File(path, "w") as f:
        f.attrs["format"] = "someone-elses-format"
        f.attrs["format_version"] = 1
    with pytest.raises(DatasetError, match="format"):
        read_runs(path)
    with h5py.File(path, "w") as f:
        f.create_dataset("x", data=np.arange(3))
    with pytest.raises(DatasetError, match="format"):
        open_info(path)


def test_newer_version(tmp_path):
    path = tmp_path / "runs.h5"
    write_runs(path, [make_run(0, [1])], RDL, "detection")
    with h5py.File(path, "a") as f:
        f.attrs["format_version"] = FORMAT_VERSION + 1
    with pytest.raises(DatasetError, match="newer"):
        read_runs(path)
    with pytest.raises(DatasetError, match="newer"):
        iter_runs(path)


def test_split_determinism_and_fraction():
    ids = list(range(100, 120))
    a = split_runs(ids, test_fraction=0.3, seed=4)
    assert a == split_runs(list(reversed(ids)), test_fraction=0.3, seed=4)  # order does not matter
    assert list(a) == ids
    assert sum(s == "test" for s in a.values()) == round(0.3 * 20) == 6
    assert set(a.values()) == {"train", "test"}
    assert a != split_runs(ids, test_fraction=0.3, seed=5)
    for n in range(0, 12):
        s = split_runs(range(n))
        assert sum(v == "test" for v in s.values()) == round(0.3 * n)
    assert set(split_runs(range(5), test_fraction=0.0).values()) == {"train"}
    assert set(split_runs(range(5), test_fraction=1.0).values()) == {"test"}


def test_split_bad_params():
    with pytest.raises(ValueError, match="test_fraction"):
        split_runs(range(5), test_fraction=1.5)
    with pytest.raises(ValueError, match="unique"):
        split_runs([1, 1, 2])


def _run0(f):
    return f["runs"][next(iter(f["runs"]))]


@pytest.mark.parametrize("edit, match", [
    (lambda f: _run0(f)["frame_time"].__setitem__(1, np.nan), "run 0: frame_time must be finite and strictly increasing"),
    (lambda f: _run0(f)["frame_time"].__setitem__(2, 0.0), "run 0: frame_time must be finite and strictly increasing"),
    (lambda f: f.attrs.__setitem__("sensor", "lidar"), "sensor 'lidar' is not one of the known sensors"),
    (lambda f: f.attrs.__setitem__("fidelity", "perfect"), "fidelity 'perfect' is not one of"),
])
def test_files_edited_after_writing_are_refused_on_load(tmp_path, edit, match):
    import h5py

    path = tmp_path / "runs.h5"
    write_runs(path, [make_run(0, [3, 4, 5, 6])], RDL, "detection")
    with h5py.File(path, "r+") as f:
        edit(f)
    with pytest.raises(DatasetError, match=match):
        read_runs(path)


def test_writing_refuses_what_reading_would():
    bad = make_run(0, [3, 4])
    bad.frame_time = np.array([0.1, 0.1])
    bad.frames = [PointCloud(fr.data, t) for fr, t in zip(bad.frames, bad.frame_time)]
    with pytest.raises(ValueError, match="strictly increasing"):
        write_runs("/nonexistent/never.h5", [bad], RDL, "detection")
    with pytest.raises(ValueError, match="fidelity must be one of"):
        write_runs("/nonexistent/never.h5", [make_run(1, [3])], RDL, "perfect")
