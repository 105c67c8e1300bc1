# Training presets of `precrash train-policy`, one per algorithm (as the RL Baselines3 Zoo keeps them).
# pipeline: what the policy sees (saved with it): the observation with exp(-TTC / tau) per object for each
#   tau of ttc_kernels_s (policies.learned.policy_features), VecNormalize of that, VecFrameStack
#   of the last frame_stack frames, fire masked until the estimated TTC < arm_ttc_s and the reversible
#   stage until it is < pre_arm_ttc_s (null: never masked; policies.learned.arm_mask says why).
# training: training-only changes that never touch evaluation (which always uses the env's reward):
#   reward_scale multiplies the reward the learner sees; idle_bias starts the policy near idle
#   (the idle logit / Q-value bias of the last layer); curriculum: {families: [...], fraction: f} trains
#   the first fraction f of the steps on episodes of those families only; warm_start: {teacher, steps,
#   epochs} clones a policy first (`--warm-start`).
# model: keyword arguments of the SB3 / sb3-contrib class.

maskable-ppo:
  pipeline: {normalize: true, frame_stack: 4, arm_ttc_s: 0.5, pre_arm_ttc_s: 1.5, ttc_kernels_s: [0.25, 1.0]}
  training: {reward_scale: 0.1, idle_bias: 1.0}
  model:
    n_steps: 2048          # per env
    batch_size: 512
    n_epochs: 10
    learning_rate: 0.0003
    gamma: 0.99
    gae_lambda: 0.95
    clip_range: 0.2
    ent_coef: 0.01
    policy_kwargs: {net_arch: [128, 128]}

ppo:
  pipeline: {normalize: true, frame_stack: 4, arm_ttc_s: 0.5, pre_arm_ttc_s: 1.5, ttc_kernels_s: [0.25, 1.0]}
  training: {reward_scale: 0.1, idle_bias: 1.0}
  model:
    n_steps: 2048
    batch_size: 512
    n_epochs: 10
    learning_rate: 0.0003
    gamma: 0.99
    gae_lambda: 0.95
    clip_range: 0.2
    ent_coef: 0.01
    policy_kwargs: {net_arch: [128, 128]}

a2c:
  pipeline: {normalize: true, frame_stack: 4, arm_ttc_s: 0.5, pre_arm_ttc_s: 1.5, ttc_kernels_s: [0.25, 1.0]}
  training: {reward_scale: 0.1, idle_bias: 1.0}
  model:
    n_steps: 32
    learning_rate: 0.0007
    gamma: 0.99
    ent_coef: 0.01
    policy_kwargs: {net_arch: [128, 128]}

dqn:
  pipeline: {normalize: true, frame_stack: 4, arm_ttc_s: 0.5, pre_arm_ttc_s: 1.5, ttc_kernels_s: [0.25, 1.0]}
  training: {reward_scale: 0.1, idle_bias: 0.0}
  model:
    learning_rate: 0.0001
    buffer_size: 200000
    learning_starts: 5000
    batch_size: 256
    gamma: 0.99
    train_freq: 4
    target_update_interval: 2000
    exploration_fraction: 0.3
    exploration_final_eps: 0.02
    policy_kwargs: {net_arch: [128, 128]}

qrdqn:
  pipeline: {normalize: true, frame_stack: 4, arm_ttc_s: 0.5, pre_arm_ttc_s: 1.5, ttc_kernels_s: [0.25, 1.0]}
  training: {reward_scale: 0.1, idle_bias: 0.0}
  model:
    learning_rate: 0.0001
    buffer_size: 200000
    learning_starts: 5000
    batch_size: 256
    gamma: 0.99
    train_freq: 4
    target_update_interval: 2000
    exploration_fraction: 0.3
    exploration_final_eps: 0.02
    policy_kwargs: {net_arch: [128, 128], n_quantiles: 25}
