"""CoolmanPPO: SB3's PPO with the heat-diffused group critic of CooLMAN (paper eqs. 4, 19-22, Algorithm 1)."""

import warnings
from typing import Any, ClassVar, Optional, TypeVar, Union

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.utils import explained_variance, obs_as_tensor
from stable_baselines3.common.vec_env import VecEnv, unwrap_vec_normalize

from sb3_coolman.common.buffers import GroupedRolloutBuffer, alive_slots
from sb3_coolman.common.policies import CoolmanActorCriticPolicy
from sb3_coolman.common.precision import PRECISIONS, resolve_precision
from sb3_coolman.common.save_util import CheckedLoadMixin
from sb3_coolman.common.spaces import check_action_space, check_observation_space
from sb3_coolman.coolman.policies import CnnPolicy, MlpPolicy

SelfCoolmanPPO = TypeVar("SelfCoolmanPPO", bound="CoolmanPPO")


def _is_positive_int(value: Any) -> bool:
    return not isinstance(value, bool) and isinstance(value, (int, np.integer)) and value > 0


class CoolmanPPO(CheckedLoadMixin, PPO):
    """
    CooLMAN (Cooperation Learning in time-varying Multi-Agent Networks): PPO whose critic diffuses information
    between the agents of a team with the heat kernel of an attention graph.

    Paper: "Cooperation Learning in Time-Varying Multi-Agent Networks" (AAAI-22 RLG workshop); how this
    implementation reads it is in docs/DEVIATIONS.md.

    - The actor is SB3's, shared by all agents, on each agent's own observation (decentralised execution; the
      clipped objective of eq. 22).
    - The critic (:class:`~sb3_coolman.common.policies.CoolmanActorCriticPolicy`) sees the agents of the same env
      copy and step; it is regressed with the joint loss over all agents (eq. 19) on ``A^GAE + V_phi(o_t)``, where
      ``V_phi`` is a target critic kept inside the policy, out of the optimizer, and moved towards the critic by a
      Polyak update (``tau``) every ``target_update_interval`` gradient steps. GAE (eq. 21) uses ``V_phi``.
    - The environment is an SB3 ``VecEnv`` whose slots are ``group * n_agents + agent`` (``make_battle_vec_env``;
      ``make_parallel_vec_env`` for any PettingZoo env, a group per team and copy, whose stated layout is checked).
      Minibatches hold whole (step, group) groups, so ``batch_size`` (agent samples) must be a multiple of
      ``n_agents``. Time-limit truncations are bootstrapped with the critic on the whole group's terminal
      observations. Dead agents (all-zero observations) are left out of the critic's graph
      and of both losses; a transition into an all-zero observation ends that slot's GAE.

    Every PPO argument keeps its meaning (``n_steps`` per slot, ``batch_size`` in agent samples, ...).

    :param policy: the policy model to use (``"CnnPolicy"``: the paper's grid CNN, ``"MlpPolicy"``: flat
        observations, or a subclass of :class:`~sb3_coolman.common.policies.CoolmanActorCriticPolicy`)
    :param env: the environment to learn from: a VecEnv of ``n_copies * n_agents`` slots
    :param learning_rate: the learning rate, it can be a function of the current progress remaining (from 1 to 0)
    :param n_steps: the number of steps to run for each slot per update
        (the rollout buffer holds ``n_steps * n_envs`` agent samples, ``n_envs`` being the number of slots)
    :param batch_size: minibatch size in agent samples, a multiple of ``n_agents``
    :param n_epochs: number of epoch when optimizing the surrogate loss
    :param gamma: discount factor
    :param gae_lambda: factor for trade-off of bias vs variance for Generalized Advantage Estimator
    :param clip_range: clipping parameter, it can be a function of the current progress remaining (from 1 to 0)
    :param clip_range_vf: clipping parameter for the value function, it can be a function of the current progress
        remaining (from 1 to 0). ``None`` (default): no clipping. CooLMAN: the online critic is clipped around its
        own values at collection time (computed once at the start of each update), not around the target critic's
        ``old_values``, whose lag would otherwise zero the value gradient.
    :param normalize_advantage: whether to normalize or not the advantage (over the live agents of a minibatch)
    :param ent_coef: entropy coefficient for the loss calculation
    :param vf_coef: value function coefficient for the loss calculation
    :param max_grad_norm: the maximum value for the gradient clipping, applied to the actor and to the critic
        separately (they are separate networks; with a shared encoder, to both together)
    :param use_sde: whether to use generalized State Dependent Exploration (needs continuous actions, which
        CoolmanPPO does not take: kept for SB3 compatibility)
    :param sde_sample_freq: sample a new noise matrix every n steps when using gSDE
    :param rollout_buffer_class: rollout buffer class, a subclass of
        :class:`~sb3_coolman.common.buffers.GroupedRolloutBuffer` (``None``: that class)
    :param rollout_buffer_kwargs: keyword arguments to pass to the rollout buffer on creation
    :param target_kl: limit the KL divergence between updates (``None``: no limit). CooLMAN: once the approximate
        KL of a minibatch exceeds ``1.5 * target_kl``, the actor stops for the rest of the update while the critic
        finishes its epochs (with a shared encoder both stop, as in SB3)
    :param n_agents: agents per env copy (``None``: read from the env's ``n_agents`` attribute)
    :param tau: soft update coefficient of the target critic, ``phi <- tau * theta + (1 - tau) * phi``
        (the paper's beta, Table 3: 0.01); 1.0 copies the critic
    :param target_update_interval: update the target critic every this many gradient steps (not env steps)
    :param precision: the encoders' arithmetic: ``"auto"`` (bfloat16 autocast on a CPU with AMX or AVX-512 BF16
        and on CUDA, float16 with a gradient scaler on a GPU without bfloat16, else float32), ``"fp32"``,
        ``"bf16"`` or ``"fp16"`` (CUDA). The heat kernel, heads, losses and optimizer stay float32; weights are
        float32, so a model loads and runs under any precision (see :mod:`sb3_coolman.common.precision`)
    :param stats_window_size: window size for the rollout logging, specifying the number of episodes to average
        the reported success rate, mean episode length, and mean reward over
    :param tensorboard_log: the log location for tensorboard (if None, no logging)
    :param policy_kwargs: additional arguments to be passed to the policy on creation, among which the critic's
        options: ``k_neighbors``, ``n_channels``, ``diffusion_time``, ``learn_diffusion_time``,
        ``max_dense_agents``, ``n_candidates``, ``position_channels`` (default: the env's ``position_channels``
        attribute when it has one), ``critic_kwargs``, ``share_features_extractor`` (default False: the critic has
        its own encoder)
    :param verbose: verbosity level: 0 for no output, 1 for info messages, 2 for debug messages
    :param seed: seed for the pseudo random generators
    :param device: device (cpu, cuda, ...) on which the code should be run.
        Setting it to auto, the code will be run on the GPU if possible.
    :param _init_setup_model: whether or not to build the network at the creation of the instance
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MlpPolicy": MlpPolicy,
        "CnnPolicy": CnnPolicy,
    }
    rollout_buffer: GroupedRolloutBuffer
    policy: CoolmanActorCriticPolicy

    def __init__(
        self,
        policy: Union[str, type[CoolmanActorCriticPolicy]],
        env: Union[GymEnv, str],
        learning_rate: Union[float, Schedule] = 3e-4,
        n_steps: int = 2048,
        batch_size: int = 64,
        n_epochs: int = 10,
        gamma: float = 0.99,
        gae_lambda: float = 0.95,
        clip_range: Union[float, Schedule] = 0.2,
        clip_range_vf: Union[float, Schedule, None] = None,
        normalize_advantage: bool = True,
        ent_coef: float = 0.0,
        vf_coef: float = 0.5,
        max_grad_norm: float = 0.5,
        use_sde: bool = False,
        sde_sample_freq: int = -1,
        rollout_buffer_class: Optional[type[RolloutBuffer]] = None,
        rollout_buffer_kwargs: Optional[dict[str, Any]] = None,
        target_kl: Optional[float] = None,
        n_agents: Optional[int] = None,
        tau: float = 0.01,
        target_update_interval: int = 1,
        precision: str = "auto",
        stats_window_size: int = 100,
        tensorboard_log: Optional[str] = None,
        policy_kwargs: Optional[dict[str, Any]] = None,
        verbose: int = 0,
        seed: Optional[int] = None,
        device: Union[th.device, str] = "auto",
        _init_setup_model: bool = True,
    ):
        # CooLMAN: before SB3's own checks, whose advice (MultiInputPolicy) does not apply here
        check_observation_space(getattr(env, "observation_space", None))
        super().__init__(
            policy,
            env,
            learning_rate=learning_rate,
            n_steps=n_steps,
            batch_size=batch_size,
            n_epochs=n_epochs,
            gamma=gamma,
            gae_lambda=gae_lambda,
            clip_range=clip_range,
            clip_range_vf=clip_range_vf,
            normalize_advantage=normalize_advantage,
            ent_coef=ent_coef,
            vf_coef=vf_coef,
            max_grad_norm=max_grad_norm,
            use_sde=use_sde,
            sde_sample_freq=sde_sample_freq,
            rollout_buffer_class=rollout_buffer_class,
            rollout_buffer_kwargs=rollout_buffer_kwargs,
            target_kl=target_kl,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=False,
        )
        if n_agents is None and self.env is not None:
            n_agents = self._env_n_agents(self.env)
        self.n_agents = n_agents
        self.tau = tau
        self.target_update_interval = target_update_interval
        self.precision = precision
        self._grad_scaler: Optional[th.amp.GradScaler] = None
        # gradient steps taken so far, the clock of target_update_interval (saved with the model)
        self._n_gradient_steps = 0

        if _init_setup_model:
            self._setup_model()

    def _check_setup(self) -> None:
        """Raise a ValueError that says how to fix it for every setting CoolmanPPO cannot run with."""
        if self.n_agents is None:
            raise ValueError(
                "CoolmanPPO needs the number of agents per env copy: pass n_agents=..., or use an env with an "
                "n_agents attribute (sb3_coolman.envs.make_battle_vec_env and make_parallel_vec_env have one)."
            )
        if not _is_positive_int(self.n_agents):
            raise ValueError(f"n_agents must be a positive int (agents per env copy), got {self.n_agents!r}.")
        self.n_agents = int(self.n_agents)
        check_action_space(self.action_space)
        check_observation_space(self.observation_space)
        if self.env is not None:
            self._check_env_groups(self.env)
        vec_normalize = unwrap_vec_normalize(self.env) if self.env is not None else None
        if vec_normalize is not None and vec_normalize.norm_obs:
            warnings.warn(
                "The env normalises observations (VecNormalize(norm_obs=True)): a dead agent's all-zero observation is "
                "then no longer zero, so CoolmanPPO will treat dead slots as live. Use VecNormalize(norm_obs=False) "
                "if agents can die without respawn.",
                UserWarning,
            )
        if not _is_positive_int(self.batch_size) or self.batch_size % self.n_agents != 0:
            n_groups = max(1, round(self.batch_size / self.n_agents)) if _is_positive_int(self.batch_size) else 8
            suggestion = self.n_agents * n_groups
            raise ValueError(
                f"batch_size = {self.batch_size} counts agent samples and must be a multiple of n_agents = {self.n_agents}, "
                f"so that minibatches hold whole (step, env copy) groups: use batch_size={suggestion}."
            )
        k_neighbors = self.policy_kwargs.get("k_neighbors", 2)
        if not _is_positive_int(k_neighbors):
            raise ValueError(
                f"k_neighbors = {k_neighbors!r}: the neighbourhood size K of the heat kernel (eq. 23) must be a positive "
                "int; pass policy_kwargs=dict(k_neighbors=2) (the paper's value)."
            )
        if isinstance(self.tau, bool) or not isinstance(self.tau, (float, int)) or not 0.0 < self.tau <= 1.0:
            raise ValueError(f"tau must be in (0, 1] (1.0 copies the critic into the target), got {self.tau!r}.")
        if self.precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {PRECISIONS}, got {self.precision!r}.")
        if not _is_positive_int(self.target_update_interval):
            raise ValueError(
                "target_update_interval counts gradient steps and must be a positive int, "
                f"got {self.target_update_interval!r}."
            )
        if "n_agents" in self.policy_kwargs and self.policy_kwargs["n_agents"] != self.n_agents:
            raise ValueError(
                f"policy_kwargs n_agents = {self.policy_kwargs['n_agents']} disagrees with n_agents = {self.n_agents}; "
                "pass n_agents to CoolmanPPO only."
            )
        if self.rollout_buffer_class is not None and not issubclass(self.rollout_buffer_class, GroupedRolloutBuffer):
            raise ValueError(
                f"rollout_buffer_class must be a subclass of GroupedRolloutBuffer (the critic needs whole groups), got "
                f"{self.rollout_buffer_class.__name__}; leave it None."
            )
        if not (isinstance(self.policy_class, type) and issubclass(self.policy_class, CoolmanActorCriticPolicy)):
            raise ValueError(
                f"CoolmanPPO's policy must be 'CnnPolicy', 'MlpPolicy' or a subclass of CoolmanActorCriticPolicy, got "
                f"{self.policy_class}."
            )
        critic = self.policy_kwargs.get("critic", "heat")
        k_neighbors = self.policy_kwargs.get("k_neighbors", 2)
        if critic == "heat" and _is_positive_int(k_neighbors) and k_neighbors >= self.n_agents:
            warnings.warn(
                f"k_neighbors = {k_neighbors} on a team of {self.n_agents}: an agent has at most {self.n_agents - 1} "
                f"neighbours, so the heat kernel keeps them all (K acts as {self.n_agents - 1}); pass "
                f"policy_kwargs=dict(k_neighbors={max(self.n_agents - 1, 1)}) to say so.",
                stacklevel=3,
            )
        if self.rollout_buffer_kwargs.get("whole_groups", True) is False and critic != "local":
            raise ValueError(
                f"rollout_buffer_kwargs whole_groups=False shuffles single samples, but the {critic!r} critic needs "
                "whole (step, copy) groups in each minibatch: keep whole_groups=True, or pass "
                "policy_kwargs=dict(critic='local') (each agent's own value)."
            )

    @staticmethod
    def _env_n_agents(env: Any) -> Optional[int]:
        """
        The env's own ``n_agents`` attribute (agents per group), ``None`` when it has none.

        :raises ValueError: when the env says that its groups differ in size (``group_sizes``, as
            :func:`~sb3_coolman.envs.make_parallel_vec_env` sets it for teams of unequal sizes)
        """
        group_sizes = getattr(env, "group_sizes", None)  # VecEnvWrapper forwards attribute lookups to the wrapped env
        if group_sizes is not None and len(set(group_sizes)) > 1:
            raise ValueError(
                f"The env's learning teams have unequal sizes {tuple(group_sizes)}, but CoolmanPPO's critic groups slots "
                "as slot = group * n_agents + agent and needs one group size. Build the env with "
                "make_parallel_vec_env(..., pad_teams=True) (the smaller teams get permanently dead slots), or let one "
                "team learn: learning_teams=[team] with an opponent_policy for the others."
            )
        return getattr(env, "n_agents", None)

    def _check_env_groups(self, env: Any) -> None:
        """
        Raise a ValueError unless ``env``'s slots split into copies of ``self.n_agents`` agents, as the env itself
        says when it has an ``n_agents`` attribute: grouping its slots otherwise would silently hand the critic
        parts of teams, or agents of two teams, as one group.

        :param env: the (vec) env to train on
        """
        num_envs = getattr(env, "num_envs", 1)
        if num_envs % self.n_agents != 0:
            raise ValueError(
                f"The env has {num_envs} slots, not a multiple of n_agents = {self.n_agents}: CoolmanPPO reads "
                "slot = copy * n_agents + agent. Pass the env's real n_agents, or build the env with "
                "make_battle_vec_env / supersuit.concat_vec_envs_v1 so that every copy contributes n_agents slots."
            )
        env_n_agents = self._env_n_agents(env)
        if env_n_agents is not None and env_n_agents != self.n_agents:
            raise ValueError(
                f"The env has copies of {env_n_agents} agents (its n_agents attribute), but CoolmanPPO groups its slots "
                f"by n_agents = {self.n_agents}, so the critic would see parts of teams as groups. Leave n_agents out "
                f"(it is read from the env); to load a model onto another team size, pass n_agents={env_n_agents} and "
                f"custom_objects={{'policy_kwargs': {{**saved_policy_kwargs, 'n_agents': {env_n_agents}}}}} to load "
                "(the weights do not depend on the team size)."
            )
        # CooLMAN: an env that states the critic group of every slot (make_parallel_vec_env) must match the grouping
        slot_groups = getattr(env, "slot_groups", None)
        if env_n_agents is None and slot_groups is None:
            warnings.warn(
                f"The env does not say which of its slots form a team (no n_agents or slot_groups attribute, as with "
                f"SuperSuit's vec envs): CoolmanPPO trusts n_agents = {self.n_agents} and groups slot // n_agents, which "
                "mixes teams silently if that is wrong. sb3_coolman.envs.make_parallel_vec_env states its layout.",
                UserWarning,
            )
        if slot_groups is not None:
            slot_groups = np.asarray(slot_groups)
            expected = np.arange(num_envs) // self.n_agents
            if slot_groups.shape != expected.shape or not np.array_equal(slot_groups, expected):
                raise ValueError(
                    f"The env's slots form groups {slot_groups.tolist()} (its slot_groups), but n_agents = {self.n_agents} "
                    f"would group them as {expected.tolist()}, mixing agents of different teams or copies in one critic "
                    "graph. Leave n_agents out (it is read from the env), or change the env's teams."
                )

    def set_env(self, env: GymEnv, force_reset: bool = True) -> None:
        """
        Set the env to train on; its slots must split into copies of the model's ``n_agents`` agents (to change the
        team size, load the model with ``n_agents=...``, see :meth:`_check_env_groups`).

        :param env: the new environment
        :param force_reset: whether to reset it before the next ``learn`` (as SB3's ``set_env``)
        """
        # CooLMAN: refuse an env with other groups before SB3 keeps it
        self._check_env_groups(env)
        super().set_env(env, force_reset)

    def _setup_model(self) -> None:
        self._check_setup()
        # CooLMAN: the policy and the buffer both need the group size
        self.policy_kwargs = {**self.policy_kwargs, "n_agents": self.n_agents}
        if "position_channels" not in self.policy_kwargs and self.env is not None:
            # CooLMAN: an env that says where its observations keep the agent's position lends it to the critic
            position_channels = getattr(self.env, "position_channels", None)
            if position_channels is not None:
                self.policy_kwargs["position_channels"] = tuple(position_channels)
        if self.rollout_buffer_class is None:
            self.rollout_buffer_class = GroupedRolloutBuffer
        self.rollout_buffer_kwargs = {**self.rollout_buffer_kwargs, "n_agents": self.n_agents}
        super()._setup_model()
        # CooLMAN: the encoders' autocast (a run-time setting: the weights stay float32)
        encoder_dtype = resolve_precision(self.precision, self.device)
        self.policy.set_precision(encoder_dtype)
        self._grad_scaler = th.amp.GradScaler("cuda") if encoder_dtype == th.float16 else None

    def _excluded_save_params(self) -> list[str]:
        # CooLMAN: the gradient scaler is rebuilt from `precision` on load
        return [*super()._excluded_save_params(), "_grad_scaler"]

    def save(self, path: Any, exclude: Optional[Any] = None, include: Optional[Any] = None) -> None:
        """
        Save the model (SB3's ``save``), with the policy's current K written into ``policy_kwargs`` so that ``load``
        rebuilds the critics with the K they were last set to (``model.policy.k_neighbors = ...``).

        :param path: path to the file where the model will be saved
        :param exclude: names of parameters that should be excluded in addition to the default ones
        :param include: names of parameters that might be excluded but should be included anyway
        """
        # CooLMAN: K set after construction must survive load, which builds the policy from policy_kwargs
        if getattr(self, "policy", None) is not None:
            self.policy_kwargs = {**self.policy_kwargs, "k_neighbors": self.policy.k_neighbors}
        super().save(path, exclude=exclude, include=include)

    def _truncated_groups(
        self, dones: np.ndarray, infos: list[dict], new_obs: np.ndarray
    ) -> Optional[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """
        The groups whose episode hit a time limit on this step, to be bootstrapped with ``gamma * V_phi`` of their
        terminal observations (by :meth:`_fill_values`, once the rollout is collected).

        SuperSuit auto-resets a copy as soon as its episode ends: ``new_obs`` is already the next episode's and each
        slot's last observation is in ``infos[slot]["terminal_observation"]``. The group of a truncated slot is
        assembled from its copy's slots: their terminal observation where they are done, else their current one. A
        teammate that died on that very step (``info["alive"] is False``) enters as an all-zero observation, as dead
        slots do everywhere else, so that the critic leaves it out of the group rather than counting its last view.

        Shapes:
            - dones: (n_envs,); new_obs: (n_envs, *obs_shape)
            - output: truncated (n_envs,) bool, copies (n_truncated_copies,), group observations
              (n_truncated_copies * n_agents, *obs_shape) in slot order

        :param dones: episode ends of the step
        :param infos: infos of the step
        :param new_obs: observations returned by the step
        :return: ``None`` when no slot was truncated
        """
        truncated = np.array(
            [
                bool(done and info.get("terminal_observation") is not None and info.get("TimeLimit.truncated", False))
                for done, info in zip(dones, infos)
            ]
        )
        if not truncated.any():
            return None
        n_agents = self.n_agents
        copies = np.unique(np.nonzero(truncated)[0] // n_agents)
        group_obs = []
        for copy in copies:
            for slot in range(copy * n_agents, (copy + 1) * n_agents):
                terminal_obs = infos[slot].get("terminal_observation")
                if infos[slot].get("alive") is False:
                    # CooLMAN: died on the last step: its terminal observation is its last view, but it is dead
                    terminal_obs = np.zeros_like(new_obs[slot])
                group_obs.append(terminal_obs if dones[slot] and terminal_obs is not None else new_obs[slot])
        # (n_copies_truncated * n_agents, *obs_shape), slot order inside each copy
        return truncated, copies, np.stack(group_obs).astype(self.observation_space.dtype, copy=False)

    def _buffer_values(self, predict: Any, observations: np.ndarray) -> np.ndarray:
        """
        Values of every buffered step in batches of whole steps (each step's slots are whole groups in slot order).

        Shapes:
            - observations: (n_steps, n_envs, *obs_shape)
            - output: (n_steps, n_envs)

        :param predict: ``policy.predict_values`` (target critic) or ``policy.predict_online_values``
        :param observations: the buffer's observations, before ``get()`` flattens them
        :return: one value per step and slot
        """
        n_steps, n_slots = observations.shape[:2]
        values = np.zeros((n_steps, n_slots), dtype=np.float32)
        # about 1024 rows per forward: big enough for the encoders' kernels, small enough for memory
        steps_per_chunk = max(1, 1024 // n_slots)
        with th.no_grad():
            for start in range(0, n_steps, steps_per_chunk):
                stop = min(n_steps, start + steps_per_chunk)
                # (chunk, n_slots, *obs_shape) -> (chunk * n_slots, *obs_shape)
                chunk = observations[start:stop].reshape(-1, *observations.shape[2:])
                # (chunk * n_slots, 1) -> (chunk, n_slots)
                values[start:stop] = predict(obs_as_tensor(chunk, self.device)).cpu().numpy().reshape(stop - start, n_slots)
        return values

    def _fill_values(self, rollout_buffer: GroupedRolloutBuffer, truncations: list[tuple[int, Any]]) -> None:
        """
        The target critic's values of the whole rollout, in a few large batches instead of one small pass per step
        (the target critic does not change during collection, so the values are the same), and the time-limit
        bootstraps ``rewards += gamma * V_phi(terminal group)`` of the truncated groups, in one batch.

        :param rollout_buffer: the filled buffer (values still zero)
        :param truncations: ``(step, (truncated, copies, group_obs))`` of every step with a truncation
        """
        rollout_buffer.values[:] = self._buffer_values(self.policy.predict_values, rollout_buffer.observations)
        if not truncations:
            return
        n_agents = self.n_agents
        group_obs = np.concatenate([request[2] for _, request in truncations])
        with th.no_grad():
            terminal_values = self.policy.predict_values(obs_as_tensor(group_obs, self.device)).cpu().numpy().reshape(-1)
        row = 0
        for step, (truncated, copies, _) in truncations:
            for copy in copies:
                slots = slice(copy * n_agents, (copy + 1) * n_agents)
                values = terminal_values[row : row + n_agents]
                rollout_buffer.rewards[step, slots] += self.gamma * values * truncated[slots]
                row += n_agents

    def collect_rollouts(
        self,
        env: VecEnv,
        callback: BaseCallback,
        rollout_buffer: RolloutBuffer,
        n_rollout_steps: int,
    ) -> bool:
        """
        Collect experiences using the current policy and fill a ``GroupedRolloutBuffer``.
        Values come from the target critic; truncations are bootstrapped on whole groups.

        :param env: the training environment
        :param callback: callback that will be called at each step (and at the beginning and end of the rollout)
        :param rollout_buffer: buffer to fill with rollouts
        :param n_rollout_steps: number of experiences to collect per slot
        :return: True if function returned with at least ``n_rollout_steps`` collected, False if callback
            terminated rollout prematurely.
        """
        assert isinstance(rollout_buffer, GroupedRolloutBuffer), f"{rollout_buffer} does not keep agent groups together"
        assert self._last_obs is not None, "No previous observation was provided"
        # Switch to eval mode (this affects batch norm / dropout)
        self.policy.set_training_mode(False)

        rollout_buffer.reset()
        # Sample new weights for the state dependent exploration
        if self.use_sde:
            self.policy.reset_noise(env.num_envs)

        callback.on_rollout_start()
        # CooLMAN: one autocast region over the rollout (no weight update inside): the encoders' weights are cast once
        with self.policy.rollout_autocast():
            continue_rollout = self._collect_steps(env, callback, rollout_buffer, n_rollout_steps)
        if not continue_rollout:
            return False

        with th.no_grad():
            # Compute value for the last timestep
            values = self.policy.predict_values(obs_as_tensor(self._last_obs, self.device))  # type: ignore[arg-type]

        # CooLMAN: a slot whose next observation is all zeros has died: its GAE ends there
        rollout_buffer.compute_returns_and_advantage(
            last_values=values, dones=self._last_episode_starts, last_alive=alive_slots(self._last_obs)
        )

        callback.update_locals(locals())

        callback.on_rollout_end()

        return True

    def _collect_steps(self, env: VecEnv, callback: BaseCallback, rollout_buffer: RolloutBuffer, n_rollout_steps: int) -> bool:
        """
        The step loop of SB3's ``collect_rollouts``: act, step the env, store; then the target critic's values and the
        truncation bootstraps on whole groups, batched over the rollout.

        :param env: the training environment
        :param callback: callback called at every step
        :param rollout_buffer: buffer to fill
        :param n_rollout_steps: number of steps to collect per slot
        :return: False if the callback stopped the rollout
        """
        n_steps = 0
        # CooLMAN: truncated groups to bootstrap once the rollout is in, and the placeholder values until then
        truncations: list[tuple[int, Any]] = []
        zero_values = th.zeros(env.num_envs, 1)
        while n_steps < n_rollout_steps:
            if self.use_sde and self.sde_sample_freq > 0 and n_steps % self.sde_sample_freq == 0:
                # Sample a new noise matrix
                self.policy.reset_noise(env.num_envs)

            with th.no_grad():
                # Convert to pytorch tensor
                obs_tensor = obs_as_tensor(self._last_obs, self.device)  # type: ignore[arg-type]
                # CooLMAN: the actor alone; the target critic's values come in batches after the rollout
                actions, log_probs = self.policy.act(obs_tensor)
            actions = actions.cpu().numpy()

            # Rescale and perform action
            clipped_actions = actions
            if isinstance(self.action_space, spaces.Box):
                if self.policy.squash_output:
                    # Unscale the actions to match env bounds
                    # if they were previously squashed (scaled in [-1, 1])
                    clipped_actions = self.policy.unscale_action(clipped_actions)
                else:
                    # Otherwise, clip the actions to avoid out of bound error
                    # as we are sampling from an unbounded Gaussian distribution
                    clipped_actions = np.clip(actions, self.action_space.low, self.action_space.high)

            new_obs, rewards, dones, infos = env.step(clipped_actions)

            self.num_timesteps += env.num_envs

            # Give access to local variables
            callback.update_locals(locals())
            if not callback.on_step():
                return False

            self._update_info_buffer(infos, dones)
            n_steps += 1

            if isinstance(self.action_space, spaces.Discrete):
                # Reshape in case of discrete action
                actions = actions.reshape(-1, 1)

            # CooLMAN: timeouts are bootstrapped with the critic on the whole group's terminal observations
            truncation = self._truncated_groups(dones, infos, new_obs)
            if truncation is not None:
                truncations.append((rollout_buffer.pos, truncation))

            rollout_buffer.add(
                self._last_obs,  # type: ignore[arg-type]
                actions,
                rewards,
                self._last_episode_starts,  # type: ignore[arg-type]
                zero_values,
                log_probs,
            )
            self._last_obs = new_obs  # type: ignore[assignment]
            self._last_episode_starts = dones
        # CooLMAN: the target critic's values and the truncation bootstraps, in a few large batches
        self._fill_values(rollout_buffer, truncations)
        return True

    def _minibatch_actions(self, rollout_data: Any) -> th.Tensor:
        """:return: the minibatch's actions as the policy evaluates them (SB3's ``train`` converts them so)."""
        actions = rollout_data.actions
        if isinstance(self.action_space, spaces.Discrete):
            # Convert discrete action from float to long
            actions = rollout_data.actions.long().flatten()
        # Re-sample the noise matrix because the log_std has changed
        if self.use_sde:
            self.policy.reset_noise(self.batch_size)
        return actions

    def train(self) -> None:
        """
        Update the policy on the gathered rollout: the clipped actor loss (eq. 22) and the joint critic loss over all
        agents (eq. 19) on the live agents of whole-group minibatches, then the target critic's soft update.
        """
        # Switch to train mode (this affects batch norm / dropout)
        self.policy.set_training_mode(True)
        # Update optimizer learning rate
        self._update_learning_rate(self.policy.optimizer)
        # Compute current clip range
        clip_range = self.clip_range(self._current_progress_remaining)  # type: ignore[operator]
        # Optional: clip range for the value function
        clip_range_vf = None
        if self.clip_range_vf is not None:
            clip_range_vf = self.clip_range_vf(self._current_progress_remaining)  # type: ignore[operator]
            # CooLMAN: clip around the online critic's own values at collection time, not the target's old_values
            self._store_online_values()

        entropy_losses = []
        pg_losses, value_losses = [], []
        clip_fractions = []
        attention_entropies = []
        approx_kl_divs = []
        loss = None
        rollout_data = None
        last_online_values = None

        # CooLMAN: the KL limit stops the actor; the critic (a separate network) finishes its epochs
        actor_training = True
        stop_all_on_kl = self.policy.share_features_extractor
        continue_training = True
        # train for n_epochs epochs
        for epoch in range(self.n_epochs):
            approx_kl_divs = []
            # Do a complete pass on the rollout buffer
            for rollout_data in self.rollout_buffer.get(self.batch_size):
                # CooLMAN: dead slots (all-zero observations) are left out of both losses
                mask = rollout_data.alive_mask > 0.5
                n_live = int(mask.sum().item())
                if n_live == 0:
                    continue

                if actor_training:
                    # CooLMAN: SB3's action conversion and noise re-sampling, in a method of their own
                    actions = self._minibatch_actions(rollout_data)

                    # CooLMAN: online critic over whole groups; the minibatch rows are n_groups * n_agents, slot order
                    values, log_prob, entropy = self.policy.evaluate_actions(rollout_data.observations, actions)
                else:
                    # CooLMAN: the actor has stopped (target_kl): the critic alone
                    values = self.policy.predict_online_values(rollout_data.observations)
                values = values.flatten()
                heat_critic = self.policy.heat_critic
                attention_entropy = None if heat_critic is None else heat_critic.last_attention_entropy
                if attention_entropy is not None:
                    attention_entropies.append(attention_entropy)

                value_loss = self._value_loss(values, rollout_data, mask, clip_range_vf)
                value_losses.append(value_loss.item())
                loss = self.vf_coef * value_loss

                if actor_training:
                    # Normalize advantage
                    advantages = rollout_data.advantages
                    # Normalization does not make sense if mini batchsize == 1 (the std of one sample is 0)
                    if self.normalize_advantage and n_live > 1:
                        # CooLMAN: statistics of the live agents only
                        advantages = (advantages - advantages[mask].mean()) / (advantages[mask].std() + 1e-8)

                    # ratio between old and new policy, should be one at the first iteration
                    ratio = th.exp(log_prob - rollout_data.old_log_prob)

                    # clipped surrogate loss (eq. 22), CooLMAN: over live agents
                    policy_loss_1 = advantages * ratio
                    policy_loss_2 = advantages * th.clamp(ratio, 1 - clip_range, 1 + clip_range)
                    policy_loss = -th.min(policy_loss_1, policy_loss_2)[mask].mean()

                    # Logging
                    pg_losses.append(policy_loss.item())
                    clip_fraction = th.mean((th.abs(ratio - 1) > clip_range).float()[mask]).item()
                    clip_fractions.append(clip_fraction)

                    # Entropy loss favor exploration
                    if entropy is None:
                        # Approximate entropy when no analytical form
                        entropy_loss = -th.mean(-log_prob[mask])
                    else:
                        entropy_loss = -th.mean(entropy[mask])

                    entropy_losses.append(entropy_loss.item())

                    loss = policy_loss + self.ent_coef * entropy_loss + loss

                    # Calculate approximate form of reverse KL Divergence for early stopping
                    # (SB3's PPO: the low-variance estimator (ratio - 1) - log(ratio) of KL(old || new))
                    # and Schulman blog: http://joschu.net/blog/kl-approx.html
                    with th.no_grad():
                        log_ratio = log_prob - rollout_data.old_log_prob
                        approx_kl_div = th.mean(((th.exp(log_ratio) - 1) - log_ratio)[mask]).cpu().numpy()
                        approx_kl_divs.append(approx_kl_div)

                    if self.target_kl is not None and approx_kl_div > 1.5 * self.target_kl:
                        if self.verbose >= 1:
                            print(f"Early stopping at step {epoch} due to reaching max kl: {approx_kl_div:.2f}")
                        if stop_all_on_kl:
                            continue_training = False
                            break
                        # CooLMAN: this minibatch and the rest of the update train the critic only
                        actor_training = False
                        loss = self.vf_coef * value_loss

                # Optimization step
                self._gradient_step(loss)
                last_online_values = values.detach()

            self._n_updates += 1
            if not continue_training:
                break

        # CooLMAN: explained variance of the target critic's values over live agents
        live = self.rollout_buffer.alive_mask.flatten() > 0.5
        explained_var = explained_variance(
            self.rollout_buffer.values.flatten()[live], self.rollout_buffer.returns.flatten()[live]
        )

        # Logs
        if loss is not None:
            # CooLMAN: figures of the actor exist only for the minibatches it trained on
            for name, figures in (("entropy_loss", entropy_losses), ("policy_gradient_loss", pg_losses),
                                  ("clip_fraction", clip_fractions), ("value_loss", value_losses),
                                  ("approx_kl", approx_kl_divs)):
                if figures:
                    self.logger.record(f"train/{name}", np.mean(figures))
            self.logger.record("train/loss", loss.item())
        self.logger.record("train/explained_variance", explained_var)
        if hasattr(self.policy, "log_std"):
            self.logger.record("train/std", th.exp(self.policy.log_std).mean().item())

        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/clip_range", clip_range)
        if self.clip_range_vf is not None:
            self.logger.record("train/clip_range_vf", clip_range_vf)
        # CooLMAN: the heat-diffused critic's own figures
        self.logger.record("train/actor_stopped_by_kl", float(not actor_training))
        self._record_critic_figures(rollout_data, attention_entropies, last_online_values)

    @staticmethod
    def _value_loss(values: th.Tensor, rollout_data: Any, mask: th.Tensor, clip_range_vf: Optional[float]) -> th.Tensor:
        """
        The joint critic loss over all live agents (eq. 19) on ``y = A^GAE + V_phi(o_t)`` (eq. 20): a mean rather than
        a sum over agents, so that ``vf_coef`` keeps its meaning for any ``n_agents``. With ``clip_range_vf`` the
        online values are clipped around the online critic's own values at collection time.

        Shapes:
            - values, mask: (n_rows,)

        :param values: the online critic's values
        :param rollout_data: the minibatch
        :param mask: live agents
        :param clip_range_vf: the value clip range (``None``: no clipping)
        :return: the loss
        """
        if clip_range_vf is None:
            # No clipping
            values_pred = values
        else:
            # Clip the difference between old and new value
            # NOTE: this depends on the reward scaling
            # CooLMAN: around the online critic's values at collection time, not the target's old_values
            values_pred = rollout_data.old_online_values + th.clamp(
                values - rollout_data.old_online_values, -clip_range_vf, clip_range_vf
            )
        return ((rollout_data.returns - values_pred) ** 2)[mask].mean()

    def _gradient_step(self, loss: th.Tensor) -> None:
        """
        One optimizer step on ``loss``: backward (scaled under float16 autocast), the gradient clip of each network,
        the step, then the target critic's soft update every ``target_update_interval`` gradient steps.

        :param loss: the minibatch's loss
        """
        self.policy.optimizer.zero_grad(set_to_none=True)
        # CooLMAN: float16 autocast (CUDA without bfloat16) scales the loss; bf16 and fp32 need no scaler
        scaler = self._grad_scaler
        if scaler is not None:
            scaler.scale(loss).backward()
            scaler.unscale_(self.policy.optimizer)
        else:
            loss.backward()
        # Clip grad norm, CooLMAN: of the actor and of the critic separately
        self.policy.clip_gradients(self.max_grad_norm)
        if scaler is not None:
            scaler.step(self.policy.optimizer)
            scaler.update()
        else:
            self.policy.optimizer.step()
        # CooLMAN: soft update of the target critic, counted in gradient steps
        self._n_gradient_steps += 1
        if self._n_gradient_steps % self.target_update_interval == 0:
            self.policy.update_target_critic(self.tau)

    def _store_online_values(self) -> None:
        """
        The online critic's values of every buffered sample, as at collection time (the critic has not changed since),
        for ``clip_range_vf``: computed once per update, in slot order of whole groups, without gradients.
        """
        buffer = self.rollout_buffer
        buffer.set_online_values(self._buffer_values(self.policy.predict_online_values, buffer.observations))

    def _record_critic_figures(
        self, rollout_data: Any, attention_entropies: list[float], online_values: Optional[th.Tensor] = None
    ) -> None:
        """
        Log the diffusion time of every heat channel, the attention entropy and the gap between the online and the
        target critic (mean absolute difference of their values on the last minibatch's live agents).

        :param rollout_data: the last minibatch of the update (``None`` if there was none)
        :param attention_entropies: the critic's attention entropy after each minibatch
        :param online_values: the online critic's values of that minibatch, from its last forward (saves a pass)
        """
        heat_critic = self.policy.heat_critic
        diffusion_times = [] if heat_critic is None else heat_critic.diffusion_times.cpu().tolist()
        for channel, diffusion_time in enumerate(diffusion_times):
            self.logger.record(f"train/diffusion_time_{channel}", diffusion_time)
        if attention_entropies:
            self.logger.record("train/attention_entropy", float(np.mean(attention_entropies)))
        if rollout_data is not None:
            mask = rollout_data.alive_mask > 0.5
            if bool(mask.any()):
                with th.no_grad():
                    if online_values is None:
                        online_values = self.policy.predict_online_values(rollout_data.observations)
                    online = online_values.flatten()
                    target = self.policy.predict_values(rollout_data.observations).flatten()
                gap = (online - target).abs()[mask].mean().item()
                self.logger.record("train/target_critic_gap", gap)
        self.logger.record("train/n_gradient_steps", self._n_gradient_steps, exclude="tensorboard")

    def learn(
        self: SelfCoolmanPPO,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 1,
        tb_log_name: str = "CoolmanPPO",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfCoolmanPPO:
        """
        Train the model.

        :param total_timesteps: the total number of agent samples (env slots x steps) to train on
        :param callback: callback(s) called at every step (every ``env.step``, i.e. every ``n_envs`` agent samples)
        :param log_interval: the number of rollouts before logging
        :param tb_log_name: the name of the run for TensorBoard logging
        :param reset_num_timesteps: whether or not to reset the current timestep number (used in logging)
        :param progress_bar: display a progress bar using tqdm and rich
        :return: the trained model
        """
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )
