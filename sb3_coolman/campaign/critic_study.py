"""
The critic study's statistics: every critic of one CoolmanPPO (and SB3's PPO beside them) on several tasks, one
campaign file per task (``examples/campaigns/critics/*.yml``), read from the campaigns' committed results and
summarised with rliable (Agarwal et al., 2021).

    python -m sb3_coolman.campaign.critic_study examples/campaigns/critics/*.yml          # into docs/results/critics
    python -m sb3_coolman.campaign.critic_study examples/campaigns/critics/spread-n3.yml --out /tmp/study --reps 500
    python -m sb3_coolman.campaign.critic_study examples/campaigns/critics/*.yml \
        --reference benchmarks/results/benchmarl/evaluations.csv      # BenchMARL's MAPPO and IPPO beside them

What it computes, per task (a campaign file, whose runs share one env id and one budget):

- a run's **score**: the mean agent return of the greedy evaluations during training (``evaluations.npz``, every
  ``eval_freq`` agent-steps) over the last tenth of the budget;
- the **normalised score**: ``(score - random) / (best - random)``, where ``random`` is the mean agent return of the
  uniform random policy (:func:`sb3_coolman.evaluation.evaluate` with ``model="random"``, ``--random-episodes``
  episodes, stored in ``random.csv``) and ``best`` the highest score of any run on the task, so that random is 0
  and the best run observed is 1;
- over tasks and seeds (the seeds every critic finished on every task): the interquartile mean (IQM), mean and
  median of the normalised scores with stratified bootstrap 95% intervals, the probability that the heat critic
  improves on each other critic (P(heat > X), with its interval), performance profiles (the fraction of runs above
  each normalised score) and sample-efficiency curves (IQM of the normalised evaluations against the fraction of
  the budget).

Written into ``--out``: ``scores.csv`` (task, critic, label, seed, agent_steps, value: every evaluation of every
finished run), ``final.csv`` (one row per run: score, normalised score and training agent-steps/s), ``random.csv``,
``aggregates.csv``, ``improvement.csv``, ``summary.md`` and the figures ``aggregates.png``, ``improvement.png``,
``performance_profile.png`` and ``sample_efficiency.png``. It needs the ``study`` extra
(``pip install 'sb3_coolman[study]'``: rliable).
"""

import argparse
import json
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Optional

import numpy as np

from sb3_coolman.campaign.spec import Campaign, load_campaign
from sb3_coolman.campaign.table_cells import read_rows, shown_path
from sb3_coolman.common.files import write_csv_atomically, write_text_atomically
from sb3_coolman.evaluation import t_interval
from sb3_coolman.zoo.cli import run_cli

#: The critic every other one is compared with (the probability of improvement is P(heat > other)).
REFERENCE = "heat"
#: The fraction of the budget whose evaluations make a run's score (the last tenth).
SCORED_FRACTION = 0.1
#: Points of the sample-efficiency curves, as fractions of the budget.
CURVE_POINTS = np.linspace(0.05, 1.0, 20)
#: Thresholds of the performance profiles (normalised scores).
PROFILE_THRESHOLDS = np.linspace(-0.5, 1.0, 61)


def results_dir_of(campaign: Campaign, results_root: Path) -> Path:
    """:return: the campaign's results folder under ``results_root`` (the runner's default: one per campaign name)."""
    return results_root / campaign.name


def task_of(campaign: Campaign) -> str:
    """
    :param campaign: a study campaign.
    :return: its task: the env id that all its runs share.
    :raises ValueError: when its runs train on different env ids (a task is one env id and one budget).
    """
    envs = sorted({spec.env for spec in campaign.runs})
    if len(envs) != 1:
        raise ValueError(f"{campaign.path}: a study campaign is one task, but its runs train on {envs}; "
                         "write one campaign file per env id")
    return envs[0]


def read_campaign(campaign: Campaign, results_dir: Path) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """
    :param campaign: a study campaign (one task).
    :param results_dir: its results folder (each run's ``evaluations.npz`` and ``run.json``).
    :return: ``(evaluations, runs)``: one row per evaluation of every finished run (task, critic, label, seed,
        agent_steps, return) and one per finished run (task, critic, label, seed, n_timesteps, score).
    """
    task = task_of(campaign)
    evaluations, runs = [], []
    for spec in campaign.runs:
        folder = results_dir / spec.run_id
        path = folder / "evaluations.npz"
        if not (folder / "run.json").is_file() or not path.is_file():
            continue  # not finished (the campaign writes run.json once a run is done) or not copied yet
        with np.load(path) as data:
            steps = np.asarray(data["timesteps"], dtype=np.int64)
            # (n_evaluations, n_episodes * n_agents) -> (n_evaluations,): the mean agent return of each evaluation
            returns = np.asarray(data["results"], dtype=np.float64).mean(axis=1)
        if steps.size == 0:
            continue
        # the last evaluation may fall a little short of the budget (evaluations count whole vec-env steps)
        budget = int(spec.n_timesteps or steps[-1])
        record = json.loads((folder / "run.json").read_text())
        wall = record.get("train_wall_seconds")
        # training agent-steps per second, evaluations included (None for a record without its wall time)
        speed = float(record["agent_steps"]) / float(wall) if wall and record.get("agent_steps") else None
        common = dict(task=task, critic=spec.entry, label=spec.label, seed=spec.seed)
        evaluations += [dict(common, agent_steps=int(step), value=float(value)) for step, value in zip(steps, returns)]
        scored = steps >= (1.0 - SCORED_FRACTION) * budget
        runs.append(dict(common, n_timesteps=budget, score=float(returns[scored].mean()), agent_steps_per_second=speed,
                         curve=np.interp(CURVE_POINTS * budget, steps, returns)))
    return evaluations, runs


def random_returns(tasks: Sequence[str], path: Path, n_episodes: int, seed: int) -> dict[str, float]:
    """
    The uniform random policy's mean agent return on each task, read from ``path`` (``random.csv``) where it is
    there, played and added to it where it is not.

    :param tasks: env ids (PettingZoo env ids of :data:`sb3_coolman.zoo.PARALLEL_ENV_IDS`).
    :param path: the CSV of the random returns.
    :param n_episodes: episodes per task for a return not in the file.
    :param seed: seed of those episodes.
    :return: task -> mean agent return.
    """
    from sb3_coolman.evaluation import evaluate
    from sb3_coolman.zoo.envs import get_env_kwargs, parallel_env_fn

    rows = {row["task"]: row for row in read_rows(path)} if path.is_file() else {}
    for task in tasks:
        if task in rows:
            continue
        env_fn, vec_env_kwargs = parallel_env_fn(task, get_env_kwargs(task))
        result = evaluate("random", env_fn, n_episodes=n_episodes, seed=seed, n_envs=min(8, n_episodes), **vec_env_kwargs)
        low, high = result["mean_return_ci"]
        rows[task] = dict(task=task, mean_return=result["mean_return"], low=low, high=high, n_episodes=n_episodes, seed=seed)
        write_csv_atomically(path, [rows[name] for name in sorted(rows)])
    return {task: float(rows[task]["mean_return"]) for task in tasks}


def normalise(runs: list[dict[str, Any]], random: dict[str, float]) -> None:
    """Add ``normalised`` (score) and ``normalised_curve`` to each run: random = 0, the task's best run = 1."""
    for task in {run["task"] for run in runs}:
        best = max(run["score"] for run in runs if run["task"] == task)
        span = best - random[task]
        if span <= 0:
            raise ValueError(f"{task}: no run scores above the random policy ({random[task]:.3f}); nothing to normalise to")
        for run in runs:
            if run["task"] == task:
                run["normalised"] = (run["score"] - random[task]) / span
                run["normalised_curve"] = (run["curve"] - random[task]) / span


def score_matrices(runs: list[dict[str, Any]], tasks: Sequence[str], critics: Sequence[str],
                   key: str = "normalised") -> tuple[dict[str, np.ndarray], list[int]]:
    """
    :param runs: the normalised runs.
    :param tasks: the tasks, in column order.
    :param critics: the critics (entries) to include.
    :param key: ``"normalised"`` (one score per run) or ``"normalised_curve"`` (a curve per run).
    :return: critic -> array (n_seeds, n_tasks[, n_points]) over the seeds every critic finished on every task, and
        those seeds (rliable's stratified bootstrap needs as many runs of every critic on every task).
    """
    done = {(run["task"], run["critic"], run["seed"]): run for run in runs}
    seeds = sorted({run["seed"] for run in runs if all((task, critic, run["seed"]) in done
                                                         for task in tasks for critic in critics)})
    if not seeds:
        raise ValueError("no seed is finished by every critic on every task: nothing to compare yet")
    # (n_seeds, n_tasks[, n_points]): rliable's layout of runs x tasks
    matrices = {critic: np.array([[done[(task, critic, seed)][key] for task in tasks] for seed in seeds])
                for critic in critics}
    return matrices, seeds


def statistics(matrices: dict[str, np.ndarray], curves: dict[str, np.ndarray], reps: int, seed: int) -> dict[str, Any]:
    """:func:`_statistics`, without the deprecation warning of arch (rliable's bootstrap) about ``random_state``."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="random_state is deprecated", category=FutureWarning)
        return _statistics(matrices, curves, reps, seed)


def _statistics(matrices: dict[str, np.ndarray], curves: dict[str, np.ndarray], reps: int, seed: int) -> dict[str, Any]:
    """
    The rliable aggregates of the normalised scores.

    :param matrices: critic -> (n_seeds, n_tasks) normalised scores.
    :param curves: critic -> (n_seeds, n_tasks, n_points) normalised evaluations along the budget.
    :param reps: bootstrap replications.
    :param seed: seed of the bootstrap.
    :return: ``aggregates`` (critic -> {metric: (point, low, high)} for IQM, mean, median), ``improvement``
        (other critic -> (point, low, high) of P(heat > other)), ``profiles`` (critic -> (fractions, low, high) at
        :data:`PROFILE_THRESHOLDS`) and ``sample_efficiency`` (critic -> (iqm, low, high) at :data:`CURVE_POINTS`).
    """
    from rliable import library as rly
    from rliable import metrics

    def aggregate(scores: np.ndarray) -> np.ndarray:
        return np.array([metrics.aggregate_iqm(scores), metrics.aggregate_mean(scores), metrics.aggregate_median(scores)])

    def triples(points: dict[str, np.ndarray], intervals: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        # rliable's intervals are (2, n_values): low row, high row
        return {key: np.stack([np.atleast_1d(points[key]), intervals[key][0], intervals[key][1]]) for key in points}

    state = np.random.RandomState(seed)
    points, intervals = rly.get_interval_estimates(matrices, aggregate, reps=reps, random_state=state)
    aggregates = {critic: dict(zip(("IQM", "mean", "median"), values.T))
                  for critic, values in triples(points, intervals).items()}
    improvement: dict[str, np.ndarray] = {}
    if REFERENCE in matrices:
        pairs = {other: (matrices[REFERENCE], matrices[other]) for other in matrices if other != REFERENCE}
        if pairs:
            points, intervals = rly.get_interval_estimates(pairs, metrics.probability_of_improvement, reps=reps,
                                                           random_state=state)
            improvement = {other: values[:, 0] for other, values in triples(points, intervals).items()}

    def iqm_along(scores: np.ndarray) -> np.ndarray:
        return np.array([metrics.aggregate_iqm(scores[..., point]) for point in range(scores.shape[-1])])

    points, intervals = rly.get_interval_estimates(curves, iqm_along, reps=max(200, reps // 10), random_state=state)
    sample_efficiency = triples(points, intervals)
    np.random.seed(seed)  # create_performance_profile draws from numpy's global generator
    profile_points, profile_intervals = rly.create_performance_profile(matrices, PROFILE_THRESHOLDS, reps=max(200, reps // 10))
    profiles = triples(profile_points, profile_intervals)
    return dict(aggregates=aggregates, improvement=improvement, profiles=profiles, sample_efficiency=sample_efficiency)


def _plot(stats: dict[str, Any], labels: dict[str, str], out: Path) -> list[Path]:
    """The four figures of the study; :return: their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sb3_coolman.common.files import replace_atomically

    written = []

    def save(figure: Any, name: str) -> None:
        figure.tight_layout()
        written.append(replace_atomically(out / name, lambda partial: figure.savefig(partial, dpi=120, format="png")))
        plt.close(figure)

    critics = list(stats["aggregates"])
    figure, axes = plt.subplots(1, 3, figsize=(12, 0.45 * len(critics) + 1.5), sharey=True)
    for axis, metric in zip(axes, ("IQM", "mean", "median")):
        for row, critic in enumerate(critics):
            point, low, high = stats["aggregates"][critic][metric]
            axis.plot([low, high], [row, row], color="C0", linewidth=6, alpha=0.5)
            axis.plot([point], [row], "k|", markersize=14)
        axis.set_title(metric)
        axis.set_xlabel("normalised score")
        axis.grid(axis="x", alpha=0.3)
    axes[0].set_yticks(range(len(critics)), [labels[critic] for critic in critics])
    save(figure, "aggregates.png")
    if stats["improvement"]:
        others = list(stats["improvement"])
        figure, axis = plt.subplots(figsize=(6, 0.45 * len(others) + 1.5))
        for row, other in enumerate(others):
            point, low, high = stats["improvement"][other]
            axis.plot([low, high], [row, row], color="C1", linewidth=6, alpha=0.5)
            axis.plot([point], [row], "k|", markersize=14)
        axis.axvline(0.5, color="grey", linestyle="--")
        axis.set_yticks(range(len(others)), [f"P({labels[REFERENCE]} > {labels[other]})" for other in others])
        axis.set_xlabel("probability of improvement")
        axis.set_xlim(0, 1)
        save(figure, "improvement.png")
    for name, key, x_values, x_label, y_label in (
            ("performance_profile.png", "profiles", PROFILE_THRESHOLDS, "normalised score tau",
             "fraction of runs with score > tau"),
            ("sample_efficiency.png", "sample_efficiency", CURVE_POINTS, "fraction of the budget",
             "IQM of the normalised evaluations")):
        figure, axis = plt.subplots(figsize=(7, 4.5))
        for index, critic in enumerate(critics):
            point, low, high = stats[key][critic]
            axis.plot(x_values, point, label=labels[critic], color=f"C{index}")
            axis.fill_between(x_values, low, high, color=f"C{index}", alpha=0.15)
        axis.set_xlabel(x_label)
        axis.set_ylabel(y_label)
        axis.grid(alpha=0.3)
        axis.legend(fontsize=8)
        save(figure, name)
    return written


def _triple(values: Any, digits: int = 2) -> str:
    point, low, high = (float(value) for value in values)
    return f"{point:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]"


def read_references(paths: Sequence[Path], budgets: dict[str, int]) -> list[dict[str, Any]]:
    """
    Runs of an outside implementation (``benchmarks/benchmarl_reference.py``'s ``evaluations.csv``: task, algorithm,
    seed, agent_steps, eval_mean_agent_return), scored as the study's runs: their evaluations over the last tenth of
    the study's budget on the task.

    :param paths: the CSV files.
    :param budgets: the study's budget per task (env id).
    :return: one run per (task, algorithm, seed) on a task of the study: task, critic (``benchmarl-<algorithm>``),
        label, seed, score.
    """
    curves: dict[tuple[str, str, int], list[tuple[int, float]]] = {}
    for path in paths:
        for row in read_rows(path):
            task = row["task"].replace("_", "-")  # simple_spread_n3 -> the env id simple-spread-n3
            if task in budgets:
                key = (task, row["algorithm"], int(row["seed"]))
                curves.setdefault(key, []).append((int(row["agent_steps"]), float(row["eval_mean_agent_return"])))
    runs = []
    for (task, algorithm, seed), points in sorted(curves.items()):
        scored = [value for steps, value in points if steps >= (1.0 - SCORED_FRACTION) * budgets[task]]
        if scored and max(steps for steps, _ in points) >= (1.0 - SCORED_FRACTION / 2) * budgets[task]:
            runs.append(dict(task=task, critic=f"benchmarl-{algorithm}", label=f"BenchMARL {algorithm.upper()} (reference)",
                             seed=seed, score=float(np.mean(scored))))
    return runs


def _score_cell(scores: Sequence[float]) -> str:
    """:return: a task's cell: the mean over seeds [Student's t 95% interval] (the seeds' scores), or pending."""
    if not scores:
        return "pending"
    low, high = t_interval(list(scores))
    interval = f" [{low:.2f}, {high:.2f}]" if len(scores) > 1 else ""
    listed = f"{len(scores)} seed{'' if len(scores) == 1 else 's'}: {', '.join(f'{score:.1f}' for score in scores)}"
    return f"{np.mean(scores):.2f}{interval} ({listed})"


def summary_lines(runs: list[dict[str, Any]], random: dict[str, float], tasks: Sequence[str], critics: Sequence[str],
                  labels: dict[str, str], stats: Optional[dict[str, Any]], seeds: Sequence[int], reps: int,
                  references: Sequence[dict[str, Any]] = ()) -> list[str]:
    """:return: the study's ``summary.md``: raw scores per task, the normalised aggregates, P(heat > X)."""
    lines = ["# The critic study", "",
             "Score of a run: the mean agent return of its greedy evaluations during training over the last tenth of the "
             "budget. Per task: the mean over seeds with Student's t 95% interval, then the seeds' scores.", "",
             "| critic | " + " | ".join(f"{task} (budget {_budget(runs, task)})" for task in tasks) + " |",
             "| --- |" + " --- |" * len(tasks)]
    rows = [(critic, labels[critic], runs) for critic in critics]
    rows += [(name, next(run["label"] for run in references if run["critic"] == name), references)
             for name in dict.fromkeys(run["critic"] for run in references)]
    for critic, label, members in rows:
        cells = [_score_cell([run["score"] for run in sorted(members, key=lambda run: run["seed"])
                              if run["task"] == task and run["critic"] == critic]) for task in tasks]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    lines.append("| random policy | " + " | ".join(f"{random[task]:.2f}" for task in tasks) + " |")
    if references:
        lines += ["", "The references are another implementation with its own settings (their script's docstring lists "
                  "what differs); they are outside the normalisation and the statistics below."]
    lines += ["", "Training speed: agent-steps per second of each run's training (its evaluations included), the median "
              "over seeds; read them as ratios within a task, since the runs shared their machine with other work "
              "(each run's run.json says which machine).", "",
              "| critic | " + " | ".join(tasks) + " |", "| --- |" + " --- |" * len(tasks)]
    for critic in critics:
        cells = []
        for task in tasks:
            speeds = [run["agent_steps_per_second"] for run in runs if run["task"] == task and run["critic"] == critic
                      and run["agent_steps_per_second"] is not None]
            cells.append(f"{np.median(speeds):.0f}" if speeds else "")
        lines.append(f"| {labels[critic]} | " + " | ".join(cells) + " |")
    if stats is None:
        return lines
    lines += ["", f"Normalised scores (random = 0, the task's best run = 1) over {len(tasks)} task(s) x {len(seeds)} "
              f"seed(s) (seeds {', '.join(map(str, seeds))}); stratified bootstrap 95% intervals, {reps} replications "
              "(rliable).", "", "| critic | IQM | mean | median |", "| --- | --- | --- | --- |"]
    for critic, values in stats["aggregates"].items():
        lines.append(f"| {labels[critic]} | {_triple(values['IQM'])} | {_triple(values['mean'])} | "
                     f"{_triple(values['median'])} |")
    if stats["improvement"]:
        lines += ["", f"Probability of improvement of {labels[REFERENCE]} over each critic (0.5: neither is better; "
                  "the probability that a run of the heat critic scores above a run of the other on the same task, "
                  "averaged over tasks):", "", "| compared with | P(heat > it) [95%] |", "| --- | --- |"]
        lines += [f"| {labels[other]} | {_triple(values)} |" for other, values in stats["improvement"].items()]
    figures = ["aggregates.png", *(["improvement.png"] if stats["improvement"] else []), "performance_profile.png",
               "sample_efficiency.png"]
    lines += ["", f"Figures: {', '.join(figures)}."]
    return lines


def _budget(runs: list[dict[str, Any]], task: str) -> str:
    budgets = sorted({run["n_timesteps"] for run in runs if run["task"] == task})
    return ", ".join(f"{budget // 1000}k" for budget in budgets) or "?"


def build_parser() -> argparse.ArgumentParser:
    """:return: the command's parser."""
    parser = argparse.ArgumentParser(prog="python -m sb3_coolman.campaign.critic_study", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("campaigns", nargs="+", help="the study's campaign files, one per task")
    parser.add_argument("--results-root", default="docs/results/campaign",
                        help="the folder of the campaigns' results folders (default: docs/results/campaign)")
    parser.add_argument("--out", default="docs/results/critics", help="output folder (default: docs/results/critics)")
    parser.add_argument("--reps", type=int, default=2000, help="bootstrap replications (default: 2000)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the bootstrap (default: 0)")
    parser.add_argument("--reference", nargs="*", default=[],
                        help="evaluations.csv files of outside implementations (benchmarks/benchmarl_reference.py's), "
                             "shown beside the critics")
    parser.add_argument("--random-episodes", type=int, default=100,
                        help="episodes of the random policy per task not yet in random.csv (default: 100)")
    return parser


def main(argv: Optional[list[str]] = None) -> int:
    """
    :param argv: command-line arguments (default: ``sys.argv[1:]``).
    :return: the exit status.
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.reps < 10:
        parser.error(f"--reps {args.reps}: give at least 10 bootstrap replications (2000 for the committed figures)")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        parser.error(f"--out {args.out} is a file; give a folder")
    for path in args.reference:
        if not Path(path).is_file():
            parser.error(f"--reference {path}: no such file (benchmarks/benchmarl_reference.py writes it)")
    campaigns = [load_campaign(path) for path in args.campaigns]
    evaluations: list[dict[str, Any]] = []
    runs: list[dict[str, Any]] = []
    tasks, critics, labels = [], [], {}
    for campaign in campaigns:
        task = task_of(campaign)
        if task in tasks:
            parser.error(f"two campaign files train on {task}: a task is one campaign file")
        tasks.append(task)
        for spec in campaign.runs:
            if spec.entry not in critics:
                critics.append(spec.entry)
            labels.setdefault(spec.entry, spec.label)
        task_evaluations, task_runs = read_campaign(campaign, results_dir_of(campaign, Path(args.results_root)))
        evaluations += task_evaluations
        runs += task_runs
        print(f"{task}: {len(task_runs)} of {len(campaign.runs)} runs finished "
              f"({shown_path(results_dir_of(campaign, Path(args.results_root)))})")
    if not runs:
        print("No finished run yet: nothing to summarise.", file=sys.stderr)
        return 1
    out.mkdir(parents=True, exist_ok=True)
    random = random_returns(tasks, out / "random.csv", args.random_episodes, seed=2026)
    normalise(runs, random)
    write_csv_atomically(out / "scores.csv", [dict(row, value=round(row["value"], 4)) for row in evaluations])
    write_csv_atomically(out / "final.csv", [{key: (round(value, 4) if isinstance(value, float) else value)
                                              for key, value in run.items() if "curve" not in key} for run in runs])
    compared = [critic for critic in critics if any(run["critic"] == critic for run in runs)]
    try:
        matrices, seeds = score_matrices(runs, tasks, compared)
        curves, _ = score_matrices(runs, tasks, compared, key="normalised_curve")
    except ValueError as error:
        print(f"Statistics skipped: {error}", file=sys.stderr)
        stats, seeds = None, []
    else:
        stats = statistics(matrices, curves, args.reps, args.seed)
        write_csv_atomically(out / "aggregates.csv", [
            dict(critic=critic, metric=metric, point=round(float(values[0]), 4), low=round(float(values[1]), 4),
                 high=round(float(values[2]), 4), seeds=len(seeds), tasks=len(tasks))
            for critic, by_metric in stats["aggregates"].items() for metric, values in by_metric.items()])
        write_csv_atomically(out / "improvement.csv", [
            dict(reference=REFERENCE, other=other, point=round(float(values[0]), 4), low=round(float(values[1]), 4),
                 high=round(float(values[2]), 4)) for other, values in stats["improvement"].items()],
            fieldnames=["reference", "other", "point", "low", "high"])
        for path in _plot(stats, labels, out):
            print(f"wrote {shown_path(path)}")
    budgets = {run["task"]: run["n_timesteps"] for run in runs}
    references = read_references([Path(path) for path in args.reference], budgets)
    write_text_atomically(out / "summary.md", "\n".join(summary_lines(runs, random, tasks, critics, labels, stats,
                                                                      seeds, args.reps, references)) + "\n")
    print(f"wrote {shown_path(out / 'summary.md')}")
    return 0


def cli(argv: Optional[list[str]] = None) -> int:
    """The command line: :func:`main` with bad input answered in one line (see :func:`sb3_coolman.zoo.cli.run_cli`)."""
    status = {"code": 0}

    def run(args: Optional[list[str]]) -> None:
        status["code"] = main(args)

    return run_cli(run, argv, prog="sb3_coolman.campaign.critic_study") or status["code"]


if __name__ == "__main__":
    sys.exit(cli())
