# The critic study on MPE simple_spread, N = 6 (6 agents, 6 landmarks): the five critics of CoolmanPPO, SB3's PPO, and
# heat / local at tau = 1, 5 seeds each (see spread-n3.yml for the layout and the statistics command).
#   python -m sb3_coolman.campaign examples/campaigns/critics/spread-n6.yml
# The settings are the simple-spread-n6 presets, the same for every critic. K = 3 of the 5 teammates.
# Budget: 1M agent-steps. At 200k the mean training return of every critic still rises (docs/results/mpe_critic.md's
# N = 6 runs: SB3 PPO -39.1 at 10k, -36.4 at 200k); the evaluations of these runs show whether 1M is flat.
name: critics-spread-n6
description: >-
  The five group critics of CoolmanPPO, SB3's PPO, and heat / local with tau = 1 on MPE simple_spread with 6 agents,
  1M agent-steps, 5 seeds; scored by the greedy evaluations during training (20 episodes every 50k agent-steps).

defaults:
  env: simple-spread-n6
  algo: coolman_ppo
  seeds: [0, 1, 2, 3, 4]
  n_timesteps: 1000000
  eval_freq: 50000
  eval_episodes: 20
  save_freq: 250000
  evaluate: false                 # scored by the evaluations during training (evaluations.npz)

runs:
  - name: heat
    label: heat
    hyperparams: {policy_kwargs: "dict(k_neighbors=3, critic='heat')"}
  - name: local
    label: local
    hyperparams: {policy_kwargs: "dict(k_neighbors=3, critic='local')"}
  - name: mean
    label: mean
    hyperparams: {policy_kwargs: "dict(k_neighbors=3, critic='mean')"}
  - name: concat
    label: concat
    hyperparams: {policy_kwargs: "dict(k_neighbors=3, critic='concat')"}
  - name: attention
    label: attention
    hyperparams: {policy_kwargs: "dict(k_neighbors=3, critic='attention')"}
  - name: ppo
    label: SB3 PPO
    algo: ppo
  - name: heat_tau1
    label: heat, tau = 1
    hyperparams: {tau: 1.0, policy_kwargs: "dict(k_neighbors=3, critic='heat')"}
  - name: local_tau1
    label: local, tau = 1
    hyperparams: {tau: 1.0, policy_kwargs: "dict(k_neighbors=3, critic='local')"}

plots:
  - name: curves
    runs: [heat, local, mean, concat, attention, ppo, heat_tau1, local_tau1]
    source: eval
