"""
Runs that survive: bad budgets, SIGTERM / SIGINT, ``kill -9`` and ``--resume``, damaged model zips,
``load`` of another algorithm's zip, the tuned battle in ``best_hyperparams.yml``, a missing progress bar, the disk a
run keeps, and the battle's argument list. Trainings are tiny (2 v 2 on a 6 x 6 map, 16-step battles, a few hundred
agent-steps).
"""

import os
import shutil
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
import yaml
from test_scripts import EXAMPLES, TINY_ENV, TINY_ENV_KWARGS, TINY_HYPERPARAMS, _fails, load_script, run_script

from sb3_coolman import zoo
from sb3_coolman.common.files import remove_partials, replace_atomically
from sb3_coolman.zoo.runs import checkpoint_steps, list_checkpoints, save_run_config

N_SLOTS = 2  # n_envs 1 x 2 agents: a battle of 16 steps ends every 32 agent-steps, with 2 monitor rows


def tiny_train_args(algo: str, log_folder: Path, n: int, *extra: str, eval_freq: int = 32, save_freq: int = 64) -> list[str]:
    return [
        "--algo", algo, "--env", "battle-8v8", "-n", str(n), "--seed", "3", "-f", str(log_folder),
        "--eval-freq", str(eval_freq), "--eval-episodes", "1", "--save-freq", str(save_freq), "--num-threads", "1",
        "--no-progress", "--verbose", "0", "--env-kwargs", *TINY_ENV, "--hyperparams", *TINY_HYPERPARAMS[algo], *extra,
    ]


def monitor_steps(folder: Path) -> np.ndarray:
    return np.asarray(zoo.read_monitor_csv(folder / "monitor.csv")["agent_steps"])


def check_one_continuous_run(folder: Path, total: int) -> None:
    """monitor.csv and evaluations.npz of ``folder`` cover 0..total once: no duplicated, lost or out-of-order row."""
    monitor = zoo.read_monitor_csv(folder / "monitor.csv")
    steps = np.asarray(monitor["agent_steps"])
    assert np.all(np.diff(steps) >= 0) and np.all(np.diff(monitor["t"]) >= 0)
    assert steps[-1] <= total
    # every slot ends at most one episode per env call
    _, counts = np.unique(steps, return_counts=True)
    assert counts.max() <= N_SLOTS
    evaluations = np.load(folder / "evaluations.npz")["timesteps"]
    assert np.all(np.diff(evaluations) > 0) and evaluations[-1] <= total


# ------------------------------------------------------------------------------------------------ 1: the budget


@pytest.mark.parametrize("n", ["0", "-5"])
def test_non_positive_budget_is_refused(capsys, tmp_path, n):
    err = _fails(capsys, "train", ["--algo", "ppo", "-n", n, "-f", str(tmp_path)])
    assert f"-n/--n-timesteps must be positive, got {n}" in err
    assert not (tmp_path / "ppo").exists()


# ------------------------------------------------------------------------------------- 3: resume after a kill -9


@pytest.mark.slow  # about 30 s: five tiny trainings
def test_resume_after_kill_9_continues_the_run_in_its_folder(tmp_path):
    """A run killed after its checkpoint at 64 agent-steps, with rows logged up to 128: --resume cuts them, continues
    monitor and evaluations in the same folder, and -n is the run's total."""
    logs = tmp_path / "logs"
    run_script("train.py", *tiny_train_args("coolman_ppo", logs, 128, "--keep-checkpoints", "0"), cwd=tmp_path)
    folder = logs / "coolman_ppo" / "battle-8v8_1"
    assert [steps for steps, _ in list_checkpoints(folder)][-2:] == [64, 128]  # --keep-checkpoints 0: every one kept
    # what a kill -9 just before the checkpoint at 128 leaves: no final model, rows and evaluations past 64, a
    # half-written monitor line, and a leftover temporary save
    (folder / "battle-8v8.zip").unlink()
    (folder / "rl_model_128_steps.zip").unlink()
    cut_save = folder / f".rl_model_128_steps.{'0123456789abcdef' * 2}.partial.zip"
    cut_save.write_bytes(b"PK\x03\x04 cut")
    with open(folder / "monitor.csv", "a") as file:
        file.write("0.1,16,")
    assert monitor_steps(folder)[-2] == 128

    result = run_script("train.py", "--resume", str(folder), "-n", "160", cwd=tmp_path)
    assert "from rl_model_64_steps.zip at 64 agent-steps, up to 160" in result.stdout
    assert f"Removed {cut_save.name}" in result.stdout and not cut_save.exists()
    assert sorted(path.name for path in (logs / "coolman_ppo").iterdir()) == ["battle-8v8_1"]  # no new folder
    model = zoo.get_algo_class("coolman_ppo").load(folder / "battle-8v8.zip", device="cpu")
    assert model.num_timesteps == 160
    # a battle ends every 32 agent-steps in both slots: rows 32..160 once each, none from the cut 64..128 twice
    np.testing.assert_array_equal(monitor_steps(folder), np.repeat(np.arange(32, 161, 32), N_SLOTS))
    # the evaluation grid goes on from the run's start, the ones after the checkpoint replaced
    np.testing.assert_array_equal(np.load(folder / "evaluations.npz")["timesteps"], [32, 64, 96, 128, 160])
    check_one_continuous_run(folder, 160)
    args = yaml.safe_load((folder / "battle-8v8" / "args.yml").read_text())
    assert args["seed"] == 3 and args["resumes"][0]["from"] == "rl_model_64_steps.zip"
    assert yaml.safe_load((folder / "battle-8v8" / "config.yml").read_text())["battle-8v8"]["n_timesteps"] == 160

    # a run at its total has nothing to do; -i with an older model of the run is refused, the latest continues it
    assert "nothing to do" in run_script("train.py", "--resume", str(folder), cwd=tmp_path).stdout
    result = run_script("train.py", "-i", str(folder / "rl_model_64_steps.zip"), cwd=tmp_path, check=False)
    assert result.returncode == 2 and "the run's latest model battle-8v8.zip is at 160" in result.stderr
    run_script("train.py", "-i", str(folder / "battle-8v8.zip"), "-n", "192", cwd=tmp_path)
    assert zoo.model_steps(folder / "battle-8v8.zip") == 192 and monitor_steps(folder)[-1] == 192

    # a zip outside a run folder starts a new run, -n more agent-steps (RL Zoo's -i), numbered from the zip's count
    outside = tmp_path / "model.zip"
    shutil.copy(folder / "battle-8v8.zip", outside)
    run_script("train.py", *tiny_train_args("coolman_ppo", tmp_path / "other", 64), "-i", str(outside), cwd=tmp_path)
    new = tmp_path / "other" / "coolman_ppo" / "battle-8v8_1"
    assert zoo.model_steps(new / "battle-8v8.zip") == 192 + 64 and monitor_steps(new)[0] > 192


# -------------------------------------------------------------------------------- 2: SIGTERM and SIGINT, resumed


def _train_until_rows(args: list[str], cwd: Path, folder: Path, sig: int) -> subprocess.CompletedProcess:
    """Start train.py, wait for its first monitor rows, send ``sig``, and return the finished process."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    process = subprocess.Popen([sys.executable, str(EXAMPLES / "train.py"), *args], cwd=cwd, env=env,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    before = len(monitor_steps(folder)) if (folder / "monitor.csv").is_file() else 0
    while time.time() < deadline and process.poll() is None:
        if (folder / "monitor.csv").is_file() and len(monitor_steps(folder)) >= before + 4:
            break
        time.sleep(0.2)
    process.send_signal(sig)
    stdout, stderr = process.communicate(timeout=120)
    return subprocess.CompletedProcess(process.args, process.returncode, stdout, stderr)


@pytest.mark.slow  # about 25 s: three trainings, two of them stopped by a signal
def test_sigterm_and_sigint_save_the_model_and_exit_143_and_130(tmp_path):
    logs = tmp_path / "logs"
    folder = logs / "ppo" / "battle-8v8_1"
    # --save-freq far beyond the run: only the signal saves anything
    result = _train_until_rows(tiny_train_args("ppo", logs, 1_000_000, save_freq=1_000_000), tmp_path, folder,
                               signal.SIGTERM)
    assert result.returncode == 143, result.stderr
    assert "interrupted by SIGTERM" in result.stderr and f"--resume {folder}" in result.stderr
    (checkpoint,) = folder.glob("rl_model_*_steps.zip")
    steps = checkpoint_steps(checkpoint)
    assert zoo.model_steps(checkpoint) == steps == zoo.model_steps(folder / "battle-8v8.zip") > 0

    result = _train_until_rows(["--resume", str(folder)], tmp_path, folder, signal.SIGINT)
    assert result.returncode == 130, result.stderr
    assert "interrupted by SIGINT" in result.stderr
    later = zoo.model_steps(folder / "battle-8v8.zip")
    assert later > steps

    total = later + 64
    run_script("train.py", "--resume", str(folder), "-n", str(total), cwd=tmp_path)
    assert zoo.model_steps(folder / "battle-8v8.zip") >= total
    assert sorted(path.name for path in (logs / "ppo").iterdir()) == ["battle-8v8_1"]
    check_one_continuous_run(folder, zoo.model_steps(folder / "battle-8v8.zip"))


# ------------------------------------------------------------------------------------------- 10: disk, checkpoints


def test_only_the_latest_checkpoints_are_kept_by_default(tmp_path):
    run_script("train.py", *tiny_train_args("ppo", tmp_path / "a", 128, save_freq=32), cwd=tmp_path)
    folder = tmp_path / "a" / "ppo" / "battle-8v8_1"
    assert [steps for steps, _ in list_checkpoints(folder)] == [128]
    assert (folder / "best_model.zip").is_file() and (folder / "battle-8v8.zip").is_file()
    assert not list(folder.glob(".*"))  # atomic saves leave no partial file
    # --keep-checkpoints 0 keeps them all: test_resume_after_kill_9_continues_the_run_in_its_folder trains with it


def test_replace_atomically_keeps_the_old_file_when_the_write_fails(tmp_path):
    target = tmp_path / "state.json"
    target.write_text("old")
    seen = []

    def cut_write(partial: Path) -> None:
        seen.append(partial)
        partial.write_text("ha")  # half written, then the writer fails
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        replace_atomically(target, cut_write)
    assert target.read_text() == "old" and [path.name for path in tmp_path.iterdir()] == ["state.json"]
    # the partial lies beside the target (an atomic rename) and is hidden from globs such as rl_model_*_steps.zip
    assert seen[0].parent == tmp_path and seen[0].name.startswith(".state.") and seen[0].suffix == ".json"

    assert replace_atomically(target, lambda partial: partial.write_text("new")) == target
    assert target.read_text() == "new" and [path.name for path in tmp_path.iterdir()] == ["state.json"]
    # the partial reads as what it holds; SB3's savers write to it as given (they add ".pkl" only to a bare path)
    from stable_baselines3.common.save_util import load_from_pkl, save_to_pkl

    bare = tmp_path / "buffer"
    replace_atomically(bare, lambda partial: save_to_pkl(partial, {"kept": partial.suffix}), partial_suffix=".pkl")
    assert load_from_pkl(bare) == {"kept": ".pkl"}
    assert sorted(path.name for path in tmp_path.iterdir()) == ["buffer", "state.json"]
    # two partials of one file at once (two workers) never share a name
    names = []

    def outer_write(first: Path) -> None:
        replace_atomically(target, lambda second: names.extend([first.name, second.name]) or second.write_text("inner"))
        first.write_text("outer")

    replace_atomically(target, outer_write)
    assert names[0] != names[1] and target.read_text() == "outer"

    # what kills leave behind is cleared by name; the folder's other hidden files and look-alikes stay
    leftovers = [tmp_path / f".state.{'ab' * 16}.partial.json", tmp_path / f".replay_buffer.{'cd' * 16}.partial.pkl",
                 tmp_path / f".study.{'ef' * 16}.partial"]
    kept = [tmp_path / ".summary.lock", tmp_path / ".state.json.partial", tmp_path / f"state.{'ab' * 16}.partial.json"]
    for path in leftovers + kept:
        path.write_text("x")
    assert remove_partials(tmp_path) == sorted(leftovers)
    assert all(path.exists() for path in kept) and not any(path.exists() for path in leftovers)
    assert remove_partials(tmp_path / "missing") == []


# ----------------------------------------------------------------------- 6, 7: damaged zips, another algorithm's zip


@pytest.fixture(scope="module")
def zips(tmp_path_factory) -> dict:
    """Untrained CoolmanPPO, PPO and DGN models on the tiny battle, saved."""
    from stable_baselines3 import PPO

    from sb3_coolman.baselines import DGN
    from sb3_coolman.coolman import CoolmanPPO
    from sb3_coolman.envs import make_battle_vec_env

    root = tmp_path_factory.mktemp("zips")
    env = make_battle_vec_env(n_envs=1, **TINY_ENV_KWARGS)
    paths = {}
    for name, model in (("coolman_ppo", CoolmanPPO("CnnPolicy", env, n_steps=16, batch_size=16, device="cpu")),
                        ("ppo", PPO("MlpPolicy", env, n_steps=16, batch_size=16, device="cpu")),
                        ("dgn", DGN("CnnPolicy", env, buffer_size=100, device="cpu"))):
        paths[name] = root / f"{name}.zip"
        model.save(paths[name])
    env.close()
    return paths


def _rewrite(source: Path, target: Path, change) -> Path:
    """Copy a zip member by member, ``change(name, data)`` returning the new data (None: leave the member out)."""
    with zipfile.ZipFile(source) as old, zipfile.ZipFile(target, "w") as new:
        for name in old.namelist():
            data = change(name, old.read(name))
            if data is not None:
                new.writestr(name, data)
    return target


def test_damaged_zips_name_the_file_and_the_damage(zips, capsys, tmp_path):
    source = zips["coolman_ppo"]
    truncated = tmp_path / "truncated.zip"
    truncated.write_bytes(source.read_bytes()[: source.stat().st_size // 2])
    no_policy = _rewrite(source, tmp_path / "no_policy.zip", lambda name, data: None if name == "policy.pth" else data)
    cut_data = _rewrite(source, tmp_path / "cut_data.zip",
                        lambda name, data: data[: len(data) // 2] if name == "data" else data)
    corrupt = tmp_path / "corrupt.zip"
    shutil.copy(source, corrupt)
    with zipfile.ZipFile(corrupt) as archive:
        info = archive.getinfo("policy.pth")
    raw = bytearray(corrupt.read_bytes())
    middle = info.header_offset + 30 + len(info.filename) + len(info.extra) + info.compress_size // 2
    raw[middle] ^= 0xFF
    corrupt.write_bytes(bytes(raw))
    expected = {
        truncated: "is a truncated zip file",
        no_policy: "it has no ['policy.pth'] member",
        cut_data: "its 'data' member is not valid JSON",
        corrupt: "its member 'policy.pth' is corrupt",
    }
    for path, message in expected.items():
        for argv in (["--models", str(path)], ["--models", str(path), "--algos", "coolman_ppo"]):
            err = _fails(capsys, "evaluate", [*argv, "--csv", str(tmp_path / "e.csv")])
            assert f"{path}" in err and message in err and len(err.strip().splitlines()) == 1, err
    from sb3_coolman.coolman import CoolmanPPO

    for path, message in expected.items():
        with pytest.raises(ValueError, match=message.replace("[", r"\[").replace("]", r"\]")):
            CoolmanPPO.load(path, device="cpu")


def test_load_refuses_a_zip_of_another_algorithm(zips):
    from sb3_coolman.baselines import DGN
    from sb3_coolman.coolman import CoolmanPPO

    with pytest.raises(ValueError, match=r"was saved by PPO with policy .*not by CoolmanPPO: load it with PPO.load\(\)"):
        CoolmanPPO.load(zips["ppo"], device="cpu")
    with pytest.raises(ValueError, match=r"was saved by CoolmanPPO with .*not by DGN: load it with CoolmanPPO.load\(\)"):
        DGN.load(zips["coolman_ppo"], device="cpu")
    # their own zips load (with or without the .zip suffix, as in SB3)
    assert CoolmanPPO.load(str(zips["coolman_ppo"])[: -len(".zip")], device="cpu").n_agents == 2
    assert isinstance(DGN.load(zips["dgn"], device="cpu"), DGN)


def test_malformed_yaml_is_one_line(capsys, tmp_path):
    conf = tmp_path / "bad.yml"
    conf.write_text("battle-8v8:\n  n_steps: [16\n  gamma: 0.9\n")
    err = _fails(capsys, "train", ["--algo", "ppo", "-conf", str(conf), "-f", str(tmp_path)])
    assert f"{conf} is not valid YAML:" in err and "line" in err and len(err.strip().splitlines()) == 1


# ------------------------------------------------------------------------------------------ 11: battle arguments


def test_unknown_battle_argument_lists_all_of_them(capsys, tmp_path):
    from sb3_coolman.envs import BattleEnv

    with pytest.raises(ValueError) as error:
        BattleEnv(n_agent=4)
    for name in ("n_agents", "n_opponents", "map_size", "max_cycles", "opponent", "respawn", "seed", "kill_reward"):
        assert f"'{name}'" in str(error.value), name
    err = _fails(capsys, "train", ["--algo", "ppo", "-f", str(tmp_path), "--env-kwargs", "n_agent:4"])
    assert "Unknown BattleEnv arguments ['n_agent']; its arguments are ['n_agents'," in err


# ------------------------------------------------------------------------------------------- 9: no progress bar


def test_missing_tqdm_and_rich_turn_the_bar_off(monkeypatch, capsys, tmp_path):
    monkeypatch.setitem(sys.modules, "tqdm", None)  # makes `import tqdm` fail
    monkeypatch.setitem(sys.modules, "rich", None)
    train = load_script("train")
    args = [arg for arg in tiny_train_args("ppo", tmp_path, 32, eval_freq=-1, save_freq=-1) if arg != "--no-progress"]
    folder = train.main(args)
    assert "No progress bar: it needs tqdm and rich" in capsys.readouterr().out
    assert zoo.model_steps(folder / "battle-8v8.zip") == 32


# ------------------------------------------------------------------------------------ 4: curves over resumed runs


def _fake_run(folder: Path, seed: int, first_step: int, n_battles: int, evaluations: bool) -> None:
    """A run folder with a monitor of 2-agent, 10-step battles numbered from ``first_step`` agent-steps."""
    folder.mkdir(parents=True)
    save_run_config(folder, "battle-8v8", dict(env_kwargs=dict(n_agents=2, max_cycles=10)),
                        dict(algo="ppo", env="battle-8v8", seed=seed))
    lines = ['#{"t_start": 0, "env_id": "None"}', "r,l,t,agent_steps"]
    for battle in range(n_battles):
        lines += [f"1.0,10,{battle},{first_step + 20 * (battle + 1)}"] * 2
    (folder / "monitor.csv").write_text("\n".join(lines) + "\n")
    if evaluations:
        steps = first_step + 20 * np.arange(1, n_battles + 1)
        np.savez(folder / "evaluations", timesteps=steps, results=np.ones((n_battles, 2)),
                 ep_lengths=np.full((n_battles, 2), 10))


def test_plot_curves_stitches_a_seed_over_its_runs_and_skips_empty_ones(tmp_path, capsys):
    logs = tmp_path / "logs"
    _fake_run(logs / "ppo" / "battle-8v8_1", seed=0, first_step=0, n_battles=10, evaluations=True)  # killed at 200
    _fake_run(logs / "ppo" / "battle-8v8_2", seed=0, first_step=160, n_battles=10, evaluations=True)  # its continuation
    _fake_run(logs / "ppo" / "battle-8v8_3", seed=1, first_step=0, n_battles=18, evaluations=False)
    plot_curves = load_script("plot_curves")
    plot_curves.main(["-f", str(logs), "-o", str(tmp_path / "m.png")])
    assert "Curves of 2 seeds (3 runs) in 1 groups" in capsys.readouterr().out
    # seed 0: the first run up to the continuation's start, then the continuation
    segments = [plot_curves.load_curve(logs / "ppo" / f"battle-8v8_{run}", "monitor", "steps", 1) for run in (1, 2)]
    x, _ = plot_curves.stitch(segments)
    np.testing.assert_array_equal(x, np.repeat(np.arange(20, 361, 20), 2))
    # the run without evaluations.npz is skipped with a warning, the others are plotted
    path = plot_curves.main(["-f", str(logs), "--source", "eval", "-o", str(tmp_path / "e.png")])
    captured = capsys.readouterr()
    assert "WARNING: skipped" in captured.err and "battle-8v8_3" in captured.err and "No evaluations.npz" in captured.err
    assert "Curves of 1 seeds (2 runs)" in captured.out and path.stat().st_size > 0


# --------------------------------------------------------------------------- 5: a quickstart shorter than a battle


def test_quickstart_shorter_than_a_battle_still_gives_the_curve_and_the_gif(tmp_path):
    result = run_script(
        "quickstart.py", "-n", "64", "--final-eval-episodes", "1", "-f", str(tmp_path / "logs"), "--no-progress",
        "--verbose", "0", "--num-threads", "1", "--eval-episodes", "1",
        "--env-kwargs", "n_agents:2", "n_opponents:2", "map_size:6", "max_cycles:40", "opponent:random",
        "--hyperparams", *TINY_HYPERPARAMS["coolman_ppo"], cwd=tmp_path,
    )
    run = tmp_path / "logs" / "coolman_ppo" / "battle-8v8_1"
    assert "NOTE: evaluating every 32 agent-steps" in result.stdout
    assert "no training battle ended within 64 agent-steps" in result.stdout
    for name in ("learning_curve.png", "battle.gif"):
        assert (run / name).stat().st_size > 0, name


# -------------------------------------------------------------------------- 8: the tuned battle in the best YAML


def test_best_hyperparams_keep_the_battle_the_trials_were_scored_on(tmp_path):
    from test_tuning import cheap_settings, cheap_trainer

    from sb3_coolman.tuning import CoolmanObjective, StudyConfig, run_study, write_summary

    settings = cheap_settings(env_kwargs=dict(opponent="scripted", max_cycles=50))
    config = StudyConfig(study_name="battle", run_folder=tmp_path, n_trials=2, pruner="none")
    study = run_study(settings, config, trainer=cheap_trainer)
    written = write_summary(study, CoolmanObjective(settings, trainer=cheap_trainer), tmp_path)
    entry = yaml.safe_load(written["best_hyperparams"].read_text())["battle-8v8"]
    assert entry["env_kwargs"] == settings.battle_kwargs
    assert entry["env_kwargs"]["opponent"] == "scripted" and entry["env_kwargs"]["max_cycles"] == 50


def test_keep_checkpoints_zero_keeps_every_one_and_one_keeps_the_latest(tmp_path):
    from sb3_coolman.zoo.runs import prune_checkpoints

    for steps in (32, 64, 96):
        (tmp_path / f"rl_model_{steps}_steps.zip").write_bytes(b"zip")
    assert prune_checkpoints(tmp_path, 0) == [] and len(list_checkpoints(tmp_path)) == 3
    prune_checkpoints(tmp_path, 1)
    assert [steps for steps, _ in list_checkpoints(tmp_path)] == [96]


def test_plot_curves_reads_the_group_size_of_a_pettingzoo_run(tmp_path):
    """A committed simple-spread-n3 run of the critic study: 3 agents, one evaluation every 10k agent-steps."""
    pytest.importorskip("mpe2")
    from sb3_coolman import plot_curves

    run = Path(__file__).resolve().parents[1] / "docs/results/campaign/critics-spread-n3/heat_s0"
    assert plot_curves.run_info(run)["n_agents"] == 3
    x, y = plot_curves.load_curve(run, "eval", "steps", window=20)
    assert len(x) == len(y) == 20 and x[-1] > 190_000 and np.all(y < 0)
    assert plot_curves.main(["--runs", str(run), "--source", "eval", "--output", str(tmp_path / "c.png")])
