"""`precrash study`: a paired grid whose cells equal `precrash evaluate`, resumable, on a pool or Ray."""

import csv
import dataclasses
import math
import shutil

import pytest

from policies.evaluate import run_episodes
from policies.registry import load_policy
from policies.study import Cell, StudyGrid, run_study
from precrash_cli.main import main

GRID = StudyGrid(envs=("PreCrash-Overlap-v0", "PreCrash-Passing-v0"), perceptions=("oracle", "standard"),
                 policies=("ttc", "idle"), episodes=6, seed=10, chunk=4)
OUTPUTS = ("episodes.csv", "summary.csv", "summary.md", "plots/lead_time_ecdf.png", "plots/outcomes.png",
           "plots/trigger_vs_visible.png")


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    out = tmp_path_factory.mktemp("study") / "s"
    return run_study(GRID, out, workers=1, progress=False, bootstrap=300)


def _files(folder):
    return {name: (folder / name).read_bytes() for name in OUTPUTS}


def test_a_cell_equals_evaluate_of_the_same_cell(study):
    for cell in (Cell("PreCrash-Overlap-v0", "standard", "srr", "ttc"), Cell("PreCrash-Passing-v0", "oracle", "srr", "ttc")):
        live = run_episodes(cell.env, load_policy(cell.policy), seeds=GRID.seeds,
                            config={"perception": cell.perception, "sensor": cell.sensor}, progress=False)
        assert [dataclasses.asdict(r) for r in study.records[cell]] == [dataclasses.asdict(r) for r in live]
    assert study.computed == {"perception": 8, "evaluation": 16}


def test_tables_hold_every_cell_and_the_intervals_bracket_their_estimates(study):
    with open(study.out / "episodes.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == len(GRID.cells()) * GRID.episodes
    assert {"env", "perception", "sensor", "fidelity", "policy", "seed", "outcome", "reward", "lead_time_ms",
            "first_visible_time_s", "first_reported_time_s", "time_to_trigger_ms"} <= set(rows[0])
    with open(study.out / "summary.csv") as fh:
        summary = list(csv.DictReader(fh))
    assert len(summary) == len(GRID.cells())
    checked = 0
    for r in summary:
        for stat in ("in_window_rate", "false_fire_rate", "mean_reward", "in_window_rate_minus_oracle"):
            est, lo, hi = (float(r[k]) if r[k] else math.nan for k in (stat, f"{stat}_ci_low", f"{stat}_ci_high"))
            if math.isfinite(est):
                assert lo <= est + 1e-12 and est <= hi + 1e-12
                checked += 1
        if r["policy"] == "idle":
            assert float(r["mean_reward"]) == 0.0 and (r["perception"] == "oracle" or
                                                       float(r["mean_reward_minus_oracle"]) == 0.0)
    assert checked >= 16  # in-window: Overlap cells; false fires: Passing cells; reward: all
    text = (study.out / "summary.md").read_text()
    assert "## PreCrash-Passing-v0, srr, policy ttc" in text


def test_the_same_command_resumes_and_recomputes_nothing(study):
    before = _files(study.out)
    again = run_study(GRID, study.out, workers=1, progress=False, bootstrap=300)
    assert again.computed == {"perception": 0, "evaluation": 0}
    assert _files(study.out) == before


def test_an_interrupted_study_recomputes_only_what_is_missing(study, tmp_path):
    out = tmp_path / "copy"
    shutil.copytree(study.out, out)
    chunk = next((out / "chunks").iterdir())
    (chunk / "14.json").unlink()  # chunks start at seeds 10 and 14
    bank = next((out / "banks").iterdir())
    (bank / "10.h5").unlink()
    for name in OUTPUTS:
        (out / name).unlink()
    again = run_study(GRID, out, workers=2, progress=False, bootstrap=300)
    assert again.computed["perception"] == 1 and again.computed["evaluation"] == 1
    assert _files(out) == _files(study.out)


def test_ray_gives_the_local_pool_results(study, tmp_path):
    pytest.importorskip("ray")
    grid = dataclasses.replace(GRID, envs=("PreCrash-Overlap-v0",), policies=("ttc",))
    local = run_study(grid, tmp_path / "local", workers=1, progress=False, bootstrap=300)
    ray = run_study(grid, tmp_path / "ray", workers=2, backend="ray", progress=False, bootstrap=300)
    assert _files(tmp_path / "ray") == _files(tmp_path / "local")
    assert ray.records == local.records


def test_another_grid_into_a_used_folder_is_refused(study, tmp_path):
    with pytest.raises(ValueError, match="holds another study.*episodes: folder 6, now 7"):
        run_study(dataclasses.replace(GRID, episodes=7), study.out, progress=False)
    with pytest.raises(ValueError, match="holds another study.*chunk: folder 4, now 3"):
        run_study(dataclasses.replace(GRID, chunk=3), study.out, progress=False)
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x.txt").write_text("mine")
    with pytest.raises(ValueError, match="not empty and holds no study.json"):
        run_study(GRID, tmp_path / "full", progress=False)


@pytest.mark.parametrize("change, match", [
    ({"perceptions": ("oracle", "radar-x")}, "unknown perception 'radar-x'"),
    ({"envs": ("PreCrash-Nope-v0",)}, "unknown env 'PreCrash-Nope-v0'"),
    ({"policies": ("ttc", "no-such-policy")}, "unknown policy 'no-such-policy'"),
    ({"sensors": ("lidar",)}, "unknown sensor 'lidar'"),
    ({"config": {"perception_latency_cycles": -1}}, "perception_latency_cycles"),
])
def test_a_bad_grid_value_fails_before_any_work(tmp_path, change, match):
    with pytest.raises(ValueError, match=match):
        run_study(dataclasses.replace(GRID, **change), tmp_path / "bad", progress=False)
    assert not (tmp_path / "bad").exists()


def test_bad_grid_shapes_are_refused():
    for kwargs, match in (({"episodes": 0}, "episodes must be an int >= 1"), ({"envs": ()}, "envs must be a non-empty"),
                          ({"policies": ("ttc", "ttc")}, "must not repeat"), ({"config": {"sensor": "rdl"}}, "axes"),
                          ({"reference": "imm-eot"}, "reference must be one of")):
        with pytest.raises(ValueError, match=match):
            dataclasses.replace(GRID, **kwargs)


def test_cli_study(tmp_path, capsys):
    out = tmp_path / "cli"
    argv = ["study", "--envs", "PreCrash-Overlap-v0", "--perception", "oracle", "--policies", "ttc,hindsight",
            "--episodes", "3", "--seed", "0", "--out", str(out), "--no-progress", "--bootstrap", "100"]
    assert main(argv) == 0
    assert "computed 1 perception and 2 policy chunks" in capsys.readouterr().out
    assert main(argv) == 0
    assert "computed 0 perception and 0 policy chunks" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="precrash study: unknown perception 'nope'"):
        main([*argv[:3], "--perception", "nope", *argv[5:]])


def test_more_policies_or_perceivers_compute_only_the_new_cells(study, tmp_path):
    out = tmp_path / "grow"
    shutil.copytree(study.out, out)
    wider = dataclasses.replace(GRID, perceptions=("oracle", "standard", "imm-eot"), policies=("ttc", "idle", "hindsight"))
    grown = run_study(wider, out, progress=False, bootstrap=300)
    # imm-eot: 2 envs x 2 chunks of perception; policies: (3 x 3 - 2 x 2) cells x 2 envs x 2 chunks
    assert grown.computed == {"perception": 4, "evaluation": 20}
    assert all(grown.records[c] == study.records[c] for c in GRID.cells())
    narrow = run_study(GRID, out, progress=False, bootstrap=300)
    assert narrow.computed == {"perception": 0, "evaluation": 0}
    assert _files(out) == _files(study.out)


def test_an_env_config_applies_to_its_env_only(tmp_path):
    front = {"scenario": {"approach": "front", "target_speed_kmh": 20}}
    grid = StudyGrid(envs=("PreCrash-Overlap-v0", "PreCrash-Passing-v0"), perceptions=("oracle",), policies=("ttc",),
                     episodes=3, seed=10, env_configs={"PreCrash-Overlap-v0": front})
    result = run_study(grid, tmp_path / "own", progress=False, bootstrap=100)
    for env_id, config in (("PreCrash-Overlap-v0", front), ("PreCrash-Passing-v0", {})):
        live = run_episodes(env_id, load_policy("ttc"), seeds=grid.seeds, config={**config, "perception": "oracle"},
                            progress=False)
        assert result.records[Cell(env_id, "oracle", "srr", "ttc")] == live
    own = result.records[Cell("PreCrash-Overlap-v0", "oracle", "srr", "ttc")]
    assert all(r.scenario["approach"] == "front" and r.scenario["target_speed_kmh"] == 20 for r in own)
    with pytest.raises(ValueError, match="env_configs names 'PreCrash-Sudden-v0', which is not one of envs"):
        dataclasses.replace(grid, env_configs={"PreCrash-Sudden-v0": {}})
    with pytest.raises(ValueError, match=r"env_configs\['PreCrash-Overlap-v0'\] must not set \['sensor'\]"):
        dataclasses.replace(grid, env_configs={"PreCrash-Overlap-v0": {"sensor": "rdl"}})
    with pytest.raises(ValueError, match="holds another study.*env_configs of PreCrash-Overlap-v0"):
        run_study(dataclasses.replace(grid, env_configs={}), tmp_path / "own", progress=False)
    # narrowed to Passing, the folder still remembers Overlap's config: Overlap comes back only with it
    run_study(dataclasses.replace(grid, envs=("PreCrash-Passing-v0",), env_configs={}), tmp_path / "own",
              progress=False, bootstrap=100)
    with pytest.raises(ValueError, match="env_configs of PreCrash-Overlap-v0"):
        run_study(dataclasses.replace(grid, env_configs={}), tmp_path / "own", progress=False)
    again = run_study(grid, tmp_path / "own", progress=False, bootstrap=100)
    assert again.computed == {"perception": 0, "evaluation": 0}
