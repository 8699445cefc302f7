"""Tests of sb3_coolman.evaluation: the statistics, the paper's metrics, and every kind of model."""

import math

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from scipy import stats

from sb3_coolman.envs.opponents import ATTACK_ACTION_BASE
from sb3_coolman.evaluation import (
    bootstrap_ratio_interval,
    evaluate_battle,
    format_results,
    summarize_episodes,
    t_interval,
    wilson_interval,
)

SHORT_BATTLE = dict(n_agents=4, n_opponents=4, map_size=10, max_cycles=40)


# ---------------------------------------------------------------------------------------------------------------------
# Statistics
# ---------------------------------------------------------------------------------------------------------------------


def test_t_interval_matches_scipy():
    values = np.array([0.1, 0.5, 0.3, 0.9, 0.4])
    expected = stats.t.interval(0.95, len(values) - 1, loc=values.mean(), scale=stats.sem(values))
    np.testing.assert_allclose(t_interval(values), expected)
    assert t_interval([2.0, 2.0, 2.0]) == (2.0, 2.0)
    assert all(math.isnan(bound) for bound in t_interval([1.0]))


def test_wilson_interval_known_values():
    # Wilson 95% intervals (z = 1.95996): 0/10 -> [0, 0.2775], 5/10 -> [0.2366, 0.7634], 10/10 -> [0.7225, 1]
    np.testing.assert_allclose(wilson_interval(0, 10), (0.0, 0.27753), atol=1e-4)
    np.testing.assert_allclose(wilson_interval(5, 10), (0.23659, 0.76341), atol=1e-4)
    np.testing.assert_allclose(wilson_interval(10, 10), (0.72247, 1.0), atol=1e-4)
    assert all(math.isnan(bound) for bound in wilson_interval(0, 0))


def test_bootstrap_ratio_interval_brackets_the_ratio_and_handles_no_deaths():
    rng = np.random.default_rng(0)
    hits = rng.poisson(6.0, size=60)
    expired = rng.poisson(3.0, size=60)
    low, high = bootstrap_ratio_interval(hits, expired)
    ratio = hits.sum() / expired.sum()
    assert low < ratio < high
    assert high - low < 1.5  # 60 episodes pin a ratio near 2 down to well under +-1
    # no deaths at all: the ratio is unbounded above
    low, high = bootstrap_ratio_interval([3, 1, 2], [0, 0, 0])
    assert math.isinf(high) and math.isinf(low)
    results = summarize_episodes(
        [
            dict(mean_reward=0.1, mean_reward_per_live_agent_step=0.1, team_reward=1.0, hits=2, expired=0,
                 episode_length=10, winner="red", n_agents=1, n_opponents=2, survivors=1, opponent_survivors=0,
                 max_cycles=10),
            dict(mean_reward=0.3, mean_reward_per_live_agent_step=0.3, team_reward=3.0, hits=2, expired=0,
                 episode_length=10, winner="red", n_agents=1, n_opponents=2, survivors=1, opponent_survivors=0,
                 max_cycles=10),
        ]
    )
    assert math.isinf(results["kd_ratio"]) and results["win_rate"] == 1.0
    np.testing.assert_allclose(results["mean_reward"], 0.2)


# ---------------------------------------------------------------------------------------------------------------------
# Models used as learners
# ---------------------------------------------------------------------------------------------------------------------


class AttackEverywhereGroupModel:
    """A group model (acts_on_groups) that records the shapes it is given and makes every agent attack."""

    acts_on_groups = True
    observation_space = spaces.Box(0.0, 2.0, shape=(13, 13, 9), dtype=np.float32)
    action_space = spaces.Discrete(21)

    def __init__(self) -> None:
        self.shapes = []

    def predict(self, observation, state=None, episode_start=None, deterministic=False):
        self.shapes.append(observation.shape)
        return np.full(observation.shape[:2], ATTACK_ACTION_BASE + 3), state


class WrongShapeModel:
    observation_space = spaces.Box(0.0, 2.0, shape=(13, 13, 5), dtype=np.float32)
    action_space = spaces.Discrete(21)

    def predict(self, observation, state=None, episode_start=None, deterministic=False):
        raise AssertionError("must not be called")


# ---------------------------------------------------------------------------------------------------------------------
# evaluate_battle
# ---------------------------------------------------------------------------------------------------------------------


def test_evaluate_random_team_metrics_are_consistent():
    results = evaluate_battle("random", n_episodes=4, opponent="scripted", **SHORT_BATTLE)
    assert results["n_episodes"] == 4 and len(results["episodes"]) == 4
    assert (results["n_agents"], results["n_opponents"], results["opponent"]) == (4, 4, "scripted")
    for episode in results["episodes"]:
        # paper footnote 2 over the whole 40-step test episode, however early the battle ended
        assert episode["mean_reward"] == pytest.approx(episode["team_reward"] / (4 * 40))
        # the reward summed from the vec env equals the env's own bookkeeping
        assert episode["team_reward"] == pytest.approx(episode["battle_team_reward"], abs=1e-6)
        assert episode["live_agent_steps"] <= 4 * episode["episode_length"]
        assert episode["expired"] == 4 - episode["survivors"]  # no respawn: every death removes an agent
        if episode["expired"] == 0:
            assert episode["mean_reward_per_live_agent_step"] == pytest.approx(episode["mean_reward"])
        assert episode["episode_length"] <= 40
    assert results["win_rate"] + results["draw_rate"] + results["loss_rate"] == pytest.approx(1.0)
    for metric in ("mean_reward", "hits", "expired", "episode_length", "win_rate"):
        low, high = results[f"{metric}_ci"]
        assert low <= results[metric] <= high
    assert "mean_reward" in format_results(results)
    # pooled: the total reward over n_agents x max_cycles x episodes
    total = sum(episode["team_reward"] for episode in results["episodes"])
    assert results["mean_reward"] == pytest.approx(total / (4 * 40 * 4))


def test_mean_reward_does_not_reward_dying_early():
    # same kills and deaths, one battle lost at step 16, the other at step 40: the paper's figure is the same
    def episode(length):
        return dict(mean_reward=-0.5 / (8 * 500), mean_reward_per_live_agent_step=0.0, team_reward=19.9, hits=4,
                    expired=8, episode_length=length, winner="blue", n_agents=8, n_opponents=8, survivors=0,
                    opponent_survivors=4, max_cycles=500)

    early, late = summarize_episodes([episode(16)] * 2), summarize_episodes([episode(40)] * 2)
    assert early["mean_reward"] == late["mean_reward"] == pytest.approx(19.9 / (8 * 500))


def test_wipe_out_without_respawn_counts_the_unplayed_steps_as_zero():
    results = evaluate_battle("random", n_episodes=3, opponent="scripted", n_agents=4, n_opponents=4, map_size=10,
                              max_cycles=150, seed=1)
    short = [episode for episode in results["episodes"] if episode["episode_length"] < 150]
    assert short, "the scripted team wipes out a random one before the time limit"
    for episode in results["episodes"]:
        assert episode["mean_reward"] == pytest.approx(episode["team_reward"] / (4 * 150))


def test_count_intervals_stay_non_negative_and_one_episode_has_none():
    # a rare count: the symmetric t interval would reach below zero
    episodes = [
        dict(mean_reward=0.0, mean_reward_per_live_agent_step=0.0, team_reward=0.0, hits=hits, expired=0,
             episode_length=10, winner="draw", n_agents=2, n_opponents=2, survivors=2, opponent_survivors=2,
             max_cycles=10)
        for hits in (0, 0, 0, 0, 3)
    ]
    results = summarize_episodes(episodes)
    assert results["hits_ci"][0] == 0.0 and results["hits_ci"][1] > results["hits"]
    raw_low = stats.t.interval(0.95, 4, loc=0.6, scale=stats.sem([0, 0, 0, 0, 3]))[0]
    assert raw_low < 0.0
    single = summarize_episodes(episodes[-1:])
    text = format_results(single)
    assert "nan" not in text and "no interval: 1 episode" in text


def test_random_team_dies_against_scripted_without_respawn():
    # the scripted team hunts; a random team loses units, which the per-live-agent-step reward accounts for
    results = evaluate_battle("random", n_episodes=3, opponent="scripted", n_agents=4, n_opponents=4, map_size=10,
                              max_cycles=150)
    assert results["expired"] > results["hits"]
    dying = [episode for episode in results["episodes"] if episode["expired"] > 0]
    assert dying and all(episode["live_agent_steps"] < 4 * episode["episode_length"] for episode in dying)


def test_evaluation_is_reproducible_and_splits_episodes_over_copies():
    first = evaluate_battle("random", n_episodes=5, n_envs=2, seed=3, opponent="random", **SHORT_BATTLE)
    second = evaluate_battle("random", n_episodes=5, n_envs=2, seed=3, opponent="random", **SHORT_BATTLE)
    assert first["n_episodes"] == 5
    assert first["episodes"] == second["episodes"]


def test_group_model_gets_whole_teams_and_any_team_size():
    model = AttackEverywhereGroupModel()
    results = evaluate_battle(model, n_episodes=2, n_envs=2, respawn=True, opponent="random", n_agents=3,
                              n_opponents=3, map_size=10, max_cycles=10)
    assert set(model.shapes) == {(2, 3, 13, 13, 9)}
    assert results["episode_length"] == 10 and results["n_agents"] == 3


def test_per_agent_sb3_models_trained_on_n_agents_run_on_m():
    from stable_baselines3 import DQN, PPO

    from sb3_coolman.common.torch_layers import GridCNN
    from sb3_coolman.envs import make_battle_vec_env

    th.manual_seed(0)
    train_env = make_battle_vec_env(n_envs=1, seed=0, n_agents=2, n_opponents=2, map_size=8, max_cycles=10)
    kwargs = dict(policy_kwargs=dict(features_extractor_class=GridCNN), device="cpu", seed=0)
    models = (PPO("MlpPolicy", train_env, n_steps=8, batch_size=8, **kwargs),
              DQN("MlpPolicy", train_env, buffer_size=1_000, **kwargs))
    for model in models:
        # trained on 2 agents, evaluated on 5 (a per-agent actor does not care about N)
        results = evaluate_battle(model, n_episodes=1, opponent="random", n_agents=5, n_opponents=5, map_size=10,
                                  max_cycles=12)
        assert results["n_agents"] == 5 and results["episodes"][0]["episode_length"] <= 12


def test_coolman_ppo_is_evaluated_on_its_per_agent_actor():
    from sb3_coolman import CoolmanPPO
    from sb3_coolman.envs import make_battle_vec_env

    env = make_battle_vec_env(n_envs=1, seed=0, n_agents=4, n_opponents=4, map_size=10, max_cycles=10)
    model = CoolmanPPO("CnnPolicy", env, n_steps=8, batch_size=16, seed=0)
    results = evaluate_battle(model, n_episodes=1, opponent="random", n_agents=6, n_opponents=6, map_size=10,
                              max_cycles=10)
    assert results["n_agents"] == 6 and results["episode_length"] == 10


def test_dgn_is_evaluated_as_a_group_model():
    from sb3_coolman.baselines import DGN
    from sb3_coolman.envs import make_battle_vec_env

    env = make_battle_vec_env(n_envs=1, seed=0, n_agents=4, n_opponents=4, map_size=10, max_cycles=10)
    model = DGN("CnnPolicy", env, buffer_size=1_000, seed=0)
    results = evaluate_battle(model, n_episodes=1, opponent="random", n_agents=6, n_opponents=6, map_size=10,
                              max_cycles=10)
    assert results["n_agents"] == 6


def test_bad_inputs_are_refused_clearly():
    with pytest.raises(ValueError, match="predict"):
        evaluate_battle(object(), n_episodes=1, **SHORT_BATTLE)
    with pytest.raises(ValueError, match="shape"):
        evaluate_battle(WrongShapeModel(), n_episodes=1, **SHORT_BATTLE)
    with pytest.raises(ValueError, match="n_episodes"):
        evaluate_battle("random", n_episodes=0, **SHORT_BATTLE)
    with pytest.raises(ValueError, match="'random'"):
        evaluate_battle("scripted", n_episodes=1, **SHORT_BATTLE)
    with pytest.raises(ValueError, match="confidence"):
        evaluate_battle("random", n_episodes=1, confidence=95, **SHORT_BATTLE)
