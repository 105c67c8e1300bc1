"""Write rendered frames of each family to docs/ (the README's figures)."""

import os
import sys

import gymnasium as gym
import pygame

import precrash_env  # noqa: F401
from policies import TTCThresholdPolicy

out = sys.argv[1] if len(sys.argv) > 1 else "docs"
os.makedirs(out, exist_ok=True)
for env_id, seed, before_s in (("PreCrash-Sudden-v0", 0, 0.6), ("PreCrash-Crossing-v0", 2, 0.15)):
    env = gym.make(env_id, render_mode="rgb_array")
    obs, info = env.reset(seed=seed)
    policy, done, frame = TTCThresholdPolicy(), False, None
    while not done:
        if info["ttc"] <= before_s and frame is None:
            frame = env.render()
        obs, _, te, tr, info = env.step(policy.predict(obs)[0])
        done = te or tr
    path = os.path.join(out, env_id.split("-")[1].lower() + ".png")
    pygame.image.save(pygame.surfarray.make_surface(frame.swapaxes(0, 1)), path)
    print("wrote", path)
