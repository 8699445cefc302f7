# CoolmanPPO hyperparameters, in RL Baselines3 Zoo's format: one entry per env id (sb3_coolman/zoo/envs.py, ENV_IDS).
#
# Units: n_timesteps counts learner agent-steps (samples); n_steps is steps per vec-env slot and rollout, so one
# rollout holds n_steps * n_envs * n_agents samples; batch_size counts samples and must be a multiple of n_agents
# (the grouped buffer yields whole (step, battle copy) groups). Schedules: "lin_<initial value>" decays linearly to 0.
# policy_kwargs are a Python expression (names available: dict, nn, th, GridCNN). position_channels=(7, 8) names the
# observation's (x, y) channels: the critic picks neighbours by position above max_dense_agents (32) agents, so a
# model trained here can be deployed on large teams (examples/scale.py) as it is.
# Any entry can be overridden on the command line (--hyperparams key:value) or replaced (-conf FILE).

battle-8v8: &battle-8v8
  # Defaults chosen by reasoning (each line says why), not by a search: tuning/ runs the Optuna search over K, the
  # clip range and the learning rate; pass its YAML with -conf. The paper's own values are in battle-8v8-paper.
  n_envs: 4                       # 4 battle copies x 8 agents = 32 slots; more copies decorrelate a rollout
  n_timesteps: !!float 2e6        # 500 battles of 500 steps x 8 agents
  policy: CnnPolicy               # GridCNN encoder (Table 3: 3 conv layers, 512 -> 128) for actor and critic
  n_steps: 256                    # 256 x 32 = 8192 samples per rollout; half a battle per copy (battles last 500)
  batch_size: 1024                # 128 groups of 8 agents per minibatch: 8 minibatches per epoch
  n_epochs: 4                     # fewer epochs than SB3's 10: a shared actor sees 8 correlated samples per step
  gamma: 0.96                     # Table 3's discount: a 25-step horizon, about the length of an engagement
  gae_lambda: 0.95
  learning_rate: lin_3e-4         # Adam at SB3's PPO rate, decayed to 0 (Table 3's 0.9e-5 is in battle-8v8-paper)
  clip_range: 0.2                 # PPO's usual value; Table 3's 0.6 is DGN's exploration epsilon (see DESIGN.md)
  ent_coef: 0.01                  # keeps the 21-way policy exploring against a fixed opponent
  vf_coef: 0.5
  max_grad_norm: 0.5
  tau: 0.01                       # Table 3's beta: Polyak update of the target critic after every gradient step
  # Table 2's neighbourhood size K = 2, Table 3's M = 3
  policy_kwargs: "dict(k_neighbors=2, n_channels=3, position_channels=(7, 8))"

battle-8v8-league:
  # battle-8v8's settings, trained against a league (sb3_coolman.envs.League): each battle copy draws its opponent at
  # every battle start from the ladder's scripted tactics and DQN teams (fixed_weight) and a pool of the learner's own
  # frozen snapshots, the members it loses to most drawn most often; evaluation plays the DQN team
  <<: *battle-8v8
  n_timesteps: !!float 4e6        # 1,000 battles of 500 steps x 8 agents
  league:
    fixed_weight: 0.5             # half the battles against fixed opponents, half against snapshots
    max_snapshots: 8              # the pool's bound: the oldest snapshot leaves first
    prioritized: true             # draw members by (1 - the learner's win rate)^2
    snapshot_every: 10            # rollouts between snapshots (82k agent-steps at 8,192 samples per rollout)

battle-8v8-paper:
  # Table 3 as written; every line the paper does not give is marked "ours" (or SB3's default, named).
  # The env id itself is Table 2 as written: attack_opponent_reward 0 (sb3_coolman/zoo/envs.py, ENV_IDS).
  n_envs: 4                       # ours (the paper does not say how many battles run at once)
  n_timesteps: !!float 16e6       # the paper's 4000 episodes x 500 steps x 8 agents
  policy: CnnPolicy               # Table 3: 3 CNN layers, encoder units (512, 128)
  n_steps: 500                    # ours: one whole battle per copy and rollout (the paper gives no rollout length)
  batch_size: 128                 # Table 3
  n_epochs: 10                    # SB3's default (the paper gives no number of epochs)
  gamma: 0.96                     # Table 3
  gae_lambda: 0.95                # SB3's default (eq. 21 has lambda, the paper gives no value)
  learning_rate: !!float 0.9e-5   # Table 3: Adam, lr 0.9e-5
  clip_range: 0.6                 # Table 3's "epsilon 0.6", read as PPO's clip range
  ent_coef: 0.0                   # SB3's default (the paper has no entropy term)
  vf_coef: 0.5                    # SB3's default (eq. 19 weights the critic loss by nothing; ours)
  max_grad_norm: 0.5              # SB3's default (the paper does not clip)
  tau: 0.01                       # Table 3's beta
  # Table 2: K = 2; Table 3: 3 communication channels; eq. 9 divides the attention logits by d, "the dimension of
  # hidden state" = the encoder's 128 (attention_temperature 128; our default is sqrt(attention_dim), see DEVIATIONS)
  policy_kwargs: "dict(k_neighbors=2, n_channels=3, position_channels=(7, 8), critic_kwargs=dict(attention_temperature=128.0))"

battle-14v14:
  # Table 1's second training setting: 14 v 14 on a 21 x 21 map, trained with K = 4.
  n_envs: 2                       # 2 copies x 14 agents = 28 slots
  n_timesteps: !!float 4e6
  policy: CnnPolicy
  n_steps: 256                    # 256 x 28 = 7168 samples per rollout
  batch_size: 896                 # 64 groups of 14 agents (a multiple of n_agents = 14)
  n_epochs: 4
  gamma: 0.96
  gae_lambda: 0.95
  learning_rate: lin_3e-4
  clip_range: 0.2
  ent_coef: 0.01
  vf_coef: 0.5
  max_grad_norm: 0.5
  tau: 0.01
  # Table 1: the 14-agent model was trained with N = 4
  policy_kwargs: "dict(k_neighbors=4, n_channels=3, position_channels=(7, 8))"

# --- PettingZoo envs through sb3_coolman.envs.make_parallel_vec_env (zoo.PARALLEL_ENV_IDS; examples/train.py only) ---

simple-spread-n3: &simple-spread-n3
  # MPE's simple_spread_v4, N = 3 (pip install 'sb3_coolman[mpe]'). Untuned: SB3's PPO defaults but for the rollout
  # and minibatch sizes, the same as ppo.yml's entry, so that the two differ in the critic only.
  n_envs: 8                       # 8 copies x 3 agents = 24 slots
  n_timesteps: !!float 2e5
  policy: MlpPolicy
  n_steps: 128                    # 128 x 24 = 3072 samples per rollout (about 5 episodes of 25 steps per copy)
  batch_size: 384                 # 128 groups of 3 agents
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: !!float 3e-4
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  tau: 0.01                       # CoolmanPPO's default (Table 3's beta)
  policy_kwargs: "dict(k_neighbors=2)"   # K = 2: both teammates

battle-v4-selfplay:
  # MAgent2's stock battle_v4, 16 x 16 map (6 v 6), both teams learn with one shared policy; a critic group per team.
  n_envs: 4                       # 4 copies x 2 teams x 6 agents = 48 slots
  n_timesteps: !!float 2e6
  policy: CnnPolicy               # GridCNN on the (13, 13, 9) minimap-mode view
  n_steps: 128                    # 128 x 48 = 6144 samples per rollout
  batch_size: 768                 # 128 groups of 6 agents
  n_epochs: 4
  gamma: 0.96
  gae_lambda: 0.95
  learning_rate: lin_3e-4
  clip_range: 0.2
  ent_coef: 0.01
  vf_coef: 0.5
  max_grad_norm: 0.5
  tau: 0.01
  # position_channels come from the env (minimap mode: the last two channels, (7, 8))
  policy_kwargs: "dict(k_neighbors=2, n_channels=3)"

simple-spread-n6:
  # simple_spread_v4 with 6 agents and 6 landmarks: the simple-spread-n3 settings, minibatches of whole groups of 6
  <<: *simple-spread-n3
  n_timesteps: !!float 1e6
  batch_size: 768                 # 128 groups of 6 agents (8 copies x 6 agents = 48 slots, 6144 samples per rollout)
  tau: 0.01
  policy_kwargs: "dict(k_neighbors=3)"   # K = 3 of the 5 teammates

adversarial-pursuit-n8:
  # MAgent2's adversarial_pursuit_v4, 26 x 26 map: 8 learning predators against 16 random prey, 300-step episodes.
  # Untuned: the simple-spread-n3 settings on the flattened (10, 10, 9) view, an entropy bonus for the 13 actions
  <<: *simple-spread-n3
  n_envs: 4                       # 4 copies x 8 predators = 32 slots
  n_timesteps: !!float 1e6
  n_steps: 128                    # 128 x 32 = 4096 samples per rollout
  batch_size: 512                 # 64 groups of 8 agents
  n_epochs: 4
  ent_coef: 0.01
  tau: 0.01
  # position_channels come from the env (minimap mode: the last two channels, (7, 8))
  policy_kwargs: "dict(k_neighbors=3)"

simple-spread-n3-continuous:
  # simple_spread_v4 with Box actions (continuous_actions=True): the same settings, SB3's diagonal Gaussian actor
  <<: *simple-spread-n3

multiwalker-n3:
  # SISL's multiwalker_v10, 3 walkers (pip install 'sb3_coolman[sisl]'): Box actions, SB3's diagonal Gaussian actor.
  # Untuned: the simple-spread-n3 settings with longer rollouts for 500-step episodes
  <<: *simple-spread-n3
  n_timesteps: !!float 1e6
  n_steps: 256                    # 256 x 24 slots = 6144 samples per rollout
  batch_size: 384
