"""Tests of the DGN baseline: neighbourhoods, relation layers, the joint replay buffer, learning, save/load, errors."""

from typing import Any

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnv

from sb3_coolman.baselines import DGN, GroupReplayBuffer, RelationLayer
from sb3_coolman.baselines.dgn import relation_kl
from sb3_coolman.baselines.dgn_policies import alive_mask, gather_neighbors, nearest_neighbors
from sb3_coolman.envs import make_battle_vec_env

# ---------------------------------------------------------------------------------------------------------------------
# A toy task that needs communication
# ---------------------------------------------------------------------------------------------------------------------

#: Positions of the four agents of a copy: two pairs far apart, so each agent's nearest teammate is its partner.
PAIR_POSITIONS = np.array([0.0, 1.0, 10.0, 11.0], dtype=np.float32)


def toy_positions(observations: np.ndarray) -> np.ndarray:
    """Positions of the toy env: its observation's last entry. (batch, 3) -> (batch, 1)."""
    return observations[:, 2:3]


class PartnerBitVecEnv(VecEnv):
    """
    One-step episodes; each of the 4 agents of a copy sees its own random bit (one-hot) and its position, and is paid
    1 for choosing the action equal to its partner's bit (the nearest teammate's), 0 otherwise. An agent that does
    not hear from its partner cannot do better than 0.5 in expectation; DGN with one neighbour can reach 1.

    Slots follow ``slot = copy * 4 + agent``; agents are shuffled over the four positions at every episode, so the
    slot does not tell who the partner is.
    """

    n_agents = 4

    def __init__(self, n_copies: int = 4, seed: int = 0) -> None:
        observation_space = spaces.Box(low=0.0, high=11.0, shape=(3,), dtype=np.float32)
        self.render_mode = None
        super().__init__(n_copies * self.n_agents, observation_space, spaces.Discrete(2))
        self.n_copies = n_copies
        self._rng = np.random.default_rng(seed)
        self._actions = None
        self._new_episode()

    def _new_episode(self) -> None:
        self.bits = self._rng.integers(0, 2, size=(self.n_copies, self.n_agents))
        # slot -> position index, a random permutation per copy
        self.places = np.array([self._rng.permutation(self.n_agents) for _ in range(self.n_copies)])

    def partner_bits(self) -> np.ndarray:
        """(n_copies, n_agents): the bit of each agent's partner (positions 0 <-> 1 and 2 <-> 3)."""
        partner_place = self.places ^ 1
        slot_of_place = np.argsort(self.places, axis=1)
        partner_slot = np.take_along_axis(slot_of_place, partner_place, axis=1)
        return np.take_along_axis(self.bits, partner_slot, axis=1)

    def observations(self) -> np.ndarray:
        obs = np.zeros((self.n_copies, self.n_agents, 3), dtype=np.float32)
        copies, agents = np.indices(self.bits.shape)
        obs[copies, agents, self.bits] = 1.0
        obs[..., 2] = PAIR_POSITIONS[self.places]
        # (n_copies, n_agents, 3) -> (n_copies * n_agents, 3)
        return obs.reshape(self.num_envs, 3)

    def reset(self):
        return self.observations()

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions).reshape(self.n_copies, self.n_agents)

    def step_wait(self):
        rewards = (self._actions == self.partner_bits()).astype(np.float32).reshape(-1)
        terminal = self.observations()
        self._new_episode()
        infos = [{"terminal_observation": terminal[slot], "TimeLimit.truncated": False} for slot in range(self.num_envs)]
        return self.observations(), rewards, np.ones(self.num_envs, dtype=bool), infos

    def close(self) -> None:
        pass

    def get_attr(self, attr_name, indices=None):
        return [getattr(self, attr_name)] * self.num_envs

    def set_attr(self, attr_name, value, indices=None):
        setattr(self, attr_name, value)

    def env_method(self, method_name, *method_args, indices=None, **method_kwargs):
        return [getattr(self, method_name)(*method_args, **method_kwargs)] * self.num_envs

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False] * self.num_envs


SMALL_POLICY = dict(positions_fn=toy_positions, encoder_arch=[32], n_heads=2, head_dim=8, relation_dim=32)


def greedy_accuracy(model: DGN, env: PartnerBitVecEnv, n_rounds: int = 50) -> float:
    hits = []
    for _ in range(n_rounds):
        obs = env.observations()
        actions, _ = model.predict(obs, deterministic=True, group_size=env.n_agents)
        hits.append(actions.reshape(env.n_copies, env.n_agents) == env.partner_bits())
        env._new_episode()
    return float(np.mean(hits))


def make_toy_model(env: PartnerBitVecEnv, n_neighbors: int = 1, **kwargs: Any) -> DGN:
    params = dict(
        learning_rate=2e-3,
        buffer_size=20_000,
        learning_starts=300,
        batch_size=32,
        train_freq=1,
        gamma=0.9,
        exploration_fraction=0.2,
        exploration_initial_eps=1.0,
        exploration_final_eps=0.05,
        n_neighbors=n_neighbors,
        policy_kwargs=dict(SMALL_POLICY),
        seed=0,
    )
    params.update(kwargs)
    return DGN("MlpPolicy", env, **params)


# ---------------------------------------------------------------------------------------------------------------------
# Neighbourhoods and the relation layer
# ---------------------------------------------------------------------------------------------------------------------


def test_nearest_neighbors_orders_by_distance_and_skips_dead():
    positions = np.array([[[0.0, 0.0], [1.0, 0.0], [5.0, 0.0], [2.0, 0.0]]])
    alive = np.array([[True, True, True, True]])
    neighbors = nearest_neighbors(positions, alive, n_neighbors=2)
    np.testing.assert_array_equal(neighbors[0], [[0, 1, 3], [1, 0, 3], [2, 3, 1], [3, 1, 0]])
    # agent 1 dead: nobody's neighbour, and its own neighbourhood is itself alone
    alive = np.array([[True, False, True, True]])
    neighbors = nearest_neighbors(positions, alive, n_neighbors=2)
    np.testing.assert_array_equal(neighbors[0], [[0, 3, 2], [1, -1, -1], [2, 3, 0], [3, 0, 2]])
    # more neighbours asked than teammates: the size is capped at the group, missing ones padded
    neighbors = nearest_neighbors(positions[:, :2], np.array([[True, True]]), n_neighbors=5)
    np.testing.assert_array_equal(neighbors[0], [[0, 1], [1, 0]])


def test_gather_neighbors_matches_a_loop():
    rng = np.random.default_rng(0)
    values = rng.normal(size=(3, 5, 4))
    neighbors = rng.integers(-1, 5, size=(3, 5, 3))
    gathered = gather_neighbors(th.as_tensor(values), th.as_tensor(neighbors)).numpy()
    expected = np.empty((3, 5, 3, 4))
    for group in range(3):
        for agent in range(5):
            for slot in range(3):
                index = neighbors[group, agent, slot]
                expected[group, agent, slot] = values[group, agent if index < 0 else index]
    np.testing.assert_array_equal(gathered, expected)


def test_relation_layer_masks_padding_and_ignores_non_neighbours():
    th.manual_seed(0)
    layer = RelationLayer(in_dim=6, n_heads=2, head_dim=3, out_dim=5)
    features = th.randn(2, 4, 6)
    neighbors = th.tensor([[[0, 1, -1], [1, 0, 2], [2, 1, 3], [3, -1, -1]]] * 2)
    output, log_probs = layer(features, neighbors)
    assert output.shape == (2, 4, 5) and log_probs.shape == (2, 4, 2, 3)
    probs = log_probs.exp()
    th.testing.assert_close(probs.sum(-1), th.ones(2, 4, 2))
    assert th.all(probs[:, 0, :, 2] == 0) and th.all(probs[:, 3, :, 1:] == 0)
    # agent 3 attends to itself only: its output depends on its own features alone
    changed = features.clone()
    changed[:, :3] = th.randn(2, 3, 6)
    output_changed, _ = layer(changed, neighbors)
    th.testing.assert_close(output_changed[:, 3], output[:, 3])
    assert not th.allclose(output_changed[:, 0], output[:, 0])


def test_relation_layer_is_permutation_equivariant():
    th.manual_seed(1)
    layer = RelationLayer(in_dim=4, n_heads=2, head_dim=2, out_dim=3)
    features = th.randn(1, 5, 4)
    neighbors = th.as_tensor(nearest_neighbors(np.random.default_rng(1).normal(size=(1, 5, 2)), np.ones((1, 5), bool), 2))
    output, _ = layer(features, neighbors)
    permutation = th.tensor([3, 0, 4, 1, 2])
    inverse = th.argsort(permutation)
    # agent permutation[i] becomes agent i; neighbour indices are renamed by the inverse permutation
    permuted_neighbors = inverse[neighbors[:, permutation]]
    permuted_output, _ = layer(features[:, permutation], permuted_neighbors)
    th.testing.assert_close(permuted_output, output[:, permutation])


def _relation_outputs_and_gradients(layer, features, neighbors):
    layer.zero_grad(set_to_none=True)
    features = features.clone().requires_grad_()
    output, log_probs = layer(features, neighbors)
    # a loss over the outputs and the valid log-probabilities (padding's are finfo.min, their gradient is 0 either way)
    (output * th.linspace(-1, 1, output.shape[-1])).sum().backward(retain_graph=True)
    (log_probs.clamp(min=-30) * 0.1).sum().backward()
    return [output.detach(), log_probs.detach(), features.grad] + [p.grad for p in layer.parameters()]


def test_dense_and_gathered_relation_attention_agree(monkeypatch):
    from sb3_coolman.baselines import dgn_policies

    th.manual_seed(2)
    layer = RelationLayer(in_dim=8, n_heads=3, head_dim=4, out_dim=6)
    features = th.randn(5, 7, 8)
    neighbors = th.as_tensor(nearest_neighbors(np.random.default_rng(2).normal(size=(5, 7, 2)),
                                               np.random.default_rng(3).random((5, 7)) > 0.3, 3))
    assert (neighbors < 0).any()  # dead agents and short neighbourhoods: padding on both paths
    dense = _relation_outputs_and_gradients(layer, features, neighbors)
    monkeypatch.setattr(dgn_policies, "DENSE_ATTENTION_MAX_AGENTS", 0)
    gathered = _relation_outputs_and_gradients(layer, features, neighbors)
    for a, b in zip(dense, gathered):
        th.testing.assert_close(a, b, rtol=1e-5, atol=1e-5)
    # a group larger than the dense limit takes the gathered path (memory linear in the group size)
    monkeypatch.setattr(dgn_policies, "DENSE_ATTENTION_MAX_AGENTS", 6)
    monkeypatch.setattr(RelationLayer, "_dense_attention", lambda *args: pytest.fail("dense path on a large group"))
    th.testing.assert_close(layer(features, neighbors)[0], dense[0], rtol=1e-5, atol=1e-5)


def test_relation_kl_is_the_kl_divergence_over_valid_agents():
    current = th.log_softmax(th.tensor([[[[0.0, 1.0, 2.0]]], [[[1.0, 1.0, 1.0]]]]), dim=-1)
    target = th.log_softmax(th.tensor([[[[2.0, 1.0, 0.0]]], [[[0.0, 0.0, 5.0]]]]), dim=-1)
    mask = th.tensor([[True], [False]])
    p, q = target[0, 0, 0].exp(), current[0, 0, 0].exp()
    expected = (p * (p.log() - q.log())).sum()
    th.testing.assert_close(relation_kl(current, target, mask), expected)
    assert relation_kl(current, current, th.ones(2, 1, dtype=th.bool)).abs() < 1e-7
    # padded slots (finfo.min in both) contribute nothing and stay finite
    padded = th.full((1, 1, 1, 3), th.finfo(th.float32).min)
    padded[..., 0] = 0.0
    assert relation_kl(padded, padded, th.ones(1, 1, dtype=th.bool)) == 0.0


# ---------------------------------------------------------------------------------------------------------------------
# Replay buffer
# ---------------------------------------------------------------------------------------------------------------------


def test_group_replay_buffer_keeps_groups_adjacency_and_dead_slots():
    observation_space = spaces.Box(0.0, 1.0, shape=(2,), dtype=np.float32)
    buffer = GroupReplayBuffer(60, observation_space, spaces.Discrete(3), device="cpu", n_envs=6, n_agents=3,
                               neighborhood_size=2)
    assert buffer.buffer_size == 10 and buffer.n_groups == 2
    obs = np.arange(12, dtype=np.float32).reshape(6, 2) + 1.0
    next_obs = obs + 100.0
    next_obs[4] = 0.0  # slot 4 (group 1, agent 1) dies: all-zero observation, not done
    neighbors = np.array([[[0, 1], [1, 0], [2, 1]], [[0, 2], [1, -1], [2, 0]]])
    infos = [{"TimeLimit.truncated": slot < 3} for slot in range(6)]
    dones = np.array([True, True, True, False, False, False])
    buffer.add(obs, next_obs, np.arange(6) % 3, np.arange(6, dtype=np.float32), dones, infos, neighbors=neighbors)
    samples = buffer._get_samples((np.array([0, 0]), np.array([0, 1])))
    np.testing.assert_array_equal(samples.observations[1].numpy(), obs[3:])
    np.testing.assert_array_equal(samples.neighbors.numpy(), neighbors)
    np.testing.assert_array_equal(samples.actions.numpy(), [[0, 1, 2], [0, 1, 2]])
    # group 0 was truncated by the time limit (bootstrap), group 1's slot 4 moved into a dead slot (terminal)
    np.testing.assert_array_equal(samples.dones.numpy(), [[0, 0, 0], [0, 1, 0]])
    np.testing.assert_array_equal(samples.next_alive.numpy(), [[True, True, True], [True, False, True]])
    with pytest.raises(ValueError, match="neighbors"):
        buffer.add(obs, next_obs, np.zeros(6), np.zeros(6), dones, infos)
    with pytest.raises(ValueError, match="groups"):
        GroupReplayBuffer(60, observation_space, spaces.Discrete(3), n_envs=7, n_agents=3)


def test_alive_mask_reads_all_zero_observations():
    observations = np.ones((2, 3, 4, 4))
    observations[1, 2] = 0.0
    np.testing.assert_array_equal(alive_mask(observations), [[True, True, True], [True, True, False]])


# ---------------------------------------------------------------------------------------------------------------------
# Learning, saving, the SB3 interface
# ---------------------------------------------------------------------------------------------------------------------


def test_dgn_learns_to_use_its_partners_observation():
    # Justification: the reward depends only on the partner's bit, which an agent sees only through the relation
    # layers, so a greedy accuracy far above 0.5 (the best any non-communicating policy can do) shows that the
    # adjacency, the attention and the Q-learning update all work together.
    th.set_num_threads(1)
    env = PartnerBitVecEnv(n_copies=4, seed=0)
    model = make_toy_model(env)
    model.learn(total_timesteps=6_000)  # 375 env calls of 16 slots, about 350 gradient steps
    accuracy = greedy_accuracy(model, PartnerBitVecEnv(n_copies=4, seed=123))
    assert accuracy > 0.9, f"greedy accuracy {accuracy:.3f}"
    assert model.logger.name_to_value["train/relation_kl"] >= 0.0


def test_dgn_save_load_round_trip(tmp_path):
    env = PartnerBitVecEnv(n_copies=2, seed=1)
    model = make_toy_model(env, learning_starts=50, relation_target="online", regularization_coef=0.1)
    model.learn(total_timesteps=600)
    obs = env.observations()
    actions, _ = model.predict(obs, deterministic=True, group_size=4)
    q_values = model.policy.q_values(obs.reshape(2, 4, 3)).numpy()
    model.save(tmp_path / "dgn")
    loaded = DGN.load(tmp_path / "dgn", env=env)
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True, group_size=4)[0], actions)
    np.testing.assert_allclose(loaded.policy.q_values(obs.reshape(2, 4, 3)).numpy(), q_values, rtol=1e-6)
    for online, target in zip(model.policy.q_net_target.parameters(), loaded.policy.q_net_target.parameters()):
        th.testing.assert_close(online, target)
    assert (loaded.n_agents, loaded.n_neighbors, loaded.relation_target) == (4, 1, "online")
    # training continues after load
    loaded.learn(total_timesteps=200, reset_num_timesteps=False)
    assert loaded.num_timesteps >= 800
    # without an env: predict on a group of another size (the attention does not care about N)
    bare = DGN.load(tmp_path / "dgn")
    assert bare.predict(obs[:3], deterministic=True)[0].shape == (3,)


def test_dgn_replay_buffer_round_trip_and_a_foreign_buffer_is_refused(tmp_path):
    env = PartnerBitVecEnv(n_copies=2, seed=1)
    model = make_toy_model(env, learning_starts=50)
    model.learn(total_timesteps=400)
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    loaded = make_toy_model(env, learning_starts=50)
    loaded.load_replay_buffer(tmp_path / "buffer.pkl")
    buffer, saved = loaded.replay_buffer, model.replay_buffer
    assert isinstance(buffer, GroupReplayBuffer) and (buffer.pos, buffer.full) == (saved.pos, saved.full) and buffer.pos > 0
    np.testing.assert_array_equal(buffer.observations, saved.observations)
    np.testing.assert_array_equal(buffer.neighbors, saved.neighbors)
    loaded.learn(total_timesteps=100, reset_num_timesteps=False)  # trains on the loaded transitions at once
    # a buffer of groups of another size
    other = make_toy_model(PartnerBitVecEnv(n_copies=1, seed=1), learning_starts=50)
    other.learn(total_timesteps=100)
    other.save_replay_buffer(tmp_path / "other.pkl")
    with pytest.raises(ValueError, match="n_groups=1, the model's 2"):
        loaded.load_replay_buffer(tmp_path / "other.pkl")


def test_dgn_predict_layouts_and_errors():
    env = PartnerBitVecEnv(n_copies=2, seed=2)
    model = make_toy_model(env)
    obs = env.observations()
    grouped, _ = model.predict(obs.reshape(2, 4, 3), deterministic=True)
    flat, _ = model.predict(obs, deterministic=True, group_size=4)
    assert grouped.shape == (2, 4)
    np.testing.assert_array_equal(grouped.reshape(-1), flat)
    with pytest.raises(ValueError, match="whole groups"):
        model.predict(obs[0], deterministic=True)
    with pytest.raises(ValueError, match="group_size"):
        model.predict(obs, deterministic=True, group_size=3)
    with pytest.raises(ValueError, match="relation_target"):
        make_toy_model(env, relation_target="future")
    with pytest.raises(ValueError, match="n_agents"):
        DGN("MlpPolicy", env, n_agents=3, policy_kwargs=dict(SMALL_POLICY))
    with pytest.raises(ValueError, match="n_neighbors"):
        DGN("MlpPolicy", env, n_neighbors=2, policy_kwargs=dict(SMALL_POLICY, n_neighbors=1))


def test_dgn_needs_groups_and_raw_observations():
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    with pytest.raises(ValueError, match="n_agents"):
        DGN("MlpPolicy", make_vec_env("CartPole-v1", n_envs=2), policy_kwargs=dict(positions_fn=toy_positions))
    with pytest.raises(ValueError, match="VecNormalize"):
        DGN("MlpPolicy", VecNormalize(PartnerBitVecEnv(n_copies=1)), policy_kwargs=dict(SMALL_POLICY))


class CountingCallback(BaseCallback):
    def __init__(self) -> None:
        super().__init__()
        self.calls = 0

    def _on_step(self) -> bool:
        self.calls += 1
        return True


def test_dgn_runs_on_the_battle_with_sb3_machinery(tmp_path):
    # the CnnPolicy (GridCNN), positions read from the battle's observation channels, callbacks and the progress bar
    th.set_num_threads(1)
    env = make_battle_vec_env(n_envs=1, seed=0, n_agents=4, n_opponents=4, map_size=10, max_cycles=25, respawn=False,
                              opponent="scripted")
    model = DGN("CnnPolicy", env, learning_starts=40, batch_size=8, buffer_size=2_000, seed=0, tensorboard_log=None)
    callback = CountingCallback()
    model.learn(total_timesteps=240, callback=callback, progress_bar=True)
    assert callback.calls == 60  # env calls: 240 agent-steps / 4 slots
    assert model.num_timesteps == 240 and model._n_updates > 0
    assert np.isfinite(model.logger.name_to_value["train/loss"])
    # dead agents (no respawn) show up as all-zero observations in the buffer and are masked
    stored = model.replay_buffer.alive[: model.replay_buffer.pos]
    assert stored.shape[1:] == (1, 4)
    obs = env.reset()
    assert model.predict(obs, deterministic=True)[0].shape == (4,)


@pytest.mark.slow
def test_dgn_team_learns_to_kill_more_than_a_random_team():
    # As for the DQN baseline: a random team almost never kills, a Q-learner that learns to close in and attack does.
    from sb3_coolman.evaluation import evaluate_battle

    th.set_num_threads(1)
    battle = dict(n_agents=4, n_opponents=4, map_size=8, max_cycles=100)
    env = make_battle_vec_env(n_envs=2, seed=0, opponent="random", **battle)
    model = DGN("CnnPolicy", env, learning_rate=5e-4, buffer_size=20_000, learning_starts=1_000, batch_size=16,
                gamma=0.9, train_freq=1, exploration_fraction=0.5, exploration_initial_eps=1.0,
                exploration_final_eps=0.05, seed=0)
    model.learn(total_timesteps=12_000)
    trained = evaluate_battle(model, n_episodes=6, respawn=True, opponent="random", seed=5, **battle)
    random_team = evaluate_battle("random", n_episodes=6, respawn=True, opponent="random", seed=5, **battle)
    assert trained["hits_ci"][0] > random_team["hits_ci"][1], (trained["hits"], random_team["hits"])
