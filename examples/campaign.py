"""
Run a campaign of trainings from one YAML file: what is missing is trained, what was interrupted is resumed, what is
done is skipped; every finished run is evaluated, its small outputs copied into the repository, the results
aggregated over seeds and the curves plotted.

    python examples/campaign.py examples/campaigns/paper.yml --dry-run      # the plan: what runs, resumes, is skipped
    python examples/campaign.py examples/campaigns/paper.yml                # run it (two trainings at a time)
    python examples/campaign.py examples/campaigns/paper.yml --only coolman ppo --parallel 1 --git-commit

The campaign file (``examples/campaigns/paper.yml`` is the paper's, ``smoke.yml`` a tiny one):

- ``name``: the campaign's name (names the default folders); ``description``: free text;
- ``defaults``: keys every entry of ``runs`` takes unless it sets them;
- ``runs``: one entry per configuration, trained once per seed (run ids ``<name>_s<seed>``): ``name``, ``algo``
  (``zoo.ALGOS``), ``env`` (an env id of ``examples/train.py``), ``seeds``, ``n_timesteps`` (agent-steps),
  ``conf`` (a ``-conf`` hyperparameter file; a missing one skips the entry with ``conf_hint`` as the reason, e.g. a
  tuned preset not written yet), ``hyperparams`` and ``env_kwargs`` (overrides, as ``--hyperparams`` /
  ``--env-kwargs``), ``eval_freq``, ``eval_episodes``, ``save_freq`` (train.py's), ``evaluate`` (default true),
  ``label`` (the name in tables and plots), ``threads`` (torch threads of its training, default 1);
- ``evaluation``: how every final model is evaluated (``examples/evaluate.py``): ``n_episodes`` (50), ``n_envs``,
  ``seed``, ``both_protocols`` (true: with respawn and without), ``model`` (``final`` or ``best``), greedy always;
- ``scale``: deployments of chosen models to other team sizes (``examples/scale.py``): ``name``, ``runs`` (entry
  names), ``seed`` (which seed's model), ``team_sizes``, ``n_episodes``, ``n_envs``, ``map_mode``, ``ev_steps``,
  ``env``, ``env_kwargs``, ``respawn`` (default false: dead units stay dead); run once all their runs are done;
- ``plots``: learning curves (``examples/plot_curves.py``): ``name``, ``runs`` (entry names, all seeds), ``source``
  (``monitor`` or ``eval``), ``x_axis``, ``window``, ``title``;
- ``tuning``: one Optuna study (``tuning/tune.py``) whose best trial becomes a preset file: ``name`` (the study's),
  ``max_total_trials``, ``n_timesteps`` (per trial), ``writes`` (the preset file, e.g. the ``conf`` of a ``runs``
  entry), ``workers`` (2), ``env``, ``n_evaluations``, ``eval_episodes``, ``search_space``, ``seed``,
  ``hyperparams``, ``env_kwargs`` (tune.py's ``-params`` / ``--env-kwargs``), ``trainer`` (tune.py's
  ``--trainer``). Its workers (``--worker-index`` 0, 1, ...) run first in the pool, beside trainings; the study
  lives in ``<runs dir>/tuning/<name>/`` and, after every trial, in ``<results dir>/tuning/<name>/`` (summary and
  a copy of ``study.db``; committed with ``--git-commit``), from which a new machine continues it. Once it holds
  ``max_total_trials`` finished trials its ``best_hyperparams.yml`` is copied to ``writes`` (committed), and the
  runs that were skipped for that missing file are trained in the same invocation. A ``writes`` file that exists
  means done; ``--only <name>`` selects the study.

Relative paths (``conf``, ``writes``) are read from the repository root. A bad file ends with one line naming the file and the
entry (unknown key, unknown algorithm or env id, bad seeds, duplicate names).

Where things go:

- ``--runs-dir`` (default ``~/coolman_runs/<campaign name>``, outside the checkout, so that a later run of the runner on the
  same machine resumes): ``<run id>/`` holds ``train.log``, the train.py run folder ``<algo>/<env>_1/`` (models,
  checkpoints), ``evaluation.csv``, ``evaluate.log``, ``state.json`` (wall time of each training segment), ``lock``
  while a runner works on it, and ``done.json``, written only once training and evaluation both completed;
- ``--results-dir`` (default ``docs/results/campaign/<campaign name>/`` in the repository): per run ``config.yml``,
  ``args.yml``, ``monitor.csv``, ``evaluations.npz``, ``evaluation.csv`` and ``run.json`` (seed, agent-steps, wall
  time, commit), copied as soon as the run finishes, never a model zip; ``summary.csv`` / ``summary.md`` (per run
  with the per-battle 95% CI, and over seeds: mean and Student's t 95% CI over seeds), ``runs.csv`` (every run's
  evaluation rows), the scale CSVs/PNGs and the curve PNGs. ``--git-commit`` commits each run's results folder as
  soon as it is copied (``git commit -- <that folder>``: nothing else staged is swept in).

A new machine (or one whose runs folder is gone) starts from the results: a run whose results folder holds the
``run.json`` of the same algo, env, seed and budget, fully trained, and its ``evaluation.csv`` is done; the plots are
drawn from the results folders of every finished run, wherever it trained; a deployment whose CSV is committed with
every team size is done, and one whose runs finished elsewhere needs their model zips copied into the runs folder.
To train a finished run again, move its results folder (and its run folder) away.

Running: ``--parallel`` (default 2) is the cores the runner fills: each training takes its entry's ``threads``
(default 1: ``examples/train.py --num-threads 1``, one torch thread per training, measured best when trainings share
the machine), each evaluation and deployment one, and a training that asks for more threads than ``--parallel`` runs
alone. ``threads: 2`` suits a run too long for one core, such as the 14 v 14 model's 4M agent-steps
(CoolmanPPO trains 1.71x faster on two threads than on one on the AVX2 CPU:
``benchmarks/results/bench_train_no_native_bf16.md``). A run folder with a model and no ``done.json``
is continued with ``train.py --resume`` (SIGTERM'd runs save a checkpoint; a ``kill -9`` leaves the latest
checkpoint; off-policy runs, DQN and DGN, are started with ``--save-replay-buffer`` so that their checkpoints carry
the replay buffer and a resumed run continues with it); one without a readable model (killed before its first save)
is started again. Each run has a ``lock`` file with the runner's and its child's PIDs: a second runner skips runs
whose lock names a live process, and takes over the locks of dead ones. SIGTERM or SIGINT to the runner is forwarded
to its children (each in its own session, so a terminal's Ctrl-C reaches them once, through the runner); it waits for
them to save and exits with 143 or 130. ``--stop-after 2h40m`` does the same by itself that long after it started
(SIGTERM to the children, exit 143), for a deadline known in advance: the trainings save a checkpoint,
the study's workers queue their running trials again (and, with ``--git-commit``, commit its copy) before the
deadline kills them. Leave the saves a few minutes: a DGN checkpoint carries its replay buffer (about 0.6 GB).
A SIGTERM that reaches the runner while that stop's children save is not passed on (a second one would make them
quit at once, their saves cut short); SIGINT still is.
"""

import argparse
import csv
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Optional, Union

import yaml
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

from sb3_coolman import zoo

EXAMPLES = Path(__file__).resolve().parent
REPO_ROOT = EXAMPLES.parent

TOP_KEYS = ("name", "description", "defaults", "runs", "evaluation", "scale", "plots", "tuning")
RUN_KEYS = ("name", "label", "algo", "env", "seeds", "n_timesteps", "conf", "conf_hint", "hyperparams", "env_kwargs",
            "eval_freq", "eval_episodes", "save_freq", "evaluate", "threads")
EVALUATION_KEYS = ("n_episodes", "n_envs", "seed", "both_protocols", "model")
SCALE_KEYS = ("name", "runs", "seed", "team_sizes", "n_episodes", "n_envs", "map_mode", "ev_steps", "env", "env_kwargs",
              "respawn")
PLOT_KEYS = ("name", "runs", "source", "x_axis", "window", "title")
TUNING_KEYS = ("name", "env", "workers", "max_total_trials", "n_timesteps", "n_evaluations", "eval_episodes",
               "search_space", "seed", "writes", "hyperparams", "env_kwargs", "trainer")
TUNING_DEFAULTS = dict(env="battle-8v8", workers=2, n_evaluations=4, eval_episodes=5, search_space="core", seed=0,
                       hyperparams={}, env_kwargs={}, trainer=None)
TUNE = REPO_ROOT / "tuning" / "tune.py"
#: train.py's defaults for the keys an entry may leave out.
RUN_DEFAULTS = dict(env="battle-8v8", seeds=[0], n_timesteps=None, conf=None, conf_hint=None, hyperparams={},
                    env_kwargs={}, eval_freq=50_000, eval_episodes=5, save_freq=100_000, evaluate=True, label=None,
                    threads=1)
EVALUATION_DEFAULTS = dict(n_episodes=50, n_envs=5, seed=2026, both_protocols=True, model="final")
#: Metrics aggregated over seeds (columns of examples/evaluate.py's CSV).
SUMMARY_METRICS = ("mean_reward", "hits", "expired", "kd_ratio", "win_rate", "survivors",
                   "mean_reward_per_live_agent_step", "episode_length")
#: Files of a train.py run folder copied into the results (never a model).
RUN_OUTPUTS = ("config.yml", "args.yml", "monitor.csv", "evaluations.npz")
NAME_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
DONE = "done.json"


class CampaignError(ValueError):
    """A bad campaign file (one line naming the file and the entry)."""


# ---------------------------------------------------------------------------------------------------- campaign file


@dataclass
class RunSpec:
    """One training of the campaign: an entry of ``runs`` at one seed."""

    entry: str
    label: str
    algo: str
    env: str
    seed: int
    n_timesteps: Optional[int]
    conf: Optional[Path]
    conf_hint: Optional[str]
    hyperparams: dict[str, Any]
    env_kwargs: dict[str, Any]
    eval_freq: int
    eval_episodes: int
    save_freq: int
    evaluate: bool
    threads: int = 1

    @property
    def run_id(self) -> str:
        return f"{self.entry}_s{self.seed}"


@dataclass
class Campaign:
    """A parsed and checked campaign file."""

    name: str
    path: Path
    runs: list[RunSpec]
    evaluation: dict[str, Any]
    scale: list[dict[str, Any]] = field(default_factory=list)
    plots: list[dict[str, Any]] = field(default_factory=list)
    description: str = ""
    tuning: Optional[dict[str, Any]] = None

    def entry_runs(self, entry: str) -> list[RunSpec]:
        """:param entry: an entry name. :return: its runs (one per seed)."""
        return [spec for spec in self.runs if spec.entry == entry]


def _check_keys(data: Any, known: tuple[str, ...], where: str, fail: Callable[[str], None]) -> None:
    if not isinstance(data, dict):
        fail(f"{where} must be a mapping, got {type(data).__name__}")
    unknown = sorted(set(data) - set(known))
    if unknown:
        plural = "s" if len(unknown) > 1 else ""
        fail(f"{where}: unknown key{plural} {', '.join(map(repr, unknown))}; known: {', '.join(known)}")


def _positive_int(value: Any, what: str, fail: Callable[[str], None], allow_zero: bool = False) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or value != int(value) or (
        value < 0 if allow_zero else value <= 0
    ):
        fail(f"{what} must be a {'non-negative' if allow_zero else 'positive'} integer, got {value!r}")
    return int(value)


def _check_run_entry(entry: dict[str, Any], where: str, fail: Callable[[str], None]) -> dict[str, Any]:
    """The entry with its defaults filled in and its values checked."""
    if entry.get("algo") not in zoo.ALGOS:
        fail(f"{where}: unknown algo {entry.get('algo')!r}; choose one of {sorted(zoo.ALGOS)}")
    if entry["env"] not in zoo.train_env_ids():
        fail(f"{where}: unknown env id {entry['env']!r}; choose one of {zoo.train_env_ids()}")
    seeds = entry["seeds"]
    if isinstance(seeds, int) and not isinstance(seeds, bool):
        seeds = [seeds]
    if (not isinstance(seeds, list) or not seeds
            or any(isinstance(seed, bool) or not isinstance(seed, int) or seed < 0 for seed in seeds)):
        fail(f"{where}: seeds must be a non-empty list of non-negative integers, got {entry['seeds']!r}")
    if len(set(seeds)) != len(seeds):
        fail(f"{where}: seeds {seeds} repeat a seed")
    entry["seeds"] = seeds
    if entry["n_timesteps"] is not None:
        entry["n_timesteps"] = _positive_int(entry["n_timesteps"], f"{where}: n_timesteps", fail)
    for key in ("eval_freq", "save_freq"):
        entry[key] = _positive_int(entry[key], f"{where}: {key}", fail, allow_zero=True)
    entry["eval_episodes"] = _positive_int(entry["eval_episodes"], f"{where}: eval_episodes", fail)
    entry["threads"] = _positive_int(entry["threads"], f"{where}: threads", fail)
    for key in ("hyperparams", "env_kwargs"):
        if not isinstance(entry[key], dict):
            fail(f"{where}: {key} must be a mapping, got {entry[key]!r}")
    if entry["evaluate"] and entry["env"] not in zoo.ENV_IDS:
        fail(f"{where}: {entry['env']} is not a battle env id, examples/evaluate.py cannot evaluate it: set evaluate: false")
    return entry


def load_campaign(path: Any) -> Campaign:
    """
    Read and check a campaign file.

    :param path: the YAML file.
    :return: the campaign.
    :raises CampaignError: for a bad file (the message names the file and the entry).
    """
    path = Path(path)

    def fail(message: str) -> None:
        raise CampaignError(f"{path}: {message}")

    if not path.is_file():
        raise FileNotFoundError(f"No campaign file {path}.")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as error:
        raise CampaignError(f"{path} is not valid YAML: {zoo.yaml_error_summary(error)}") from None
    _check_keys(data, TOP_KEYS, "the campaign", fail)
    name = data.get("name")
    if not isinstance(name, str) or not NAME_PATTERN.match(name):
        fail(f"name must be a word of letters, digits, '_', '-', '.', got {name!r}")
    defaults = data.get("defaults") or {}
    _check_keys(defaults, tuple(key for key in RUN_KEYS if key != "name"), "defaults", fail)
    entries = data.get("runs")
    if not isinstance(entries, list) or not entries:
        fail("runs must be a non-empty list of entries")
    runs: list[RunSpec] = []
    names: set[str] = set()
    for index, raw in enumerate(entries):
        where = f"runs[{index}]" + (f" ({raw.get('name')})" if isinstance(raw, dict) and raw.get("name") else "")
        _check_keys(raw, RUN_KEYS, where, fail)
        entry = {**RUN_DEFAULTS, **defaults, **raw}
        entry_name = entry.get("name")
        if not isinstance(entry_name, str) or not NAME_PATTERN.match(entry_name):
            fail(f"{where}: name must be a word of letters, digits, '_', '-', '.', got {entry_name!r}")
        if entry_name in names:
            fail(f"{where}: the name {entry_name!r} is used twice")
        names.add(entry_name)
        entry = _check_run_entry(entry, where, fail)
        conf = None if entry["conf"] is None else Path(entry["conf"])
        if conf is not None and not conf.is_absolute():
            conf = REPO_ROOT / conf
        for seed in entry["seeds"]:
            runs.append(RunSpec(
                entry=entry_name, label=entry["label"] or entry_name, algo=entry["algo"], env=entry["env"], seed=seed,
                n_timesteps=entry["n_timesteps"], conf=conf, conf_hint=entry["conf_hint"],
                hyperparams=dict(entry["hyperparams"]), env_kwargs=dict(entry["env_kwargs"]),
                eval_freq=entry["eval_freq"], eval_episodes=entry["eval_episodes"], save_freq=entry["save_freq"],
                evaluate=bool(entry["evaluate"]), threads=entry["threads"],
            ))
    evaluation = data.get("evaluation") or {}
    _check_keys(evaluation, EVALUATION_KEYS, "evaluation", fail)
    evaluation = {**EVALUATION_DEFAULTS, **evaluation}
    for key in ("n_episodes", "n_envs"):
        _positive_int(evaluation[key], f"evaluation: {key}", fail)
    if evaluation["model"] not in ("final", "best"):
        fail(f"evaluation: model must be 'final' or 'best', got {evaluation['model']!r}")
    campaign = Campaign(name=name, path=path, runs=runs, evaluation=evaluation, description=data.get("description", ""))
    campaign.scale = _check_jobs(data.get("scale") or [], "scale", SCALE_KEYS, campaign, fail)
    campaign.plots = _check_jobs(data.get("plots") or [], "plots", PLOT_KEYS, campaign, fail)
    if data.get("tuning") is not None:
        campaign.tuning = _check_tuning(data["tuning"], fail)
        if campaign.tuning["name"] in {spec.entry for spec in runs}:
            fail(f"tuning: its name {campaign.tuning['name']!r} is also a runs entry's (--only could not tell them apart)")
    return campaign


def _check_tuning(raw: Any, fail: Callable[[str], None]) -> dict[str, Any]:
    """The ``tuning`` section with its defaults filled in and its values checked."""
    _check_keys(raw, TUNING_KEYS, "tuning", fail)
    tuning = {**TUNING_DEFAULTS, **raw}
    for key in ("name", "max_total_trials", "n_timesteps", "writes"):
        if tuning.get(key) is None:
            fail(f"tuning: needs {key} (known keys: {', '.join(TUNING_KEYS)})")
    if not isinstance(tuning["name"], str) or not NAME_PATTERN.match(tuning["name"]):
        fail(f"tuning: name must be a word of letters, digits, '_', '-', '.', got {tuning['name']!r}")
    for key in ("workers", "max_total_trials", "n_timesteps", "n_evaluations", "eval_episodes"):
        tuning[key] = _positive_int(tuning[key], f"tuning: {key}", fail)
    tuning["seed"] = _positive_int(tuning["seed"], "tuning: seed", fail, allow_zero=True)
    if tuning["env"] not in zoo.ENV_IDS:
        fail(f"tuning: unknown battle env id {tuning['env']!r}; choose one of {sorted(zoo.ENV_IDS)}")
    from sb3_coolman.tuning.samplers import SEARCH_SPACES

    if tuning["search_space"] not in SEARCH_SPACES:
        fail(f"tuning: unknown search_space {tuning['search_space']!r}; choose one of {sorted(SEARCH_SPACES)}")
    for key in ("hyperparams", "env_kwargs"):
        if not isinstance(tuning[key], dict):
            fail(f"tuning: {key} must be a mapping, got {tuning[key]!r}")
    writes = Path(tuning["writes"])
    tuning["writes"] = writes if writes.is_absolute() else REPO_ROOT / writes
    return tuning


def _check_jobs(jobs: Any, section: str, known: tuple[str, ...], campaign: Campaign,
                fail: Callable[[str], None]) -> list[dict[str, Any]]:
    """Check the ``scale`` or ``plots`` section: names, known keys, and runs that name entries of ``runs``."""
    if not isinstance(jobs, list):
        fail(f"{section} must be a list of entries")
    entries = {spec.entry for spec in campaign.runs}
    seen: set[str] = set()
    for index, job in enumerate(jobs):
        where = f"{section}[{index}]" + (f" ({job.get('name')})" if isinstance(job, dict) and job.get("name") else "")
        _check_keys(job, known, where, fail)
        if not isinstance(job.get("name"), str) or not NAME_PATTERN.match(job["name"]) or job["name"] in seen:
            fail(f"{where}: needs a unique name of letters, digits, '_', '-', '.', got {job.get('name')!r}")
        seen.add(job["name"])
        runs = job.get("runs")
        if not isinstance(runs, list) or not runs:
            fail(f"{where}: runs must be a non-empty list of entry names")
        unknown = [run for run in runs if run not in entries]
        if unknown:
            fail(f"{where}: runs {unknown} are not entries of runs ({sorted(entries)})")
        if section == "scale":
            seed = job.get("seed", 0)
            missing = [run for run in runs if seed not in [spec.seed for spec in campaign.entry_runs(run)]]
            if missing:
                fail(f"{where}: seed {seed!r} is not a seed of {missing}")
            if not isinstance(job.get("respawn", False), bool):
                fail(f"{where}: respawn must be true or false, got {job['respawn']!r}")
            sizes = job.get("team_sizes")
            if not isinstance(sizes, list) or not sizes or any(
                isinstance(size, bool) or not isinstance(size, int) or size < 1 for size in sizes
            ):
                fail(f"{where}: team_sizes must be a non-empty list of positive integers, got {sizes!r}")
    return jobs


# ------------------------------------------------------------------------------------------------------- run state


def pid_alive(pid: Any) -> bool:
    """:param pid: a process id. :return: whether a process with that id exists (on this machine)."""
    if isinstance(pid, bool) or not isinstance(pid, int) or pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def read_lock(folder: Path) -> Optional[dict[str, Any]]:
    """:param folder: a run folder. :return: its lock's content, ``None`` without a lock (an unreadable one: ``{}``)."""
    try:
        return json.loads((folder / "lock").read_text()) or {}
    except FileNotFoundError:
        return None
    except (ValueError, OSError):
        return {}


def lock_holder(folder: Path) -> Optional[int]:
    """:param folder: a run folder. :return: a live PID its lock names (the runner's or its child's), else ``None``."""
    lock = read_lock(folder)
    if not lock:
        return None
    same_host = lock.get("host", socket.gethostname()) == socket.gethostname()
    for key in ("pid", "child"):
        if same_host and lock.get(key) != os.getpid() and pid_alive(lock.get(key)):
            return int(lock[key])
    return None


def acquire_lock(folder: Path) -> bool:
    """
    Take a run's lock for this process: a new one, or over a stale one (every PID it names is dead).

    :param folder: the run folder.
    :return: whether this process holds the lock now.
    """
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "lock"
    content = json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "since": time.strftime("%Y-%m-%dT%H:%M:%S")})
    for _ in range(2):
        try:
            descriptor = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            if lock_holder(folder) is not None:
                return False
            lock = read_lock(folder)
            if lock and lock.get("pid") == os.getpid():
                return True
            path.unlink(missing_ok=True)  # stale: its processes are gone
            continue
        with os.fdopen(descriptor, "w") as file:
            file.write(content)
        return True
    return False


def update_lock(folder: Path, child: Optional[int]) -> None:
    """Record the child working on the run in its lock (so the lock stays live if the runner is killed)."""
    lock = read_lock(folder) or {}
    lock["child"] = child
    (folder / "lock").write_text(json.dumps(lock))


def release_lock(folder: Path) -> None:
    """Remove this process's lock of a run (a lock of another process is left alone)."""
    lock = read_lock(folder)
    if lock is not None and lock.get("pid") == os.getpid():
        (folder / "lock").unlink(missing_ok=True)


def train_folder(spec: RunSpec, run_dir: Path) -> Optional[Path]:
    """:return: the train.py run folder inside a campaign run's folder (the latest), ``None`` before one exists."""
    folders = [path for path in (run_dir / spec.algo).glob(f"{spec.env}_*") if zoo.is_run_folder(path)]
    return max(folders, key=lambda path: int(path.name.rsplit("_", 1)[1])) if folders else None


def read_state(run_dir: Path) -> dict[str, Any]:
    """:return: a run's ``state.json`` (training segments, whether training completed), ``{}`` before one exists."""
    try:
        return json.loads((run_dir / "state.json").read_text())
    except (FileNotFoundError, ValueError):
        return {}


def write_state(run_dir: Path, state: dict[str, Any]) -> None:
    zoo.replace_atomically(run_dir / "state.json", lambda partial: partial.write_text(json.dumps(state, indent=2)))


def committed_results(spec: RunSpec, results_dir: Optional[Path]) -> Optional[Path]:
    """
    A run finished on another machine (or in a checkout laid anew) left only what the runner copied into the
    results: its ``run.json`` (the same algorithm, env, seed and budget, all of the budget trained) and, when it is
    evaluated, its ``evaluation.csv``. A change of an entry's hyperparameters under the same name is not detected
    (no more than by ``done.json``): rename the entry.

    :param spec: the run.
    :param results_dir: the campaign's results folder (``None``: do not look).
    :return: the run's results folder when they are complete, else ``None`` (also for an entry without a budget).
    """
    if results_dir is None or spec.n_timesteps is None:
        return None
    target = Path(results_dir) / spec.run_id
    try:
        run = json.loads((target / "run.json").read_text())
    except (FileNotFoundError, ValueError):
        return None
    same_run = all(run.get(key) == value for key, value in
                   dict(algo=spec.algo, env=spec.env, seed=spec.seed, n_timesteps=spec.n_timesteps).items())
    complete = same_run and (run.get("agent_steps") or 0) >= spec.n_timesteps
    evaluated = not spec.evaluate or (target / "evaluation.csv").is_file()
    return target if complete and evaluated else None


def run_status(spec: RunSpec, run_dir: Path, results_dir: Optional[Path] = None) -> tuple[str, str]:
    """
    What a run needs next.

    :param spec: the run.
    :param run_dir: its folder under the runs folder.
    :param results_dir: the campaign's results folder: a run whose complete results are there is done even when its
        run folder is not on this machine (:func:`committed_results`), so that a new machine does not train it again.
    :return: ``(status, reason)``, status one of ``done``, ``skip`` (its conf file does not exist yet), ``locked``,
        ``train`` (new), ``restart`` (a folder without a readable model), ``resume``, ``evaluate``.
    """
    if (run_dir / DONE).is_file():
        return "done", "finished (done.json)"
    committed = committed_results(spec, results_dir)
    if committed is not None:
        where = "here" if has_final_model(spec, run_dir) else f"not in {run_dir}"
        return "done", f"finished: its results are in {committed} (its final model is {where})"
    if spec.conf is not None and not spec.conf.is_file():
        hint = f": {spec.conf_hint}" if spec.conf_hint else ""
        return "skip", f"its conf file {spec.conf} does not exist yet{hint}"
    holder = lock_holder(run_dir)
    if holder is not None:
        return "locked", f"another runner works on it (PID {holder} in {run_dir / 'lock'})"
    folder = train_folder(spec, run_dir)
    if folder is None:
        return "train", "not started"
    if read_state(run_dir).get("trained"):
        return ("evaluate", "trained, not evaluated") if spec.evaluate else ("finish", "trained")
    try:
        _, steps, _ = zoo.latest_model_in_run(folder, spec.env)
    except FileNotFoundError:
        return "restart", f"{folder} has no readable model (killed before its first save): started again"
    return "resume", f"interrupted at {steps} agent-steps ({folder})"


# -------------------------------------------------------------------------------------------------------- commands


def format_value(value: Any) -> str:
    """A campaign value as train.py's ``key:value`` parser reads it back (strings as they are, others as Python)."""
    return value if isinstance(value, str) else repr(value)


def train_command(spec: RunSpec, run_dir: Path, python: str, resume: Optional[Path] = None) -> list[str]:
    """:return: the train.py command of a run (a new one, or ``--resume`` of its folder)."""
    command = [python, str(EXAMPLES / "train.py")]
    if resume is not None:
        command += ["--resume", str(resume)]
    else:
        command += ["--algo", spec.algo, "--env", spec.env, "--seed", str(spec.seed), "-f", str(run_dir),
                    "--eval-freq", str(spec.eval_freq), "--eval-episodes", str(spec.eval_episodes),
                    "--save-freq", str(spec.save_freq)]
        if spec.conf is not None:
            command += ["-conf", str(spec.conf)]
        if spec.hyperparams:
            command += ["--hyperparams", *(f"{key}:{format_value(value)}" for key, value in spec.hyperparams.items())]
        if spec.env_kwargs:
            command += ["--env-kwargs", *(f"{key}:{format_value(value)}" for key, value in spec.env_kwargs.items())]
    if issubclass(zoo.get_algo_class(spec.algo), OffPolicyAlgorithm):
        # checkpoints carry the replay buffer, so that a resumed run does not restart learning
        # from an empty buffer (DGN's 50k agent transitions: about 0.6 GB per checkpoint); given on resume too, for
        # runs started before the campaign asked for it
        command += ["--save-replay-buffer"]
    if spec.n_timesteps is not None:
        command += ["-n", str(spec.n_timesteps)]
    return [*command, "--num-threads", str(spec.threads), "--no-progress"]


def find_model(spec: RunSpec, run_dir: Path, which: str = "final") -> Optional[Path]:
    """:return: where a run's final (``<env>.zip``) or best model is, ``None`` without a train.py run folder."""
    folder = train_folder(spec, run_dir)
    if folder is None:
        return None
    return folder / ("best_model.zip" if which == "best" else f"{spec.env}.zip")


def model_path(spec: RunSpec, run_dir: Path, which: str = "final") -> Path:
    """:return: the final or best model of a run (see :func:`find_model`); a run without a train.py folder is an error."""
    model = find_model(spec, run_dir, which)
    if model is None:
        raise FileNotFoundError(f"{run_dir} holds no train.py run folder.")
    return model


def has_final_model(spec: RunSpec, run_dir: Path) -> bool:
    """Whether a run's final model is on this machine."""
    model = find_model(spec, run_dir)
    return model is not None and model.is_file()


def evaluate_command(spec: RunSpec, run_dir: Path, evaluation: dict[str, Any], python: str) -> list[str]:
    """:return: the evaluate.py command of a run's final (or best) model, greedy, written to its evaluation.csv."""
    command = [python, str(EXAMPLES / "evaluate.py"), "--env", spec.env,
               "--models", str(model_path(spec, run_dir, evaluation["model"])), "--algos", spec.algo,
               "--labels", spec.run_id, "--n-episodes", str(evaluation["n_episodes"]),
               "--n-envs", str(evaluation["n_envs"]), "--seed", str(evaluation["seed"]),
               "--csv", str(run_dir / "evaluation.csv")]
    if evaluation["both_protocols"]:
        command.append("--both-protocols")
    if spec.env_kwargs:
        command += ["--env-kwargs", *(f"{key}:{format_value(value)}" for key, value in spec.env_kwargs.items())]
    return command


def scale_command(job: dict[str, Any], campaign: Campaign, runs_dir: Path, results_dir: Path, python: str) -> list[str]:
    """:return: the scale.py command of a ``scale`` entry (the final models of its runs at its seed)."""
    seed = job.get("seed", 0)
    specs = [next(spec for spec in campaign.entry_runs(entry) if spec.seed == seed) for entry in job["runs"]]
    command = [python, str(EXAMPLES / "scale.py"), "--models",
               *(str(model_path(spec, runs_dir / spec.run_id)) for spec in specs),
               "--algos", *(spec.algo for spec in specs), "--labels", *(spec.label for spec in specs),
               "--team-sizes", *map(str, job["team_sizes"]), "--env", job.get("env", specs[0].env),
               "--csv", str(results_dir / f"scale_{job['name']}.csv")]
    for key in ("n_episodes", "n_envs", "map_mode", "ev_steps"):
        if key in job:
            command += [f"--{key.replace('_', '-')}", str(job[key])]
    if job.get("respawn", False):
        command.append("--respawn")
    env_kwargs = job.get("env_kwargs", specs[0].env_kwargs)
    if env_kwargs:
        command += ["--env-kwargs", *(f"{key}:{format_value(value)}" for key, value in env_kwargs.items())]
    return command


def tuning_command(tuning: dict[str, Any], worker_index: int, runs_dir: Path, results_dir: Path, python: str,
                   git_commit: bool) -> list[str]:
    """
    :param tuning: the campaign's ``tuning`` section.
    :param worker_index: the worker (0, 1, ...: its ``--worker-index``).
    :param runs_dir: the runs folder (the study's run folder is ``<runs_dir>/tuning/<name>``).
    :param results_dir: the results folder (the study's copy goes to ``<results_dir>/tuning/<name>``).
    :param python: the interpreter.
    :param git_commit: whether the worker commits the copy after every trial.
    :return: the tuning/tune.py command of the worker (every worker runs the same study).
    """
    command = [python, str(TUNE), "--env", tuning["env"], "--study-name", tuning["name"],
               # the study-wide cap decides; a worker stops when the study holds that many trials
               "--n-trials", str(tuning["max_total_trials"]), "--max-total-trials", str(tuning["max_total_trials"]),
               "-n", str(tuning["n_timesteps"]), "--n-evaluations", str(tuning["n_evaluations"]),
               "--eval-episodes", str(tuning["eval_episodes"]), "--search-space", tuning["search_space"],
               "--seed", str(tuning["seed"]), "--worker-index", str(worker_index), "--num-threads", "1",
               "-f", str(runs_dir), "--results-dir", str(results_dir / "tuning")]
    if tuning["hyperparams"]:
        command += ["-params", *(f"{key}:{format_value(value)}" for key, value in tuning["hyperparams"].items())]
    if tuning["env_kwargs"]:
        command += ["--env-kwargs", *(f"{key}:{format_value(value)}" for key, value in tuning["env_kwargs"].items())]
    if tuning["trainer"]:
        command += ["--trainer", str(tuning["trainer"])]
    if git_commit:
        command.append("--git-commit")
    return command


def tuning_results(tuning: dict[str, Any], results_dir: Path) -> Path:
    """
    :param tuning: the campaign's ``tuning`` section.
    :param results_dir: the results folder.
    :return: the study's folder in the results (tune.py's ``--results-dir``: summary and a copy of study.db).
    """
    return results_dir / "tuning" / tuning["name"]


def tuning_progress(tuning: dict[str, Any], results_dir: Path) -> int:
    """
    :param tuning: the campaign's ``tuning`` section.
    :param results_dir: the results folder.
    :return: the finished (complete or pruned) trials of the study in its results copy (0 without one).
    """
    from sb3_coolman.tuning.storage import embedded_storage_path, finished_trials

    copy = embedded_storage_path(tuning_results(tuning, results_dir))
    return len(finished_trials(copy, tuning["name"])) if copy.is_file() else 0


def write_tuned_preset(tuning: dict[str, Any], results_dir: Path) -> Optional[str]:
    """
    Write the study's best trial (its ``best_hyperparams.yml``) as the preset file ``writes``, once the study holds
    ``max_total_trials`` finished trials. Written beside and renamed over, since a ``writes`` file that exists means
    the study is done: a runner killed in the middle must not leave half a preset.

    :param tuning: the campaign's ``tuning`` section.
    :param results_dir: the results folder.
    :return: ``None`` when written, else why not.
    """
    n_finished = tuning_progress(tuning, results_dir)
    if n_finished < tuning["max_total_trials"]:
        return f"the study holds {n_finished} of its {tuning['max_total_trials']} finished trials"
    best = tuning_results(tuning, results_dir) / "best_hyperparams.yml"
    if not best.is_file():
        return f"{best} is missing (no complete trial?)"
    source = best.relative_to(REPO_ROOT) if best.is_relative_to(REPO_ROOT) else best
    header = (f"# The tuned preset: the best trial of the campaign's Optuna study {tuning['name']!r} ({n_finished} "
              f"finished trials of up to\n# {tuning['n_timesteps']} agent-steps, pruned ones fewer), copied from {source} "
              "by examples/campaign.py.\n")
    writes = Path(tuning["writes"])
    writes.parent.mkdir(parents=True, exist_ok=True)
    zoo.replace_atomically(writes, lambda partial: partial.write_text(header + best.read_text()))
    return None


# ---------------------------------------------------------------------------------------------------------- results


def git_commit_hash() -> Optional[str]:
    """:return: the checkout's commit (``None`` outside a git checkout)."""
    from sb3_coolman.pretrained import git_commit

    return git_commit(REPO_ROOT)


def copy_results(spec: RunSpec, run_dir: Path, results_dir: Path) -> Path:
    """
    Copy a finished run's small outputs (never a model) into ``<results dir>/<run id>/``, with ``run.json``.

    :return: that folder.
    """
    target = results_dir / spec.run_id
    target.mkdir(parents=True, exist_ok=True)
    folder = train_folder(spec, run_dir)
    for name in RUN_OUTPUTS:
        # the settings live in <run>/<env id>/ (RL Zoo's place) or, in older runs, at the top of the run folder
        source_folder = zoo.run_settings_folder(folder) if folder is not None and name in zoo.SETTINGS_FILES else folder
        if source_folder is not None and (source_folder / name).is_file():
            shutil.copy2(source_folder / name, target / name)
    if (run_dir / "evaluation.csv").is_file():
        shutil.copy2(run_dir / "evaluation.csv", target / "evaluation.csv")
    from sb3_coolman.common.precision import machine_summary

    state = read_state(run_dir)
    final = model_path(spec, run_dir)
    # the code each training segment ran (the commit when it started; segments of older runners have none), in order
    train_commits = list(dict.fromkeys(segment["commit"] for segment in state.get("segments", []) if segment.get("commit")))
    run = dict(run_id=spec.run_id, entry=spec.entry, label=spec.label, algo=spec.algo, env=spec.env, seed=spec.seed,
               n_timesteps=spec.n_timesteps, agent_steps=zoo.model_steps(final) if final.is_file() else None,
               train_wall_seconds=round(sum(segment["seconds"] for segment in state.get("segments", [])), 1),
               train_segments=len(state.get("segments", [])), evaluate_wall_seconds=state.get("evaluate_seconds"),
               train_threads=spec.threads,  # the wall time's context: torch threads of the training
               # commit: the code the last training segment ran (the checkout's commit now when no segment says)
               commit=train_commits[-1] if train_commits else git_commit_hash(), train_commits=train_commits,
               evaluate_commit=state.get("evaluate_commit"),
               finished=time.strftime("%Y-%m-%dT%H:%M:%S"), run_folder=str(folder),
               # the machine that finished the run (its last segment; state.json has the segments): without native
               # bfloat16, precision="auto" trains the encoders in float32 on the CPU
               finished_on=machine_summary())
    (target / "run.json").write_text(json.dumps(run, indent=2) + "\n")
    return target


def read_evaluations(campaign: Campaign, results_dir: Path) -> list[dict[str, Any]]:
    """:return: the evaluation rows of every run copied into the results, with ``run_id``, ``entry`` and ``seed``."""
    rows = []
    for spec in campaign.runs:
        path = results_dir / spec.run_id / "evaluation.csv"
        if not path.is_file():
            continue
        with open(path, newline="") as file:
            for row in csv.DictReader(file):
                rows.append({"run_id": spec.run_id, "entry": spec.entry, "entry_label": spec.label, "seed": spec.seed,
                             **row})
    return rows


def aggregate(rows: list[dict[str, Any]], metrics: tuple[str, ...] = SUMMARY_METRICS,
              confidence: float = 0.95) -> list[dict[str, Any]]:
    """
    Over seeds: per entry, protocol and metric, the mean of the runs' values and Student's t interval over seeds
    (:func:`sb3_coolman.evaluation.t_interval`: ``scipy.stats.t.interval`` around the standard error, n_seeds - 1
    degrees of freedom; no interval for a single seed).

    :param rows: evaluation rows (:func:`read_evaluations`), one per run and protocol.
    :param metrics: the columns to aggregate.
    :param confidence: coverage of the intervals.
    :return: one row per entry, protocol and metric: ``entry``, ``respawn``, ``metric``, ``n_seeds``, ``seeds``,
        ``mean``, ``low``, ``high``, ``values``.
    """
    import numpy as np

    from sb3_coolman.evaluation import t_interval

    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for row in rows:
        groups.setdefault((row["entry"], str(row["respawn"])), []).append(row)
    summary = []
    for (entry, respawn), members in groups.items():
        members = sorted(members, key=lambda row: row["seed"])
        for metric in metrics:
            values = [float(row[metric]) for row in members]
            finite = np.all(np.isfinite(values))
            low, high = t_interval(values, confidence) if finite else (float("nan"), float("nan"))
            summary.append(dict(entry=entry, label=members[0]["entry_label"], algo=members[0]["algo"],
                                respawn=respawn, metric=metric, n_seeds=len(values),
                                seeds=" ".join(str(row["seed"]) for row in members), mean=float(np.mean(values)),
                                low=low, high=high, values=" ".join(f"{value:.6g}" for value in values)))
    return summary


def _cell(mean: float, low: float, high: float, digits: int) -> str:
    import math

    if math.isnan(low):
        return f"{mean:.{digits}f}"
    return f"{mean:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]"


def write_summary(campaign: Campaign, results_dir: Path) -> Optional[Path]:
    """
    ``runs.csv`` (every run's evaluation rows), ``summary.csv`` (over seeds) and ``summary.md`` (both, per protocol).

    :return: the Markdown path, ``None`` when no run has been evaluated yet.
    """
    rows = read_evaluations(campaign, results_dir)
    if not rows:
        return None
    results_dir.mkdir(parents=True, exist_ok=True)
    with open(results_dir / "runs.csv", "w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    summary = aggregate(rows)
    with open(results_dir / "summary.csv", "w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=list(summary[0]))
        writer.writeheader()
        writer.writerows(summary)
    shown = ("mean_reward", "hits", "expired", "kd_ratio", "win_rate")
    lines = [f"# Campaign {campaign.name}", "", f"Written by examples/campaign.py from {campaign.path.name}; "
             f"{campaign.evaluation['n_episodes']} greedy battles per final model and protocol.", ""]
    for respawn in sorted({row["respawn"] for row in rows}, reverse=True):
        protocol = "with respawn" if respawn == "True" else "without respawn"
        lines += [f"## Over seeds, {protocol} (mean [95% t CI over seeds])", "",
                  "| entry | seeds | " + " | ".join(shown) + " |", "|" + " --- |" * (len(shown) + 2)]
        by_entry: dict[str, dict[str, dict[str, Any]]] = {}
        for item in summary:
            if item["respawn"] == respawn:
                by_entry.setdefault(item["entry"], {})[item["metric"]] = item
        for metrics in by_entry.values():
            first = metrics[shown[0]]
            cells = [_cell(metrics[m]["mean"], metrics[m]["low"], metrics[m]["high"], 3 if m == "mean_reward" else 2)
                     for m in shown]
            lines.append(f"| {first['label']} | {first['n_seeds']} | " + " | ".join(cells) + " |")
        lines += ["", f"## Per run, {protocol} (mean [95% CI over battles])", "",
                  "| run | " + " | ".join(shown) + " |", "|" + " --- |" * (len(shown) + 1)]
        for row in rows:
            if row["respawn"] == respawn:
                cells = [_cell(float(row[m]), float(row[f"{m}_low"]), float(row[f"{m}_high"]),
                               3 if m == "mean_reward" else 2) for m in shown]
                lines.append(f"| {row['run_id']} | " + " | ".join(cells) + " |")
        lines.append("")
    path = results_dir / "summary.md"
    path.write_text("\n".join(lines))
    return path


# ------------------------------------------------------------------------------------------------------------ runner


@dataclass
class Job:
    """A run, a scale entry or a tuning worker being worked on: its folder, the phases still to run, the running child."""

    key: str
    folder: Path
    phases: list[str]
    spec: Optional[RunSpec] = None
    scale: Optional[dict[str, Any]] = None
    #: a worker of the ``tuning`` section: its index
    tuning_worker: Optional[int] = None
    #: the running child's log file (in ``folder``)
    log_name: str = ""
    process: Optional[subprocess.Popen] = None
    phase: str = ""
    started: float = 0.0
    #: the checkout's commit when the running child started: the code it imported (a later commit on main, e.g.
    #: another run's results, does not change what it runs)
    commit: Optional[str] = None


class Runner:
    """
    Runs a campaign: see the module docstring.

    :param campaign: the campaign.
    :param runs_dir: where run folders live.
    :param results_dir: where the small outputs, summaries and plots go.
    :param parallel: cores to fill (trainings take their entry's ``threads``, other children one).
    :param python: the interpreter of the children.
    :param only: entry names to work on, or the tuning section's name (``None``: all).
    :param seeds: seeds to work on (``None``: all), e.g. every entry's seed 0 before any seed 1.
    :param git_commit: commit each run's results folder when it is copied.
    :param log: where progress lines go.
    :param stop_after: seconds after :meth:`run` starts at which it stops as on SIGTERM (``None``: never).
    """

    def __init__(self, campaign: Campaign, runs_dir: Path, results_dir: Path, parallel: int = 2,
                 python: str = sys.executable, only: Optional[list[str]] = None, git_commit: bool = False,
                 log: Callable[[str], None] = print, seeds: Optional[list[int]] = None,
                 stop_after: Optional[float] = None) -> None:
        self.campaign = campaign
        self.runs_dir = Path(runs_dir)
        self.results_dir = Path(results_dir)
        self.parallel = parallel
        self.python = python
        self.only = only
        self.seeds = seeds
        self.git_commit = git_commit
        self.log = log
        self.stop_after = stop_after
        self.deadline: Optional[float] = None  # time.monotonic() at which run() stops
        self.stopping: Optional[str] = None
        self.active: list[Job] = []
        self.failed: list[str] = []

    def specs(self) -> list[RunSpec]:
        return [spec for spec in self.campaign.runs
                if (self.only is None or spec.entry in self.only) and (self.seeds is None or spec.seed in self.seeds)]

    def plan(self) -> list[tuple[RunSpec, str, str]]:
        """:return: ``(run, status, reason)`` of every run (see :func:`run_status`)."""
        return [(spec, *run_status(spec, self.runs_dir / spec.run_id, self.results_dir)) for spec in self.specs()]

    def print_plan(self) -> None:
        counts: dict[str, int] = {}
        for spec, status, reason in self.plan():
            counts[status] = counts.get(status, 0) + 1
            self.log(f"{status:8s} {spec.run_id}: {reason}")
            run_dir = self.runs_dir / spec.run_id
            if status in ("train", "restart"):
                self.log(f"         $ {' '.join(train_command(spec, run_dir, self.python))}")
            elif status == "resume":
                self.log(f"         $ {' '.join(train_command(spec, run_dir, self.python, train_folder(spec, run_dir)))}")
        if self._tuning_selected():
            tuning = self.campaign.tuning
            try:
                progress = f"{tuning_progress(tuning, self.results_dir)} of {tuning['max_total_trials']} trials finished"
            except Exception as error:  # e.g. a copy written by another Optuna version
                progress = f"its copy in {tuning_results(tuning, self.results_dir)} cannot be read: {error}"
            state = "done: " + str(tuning["writes"]) + " exists" if tuning["writes"].is_file() else progress
            self.log(f"tuning   {tuning['name']}: {tuning['workers']} workers, {state}")
            if not tuning["writes"].is_file():
                command = tuning_command(tuning, 0, self.runs_dir, self.results_dir, self.python, self.git_commit)
                self.log(f"         $ {' '.join(command)}")
        for job in self.campaign.scale:
            if not self._scale_selected(job):
                continue
            state = ("done" if self._scale_done(job) or self._scale_committed(job) else "ready" if self._scale_ready(job)
                     else "once those runs are done")
            self.log(f"scale    {job['name']}: {', '.join(job['runs'])} (seed {job.get('seed', 0)}) to {job['team_sizes']} "
                     f"agents{' with respawn' if job.get('respawn', False) else ''}"
                     f"{', ' + job['map_mode'] + ' map' if 'map_mode' in job else ''}, {state}")
        for job in self.campaign.plots:
            self.log(f"plot     {job['name']}: {', '.join(job['runs'])}")
        self.log("plan: " + ", ".join(f"{count} {status}" for status, count in sorted(counts.items())))

    # -- signals -------------------------------------------------------------------------------------------------
    def _handle_signal(self, signum: int, frame: Any) -> None:
        if signum == signal.SIGTERM and self._deadline_passed() and self.stopping is not None:
            # the children got the deadline's SIGTERM and save: a second would cut their saves short (SignalStop)
            self.log("SIGTERM received while the --stop-after stop waits for the children to save: not forwarded")
            return
        self._stop(signum, f"{signal.Signals(signum).name} received")

    def _deadline_passed(self) -> bool:
        return self.deadline is not None and time.monotonic() >= self.deadline

    def _stop(self, signum: int, why: str) -> None:
        """
        Stop: pass ``signum`` to the running children (they save) and start nothing more.

        :param signum: the signal to forward.
        :param why: the log line's reason.
        """
        first = self.stopping is None
        self.stopping = self.stopping or signal.Signals(signum).name
        self.log(f"{why}: {'stopping; ' if first else ''}forwarded to {len(self.active)} children, waiting "
                 "for them to save")
        for job in self.active:
            if job.process is not None and job.process.poll() is None:
                job.process.send_signal(signum)

    # -- phases ----------------------------------------------------------------------------------------------------
    def _start_phase(self, job: Job) -> bool:
        """Start the job's next phase. :return: False when there was nothing to start (the job is complete)."""
        while job.phases:
            job.phase = job.phases.pop(0)
            if job.phase == "tune" and self.campaign.tuning["writes"].is_file():
                continue  # a spare worker, admitted after the others finished the study
            if job.phase == "finish":
                self._finish(job)
                continue
            if job.tuning_worker is not None:
                command, log_name = tuning_command(self.campaign.tuning, job.tuning_worker, self.runs_dir,
                                                   self.results_dir, self.python, self.git_commit), "tune.log"
            elif job.scale is not None:
                command, log_name = scale_command(job.scale, self.campaign, self.runs_dir, self.results_dir,
                                                  self.python), "scale.log"
            elif job.phase == "evaluate":
                command, log_name = evaluate_command(job.spec, job.folder, self.campaign.evaluation, self.python), \
                    "evaluate.log"
            else:
                resume = train_folder(job.spec, job.folder) if job.phase == "resume" else None
                if job.phase == "restart":
                    shutil.rmtree(job.folder / job.spec.algo, ignore_errors=True)
                command, log_name = train_command(job.spec, job.folder, self.python, resume), "train.log"
            job.log_name = log_name
            self.log(f"[{job.key}] {job.phase}: {' '.join(command[1:3])} ... (log: {job.folder / log_name})")
            threads = str(job.spec.threads if job.spec is not None and log_name == "train.log" else 1)
            env = {**os.environ, "OMP_NUM_THREADS": threads, "MKL_NUM_THREADS": threads}
            with open(job.folder / log_name, "a") as log_file:
                log_file.write(f"\n$ {' '.join(command)}\n")
                log_file.flush()
                # its own session: a terminal's Ctrl-C reaches the child once, forwarded by the runner
                job.process = subprocess.Popen(command, stdout=log_file, stderr=subprocess.STDOUT, env=env,
                                               cwd=str(REPO_ROOT), start_new_session=True)
            job.started = time.time()
            job.commit = git_commit_hash()
            update_lock(job.folder, job.process.pid)
            return True
        return False

    def _phase_ended(self, job: Job, returncode: int) -> bool:
        """Book-keeping after a child ended. :return: whether the job goes on."""
        seconds = time.time() - job.started
        if job.spec is not None:
            state = read_state(job.folder)
            if job.phase in ("train", "restart", "resume"):
                state.setdefault("segments", []).append(dict(phase=job.phase, seconds=round(seconds, 1),
                                                             returncode=returncode, ended=time.strftime("%Y-%m-%dT%H:%M:%S"),
                                                             commit=job.commit))
                state["trained"] = returncode == 0
            elif returncode == 0:
                state["evaluate_seconds"] = round(seconds, 1)
                state["evaluate_commit"] = job.commit
            write_state(job.folder, state)
        if returncode == 0:
            return True
        if self.stopping is not None:
            self.log(f"[{job.key}] {job.phase} stopped by {self.stopping} (exit {returncode}) after {seconds:.0f} s: "
                     "resumed at the next invocation")
        else:
            self.log(f"[{job.key}] {job.phase} FAILED (exit {returncode}) after {seconds:.0f} s; see "
                     f"{job.folder / job.log_name}")
            self.failed.append(job.key)
        return False

    def _finish(self, job: Job) -> None:
        if job.tuning_worker is not None:
            # every worker returns only once no trial of the study runs anywhere: the first to end at the cap writes
            tuning = self.campaign.tuning
            if tuning["writes"].is_file():
                return
            problem = write_tuned_preset(tuning, self.results_dir)
            if problem is not None:
                self.log(f"[{job.key}] ended; the tuned preset is not written: {problem}")
                return
            self.log(f"[{job.key}] study done: the tuned preset is {tuning['writes']}")
            if self.git_commit:  # the preset: the workers committed the study's copy after every trial
                self._commit([tuning["writes"]], f"campaign {self.campaign.name}: the tuned preset, from study "
                                                 f"{tuning['name']}")
            return
        if job.scale is not None:
            (job.folder / DONE).write_text(json.dumps({"finished": time.strftime("%Y-%m-%dT%H:%M:%S")}))
            outputs = [self.results_dir / f"scale_{job.scale['name']}.{suffix}" for suffix in ("csv", "png")]
            self.log(f"[{job.key}] done: {outputs[0]}")
            if self.git_commit:
                self._commit(outputs, f"campaign {self.campaign.name}: {job.key} (Table 1 deployment) finished")
            return
        target = copy_results(job.spec, job.folder, self.results_dir)
        (job.folder / DONE).write_text((target / "run.json").read_text())
        self.log(f"[{job.key}] done: results in {target}")
        write_summary(self.campaign, self.results_dir)
        if self.git_commit:
            self._commit(target, f"campaign {self.campaign.name}: {job.spec.run_id} ({job.spec.algo}, seed "
                                 f"{job.spec.seed}) finished")

    def _commit(self, path: Union[Path, list[Path]], message: str) -> None:
        """Commit ``path`` (a run's results folder, or a scale entry's files) and the summaries, nothing else staged."""
        paths = [item for item in (path if isinstance(path, list) else [path]) if item.exists()]
        if not paths:
            self.log(f"WARNING: nothing to commit for {message!r}: {path} does not exist")
            return
        paths += [self.results_dir / name for name in ("summary.md", "summary.csv", "runs.csv")
                  if (self.results_dir / name).is_file()]
        problem = zoo.git_commit_paths(paths, message)
        if problem is not None:
            self.log(f"WARNING: git commit of {path} failed: {problem}")

    def _spec(self, run_id: str) -> Optional[RunSpec]:
        return next((spec for spec in self.campaign.runs if spec.run_id == run_id), None)

    def _scale_done(self, job: dict[str, Any]) -> bool:
        return (self.runs_dir / f"_scale_{job['name']}" / DONE).is_file()

    def _scale_committed(self, job: dict[str, Any]) -> Optional[Path]:
        """:return: the deployment's CSV in the results when it holds every team size of the entry (done elsewhere)."""
        path = self.results_dir / f"scale_{job['name']}.csv"
        try:
            with open(path, newline="") as file:
                sizes = {int(row["team_size"]) for row in csv.DictReader(file) if row.get("team_size")}
        except (FileNotFoundError, KeyError, ValueError):
            return None
        return path if set(job["team_sizes"]) <= sizes else None

    def _scale_sources(self, job: dict[str, Any]) -> list[Path]:
        """:return: the ``done.json`` of every run a ``scale`` entry deploys."""
        return [self.runs_dir / f"{entry}_s{job.get('seed', 0)}" / DONE for entry in job["runs"]]

    def _source_state(self, done: Path) -> str:
        """
        :return: of a run a deployment needs: ``"ready"`` (done here, or its results committed and its final model
            here), ``"elsewhere"`` (results committed, model not here) or ``"waiting"``.
        """
        if done.is_file():
            return "ready"
        spec = self._spec(done.parent.name)
        if spec is None or committed_results(spec, self.results_dir) is None:
            return "waiting"
        return "ready" if has_final_model(spec, done.parent) else "elsewhere"

    def _scale_ready(self, job: dict[str, Any]) -> bool:
        return all(self._source_state(path) == "ready" for path in self._scale_sources(job))

    def _scale_selected(self, job: dict[str, Any]) -> bool:
        """Whether ``--only`` and ``--seeds`` leave a ``scale`` entry in (one of its runs, its seed)."""
        return (self.only is None or bool(set(job["runs"]) & set(self.only))) and (
            self.seeds is None or job.get("seed", 0) in self.seeds
        )

    def _tuning_selected(self) -> bool:
        """Whether the campaign has a ``tuning`` section and ``--only`` leaves it in (its name, or no ``--only``)."""
        return self.campaign.tuning is not None and (self.only is None or self.campaign.tuning["name"] in self.only)

    def _tuning_jobs(self) -> list[Job]:
        """The study's workers (none once its preset is written)."""
        if not self._tuning_selected():
            return []
        tuning = self.campaign.tuning
        if tuning["writes"].is_file():
            self.log(f"[tuning {tuning['name']}] done: {tuning['writes']} exists (move it away to tune again)")
            return []
        folder = self.runs_dir / f"_tuning_{tuning['name']}"
        return [Job(key=f"tuning {tuning['name']} worker {index}", folder=folder / f"worker_{index}",
                    phases=["tune", "finish"], tuning_worker=index) for index in range(tuning["workers"])]

    def _training_jobs(self, only_runs: Optional[set[str]] = None) -> tuple[list[Job], set[str]]:
        """
        :param only_runs: run ids to consider (``None``: every selected run, and those done or skipped are logged).
        :return: the jobs of the runs that need work, and the ids of those skipped (a conf file not written yet).
        """
        jobs, skipped = [], set()
        for spec, status, reason in self.plan():
            if only_runs is not None and spec.run_id not in only_runs:
                continue
            if status in ("done", "skip", "locked"):
                if only_runs is None:
                    self.log(f"[{spec.run_id}] {status}: {reason}")
                if status == "skip":
                    skipped.add(spec.run_id)
            else:
                jobs.append(Job(key=spec.run_id, folder=self.runs_dir / spec.run_id, phases=[], spec=spec))
        return jobs, skipped

    def _scale_jobs(self) -> list[Job]:
        jobs = []
        for scale in self.campaign.scale:
            if not self._scale_selected(scale):
                continue
            states = {path.parent.name: self._source_state(path) for path in self._scale_sources(scale)}
            waiting = [run_id for run_id, state in states.items() if state != "ready"]
            elsewhere = [run_id for run_id, state in states.items() if state == "elsewhere"]
            committed = self._scale_committed(scale)
            if self._scale_done(scale):
                self.log(f"[scale {scale['name']}] done already")
            elif committed:
                self.log(f"[scale {scale['name']}] done: {committed} is committed")
            elif elsewhere:
                self.log(f"[scale {scale['name']}] cannot run here: {elsewhere} finished, but their final models are not "
                         f"in {self.runs_dir} (trained on another machine); copy their model zips there to deploy them")
            elif waiting:
                self.log(f"[scale {scale['name']}] waits for {waiting}")
            else:
                jobs.append(Job(key=f"scale {scale['name']}", folder=self.runs_dir / f"_scale_{scale['name']}",
                                phases=["scale", "finish"], scale=scale))
        return jobs

    @staticmethod
    def _threads(job: Job) -> int:
        """The cores a job takes: its training's ``threads`` (evaluations and deployments run on one)."""
        return job.spec.threads if job.spec is not None else 1

    def _has_room(self, job: Job) -> bool:
        """Whether ``job`` fits beside the active ones in ``parallel`` cores (one that needs more runs alone)."""
        busy = sum(self._threads(active) for active in self.active)
        return not self.active or busy + self._threads(job) <= self.parallel

    def _pool(self, jobs: list[Job]) -> None:
        """Run jobs, at most ``parallel`` cores' worth at a time (see :meth:`_has_room`), until all are done or a
        signal stops the runner."""
        pending = list(jobs)
        while pending or self.active:
            if self.stopping is None and self._deadline_passed():
                self._stop(signal.SIGTERM, f"--stop-after {self.stop_after:g} s reached (SIGTERM)")
            while pending and self._has_room(pending[0]) and self.stopping is None:
                job = pending.pop(0)
                if job.spec is not None:
                    # again: another runner may have taken it
                    status, reason = run_status(job.spec, job.folder, self.results_dir)
                    if status in ("done", "skip", "locked"):
                        self.log(f"[{job.key}] {status}: {reason}")
                        continue
                    job.phases = self._phases(job.spec, status)
                if not acquire_lock(job.folder):
                    self.log(f"[{job.key}] locked: another runner works on it (PID {lock_holder(job.folder)})")
                    continue
                if self._start_phase(job):
                    self.active.append(job)
                else:
                    release_lock(job.folder)
            if self.stopping is not None:
                pending.clear()
            for job in list(self.active):
                returncode = job.process.poll()
                if returncode is None:
                    continue
                if self._phase_ended(job, returncode) and self.stopping is None and self._start_phase(job):
                    continue
                self.active.remove(job)
                update_lock(job.folder, None)
                release_lock(job.folder)
            time.sleep(0.2)

    @staticmethod
    def _phases(spec: RunSpec, status: str) -> list[str]:
        first = {"train": ["train"], "restart": ["restart"], "resume": ["resume"], "evaluate": [], "finish": []}[status]
        return [*first, *(["evaluate"] if spec.evaluate else []), "finish"]

    def plot(self) -> None:
        """
        Draw the ``plots`` entries from the finished runs (examples/plot_curves.py), read from their results folders
        (the config, monitor CSV and evaluations every finished run leaves there), so that a figure holds every
        finished run, also those trained on another machine, not only the runs whose folders are here.
        """
        for job in self.campaign.plots:
            if self._deadline_passed():
                self.log(f"[plot {job['name']}] not drawn: --stop-after reached (the next invocation draws it)")
                continue
            folders, labels = [], []
            for entry in job["runs"]:
                for spec in self.campaign.entry_runs(entry):
                    finished = committed_results(spec, self.results_dir)
                    if finished is not None:
                        folders.append(str(finished))
                        labels.append(spec.label)
            if not folders:
                self.log(f"[plot {job['name']}] no finished run yet")
                continue
            output = self.results_dir / f"{job['name']}.png"
            command = [self.python, str(EXAMPLES / "plot_curves.py"), "--runs", *folders, "--labels", *labels,
                       "-o", str(output)]
            for key in ("source", "x_axis", "window", "title"):
                if key in job:
                    command += [f"--{key.replace('_', '-')}", str(job[key])]
            result = subprocess.run(command, capture_output=True, text=True, cwd=str(REPO_ROOT))
            if result.returncode == 0:
                self.log(f"[plot {job['name']}] {output}")
                if self.git_commit:
                    self._commit([output], f"campaign {self.campaign.name}: {job['name']} redrawn")
            else:
                self.log(f"[plot {job['name']}] FAILED: {(result.stderr or result.stdout).strip().splitlines()[-1:]}")

    def run(self) -> int:
        """
        Work through the campaign.

        :return: the exit status: 0 (everything asked for is done or skipped), 1 (a child failed), 130 / 143 (stopped
            by SIGINT / SIGTERM after the children saved).
        """
        self.runs_dir.mkdir(parents=True, exist_ok=True)
        self.deadline = None if self.stop_after is None else time.monotonic() + self.stop_after
        previous = {signum: signal.signal(signum, self._handle_signal) for signum in (signal.SIGINT, signal.SIGTERM)}
        try:
            # the study's workers first, beside the trainings that do not wait for it
            training, skipped = self._training_jobs()
            self._pool([*self._tuning_jobs(), *training])
            if self.stopping is None and skipped:
                # the runs skipped for a missing conf file: the tuned preset's, once the study above wrote it
                waited, still_skipped = self._training_jobs(only_runs=skipped)
                if still_skipped:
                    self.log(f"still skipped (conf file missing): {sorted(still_skipped)}")
                self._pool(waited)
            if self.stopping is None:
                self._pool(self._scale_jobs())
        finally:
            for signum, handler in previous.items():
                signal.signal(signum, handler)
        if self.stopping is not None:
            return zoo.SIGNAL_EXIT_STATUS.get(self.stopping, 130)
        summary = write_summary(self.campaign, self.results_dir)
        if summary is not None:
            self.log(f"summary: {summary}")
        self.plot()
        done = sum(status == "done" for _, status, _ in self.plan())
        self.log(f"{done} of {len(self.specs())} runs done" + (f"; failed: {self.failed}" if self.failed else ""))
        return 1 if self.failed else 0


_DURATION = re.compile(r"^(?:(?P<h>\d+(?:\.\d+)?)h)?(?:(?P<m>\d+(?:\.\d+)?)m)?(?:(?P<s>\d+(?:\.\d+)?)s)?$")


def parse_duration(text: str) -> float:
    """
    :param text: a duration with units, such as ``2h40m``, ``150m``, ``1.5h`` or ``90s``.
    :return: its seconds (positive).
    :raises argparse.ArgumentTypeError: for text without units, or a zero duration.
    """
    match = _DURATION.match(text.strip().lower())
    if not text.strip() or match is None or not any(match.groupdict().values()):
        raise argparse.ArgumentTypeError(f"{text!r} is not a duration: give hours, minutes or seconds with their units, "
                                         "such as 2h40m, 150m, 1.5h or 90s")
    seconds = sum(float(match[unit] or 0) * scale for unit, scale in (("h", 3600), ("m", 60), ("s", 1)))
    if seconds <= 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be positive (a zero duration would stop at once)")
    return seconds


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("campaign", help="the campaign YAML file (e.g. examples/campaigns/paper.yml)")
    parser.add_argument("--runs-dir", default=None, help="run folders (default: ~/coolman_runs/<campaign name>)")
    parser.add_argument("--results-dir", default=None,
                        help="small outputs, summaries, plots (default: docs/results/campaign/<campaign name> in the repo)")
    parser.add_argument("--parallel", type=int, default=2,
                        help="cores to fill: trainings take their entry's threads (default 1), evaluations and "
                             "deployments one (default: 2)")
    parser.add_argument("--only", nargs="+", default=None,
                        help="work on these entries only (names of runs entries, or the tuning section's)")
    parser.add_argument("--seeds", nargs="+", type=int, default=None,
                        help="work on these seeds only (e.g. --seeds 0: every entry's first seed before the others)")
    parser.add_argument("--dry-run", action="store_true", help="print the plan (what would run, resume, skip) and exit")
    parser.add_argument("--git-commit", action="store_true", help="git-commit each run's results folder when it finishes")
    parser.add_argument("--python", default=sys.executable, help="interpreter of the children (default: this one)")
    parser.add_argument("--stop-after", type=parse_duration, default=None, metavar="DURATION",
                        help="stop as on SIGTERM this long after starting (e.g. 2h40m; the children save, exit 143): "
                             "for a deadline known in advance")
    return parser


def main(argv: Optional[list[str]] = None) -> int:
    """
    :param argv: command-line arguments (default: ``sys.argv[1:]``).
    :return: the exit status (see :meth:`Runner.run`; 0 for ``--dry-run``).
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.parallel < 1:
        parser.error("--parallel must be at least 1")
    campaign = load_campaign(args.campaign)
    if args.only is not None:
        known = {spec.entry for spec in campaign.runs} | ({campaign.tuning["name"]} if campaign.tuning else set())
        unknown = sorted(set(args.only) - known)
        if unknown:
            parser.error(f"--only {unknown}: not entries of {campaign.path} ({sorted(known)})")
    # absolute: the children run in the repository root, the runner wherever it was started
    runs_dir = (Path(args.runs_dir).expanduser() if args.runs_dir else Path.home() / "coolman_runs" / campaign.name).resolve()
    results_dir = (Path(args.results_dir) if args.results_dir
                   else REPO_ROOT / "docs" / "results" / "campaign" / campaign.name).resolve()
    if args.seeds is not None:
        unknown_seeds = sorted(set(args.seeds) - {spec.seed for spec in campaign.runs})
        if unknown_seeds:
            parser.error(f"--seeds {unknown_seeds}: no run of {campaign.path} has them "
                         f"(seeds: {sorted({s.seed for s in campaign.runs})})")
    runner = Runner(campaign, runs_dir, results_dir, parallel=args.parallel, python=args.python, only=args.only,
                    git_commit=args.git_commit, log=lambda line: print(line, flush=True), seeds=args.seeds,
                    stop_after=args.stop_after)
    print(f"Campaign {campaign.name} ({campaign.path}): {len(runner.specs())} runs; runs in {runs_dir}, results in "
          f"{results_dir}", flush=True)
    if args.dry_run:
        runner.print_plan()
        return 0
    return runner.run()


def cli(argv: Optional[list[str]] = None) -> int:
    """Run :func:`main`; a bad campaign file or argument ends with one clear line and exit status 2."""
    status = 0

    def run(arguments: Optional[list[str]]) -> None:
        nonlocal status
        status = main(arguments)

    return zoo.run_cli(run, argv, prog=Path(__file__).name) or status


if __name__ == "__main__":
    sys.exit(cli())
