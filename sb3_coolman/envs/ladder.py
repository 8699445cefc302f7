"""
The opponent ladder: a named, versioned set of battle opponents of different styles, and one score over all of them.

A model that beats one team may only have learned to counter it (a CoolMAN trained against the DQN team alone killed
18 units of a random team per 500-step battle, where the charge script kills about 420). The ladder plays a model
against every entry and reports, per opponent, :func:`~sb3_coolman.evaluation.evaluate_battle`'s metrics with their
intervals, and one aggregate:

- **ladder score**: the mean over opponents of the kill share ``hits / (hits + deaths)`` per battle (0.5 is an even
  fight, 1 a team that kills without losing anyone; a battle without a hit or a death counts 0.5), with a 95%
  stratified bootstrap interval (battles resampled within each opponent). Every opponent weighs the same, so a model
  cannot score by beating the weak ones only.

Ladder ``v1`` (:data:`LADDERS`):

========================  =============================================================================================
``random``                uniformly random actions
``scripted``              every unit charges its nearest enemy (:class:`~sb3_coolman.envs.opponents.ScriptedOpponent`)
``focus-fire``            the team goes for one enemy at a time (:class:`~sb3_coolman.envs.tactics.FocusFireOpponent`)
``formation``             a block that holds together and fights what comes close
                          (:class:`~sb3_coolman.envs.tactics.FormationOpponent`)
``dqn``                   the shipped frozen DQN team
``dqn-eps0.25``           the DQN team, each unit random with probability 0.25
``dqn-eps0.5``            the DQN team, each unit random with probability 0.5
``coolman``               the CoolMAN actor trained against the DQN team alone (``coolman-battle-8v8-vsdqn``)
========================  =============================================================================================

A new or changed entry makes a new version (``v2``, ...): scores are comparable within one version only.
"""

import functools
from typing import Any, NamedTuple, Optional, Sequence

import numpy as np

from sb3_coolman.envs.opponents import Opponent, make_opponent
from sb3_coolman.envs.tactics import EpsilonGreedyOpponent


class LadderEntry(NamedTuple):
    """
    One rung of a ladder.

    :param name: the rung's label in tables, and the opponent's registered name unless ``opponent`` says otherwise.
    :param style: what the opponent does, in a few words.
    :param opponent: the registered name it plays (``BattleEnv(opponent=...)``; ``None``: ``name``), so that a
        published rung keeps playing the same team when a name is given to a newer one.
    """

    name: str
    style: str
    opponent: Optional[str] = None


def make_epsilon_dqn_opponent(epsilon: float, **kwargs: Any) -> Opponent:
    """
    The shipped DQN team weakened by random actions (registered as ``"dqn-eps0.25"`` and ``"dqn-eps0.5"``).

    :param epsilon: the probability of a random action per unit and step.
    :param kwargs: arguments of the ``"dqn"`` opponent's factory.
    :return: the opponent.
    """
    return EpsilonGreedyOpponent(make_opponent("dqn", **kwargs), epsilon)


#: Registered names of the ladder's own opponents -> factory (registered by :mod:`sb3_coolman.envs`).
LADDER_OPPONENTS = {
    "dqn-eps0.25": functools.partial(make_epsilon_dqn_opponent, 0.25),
    "dqn-eps0.5": functools.partial(make_epsilon_dqn_opponent, 0.5),
}

#: Ladder versions: name -> entries. Never change a published version; add one.
LADDERS: dict[str, tuple[LadderEntry, ...]] = {
    "v1": (
        LadderEntry("random", "uniformly random actions"),
        LadderEntry("scripted", "every unit charges its nearest enemy"),
        LadderEntry("focus-fire", "the whole team goes for one enemy at a time"),
        LadderEntry("formation", "a block that holds together and fights what comes close"),
        LadderEntry("dqn", "the shipped frozen DQN team"),
        LadderEntry("dqn-eps0.25", "the DQN team, each unit random with probability 0.25"),
        LadderEntry("dqn-eps0.5", "the DQN team, each unit random with probability 0.5"),
        LadderEntry("coolman", "the CoolMAN actor trained against the DQN team (coolman-battle-8v8-vsdqn)",
                    opponent="coolman-vsdqn"),
    ),
}
#: The ladder that tools use unless told otherwise.
DEFAULT_LADDER = "v1"


def get_ladder(name: str = DEFAULT_LADDER, opponents: Optional[Sequence[str]] = None) -> tuple[LadderEntry, ...]:
    """
    The entries of a ladder version, optionally only some of them.

    :param name: a key of :data:`LADDERS`.
    :param opponents: the entries to keep, by name (``None``: all), in the given order.
    :return: the entries.
    :raises ValueError: for an unknown version or opponent name (the message lists the known ones).
    """
    if name not in LADDERS:
        raise ValueError(f"Unknown ladder {name!r}; choose one of {sorted(LADDERS)}.")
    entries = LADDERS[name]
    if opponents is None:
        return entries
    by_name = {entry.name: entry for entry in entries}
    unknown = [opponent for opponent in opponents if opponent not in by_name]
    if unknown:
        raise ValueError(f"Ladder {name} has no opponent {unknown[0]!r}; its opponents are {[e.name for e in entries]}.")
    return tuple(by_name[opponent] for opponent in opponents)


def kill_share(hits: np.ndarray, deaths: np.ndarray) -> np.ndarray:
    """
    Per battle ``hits / (hits + deaths)``, 0.5 where both are 0.

    Shapes:
        - hits, deaths: (n_battles,); output: (n_battles,)
    """
    hits = np.asarray(hits, dtype=np.float64)
    deaths = np.asarray(deaths, dtype=np.float64)
    total = hits + deaths
    return np.where(total > 0, hits / np.maximum(total, 1.0), 0.5)


def ladder_score(shares: Sequence[np.ndarray], confidence: float = 0.95, n_resamples: int = 2000, seed: int = 0):
    """
    The mean over opponents of the mean kill share, with a stratified bootstrap interval.

    :param shares: per opponent, the kill share of each battle.
    :param confidence: coverage of the interval.
    :param n_resamples: bootstrap resamples.
    :param seed: seed of the resampling.
    :return: (score, (low, high)).
    """
    if not shares or any(len(share) == 0 for share in shares):
        raise ValueError("Every opponent needs at least one battle.")
    score = float(np.mean([np.mean(share) for share in shares]))
    rng = np.random.default_rng(seed)
    # (n_resamples, n_opponents): each opponent's mean over battles drawn with replacement from its own battles
    means = np.stack(
        [np.asarray(share)[rng.integers(0, len(share), size=(n_resamples, len(share)))].mean(axis=1) for share in shares],
        axis=1,
    )
    low, high = np.quantile(means.mean(axis=1), [(1 - confidence) / 2, (1 + confidence) / 2])
    return score, (float(low), float(high))


def evaluate_ladder(
    model: Any,
    ladder: str = DEFAULT_LADDER,
    opponents: Optional[Sequence[str]] = None,
    n_episodes: int = 20,
    respawn: bool = True,
    deterministic: bool = True,
    seed: Optional[int] = 0,
    n_envs: int = 4,
    confidence: float = 0.95,
    **battle_kwargs: Any,
) -> dict[str, Any]:
    """
    Play ``model`` against every opponent of a ladder.

    :param model: what :func:`~sb3_coolman.evaluation.evaluate_battle` takes (an SB3-style model, or ``"random"``).
    :param ladder: the ladder version.
    :param opponents: only these entries (``None``: all).
    :param n_episodes: battles per opponent.
    :param respawn: respawn battles (default, as in training: every battle lasts ``max_cycles`` and hits and deaths
        count fighting, not survival) or battles that end at a wipe-out.
    :param deterministic: greedy actions.
    :param seed: seed of the battles (the same battles for every model).
    :param n_envs: battle copies played in parallel.
    :param confidence: coverage of every interval.
    :param battle_kwargs: :class:`~sb3_coolman.envs.BattleEnv` arguments (``n_agents``, ``n_opponents``, ``map_size``,
        ``max_cycles``, rewards); not ``opponent``.
    :return: ``ladder``, ``score``, ``score_ci``, and ``opponents``: per entry the summary of
        :func:`~sb3_coolman.evaluation.evaluate_battle` (without the episodes) plus ``kill_share`` and its interval.
    """
    from sb3_coolman.evaluation import evaluate_battle, t_interval

    if "opponent" in battle_kwargs:
        raise ValueError("evaluate_ladder plays every opponent of the ladder; pick some with opponents=[...], not opponent=.")
    entries = get_ladder(ladder, opponents)
    table, shares = [], []
    for entry in entries:
        results = evaluate_battle(model, n_episodes=n_episodes, deterministic=deterministic, respawn=respawn,
                                  confidence=confidence, n_envs=n_envs, seed=seed, opponent=entry.opponent or entry.name,
                                  **battle_kwargs)
        episodes = results.pop("episodes")
        # the rung's name identifies it in every table; "plays" is the opponent it stands for
        results["opponent"], results["plays"] = entry.name, entry.opponent or entry.name
        share = kill_share([e["hits"] for e in episodes], [e["expired"] for e in episodes])
        results["kill_share"] = float(share.mean())
        low, high = t_interval(share, confidence, lower_bound=0.0)
        results["kill_share_ci"] = (low, min(high, 1.0))
        results["style"] = entry.style
        table.append(results)
        shares.append(share)
    score, score_ci = ladder_score(shares, confidence)
    return dict(ladder=ladder, respawn=bool(respawn), n_episodes=int(n_episodes), seed=seed, score=score,
                score_ci=score_ci, opponents=table)


def format_ladder(results: dict[str, Any]) -> str:
    """
    A Markdown table of :func:`evaluate_ladder`'s results: one row per opponent, then the ladder score.

    :param results: the results.
    :return: the table.
    """

    def cell(row: dict[str, Any], metric: str, digits: int) -> str:
        low, high = row[f"{metric}_ci"]
        interval = "" if np.isnan(low) or np.isnan(high) else f" [{low:.{digits}f}, {high:.{digits}f}]"
        return f"{row[metric]:.{digits}f}{interval}"

    lines = [
        "| opponent | hits | deaths | K/D | win rate | mean reward | kill share |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for row in results["opponents"]:
        lines.append(
            f"| {row['opponent']} | {cell(row, 'hits', 1)} | {cell(row, 'expired', 1)} | {cell(row, 'kd_ratio', 2)} | "
            f"{cell(row, 'win_rate', 2)} | {cell(row, 'mean_reward', 3)} | {cell(row, 'kill_share', 3)} |"
        )
    low, high = results["score_ci"]
    lines.append(
        f"\nLadder {results['ladder']} score (mean kill share over {len(results['opponents'])} opponents, "
        f"{results['n_episodes']} battles each, respawn {results['respawn']}): {results['score']:.3f} [{low:.3f}, {high:.3f}]"
    )
    return "\n".join(lines)
