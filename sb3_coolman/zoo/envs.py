"""
The env ids the scripts take: the battle's (:data:`ENV_IDS`, keyword arguments of :class:`sb3_coolman.envs.BattleEnv`)
and PettingZoo envs made into vec envs (:data:`PARALLEL_ENV_IDS`), and the conversion of frequencies from learner
agent-steps to vec-env calls.

Why frequencies need converting: the battle vec env has ``n_envs * n_agents`` slots (one per learner agent, see
:func:`sb3_coolman.envs.make_battle_vec_env`) and SB3 callbacks count ``env.step`` calls, each of which is
``n_envs * n_agents`` learner samples, while ``total_timesteps`` and ``num_timesteps`` already count samples. The
scripts take every frequency in learner agent-steps and convert it with :func:`agent_steps_to_calls`.
"""

import copy
import importlib
from typing import Any, Callable, Optional

#: Env id -> keyword arguments of :class:`sb3_coolman.envs.BattleEnv`. The paper's battle (Table 2) is 8 v 8 on a
#: 12 x 12 map against a DQN-pretrained team; ``battle-8v8-paper`` is the same game, its entries in the hyperparameter
#: files hold Table 3's values as written. ``battle-14v14`` is Table 1's second training setting (21 x 21 map).
ENV_IDS: dict[str, dict[str, Any]] = {
    "battle-8v8": dict(n_agents=8, n_opponents=8, map_size=12, max_cycles=500, opponent="dqn"),
    # battle-8v8 itself; its hyperparameter entries train against a league (the opponent evaluations play)
    "battle-8v8-league": dict(n_agents=8, n_opponents=8, map_size=12, max_cycles=500, opponent="dqn"),
    # Table 2 as written: it lists no attack_opponent_reward (MAgent's battle pays 0.2 per hit; battle-8v8 keeps it)
    "battle-8v8-paper": dict(n_agents=8, n_opponents=8, map_size=12, max_cycles=500, opponent="dqn",
                             attack_opponent_reward=0.0),
    "battle-14v14": dict(n_agents=14, n_opponents=14, map_size=21, max_cycles=500, opponent="dqn"),
}


#: Env id -> a PettingZoo ``ParallelEnv`` made into a vec env by :func:`sb3_coolman.envs.make_parallel_vec_env`:
#: ``entry_point`` (``"module:function"`` of the env factory), ``env_kwargs`` (its arguments; ``--env-kwargs`` and a
#: hyperparameter entry's ``env_kwargs`` override them) and ``vec_env_kwargs`` (``make_parallel_vec_env``'s: teams,
#: learning teams, position channels). Only ``sb3_coolman.train`` takes these ids (evaluate them with
#: :func:`sb3_coolman.evaluation.evaluate`).
#:
#: - ``simple-spread-n3``: MPE's cooperative navigation (``mpe2``, the ``mpe`` extra), 3 agents, one team, 25-step
#:   episodes that all end by time limit; obs features 2-3 are the agent's own position;
#: - ``simple-spread-n3-continuous``: the same with Box actions (five forces in [0, 1]);
#: - ``simple-spread-n6``: the same task with 6 agents and 6 landmarks;
#: - ``adversarial-pursuit-n8``: MAgent2's adversarial_pursuit_v4 on a 26 x 26 map: 8 predators (one team, they
#:   learn) tag 16 prey that move at random, 300-step episodes; a predator gets +1 for a tag and -0.2 for any attack;
#:   ``minimap_mode=True`` puts the agent's position in the last two channels;
#: - ``multiwalker-n3``: SISL's multiwalker_v10 (Box2D, the ``sisl`` extra), 3 walkers carrying a package, Box actions
#:   (four joint torques in [-1, 1]), one team;
#: - ``battle-v4-selfplay``: MAgent2's stock battle on a 16 x 16 map (6 v 6), both teams learn with one shared policy, a
#:   critic group per team; ``minimap_mode=True`` puts the agent's position in the last two channels.
PARALLEL_ENV_IDS: dict[str, dict[str, Any]] = {
    "simple-spread-n3": dict(
        entry_point="mpe2.simple_spread_v4:parallel_env",
        env_kwargs=dict(N=3, max_cycles=25, continuous_actions=False),
        vec_env_kwargs=dict(position_channels=(2, 3)),
    ),
    "simple-spread-n3-continuous": dict(
        entry_point="mpe2.simple_spread_v4:parallel_env",
        env_kwargs=dict(N=3, max_cycles=25, continuous_actions=True),
        vec_env_kwargs=dict(position_channels=(2, 3)),
    ),
    "simple-spread-n6": dict(
        entry_point="mpe2.simple_spread_v4:parallel_env",
        env_kwargs=dict(N=6, max_cycles=25, continuous_actions=False),
        vec_env_kwargs=dict(position_channels=(2, 3)),
    ),
    "adversarial-pursuit-n8": dict(
        entry_point="magent2.environments.adversarial_pursuit_v4:parallel_env",
        env_kwargs=dict(map_size=26, minimap_mode=True, max_cycles=300),
        vec_env_kwargs=dict(learning_teams=["predator"]),
    ),
    "multiwalker-n3": dict(
        entry_point="pettingzoo.sisl.multiwalker_v10:parallel_env",
        env_kwargs=dict(n_walkers=3, max_cycles=500),
        vec_env_kwargs=dict(),
    ),
    "battle-v4-selfplay": dict(
        entry_point="magent2.environments.battle_v4:parallel_env",
        env_kwargs=dict(map_size=16, minimap_mode=True, max_cycles=300),
        vec_env_kwargs=dict(),
    ),
}



def train_env_ids() -> list[str]:
    """:return: every env id ``examples/train.py`` takes: the battle's (:data:`ENV_IDS`) and :data:`PARALLEL_ENV_IDS`."""
    return sorted({**ENV_IDS, **PARALLEL_ENV_IDS})



def get_env_kwargs(env_id: str) -> dict[str, Any]:
    """
    :param env_id: a key of :data:`ENV_IDS` or :data:`PARALLEL_ENV_IDS`.
    :return: a fresh copy of the battle keyword arguments of that env id (for a PettingZoo env id, the arguments of
        its env factory).
    :raises ValueError: for an unknown env id (the message lists the known ones).
    """
    if env_id in PARALLEL_ENV_IDS:
        return copy.deepcopy(PARALLEL_ENV_IDS[env_id]["env_kwargs"])
    if env_id not in ENV_IDS:
        raise ValueError(f"Unknown env id {env_id!r}; choose one of {train_env_ids()}.")
    return copy.deepcopy(ENV_IDS[env_id])



#: The extra that brings the package of an env id's factory (the first part of its module path).
EXTRA_OF_PACKAGE = {"mpe2": "mpe", "pettingzoo": "sisl", "Box2D": "sisl"}


def parallel_env_fn(env_id: str, env_kwargs: Optional[dict[str, Any]] = None) -> tuple[Callable[[], Any], dict[str, Any]]:
    """
    The env factory of a :data:`PARALLEL_ENV_IDS` entry, for :func:`sb3_coolman.envs.make_parallel_vec_env` and
    :func:`sb3_coolman.evaluation.evaluate`.

    :param env_id: a key of :data:`PARALLEL_ENV_IDS`.
    :param env_kwargs: arguments of the env factory (default: the entry's).
    :return: a function that makes one env, and the entry's ``make_parallel_vec_env`` arguments.
    :raises ImportError: when the env's package is not installed (the message says which extra to install).
    """
    if env_id not in PARALLEL_ENV_IDS:
        raise ValueError(f"{env_id!r} is not a PettingZoo env id; choose one of {sorted(PARALLEL_ENV_IDS)}.")
    entry = PARALLEL_ENV_IDS[env_id]
    module_name, function_name = entry["entry_point"].split(":")
    try:
        factory = getattr(importlib.import_module(module_name), function_name)
    except ImportError as error:
        package = (error.name or module_name).split(".")[0]
        extra = EXTRA_OF_PACKAGE.get(package, EXTRA_OF_PACKAGE.get(module_name.split(".")[0], "all"))
        raise ImportError(f"{env_id} needs {package} ({error}); install it with pip install 'sb3_coolman[{extra}]'.") from None
    factory_kwargs = dict(entry["env_kwargs"] if env_kwargs is None else env_kwargs)

    def env_fn() -> Any:
        return factory(**factory_kwargs)

    return env_fn, dict(entry["vec_env_kwargs"])


def make_parallel_env_id(
    env_id: str, env_kwargs: Optional[dict[str, Any]] = None, n_envs: int = 1, seed: Optional[int] = None, **kwargs: Any
) -> Any:
    """
    The vec env of a :data:`PARALLEL_ENV_IDS` entry.

    :param env_id: a key of :data:`PARALLEL_ENV_IDS`.
    :param env_kwargs: arguments of the env factory (default: the entry's).
    :param n_envs: env copies.
    :param seed: seed of the first reset.
    :param kwargs: more arguments of :func:`sb3_coolman.envs.make_parallel_vec_env` (``monitor``, ``monitor_filename``,
        ...), over the entry's ``vec_env_kwargs``.
    :return: the vec env.
    :raises ImportError: when the env's package is not installed (the message says which extra to install).
    """
    from sb3_coolman.envs.parallel_vec_env import make_parallel_vec_env

    env_fn, vec_env_kwargs = parallel_env_fn(env_id, env_kwargs)
    return make_parallel_vec_env(env_fn, n_envs=n_envs, seed=seed, **{**vec_env_kwargs, **kwargs})


def agent_steps_to_calls(agent_steps: int, n_slots: int) -> int:
    """
    Convert a frequency given in learner agent-steps into the number of ``env.step`` calls that SB3 callbacks count.

    :param agent_steps: the frequency in learner agent-steps (samples); zero or negative means "never" and is returned
        as is.
    :param n_slots: the vec env's ``num_envs`` (``n_envs * n_agents`` for the battle).
    :return: ``max(agent_steps // n_slots, 1)`` for a positive frequency.
    """
    if agent_steps <= 0:
        return agent_steps
    if n_slots <= 0:
        raise ValueError(f"n_slots must be positive, got {n_slots}.")
    return max(agent_steps // n_slots, 1)


def parallel_group_size(env_id: str, env_kwargs: Optional[dict[str, Any]] = None) -> int:
    """
    :param env_id: a key of :data:`PARALLEL_ENV_IDS`.
    :param env_kwargs: arguments of the env factory (default: the entry's).
    :return: the critic group size of the env id's vec env (one copy is made and closed).
    :raises ValueError: when its learning teams have unequal sizes (CoolmanPPO needs one).
    """
    env = make_parallel_env_id(env_id, env_kwargs, n_envs=1, monitor=False)
    try:
        if env.n_agents is None:
            raise ValueError(f"{env_id}: the learning teams have unequal sizes {env.group_sizes}; CoolmanPPO needs one size")
        return int(env.n_agents)
    finally:
        env.close()
