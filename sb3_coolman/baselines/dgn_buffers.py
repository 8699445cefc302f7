"""Replay buffer of joint transitions for DGN: one entry holds a whole group's step, with its adjacency."""

import warnings
from typing import Any, NamedTuple, Optional

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import BaseBuffer
from stable_baselines3.common.vec_env import VecNormalize

from sb3_coolman.baselines.dgn_policies import alive_mask

try:
    import psutil
except ImportError:  # pragma: no cover - psutil is optional, as in SB3
    psutil = None


class GroupReplayBufferSamples(NamedTuple):
    """
    A minibatch of joint transitions.

    :param observations: (batch, n_agents, *obs_shape)
    :param actions: (batch, n_agents) int64
    :param next_observations: (batch, n_agents, *obs_shape)
    :param dones: (batch, n_agents) float, 1 where the slot's value must not be bootstrapped (termination, or a
        transition into a dead slot), time-limit truncations excluded when ``handle_timeout_termination``
    :param rewards: (batch, n_agents) float
    :param neighbors: (batch, n_agents, n_slots) int64, the adjacency at time t (column 0 the agent, -1 padding)
    :param alive: (batch, n_agents) bool, live agents at time t (the loss is taken over them)
    :param next_alive: (batch, n_agents) bool, live agents at time t + 1
    """

    observations: th.Tensor
    actions: th.Tensor
    next_observations: th.Tensor
    dones: th.Tensor
    rewards: th.Tensor
    neighbors: th.Tensor
    alive: th.Tensor
    next_alive: th.Tensor


class GroupReplayBuffer(BaseBuffer):
    """
    Replay buffer whose entries are joint transitions ``(O, A, O', R, C)`` of one group (DGN, Sec. 3.3), ``C``
    being the adjacency (neighbourhood indices) at time t, which DGN also uses at t + 1 (the reference stores one
    adjacency per transition and feeds it with both ``states`` and ``new_states``).

    The vec env has ``n_envs = n_groups * n_agents`` slots in the order ``slot = group * n_agents + agent``;
    ``buffer_size`` counts agent transitions as in SB3's ``ReplayBuffer`` (so ``buffer_size // n_envs`` steps of all
    groups are kept), and ``sample(batch_size)`` draws ``batch_size`` joint transitions (the reference's batch of
    128 is 128 joint transitions).

    :param buffer_size: capacity in agent transitions.
    :param observation_space: one agent's observation space.
    :param action_space: one agent's discrete action space.
    :param device: PyTorch device of the samples.
    :param n_envs: number of vec env slots (n_groups * n_agents).
    :param optimize_memory_usage: not supported (must be False); kept for the SB3 signature.
    :param handle_timeout_termination: bootstrap through time-limit truncations (``TimeLimit.truncated``).
    :param n_agents: agents per group.
    :param neighborhood_size: columns of the stored adjacency (n_neighbors + 1, at most n_agents).
    """

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        device: th.device | str = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
        n_agents: int = 1,
        neighborhood_size: int = 1,
    ) -> None:
        super().__init__(buffer_size, observation_space, action_space, device, n_envs=n_envs)
        if optimize_memory_usage:
            raise ValueError("GroupReplayBuffer does not support optimize_memory_usage=True; use a smaller buffer_size.")
        if not isinstance(action_space, spaces.Discrete):
            raise ValueError(f"GroupReplayBuffer stores discrete actions, got {action_space}.")
        if n_agents < 1 or n_envs % n_agents != 0:
            raise ValueError(f"The vec env's {n_envs} slots cannot be split into groups of n_agents={n_agents}.")
        if not 1 <= neighborhood_size <= n_agents:
            raise ValueError(f"neighborhood_size must be in [1, n_agents={n_agents}], got {neighborhood_size}.")
        self.n_agents = n_agents
        self.n_groups = n_envs // n_agents
        self.neighborhood_size = neighborhood_size
        self.optimize_memory_usage = False
        self.handle_timeout_termination = handle_timeout_termination
        # Like SB3: the capacity counts agent transitions, one row holds every slot of one step.
        self.buffer_size = max(buffer_size // n_envs, 1)
        group = (self.buffer_size, self.n_groups, n_agents)
        self.observations = np.zeros((*group, *self.obs_shape), dtype=observation_space.dtype)
        self.next_observations = np.zeros((*group, *self.obs_shape), dtype=observation_space.dtype)
        self.actions = np.zeros(group, dtype=np.int64)
        self.rewards = np.zeros(group, dtype=np.float32)
        self.dones = np.zeros(group, dtype=np.float32)
        self.timeouts = np.zeros(group, dtype=np.float32)
        self.neighbors = np.zeros((*group, neighborhood_size), dtype=np.int64)
        self.alive = np.zeros(group, dtype=bool)
        self.next_alive = np.zeros(group, dtype=bool)
        if psutil is not None:
            total = sum(
                array.nbytes
                for array in (self.observations, self.next_observations, self.actions, self.rewards, self.neighbors)
            )
            available = psutil.virtual_memory().available
            if total > available:
                warnings.warn(
                    "This system does not have apparently enough memory to store the complete "
                    f"replay buffer {total / 1e9:.2f}GB > {available / 1e9:.2f}GB"
                )

    def _group(self, array: np.ndarray) -> np.ndarray:
        # (n_envs, *rest) -> (n_groups, n_agents, *rest): slot = group * n_agents + agent
        array = np.asarray(array)
        return array.reshape(self.n_groups, self.n_agents, *array.shape[1:])

    def add(  # type: ignore[override]
        self,
        obs: np.ndarray,
        next_obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
        neighbors: Optional[np.ndarray] = None,
    ) -> None:
        """
        Store one step of every group.

        Shapes:
            - obs, next_obs: (n_envs, *obs_shape) in slot order
            - action, reward, done: (n_envs,)
            - neighbors: (n_groups, n_agents, neighborhood_size)

        :param obs: observations at t.
        :param next_obs: observations at t + 1 (terminal observations where a slot's episode ended).
        :param action: actions taken.
        :param reward: rewards received.
        :param done: episode ends.
        :param infos: the vec env's infos (time-limit truncations).
        :param neighbors: the adjacency at t, as used to act.
        """
        if neighbors is None:
            raise ValueError("GroupReplayBuffer.add needs the adjacency used at time t (neighbors=...).")
        neighbors = np.asarray(neighbors)
        expected = (self.n_groups, self.n_agents, self.neighborhood_size)
        if neighbors.shape != expected:
            raise ValueError(f"neighbors must have shape {expected}, got {neighbors.shape}.")
        obs_groups = self._group(obs)
        next_obs_groups = self._group(next_obs)
        self.observations[self.pos] = obs_groups
        self.next_observations[self.pos] = next_obs_groups
        # (n_envs,) or (n_envs, 1) -> (n_envs,) -> (n_groups, n_agents)
        self.actions[self.pos] = self._group(np.asarray(action).reshape(self.n_envs))
        self.rewards[self.pos] = self._group(reward)
        self.dones[self.pos] = self._group(done)
        self.neighbors[self.pos] = neighbors
        # A dead slot's observation is all zeros (a live agent's never is): (n_groups, n_agents)
        self.alive[self.pos] = alive_mask(obs_groups)
        self.next_alive[self.pos] = alive_mask(next_obs_groups)
        if self.handle_timeout_termination:
            self.timeouts[self.pos] = self._group(np.array([info.get("TimeLimit.truncated", False) for info in infos]))
        self.pos += 1
        if self.pos == self.buffer_size:
            self.full = True
            self.pos = 0

    def sample(self, batch_size: int, env: Optional[VecNormalize] = None) -> GroupReplayBufferSamples:  # type: ignore[override]
        """
        :param batch_size: number of joint transitions (steps of one group) to draw, uniformly with replacement.
        :param env: unused (VecNormalize is not supported by DGN); kept for the SB3 signature.
        :return: the minibatch.
        """
        upper_bound = self.buffer_size if self.full else self.pos
        step_inds = np.random.randint(0, upper_bound, size=batch_size)
        group_inds = np.random.randint(0, self.n_groups, size=batch_size)
        return self._get_samples((step_inds, group_inds), env=env)

    def _get_samples(  # type: ignore[override]
        self, batch_inds: tuple[np.ndarray, np.ndarray], env: Optional[VecNormalize] = None
    ) -> GroupReplayBufferSamples:
        step_inds, group_inds = batch_inds
        dones = self.dones[step_inds, group_inds]
        if self.handle_timeout_termination:
            dones = dones * (1.0 - self.timeouts[step_inds, group_inds])
        next_alive = self.next_alive[step_inds, group_inds]
        # A transition into a dead slot (all-zero observation) is terminal for that slot.
        dones = np.maximum(dones, (~next_alive).astype(np.float32))
        data = (
            self.observations[step_inds, group_inds],
            self.actions[step_inds, group_inds],
            self.next_observations[step_inds, group_inds],
            dones,
            self.rewards[step_inds, group_inds],
            self.neighbors[step_inds, group_inds],
            self.alive[step_inds, group_inds],
            next_alive,
        )
        # CooLMAN: the fancy-indexed arrays are fresh copies, so the tensors share their memory (SB3's to_torch copies
        # once more, 1024 observations twice per update)
        return GroupReplayBufferSamples(*(th.as_tensor(array, device=self.device) for array in data))
