# Independent PPO (SB3's PPO, one critic per agent's own observation, parameters shared by the team) on the battle,
# in RL Baselines3 Zoo's format. Same units as coolman_ppo.yml: n_timesteps in learner agent-steps, n_steps per slot.
# SB3's CnnPolicy (NatureCNN) cannot encode 13 x 13 float views: the MlpPolicy with the project's GridCNN is used.
# share_features_extractor=False gives the critic its own encoder, as CoolmanPPO's critic has, so that the two differ
# only in the critic's view of the team. GridCNN(precision='auto') and optimizer_kwargs=fast_adam_kwargs() (fused Adam)
# give it the fast path CoolmanPPO has by default.

battle-8v8: &battle-8v8
  # The same settings as coolman_ppo.yml's battle-8v8, so that the comparison is about the critic only.
  n_envs: 4
  n_timesteps: !!float 2e6
  policy: MlpPolicy
  n_steps: 256
  batch_size: 1024
  n_epochs: 4
  gamma: 0.96
  gae_lambda: 0.95
  learning_rate: lin_3e-4
  clip_range: 0.2
  ent_coef: 0.01
  vf_coef: 0.5
  max_grad_norm: 0.5
  policy_kwargs: "dict(features_extractor_class=GridCNN, features_extractor_kwargs=dict(precision='auto'), optimizer_kwargs=fast_adam_kwargs(), share_features_extractor=False)"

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
  # The paper trains every model with Table 3's settings.
  n_envs: 4
  n_timesteps: !!float 16e6
  policy: MlpPolicy
  n_steps: 500                    # ours: one battle per copy and rollout
  batch_size: 128
  gamma: 0.96
  learning_rate: !!float 0.9e-5
  clip_range: 0.6
  policy_kwargs: "dict(features_extractor_class=GridCNN, features_extractor_kwargs=dict(precision='auto'), optimizer_kwargs=fast_adam_kwargs(), share_features_extractor=False)"

battle-14v14:
  n_envs: 2
  n_timesteps: !!float 4e6
  policy: MlpPolicy
  n_steps: 256
  batch_size: 896
  n_epochs: 4
  gamma: 0.96
  gae_lambda: 0.95
  learning_rate: lin_3e-4
  clip_range: 0.2
  ent_coef: 0.01
  vf_coef: 0.5
  max_grad_norm: 0.5
  policy_kwargs: "dict(features_extractor_class=GridCNN, features_extractor_kwargs=dict(precision='auto'), optimizer_kwargs=fast_adam_kwargs(), share_features_extractor=False)"

# --- PettingZoo envs through sb3_coolman.envs.make_parallel_vec_env (zoo.PARALLEL_ENV_IDS; examples/train.py only) ---

simple-spread-n3: &simple-spread-n3
  # The same settings as coolman_ppo.yml's simple-spread-n3 (SB3's defaults but for rollout and minibatch sizes).
  n_envs: 8
  n_timesteps: !!float 2e5
  policy: MlpPolicy
  n_steps: 128
  batch_size: 384
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: !!float 3e-4
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5

battle-v4-selfplay:
  n_envs: 4
  n_timesteps: !!float 2e6
  policy: MlpPolicy
  n_steps: 128
  batch_size: 768
  n_epochs: 4
  gamma: 0.96
  gae_lambda: 0.95
  learning_rate: lin_3e-4
  clip_range: 0.2
  ent_coef: 0.01
  vf_coef: 0.5
  max_grad_norm: 0.5
  policy_kwargs: "dict(features_extractor_class=GridCNN, features_extractor_kwargs=dict(precision='auto'), optimizer_kwargs=fast_adam_kwargs(), share_features_extractor=False)"

simple-spread-n6:
  # simple_spread_v4 with 6 agents and 6 landmarks: the simple-spread-n3 settings, minibatches of whole groups of 6
  <<: *simple-spread-n3
  n_timesteps: !!float 1e6
  batch_size: 768                 # 128 groups of 6 agents (8 copies x 6 agents = 48 slots, 6144 samples per rollout)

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
