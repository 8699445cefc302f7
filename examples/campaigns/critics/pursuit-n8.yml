# The critic study on MAgent2's adversarial_pursuit (8 learning predators tag 16 random prey on a 26 x 26 map,
# 300-step episodes): the five critics of CoolmanPPO, SB3's PPO, and heat / local at tau = 1, 5 seeds each (see
# spread-n3.yml for the layout and the statistics command).
#   python -m sb3_coolman.campaign examples/campaigns/critics/pursuit-n8.yml
# The settings are the adversarial-pursuit-n8 presets (an MLP on the flattened view), the same for every critic.
# Budget: 1M agent-steps (about 420 episodes of 300 steps x 8 predators).
name: critics-pursuit-n8
description: >-
  The five group critics of CoolmanPPO, SB3's PPO, and heat / local with tau = 1 on MAgent2's adversarial pursuit
  with 8 predators, 1M agent-steps, 5 seeds; scored by the greedy evaluations during training (20 episodes every
  50k agent-steps).

defaults:
  env: adversarial-pursuit-n8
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
