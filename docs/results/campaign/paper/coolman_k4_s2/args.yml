algo: coolman_ppo
env: battle-8v8
n_timesteps: 2000000
seed: 2
log_folder: /root/coolman_runs/paper/coolman_k4_s2
eval_freq: 100000
eval_episodes: 5
eval_stochastic: false
eval_respawn: false
eval_env_kwargs: {}
n_eval_envs: 1
log_interval: -1
save_freq: 100000
keep_checkpoints: 3
save_replay_buffer: false
tensorboard_log: ''
conf_file: null
hyperparams:
  policy_kwargs: dict(k_neighbors=4, n_channels=3, position_channels=(7, 8))
env_kwargs: {}
trained_agent: ''
device: auto
num_threads: 1
verbose: 1
no_progress: true
hyperparams_file: /work/main/examples/hyperparams/coolman_ppo.yml
