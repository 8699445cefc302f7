"""The MAgent battle of the CooLMAN paper: the PettingZoo env, its opponents and the SB3 vec env."""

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
from sb3_coolman.envs.vec_env import BattleVecEnv, BattleVecMonitor, BlackDeathWrapper, make_battle_vec_env

__all__ = [
    "DEFAULT_REWARD_ARGS",
    "OBSERVATION_SHAPE",
    "OPPONENT_REGISTRY",
    "POSITION_CHANNELS",
    "VIEW_SIZE",
    "BattleEnv",
    "BattleVecEnv",
    "BattleVecMonitor",
    "BlackDeathWrapper",
    "Opponent",
    "OpponentInputs",
    "PolicyOpponent",
    "RandomOpponent",
    "ScriptedOpponent",
    "TeammateBitsVecEnv",
    "load_policy",
    "make_battle_vec_env",
    "make_opponent",
    "min_map_size",
    "positions_from_observations",
    "register_opponent",
    "side_capacity",
]
