"""
The battle as a parameter-shared Stable-Baselines3 ``VecEnv``: one vec slot per learner agent.

Data flow::

    BattleEnv (learner team only; n_envs cloudpickle copies)
      -> ParallelVecEnv (the general path of make_parallel_vec_env: one vec slot per learner, black death for
         respawn=False, seeding, terminal observations, auto-reset; n_agents, n_envs, slot_groups, position_channels)
      -> BattleVecEnv (the battle's time limits, "battle" infos on every slot, deaths that end a unit's return)
      -> BattleVecMonitor (VecMonitor whose episodes are battles, not units)

Conventions:

- ``num_envs = n_envs * n_agents``; slot = copy * n_agents + agent (agent ``red_k`` of copy ``c`` is slot
  ``c * n_agents + k``). All slots of a copy end their episode at the same step.
- ``infos[i]["alive"]`` (bool) every step, ``infos[i]["died"]`` True on the step a learner dies (both modes); the
  infos of ``reset()`` are empty.
- ``respawn=False``: :class:`~sb3_coolman.envs.parallel_vec_env.ParallelVecEnv`'s black death (SuperSuit's
  ``black_death_v3`` segfaults the engine at the time limit): on the death step an all-zero observation, the dead
  penalty, ``alive=False`` and the last view in ``infos[i]["terminal_observation"]``; then zero observation and reward
  0 with ``done`` False until the copy's episode ends (plain SB3 algorithms see a zero continuation; CooLMAN reads
  ``alive``/the zero observation).
- ``respawn=True`` with ``death_ends_return=False`` (the default, the paper's reading: a unit is "replaced with another
  new agent with the same memory", as in DGN's reference code): a death costs the dead penalty and the slot's return
  goes on through the replacement.
- ``respawn=True`` with ``death_ends_return=True`` (the death rule, an option): the step a unit dies is terminal for
  that unit's return. The slot reports ``done=True``, ``infos[i]["unit_ended"] = True``, ``TimeLimit.truncated =
  False`` and an all-zero ``terminal_observation`` (the unit is dead), while the returned observation is already its
  replacement's first view, which starts a new trajectory in the same slot. So every learner that reads ``dones``
  stops the dying unit's return there instead of bootstrapping it from the replacement's view (dying would otherwise
  cost only the -0.01 dead penalty). The battle's end is told by ``infos[i]["battle"]``; :class:`BattleVecMonitor`
  records battles, not units. Trained with this rule every learner turns passive (docs/DEVIATIONS.md), so it is not
  the default.
- At the end of a copy's episode every slot of that copy gets ``infos[i]["battle"]`` (see
  :meth:`BattleEnv.battle_stats`), ``done=True``, ``infos[i]["terminal_observation"]`` (the last observation; the
  returned one is already the next episode's first, as SB3 wants) and ``infos[i]["TimeLimit.truncated"]``: True when
  the episode hit ``max_cycles`` without a team being wiped out and the slot's agent is alive (so only live agents
  bootstrap; a slot that died is terminal).
- Seeding: ``make_battle_vec_env(seed=s)`` or ``vec_env.seed(s)`` (what ``PPO(seed=s)`` calls) seeds the next
  ``reset()``: copy ``c`` gets seed ``s + c``. Auto-resets continue each copy's streams.
"""

import time
from typing import Any, Dict, List, Optional, Sequence

import cloudpickle
import numpy as np
from pettingzoo.utils.wrappers import BaseParallelWrapper
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper, VecMonitor
from stable_baselines3.common.vec_env.base_vec_env import VecEnvObs, VecEnvStepReturn

from sb3_coolman.envs.battle import POSITION_CHANNELS, BattleEnv
from sb3_coolman.envs.opponents import Opponent
from sb3_coolman.envs.parallel_vec_env import ParallelVecEnv


class BlackDeathWrapper(BaseParallelWrapper):
    """
    Keeps every learner of a :class:`BattleEnv` with ``respawn=False`` in ``agents`` until the episode ends, which
    SuperSuit's ``pettingzoo_env_to_vec_env_v1`` needs (it refuses envs whose agents die), for users of SuperSuit's
    chain: :func:`make_battle_vec_env` does the black death in its own vec env.

    A dead agent's slot: on the death step, zero observation, the env's reward (with the dead penalty), not done,
    ``alive=False``, ``died=True`` and its last view in ``info["terminal_observation"]``; then zero observation,
    reward 0, ``alive=False``. At the episode's last step every agent is done (dead ones terminated) and has the
    env's ``"battle"`` info; an agent dying on that last step returns its last view as observation (which SuperSuit
    moves into ``terminal_observation``).

    :param env: a :class:`BattleEnv` (or a wrapper of one).
    """

    def __init__(self, env: Any) -> None:
        if getattr(env.unwrapped, "respawn", False):
            raise ValueError("BlackDeathWrapper is for BattleEnv(respawn=False): with respawn no agent ever leaves.")
        super().__init__(env)
        self._zero_observation = np.zeros(env.observation_space(env.possible_agents[0]).shape, dtype=np.float32)
        self._dead: set = set()
        self.agents: List[str] = []

    def reset(self, seed: Optional[int] = None, options: Optional[Dict[str, Any]] = None):
        observations, infos = self.env.reset(seed=seed, options=options)
        self._dead = set()
        self.agents = self.env.possible_agents[:]
        return observations, infos

    def step(self, actions: Dict[str, Any]):
        live_actions = {agent: action for agent, action in actions.items() if agent not in self._dead}
        observations, rewards, terminations, truncations, infos = self.env.step(live_actions)
        episode_over = not self.env.agents
        battle = next(iter(infos.values())).get("battle") if episode_over and infos else None
        all_obs, all_rewards, all_terms, all_truncs, all_infos = {}, {}, {}, {}, {}
        for agent in self.possible_agents:
            if agent in self._dead:
                all_obs[agent] = self._zero_observation
                all_rewards[agent] = 0.0
                all_terms[agent] = episode_over
                all_truncs[agent] = False
                info = {"alive": False, "died": False}
                if battle is not None:
                    info["battle"] = dict(battle)
                all_infos[agent] = info
                continue
            info = infos[agent]
            all_rewards[agent] = rewards[agent]
            all_infos[agent] = info
            if info["died"]:
                self._dead.add(agent)
                if not episode_over:
                    info["terminal_observation"] = observations[agent]
                    all_obs[agent] = self._zero_observation
                    all_terms[agent] = all_truncs[agent] = False
                    continue
            all_obs[agent] = observations[agent]
            all_terms[agent] = terminations[agent]
            all_truncs[agent] = truncations[agent]
        self.agents = [] if episode_over else self.possible_agents[:]
        return all_obs, all_rewards, all_terms, all_truncs, all_infos


class BattleVecEnv(VecEnvWrapper):
    """
    The battle's layer over the general :class:`~sb3_coolman.envs.parallel_vec_env.ParallelVecEnv` (which does the
    slots, black death, seeding through ``seed()``/``reset()`` and ``terminal_observation``): the battle's own reading of
    time limits (``TimeLimit.truncated`` only at ``max_cycles`` without a wipe-out, for live agents), the ``"battle"``
    statistics on every slot of a finished copy (dead slots included), and deaths that end a unit's return (respawn).

    :param venv: a :class:`ParallelVecEnv` of :class:`BattleEnv` copies (learner team only).
    :param respawn: whether the battles replace dead units (``BattleEnv(respawn=...)``).
    :param death_ends_return: with ``respawn``, end a dying unit's return at its death step (see the module docstring).
    :param batch_opponents: compute all copies' opponent actions in one call per step (:meth:`Opponent.act_batch`:
        one forward pass of the frozen DQN team for all copies); ``False`` lets each copy ask its own opponent (the
        same actions up to float rounding at exact ties).
    """

    def __init__(
        self, venv: ParallelVecEnv, respawn: bool = False, death_ends_return: bool = False, batch_opponents: bool = True
    ) -> None:
        super().__init__(venv)
        for name, value in (("death_ends_return", death_ends_return), ("batch_opponents", batch_opponents)):
            if not isinstance(value, (bool, np.bool_)):
                raise ValueError(f"{name} must be True or False, got {value!r}.")
        self.respawn = bool(respawn)
        self.death_ends_return = bool(death_ends_return)
        self.batch_opponents = bool(batch_opponents)
        self._zero_observation = np.zeros(self.observation_space.shape, dtype=self.observation_space.dtype)

    @property
    def battle_envs(self) -> List[BattleEnv]:
        """The ``n_envs`` :class:`BattleEnv` copies, in copy order (copy ``c`` holds slots ``c * n_agents ...``)."""
        return [env.unwrapped for env in self.venv.envs]

    def _give_opponent_actions(self) -> None:
        """
        Ask the copies' opponents for their next actions in one :meth:`Opponent.act_batch` call (when they are all of
        one class that batches), and hand each copy its own.
        """
        envs = self.battle_envs
        opponent_class = type(envs[0].opponent)
        if (
            len(envs) < 2
            or opponent_class.act_batch.__func__ is Opponent.act_batch.__func__
            or any(type(env.opponent) is not opponent_class for env in envs)
        ):
            return
        actions = opponent_class.act_batch([env.opponent for env in envs], [env.opponent_inputs() for env in envs])
        for env, copy_actions in zip(envs, actions):
            env.set_opponent_actions(copy_actions)

    def seed(self, seed: Optional[int] = None) -> Sequence[Optional[int]]:
        """
        Seed the next ``reset()``: copy ``c`` gets ``seed + c``.

        :param seed: the seed (``None``: unseeded).
        :return: the seed of each slot's copy.
        """
        return self.venv.seed(seed)

    def reset(self) -> VecEnvObs:
        observations = self.venv.reset()
        self.reset_infos = self.venv.reset_infos
        return observations

    def step_wait(self) -> VecEnvStepReturn:
        if self.batch_opponents:
            self._give_opponent_actions()
        observations, rewards, dones, infos = self.venv.step_wait()
        if dones.any():
            slots_per_copy = self.venv.slots_per_copy
            for copy in np.unique(np.flatnonzero(dones) // slots_per_copy):
                # BattleEnv gives the statistics to the agents it returned (at least the last to die); dead slots
                # get them too (the copy has already been reset, so they are read from the infos)
                copy_infos = infos[copy * slots_per_copy : (copy + 1) * slots_per_copy]
                battle = next((info["battle"] for info in copy_infos if "battle" in info), None)
                for info in copy_infos:
                    if "battle" not in info and battle is not None:
                        info["battle"] = dict(battle)
        for slot in np.flatnonzero(dones):
            info = infos[slot]
            battle = info.get("battle")
            wiped = battle is not None and (battle["survivors"] == 0 or battle["opponent_survivors"] == 0)
            info["TimeLimit.truncated"] = bool(battle is not None and not wiped and info.get("alive", False))
        if self.respawn and self.death_ends_return:
            dones = self._end_dead_units(dones, infos)
        return observations, rewards, dones, infos

    def _end_dead_units(self, dones: np.ndarray, infos: List[Dict[str, Any]]) -> np.ndarray:
        """
        Make the death step terminal for the unit that died (respawn mode): ``done``, no time-limit bootstrap, an
        all-zero terminal observation. The replacement's first view stays the returned observation.

        :param dones: the step's episode ends, one per slot.
        :param infos: the step's infos, changed in place.
        :return: the dones with the death steps added.
        """
        dones = np.array(dones, dtype=bool)
        for slot, info in enumerate(infos):
            if not info.get("died", False):
                continue
            info["TimeLimit.truncated"] = False
            info["terminal_observation"] = self._zero_observation.copy()
            if not dones[slot]:
                dones[slot] = True
                info["unit_ended"] = True
        return dones


class BattleVecMonitor(VecMonitor):
    """
    SB3's ``VecMonitor`` for battle vec envs: an episode is a battle, so the done of a unit that died while its
    battle goes on (``infos[i]["unit_ended"]``, see :class:`BattleVecEnv`) neither closes the slot's episode record nor
    writes a row; the slot's return and length run on to the battle's end.

    :param venv: the battle vec env.
    :param filename: the monitor CSV (``None``: none).
    :param info_keywords: info keys written with every episode.
    """

    def step_wait(self) -> VecEnvStepReturn:
        obs, rewards, dones, infos = self.venv.step_wait()
        self.episode_returns += rewards
        self.episode_lengths += 1
        new_infos = list(infos[:])
        for i in range(len(dones)):
            # CooLMAN: a unit's death in a battle that goes on is not the end of the slot's episode
            if dones[i] and not infos[i].get("unit_ended", False):
                info = infos[i].copy()
                episode_return = self.episode_returns[i]
                episode_length = self.episode_lengths[i]
                episode_info = {"r": episode_return, "l": episode_length, "t": round(time.time() - self.t_start, 6)}
                for key in self.info_keywords:
                    episode_info[key] = info[key]
                info["episode"] = episode_info
                self.episode_count += 1
                self.episode_returns[i] = 0
                self.episode_lengths[i] = 0
                if self.results_writer:
                    self.results_writer.write_row(episode_info)
                new_infos[i] = info
        return obs, rewards, dones, new_infos


def make_battle_vec_env(
    n_envs: int = 4,
    seed: Optional[int] = None,
    monitor: bool = True,
    death_ends_return: bool = False,
    batch_opponents: bool = True,
    **battle_kwargs: Any,
) -> VecEnv:
    """
    ``n_envs`` copies of :class:`BattleEnv` as one SB3 ``VecEnv`` of ``n_envs * n_agents`` slots (see the module
    docstring for slots, infos, dead slots and seeding).

    :param n_envs: battle copies.
    :param seed: seed of the first reset (copy ``c`` gets ``seed + c``); ``None`` draws fresh entropy per copy.
    :param monitor: wrap in :class:`BattleVecMonitor` (battle reward/length per slot in ``infos[i]["episode"]``).
    :param death_ends_return: with ``respawn=True``, ``False`` (default) is the paper's reading: the slot's return
        runs through deaths. ``True``, the death rule: a unit's death ends its return (``done`` for that slot, no
        bootstrap from the replacement; see the module docstring). No effect without respawn, where a dead unit's
        slot stays dead.
    :param batch_opponents: one opponent call per step for all copies (see :class:`BattleVecEnv`); ``False``: one per
        copy.
    :param battle_kwargs: :class:`BattleEnv` arguments (``n_agents``, ``n_opponents``, ``map_size``, ``max_cycles``,
        ``opponent``, ``respawn``, ``render_mode``, rewards).
    :return: the vec env, with ``n_agents`` and ``n_envs`` attributes.
    """
    if isinstance(n_envs, bool) or not isinstance(n_envs, (int, np.integer)) or n_envs < 1:
        raise ValueError(f"n_envs must be a positive integer, got {n_envs!r}.")
    prototype = BattleEnv(**battle_kwargs)  # checks the arguments once, before any copy is made
    respawn = prototype.respawn
    payload = cloudpickle.dumps(prototype)
    prototype.close()

    def env_fn() -> BattleEnv:
        # a cloudpickle copy rebuilds its BattleEnv from its arguments (EzPickle; a custom opponent object is copied too)
        # and makes its RNGs at reset, so copies never share streams
        return cloudpickle.loads(payload)

    # the general path: the learner team is the env's only team, so a copy is one critic group
    parallel_env = ParallelVecEnv(env_fn, n_envs=int(n_envs), seed=seed, position_channels=POSITION_CHANNELS)
    vec_env: VecEnv = BattleVecEnv(
        parallel_env, respawn=respawn, death_ends_return=death_ends_return, batch_opponents=batch_opponents
    )
    if monitor:
        vec_env = BattleVecMonitor(vec_env)
    return vec_env
