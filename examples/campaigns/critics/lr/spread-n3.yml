# The learning-rate screen before the critic study on simple-spread-n3: every critic of the study (and SB3's PPO) at
# three learning rates, 2 seeds each, at the study's budget and settings (../spread-n3.yml); the same grid and seeds for
# every critic. Each critic then runs the study at the rate whose mean score is highest here.
#   python -m sb3_coolman.campaign examples/campaigns/critics/lr/spread-n3.yml
#   python -m sb3_coolman.campaign.critic_study examples/campaigns/critics/lr/spread-n3.yml --out docs/results/critics/lr-spread-n3
name: critics-lr-spread-n3
description: >-
  Learning rates 1e-4, 3e-4 and 1e-3 for each critic of CoolmanPPO and for SB3's PPO on MPE simple_spread with 3
  agents, 200k agent-steps, 2 seeds; scored by the greedy evaluations during training.

defaults:
  env: simple-spread-n3
  algo: coolman_ppo
  seeds: [0, 1]
  n_timesteps: 200000
  eval_freq: 10000
  eval_episodes: 20
  save_freq: 100000
  evaluate: false

runs:
  - name: heat_lr1e-4
    label: heat, lr 1e-4
    hyperparams: {learning_rate: 1.0e-4, policy_kwargs: "dict(k_neighbors=2, critic='heat')"}
  - name: heat_lr3e-4
    label: heat, lr 3e-4
    hyperparams: {learning_rate: 3.0e-4, policy_kwargs: "dict(k_neighbors=2, critic='heat')"}
  - name: heat_lr1e-3
    label: heat, lr 1e-3
    hyperparams: {learning_rate: 1.0e-3, policy_kwargs: "dict(k_neighbors=2, critic='heat')"}
  - name: local_lr1e-4
    label: local, lr 1e-4
    hyperparams: {learning_rate: 1.0e-4, policy_kwargs: "dict(k_neighbors=2, critic='local')"}
  - name: local_lr3e-4
    label: local, lr 3e-4
    hyperparams: {learning_rate: 3.0e-4, policy_kwargs: "dict(k_neighbors=2, critic='local')"}
  - name: local_lr1e-3
    label: local, lr 1e-3
    hyperparams: {learning_rate: 1.0e-3, policy_kwargs: "dict(k_neighbors=2, critic='local')"}
  - name: mean_lr1e-4
    label: mean, lr 1e-4
    hyperparams: {learning_rate: 1.0e-4, policy_kwargs: "dict(k_neighbors=2, critic='mean')"}
  - name: mean_lr3e-4
    label: mean, lr 3e-4
    hyperparams: {learning_rate: 3.0e-4, policy_kwargs: "dict(k_neighbors=2, critic='mean')"}
  - name: mean_lr1e-3
    label: mean, lr 1e-3
    hyperparams: {learning_rate: 1.0e-3, policy_kwargs: "dict(k_neighbors=2, critic='mean')"}
  - name: concat_lr1e-4
    label: concat, lr 1e-4
    hyperparams: {learning_rate: 1.0e-4, policy_kwargs: "dict(k_neighbors=2, critic='concat')"}
  - name: concat_lr3e-4
    label: concat, lr 3e-4
    hyperparams: {learning_rate: 3.0e-4, policy_kwargs: "dict(k_neighbors=2, critic='concat')"}
  - name: concat_lr1e-3
    label: concat, lr 1e-3
    hyperparams: {learning_rate: 1.0e-3, policy_kwargs: "dict(k_neighbors=2, critic='concat')"}
  - name: attention_lr1e-4
    label: attention, lr 1e-4
    hyperparams: {learning_rate: 1.0e-4, policy_kwargs: "dict(k_neighbors=2, critic='attention')"}
  - name: attention_lr3e-4
    label: attention, lr 3e-4
    hyperparams: {learning_rate: 3.0e-4, policy_kwargs: "dict(k_neighbors=2, critic='attention')"}
  - name: attention_lr1e-3
    label: attention, lr 1e-3
    hyperparams: {learning_rate: 1.0e-3, policy_kwargs: "dict(k_neighbors=2, critic='attention')"}
  - name: ppo_lr1e-4
    label: SB3 PPO, lr 1e-4
    algo: ppo
    hyperparams: {learning_rate: 1.0e-4}
  - name: ppo_lr3e-4
    label: SB3 PPO, lr 3e-4
    algo: ppo
    hyperparams: {learning_rate: 3.0e-4}
  - name: ppo_lr1e-3
    label: SB3 PPO, lr 1e-3
    algo: ppo
    hyperparams: {learning_rate: 1.0e-3}
