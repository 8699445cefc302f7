"""What a campaign copies into its results folder, and the tables aggregated over seeds."""

import csv
import json
import shutil
import time
from pathlib import Path
from typing import Any, Optional

from sb3_coolman import zoo
from sb3_coolman.campaign.spec import LADDER_EVALUATIONS, Campaign, RunSpec
from sb3_coolman.campaign.state import model_path, read_state, train_folder
from sb3_coolman.campaign.table_cells import shown_path, welch
from sb3_coolman.common.files import write_csv_atomically, write_text_atomically
from sb3_coolman.zoo.runs import SETTINGS_FILES, run_settings_folder

#: Metrics aggregated over seeds (columns of the evaluation command's CSV).
SUMMARY_METRICS = ("mean_reward", "hits", "expired", "kd_ratio", "win_rate", "survivors",
                   "mean_reward_per_live_agent_step", "episode_length")
#: The ladder evaluations' files of a run (its selection battles and its reported ones).
LADDER_FILES = tuple(name for csv_name, _ in LADDER_EVALUATIONS.values()
                     for name in (csv_name, csv_name.replace(".csv", "_ladder.json"), csv_name.replace(".csv", "_ladder.md")))
#: Files of a training run folder copied into the results (never a model).
RUN_OUTPUTS = ("config.yml", "args.yml", "monitor.csv", "evaluations.npz")


def git_commit_hash() -> Optional[str]:
    """:return: the commit of the package's checkout (``None`` when it is not installed from a git checkout)."""
    from sb3_coolman.provenance import git_commit

    return git_commit()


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
    source = shown_path(best)
    header = (f"# The tuned preset: the best trial of the campaign's Optuna study {tuning['name']!r} ({n_finished} "
              f"finished trials of up to\n# {tuning['n_timesteps']} agent-steps, pruned ones fewer), copied from {source} "
              "by the campaign runner.\n")
    writes = Path(tuning["writes"])
    writes.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomically(writes, header + best.read_text())
    return None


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
        source_folder = run_settings_folder(folder) if folder is not None and name in SETTINGS_FILES else folder
        if source_folder is not None and (source_folder / name).is_file():
            shutil.copy2(source_folder / name, target / name)
    for name in ("evaluation.csv", *LADDER_FILES):
        if (run_dir / name).is_file():
            shutil.copy2(run_dir / name, target / name)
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
    write_text_atomically(target / "run.json", json.dumps(run, indent=2) + "\n")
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
    write_csv_atomically(results_dir / "runs.csv", rows)
    summary = aggregate(rows)
    write_csv_atomically(results_dir / "summary.csv", summary)
    shown = ("mean_reward", "hits", "expired", "kd_ratio", "win_rate")
    lines = [f"# Campaign {campaign.name}", "", f"Written by the campaign runner from {campaign.path.name}; "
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
    return write_text_atomically(results_dir / "summary.md", "\n".join(lines))


def read_ladder_scores(campaign: Campaign, results_dir: Path, use: str = "report") -> list[dict[str, Any]]:
    """
    :param use: ``"report"`` or ``"select"`` (:data:`~sb3_coolman.campaign.spec.LADDER_EVALUATIONS`).
    :return: one row per run with a ladder evaluation in the results: ``run_id``, ``entry``, ``label``, ``algo``,
        ``seed``, ``score`` and, per opponent, its K/D (``kd_<opponent>``) and hits (``hits_<opponent>``).
    """
    from sb3_coolman.envs.ladder import get_ladder

    name = LADDER_EVALUATIONS[use][0].replace(".csv", "_ladder.json")
    rows = []
    for spec in campaign.runs:
        path = results_dir / spec.run_id / name
        if not path.is_file():
            continue
        (summary,) = json.loads(path.read_text())
        row = dict(run_id=spec.run_id, entry=spec.entry, label=spec.label, algo=spec.algo, seed=spec.seed,
                   ladder=summary["ladder"], score=summary["score"])
        # a summary may name a rung by the opponent it plays (coolman-vsdqn for the rung coolman): by rung here
        rung_of = {entry.opponent: entry.name for entry in get_ladder(summary["ladder"]) if entry.opponent}
        for opponent in summary["opponents"]:
            rung = rung_of.get(opponent["opponent"], opponent["opponent"])
            row[f"kd_{rung}"] = opponent["kd_ratio"]
            row[f"hits_{rung}"] = opponent["hits"]
        rows.append(row)
    return rows


def ladder_table(rows: list[dict[str, Any]], baseline: Optional[str] = None) -> list[str]:
    """
    The ladder score of every entry over its seeds: mean [Student's t 95% over seeds] (the seeds' values) and, for
    each entry beside the baseline, Welch's t-test of its seeds' scores against the baseline's (two-sided p).

    :param rows: :func:`read_ladder_scores`.
    :param baseline: the entry the others are tested against (default: the first CoolmanPPO entry, else the first).
    :return: Markdown lines.
    """
    import numpy as np

    from sb3_coolman.evaluation import t_interval

    by_entry: dict[str, list[dict[str, Any]]] = {}
    for row in rows:
        by_entry.setdefault(row["entry"], []).append(row)
    if not by_entry:
        return []
    if baseline is None:
        baseline = next((entry for entry, members in by_entry.items() if members[0]["algo"] == "coolman_ppo"),
                        next(iter(by_entry)))
    base = [row["score"] for row in by_entry.get(baseline, [])]
    opponents = list(dict.fromkeys(key[3:] for row in rows for key in row if key.startswith("kd_")))
    lines = [f"| entry | seeds | ladder score | p vs {baseline} | " + " | ".join(f"K/D {o}" for o in opponents) + " |",
             "|" + " --- |" * (4 + len(opponents))]
    for entry, members in by_entry.items():
        scores = [row["score"] for row in sorted(members, key=lambda row: row["seed"])]
        low, high = t_interval(scores)
        interval = "" if np.isnan(low) else f" [{low:.3f}, {high:.3f}]"
        values = ", ".join(f"{score:.3f}" for score in scores)
        if entry == baseline or len(scores) < 2 or len(base) < 2:
            p_value = "-"
        else:
            p_value = f"{welch(scores, base):.3g}"
        kd = [np.mean([row.get(f"kd_{opponent}", np.nan) for row in members]) for opponent in opponents]
        lines.append(f"| {members[0]['label']} | {len(scores)} | {np.mean(scores):.3f}{interval} ({values}) | {p_value} | "
                     + " | ".join(f"{value:.2f}" for value in kd) + " |")
    return lines


def write_ladder_summary(campaign: Campaign, results_dir: Path) -> Optional[Path]:
    """
    ``ladder.csv`` (every run's reported ladder scores) and ``ladder.md`` (over seeds, with the p-values, and the
    selection battles' scores that pick the model to ship).

    :return: the Markdown path, ``None`` when no run has played the ladder yet.
    """
    rows = read_ladder_scores(campaign, results_dir)
    if not rows:
        return None
    # every column of every row: runs of different ladders or versions may hold different opponents
    write_csv_atomically(results_dir / "ladder.csv", rows, fieldnames=list(dict.fromkeys(key for row in rows for key in row)))
    selection = read_ladder_scores(campaign, results_dir, "select")
    lines = [f"# Campaign {campaign.name} on ladder {rows[0]['ladder']}", "",
             f"Every final model, greedy, {campaign.evaluation['ladder_episodes']} respawn battles per opponent. The "
             f"ladder score is the mean kill share hits / (hits + deaths) over the opponents. Reported battles: seed "
             f"{campaign.evaluation['ladder_seeds'][1]}; mean [Student's t 95% over seeds] (the seeds' values), "
             "Welch's t-test over seeds against the baseline entry.", "", *ladder_table(rows), ""]
    if selection:
        lines += [f"## Selection battles (seed {campaign.evaluation['ladder_seeds'][0]}: they pick the model to ship)", "",
                  "| run | ladder score |", "| --- | --- |",
                  *(f"| {row['run_id']} | {row['score']:.3f} |" for row in selection), ""]
    return write_text_atomically(results_dir / "ladder.md", "\n".join(lines))
