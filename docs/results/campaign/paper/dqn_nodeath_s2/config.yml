battle-8v8:
  n_envs: 4
  n_timesteps: 2000000
  policy: MlpPolicy
  buffer_size: 50000
  learning_starts: 10000
  batch_size: 256
  train_freq: 4
  gradient_steps: 1
  gamma: 0.96
  learning_rate: 0.0001
  target_update_interval: 10000
  exploration_battles: 100
  exploration_initial_eps: 1.0
  exploration_final_eps: 0.05
  max_grad_norm: 10
  policy_kwargs: dict(features_extractor_class=GridCNN, features_extractor_kwargs=dict(precision='auto'),
    optimizer_kwargs=fast_adam_kwargs())
  env_kwargs:
    n_agents: 8
    n_opponents: 8
    map_size: 12
    max_cycles: 500
    opponent: dqn
    death_ends_return: false
