"""
RL Zoo-style experiment plumbing for the battle: the algorithm and env-id registries, hyperparameter files, the
log-folder layout and the conversion of frequencies from learner agent-steps to vec-env calls.

The scripts under ``examples/`` (``train.py``, ``enjoy.py``, ``evaluate.py``, ``scale.py``, ``plot_curves.py``) are
thin command lines over this module, and follow `RL Baselines3 Zoo <https://github.com/DLR-RM/rl-baselines3-zoo>`_'s
conventions so that its users feel at home:

- one YAML file per algorithm (``examples/hyperparams/<algo>.yml``), keyed by env id; each entry holds the
  algorithm's constructor arguments plus ``n_timesteps``, ``n_envs``, ``policy``, and (an addition of this project)
  ``env_kwargs`` for the battle. ``policy_kwargs`` may be a Python expression string such as
  ``"dict(k_neighbors=2, n_channels=3)"``; ``learning_rate``, ``clip_range`` and ``clip_range_vf`` may be schedules
  written ``lin_<initial value>`` (linear decay to 0, as in RL Zoo);
- ``logs/<algo>/<env id>_<run>/`` holds one run: ``config.yml`` (the hyperparameters used, itself a valid
  hyperparameter file for ``-conf``), ``args.yml``, ``monitor.csv``, ``evaluations.npz``, ``best_model.zip``, the final
  model ``<env id>.zip`` and checkpoints ``rl_model_<agent-steps>_steps.zip``.

Why frequencies need converting: the battle vec env has ``n_envs * n_agents`` slots (one per learner agent, see
:func:`sb3_coolman.envs.make_battle_vec_env`) and SB3 callbacks count ``env.step`` calls, each of which is
``n_envs * n_agents`` learner samples, while ``total_timesteps`` and ``num_timesteps`` already count samples. The
scripts take every frequency in learner agent-steps and convert it with :func:`agent_steps_to_calls`.
"""

import argparse
import copy
import importlib
import inspect
import os
import re
from pathlib import Path
from typing import Any, Callable, Optional, Union

import yaml
from stable_baselines3.common import utils as sb3_utils
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback, EvalCallback
from stable_baselines3.common.vec_env import VecEnvWrapper

# --------------------------------------------------------------------------------------------------------------------
# Algorithms
# --------------------------------------------------------------------------------------------------------------------

#: Algorithm name on the command line -> (module, class). Imported lazily so that one missing piece does not break the
#: others, and so that ``--help`` stays fast.
ALGOS: dict[str, tuple[str, str]] = {
    "coolman_ppo": ("sb3_coolman.coolman", "CoolmanPPO"),
    "ppo": ("stable_baselines3", "PPO"),
    "dqn": ("sb3_coolman.baselines", "BattleDQN"),  # SB3's DQN, exploration counted in battles
    "dgn": ("sb3_coolman.baselines", "DGN"),
}


def get_algo_class(algo: str) -> type[BaseAlgorithm]:
    """
    The class of a registered algorithm.

    :param algo: a key of :data:`ALGOS` (``coolman_ppo``, ``ppo``, ``dqn``, ``dgn``).
    :return: the algorithm class.
    :raises ValueError: for an unknown name (the message lists the known ones).
    :raises ImportError: when the algorithm's module does not provide it (a piece of the project that is missing).
    """
    if algo not in ALGOS:
        raise ValueError(f"Unknown algorithm {algo!r}; choose one of {sorted(ALGOS)}.")
    module_name, class_name = ALGOS[algo]
    module = importlib.import_module(module_name)
    if not hasattr(module, class_name):
        raise ImportError(f"{module_name} has no {class_name}: the {algo!r} algorithm is not available in this install.")
    return getattr(module, class_name)


def _deserialize_policy_class(zip_path: Path) -> Optional[type]:
    """The policy class stored in an SB3 model zip (``None`` when it cannot be read back)."""
    from sb3_coolman.common.save_util import read_model_data, saved_policy_class

    return saved_policy_class(read_model_data(zip_path, check_members=False))


def algo_of_policy_class(policy_class: type) -> Optional[str]:
    """
    Which registered algorithm a policy class belongs to: an exact match of a ``policy_aliases`` entry wins, otherwise
    the algorithm whose alias is the closest ancestor of the class (so a CoolmanPPO policy, which derives from SB3's
    ``ActorCriticPolicy``, is attributed to ``coolman_ppo`` and not to ``ppo``).

    :param policy_class: a policy class.
    :return: the algorithm name, or ``None`` when no registered algorithm matches (or its module is missing).
    """
    best_algo, best_distance = None, None
    for algo in ALGOS:
        try:
            algo_class = get_algo_class(algo)
        except ImportError:
            continue
        for alias in getattr(algo_class, "policy_aliases", {}).values():
            if isinstance(alias, type) and issubclass(policy_class, alias):
                distance = policy_class.__mro__.index(alias)
                if best_distance is None or distance < best_distance:
                    best_algo, best_distance = algo, distance
    return best_algo


def algo_of_saved_model(path: Union[str, Path]) -> Optional[str]:
    """
    Which registered algorithm saved a model zip, read from the policy class stored in it (see
    :func:`algo_of_policy_class`).

    :param path: path to the zip.
    :return: the algorithm name, or ``None`` when no registered algorithm matches (or its module is missing).
    :raises ValueError: when the file is not a readable model zip.
    """
    policy_class = _deserialize_policy_class(Path(path))
    if policy_class is None:
        return None
    return algo_of_policy_class(policy_class)


def check_saved_model(path: Union[str, Path], algo: str) -> Path:
    """
    Check that ``path`` is a model zip saved by ``algo``.

    :param path: path to the zip (``.zip`` may be left out, as in SB3's ``load``).
    :param algo: the algorithm that should have saved it.
    :return: the path, with ``.zip`` added when it was left out.
    :raises FileNotFoundError: when there is no such file.
    :raises ValueError: when the zip was saved by another registered algorithm.
    """
    path = check_saved_model_path(path)
    saved_by = algo_of_saved_model(path)
    if saved_by is not None and saved_by != algo:
        raise ValueError(f"{path} was saved by {saved_by!r}, not by {algo!r}: pass --algo {saved_by}.")
    return path


def load_model(path: Union[str, Path], algo: Optional[str] = None, **kwargs: Any) -> tuple[BaseAlgorithm, str]:
    """
    Load a saved model, guessing its algorithm from the zip when ``algo`` is not given.

    :param path: path to the zip.
    :param algo: the algorithm name, or ``None`` to read it from the zip.
    :param kwargs: passed to the algorithm's ``load`` (``env``, ``device``, ...).
    :return: the model and its algorithm name.
    """
    if algo is None:
        algo = algo_of_saved_model(check_saved_model_path(path))
        if algo is None:
            raise ValueError(f"Cannot tell which algorithm saved {path}; pass it explicitly (one of {sorted(ALGOS)}).")
    path = check_saved_model(path, algo)
    return get_algo_class(algo).load(path, **kwargs), algo


def check_saved_model_path(path: Union[str, Path]) -> Path:
    """
    :param path: path to a model zip (``.zip`` may be left out).
    :return: the existing path, checked to be a readable model zip (:func:`sb3_coolman.common.save_util.read_model_data`).
    :raises FileNotFoundError: when there is no such file.
    :raises ValueError: naming the file and what is wrong with it (not a zip, truncated, corrupt, incomplete).
    """
    from sb3_coolman.common.save_util import read_model_data

    path = Path(path)
    if not path.is_file() and path.with_suffix(".zip").is_file():
        path = path.with_suffix(".zip")
    if not path.is_file():
        raise FileNotFoundError(f"No model at {path}.")
    read_model_data(path)
    return path


# --------------------------------------------------------------------------------------------------------------------
# Environments
# --------------------------------------------------------------------------------------------------------------------

#: Env id -> keyword arguments of :class:`sb3_coolman.envs.BattleEnv`. The paper's battle (Table 2) is 8 v 8 on a
#: 12 x 12 map against a DQN-pretrained team; ``battle-8v8-paper`` is the same game, its entries in the hyperparameter
#: files hold Table 3's values as written. ``battle-14v14`` is Table 1's second training setting (21 x 21 map).
ENV_IDS: dict[str, dict[str, Any]] = {
    "battle-8v8": dict(n_agents=8, n_opponents=8, map_size=12, max_cycles=500, opponent="dqn"),
    # Table 2 as written: it lists no attack_opponent_reward (MAgent's battle pays 0.2 per hit; battle-8v8 keeps it)
    "battle-8v8-paper": dict(n_agents=8, n_opponents=8, map_size=12, max_cycles=500, opponent="dqn",
                             attack_opponent_reward=0.0),
    "battle-14v14": dict(n_agents=14, n_opponents=14, map_size=21, max_cycles=500, opponent="dqn"),
}


#: Env id -> a PettingZoo ``ParallelEnv`` made into a vec env by :func:`sb3_coolman.envs.make_parallel_vec_env`:
#: ``entry_point`` (``"module:function"`` of the env factory), ``env_kwargs`` (its arguments; ``--env-kwargs`` and a
#: hyperparameter entry's ``env_kwargs`` override them) and ``vec_env_kwargs`` (``make_parallel_vec_env``'s: teams,
#: learning teams, position channels). Only ``examples/train.py`` takes these ids; the battle's evaluation scripts do
#: not. ``simple-spread-n3``: MPE's cooperative navigation (``mpe2``, the ``mpe`` extra), 3 agents, one team, 25-step
#: episodes that all end by time limit; obs features 2-3 are the agent's own position. ``battle-v4-selfplay``: MAgent2's
#: stock battle on a 16 x 16 map (6 v 6), both teams learn with one shared policy, a critic group per team;
#: ``minimap_mode=True`` puts the agent's position in the last two channels.
PARALLEL_ENV_IDS: dict[str, dict[str, Any]] = {
    "simple-spread-n3": dict(
        entry_point="mpe2.simple_spread_v4:parallel_env",
        env_kwargs=dict(N=3, max_cycles=25, continuous_actions=False),
        vec_env_kwargs=dict(position_channels=(2, 3)),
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
    from sb3_coolman.envs import make_parallel_vec_env

    if env_id not in PARALLEL_ENV_IDS:
        raise ValueError(f"{env_id!r} is not a PettingZoo env id; choose one of {sorted(PARALLEL_ENV_IDS)}.")
    entry = PARALLEL_ENV_IDS[env_id]
    module_name, function_name = entry["entry_point"].split(":")
    try:
        factory = getattr(importlib.import_module(module_name), function_name)
    except ImportError as error:
        raise ImportError(
            f"{env_id} needs {module_name.split('.')[0]} ({error}); install it with pip install 'sb3_coolman[mpe]' "
            f"(or pip install {module_name.split('.')[0]})."
        ) from None
    factory_kwargs = dict(entry["env_kwargs"] if env_kwargs is None else env_kwargs)

    def env_fn() -> Any:
        return factory(**factory_kwargs)

    return make_parallel_vec_env(env_fn, n_envs=n_envs, seed=seed, **{**entry["vec_env_kwargs"], **kwargs})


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


# --------------------------------------------------------------------------------------------------------------------
# Hyperparameters
# --------------------------------------------------------------------------------------------------------------------

#: Keys of an RL Zoo hyperparameter entry that are not constructor arguments of the algorithm.
SPECIAL_KEYS = ("n_timesteps", "n_envs", "policy", "env_kwargs")
#: RL Zoo keys that make no sense for the battle vec env; a clear error beats a TypeError from the constructor.
UNSUPPORTED_KEYS = ("normalize", "frame_stack", "env_wrapper", "vec_env_wrapper", "callback", "normalize_kwargs")
#: Hyperparameters whose values are mappings (the other mappings in a file are entries keyed by env id).
SPECIAL_DICT_KEYS = ("policy_kwargs", "env_kwargs", "replay_buffer_kwargs")
#: Hyperparameters that may be given as RL Zoo schedules (``lin_<value>``).
SCHEDULE_KEYS = ("learning_rate", "clip_range", "clip_range_vf")


def _eval_namespace() -> dict[str, Any]:
    """Names that may appear in ``policy_kwargs`` strings and in ``key:value`` command-line values."""
    import torch as th
    from torch import nn

    from sb3_coolman.common.torch_layers import GridCNN

    return {"__builtins__": {}, "dict": dict, "list": list, "tuple": tuple, "float": float, "int": int,
            "True": True, "False": False, "None": None, "nn": nn, "th": th, "torch": th, "GridCNN": GridCNN}


def parse_value(text: str) -> Any:
    """
    Parse a command-line value the way RL Zoo does (a Python expression), keeping plain words as strings.

    ``"3"`` -> 3, ``"1e-4"`` -> 0.0001, ``"dict(k_neighbors=3)"`` -> a dict, ``"[64, 64]"`` -> a list,
    ``"scripted"`` or ``"lin_0.2"`` or ``"path/to/model.zip"`` -> the string itself.

    :param text: the value as typed.
    :return: the parsed value.
    """
    try:
        return eval(text, _eval_namespace())  # the user's own command line, as in RL Zoo's StoreDict
    except Exception:
        return text


class StoreDict(argparse.Action):
    """
    ``argparse`` action for ``key:value`` pairs (RL Zoo's ``--hyperparams`` / ``--env-kwargs``): values are parsed by
    :func:`parse_value`.
    """

    def __call__(self, parser, namespace, values, option_string=None):
        result = {}
        for item in values:
            if ":" not in item:
                parser.error(f"{option_string} expects key:value pairs, got {item!r}.")
            key, value = item.split(":", 1)
            # policy_kwargs stay a Python expression string (parsed later by parse_policy_kwargs) so that config.yml
            # records them as given and can be passed back to -conf
            result[key] = value if key == "policy_kwargs" else parse_value(value)
        setattr(namespace, self.dest, result)


def linear_schedule(initial_value: float) -> sb3_utils.LinearSchedule:
    """
    RL Zoo's linear schedule, ``progress_remaining * initial_value`` (from ``initial_value`` down to 0), as SB3's
    :class:`~stable_baselines3.common.utils.LinearSchedule`: unlike a closure it pickles by reference and prints as
    ``LinearSchedule(start=..., end=0.0, end_fraction=1.0)`` in a saved model's data.

    :param initial_value: the value at the start of training.
    :return: the schedule.
    """
    return sb3_utils.LinearSchedule(start=float(initial_value), end=0.0, end_fraction=1.0)


_SCHEDULE_PATTERN = re.compile(r"^lin_(.+)$")


def parse_schedule(key: str, value: Any) -> Union[float, sb3_utils.LinearSchedule, Callable[[float], float]]:
    """
    :param key: the hyperparameter's name (for the error message).
    :param value: a number, or ``"lin_<initial value>"``.
    :return: the number, or a linear schedule.
    """
    if isinstance(value, str):
        match = _SCHEDULE_PATTERN.match(value)
        if match is None:
            try:
                return float(value)
            except ValueError:
                raise ValueError(f"{key}: cannot read {value!r}; give a number or a schedule 'lin_<initial value>'.") from None
        return linear_schedule(float(match.group(1)))
    if isinstance(value, (int, float)):
        return float(value)
    return value


def parse_policy_kwargs(value: Union[str, dict, None]) -> dict[str, Any]:
    """
    :param value: ``None``, a dict, or a Python expression string such as ``"dict(k_neighbors=2)"`` (names available:
        ``dict``, ``nn``, ``th``, ``GridCNN``).
    :return: the policy keyword arguments as a dict.
    """
    if value is None:
        return {}
    if isinstance(value, str):
        try:
            value = eval(value, _eval_namespace())  # RL Zoo's format: policy_kwargs are Python expressions
        except Exception as error:
            raise ValueError(
                f"policy_kwargs: cannot evaluate {value!r} ({error}); write e.g. \"dict(k_neighbors=2)\"."
            ) from None
    if not isinstance(value, dict):
        raise ValueError(f"policy_kwargs must be a dict, got {value!r}.")
    value = dict(value)
    for key, item in value.items():
        # a class written as its import path (e.g. by a tuner that dumps YAML): import it
        if (key.endswith("_class") or key == "activation_fn") and isinstance(item, str):
            value[key] = import_object(item, f"policy_kwargs[{key!r}]")
    return value


def import_object(path: str, what: str) -> Any:
    """
    :param path: ``"package.module.Name"``, or a name of the policy_kwargs namespace (``"GridCNN"``, ``"nn.ReLU"``).
    :param what: what is being imported (for the error message).
    :return: the object.
    """
    namespace = _eval_namespace()
    try:
        return eval(path, namespace)
    except Exception:
        pass
    module_name, _, name = path.rpartition(".")
    try:
        return getattr(importlib.import_module(module_name), name)
    except (ImportError, AttributeError, ValueError):
        raise ValueError(f"{what}: cannot import {path!r}; write it as 'package.module.Name'.") from None


def read_hyperparams_file(path: Union[str, Path]) -> dict[str, Any]:
    """
    Read a hyperparameter file: a YAML file, or (as RL Zoo's ``-conf``) an importable Python module with a dict
    named ``hyperparams``; either way keyed by env id.

    :param path: a ``.yml``/``.yaml`` path or a dotted module name.
    :return: the mapping env id -> hyperparameters.
    """
    path_str = str(path)
    if path_str.endswith((".yml", ".yaml")):
        if not Path(path_str).is_file():
            raise FileNotFoundError(f"No hyperparameter file at {path_str}.")
        with open(path_str) as file:
            try:
                data = yaml.safe_load(file)
            except yaml.YAMLError as error:
                raise ValueError(f"{path_str} is not valid YAML: {yaml_error_summary(error)}.") from None
    else:
        try:
            module = importlib.import_module(path_str)
        except ImportError:
            raise ValueError(
                f"{path_str!r} is neither a .yml/.yaml file nor an importable module with a `hyperparams` dict."
            ) from None
        data = getattr(module, "hyperparams", None)
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ValueError(f"{path_str}: expected a mapping keyed by env id, got {type(data).__name__}.")
    return data


def yaml_error_summary(error: "yaml.YAMLError") -> str:
    """
    :param error: a PyYAML error.
    :return: one line: what is wrong and where (line and column, counted from 1).
    """
    problem = getattr(error, "problem", None) or str(error).splitlines()[0]
    mark = getattr(error, "problem_mark", None) or getattr(error, "context_mark", None)
    context = getattr(error, "context", None)
    where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
    return f"{problem}{where}" + (f" ({context})" if context else "")


def select_hyperparams(data: dict[str, Any], env_id: str, source: str) -> dict[str, Any]:
    """
    The entry of ``env_id`` in a hyperparameter mapping.

    A mapping with no env-id keys at all (the keys are hyperparameter names, as in a file written by hand or by a
    tuner's "best trial" dump) is taken as the entry itself.

    :param data: the mapping read by :func:`read_hyperparams_file`.
    :param env_id: the env id.
    :param source: where the mapping came from (for the error message).
    :return: a copy of the entry.
    :raises ValueError: when there is no entry for ``env_id`` (the message lists the entries there are).
    """
    if env_id in data:
        entry = data[env_id]
        if entry is None:
            entry = {}
        if not isinstance(entry, dict):
            raise ValueError(f"{source}: the entry {env_id!r} must be a mapping of hyperparameters, got {entry!r}.")
        return copy.deepcopy(entry)
    nested_keys = [key for key, value in data.items() if isinstance(value, dict) and key not in SPECIAL_DICT_KEYS]
    if not nested_keys and data:
        return copy.deepcopy(data)
    raise ValueError(f"{source} has no entry for env id {env_id!r}; its entries are {sorted(data)}.")


def load_hyperparams(
    algo: str,
    env_id: str,
    hyperparams_dir: Union[str, Path, None] = None,
    conf_file: Union[str, Path, None] = None,
) -> tuple[dict[str, Any], str]:
    """
    The raw (unparsed) hyperparameters of ``algo`` on ``env_id``, RL Zoo-style.

    :param algo: the algorithm name.
    :param env_id: the env id.
    :param hyperparams_dir: folder with ``<algo>.yml`` (used when ``conf_file`` is ``None``).
    :param conf_file: a hyperparameter file that replaces ``<hyperparams_dir>/<algo>.yml``.
    :return: the entry and the file it came from.
    """
    if conf_file is not None:
        source = str(conf_file)
    else:
        if hyperparams_dir is None:
            raise ValueError("Pass hyperparams_dir (the folder with <algo>.yml) or conf_file.")
        source = str(Path(hyperparams_dir) / f"{algo}.yml")
        if not Path(source).is_file():
            raise FileNotFoundError(f"No hyperparameter file for {algo!r}: {source} does not exist.")
    return select_hyperparams(read_hyperparams_file(source), env_id, source), source


def preprocess_hyperparams(
    hyperparams: dict[str, Any],
    algo_class: Optional[type[BaseAlgorithm]] = None,
) -> tuple[dict[str, Any], dict[str, Any]]:
    """
    Split and parse an RL Zoo entry into the algorithm's constructor arguments and the experiment's settings.

    :param hyperparams: the entry, with command-line overrides already merged in (it is not modified).
    :param algo_class: when given, every remaining key must be an argument of its constructor.
    :return: ``(algo_kwargs, settings)`` where settings holds ``n_timesteps`` (``None`` when missing), ``n_envs``
        (default 1), ``policy`` (default ``"CnnPolicy"``) and ``env_kwargs`` (default ``{}``).
    """
    algo_kwargs = copy.deepcopy(hyperparams)
    unsupported = [key for key in UNSUPPORTED_KEYS if key in algo_kwargs]
    if unsupported:
        raise ValueError(
            f"Hyperparameters {unsupported} are RL Zoo env wrappers that the battle vec env does not support; remove them."
        )
    n_timesteps = algo_kwargs.pop("n_timesteps", None)
    settings = {
        "n_timesteps": None if n_timesteps is None else int(float(n_timesteps)),
        "n_envs": int(algo_kwargs.pop("n_envs", 1)),
        "policy": algo_kwargs.pop("policy", "CnnPolicy"),
        "env_kwargs": dict(algo_kwargs.pop("env_kwargs", None) or {}),
    }
    if settings["n_envs"] < 1:
        raise ValueError(f"n_envs must be at least 1, got {settings['n_envs']}.")
    if "policy_kwargs" in algo_kwargs:
        algo_kwargs["policy_kwargs"] = parse_policy_kwargs(algo_kwargs["policy_kwargs"])
    for key in SCHEDULE_KEYS:
        if key in algo_kwargs:
            algo_kwargs[key] = parse_schedule(key, algo_kwargs[key])
    # YAML has no tuples: RL Zoo converts train_freq [4, "step"] the same way
    if isinstance(algo_kwargs.get("train_freq"), list):
        algo_kwargs["train_freq"] = tuple(algo_kwargs["train_freq"])
    for key in ("buffer_size", "learning_starts", "n_steps", "batch_size", "n_epochs", "gradient_steps",
                "target_update_interval"):
        if isinstance(algo_kwargs.get(key), float) and float(algo_kwargs[key]).is_integer():
            algo_kwargs[key] = int(algo_kwargs[key])  # YAML reads 1e6 as a float
    if algo_class is not None:
        check_constructor_arguments(algo_class, algo_kwargs)
    return algo_kwargs, settings


def check_constructor_arguments(algo_class: type, algo_kwargs: dict[str, Any]) -> None:
    """
    :param algo_class: the algorithm class.
    :param algo_kwargs: the keyword arguments meant for its constructor.
    :raises ValueError: naming the keys that are not arguments of the constructor.
    """
    parameters = inspect.signature(algo_class.__init__).parameters
    if any(parameter.kind is inspect.Parameter.VAR_KEYWORD for parameter in parameters.values()):
        return
    reserved = {"self", "policy", "env", "_init_setup_model"}
    unknown = sorted(set(algo_kwargs) - set(parameters))
    reserved_given = sorted(set(algo_kwargs) & reserved)
    if unknown or reserved_given:
        accepted = sorted(set(parameters) - reserved)
        raise ValueError(
            f"Hyperparameters {unknown + reserved_given} are not arguments of {algo_class.__name__}; "
            f"its arguments are {accepted} (plus n_timesteps, n_envs, policy, env_kwargs)."
        )


def to_yaml_value(value: Any) -> Any:
    """
    A YAML-safe version of a hyperparameter value for ``config.yml`` (RL Zoo writes expression strings too).

    :param value: a parsed or raw value.
    :return: the value when YAML can hold it, its ``repr`` otherwise (classes by their import path).
    """
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, (list, tuple)):
        return [to_yaml_value(item) for item in value]
    if isinstance(value, dict):
        return {str(key): to_yaml_value(item) for key, item in value.items()}
    if isinstance(value, type):
        return f"{value.__module__}.{value.__qualname__}"
    return repr(value)


# --------------------------------------------------------------------------------------------------------------------
# Log folders
# --------------------------------------------------------------------------------------------------------------------


def get_latest_run_id(algo_folder: Union[str, Path], env_id: str) -> int:
    """
    SB3's :func:`~stable_baselines3.common.utils.get_latest_run_id` (the one RL Zoo uses) with the project's argument
    names.

    :param algo_folder: ``<log folder>/<algo>``.
    :param env_id: the env id.
    :return: the largest run number of ``<env id>_<run>`` folders there, 0 when there is none.
    """
    return sb3_utils.get_latest_run_id(str(algo_folder), env_id)


def new_run_folder(log_folder: Union[str, Path], algo: str, env_id: str) -> Path:
    """
    Create ``<log folder>/<algo>/<env id>_<run>`` with the next free run number (runs start at 1, as in RL Zoo).

    :param log_folder: the root log folder (``logs`` by default in the scripts).
    :param algo: the algorithm name.
    :param env_id: the env id.
    :return: the new folder.
    """
    algo_folder = Path(log_folder) / algo
    run_id = get_latest_run_id(algo_folder, env_id) + 1
    while True:
        run_folder = algo_folder / f"{env_id}_{run_id}"
        try:
            run_folder.mkdir(parents=True, exist_ok=False)
            return run_folder
        except FileExistsError:  # another run took this number meanwhile
            run_id += 1


def run_folder(log_folder: Union[str, Path], algo: str, env_id: str, exp_id: int = 0) -> Path:
    """
    :param log_folder: the root log folder.
    :param algo: the algorithm name.
    :param env_id: the env id.
    :param exp_id: the run number, 0 for the latest.
    :return: ``<log folder>/<algo>/<env id>_<exp_id>``.
    :raises FileNotFoundError: when the folder does not exist.
    """
    algo_folder = Path(log_folder) / algo
    if exp_id == 0:
        exp_id = get_latest_run_id(algo_folder, env_id)
        if exp_id == 0:
            raise FileNotFoundError(f"No run of {algo} on {env_id} under {algo_folder}.")
    folder = algo_folder / f"{env_id}_{exp_id}"
    if not folder.is_dir():
        raise FileNotFoundError(f"No run folder {folder}.")
    return folder


def checkpoint_steps(path: Union[str, Path]) -> Optional[int]:
    """
    :param path: a checkpoint path ``.../rl_model_<steps>_steps.zip``.
    :return: the number of agent-steps in its name, ``None`` for other files.
    """
    match = re.match(r"^rl_model_(\d+)_steps\.zip$", Path(path).name)
    return int(match.group(1)) if match else None


def find_model_in_run(
    folder: Union[str, Path],
    env_id: str,
    load_best: bool = False,
    load_checkpoint: Optional[int] = None,
    load_last_checkpoint: bool = False,
) -> Path:
    """
    Pick a model zip inside a run folder, as RL Zoo's ``enjoy.py`` does.

    :param folder: the run folder.
    :param env_id: the env id (the final model is ``<env id>.zip``).
    :param load_best: take ``best_model.zip`` (written by the evaluation callback).
    :param load_checkpoint: take the checkpoint saved after this many agent-steps.
    :param load_last_checkpoint: take the latest checkpoint.
    :return: the zip path.
    """
    folder = Path(folder)
    if load_best:
        path = folder / "best_model.zip"
    elif load_checkpoint is not None:
        path = folder / f"rl_model_{load_checkpoint}_steps.zip"
        if not path.is_file():
            available = sorted(steps for child in folder.iterdir() if (steps := checkpoint_steps(child)) is not None)
            raise FileNotFoundError(f"No checkpoint after {load_checkpoint} steps in {folder}; available: {available}.")
    elif load_last_checkpoint:
        checkpoints = sorted(
            (steps, child) for child in folder.iterdir() if (steps := checkpoint_steps(child)) is not None
        )
        if not checkpoints:
            raise FileNotFoundError(f"No checkpoint in {folder}; train with --save-freq.")
        path = checkpoints[-1][1]
    else:
        path = folder / f"{env_id}.zip"
    if not path.is_file():
        raise FileNotFoundError(f"No model at {path}.")
    return path


def read_run_config(folder: Union[str, Path]) -> dict[str, Any]:
    """
    The ``config.yml`` and ``args.yml`` of a run folder, merged: ``hyperparams`` (the entry used), ``env_kwargs`` (the
    battle keyword arguments used), and the command-line arguments (``algo``, ``env``, ``seed``, ...).

    :param folder: the run folder.
    :return: the merged mapping (empty when the run has no config files).
    """
    folder = Path(folder)
    result: dict[str, Any] = {}
    args_path = folder / "args.yml"
    if args_path.is_file():
        with open(args_path) as file:
            result.update(yaml.safe_load(file) or {})
    config_path = folder / "config.yml"
    if config_path.is_file():
        with open(config_path) as file:
            config = yaml.safe_load(file) or {}
        env_id = result.get("env", next(iter(config), None))
        entry = config.get(env_id, {}) if env_id is not None else {}
        result["hyperparams"] = entry
        result["env_kwargs"] = dict(entry.get("env_kwargs", {}) or {})
    return result


def save_run_config(folder: Union[str, Path], env_id: str, hyperparams: dict[str, Any], args: dict[str, Any]) -> None:
    """
    Write ``config.yml`` (the hyperparameter entry used, keyed by env id, so the file can be passed back to ``-conf``)
    and ``args.yml`` (the command-line arguments).

    :param folder: the run folder.
    :param env_id: the env id.
    :param hyperparams: the entry used (raw strings such as ``lin_3e-4`` kept as they were given).
    :param args: the command-line arguments.
    """
    folder = Path(folder)
    with open(folder / "config.yml", "w") as file:
        yaml.safe_dump({env_id: to_yaml_value(hyperparams)}, file, sort_keys=False)
    with open(folder / "args.yml", "w") as file:
        yaml.safe_dump(to_yaml_value(args), file, sort_keys=False)


def read_monitor_csv(path: Union[str, Path]) -> dict[str, list[float]]:
    """
    Read an SB3 monitor file without pandas (which this project does not depend on).

    :param path: a ``*monitor.csv`` file (first line a ``#{json}`` header, then ``r,l,t,...`` rows).
    :return: column name -> values, in file order.
    """
    import csv

    with open(path) as file:
        first = file.readline()
        if not first.startswith("#"):
            file.seek(0)
        reader = csv.DictReader(file)
        columns: dict[str, list[float]] = {name: [] for name in (reader.fieldnames or [])}
        for row in reader:
            for name, value in row.items():
                try:
                    columns[name].append(float(value))
                except (TypeError, ValueError):
                    columns[name].append(float("nan"))
    return columns


def default_log_folder() -> Path:
    """``$SB3_COOLMAN_LOGS`` when set, else ``./logs``."""
    return Path(os.environ.get("SB3_COOLMAN_LOGS", "logs"))


def run_cli(main: Callable[[Optional[list[str]]], Any], argv: Optional[list[str]] = None, prog: str = "") -> int:
    """
    Run a script's ``main`` and turn the errors of bad input (``ValueError``, ``FileNotFoundError``, ``ImportError``)
    into one clear line on stderr and exit status 2, as ``argparse`` does for bad arguments. Set
    ``SB3_COOLMAN_DEBUG=1`` to get the traceback instead. A run stopped by a signal (:class:`RunInterrupted`) prints
    what it saved and exits with 130 (SIGINT) or 143 (SIGTERM).

    :param main: the script's main function.
    :param argv: its arguments.
    :param prog: the script's name for the message.
    :return: the exit status.
    """
    import sys

    try:
        main(argv)
    except RunInterrupted as interrupted:
        print(f"{prog}: {interrupted}", file=sys.stderr)
        return interrupted.exit_status
    except (ValueError, FileNotFoundError, ImportError) as error:
        if os.environ.get("SB3_COOLMAN_DEBUG"):
            raise
        print(f"{prog}: error: {error}", file=sys.stderr)
        return 2
    return 0


def locate_model(
    algo: Optional[str],
    env_id: str,
    model_path: Union[str, Path, None] = None,
    log_folder: Union[str, Path, None] = None,
    exp_id: int = 0,
    load_best: bool = False,
    load_checkpoint: Optional[int] = None,
    load_last_checkpoint: bool = False,
) -> tuple[Path, str, dict[str, Any]]:
    """
    Find a model either by path or RL Zoo-style (``<log folder>/<algo>/<env id>_<exp id>/``), check which algorithm
    saved it, and read the battle settings it was trained with.

    :param algo: the algorithm; ``None`` reads it from the zip (only with ``model_path``).
    :param env_id: the env id (names the run folder and the final model).
    :param model_path: a model zip; when given, the run folder arguments are ignored.
    :param log_folder: the root log folder.
    :param exp_id: the run number, 0 for the latest.
    :param load_best: take the run's ``best_model.zip``.
    :param load_checkpoint: take the run's checkpoint after this many agent-steps.
    :param load_last_checkpoint: take the run's latest checkpoint.
    :return: the zip path, the algorithm, and the battle keyword arguments of the run (from its ``config.yml``; the
        env id's defaults when the zip is not inside a run folder).
    """
    if model_path is not None:
        path = check_saved_model_path(model_path)
        if algo is None:
            algo = algo_of_saved_model(path)
            if algo is None:
                raise ValueError(f"Cannot tell which algorithm saved {path}; pass --algo (one of {sorted(ALGOS)}).")
        folder = path.parent
    else:
        if algo is None:
            raise ValueError("Pass --algo (and --env, -f, --exp-id) or the path of a model zip.")
        folder = run_folder(log_folder if log_folder is not None else default_log_folder(), algo, env_id, exp_id)
        path = find_model_in_run(folder, env_id, load_best, load_checkpoint, load_last_checkpoint)
    path = check_saved_model(path, algo)
    env_kwargs = get_env_kwargs(env_id)
    env_kwargs.update(read_run_config(folder).get("env_kwargs", {}))
    return path, algo, env_kwargs


def add_model_arguments(parser: argparse.ArgumentParser) -> None:
    """The RL Zoo-style arguments that pick one model (shared with the other scripts)."""
    parser.add_argument("--algo", default=None, help=f"algorithm, one of {sorted(ALGOS)} (default: read from the zip)")
    parser.add_argument("--env", default="battle-8v8", help=f"env id, one of {sorted(ENV_IDS)}")
    parser.add_argument("--model", default=None, help="path of a model zip (instead of the run folder arguments)")
    parser.add_argument("-f", "--log-folder", default=str(default_log_folder()), help="root log folder (default: logs)")
    parser.add_argument("--exp-id", type=int, default=0, help="run number (default: 0, the latest)")
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--load-best", action="store_true", help="load best_model.zip of the run")
    group.add_argument("--load-checkpoint", type=int, default=None, help="load the checkpoint after this many agent-steps")
    group.add_argument("--load-last-checkpoint", action="store_true", help="load the run's latest checkpoint")


def locate_from_args(parser: argparse.ArgumentParser, args: argparse.Namespace) -> tuple[Path, str, dict[str, Any]]:
    """:func:`locate_model` with the arguments of :func:`add_model_arguments` (bad ones end in ``parser.error``)."""
    if args.algo is not None and args.algo not in ALGOS:
        parser.error(f"unknown algorithm {args.algo!r}; choose one of {sorted(ALGOS)}")
    if args.env not in ENV_IDS:
        parser.error(f"unknown env id {args.env!r}; choose one of {sorted(ENV_IDS)}")
    return locate_model(
        args.algo, args.env, args.model, args.log_folder, args.exp_id, args.load_best, args.load_checkpoint,
        args.load_last_checkpoint,
    )


# --------------------------------------------------------------------------------------------------------------------
# Runs that survive: signals, atomic saves, resuming a run in its own folder
# --------------------------------------------------------------------------------------------------------------------

#: Exit status of a run stopped by each signal (128 + the signal's number, as a shell reports it).
SIGNAL_EXIT_STATUS = {"SIGINT": 130, "SIGTERM": 143}
#: Checkpoints kept by default: the latest few (``best_model.zip`` and the final model are kept as well).
DEFAULT_KEEP_CHECKPOINTS = 3


class RunInterrupted(Exception):
    """
    A run was stopped by SIGINT or SIGTERM after saving its model; :func:`run_cli` prints the message and exits with
    ``exit_status`` (130 or 143), so that a wrapper can tell an interrupted run from a finished one.

    :param message: what was saved and how to resume.
    :param exit_status: the process exit status.
    """

    def __init__(self, message: str, exit_status: int) -> None:
        super().__init__(message)
        self.exit_status = exit_status


class SignalStop:
    """
    Context manager that turns the first SIGINT or SIGTERM into a request to stop (``requested`` holds the signal's
    name), which :class:`StopOnSignalCallback` honours at the next environment step, so that the run stops between
    two steps and saves a consistent model. A second signal raises ``KeyboardInterrupt`` at once. The previous
    handlers are restored on exit. Outside the main thread (where Python cannot install handlers) it does nothing.
    """

    def __init__(self) -> None:
        self.requested: Optional[str] = None
        self._previous: dict[int, Any] = {}

    def _handle(self, signum: int, frame: Any) -> None:
        import signal

        name = signal.Signals(signum).name
        if self.requested is not None:
            raise KeyboardInterrupt(f"second signal ({name})")
        self.requested = name
        print(f"\n{name} received: stopping at the next step and saving the model (send it again to stop at once)",
              flush=True)

    def __enter__(self) -> "SignalStop":
        import signal
        import threading

        if threading.current_thread() is threading.main_thread():
            for signum in (signal.SIGINT, signal.SIGTERM):
                self._previous[signum] = signal.signal(signum, self._handle)
        return self

    def __exit__(self, *exc_info: Any) -> None:
        import signal

        for signum, handler in self._previous.items():
            signal.signal(signum, handler)
        self._previous.clear()



class StopOnSignalCallback(BaseCallback):
    """
    Stops ``learn`` at the next environment step once a :class:`SignalStop` has received a signal.

    :param stop: the signal handler.
    """

    def __init__(self, stop: SignalStop) -> None:
        super().__init__()
        self.stop = stop

    def _on_step(self) -> bool:
        return self.stop.requested is None


def save_model_atomically(model: BaseAlgorithm, path: Union[str, Path]) -> Path:
    """
    ``model.save(path)`` through a temporary file renamed into place, so that a kill during the save leaves the previous
    file (or none), never a truncated zip.

    :param model: the model.
    :param path: the ``.zip`` path.
    :return: the path.
    """
    path = Path(path)
    temporary = path.with_name(f".{path.stem}.tmp.zip")
    model.save(temporary)
    os.replace(temporary, path)
    return path


def save_replay_buffer_atomically(model: BaseAlgorithm, path: Union[str, Path]) -> Optional[Path]:
    """
    :param model: an off-policy model (others are skipped).
    :param path: the ``.pkl`` path.
    :return: the path, ``None`` when the model has no replay buffer.
    """
    if getattr(model, "replay_buffer", None) is None or not hasattr(model, "save_replay_buffer"):
        return None
    path = Path(path)
    temporary = path.with_name(f".{path.stem}.tmp.pkl")
    model.save_replay_buffer(temporary)
    os.replace(temporary, path)
    return path


def checkpoint_path(folder: Union[str, Path], steps: int) -> Path:
    """:param folder: the run folder. :param steps: agent-steps. :return: ``<folder>/rl_model_<steps>_steps.zip``."""
    return Path(folder) / f"rl_model_{int(steps)}_steps.zip"


def replay_buffer_checkpoint_path(folder: Union[str, Path], steps: int) -> Path:
    """The replay buffer saved with a checkpoint (SB3's ``CheckpointCallback`` naming)."""
    return Path(folder) / f"rl_model_replay_buffer_{int(steps)}_steps.pkl"


def save_checkpoint(model: BaseAlgorithm, folder: Union[str, Path], save_replay_buffer: bool = False,
                    keep: int = DEFAULT_KEEP_CHECKPOINTS) -> Path:
    """
    Save ``rl_model_<num_timesteps>_steps.zip`` (and its replay buffer), atomically, then delete the older checkpoints
    beyond the ``keep`` latest.

    :param model: the model.
    :param folder: the run folder.
    :param save_replay_buffer: also save the replay buffer (off-policy algorithms).
    :param keep: checkpoints to keep (0 or less: all).
    :return: the checkpoint path.
    """
    path = save_model_atomically(model, checkpoint_path(folder, model.num_timesteps))
    if save_replay_buffer:
        save_replay_buffer_atomically(model, replay_buffer_checkpoint_path(folder, model.num_timesteps))
    prune_checkpoints(folder, keep)
    return path


def list_checkpoints(folder: Union[str, Path]) -> list[tuple[int, Path]]:
    """:param folder: a run folder. :return: ``(agent-steps, path)`` of its checkpoints, oldest first."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    return sorted((steps, child) for child in folder.iterdir() if (steps := checkpoint_steps(child)) is not None)


def prune_checkpoints(folder: Union[str, Path], keep: int) -> list[Path]:
    """
    Delete all but the ``keep`` latest checkpoints of a run folder, with their replay buffers.

    :param folder: the run folder.
    :param keep: checkpoints to keep (0 or less: keep all).
    :return: the deleted files.
    """
    if keep <= 0:
        return []
    deleted = []
    for steps, path in list_checkpoints(folder)[:-keep]:
        for victim in (path, replay_buffer_checkpoint_path(folder, steps)):
            if victim.is_file():
                victim.unlink()
                deleted.append(victim)
    return deleted


class RunCheckpointCallback(BaseCallback):
    """
    SB3's ``CheckpointCallback`` for a run folder: saves ``rl_model_<agent-steps>_steps.zip`` every ``save_freq`` env
    calls, atomically (a kill during the save cannot leave a truncated checkpoint for ``--resume`` to trip on), and
    keeps only the ``keep`` latest.

    :param save_freq: env calls between two checkpoints.
    :param save_path: the run folder.
    :param save_replay_buffer: also save the replay buffer (off-policy algorithms).
    :param keep: checkpoints to keep (0 or less: all).
    :param verbose: 2 prints each save.
    """

    def __init__(self, save_freq: int, save_path: Union[str, Path], save_replay_buffer: bool = False,
                 keep: int = DEFAULT_KEEP_CHECKPOINTS, verbose: int = 0) -> None:
        super().__init__(verbose)
        self.save_freq = save_freq
        self.save_path = Path(save_path)
        self.save_replay_buffer = save_replay_buffer
        self.keep = keep

    def _init_callback(self) -> None:
        # count env calls from the run's start, so that a resumed run keeps the same checkpoint grid
        self.n_calls = self.model.num_timesteps // self.model.get_env().num_envs

    def _on_step(self) -> bool:
        if self.n_calls % self.save_freq == 0:
            path = save_checkpoint(self.model, self.save_path, self.save_replay_buffer, self.keep)
            if self.verbose >= 2:
                print(f"Saving model checkpoint to {path}")
        return True


class SaveBestCallback(BaseCallback):
    """``callback_on_new_best`` of an ``EvalCallback``: saves ``best_model.zip`` atomically. :param path: the zip."""

    def __init__(self, path: Union[str, Path]) -> None:
        super().__init__()
        self.path = Path(path)

    def _on_step(self) -> bool:
        save_model_atomically(self.model, self.path)
        return True



class AgentStepsInfo(VecEnvWrapper):
    """
    Puts the run's step count (learner agent-steps, ``num_timesteps`` after this step) in every info as
    ``agent_steps``, so that a ``VecMonitor`` with ``info_keywords=("agent_steps",)`` writes it in each row of
    ``monitor.csv``: the column that lets a resumed run cut the rows logged after its checkpoint.

    :param venv: the vec env (below the ``VecMonitor``).
    :param start_steps: the run's step count at the start (the checkpoint's, when resuming).
    """

    def __init__(self, venv: Any, start_steps: int = 0) -> None:
        super().__init__(venv)
        self.agent_steps = int(start_steps)

    def reset(self) -> Any:
        return self.venv.reset()

    def step_wait(self) -> Any:
        obs, rewards, dones, infos = self.venv.step_wait()
        self.agent_steps += self.num_envs
        for info in infos:
            info["agent_steps"] = self.agent_steps
        return obs, rewards, dones, infos


def truncate_monitor(path: Union[str, Path], steps: int) -> tuple[int, float]:
    """
    Cut a run's ``monitor.csv`` back to the rows logged up to ``steps`` agent-steps (rows after a resumed checkpoint
    would be logged again), and drop a half-written last line (a kill during a write).

    :param path: the ``monitor.csv``.
    :param steps: the checkpoint's step count.
    :return: the number of rows dropped, and the ``t`` (wall seconds since the run started) of the last row kept, so that
        the continuation's ``t`` goes on from there.
    """
    import csv

    path = Path(path)
    with open(path, newline="") as file:
        header = file.readline()
        rows = list(csv.DictReader(file))
    fieldnames = [name for name in (rows[0].keys() if rows else []) if name is not None]
    if not fieldnames:
        with open(path, newline="") as file:
            file.readline()
            fieldnames = next(csv.reader(file), [])
    kept, dropped, last_t = [], 0, 0.0
    for row in rows:
        try:
            complete = None not in row and all(row.get(name) not in (None, "") for name in ("r", "l", "t"))
            row_steps = float(row["agent_steps"]) if row.get("agent_steps") not in (None, "") else None
            last = float(row["t"]) if complete else None
        except ValueError:
            complete, row_steps = False, None
        if not complete or (row_steps is not None and row_steps > steps):
            dropped += 1
            continue
        kept.append(row)
        last_t = last
    if "agent_steps" not in fieldnames:
        fieldnames.append("agent_steps")  # rows of an older monitor keep an empty value
    temporary = path.with_name(f".{path.name}.tmp")
    with open(temporary, "w", newline="\n") as file:
        file.write(header if header.startswith("#") else "#{}\n")
        writer = csv.DictWriter(file, fieldnames=fieldnames, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(kept)
    os.replace(temporary, path)
    return dropped, last_t


def make_run_monitor(venv: Any, folder: Union[str, Path], start_steps: int = 0) -> Any:
    """
    The training env's ``VecMonitor`` for a run folder, with the ``agent_steps`` column (see :class:`AgentStepsInfo`).
    When ``start_steps > 0`` and the folder has a ``monitor.csv`` (a resumed run), the file is cut back to
    ``start_steps`` and continued: rows are appended and ``t`` goes on from the last row kept.

    :param venv: the training vec env.
    :param folder: the run folder.
    :param start_steps: the run's step count at the start.
    :return: the monitored vec env.
    """
    import time

    from stable_baselines3.common.monitor import ResultsWriter

    from sb3_coolman.envs import BattleVecMonitor

    path = Path(folder) / "monitor.csv"
    resume = start_steps > 0 and path.is_file()
    last_t = truncate_monitor(path, start_steps)[1] if resume else 0.0
    # the battle monitor: a unit's death (respawn) is not the end of its slot's episode
    monitor = BattleVecMonitor(AgentStepsInfo(venv, start_steps), info_keywords=("agent_steps",))
    monitor.t_start = time.time() - last_t
    # VecMonitor always overwrites its file: its ResultsWriter, made here, can append
    monitor.results_writer = ResultsWriter(str(path), header={"t_start": monitor.t_start, "env_id": "None"},
                                           extra_keys=("agent_steps",), override_existing=not resume)
    return monitor



class RunEvalCallback(EvalCallback):
    """
    SB3's ``EvalCallback`` for a run folder that may be resumed: ``evaluations.npz`` is continued (the evaluations up
    to ``start_steps`` are read back, those after it dropped, and new ones appended) instead of overwritten, the best
    mean reward so far is restored (a resumed run does not replace ``best_model.zip`` by a worse model), and both files
    are written atomically.

    :param eval_env: the evaluation env.
    :param log_path: the run folder (``evaluations.npz`` and ``best_model.zip`` go there).
    :param start_steps: the run's step count at the start (0 for a new run).
    :param kwargs: SB3's ``EvalCallback`` arguments (``n_eval_episodes``, ``eval_freq``, ``deterministic``, ...).
    """

    def __init__(self, eval_env: Any, log_path: Union[str, Path], start_steps: int = 0, **kwargs: Any) -> None:
        import numpy as np

        folder = Path(log_path)
        super().__init__(eval_env, log_path=str(folder), best_model_save_path=None,
                         callback_on_new_best=SaveBestCallback(folder / "best_model.zip"), **kwargs)
        self.npz_path = folder / "evaluations.npz"
        # np.savez appends ".npz": SB3 writes to the temporary name, _on_step renames it into place
        self.log_path = str(folder / ".evaluations.tmp")
        if start_steps > 0 and self.npz_path.is_file():
            try:
                with np.load(self.npz_path) as data:
                    keep = data["timesteps"] <= start_steps
                    self.evaluations_timesteps = [int(step) for step in data["timesteps"][keep]]
                    self.evaluations_results = [list(row) for row in data["results"][keep]]
                    self.evaluations_length = [list(row) for row in data["ep_lengths"][keep]]
                    if "successes" in data:
                        self.evaluations_successes = [list(row) for row in data["successes"][keep]]
            except Exception as error:  # a file damaged by a kill in an older version: start the history again
                print(f"WARNING: cannot read {self.npz_path} ({error}); its evaluations are not continued")
            if self.evaluations_results:
                self.best_mean_reward = float(max(np.mean(row) for row in self.evaluations_results))

    def _init_callback(self) -> None:
        super()._init_callback()
        # count env calls from the run's start, so that a resumed run keeps the same evaluation grid
        self.n_calls = self.model.num_timesteps // self.model.get_env().num_envs

    def _on_step(self) -> bool:
        continue_training = super()._on_step()
        temporary = Path(self.log_path + ".npz")
        if temporary.is_file():
            os.replace(temporary, self.npz_path)
        return continue_training


def model_steps(path: Union[str, Path]) -> Optional[int]:
    """:param path: a model zip. :return: its ``num_timesteps``, ``None`` when it is not a readable model zip."""
    from sb3_coolman.common.save_util import saved_num_timesteps

    try:
        return saved_num_timesteps(path)
    except (ValueError, FileNotFoundError):
        return None


def is_run_folder(folder: Union[str, Path]) -> bool:
    """:param folder: a folder. :return: whether ``examples/train.py`` wrote it (it has ``args.yml`` and ``config.yml``)."""
    folder = Path(folder)
    return (folder / "args.yml").is_file() and (folder / "config.yml").is_file()


def latest_model_in_run(folder: Union[str, Path], env_id: str) -> tuple[Path, int, list[Path]]:
    """
    The model a resumed run continues from: the readable one with the most agent-steps among the checkpoints and the
    final model ``<env id>.zip``.

    :param folder: the run folder.
    :param env_id: the env id (names the final model).
    :return: its path, its step count, and the damaged candidates that were passed over (newest first).
    :raises FileNotFoundError: when the folder holds no readable model.
    """
    folder = Path(folder)
    candidates = [path for _, path in list_checkpoints(folder)]
    if (folder / f"{env_id}.zip").is_file():
        candidates.append(folder / f"{env_id}.zip")
    readable, damaged = [], []
    for path in candidates:
        steps = model_steps(path)
        if steps is None:
            damaged.append(path)
        else:
            readable.append((steps, path.name != f"{env_id}.zip", path))
    if not readable:
        raise FileNotFoundError(
            f"No readable model in {folder} to resume from (no checkpoint and no {env_id}.zip"
            + (f"; damaged: {[path.name for path in damaged]}" if damaged else "") + "): start a new run."
        )
    steps, _, path = max(readable)  # at equal steps, prefer a checkpoint (it has the replay buffer beside it)
    return path, steps, damaged[::-1]


class TensorBoardPurge(BaseCallback):
    """
    For a resumed run: at the start of training, reopen the TensorBoard writer with ``purge_step`` so that TensorBoard
    hides the points logged after the checkpoint (after a ``kill -9``) and the curve goes on without a zigzag.

    :param start_steps: the checkpoint's step count.
    """

    def __init__(self, start_steps: int) -> None:
        super().__init__()
        self.start_steps = int(start_steps)

    def _on_training_start(self) -> None:
        from stable_baselines3.common.logger import TensorBoardOutputFormat

        for output in self.model.logger.output_formats:
            if isinstance(output, TensorBoardOutputFormat):
                from torch.utils.tensorboard import SummaryWriter

                log_dir = output.writer.log_dir
                output.writer.close()
                output.writer = SummaryWriter(log_dir=log_dir, purge_step=self.start_steps)

    def _on_step(self) -> bool:
        return True
