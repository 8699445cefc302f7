battle-8v8:
  n_envs: 4
  n_timesteps: 2000000
  policy: CnnPolicy
  buffer_size: 50000
  learning_starts: 10000
  batch_size: 128
  learning_rate: 3.0e-05
  gamma: 0.96
  tau: 0.01
  train_freq: 3
  gradient_steps: -1
  store_freq: 3
  n_neighbors: 3
  regularization_coef: 0.03
  exploration_decay: 0.996
  exploration_initial_eps: 0.6
  exploration_final_eps: 0.01
  env_kwargs:
    n_agents: 8
    n_opponents: 8
    map_size: 12
    max_cycles: 500
    opponent: dqn
    death_ends_return: false
