algo: coolman_ppo
env: simple-spread-n3
n_timesteps: 200000
seed: 3
log_folder: /root/coolman_runs/critics-spread-n3/heat_tau1_s3
eval_freq: 10000
eval_episodes: 20
eval_stochastic: false
eval_respawn: false
eval_env_kwargs: {}
n_eval_envs: 1
log_interval: -1
save_freq: 100000
keep_checkpoints: 1
save_replay_buffer: false
tensorboard_log: ''
conf_file: null
hyperparams:
  tau: 1.0
  policy_kwargs: dict(k_neighbors=2, critic='heat')
env_kwargs: {}
trained_agent: ''
device: auto
num_threads: 1
verbose: 1
no_progress: true
hyperparams_file: /work/runner3/sb3_coolman/hyperparams/coolman_ppo.yml
resumes:
- from: rl_model_193560_steps.zip
  agent_steps: 193560
  n_timesteps: 200000
  time: '2026-12-24T06:24:44'
