"""
DGN: Graph Convolutional Reinforcement Learning (Jiang, Dun, Huang and Lu, ICLR 2020), as an SB3 off-policy algorithm.

Faithful to the authors' code (https://github.com/PKU-RL/DGN): ``Battle/multi_battle.py`` for the battle setting
(architecture, hyperparameters) and ``routers_regularization.py`` for the temporal relation regularisation. Where
this implementation differs, the docstring of :class:`DGN` says so.
"""

import io
import pathlib
from copy import deepcopy
from typing import Any, ClassVar, Optional, TypeVar, Union

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.save_util import load_from_pkl
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.utils import LinearSchedule
from stable_baselines3.common.vec_env import VecEnv

from sb3_coolman.baselines.dgn_buffers import GroupReplayBuffer, GroupReplayBufferSamples
from sb3_coolman.baselines.dgn_policies import CnnPolicy, DGNPolicy, MlpPolicy
from sb3_coolman.baselines.exploration import BattleCounterMixin, battle_epsilon, check_schedule
from sb3_coolman.common.precision import PRECISIONS, resolve_precision
from sb3_coolman.common.save_util import CheckedLoadMixin

SelfDGN = TypeVar("SelfDGN", bound="DGN")

RELATION_TARGETS = ("target", "online")


def relation_kl(log_probs: th.Tensor, target_log_probs: th.Tensor, mask: th.Tensor) -> th.Tensor:
    """
    Temporal relation regularisation: ``KL(target || current)`` of the attention distributions, averaged over heads
    and over the agents where ``mask`` holds. As Keras' ``kullback_leibler_divergence(y_true, y_pred)`` in the
    reference, with ``y_true`` the attention at t + 1 and ``y_pred`` the attention at t.

    Shapes:
        - log_probs: (batch, n_agents, n_heads, n_slots), log attention at t (gradient flows here)
        - target_log_probs: (batch, n_agents, n_heads, n_slots), log attention at t + 1 (constant)
        - mask: (batch, n_agents) bool
        - output: scalar

    :param log_probs: log attention weights at t.
    :param target_log_probs: log attention weights at t + 1.
    :param mask: agents that count.
    :return: the mean KL divergence (0 when no agent counts).
    """
    target_probs = target_log_probs.exp()
    # Padded slots hold finfo.min in both (probability 0), so their terms are 0 * 0 and stay finite.
    # sum over n_slots, mean over n_heads: (batch, n_agents, n_heads, n_slots) -> (batch, n_agents)
    kl = (target_probs * (target_log_probs - log_probs)).sum(-1).mean(-1)
    weights = mask.to(kl.dtype)
    return (kl * weights).sum() / weights.sum().clamp(min=1.0)


class DGN(CheckedLoadMixin, BattleCounterMixin, OffPolicyAlgorithm):
    """
    DGN (Graph Convolutional Reinforcement Learning for multi-agent cooperation).

    Paper: https://arxiv.org/abs/1810.09202 (ICLR 2020). Reference code: https://github.com/PKU-RL/DGN.

    The vec env holds groups of ``n_agents`` agents (``slot = group * n_agents + agent``, as
    :func:`sb3_coolman.envs.make_battle_vec_env` lays them out). Each agent's Q-values come from its own encoding and
    two relation layers of multi-head attention over itself and its ``n_neighbors`` nearest live teammates (by
    position; 3 in the reference's battle). The loss over a minibatch of joint transitions ``(O, A, O', R, C)`` is

    .. math::

        \\mathcal{L} = \\frac{1}{|S|} \\sum_{S} \\frac{1}{N} \\sum_i \\left(y_i - Q(O_{i,C}, a_i)\\right)^2
          + \\lambda\\, D_{KL}\\left(\\mathcal{G}^{\\kappa}(O'_{i,C}) \\,\\|\\, \\mathcal{G}^{\\kappa}(O_{i,C})\\right),
        \\quad y_i = r_i + \\gamma \\max_{a'} Q_{target}(O'_{i,C}, a')

    with the same adjacency C at t and t + 1 (the reference's), ``G^kappa`` the attention of the last relation
    layer, and the target network soft-updated after every gradient step.

    Against the reference code (why, and what it costs: docs/DEVIATIONS.md, "DGN against its reference code"):

    - the ``CnnPolicy`` encodes with the project's ``GridCNN`` (Table 3's encoder, shared with every baseline); the
      reference's battle encoder (an MLP 512 -> 128) is the ``MlpPolicy``, on the whole flattened observation;
    - the replay ratio and the exploration are the reference's (``store_freq=3``, ``train_freq=3``,
      ``gradient_steps=-1``: one update per stored joint transition whatever ``n_envs`` is; epsilon 0.6, times 0.996
      at the end of every battle over all copies, floored at 0.01, per agent, from the first step on);
    - the relation regularisation takes the target network's attention at t + 1 (``relation_target="target"``, as
      pytorch_DGN; ``"online"``: the authors' choice, one more forward pass), in the reference's KL direction, on the
      agent's own attention row, masked to agents alive at t and t + 1, weighted by ``regularization_coef`` in one
      Adam (the reference's battle script does not use it: ``regularization_coef=0``);
    - dead agents (all-zero observation) are never neighbours and are left out of the loss, a transition into a dead
      slot is terminal, missing neighbours are masked out of the attention, time-limit truncations bootstrap, and
      the gradient norm is clipped at ``max_grad_norm`` (the reference does not clip).

    :param policy: the policy (``"CnnPolicy"``, ``"MlpPolicy"`` or a :class:`DGNPolicy` subclass).
    :param env: a vec env of groups with an ``n_agents`` attribute (or pass ``n_agents``).
    :param learning_rate: Adam learning rate (reference battle: 3e-5), or a schedule of the remaining progress.
    :param buffer_size: replay capacity in agent transitions (``buffer_size // n_envs`` steps of every group).
    :param learning_starts: agent steps of uniformly random actions before learning starts.
    :param batch_size: joint transitions (group steps) per gradient step (reference: 128).
    :param tau: soft update coefficient of the target network (reference: 0.01).
    :param gamma: discount factor (reference battle: 0.96).
    :param train_freq: train every ``train_freq`` env steps (reference: 3), or ``(n, "step")``.
    :param gradient_steps: gradient steps per training round; ``-1`` (default): one per joint transition stored
        since the last round (the reference's ratio).
    :param store_freq: store the joint transitions of every ``store_freq``-th env step (reference: 3; 1 stores all).
    :param n_neighbors: teammates each agent attends to, nearest first (reference battle: 3).
    :param regularization_coef: weight lambda of the temporal relation regularisation (0 turns it off).
    :param relation_target: network that gives the attention at t + 1: ``"target"`` or ``"online"`` (see above).
    :param exploration_decay: epsilon is multiplied by this at the end of every battle (reference: 0.996); ``None``:
        SB3's linear decay over ``exploration_fraction`` of the budget.
    :param exploration_fraction: fraction of training over which epsilon decays linearly (``exploration_decay=None``).
    :param exploration_initial_eps: initial epsilon (reference: 0.6).
    :param exploration_final_eps: final epsilon (reference: 0.01).
    :param max_grad_norm: gradient clipping norm.
    :param n_agents: agents per group, when the env has no ``n_agents`` attribute.
    :param replay_buffer_kwargs: extra keyword arguments of :class:`GroupReplayBuffer`.
    :param stats_window_size: episodes averaged in the rollout logs.
    :param tensorboard_log: TensorBoard log folder (None: no TensorBoard).
    :param policy_kwargs: keyword arguments of the policy.
    :param precision: the encoders' arithmetic, as CoolmanPPO's (``"auto"``: bfloat16 autocast on a CPU with AMX or
        AVX-512 BF16 and on CUDA; ``"fp32"``; ``"bf16"``); relation layers, Q head, loss and optimizer stay float32.
    :param verbose: 0 silent, 1 info, 2 debug.
    :param seed: random seed.
    :param device: torch device.
    :param _init_setup_model: whether to build the networks at construction.
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"CnnPolicy": CnnPolicy, "MlpPolicy": MlpPolicy}
    #: ``predict`` takes whole groups (DGN communicates at execution); read by :func:`sb3_coolman.evaluation.evaluate_battle`.
    acts_on_groups: ClassVar[bool] = True
    exploration_schedule: Schedule
    policy: DGNPolicy
    replay_buffer: GroupReplayBuffer

    def __init__(
        self,
        policy: Union[str, type[DGNPolicy]],
        env: Union[GymEnv, str, None],
        learning_rate: Union[float, Schedule] = 3e-5,
        buffer_size: int = 100_000,
        learning_starts: int = 10_000,
        batch_size: int = 128,
        tau: float = 0.01,
        gamma: float = 0.96,
        train_freq: Union[int, tuple[int, str]] = 3,
        gradient_steps: int = -1,
        store_freq: int = 3,
        n_neighbors: int = 3,
        regularization_coef: float = 0.03,
        relation_target: str = "target",
        exploration_decay: Optional[float] = 0.996,
        exploration_fraction: float = 0.1,
        exploration_initial_eps: float = 0.6,
        exploration_final_eps: float = 0.01,
        max_grad_norm: float = 10.0,
        n_agents: Optional[int] = None,
        replay_buffer_kwargs: Optional[dict[str, Any]] = None,
        stats_window_size: int = 100,
        tensorboard_log: Optional[str] = None,
        policy_kwargs: Optional[dict[str, Any]] = None,
        precision: str = "auto",
        verbose: int = 0,
        seed: Optional[int] = None,
        device: Union[th.device, str] = "auto",
        _init_setup_model: bool = True,
    ) -> None:
        if precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}.")
        check_schedule(exploration_decay, None)
        if isinstance(store_freq, bool) or not isinstance(store_freq, (int, np.integer)) or store_freq < 1:
            raise ValueError(f"store_freq must be a positive int (store every store_freq-th step), got {store_freq!r}.")
        if relation_target not in RELATION_TARGETS:
            raise ValueError(f"relation_target must be one of {RELATION_TARGETS}, got {relation_target!r}.")
        if regularization_coef < 0:
            raise ValueError(f"regularization_coef must be >= 0, got {regularization_coef}.")
        policy_kwargs = dict(policy_kwargs or {})
        if policy_kwargs.setdefault("n_neighbors", n_neighbors) != n_neighbors:
            raise ValueError(
                f"n_neighbors={n_neighbors} contradicts policy_kwargs['n_neighbors']={policy_kwargs['n_neighbors']}; "
                "pass it once, as DGN(n_neighbors=...)."
            )
        super().__init__(
            policy,
            env,
            learning_rate,
            buffer_size,
            learning_starts,
            batch_size,
            tau,
            gamma,
            train_freq,
            gradient_steps,
            action_noise=None,
            replay_buffer_class=GroupReplayBuffer,
            replay_buffer_kwargs=replay_buffer_kwargs,
            optimize_memory_usage=False,
            policy_kwargs=policy_kwargs,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            device=device,
            seed=seed,
            sde_support=False,
            supported_action_spaces=(spaces.Discrete,),
            support_multi_env=True,
        )
        self.n_neighbors = n_neighbors
        self.regularization_coef = regularization_coef
        self.relation_target = relation_target
        self.store_freq = int(store_freq)
        self.exploration_decay = exploration_decay
        self.exploration_fraction = exploration_fraction
        self.exploration_initial_eps = exploration_initial_eps
        self.exploration_final_eps = exploration_final_eps
        self.max_grad_norm = max_grad_norm
        self.precision = precision
        # epsilon-greedy from the first step on, as the reference
        self.exploration_rate = exploration_initial_eps
        # battles finished (over all copies): the clock of exploration_decay; env steps and joint transitions stored
        self._n_battles = 0
        self._n_env_steps = 0
        self._stored_since_train = 0
        self.n_agents = n_agents
        # The adjacency the last actions were chosen with, stored with their transition.
        self._last_neighbors: Optional[np.ndarray] = None
        if self.env is not None:
            self.n_agents = self._resolve_n_agents(self.env, n_agents)
        if _init_setup_model:
            self._setup_model()

    @staticmethod
    def _resolve_n_agents(env: VecEnv, requested: Optional[int]) -> int:
        """
        :param env: the vec env.
        :param requested: the ``n_agents`` argument, if any.
        :return: the group size, from the env's ``n_agents`` attribute or the argument.
        """
        env_n_agents = getattr(env, "n_agents", None)  # VecEnvWrapper forwards attribute lookups to the wrapped env
        if env_n_agents is not None and requested is not None and int(env_n_agents) != int(requested):
            raise ValueError(f"n_agents={requested} contradicts the env's n_agents={env_n_agents}; leave it out.")
        n_agents = env_n_agents if env_n_agents is not None else requested
        if n_agents is None:
            raise ValueError(
                "DGN needs groups of agents: use a vec env with an `n_agents` attribute "
                "(sb3_coolman.envs.make_battle_vec_env) or pass DGN(..., n_agents=...)."
            )
        if n_agents < 1 or env.num_envs % int(n_agents) != 0:
            raise ValueError(
                f"The vec env's {env.num_envs} slots cannot be split into groups of n_agents={n_agents} "
                "(slot = group * n_agents + agent)."
            )
        return int(n_agents)

    def _setup_model(self) -> None:
        if self.env is not None:
            # CooLMAN: on load with a new env, `n_agents` from the saved data must yield to the env's.
            self.n_agents = self._resolve_n_agents(self.env, None if hasattr(self.env, "n_agents") else self.n_agents)
        if self.n_agents is None:
            raise ValueError("DGN needs n_agents (from the env or the argument) to set up its replay buffer.")
        if self._vec_normalize_env is not None:
            # the alive mask reads the exact zeros of dead slots, which normalisation destroys
            raise ValueError("DGN does not support VecNormalize (dead agents are recognised by all-zero observations).")
        self.replay_buffer_kwargs = dict(self.replay_buffer_kwargs)
        self.replay_buffer_kwargs["n_agents"] = self.n_agents
        self.replay_buffer_kwargs["neighborhood_size"] = min(self.n_neighbors + 1, self.n_agents)
        super()._setup_model()
        self.exploration_schedule = LinearSchedule(
            self.exploration_initial_eps, self.exploration_final_eps, self.exploration_fraction
        )
        # CooLMAN: the encoders' autocast (a run-time setting: the weights stay float32)
        self.policy.set_precision(resolve_precision(self.precision, self.device))

    def load_replay_buffer(self, path: Union[str, pathlib.Path, io.BufferedIOBase], truncate_last_traj: bool = True) -> None:
        """
        Load a replay buffer saved by :meth:`save_replay_buffer` (a resumed run continues with the transitions it had).

        :param path: the pickled :class:`GroupReplayBuffer`.
        :param truncate_last_traj: unused (no ``HerReplayBuffer``); kept for the SB3 signature.
        :raises ValueError: when the file holds another kind of buffer, or one whose groups or spaces differ from the
            model's (a buffer of another env).
        """
        # CooLMAN: SB3 accepts only ReplayBuffer subclasses; DGN's buffer stores whole groups
        buffer = load_from_pkl(path, self.verbose)
        if not isinstance(buffer, GroupReplayBuffer):
            raise ValueError(f"{path} holds a {type(buffer).__name__}, not DGN's GroupReplayBuffer.")
        current = self.replay_buffer
        if current is not None:
            for name in ("n_groups", "n_agents", "neighborhood_size", "obs_shape"):
                if getattr(buffer, name) != getattr(current, name):
                    raise ValueError(
                        f"The replay buffer {path} has {name}={getattr(buffer, name)}, the model's {getattr(current, name)}: "
                        "it was saved with another env or n_neighbors; train without it or with the run's own settings."
                    )
        buffer.device = self.device
        self.replay_buffer = buffer

    def set_env(self, env: GymEnv, force_reset: bool = True) -> None:
        """
        Set a new env with the same number of slots and groups (use ``DGN.load(path, env)`` to change them).

        :param env: the new env.
        :param force_reset: reset it before training.
        """
        super().set_env(env, force_reset)
        n_agents = self._resolve_n_agents(self.env, None if hasattr(self.env, "n_agents") else self.n_agents)
        if n_agents != self.n_agents:
            raise ValueError(
                f"The new env has groups of {n_agents} agents, the model's replay buffer {self.n_agents}; "
                "use DGN.load(path, env=new_env) to change the group size."
            )

    def _group(self, array: np.ndarray) -> np.ndarray:
        # (n_envs, *rest) -> (n_groups, n_agents, *rest): slot = group * n_agents + agent
        array = np.asarray(array)
        return array.reshape(-1, self.n_agents, *array.shape[1:])

    def _on_step(self) -> None:
        """Update the exploration rate (the target network is soft-updated after each gradient step instead)."""
        if self.exploration_decay is not None:
            self.exploration_rate = battle_epsilon(
                self._n_battles, self.exploration_initial_eps, self.exploration_final_eps, decay=self.exploration_decay
            )
        else:
            self.exploration_rate = self.exploration_schedule(self._current_progress_remaining)
        self.logger.record("rollout/exploration_rate", self.exploration_rate)
        self.logger.record("rollout/battles", self._n_battles)

    def _explore(self, actions: np.ndarray, epsilon: float) -> np.ndarray:
        """
        Per-agent epsilon-greedy, as the reference (each agent independently takes a random action).

        :param actions: greedy actions, any shape.
        :param epsilon: probability of a random action.
        :return: the actions after exploration.
        """
        if epsilon <= 0:
            return actions
        random_actions = np.random.randint(int(self.action_space.n), size=actions.shape)
        return np.where(np.random.rand(*actions.shape) < epsilon, random_actions, actions)

    def _sample_action(
        self, learning_starts: int, action_noise: Any = None, n_envs: int = 1
    ) -> tuple[np.ndarray, np.ndarray]:
        # CooLMAN: act on whole groups, per-agent epsilon-greedy, and keep the adjacency for the replay buffer.
        assert self._last_obs is not None, "self._last_obs was not set"
        groups = self._group(self._last_obs)
        neighbors = self.policy.compute_neighbors(groups)
        # CooLMAN: epsilon-greedy from the first step on (the reference has no uniformly random warm-up)
        greedy = self.policy.q_values(groups, neighbors).argmax(dim=-1).cpu().numpy()
        actions = self._explore(greedy, self.exploration_rate)
        self._last_neighbors = neighbors
        # (n_groups, n_agents) -> (n_envs,)
        flat_actions = actions.reshape(-1)
        return flat_actions, flat_actions

    def _store_transition(
        self,
        replay_buffer: GroupReplayBuffer,  # type: ignore[override]
        buffer_action: np.ndarray,
        new_obs: np.ndarray,  # type: ignore[override]
        reward: np.ndarray,
        dones: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        # Copied from OffPolicyAlgorithm._store_transition (SB3 2.x).
        # CooLMAN: no VecNormalize branch (refused in _setup_model) and no Dict branch (Box observations only).
        # CooLMAN: only every store_freq-th step is stored, as the reference
        self._n_env_steps += 1
        if (self._n_env_steps - 1) % self.store_freq != 0:
            self._last_obs = new_obs
            return
        if self.num_timesteps > self.learning_starts:
            # joint transitions the next training round owes one gradient step each (gradient_steps=-1)
            self._stored_since_train += self.env.num_envs // self.n_agents
        self._last_original_obs, new_obs_, reward_ = self._last_obs, new_obs, reward
        next_obs = deepcopy(new_obs_)
        for i, done in enumerate(dones):
            if done and infos[i].get("terminal_observation") is not None:
                next_obs[i] = infos[i]["terminal_observation"]
        replay_buffer.add(
            self._last_original_obs,  # type: ignore[arg-type]
            next_obs,
            buffer_action,
            reward_,
            dones,
            infos,
            neighbors=self._last_neighbors,  # CooLMAN: the adjacency C of the joint transition
        )
        self._last_obs = new_obs

    def train(self, gradient_steps: int, batch_size: int = 128) -> None:
        """
        :param gradient_steps: gradient steps to take (with ``gradient_steps=-1``: replaced by the number of joint
            transitions stored since the last round, the reference's one update per stored transition).
        :param batch_size: joint transitions per gradient step.
        """
        if self.gradient_steps < 0:
            gradient_steps = self._stored_since_train
        self._stored_since_train = 0
        if gradient_steps <= 0:
            return
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        td_losses, kl_losses, losses = [], [], []
        for _ in range(gradient_steps):
            replay_data = self.replay_buffer.sample(batch_size)
            loss, td_loss, kl_loss = self._loss(replay_data)
            self.policy.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            th.nn.utils.clip_grad_norm_(self.policy.q_net.parameters(), self.max_grad_norm)
            self.policy.optimizer.step()
            # The reference soft-updates every module of the target after every training step.
            # CooLMAN: one multi-tensor lerp, phi + tau (theta - phi), instead of SB3's polyak_update loop of two ops
            # per tensor (DGN soft-updates after every one of its many small updates)
            with th.no_grad():
                th._foreach_lerp_(list(self.policy.q_net_target.parameters()), list(self.policy.q_net.parameters()), self.tau)
            losses.append(loss.item())
            td_losses.append(td_loss.item())
            kl_losses.append(kl_loss.item())
        self._n_updates += gradient_steps
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/loss", np.mean(losses))
        self.logger.record("train/td_loss", np.mean(td_losses))
        self.logger.record("train/relation_kl", np.mean(kl_losses))

    def _loss(self, replay_data: GroupReplayBufferSamples) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """
        The DGN loss on a minibatch of joint transitions.

        Shapes:
            - replay_data: see :class:`GroupReplayBufferSamples` (batch, n_agents, ...)
            - outputs: three scalars

        :param replay_data: the minibatch.
        :return: total loss, TD loss, relation KL.
        """
        neighbors = replay_data.neighbors
        # At t + 1 the adjacency of t is kept (the reference's), less the teammates that died in between.
        # (batch, n_agents, n_slots) gathered alive flags -> mask of neighbours alive at t + 1
        neighbor_alive = th.gather(
            replay_data.next_alive.unsqueeze(1).expand(-1, neighbors.shape[1], -1), 2, neighbors.clamp(min=0)
        )
        is_self = th.zeros_like(neighbors, dtype=th.bool)
        is_self[..., 0] = True
        next_neighbors = th.where((neighbor_alive | is_self) & (neighbors >= 0), neighbors, th.full_like(neighbors, -1))
        with th.no_grad():
            next_output = self.policy.q_net_target(replay_data.next_observations, next_neighbors)
            # max_a' Q_target(O'_C, a'): (batch, n_agents, n_actions) -> (batch, n_agents)
            next_q_values = next_output.q_values.max(dim=-1).values
            target_q_values = replay_data.rewards + (1.0 - replay_data.dones) * self.gamma * next_q_values
        output = self.policy.q_net(replay_data.observations, neighbors)
        # Q(O_C, a): (batch, n_agents, n_actions) -> (batch, n_agents)
        current_q_values = th.gather(output.q_values, 2, replay_data.actions.unsqueeze(-1)).squeeze(-1)
        alive = replay_data.alive.to(current_q_values.dtype)
        # Mean squared TD error over the live agents of the minibatch (the reference's mse over all agents).
        td_loss = (((current_q_values - target_q_values) ** 2) * alive).sum() / alive.sum().clamp(min=1.0)
        kl_loss = th.zeros((), device=td_loss.device)
        if self.regularization_coef > 0:
            if self.relation_target == "target":
                target_log_probs = next_output.attention_log_probs[-1]
            else:
                with th.no_grad():
                    target_log_probs = self.policy.q_net(replay_data.next_observations, next_neighbors).attention_log_probs[-1]
            kl_mask = replay_data.alive & replay_data.next_alive
            kl_loss = relation_kl(output.attention_log_probs[-1], target_log_probs, kl_mask)
        return td_loss + self.regularization_coef * kl_loss, td_loss, kl_loss

    def predict(  # type: ignore[override]
        self,
        observation: np.ndarray,
        state: Optional[tuple[np.ndarray, ...]] = None,
        episode_start: Optional[np.ndarray] = None,
        deterministic: bool = False,
        group_size: Optional[int] = None,
    ) -> tuple[np.ndarray, Optional[tuple[np.ndarray, ...]]]:
        """
        Actions of whole groups (DGN communicates at execution), epsilon-greedy unless ``deterministic``.

        :param observation: one group ``(n_agents, *obs_shape)`` in slot order, several groups
            ``(n_groups, n_agents, *obs_shape)``, or flat ``(n_groups * group_size, *obs_shape)`` with ``group_size``
            (a vec env's observation: ``group_size=model.n_agents``). Any group size works, not only the training one.
        :param state: unused (no recurrence); returned as is.
        :param episode_start: unused.
        :param deterministic: greedy actions if True, else epsilon-greedy with the current exploration rate.
        :param group_size: agents per group for flat input.
        :return: actions with the observation's leading shape, and ``state``.
        """
        actions, state = self.policy.predict(observation, state, episode_start, deterministic, group_size=group_size)
        if not deterministic:
            actions = self._explore(actions, self.exploration_rate)
        return actions, state

    def learn(
        self: SelfDGN,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "DGN",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfDGN:
        """
        :param total_timesteps: agent steps to train for (each env step counts ``n_envs`` = groups x agents).
        :param callback: callback(s) called at every env step.
        :param log_interval: log every ``log_interval`` finished slot episodes.
        :param tb_log_name: TensorBoard run name.
        :param reset_num_timesteps: restart the timestep count (False to continue a run).
        :param progress_bar: show a progress bar (tqdm and rich).
        :return: the trained model.
        """
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "_last_neighbors"]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        return ["policy", "policy.optimizer"], []
