"""ComplexYOLO as an env perceiver: `config["perception"] = "complexyolo" | "complexyolo-chassis" | ...`."""

import math
import shutil
import subprocess
import sys

import gymnasium as gym
import pytest

import perception.complexyolo.detector as detmod
import precrash_env  # noqa: F401
from precrash_env.perceivers import perceiver_names, perceiver_spec

NAMES = ("complexyolo", "complexyolo-chassis", "complexyolo-wheelext", "complexyolo-nodil", "complexyolo-tta")


pytestmark = pytest.mark.usefixtures("torch_one_thread")


def test_detectors_are_registered_and_need_the_radar():
    for name in NAMES:
        assert name in perceiver_names()
        assert perceiver_spec(name).needs_pointcloud


def test_env_import_does_not_load_the_detector():
    code = ("import sys, precrash_env, gymnasium as gym; "
            "assert 'perception.complexyolo' not in sys.modules, 'complexyolo imported at env import'")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


def _steps_and_frames_near_the_target(env) -> tuple[int, int]:
    """Run the episode idle; count steps and frames with an estimate within 2.5 m of the visible target."""
    base = env.unwrapped
    done, steps, near = False, 0, 0
    while not done:
        obs, reward, terminated, truncated, _info = env.step(0)
        assert env.observation_space.contains(obs) and math.isfinite(reward)
        truth = [s for s, _ in base._visible_truth()]
        if truth and any(math.hypot(e.x - truth[0].x, e.y - truth[0].y) <= 2.5 for e in base.estimates):
            near += 1
        done = terminated or truncated
        steps += 1
    env.close()
    return steps, near


@pytest.mark.parametrize("perception", ["complexyolo", "complexyolo-wheelext", "complexyolo-nodil", "complexyolo-tta"])
def test_overlap_episode_with_the_detector_rdl(perception):
    # a target 20 km/h, 1.5 s from contact: inside the 20 m BEV image from the first frame
    config = {"sensor": "rdl", "perception": perception, "max_duration_s": 1.0,
              "scenario": {"time_to_contact_s": 1.5, "target_speed_kmh": 20.0}}
    env = gym.make("PreCrash-Overlap-v0", config=config)
    obs, _info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    base = env.unwrapped
    assert type(base.perceiver).__name__ == "ComplexYOLODetector"
    assert base.perceiver.variant_name == ("wheelext" if perception.endswith("wheelext") else "native")
    assert base.perceiver.dilation == (1 if perception.endswith("nodil") else 3)
    assert len(base.perceiver.detect.views()) == (10 if perception.endswith("tta") else 1)
    steps, near = _steps_and_frames_near_the_target(env)
    assert steps >= 5
    assert near >= steps // 2  # the shipped weights find the target in the env's own radar frames


def test_missing_weights_error_names_file_command_and_what_exists(tmp_path, monkeypatch):
    (tmp_path / "weights").mkdir()
    shutil.copy(detmod.WEIGHTS_DIR / "rdl.pt", tmp_path / "weights" / "rdl.pt")
    monkeypatch.setattr(detmod, "WEIGHTS_DIR", tmp_path / "weights")
    with pytest.raises(FileNotFoundError) as exc:  # at construction, not at the first step
        env = gym.make("PreCrash-Overlap-v0", config={"sensor": "srr", "perception": "complexyolo"})
        env.reset(seed=0)
    msg = str(exc.value)
    assert "srr.pt" in msg and "train-detector" in msg and "present" in msg and "rdl.pt" in msg


@pytest.mark.parametrize("perception", ["complexyolo", "complexyolo-nodil", "complexyolo-chassis",
                                        "complexyolo-wheelext"])
def test_overlap_episode_with_the_detector_srr(perception):
    """The four-corner set-up loads the shipped SRR weights (with and without dilation) and finds the
    target in its fused frames; the micro-Doppler variants take each detection's line of sight from
    its own corner radar."""
    config = {"sensor": "srr", "perception": perception, "max_duration_s": 1.0,
              "scenario": {"approach": "front", "time_to_contact_s": 1.5, "target_speed_kmh": 20.0}}
    env = gym.make("PreCrash-Overlap-v0", config=config)
    obs, _info = env.reset(seed=0)
    base = env.unwrapped
    assert type(base.perceiver).__name__ == "ComplexYOLODetector"
    assert base.perceiver.dilation == (1 if perception.endswith("nodil") else 3)
    steps, near = _steps_and_frames_near_the_target(env)
    assert steps >= 5
    assert near >= steps // 2
