"""
Run folders, RL Zoo's layout: ``<log folder>/<algo>/<env id>_<run>/`` holds one run: ``monitor.csv``,
``evaluations.npz``, ``best_model.zip``, the final model ``<env id>.zip``, checkpoints
``rl_model_<agent-steps>_steps.zip``, and the run's settings ``config.yml`` (the hyperparameters used) and
``args.yml`` (the command line).
"""

import inspect
import os
import re
from pathlib import Path
from typing import Any, Optional, Union

import yaml
from stable_baselines3.common import utils as sb3_utils
from stable_baselines3.common.base_class import BaseAlgorithm

from sb3_coolman.common.files import replace_atomically, save_model_atomically, save_replay_buffer_atomically
from sb3_coolman.zoo.algos import model_steps
from sb3_coolman.zoo.hyperparams import to_yaml_value


def run_id_of_folder(folder: Union[str, Path]) -> int:
    """
    :param folder: a run folder ``<env id>_<run>``.
    :return: its run number.
    :raises ValueError: when the name does not end in ``_<number>``.
    """
    name = Path(folder).name
    run_id = name.rsplit("_", 1)[-1]
    if "_" not in name or not run_id.isdigit():
        raise ValueError(f"{folder} is not a run folder <env id>_<run number>.")
    return int(run_id)


def tensorboard_run_name(algo_class: type) -> str:
    """
    :param algo_class: the algorithm class.
    :return: the name SB3 gives its TensorBoard runs, the default ``tb_log_name`` of its ``learn`` (what RL Zoo's runs
        get): ``PPO``, ``CoolmanPPO``, ``DQN`` (``BattleDQN`` keeps SB3's ``learn``), ``DGN``; the class name when
        ``learn`` has none.
    """
    parameter = inspect.signature(algo_class.learn).parameters.get("tb_log_name")
    if parameter is not None and isinstance(parameter.default, str):
        return parameter.default
    return algo_class.__name__


def tensorboard_run_folder(tensorboard_log: Union[str, Path], env_id: str, algo_class: type, run_id: int) -> Path:
    """
    The TensorBoard folder of a run, RL Zoo's layout: ``<tensorboard log>/<env id>/<algo name>_<run>``, numbered as
    the run folder (so ``--resume`` goes on writing into it).

    :param tensorboard_log: the ``-tb`` folder.
    :param env_id: the env id.
    :param algo_class: the algorithm class (names the run, see :func:`tensorboard_run_name`).
    :param run_id: the run folder's number.
    :return: the folder.
    """
    return Path(tensorboard_log) / env_id / f"{tensorboard_run_name(algo_class)}_{int(run_id)}"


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
        path = checkpoint_path(folder, load_checkpoint)
        if not path.is_file():
            available = [steps for steps, _ in list_checkpoints(folder)]
            raise FileNotFoundError(f"No checkpoint after {load_checkpoint} steps in {folder}; available: {available}.")
    elif load_last_checkpoint:
        checkpoints = list_checkpoints(folder)
        if not checkpoints:
            raise FileNotFoundError(f"No checkpoint in {folder}; train with --save-freq.")
        path = checkpoints[-1][1]
    else:
        path = folder / f"{env_id}.zip"
    if not path.is_file():
        raise FileNotFoundError(f"No model at {path}.")
    return path


#: The files that hold a run's settings: the hyperparameters used and the command line.
SETTINGS_FILES = ("config.yml", "args.yml")


def run_settings_folder(folder: Union[str, Path], env_id: Optional[str] = None) -> Path:
    """
    Where a run folder keeps ``config.yml`` and ``args.yml``: ``<run>/<env id>/``, RL Zoo's place (where rl_zoo3's
    ``get_saved_hyperparams`` and ``enjoy`` look for them), or the run folder itself for runs written before the
    project followed it.

    :param folder: the run folder.
    :param env_id: the env id (default: read from the folder's name ``<env id>_<run>``).
    :return: the folder holding the files; for a run that has none yet, ``<run>/<env id>/`` (where new runs write them).
    """
    folder = Path(folder)
    candidates = [folder / env_id] if env_id else []
    candidates.append(folder / folder.name.rsplit("_", 1)[0])
    for candidate in candidates:
        if (candidate / "config.yml").is_file():
            return candidate
    if (folder / "config.yml").is_file():
        return folder
    found = sorted(child for child in folder.iterdir() if (child / "config.yml").is_file()) if folder.is_dir() else []
    return found[0] if len(found) == 1 else candidates[0]


def read_run_config(folder: Union[str, Path]) -> dict[str, Any]:
    """
    The ``config.yml`` and ``args.yml`` of a run folder (in either layout, see :func:`run_settings_folder`), merged:
    ``hyperparams`` (the entry used), ``env_kwargs`` (the battle keyword arguments used), and the command-line
    arguments (``algo``, ``env``, ``seed``, ...).

    :param folder: the run folder.
    :return: the merged mapping (empty when the run has no config files).
    """
    settings = run_settings_folder(folder)
    result: dict[str, Any] = {}
    args_path = settings / "args.yml"
    if args_path.is_file():
        with open(args_path) as file:
            result.update(yaml.safe_load(file) or {})
    config_path = settings / "config.yml"
    if config_path.is_file():
        with open(config_path) as file:
            config = yaml.safe_load(file) or {}
        env_id = result.get("env", next(iter(config), None))
        entry = config.get(env_id, {}) if env_id is not None else {}
        result["hyperparams"] = entry
        result["env_kwargs"] = dict(entry.get("env_kwargs", {}) or {})
    return result


def save_run_config(folder: Union[str, Path], env_id: str, hyperparams: dict[str, Any], args: dict[str, Any]) -> Path:
    """
    Write ``config.yml`` (the hyperparameter entry used, keyed by env id, so the file can be passed back to ``-conf``)
    and ``args.yml`` (the command-line arguments) into ``<run>/<env id>/`` (RL Zoo's place), or over the files of a
    run written in the older layout (see :func:`run_settings_folder`).

    :param folder: the run folder.
    :param env_id: the env id.
    :param hyperparams: the entry used (raw strings such as ``lin_3e-4`` kept as they were given).
    :param args: the command-line arguments.
    :return: the folder the files were written to.
    """
    settings = run_settings_folder(folder, env_id)
    settings.mkdir(parents=True, exist_ok=True)
    with open(settings / "config.yml", "w") as file:
        yaml.safe_dump({env_id: to_yaml_value(hyperparams)}, file, sort_keys=False)
    with open(settings / "args.yml", "w") as file:
        yaml.safe_dump(to_yaml_value(args), file, sort_keys=False)
    return settings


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


#: Checkpoints kept by default: the latest, what a resume needs (``best_model.zip`` and the final model are kept as well).
DEFAULT_KEEP_CHECKPOINTS = 1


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

    def write_rows(partial: Path) -> None:
        with open(partial, "w", newline="\n") as file:
            file.write(header if header.startswith("#") else "#{}\n")
            writer = csv.DictWriter(file, fieldnames=fieldnames, extrasaction="ignore")
            writer.writeheader()
            writer.writerows(kept)

    replace_atomically(path, write_rows)
    return dropped, last_t


def is_run_folder(folder: Union[str, Path]) -> bool:
    """
    :param folder: a folder.
    :return: whether ``examples/train.py`` wrote it (it has ``args.yml`` and ``config.yml``, in either layout).
    """
    settings = run_settings_folder(folder)
    return all((settings / name).is_file() for name in SETTINGS_FILES)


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
