"""
Tune CoolmanPPO on the battle with Optuna: the neighbourhood size K, the clip range and the learning rate (and, with
``--search-space full``, the number of heat channels, the diffusion time, ``n_steps`` and ``ent_coef``).

    # one machine, embedded storage (logs/tuning/<study>/study.db); rerun the same command to resume up to 50 trials
    python -m sb3_coolman.tune --env battle-8v8 --max-total-trials 50 --n-timesteps 200000 --n-evaluations 4 --eval-episodes 5

    # any number of workers, on any number of machines, sharing one study of 200 trials through PostgreSQL
    python -m sb3_coolman.tune --env battle-8v8 --max-total-trials 200 --n-timesteps 200000 \\
        --storage postgresql://user:password@db-host:5432/optuna --study-name coolman-k-clip-lr

Each trial trains for ``--n-timesteps`` learner agent-steps, from the base hyperparameters
(``sb3_coolman/hyperparams/coolman_ppo.yml`` or ``-conf FILE``) with the sampled values merged in, and is evaluated
``--n-evaluations`` times (the paper's mean reward per agent and step over ``--eval-episodes`` battles, greedy
actions, with respawn as in Table 4 unless ``--eval-protocol no-respawn``, against the env id's opponent; the same
battles for every trial); the median pruner stops bad
trials after a third of their evaluations, and a diverging trial is pruned. As in RL Zoo, ``--n-trials`` is what this
worker runs, and ``--max-total-trials`` caps the study over all workers and runs (finished, running and queued trials).

The run folder ``<log folder>/tuning/<study name>/`` receives the embedded storage, ``trials.csv``, ``trials.md``,
``param_importances.png``, ``optimization_history.png`` and ``best_hyperparams.yml``; with ``--results-dir DIR``
(e.g. ``docs/results/tuning`` in the repository, ``--git-commit`` to commit it) the same and a consistent copy of
``study.db`` go to ``DIR/<study name>/`` after every trial, and a run folder without ``study.db`` starts from that
copy, so that a study continues on a new machine. ``best_hyperparams.yml`` trains as is:

    python -m sb3_coolman.train --algo coolman_ppo --env battle-8v8 -conf logs/tuning/<study>/best_hyperparams.yml
"""

import argparse
import importlib
import os
import runpy
import signal
import sys
from pathlib import Path
from typing import Any, Callable, Optional

from sb3_coolman.tuning.objective import DEFAULT_ALGO, ObjectiveSettings
from sb3_coolman.tuning.samplers import OPTIONAL_PARAMS, SEARCH_SPACES
from sb3_coolman.tuning.storage import is_rdb_url, journal_storage_error, storage_url
from sb3_coolman.zoo.cli import StoreDict, run_cli
from sb3_coolman.zoo.envs import train_env_ids
from sb3_coolman.zoo.hyperparams import HYPERPARAMS_DIR, load_hyperparams
from sb3_coolman.zoo.runs import default_log_folder

DEFAULT_CONF = HYPERPARAMS_DIR / f"{DEFAULT_ALGO}.yml"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="battle-8v8", help=f"env id, one of {train_env_ids()} (default: battle-8v8)")
    parser.add_argument("--n-trials", type=int, default=50,
                        help="trials this worker runs, as in rl_zoo3 (default: 50); see --max-total-trials")
    parser.add_argument("--max-total-trials", type=int, default=None,
                        help="study-wide cap over all workers and runs: no trial starts once the study holds this many "
                             "finished, running or queued trials (default: none); rerunning the command resumes up to it")
    parser.add_argument("-n", "--n-timesteps", type=int, default=100_000,
                        help="learner agent-steps per trial (default: 100000)")
    parser.add_argument("--n-evaluations", type=int, default=4, help="evaluations per trial, reported to the pruner")
    parser.add_argument("--eval-episodes", type=int, default=5, help="battles per evaluation (default: 5)")
    parser.add_argument("--eval-stochastic", action="store_true", help="sample actions during evaluation")
    parser.add_argument("--eval-protocol", choices=["respawn", "no-respawn"], default="respawn",
                        help="evaluation battles with respawn (default, Table 4's protocol: 500 steps of fighting) or "
                             "ending at a wipe-out")
    parser.add_argument("--storage", default=None,
                        help="postgresql://user:password@host:port/db for workers on several machines (any SQLAlchemy "
                             "URL); default: the embedded SQLite file <run folder>/study.db")
    parser.add_argument("--study-name", default=None,
                        help="study name (default: <algo>-<env>-<search space>-<n timesteps>, the same for the same command)")
    parser.add_argument("-f", "--log-folder", default=str(default_log_folder()),
                        help="root log folder; the run folder is <log folder>/tuning/<study name> (default: logs)")
    parser.add_argument("--results-dir", default=None,
                        help="also keep the study in <results dir>/<study name>/ (e.g. docs/results/tuning in the "
                             "repository): the summary and a consistent copy of study.db after every trial; a run "
                             "folder without study.db starts from that copy, so a new machine continues the study")
    parser.add_argument("--git-commit", action="store_true",
                        help="git-commit the --results-dir folder each time it is written (nothing else staged)")
    parser.add_argument("--worker-index", type=int, default=0,
                        help="this worker's index (0, 1, ...) when several workers start together on one embedded "
                             "study: mixed into the sampler's seed so that they do not sample the same points")
    parser.add_argument("--sampler", choices=("tpe", "random"), default="tpe", help="sampler (default: tpe)")
    parser.add_argument("--pruner", choices=("median", "none"), default="median", help="pruner (default: median)")
    parser.add_argument("--n-startup-trials", type=int, default=5,
                        help="random trials before TPE models, and trials before the pruner prunes (default: 5)")
    parser.add_argument("--n-warmup-evaluations", type=int, default=None,
                        help="evaluations before a trial can be pruned (default: a third of --n-evaluations)")
    parser.add_argument("--seed", type=int, default=0,
                        help="base seed: trial n trains with seed + n; negative for fresh entropy (default: 0)")
    parser.add_argument("--search-space", choices=sorted(SEARCH_SPACES), default="core",
                        help="core: K, clip range, learning rate; full: also " + ", ".join(OPTIONAL_PARAMS))
    parser.add_argument("--include", nargs="+", default=None, choices=OPTIONAL_PARAMS, metavar="PARAM",
                        help=f"optional dimensions to search, instead of --search-space's ({', '.join(OPTIONAL_PARAMS)})")
    parser.add_argument("-conf", "--conf-file", default=None,
                        help=f"base hyperparameter file (default: the preset sb3_coolman/hyperparams/{DEFAULT_CONF.name})")
    parser.add_argument("-params", "--hyperparams", nargs="+", action=StoreDict, default={},
                        help="override base hyperparameters, key:value (e.g. n_envs:2 n_steps:64 batch_size:256)")
    parser.add_argument("--env-kwargs", nargs="+", action=StoreDict, default={},
                        help="override battle arguments, key:value (e.g. opponent:scripted max_cycles:200)")
    parser.add_argument("--heartbeat-interval", type=int, default=60,
                        help="seconds between two heartbeats of a running trial (default: 60)")
    parser.add_argument("--grace-period", type=int, default=120,
                        help="seconds without heartbeat before a trial's worker counts as dead and the trial is "
                             "retried (default: 120, two missed heartbeats)")
    parser.add_argument("--max-retry", type=int, default=3,
                        help="re-queue a dead or interrupted worker's trial at most this many times; negative: no limit")
    parser.add_argument("--timeout", type=float, default=None, help="stop starting trials after this many seconds")
    parser.add_argument("--no-wait", action="store_true",
                        help="return when done, without waiting for the trials running on other workers")
    parser.add_argument("--poll-interval", type=float, default=None, help=argparse.SUPPRESS)
    parser.add_argument("--device", default="auto", help="torch device for the trials' models (default: auto)")
    parser.add_argument("--num-threads", type=int, default=1,
                        help="torch threads per worker (default: 1: workers share the cores; 0: torch's choice)")
    parser.add_argument("--verbose", type=int, default=0, help="SB3 verbosity inside trials (default: 0)")
    parser.add_argument("--summary-only", action="store_true", help="write the summary of the existing study and stop")
    parser.add_argument("--trainer", default=None, metavar="MODULE:FUNCTION",
                        help="training-and-evaluation function replacing CoolmanPPO's "
                             "(sb3_coolman.tuning.objective.train_and_evaluate's signature; MODULE may be a .py path)")
    return parser


def load_callable(spec: str) -> Callable[..., Any]:
    """
    :param spec: ``package.module:function`` or ``path/to/file.py:function``.
    :return: the function.
    """
    if ":" not in spec:
        raise ValueError(f"--trainer expects MODULE:FUNCTION, got {spec!r}.")
    module_name, function_name = spec.rsplit(":", 1)
    if module_name.endswith(".py"):
        path = Path(module_name)
        if not path.is_file():
            raise FileNotFoundError(f"--trainer: no file {path}.")
        function = runpy.run_path(str(path)).get(function_name)
    else:
        try:
            function = getattr(importlib.import_module(module_name), function_name, None)
        except ImportError as error:
            raise ImportError(
                f"--trainer {spec}: {error}; give an importable MODULE:FUNCTION or a path/to/file.py:FUNCTION."
            ) from error
    if not callable(function):
        raise ValueError(f"--trainer: {module_name} has no function {function_name!r}.")
    return function


def storage_problem(storage: Optional[str], run_folder: Path, must_exist: bool = False) -> Optional[str]:
    """
    Look at an SQLite storage before Optuna does (its errors are 100 lines of SQLAlchemy).

    :param storage: ``--storage`` (``None``: the run folder's embedded ``study.db``).
    :param run_folder: the study's run folder.
    :param must_exist: whether the database must exist already (``--summary-only``).
    :return: why the storage cannot be used, ``None`` when it can (or is not SQLite: a server says so itself).
    """
    import sqlite3

    from sb3_coolman.tuning.storage import embedded_storage_path

    if storage is not None and not storage.startswith("sqlite:///"):
        return None
    path = embedded_storage_path(run_folder) if storage is None else Path(storage[len("sqlite:///"):])
    flag = "the run folder's study.db" if storage is None else f"--storage {storage}"
    if storage is not None and not path.parent.is_dir():
        return f"{flag}: the folder {path.parent} does not exist; create it or give a database in an existing folder"
    if not path.exists():
        return f"{flag}: {path} does not exist; run without --summary-only to start the study" if must_exist else None
    with open(path, "rb") as file:
        if file.read(16) != b"SQLite format 3\x00":
            return (f"{flag}: {path} is not an SQLite database (another file, or one cut short); move it away to start "
                    "a new study, or give the right file")
    try:
        with sqlite3.connect(f"file:{path}?mode=ro", uri=True) as connection:
            check = connection.execute("PRAGMA quick_check").fetchone()[0]
    except sqlite3.DatabaseError as error:
        check = str(error)
    if check != "ok":
        return (f"{flag}: {path} is damaged ({check}); restore it from the --results-dir copy, or move it away to "
                "start a new study")
    return None


def _raise_keyboard_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


def main(argv: Optional[list[str]] = None) -> int:
    """
    :param argv: command-line arguments (default: ``sys.argv[1:]``).
    :return: the exit status (130 when interrupted, after re-queueing the running trial and writing the summary).
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.env not in train_env_ids():
        parser.error(f"unknown env id {args.env!r}; choose one of {train_env_ids()}")
    if args.storage is not None and "://" not in args.storage:
        parser.error(journal_storage_error(args.storage))
    if args.storage is not None and not is_rdb_url(args.storage):
        parser.error(f"--storage {args.storage!r}: expected an SQLAlchemy URL such as postgresql://user:password@host:port/db")
    if args.git_commit and args.results_dir is None:
        parser.error("--git-commit commits the --results-dir folder: pass --results-dir too (e.g. docs/results/tuning)")

    # Matplotlib only writes PNG files here: no display needed.
    os.environ.setdefault("MPLBACKEND", "Agg")
    if args.num_threads:
        import torch

        torch.set_num_threads(args.num_threads)

    from sb3_coolman.tuning.objective import CoolmanObjective, check_base_entry
    from sb3_coolman.tuning.study import StudyConfig, create_or_load_study, default_study_name, mirror_study, run_study

    conf_file = args.conf_file if args.conf_file is not None else DEFAULT_CONF
    base_hyperparams, source = load_hyperparams(DEFAULT_ALGO, args.env, conf_file=conf_file)
    base_hyperparams.update(args.hyperparams)
    include = tuple(args.include) if args.include is not None else SEARCH_SPACES[args.search_space]
    search_space = args.search_space if args.include is None else "+".join(["core", *include])
    settings = ObjectiveSettings(
        env_id=args.env,
        n_timesteps=args.n_timesteps,
        n_evaluations=args.n_evaluations,
        eval_episodes=args.eval_episodes,
        base_hyperparams=base_hyperparams,
        env_kwargs=args.env_kwargs,
        include=include,
        deterministic_eval=not args.eval_stochastic,
        eval_respawn=args.eval_protocol == "respawn",
        seed=None if args.seed < 0 else args.seed,
        device=args.device,
        verbose=args.verbose,
    )
    study_name = args.study_name or default_study_name(settings, search_space)
    config = StudyConfig(
        study_name=study_name,
        run_folder=Path(args.log_folder) / "tuning" / study_name,
        n_trials=args.n_trials,
        max_total_trials=args.max_total_trials,
        storage=args.storage,
        sampler=args.sampler,
        pruner=args.pruner,
        n_startup_trials=args.n_startup_trials,
        n_warmup_evaluations=args.n_warmup_evaluations,
        heartbeat_interval=args.heartbeat_interval,
        grace_period=args.grace_period,
        max_retry=None if args.max_retry < 0 else args.max_retry,
        timeout=args.timeout,
        wait_for_running=not args.no_wait,
        poll_interval=args.poll_interval,
        results_folder=None if args.results_dir is None else Path(args.results_dir) / study_name,
        git_commit=args.git_commit,
        worker_index=args.worker_index,
    )
    problem = storage_problem(args.storage, config.run_folder, must_exist=args.summary_only)
    if problem:
        raise ValueError(problem)
    trainer = load_callable(args.trainer) if args.trainer else None
    if trainer is None and not args.summary_only:
        check_base_entry(settings)
    objective = CoolmanObjective(settings, trainer=trainer)
    where = storage_url(args.storage, config.run_folder)
    print(f"Study {study_name!r} in {where}; base hyperparameters from {source}; run folder {config.run_folder}")

    status = 0
    if args.summary_only:
        import optuna

        names = optuna.study.get_all_study_names(storage=where)
        if study_name not in names:
            raise ValueError(f"no study {study_name!r} in {where} (it holds {names or 'none'}); run without "
                             "--summary-only to start it, or give its --study-name")
        study = create_or_load_study(config, settings)
    else:
        # SIGTERM (a scheduler preempting the job) is handled like Ctrl-C: the running trial is queued again.
        signal.signal(signal.SIGTERM, _raise_keyboard_interrupt)
        study = None
        try:
            study = run_study(settings, config, trainer=trainer)
        except KeyboardInterrupt:
            status = 130
            study = create_or_load_study(config, settings)
    written = mirror_study(study, objective, config)
    finished = sum(trial.state.name in ("COMPLETE", "PRUNED") for trial in study.get_trials(deepcopy=False))
    cap = "" if args.max_total_trials is None else f" (cap: {args.max_total_trials})"
    print(f"{finished} finished trials in study {study_name!r}{cap}")
    for name, value in written.items():
        print(f"  {name}: {value}")
    if isinstance(written.get("best_hyperparams"), Path):
        best = study.best_trial
        print(f"Best trial {best.number}: value {best.value:.4g}, params {best.params}")
        print(f"Train it: python -m sb3_coolman.train --algo {DEFAULT_ALGO} --env {args.env} "
              f"-conf {written['best_hyperparams']}")
    if status == 130:
        print("Interrupted: rerun the same command to continue the study.")
    return status


def cli(argv: Optional[list[str]] = None) -> int:
    """Run :func:`main`, turning bad-input errors into one clear line and exit status 2 (as sb3_coolman.train)."""
    status = {"code": 0}

    def run(arguments: Optional[list[str]]) -> None:
        status["code"] = main(arguments)

    error_status = run_cli(run, argv, prog="sb3_coolman.tune")
    return error_status or status["code"]


if __name__ == "__main__":
    sys.exit(cli())
