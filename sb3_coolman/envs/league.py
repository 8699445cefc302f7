"""
League training for the battle: each battle copy draws its opponent at every battle start from a mixture of fixed
ladder opponents and frozen snapshots of the learner itself (self-play), optionally prioritised by how often the
learner loses to each (prioritised fictitious self-play, as in AlphaStar's league).

.. code-block:: python

    from sb3_coolman import CoolmanPPO
    from sb3_coolman.envs import League, LeagueCallback, make_battle_vec_env

    league = League(directory="runs/league")          # registered as "league"
    env = make_battle_vec_env(n_envs=4, opponent="league", respawn=True)
    model = CoolmanPPO("CnnPolicy", env)
    model.learn(4_000_000, callback=LeagueCallback(league, snapshot_every=20))

- A :class:`League` lives in the training process and is shared by its battle copies through a registry of names
  (:data:`LEAGUES`): the copies are cloudpickled, so they hold the name, not the object.
- :class:`LeagueOpponent` (``opponent="league"``; ``opponent=LeagueOpponent("NAME")`` for another league) draws a
  member at every ``reset``; members of one kind are still asked in one batched call per step (the DQN team in one
  forward pass, every copy playing a snapshot in one actor pass).
- :class:`LeagueCallback` adds a snapshot of the learner's actor every ``snapshot_every`` rollouts and records each
  finished battle's winner against the member that played it. Snapshots are written atomically (the weights, then the
  index that names them), the pool is bounded (the oldest snapshot leaves first), and a run that resumes with the
  same ``directory`` finds its pool and its results again.
"""

import json
import os
from pathlib import Path
from typing import Any, List, Optional, Sequence, Union

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback

from sb3_coolman.common.files import replace_atomically
from sb3_coolman.envs.opponents import Opponent, OpponentInputs, make_opponent

#: Live leagues of this process, by name (what :class:`LeagueOpponent` looks up).
LEAGUES: dict[str, "League"] = {}
#: The ladder opponents a league plays by default: every style of ladder v1 but random (too weak to teach anything)
#: and the shipped CoolMAN (its successor is being trained).
DEFAULT_FIXED = ("scripted", "focus-fire", "formation", "dqn", "dqn-eps0.25", "dqn-eps0.5")
SNAPSHOT_PREFIX = "snapshot:"
INDEX_NAME = "league.json"


class SnapshotOpponent(Opponent):
    """
    A frozen copy of the learner's actor playing the blue team: blue's observations are mirrored into the red frame
    the actor was trained in, and its actions mirrored back (as the DQN and CoolMAN opponents do).

    :param policy: the frozen SB3 policy (its ``predict`` on one unit's observation, or on one team's for a policy
        that acts on groups, as DGN's).
    :param deterministic: greedy actions (default) or sampled ones.
    :param acts_on_groups: the policy reads the whole team at once (DGN): copies are then never batched together, since
        one call would make their units one graph.
    """

    def __init__(self, policy: Any, deterministic: bool = True, acts_on_groups: bool = False) -> None:
        super().__init__()
        self.policy = policy
        self.deterministic = bool(deterministic)
        self.acts_on_groups = bool(acts_on_groups)

    def _mirrored(self, observations: np.ndarray) -> np.ndarray:
        from sb3_coolman.envs.dqn_opponent import mirror_observations

        return mirror_observations(np.asarray(observations, dtype=np.float32), self.map_size)

    def _actions(self, mirrored: np.ndarray) -> np.ndarray:
        from sb3_coolman.envs.dqn_opponent import MIRRORED_ACTION

        with th.no_grad():
            actions, _ = self.policy.predict(mirrored, deterministic=self.deterministic)
        return MIRRORED_ACTION[np.asarray(actions, dtype=np.int64).reshape(-1)]

    def act(self, inputs: OpponentInputs) -> np.ndarray:
        if inputs.n_units == 0:
            return np.zeros(0, dtype=np.int64)
        return self._actions(self._mirrored(inputs.observations))

    @classmethod
    def act_batch(cls, opponents: Sequence[Opponent], inputs: Sequence[OpponentInputs]) -> List[np.ndarray]:
        first = opponents[0]
        if first.acts_on_groups or any(  # type: ignore[attr-defined]
            o.policy is not first.policy or o.deterministic != first.deterministic for o in opponents  # type: ignore
        ):
            return super().act_batch(opponents, inputs)
        # (sum n_i, 13, 13, 9): every copy's units, copy after copy, in one actor pass
        observations = [o._mirrored(i.observations) if i.n_units else None for o, i in zip(opponents, inputs)]  # type: ignore
        present = [obs for obs in observations if obs is not None]
        if not present:
            return [np.zeros(0, dtype=np.int64) for _ in opponents]
        actions = first._actions(np.concatenate(present))  # type: ignore[attr-defined]
        result, start = [], 0
        for obs in observations:
            count = 0 if obs is None else len(obs)
            result.append(actions[start : start + count])
            start += count
        return result

    def __repr__(self) -> str:
        return "SnapshotOpponent()"


class League:
    """
    The pool of opponents of league training: fixed ladder opponents and frozen snapshots of the learner.

    At each battle start a copy draws the snapshot pool with probability ``1 - fixed_weight`` (while the pool is
    empty, always a fixed opponent), then a member of that part: uniformly, or with ``prioritized`` by
    :math:`(1 - p)^2`, where :math:`p = (wins + 1) / (battles + 2)` is the learner's smoothed win rate against it, so
    that the members it loses to are played most (prioritised fictitious self-play's "hard" weighting).

    :param name: the registry name (``opponent="league"`` plays the one named ``"league"``; another name is played by
        ``opponent=LeagueOpponent(name)``).
    :param fixed: ladder opponents (registered names) that are always members.
    :param fixed_weight: probability of drawing a fixed opponent once snapshots exist, in [0, 1].
    :param max_snapshots: the pool's bound; the oldest snapshot leaves first.
    :param prioritized: draw by :math:`(1 - p)^2` instead of uniformly within each part.
    :param directory: where snapshots and the index are written (``None``: kept in memory only).
    :param deterministic: snapshots act greedily.
    """

    def __init__(
        self,
        name: str = "league",
        fixed: Sequence[str] = DEFAULT_FIXED,
        fixed_weight: float = 0.5,
        max_snapshots: int = 8,
        prioritized: bool = True,
        directory: Optional[Union[str, os.PathLike]] = None,
        deterministic: bool = True,
    ) -> None:
        if not 0.0 <= fixed_weight <= 1.0:
            raise ValueError(f"fixed_weight must be in [0, 1], got {fixed_weight!r}.")
        if isinstance(max_snapshots, bool) or not isinstance(max_snapshots, int) or max_snapshots < 0:
            raise ValueError(f"max_snapshots must be a non-negative int, got {max_snapshots!r}.")
        if not fixed and (max_snapshots == 0 or fixed_weight == 1.0):  # snapshots only: one must exist before battles
            raise ValueError("A league needs members: give fixed opponents, or snapshots (max_snapshots > 0).")
        for member in fixed:
            make_opponent(member)  # an unknown name fails now, with the list of known ones, not at the first battle
        self.name = name
        self.fixed = tuple(fixed)
        self.fixed_weight = float(fixed_weight)
        self.max_snapshots = max_snapshots
        self.prioritized = bool(prioritized)
        self.directory = None if directory is None else Path(directory)
        self.deterministic = bool(deterministic)
        #: snapshot ids, oldest first
        self.snapshots: list[str] = []
        self._policies: dict[str, Any] = {}
        #: whether the learner's policy acts on whole teams (DGN), learned from the first snapshot or restore
        self._acts_on_groups = False
        #: member -> [battles, wins, losses] of the learner against it
        self.results: dict[str, list[int]] = {}
        LEAGUES[name] = self

    # -- members -----------------------------------------------------------------------------------------------
    @property
    def members(self) -> list[str]:
        """Every member's name: the fixed opponents, then ``snapshot:<id>`` for each snapshot, oldest first."""
        return [*self.fixed, *(SNAPSHOT_PREFIX + snapshot for snapshot in self.snapshots)]

    def win_rate(self, member: str) -> float:
        """The learner's smoothed win rate against ``member``: (wins + 1) / (battles + 2)."""
        battles, wins, _ = self.results.get(member, [0, 0, 0])
        return (wins + 1) / (battles + 2)

    def _draw(self, part: Sequence[str], rng: np.random.Generator) -> str:
        if self.prioritized:
            weights = np.array([(1.0 - self.win_rate(member)) ** 2 for member in part])
            return str(part[rng.choice(len(part), p=weights / weights.sum())])
        return str(part[rng.integers(len(part))])

    def sample(self, rng: np.random.Generator) -> str:
        """
        :param rng: the drawing copy's generator (its opponent generator, seeded with the env).
        :return: the member of the next battle.
        """
        snapshots = [SNAPSHOT_PREFIX + snapshot for snapshot in self.snapshots]
        if not snapshots and not self.fixed:
            raise ValueError(
                f"League {self.name!r} has no member yet: without fixed opponents, add a snapshot (add_snapshot(model)) "
                "before the first battle."
            )
        use_fixed = not snapshots or (self.fixed and rng.random() < self.fixed_weight)
        return self._draw(self.fixed if use_fixed else snapshots, rng)

    def build(self, member: str) -> Opponent:
        """A new :class:`Opponent` for ``member`` (snapshots share their frozen policy)."""
        if member.startswith(SNAPSHOT_PREFIX):
            snapshot = member[len(SNAPSHOT_PREFIX) :]
            if snapshot not in self._policies:
                raise ValueError(f"League {self.name!r} has no snapshot {snapshot!r}; its members are {self.members}.")
            return SnapshotOpponent(self._policies[snapshot], self.deterministic, self._acts_on_groups)
        return make_opponent(member)

    def record(self, member: str, winner: str) -> None:
        """
        :param member: the member that played the battle.
        :param winner: the battle's winner, ``"red"`` (the learner), ``"blue"`` or ``"draw"``.
        """
        counts = self.results.setdefault(member, [0, 0, 0])
        counts[0] += 1
        counts[1] += winner == "red"
        counts[2] += winner == "blue"

    # -- snapshots ---------------------------------------------------------------------------------------------
    @staticmethod
    def _frozen_copy(policy: Any) -> Any:
        # rebuilt from its constructor arguments, as SB3's BasePolicy.load does (a deepcopy would also copy run-time
        # tensors of the last forward), then the weights
        frozen = type(policy)(**policy._get_constructor_parameters()).to("cpu")
        frozen.load_state_dict(policy.state_dict())
        frozen.set_training_mode(False)
        frozen.requires_grad_(False)
        return frozen

    def add_snapshot(self, model: Any, snapshot_id: Optional[str] = None) -> str:
        """
        Freeze the learner's current policy into the pool (and to disk, atomically, when the league has a directory).

        :param model: the learner (anything with ``.policy`` and ``.num_timesteps``).
        :param snapshot_id: its id (default: the agent-steps it was taken at).
        :return: the id.
        """
        snapshot_id = str(model.num_timesteps if snapshot_id is None else snapshot_id)
        self._acts_on_groups = bool(getattr(model, "acts_on_groups", False))
        if snapshot_id in self._policies:
            raise ValueError(f"League {self.name!r} has a snapshot {snapshot_id!r} already.")
        self._policies[snapshot_id] = self._frozen_copy(model.policy)
        self.snapshots.append(snapshot_id)
        while len(self.snapshots) > self.max_snapshots:
            del self._policies[self.snapshots.pop(0)]
        if self.directory is not None:
            self.directory.mkdir(parents=True, exist_ok=True)
            if snapshot_id in self._policies:
                replace_atomically(self._snapshot_path(snapshot_id),
                                  lambda path: th.save(self._policies[snapshot_id].state_dict(), path))
            self.save_index()
            kept = {self._snapshot_path(s).name for s in self.snapshots}
            for stale in self.directory.glob("snapshot_*.pt"):
                if stale.name not in kept:
                    stale.unlink(missing_ok=True)
        return snapshot_id

    def _snapshot_path(self, snapshot_id: str) -> Path:
        assert self.directory is not None
        return self.directory / f"snapshot_{snapshot_id}.pt"

    def save_index(self) -> None:
        """Write the pool and the results (``league.json``) atomically."""
        if self.directory is None:
            return
        self.directory.mkdir(parents=True, exist_ok=True)
        index = dict(name=self.name, fixed=list(self.fixed), snapshots=self.snapshots, results=self.results)
        replace_atomically(self.directory / INDEX_NAME, lambda path: path.write_text(json.dumps(index, indent=1)))

    def restore(self, model: Any) -> int:
        """
        Reload the pool and the results written in ``directory`` (a resumed run); snapshots whose weights are missing
        are left out.

        :param model: the learner, whose policy class and settings rebuild each snapshot.
        :return: the number of snapshots restored.
        """
        if self.directory is None or not (self.directory / INDEX_NAME).is_file():
            return 0
        index = json.loads((self.directory / INDEX_NAME).read_text())
        self._acts_on_groups = bool(getattr(model, "acts_on_groups", False))
        self.results = {member: list(counts) for member, counts in index.get("results", {}).items()}
        self.snapshots, self._policies = [], {}
        for snapshot_id in index.get("snapshots", []):
            path = self._snapshot_path(snapshot_id)
            if not path.is_file():
                continue
            policy = self._frozen_copy(model.policy)
            policy.load_state_dict(th.load(path, map_location="cpu", weights_only=True))
            self._policies[snapshot_id] = policy
            self.snapshots.append(snapshot_id)
        return len(self.snapshots)


def get_league(name: str) -> League:
    """The live league ``name`` (see :data:`LEAGUES`)."""
    if name not in LEAGUES:
        raise ValueError(
            f"No league named {name!r} in this process: create League(name={name!r}, ...) before the battle env "
            f"(live leagues: {sorted(LEAGUES)})."
        )
    return LEAGUES[name]


class LeagueOpponent(Opponent):
    """
    The opponent of a battle copy in league training: at every battle start it draws a member of the league and plays
    as that member until the battle ends (``opponent="league"``, or this class with another league's name).

    :param league: the league's registry name.
    """

    def __init__(self, league: str = "league") -> None:
        super().__init__()
        self.league = league
        get_league(league)  # fails now, not at the first reset, when the league does not exist
        self.member: Optional[str] = None
        #: the member of the battle that ended at the latest reset (what a finished battle's winner is recorded against)
        self.last_member: Optional[str] = None
        self.current: Optional[Opponent] = None
        self._built: dict[str, Opponent] = {}

    def __getstate__(self) -> dict[str, Any]:
        # copies (the vec env's battle copies) find the league by name and build their own members
        state = self.__dict__.copy()
        state.update(_built={}, current=None)
        return state

    def reset(self, rng: np.random.Generator, map_size: int) -> None:
        super().reset(rng, map_size)
        league = get_league(self.league)
        self.last_member = self.member
        self.member = league.sample(rng)
        if self.member not in self._built:
            self._built = {name: opponent for name, opponent in self._built.items() if name in league.members}
            self._built[self.member] = league.build(self.member)
        self.current = self._built[self.member]
        self.current.reset(rng, map_size)

    def act(self, inputs: OpponentInputs) -> np.ndarray:
        if self.current is None:
            raise ValueError("reset(rng, map_size) must be called before act(): a league opponent draws its member there.")
        return self.current.act(inputs)

    @classmethod
    def act_batch(cls, opponents: Sequence[Opponent], inputs: Sequence[OpponentInputs]) -> List[np.ndarray]:
        # copies playing the same member, asked together through that member's own batched call
        results: list[Optional[np.ndarray]] = [None] * len(opponents)
        groups: dict[str, list[int]] = {}
        for index, opponent in enumerate(opponents):
            groups.setdefault(str(opponent.member), []).append(index)  # type: ignore[attr-defined]
        for indices in groups.values():
            members = [opponents[i].current for i in indices]  # type: ignore[attr-defined]
            actions = type(members[0]).act_batch(members, [inputs[i] for i in indices])
            for i, team_actions in zip(indices, actions):
                results[i] = team_actions
        return results  # type: ignore[return-value]

    def __repr__(self) -> str:
        return f"LeagueOpponent({self.league!r}, member={self.member!r})"


def make_league_opponent(league: str = "league") -> LeagueOpponent:
    """The factory behind ``opponent="league"``: the opponent of the league named ``league``."""
    return LeagueOpponent(league)


class LeagueCallback(BaseCallback):
    """
    League training's bookkeeping: every ``snapshot_every`` rollouts a snapshot of the learner joins the pool, and
    every finished battle's winner is recorded against the member that played it (the index is written after each
    rollout). At the start of training a league with a ``directory`` reloads what a previous run of it wrote there.

    :param league: the league (or its name).
    :param snapshot_every: rollouts between snapshots (a positive int).
    :param verbose: 1 prints each new snapshot.
    """

    def __init__(self, league: Union[League, str] = "league", snapshot_every: int = 10, verbose: int = 0) -> None:
        super().__init__(verbose)
        if isinstance(snapshot_every, bool) or not isinstance(snapshot_every, int) or snapshot_every < 1:
            raise ValueError(f"snapshot_every counts rollouts and must be a positive int, got {snapshot_every!r}.")
        self.league = get_league(league) if isinstance(league, str) else league
        self.snapshot_every = snapshot_every
        self.n_rollouts = 0

    def _on_training_start(self) -> None:
        try:
            self._battle_envs = self.training_env.battle_envs  # type: ignore[union-attr]
        except AttributeError:
            raise ValueError(
                "LeagueCallback needs a battle vec env (make_battle_vec_env(opponent='league', ...)) to read who played "
                "each battle."
            ) from None
        opponents = [env.opponent for env in self._battle_envs]
        if not all(isinstance(o, LeagueOpponent) and o.league == self.league.name for o in opponents):
            raise ValueError(
                f"The battle copies' opponents are {opponents}; league training needs make_battle_vec_env("
                f"opponent='league', ...) with the league named {self.league.name!r}."
            )
        self._n_agents = int(self.training_env.n_agents)  # type: ignore[union-attr]
        restored = self.league.restore(self.model)
        if restored and self.verbose:
            print(f"League {self.league.name}: {restored} snapshots restored from {self.league.directory}")

    def _on_step(self) -> bool:
        infos = self.locals["infos"]
        for copy_index, env in enumerate(self._battle_envs):
            battle = infos[copy_index * self._n_agents].get("battle")
            # the copy has auto-reset already: the finished battle's member is the one drawn before
            if battle is not None and env.opponent.last_member is not None:
                self.league.record(env.opponent.last_member, str(battle["winner"]))
        return True

    def _on_rollout_end(self) -> None:
        self.n_rollouts += 1
        if self.n_rollouts % self.snapshot_every == 0:
            snapshot_id = self.league.add_snapshot(self.model)
            if self.verbose:
                print(f"League {self.league.name}: snapshot {snapshot_id} added ({len(self.league.snapshots)} in the pool)")
        else:
            self.league.save_index()
