"""
Exploration schedules counted in battles (episodes of one env copy), not in env calls or in a share of the budget.

SB3's epsilon schedules run over a fraction of ``total_timesteps``, so the same model explores differently at a
200k and at a 2M budget; the DGN reference decays epsilon once per battle (``alpha *= 0.996`` at every episode,
floored at 0.01, PKU-RL/DGN ``Battle/multi_battle.py``). These helpers count the battles a multi-agent vec env has
finished (every copy of ``n_agents`` slots ends its episode together; a unit's death with respawn, flagged
``infos[i]["unit_ended"]``, is not a battle's end) and give the epsilon of a schedule in battles.
"""

from typing import Any, Optional, Sequence

import numpy as np


def finished_battles(dones: np.ndarray, infos: Sequence[dict[str, Any]], n_agents: int) -> int:
    """
    How many env copies ended their episode on this step.

    Shapes:
        - dones: (n_copies * n_agents,), slot = copy * n_agents + agent

    :param dones: the step's dones.
    :param infos: the step's infos (a battle's end carries ``"battle"``; a unit's death ``"unit_ended"``).
    :param n_agents: slots per copy.
    :return: the number of copies whose episode ended.
    """
    count = 0
    for first_slot in range(0, len(dones), n_agents):
        info = infos[first_slot]
        if "battle" in info or (bool(dones[first_slot]) and not info.get("unit_ended", False)):
            count += 1
    return count


def battle_epsilon(
    n_battles: int,
    initial: float,
    final: float,
    decay: Optional[float] = None,
    decay_battles: Optional[int] = None,
) -> float:
    """
    Epsilon after ``n_battles`` finished battles.

    :param n_battles: battles finished so far (over all env copies).
    :param initial: epsilon before the first battle ends.
    :param final: the floor.
    :param decay: multiply by this once per battle (the DGN reference: 0.996), or ``None``.
    :param decay_battles: decay linearly from ``initial`` to ``final`` over this many battles (with ``decay=None``).
    :return: the exploration rate.
    """
    if decay is not None:
        return max(final, initial * decay**n_battles)
    if decay_battles is None or decay_battles <= 0:
        raise ValueError("battle_epsilon needs decay (per battle) or decay_battles (a positive number of battles).")
    return initial + (final - initial) * min(1.0, n_battles / decay_battles)


def check_schedule(decay: Optional[float], decay_battles: Optional[int]) -> None:
    """A ``ValueError`` that says how to fix a bad per-battle schedule."""
    if decay is not None and not 0.0 < decay <= 1.0:
        raise ValueError(f"exploration_decay is a factor per battle in (0, 1] (the DGN reference: 0.996), got {decay!r}.")
    if decay_battles is not None and (isinstance(decay_battles, bool) or not isinstance(decay_battles, (int, np.integer))
                                      or decay_battles < 1):
        raise ValueError(f"exploration_battles must be a positive int (battles of linear decay), got {decay_battles!r}.")


class BattleCounterMixin:
    """
    Counts the battles a multi-agent vec env has finished (``self._n_battles``, saved with the model), for the
    exploration schedules in battles. Mix in before an SB3 algorithm class; the algorithm must set ``n_agents``.
    """

    _n_battles: int
    n_agents: int

    def _update_info_buffer(self, infos: list[dict[str, Any]], dones: Optional[np.ndarray] = None) -> None:
        # CooLMAN: count finished battles (not slot episodes, not a unit's death) for the exploration schedule
        super()._update_info_buffer(infos, dones)  # type: ignore[misc]
        if dones is not None:
            self._n_battles += finished_battles(dones, infos, self.n_agents)
