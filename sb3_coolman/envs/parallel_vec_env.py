"""
Any PettingZoo ``ParallelEnv`` as a parameter-shared Stable-Baselines3 ``VecEnv``: one fixed slot per agent of the
learning team(s), teams as critic groups, black death, honest time limits and SB3 seeding.

It replaces SuperSuit's chain (``black_death_v3`` -> ``pettingzoo_env_to_vec_env_v1`` -> ``concat_vec_envs_v1``): there
an episode that ends by truncation only never ends (the next step segfaults stock MAgent envs), truncations lose
``TimeLimit.truncated``, ``PPO(seed=...)`` fails and nothing says which slots form a team.

Layout (``num_envs = n_envs * n_groups * n_agents``)::

    slot = (copy * n_groups + group) * n_agents + agent

- a *group* is one learning team of one copy, ``n_agents`` its size (equal for all learning teams), its agents in the
  order of ``possible_agents``. CoolmanPPO's critic reads ``slot // n_agents`` as the group, so its graph never joins
  two teams; ``vec_env.slot_groups`` and ``vec_env.group_sizes`` state the layout, so that a model can refuse one it
  cannot group.
- Teams: by default, agents sharing a name prefix before the last ``_`` (``red_3`` -> ``red``), in order of first
  appearance. ``learning_teams`` picks the teams that get slots (default: all, self-play with one shared policy);
  the others act through ``opponent_policy`` (default: uniform random).
- Teams of unequal sizes: ``n_agents`` is ``None`` and CoolmanPPO refuses the env; ``pad_teams=True`` adds permanently
  dead slots (all-zero observation, reward 0) to the smaller teams, which every learner here treats as dead agents.

Per slot and step:

- A live agent's slot holds its observation (padded to the shape common to all agents, opponents included, as
  SuperSuit's ``pad_observations_v0``; a live agent's observation must not be all zero, which marks a dead slot),
  reward and info; ``infos[i]["alive"]`` (bool) and ``infos[i]["died"]`` (bool) every step unless the env sets them.
- Black death: when an agent leaves the env while the episode goes on (terminated), its slot returns an all-zero
  observation, the agent's last reward, ``done=False``, ``alive=False``, ``died=True`` and its last observation in
  ``infos[i]["terminal_observation"]``; afterwards zero observation, reward 0, ``alive=False``, until the episode ends
  (or until the env lists the agent again: an agent that appears during an episode fills its slot from then on).
- The episode of a copy ends when the env has no agents left, or when no agent of the learning teams is left (an
  opponent alone has nothing to teach). Then every slot of the copy is ``done``, with
  ``infos[i]["terminal_observation"]`` (the last observation; all zeros for an agent that left earlier) and
  ``infos[i]["TimeLimit.truncated"]``: True exactly when the agent was truncated and not terminated on that step (so
  time limits bootstrap, deaths and wipe-outs do not). The copy resets at once: the returned observation is the next
  episode's first, as SB3 wants.
- Seeding: ``seed`` here, or ``vec_env.seed(s)`` (what ``PPO(seed=s)`` calls), seeds the next ``reset()``: copy ``c``
  is reset with ``seed=s + c`` and the random opponent's generator with ``s``; auto-resets continue each copy's
  streams (``reset(seed=None)``).
- Actions are padded as SuperSuit's ``pad_action_space_v0``: ``Discrete(max n)``, an action an agent does not have is
  action 0; Box actions are cut to the agent's shape.

Position channels, for the critic's large-team path (above ``max_dense_agents`` agents per group it picks neighbours
by position): ``position_channels=(i, j)`` names two observation features (last axis); stock MAgent envs built with
``minimap_mode=True`` have them as their last two channels, found by themselves. ``position_channels=callable``
(``fn(env) -> {agent: (x, y)}``, called on every copy after each reset and step) appends the two coordinates to every
observation (two features, or two constant planes for channels-last images) and names those.
"""

import warnings
from typing import Any, Callable, Dict, List, Mapping, Optional, Sequence, Tuple, Union

import numpy as np
from gymnasium import spaces
from pettingzoo.utils.env import AECEnv
from stable_baselines3.common.vec_env import VecEnv, VecMonitor
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvObs, VecEnvStepReturn

#: ``fn(env) -> {agent: (x, y)}``: the agents' positions from a copy's state.
PositionsFn = Callable[[Any], Mapping[str, Sequence[float]]]
#: ``teams``: team name -> its agents, or a function agent -> team name.
TeamsSpec = Union[None, Mapping[str, Sequence[str]], Callable[[str], str]]


def default_team_of(agent: str) -> str:
    """
    PettingZoo's naming: the team is the name before the last ``_`` (``red_3`` -> ``red``, ``adversary_0`` ->
    ``adversary``); a name without ``_`` is its own team.

    :param agent: the agent's name.
    :return: its team's name.
    """
    return agent.rsplit("_", 1)[0] if "_" in agent else agent


def group_agents_into_teams(agents: Sequence[str], teams: TeamsSpec = None) -> Dict[str, List[str]]:
    """
    Split agents into teams.

    :param agents: all agents (``possible_agents``), in the env's order.
    :param teams: ``None`` (name prefixes, :func:`default_team_of`), a mapping team -> agents, or a function
        agent -> team.
    :return: team -> its agents, teams in order of first appearance (mapping order for a mapping), agents in the
        env's order.
    :raises ValueError: an agent in no team or in two, or a team agent the env does not have.
    """
    agents = list(agents)
    result: Dict[str, List[str]] = {}
    if teams is None or callable(teams):
        team_of = default_team_of if teams is None else teams
        for agent in agents:
            result.setdefault(str(team_of(agent)), []).append(agent)
        return result
    if not isinstance(teams, Mapping):
        raise ValueError(f"teams must be None, a mapping team -> agents or a function agent -> team, got {teams!r}.")
    position = {agent: index for index, agent in enumerate(agents)}
    seen: Dict[str, str] = {}
    for team, members in teams.items():
        if isinstance(members, str):
            raise ValueError(f"teams[{team!r}] must be a list of agent names, got the string {members!r}.")
        for agent in members:
            if agent not in position:
                raise ValueError(f"teams[{team!r}] names {agent!r}, which is not an agent of the env ({agents}).")
            if agent in seen:
                raise ValueError(f"{agent!r} is in two teams, {seen[agent]!r} and {team!r}.")
            seen[agent] = team
        result[str(team)] = sorted(members, key=position.__getitem__)
    missing = [agent for agent in agents if agent not in seen]
    if missing:
        raise ValueError(f"Agents {missing} are in no team; every agent of the env must be in one of {list(result)}.")
    return result


def homogenize_observation_spaces(observation_spaces: Sequence[spaces.Space]) -> spaces.Box:
    """
    One Box for agents whose Box observations may differ in shape: each axis padded to the largest size, as
    SuperSuit's ``pad_observations_v0`` (padding is zero; the bounds take in 0).

    :param observation_spaces: one space per agent.
    :return: the common space.
    :raises ValueError: for non-Box spaces, different numbers of axes or different dtypes.
    """
    first = observation_spaces[0]
    if not all(isinstance(space, spaces.Box) for space in observation_spaces):
        kinds = sorted({type(space).__name__ for space in observation_spaces})
        raise ValueError(
            f"The agents' observation spaces are {kinds}: a shared policy needs Box observations. Flatten Dict/Tuple "
            "observations (e.g. supersuit.flatten_v0 or a PettingZoo wrapper) and one-hot encode Discrete ones first."
        )
    if all(space.shape == first.shape and space.dtype == first.dtype for space in observation_spaces):
        low = np.min([space.low for space in observation_spaces], axis=0)
        high = np.max([space.high for space in observation_spaces], axis=0)
        return spaces.Box(low=low, high=high, dtype=first.dtype)
    if len({len(space.shape) for space in observation_spaces}) != 1:
        shapes = sorted({space.shape for space in observation_spaces})
        raise ValueError(
            f"The agents' observations have shapes {shapes} with different numbers of axes: they cannot be padded to "
            "one shape (SuperSuit's pad_observations_v0 cannot either). Reshape them to a common number of axes first."
        )
    if len({space.dtype for space in observation_spaces}) != 1:
        raise ValueError(f"The agents' observations have dtypes {sorted({str(s.dtype) for s in observation_spaces})}.")
    shape = tuple(int(size) for size in np.max([space.shape for space in observation_spaces], axis=0))
    low = np.min([_pad(np.minimum(space.low, 0), shape) for space in observation_spaces], axis=0)
    high = np.max([_pad(np.maximum(space.high, 0), shape) for space in observation_spaces], axis=0)
    return spaces.Box(low=low, high=high, dtype=first.dtype)


def homogenize_action_spaces(action_spaces: Sequence[spaces.Space]) -> spaces.Space:
    """
    One action space for all agents, as SuperSuit's ``pad_action_space_v0``: ``Discrete(max n)`` (an action beyond
    an agent's own ``n`` becomes action 0), or the largest Box (cut back to each agent's shape).

    :param action_spaces: one space per agent.
    :return: the common space.
    :raises ValueError: for mixed kinds, Box spaces with different numbers of axes, or other spaces that differ.
    """
    first = action_spaces[0]
    if all(space == first for space in action_spaces):
        return first
    if all(isinstance(space, spaces.Discrete) for space in action_spaces):
        if any(int(space.start) != 0 for space in action_spaces):
            raise ValueError("Discrete action spaces with a non-zero start cannot be padded; shift them to start at 0.")
        return spaces.Discrete(max(int(space.n) for space in action_spaces))
    if all(isinstance(space, spaces.Box) for space in action_spaces):
        if len({len(space.shape) for space in action_spaces}) != 1:
            raise ValueError(f"Box action spaces {sorted({s.shape for s in action_spaces})} differ in their number of axes.")
        shape = tuple(int(size) for size in np.max([space.shape for space in action_spaces], axis=0))
        low = np.min([_pad(space.low, shape) for space in action_spaces], axis=0)
        high = np.max([_pad(space.high, shape) for space in action_spaces], axis=0)
        return spaces.Box(low=low, high=high, dtype=first.dtype)
    kinds = sorted({f"{type(space).__name__}" for space in action_spaces})
    raise ValueError(
        f"The agents' action spaces ({kinds}) differ and cannot be padded to one: padding works for Discrete spaces of "
        "different sizes and Box spaces of different shapes, not for mixed kinds or MultiDiscrete spaces that differ."
    )


def _pad(array: np.ndarray, shape: Tuple[int, ...]) -> np.ndarray:
    """Zero-pad ``array`` at the end of each axis to ``shape``."""
    array = np.asarray(array)
    if array.shape == shape:
        return array
    return np.pad(array, [(0, size - current) for size, current in zip(shape, array.shape)])


def magent_position_channels(env: Any) -> Optional[Tuple[int, int]]:
    """
    The position channels of a stock MAgent2 env: with ``minimap_mode=True`` its observations end with two constant
    planes holding the agent's x and y position on the map (scaled by the map size), so the channels are the last two.

    :param env: a MAgent2 parallel env (possibly wrapped).
    :return: ``(C - 2, C - 1)`` for ``C`` observation channels, ``None`` when the env is not a MAgent2 env in minimap
        mode.
    """
    unwrapped = getattr(env, "unwrapped", env)
    try:
        from magent2.environments.magent_env import magent_parallel_env
    except ImportError:  # pragma: no cover - magent2 is a dependency
        return None
    if not isinstance(unwrapped, magent_parallel_env) or not getattr(unwrapped, "minimap_mode", False):
        return None
    n_channels = env.observation_space(env.possible_agents[0]).shape[-1]
    return n_channels - 2, n_channels - 1


class ParallelVecEnv(VecEnv):
    """
    ``n_envs`` copies of a PettingZoo ``ParallelEnv`` as one SB3 ``VecEnv`` with a fixed slot per agent of the
    learning teams (see the module docstring for the layout, dead slots, time limits and seeding). Build it with
    :func:`make_parallel_vec_env`.

    :param env_fn: a function that returns a new ``ParallelEnv``; called once per copy.
    :param n_envs: env copies.
    :param seed: seed of the first reset (copy ``c`` gets ``seed + c``); ``None``: the envs' own seeding.
    :param teams: which agents form a team (one critic group per copy): ``None`` for PettingZoo's name prefixes, a
        mapping team -> agents, or a function agent -> team.
    :param learning_teams: the teams that get slots (default: all teams, self-play with one shared policy).
    :param opponent_policy: how the other teams act: ``None`` (uniform random), a function
        ``fn(observations, agents) -> actions`` (``observations`` stacked and padded like the learners',
        ``(n_live, *obs_shape)``; one action per agent), or an object with SB3's ``predict(observations,
        deterministic=True)`` (a trained model).
    :param pad_teams: give every learning team as many slots as the largest one (the extra slots are permanently
        dead); without it, teams of unequal sizes give ``n_agents = None``, which CoolmanPPO refuses.
    :param position_channels: two observation features (last axis) with the agent's (x, y) position, a function
        ``fn(env) -> {agent: (x, y)}`` whose values are appended to every observation, or ``None`` (found for stock
        MAgent envs in minimap mode, else none).
    :param end_when_learners_gone: end a copy's episode as soon as no agent of the learning teams is left in it.
    """

    def __init__(
        self,
        env_fn: Callable[[], Any],
        n_envs: int = 1,
        seed: Optional[int] = None,
        teams: TeamsSpec = None,
        learning_teams: Optional[Sequence[str]] = None,
        opponent_policy: Any = None,
        pad_teams: bool = False,
        position_channels: Union[Sequence[int], PositionsFn, None] = None,
        end_when_learners_gone: bool = True,
    ) -> None:
        if not callable(env_fn) or hasattr(env_fn, "possible_agents"):
            raise ValueError(
                "env_fn must be a function that returns a new ParallelEnv (it is called once per copy), e.g. "
                "lambda: simple_spread_v4.parallel_env(N=3); got an env instance or a non-callable."
            )
        if isinstance(n_envs, bool) or not isinstance(n_envs, (int, np.integer)) or n_envs < 1:
            raise ValueError(f"n_envs must be a positive integer, got {n_envs!r}.")
        self.envs: List[Any] = [env_fn() for _ in range(int(n_envs))]
        first = self.envs[0]
        if isinstance(first, AECEnv) or not hasattr(first, "possible_agents") or not hasattr(first, "step"):
            raise ValueError(
                f"env_fn returned {type(first).__name__}, not a PettingZoo ParallelEnv; for an AEC env use its "
                "parallel_env() or pettingzoo.utils.conversions.aec_to_parallel."
            )
        possible_agents = list(first.possible_agents)
        for env in self.envs[1:]:
            if list(env.possible_agents) != possible_agents:
                raise ValueError("The copies made by env_fn have different possible_agents; env_fn must make identical envs.")
        self.possible_agents = possible_agents
        self.n_envs = len(self.envs)
        self._build_layout(teams, learning_teams, pad_teams)
        num_envs = self.n_envs * self.slots_per_copy
        observation_space, action_space = self._build_spaces(first, position_channels)
        self.opponent_policy = opponent_policy
        self.end_when_learners_gone = bool(end_when_learners_gone)
        self._pending_seed: Optional[int] = None if seed is None else _check_seed(seed)
        self._opponent_rng = np.random.default_rng(seed)
        # per copy: the observations of the last step (the opponents act on them)
        self._last_observations: List[Dict[str, Any]] = [{} for _ in self.envs]
        self._actions: Optional[np.ndarray] = None
        super().__init__(num_envs, observation_space, action_space)

    def _build_layout(self, teams: TeamsSpec, learning_teams: Optional[Sequence[str]], pad_teams: bool) -> None:
        """
        Teams, learning teams, opponents and the slot layout of one copy and of the whole vec env.

        :param teams: see the class docstring.
        :param learning_teams: see the class docstring.
        :param pad_teams: see the class docstring.
        """
        self.teams = group_agents_into_teams(self.possible_agents, teams)
        if learning_teams is None:
            learning = list(self.teams)
        else:
            if isinstance(learning_teams, str):
                learning_teams = [learning_teams]
            learning = [str(team) for team in learning_teams]
            unknown = [team for team in learning if team not in self.teams]
            if unknown or not learning or len(set(learning)) != len(learning):
                raise ValueError(f"learning_teams {list(learning_teams)} must name distinct teams of {list(self.teams)}.")
        self.learning_teams: List[str] = learning
        self.opponent_agents = [agent for team, members in self.teams.items() if team not in learning for agent in members]
        sizes = tuple(len(self.teams[team]) for team in learning)
        self.pad_teams = bool(pad_teams)
        group_size = max(sizes)
        if len(set(sizes)) == 1 or self.pad_teams:
            #: agents per critic group (the group size), ``None`` when the learning teams differ in size
            self.n_agents: Optional[int] = group_size
            self.group_sizes: Tuple[int, ...] = (group_size,) * len(learning)
        else:
            self.n_agents = None
            self.group_sizes = sizes
        #: the agent of each slot of one copy (``None``: a padding slot)
        self.copy_slot_agents: List[Optional[str]] = []
        copy_groups: List[int] = []
        for group, team in enumerate(learning):
            members: List[Optional[str]] = list(self.teams[team])
            if self.n_agents is not None:
                members += [None] * (group_size - len(members))
            self.copy_slot_agents += members
            copy_groups += [group] * len(members)
        self.n_groups = len(learning)
        self.slots_per_copy = len(self.copy_slot_agents)
        #: the critic group of every slot: copy * n_groups + group
        self.slot_groups = np.array(
            [copy * self.n_groups + group for copy in range(self.n_envs) for group in copy_groups], dtype=np.int64
        )
        self.slot_agents: List[Optional[str]] = self.copy_slot_agents * self.n_envs
        self.slot_teams: List[str] = [learning[group] for group in copy_groups] * self.n_envs
        self._learner_set = {agent for agent in self.copy_slot_agents if agent is not None}

    def _build_spaces(
        self, env: Any, position_channels: Union[Sequence[int], PositionsFn, None]
    ) -> Tuple[spaces.Box, spaces.Space]:
        """
        The padded observation and action spaces, and the position channels.

        :param env: the first copy.
        :param position_channels: see the class docstring.
        :return: the vec env's observation and action spaces.
        """
        agents = self.possible_agents
        self._agent_observation_space = homogenize_observation_spaces([env.observation_space(agent) for agent in agents])
        self._agent_action_spaces = {agent: env.action_space(agent) for agent in agents}
        action_space = homogenize_action_spaces(list(self._agent_action_spaces.values()))
        self._pad_actions = any(space != action_space for space in self._agent_action_spaces.values())
        self._pad_observations = any(
            env.observation_space(agent).shape != self._agent_observation_space.shape for agent in agents
        )
        observation_space = self._agent_observation_space
        self._positions_fn: Optional[PositionsFn] = None
        if callable(position_channels):
            self._positions_fn = position_channels
            observation_space, channels = _with_position_features(observation_space)
            self.position_channels: Optional[Tuple[int, int]] = channels
        elif position_channels is not None:
            channels = tuple(int(channel) for channel in position_channels)
            n_last = observation_space.shape[-1]
            if len(channels) != 2 or not all(-n_last <= channel < n_last for channel in channels):
                raise ValueError(
                    f"position_channels must be two feature indices of the observation's last axis (size {n_last}) or a "
                    f"function env -> {{agent: (x, y)}}, got {position_channels!r}."
                )
            self.position_channels = (channels[0] % n_last, channels[1] % n_last)
        else:
            self.position_channels = magent_position_channels(env)
        self._zero_observation = np.zeros(observation_space.shape, dtype=observation_space.dtype)
        return observation_space, action_space

    # ------------------------------------------------------------------ layout
    def copy_of_slot(self, slot: int) -> int:
        """:return: the copy that holds ``slot``."""
        return int(slot) // self.slots_per_copy

    def _envs_of_slots(self, indices: VecEnvIndices) -> List[Any]:
        return [self.envs[self.copy_of_slot(slot)] for slot in self._get_indices(indices)]

    # ------------------------------------------------------------------ observations
    def _slot_observation(self, observation: Any) -> np.ndarray:
        """One agent's observation as a slot holds it (padded; positions are added by the caller)."""
        if self._pad_observations:
            return _pad(np.asarray(observation), self._agent_observation_space.shape)
        return observation

    def _fill_copy(self, copy: int, out: np.ndarray, observations: Mapping[str, Any], live: set) -> None:
        """
        Write copy ``copy``'s slots into ``out``: the observation of every live learner, zeros elsewhere.

        Shapes:
            - out: (slots_per_copy, *obs_shape), the copy's block of the vec observation

        :param copy: the copy.
        :param out: its block of the vec observation.
        :param observations: the env's observations (agent -> observation).
        :param live: the agents in the env now.
        """
        positions = self._positions_fn(self.envs[copy]) if self._positions_fn is not None else None
        for offset, agent in enumerate(self.copy_slot_agents):
            if agent is None or agent not in live:
                out[offset] = 0
                continue
            observation = observations.get(agent)
            if observation is None:
                raise RuntimeError(f"The env lists {agent!r} among its agents but returned no observation for it.")
            self._write(out, offset, observation, positions, agent)

    def _write(self, out: np.ndarray, offset: int, observation: Any, positions: Any, agent: str) -> None:
        if positions is None:
            out[offset] = self._slot_observation(observation)
        else:
            _write_with_position(out[offset], self._slot_observation(observation), positions[agent])

    def _terminal_observation(self, observation: Any, positions: Any, agent: str) -> np.ndarray:
        out = np.empty((1, *self._zero_observation.shape), dtype=self._zero_observation.dtype)
        self._write(out, 0, observation, positions, agent)
        return out[0]

    # ------------------------------------------------------------------ VecEnv API
    def seed(self, seed: Optional[int] = None) -> Sequence[Optional[int]]:
        """
        Seed the next ``reset()``: copy ``c`` gets ``seed + c`` (and the random opponent's generator ``seed``).

        :param seed: the seed (``None``: unseeded).
        :return: the seed of each slot's copy.
        """
        self._pending_seed = None if seed is None else _check_seed(seed)
        if seed is None:
            return [None] * self.num_envs
        return [int(seed) + self.copy_of_slot(slot) for slot in range(self.num_envs)]

    def reset(self) -> VecEnvObs:
        seed, self._pending_seed = self._pending_seed, None
        if seed is not None:
            self._opponent_rng = np.random.default_rng(seed)
            for space in self._agent_action_spaces.values():
                space.seed(seed)
        observations = np.empty((self.num_envs, *self._zero_observation.shape), dtype=self._zero_observation.dtype)
        for copy in range(self.n_envs):
            self._reset_copy(copy, None if seed is None else seed + copy, observations)
        self._reset_options()
        return observations

    def _reset_copy(self, copy: int, seed: Optional[int], observations: np.ndarray) -> None:
        env = self.envs[copy]
        start = copy * self.slots_per_copy
        options = self._options[start] or None
        env_observations, env_infos = env.reset(seed=seed, options=options)
        self._last_observations[copy] = env_observations
        self._fill_copy(copy, observations[start : start + self.slots_per_copy], env_observations, set(env.agents))
        for offset, agent in enumerate(self.copy_slot_agents):
            self.reset_infos[start + offset] = dict(env_infos.get(agent, {})) if agent is not None else {}

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def _opponent_actions(self, copy: int, live: Sequence[str]) -> Dict[str, Any]:
        agents = [agent for agent in self.opponent_agents if agent in live]
        if not agents:
            return {}
        policy = self.opponent_policy
        if policy is None:
            actions = []
            for agent in agents:
                space = self._agent_action_spaces[agent]
                if isinstance(space, spaces.Discrete):
                    actions.append(int(space.start + self._opponent_rng.integers(space.n)))
                else:
                    actions.append(space.sample())
            return dict(zip(agents, actions))
        observations = self._last_observations[copy]
        positions = self._positions_fn(self.envs[copy]) if self._positions_fn is not None else None
        # (n_live_opponents, *obs_shape): padded like the learners' observations
        batch = np.empty((len(agents), *self._zero_observation.shape), dtype=self._zero_observation.dtype)
        for offset, agent in enumerate(agents):
            self._write(batch, offset, observations[agent], positions, agent)
        if hasattr(policy, "predict"):
            actions, _ = policy.predict(batch, deterministic=True)
        else:
            actions = policy(batch, agents)
        actions = np.asarray(actions)
        if len(actions) != len(agents):
            raise ValueError(f"opponent_policy returned {len(actions)} actions for {len(agents)} agents.")
        return {agent: self._env_action(agent, action) for agent, action in zip(agents, actions)}

    def _env_action(self, agent: str, action: Any) -> Any:
        """A slot's action as the agent's own action space takes it (SuperSuit's ``dehomogenize_actions``)."""
        space = self._agent_action_spaces[agent]
        if isinstance(space, spaces.Discrete):
            action = int(action)
            return action if action < space.start + space.n else int(space.start)
        if self._pad_actions and isinstance(space, spaces.Box):
            return np.asarray(action)[tuple(slice(0, size) for size in space.shape)]
        return action

    def step_wait(self) -> VecEnvStepReturn:
        assert self._actions is not None, "step_async() first"
        actions, self._actions = self._actions, None
        observations = np.empty((self.num_envs, *self._zero_observation.shape), dtype=self._zero_observation.dtype)
        rewards = np.zeros(self.num_envs, dtype=np.float32)
        dones = np.zeros(self.num_envs, dtype=bool)
        infos: List[Dict[str, Any]] = [{} for _ in range(self.num_envs)]
        for copy in range(self.n_envs):
            self._step_copy(copy, actions, observations, rewards, dones, infos)
        return observations, rewards, dones, infos

    def _step_copy(
        self,
        copy: int,
        actions: np.ndarray,
        observations: np.ndarray,
        rewards: np.ndarray,
        dones: np.ndarray,
        infos: List[Dict[str, Any]],
    ) -> None:
        """Step one copy and write its slots (see the module docstring for what each slot gets)."""
        env = self.envs[copy]
        start = copy * self.slots_per_copy
        live_before = list(env.agents)
        live_set = set(live_before)
        env_actions = {
            agent: self._env_action(agent, actions[start + offset])
            for offset, agent in enumerate(self.copy_slot_agents)
            if agent is not None and agent in live_set
        }
        if self.opponent_agents:
            env_actions.update(self._opponent_actions(copy, live_before))
        env_observations, env_rewards, terminations, truncations, env_infos = env.step(env_actions)
        live_after = set(env.agents)
        episode_over = not live_after or (self.end_when_learners_gone and not (live_after & self._learner_set))
        positions = self._positions_fn(env) if self._positions_fn is not None else None
        fast_write = positions is None and not self._pad_observations
        block = observations[start : start + self.slots_per_copy]
        for offset, agent in enumerate(self.copy_slot_agents):
            slot = start + offset
            acted = agent is not None and agent in live_set
            if not acted and agent is not None and agent in live_after and not episode_over:
                # an agent that (re)appeared during the episode: its slot comes alive with its first observation
                info = dict(env_infos.get(agent, {}))
                info.setdefault("alive", True)
                info.setdefault("died", False)
                rewards[slot] = env_rewards.get(agent, 0.0)
                self._write(block, offset, env_observations[agent], positions, agent)
                infos[slot] = info
                continue
            if not acted:
                # a dead (or padding) slot: zero observation, reward 0, done with the episode
                block[offset] = 0
                info = {"alive": False, "died": False}
                if episode_over:
                    info["terminal_observation"] = self._zero_observation.copy()
                    info["TimeLimit.truncated"] = False
                infos[slot] = info
                continue
            info = dict(env_infos.get(agent, {}))
            rewards[slot] = env_rewards.get(agent, 0.0)
            terminated = bool(terminations.get(agent, False))
            left = agent not in live_after
            info.setdefault("alive", not terminated)
            info.setdefault("died", terminated)
            if episode_over or left:
                # the agent's last observation (zeros when the env returned none for a leaving agent)
                last = env_observations.get(agent)
                info["terminal_observation"] = (
                    self._zero_observation.copy() if last is None else self._terminal_observation(last, positions, agent)
                )
            if episode_over:
                info["TimeLimit.truncated"] = bool(truncations.get(agent, False)) and not terminated
            elif left:
                # black death: the slot stays, with an all-zero observation, until the episode ends
                block[offset] = 0
            elif fast_write:
                block[offset] = env_observations[agent]
            else:
                self._write(block, offset, env_observations[agent], positions, agent)
            infos[slot] = info
        if episode_over:
            dones[start : start + self.slots_per_copy] = True
            self._reset_copy(copy, None, observations)
        else:
            self._last_observations[copy] = env_observations

    def close(self) -> None:
        for env in self.envs:
            env.close()

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> List[Any]:
        """The attribute of the env copy of each slot."""
        return [getattr(env, attr_name) for env in self._envs_of_slots(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        """Set the attribute on the env copy of each slot."""
        for env in self._envs_of_slots(indices):
            setattr(env, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> List[Any]:
        """Call the method of the env copy of each slot."""
        return [getattr(env, method_name)(*method_args, **method_kwargs) for env in self._envs_of_slots(indices)]

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> List[bool]:
        """PettingZoo envs are not gymnasium-wrapped: always False."""
        return [False] * len(self._get_indices(indices))

    def get_images(self) -> Sequence[Optional[np.ndarray]]:
        """One frame per slot: its copy's ``render()``."""
        frames = [env.render() for env in self.envs]
        return [frames[self.copy_of_slot(slot)] for slot in range(self.num_envs)]

    def render(self, mode: Optional[str] = None) -> Optional[np.ndarray]:
        """The first copy's frame (``render_mode="rgb_array"``)."""
        return self.envs[0].render()


def _with_position_features(space: spaces.Box) -> Tuple[spaces.Box, Tuple[int, int]]:
    """The observation space with two position features appended, and their indices on the last axis."""
    if len(space.shape) == 1:
        low = np.concatenate([space.low, np.full(2, -np.inf)]).astype(space.dtype)
        high = np.concatenate([space.high, np.full(2, np.inf)]).astype(space.dtype)
    elif len(space.shape) == 3:
        # channels last: two constant planes
        extra = np.full((*space.shape[:2], 2), np.inf)
        low = np.concatenate([space.low, -extra], axis=-1).astype(space.dtype)
        high = np.concatenate([space.high, extra], axis=-1).astype(space.dtype)
    else:
        raise ValueError(
            f"position_channels as a function appends positions to 1-D or channels-last 3-D observations, not to shape "
            f"{space.shape}; pass the indices of existing position features instead."
        )
    n_last = low.shape[-1]
    return spaces.Box(low=low, high=high, dtype=space.dtype), (n_last - 2, n_last - 1)


def _write_with_position(out: np.ndarray, observation: np.ndarray, position: Sequence[float]) -> None:
    """Shapes: out (*obs_shape[:-1], C + 2); observation (*obs_shape[:-1], C); position (2,)."""
    out[..., :-2] = observation
    out[..., -2:] = np.asarray(position, dtype=out.dtype)[:2]


def _check_seed(seed: Any) -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise ValueError(f"seed must be an integer or None, got {seed!r}.")
    return int(seed)


def make_parallel_vec_env(
    env_fn: Callable[[], Any],
    n_envs: int = 1,
    seed: Optional[int] = None,
    teams: TeamsSpec = None,
    learning_teams: Optional[Sequence[str]] = None,
    opponent_policy: Any = None,
    pad_teams: bool = False,
    position_channels: Union[Sequence[int], PositionsFn, None] = None,
    end_when_learners_gone: bool = True,
    monitor: bool = True,
    monitor_filename: Optional[str] = None,
) -> VecEnv:
    """
    Any PettingZoo ``ParallelEnv`` as a parameter-shared SB3 ``VecEnv`` for :class:`~sb3_coolman.CoolmanPPO`, SB3's PPO
    or DQN: one fixed slot per agent of the learning teams, ``slot = (copy * n_groups + team) * n_agents + agent``.
    See :mod:`sb3_coolman.envs.parallel_vec_env` for dead slots, time limits, seeding and padding.

    .. code-block:: python

        from mpe2 import simple_spread_v4
        env = make_parallel_vec_env(lambda: simple_spread_v4.parallel_env(N=3), n_envs=8, seed=0)
        model = CoolmanPPO("MlpPolicy", env, batch_size=96).learn(200_000)

    :param env_fn: a function that returns a new ``ParallelEnv`` (as :class:`ParallelVecEnv`'s, like the next ones).
    :param n_envs: env copies.
    :param seed: seed of the first reset (copy ``c`` gets ``seed + c``); ``PPO(seed=...)`` works as well.
    :param teams: which agents form one critic group.
    :param learning_teams: teams that get slots and learn (default: all).
    :param opponent_policy: how the other teams act (``None``: uniform random).
    :param pad_teams: pad smaller learning teams with permanently dead slots so that all groups have one size.
    :param position_channels: the (x, y) features of the observation for the critic's large-team path.
    :param end_when_learners_gone: end a copy's episode when no learning agent is left in it.
    :param monitor: wrap in SB3's ``VecMonitor`` (per-slot episode reward and length in ``infos[i]["episode"]``).
    :param monitor_filename: the monitor's CSV file (``None``: none).
    :return: the vec env, with ``n_agents`` (group size), ``n_envs`` (copies), ``n_groups`` (learning teams per
        copy), ``group_sizes``, ``slot_groups``, ``slot_agents``, ``slot_teams`` and ``position_channels``.
    """
    vec_env: VecEnv = ParallelVecEnv(
        env_fn,
        n_envs=n_envs,
        seed=seed,
        teams=teams,
        learning_teams=learning_teams,
        opponent_policy=opponent_policy,
        pad_teams=pad_teams,
        position_channels=position_channels,
        end_when_learners_gone=end_when_learners_gone,
    )
    if vec_env.n_agents is None:
        warnings.warn(
            f"The learning teams {vec_env.learning_teams} have unequal sizes {vec_env.group_sizes}: n_agents is None, "
            "which SB3's PPO accepts but CoolmanPPO (equal critic groups) does not. Pass pad_teams=True, or "
            "learning_teams=[one team] with an opponent_policy for the others.",
            UserWarning,
        )
    if monitor:
        vec_env = VecMonitor(vec_env, filename=monitor_filename)
    return vec_env


__all__ = [
    "ParallelVecEnv", "default_team_of", "group_agents_into_teams", "homogenize_action_spaces",
    "homogenize_observation_spaces", "magent_position_channels", "make_parallel_vec_env",
]
