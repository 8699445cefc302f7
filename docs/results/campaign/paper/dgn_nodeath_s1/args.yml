algo: dgn
env: battle-8v8
n_timesteps: 2000000
seed: 1
log_folder: /root/coolman_runs/paper/dgn_nodeath_s1
eval_freq: 100000
eval_episodes: 5
eval_stochastic: false
eval_respawn: false
eval_env_kwargs: {}
n_eval_envs: 1
log_interval: -1
save_freq: 100000
keep_checkpoints: 3
save_replay_buffer: true
tensorboard_log: ''
conf_file: null
hyperparams: {}
env_kwargs:
  death_ends_return: false
trained_agent: ''
device: auto
num_threads: 2
verbose: 1
no_progress: true
hyperparams_file: /work/main/examples/hyperparams/dgn.yml
resumes:
- from: rl_model_1174016_steps.zip
  agent_steps: 1174016
  n_timesteps: 2000000
  time: '2026-12-21T05:05:14'
