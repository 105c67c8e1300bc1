"""Quickstart: one Overlap episode with the TTC rule policy and oracle perception."""

import gymnasium as gym

import precrash_env  # noqa: F401  (registers the PreCrash-* ids)
from policies import TTCThresholdPolicy

env = gym.make("PreCrash-Overlap-v0", config={"sensor": "srr", "perception": "oracle"})
policy = TTCThresholdPolicy()
obs, info = env.reset(seed=0)
done = False
while not done:
    action, _ = policy.predict(obs)
    obs, reward, terminated, truncated, info = env.step(action)
    done = terminated or truncated
print(f"outcome {info['outcome']}: contact at {info['collision_time']:.4f} s, fired at {info['irreversible_time']:.3f} s, "
      f"lead {1000 * info['lead_time']:.0f} ms, delta-v {info['delta_v']:.2f} m/s, reward {reward:.3f}")
