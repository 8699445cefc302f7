"""Rollout buffer that keeps the agents of one (step, env copy) together, for a critic that sees the group."""

from collections.abc import Generator
from typing import Optional, Union

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.vec_env import VecNormalize

from sb3_coolman.common.type_aliases import GroupedRolloutBufferSamples


def alive_slots(observations: np.ndarray) -> np.ndarray:
    """
    Which slots hold a live agent: a dead agent's observation is all zeros, a live agent's never is
    (its own cell is marked in its view).

    Shapes:
        - observations: (n_slots, *obs_shape)
        - output: (n_slots,) bool

    :param observations: one observation per slot.
    :return: ``True`` where the observation has a non-zero entry.
    """
    # (n_slots, *obs_shape) -> (n_slots, prod(obs_shape)): one row per slot
    flat = np.asarray(observations).reshape(len(observations), -1)
    return np.any(flat != 0, axis=1)


def group_flat_indices(n_steps: int, n_copies: int, n_agents: int) -> np.ndarray:
    """
    Flat buffer indices of every (step, env copy) group, after SB3's ``swap_and_flatten``.

    ``swap_and_flatten`` turns the (n_steps, n_slots) layout into (n_slots * n_steps,) with the slot axis first,
    so the sample of ``slot`` at ``step`` sits at ``slot * n_steps + step`` (not ``step * n_slots + slot``).
    With ``slot = copy * n_agents + agent`` (the SuperSuit / ``make_battle_vec_env`` layout) the agents of one
    group are ``n_steps`` apart.

    Shapes:
        - output: (n_steps * n_copies, n_agents); row ``step * n_copies + copy``, column ``agent``

    :param n_steps: rollout length (the buffer's ``buffer_size``).
    :param n_copies: number of environment copies (``n_slots // n_agents``).
    :param n_agents: agents per copy.
    :return: integer indices into the flattened buffer arrays.
    """
    steps = np.arange(n_steps).reshape(n_steps, 1, 1)
    copies = np.arange(n_copies).reshape(1, n_copies, 1)
    agents = np.arange(n_agents).reshape(1, 1, n_agents)
    slots = copies * n_agents + agents
    # broadcast to (n_steps, n_copies, n_agents), then (n_steps * n_copies, n_agents): one row per group
    return (slots * n_steps + steps).reshape(n_steps * n_copies, n_agents)


class GroupedRolloutBuffer(RolloutBuffer):
    """
    Rollout buffer for CoolmanPPO: minibatches are made of whole (step, env copy) groups, so the heat-diffused
    critic sees, for every agent of a minibatch, the teammates it acted with at that step.

    SB3's :class:`~stable_baselines3.common.buffers.RolloutBuffer` shuffles single samples over steps x slots,
    which tears the agents of one step apart. Here the vec env's slots are read as ``slot = copy * n_agents + agent``
    and the shuffling is over groups; ``batch_size`` still counts agent samples, so it must be a multiple of
    ``n_agents``.

    Dead slots (an all-zero observation) are recorded in ``alive_mask`` and are left out of the losses; a
    transition into an all-zero observation ends that slot's GAE, as an episode end would.

    :param buffer_size: number of steps per rollout (``n_steps``)
    :param observation_space: one agent's observation space
    :param action_space: one agent's action space
    :param device: PyTorch device
    :param gae_lambda: factor for trade-off of bias vs variance for Generalized Advantage Estimator
    :param gamma: discount factor
    :param n_envs: number of vec env slots (``n_copies * n_agents``)
    :param n_agents: agents per environment copy
    :param whole_groups: minibatches of whole groups (``True``, what a critic that sees the group needs) or of single
        samples shuffled over steps x slots as SB3's buffer does (``False``; only for a critic that sees each agent
        alone, ``critic="local"``: its rows then are not groups)
    """

    alive_mask: np.ndarray

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        device: Union[th.device, str] = "auto",
        gae_lambda: float = 1,
        gamma: float = 0.99,
        n_envs: int = 1,
        n_agents: int = 1,
        whole_groups: bool = True,
    ):
        if n_agents < 1 or n_envs % n_agents != 0:
            raise ValueError(
                f"GroupedRolloutBuffer needs n_envs (vec env slots, {n_envs}) to be a multiple of n_agents ({n_agents}): "
                "slots are read as copy * n_agents + agent. Pass the n_agents of the environment."
            )
        self.n_agents = n_agents
        self.whole_groups = bool(whole_groups)
        self.n_copies = n_envs // n_agents
        super().__init__(buffer_size, observation_space, action_space, device, gae_lambda, gamma, n_envs)

    def reset(self) -> None:
        # CooLMAN: also track which slots hold a live agent, and the online critic's values (for clip_range_vf)
        self.alive_mask = np.zeros((self.buffer_size, self.n_envs), dtype=np.float32)
        self.online_values = np.zeros((self.buffer_size, self.n_envs), dtype=np.float32)
        super().reset()

    def set_online_values(self, online_values: np.ndarray) -> None:
        """
        The online critic's value of every sample, as at collection time, which ``clip_range_vf`` clips around
        (``old_online_values`` of the minibatches). Call it on the full buffer, before :meth:`get`.

        Shapes:
            - online_values: (n_steps, n_envs)

        :param online_values: one value per step and slot.
        """
        if self.generator_ready:
            raise RuntimeError("set_online_values must be called before get() flattens the buffer.")
        self.online_values = np.asarray(online_values, dtype=np.float32).reshape(self.buffer_size, self.n_envs)

    def add(
        self,
        obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        episode_start: np.ndarray,
        value: th.Tensor,
        log_prob: th.Tensor,
    ) -> None:
        """
        :param obs: observation of every slot, (n_envs, *obs_shape)
        :param action: action of every slot
        :param reward: reward of every slot (with the truncation bootstrap already added)
        :param episode_start: start of episode signal of every slot
        :param value: the target critic's value of every slot
        :param log_prob: log probability of the action of every slot
        """
        # CooLMAN: a slot is alive when its observation is not all zeros
        self.alive_mask[self.pos] = alive_slots(obs)
        super().add(obs, action, reward, episode_start, value, log_prob)

    def compute_returns_and_advantage(
        self, last_values: th.Tensor, dones: np.ndarray, last_alive: Optional[np.ndarray] = None
    ) -> None:
        """
        GAE(lambda) advantages and lambda-returns, as SB3 computes them, except that a transition into an all-zero
        (dead) observation is terminal for that slot and that dead steps get a zero advantage.

        :param last_values: the target critic's value of the observation after the last step, one per slot
        :param dones: whether the last step ended the episode, one per slot
        :param last_alive: whether the observation after the last step is alive, one per slot
            (``None``: read as all alive)
        """
        # Convert to numpy
        last_values = last_values.clone().cpu().numpy().flatten()  # type: ignore[assignment]
        if last_alive is None:
            last_alive = np.ones(self.n_envs, dtype=np.float32)

        last_gae_lam = 0
        for step in reversed(range(self.buffer_size)):
            if step == self.buffer_size - 1:
                # CooLMAN: dying (next observation all zeros) is terminal for the slot
                next_non_terminal = (1.0 - dones.astype(np.float32)) * np.asarray(last_alive, dtype=np.float32)
                next_values = last_values
            else:
                # CooLMAN: dying (next observation all zeros) is terminal for the slot
                next_non_terminal = (1.0 - self.episode_starts[step + 1]) * self.alive_mask[step + 1]
                next_values = self.values[step + 1]
            delta = self.rewards[step] + self.gamma * next_values * next_non_terminal - self.values[step]
            last_gae_lam = delta + self.gamma * self.gae_lambda * next_non_terminal * last_gae_lam
            self.advantages[step] = last_gae_lam
        # CooLMAN: a dead slot has nothing to learn from
        self.advantages *= self.alive_mask
        # TD(lambda) estimator: A^GAE + V_phi(o_t), eq. 20 read with V_phi(o_t) (see docs/DEVIATIONS.md)
        self.returns = self.advantages + self.values

    def get(self, batch_size: Optional[int] = None) -> Generator[GroupedRolloutBufferSamples, None, None]:
        """
        Yield minibatches of whole (step, env copy) groups in random order.

        :param batch_size: agent samples per minibatch, a multiple of ``n_agents`` (``None``: the whole buffer)
        :return: minibatches whose rows are ``n_groups * n_agents``, group after group, in slot order
        """
        assert self.full, "Rollout buffer must be full before sampling from it"
        if batch_size is None:
            batch_size = self.buffer_size * self.n_envs
        if batch_size % self.n_agents != 0:
            raise ValueError(
                f"batch_size ({batch_size}) counts agent samples and must be a multiple of n_agents ({self.n_agents}) "
                "so that minibatches hold whole groups."
            )
        # Prepare the data
        if not self.generator_ready:
            _tensor_names = [
                "observations",
                "actions",
                "values",
                "log_probs",
                "advantages",
                "returns",
                "alive_mask",  # CooLMAN
                "online_values",  # CooLMAN
            ]
            for tensor in _tensor_names:
                # (n_steps, n_envs, ...) -> (n_envs * n_steps, ...): flat index slot * n_steps + step
                self.__dict__[tensor] = self.swap_and_flatten(self.__dict__[tensor])
            self.generator_ready = True

        if not self.whole_groups:
            # SB3's order: single samples shuffled over steps x slots
            indices = np.random.permutation(self.buffer_size * self.n_envs)
            for start_idx in range(0, len(indices), batch_size):
                yield self._get_samples(indices[start_idx : start_idx + batch_size])
            return
        # CooLMAN: shuffle whole groups instead of single samples
        groups = group_flat_indices(self.buffer_size, self.n_copies, self.n_agents)
        group_order = np.random.permutation(len(groups))
        groups_per_batch = batch_size // self.n_agents
        start_idx = 0
        while start_idx < len(groups):
            # (groups_per_batch, n_agents) -> (groups_per_batch * n_agents,): group after group, slot order inside
            batch_inds = groups[group_order[start_idx : start_idx + groups_per_batch]].reshape(-1)
            yield self._get_samples(batch_inds)
            start_idx += groups_per_batch

    def _get_samples(  # type: ignore[override]
        self,
        batch_inds: np.ndarray,
        env: Optional[VecNormalize] = None,
    ) -> GroupedRolloutBufferSamples:
        data = (
            self.observations[batch_inds],
            # Cast to float32 (backward compatible), this would lead to RuntimeError for MultiBinary space
            self.actions[batch_inds].astype(np.float32, copy=False),
            self.values[batch_inds].flatten(),
            self.log_probs[batch_inds].flatten(),
            self.advantages[batch_inds].flatten(),
            self.returns[batch_inds].flatten(),
            self.alive_mask[batch_inds].flatten(),  # CooLMAN
            self.online_values[batch_inds].flatten(),  # CooLMAN
        )
        return GroupedRolloutBufferSamples(*tuple(map(self.to_torch, data)))
