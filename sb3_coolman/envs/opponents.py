"""
The opponent team of :class:`~sb3_coolman.envs.BattleEnv`.

The opponent ("blue") team acts inside the environment, so the learner only sees its own team. An opponent is
any object with the small :class:`Opponent` interface:

- ``reset(rng, map_size)`` at the start of every episode, with the environment's opponent random generator (a
  ``numpy.random.Generator`` made from the environment's seed, so a seeded environment gives a seeded opponent),
- ``act(inputs) -> actions``, every step, with an :class:`OpponentInputs` (the live units' views, their cells and the
  learners' cells, each computed on first access: an opponent that reads no observations does not make the engine
  compute them), returning (n_units,) integer actions in ``[0, 21)``.

``make_opponent(spec, observation_space, action_space)`` builds one from a spec:

- ``"random"``: uniform random actions (:class:`RandomOpponent`);
- ``"scripted"``: every unit attacks its nearest enemy when it is in attack range, else moves toward it
  (:class:`ScriptedOpponent`; ties broken with the seeded generator, so deterministic given the seed);
- ``"dqn"``: the project's frozen DQN checkpoint (the paper's "pre-trained DQN" enemy,
  :func:`sb3_coolman.envs.dqn_opponent.make_dqn_opponent`);
- ``"coolman"``: the shipped CoolMAN actor (:func:`sb3_coolman.pretrained.make_coolman_opponent`;
  ``make_opponent("coolman", name="coolman-battle-14v14")`` picks the 14-agent one);
- a path to a model saved by Stable-Baselines3 (``model.save(path)``), or a loaded SB3 model or policy
  (:class:`PolicyOpponent`; its spaces must match the environment's);
- any :class:`Opponent` instance;
- any name added with :func:`register_opponent`.

This module defines the interface and the opponents that need nothing else; ``sb3_coolman.envs`` registers the others
(``"dqn"``, ``"coolman"``, the ladder's tactics, ``"league"``) by reference when it is imported, which importing this
module does first.

Engine action table (measured on magent2 0.3.4's battle agent, speed 2, attack range 1.5; checked in the tests):
actions 0-12 are moves by ``MOVE_OFFSETS[a]`` = (dx, dy) (action 6 is "stay"), actions 13-20 attack the neighbour
cell at ``ATTACK_OFFSETS[a - 13]``.
"""

import importlib
import inspect
import os
from abc import ABC, abstractmethod
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Sequence, Union

import numpy as np
from gymnasium import spaces

#: Number of discrete actions of a battle unit.
N_ACTIONS = 21
#: The "stay" action (a move by (0, 0)).
NOOP_ACTION = 6
#: First attack action.
ATTACK_ACTION_BASE = 13
#: (dx, dy) of the move actions 0 .. 12.
MOVE_OFFSETS = np.array(
    [(0, -2), (-1, -1), (0, -1), (1, -1), (-2, 0), (-1, 0), (0, 0), (1, 0), (2, 0), (-1, 1), (0, 1), (1, 1), (0, 2)],
    dtype=np.int64,
)
#: (dx, dy) of the attacked cell for the attack actions 13 .. 20.
ATTACK_OFFSETS = np.array([(-1, -1), (0, -1), (1, -1), (-1, 0), (1, 0), (-1, 1), (0, 1), (1, 1)], dtype=np.int64)

# (dx + 1, dy + 1) -> attack action, -1 where (dx, dy) is not a neighbour
_ATTACK_ACTION_OF_OFFSET = np.full((3, 3), -1, dtype=np.int64)
for _index, (_dx, _dy) in enumerate(ATTACK_OFFSETS):
    _ATTACK_ACTION_OF_OFFSET[_dx + 1, _dy + 1] = ATTACK_ACTION_BASE + _index


class OpponentInputs:
    """
    What the opponent team can see at one step; each field is computed on first access, then cached.

    Shapes:
        - observations: (n_units, 13, 13, 9) float32, the units' own views (the learner's layout, channels last)
        - positions: (n_units, 2) int, the engine's (x, y) cells, same order as ``observations``
        - enemy_positions: (n_enemies, 2) int, (x, y) cells of the live learners (the nearest enemy is often outside
          the 13 x 13 view)

    :param n_units: number of live opponent units.
    :param observations: the observations, or a callable returning them.
    :param positions: the units' cells, or a callable returning them.
    :param enemy_positions: the learners' cells, or a callable returning them.
    """

    def __init__(
        self,
        n_units: int,
        observations: Union[np.ndarray, Callable[[], np.ndarray]],
        positions: Union[np.ndarray, Callable[[], np.ndarray]],
        enemy_positions: Union[np.ndarray, Callable[[], np.ndarray]],
    ) -> None:
        self.n_units = int(n_units)
        self._sources = {"observations": observations, "positions": positions, "enemy_positions": enemy_positions}
        self._values: Dict[str, np.ndarray] = {}

    def _get(self, name: str) -> np.ndarray:
        if name not in self._values:
            source = self._sources[name]
            self._values[name] = source() if callable(source) else np.asarray(source)
        return self._values[name]

    @property
    def observations(self) -> np.ndarray:
        return self._get("observations")

    @property
    def positions(self) -> np.ndarray:
        return self._get("positions")

    @property
    def enemy_positions(self) -> np.ndarray:
        return self._get("enemy_positions")

    @classmethod
    def from_arrays(cls, observations: np.ndarray, positions: np.ndarray, enemy_positions: np.ndarray) -> "OpponentInputs":
        """
        Inputs from ready arrays (tests, manual use).

        :param observations: (n, 13, 13, 9).
        :param positions: (n, 2).
        :param enemy_positions: (m, 2).
        :return: the inputs.
        """
        return cls(len(positions), observations, positions, enemy_positions)


class Opponent(ABC):
    """
    The interface of the opponent team's controller (see the module docstring).

    Subclasses implement :meth:`act`; :meth:`reset` stores the generator and the map size, and
    :meth:`check_spaces` (called once by the environment) may refuse spaces the opponent cannot handle.
    """

    def __init__(self) -> None:
        self.rng = np.random.default_rng()
        self.map_size: Optional[int] = None

    def check_spaces(self, observation_space: spaces.Space, action_space: spaces.Space) -> None:
        """
        Called once by the environment with the opponent units' spaces; raise ``ValueError`` if they do not fit.

        :param observation_space: one opponent unit's observation space.
        :param action_space: one opponent unit's action space.
        """
        return None

    def reset(self, rng: np.random.Generator, map_size: int) -> None:
        """
        Called at the start of every episode.

        :param rng: the environment's opponent generator (seeded with the environment); use it for all randomness.
        :param map_size: side of the square map, walls included.
        """
        self.rng = rng
        self.map_size = map_size

    @abstractmethod
    def act(self, inputs: OpponentInputs) -> np.ndarray:
        """
        Choose the actions of the live opponent units.

        Shapes:
            - return: (inputs.n_units,) int in ``[0, 21)``

        :param inputs: the team's observations and the engine's positions of both teams (see :class:`OpponentInputs`).
        :return: one action per unit, in the order of ``inputs.positions``/``inputs.observations``.
        """

    @classmethod
    def act_batch(cls, opponents: Sequence["Opponent"], inputs: Sequence[OpponentInputs]) -> List[np.ndarray]:
        """
        The actions of several teams of this class at once, one per battle (a vec env's copies). Subclasses whose
        teams share a network override it to run one forward pass for all (see ``DQNOpponent``); the default asks
        each opponent in turn, exactly as :meth:`act`.

        :param opponents: the teams' opponents, all instances of ``cls``.
        :param inputs: each team's inputs.
        :return: each team's actions, as :meth:`act` returns them.
        """
        return [opponent.act(team_inputs) for opponent, team_inputs in zip(opponents, inputs)]

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


class RandomOpponent(Opponent):
    """Uniformly random actions, drawn from the environment's seeded opponent generator."""

    def act(self, inputs: OpponentInputs) -> np.ndarray:
        # reads no observation: the engine never computes the opponent team's views for this opponent
        return self.rng.integers(0, N_ACTIONS, size=inputs.n_units)


class GridTacticOpponent(Opponent):
    """
    A scripted team that plays from the engine's positions alone (no observation is computed for it): subclasses
    implement :meth:`tactic`; a step without live units or without enemies is a no-op for everyone.
    """

    def act(self, inputs: OpponentInputs) -> np.ndarray:
        if inputs.n_units == 0 or len(inputs.enemy_positions) == 0:
            return np.full(inputs.n_units, NOOP_ACTION, dtype=np.int64)
        positions = np.asarray(inputs.positions, dtype=np.int64)
        return self.tactic(positions, np.asarray(inputs.enemy_positions, dtype=np.int64))

    @abstractmethod
    def tactic(self, positions: np.ndarray, enemy_positions: np.ndarray) -> np.ndarray:
        """
        Shapes:
            - positions: (n_units, 2) int, at least one; enemy_positions: (n_enemies, 2) int, at least one
            - return: (n_units,) actions

        :param positions: the team's cells.
        :param enemy_positions: the learners' cells.
        :return: one action per unit.
        """


class ScriptedOpponent(GridTacticOpponent):
    """
    A hand-written team: each unit attacks its nearest enemy (Euclidean distance on the grid, from the engine's
    positions, so enemies outside the view count) when that enemy is a neighbour, else takes the move that brings
    it closest to that enemy among the moves onto free cells (staying put when none helps).

    Ties (equally near enemies, equally good moves) are broken with the seeded generator, so the team is
    deterministic given the environment's seed, and not trivially predictable across seeds.
    """

    def tactic(self, positions: np.ndarray, enemy_positions: np.ndarray) -> np.ndarray:
        nearest = nearest_index(positions, enemy_positions, self.rng)
        return attack_or_approach(positions, enemy_positions[nearest], enemy_positions, self.map_size, self.rng)


def nearest_index(points: np.ndarray, candidates: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """
    Index of the nearest candidate of every point (Euclidean on the grid; exact ties broken with ``rng``).

    Shapes:
        - points: (n, 2) int; candidates: (m, 2) int; output: (n,)
    """
    # (n, 1, 2) - (1, m, 2) -> (n, m): squared distances; integers, so a jitter below 1 only breaks exact ties
    squared = ((candidates[None, :, :] - points[:, None, :]) ** 2).sum(axis=-1).astype(np.float64)
    return np.argmin(squared + 0.5 * rng.random(squared.shape), axis=1)


def attack_or_approach(
    positions: np.ndarray,
    targets: np.ndarray,
    enemy_positions: np.ndarray,
    map_size: Optional[int],
    rng: np.random.Generator,
    attack: Optional[np.ndarray] = None,
) -> np.ndarray:
    """
    Each unit attacks its target cell when it is a neighbour, else takes the move onto a free cell that brings it
    closest to the target (staying put when none helps); ties are broken with ``rng``.

    Shapes:
        - positions, targets: (n_units, 2) int; enemy_positions: (n_enemies, 2) int
        - attack: (n_units,) bool or None: which units may attack (``None``: all)
        - output: (n_units,) actions

    :param positions: the units' cells.
    :param targets: the cell each unit goes for (an enemy's to attack it, any cell to move there).
    :param enemy_positions: the other team's cells (occupied, never moved onto).
    :param map_size: side of the map, walls included (``None``: read from the positions).
    :param rng: the opponent's generator.
    :param attack: which units attack a neighbouring target (the others only move).
    :return: the actions.
    """
    n_units = len(positions)
    actions = np.full(n_units, NOOP_ACTION, dtype=np.int64)
    target_offsets = targets - positions
    # a unit whose target is its own cell stays
    elsewhere = np.abs(target_offsets).sum(axis=1) > 0
    in_range = (np.abs(target_offsets).max(axis=1) <= 1) & elsewhere
    if attack is not None:
        in_range &= attack
    if in_range.any():
        attack_offsets = target_offsets[in_range] + 1
        actions[in_range] = _ATTACK_ACTION_OF_OFFSET[attack_offsets[:, 0], attack_offsets[:, 1]]
    movers = np.flatnonzero(~in_range & elsewhere)
    if len(movers) == 0:
        return actions
    if map_size is None:
        map_size = int(max(positions.max(), enemy_positions.max() if len(enemy_positions) else 0, targets.max())) + 2
    occupied = np.zeros((map_size, map_size), dtype=bool)
    occupied[positions[:, 0], positions[:, 1]] = True
    if len(enemy_positions):
        occupied[enemy_positions[:, 0], enemy_positions[:, 1]] = True
    # (k, 1, 2) + (1, 13, 2) -> (k, 13, 2): the cell each move would reach
    destinations = positions[movers, None, :] + MOVE_OFFSETS[None, :, :]
    inside = ((destinations >= 1) & (destinations <= map_size - 2)).all(axis=-1)
    clipped = np.clip(destinations, 0, map_size - 1)
    free = inside & ~occupied[clipped[..., 0], clipped[..., 1]]
    free[:, NOOP_ACTION] = True  # staying is always possible
    # (k, 1, 2) - (k, 13, 2): remaining offset to the target after each move
    remaining = ((targets[movers][:, None, :] - destinations) ** 2).sum(axis=-1).astype(np.float64)
    remaining[~free] = np.inf
    actions[movers] = np.argmin(remaining + 0.5 * rng.random(remaining.shape), axis=1)
    return actions


class PolicyOpponent(Opponent):
    """
    A team driven by a Stable-Baselines3 policy on each unit's own observation (parameter sharing, as the learner).

    :param policy: an SB3 ``BasePolicy`` (or a model, whose ``.policy`` is used).
    :param deterministic: greedy actions (default). With ``False``, actor-critic policies sample from their action
        distribution with the environment's seeded generator (so the team stays deterministic given the seed);
        policies without a distribution (DQN) are always greedy.
    """

    def __init__(self, policy: Any, deterministic: bool = True) -> None:
        super().__init__()
        from stable_baselines3.common.base_class import BaseAlgorithm
        from stable_baselines3.common.policies import BasePolicy

        if isinstance(policy, BaseAlgorithm):
            policy = policy.policy
        if not isinstance(policy, BasePolicy):
            raise ValueError(f"PolicyOpponent needs a Stable-Baselines3 policy or model, got {type(policy).__name__}.")
        self.policy = policy
        self.policy.set_training_mode(False)
        self.deterministic = deterministic

    def check_spaces(self, observation_space: spaces.Space, action_space: spaces.Space) -> None:
        if self.policy.observation_space != observation_space or self.policy.action_space != action_space:
            raise ValueError(
                "The opponent model does not fit the battle: it was trained on observation space "
                f"{self.policy.observation_space} and action space {self.policy.action_space}, the opponent units have "
                f"{observation_space} and {action_space}. Train the opponent on a BattleEnv (or use 'random'/'scripted')."
            )

    def act(self, inputs: OpponentInputs) -> np.ndarray:
        if inputs.n_units == 0:
            return np.zeros(0, dtype=np.int64)
        observations = inputs.observations
        if self.deterministic or not hasattr(self.policy, "get_distribution"):
            actions, _ = self.policy.predict(observations, deterministic=True)
            return np.asarray(actions, dtype=np.int64).reshape(-1)
        import torch as th

        with th.no_grad():
            obs_tensor, _ = self.policy.obs_to_tensor(observations)
            # (n, 21) action probabilities of the categorical distribution
            probs = self.policy.get_distribution(obs_tensor).distribution.probs.cpu().numpy().astype(np.float64)
        # inverse-CDF sampling with the seeded generator: (n, 21) cumulative -> (n,) actions
        cumulative = probs.cumsum(axis=1)
        draws = self.rng.random((len(probs), 1)) * cumulative[:, -1:]
        return np.minimum((cumulative < draws).sum(axis=1), probs.shape[1] - 1)

    def __repr__(self) -> str:
        return f"PolicyOpponent({type(self.policy).__name__}, deterministic={self.deterministic})"


def load_policy(path: Union[str, os.PathLike], algo: Optional[type] = None, device: str = "cpu") -> Any:
    """
    Load the policy of a model saved by Stable-Baselines3.

    :param path: the ``.zip`` written by ``model.save``.
    :param algo: the algorithm class (``DQN``, ``PPO``, ``CoolmanPPO``...); ``None`` rebuilds the policy from the class
        stored in the file, which works for any algorithm whose policy takes the standard constructor arguments.
    :param device: torch device for the policy.
    :return: the policy, in evaluation mode.
    """
    path = Path(path)
    if not path.exists() and path.with_suffix(".zip").exists():
        path = path.with_suffix(".zip")
    if not path.is_file():
        raise ValueError(f"No saved model at {path!s}: pass a file written by model.save(), or 'random'/'scripted'.")
    import zipfile

    from stable_baselines3.common.save_util import load_from_zip_file

    try:  # a zip cut short can still look like one (SB3's zip holds torch's own zips, uncompressed)
        with zipfile.ZipFile(path) as archive:
            damaged = archive.testzip() is not None or "data" not in archive.namelist()
    except (zipfile.BadZipFile, OSError, EOFError):
        damaged = True
    if damaged:
        raise ValueError(f"{path} is not a readable zip file (cut short by a full disk or an interrupted copy, or another "
                         "file): save the model again, or copy it again from where it was trained.")
    if algo is not None:
        return algo.load(path, device=device).policy
    try:
        data, params, _ = load_from_zip_file(path, device=device)
        policy = data["policy_class"](
            data["observation_space"], data["action_space"], lambda _: 0.0, **data.get("policy_kwargs", {})
        )
        policy.load_state_dict(params["policy"])
    except Exception as error:  # any failure here means "not a loadable SB3 model"
        raise ValueError(
            f"Could not load a Stable-Baselines3 policy from {path!s} ({type(error).__name__}: {error}). "
            "Pass the algorithm class: make_opponent(path, algo=DQN)."
        ) from error
    return policy.to(device)


#: Opponent name -> factory (a callable returning an :class:`Opponent`, or a ``"package.module:function"`` given to
#: :func:`register_opponent`); ``sb3_coolman.envs`` adds its opponents on import.
OPPONENT_REGISTRY: Dict[str, Union[Callable[..., Opponent], str]] = {
    "random": RandomOpponent,
    "scripted": ScriptedOpponent,
}


def _resolve_factory(name: str) -> Callable[..., Opponent]:
    """The registered factory of ``name``; a ``"module:function"`` entry is imported now."""
    factory = OPPONENT_REGISTRY[name]
    if callable(factory):
        return factory
    module_name, _, function_name = factory.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as error:
        if error.name != module_name:
            raise
        raise ValueError(f"The opponent {name!r} is registered as {factory!r}, but {module_name} does not exist.") from None
    if callable(OPPONENT_REGISTRY.get(name)):
        # importing the module registered a factory itself
        return OPPONENT_REGISTRY[name]
    if not callable(getattr(module, function_name, None)):
        raise ValueError(f"The opponent {name!r} is registered as {factory!r}, but {module_name} has no {function_name}().")
    return getattr(module, function_name)


def register_opponent(name: str, factory: Union[Callable[..., Opponent], str], overwrite: bool = False) -> None:
    """
    Make ``make_opponent(name)`` (and ``BattleEnv(opponent=name)``) build ``factory(**kwargs)``.

    :param name: the spec string.
    :param factory: a callable returning an :class:`Opponent`, or ``"package.module:function"`` naming one (imported
        at first use, so registering costs nothing; the module may also register a callable itself when imported).
    :param overwrite: replace an existing entry (``"random"``, ``"scripted"``, ``"dqn"``, ``"coolman"`` exist from the
        start).
    """
    if not isinstance(name, str) or not name:
        raise ValueError(f"An opponent name must be a non-empty string, got {name!r}.")
    if isinstance(factory, str):
        if factory.count(":") != 1 or not all(factory.partition(":")[::2]):
            raise ValueError(f"A factory given by name must read 'package.module:function', got {factory!r}.")
    elif not callable(factory):
        raise ValueError(f"The factory registered for {name!r} must be callable, got {factory!r}.")
    if name in OPPONENT_REGISTRY and not overwrite:
        raise ValueError(f"An opponent named {name!r} is already registered; pass overwrite=True to replace it.")
    OPPONENT_REGISTRY[name] = factory


OpponentSpec = Union[str, os.PathLike, Opponent, Any]


def make_opponent(
    spec: OpponentSpec,
    observation_space: Optional[spaces.Space] = None,
    action_space: Optional[spaces.Space] = None,
    **kwargs: Any,
) -> Opponent:
    """
    Build an opponent from a spec (see the module docstring) and check it against the spaces.

    :param spec: a registered name, a path to a saved SB3 model, an SB3 model or policy, or an :class:`Opponent`.
    :param observation_space: one opponent unit's observation space, to check model opponents against.
    :param action_space: one opponent unit's action space.
    :param kwargs: passed to the registered factory, or to :class:`PolicyOpponent` / :func:`load_policy`
        (``deterministic``, ``algo``) for models.
    :return: the opponent.
    """
    if isinstance(spec, Opponent):
        if kwargs:
            raise ValueError(f"Options {sorted(kwargs)} cannot apply to an already built opponent {spec!r}.")
        opponent = spec
    elif isinstance(spec, str) and spec in OPPONENT_REGISTRY:
        opponent = _resolve_factory(spec)(**kwargs)
        if not isinstance(opponent, Opponent):
            raise ValueError(f"The factory registered for {spec!r} returned {opponent!r}, not an Opponent.")
    elif isinstance(spec, (str, os.PathLike)):
        path = Path(spec)
        if not (path.is_file() or path.with_suffix(".zip").is_file()):
            if isinstance(spec, os.PathLike) or "/" in str(spec) or str(spec).endswith(".zip"):
                raise ValueError(f"No saved model at {path}: the opponent's path does not exist (check it), or use one "
                                 f"of the named opponents {sorted(OPPONENT_REGISTRY)}.")
            raise ValueError(
                f"Unknown opponent {str(spec)!r}: use one of {sorted(OPPONENT_REGISTRY)}, a path to a model saved by "
                "Stable-Baselines3, or an Opponent instance."
            )
        algo = kwargs.pop("algo", None)
        opponent = PolicyOpponent(load_policy(path, algo=algo), **kwargs)
    elif hasattr(spec, "predict") and (hasattr(spec, "policy") or hasattr(spec, "observation_space")):
        opponent = PolicyOpponent(spec, **kwargs)
    else:
        raise ValueError(
            f"Unknown opponent spec {spec!r} of type {type(spec).__name__}: use one of {sorted(OPPONENT_REGISTRY)}, a "
            "path to a saved SB3 model, an SB3 model or policy, or an Opponent instance."
        )
    _check_act_signature(opponent)
    if observation_space is not None and action_space is not None:
        opponent.check_spaces(observation_space, action_space)
    return opponent


def _check_act_signature(opponent: Opponent) -> None:
    """Refuse an ``act`` that cannot be called with one :class:`OpponentInputs` (the interface's only argument)."""
    try:
        signature = inspect.signature(opponent.act)
    except (TypeError, ValueError):  # builtins without a signature: let the call decide
        return
    try:
        signature.bind(OpponentInputs(0, None, None, None))
    except TypeError:
        raise ValueError(
            f"{type(opponent).__name__}.act{signature} cannot be called as act(inputs): an Opponent's act takes one "
            "OpponentInputs and reads inputs.observations, inputs.positions, inputs.enemy_positions, inputs.n_units."
        ) from None
