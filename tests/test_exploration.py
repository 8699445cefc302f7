"""Q-learning baselines set up like their references: exploration counted in battles, DGN's replay ratio."""

import numpy as np
import pytest

from sb3_coolman.baselines import DGN, BattleDQN
from sb3_coolman.baselines.exploration import battle_epsilon, finished_battles
from sb3_coolman.envs import make_battle_vec_env

BATTLE = dict(n_agents=3, n_opponents=3, map_size=8, max_cycles=20, opponent="scripted")
SMALL_DGN = dict(encoder_arch=[32], n_heads=2, head_dim=8, relation_dim=32)


def test_finished_battles_counts_copies_not_slots_nor_deaths():
    dones = np.array([True, True, True, True, False, False])
    infos = [{"battle": {}}] * 3 + [{"unit_ended": True}, {}, {}]
    assert finished_battles(dones, infos, n_agents=3) == 1
    # a plain env without battle infos: a copy's done counts once
    assert finished_battles(np.array([True, True, False, False]), [{}] * 4, n_agents=2) == 1


def test_battle_epsilon_schedules():
    assert battle_epsilon(0, 0.6, 0.01, decay=0.996) == 0.6
    assert battle_epsilon(100, 0.6, 0.01, decay=0.996) == pytest.approx(0.6 * 0.996**100)
    assert battle_epsilon(10_000, 0.6, 0.01, decay=0.996) == 0.01
    assert battle_epsilon(50, 1.0, 0.05, decay_battles=100) == pytest.approx(0.525)
    assert battle_epsilon(500, 1.0, 0.05, decay_battles=100) == pytest.approx(0.05)
    with pytest.raises(ValueError, match="decay"):
        battle_epsilon(1, 1.0, 0.05)


def test_dgn_epsilon_follows_the_reference_per_battle_whatever_the_budget():
    rates = []
    for budget in (2_000, 200_000):
        env = make_battle_vec_env(n_envs=2, seed=0, **BATTLE)
        model = DGN("MlpPolicy", env, n_neighbors=2, learning_starts=100_000, buffer_size=2_000, policy_kwargs=SMALL_DGN,
                    seed=0, device="cpu")
        model._setup_learn(budget)
        # 100 env steps of 20-step battles in 2 copies: 10 battles
        model.learn(100 * env.num_envs, reset_num_timesteps=False)
        assert model._n_battles == 10
        rates.append(model.exploration_rate)
    assert rates[0] == rates[1] == pytest.approx(0.6 * 0.996**10)


def test_dgn_explores_epsilon_greedily_before_learning_starts():
    env = make_battle_vec_env(n_envs=1, seed=0, **BATTLE)
    model = DGN("MlpPolicy", env, n_neighbors=2, learning_starts=10_000, buffer_size=1_000, policy_kwargs=SMALL_DGN,
                seed=0, device="cpu")
    assert model.exploration_rate == 0.6
    model._setup_learn(1_000)
    model.exploration_rate = 0.0
    actions, _ = model._sample_action(model.learning_starts)
    groups = model._group(model._last_obs)
    greedy = model.policy.q_values(groups, model.policy.compute_neighbors(groups)).argmax(dim=-1).numpy().reshape(-1)
    np.testing.assert_array_equal(actions, greedy)


def test_dgn_replay_ratio_is_one_update_per_stored_joint_transition():
    env = make_battle_vec_env(n_envs=2, seed=0, **BATTLE)
    model = DGN("MlpPolicy", env, n_neighbors=2, learning_starts=0, buffer_size=3_000, batch_size=8,
                policy_kwargs=SMALL_DGN, seed=0, device="cpu")
    assert (model.train_freq.frequency, model.gradient_steps, model.store_freq) == (3, -1, 3)
    model.learn(90 * env.num_envs)
    # 90 env steps: every third stored (30 steps x 2 copies = 60 joint transitions), each paid one gradient step
    assert model.replay_buffer.pos == 30
    assert model._n_updates == 60


def test_battle_dqn_epsilon_decays_over_battles_and_loads_sb3_dqn(tmp_path):
    from stable_baselines3 import DQN

    rates = []
    for budget in (2_000, 200_000):
        env = make_battle_vec_env(n_envs=2, seed=0, **BATTLE)
        model = BattleDQN("MlpPolicy", env, exploration_battles=20, learning_starts=100_000, buffer_size=1_000,
                          policy_kwargs=dict(net_arch=[16]), seed=0, device="cpu")
        model._setup_learn(budget)
        model.learn(100 * env.num_envs, reset_num_timesteps=False)
        assert model._n_battles == 10 and model.n_agents == 3
        rates.append(model.exploration_rate)
    assert rates[0] == rates[1] == pytest.approx(1.0 + (0.05 - 1.0) * 0.5)
    path = tmp_path / "dqn.zip"
    DQN("MlpPolicy", env, buffer_size=100, policy_kwargs=dict(net_arch=[16])).save(path)
    assert isinstance(BattleDQN.load(path, env=env, device="cpu"), BattleDQN)
    with pytest.raises(ValueError, match="not both"):
        BattleDQN("MlpPolicy", env, exploration_battles=5, exploration_decay=0.9)
