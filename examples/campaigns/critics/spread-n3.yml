# The critic study on MPE simple_spread, N = 3: one CoolmanPPO with each of its five critics, SB3's PPO, and the heat
# and local critics without the soft target (tau = 1: the target critic is the critic), 5 seeds each, at one budget.
#   python -m sb3_coolman.campaign examples/campaigns/critics/spread-n3.yml --dry-run
#   python -m sb3_coolman.campaign examples/campaigns/critics/spread-n3.yml
#   python -m sb3_coolman.campaign.critic_study examples/campaigns/critics/*.yml     # statistics over all the tasks
# The settings are the simple-spread-n3 presets (sb3_coolman/hyperparams/*.yml: SB3's PPO defaults but for the rollout
# and minibatch sizes), the same for every critic; only policy_kwargs' critic (and tau) changes.
# Budget: 200k agent-steps, where the mean training return of SB3's PPO, the local and the heat critic moves by less
# than its seed-to-seed spread over the last 40k (docs/results/mpe_critic.md's runs).
name: critics-spread-n3
description: >-
  The five group critics of CoolmanPPO, SB3's PPO, and heat / local with tau = 1 on MPE simple_spread with 3 agents,
  200k agent-steps, 5 seeds; scored by the greedy evaluations during training (20 episodes every 10k agent-steps).

defaults:
  env: simple-spread-n3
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
