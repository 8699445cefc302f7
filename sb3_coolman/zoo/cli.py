"""
Command-line helpers shared by the scripts: ``key:value`` arguments, the RL Zoo-style arguments that pick one model,
clear errors and exit statuses, and signals that stop a run cleanly.
"""

import argparse
import os
from pathlib import Path
from typing import Any, Callable, Optional, Union

from sb3_coolman.zoo.algos import ALGOS, algo_of_saved_model, check_saved_model, check_saved_model_path
from sb3_coolman.zoo.envs import ENV_IDS, get_env_kwargs
from sb3_coolman.zoo.hyperparams import parse_value
from sb3_coolman.zoo.runs import default_log_folder, find_model_in_run, read_run_config, run_folder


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


def unwritable_folder(folder: Optional[Union[str, Path]], flag: str) -> Optional[str]:
    """
    :param folder: a folder an option names (``None``: no folder).
    :param flag: the option, for the message.
    :return: why it cannot be written to (it is a file, or it cannot be made there), ``None`` when it can. Nothing is
        made: a command refused later leaves no folder behind.
    """
    if not folder:
        return None
    path = Path(folder).expanduser().absolute()
    if path.exists() and not path.is_dir():
        return f"{flag} {folder} is a file, not a folder: give a folder"
    existing = next(parent for parent in (path, *path.parents) if parent.exists())
    if not existing.is_dir():
        return f"{flag} {folder}: the folder cannot be made ({existing} is a file); give a folder you can write to"
    if not os.access(existing, os.W_OK | os.X_OK):
        return f"{flag} {folder}: the folder cannot be made ({existing} is not writable); give a folder you can write to"
    return None


def unwritable_file(path: Optional[Union[str, Path]], flag: str) -> Optional[str]:
    """
    Checked before any work, so that an hour of battles is not lost to an output path that cannot be written.

    :param path: an output file an option names (``None``: none).
    :param flag: the option, for the message.
    :return: why it cannot be written (a folder in its place, a parent that is a file or cannot be made), else ``None``.
    """
    if not path:
        return None
    path = Path(path).expanduser()
    if path.is_dir():
        return f"{flag} {path} is a folder: give a file name"
    for parent in (path.parent, *path.parent.parents):
        if parent.exists() and not parent.is_dir():
            return f"{flag} {path}: {parent} is a file, not a folder; give a path in a folder"
    return unwritable_folder(path.parent, f"{flag} {path}: its folder") if str(path.parent) not in ("", ".") else None


def format_value(value: Any) -> str:
    """A value as :class:`StoreDict` reads it back: strings as they are, anything else as a Python literal."""
    return value if isinstance(value, str) else repr(value)


def command_line(parser: argparse.ArgumentParser, values: dict[str, Any]) -> list[str]:
    """
    The arguments that ``parser`` parses back into ``values``: a command line built from the same argument definitions
    that read it, so that a child process gets exactly the options its caller means.

    :param parser: the command's parser.
    :param values: option values by their ``dest`` (as in the parsed namespace); ``None``, ``False`` and empty
        mappings are left to the parser's defaults.
    :return: the arguments, long option names first.
    """
    actions = {action.dest: action for action in parser._actions if action.option_strings}
    argv: list[str] = []
    for dest, value in values.items():
        if dest not in actions:
            raise KeyError(f"{parser.prog} has no option for {dest!r} (known: {sorted(actions)})")
        action = actions[dest]
        flag = max(action.option_strings, key=len)
        if value is None or value is False or (isinstance(value, dict) and not value):
            continue
        if action.nargs == 0:
            argv.append(flag)
        elif isinstance(action, StoreDict):
            argv += [flag, *(f"{key}:{format_value(item)}" for key, item in value.items())]
        elif isinstance(value, (list, tuple)):
            argv += [flag, *map(str, value)]
        else:
            argv += [flag, str(value)]
    return argv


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


#: Exit status of a run stopped by each signal (128 + the signal's number, as a shell reports it).
SIGNAL_EXIT_STATUS = {"SIGINT": 130, "SIGTERM": 143}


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
    two steps and saves a consistent model. A second signal raises ``KeyboardInterrupt`` at once, except after
    :meth:`defer` (the final saves: a save cut short would lose the run's model), when signals only wait for the saves.
    The previous handlers are restored on exit. Outside the main thread (where Python cannot install handlers) it does
    nothing.
    """

    def __init__(self) -> None:
        self.requested: Optional[str] = None
        self._previous: dict[int, Any] = {}
        self._deferring = False

    def defer(self) -> None:
        """From now on a signal does not interrupt: the saves in progress finish first."""
        self._deferring = True

    def _handle(self, signum: int, frame: Any) -> None:
        import signal

        name = signal.Signals(signum).name
        if self._deferring:
            self.requested = self.requested or name
            print(f"\n{name} received while saving: the save finishes first (a few seconds)", flush=True)
            return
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
