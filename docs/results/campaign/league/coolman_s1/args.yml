algo: coolman_ppo
env: battle-8v8-league
n_timesteps: 4000000
seed: 1
log_folder: /root/coolman_runs/league/coolman_s1
eval_freq: 200000
eval_episodes: 5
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
hyperparams: {}
env_kwargs: {}
trained_agent: ''
device: auto
num_threads: 1
verbose: 1
no_progress: true
hyperparams_file: /work/runner2/sb3_coolman/hyperparams/coolman_ppo.yml
resumes:
- from: rl_model_16416_steps.zip
  agent_steps: 16416
  n_timesteps: 4000000
  time: '2026-12-24T01:35:54'
- from: rl_model_2555968_steps.zip
  agent_steps: 2555968
  n_timesteps: 4000000
  time: '2026-12-24T03:59:34'
- from: rl_model_2564192_steps.zip
  agent_steps: 2564192
  n_timesteps: 4000000
  time: '2026-12-24T04:00:46'
