"""The death rule (``death_ends_return=True``, with respawn a unit's death ends its return): the vec env, the monitor, and
every learner's targets; and the default, the paper's reading, where it does not."""

import numpy as np
import pytest
from stable_baselines3 import DQN, PPO

from sb3_coolman import CoolmanPPO
from sb3_coolman.baselines import DGN
from sb3_coolman.envs import make_battle_vec_env

# small and bloody: a scripted team kills random learners within a few dozen steps
BATTLE = dict(n_agents=3, n_opponents=3, map_size=8, max_cycles=400, opponent="scripted", respawn=True)
SMALL_CNN = dict()


def _rollout_deaths(vec_env, n_steps: int, seed: int = 0):
    """Random actions; per step the dones, the infos and the rewards."""
    rng = np.random.default_rng(seed)
    vec_env.reset()
    records = []
    for _ in range(n_steps):
        _, rewards, dones, infos = vec_env.step(rng.integers(0, 21, size=vec_env.num_envs))
        records.append((dones.copy(), infos, rewards.copy()))
    return records


def test_death_is_a_unit_end_and_the_battle_goes_on():
    env = make_battle_vec_env(death_ends_return=True, n_envs=2, seed=1, **BATTLE)
    deaths = 0
    for dones, infos, _ in _rollout_deaths(env, 150):
        for slot, info in enumerate(infos):
            if info["died"]:
                deaths += 1
                assert dones[slot]
                assert info["unit_ended"] and "battle" not in info
                assert info["TimeLimit.truncated"] is False
                assert not np.any(info["terminal_observation"])
                # the monitor closes battles, not units
                assert "episode" not in info
            elif dones[slot]:
                assert "battle" in info
    assert deaths > 5, deaths


def test_the_default_is_the_papers_reading_a_death_does_not_end_the_slot():
    env = make_battle_vec_env(n_envs=2, seed=1, **BATTLE)
    deaths = 0
    for dones, infos, _ in _rollout_deaths(env, 150):
        for slot, info in enumerate(infos):
            if info["died"] and "battle" not in info:
                deaths += 1
                assert not dones[slot] and "unit_ended" not in info
    assert deaths > 5


def test_death_ends_return_false_keeps_the_slot_running():
    env = make_battle_vec_env(n_envs=2, seed=1, death_ends_return=False, **BATTLE)
    deaths = 0
    for dones, infos, _ in _rollout_deaths(env, 150):
        for slot, info in enumerate(infos):
            deaths += info["died"]
            assert not dones[slot] and "unit_ended" not in info
    assert deaths > 5


def test_monitor_episode_spans_the_whole_battle_through_deaths():
    battle = {**BATTLE, "max_cycles": 40}
    env = make_battle_vec_env(death_ends_return=True, n_envs=1, seed=2, **battle)
    records = _rollout_deaths(env, 41)
    rewards = np.stack([record[2] for record in records[:40]])
    deaths = sum(info["died"] for _, infos, _ in records for info in infos)
    _, end_infos, _ = records[39]
    assert deaths > 0
    for slot, info in enumerate(end_infos):
        assert info["episode"]["l"] == 40
        assert info["episode"]["r"] == pytest.approx(rewards[:, slot].sum(), abs=1e-4)


def test_no_respawn_is_unchanged():
    env = make_battle_vec_env(death_ends_return=True, n_envs=1, seed=3, **{**BATTLE, "respawn": False})
    for dones, infos, _ in _rollout_deaths(env, 60):
        for slot, info in enumerate(infos):
            assert "unit_ended" not in info
            if dones[slot]:
                assert "battle" in info


def _death_steps(buffer_episode_starts: np.ndarray) -> list[tuple[int, int]]:
    """(step, slot) of every transition followed by an episode start inside the rollout."""
    # an episode start at t + 1 ends the slot's return at t
    steps, slots = np.nonzero(np.asarray(buffer_episode_starts)[1:] > 0.5)
    return [(int(step), int(slot)) for step, slot in zip(steps, slots)]


@pytest.mark.parametrize("algo", ["ppo", "coolman_ppo"])
@pytest.mark.parametrize("death_ends_return", [True, False])
def test_gae_return_at_a_death_step_is_its_own_reward(algo, death_ends_return):
    """The lambda-return at the death step is the step's reward alone: nothing of the replacement's future."""
    env = make_battle_vec_env(n_envs=2, seed=4, death_ends_return=death_ends_return, **BATTLE)
    common = dict(n_steps=96, batch_size=48, n_epochs=1, gamma=0.96, gae_lambda=0.95, seed=0, device="cpu")
    if algo == "ppo":
        model = PPO("MlpPolicy", env, policy_kwargs=dict(net_arch=[16]), **common)
    else:
        model = CoolmanPPO("CnnPolicy", env, policy_kwargs=SMALL_CNN, **common)
    model.learn(96 * env.num_envs)
    buffer = model.rollout_buffer
    # the buffer was flattened by get(): (n_slots * n_steps,) -> (n_steps, n_slots)
    n_steps, n_slots = model.n_steps, env.num_envs
    returns = buffer.returns.reshape(n_slots, n_steps).T
    rewards = buffer.rewards if buffer.rewards.shape == (n_steps, n_slots) else buffer.rewards.reshape(n_slots, n_steps).T
    episode_starts = buffer.episode_starts
    if episode_starts.shape != (n_steps, n_slots):
        episode_starts = episode_starts.reshape(n_slots, n_steps).T
    deaths = _death_steps(episode_starts)
    if not death_ends_return:
        # max_cycles 400 > n_steps: no episode ends inside the rollout, so a death is not a return's end
        assert deaths == []
        return
    assert len(deaths) > 3, deaths
    for step, slot in deaths:
        assert returns[step, slot] == pytest.approx(rewards[step, slot], abs=1e-5), (step, slot)


def test_dqn_td_target_is_terminal_at_death():
    env = make_battle_vec_env(death_ends_return=True, n_envs=1, seed=5, **BATTLE)
    model = DQN("MlpPolicy", env, learning_starts=10_000, buffer_size=2_000, policy_kwargs=dict(net_arch=[16]), seed=0,
                device="cpu")
    model.learn(300 * env.num_envs)
    buffer = model.replay_buffer
    n_stored = buffer.pos
    dones = buffer.dones[:n_stored]
    timeouts = buffer.timeouts[:n_stored]
    rewards = buffer.rewards[:n_stored]
    # a death pays the dead penalty; its transition must be terminal, not a time-limit bootstrap
    died = dones > 0.5
    assert died.sum() > 3
    assert not np.any(timeouts[died])
    assert np.all(buffer.next_observations[:n_stored][died].reshape(int(died.sum()), -1) == 0)
    assert np.all(rewards[died] < 1.0)


def test_dgn_td_target_is_terminal_at_death():
    env = make_battle_vec_env(death_ends_return=True, n_envs=1, seed=6, **BATTLE)
    small = dict(encoder_arch=[32], n_heads=2, head_dim=8, relation_dim=32)
    model = DGN("MlpPolicy", env, n_neighbors=2, learning_starts=10_000, buffer_size=3_000, policy_kwargs=small, seed=0,
                device="cpu")
    model.learn(300 * env.num_envs)
    buffer = model.replay_buffer
    n_stored = buffer.pos
    step_inds = np.repeat(np.arange(n_stored), buffer.n_groups)
    group_inds = np.tile(np.arange(buffer.n_groups), n_stored)
    samples = buffer._get_samples((step_inds, group_inds))
    raw_dones = buffer.dones[:n_stored].reshape(-1, buffer.n_agents)
    died = raw_dones > 0.5
    assert died.sum() > 3
    # sampled TD targets use (1 - done): terminal at every death, whatever the replacement sees
    assert np.all(samples.dones.numpy()[died] == 1.0)
    assert not np.any(samples.next_alive.numpy()[died])
