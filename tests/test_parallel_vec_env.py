"""Tests of make_parallel_vec_env: layout and teams, black death, time limits, seeding, padding, opponents, positions."""

import warnings

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from magent2.environments import battle_v4
from pettingzoo.utils.env import ParallelEnv
from stable_baselines3 import PPO

from sb3_coolman import CoolmanPPO
from sb3_coolman.envs import ParallelVecEnv, default_team_of, group_agents_into_teams, make_parallel_vec_env

mpe2 = pytest.importorskip("mpe2", reason="the MPE tests need mpe2 (pip install 'sb3_coolman[mpe]')")
from mpe2 import simple_spread_v4  # noqa: E402


def spread(n_agents: int = 3, max_cycles: int = 25):
    return lambda: simple_spread_v4.parallel_env(N=n_agents, max_cycles=max_cycles)


def stock_battle(max_cycles: int = 10, map_size: int = 16):
    """Stock MAgent2 battle_v4: 6 v 6 on a 16 x 16 map."""
    return lambda: battle_v4.parallel_env(map_size=map_size, minimap_mode=True, max_cycles=max_cycles)


class ToyEnv(ParallelEnv):
    """
    A scripted ParallelEnv: agents ``obs_sizes`` keys; agent observation = (its index + 1, step, 0, ...) padded to its
    size; reward 1 per step; ``deaths[agent] = step`` terminates the agent on that step; the episode is truncated at
    ``length`` (``terminate_at_end``: terminated instead).
    """

    metadata = {"name": "toy_v0"}

    def __init__(self, obs_sizes=None, n_actions=None, deaths=None, length=5, terminate_at_end=False):
        self.obs_sizes = obs_sizes or {"red_0": 3, "red_1": 3, "blue_0": 3, "blue_1": 3}
        self.n_actions = n_actions or {agent: 3 for agent in self.obs_sizes}
        self.deaths = deaths or {}
        self.length = length
        self.terminate_at_end = terminate_at_end
        self.possible_agents = list(self.obs_sizes)
        self.render_mode = None
        self.received = []
        self.seeds = []

    def observation_space(self, agent):
        return spaces.Box(-10, 10, (self.obs_sizes[agent],), np.float32)

    def action_space(self, agent):
        return spaces.Discrete(self.n_actions[agent])

    def _obs(self, agent):
        obs = np.zeros(self.obs_sizes[agent], dtype=np.float32)
        obs[0], obs[1] = self.possible_agents.index(agent) + 1, self.t
        return obs

    def reset(self, seed=None, options=None):
        self.seeds.append(seed)
        self.t = 0
        self.agents = self.possible_agents[:]
        return {agent: self._obs(agent) for agent in self.agents}, {agent: {} for agent in self.agents}

    def step(self, actions):
        assert set(actions) == set(self.agents), (actions, self.agents)
        self.received.append(dict(actions))
        self.t += 1
        end = self.t >= self.length
        observations = {agent: self._obs(agent) for agent in self.agents}
        rewards = {agent: 1.0 for agent in self.agents}
        terminations = {agent: self.deaths.get(agent) == self.t or (end and self.terminate_at_end) for agent in self.agents}
        truncations = {agent: end and not self.terminate_at_end for agent in self.agents}
        infos = {agent: {} for agent in self.agents}
        self.agents = [agent for agent in self.agents if not (terminations[agent] or truncations[agent])]
        return observations, rewards, terminations, truncations, infos


def test_default_teams_are_name_prefixes():
    assert default_team_of("red_12") == "red" and default_team_of("agent_0") == "agent"
    assert default_team_of("speaker") == "speaker" and default_team_of("good_agent_1") == "good_agent"
    teams = group_agents_into_teams(["red_0", "red_1", "blue_0", "blue_1"])
    assert teams == {"red": ["red_0", "red_1"], "blue": ["blue_0", "blue_1"]}
    assert group_agents_into_teams(["a", "b", "c"], {"x": ["c", "a"], "y": ["b"]}) == {"x": ["a", "c"], "y": ["b"]}
    assert group_agents_into_teams(["a_0", "b_0"], lambda agent: "all") == {"all": ["a_0", "b_0"]}
    with pytest.raises(ValueError, match="in no team"):
        group_agents_into_teams(["a", "b"], {"x": ["a"]})
    with pytest.raises(ValueError, match="in two teams"):
        group_agents_into_teams(["a", "b"], {"x": ["a", "b"], "y": ["a"]})
    with pytest.raises(ValueError, match="not an agent"):
        group_agents_into_teams(["a"], {"x": ["a", "z"]})


def test_stock_battle_self_play_layout():
    vec_env = make_parallel_vec_env(stock_battle(), n_envs=2, seed=0)
    assert vec_env.num_envs == 24 and vec_env.n_agents == 6 and vec_env.n_envs == 2 and vec_env.n_groups == 2
    np.testing.assert_array_equal(vec_env.slot_groups, np.arange(24) // 6)
    assert vec_env.slot_agents[:12] == [f"red_{i}" for i in range(6)] + [f"blue_{i}" for i in range(6)]
    assert vec_env.slot_teams[5:7] == ["red", "blue"]
    # MAgent's minimap mode: the agent's position in the last two channels
    assert vec_env.position_channels == (7, 8)
    assert vec_env.observation_space.shape == (13, 13, 9) and vec_env.action_space.n == 21
    observations = vec_env.reset()
    assert observations.shape == (24, 13, 13, 9) and observations.any(axis=(1, 2, 3)).all()
    assert make_parallel_vec_env(stock_battle(map_size=12)).position_channels == (7, 8)
    assert make_parallel_vec_env(lambda: battle_v4.parallel_env(map_size=12)).position_channels is None


def test_coolman_refuses_a_layout_it_cannot_group():
    vec_env = make_parallel_vec_env(stock_battle(), n_envs=1, seed=0)
    # 12 slots per copy: n_agents=4 would mix red_4, red_5, blue_0, blue_1 in one critic graph
    with pytest.raises(ValueError, match="n_agents"):
        CoolmanPPO("CnnPolicy", vec_env, n_agents=4, batch_size=48)
    with pytest.raises(ValueError, match="n_agents"):
        CoolmanPPO("CnnPolicy", vec_env, n_agents=12, batch_size=48)
    model = CoolmanPPO("CnnPolicy", vec_env, batch_size=48, n_steps=8)
    assert model.n_agents == 6 and model.policy.position_channels == (7, 8)
    # a layout stated slot by slot is checked even when n_agents agrees
    vec_env.venv.slot_groups = np.array([0] * 6 + [1] * 3 + [2] * 3)
    with pytest.raises(ValueError, match="slot_groups"):
        CoolmanPPO("CnnPolicy", vec_env, batch_size=48)


def test_unequal_teams_are_refused_or_padded():
    sizes = {"red_0": 3, "red_1": 3, "blue_0": 3, "blue_1": 3, "blue_2": 3}
    with pytest.warns(UserWarning, match="unequal sizes"):
        vec_env = make_parallel_vec_env(lambda: ToyEnv(sizes), n_envs=2)
    assert vec_env.n_agents is None and vec_env.group_sizes == (2, 3) and vec_env.num_envs == 10
    with pytest.raises(ValueError, match=r"unequal sizes.*pad_teams=True"):
        CoolmanPPO("MlpPolicy", vec_env, n_steps=6, batch_size=6)
    PPO("MlpPolicy", vec_env, n_steps=4, batch_size=20)  # SB3's PPO does not group: fine
    padded = make_parallel_vec_env(lambda: ToyEnv(sizes), n_envs=2, pad_teams=True, monitor=False)
    assert padded.n_agents == 3 and padded.num_envs == 12
    assert padded.slot_agents[:6] == ["red_0", "red_1", None, "blue_0", "blue_1", "blue_2"]
    observations = padded.reset()
    assert not observations[2].any() and observations[[0, 1, 3, 4, 5]].any(axis=1).all()
    observations, rewards, _, infos = padded.step(np.zeros(12, dtype=int))
    assert rewards[2] == 0 and infos[2]["alive"] is False and not observations[2].any()
    CoolmanPPO("MlpPolicy", padded, batch_size=6, n_steps=4).learn(96)
    # or one team learns against a fixed opponent
    red_only = make_parallel_vec_env(lambda: ToyEnv(sizes), learning_teams=["red"], monitor=False)
    assert red_only.n_agents == 2 and red_only.num_envs == 2 and red_only.opponent_agents == ["blue_0", "blue_1", "blue_2"]


def test_black_death_and_honest_time_limits():
    vec_env = make_parallel_vec_env(lambda: ToyEnv(deaths={"red_1": 2}, length=5), n_envs=2, seed=0, monitor=False)
    assert vec_env.num_envs == 8
    vec_env.reset()
    for t in range(1, 6):
        observations, rewards, dones, infos = vec_env.step(np.zeros(8, dtype=int))
        red_1 = infos[1]
        if t < 5:
            assert not dones.any()
        if t == 2:
            assert red_1["died"] is True and red_1["alive"] is False and rewards[1] == 1.0
            assert not observations[1].any(), "dead slots are all zero"
            np.testing.assert_array_equal(red_1["terminal_observation"], [2, 2, 0])
        elif t in (3, 4):
            assert red_1 == {"alive": False, "died": False} and rewards[1] == 0 and not observations[1].any()
        assert observations[[0, 2, 3]].any(axis=1).all()
    # the time limit: every slot done; live agents truncated (bootstrap), the dead one not
    assert dones.all()
    assert [info["TimeLimit.truncated"] for info in infos[:4]] == [True, False, True, True]
    np.testing.assert_array_equal(infos[0]["terminal_observation"], [1, 5, 0])
    assert not infos[1]["terminal_observation"].any()
    np.testing.assert_array_equal(observations[0], [1, 0, 0]), "auto-reset: the next episode's first observation"
    # a termination at the end is not a truncation
    terminal = make_parallel_vec_env(lambda: ToyEnv(length=2, terminate_at_end=True), monitor=False)
    terminal.reset()
    terminal.step(np.zeros(4, dtype=int))
    _, _, dones, infos = terminal.step(np.zeros(4, dtype=int))
    assert dones.all() and not any(info["TimeLimit.truncated"] for info in infos)


def test_an_agent_that_appears_later_fills_its_slot():
    class LateArrival(ToyEnv):
        def reset(self, seed=None, options=None):
            observations, infos = super().reset(seed, options)
            self.agents.remove("red_1")
            del observations["red_1"], infos["red_1"]
            return observations, infos

        def step(self, actions):
            result = super().step(actions)
            if self.t == 2:
                self.agents.append("red_1")
                result[0]["red_1"] = self._obs("red_1")
            return result

    vec_env = make_parallel_vec_env(lambda: LateArrival(length=5), monitor=False)
    observations = vec_env.reset()
    assert not observations[1].any()
    for t in range(1, 4):
        observations, _, _, infos = vec_env.step(np.zeros(4, dtype=int))
        assert infos[1]["alive"] is (t >= 2) and observations[1].any() == (t >= 2)


def test_episode_ends_when_the_learning_team_is_gone():
    vec_env = make_parallel_vec_env(
        lambda: ToyEnv(deaths={"red_0": 2, "red_1": 2}, length=50), learning_teams=["red"], monitor=False
    )
    vec_env.reset()
    _, _, dones, _ = vec_env.step(np.zeros(2, dtype=int))
    assert not dones.any()
    _, _, dones, infos = vec_env.step(np.zeros(2, dtype=int))
    assert dones.all() and not any(info["TimeLimit.truncated"] for info in infos)


@pytest.mark.timeout(120)
def test_self_play_stock_battle_runs_past_two_time_limits():
    # SuperSuit's black_death_v3 chain segfaults here at the first time limit
    vec_env = make_parallel_vec_env(stock_battle(max_cycles=10), n_envs=2, seed=0)
    vec_env.reset()
    rng = np.random.default_rng(0)
    ends = 0
    for step in range(35):
        observations, _, dones, infos = vec_env.step(rng.integers(0, 21, vec_env.num_envs))
        if dones.any():
            ends += 1
            assert dones.all() and step % 10 == 9
            for info in infos:
                assert info["TimeLimit.truncated"] is info["alive"]
                assert info["terminal_observation"].shape == (13, 13, 9)
                assert info["episode"]["l"] == 10
            assert observations.any(axis=(1, 2, 3)).all(), "the next battle started"
    assert ends == 3


def test_truncation_bootstraps_in_coolman_ppo():
    vec_env = make_parallel_vec_env(spread(max_cycles=4), n_envs=2, seed=0)
    model = CoolmanPPO("MlpPolicy", vec_env, n_steps=8, batch_size=6, gamma=0.9, seed=0)
    vec_env.reset()
    for _ in range(4):
        new_obs, _, dones, infos = vec_env.step(np.zeros(6, dtype=int))
    assert dones.all() and all(info["TimeLimit.truncated"] for info in infos)
    terminal = np.stack([info["terminal_observation"] for info in infos])
    # the groups CoolmanPPO bootstraps with gamma * V_phi after the rollout: both copies, on their terminal views
    truncated, copies, group_obs = model._truncated_groups(dones, infos, new_obs)
    assert truncated.all() and list(copies) == [0, 1]
    np.testing.assert_array_equal(group_obs, terminal)
    # SB3's PPO bootstraps from the same infos
    ppo = PPO("MlpPolicy", vec_env, n_steps=8, batch_size=6, gamma=0.9, seed=0)
    ppo.learn(48)


def test_seeds_reproduce():
    def rollout(seed):
        vec_env = make_parallel_vec_env(spread(max_cycles=5), n_envs=2, seed=seed)
        rng = np.random.default_rng(0)
        out = [vec_env.reset()]
        for _ in range(12):
            observations, rewards, dones, _ = vec_env.step(rng.integers(0, 5, vec_env.num_envs))
            out += [observations, rewards, dones]
        return out

    first, second, other = rollout(4), rollout(4), rollout(5)
    assert all(np.array_equal(a, b) for a, b in zip(first, second))
    assert not all(np.array_equal(a, b) for a, b in zip(first, other))
    assert not np.array_equal(first[0][:3], first[0][3:]), "copies differ (seed + copy)"
    np.testing.assert_array_equal(make_parallel_vec_env(spread(max_cycles=5), seed=5).reset(), first[0][3:])
    vec_env = make_parallel_vec_env(spread(), n_envs=2)
    assert vec_env.seed(7) == [7, 7, 7, 8, 8, 8]
    with pytest.raises(ValueError, match="seed"):
        vec_env.seed("seven")

    # PPO(seed=...) and CoolmanPPO(seed=...) work on it and reproduce
    for algo in (PPO, CoolmanPPO):
        parameters = []
        for _ in range(2):
            model = algo("MlpPolicy", make_parallel_vec_env(spread(max_cycles=5), n_envs=2), n_steps=8, batch_size=12,
                         n_epochs=1, seed=3)
            model.learn(96)
            parameters.append(th.cat([p.detach().flatten() for p in model.policy.parameters()]))
        assert th.equal(parameters[0], parameters[1]), algo.__name__


def test_random_opponent_is_seeded():
    def actions(seed):
        env = ToyEnv(length=100)
        vec_env = ParallelVecEnv(lambda: env, learning_teams=["red"], seed=seed)
        vec_env.reset()
        for _ in range(10):
            vec_env.step(np.zeros(2, dtype=int))
        return [(a["blue_0"], a["blue_1"]) for a in env.received]

    assert actions(1) == actions(1) and actions(1) != actions(2)


def test_padding_of_observations_and_actions():
    sizes = {"red_0": 3, "red_1": 5}
    envs = []

    def env_fn():
        envs.append(ToyEnv(sizes, n_actions={"red_0": 2, "red_1": 4}))
        return envs[-1]

    vec_env = make_parallel_vec_env(env_fn, monitor=False)
    assert vec_env.observation_space.shape == (5,) and vec_env.action_space == spaces.Discrete(4)
    observations = vec_env.reset()
    np.testing.assert_array_equal(observations, [[1, 0, 0, 0, 0], [2, 0, 0, 0, 0]])
    vec_env.step(np.array([3, 3]))
    assert envs[0].received[-1] == {"red_0": 0, "red_1": 3}, "an action the agent does not have is action 0"

    class ImageAndVector(ToyEnv):
        def observation_space(self, agent):
            return spaces.Box(0, 1, (3,) if agent == "red_0" else (3, 3), np.float32)

    with pytest.raises(ValueError, match="different numbers of axes"):
        make_parallel_vec_env(lambda: ImageAndVector(sizes))

    class DictObs(ToyEnv):
        def observation_space(self, agent):
            return spaces.Dict({"x": spaces.Box(0, 1, (3,))})

    with pytest.raises(ValueError, match="Box observations"):
        make_parallel_vec_env(lambda: DictObs(sizes))


def test_opponent_policies():
    seen = []

    def opponent(observations, agents):
        seen.append((observations.shape, list(agents)))
        return np.full(len(agents), 2)

    envs = []

    def env_fn():
        envs.append(ToyEnv(length=100))
        return envs[-1]

    vec_env = make_parallel_vec_env(env_fn, learning_teams="red", opponent_policy=opponent, monitor=False)
    vec_env.reset()
    vec_env.step(np.array([1, 1]))
    assert envs[0].received[-1] == {"red_0": 1, "red_1": 1, "blue_0": 2, "blue_1": 2}
    assert seen == [((2, 3), ["blue_0", "blue_1"])]
    # an SB3 model as the fixed opponent (its predict)
    opponent_model = PPO("MlpPolicy", make_parallel_vec_env(stock_battle()), n_steps=4, batch_size=48)
    stock = make_parallel_vec_env(stock_battle(), learning_teams=["red"], opponent_policy=opponent_model, seed=0)
    assert stock.num_envs == 6 and stock.n_agents == 6
    stock.reset()
    for _ in range(3):
        stock.step(np.zeros(6, dtype=int))
    with pytest.raises(ValueError, match="learning_teams"):
        make_parallel_vec_env(env_fn, learning_teams=["green"])


def test_position_channels_from_a_function():
    def positions(env):
        return {agent: (10.0 + index, env.t) for index, agent in enumerate(env.agents)}

    vec_env = make_parallel_vec_env(lambda: ToyEnv(length=3), position_channels=positions, monitor=False)
    assert vec_env.observation_space.shape == (5,) and vec_env.position_channels == (3, 4)
    observations = vec_env.reset()
    np.testing.assert_array_equal(observations[1], [2, 0, 0, 11, 0])
    observations, *_ = vec_env.step(np.zeros(4, dtype=int))
    np.testing.assert_array_equal(observations[1], [2, 1, 0, 11, 1])
    assert make_parallel_vec_env(spread(), position_channels=(2, 3)).position_channels == (2, 3)
    with pytest.raises(ValueError, match="position_channels"):
        make_parallel_vec_env(spread(), position_channels=(2, 30))


def test_bad_factories():
    with pytest.raises(ValueError, match="function that returns a new ParallelEnv"):
        make_parallel_vec_env(simple_spread_v4.parallel_env(N=3))
    with pytest.raises(ValueError, match="not a PettingZoo ParallelEnv"):
        make_parallel_vec_env(lambda: simple_spread_v4.env(N=3))
    with pytest.raises(ValueError, match="n_envs"):
        make_parallel_vec_env(spread(), n_envs=0)


def test_mpe_simple_spread_is_one_team():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        vec_env = make_parallel_vec_env(spread(), n_envs=3, seed=0)
    assert vec_env.num_envs == 9 and vec_env.n_agents == 3 and vec_env.n_groups == 1
    assert vec_env.observation_space.shape == (18,) and vec_env.action_space == spaces.Discrete(5)
    vec_env.reset()
    for _ in range(25):
        _, _, dones, infos = vec_env.step(np.zeros(9, dtype=int))
    assert dones.all() and all(info["TimeLimit.truncated"] for info in infos), "every MPE episode ends by time limit"


def test_coolman_warns_on_a_vec_env_that_states_no_layout():
    import supersuit as ss

    markov = ss.pettingzoo_env_to_vec_env_v1(simple_spread_v4.parallel_env(N=3))
    supersuit_env = ss.concat_vec_envs_v1(markov, 2, num_cpus=0, base_class="stable_baselines3")
    with pytest.warns(UserWarning, match="does not say which of its slots form a team"):
        CoolmanPPO("MlpPolicy", supersuit_env, n_agents=3, n_steps=4, batch_size=6)
