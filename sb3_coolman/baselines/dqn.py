"""SB3's DQN with its exploration counted in battles, the parameter-shared DQN baseline of the comparison."""

from typing import Any, Optional

from stable_baselines3 import DQN

from sb3_coolman.baselines.exploration import BattleCounterMixin, battle_epsilon, check_schedule


class BattleDQN(BattleCounterMixin, DQN):
    """
    Stable-Baselines3's ``DQN``, one Q-network shared by every agent slot, whose epsilon decays over a number of
    battles instead of over a fraction of ``total_timesteps``: the same run explores the same way whatever its
    budget (SB3's ``exploration_fraction=0.2`` is 40k agent-steps at a 200k budget but 400k at 2M).

    Everything else is SB3's DQN; a model saved by SB3's ``DQN`` loads here and the other way round.

    :param exploration_battles: battles (finished episodes of the env copies, counted over all copies; a unit's
        death with respawn is not one) over which epsilon decays linearly from ``exploration_initial_eps`` to
        ``exploration_final_eps``. ``None``: SB3's schedule over ``exploration_fraction``.
    :param exploration_decay: instead, multiply epsilon by this at the end of every battle (DGN's reference: 0.996).
    :param n_agents: slots per env copy (default: the env's ``n_agents`` attribute, else 1).
    :param kwargs: every argument of SB3's ``DQN``.
    """

    def __init__(
        self,
        *args: Any,
        exploration_battles: Optional[int] = None,
        exploration_decay: Optional[float] = None,
        n_agents: Optional[int] = None,
        **kwargs: Any,
    ) -> None:
        check_schedule(exploration_decay, exploration_battles)
        if exploration_battles is not None and exploration_decay is not None:
            raise ValueError("Give exploration_battles (linear) or exploration_decay (per battle), not both.")
        self.exploration_battles = exploration_battles
        self.exploration_decay = exploration_decay
        self._n_battles = 0
        super().__init__(*args, **kwargs)
        if n_agents is None and self.env is not None:
            # VecEnvWrapper forwards attribute lookups to the wrapped env
            n_agents = getattr(self.env, "n_agents", None)
        self.n_agents = int(n_agents) if n_agents else 1

    def _on_step(self) -> None:
        # CooLMAN: SB3's target update and logging, then epsilon from the battles finished
        super()._on_step()
        if self.exploration_battles is not None or self.exploration_decay is not None:
            self.exploration_rate = battle_epsilon(
                self._n_battles,
                self.exploration_initial_eps,
                self.exploration_final_eps,
                decay=self.exploration_decay,
                decay_battles=self.exploration_battles,
            )
            self.logger.record("rollout/exploration_rate", self.exploration_rate)
        self.logger.record("rollout/battles", self._n_battles)
