# recurrentppo: RL Baselines3 Zoo format (python -m rl_zoo3.train --algo recurrentppo --env ID --gym-packages driveline_env
# --conf-file agents/hyperparams/recurrentppo.yml), read by python -m driveline_agents.train.
# PPO's tuned values (see ppo.yml) with an LSTM policy and 10 epochs (no search of its own);
# 300 k steps, the budget of make train (about 20 min on one core: the LSTM steps per instance).
driveline_env/TipIn-v0:
  n_envs: 32
  policy: 'MlpLstmPolicy'
  n_timesteps: !!float 3e5
  normalize: true
  env_wrapper:
    - driveline_agents.wrappers.ResidualAction: {scale: 100.0}
  n_steps: 256
  batch_size: 512
  gamma: 0.99
  gae_lambda: 0.9
  learning_rate: lin_3.2e-4
  n_epochs: 10
  clip_range: 0.2
  policy_kwargs: "dict(log_std_init=-0.82, net_arch=[64], lstm_hidden_size=64)"

driveline_env/TipInRobust-v0:
  n_envs: 32
  policy: 'MlpLstmPolicy'
  n_timesteps: !!float 3e5
  normalize: true
  env_wrapper:
    - driveline_agents.wrappers.ResidualAction: {scale: 100.0}
  n_steps: 256
  batch_size: 512
  gamma: 0.99
  gae_lambda: 0.9
  learning_rate: lin_3.2e-4
  n_epochs: 10
  clip_range: 0.2
  policy_kwargs: "dict(log_std_init=-0.82, net_arch=[64], lstm_hidden_size=64)"

driveline_env/SpeedTracking-v1:
  n_envs: 32
  policy: 'MlpLstmPolicy'
  n_timesteps: !!float 3e5
  normalize: true
  env_wrapper:
    - driveline_agents.wrappers.ResidualAction: {scale: 100.0}
  n_steps: 256
  batch_size: 512
  gamma: 0.99
  gae_lambda: 0.9
  learning_rate: lin_3.2e-4
  n_epochs: 10
  clip_range: 0.2
  policy_kwargs: "dict(log_std_init=-0.82, net_arch=[64], lstm_hidden_size=64)"

driveline_env/SpeedTrackingRobust-v1:
  n_envs: 32
  policy: 'MlpLstmPolicy'
  n_timesteps: !!float 3e5
  normalize: true
  env_wrapper:
    - driveline_agents.wrappers.ResidualAction: {scale: 100.0}
  n_steps: 256
  batch_size: 512
  gamma: 0.99
  gae_lambda: 0.9
  learning_rate: lin_3.2e-4
  n_epochs: 10
  clip_range: 0.2
  policy_kwargs: "dict(log_std_init=-0.82, net_arch=[64], lstm_hidden_size=64)"
