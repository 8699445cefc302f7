"""
Distributed tuning against a real PostgreSQL server: several ``tuning/tune.py`` worker processes share one study
through ``--storage postgresql://...``; a worker killed in the middle of a trial leaves a trial that the heartbeat
marks failed and that is retried with the same parameters.

The server comes from ``SB3_COOLMAN_TEST_POSTGRES_URL``, which ``scripts/test.sh`` (through ``scripts/postgres.sh``)
exports after starting a throwaway cluster on loopback. Without it these tests skip, except under ``CI=true``,
where they fail: CI must run them.

The workers run the real command line with ``--trainer tests/test_tuning.py:cheap_trainer``, a stand-in for the
CoolmanPPO training with the same signature whose trials last a set number of seconds. That is the only piece
swapped: what these tests are about (the RDB storage with heartbeats, ``RetryHeartbeatStaleTrialCallback``, the
stop rule over all workers, waiting for trials running elsewhere) is :func:`sb3_coolman.tuning.run_study` and
:func:`sb3_coolman.tuning.make_storage`, exactly as with the real trainer; a real CoolmanPPO trial would make a
kill-in-the-middle test cost minutes on two cores without exercising anything more of the storage.
"""

import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import optuna
import pytest
from optuna.trial import TrialState

pytestmark = pytest.mark.postgres

REPO_ROOT = Path(__file__).resolve().parent.parent
TUNE = REPO_ROOT / "tuning" / "tune.py"
CHEAP_TRAINER = f"{Path(__file__).resolve().parent / 'test_tuning.py'}:cheap_trainer"
FINISHED = (TrialState.COMPLETE, TrialState.PRUNED)

optuna.logging.set_verbosity(optuna.logging.WARNING)


@pytest.fixture(scope="module")
def postgres_url():
    url = os.environ.get("SB3_COOLMAN_TEST_POSTGRES_URL")
    if not url:
        message = ("no PostgreSQL server for the distributed-tuning tests: run the suite with scripts/test.sh (it starts "
                   "a throwaway cluster through scripts/postgres.sh), or set SB3_COOLMAN_TEST_POSTGRES_URL")
        if os.environ.get("CI") == "true":
            pytest.fail(f"CI=true: {message}")
        pytest.skip(message)
    import sqlalchemy

    from sb3_coolman.tuning.storage import normalize_rdb_url

    try:
        engine = sqlalchemy.create_engine(normalize_rdb_url(url))
        with engine.connect() as connection:
            connection.execute(sqlalchemy.text("select 1"))
        engine.dispose()
    except Exception as error:  # a server that is set but unreachable is a broken setup, never a skip
        pytest.fail(f"SB3_COOLMAN_TEST_POSTGRES_URL={url} is set but unreachable: {error}")
    return url


def start_worker(url, study_name, log_folder, n_trials, trial_seconds, barrier=None):
    # n_trials is the study-wide cap; each worker would run up to 100 trials on its own
    args = [
        sys.executable, str(TUNE), "--storage", url, "--study-name", study_name, "--n-trials", "100",
        "--max-total-trials", str(n_trials),
        "-n", "1024", "--n-evaluations", "2", "--eval-episodes", "1", "-f", str(log_folder), "--trainer", CHEAP_TRAINER,
        "-params", "n_envs:1", "n_steps:16", "batch_size:64", "--env-kwargs", "opponent:scripted",
        # heartbeats every second, a worker is dead after 3 s of silence (production defaults: 60 s and 120 s)
        "--heartbeat-interval", "1", "--grace-period", "3", "--pruner", "none",
    ]
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "CHEAP_TRIAL_SECONDS": str(trial_seconds)}
    if barrier is not None:
        env.update(CHEAP_BARRIER_DIR=str(barrier[0]), CHEAP_BARRIER_COUNT=str(barrier[1]))
    return subprocess.Popen(args, cwd=REPO_ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def load(url, study_name):
    from sb3_coolman.tuning.storage import normalize_rdb_url

    return optuna.load_study(study_name=study_name, storage=normalize_rdb_url(url))


def wait_all(processes, timeout):
    outputs = []
    try:
        for process in processes:
            output, _ = process.communicate(timeout=timeout)
            outputs.append(output)
    finally:
        for process in processes:
            if process.poll() is None:
                process.kill()
                process.wait(10)
    return outputs


def test_two_workers_share_one_study_and_reach_the_total(postgres_url, tmp_path):
    study_name = f"two-workers-{uuid.uuid4().hex[:8]}"
    n_trials = 6
    # The barrier holds trials until both workers are in one, so that a slow start of one worker (imports, the
    # schema race) cannot let the other run the whole study alone: both must be seen sharing it.
    barrier = tmp_path / "barrier"
    barrier.mkdir()
    workers = [start_worker(postgres_url, study_name, tmp_path / f"worker{index}", n_trials, trial_seconds=0.6,
                            barrier=(barrier, 2)) for index in range(2)]
    outputs = wait_all(workers, timeout=180)
    for worker, output in zip(workers, outputs):
        assert worker.returncode == 0, output
    trials = load(postgres_url, study_name).get_trials(deepcopy=False)
    finished = [trial for trial in trials if trial.state in FINISHED]
    # the total counts over both workers; two workers may each start a trial on the last free slot
    assert n_trials <= len(finished) <= n_trials + 1
    assert {trial.user_attrs["worker_pid"] for trial in finished} == {worker.pid for worker in workers}
    assert all(trial.state in FINISHED for trial in trials), [trial.state for trial in trials]
    # each worker wrote its own summary of the shared study
    for index in range(2):
        assert (tmp_path / f"worker{index}" / "tuning" / study_name / "trials.csv").is_file()


def test_killed_worker_trial_is_failed_by_heartbeat_and_retried(postgres_url, tmp_path):
    study_name = f"killed-worker-{uuid.uuid4().hex[:8]}"
    n_trials = 6
    # the victim's trials last long, so that the one seen running is still running when the SIGKILL arrives (a short
    # one could finish between the poll and the kill, on a busy machine)
    victim = start_worker(postgres_url, study_name, tmp_path / "victim", n_trials, trial_seconds=60)
    survivor = start_worker(postgres_url, study_name, tmp_path / "survivor", n_trials, trial_seconds=1.5)
    killed = None
    deadline = time.monotonic() + 120
    try:
        while killed is None and time.monotonic() < deadline:
            time.sleep(0.3)
            if victim.poll() is not None:
                pytest.fail(f"the worker to kill ended first:\n{victim.stdout.read()}")
            try:
                trials = load(postgres_url, study_name).get_trials(deepcopy=False)
            except KeyError:  # study not created yet
                continue
            # a trial with its parameters sampled already (killed earlier, it has none to retry with; CI once caught
            # the victim between creating a trial and sampling it)
            running = [t for t in trials if t.state == TrialState.RUNNING and t.user_attrs.get("worker_pid") == victim.pid
                       and t.params]
            if running and any(trial.state in FINISHED for trial in trials):
                victim.send_signal(signal.SIGKILL)
                victim.wait(10)
                killed = running[0]
    finally:
        if victim.poll() is None:
            victim.kill()
            victim.wait(10)
    assert killed is not None, "the victim was never seen running a trial"
    (output,) = wait_all([survivor], timeout=180)
    assert survivor.returncode == 0, output

    trials = load(postgres_url, study_name).get_trials(deepcopy=False)
    by_number = {trial.number: trial for trial in trials}
    assert by_number[killed.number].state == TrialState.FAIL  # failed by the survivor's heartbeat check
    retries = [trial for trial in trials if trial.system_attrs.get("failed_trial") == killed.number]
    assert len(retries) == 1
    retry = retries[0]
    assert retry.state in FINISHED and retry.params == by_number[killed.number].params == killed.params
    assert retry.user_attrs["worker_pid"] == survivor.pid
    assert sum(trial.state in FINISHED for trial in trials) >= n_trials
    assert not [trial.number for trial in trials if trial.state in (TrialState.RUNNING, TrialState.WAITING)]
