"""The MAgent battle of the CooLMAN paper (env, opponents, SB3 vec env), and any PettingZoo env as an SB3 vec env."""

import functools

from sb3_coolman.envs.battle import (
    DEFAULT_REWARD_ARGS,
    OBSERVATION_SHAPE,
    POSITION_CHANNELS,
    VIEW_SIZE,
    BattleEnv,
    min_map_size,
    positions_from_observations,
    side_capacity,
)
from sb3_coolman.envs.cooperative import TeammateBitsVecEnv
from sb3_coolman.envs.dqn_opponent import make_dqn_opponent
from sb3_coolman.envs.ladder import DEFAULT_LADDER, LADDER_OPPONENTS, LADDERS, evaluate_ladder, format_ladder, get_ladder
from sb3_coolman.envs.league import LEAGUES, League, LeagueCallback, LeagueOpponent, SnapshotOpponent, make_league_opponent
from sb3_coolman.envs.opponents import (
    OPPONENT_REGISTRY,
    Opponent,
    OpponentInputs,
    PolicyOpponent,
    RandomOpponent,
    ScriptedOpponent,
    load_policy,
    make_opponent,
    register_opponent,
)
from sb3_coolman.envs.parallel_vec_env import (
    ParallelVecEnv,
    default_team_of,
    group_agents_into_teams,
    magent_position_channels,
    make_parallel_vec_env,
)
from sb3_coolman.envs.tactics import EpsilonGreedyOpponent, FocusFireOpponent, FormationOpponent
from sb3_coolman.envs.vec_env import BattleVecEnv, BattleVecMonitor, BlackDeathWrapper, make_battle_vec_env
from sb3_coolman.pretrained import make_coolman_opponent

# the shipped teams, the ladder's scripted tactics and weakened teams, by reference (opponents.py cannot import the
# modules that build on it); no weights are read before an opponent is built
_OWN_OPPONENTS = {"dqn": make_dqn_opponent, "coolman": make_coolman_opponent,
                  "coolman-vsdqn": functools.partial(make_coolman_opponent, "coolman-battle-8v8-vsdqn"),
                  "focus-fire": FocusFireOpponent, "formation": FormationOpponent, "league": make_league_opponent}
for _name, _factory in {**_OWN_OPPONENTS, **LADDER_OPPONENTS}.items():
    register_opponent(_name, _factory, overwrite=True)

__all__ = [
    "DEFAULT_LADDER", "DEFAULT_REWARD_ARGS", "LADDERS", "LEAGUES", "OBSERVATION_SHAPE", "OPPONENT_REGISTRY",
    "POSITION_CHANNELS", "VIEW_SIZE", "BattleEnv", "BattleVecEnv", "BattleVecMonitor", "BlackDeathWrapper",
    "EpsilonGreedyOpponent", "FocusFireOpponent", "FormationOpponent", "League", "LeagueCallback", "LeagueOpponent",
    "Opponent", "OpponentInputs", "ParallelVecEnv", "PolicyOpponent", "RandomOpponent", "ScriptedOpponent",
    "SnapshotOpponent", "TeammateBitsVecEnv", "default_team_of", "evaluate_ladder", "format_ladder", "get_ladder",
    "group_agents_into_teams", "load_policy", "magent_position_channels", "make_battle_vec_env", "make_opponent",
    "make_parallel_vec_env", "min_map_size", "positions_from_observations", "register_opponent", "side_capacity",
]
