"""
The cooperative toy env, and the critic test it was made for: an agent's return depends only on what its
teammates observe, so CoolmanPPO's group critic can explain it and SB3 PPO's independent critic cannot.
"""

import numpy as np
import pytest
import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.utils import explained_variance
from stable_baselines3.common.vec_env import VecMonitor

from sb3_coolman.coolman import CoolmanPPO
from sb3_coolman.envs.cooperative import TeammateBitsVecEnv

N_COPIES, N_AGENTS = 8, 3


def collect(env: TeammateBitsVecEnv, n_steps: int):
    """Observations (n_steps * n_slots, 2) in slot order per step, and the rewards that followed them."""
    observations, rewards = [], []
    obs = env.reset()
    for _ in range(n_steps):
        next_obs, reward, _, _ = env.step(np.zeros(env.num_envs, dtype=np.int64))
        observations.append(obs)
        rewards.append(reward)
        obs = next_obs
    # (n_steps, n_slots, ...) -> (n_steps * n_slots, ...): whole groups, one step after the other
    return np.concatenate(observations), np.concatenate(rewards)


def test_env_pays_the_mean_of_live_teammates_bits():
    env = TeammateBitsVecEnv(n_envs=50, n_agents=4, death_prob=0.3, seed=0)
    assert env.num_envs == 200 and env.n_agents == 4
    obs = env.reset()
    _, rewards, dones, infos = env.step(np.zeros(env.num_envs, dtype=np.int64))
    # (n_slots, 2) -> (n_copies, n_agents, 2): slot = copy * n_agents + agent
    grouped = obs.reshape(50, 4, 2)
    alive = grouped.any(axis=-1)
    bits = grouped[..., 1] * alive
    assert np.array_equal(alive.reshape(-1), [info["alive"] for info in infos])
    assert not alive.all() and alive.any()
    for copy in range(50):
        for agent in range(4):
            teammates = [j for j in range(4) if j != agent and alive[copy, j]]
            expected = np.mean(bits[copy, teammates]) if alive[copy, agent] and teammates else 0.0
            assert rewards[copy * 4 + agent] == pytest.approx(expected)
    # one-step episodes: every slot ends, auto-resets, and keeps its last observation in the infos
    assert dones.all()
    assert all(np.array_equal(info["terminal_observation"], obs[slot]) for slot, info in enumerate(infos))
    assert not any(info["TimeLimit.truncated"] for info in infos)


def test_env_match_bonus_pays_live_agents_that_act_on_their_own_bit():
    plain = TeammateBitsVecEnv(n_envs=20, n_agents=3, death_prob=0.3, seed=1)
    bonus = TeammateBitsVecEnv(n_envs=20, n_agents=3, death_prob=0.3, match_bonus=0.5, seed=1)
    obs = plain.reset()
    assert np.array_equal(bonus.reset(), obs)
    actions = np.random.default_rng(0).integers(0, 2, size=plain.num_envs)
    plain_rewards = plain.step(actions)[1]
    bonus_rewards = bonus.step(actions)[1]
    matched = obs.any(axis=1) & (actions == obs.argmax(axis=1))
    assert matched.any() and not matched.all()
    np.testing.assert_allclose(bonus_rewards - plain_rewards, 0.5 * matched)
    assert bonus_rewards.dtype == np.float32


def test_env_episodes_truncation_and_seeding():
    env = TeammateBitsVecEnv(n_envs=2, n_agents=3, episode_length=3, truncate=True, seed=5)
    first = env.reset()
    for step in range(3):
        obs, _, dones, infos = env.step(np.zeros(6, dtype=np.int64))
        if step < 2:
            assert not dones.any() and np.array_equal(obs, first), "bits are kept for the whole episode"
    assert dones.all() and all(info["TimeLimit.truncated"] for info in infos)
    assert np.array_equal(np.stack([info["terminal_observation"] for info in infos]), first)
    # same seed, same data; VecEnv.seed reseeds the next reset
    again = TeammateBitsVecEnv(n_envs=2, n_agents=3, episode_length=3, truncate=True, seed=5)
    assert np.array_equal(collect(again, 7)[0], collect(TeammateBitsVecEnv(2, 3, 3, True, seed=5), 7)[0])
    again.seed(11)
    reseeded = collect(again, 7)[0]
    assert np.array_equal(reseeded, collect(TeammateBitsVecEnv(2, 3, 3, True, seed=11), 7)[0])
    with pytest.raises(ValueError, match="at least 2 agents"):
        TeammateBitsVecEnv(n_agents=1)
    with pytest.raises(ValueError, match="one action per slot"):
        env.step(np.zeros(5, dtype=np.int64))


def test_group_critic_explains_teammate_return_where_independent_critic_cannot():
    """
    One-step episodes, so an agent's return is its reward, the mean of its teammates' bits, independent of its own
    observation. Both algorithms train on identical data (actions change nothing and the env seed is the same) and
    are scored on the same held-out data.
    """
    held_out_obs, held_out_returns = collect(TeammateBitsVecEnv(N_COPIES, N_AGENTS, seed=123), 64)
    hyperparameters = dict(n_steps=32, batch_size=96, n_epochs=4, learning_rate=1e-3, seed=0)
    scores = {}
    for name in ("coolman", "ppo"):
        env = VecMonitor(TeammateBitsVecEnv(N_COPIES, N_AGENTS, seed=0))
        if name == "coolman":
            # the kernel's capacity to carry teammates' information, so it starts mixing (diffusion time 1): from the
            # default 0.05 the learned log t moves by about the learning rate per Adam step, too slowly for 4,000 steps
            model = CoolmanPPO("MlpPolicy", env, tau=0.05, policy_kwargs=dict(diffusion_time=1.0), **hyperparameters)
        else:
            model = PPO("MlpPolicy", env, **hyperparameters)
        model.learn(4000)
        with th.no_grad():
            values = model.policy.predict_values(th.as_tensor(held_out_obs)).flatten().numpy()
        scores[name] = explained_variance(values, held_out_returns)
        if name == "coolman":
            # the online critic agrees, and so does the figure CoolmanPPO logs on its own rollouts
            with th.no_grad():
                online = model.policy.predict_online_values(th.as_tensor(held_out_obs)).flatten().numpy()
            assert explained_variance(online, held_out_returns) > 0.9
            # (the last update's records are still in the logger: learn() dumps before each update)
            assert model.logger.name_to_value["train/explained_variance"] > 0.9
    assert scores["coolman"] > 0.9, scores
    assert scores["ppo"] < 0.1, scores


def test_group_critic_learns_the_bootstrapped_value_of_truncated_episodes():
    """
    Time-limit truncation every 4 steps: with bootstrapping on the group's terminal observations the value is the
    infinite-horizon ``r / (1 - gamma)`` at every step; without it the target would depend on the (unobserved) step
    of the episode and the fit would be off by up to ~0.5 (measured by disabling the bootstrap).
    """
    gamma = 0.5
    held_out_obs, held_out_rewards = collect(TeammateBitsVecEnv(N_COPIES, N_AGENTS, seed=123), 64)
    env = TeammateBitsVecEnv(N_COPIES, N_AGENTS, episode_length=4, truncate=True, seed=0)
    # the reward is the teammates' bits: a kernel that mixes from the start (see the test above)
    model = CoolmanPPO(
        "MlpPolicy", env, n_steps=32, batch_size=96, n_epochs=4, learning_rate=1e-3, gamma=gamma, tau=0.05, seed=0,
        policy_kwargs=dict(diffusion_time=1.0),
    )
    model.learn(8000)
    with th.no_grad():
        values = model.policy.predict_values(th.as_tensor(held_out_obs)).flatten().numpy()
    np.testing.assert_allclose(values, held_out_rewards / (1 - gamma), atol=0.05)


def test_actor_learns_from_its_own_observation_alongside_the_group_critic():
    """With a bonus for acting on one's own bit, the shared actor learns it from its own observation alone."""
    env = TeammateBitsVecEnv(N_COPIES, N_AGENTS, match_bonus=1.0, seed=0)
    model = CoolmanPPO("MlpPolicy", env, n_steps=32, batch_size=96, n_epochs=4, learning_rate=1e-3, tau=0.05, seed=0)
    held_out_obs, _ = collect(TeammateBitsVecEnv(N_COPIES, N_AGENTS, seed=123), 8)
    before = np.mean(model.predict(held_out_obs, deterministic=True)[0] == held_out_obs.argmax(axis=1))
    model.learn(4000)
    after = np.mean(model.predict(held_out_obs, deterministic=True)[0] == held_out_obs.argmax(axis=1))
    assert after > 0.95 and after > before + 0.2, (before, after)
    # one agent's observation alone is enough to act
    assert int(model.predict(np.array([0.0, 1.0], dtype=np.float32), deterministic=True)[0]) == 1
