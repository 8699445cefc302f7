simple-spread-n3:
  n_envs: 8
  n_timesteps: 200000
  policy: MlpPolicy
  n_steps: 128
  batch_size: 384
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: 0.0003
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  tau: 1.0
  policy_kwargs: dict(k_neighbors=2, critic='heat')
  env_kwargs:
    N: 3
    max_cycles: 25
    continuous_actions: false
