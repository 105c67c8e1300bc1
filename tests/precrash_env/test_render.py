"""Top-down rendering: offscreen arrays, colours where the vehicles are, y-left orientation, human mode."""

import os

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")  # before pygame is imported anywhere

import warnings

import gymnasium as gym
import numpy as np
import pytest

import precrash_env
from precrash_env.render import COLOURS

W, H, SCALE = 640, 480, 14.0  # RENDER_DEFAULTS of the env


def _make(env_id: str, **config) -> gym.Env:
    return gym.make(env_id, render_mode="rgb_array", config=config or None)


def _screen(env: gym.Env, x: float, y: float) -> tuple[int, int]:
    """(row, column) of a world point, computed independently of the renderer: y left is up on screen."""
    e = env.unwrapped.world.ego.position
    return round(H / 2 - (y - e[1]) * SCALE), round(W / 2 + (x - e[0]) * SCALE)


def _on_screen(rc: tuple[int, int], margin: int = 20) -> bool:
    return margin <= rc[0] < H - margin and margin <= rc[1] < W - margin


def _close_to(pixel: np.ndarray, colour: tuple) -> bool:
    return bool(np.all(np.abs(pixel.astype(int) - np.array(colour)) <= 2))


@pytest.mark.parametrize("env_id", list(precrash_env.ENV_IDS))
def test_rgb_array_shows_the_ego(env_id):
    env = _make(env_id)
    env.reset(seed=0)
    img = env.render()
    assert isinstance(img, np.ndarray) and img.shape == (H, W, 3) and img.dtype == np.uint8
    assert img.min() != img.max()
    r, g, b = img[_screen(env, *env.unwrapped.world.ego.position)].astype(int)
    assert b > r + 50 and b > g + 50  # the ego is blue
    env.close()


def test_occluder_is_drawn():
    env = _make("PreCrash-Sudden-v0")
    env.reset(seed=0)
    world = env.unwrapped.world
    for _ in range(100):
        occ = [o for o in world.others if o.kind == "occluder"]
        if occ and _on_screen(_screen(env, *occ[0].position)):
            break
        env.step(0)
    else:
        pytest.fail("the occluder never came into view")
    img = env.render()
    assert _close_to(img[_screen(env, *occ[0].position)], COLOURS["occluder"])
    env.close()


def test_left_is_up_on_screen():
    env = _make("PreCrash-Passing-v0", scenario={"side": "left"})
    env.reset(seed=0)
    u = env.unwrapped
    for _ in range(400):
        if _on_screen(_screen(env, *u.world.target.position)) or u.done:
            break
        env.step(0)
    assert u.world.target.position[1] > u.world.ego.position[1]
    target_rc, ego_rc = _screen(env, *u.world.target.position), _screen(env, *u.world.ego.position)
    assert _on_screen(target_rc)
    img = env.render()
    assert _close_to(img[target_rc], COLOURS["target"])
    assert target_rc[0] < ego_rc[0]
    red = np.argwhere(np.all(img == np.array(COLOURS["target"], dtype=np.uint8), axis=-1))
    assert red.size and red[:, 0].mean() < ego_rc[0]  # the whole target body lies above the ego
    env.close()


def test_rendering_is_deterministic():
    imgs = []
    for _ in range(2):
        env = _make("PreCrash-Sudden-v0")
        env.reset(seed=0)
        for _ in range(10):
            env.step(1)
        imgs.append(env.render())
        env.close()
    np.testing.assert_array_equal(imgs[0], imgs[1])


@pytest.mark.parametrize("sensor", ["srr", "rdl"])
def test_fov_overlay_can_be_switched_off(sensor):
    imgs = []
    for show in (True, False):
        env = _make("PreCrash-Overlap-v0", sensor=sensor, show_fov=show)
        env.reset(seed=0)
        imgs.append(env.render())
        env.close()
    assert not np.array_equal(imgs[0], imgs[1])


def test_hud_shows_firing():
    env = _make("PreCrash-Overlap-v0")
    env.reset(seed=0)
    before = env.render()
    env.step(2)
    after = env.render()
    hud = (slice(0, 120), slice(0, 240))
    assert not np.array_equal(before[hud], after[hud])
    env.close()


def test_no_render_mode_returns_none():
    env = gym.make("PreCrash-Overlap-v0")
    env.reset(seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # gymnasium warns that no render_mode was given
        assert env.render() is None
    env.close()


def test_human_mode_with_dummy_driver():
    env = gym.make("PreCrash-Overlap-v0", render_mode="human")
    env.reset(seed=0)  # renders once
    for _ in range(3):
        env.step(0)  # renders each step
    assert env.render() is None
    env.close()
    assert env.unwrapped._renderer is None
