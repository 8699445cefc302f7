battle-8v8-league:
  n_envs: 4
  n_timesteps: 4000000
  policy: MlpPolicy
  n_steps: 256
  batch_size: 1024
  n_epochs: 4
  gamma: 0.96
  gae_lambda: 0.95
  learning_rate: lin_3e-4
  clip_range: 0.2
  ent_coef: 0.01
  vf_coef: 0.5
  max_grad_norm: 0.5
  policy_kwargs: dict(features_extractor_class=GridCNN, features_extractor_kwargs=dict(precision='auto'),
    optimizer_kwargs=fast_adam_kwargs(), share_features_extractor=False)
  league:
    fixed_weight: 0.5
    max_snapshots: 8
    prioritized: true
    snapshot_every: 10
  env_kwargs:
    n_agents: 8
    n_opponents: 8
    map_size: 12
    max_cycles: 500
    opponent: dqn
