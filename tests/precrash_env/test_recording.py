"""precrash_env.recording: catalogues, recording runs into HDF5 datasets, the `precrash record` CLI."""

from __future__ import annotations

import math
from collections import Counter

import gymnasium as gym
import numpy as np
import pytest

from perception.datasets.h5 import TRUTH_DTYPE, open_info, read_runs
from perception.sensors import get_sensor
from precrash_cli.main import main
from precrash_env.envs import ENV_IDS
from precrash_env.recording import (catalogue_entry, catalogue_names, dataset_summary, get_catalogue,
                                    record, record_run)
from precrash_env.scenarios import FAMILY_PARAMS, sample_scenario

RDL_CYCLE_S = 0.03072


@pytest.fixture(scope="module")
def rdl_path(tmp_path_factory):
    """4 runs of paper-rdl, detection fidelity, on 2 spawned workers."""
    out = tmp_path_factory.mktemp("rec") / "rdl.h5"
    assert record("paper-rdl", "rdl", "detection", 4, out, seed=3, workers=2, progress=False) == out
    return out


# --- catalogues ---------------------------------------------------------------------------

def test_catalogue_names_cover_paper_sets_and_families():
    names = catalogue_names()
    assert names[:2] == ["paper-rdl", "paper-srr"]
    assert set(names[2:]) == set(FAMILY_PARAMS) | {"mixed"}
    for fam in (*FAMILY_PARAMS, "mixed"):
        env_id, scenario, seed = catalogue_entry(fam, 5, seed=10)
        assert ENV_IDS[env_id].FAMILY == fam and scenario == {} and seed == 15


@pytest.mark.parametrize("name", ["paper-rdl", "paper-srr"])
def test_every_paper_variant_is_a_valid_case(name):
    cat = get_catalogue(name)
    sensor = get_sensor(cat.sensor)
    for _, variants in cat.groups:
        for v in variants:
            family = ENV_IDS[v.env_id].FAMILY
            for s in range(2):
                sc = sample_scenario(family, v.scenario, np.random.default_rng(s), sensor)
                for k, val in v.scenario.items():
                    assert sc.params[k] == val


@pytest.mark.parametrize("name", ["paper-rdl", "paper-srr"])
def test_every_paper_variant_shows_the_target_to_its_sensor(name):
    cat = get_catalogue(name)
    sensor = get_sensor(cat.sensor)
    for group, variants in cat.groups:
        for v in variants:
            sc = sample_scenario(ENV_IDS[v.env_id].FAMILY, v.scenario, np.random.default_rng(0), sensor)
            world = sc.build_world()
            seen = 0
            for t in np.arange(0.0, sc.horizon_s, 0.1):
                world.set_time(float(t))
                seen += world.visible_fraction(sensor, world.target) > 0.0
            assert seen >= 5, (group, v.scenario)


def test_paper_rdl_contents():
    cat = get_catalogue("paper-rdl")
    groups = dict(cat.groups)
    assert list(groups) == ["passing", "overlap", "braking", "crossing", "avoidance"]
    for variants in groups.values():
        for v in variants:
            assert v.scenario["ego_speed_kmh"] == 0.0 and v.scenario["target_speed_kmh"] == 20.0
    passing = groups["passing"]
    assert {v.scenario["clearance_m"] for v in passing} == {0.5, 1.0, 1.5, 2.0}
    assert {v.scenario["direction"] for v in passing} == {"oncoming", "same"}
    assert [v.scenario["overlap_pct"] for v in groups["overlap"]] == [100, 75, 50, 25, 0, -25, -50, -75, -100]
    assert all(v.scenario["approach"] == "front" for v in groups["overlap"])
    assert all(v.scenario["manoeuvre"] == "brake" for v in groups["braking"])
    # starting angles 30 / 45 / 60 deg off the boresight, from the front
    assert {180 - v.scenario["angle_deg"] for v in groups["crossing"]} == {30, 45, 60}


def test_paper_srr_contents():
    groups = dict(get_catalogue("paper-srr").groups)
    assert all(v.scenario["direction"] == "same" for v in groups["overtaking"])
    assert {v.scenario["approach"] for v in groups["overlapping"]} == {"front", "rear"}
    assert {v.scenario["angle_deg"] for v in groups["diagonal"]} == {30, 45, 60}
    speeds = {v.scenario["target_speed_kmh"] for vs in groups.values() for v in vs}
    assert speeds == {10.0, 20.0, 30.0}


def test_cycling_covers_groups_and_variants_evenly():
    cat = get_catalogue("paper-rdl")
    n_groups = len(cat.groups)
    n = n_groups * math.lcm(*(len(v) for _, v in cat.groups))  # one full cycle of every group
    seen = Counter()
    for i in range(n):
        group, v = cat.variant(i)
        seen[(group, tuple(sorted(v.scenario.items())))] += 1
    per_group = Counter(g for g, _ in seen.elements())
    assert len(set(per_group.values())) == 1  # every group equally often
    for group, variants in cat.groups:
        counts = {seen[(group, tuple(sorted(v.scenario.items())))] for v in variants}
        assert len(counts) == 1 and counts.pop() == n // n_groups // len(variants)
    # the first G runs take one variant of each group
    assert [cat.variant(i)[0] for i in range(n_groups)] == [g for g, _ in cat.groups]
    env_id, scenario, seed = catalogue_entry("paper-rdl", 6, seed=100)
    assert seed == 106 and (env_id, scenario) == (cat.variant(6)[1].env_id, dict(cat.variant(6)[1].scenario))


# --- recording ------------------------------------------------------------------------------

def test_paper_rdl_dataset(rdl_path):
    info = open_info(rdl_path)
    assert info["sensor"] == "rdl" and info["fidelity"] == "detection"
    runs = read_runs(rdl_path)
    assert [r.run_id for r in runs] == [0, 1, 2, 3]
    assert [r.seed for r in runs] == [3, 4, 5, 6]
    assert [r.family for r in runs] == ["passing", "overlap", "evasive", "crossing"]  # one per group
    assert Counter(r.split for r in runs) == {"train": 3, "test": 1}  # round(0.3 * 4) = 1
    any_target = False
    for r in runs:
        assert r.n_frames > 10
        ids = set()
        for f in r.frames:
            ids |= set(np.unique(f.object_id).tolist())
        assert ids <= {-1, 1, 2}
        any_target |= 1 in ids
        # scenario parameters as drawn: every parameter of the family, the fixed ones kept
        _, fixed, _ = catalogue_entry("paper-rdl", r.run_id, 3)
        assert set(r.scenario) == {p.name for p in FAMILY_PARAMS[r.family]}
        for k, v in fixed.items():
            assert r.scenario[k] == v
        # truth: present and valid on some frames, NaN where not valid
        assert r.truth.dtype == TRUTH_DTYPE and r.truth_valid.any()
        assert np.isfinite(r.truth["x"][r.truth_valid]).all()
        assert np.isnan(r.truth["x"][~r.truth_valid]).all()
        assert np.allclose(r.truth["speed"][r.truth_valid], 20.0 / 3.6, atol=1e-9) or r.family == "evasive"
        # one frame per RDL cycle from the reset frame at t = 0; the last may end early (contact / horizon)
        assert r.frame_time[0] == 0.0
        dt = np.diff(r.frame_time)
        assert np.allclose(dt[:-1], RDL_CYCLE_S, rtol=0, atol=1e-9)
        assert 0.0 < dt[-1] <= RDL_CYCLE_S + 1e-9
        assert [f.t for f in r.frames] == r.frame_time.tolist()
    assert any_target


def test_identical_for_any_worker_count(rdl_path, tmp_path):
    again = record("paper-rdl", "rdl", "detection", 4, tmp_path / "again.h5", seed=3, workers=1, progress=False)
    a, b = read_runs(rdl_path), read_runs(again)
    assert len(a) == len(b) == 4
    for x, y in zip(a, b):
        assert (x.run_id, x.family, x.seed, x.scenario, x.split) == (y.run_id, y.family, y.seed, y.scenario, y.split)
        assert np.array_equal(x.frame_time, y.frame_time)
        assert np.array_equal(np.concatenate([f.data for f in x.frames]), np.concatenate([f.data for f in y.frames]))
        assert [len(f) for f in x.frames] == [len(f) for f in y.frames]
        for name in TRUTH_DTYPE.names:
            assert np.array_equal(x.truth[name], y.truth[name], equal_nan=True)
        assert np.array_equal(x.truth_valid, y.truth_valid)


def test_record_run_matches_dataset_and_stored_scenario_reproduces(rdl_path):
    stored = read_runs(rdl_path)[1]
    run = record_run("paper-rdl", 1, "rdl", "detection", seed=3)
    assert run.seed == stored.seed and run.scenario == stored.scenario
    assert np.array_equal(run.frames[5].data, stored.frames[5].data)
    # the stored parameters plus the run seed give the same case in the family's env
    env_id = next(i for i, c in ENV_IDS.items() if c.FAMILY == stored.family)
    env = gym.make(env_id, config={"sensor": "rdl", "fidelity": "detection", "observation": {"type": "pointcloud"},
                                   "scenario": stored.scenario})
    env.reset(seed=stored.seed)
    for _ in range(5):
        env.step(0)
    assert np.array_equal(env.unwrapped.pointcloud.data, stored.frames[5].data)
    env.close()


def test_recordings_carry_the_ego_motion():
    run = record_run("sudden", 0, "rdl", "detection", seed=1)
    rows = run.ego_motion
    assert rows.shape == (run.n_frames, 3)
    v0 = run.scenario["ego_speed_kmh"] / 3.6
    assert rows[0, 0] == pytest.approx(v0) and not rows[:, 1].any()
    # Sudden's ego drives at its constant speed until the impact changes its motion
    assert rows[:, 0].max() == pytest.approx(v0)
    assert np.all(rows[:, 0] <= v0 + 1e-9)


def test_paper_srr_two_runs(tmp_path):
    path = record("paper-srr", "srr", "detection", 2, tmp_path / "srr.h5", workers=1, progress=False)
    runs = read_runs(path)
    assert [r.family for r in runs] == ["passing", "overlap"]
    assert runs[0].scenario["direction"] == "same"
    sensors = np.concatenate([f.sensor for r in runs for f in r.frames])
    assert sensors.size and set(np.unique(sensors).tolist()) <= {0, 1, 2, 3}
    for r in runs:
        assert np.allclose(np.diff(r.frame_time)[:-1], get_sensor("srr").cycle_time_s, atol=1e-9)
        assert 10.0 <= r.scenario["target_speed_kmh"] <= 30.0


@pytest.mark.parametrize("kwargs, match", [
    ({"catalog": "nope"}, "unknown catalogue 'nope'; known: .*paper-rdl"),
    ({"runs": 0}, "runs must be"),
    ({"runs": 1.5}, "runs must be"),
    ({"runs": True}, "runs must be"),
    ({"workers": 0}, "workers must be"),
    ({"sensor": "lidar"}, "sensor must be one of"),
    ({"fidelity": "exact"}, "fidelity must be one of"),
    ({"seed": -1}, "seed must be"),
])
def test_bad_arguments_raise(tmp_path, kwargs, match):
    args = {"catalog": "paper-rdl", "sensor": "rdl", "fidelity": "detection", "runs": 2,
            "out": tmp_path / "x.h5", **kwargs}
    with pytest.raises(ValueError, match=match):
        record(**args)
    assert not (tmp_path / "x.h5").exists()


def test_bad_arguments_of_lookups():
    with pytest.raises(ValueError, match="unknown catalogue"):
        get_catalogue("paper")
    with pytest.raises(ValueError, match="index"):
        catalogue_entry("paper-rdl", -1)
    with pytest.raises(ValueError, match="sensor"):
        record_run("paper-rdl", 0, "RDL", "detection")


def test_out_directory_is_rejected(tmp_path):
    with pytest.raises(ValueError, match="directory"):
        record("overlap", "rdl", "detection", 1, tmp_path, progress=False)


# --- CLI ------------------------------------------------------------------------------------

def test_cli_record(tmp_path, capsys):
    out = tmp_path / "data" / "cli.h5"  # the parent directory is created
    assert main(["record", "--catalog", "paper-rdl", "--sensor", "rdl", "--runs", "2", "--fidelity", "detection",
                 "--out", str(out), "--seed", "1", "--workers", "1", "--no-progress"]) == 0
    text = capsys.readouterr().out
    s = dataset_summary(out)
    assert s["runs"] == 2 and s["train"] + s["test"] == 2
    assert "recorded 2 runs of paper-rdl" in text and f"{s['frames']} frames" in text
    assert "detections per frame" in text and f"{s['train']} train / {s['test']} test" in text and str(out) in text
    assert len(text.strip().splitlines()) == 1


def test_cli_record_unknown_catalogue(tmp_path):
    with pytest.raises(SystemExit, match="unknown catalogue"):
        main(["record", "--catalog", "nope", "--runs", "1", "--out", str(tmp_path / "x.h5"), "--no-progress"])


@pytest.mark.parametrize("name", ["random-poses", "random-poses-near", "random-poses-edge"])
def test_random_pose_catalogue(tmp_path, name):
    from perception.types import Part
    from precrash_env.recording import POSE_CATALOGUES, POSE_FRAMES_PER_RUN

    poses = POSE_CATALOGUES[name]
    path = record(name, "rdl", "detection", 3, tmp_path / "poses.h5", seed=4, workers=1, progress=False)
    runs = read_runs(path)
    assert [r.family for r in runs] == [name] * 3 and [r.seed for r in runs] == [4, 5, 6]
    headings, bearings = [], []
    for run in runs:
        assert run.n_frames == POSE_FRAMES_PER_RUN and not run.ego_motion.any()
        for pc, rec, ok in zip(run.frames, run.truth, run.truth_valid):
            assert ok == bool(np.any(pc.object_id == 1))
            if not ok:
                continue
            r, az = math.hypot(rec["x"], rec["y"]), math.atan2(rec["y"], rec["x"])
            assert poses.range_m[0] <= r <= poses.range_m[1] and poses.min_azimuth_rad <= abs(az) <= poses.azimuth_rad
            assert 0.0 <= rec["speed"] <= poses.max_speed_mps
            # the sensor lies outside the box, at least the clearance away: the origin in the box frame
            c, s = math.cos(rec["heading"]), math.sin(rec["heading"])
            along, across = abs(c * rec["x"] + s * rec["y"]), abs(-s * rec["x"] + c * rec["y"])
            gap = math.hypot(max(along - 0.5 * rec["length"], 0.0), max(across - 0.5 * rec["width"], 0.0))
            assert gap >= poses.min_clearance_m - 1e-9
            own = (pc.object_id == 1) & (pc.part != Part.GHOST)
            # the car's own detections (not its multipath ghosts) lie on its box
            assert np.hypot(pc.x[own] - rec["x"], pc.y[own] - rec["y"]).max() < 0.5 * math.hypot(5.0, 2.0) + 1.0
            headings.append(rec["heading"])
            bearings.append(abs(az))
    assert np.ptp(headings) > 5.0  # any heading, not the catalogues' few
    lo, hi = poses.min_azimuth_rad, poses.azimuth_rad
    assert max(bearings) > hi - 0.2 * (hi - lo) and min(bearings) < lo + 0.2 * (hi - lo)  # the whole interval
    assert record_run(name, 1, "rdl", "detection", seed=4).frames[3].data.tobytes() == \
        runs[1].frames[3].data.tobytes()


def test_pose_catalogue_refuses_impossible_settings():
    from precrash_env.recording import PoseCatalogue

    good = dict(name="x", range_m=(2.0, 7.0), azimuth_rad=1.4, max_speed_mps=8.0, min_clearance_m=0.5, salt=1)
    PoseCatalogue(**good)
    for bad, match in ((dict(range_m=(5.0, 2.0)), "range_m"), (dict(min_azimuth_rad=2.0), "min_azimuth_rad"),
                       (dict(max_speed_mps=-1.0), "max_speed_mps"),
                       (dict(min_clearance_m=6.0), "min_clearance_m")):  # no 4-5 m car 7 m out clears 6 m
        with pytest.raises(ValueError, match=match):
            PoseCatalogue(**{**good, **bad})
