"""
Tests of sb3_coolman.tuning and tuning/tune.py with the embedded (SQLite, with Optuna's heartbeat) storage.

The real objective (CoolmanPPO trained on the battle, evaluated with ``evaluate_battle``) runs in the tests that
check learning-side behaviour: three tiny trials, a divergence injected into the real training loop, and the YAML
it writes training through ``examples/train.py``. The tests of the storage machinery (resume, dead-worker retry,
interrupts) swap only the trainer for :func:`cheap_trainer` (``trainer=`` / ``--trainer``): everything they check
(study creation and loading, settings check, heartbeats, retries, the trial budget, the summary) is in
:func:`sb3_coolman.tuning.run_study` and runs unchanged, while a trial costs milliseconds instead of seconds.
"""

import contextlib
import copy
import csv
import dataclasses
import math
import os
import shutil
import signal
import sqlite3
import subprocess
import sys
import threading
import time
from pathlib import Path

import optuna
import pytest
import yaml
from optuna.trial import TrialState

from sb3_coolman import zoo
from sb3_coolman.common.precision import auto_cpu_precision, cpu_model_name
from sb3_coolman.provenance import git_commit_paths
from sb3_coolman.tuning import (
    CoolmanObjective,
    ObjectiveSettings,
    StudyConfig,
    run_study,
    sample_coolman_params,
    trial_entry,
    write_summary,
)
from sb3_coolman.tuning.objective import DivergenceError, merge_policy_kwargs, train_and_evaluate
from sb3_coolman.tuning.storage import (
    embedded_storage_path,
    finished_trials,
    make_storage,
    snapshot_database,
    sqlite_url,
)
from sb3_coolman.tuning.study import _sampler_seed, check_study_settings, make_sampler, trial_rows
from sb3_coolman.zoo.hyperparams import HYPERPARAMS_DIR, parse_policy_kwargs, parse_schedule, select_hyperparams

REPO_ROOT = Path(__file__).resolve().parent.parent
TUNE = REPO_ROOT / "tuning" / "tune.py"
TRAIN = REPO_ROOT / "examples" / "train.py"

optuna.logging.set_verbosity(optuna.logging.WARNING)

#: A battle and a CoolmanPPO small enough for a trial of a few seconds on one core: one copy, 16-step rollouts
#: (16 x 8 = 128 agent-steps), short battles against the scripted opponent (no checkpoint needed).
TINY_HYPERPARAMS = {"n_envs": 1, "n_steps": 16, "batch_size": 64, "n_epochs": 1}
TINY_ENV_KWARGS = {"opponent": "scripted", "max_cycles": 30}


def cheap_trainer(entry, settings, report, seed):
    """
    A stand-in for :func:`~sb3_coolman.tuning.objective.train_and_evaluate` with its signature: a smooth score of
    the sampled values (best at K = 3, clip 0.2, learning rate 1e-4), reported ``n_evaluations`` times.
    ``CHEAP_TRIAL_SECONDS`` makes each trial last that long (so a process can be killed in the middle of one);
    ``CHEAP_INTERRUPT_TRIAL`` raises KeyboardInterrupt in that trial's first evaluation (as Ctrl-C would);
    ``CHEAP_BARRIER_DIR`` / ``CHEAP_BARRIER_COUNT`` hold every trial until that many processes have started one.
    """
    learning_rate = parse_schedule("learning_rate", entry["learning_rate"])
    learning_rate = learning_rate(1.0) if callable(learning_rate) else learning_rate
    k_neighbors = parse_policy_kwargs(entry["policy_kwargs"])["k_neighbors"]
    target = -((math.log10(learning_rate) + 4) ** 2) - 10 * (float(entry["clip_range"]) - 0.2) ** 2 - abs(k_neighbors - 3)
    barrier = os.environ.get("CHEAP_BARRIER_DIR")
    if barrier:  # wait until CHEAP_BARRIER_COUNT worker processes are inside a trial (so that each one runs trials)
        Path(barrier, str(os.getpid())).touch()
        deadline = time.monotonic() + 120
        while len(os.listdir(barrier)) < int(os.environ["CHEAP_BARRIER_COUNT"]) and time.monotonic() < deadline:
            time.sleep(0.05)
    pause = float(os.environ.get("CHEAP_TRIAL_SECONDS", "0")) / settings.n_evaluations
    interrupt_trial = os.environ.get("CHEAP_INTERRUPT_TRIAL")
    score = target
    for index in range(1, settings.n_evaluations + 1):
        time.sleep(pause)
        if interrupt_trial is not None and int(interrupt_trial) == seed - settings.seed:  # the trial's number
            raise KeyboardInterrupt
        score = target * (0.5 + 0.5 * index / settings.n_evaluations)
        report(index, score, {"mean_reward": score})
    return score


def cheap_settings(**overrides) -> ObjectiveSettings:
    kwargs = dict(
        env_id="battle-8v8", n_timesteps=1024, n_evaluations=2, eval_episodes=1,
        base_hyperparams={**zoo.load_hyperparams("coolman_ppo", "battle-8v8", REPO_ROOT / "examples" / "hyperparams")[0],
                          **TINY_HYPERPARAMS},
        env_kwargs=dict(TINY_ENV_KWARGS), seed=0,
    )
    kwargs.update(overrides)
    return ObjectiveSettings(**kwargs)


def states(study):
    return [trial.state for trial in study.get_trials(deepcopy=False)]


def n_finished(study):
    return sum(state in (TrialState.COMPLETE, TrialState.PRUNED) for state in states(study))


# ----------------------------------------------------------------------------------------------------------------------
# Search space and trial entries
# ----------------------------------------------------------------------------------------------------------------------


def test_sampler_ranges_and_optional_dimensions():
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    for _ in range(30):
        trial = study.ask()
        params = sample_coolman_params(trial, n_agents=8, include=("n_channels", "n_steps"), max_n_steps=64)
        assert 1 <= params["policy_kwargs"]["k_neighbors"] <= 7
        assert 0.05 <= params["clip_range"] <= 0.6
        assert 1e-6 <= params["learning_rate"] <= 3e-3
        assert 1 <= params["policy_kwargs"]["n_channels"] <= 4
        assert params["n_steps"] in (16, 32, 64)
        assert "ent_coef" not in params and "diffusion_time" not in params["policy_kwargs"]
        study.tell(trial, 0.0)
    # the core space holds exactly the three dimensions
    core = sample_coolman_params(optuna.trial.FixedTrial({"k_neighbors": 2, "clip_range": 0.6, "learning_rate": 0.9e-5}))
    assert core == {"clip_range": 0.6, "learning_rate": 0.9e-5, "policy_kwargs": {"k_neighbors": 2}}
    with pytest.raises(ValueError, match="Unknown optional search dimensions"):
        sample_coolman_params(study.ask(), include=("gamma",))
    with pytest.raises(ValueError, match="raise --n-timesteps"):
        sample_coolman_params(study.ask(), include=("n_steps",), max_n_steps=8)


def test_trial_entry_keeps_schedule_form_and_other_policy_kwargs():
    base = {"n_envs": 1, "n_steps": 16, "batch_size": 64, "learning_rate": "lin_3e-4", "clip_range": 0.2,
            "policy_kwargs": "dict(k_neighbors=2, n_channels=3, position_channels=(7, 8))"}
    settings = cheap_settings(base_hyperparams=base)
    sampled = {"learning_rate": 2e-5, "clip_range": 0.3, "policy_kwargs": {"k_neighbors": 4}}
    entry = trial_entry(sampled, settings)
    assert entry["learning_rate"] == "lin_2e-05"
    assert entry["clip_range"] == 0.3
    assert parse_policy_kwargs(entry["policy_kwargs"]) == {"k_neighbors": 4, "n_channels": 3,
                                                               "position_channels": (7, 8)}
    assert settings.base_hyperparams["learning_rate"] == "lin_3e-4"  # the base is not modified
    # expressions without a YAML form survive the merge as written
    merged = merge_policy_kwargs("dict(activation_fn=nn.ReLU, k_neighbors=2)", {"k_neighbors": 5})
    assert merged == "dict(activation_fn=nn.ReLU, k_neighbors=5)"
    with pytest.raises(ValueError, match="keyword-only"):
        merge_policy_kwargs("{'k_neighbors': 2}", {"k_neighbors": 5})
    # a sampled n_steps smaller than the base batch lowers the batch to the rollout size
    base = {**settings.base_hyperparams, "batch_size": 4096}
    entry = trial_entry({**sampled, "n_steps": 16}, cheap_settings(base_hyperparams=base))
    assert entry["batch_size"] == 16 * 1 * 8


def test_bad_settings_are_clear_errors():
    with pytest.raises(ValueError, match="Unknown env id"):
        cheap_settings(env_id="battle-3v3")
    with pytest.raises(ValueError, match="n_evaluations"):
        cheap_settings(n_evaluations=0)
    with pytest.raises(ValueError, match="Unknown sampler"):
        StudyConfig(study_name="s", run_folder="x", n_trials=1, sampler="cmaes")
    with pytest.raises(ValueError, match="grace_period"):
        make_storage("postgresql://nobody@127.0.0.1:1/db", "x", heartbeat_interval=10, grace_period=5)
    with pytest.raises(ValueError, match="Unsupported storage URL"):
        make_storage("redis://localhost", "x")
    with pytest.raises(ValueError, match=r"old/study.journal is a file path, not a storage URL: .*sqlite:///"):
        make_storage("old/study.journal", "x")
    with pytest.raises(ValueError, match="max_total_trials"):
        StudyConfig(study_name="s", run_folder="x", n_trials=1, max_total_trials=0)


# ----------------------------------------------------------------------------------------------------------------------
# Objective: pruning and divergence
# ----------------------------------------------------------------------------------------------------------------------


def test_nan_score_prunes_instead_of_failing(tmp_path):
    def nan_after_one_evaluation(entry, settings, report, seed):
        report(1, -1.0)
        report(2, float("nan"))
        raise AssertionError("report must have stopped the trial")

    settings = cheap_settings()
    config = StudyConfig(study_name="nan", run_folder=tmp_path, n_trials=2, pruner="none")
    study = run_study(settings, config, trainer=nan_after_one_evaluation)
    assert states(study) == [TrialState.PRUNED, TrialState.PRUNED]
    trial = study.trials[0]
    assert "non-finite score nan" in trial.user_attrs["diverged"]
    assert trial.intermediate_values == {1: -1.0}  # the finite evaluation is kept for the pruner and TPE


def test_median_pruner_stops_bad_trials(tmp_path):
    settings = cheap_settings(n_evaluations=4)
    config = StudyConfig(study_name="prune", run_folder=tmp_path, n_trials=12, sampler="random", n_startup_trials=3,
                         n_warmup_evaluations=1)
    study = run_study(settings, config, trainer=cheap_trainer)
    assert n_finished(study) == 12
    pruned = [trial for trial in study.trials if trial.state == TrialState.PRUNED]
    assert pruned, "with 12 random trials some fall below the median"
    assert all(2 <= max(trial.intermediate_values) < 4 for trial in pruned)  # pruned after warm-up, before the end


# ----------------------------------------------------------------------------------------------------------------------
# Storage: resume, dead workers, interrupts
# ----------------------------------------------------------------------------------------------------------------------


def test_resume_keeps_finished_trials_and_reaches_the_total(tmp_path):
    settings = cheap_settings()
    config = StudyConfig(study_name="resume", run_folder=tmp_path, n_trials=10, max_total_trials=3)
    first = run_study(settings, config, trainer=cheap_trainer)
    assert embedded_storage_path(tmp_path).is_file()  # the embedded storage: <run folder>/study.db
    before = [(trial.number, trial.state, trial.value, trial.params) for trial in first.trials]
    assert len(before) == 3
    # the same command again: the cap is reached, nothing to do
    assert len(run_study(settings, config, trainer=cheap_trainer).trials) == 3
    # a larger cap continues the same study
    config.max_total_trials = 5
    second = run_study(settings, config, trainer=cheap_trainer)
    after = [(trial.number, trial.state, trial.value, trial.params) for trial in second.trials]
    assert after[:3] == before and n_finished(second) == 5
    # the resumed sampler does not replay the first run's random startup points
    assert after[3][3] != before[0][3]
    # without a cap, --n-trials is per worker (as in rl_zoo3): each run adds that many
    config.max_total_trials, config.n_trials = None, 2
    assert n_finished(run_study(settings, config, trainer=cheap_trainer)) == 7
    # resuming under another budget is refused: its trials would not be comparable
    with pytest.raises(ValueError, match="n_timesteps: study has 1024, this run 2048"):
        run_study(cheap_settings(n_timesteps=2048), config, trainer=cheap_trainer)


def test_keyboard_interrupt_requeues_the_running_trial(tmp_path, monkeypatch):
    settings = cheap_settings()
    config = StudyConfig(study_name="interrupt", run_folder=tmp_path, n_trials=10, max_total_trials=4)
    monkeypatch.setenv("CHEAP_INTERRUPT_TRIAL", "2")
    with pytest.raises(KeyboardInterrupt):
        run_study(settings, config, trainer=cheap_trainer)
    study = optuna.load_study(study_name="interrupt", storage=make_storage(None, tmp_path))
    assert states(study) == [TrialState.COMPLETE, TrialState.COMPLETE, TrialState.FAIL, TrialState.WAITING]
    assert study.trials[3].params == study.trials[2].params
    monkeypatch.delenv("CHEAP_INTERRUPT_TRIAL")
    resumed = run_study(settings, config, trainer=cheap_trainer)
    assert n_finished(resumed) == 4 and resumed.trials[3].state == TrialState.COMPLETE


def _run_cli(args, env_extra=None, **kwargs):
    env = {**os.environ, "PYTHONUNBUFFERED": "1", **(env_extra or {})}
    return subprocess.Popen([sys.executable, str(TUNE), *args], cwd=REPO_ROOT, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, **kwargs)


def _cheap_cli_args(log_folder, n_trials, study_name="killed"):
    # heartbeats every second, a worker is dead after 3 s of silence (defaults: 60 s and 120 s)
    return ["--n-trials", str(n_trials), "-n", "1024", "--n-evaluations", "2", "--eval-episodes", "1", "-f",
            str(log_folder), "--study-name", study_name, "--trainer", f"{Path(__file__)}:cheap_trainer",
            "-params", "n_envs:1", "n_steps:16", "batch_size:64", "--env-kwargs", "opponent:scripted",
            "--heartbeat-interval", "1", "--grace-period", "3"]


def _study_exists(database: Path, study_name: str) -> bool:
    """Whether tune.py has created the study, read without creating anything: an Optuna connection opened while the
    worker creates the schema would race it for Optuna's tables (CI failed on that once)."""
    if not database.exists():
        return False
    try:
        with contextlib.closing(sqlite3.connect(f"{database.resolve().as_uri()}?mode=ro", uri=True, timeout=5)) as connection:
            return connection.execute("SELECT 1 FROM studies WHERE study_name = ?", (study_name,)).fetchone() is not None
    except sqlite3.DatabaseError:  # no tables yet, or the file is being created
        return False


def test_cli_killed_mid_trial_then_rerun_retries_it(tmp_path):
    """SIGKILL through the real command line: the heartbeat fails the killed trial, the rerun retries it."""
    args = _cheap_cli_args(tmp_path, n_trials=4)
    run_folder = tmp_path / "tuning" / "killed"
    process = _run_cli(args, {"CHEAP_TRIAL_SECONDS": "1.5"})
    database = run_folder / "study.db"
    killed_number, finished_before = None, None
    deadline = time.monotonic() + 90
    try:
        while time.monotonic() < deadline and killed_number is None:
            time.sleep(0.3)
            if process.poll() is not None:
                pytest.fail(f"tune.py ended before it could be killed:\n{process.stdout.read()}")
            if not _study_exists(database, "killed"):
                continue
            trials = optuna.load_study(study_name="killed", storage=sqlite_url(database)).get_trials(deepcopy=False)
            # with its parameters sampled already: a trial killed before has none to be retried with
            running = [t for t in trials if t.state == TrialState.RUNNING and t.user_attrs.get("worker_pid") == process.pid
                       and t.params]
            done = [t for t in trials if t.state == TrialState.COMPLETE]
            if running and done:
                process.send_signal(signal.SIGKILL)
                process.wait(10)
                killed_number = running[0].number
                finished_before = [(t.number, t.value, t.params) for t in done]
    finally:
        if process.poll() is None:
            process.kill()
            process.wait(10)
    assert killed_number is not None, "no trial was seen running in time"
    study = optuna.load_study(study_name="killed", storage=sqlite_url(database))
    assert study.trials[killed_number].state == TrialState.RUNNING  # what a killed worker leaves

    # the rerun fails the killed trial once its heartbeat is 3 s old (at a trial's start, or waiting before it
    # returns), and retries it
    rerun = _run_cli(_cheap_cli_args(tmp_path, n_trials=2), {"CHEAP_TRIAL_SECONDS": "0"})
    output, _ = rerun.communicate(timeout=120)
    assert rerun.returncode == 0, output
    assert f"Trial {killed_number} of study 'killed' failed: no heartbeat" in output, output
    study = optuna.load_study(study_name="killed", storage=sqlite_url(database))
    assert study.trials[killed_number].state == TrialState.FAIL
    assert TrialState.RUNNING not in states(study) and TrialState.WAITING not in states(study)
    retries = [t for t in study.trials if t.system_attrs.get("failed_trial") == killed_number]
    assert len(retries) == 1 and retries[0].state == TrialState.COMPLETE
    assert retries[0].params == study.trials[killed_number].params
    assert retries[0].user_attrs["worker_pid"] == rerun.pid
    # the retry is one of the rerun's 2 trials when the killed trial was stale already at the rerun's start (imports
    # take seconds), one more when the rerun had to wait for the grace period to end
    assert n_finished(study) in (len(finished_before) + 2, len(finished_before) + 3)
    for number, value, params in finished_before:  # finished trials are never lost
        assert study.trials[number].value == value and study.trials[number].params == params
    for name in ("trials.csv", "trials.md", "best_hyperparams.yml", "param_importances.png"):
        assert (run_folder / name).is_file(), name


def test_cli_two_workers_share_the_embedded_study(tmp_path):
    """Two local workers on one study.db (SQLite serialises their writes): the study-wide cap holds over both."""
    barrier = tmp_path / "barrier"
    barrier.mkdir()
    args = [*_cheap_cli_args(tmp_path, n_trials=10, study_name="shared"), "--max-total-trials", "4"]
    env = {"CHEAP_TRIAL_SECONDS": "0.4", "CHEAP_BARRIER_DIR": str(barrier), "CHEAP_BARRIER_COUNT": "2"}
    workers = [_run_cli([*args, "--worker-index", str(index)], env) for index in range(2)]
    outputs = [worker.communicate(timeout=120)[0] for worker in workers]
    for worker, output in zip(workers, outputs):
        assert worker.returncode == 0, output
    study = optuna.load_study(study_name="shared", storage=sqlite_url(tmp_path / "tuning" / "shared" / "study.db"))
    assert 4 <= n_finished(study) <= 5 and set(states(study)) <= {TrialState.COMPLETE, TrialState.PRUNED}
    assert {trial.user_attrs["worker_pid"] for trial in study.trials} == {worker.pid for worker in workers}


def test_workers_started_together_sample_different_points_by_their_index():
    """Workers that load one study at the same moment see the same trials, so with the same seed they would sample
    the same startup points: their indices keep them apart, and one worker alone stays reproducible."""

    def first_point(worker_index, n_existing=2):
        seed = _sampler_seed(0, n_existing, False, "f" * 32, worker_index)
        study = optuna.create_study(direction="maximize", sampler=make_sampler("tpe", seed, n_startup_trials=5))
        return seed, sample_coolman_params(study.ask())

    (seed_0, point_0), (seed_1, point_1) = first_point(0), first_point(1)
    assert seed_0 != seed_1 and point_0 != point_1
    assert first_point(0) == (seed_0, point_0)  # the same worker again: the same point
    assert first_point(0, n_existing=3)[1] != point_0  # a resumed study does not replay its startup points
    with pytest.raises(ValueError, match="worker_index must be non-negative"):
        StudyConfig(study_name="x", run_folder="unused", n_trials=1, worker_index=-1)


def test_cli_worker_index_reaches_the_sampler_seed(tmp_path, monkeypatch):
    import sb3_coolman.tuning.study as study_module

    seen = []
    original = study_module._sampler_seed

    def recording(*args):
        seen.append(args[-1])
        return original(*args)

    monkeypatch.setattr(study_module, "_sampler_seed", recording)
    assert _load_tune_module().cli([*_cheap_cli_args(tmp_path, n_trials=1, study_name="indexed"), "--worker-index", "3"]) == 0
    assert seen == [3]


def _load_tune_module():
    from sb3_coolman import tune

    return tune


def test_cli_rejects_bad_input(tmp_path, capsys):
    tune = _load_tune_module()
    with pytest.raises(SystemExit) as exit_info:  # argparse's own errors
        tune.cli(["--env", "battle-3v3", "-f", str(tmp_path)])
    assert exit_info.value.code == 2 and "unknown env id 'battle-3v3'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        tune.cli(["--storage", "redis://localhost", "-f", str(tmp_path)])
    assert "expected an SQLAlchemy URL such as postgresql://" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        tune.cli(["--storage", "logs/tuning/x/study.journal", "-f", str(tmp_path)])
    assert "is a file path, not a storage URL" in capsys.readouterr().err
    # errors found past argparse (here: a budget too small for one rollout) are one line and status 2, too
    status = tune.cli(["-n", "64", "--n-trials", "1", "-f", str(tmp_path), "--trainer", f"{Path(__file__)}:cheap_trainer"])
    assert status == 2 and "raise --n-timesteps" in capsys.readouterr().err


def _git(repo, *args):
    return subprocess.run(["git", "-C", str(repo), *args], capture_output=True, text=True, check=True).stdout


def _git_repo(path):
    path.mkdir(parents=True, exist_ok=True)
    _git(path, "init", "-q")
    _git(path, "config", "user.email", "t@example.com")
    _git(path, "config", "user.name", "t")
    return path


def _trial_record(study):
    return [(trial.number, trial.state, trial.value, trial.params) for trial in study.get_trials(deepcopy=False)]


def test_results_folder_keeps_the_study_and_a_new_machine_continues_from_it(tmp_path, capsys):
    """The copy in the results folder (what the repository keeps) is written after every trial; a run folder that
    is gone (a new machine) starts from it, and the study goes on up to its cap with nothing lost."""
    settings = cheap_settings()
    results = tmp_path / "repo" / "docs" / "tuning" / "kept"
    config = StudyConfig(study_name="kept", run_folder=tmp_path / "machine1" / "kept", n_trials=10, max_total_trials=3,
                         results_folder=results)
    first = run_study(settings, config, trainer=cheap_trainer)
    before = _trial_record(first)
    assert len(before) == 3
    copy_path = embedded_storage_path(results)
    assert len(finished_trials(copy_path, "kept")) == 3  # written after each trial, so complete already here
    for name in ("trials.csv", "trials.md", "best_hyperparams.yml", "param_importances.png"):
        assert (results / name).is_file(), name
    assert not list(results.glob(".*"))  # no partial copy left

    # a new machine: no run folder; the same study continues from the copy up to a larger cap
    config = dataclasses.replace(config, run_folder=tmp_path / "machine2" / "kept", max_total_trials=5)
    second = run_study(settings, config, trainer=cheap_trainer)
    assert "Study 'kept' restored from" in capsys.readouterr().out
    after = _trial_record(second)
    assert after[:3] == before and n_finished(second) == 5
    assert len(finished_trials(copy_path, "kept")) == 5

    # an older run folder beside a newer copy is refused, and neither file is touched
    stale = tmp_path / "machine3" / "kept"
    stale.mkdir(parents=True)
    shutil.copy2(embedded_storage_path(config.run_folder), stale / "study.db")
    stale_config = dataclasses.replace(config, run_folder=stale, max_total_trials=6)
    run_study(settings, dataclasses.replace(stale_config, results_folder=None), trainer=cheap_trainer)  # 6 there now
    stale_bytes = (stale / "study.db").read_bytes()
    newer = dataclasses.replace(config, run_folder=tmp_path / "machine2" / "kept", max_total_trials=7)
    run_study(settings, newer, trainer=cheap_trainer)  # the copy: 7, of which the stale folder lacks trial 6
    copy_bytes = copy_path.read_bytes()
    with pytest.raises(ValueError, match=r"lacks 1 of the 7 finished trials .* \(numbers \[6\]\)"):
        run_study(settings, stale_config, trainer=cheap_trainer)
    assert (stale / "study.db").read_bytes() == stale_bytes and copy_path.read_bytes() == copy_bytes
    # a run folder holding every finished trial of the copy goes on as usual
    assert n_finished(run_study(settings, dataclasses.replace(newer, max_total_trials=8), trainer=cheap_trainer)) == 8

    with pytest.raises(ValueError, match=r"its copy of study\.db would replace the live one"):
        dataclasses.replace(config, results_folder=config.run_folder)


def test_restored_copy_requeues_the_trials_that_were_running(tmp_path, capsys):
    """A copy taken while a trial ran (here one asked for and never told, before its first heartbeat, which no
    heartbeat check would ever fail) restores with that trial failed and queued again, run first, same parameters."""
    settings = cheap_settings()
    results = tmp_path / "repo" / "running"
    config = StudyConfig(study_name="running", run_folder=tmp_path / "machine1", n_trials=10, max_total_trials=2,
                         results_folder=results)
    run_study(settings, config, trainer=cheap_trainer)
    copied = optuna.load_study(study_name="running", storage=sqlite_url(embedded_storage_path(results)))
    orphan = copied.ask()
    sample_coolman_params(orphan)
    orphan_params = orphan.params
    assert states(copied)[-1] == TrialState.RUNNING
    del copied

    restored = run_study(settings, dataclasses.replace(config, run_folder=tmp_path / "machine2", max_total_trials=3),
                         trainer=cheap_trainer)
    assert "Trials [2] of study 'running' were running when" in capsys.readouterr().out
    assert states(restored) == [TrialState.COMPLETE, TrialState.COMPLETE, TrialState.FAIL, TrialState.COMPLETE]
    assert restored.trials[3].params == orphan_params and restored.trials[3].system_attrs["failed_trial"] == 2


def test_interrupted_cli_leaves_its_queued_trial_in_the_copy_and_git_commits_it(tmp_path, monkeypatch):
    """Ctrl-C through tune.py: the interrupted trial is queued again in the copy as well, and committed; a new
    machine runs it first, with the same parameters."""
    repo = _git_repo(tmp_path / "repo")
    (repo / "other.txt").write_text("staged, not ours")
    _git(repo, "add", "other.txt")
    tune = _load_tune_module()
    monkeypatch.chdir(repo)  # --results-dir relative to the checkout, as in the README
    args = [*_cheap_cli_args(tmp_path / "machine1", n_trials=5, study_name="carried"), "--max-total-trials", "4",
            "--results-dir", "tuning", "--git-commit"]
    monkeypatch.setenv("CHEAP_INTERRUPT_TRIAL", "2")
    assert tune.cli(args) == 130
    monkeypatch.delenv("CHEAP_INTERRUPT_TRIAL")
    copy_path = repo / "tuning" / "carried" / "study.db"
    study = optuna.load_study(study_name="carried", storage=sqlite_url(copy_path))
    assert states(study) == [TrialState.COMPLETE, TrialState.COMPLETE, TrialState.FAIL, TrialState.WAITING]
    queued_params = study.trials[3].params
    # one commit after each finished trial, and one when the command ends (the interrupted trial queued again)
    assert _git(repo, "log", "--format=%s").splitlines() == [
        "tuning carried: 2 finished trials", "tuning carried: 2 finished trials", "tuning carried: 1 finished trials"]
    assert "tuning/carried/study.db" in _git(repo, "show", "--name-only", "--format=").split()
    assert "A  other.txt" in _git(repo, "status", "--short")  # not swept into the commits
    assert _git(repo, "status", "--short", "--", "tuning") == ""  # everything written is committed

    new_machine = [*_cheap_cli_args(tmp_path / "machine2", n_trials=5, study_name="carried"), "--max-total-trials", "4",
                   "--results-dir", "tuning"]
    assert tune.cli(new_machine) == 0
    study = optuna.load_study(study_name="carried", storage=sqlite_url(copy_path))
    assert n_finished(study) == 4 and study.trials[3].state == TrialState.COMPLETE
    assert study.trials[3].params == queued_params


def test_snapshot_is_consistent_while_a_writer_holds_a_transaction(tmp_path):
    live = tmp_path / "live.db"
    with contextlib.closing(sqlite3.connect(live)) as connection:
        connection.execute("CREATE TABLE t (x INTEGER)")
        connection.execute("INSERT INTO t VALUES (1)")
        connection.commit()
        connection.execute("BEGIN IMMEDIATE")  # a worker in the middle of a write
        connection.execute("INSERT INTO t VALUES (2)")
        snapshot_database(live, tmp_path / "copy" / "study.db")
        connection.commit()
    with contextlib.closing(sqlite3.connect(tmp_path / "copy" / "study.db")) as copied:
        assert copied.execute("SELECT x FROM t").fetchall() == [(1,)]  # committed rows only, and a readable file
    assert [path.name for path in (tmp_path / "copy").iterdir()] == ["study.db"]


def test_cli_git_commit_needs_results_dir(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        _load_tune_module().cli(["--git-commit", "-f", str(tmp_path)])
    assert exit_info.value.code == 2 and "pass --results-dir too" in capsys.readouterr().err


def test_git_commit_paths_waits_for_another_gits_index_lock(tmp_path):
    repo = _git_repo(tmp_path / "repo")
    (repo / "result.csv").write_text("a,b\n")
    lock = repo / ".git" / "index.lock"
    lock.write_text("")
    assert "index.lock" in git_commit_paths([repo / "result.csv"], "first", retries=0)
    assert _git(repo, "status", "--short") == "?? result.csv\n"  # nothing half done
    timer = threading.Timer(1.0, lock.unlink)  # the other git process finishes
    timer.start()
    try:
        assert git_commit_paths([repo / "result.csv"], "second", retries=20, retry_delay=0.2) is None
    finally:
        timer.join()
    assert _git(repo, "log", "--format=%s") == "second\n"
    assert git_commit_paths([repo / "result.csv"], "unchanged") is None  # nothing to commit is not an error
    assert _git(repo, "log", "--format=%s") == "second\n"
    assert "do not exist" in git_commit_paths([repo / "missing.csv"], "missing")


# ----------------------------------------------------------------------------------------------------------------------
# Summary and YAML
# ----------------------------------------------------------------------------------------------------------------------


def test_summary_tables_plots_and_yaml(tmp_path):
    settings = cheap_settings()
    config = StudyConfig(study_name="summary", run_folder=tmp_path, n_trials=6, pruner="none")
    study = run_study(settings, config, trainer=cheap_trainer)
    written = write_summary(study, CoolmanObjective(settings, trainer=cheap_trainer), tmp_path)
    lines = (tmp_path / "trials.csv").read_text().splitlines()
    assert lines[0].startswith("number,state,value,clip_range,k_neighbors,learning_rate") and len(lines) == 7
    # each trial records the CPU it ran on and what precision="auto" meant there (a study may span machines)
    with open(tmp_path / "trials.csv", newline="") as file:
        assert {row["auto_precision"] for row in csv.DictReader(file)} == {auto_cpu_precision()}  # settings: the CPU
    assert all(trial.user_attrs["worker_machine"]["cpu"] == cpu_model_name() for trial in study.trials)
    best = study.best_trial
    # a trial of an earlier version (no such attributes) and a retry not run yet (its original's attributes): blank
    other = optuna.create_study(direction="maximize")
    other.add_trial(best)
    other.add_trial(optuna.trial.create_trial(params=best.params, distributions=best.distributions, value=0.0))
    other.add_trial(optuna.trial.create_trial(params=best.params, distributions=best.distributions,
                                              user_attrs=dict(best.user_attrs), state=TrialState.WAITING))
    _, rows = trial_rows(other)
    assert [(row["auto_precision"], row["worker_host"]) for row in rows] == [
        (auto_cpu_precision(), best.user_attrs["worker_host"]), (None, None), (None, None)]
    markdown = (tmp_path / "trials.md").read_text()
    assert markdown.splitlines()[6].startswith(f"| {best.number} | COMPLETE |")  # best first
    for name in ("param_importances", "optimization_history"):
        assert written[name].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    data = yaml.safe_load(written["best_hyperparams"].read_text())
    entry = select_hyperparams(data, "battle-8v8", "best_hyperparams.yml")
    _, zoo_settings = zoo.preprocess_hyperparams(entry)
    assert parse_policy_kwargs(entry["policy_kwargs"])["k_neighbors"] == best.params["k_neighbors"]
    assert entry["clip_range"] == pytest.approx(best.params["clip_range"])
    assert entry["learning_rate"] == f"lin_{best.params['learning_rate']!r}"
    # the base file's full training budget, not the tuning budget
    assert zoo_settings["n_timesteps"] == int(float(settings.base_hyperparams["n_timesteps"])) != settings.n_timesteps
    # a study without complete trials writes no YAML, and says why
    empty = optuna.create_study(direction="maximize")
    written = write_summary(empty, CoolmanObjective(settings), tmp_path / "empty")
    assert written["best_hyperparams"].startswith("not written") and written["param_importances"].startswith("not drawn")


# ----------------------------------------------------------------------------------------------------------------------
# The real objective: CoolmanPPO on the battle
# ----------------------------------------------------------------------------------------------------------------------


def _require_real_pieces():
    pytest.importorskip("sb3_coolman.coolman", reason="CoolmanPPO is not available")
    try:
        from sb3_coolman.evaluation import evaluate_battle  # noqa: F401
    except ImportError:
        pytest.skip("sb3_coolman.evaluation.evaluate_battle has not landed yet: the real objective cannot evaluate")


def real_settings(**overrides):
    # 2 rollouts of 128 agent-steps, one evaluation after each, one 30-step battle per evaluation
    return cheap_settings(n_timesteps=256, n_evaluations=2, eval_episodes=1, **overrides)


@contextlib.contextmanager
def one_torch_thread():
    """Tiny models train faster on one thread on a shared machine; the previous setting is restored after."""
    import torch

    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(previous)


@pytest.fixture(scope="module")
def real_study(tmp_path_factory):
    _require_real_pieces()
    folder = tmp_path_factory.mktemp("real_study")
    settings = real_settings()
    config = StudyConfig(study_name="real", run_folder=folder, n_trials=3, n_startup_trials=1)
    with one_torch_thread():
        study = run_study(settings, config)
    written = write_summary(study, CoolmanObjective(settings), folder)
    return study, written, settings


def test_three_tiny_real_trials(real_study):
    study, written, _ = real_study
    assert n_finished(study) == 3 and TrialState.RUNNING not in states(study)
    for trial in study.trials:
        assert sorted(trial.intermediate_values) == ([1, 2] if trial.state == TrialState.COMPLETE else [1])
        assert all(math.isfinite(value) for value in trial.intermediate_values.values())
        assert trial.user_attrs["evaluations"][-1]["evaluation"] == max(trial.intermediate_values)
        assert parse_policy_kwargs(trial.user_attrs["hyperparams"]["policy_kwargs"])["k_neighbors"] == (
            trial.params["k_neighbors"])
    complete = [trial for trial in study.trials if trial.state == TrialState.COMPLETE]
    assert complete and all(trial.value == trial.intermediate_values[2] for trial in complete)
    assert isinstance(written["best_hyperparams"], Path)


def test_real_trial_that_diverges_is_pruned(tmp_path):
    """NaN weights injected into the real training loop (as a diverging update would leave them)."""
    _require_real_pieces()
    import torch
    from stable_baselines3.common.callbacks import BaseCallback

    class PoisonWeights(BaseCallback):
        def _on_rollout_end(self) -> None:
            with torch.no_grad():
                next(self.model.policy.parameters()).fill_(float("nan"))

        def _on_step(self) -> bool:
            return True

    def poisoned_trainer(entry, settings, report, seed):
        return train_and_evaluate(entry, settings, report, seed, callbacks=[PoisonWeights()])

    config = StudyConfig(study_name="nan", run_folder=tmp_path, n_trials=1)
    with one_torch_thread():
        study = run_study(real_settings(), config, trainer=poisoned_trainer)
    trial = study.trials[0]
    assert trial.state == TrialState.PRUNED
    assert "non-finite weights" in trial.user_attrs["diverged"]


def test_divergence_error_of_the_trainer_is_a_pruned_trial(tmp_path):
    def diverging(entry, settings, report, seed):
        raise DivergenceError("loss is nan")

    study = run_study(cheap_settings(), StudyConfig(study_name="d", run_folder=tmp_path, n_trials=1), trainer=diverging)
    assert study.trials[0].state == TrialState.PRUNED and study.trials[0].user_attrs["diverged"] == "loss is nan"


def test_best_yaml_trains_with_examples_train_py(real_study, tmp_path):
    if not TRAIN.is_file():
        pytest.skip("examples/train.py does not exist yet")
    _, written, _ = real_study
    conf = tmp_path / "best.yml"
    conf.write_text(written["best_hyperparams"].read_text())
    process = subprocess.run(
        [sys.executable, str(TRAIN), "--algo", "coolman_ppo", "--env", "battle-8v8", "-conf", str(conf), "-n", "128",
         "--eval-freq", "0", "--save-freq", "0", "--no-progress", "--verbose", "0", "--seed", "0", "-f",
         str(tmp_path / "logs"), "--env-kwargs", "opponent:scripted", "max_cycles:30"],
        cwd=REPO_ROOT, capture_output=True, text=True, timeout=300,
    )
    assert process.returncode == 0, process.stdout + process.stderr
    run_folder = tmp_path / "logs" / "coolman_ppo" / "battle-8v8_1"
    assert (run_folder / "battle-8v8.zip").is_file()
    used = yaml.safe_load((run_folder / "battle-8v8" / "config.yml").read_text())["battle-8v8"]
    tuned = yaml.safe_load(conf.read_text())["battle-8v8"]
    for key in ("learning_rate", "clip_range", "policy_kwargs"):
        assert used[key] == tuned[key], key


def test_settings_record_is_checked_on_resume(tmp_path):
    settings = cheap_settings()
    study = optuna.create_study(storage=make_storage(None, tmp_path), study_name="check", direction="maximize")
    check_study_settings(study, settings)
    check_study_settings(study, copy.deepcopy(settings))  # same settings: fine
    with pytest.raises(ValueError, match="include"):
        check_study_settings(study, cheap_settings(include=("ent_coef",)))
    assert study.user_attrs["sb3_coolman_settings"]["n_timesteps"] == settings.n_timesteps
    # a study of the versions before the protocol was a setting was scored without respawn
    old = optuna.create_study(storage=make_storage(None, tmp_path), study_name="old", direction="maximize")
    record = settings.to_record()
    del record["eval_respawn"]
    old.set_user_attr("sb3_coolman_settings", record)
    check_study_settings(old, cheap_settings(eval_respawn=False))
    with pytest.raises(ValueError, match="eval_respawn: study has False, this run True"):
        check_study_settings(old, cheap_settings(eval_respawn=True))


@pytest.mark.parametrize("eval_respawn", [True, False])
def test_trials_are_scored_under_the_chosen_protocol(tmp_path, monkeypatch, eval_respawn):
    """Table 4's protocol (respawn) by default; the settings record it, so a study cannot mix the two."""
    _require_real_pieces()
    import sb3_coolman.evaluation as evaluation

    protocols = []
    real_evaluate = evaluation.evaluate_battle

    def recording_evaluate(*args, **kwargs):
        protocols.append(kwargs["respawn"])
        return real_evaluate(*args, **kwargs)

    monkeypatch.setattr(evaluation, "evaluate_battle", recording_evaluate)

    def trainer(entry, settings, report, seed):
        return train_and_evaluate(entry, settings, report, seed)

    settings = real_settings(eval_respawn=eval_respawn)
    assert settings.to_record()["eval_respawn"] is eval_respawn and ObjectiveSettings().eval_respawn
    with one_torch_thread():
        study = run_study(settings, StudyConfig(study_name="protocol", run_folder=tmp_path, n_trials=1), trainer=trainer)
    assert n_finished(study) == 1 and protocols == [eval_respawn] * 2


def test_a_pettingzoo_env_id_is_tuned_on_its_mean_agent_return(tmp_path):
    """simple-spread-n3 through the real objective: the group size comes from the env, the score is the mean return."""
    pytest.importorskip("mpe2")
    preset, _ = zoo.load_hyperparams("coolman_ppo", "simple-spread-n3", hyperparams_dir=HYPERPARAMS_DIR)
    settings = ObjectiveSettings(env_id="simple-spread-n3", n_timesteps=192, n_evaluations=2, eval_episodes=2,
                                 base_hyperparams={**preset, "n_envs": 1, "n_steps": 32, "batch_size": 48, "n_epochs": 1})
    assert settings.n_agents == 3 and not settings.is_battle
    config = StudyConfig(study_name="spread", run_folder=tmp_path, n_trials=1)
    with one_torch_thread():
        study = run_study(settings, config)
    trial = study.trials[0]
    assert trial.state == TrialState.COMPLETE and sorted(trial.intermediate_values) == [1, 2]
    # simple_spread pays minus the distances every step: a 25-step episode's mean agent return is well below zero
    assert trial.value < -1.0 and trial.user_attrs["evaluations"][-1]["episode_length"] == 25
    written = write_summary(study, CoolmanObjective(settings), tmp_path)
    best = yaml.safe_load(written["best_hyperparams"].read_text())
    assert best["simple-spread-n3"]["policy"] == "MlpPolicy" and best["simple-spread-n3"]["env_kwargs"]["N"] == 3
    assert "mean agent return" in written["best_hyperparams"].read_text().splitlines()[0]
