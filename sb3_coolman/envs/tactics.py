"""
Scripted battle tactics beyond "charge the nearest enemy", and an epsilon-greedy wrapper for any opponent: the styles
of the opponent ladder (:mod:`sb3_coolman.envs.ladder`).

- :class:`FocusFireOpponent` (``"focus-fire"``): the whole team goes for one enemy, the one nearest the team's centre,
  and only attacks that one: a concentrated, slow-switching attack.
- :class:`FormationOpponent` (``"formation"``): the team holds together around its centre and fights only what comes
  close; it never chases: a defensive block that a learner must attack.
- :class:`EpsilonGreedyOpponent` (``"dqn-eps0.25"``, ``"dqn-eps0.5"``): each unit acts uniformly at random with
  probability epsilon, else as the wrapped opponent; a weakened version of a team.
"""

from typing import Any, List, Sequence

import numpy as np

from sb3_coolman.envs.opponents import (
    N_ACTIONS,
    GridTacticOpponent,
    Opponent,
    OpponentInputs,
    attack_or_approach,
    nearest_index,
)


class FocusFireOpponent(GridTacticOpponent):
    """
    Every unit goes for the same enemy: the one nearest the team's centre (re-chosen every step, so the team keeps its
    target while it lives and the team stays together). A unit attacks only that enemy, never a neighbour of
    another: focus fire kills one enemy after another where the charge spreads its damage.
    """

    def tactic(self, positions: np.ndarray, enemies: np.ndarray) -> np.ndarray:
        centre = np.rint(positions.mean(axis=0, keepdims=True)).astype(np.int64)
        target = enemies[nearest_index(centre, enemies, self.rng)[0]]
        # (2,) -> (n_units, 2): the one target of every unit
        return attack_or_approach(positions, np.broadcast_to(target, positions.shape), enemies, self.map_size, self.rng)


class FormationOpponent(GridTacticOpponent):
    """
    The team keeps formation: a unit with an enemy in attack range attacks the nearest one; a unit farther than
    ``radius`` from the team's centre moves back towards it; a unit with an enemy within ``engage_range`` steps
    towards that enemy; the others hold their cell. The block never chases, so a passive learner never meets it.

    :param radius: how far (Euclidean cells) a unit may stand from the team's centre before it closes up.
    :param engage_range: how near (Euclidean cells) an enemy must come before a unit in formation steps towards it.
    """

    def __init__(self, radius: float = 2.0, engage_range: float = 3.0) -> None:
        super().__init__()
        if not (radius > 0 and engage_range > 0):
            raise ValueError(f"radius and engage_range must be positive, got {radius!r} and {engage_range!r}.")
        self.radius = float(radius)
        self.engage_range = float(engage_range)

    def tactic(self, positions: np.ndarray, enemies: np.ndarray) -> np.ndarray:
        nearest_enemy = enemies[nearest_index(positions, enemies, self.rng)]
        enemy_distance = np.sqrt(((nearest_enemy - positions) ** 2).sum(axis=1))
        centre = np.rint(positions.mean(axis=0)).astype(np.int64)
        centre_distance = np.sqrt(((positions - centre) ** 2).sum(axis=1))
        in_range = np.abs(nearest_enemy - positions).max(axis=1) <= 1
        close_up = ~in_range & (centre_distance > self.radius)
        engage = ~in_range & ~close_up & (enemy_distance <= self.engage_range)
        # (n_units, 2): where each unit goes; holders target their own cell (stay)
        targets = positions.copy()
        targets[in_range | engage] = nearest_enemy[in_range | engage]
        targets[close_up] = centre
        return attack_or_approach(positions, targets, enemies, self.map_size, self.rng, attack=in_range)

    def __repr__(self) -> str:
        return f"FormationOpponent(radius={self.radius:g}, engage_range={self.engage_range:g})"


class EpsilonGreedyOpponent(Opponent):
    """
    Each live unit takes a uniformly random action with probability ``epsilon``, else the wrapped opponent's action;
    random draws come from the environment's seeded opponent generator. Teams of the same base class still share one
    batched call (:meth:`act_batch`), so a weakened DQN team costs one forward pass per step, as the DQN team does.

    :param base: the opponent to weaken.
    :param epsilon: the probability of a random action, in [0, 1].
    """

    def __init__(self, base: Opponent, epsilon: float) -> None:
        super().__init__()
        if not isinstance(base, Opponent):
            raise ValueError(f"base must be an Opponent, got {type(base).__name__}.")
        if not 0.0 <= float(epsilon) <= 1.0:
            raise ValueError(f"epsilon must be in [0, 1], got {epsilon!r}.")
        self.base = base
        self.epsilon = float(epsilon)

    def check_spaces(self, observation_space: Any, action_space: Any) -> None:
        self.base.check_spaces(observation_space, action_space)

    def reset(self, rng: np.random.Generator, map_size: int) -> None:
        super().reset(rng, map_size)
        self.base.reset(rng, map_size)

    def _mix(self, actions: np.ndarray) -> np.ndarray:
        actions = np.asarray(actions, dtype=np.int64).copy()
        explore = self.rng.random(len(actions)) < self.epsilon
        actions[explore] = self.rng.integers(0, N_ACTIONS, size=int(explore.sum()))
        return actions

    def act(self, inputs: OpponentInputs) -> np.ndarray:
        return self._mix(self.base.act(inputs))

    @classmethod
    def act_batch(cls, opponents: Sequence["Opponent"], inputs: Sequence[OpponentInputs]) -> List[np.ndarray]:
        bases = [opponent.base for opponent in opponents]  # type: ignore[attr-defined]
        base_class = type(bases[0])
        if any(type(base) is not base_class for base in bases):
            return [opponent.act(team_inputs) for opponent, team_inputs in zip(opponents, inputs)]
        actions = base_class.act_batch(bases, inputs)
        return [opponent._mix(team_actions) for opponent, team_actions in zip(opponents, actions)]  # type: ignore

    def __repr__(self) -> str:
        return f"EpsilonGreedyOpponent({self.base!r}, epsilon={self.epsilon:g})"
