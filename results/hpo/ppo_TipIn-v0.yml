driveline_env/TipIn-v0:
  n_envs: 32
  policy: MlpPolicy
  n_timesteps: 2000000.0
  normalize: true
  env_wrapper:
  - driveline_agents.wrappers.ResidualAction:
      scale: 100.0
  n_steps: 256
  batch_size: 512
  gamma: 0.99
  gae_lambda: 0.9
  learning_rate: 0.00032311241983714673
  n_epochs: 20
  clip_range: 0.2
  policy_kwargs: dict(log_std_init=-0.8242371605410783, net_arch=[64, 64])
