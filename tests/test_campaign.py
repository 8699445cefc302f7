"""
``sb3_coolman.campaign``: campaign file checks, the plan, run -> skip, resume of an interrupted run, locks, SIGTERM
forwarding and the aggregation over seeds. The runs are tiny (2 v 2 on a 6 x 6 map, 16-step battles, a hundred
agent-steps), so each training or evaluation child takes seconds.
"""

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import optuna
import pytest
import yaml
from optuna.trial import TrialState
from scipy import stats

from sb3_coolman import campaign, zoo

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"

TINY_ENV = {"n_agents": 2, "n_opponents": 2, "map_size": 6, "max_cycles": 16, "opponent": "random"}
TINY_PPO = {"n_envs": 1, "n_steps": 16, "batch_size": 16, "n_epochs": 1}


def write_campaign(folder: Path, n_timesteps: int = 96, **changes) -> Path:
    """A one-run campaign (CoolmanPPO, seed 0) plus an entry whose conf file does not exist."""
    data = {
        "name": "tiny",
        "defaults": {"seeds": [0], "n_timesteps": n_timesteps, "eval_freq": 48, "eval_episodes": 1, "save_freq": 48,
                     "env_kwargs": TINY_ENV},
        "evaluation": {"n_episodes": 2, "n_envs": 1, "seed": 7, "both_protocols": True},
        "runs": [
            {"name": "coolman", "algo": "coolman_ppo", "hyperparams": TINY_PPO},
            {"name": "tuned", "algo": "coolman_ppo", "conf": str(folder / "missing_tuned.yml"), "conf_hint": "not tuned yet"},
        ],
        **changes,
    }
    path = folder / "campaign.yml"
    path.write_text(yaml.safe_dump(data))
    return path


def run_campaign(path: Path, tmp_path: Path, *args: str, wait: bool = True):
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    env.pop("SB3_COOLMAN_DEBUG", None)
    command = [sys.executable, str(EXAMPLES / "campaign.py"), str(path), "--runs-dir", str(tmp_path / "runs"),
               "--results-dir", str(tmp_path / "results"), *args]
    if not wait:
        return subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    return subprocess.run(command, env=env, capture_output=True, text=True, timeout=300)


# ------------------------------------------------------------------------------------------------ campaign files

BASE = "name: c\nruns:\n"


@pytest.mark.parametrize(
    "text, message",
    [
        (BASE + "  - {name: a, algo: ppo, seedz: [0]}\n", r"runs\[0\] \(a\): unknown key 'seedz'; known: name, label"),
        (BASE + "  - {name: a, algo: sac}\n", r"runs\[0\] \(a\): unknown algo 'sac'; choose one of"),
        (BASE + "  - {name: a, algo: ppo, env: battle-9v9}\n", r"runs\[0\] \(a\): unknown env id 'battle-9v9'"),
        (BASE + "  - {name: a, algo: ppo, seeds: [0, -1]}\n", r"runs\[0\] \(a\): seeds must be a non-empty list"),
        (BASE + "  - {name: a, algo: ppo, seeds: [one]}\n", r"runs\[0\] \(a\): seeds must be a non-empty list"),
        (BASE + "  - {name: a, algo: ppo, seeds: []}\n", r"runs\[0\] \(a\): seeds must be a non-empty list"),
        (BASE + "  - {name: a, algo: ppo, seeds: [1, 1]}\n", r"runs\[0\] \(a\): seeds \[1, 1\] repeat a seed"),
        (BASE + "  - {name: a, algo: ppo, n_timesteps: -5}\n", r"runs\[0\] \(a\): n_timesteps must be a positive integer"),
        (BASE + "  - {name: a, algo: ppo, threads: 0}\n", r"runs\[0\] \(a\): threads must be a positive integer"),
        (BASE + "  - {name: a, algo: ppo}\n  - {name: a, algo: dqn}\n", r"runs\[1\] \(a\): the name 'a' is used twice"),
        ("name: c\nrunz: []\n", r"the campaign: unknown key 'runz'"),
        ("name: c\nruns: []\n", r"runs must be a non-empty list"),
        (BASE + "  - {name: a, algo: ppo}\nplots:\n  - {name: p, runs: [b]}\n",
         r"plots\[0\] \(p\): runs \['b'\] are not entries of runs"),
        (BASE + "  - {name: a, algo: ppo}\nscale:\n  - {name: s, runs: [a], seed: 3, team_sizes: [8]}\n",
         r"scale\[0\] \(s\): seed 3 is not a seed of \['a'\]"),
        (BASE + "  - {name: a, algo: ppo}\nscale:\n  - {name: s, runs: [a], team_sizes: [8], respawn: yes please}\n",
         r"scale\[0\] \(s\): respawn must be true or false, got 'yes please'"),
        (BASE + "  - {name: a, algo: ppo}\nevaluation: {n_episodes: 0}\n", r"evaluation: n_episodes must be a positive"),
        ("name: c\nruns: [\n", r"is not valid YAML"),
        (BASE + "  - {name: a, algo: ppo}\ntuning: {name: t, max_total_trials: 3, n_timesteps: 100}\n",
         r"tuning: needs writes \(known keys: name, env"),
        (BASE + "  - {name: a, algo: ppo}\ntuning: {name: t, max_total_trials: 0, n_timesteps: 1, writes: x.yml}\n",
         r"tuning: max_total_trials must be a positive integer"),
        (BASE + "  - {name: a, algo: ppo}\ntuning: {name: t, max_total_trials: 3, n_timesteps: 1, writes: x.yml, "
         "workerz: 2}\n", r"tuning: unknown key 'workerz'"),
    ],
)
def test_a_bad_campaign_file_names_the_file_and_the_entry(tmp_path, text, message):
    path = tmp_path / "bad.yml"
    path.write_text(text)
    with pytest.raises(campaign.CampaignError, match=message) as error:
        campaign.load_campaign(path)
    assert str(error.value).startswith(str(path)) and "\n" not in str(error.value)


def test_the_command_line_turns_a_bad_file_into_one_line(tmp_path, capsys):
    path = tmp_path / "bad.yml"
    path.write_text(BASE + "  - {name: a, algo: sac}\n")
    assert campaign.cli([str(path), "--dry-run"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("sb3_coolman.campaign: error: ") and str(path) in err and len(err.splitlines()) == 1


def test_shipped_campaign_files_are_valid():
    paper = campaign.load_campaign(EXAMPLES / "campaigns" / "paper.yml")
    entries = {spec.entry for spec in paper.runs}
    assert {"coolman", "coolman_tuned", "ppo", "dgn", "dqn", "coolman_k3", "coolman_k4", "coolman_14v14_k4"} <= entries
    assert all(sorted(spec.seed for spec in paper.entry_runs(entry)) == [0, 1, 2] for entry in entries)
    assert {spec.n_timesteps for spec in paper.runs if spec.env == "battle-8v8"} == {2_000_000}
    assert paper.evaluation["n_episodes"] == 50 and paper.evaluation["both_protocols"]
    assert sorted({size for job in paper.scale for size in job["team_sizes"]}) == [8, 14, 20, 50, 100, 1000]
    # the tuned preset is a placeholder until its file exists
    tuned = paper.entry_runs("coolman_tuned")[0]
    if not tuned.conf.is_file():
        status, reason = campaign.run_status(tuned, Path("/nonexistent"))
        assert status == "skip" and "tuning/README.md" in reason
    # the study writes the tuned entry's conf
    assert paper.tuning["writes"] == tuned.conf and paper.tuning["max_total_trials"] >= 30
    assert paper.tuning["n_timesteps"] >= 200_000 and paper.tuning["workers"] == 2
    campaign.load_campaign(EXAMPLES / "campaigns" / "smoke.yml")
    # off-policy runs carry their replay buffer through checkpoints (a resumed run continues with it)
    for spec in paper.runs:
        command = campaign.train_command(spec, Path("/runs") / spec.run_id, sys.executable)
        assert ("--save-replay-buffer" in command) == (spec.algo in ("dgn", "dqn")), spec.run_id
        resumed = campaign.train_command(spec, Path("/runs") / spec.run_id, sys.executable, resume=Path("/runs/x"))
        assert ("--save-replay-buffer" in resumed) == (spec.algo in ("dgn", "dqn")), spec.run_id


def test_threads_of_an_entry_count_against_the_cores_the_runner_fills(tmp_path):
    """An entry's ``threads`` reach its training (torch and OpenMP threads) and take that many of ``--parallel``'s
    cores; evaluations and deployments take one; a training asking for more than ``--parallel`` runs alone."""
    path = tmp_path / "threads.yml"
    path.write_text(BASE + "  - {name: wide, algo: coolman_ppo, threads: 2}\n  - {name: narrow, algo: ppo}\n"
                    "scale:\n  - {name: s, runs: [wide], team_sizes: [8]}\n")
    loaded = campaign.load_campaign(path)
    wide, narrow = loaded.runs
    assert (wide.threads, narrow.threads) == (2, 1)
    command = campaign.train_command(wide, tmp_path / "wide_s0", sys.executable)
    assert command[command.index("--num-threads") + 1] == "2"
    resumed = campaign.train_command(wide, tmp_path / "wide_s0", sys.executable, resume=tmp_path / "x")
    assert resumed[resumed.index("--num-threads") + 1] == "2"

    runner = campaign.Runner(loaded, tmp_path / "runs", tmp_path / "results", parallel=2, log=lambda line: None)
    job = {spec.entry: campaign.Job(key=spec.run_id, folder=tmp_path / spec.run_id, phases=[], spec=spec)
           for spec in loaded.runs}
    scale = campaign.Job(key="scale s", folder=tmp_path / "_scale_s", phases=[], scale=loaded.scale[0])
    assert runner._has_room(job["wide"])  # nothing running: it starts
    runner.active = [job["wide"]]
    assert not runner._has_room(job["narrow"]) and not runner._has_room(scale)  # both cores are taken
    runner.active = [job["narrow"]]
    assert not runner._has_room(job["wide"]) and runner._has_room(scale)
    runner.parallel = 1
    runner.active = []
    assert runner._has_room(job["wide"])  # more threads than cores: alone
    runner.active = [scale]
    assert not runner._has_room(job["narrow"])

    paper = campaign.load_campaign(EXAMPLES / "campaigns" / "paper.yml")
    assert {spec.entry: spec.threads for spec in paper.runs}["coolman_14v14_k4"] == 2


def test_tuning_section_runs_the_study_writes_the_preset_and_trains_the_runs_that_waited_for_it(tmp_path, monkeypatch):
    """The campaign's study: two tune.py workers (a cheap stand-in trainer) fill it up to its cap, its copy lands in
    the results, its best trial becomes the preset file, and the entry that was skipped for that missing file trains
    with it in the same invocation; the next invocation finds it all done."""
    tuned_conf = tmp_path / "tuned.yml"
    data = {
        "name": "tiny",
        "runs": [{"name": "tuned", "algo": "coolman_ppo", "conf": str(tuned_conf), "n_timesteps": 96, "eval_freq": 0,
                  "save_freq": 0, "evaluate": False, "env_kwargs": {"opponent": "random", "max_cycles": 16},
                  "hyperparams": TINY_PPO}],
        "tuning": {"name": "study", "workers": 2, "max_total_trials": 3, "n_timesteps": 1024, "n_evaluations": 2,
                   "eval_episodes": 1, "writes": str(tuned_conf),
                   "trainer": f"{Path(__file__).with_name('test_tuning.py')}:cheap_trainer",
                   "hyperparams": {"n_envs": 1, "n_steps": 16, "batch_size": 64}, "env_kwargs": {"opponent": "scripted"}},
    }
    path = tmp_path / "campaign.yml"
    path.write_text(yaml.safe_dump(data))
    plan = run_campaign(path, tmp_path, "--dry-run").stdout
    assert "tuning   study: 2 workers, 0 of 3 trials finished" in plan and "skip     tuned_s0" in plan

    barrier = tmp_path / "barrier"  # each worker's first trial waits for the other's: both take part
    barrier.mkdir()
    monkeypatch.setenv("CHEAP_BARRIER_DIR", str(barrier))
    monkeypatch.setenv("CHEAP_BARRIER_COUNT", "2")
    result = run_campaign(path, tmp_path)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "[tuning study worker 0] tune" in result.stdout and "[tuning study worker 1] tune" in result.stdout
    copy = tmp_path / "results" / "tuning" / "study"
    study = optuna.load_study(study_name="study", storage=f"sqlite:///{copy / 'study.db'}")
    finished = [trial for trial in study.trials if trial.state in (TrialState.COMPLETE, TrialState.PRUNED)]
    assert 3 <= len(finished) <= 4  # workers that start a trial at the same moment may pass the cap by one each
    assert len({trial.user_attrs["worker_pid"] for trial in study.trials}) == 2
    preset = tuned_conf.read_text()
    assert preset.startswith("# The tuned preset: the best trial of the campaign's Optuna study 'study' (")
    entry = yaml.safe_load(preset)["battle-8v8"]
    assert f"k_neighbors={study.best_params['k_neighbors']}" in entry["policy_kwargs"].replace(" ", "")
    # the entry that waited for the preset trained with it
    config = yaml.safe_load((tmp_path / "results" / "tuned_s0" / "config.yml").read_text())
    assert float(config["battle-8v8"]["clip_range"]) == pytest.approx(study.best_params["clip_range"])

    again = run_campaign(path, tmp_path)
    assert again.returncode == 0 and "[tuning study] done:" in again.stdout and "[tuned_s0] done" in again.stdout


# ------------------------------------------------------------------------------------------------------- the plan


def test_dry_run_prints_the_plan_and_starts_nothing(tmp_path, capsys):
    path = write_campaign(tmp_path)
    runs = tmp_path / "runs"
    assert campaign.main([str(path), "--runs-dir", str(runs), "--results-dir", str(tmp_path / "results"), "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "train    coolman_s0: not started" in out
    assert "-m sb3_coolman.train --algo coolman_ppo --env battle-8v8 --seed 0" in out and "--num-threads 1" in out
    assert "skip     tuned_s0: its conf file" in out and "not tuned yet" in out
    assert "plan: 1 skip, 1 train" in out
    assert not runs.exists() and not (tmp_path / "results").exists()


def test_child_commands_parse_back_into_what_the_entry_says(tmp_path):
    """The children's command lines come from their own parsers: parsing one gives back the entry's values."""
    from sb3_coolman import evaluate, train

    data = yaml.safe_load(write_campaign(tmp_path).read_text())
    data["runs"][0].update(hyperparams={"policy_kwargs": "dict(k_neighbors=1)", "learning_rate": 1e-4},
                           env_kwargs={**TINY_ENV, "death_ends_return": True}, conf=str(tmp_path / "c.yml"))
    path = tmp_path / "campaign.yml"
    path.write_text(yaml.safe_dump(data))
    spec = campaign.load_campaign(path).runs[0]
    command = campaign.train_command(spec, tmp_path / "run", sys.executable)
    assert command[:3] == [sys.executable, "-m", "sb3_coolman.train"]
    args = train.build_parser().parse_args(command[3:])
    assert (args.algo, args.env, args.seed, args.n_timesteps, args.num_threads) == (spec.algo, spec.env, spec.seed,
                                                                                    spec.n_timesteps, spec.threads)
    assert args.hyperparams == spec.hyperparams and args.env_kwargs == spec.env_kwargs and args.no_progress
    assert args.conf_file == str(spec.conf) and args.log_folder == str(tmp_path / "run")
    assert not args.save_replay_buffer and args.resume is None
    resume = train.build_parser().parse_args(campaign.train_command(spec, tmp_path, sys.executable, resume=tmp_path)[3:])
    assert resume.resume == str(tmp_path) and resume.n_timesteps == spec.n_timesteps
    model = tmp_path / "run" / spec.algo / f"{spec.env}_1"
    for name in ("config.yml", "args.yml"):
        (model / spec.env).mkdir(parents=True, exist_ok=True)
        (model / spec.env / name).write_text("{}\n")
    evaluation = dict(campaign.load_campaign(path).evaluation, model="final")
    args = evaluate.build_parser().parse_args(campaign.evaluate_command(spec, tmp_path / "run", evaluation,
                                                                        sys.executable)[3:])
    assert args.models == [str(model / f"{spec.env}.zip")] and args.n_episodes == evaluation["n_episodes"]
    assert args.env_kwargs == spec.env_kwargs and args.both_protocols == evaluation["both_protocols"]


def test_entry_defaults_are_the_training_commands_own():
    from sb3_coolman import train

    parser = train.build_parser()
    defaults = campaign.spec.run_defaults()
    assert [defaults[key] for key in ("eval_freq", "eval_episodes", "save_freq")] == [
        parser.get_default(key) for key in ("eval_freq", "eval_episodes", "save_freq")]


def test_seeds_filter_and_scale_entries_with_respawn(tmp_path, capsys):
    path = write_campaign(tmp_path)
    data = yaml.safe_load(path.read_text())
    data["defaults"]["seeds"] = [0, 1]
    data["scale"] = [{"name": "t1", "runs": ["coolman"], "seed": 1, "team_sizes": [2, 4], "respawn": True},
                     {"name": "t0", "runs": ["coolman"], "seed": 0, "team_sizes": [2]}]
    path.write_text(yaml.safe_dump(data))
    loaded = campaign.load_campaign(path)
    runs, results = tmp_path / "runs", tmp_path / "results"
    runner = campaign.Runner(loaded, runs, results, seeds=[1], log=lambda line: None)
    for seed in (0, 1):  # the settings files of a train.py run folder (the model file is not read here)
        settings = runs / f"coolman_s{seed}" / "coolman_ppo" / "battle-8v8_1"
        settings.mkdir(parents=True)
        for name in ("config.yml", "args.yml"):
            (settings / name).write_text("{}")
    assert [spec.run_id for spec in runner.specs()] == ["coolman_s1", "tuned_s1"]
    # with respawn only where the entry asks for it; the final model of the entry's seed
    with_respawn, without = (campaign.scale_command(job, loaded, runs, results, "python") for job in loaded.scale)
    assert "--respawn" in with_respawn and "--respawn" not in without
    sizes = with_respawn.index("--team-sizes") + 1
    assert any("coolman_s1" in part for part in with_respawn) and with_respawn[sizes : sizes + 2] == ["2", "4"]
    # a scale entry whose run is done is ready; --seeds leaves out the entries of other seeds
    (runs / "coolman_s1" / campaign.DONE).write_text("{}")
    assert [job.key for job in runner._scale_jobs()] == ["scale t1"]
    assert campaign.main([str(path), "--runs-dir", str(runs), "--results-dir", str(results), "--dry-run", "--seeds", "1"]) == 0
    out = capsys.readouterr().out
    assert "coolman_s1" in out and "coolman_s0" not in out
    assert "scale    t1: coolman (seed 1) to [2, 4] agents with respawn, ready" in out
    assert "t0" not in out  # the scale entry of seed 0 is not selected by --seeds 1
    assert campaign.main([str(path), "--runs-dir", str(runs), "--results-dir", str(results), "--dry-run"]) == 0
    assert "scale    t0: coolman (seed 0) to [2] agents, once those runs are done" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        campaign.main([str(path), "--runs-dir", str(runs), "--dry-run", "--seeds", "7"])
    assert "--seeds [7]: no run of" in capsys.readouterr().err


def test_status_of_a_folder_killed_before_its_first_save_is_restart(tmp_path):
    spec = campaign.load_campaign(write_campaign(tmp_path)).runs[0]
    run_dir = tmp_path / "runs" / spec.run_id
    folder = run_dir / "coolman_ppo" / "battle-8v8_1"
    folder.mkdir(parents=True)
    (folder / "args.yml").write_text("algo: coolman_ppo\n")
    (folder / "config.yml").write_text("{}\n")
    assert campaign.run_status(spec, run_dir)[0] == "restart"
    (run_dir / "done.json").write_text("{}")
    assert campaign.run_status(spec, run_dir)[0] == "done"


def test_a_run_whose_results_are_committed_is_done_on_a_machine_without_its_folder(tmp_path):
    """A new machine (runs folder gone, checkout laid anew) must not train again what the repository holds."""
    scale = [{"name": "t0", "runs": ["coolman"], "seed": 0, "team_sizes": [2]}]
    loaded = campaign.load_campaign(write_campaign(tmp_path, scale=scale))
    spec = loaded.runs[0]
    runs, results = tmp_path / "runs", tmp_path / "results"
    target = results / spec.run_id
    target.mkdir(parents=True)
    run = {"run_id": spec.run_id, "algo": spec.algo, "env": spec.env, "seed": spec.seed, "n_timesteps": spec.n_timesteps,
           "agent_steps": spec.n_timesteps - 1}
    (target / "run.json").write_text(json.dumps(run))
    # short of the budget, or not evaluated: trained again
    assert campaign.run_status(spec, runs / spec.run_id, results)[0] == "train"
    (target / "run.json").write_text(json.dumps({**run, "agent_steps": spec.n_timesteps}))
    assert campaign.run_status(spec, runs / spec.run_id, results)[0] == "train"
    columns = ["label", "algo", "respawn",
               *(f"{metric}{end}" for metric in campaign.SUMMARY_METRICS for end in ("", "_low", "_high"))]
    with open(target / "evaluation.csv", "w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=columns)
        writer.writeheader()
        writer.writerow({**dict.fromkeys(columns, 0.5), "label": "coolman", "algo": spec.algo, "respawn": True})
    status, reason = campaign.run_status(spec, runs / spec.run_id, results)
    assert status == "done" and str(target) in reason
    # without the results folder (the old call) it still looks new
    assert campaign.run_status(spec, runs / spec.run_id)[0] == "train"
    # another algorithm, env, seed or budget under the same run id is not this run
    for other in ({"algo": "dqn"}, {"env": "battle-14v14"}, {"seed": 5}, {"n_timesteps": 2 * spec.n_timesteps}):
        (target / "run.json").write_text(json.dumps({**run, "agent_steps": 2 * spec.n_timesteps, **other}))
        assert campaign.run_status(spec, runs / spec.run_id, results)[0] == "train", other
    (target / "run.json").write_text(json.dumps({**run, "agent_steps": spec.n_timesteps}))
    lines = []
    runner = campaign.Runner(loaded, runs, results, python="/bin/false", only=["coolman"], log=lines.append)
    assert runner.run() == 0
    assert not (runs / spec.run_id / "train.log").exists(), "a committed run was trained again"
    assert any(f"[{spec.run_id}] done: finished: its results are in {target}" in line and "is not in" in line
               for line in lines)
    # its model is not here: the deployment says so instead of waiting for a run that will never finish here
    assert any("[scale t0] cannot run here" in line and spec.run_id in line for line in lines)
    # a deployment whose CSV is committed with every team size is done
    (results / "scale_t0.csv").write_text("team_size,mean_reward\n2,0.1\n")
    lines.clear()
    assert runner.run() == 0
    assert any(f"[scale t0] done: {results / 'scale_t0.csv'} is committed" in line for line in lines)
    # a run whose results are committed and whose final model is here (a crash before done.json): deployable
    (results / "scale_t0.csv").unlink()
    folder = runs / spec.run_id / spec.algo / f"{spec.env}_1"
    folder.mkdir(parents=True)
    for name in ("args.yml", "config.yml"):
        (folder / name).write_text("{}\n")
    (folder / f"{spec.env}.zip").write_bytes(b"model")
    assert zoo.is_run_folder(folder)
    assert "is here" in campaign.run_status(spec, runs / spec.run_id, results)[1]
    assert runner._scale_ready(loaded.scale[0])


def test_plots_are_drawn_from_the_results_folders_of_every_finished_run(tmp_path, monkeypatch):
    """A figure redrawn on a new machine keeps the runs finished elsewhere (their run folders are not here)."""
    loaded = campaign.load_campaign(write_campaign(tmp_path, plots=[{"name": "curves", "runs": ["coolman"]}]))
    spec = loaded.runs[0]
    results = tmp_path / "results"
    (results / spec.run_id).mkdir(parents=True)
    commands = []
    monkeypatch.setattr(campaign.runner.subprocess, "run",
                        lambda command, **kwargs: commands.append(command) or subprocess.CompletedProcess(command, 0))
    lines = []
    runner = campaign.Runner(loaded, tmp_path / "runs", results, python=sys.executable, log=lines.append)
    runner.plot()
    assert not commands and any("no finished run yet" in line for line in lines)
    (results / spec.run_id / "run.json").write_text(json.dumps(
        {"run_id": spec.run_id, "algo": spec.algo, "env": spec.env, "seed": spec.seed, "n_timesteps": spec.n_timesteps,
         "agent_steps": spec.n_timesteps}))
    (results / spec.run_id / "evaluation.csv").write_text("respawn\nTrue\n")
    runner.plot()
    (command,) = commands
    assert command[command.index("--runs") + 1] == str(results / spec.run_id)


# ---------------------------------------------------------------------------------------------------------- locks


def test_a_live_lock_keeps_a_second_runner_off_and_a_stale_one_is_taken_over(tmp_path):
    loaded = campaign.load_campaign(write_campaign(tmp_path))
    spec = loaded.runs[0]
    run_dir = tmp_path / "runs" / spec.run_id
    run_dir.mkdir(parents=True)
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        # the runner that wrote it is gone, its training child still runs: still locked
        (run_dir / "lock").write_text(json.dumps({"pid": 2**22 + 12345, "child": sleeper.pid}))
        assert campaign.run_status(spec, run_dir) == ("locked", campaign.run_status(spec, run_dir)[1])
        assert str(sleeper.pid) in campaign.run_status(spec, run_dir)[1]
        assert not campaign.acquire_lock(run_dir)
        lines = []
        runner = campaign.Runner(loaded, tmp_path / "runs", tmp_path / "results", python="/bin/false", log=lines.append)
        assert runner.run() == 0
        assert not (run_dir / "train.log").exists() and any("locked" in line for line in lines)
    finally:
        sleeper.kill()
        sleeper.wait()
    # every PID it names is dead now: stale, taken over
    assert campaign.run_status(spec, run_dir)[0] == "train"
    assert campaign.acquire_lock(run_dir)
    assert json.loads((run_dir / "lock").read_text())["pid"] == os.getpid()
    campaign.release_lock(run_dir)
    assert not (run_dir / "lock").exists()


# ----------------------------------------------------------------------------------------------------- aggregation


def test_aggregation_over_seeds_is_scipys_t_interval(tmp_path):
    values = {0: 0.10, 1: 0.25, 2: 0.16}
    rows = [{"entry": "a", "entry_label": "A", "algo": "ppo", "seed": seed, "respawn": "False", "mean_reward": value,
             "hits": 2 * value} for seed, value in values.items()]
    rows.append({"entry": "b", "entry_label": "B", "algo": "dqn", "seed": 0, "respawn": "False", "mean_reward": 0.3,
                 "hits": 1.0})
    summary = {(item["entry"], item["metric"]): item for item in campaign.aggregate(rows, ("mean_reward", "hits"))}
    sample = np.array(list(values.values()))
    low, high = stats.t.interval(0.95, df=2, loc=sample.mean(), scale=stats.sem(sample))
    item = summary[("a", "mean_reward")]
    assert item["n_seeds"] == 3 and item["seeds"] == "0 1 2"
    np.testing.assert_allclose([item["mean"], item["low"], item["high"]], [sample.mean(), low, high], rtol=1e-12)
    np.testing.assert_allclose(summary[("a", "hits")]["high"] - summary[("a", "hits")]["mean"], 2 * (high - sample.mean()))
    single = summary[("b", "mean_reward")]
    assert single["n_seeds"] == 1 and single["mean"] == 0.3 and np.isnan(single["low"]) and np.isnan(single["high"])


# ------------------------------------------------------------------------------------------- end to end (children)


def test_run_then_skip_then_resume_an_interrupted_run(tmp_path):
    path = write_campaign(tmp_path)
    first = run_campaign(path, tmp_path)
    assert first.returncode == 0, first.stdout + first.stderr
    run_dir = tmp_path / "runs" / "coolman_s0"
    results = tmp_path / "results"
    assert (run_dir / "done.json").is_file() and not (run_dir / "lock").exists()
    copied = {p.name for p in (results / "coolman_s0").iterdir()}
    assert {"config.yml", "args.yml", "monitor.csv", "evaluations.npz", "evaluation.csv", "run.json"} <= copied
    assert not list(results.rglob("*.zip"))
    with open(results / "coolman_s0" / "evaluation.csv") as file:
        assert sorted(line.split(",")[5] for line in file.readlines()[1:]) == ["False", "True"]  # both protocols
    run = json.loads((results / "coolman_s0" / "run.json").read_text())
    assert run["agent_steps"] >= 96 and run["train_wall_seconds"] > 0 and run["seed"] == 0 and run["train_threads"] == 1
    # the code it ran: the checkout's commit when each child started (this checkout's HEAD throughout the test)
    head = campaign.git_commit_hash()
    assert run["commit"] == head and run["train_commits"] == ([head] if head else []) and run["evaluate_commit"] == head
    # where it ran: on a CPU without native bfloat16 precision="auto" trained it in float32
    assert run["finished_on"]["auto_precision_cpu"] == ("bf16" if run["finished_on"]["native_bf16"] else "fp32")
    assert run["finished_on"]["cpu"] and run["finished_on"]["torch"]
    assert "coolman" in (results / "summary.md").read_text() and (results / "summary.csv").is_file()
    train_log = (run_dir / "train.log").read_text()

    second = run_campaign(path, tmp_path)
    assert second.returncode == 0 and "[coolman_s0] done: finished" in second.stdout
    assert "tuned_s0] skip" in second.stdout
    assert (run_dir / "train.log").read_text() == train_log  # nothing started again

    # an interrupted run: no marker, no final model (a kill -9 after the checkpoint at 96), a larger budget
    (run_dir / "done.json").unlink()
    (run_dir / "state.json").unlink()
    final = run_dir / "coolman_ppo" / "battle-8v8_1" / "battle-8v8.zip"
    final.unlink()
    path = write_campaign(tmp_path, n_timesteps=160)
    assert "resume   coolman_s0: interrupted at 96 agent-steps" in run_campaign(path, tmp_path, "--dry-run").stdout
    third = run_campaign(path, tmp_path)
    assert third.returncode == 0, third.stdout + third.stderr
    assert "--resume" in (run_dir / "train.log").read_text() and "Resuming" in (run_dir / "train.log").read_text()
    assert json.loads((results / "coolman_s0" / "run.json").read_text())["agent_steps"] >= 160
    assert (run_dir / "done.json").is_file()


def test_sigterm_is_forwarded_and_the_run_resumes_later(tmp_path):
    path = write_campaign(tmp_path, n_timesteps=200_000)
    process = run_campaign(path, tmp_path, wait=False)
    folder = tmp_path / "runs" / "coolman_s0" / "coolman_ppo" / "battle-8v8_1"
    deadline = time.time() + 120
    while time.time() < deadline and not list(folder.glob("rl_model_*_steps.zip")):  # learning: the first checkpoint
        time.sleep(0.2)
    assert list(folder.glob("rl_model_*_steps.zip"))
    process.send_signal(signal.SIGTERM)
    out, _ = process.communicate(timeout=120)
    assert process.returncode == 143, out
    run_dir = tmp_path / "runs" / "coolman_s0"
    state = json.loads((run_dir / "state.json").read_text())
    assert state["segments"][-1]["returncode"] == 143 and not state["trained"]
    assert not (run_dir / "lock").exists() and not (run_dir / "done.json").exists()
    loaded = campaign.load_campaign(path)
    assert campaign.run_status(loaded.runs[0], run_dir)[0] == "resume"
    assert "SIGTERM received" in out and "resumed at the next invocation" in out


@pytest.mark.parametrize("text, seconds", [("2h40m", 9600), ("150m", 9000), ("1.5h", 5400), ("90s", 90), ("1h0m30s", 3630)])
def test_stop_after_reads_durations_with_units(text, seconds):
    assert campaign.parse_duration(text) == seconds


@pytest.mark.parametrize("text, message", [("150", "is not a duration"), ("", "is not a duration"),
                                           ("2 hours", "is not a duration"), ("h", "is not a duration"),
                                           ("-5m", "is not a duration"), ("0m", "must be positive")])
def test_stop_after_refuses_a_duration_without_units_or_length(text, message, capsys):
    with pytest.raises(SystemExit):
        campaign.build_parser().parse_args(["c.yml", f"--stop-after={text}"])
    assert f"argument --stop-after: {text!r} {message}" in capsys.readouterr().err


def test_stop_after_stops_the_runner_as_sigterm_does(tmp_path):
    path = write_campaign(tmp_path, n_timesteps=200_000)
    start = time.time()
    result = run_campaign(path, tmp_path, "--stop-after", "30s")  # the child learns by then (checkpoints every 48)
    assert result.returncode == 143, result.stdout + result.stderr
    assert time.time() - start < 120  # the run's 200k agent-steps would take many minutes
    assert "--stop-after 30 s reached (SIGTERM): stopping; forwarded to 1 children" in result.stdout
    run_dir = tmp_path / "runs" / "coolman_s0"
    assert not (run_dir / "lock").exists() and not (run_dir / "done.json").exists()
    # stopped, not failed: the child saved and exited as on SIGTERM, and the run resumes from that save
    assert "FAILED" not in result.stdout and "resumed at the next invocation" in result.stdout
    assert json.loads((run_dir / "state.json").read_text())["segments"][-1]["returncode"] == 143
    assert campaign.run_status(campaign.load_campaign(path).runs[0], run_dir)[0] == "resume"


def test_a_sigterm_while_the_stop_after_stop_saves_is_not_forwarded(tmp_path):
    class Child:  # a child that records the signals it gets and ends on the first (after its save)
        def __init__(self):
            self.signals = []

        def poll(self):
            return 143 if self.signals else None

        def send_signal(self, signum):
            self.signals.append(signum)

    lines = []
    runner = campaign.Runner(campaign.load_campaign(write_campaign(tmp_path)), tmp_path / "runs", tmp_path / "results",
                             log=lines.append, stop_after=60.0)
    job = campaign.Job(key="coolman_s0", folder=tmp_path, phases=[], process=Child())
    runner.active = [job]
    runner._handle_signal(signal.SIGTERM, None)  # before any deadline (run() not started): forwarded as always
    assert job.process.signals == [signal.SIGTERM] and runner.stopping == "SIGTERM"

    runner.stopping, job.process = None, Child()
    runner.active = [job]
    runner.deadline = time.monotonic() - 1.0  # the deadline passed: the pool stops the child and waits for it
    runner._pool([])
    assert job.process.signals == [signal.SIGTERM] and not runner.active
    assert any("--stop-after 60 s reached (SIGTERM): stopping; forwarded to 1 children" in line for line in lines)

    saving = Child()
    saving.poll = lambda: None  # still saving when a second SIGTERM reaches the runner ...
    runner.active = [campaign.Job(key="coolman_s0", folder=tmp_path, phases=[], process=saving)]
    runner._handle_signal(signal.SIGTERM, None)
    assert saving.signals == [] and "not forwarded" in lines[-1]  # ... which keeps it from the child
    runner._handle_signal(signal.SIGINT, None)  # Ctrl-C still reaches it: stop at once
    assert saving.signals == [signal.SIGINT]


def test_git_commit_commits_the_runs_results_folder_only(tmp_path):
    repo = tmp_path / "repo"
    results = repo / "docs" / "results"
    (results / "a_s0").mkdir(parents=True)
    (results / "a_s0" / "run.json").write_text("{}")
    (repo / "other.txt").write_text("staged, not the runner's")

    def git(*args):
        return subprocess.run(["git", "-C", str(repo), *args], capture_output=True, text=True, check=True).stdout

    git("init", "-q")
    git("config", "user.email", "t@example.com")
    git("config", "user.name", "t")
    git("add", "other.txt")
    loaded = campaign.load_campaign(write_campaign(tmp_path))
    lines = []
    campaign.Runner(loaded, tmp_path / "runs", results, log=lines.append)._commit(results / "a_s0", "campaign tiny: a_s0")
    assert not lines, lines
    assert git("log", "--format=%s") == "campaign tiny: a_s0\n"
    assert git("show", "--name-only", "--format=").split() == ["docs/results/a_s0/run.json"]
    assert "A  other.txt" in git("status", "--short")  # still staged, not swept into the commit
    # a scale entry's files together; nothing changed: no commit, no warning
    runner = campaign.Runner(loaded, tmp_path / "runs", results, log=lines.append)
    for suffix in ("csv", "png"):
        (results / f"scale_t.{suffix}").write_text(suffix)
    runner._commit([results / "scale_t.csv", results / "scale_t.png"], "campaign tiny: scale t")
    runner._commit([results / "scale_t.csv"], "campaign tiny: scale t again")
    assert not lines, lines
    assert git("log", "--format=%s").splitlines() == ["campaign tiny: scale t", "campaign tiny: a_s0"]
    assert sorted(git("show", "--name-only", "--format=").split()) == ["docs/results/scale_t.csv", "docs/results/scale_t.png"]
    # outputs that do not exist: a warning, and nothing staged swept into a commit
    runner._commit([results / "scale_missing.csv"], "campaign tiny: nothing")
    assert len(lines) == 1 and "nothing to commit" in lines[0]
    assert git("log", "--format=%s").splitlines()[0] == "campaign tiny: scale t" and "A  other.txt" in git("status", "--short")


def test_ship_pretrained_exports_the_best_finished_seed(tmp_path, capsys):
    from sb3_coolman import pretrained
    from sb3_coolman.campaign import ship
    from sb3_coolman.coolman import CoolmanPPO
    result = run_campaign(write_campaign(tmp_path), tmp_path)
    assert result.returncode == 0, result.stdout + result.stderr
    # a second finished seed: the first's run and results, its respawn mean reward raised above the first's
    import shutil

    runs, results = tmp_path / "runs", tmp_path / "results"
    shutil.copytree(runs / "coolman_s0", runs / "coolman_s1")
    shutil.copytree(results / "coolman_s0", results / "coolman_s1")
    evaluation = results / "coolman_s1" / "evaluation.csv"
    rows = ship.evaluation_rows(evaluation)
    for row in rows:
        if row["respawn"] == "True":
            row["mean_reward"] = str(float(row["mean_reward"]) + 1.0)
    with open(evaluation, "w", newline="") as file:
        writer = ship.csv.DictWriter(file, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    path = write_campaign(tmp_path, defaults={"seeds": [0, 1], "n_timesteps": 96, "eval_freq": 48, "eval_episodes": 1,
                                              "save_freq": 48, "env_kwargs": TINY_ENV})
    common = [str(path), "coolman-battle-8v8", "--runs-dir", str(runs), "--results-dir", str(results)]
    out = tmp_path / "shipped"
    assert ship.main([*common, "--dry-run", "--output-dir", str(out)]) == 0 and not out.exists()
    assert ship.main([*common, "--output-dir", str(out)]) == 0
    spec = json.loads((out / "coolman_battle_8v8.json").read_text())
    assert spec["source"]["run"] == "coolman_s1" and spec["source"]["seed"] == 1
    assert spec["evaluation"]["chosen_by"].startswith("the best mean_reward with respawn")
    assert set(spec["evaluation"]["candidates"]) == {"0", "1"} and len(spec["evaluation"]["rows"]) == 2
    # the shipped actor acts as the run's model, greedily
    model = CoolmanPPO.load(runs / "coolman_s1" / "coolman_ppo" / "battle-8v8_1" / "battle-8v8.zip", device="cpu")
    team = pretrained.load_actor(out / "coolman_battle_8v8.json")
    observations = np.random.default_rng(0).uniform(0, 1, (6, *model.observation_space.shape)).astype(np.float32)
    np.testing.assert_array_equal(team.predict(observations, deterministic=True)[0],
                                  model.predict(observations, deterministic=True)[0])
    # a forced seed, and an entry with nothing finished
    assert ship.main([*common, "--output-dir", str(out), "--seed", "0"]) == 0
    assert json.loads((out / "coolman_battle_8v8.json").read_text())["source"]["seed"] == 0
    assert ship.main([*common, "--output-dir", str(out), "--seed", "5"]) == 1
    # an export over the size limit is refused and leaves the shipped files as they were
    shipped = {path.name: path.read_bytes() for path in out.iterdir()}
    ship.MAX_WEIGHTS_BYTES = 1
    try:
        assert ship.main([*common, "--output-dir", str(out), "--seed", "1"]) == 1
    finally:
        ship.MAX_WEIGHTS_BYTES = 5 * 1024 * 1024
    assert {path.name: path.read_bytes() for path in out.iterdir()} == shipped
    assert not list(tmp_path.glob("ship_*"))
    # the best seed's model on another machine (its results committed, its run folder not here): nothing is written,
    # the message names the seeds that are here; --seed 0 ships seed 0 and still records seed 1 as a candidate
    shutil.rmtree(runs / "coolman_s1")
    capsys.readouterr()
    assert ship.main([*common, "--output-dir", str(out)]) == 1
    message = capsys.readouterr().out
    assert "Cannot ship coolman_s1" in message and "--seed N" in message and "{0: " in message
    assert {path.name: path.read_bytes() for path in out.iterdir()} == shipped
    assert ship.main([*common, "--output-dir", str(out), "--seed", "0"]) == 0
    spec = json.loads((out / "coolman_battle_8v8.json").read_text())
    assert spec["source"]["seed"] == 0 and set(spec["evaluation"]["candidates"]) == {"0", "1"}
    assert spec["evaluation"]["candidates"]["1"] > spec["evaluation"]["candidates"]["0"]


def load_tables_script():
    """:mod:`sb3_coolman.campaign.tables`."""
    from sb3_coolman.campaign import tables

    return tables


def write_csv(path: Path, columns: list, rows: list) -> None:
    with open(path, "w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=columns)
        writer.writeheader()
        writer.writerows(rows)


def test_table4_script_aggregates_over_seeds_and_lists_what_is_pending(tmp_path):
    tables = load_tables_script()
    assert tables.main(["--campaign-results", str(tmp_path)]) == 1  # nothing evaluated yet
    columns = ["entry", "seed", "respawn", "n_agents", "max_cycles"] + [column for _, column, _ in tables.ROWS]
    rows = []
    for entry, seed, mean_reward in (("coolman", 0, 0.1), ("coolman", 1, 0.3), ("dqn", 0, 0.2)):
        for respawn in (True, False):
            rows.append(dict(entry=entry, seed=seed, respawn=respawn, mean_reward=mean_reward, hits=10 * seed,
                             expired=5, kd_ratio=2.0, win_rate=0.5, survivors=8 - 7 * seed,
                             episode_length=500 - 400 * seed, n_agents=8, max_cycles=500))
    write_csv(tmp_path / "runs.csv", columns, rows)
    assert tables.main(["--campaign-results", str(tmp_path)]) == 0
    text = (tmp_path / "table4.md").read_text()
    low, high = stats.t.interval(0.95, 1, loc=0.2, scale=stats.sem([0.1, 0.3]))
    assert f"| Mean reward (paper's) | 0.200 [{low:.3f}, {high:.3f}] (0.100, 0.300) | 0.200 (1 seed) |" in text
    # intervals over seeds are Student's t, not cut to the quantity's range (as summary.md); counts are per battle
    for label, values, digits in (("Hits per battle", [0, 10], 1), ("Survivors at the end", [8, 1], 2),
                                  ("Battle length (steps)", [500, 100], 0)):
        mean = np.mean(values)
        low, high = stats.t.interval(0.95, 1, loc=mean, scale=stats.sem(values))
        seeds = ", ".join(f"{value:,.{digits}f}" for value in values)
        assert f"| {label} | {mean:,.{digits}f} [{low:,.{digits}f}, {high:,.{digits}f}] ({seeds}) |" in text, label
    assert text.count("Not finished yet: CoolMAN (tuned), DGN, independent PPO.") == 2
    assert "| Mean reward (paper's) | 1.14 | 0.76 | -0.015 |" in text
    assert "Without the death rule" not in text  # no such run yet
    with open(tmp_path / "runs.csv", "a", newline="") as file:
        csv.DictWriter(file, fieldnames=columns).writerows(
            [dict(rows[0], entry="coolman_nodeath", mean_reward=0.5), dict(rows[1], entry="coolman_nodeath", mean_reward=0.01)]
        )
    assert tables.main(["--campaign-results", str(tmp_path)]) == 0
    ablation = (tmp_path / "table4.md").read_text().split("## Without the death rule")[1:]
    assert len(ablation) == 2 and "| Mean reward (paper's) | 0.500 (1 seed) |" in ablation[0]
    assert "| Mean reward (paper's) | 0.010 (1 seed) |" in ablation[1]
    assert "Not finished yet: DGN, DQN, independent PPO." in ablation[1]


def test_table1_script_lays_out_the_deployments_beside_the_papers(tmp_path):
    tables = load_tables_script()
    columns = ["entry", "seed", "respawn", "n_agents", "max_cycles"] + [column for _, column, _ in tables.ROWS]
    write_csv(tmp_path / "runs.csv", columns, [])
    assert tables.main(["--campaign-results", str(tmp_path)]) == 0
    assert not (tmp_path / "table1.md").exists()  # no deployment yet: no Table 1
    scale_columns = ["label", "algo", "model", "k_neighbors", "trained_agents", "trained_map_size", "team_size", "map_size",
                     "opponent", "respawn", "n_episodes", "mean_reward", "mean_reward_low", "mean_reward_high", "hits",
                     "expired", "win_rate", "explained_variance"]
    rows = [dict(label="CoolMAN K=2", algo="coolman_ppo", model="m.zip", k_neighbors=2, trained_agents=8, trained_map_size=12,
                 team_size=size, map_size=map_size, opponent="dqn", respawn=True, n_episodes=10, mean_reward=reward,
                 mean_reward_low=reward - 0.01, mean_reward_high=reward + 0.01, hits=1, expired=1, win_rate=0.5,
                 explained_variance=ev)
            for size, map_size, reward, ev in ((8, 12, 0.125, 0.31), (1000, 134, 0.05, np.nan), (14, "", np.nan, np.nan))]
    write_csv(tmp_path / "scale_table1_8v8_k2.csv", scale_columns, rows)
    assert tables.main(["--campaign-results", str(tmp_path)]) == 0
    text = (tmp_path / "table1.md").read_text()
    assert "| Model (campaign entry) | Trained on | 8 agents | 14 agents | 1000 agents |" in text
    assert ("| CoolMAN K=2 (`table1_8v8_k2`, with respawn, 10 battles) | 8 v 8, map 12, K = 2 | "
            "0.125 [0.115, 0.135] (map 12, EV 0.31) | - | 0.050 [0.040, 0.060] (map 134) |") in text
    assert "| 14 agents (N = 4) | 21 | 2 | - | 0.95 | 0.90 | 0.83 | 0.74 |" in text
    # --docs refreshes the marked blocks of a document and nothing else
    docs = tmp_path / "RESULTS.md"
    docs.write_text("# Results\nbefore\n<!-- table1: copied -->\nold table\n<!-- /table1 -->\nafter\n"
                    "<!-- table4 -->\n<!-- /table4 -->\n")
    assert tables.main(["--campaign-results", str(tmp_path), "--docs", str(docs)]) == 0
    refreshed = docs.read_text()
    assert refreshed.startswith("# Results\nbefore\n<!-- table1: copied -->\n| Model (campaign entry) |")
    assert "| 4 | - | 0.95 | 0.84 | 0.80 | 0.74 |\n<!-- /table1 -->\nafter\n<!-- table4 -->\n" in refreshed
    assert "old table" not in refreshed
    # a document without the block, or a missing one, is said so (and nothing is silently skipped)
    (tmp_path / "README.md").write_text("no markers here\n")
    assert tables.main(["--campaign-results", str(tmp_path), "--readme", str(tmp_path / "README.md")]) == 0  # no summary.csv
    assert (tmp_path / "README.md").read_text() == "no markers here\n"
    (tmp_path / "summary.csv").write_text("entry,label,algo,respawn,metric,n_seeds,seeds,mean,low,high,values\n"
                                          "coolman,CoolMAN,coolman_ppo,True,mean_reward,1,0,0.1,,,0.1\n")
    assert tables.main(["--campaign-results", str(tmp_path), "--readme", str(tmp_path / "README.md")]) == 1
    with pytest.raises(SystemExit):
        tables.main(["--campaign-results", str(tmp_path), "--docs", str(tmp_path / "missing.md")])


def test_a_finished_run_whose_results_are_gone_is_copied_again(tmp_path):
    path = write_campaign(tmp_path)
    assert run_campaign(path, tmp_path, "--only", "coolman").returncode == 0
    results = tmp_path / "results" / "coolman_s0"
    (results / "evaluation.csv").unlink()
    again = run_campaign(path, tmp_path, "--only", "coolman")
    assert again.returncode == 0 and "its results were missing or incomplete" in again.stdout
    assert (results / "evaluation.csv").is_file()
    # a new, empty results folder gets every finished run's results
    fresh = run_campaign(path, tmp_path, "--only", "coolman", "--results-dir", str(tmp_path / "fresh"))
    assert fresh.returncode == 0 and (tmp_path / "fresh" / "coolman_s0" / "run.json").is_file()


def test_a_killed_training_keeps_its_wall_time_and_a_broken_state_is_kept(tmp_path):
    import subprocess as sp

    from sb3_coolman.campaign.state import close_killed_segment, read_state, write_state

    dead = sp.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "train.log").write_text("training...\n")
    started = time.time() - 100
    os.utime(run_dir / "train.log", (started + 60, started + 60))
    write_state(run_dir, {"segments": [dict(phase="train", seconds=10.0)],
                          "running": dict(phase="resume", started=started, pid=dead.pid, log="train.log")})
    state = close_killed_segment(run_dir, read_state(run_dir))
    assert "running" not in state and state["segments"][-1]["killed"] is True
    assert state["segments"][-1]["seconds"] == pytest.approx(60, abs=1) and read_state(run_dir) == state
    (run_dir / "state.json").write_text('{"segments": [{"phase": "tr')
    with pytest.warns(UserWarning, match="unreadable"):
        assert read_state(run_dir) == {}
    assert (run_dir / "state.json.unreadable").read_text().startswith('{"segments"')


def test_a_failed_child_is_reported_with_its_last_error_line(tmp_path):
    from sb3_coolman.campaign.runner import last_error_line

    log = tmp_path / "train.log"
    log.write_text("$ python -m sb3_coolman.train ...\nsb3_coolman.train: error: unknown env id 'x'\n\n")
    assert last_error_line(log) == "sb3_coolman.train: error: unknown env id 'x'"
    assert last_error_line(tmp_path / "none.log") == "no log"


def test_an_unreadable_run_json_in_the_results_is_said_in_the_plan(tmp_path):
    spec = campaign.load_campaign(write_campaign(tmp_path)).runs[0]
    results = tmp_path / "results"
    (results / spec.run_id).mkdir(parents=True)
    (results / spec.run_id / "run.json").write_text('{"algo": "coolman')
    status, reason = campaign.run_status(spec, tmp_path / "runs" / spec.run_id, results)
    assert status == "train" and "does not show it finished" in reason


def test_ladder_phases_are_planned_for_the_runs_that_lack_them(tmp_path):
    evaluation = {"n_episodes": 1, "n_envs": 1, "seed": 7, "both_protocols": False, "ladder": "v1",
                  "ladder_episodes": 1, "ladder_seeds": [3, 4]}
    loaded = campaign.load_campaign(write_campaign(tmp_path, evaluation=evaluation))
    runner = campaign.Runner(loaded, tmp_path / "runs", tmp_path / "results", log=lambda line: None)
    spec = loaded.runs[0]
    assert runner._phases(spec, "train") == ["train", "evaluate", "ladder-select", "ladder-report", "finish"]
    (tmp_path / "runs" / spec.run_id).mkdir(parents=True)
    (tmp_path / "runs" / spec.run_id / "ladder_select.csv").write_text("played\n")
    # a finished run that lacks the reported battles plays them alone, without training or evaluating again
    assert runner._phases(spec, "ladder") == ["ladder-report", "finish"]
    plain = campaign.Runner(campaign.load_campaign(write_campaign(tmp_path)), tmp_path / "runs", tmp_path / "results",
                            log=lambda line: None)
    assert plain._phases(spec, "train") == ["train", "evaluate", "finish"]


@pytest.mark.slow
def test_a_ladder_is_played_on_selection_and_report_battles_and_summarised_over_seeds(tmp_path):
    evaluation = {"n_episodes": 1, "n_envs": 1, "seed": 7, "both_protocols": False, "ladder": "v1",
                  "ladder_episodes": 1, "ladder_seeds": [3, 4]}
    path = write_campaign(tmp_path, evaluation=evaluation)
    data = yaml.safe_load(path.read_text())
    data["runs"] = data["runs"][:1]
    path.write_text(yaml.safe_dump(data))
    result = run_campaign(path, tmp_path)
    assert result.returncode == 0, result.stdout + result.stderr
    loaded = campaign.load_campaign(path)
    command = campaign.commands.ladder_command(loaded.runs[0], tmp_path / "runs" / "coolman_s0", loaded.evaluation,
                                               "select", sys.executable)
    assert command[command.index("--ladder") + 1] == "v1" and command[command.index("--seed") + 1] == "3"
    assert "opponent:random" not in " ".join(command)  # the ladder's opponents, not the training one
    results = tmp_path / "results"
    assert {"ladder.csv", "ladder_ladder.json", "ladder_select_ladder.json"} <= {
        p.name for p in (results / "coolman_s0").iterdir()}
    table = (results / "ladder.md").read_text()
    assert "| coolman | 1 |" in table and "p vs coolman" in table and "Selection battles (seed 3" in table
    # a finished run of a campaign that adds a ladder later plays it then, without training again
    bad = yaml.safe_load(path.read_text())
    bad["evaluation"]["ladder"] = "v7"
    path.write_text(yaml.safe_dump(bad))
    with pytest.raises(campaign.CampaignError, match="unknown ladder 'v7'"):
        campaign.load_campaign(path)
    (tmp_path / "runs" / "coolman_s0" / "ladder.csv").unlink()
    path.write_text(yaml.safe_dump(data))
    again = run_campaign(path, tmp_path)
    assert again.returncode == 0 and "the ladder v1 is still to play" in again.stdout
    assert "train:" not in again.stdout and (tmp_path / "runs" / "coolman_s0" / "ladder.csv").is_file()


def test_the_ladder_table_tests_each_entry_against_coolman_over_seeds():
    from scipy import stats

    from sb3_coolman.campaign.results import ladder_table

    rows = [dict(entry=entry, label=entry, algo=algo, seed=seed, score=score, kd_dqn=1.0)
            for entry, algo, scores in (("coolman", "coolman_ppo", [0.60, 0.62, 0.61]), ("ppo", "ppo", [0.50, 0.55, 0.52]))
            for seed, score in enumerate(scores)]
    lines = ladder_table(rows)
    expected = stats.ttest_ind([0.50, 0.55, 0.52], [0.60, 0.62, 0.61], equal_var=False).pvalue
    assert lines[0].startswith("| entry | seeds | ladder score | p vs coolman | K/D dqn |")
    assert lines[2].startswith("| coolman | 3 | 0.610 [") and "| - |" in lines[2]
    assert f"| {expected:.3g} |" in lines[3]


def test_ladder_summaries_naming_a_rung_by_its_opponent_are_read_by_rung(tmp_path):
    """A ladder summary may name the coolman rung by the opponent it plays (coolman-vsdqn): one column either way."""
    from sb3_coolman.campaign.results import write_ladder_summary
    from sb3_coolman.campaign.spec import load_campaign

    spec = load_campaign(write_campaign(tmp_path, evaluation={"ladder": "v1"},
                                        defaults={"seeds": [0, 1], "n_timesteps": 96, "env_kwargs": TINY_ENV}))
    results = tmp_path / "results"
    for seed, name, kd in ((0, "coolman", 0.9), (1, "coolman-vsdqn", 1.1)):
        (results / f"coolman_s{seed}").mkdir(parents=True)
        opponents = [dict(opponent="dqn", kd_ratio=1.0, hits=10.0), dict(opponent=name, kd_ratio=kd, hits=20.0)]
        for file in ("ladder_ladder.json", "ladder_select_ladder.json"):
            (results / f"coolman_s{seed}" / file).write_text(json.dumps([dict(ladder="v1", score=0.5, opponents=opponents)]))
    assert write_ladder_summary(spec, results) is not None
    rows = list(csv.DictReader(open(results / "ladder.csv")))
    assert [row["kd_coolman"] for row in rows] == ["0.9", "1.1"] and "kd_coolman-vsdqn" not in rows[0]
    assert "| K/D coolman |" in (results / "ladder.md").read_text()
