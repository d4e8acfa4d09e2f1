# td3: RL Baselines3 Zoo format (python -m rl_zoo3.train --algo td3 --env ID --gym-packages driveline_env
# --conf-file agents/hyperparams/td3.yml), read by python -m driveline_agents.train.
# No search of its own (budget 0): SB3's defaults with 64-64 networks, residual actions and 4 gradient
# steps per 8-env step.
driveline_env/TipIn-v0:
  n_envs: 8
  policy: 'MlpPolicy'
  n_timesteps: !!float 1e5
  normalize: true
  env_wrapper:
    - driveline_agents.wrappers.ResidualAction: {scale: 50.0}
  learning_rate: !!float 1e-3
  batch_size: 256
  gamma: 0.99
  buffer_size: 200000
  learning_starts: 2000
  train_freq: 1
  gradient_steps: 4
  noise_type: 'normal'
  noise_std: 0.2
  policy_kwargs: "dict(net_arch=[64, 64])"

driveline_env/TipInRobust-v0:
  n_envs: 8
  policy: 'MlpPolicy'
  n_timesteps: !!float 1e5
  normalize: true
  env_wrapper:
    - driveline_agents.wrappers.ResidualAction: {scale: 50.0}
  learning_rate: !!float 1e-3
  batch_size: 256
  gamma: 0.99
  buffer_size: 200000
  learning_starts: 2000
  train_freq: 1
  gradient_steps: 4
  noise_type: 'normal'
  noise_std: 0.2
  policy_kwargs: "dict(net_arch=[64, 64])"

driveline_env/SpeedTracking-v1:
  n_envs: 8
  policy: 'MlpPolicy'
  n_timesteps: !!float 1e5
  normalize: true
  env_wrapper:
    - driveline_agents.wrappers.ResidualAction: {scale: 50.0}
  learning_rate: !!float 1e-3
  batch_size: 256
  gamma: 0.99
  buffer_size: 200000
  learning_starts: 2000
  train_freq: 1
  gradient_steps: 4
  noise_type: 'normal'
  noise_std: 0.2
  policy_kwargs: "dict(net_arch=[64, 64])"

driveline_env/SpeedTrackingRobust-v1:
  n_envs: 8
  policy: 'MlpPolicy'
  n_timesteps: !!float 1e5
  normalize: true
  env_wrapper:
    - driveline_agents.wrappers.ResidualAction: {scale: 50.0}
  learning_rate: !!float 1e-3
  batch_size: 256
  gamma: 0.99
  buffer_size: 200000
  learning_starts: 2000
  train_freq: 1
  gradient_steps: 4
  noise_type: 'normal'
  noise_std: 0.2
  policy_kwargs: "dict(net_arch=[64, 64])"
