# The critic study on MPE simple_spread, N = 3, with Box actions (five forces in [0, 1], SB3's diagonal Gaussian
# actor): the five critics of CoolmanPPO, SB3's PPO, and heat / local at tau = 1, 5 seeds each (see spread-n3.yml for
# the layout and the statistics command).
#   python -m sb3_coolman.campaign examples/campaigns/critics/spread-n3-continuous.yml
# The settings are the simple-spread-n3-continuous presets (those of simple-spread-n3), the same for every critic.
# Budget: 200k agent-steps, as the discrete task (benchmarks/results/mpe_continuous: heat -20.25, PPO -20.61 there).
name: critics-spread-n3-continuous
description: >-
  The five group critics of CoolmanPPO, SB3's PPO, and heat / local with tau = 1 on MPE simple_spread with 3 agents
  and Box actions, 200k agent-steps, 5 seeds; scored by the greedy evaluations during training (20 episodes every
  10k agent-steps).

defaults:
  env: simple-spread-n3-continuous
  algo: coolman_ppo
  seeds: [0, 1, 2, 3, 4]
  n_timesteps: 200000
  eval_freq: 10000
  eval_episodes: 20
  save_freq: 100000
  evaluate: false                 # scored by the evaluations during training (evaluations.npz)

runs:
  - name: heat
    label: heat
    hyperparams: {policy_kwargs: "dict(k_neighbors=2, critic='heat')"}
  - name: local
    label: local
    hyperparams: {policy_kwargs: "dict(k_neighbors=2, critic='local')"}
  - name: mean
    label: mean
    hyperparams: {policy_kwargs: "dict(k_neighbors=2, critic='mean')"}
  - name: concat
    label: concat
    hyperparams: {policy_kwargs: "dict(k_neighbors=2, critic='concat')"}
  - name: attention
    label: attention
    hyperparams: {policy_kwargs: "dict(k_neighbors=2, critic='attention')"}
  - name: ppo
    label: SB3 PPO
    algo: ppo
  - name: heat_tau1
    label: heat, tau = 1
    hyperparams: {tau: 1.0, policy_kwargs: "dict(k_neighbors=2, critic='heat')"}
  - name: local_tau1
    label: local, tau = 1
    hyperparams: {tau: 1.0, policy_kwargs: "dict(k_neighbors=2, critic='local')"}

plots:
  - name: curves
    runs: [heat, local, mean, concat, attention, ppo, heat_tau1, local_tau1]
    source: eval
