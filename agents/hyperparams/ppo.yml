# ppo: RL Baselines3 Zoo format (python -m rl_zoo3.train --algo ppo --env ID --gym-packages driveline_env
# --conf-file agents/hyperparams/ppo.yml), read by python -m driveline_agents.train.
# Tuned by Optuna on TipIn-v0 (python -m driveline_agents.hpo --algo ppo --task TipIn-v0 --trials 16
# --timesteps 300000: results/hpo/ppo_TipIn-v0.json); the other tasks reuse TipIn-v0's values (no search
# of their own). Two changes after the search: the learning rate decays linearly to 0 and training stops at
# 1 M steps (at a constant rate the held-out reward peaked near 400 k steps and fell by half to 2 M).
# SpeedTracking-v1 stops at 500 k: its learning curves (held-out episodes, not the evaluation's) peaked
# there and fell to 1 M. driveline_agents holds lin_ at 0 past n_timesteps (the Zoo's goes negative).
driveline_env/TipIn-v0:
  n_envs: 32
  policy: 'MlpPolicy'
  n_timesteps: !!float 1e6
  normalize: true
  env_wrapper:
    - driveline_agents.wrappers.ResidualAction: {scale: 100.0}
  n_steps: 256
  batch_size: 512
  gamma: 0.99
  gae_lambda: 0.9
  learning_rate: lin_3.2e-4
  n_epochs: 20
  clip_range: 0.2
  policy_kwargs: "dict(log_std_init=-0.82, net_arch=[64, 64])"

driveline_env/TipInRobust-v0:
  n_envs: 32
  policy: 'MlpPolicy'
  n_timesteps: !!float 1e6
  normalize: true
  env_wrapper:
    - driveline_agents.wrappers.ResidualAction: {scale: 100.0}
  n_steps: 256
  batch_size: 512
  gamma: 0.99
  gae_lambda: 0.9
  learning_rate: lin_3.2e-4
  n_epochs: 20
  clip_range: 0.2
  policy_kwargs: "dict(log_std_init=-0.82, net_arch=[64, 64])"

driveline_env/SpeedTracking-v1:
  n_envs: 32
  policy: 'MlpPolicy'
  n_timesteps: !!float 5e5
  normalize: true
  env_wrapper:
    - driveline_agents.wrappers.ResidualAction: {scale: 100.0}
  n_steps: 256
  batch_size: 512
  gamma: 0.99
  gae_lambda: 0.9
  learning_rate: lin_3.2e-4
  n_epochs: 20
  clip_range: 0.2
  policy_kwargs: "dict(log_std_init=-0.82, net_arch=[64, 64])"

driveline_env/SpeedTrackingRobust-v1:
  n_envs: 32
  policy: 'MlpPolicy'
  n_timesteps: !!float 1e6
  normalize: true
  env_wrapper:
    - driveline_agents.wrappers.ResidualAction: {scale: 100.0}
  n_steps: 256
  batch_size: 512
  gamma: 0.99
  gae_lambda: 0.9
  learning_rate: lin_3.2e-4
  n_epochs: 20
  clip_range: 0.2
  policy_kwargs: "dict(log_std_init=-0.82, net_arch=[64, 64])"
