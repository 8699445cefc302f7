"""
Create or resume a study, run trials in it, and summarise it.

A study is identified by its name and storage (see :mod:`sb3_coolman.tuning.storage`); running the same command again
loads it (``load_if_exists``) and continues: finished trials are kept, and trials that a dead or interrupted run left
behind are queued again with the same parameters. As in RL Zoo, ``n_trials`` is what one worker runs (per call), and
``max_total_trials`` caps the study over all workers and runs (``optuna.study.MaxTrialsCallback``); with a cap,
rerunning the same command resumes the study up to it. The study's settings (budget, evaluations, search space, base
hyperparameters, battle) are stored in the study, and resuming with other settings is an error, because trials
trained under different budgets are not comparable.

The summary (:func:`write_summary`) goes to the run folder: ``trials.csv`` and ``trials.md`` (one row per trial),
``param_importances.png`` and ``optimization_history.png`` (``optuna.visualization.matplotlib``), and
``best_hyperparams.yml``, the best trial as an RL Zoo entry that ``examples/train.py --algo coolman_ppo -conf`` takes
as is.
"""

import contextlib
import copy
import csv
import dataclasses
import datetime
import json
import math
import os
import shutil
import socket
import time
import uuid
import warnings
from pathlib import Path
from typing import Any, Callable, Optional, Union

try:
    import fcntl
except ImportError:  # Windows: workers sharing one run folder there may interleave their summary files
    fcntl = None

import optuna
import yaml
from optuna.study import MaxTrialsCallback
from optuna.trial import FrozenTrial, TrialState
from stable_baselines3.common.utils import get_device

from sb3_coolman.common.files import replace_atomically, write_text_atomically
from sb3_coolman.common.precision import machine_summary, precision_name, resolve_precision
from sb3_coolman.provenance import git_commit_paths
from sb3_coolman.tuning.objective import CoolmanObjective, ObjectiveSettings, Trainer
from sb3_coolman.tuning.storage import (
    WORKER_ATTR,
    WORKER_HOST_ATTR,
    WORKER_MACHINE_ATTR,
    WORKER_PID_ATTR,
    WORKER_PRECISION_ATTR,
    embedded_storage_path,
    make_retry_callback,
    make_storage,
    requeue_interrupted_trial,
    restore_embedded_storage,
    snapshot_database,
)
from sb3_coolman.zoo.hyperparams import to_yaml_value

#: Study user attribute holding :meth:`ObjectiveSettings.to_record`.
SETTINGS_ATTR = "sb3_coolman_settings"
#: States that count towards ``max_total_trials``: finished trials, trials running (on any worker) and trials queued
#: (retries of dead workers' trials, which take the place of the trial they retry). A failed trial does not count.
COUNTED_STATES = (TrialState.COMPLETE, TrialState.PRUNED, TrialState.RUNNING, TrialState.WAITING)

SAMPLERS = ("tpe", "random")
PRUNERS = ("median", "none")


@dataclasses.dataclass
class StudyConfig:
    """
    How to run a study (as opposed to :class:`ObjectiveSettings`, what a trial is).

    :param study_name: the study's name in its storage.
    :param run_folder: where the embedded storage (when ``storage`` is ``None``) and the summary go.
    :param n_trials: how many trials this worker starts in this call (RL Zoo's ``--n-trials``); retries of dead
        workers' trials that it finds queued while waiting (``wait_for_running``) are run on top.
    :param max_total_trials: the study-wide cap, over all workers and runs: no trial starts once the study holds this
        many trials in :data:`COUNTED_STATES` (``None``: no cap). Workers that start a trial at the same moment may
        exceed it by one each.
    :param storage: ``None`` for the embedded SQLite file ``<run_folder>/study.db``; an SQLAlchemy URL such as
        ``postgresql://user:password@host:5432/db`` for a study shared by workers on several machines.
    :param sampler: ``"tpe"`` (multivariate TPE with the constant liar, so that parallel workers spread out) or
        ``"random"``.
    :param pruner: ``"median"`` (``MedianPruner`` over the evaluations) or ``"none"``.
    :param n_startup_trials: random trials before TPE models the results, and trials before the median pruner prunes.
    :param n_warmup_evaluations: evaluations of a trial before it can be pruned (default: a third of them, as RL Zoo).
    :param heartbeat_interval: seconds between heartbeats of a running trial.
    :param grace_period: seconds without a heartbeat after which a trial's worker counts as dead (see
        :mod:`sb3_coolman.tuning.storage` for the defaults and why).
    :param max_retry: how many times the trial of a dead or interrupted worker is queued again (``None``: no limit).
    :param timeout: stop starting trials after this many seconds (``None``: no limit).
    :param wait_for_running: once this worker is done, wait for the trials still running on other workers (and run
        the retries of those whose worker dies meanwhile) before returning, so that the study it leaves, and the
        summary written from it, holds no ``RUNNING`` trial.
    :param poll_interval: seconds between two checks while waiting (default: the heartbeat interval, at most 10 s).
    :param results_folder: a second home for the study, typically in the repository (``tune.py --results-dir``):
        after every trial of this worker, and by :func:`mirror_study`, the summary and (with the embedded storage) a
        consistent copy of ``study.db`` go there; a run folder without ``study.db`` starts from that copy
        (:func:`~sb3_coolman.tuning.storage.restore_embedded_storage`), so that a study continues on a new machine
        from what was committed. ``None``: the run folder only.
    :param git_commit: commit the files copied into ``results_folder`` each time (``git commit -- <those files>``,
        nothing else staged is swept in).
    :param worker_index: this worker's index among workers started together on one embedded study (0, 1, ...):
        mixed into the sampler's seed, so that they do not sample the same points (with a shared ``storage`` a random
        token is mixed in instead, since workers on several machines cannot be numbered).
    """

    study_name: str
    run_folder: Union[str, Path]
    n_trials: int
    max_total_trials: Optional[int] = None
    storage: Optional[str] = None
    sampler: str = "tpe"
    pruner: str = "median"
    n_startup_trials: int = 5
    n_warmup_evaluations: Optional[int] = None
    heartbeat_interval: int = 60
    grace_period: Optional[int] = 120
    max_retry: Optional[int] = 3
    timeout: Optional[float] = None
    wait_for_running: bool = True
    poll_interval: Optional[float] = None
    results_folder: Optional[Union[str, Path]] = None
    git_commit: bool = False
    worker_index: int = 0

    def __post_init__(self) -> None:
        self.run_folder = Path(self.run_folder)
        if self.results_folder is not None:
            self.results_folder = Path(self.results_folder)
            if self.results_folder.resolve() == self.run_folder.resolve():
                raise ValueError(
                    f"results_folder is the run folder ({self.run_folder}): its copy of study.db would replace the live "
                    "one. Pass a results folder of its own (tune.py: --results-dir apart from -f)."
                )
        if self.git_commit and self.results_folder is None:
            raise ValueError("git_commit needs a results_folder (tune.py: --git-commit needs --results-dir).")
        if self.n_trials < 1:
            raise ValueError(f"n_trials must be at least 1, got {self.n_trials}.")
        if self.max_total_trials is not None and self.max_total_trials < 1:
            raise ValueError(f"max_total_trials must be at least 1 or None, got {self.max_total_trials}.")
        if self.sampler not in SAMPLERS:
            raise ValueError(f"Unknown sampler {self.sampler!r}; choose one of {list(SAMPLERS)}.")
        if self.pruner not in PRUNERS:
            raise ValueError(f"Unknown pruner {self.pruner!r}; choose one of {list(PRUNERS)}.")
        if self.worker_index < 0:
            raise ValueError(f"worker_index must be non-negative, got {self.worker_index}.")
        if self.n_startup_trials < 0:
            raise ValueError(f"n_startup_trials must be non-negative, got {self.n_startup_trials}.")

    def resolved_poll_interval(self) -> float:
        """Seconds between two checks while waiting for other workers."""
        if self.poll_interval is not None:
            return float(self.poll_interval)
        return float(min(self.heartbeat_interval, 10))


def default_study_name(settings: ObjectiveSettings, search_space: str = "core") -> str:
    """
    A name that the same command always produces (so that rerunning it resumes the study) and that differs when the
    budget does (so that a new budget starts a new study instead of failing the settings check).

    :param settings: the study's settings.
    :param search_space: the search space's name on the command line.
    :return: e.g. ``coolman_ppo-battle-8v8-core-100000``.
    """
    return f"{settings.algo}-{settings.env_id}-{search_space}-{settings.n_timesteps}"


def make_sampler(name: str, seed: Optional[int], n_startup_trials: int) -> optuna.samplers.BaseSampler:
    """
    :param name: ``"tpe"`` or ``"random"``.
    :param seed: the sampler's seed (``None``: fresh entropy).
    :param n_startup_trials: random trials before TPE starts modelling.
    :return: the sampler.
    """
    if name == "tpe":
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)  # multivariate / constant_liar
            return optuna.samplers.TPESampler(
                n_startup_trials=n_startup_trials, seed=seed, multivariate=True, constant_liar=True
            )
    if name == "random":
        return optuna.samplers.RandomSampler(seed=seed)
    raise ValueError(f"Unknown sampler {name!r}; choose one of {list(SAMPLERS)}.")


def make_pruner(name: str, n_startup_trials: int, n_warmup_evaluations: int) -> optuna.pruners.BasePruner:
    """
    :param name: ``"median"`` or ``"none"``.
    :param n_startup_trials: trials to finish before pruning starts.
    :param n_warmup_evaluations: evaluations of a trial that are never pruned; the first pruning decision is taken
        at evaluation ``n_warmup_evaluations + 1``.
    :return: the pruner.
    """
    if n_warmup_evaluations < 0:
        raise ValueError(f"n_warmup_evaluations must be non-negative, got {n_warmup_evaluations}.")
    if name == "median":
        # Steps are evaluation indices 1..n, and MedianPruner never prunes at a step below n_warmup_steps.
        return optuna.pruners.MedianPruner(n_startup_trials=n_startup_trials, n_warmup_steps=n_warmup_evaluations + 1)
    if name == "none":
        return optuna.pruners.NopPruner()
    raise ValueError(f"Unknown pruner {name!r}; choose one of {list(PRUNERS)}.")


def _json_round_trip(value: Any) -> Any:
    return json.loads(json.dumps(value))


def check_study_settings(study: optuna.Study, settings: ObjectiveSettings) -> None:
    """
    Store the settings in a new study, or check that a resumed study was created with the same ones.

    :param study: the study.
    :param settings: this run's settings.
    :raises ValueError: naming the settings that differ, and the two ways out.
    """
    record = _json_round_trip(settings.to_record())
    stored = study.user_attrs.get(SETTINGS_ATTR)
    if stored is None:
        study.set_user_attr(SETTINGS_ATTR, record)
        return
    # studies created before the evaluation protocol was a setting were scored in battles without respawn
    stored = {"eval_respawn": False, **stored}
    differing = sorted(key for key in set(record) | set(stored) if record.get(key) != stored.get(key))
    if differing:
        details = "; ".join(f"{key}: study has {stored.get(key)!r}, this run {record.get(key)!r}" for key in differing)
        raise ValueError(
            f"Study {study.study_name!r} was created with other settings ({details}). Resume it with the same "
            "settings, or start a new study with another --study-name."
        )


#: Sampler-seed distance between two numbered workers (a prime larger than any study's number of trials).
WORKER_SEED_STRIDE = 104_729


def _sampler_seed(
    seed: Optional[int], n_existing_trials: int, shared: bool, token: str, worker_index: int = 0
) -> Optional[int]:
    """
    The sampler's seed for this run: ``seed + n_existing_trials``, so that a resumed run does not replay the random
    startup samples of the first run; workers started together see the same number of trials and would otherwise
    sample the same points, so the worker's index is mixed in, and for a study in a shared storage its token as well.
    """
    if seed is None:
        return None
    value = int(seed) + int(n_existing_trials) + WORKER_SEED_STRIDE * int(worker_index)
    if shared:
        value += int(token[:8], 16)
    return value % (2**32)


def create_or_load_study(config: StudyConfig, settings: ObjectiveSettings) -> optuna.Study:
    """
    Create the study, or load it when it exists, and check its settings.

    :param config: how to run it.
    :param settings: what a trial is.
    :return: the study (its sampler is replaced by :func:`run_study` with a run-specific seed).
    """
    config.run_folder.mkdir(parents=True, exist_ok=True)
    if config.storage is None and config.results_folder is not None:
        restored = restore_embedded_storage(config.run_folder, config.results_folder, config.study_name, config.max_retry)
        if restored is not None:
            print(f"Study {config.study_name!r} restored from {embedded_storage_path(config.results_folder)} "
                  f"({restored} finished trials) into {config.run_folder}.")
    storage = make_storage(
        config.storage, config.run_folder, heartbeat_interval=config.heartbeat_interval,
        grace_period=config.grace_period, max_retry=config.max_retry,
    )
    n_warmup = config.n_warmup_evaluations
    if n_warmup is None:
        n_warmup = settings.n_evaluations // 3
    study = optuna.create_study(
        study_name=config.study_name,
        storage=storage,
        sampler=make_sampler(config.sampler, settings.seed, config.n_startup_trials),
        pruner=make_pruner(config.pruner, config.n_startup_trials, n_warmup),
        direction="maximize",
        load_if_exists=True,
    )
    check_study_settings(study, settings)
    return study


def fail_dead_workers_trials(study: optuna.Study) -> None:
    """
    Fail the running trials whose heartbeat is older than the grace period, and queue them again (what Optuna does
    before each trial it starts; called here while a worker waits for others).

    :param study: the study.
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        optuna.storages.fail_stale_trials(study)


def run_study(
    settings: ObjectiveSettings,
    config: StudyConfig,
    trainer: Optional[Trainer] = None,
    sampler: Optional[Callable[..., dict[str, Any]]] = None,
) -> optuna.Study:
    """
    Run (or resume) a study: start ``config.n_trials`` trials, fewer when the study reaches
    ``config.max_total_trials``; then (``config.wait_for_running``) wait for the trials running on other workers,
    running the retries of those whose worker dies meanwhile.

    :param settings: what a trial is.
    :param config: how to run the study.
    :param trainer: the training-and-evaluation function (default: CoolmanPPO on the battle,
        :func:`sb3_coolman.tuning.objective.train_and_evaluate`).
    :param sampler: the search space (default: :func:`sb3_coolman.tuning.samplers.sample_coolman_params`).
    :return: the study.
    :raises KeyboardInterrupt: after queueing the interrupted trial again (rerun the same command to continue).
    """
    study = create_or_load_study(config, settings)
    objective = CoolmanObjective(settings, trainer=trainer, sampler=sampler)
    retry_callback = make_retry_callback(config.max_retry)
    token = uuid.uuid4().hex
    host = socket.gethostname()
    device = get_device(settings.device)
    machine = machine_summary(cuda=device.type == "cuda")
    auto_precision = precision_name(resolve_precision("auto", device))
    study.sampler = make_sampler(
        config.sampler,
        _sampler_seed(settings.seed, len(study.get_trials(deepcopy=False)), config.storage is not None, token,
                      config.worker_index),
        config.n_startup_trials,
    )
    current_trial: dict[str, Optional[int]] = {"number": None}
    n_run = 0

    def tagged_objective(trial: optuna.Trial) -> float:
        nonlocal n_run
        n_run += 1
        # Tag the trial: while waiting, a worker waits only for the trials of run_study's workers (which have a
        # heartbeat, so that a dead one's trial is failed in the end), not for trials a user started with ``ask``.
        trial.set_user_attr(WORKER_ATTR, token)
        trial.set_user_attr(WORKER_HOST_ATTR, host)
        trial.set_user_attr(WORKER_PID_ATTR, os.getpid())
        trial.set_user_attr(WORKER_MACHINE_ATTR, machine)
        trial.set_user_attr(WORKER_PRECISION_ATTR, auto_precision)
        current_trial["number"] = trial.number
        try:
            value = objective(trial)
        except KeyboardInterrupt:
            raise  # keep the number: the handler below queues this trial again
        except BaseException:
            current_trial["number"] = None
            raise
        current_trial["number"] = None
        return value

    callbacks = [] if config.max_total_trials is None else [MaxTrialsCallback(config.max_total_trials, COUNTED_STATES)]
    if config.results_folder is not None:
        def mirror_after_trial(study: optuna.Study, trial: FrozenTrial) -> None:
            # after each trial of this worker, so that a worker killed at a deadline loses at most the trials still
            # running; a copy that fails (a full disk) must not stop the study, whose run folder holds everything
            try:
                mirror_study(study, objective, config)
            except Exception as error:
                warnings.warn(f"copying study {study.study_name!r} into {config.results_folder} failed: {error!r}")

        callbacks.append(mirror_after_trial)
    deadline = None if config.timeout is None else time.monotonic() + config.timeout
    announced: set[int] = set()
    try:
        fail_dead_workers_trials(study)
        while True:
            remaining = None if deadline is None else deadline - time.monotonic()
            if remaining is not None and remaining <= 0:
                break
            trials = study.get_trials(deepcopy=False)
            n_waiting = sum(trial.state == TrialState.WAITING for trial in trials)
            room = config.max_total_trials is None or (
                sum(trial.state in COUNTED_STATES for trial in trials) < config.max_total_trials)
            n_new = config.n_trials - n_run if room else 0
            if n_new > 0 or n_waiting > 0:
                # Optuna's ask takes queued trials first; MaxTrialsCallback stops the loop at the study-wide cap.
                study.optimize(tagged_objective, n_trials=max(n_new, n_waiting), timeout=remaining, callbacks=callbacks,
                               gc_after_trial=True)
                continue
            running = [trial for trial in trials if trial.state == TrialState.RUNNING and WORKER_ATTR in trial.user_attrs]
            if not running or not config.wait_for_running:
                break
            numbers = {trial.number for trial in running}
            if numbers != announced:
                announced = numbers
                grace = config.grace_period or 2 * config.heartbeat_interval
                print(f"Waiting for trial(s) {sorted(numbers)} of other workers (--no-wait to stop now). A trial whose "
                      f"worker was killed is failed and queued again once its heartbeat is {grace} s old (at most "
                      f"{grace} s from its last heartbeat); then this worker runs it.", flush=True)
            time.sleep(config.resolved_poll_interval())
            fail_dead_workers_trials(study)
    except KeyboardInterrupt:
        number = current_trial["number"]
        if number is not None and requeue_interrupted_trial(study, number, retry_callback):
            print(f"Interrupted: trial {number} is queued again; rerun the same command to continue the study.")
        raise
    untracked = [trial.number for trial in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,))
                 if WORKER_ATTR not in trial.user_attrs]
    if untracked:
        warnings.warn(
            f"Trials {untracked} of study {study.study_name!r} are RUNNING but no sb3_coolman.tuning worker runs them; "
            "if their process is gone, mark them failed with study.tell(number, state=optuna.trial.TrialState.FAIL)."
        )
    return study


# ----------------------------------------------------------------------------------------------------------------------
# Summary
# ----------------------------------------------------------------------------------------------------------------------


def _format_value(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return f"{value:.4g}" if math.isfinite(value) else str(value)
    return str(value)


def trial_rows(study: optuna.Study) -> tuple[list[str], list[dict[str, Any]]]:
    """
    One row per trial, for the CSV and Markdown tables (no pandas needed).

    :param study: the study.
    :return: ``(columns, rows)``.
    """
    trials = study.get_trials(deepcopy=False)
    param_names = sorted({name for trial in trials for name in trial.params})
    columns = ["number", "state", "value", *param_names, "evaluations", "last_evaluation", "duration_s",
               "retry_of", "worker_host", "auto_precision", "note", "datetime_start"]
    rows = []
    for trial in trials:
        # a retry waiting to run inherited its original's attributes: its worker and precision are not known yet
        worker_attrs = {} if trial.state == TrialState.WAITING else trial.user_attrs
        duration = None
        if trial.datetime_start is not None and trial.datetime_complete is not None:
            duration = (trial.datetime_complete - trial.datetime_start).total_seconds()
        note = trial.user_attrs.get("diverged")
        note = f"diverged: {note}" if note else ""
        steps = sorted(trial.intermediate_values)
        rows.append({
            "number": trial.number,
            "state": trial.state.name,
            "value": trial.value if trial.state == TrialState.COMPLETE else None,
            **{name: trial.params.get(name) for name in param_names},
            "evaluations": len(steps),
            "last_evaluation": trial.intermediate_values[steps[-1]] if steps else None,
            "duration_s": None if duration is None else round(duration, 1),
            "retry_of": trial.system_attrs.get("failed_trial"),
            "worker_host": worker_attrs.get(WORKER_HOST_ATTR),
            # none for trials of earlier versions
            "auto_precision": worker_attrs.get(WORKER_PRECISION_ATTR),
            "note": note,
            "datetime_start": trial.datetime_start.isoformat(timespec="seconds") if trial.datetime_start else None,
        })
    return columns, rows


def write_trials_tables(study: optuna.Study, folder: Union[str, Path]) -> tuple[Path, Path]:
    """
    Write ``trials.csv`` (by trial number) and ``trials.md`` (best first).

    :param study: the study.
    :param folder: the output folder.
    :return: the two paths.
    """
    folder = Path(folder)
    columns, rows = trial_rows(study)
    csv_path = folder / "trials.csv"
    with open(csv_path, "w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=columns)
        writer.writeheader()
        for row in rows:
            writer.writerow({key: "" if value is None else value for key, value in row.items()})

    def rank(row: dict[str, Any]) -> tuple:
        # complete trials by value (best first), then pruned by their last evaluation, then the others
        if row["value"] is not None:
            return (0, -row["value"])
        if row["state"] == "PRUNED" and row["last_evaluation"] is not None:
            return (1, -row["last_evaluation"])
        return (2, row["number"])

    md_columns = [column for column in columns if column != "datetime_start"]
    lines = [
        f"# Study `{study.study_name}`",
        "",
        f"{len(rows)} trials; value = mean reward (per agent and step, averaged over the evaluation battles) at the "
        "last evaluation (complete trials only). `auto_precision`: what `precision=\"auto\"` trained the encoders in "
        "on the worker's device (bf16 on a CPU with native bfloat16 and on CUDA, else fp32; blank for trials from "
        "before it was recorded and for retries not run yet).",
        "",
        "| " + " | ".join(md_columns) + " |",
        "|" + "|".join(" --- " for _ in md_columns) + "|",
    ]
    for row in sorted(rows, key=rank):
        lines.append("| " + " | ".join(_format_value(row[column]).replace("|", "\\|") for column in md_columns) + " |")
    md_path = folder / "trials.md"
    md_path.write_text("\n".join(lines) + "\n")
    return csv_path, md_path


def write_plots(study: optuna.Study, folder: Union[str, Path]) -> dict[str, Union[Path, str]]:
    """
    Write ``param_importances.png`` (PED-ANOVA importances, which need no scikit-learn) and
    ``optimization_history.png`` through ``optuna.visualization.matplotlib``.

    :param study: the study.
    :param folder: the output folder.
    :return: plot name -> path, or -> the reason it was not drawn (e.g. fewer than two complete trials).
    """
    import matplotlib.pyplot as plt  # headless machines get Agg automatically; tuning/tune.py asks for it
    from optuna.importance import PedAnovaImportanceEvaluator
    from optuna.visualization import matplotlib as optuna_plots

    folder = Path(folder)
    results: dict[str, Union[Path, str]] = {}
    complete = [trial for trial in study.get_trials(deepcopy=False) if trial.state == TrialState.COMPLETE]
    plots = {
        "param_importances": lambda: optuna_plots.plot_param_importances(study, evaluator=PedAnovaImportanceEvaluator()),
        "optimization_history": lambda: optuna_plots.plot_optimization_history(study),
    }
    for name, plot in plots.items():
        if name == "param_importances" and len(complete) < 2:
            results[name] = f"not drawn: {len(complete)} complete trial(s), importances need at least 2"
            continue
        if not complete:
            results[name] = "not drawn: no complete trial"
            continue
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            try:
                axes = plot()
            except (ValueError, RuntimeError) as error:  # e.g. every complete trial has the same parameters
                results[name] = f"not drawn: {error}"
                continue
        figure = axes.figure
        figure.tight_layout()
        path = folder / f"{name}.png"
        figure.savefig(path, dpi=100)
        plt.close(figure)
        results[name] = path
    return results


def best_trial_entry(study: optuna.Study, objective: CoolmanObjective) -> tuple[FrozenTrial, dict[str, Any]]:
    """
    :param study: the study (at least one complete trial).
    :param objective: the objective it ran (rebuilds the entry when the trial did not store it).
    :return: the best trial and its RL Zoo entry.
    """
    best = study.best_trial
    entry = best.user_attrs.get("hyperparams")
    if entry is None:
        entry = objective.sample_entry(optuna.trial.FixedTrial(best.params, number=best.number))
    return best, copy.deepcopy(entry)


def write_best_hyperparams(
    study: optuna.Study, objective: CoolmanObjective, path: Union[str, Path]
) -> Optional[Path]:
    """
    Write the best trial as an RL Zoo hyperparameter file, keyed by the study's env id: the base entry with the
    trial's values, ``n_timesteps`` kept from the base entry (the full training budget; the tuning budget when the base
    has none), ready for ``python examples/train.py --algo coolman_ppo --env ENV -conf PATH``.

    :param study: the study.
    :param objective: the objective it ran.
    :param path: the YAML path.
    :return: the path, or ``None`` when the study has no complete trial yet.
    """
    if not any(trial.state == TrialState.COMPLETE for trial in study.get_trials(deepcopy=False)):
        return None
    settings = objective.settings
    best, entry = best_trial_entry(study, objective)
    entry.setdefault("n_timesteps", settings.n_timesteps)
    if isinstance(entry["n_timesteps"], float) and entry["n_timesteps"].is_integer():
        entry["n_timesteps"] = int(entry["n_timesteps"])  # YAML's 2e6 is a float; train.py takes either
    entry.setdefault("policy", "CnnPolicy")
    # the env the trials were scored on (the env id's, the base entry's and --env-kwargs), so that train.py trains on it
    entry["env_kwargs"] = {**settings.battle_kwargs, **dict(entry.get("env_kwargs") or {})}
    path = Path(path)
    actions = "greedy" if settings.deterministic_eval else "stochastic"
    if settings.is_battle:
        score = f"mean reward {best.value:.4g} (per agent and step, averaged over the evaluation battles)"
        opponent = settings.battle_kwargs.get("opponent")
        episodes = f"{settings.eval_episodes} evaluation battle(s), {actions} actions, against {opponent!r}"
    else:
        score = f"mean agent return {best.value:.4g} (per episode, averaged over the evaluation episodes)"
        episodes = f"{settings.eval_episodes} evaluation episode(s), {actions} actions"
    header = [
        f"# Best trial of Optuna study {study.study_name!r}: trial {best.number}, {score}",
        f"# (after {settings.n_timesteps} agent-steps; {episodes}).",
        f"# Tuned: {', '.join(sorted(best.params))}. Written {datetime.datetime.now().isoformat(timespec='seconds')}.",
        f"# Train: python examples/train.py --algo {settings.algo} --env {settings.env_id} -conf {path.name}",
    ]
    body = yaml.safe_dump({settings.env_id: to_yaml_value(entry)}, sort_keys=False)
    return write_text_atomically(path, "\n".join(header) + "\n" + body)


def write_summary(study: optuna.Study, objective: CoolmanObjective, folder: Union[str, Path]) -> dict[str, Any]:
    """
    Write the trials tables, the plots and the best trial's YAML into ``folder``.

    :param study: the study.
    :param objective: the objective it ran (for the base entry and the settings).
    :param folder: the output folder (the run folder).
    :return: what was written: ``trials_csv``, ``trials_md``, ``param_importances``, ``optimization_history``,
        ``best_hyperparams`` (a path, or a string saying why it is missing).
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    csv_path, md_path = write_trials_tables(study, folder)
    written: dict[str, Any] = {"trials_csv": csv_path, "trials_md": md_path}
    written.update(write_plots(study, folder))
    best_path = write_best_hyperparams(study, objective, folder / "best_hyperparams.yml")
    written["best_hyperparams"] = best_path if best_path is not None else "not written: no complete trial yet"
    return written


@contextlib.contextmanager
def _folder_lock(folder: Path):
    """Hold an exclusive lock on ``folder`` (a lock file in it), so that workers sharing it write their summary in turn."""
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / ".summary.lock", "a") as handle:
        if fcntl is not None:
            fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            if fcntl is not None:
                fcntl.flock(handle, fcntl.LOCK_UN)


def mirror_study(study: optuna.Study, objective: CoolmanObjective, config: StudyConfig) -> dict[str, Any]:
    """
    Write the summary into the run folder and, with ``config.results_folder``, copy it there with a consistent
    snapshot of the embedded ``study.db`` (committed when ``config.git_commit``), so that a new machine continues the
    study from the copy (see :class:`StudyConfig`). Workers sharing the run folder take turns.

    :param study: the study.
    :param objective: the objective it runs (for the best trial's YAML).
    :param config: where things go.
    :return: what :func:`write_summary` wrote into the run folder.
    """
    with _folder_lock(config.run_folder):
        if config.results_folder is None:
            return write_summary(study, objective, config.run_folder)
        results = Path(config.results_folder)
        results.mkdir(parents=True, exist_ok=True)
        copied = []
        if config.storage is None:  # first: the database is what a new machine needs, the summary can be redrawn
            copied.append(snapshot_database(embedded_storage_path(config.run_folder), embedded_storage_path(results)))
        written = write_summary(study, objective, config.run_folder)
        for path in written.values():
            if isinstance(path, Path):
                copy_to = results / path.name
                copied.append(replace_atomically(copy_to, lambda partial, source=path: shutil.copy2(source, partial)))
        if config.git_commit:
            trials = study.get_trials(deepcopy=False)
            n_done = sum(trial.state in (TrialState.COMPLETE, TrialState.PRUNED) for trial in trials)
            # the files by name: a partial file that a killed worker left behind is never committed
            problem = git_commit_paths(copied, f"tuning {study.study_name}: {n_done} finished trials")
            if problem is not None:
                warnings.warn(f"git commit of {results} failed: {problem}")
    return written
