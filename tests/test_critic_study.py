"""The critic study's statistics (``sb3_coolman.campaign.critic_study``) on made-up campaign results."""

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from sb3_coolman.campaign import critic_study

pytest.importorskip("rliable")

CAMPAIGN = """name: {name}
defaults:
  env: {env}
  algo: coolman_ppo
  seeds: [0, 1, 2, 3]
  n_timesteps: 1000
  eval_freq: 100
  evaluate: false
runs:
  - name: heat
    label: heat
  - name: local
    label: local
"""


def write_run(results: Path, run_id: str, final: float, start: float = -30.0) -> None:
    """A finished run's results: run.json and 10 evaluations rising linearly from ``start`` to ``final``."""
    folder = results / run_id
    folder.mkdir(parents=True)
    (folder / "run.json").write_text(json.dumps({"run_id": run_id, "agent_steps": 1024, "train_wall_seconds": 2.0}))
    steps = np.arange(100, 1001, 100)
    values = np.linspace(start, final, steps.size)
    # (n_evaluations, n_episodes * n_agents): 2 episodes x 3 agents around each evaluation's mean
    results_array = values[:, None] + np.array([-1.0, 1.0, 0.0, -0.5, 0.5, 0.0])[None, :]
    np.savez(folder / "evaluations.npz", timesteps=steps, results=results_array, ep_lengths=np.full_like(results_array, 25))


@pytest.fixture()
def study(tmp_path):
    root = tmp_path / "results"
    files = []
    for name, env, heat_final, local_final in (("study-a", "simple-spread-n3", -20.0, -24.0),
                                               ("study-b", "simple-spread-n6", -36.0, -38.0)):
        path = tmp_path / f"{name}.yml"
        path.write_text(CAMPAIGN.format(name=name, env=env))
        files.append(str(path))
        for seed in range(4):
            write_run(root / name, f"heat_s{seed}", heat_final + 0.1 * seed)
            if not (name == "study-b" and seed == 3):  # local's seed 3 on the second task is not finished
                write_run(root / name, f"local_s{seed}", local_final + 0.1 * seed)
    out = tmp_path / "out"
    out.mkdir()
    # the random policy of the second task is known; the first task's is played (2 episodes)
    with open(out / "random.csv", "w", newline="") as file:
        writer = csv.DictWriter(file, ["task", "mean_return", "low", "high", "n_episodes", "seed"])
        writer.writeheader()
        writer.writerow(dict(task="simple-spread-n6", mean_return=-40.0, low=-41, high=-39, n_episodes=100, seed=2026))
    return files, root, out


def test_study_normalises_aggregates_and_compares_with_heat(study):
    pytest.importorskip("mpe2")
    files, root, out = study
    reference = out.parent / "benchmarl.csv"
    with open(reference, "w", newline="") as file:
        writer = csv.DictWriter(file, ["task", "algorithm", "seed", "agent_steps", "eval_mean_agent_return"])
        writer.writeheader()
        for seed, steps, value in ((0, 500, -30.0), (0, 950, -21.0), (0, 1000, -23.0), (1, 1000, -22.0), (1, 300, -9.0)):
            writer.writerow(dict(task="simple_spread_n3", algorithm="ippo", seed=seed, agent_steps=steps,
                                 eval_mean_agent_return=value))
    status = critic_study.main([*files, "--results-root", str(root), "--out", str(out), "--reps", "200",
                                "--random-episodes", "2", "--reference", str(reference)])
    assert status == 0
    random = {row["task"]: float(row["mean_return"]) for row in csv.DictReader(open(out / "random.csv"))}
    assert set(random) == {"simple-spread-n3", "simple-spread-n6"} and random["simple-spread-n6"] == -40.0
    assert random["simple-spread-n3"] < -20.0  # a random policy scores below every made-up run
    final = list(csv.DictReader(open(out / "final.csv")))
    assert len(final) == 15  # 8 + 7 finished runs
    # the score is the mean of the evaluations in the last tenth of the budget: at 900 and 1000 agent-steps
    heat_b3 = next(row for row in final
                   if row["task"] == "simple-spread-n6" and row["critic"] == "heat" and row["seed"] == "3")
    assert float(heat_b3["score"]) == pytest.approx(np.mean([-36.0 + 0.3 - (-36.0 + 0.3 + 30.0) / 9, -36.0 + 0.3]))
    # normalised: the task's best run is 1
    for task in random:
        assert max(float(row["normalised"]) for row in final if row["task"] == task) == pytest.approx(1.0)
    aggregates = list(csv.DictReader(open(out / "aggregates.csv")))
    assert {row["critic"] for row in aggregates} == {"heat", "local"}
    assert all(row["seeds"] == "3" for row in aggregates)  # the seeds every critic finished on every task: 0, 1, 2
    iqm = {row["critic"]: float(row["point"]) for row in aggregates if row["metric"] == "IQM"}
    assert iqm["heat"] > iqm["local"]
    improvement = list(csv.DictReader(open(out / "improvement.csv")))
    assert [row["other"] for row in improvement] == ["local"] and float(improvement[0]["point"]) == pytest.approx(1.0)
    for name in ("aggregates.png", "improvement.png", "performance_profile.png", "sample_efficiency.png"):
        assert (out / name).stat().st_size > 1000
    summary = (out / "summary.md").read_text()
    assert "| heat | 512 | 512 |" in summary  # the training speed table: 1024 agent-steps in 2 s
    # the reference's score: its evaluations in the last tenth of the budget (950 and 1000; seed 1 only 1000), on the
    # first task only, outside the normalisation (the best run is still the study's)
    assert "| BenchMARL IPPO (reference) | -22.00 [-22.00, -22.00] (2 seeds: -22.0, -22.0) | pending |" in summary
    assert "P(heat > it)" in summary and "(3 seeds:" in summary and "seeds 0, 1, 2" in summary
    scores = list(csv.DictReader(open(out / "scores.csv")))
    assert len(scores) == 15 * 10 and {"task", "critic", "seed", "agent_steps", "value"} <= set(scores[0])


def test_a_critic_without_finished_runs_is_pending_and_seeds_in_common_are_required(study, capsys):
    files, root, out = study
    for seed in range(4):
        (root / "study-b" / f"local_s{seed}" / "run.json").unlink(missing_ok=True)
    assert critic_study.main([files[1], "--results-root", str(root), "--out", str(out), "--reps", "50"]) == 0
    assert "| local | pending |" in (out / "summary.md").read_text()
    assert {row["critic"] for row in csv.DictReader(open(out / "aggregates.csv"))} == {"heat"}
    # heat finished seeds 0-1 only, local seeds 2-3 only: no seed to compare them on
    for seed in (2, 3):
        (root / "study-b" / f"heat_s{seed}" / "run.json").unlink()
    (root / "study-b" / "local_s2" / "run.json").write_text("{}")
    write_run(root / "study-b", "local_s3", -38.0)
    assert critic_study.main([files[1], "--results-root", str(root), "--out", str(out), "--reps", "50"]) == 0
    assert "Statistics skipped: no seed is finished by every critic" in capsys.readouterr().err


def test_bad_input_is_one_line(study, tmp_path, capsys):
    files, root, out = study
    twice = [files[0], files[0], "--results-root", str(root), "--out", str(out)]
    for argv, message in ((twice, "a task is one campaign file"),
                          ([files[0], "--reps", "3"], "--reps 3"),
                          ([files[0], "--out", files[1]], "is a file; give a folder"),
                          ([files[0], "--reference", str(tmp_path / "none.csv")], "none.csv: no such file")):
        with pytest.raises(SystemExit) as stop:
            critic_study.cli(argv)
        assert stop.value.code == 2 and message in capsys.readouterr().err.strip().splitlines()[-1]
    # a campaign with no finished run: said, exit 1
    assert critic_study.cli([files[0], "--results-root", str(tmp_path / "empty"), "--out", str(out)]) == 1
    assert "No finished run yet" in capsys.readouterr().err
