"""
The MAgent battle of the CooLMAN paper (Table 2) as a PettingZoo ``ParallelEnv`` of the learner team only.

Built directly on ``magent2``'s GridWorld engine (the battle agent type of ``magent2.environments.battle``), because
the stock ``battle_v4`` cannot run the paper's game: its map generator puts about ``0.04 * map_size**2`` units per
side (2 v 2 on a 12 x 12 map), and an agent added mid-episode gets a fresh engine id that the stock env cannot map
back to a PettingZoo agent. This env places the units itself and keeps fixed learner slots.

Conventions (code downstream relies on them):

- Agents ``red_0 .. red_{n-1}`` are the learners; the ``n_opponents`` blue units act inside the env through an
  :class:`~sb3_coolman.envs.opponents.Opponent`.
- Observation: (13, 13, 9) float32 in [0, 2], channels last, MAgent's ``minimap_mode=True`` layout: 0 walls,
  1 own-team presence, 2 own-team hp, 3 own-team minimap, 4 enemy presence, 5 enemy hp, 6 enemy minimap, then
  ``POSITION_CHANNELS = (7, 8)``: the agent's own x / map_size and y / map_size, constant over the view. View row is
  y, view column is x, the agent is at the centre (6, 6). A live agent's observation is never all zero (its own
  presence channel is 1 at the centre). 21 discrete actions (see ``opponents.MOVE_OFFSETS``/``ATTACK_OFFSETS``).
- Map: ``map_size x map_size`` with a wall border; the learners start on random free cells of the left half of the
  playable area (x in ``[1, (map_size - 2) // 2]``), the opponents on the right half (mirrored; the middle column of an
  odd-width area belongs to nobody).
- Rewards (Table 2): step 0, kill 5 (paid once, by the engine's ``kill_reward``; no extra kill rule), dead -0.01,
  attack -0.02. ``attack_opponent_reward`` (not given by the paper) defaults to MAgent's battle value 0.2: the
  paper only changes the four values of its Table 2, so the rest of MAgent's battle configuration is kept. All five
  are overridable through ``**reward_args``. The engine pays the killing blow ``kill_reward + attack_penalty``
  (without ``attack_opponent_reward``): 4.98 by default; an attack that hits without killing pays 0.18. A unit that
  dies on a step gets only ``dead_penalty`` plus that step's ``attack_opponent_reward``: the engine drops its step
  reward, its attack penalty and a kill it made on that step, so a killing blow by a unit killed on the same step is
  never paid (12 of 303 kills in 400 steps of scripted 8 v 8 with respawn); a kill is paid at most once.
- ``respawn=True`` (training, as the paper): a unit that dies is replaced at once by a fresh one (full hp) in the
  same slot, on a random free cell of its team's half (anywhere free if the half is full). The slot is not
  terminated: its reward that step carries the dead penalty, its observation is the new unit's, and
  ``info["died"] = True``. Episodes end at ``max_cycles`` (truncated).
- ``respawn=False`` (evaluation): dead agents are terminated and leave ``env.agents``; on the death step they return
  their last observation (the engine's view after the step: the battle around their last cell, without themselves).
  The episode ends when a team is wiped out (terminated) or at ``max_cycles`` (truncated).
- ``infos[agent]`` has ``"alive"`` (bool) and ``"died"`` (bool: the agent died this step) every step (``reset()``'s
  infos are empty: SuperSuit merges an auto-reset's infos into the last step's, which they would overwrite); at the
  episode's last step every returned agent's info has ``"battle"`` (:meth:`BattleEnv.battle_stats`).
- Winner: with ``respawn=False`` the team with survivors when the other is wiped out; at ``max_cycles`` the team with
  more survivors; equal is a draw. With ``respawn=True`` nobody is ever wiped out and both teams always have all
  their units, so the team that killed more wins (``hits`` vs ``expired``); equal is a draw.
- Seeding: all randomness (placement, respawn cells, the opponent's generator, the engine's seed) comes from
  generators made at ``reset(seed=...)`` (or at the first reset, from the constructor's ``seed``; ``None`` draws fresh
  entropy), never in ``__init__``, so cloudpickled copies do not share streams. The same seed and the same learner
  actions give the same trajectory.
"""

import inspect
import math
from typing import Any, Dict, List, Optional, Tuple

import magent2
import numpy as np
from gymnasium import spaces
from gymnasium.utils import EzPickle
from pettingzoo.utils.env import ParallelEnv

from sb3_coolman.envs.opponents import N_ACTIONS, NOOP_ACTION, Opponent, OpponentInputs, OpponentSpec, make_opponent

#: Side of an agent's square view (view range 6).
VIEW_SIZE = 13
#: Channels of the engine's view (the paper's 7 channels).
N_VIEW_CHANNELS = 7
#: Channels of the observation holding the agent's own (x / map_size, y / map_size).
POSITION_CHANNELS = (7, 8)
#: Observation shape.
OBSERVATION_SHAPE = (VIEW_SIZE, VIEW_SIZE, N_VIEW_CHANNELS + len(POSITION_CHANNELS))
#: Table 2 rewards; ``attack_opponent_reward`` is MAgent's battle value (the paper does not give one).
DEFAULT_REWARD_ARGS = dict(
    step_reward=0.0,
    kill_reward=5.0,
    dead_penalty=-0.01,
    attack_penalty=-0.02,
    attack_opponent_reward=0.2,
)
# one observation cell as a record: the 7 view channels (28 bytes) then the 2 position channels (8 bytes)
_VIEW_BYTES = np.dtype((np.void, 4 * N_VIEW_CHANNELS))
_POSITION_BYTES = np.dtype((np.void, 4 * len(POSITION_CHANNELS)))
_CELL_RECORD = np.dtype(
    {"names": ["view", "position"], "formats": [_VIEW_BYTES, _POSITION_BYTES], "offsets": [0, _VIEW_BYTES.itemsize]}
)
LEARNER_TEAM = "red"
StepReturn = Tuple[Dict[str, np.ndarray], Dict[str, float], Dict[str, bool], Dict[str, bool], Dict[str, Dict[str, Any]]]
OPPONENT_TEAM = "blue"


def positions_from_observations(observations: Any, map_size: Optional[int] = None) -> Any:
    """
    Read agents' map positions from their observations' position channels.

    Works on numpy arrays and torch tensors. A dead slot's all-zero observation gives (0, 0), which is a wall cell,
    never a live agent's position.

    Shapes:
        - observations: (..., 13, 13, 9) channels last
        - return: (..., 2), (x, y)

    :param observations: observations as :class:`BattleEnv` returns them.
    :param map_size: if given, return cells (``round(value * map_size)``, integer dtype); else the raw channel
        values ``x / map_size, y / map_size`` (float).
    :return: the positions.
    """
    centre = VIEW_SIZE // 2
    first, last = POSITION_CHANNELS[0], POSITION_CHANNELS[-1] + 1
    # (..., 13, 13, 9) -> (..., 2): the position channels are constant over the view, read the centre cell
    positions = observations[..., centre, centre, first:last]
    if map_size is None:
        return positions
    cells = positions * map_size
    if isinstance(cells, np.ndarray):
        return np.rint(cells).astype(np.int64)
    return cells.round().long()


def side_capacity(map_size: int) -> int:
    """
    Number of cells of one team's half of the map.

    :param map_size: side of the square map, walls included.
    :return: ``((map_size - 2) // 2) * (map_size - 2)``.
    """
    return max(map_size - 2, 0) // 2 * max(map_size - 2, 0)


def min_map_size(n_agents: int, n_opponents: int) -> int:
    """
    The smallest map whose halves hold both teams.

    :param n_agents: learner team size.
    :param n_opponents: opponent team size.
    :return: the smallest ``map_size`` with ``side_capacity(map_size) >= max(n_agents, n_opponents)``.
    """
    needed = max(n_agents, n_opponents)
    map_size = max(4, math.isqrt(2 * needed) + 2)
    while side_capacity(map_size) < needed:
        map_size += 1
    while map_size > 4 and side_capacity(map_size - 1) >= needed:
        map_size -= 1
    return map_size


def make_battle_config(map_size: int, **reward_args: float) -> "magent2.gridworld.Config":
    """
    The engine configuration of the battle, as ``magent2.environments.battle.get_config`` builds it (hp 10, speed 2,
    view range 6, attack range 1.5, damage 2, step recover 0.1, minimap on), with the given rewards.

    :param map_size: side of the square map.
    :param reward_args: ``step_reward``, ``kill_reward``, ``dead_penalty``, ``attack_penalty``,
        ``attack_opponent_reward``.
    :return: the config.
    """
    gw = magent2.gridworld
    cfg = gw.Config()
    cfg.set({"map_width": map_size, "map_height": map_size})
    cfg.set({"minimap_mode": True})
    cfg.set({"embedding_size": 10})
    options = {
        "width": 1,
        "length": 1,
        "hp": 10,
        "speed": 2,
        "view_range": gw.CircleRange(6),
        "attack_range": gw.CircleRange(1.5),
        "damage": 2,
        # the engine pays the kill reward itself; no reward rule for kills (that would pay it twice)
        "kill_reward": reward_args["kill_reward"],
        "step_recover": 0.1,
        "step_reward": reward_args["step_reward"],
        "dead_penalty": reward_args["dead_penalty"],
        "attack_penalty": reward_args["attack_penalty"],
    }
    small = cfg.register_agent_type("small", options)
    red_group = cfg.add_group(small)
    blue_group = cfg.add_group(small)
    red = gw.AgentSymbol(red_group, index="any")
    blue = gw.AgentSymbol(blue_group, index="any")
    cfg.add_reward_rule(gw.Event(red, "attack", blue), receiver=red, value=reward_args["attack_opponent_reward"])
    cfg.add_reward_rule(gw.Event(blue, "attack", red), receiver=blue, value=reward_args["attack_opponent_reward"])
    return cfg


def _check_positive_int(name: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}.")
    return int(value)


class BattleEnv(ParallelEnv, EzPickle):
    """
    The CooLMAN battle (paper Table 2): ``n_agents`` learners (``red_*``) against ``n_opponents`` units driven by
    ``opponent``, on MAgent2's GridWorld engine. See the module docstring for observations, rewards, respawn,
    infos and seeding.

    :param n_agents: learner team size (Table 2: 8).
    :param n_opponents: opponent team size (Table 2: 8).
    :param map_size: side of the square map, walls included (Table 1: 12 for 8 agents). Too small a map gets a
        ``ValueError`` naming the smallest that fits.
    :param max_cycles: steps per episode (the paper: 500).
    :param opponent: ``"random"``, ``"scripted"``, ``"dqn"``, a path to a saved SB3 model, an SB3 model/policy, or an
        :class:`~sb3_coolman.envs.opponents.Opponent` (see :func:`~sb3_coolman.envs.opponents.make_opponent`).
    :param respawn: replace dead units at once (training) instead of terminating them (evaluation).
    :param seed: seed used at the first ``reset()`` that is not given one.
    :param render_mode: ``None`` or ``"rgb_array"`` (frames (H, W, 3) uint8 from magent2's renderer).
    :param reward_args: overrides of ``step_reward``, ``kill_reward``, ``dead_penalty``, ``attack_penalty``,
        ``attack_opponent_reward`` (defaults: ``DEFAULT_REWARD_ARGS``).
    """

    metadata = {"render_modes": ["rgb_array"], "name": "coolman_battle_v0", "render_fps": 5, "is_parallelizable": True}

    def __init__(
        self,
        n_agents: int = 8,
        n_opponents: int = 8,
        map_size: int = 12,
        max_cycles: int = 500,
        opponent: OpponentSpec = "random",
        respawn: bool = True,
        seed: Optional[int] = None,
        render_mode: Optional[str] = None,
        **reward_args: float,
    ) -> None:
        # CooLMAN: cloudpickle copies (SuperSuit's concat_vec_envs) rebuild the env from these arguments
        EzPickle.__init__(
            self,
            n_agents=n_agents,
            n_opponents=n_opponents,
            map_size=map_size,
            max_cycles=max_cycles,
            opponent=opponent,
            respawn=respawn,
            seed=seed,
            render_mode=render_mode,
            **reward_args,
        )
        self.n_agents = _check_positive_int("n_agents", n_agents)
        self.n_opponents = _check_positive_int("n_opponents", n_opponents)
        self.max_cycles = _check_positive_int("max_cycles", max_cycles)
        if isinstance(map_size, bool) or not isinstance(map_size, (int, np.integer)):
            raise ValueError(f"map_size must be an integer, got {map_size!r}.")
        smallest = min_map_size(self.n_agents, self.n_opponents)
        if map_size < smallest:
            raise ValueError(
                f"A {map_size} x {map_size} map cannot hold {self.n_agents} v {self.n_opponents}: each team starts on its "
                f"half of the playable area ({side_capacity(map_size)} cells). Use map_size >= {smallest}."
            )
        self.map_size = int(map_size)
        if not isinstance(respawn, (bool, np.bool_)):
            raise ValueError(f"respawn must be True or False, got {respawn!r}.")
        self.respawn = bool(respawn)
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer))):
            raise ValueError(f"seed must be an integer or None, got {seed!r}.")
        self._constructor_seed = None if seed is None else int(seed)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}.")
        self.render_mode = render_mode
        unknown = sorted(set(reward_args) - set(DEFAULT_REWARD_ARGS))
        if unknown:
            parameters = inspect.signature(BattleEnv.__init__).parameters
            arguments = [name for name in parameters if name not in ("self", "reward_args")]
            raise ValueError(
                f"Unknown BattleEnv arguments {unknown}; its arguments are {arguments} and the reward arguments "
                f"{sorted(DEFAULT_REWARD_ARGS)}."
            )
        self.reward_args = dict(DEFAULT_REWARD_ARGS)
        for key, value in reward_args.items():
            if isinstance(value, bool) or not isinstance(value, (int, float, np.number)) or not np.isfinite(value):
                raise ValueError(f"{key} must be a finite number, got {value!r}.")
            self.reward_args[key] = float(value)

        self._engine = magent2.GridWorld(make_battle_config(self.map_size, **self.reward_args), map_size=self.map_size)
        self._red_handle, self._blue_handle = self._engine.get_handles()

        self.possible_agents = [f"{LEARNER_TEAM}_{i}" for i in range(self.n_agents)]
        self.agents: List[str] = []
        self._slot_of_agent = {agent: slot for slot, agent in enumerate(self.possible_agents)}
        self.observation_spaces = {
            agent: spaces.Box(low=0.0, high=2.0, shape=OBSERVATION_SHAPE, dtype=np.float32) for agent in self.possible_agents
        }
        self.action_spaces = {agent: spaces.Discrete(N_ACTIONS) for agent in self.possible_agents}
        opponent_observation_space = spaces.Box(low=0.0, high=2.0, shape=OBSERVATION_SHAPE, dtype=np.float32)
        self.opponent: Opponent = make_opponent(opponent, opponent_observation_space, spaces.Discrete(N_ACTIONS))

        # playable x range of each half (walls at 0 and map_size - 1)
        half_width = (self.map_size - 2) // 2
        self._side_x = {LEARNER_TEAM: (1, half_width), OPPONENT_TEAM: (self.map_size - 1 - half_width, self.map_size - 2)}

        self._placement_rng: Optional[np.random.Generator] = None
        self._opponent_rng: Optional[np.random.Generator] = None
        self._engine_rng: Optional[np.random.Generator] = None
        self._renderer = None
        self.frames = 0
        # engine order -> learner slot of each live red unit, and the engine ids (fixed-slot <-> engine-id map)
        self._red_slots = np.zeros(0, dtype=np.int64)
        self._red_ids = np.zeros(0, dtype=np.int64)
        self._hits = 0
        self._expired = 0
        self._team_reward = 0.0
        self._last_battle: Optional[Dict[str, Any]] = None
        self._given_opponent_actions: Optional[np.ndarray] = None

    # ------------------------------------------------------------------ spaces
    def observation_space(self, agent: str) -> spaces.Space:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Space:
        return self.action_spaces[agent]

    # ------------------------------------------------------------------ seeding
    def _seed(self, seed: Optional[int]) -> None:
        """Make the env's generators from ``seed`` (``None``: fresh entropy)."""
        placement_seq, opponent_seq, engine_seq = np.random.SeedSequence(seed).spawn(3)
        self._placement_rng = np.random.default_rng(placement_seq)
        self._opponent_rng = np.random.default_rng(opponent_seq)
        self._engine_rng = np.random.default_rng(engine_seq)

    # ------------------------------------------------------------------ engine helpers
    def _team_observations(self, handle: Any) -> np.ndarray:
        """
        Shapes:
            - return: (n_units_in_engine, 13, 13, 9) float32, engine order
        """
        view, features = self._engine.get_observation(handle)
        n_units = view.shape[0]
        observations = np.empty((n_units, *OBSERVATION_SHAPE), dtype=np.float32)
        # Copy whole cells, not single floats (about 2x faster than observations[..., :7] = view): view each
        # (13, 13, 9) observation as 169 records of 36 bytes, 28 for the 7 view channels and 8 for the 2 positions.
        records = observations.view(_CELL_RECORD).reshape(n_units, VIEW_SIZE, VIEW_SIZE)
        # (n, 13, 13, 7) float32 -> (n, 13, 13) records of 28 bytes
        records["view"] = view.view(_VIEW_BYTES).reshape(n_units, VIEW_SIZE, VIEW_SIZE)
        # (n, 34) -> (n, 2) the engine's last two features are the position -> (n, 1, 1) records of 8 bytes, tiled
        positions = np.ascontiguousarray(features[:, -len(POSITION_CHANNELS) :])
        records["position"] = positions.view(_POSITION_BYTES).reshape(n_units, 1, 1)
        return observations

    def _occupancy(self) -> np.ndarray:
        """(map_size, map_size) bool, indexed [x, y]: walls and all units."""
        occupied = np.zeros((self.map_size, self.map_size), dtype=bool)
        occupied[[0, -1], :] = True
        occupied[:, [0, -1]] = True
        for handle in (self._red_handle, self._blue_handle):
            positions = self._engine.get_pos(handle)
            occupied[positions[:, 0], positions[:, 1]] = True
        return occupied

    def _free_cells(self, team: str, n_cells: int, occupied: np.ndarray) -> np.ndarray:
        """
        Pick ``n_cells`` distinct free cells, preferring the team's half, and mark them occupied.

        Shapes:
            - return: (n_cells, 2) int, (x, y)
        """
        x_low, x_high = self._side_x[team]
        side = np.zeros_like(occupied)
        side[x_low : x_high + 1, 1:-1] = True
        chosen = []
        for region in (side & ~occupied, ~occupied):
            candidates = np.argwhere(region)
            n_missing = n_cells - len(chosen)
            if n_missing <= 0:
                break
            take = self._placement_rng.choice(len(candidates), size=min(n_missing, len(candidates)), replace=False)
            for cell in candidates[np.sort(take)]:
                occupied[cell[0], cell[1]] = True
                chosen.append(cell)
        if len(chosen) < n_cells:  # cannot happen: a unit only respawns where one died
            raise RuntimeError(f"No free cell left for {n_cells - len(chosen)} {team} units.")
        return np.asarray(chosen, dtype=np.int64).reshape(n_cells, 2)

    def _add_units(self, handle: Any, cells: np.ndarray) -> np.ndarray:
        """Add units on ``cells`` and return their new engine ids, in the order of ``cells``."""
        old_ids = set(self._engine.get_agent_id(handle).tolist())
        self._engine.add_agents(handle, method="custom", pos=[[int(x), int(y), 0] for x, y in cells])
        ids = self._engine.get_agent_id(handle)
        positions = self._engine.get_pos(handle)
        new_id_of_cell = {(int(x), int(y)): int(i) for i, (x, y) in zip(ids, positions) if int(i) not in old_ids}
        if len(new_id_of_cell) != len(cells):
            # the engine silently adds nothing on an occupied cell
            raise RuntimeError(f"The engine added {len(new_id_of_cell)} of {len(cells)} units.")
        return np.array([new_id_of_cell[(int(x), int(y))] for x, y in cells], dtype=np.int64)

    def _sync_red_slots(self, slot_of_id: Dict[int, int]) -> None:
        """Recompute the engine order -> slot map from the engine's current red ids."""
        self._red_ids = self._engine.get_agent_id(self._red_handle).astype(np.int64)
        self._red_slots = np.array([slot_of_id[int(i)] for i in self._red_ids], dtype=np.int64)

    # ------------------------------------------------------------------ PettingZoo API
    def reset(
        self, seed: Optional[int] = None, options: Optional[Dict[str, Any]] = None
    ) -> Tuple[Dict[str, np.ndarray], Dict[str, Dict[str, Any]]]:
        """
        Start an episode.

        :param seed: re-make the env's generators from this seed (``None``: continue the streams; at the first reset,
            use the constructor's seed).
        :param options: unused.
        :return: observations and infos of all learners.
        """
        if seed is not None:
            self._seed(int(seed))
        elif self._placement_rng is None:
            self._seed(self._constructor_seed)
        self._engine.reset()
        self._engine.set_seed(int(self._engine_rng.integers(2**31 - 1)))
        self.frames = 0
        self._hits = 0
        self._expired = 0
        self._team_reward = 0.0
        self._last_battle = None
        self._given_opponent_actions = None
        occupied = self._occupancy()
        red_cells = self._free_cells(LEARNER_TEAM, self.n_agents, occupied)
        blue_cells = self._free_cells(OPPONENT_TEAM, self.n_opponents, occupied)
        red_ids = self._add_units(self._red_handle, red_cells)
        self._add_units(self._blue_handle, blue_cells)
        self._sync_red_slots({int(engine_id): slot for slot, engine_id in enumerate(red_ids)})
        self.agents = self.possible_agents[:]
        self.opponent.reset(self._opponent_rng, self.map_size)
        red_observations = self._team_observations(self._red_handle)
        observations = {self.possible_agents[slot]: red_observations[k] for k, slot in enumerate(self._red_slots)}
        # empty on purpose: SuperSuit merges an auto-reset's infos into the last step's infos, so keys here would
        # overwrite that step's "alive"/"died"
        infos: Dict[str, Dict[str, Any]] = {agent: {} for agent in self.agents}
        return observations, infos

    def opponent_inputs(self) -> OpponentInputs:
        """
        What the opponent team sees now, before the next :meth:`step` (fields computed on first access: the engine
        only builds what the opponent reads).

        :return: the opponent team's inputs.
        """
        if not self.agents:
            raise RuntimeError("opponent_inputs() needs a battle in progress: call reset() first.")
        engine, blue = self._engine, self._blue_handle
        return OpponentInputs(
            engine.get_num(blue),
            observations=lambda: self._team_observations(blue),
            positions=lambda: engine.get_pos(blue).astype(np.int64),
            enemy_positions=lambda: engine.get_pos(self._red_handle).astype(np.int64),
        )

    def set_opponent_actions(self, actions: np.ndarray) -> None:
        """
        Give the opponent team's actions for the next :meth:`step` instead of asking :attr:`opponent` (a vec env
        computes them for all its copies in one batch, see :meth:`Opponent.act_batch`); checked like the opponent's
        own, used once, dropped by :meth:`reset`.

        :param actions: (live opponent units,) ints in ``[0, 21)``, in the order of :meth:`opponent_inputs`.
        """
        self._given_opponent_actions = np.asarray(actions)

    def _opponent_actions(self) -> np.ndarray:
        n_blue = self._engine.get_num(self._blue_handle)
        given, self._given_opponent_actions = self._given_opponent_actions, None
        actions = np.asarray(self.opponent.act(self.opponent_inputs())) if given is None else given
        source = f"{self.opponent!r}.act returned" if given is None else "set_opponent_actions got"
        if actions.shape != (n_blue,) or not np.issubdtype(actions.dtype, np.integer):
            raise ValueError(f"{source} {actions.dtype} actions of shape {actions.shape}, expected ({n_blue},) integers.")
        if len(actions) and (actions.min() < 0 or actions.max() >= N_ACTIONS):
            raise ValueError(f"{source} actions outside [0, {N_ACTIONS}): {actions}.")
        return np.ascontiguousarray(actions, dtype=np.int32)

    def _learner_actions(self, actions: Dict[str, Any]) -> np.ndarray:
        """Engine-order int32 actions; live agents without an action stay put."""
        slot_actions = np.full(self.n_agents, NOOP_ACTION, dtype=np.int64)
        for agent, action in actions.items():
            slot = self._slot_of_agent.get(agent)
            if slot is None:
                last = self.possible_agents[-1]
                raise ValueError(f"Unknown agent {agent!r}: the learners are {LEARNER_TEAM}_0 .. {last}.")
            try:
                value = int(action)
            except (TypeError, ValueError):
                raise ValueError(f"The action of {agent} must be an integer in [0, {N_ACTIONS}), got {action!r}.") from None
            if not 0 <= value < N_ACTIONS or value != action:
                raise ValueError(f"The action of {agent} must be an integer in [0, {N_ACTIONS}), got {action!r}.")
            slot_actions[slot] = value
        # (n_agents,) slot order -> (n_live,) engine order
        return np.ascontiguousarray(slot_actions[self._red_slots], dtype=np.int32)

    def step(self, actions: Dict[str, Any]) -> StepReturn:
        """
        Step both teams: the learners with ``actions``, the opponent team with its own controller.

        :param actions: an action in ``[0, 21)`` per live learner (a missing one means "stay"; actions of dead
            agents are ignored).
        :return: observations, rewards, terminations, truncations, infos of the agents that were live before the step.
        """
        if not self.agents:
            raise RuntimeError("step() called on a finished episode: call reset() first.")
        engine = self._engine
        live_agents = self.agents
        engine.set_action(self._red_handle, self._learner_actions(actions))
        engine.set_action(self._blue_handle, self._opponent_actions())
        engine.step()
        self.frames += 1

        red_alive = engine.get_alive(self._red_handle)
        blue_alive = engine.get_alive(self._blue_handle)
        red_rewards = engine.get_reward(self._red_handle)  # before clear_dead, which resets the engine's rewards
        n_red_dead = int((~red_alive).sum())
        n_blue_dead = int((~blue_alive).sum())
        self._expired += n_red_dead
        self._hits += n_blue_dead
        self._team_reward += float(red_rewards.sum(dtype=np.float64))
        slots_before = self._red_slots
        died_slots = set(slots_before[~red_alive].tolist())
        if not self.respawn:
            # the dying agents' last observations, before the engine removes them
            red_observations = self._team_observations(self._red_handle)
        engine.clear_dead()

        if self.respawn:
            if n_red_dead or n_blue_dead:
                occupied = self._occupancy()
                slot_of_id = {int(i): int(s) for i, s in zip(self._red_ids[red_alive], slots_before[red_alive])}
                if n_red_dead:
                    new_ids = self._add_units(self._red_handle, self._free_cells(LEARNER_TEAM, n_red_dead, occupied))
                    slot_of_id.update({int(i): int(s) for i, s in zip(new_ids, slots_before[~red_alive])})
                if n_blue_dead:
                    self._add_units(self._blue_handle, self._free_cells(OPPONENT_TEAM, n_blue_dead, occupied))
                self._sync_red_slots(slot_of_id)
            red_observations = self._team_observations(self._red_handle)
            observed_slots = self._red_slots
        else:
            observed_slots = slots_before
            if n_red_dead:
                self._sync_red_slots({int(i): int(s) for i, s in zip(self._red_ids[red_alive], slots_before[red_alive])})

        n_red = len(self._red_slots)
        n_blue = engine.get_num(self._blue_handle)
        team_wiped = not self.respawn and (n_red == 0 or n_blue == 0)
        truncated = self.frames >= self.max_cycles
        episode_over = team_wiped or truncated

        slot_rewards = np.zeros(self.n_agents, dtype=np.float64)
        slot_rewards[slots_before] = red_rewards
        index_of_slot = {int(slot): k for k, slot in enumerate(observed_slots)}
        observations, rewards, terminations, truncations, infos = {}, {}, {}, {}, {}
        battle = self.battle_stats(n_red, n_blue) if episode_over else None
        for agent in live_agents:
            slot = self._slot_of_agent[agent]
            died = slot in died_slots
            observations[agent] = red_observations[index_of_slot[slot]]
            rewards[agent] = float(slot_rewards[slot])
            terminations[agent] = team_wiped or (died and not self.respawn)
            truncations[agent] = truncated
            info = {"alive": self.respawn or not died, "died": died}
            if battle is not None:
                info["battle"] = dict(battle)
            infos[agent] = info
        if battle is not None:
            self._last_battle = battle
            self.agents = []
        elif not self.respawn and died_slots:
            self.agents = [agent for agent in live_agents if self._slot_of_agent[agent] not in died_slots]
        return observations, rewards, terminations, truncations, infos

    # ------------------------------------------------------------------ statistics
    def battle_stats(self, survivors: Optional[int] = None, opponent_survivors: Optional[int] = None) -> Dict[str, Any]:
        """
        The episode's statistics so far (the ``info["battle"]`` dict of the last step).

        :param survivors: live learners (default: now).
        :param opponent_survivors: live opponents (default: now).
        :return: ``hits`` (opponents killed), ``expired`` (learners killed), ``team_reward`` (sum of all learners'
            rewards), ``winner`` (``"red"``, ``"blue"`` or ``"draw"``, see the module docstring), ``length`` (steps),
            ``n_agents``, ``n_opponents``, ``survivors``, ``opponent_survivors``.
        """
        if survivors is None:
            survivors = len(self._red_slots)
        if opponent_survivors is None:
            opponent_survivors = self._engine.get_num(self._blue_handle)
        if self.respawn:
            red_score, blue_score = self._hits, self._expired
        else:
            red_score, blue_score = survivors, opponent_survivors
        winner = LEARNER_TEAM if red_score > blue_score else OPPONENT_TEAM if blue_score > red_score else "draw"
        return dict(
            hits=int(self._hits),
            expired=int(self._expired),
            team_reward=float(self._team_reward),
            winner=winner,
            length=int(self.frames),
            n_agents=self.n_agents,
            n_opponents=self.n_opponents,
            survivors=int(survivors),
            opponent_survivors=int(opponent_survivors),
        )

    @property
    def last_battle(self) -> Optional[Dict[str, Any]]:
        """The ``info["battle"]`` of the last finished episode (``None`` before one finishes)."""
        return self._last_battle

    @property
    def engine(self) -> "magent2.GridWorld":
        """The magent2 ``GridWorld`` under the env (read from it; changing it breaks the slot bookkeeping)."""
        return self._engine

    @property
    def handles(self) -> Tuple[Any, Any]:
        """The engine's group handles: (learners, opponents)."""
        return self._red_handle, self._blue_handle

    @property
    def n_opponents_alive(self) -> int:
        """Live opponent units."""
        return self._engine.get_num(self._blue_handle)

    def learner_positions(self) -> np.ndarray:
        """
        The engine's cells of the learners, in slot order; dead slots (``respawn=False``) get (-1, -1).

        Shapes:
            - return: (n_agents, 2) int, (x, y)
        """
        positions = np.full((self.n_agents, 2), -1, dtype=np.int64)
        positions[self._red_slots] = self._engine.get_pos(self._red_handle)
        return positions

    def opponent_positions(self) -> np.ndarray:
        """
        The engine's cells of the live opponent units, in the engine's order.

        Shapes:
            - return: (n_live_opponents, 2) int, (x, y)
        """
        return self._engine.get_pos(self._blue_handle).astype(np.int64)

    def state(self) -> np.ndarray:
        """
        Global state: walls, red presence, red hp, blue presence, blue hp.

        Shapes:
            - return: (map_size, map_size, 5) float32, indexed [x, y, channel]
        """
        state = np.zeros((self.map_size, self.map_size, 5), dtype=np.float32)
        state[[0, -1], :, 0] = 1.0
        state[:, [0, -1], 0] = 1.0
        for channel, handle in ((1, self._red_handle), (3, self._blue_handle)):
            positions = self._engine.get_pos(handle)
            if len(positions) == 0:
                continue
            view, _ = self._engine.get_observation(handle)
            state[positions[:, 0], positions[:, 1], channel] = 1.0
            # the own-hp channel at the centre of each unit's view is its hp / max hp
            state[positions[:, 0], positions[:, 1], channel + 1] = view[:, VIEW_SIZE // 2, VIEW_SIZE // 2, 2]
        return state

    # ------------------------------------------------------------------ rendering
    def render(self) -> Optional[np.ndarray]:
        """
        :return: with ``render_mode="rgb_array"`` the current frame, (H, W, 3) uint8 (magent2's renderer, 8 pixels
            per cell plus a banner); ``None`` without a render mode.
        """
        if self.render_mode is None:
            return None
        if self._renderer is None:
            import os

            os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "hide")
            from magent2 import Renderer

            self._renderer = Renderer(self._engine, self.map_size, self.render_mode)
        return self._renderer.render(self.render_mode)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __repr__(self) -> str:
        return (
            f"BattleEnv(n_agents={self.n_agents}, n_opponents={self.n_opponents}, map_size={self.map_size}, "
            f"max_cycles={self.max_cycles}, opponent={self.opponent!r}, respawn={self.respawn})"
        )
