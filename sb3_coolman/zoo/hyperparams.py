"""
Hyperparameter files in RL Baselines3 Zoo's format: one YAML file per algorithm keyed by env id (the presets are
``sb3_coolman/hyperparams/<algo>.yml``), or a Python module with a ``hyperparams`` dict; each entry holds the algorithm's
constructor arguments plus ``n_timesteps``, ``n_envs``, ``policy``, and (an addition of this project) ``env_kwargs``.
``policy_kwargs`` may be a Python expression string such as ``"dict(k_neighbors=2, n_channels=3)"``;
``learning_rate``, ``clip_range`` and ``clip_range_vf`` may be schedules written ``lin_<initial value>`` (linear decay
to 0, as in RL Zoo).
"""

import copy
import importlib
import inspect
import re
from pathlib import Path
from typing import Any, Callable, Optional, Union

import yaml
from stable_baselines3.common import utils as sb3_utils
from stable_baselines3.common.base_class import BaseAlgorithm

#: Keys of an RL Zoo hyperparameter entry that are not constructor arguments of the algorithm.
SPECIAL_KEYS = ("n_timesteps", "n_envs", "policy", "env_kwargs")


#: RL Zoo keys that make no sense for the battle vec env; a clear error beats a TypeError from the constructor.
UNSUPPORTED_KEYS = ("normalize", "frame_stack", "env_wrapper", "vec_env_wrapper", "callback", "normalize_kwargs")


#: Hyperparameters whose values are mappings (the other mappings in a file are entries keyed by env id).
SPECIAL_DICT_KEYS = ("policy_kwargs", "env_kwargs", "replay_buffer_kwargs")


#: The presets shipped with the package, one file per algorithm keyed by env id (RL Zoo's ``hyperparams/``).
HYPERPARAMS_DIR = Path(__file__).resolve().parent.parent / "hyperparams"


#: Hyperparameters that may be given as RL Zoo schedules (``lin_<value>``).
SCHEDULE_KEYS = ("learning_rate", "clip_range", "clip_range_vf")


def _eval_namespace() -> dict[str, Any]:
    """Names that may appear in ``policy_kwargs`` strings and in ``key:value`` command-line values."""
    import torch as th
    from torch import nn

    from sb3_coolman.common.precision import fast_adam_kwargs
    from sb3_coolman.common.torch_layers import GridCNN

    # fast_adam_kwargs: SB3's PPO/DQN get the Adam step CoolmanPPO and DGN use ("optimizer_kwargs=fast_adam_kwargs()")
    return {"__builtins__": {}, "dict": dict, "list": list, "tuple": tuple, "float": float, "int": int,
            "True": True, "False": False, "None": None, "nn": nn, "th": th, "torch": th, "GridCNN": GridCNN,
            "fast_adam_kwargs": fast_adam_kwargs}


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
    Read a hyperparameter file, keyed by env id, in one of RL Zoo's three forms (``-conf``): a YAML file, a Python
    file (``.py``, run as a script) that defines a dict named ``hyperparams``, or the dotted name of an importable
    module with such a dict.

    :param path: a ``.yml``/``.yaml`` or ``.py`` path, or a dotted module name.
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
    elif path_str.endswith(".py"):
        data = read_python_hyperparams(path_str)
    else:
        try:
            module = importlib.import_module(path_str)
        except ImportError:
            raise ValueError(
                f"{path_str!r} is neither a .yml/.yaml/.py file nor an importable module with a `hyperparams` dict."
            ) from None
        data = getattr(module, "hyperparams", None)
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ValueError(f"{path_str}: expected a mapping keyed by env id, got {type(data).__name__}.")
    return data


def read_python_hyperparams(path: Union[str, Path]) -> Any:
    """
    The ``hyperparams`` of a Python hyperparameter file, as rl_zoo3 reads a ``-conf x.py``: the file is run as a
    script (its values may be any Python object: classes in ``policy_kwargs``, schedules as callables).

    :param path: the ``.py`` file.
    :return: its ``hyperparams`` value.
    :raises FileNotFoundError: when there is no such file.
    :raises ValueError: when running it fails or it defines no ``hyperparams``.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"No hyperparameter file at {path}.")
    namespace: dict[str, Any] = {"__file__": str(path), "__name__": f"hyperparams_{path.stem}"}
    try:
        exec(compile(path.read_text(), str(path), "exec"), namespace)  # the user's own file, as rl_zoo3 runs it
    except Exception as error:
        raise ValueError(f"{path}: running it failed ({type(error).__name__}: {error}).") from None
    if "hyperparams" not in namespace:
        raise ValueError(f"{path} defines no `hyperparams` dict (keyed by env id).")
    return namespace["hyperparams"]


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

    A mapping with no env-id keys at all (the keys are hyperparameter names, as in a file a user wrote or a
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
        (default 1), ``policy`` (default ``"CnnPolicy"``), ``env_kwargs`` (default ``{}``) and ``league`` (the
        :class:`~sb3_coolman.envs.League` arguments plus ``snapshot_every`` of league training; ``None``: none).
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
        "league": algo_kwargs.pop("league", None),
    }
    if settings["league"] is not None and not isinstance(settings["league"], dict):
        raise ValueError(
            f"league must be a mapping of League arguments plus snapshot_every (e.g. league: {{fixed_weight: 0.5, "
            f"max_snapshots: 8, snapshot_every: 10}}), got {settings['league']!r}."
        )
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
