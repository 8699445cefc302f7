"""Tests of make_battle_vec_env: slots, infos, dead slots, time limits, seeding, SB3 compatibility."""

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.vec_env import VecEnv, VecMonitor

from sb3_coolman.envs import (
    BattleEnv,
    BattleVecEnv,
    BlackDeathWrapper,
    Opponent,
    OpponentInputs,
    make_battle_vec_env,
    positions_from_observations,
)
from sb3_coolman.envs.opponents import NOOP_ACTION

SMALL = dict(n_agents=3, n_opponents=3, map_size=8, max_cycles=12)
ZERO_REWARDS = dict(step_reward=0.0, kill_reward=0.0, dead_penalty=-0.01, attack_penalty=0.0, attack_opponent_reward=0.0)


class StayOpponent(Opponent):
    def act(self, inputs: OpponentInputs) -> np.ndarray:
        return np.full(inputs.n_units, NOOP_ACTION)


def stay(vec_env):
    return np.full(vec_env.num_envs, NOOP_ACTION)


def test_layout_and_attributes():
    vec_env = make_battle_vec_env(n_envs=2, seed=0, **SMALL)
    assert isinstance(vec_env, VecMonitor) and isinstance(vec_env.venv, BattleVecEnv)
    assert vec_env.num_envs == 6 and vec_env.n_agents == 3 and vec_env.n_envs == 2
    assert vec_env.observation_space.shape == (13, 13, 9) and vec_env.action_space.n == 21
    observations = vec_env.reset()
    assert observations.shape == (6, 13, 13, 9) and observations.dtype == np.float32
    battle_envs = vec_env.battle_envs
    assert len(battle_envs) == 2 and all(isinstance(env, BattleEnv) for env in battle_envs)
    assert battle_envs[0] is not battle_envs[1]
    assert vec_env.get_attr("map_size") == [8] * 6
    assert vec_env.env_method("battle_stats", indices=[0])[0]["n_agents"] == 3
    assert make_battle_vec_env(n_envs=1, monitor=False, **SMALL).n_agents == 3


def test_slot_is_copy_times_n_agents_plus_agent():
    vec_env = make_battle_vec_env(n_envs=3, seed=1, **{**SMALL, "opponent": "scripted"})
    observations = vec_env.reset()
    rng = np.random.default_rng(0)
    for _ in range(20):
        cells = positions_from_observations(observations, map_size=8)
        for copy, env in enumerate(vec_env.battle_envs):
            # learner_positions() is in slot order red_0, red_1, ...
            np.testing.assert_array_equal(cells[copy * 3 : copy * 3 + 3], env.learner_positions())
        observations, *_ = vec_env.step(rng.integers(0, 21, vec_env.num_envs))


def test_alive_and_died_infos_with_respawn_when_deaths_do_not_end_returns():
    # the paper's reading (death_ends_return=False, the default); the death rule is in tests/test_death_ends_return.py
    vec_env = make_battle_vec_env(n_envs=2, seed=0, death_ends_return=False,
                                  **{**SMALL, "opponent": "scripted", "max_cycles": 30}, **ZERO_REWARDS)
    vec_env.reset()
    n_deaths = 0
    for _ in range(29):
        observations, rewards, dones, infos = vec_env.step(stay(vec_env))
        assert not dones.any()
        for slot, info in enumerate(infos):
            assert info["alive"] is True
            if info["died"]:
                n_deaths += 1
                assert rewards[slot] == pytest.approx(-0.01)
                assert observations[slot][6, 6, 1] == 1.0, "the fresh unit's observation"
                assert "terminal_observation" not in info
    assert n_deaths > 0


def test_time_limit_end_with_respawn():
    # deaths do not end returns here, so that every slot ends with the battle (the default is tested elsewhere)
    vec_env = make_battle_vec_env(n_envs=2, seed=0, death_ends_return=False, **{**SMALL, "opponent": "scripted"})
    vec_env.reset()
    rewards_sum = np.zeros(vec_env.num_envs)
    for step in range(12):
        observations, rewards, dones, infos = vec_env.step(stay(vec_env))
        rewards_sum += rewards
        assert dones.all() == (step == 11) and dones.any() == (step == 11)
    battles = [info["battle"] for info in infos]
    for slot, info in enumerate(infos):
        assert info["TimeLimit.truncated"] is True
        assert info["battle"] == battles[(slot // 3) * 3], "one battle dict per copy"
        assert info["battle"]["length"] == 12
        assert info["episode"]["l"] == 12
        assert info["episode"]["r"] == pytest.approx(rewards_sum[slot], abs=1e-5)
        terminal = info["terminal_observation"]
        assert terminal.shape == (13, 13, 9) and terminal[6, 6, 1] == 1.0
        assert not np.array_equal(terminal, observations[slot])
    for copy in range(2):
        team_rewards = rewards_sum[copy * 3 : copy * 3 + 3].sum()
        assert battles[copy * 3]["team_reward"] == pytest.approx(team_rewards, abs=1e-4)
    # the returned observations are the next episode's first: the envs were reset
    assert all(env.frames == 0 for env in vec_env.battle_envs)
    np.testing.assert_array_equal(positions_from_observations(observations[:3], 8), vec_env.battle_envs[0].learner_positions())


def test_black_death_slots_without_respawn():
    kwargs = dict(**{**SMALL, "max_cycles": 200}, opponent="scripted", respawn=False, **ZERO_REWARDS)
    vec_env = make_battle_vec_env(n_envs=2, seed=3, **kwargs)
    rng = np.random.default_rng(0)
    observations = vec_env.reset()
    dead = set()
    positions = positions_from_observations(observations, 8)
    ended = set()
    for _ in range(200):
        # random actions (dead slots may be sent any action); only the dead penalty is non-zero
        observations, rewards, dones, infos = vec_env.step(rng.integers(0, 21, vec_env.num_envs))
        for slot, info in enumerate(infos):
            copy = slot // 3
            if copy in ended:
                continue
            assert isinstance(info["alive"], bool)
            if dones[slot]:
                continue
            if info["died"]:
                assert slot not in dead
                dead.add(slot)
                assert not info["alive"]
                assert (observations[slot] == 0).all()
                assert rewards[slot] == pytest.approx(-0.01)
                last_view = info["terminal_observation"]
                assert last_view.any()
                np.testing.assert_array_equal(positions_from_observations(last_view, 8), positions[slot])
            elif slot in dead:
                assert not info["alive"] and (observations[slot] == 0).all() and rewards[slot] == 0.0
                assert "terminal_observation" not in info
            else:
                assert info["alive"] and observations[slot].any() and rewards[slot] == 0.0
        for copy in range(2):
            copy_dones = dones[copy * 3 : copy * 3 + 3]
            assert copy_dones.all() or not copy_dones.any(), "all slots of a copy end together"
            if copy_dones.all() and copy not in ended:
                ended.add(copy)
                copy_infos = infos[copy * 3 : copy * 3 + 3]
                battle = copy_infos[0]["battle"]
                assert all(info["battle"] == battle for info in copy_infos)
                assert battle["winner"] == "blue" and battle["survivors"] == 0 and battle["expired"] == 3
                assert all(info["TimeLimit.truncated"] is False for info in copy_infos), "a wipe-out is terminal"
                assert all(info["alive"] is False for info in copy_infos)
                # the last ones to die died on this step (the auto-reset's infos did not overwrite that)
                last_to_die = [offset for offset in range(3) if copy * 3 + offset not in dead]
                assert last_to_die and all(copy_infos[offset]["died"] for offset in last_to_die)
                # the last one to die gets its last view as terminal observation; earlier dead ones zeros
                for offset, info in enumerate(copy_infos):
                    assert info["terminal_observation"].any() == (copy * 3 + offset not in dead)
                assert observations[copy * 3 : copy * 3 + 3].any(axis=(1, 2, 3)).all(), "next episode started"
        positions = np.where(
            observations.any(axis=(1, 2, 3))[:, None], positions_from_observations(observations, 8), positions
        )
        if len(ended) == 2:
            break
    assert ended == {0, 1}


def test_time_limit_without_respawn_bootstraps_only_live_slots():
    """At max_cycles without a wipe-out, live slots are truncated (bootstrap) and dead ones terminal."""
    vec_env = make_battle_vec_env(
        n_envs=1,
        seed=0,
        n_agents=4,
        n_opponents=2,
        map_size=8,
        max_cycles=15,
        opponent="scripted",
        respawn=False,
        dead_penalty=-0.01,
    )
    vec_env.reset()
    for _ in range(6):  # several time-limit ends in a row: the black_death_v3 segfault does not happen here
        for _ in range(15):
            _, _, dones, infos = vec_env.step(stay(vec_env))
            if dones.any():
                break
        assert dones.all()
        battle = infos[0]["battle"]
        if battle["survivors"] and battle["opponent_survivors"]:
            for info in infos:
                assert info["TimeLimit.truncated"] is info["alive"]
            if battle["expired"]:
                return
    pytest.fail("no episode ended at the time limit with a learner dead")


def test_black_death_wrapper_alone():
    env = BlackDeathWrapper(BattleEnv(**{**SMALL, "max_cycles": 100}, opponent="scripted", respawn=False))
    observations, _ = env.reset(seed=0)
    assert env.agents == env.possible_agents
    while env.agents:
        observations, rewards, terminations, _, infos = env.step({agent: NOOP_ACTION for agent in env.agents})
        assert set(observations) == set(env.possible_agents) == set(rewards) == set(infos)
        if env.agents:
            assert env.agents == env.possible_agents and not any(terminations.values())
    assert all(terminations.values()) and all("battle" in info for info in infos.values())


def test_black_death_wrapper_refuses_respawn():
    with pytest.raises(ValueError, match="respawn=False"):
        BlackDeathWrapper(BattleEnv(**SMALL, respawn=True))


def test_seeded_vec_env_is_reproducible_and_copies_differ():
    def rollout(seed, n_steps=40):
        vec_env = make_battle_vec_env(n_envs=2, seed=seed, **{**SMALL, "opponent": "random"})
        rng = np.random.default_rng(0)
        out = [vec_env.reset()]
        for _ in range(n_steps):
            observations, rewards, dones, _ = vec_env.step(rng.integers(0, 21, vec_env.num_envs))
            out += [observations, rewards, dones]
        return out

    first, second, other = rollout(5), rollout(5), rollout(6)
    assert all(np.array_equal(a, b) for a, b in zip(first, second))
    assert not all(np.array_equal(a, b) for a, b in zip(first, other))
    # copies get different streams: seed + copy
    assert not np.array_equal(first[0][:3], first[0][3:])
    copy_1_of_seed_5 = make_battle_vec_env(n_envs=1, seed=6, **SMALL).reset()
    np.testing.assert_array_equal(copy_1_of_seed_5, first[0][3:])


def test_unseeded_copies_differ():
    observations = make_battle_vec_env(n_envs=3, **SMALL).reset()
    blocks = observations.reshape(3, 3, -1)  # (copies, agents, features)
    assert not np.array_equal(blocks[0], blocks[1]) and not np.array_equal(blocks[1], blocks[2])


def test_seed_method_seeds_the_next_reset():
    vec_env = make_battle_vec_env(n_envs=2, **SMALL)
    assert vec_env.seed(9) == [9, 9, 9, 10, 10, 10]
    seeded = vec_env.reset()
    np.testing.assert_array_equal(seeded, make_battle_vec_env(n_envs=2, seed=9, **SMALL).reset())
    assert not np.array_equal(seeded, vec_env.reset()), "the seed is used once"
    with pytest.raises(ValueError, match="seed"):
        vec_env.seed("nine")


def test_ppo_seed_works_and_is_reproducible():
    from stable_baselines3 import PPO

    th.set_num_threads(1)
    parameters = []
    for _ in range(2):
        vec_env = make_battle_vec_env(n_envs=1, **{**SMALL, "n_agents": 2, "n_opponents": 2, "map_size": 6})
        model = PPO("MlpPolicy", vec_env, n_steps=16, batch_size=16, n_epochs=1, seed=0, policy_kwargs=dict(net_arch=[8]))
        model.learn(64)
        parameters.append(th.cat([p.detach().flatten() for p in model.policy.parameters()]))
        assert model.num_timesteps >= 64
    assert th.equal(parameters[0], parameters[1])


def test_render_rgb_array():
    vec_env = make_battle_vec_env(n_envs=2, seed=0, render_mode="rgb_array", **SMALL)
    vec_env.reset()
    frame = vec_env.render()
    assert frame.shape == (8 * 8 + 16, 8 * 8, 3) and frame.dtype == np.uint8
    images = vec_env.get_images()
    assert len(images) == 6 and images[0].shape == frame.shape


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(n_envs=0), "n_envs"),
        (dict(n_envs="2"), "n_envs"),
        (dict(n_envs=1.5), "n_envs"),
        (dict(n_envs=1, map_size=4), "map_size >= "),
        (dict(n_envs=1, opponent="nobody"), "Unknown opponent"),
        (dict(n_envs=1, dead_penalty=None), "dead_penalty"),
    ],
)
def test_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        make_battle_vec_env(**{**SMALL, **kwargs})


def test_is_an_sb3_vec_env():
    vec_env = make_battle_vec_env(n_envs=1, **SMALL)
    assert isinstance(vec_env, VecEnv)
    assert vec_env.env_is_wrapped(VecMonitor) == [False] * 3
    vec_env.close()


def test_custom_opponent_object_is_copied_per_env():
    opponent = StayOpponent()
    vec_env = make_battle_vec_env(n_envs=2, seed=0, opponent=opponent, **SMALL)
    first, second = (env.opponent for env in vec_env.battle_envs)
    assert isinstance(first, StayOpponent) and first is not second
