"""
The generated tables of the studies beside the campaigns: the tuning study's trials, the 200k first look, the
shipped teams' ladder rows and MPE simple_spread's critic comparison (``benchmarks/bench_mpe_critic.py``).
"""

import json
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from sb3_coolman.campaign.table_cells import cell, number, read_rows, values_of


def tuning_trials(folder: Path, top: int = 7) -> list[str]:
    """The campaign's Optuna study (``<campaign results>/tuning/<study>/trials.csv``): its trials' states, the best."""
    paths = sorted(folder.glob("tuning/*/trials.csv"))
    if not paths:
        return []
    lines = []
    for path in paths:
        trials = read_rows(path)
        states: dict[str, int] = {}
        for trial in trials:
            states[trial["state"]] = states.get(trial["state"], 0) + 1
        complete = sorted((trial for trial in trials if trial["state"] == "COMPLETE"), key=lambda t: -float(t["value"]))
        counts = ", ".join(f"{count} {state.lower()}" for state, count in sorted(states.items(), key=lambda s: -s[1]))
        lines += [f"Study `{path.parent.name}`: {len(trials)} trials ({counts}).", "",
                  "| trial | mean reward (last evaluation, greedy) | K | clip range | learning rate (initial) |",
                  "| --- | --- | --- | --- | --- |"]
        for rank, trial in enumerate(complete[:top]):
            name = trial["number"] + (" (best)" if rank == 0 else "")
            lines.append(f"| {name} | {float(trial['value']):.3f} | {trial['k_neighbors']} | "
                         f"{float(trial['clip_range']):.3f} | {float(trial['learning_rate']):.2e} |")
        lines.append("")
    return lines[:-1]


def runs_200k(folder: Path) -> list[str]:
    """The 200k first look (``evaluation_all.csv``): one row per run, both protocols, per-battle 95% intervals."""
    path = folder / "evaluation_all.csv"
    if not path.is_file():
        return []
    rows = read_rows(path)
    runs = sorted({row["label"] for row in rows}, key=_run_order)
    lines = ["| run | with respawn: mean reward [95% over battles] | hits / deaths per battle | K/D | "
             "without respawn: mean reward | win rate | battle length |", "| --- | --- | --- | --- | --- | --- | --- |"]
    for run in runs:
        fights = next(row for row in rows if row["label"] == run and row["respawn"] == "True")
        ends = next(row for row in rows if row["label"] == run and row["respawn"] == "False")

        def interval(row: dict[str, Any], column: str, digits: int) -> str:
            return (f"{number(float(row[column]), digits)} [{number(float(row[column + '_low']), digits)}, "
                    f"{number(float(row[column + '_high']), digits)}]")

        lines.append(f"| {_run_label(run)} | {interval(fights, 'mean_reward', 3)} | "
                     f"{float(fights['hits']):.1f} / {float(fights['expired']):.1f} | {float(fights['kd_ratio']):.2f} | "
                     f"{interval(ends, 'mean_reward', 3)} | {float(ends['win_rate']):.2f} | "
                     f"{float(ends['episode_length']):.0f} |")
    return lines


#: the 200k runs' groups: run name prefix -> label
GROUPS_200K = {"coolman": "CoolMAN (death rule, bfloat16 encoders)", "coolman_nodeath": "CoolMAN without the death rule",
               "coolman_fp32": "CoolMAN in float32 (death rule)", "ppo": "independent PPO", "dqn": "DQN", "dgn": "DGN"}


def _run_group(run: str) -> str:
    return run.rsplit("_s", 1)[0]


def _run_order(run: str) -> tuple[int, str]:
    group = _run_group(run)
    return (list(GROUPS_200K).index(group) if group in GROUPS_200K else len(GROUPS_200K), run)


def _run_label(run: str) -> str:
    group, seed = run.rsplit("_s", 1)
    return f"{GROUPS_200K.get(group, group)}, seed {seed}"


def groups_200k(folder: Path) -> list[str]:
    """The 200k first look over seeds: each group's mean reward, mean [t 95% over seeds] (seed values)."""
    path = folder / "evaluation_all.csv"
    if not path.is_file():
        return []
    rows = read_rows(path)
    groups: dict[str, dict[str, list[float]]] = {}
    for row in sorted(rows, key=lambda row: _run_order(row["label"])):
        groups.setdefault(_run_group(row["label"]), {}).setdefault(row["respawn"], []).append(float(row["mean_reward"]))
    lines = ["| group (seeds) | with respawn | without respawn |", "| --- | --- | --- |"]
    for group, protocols in groups.items():
        seeds = len(protocols["True"])
        lines.append(f"| {GROUPS_200K.get(group, group)} ({seeds}) | {cell(protocols['True'], 3)} | "
                     f"{cell(protocols['False'], 3)} |")
    return lines


def ladder_team(path: Path, team: str) -> list[str]:
    """One team's rows of a ladder evaluation CSV (``evaluate --ladder --csv``): per opponent, with 95% intervals."""
    if not path.is_file():
        return []
    rows = [row for row in read_rows(path) if row["label"] == team]
    if not rows:
        return []
    first = rows[0]
    lines = [f"`{team}` as the learner team, greedy, {first['n_episodes']} battles with respawn of "
             f"{first['max_cycles']} steps per opponent ({first['n_agents']} v {first['n_opponents']}); "
             "mean [95% interval over battles]:", "",
             "| opponent | hits per battle | deaths per battle | K/D | win rate | mean reward |",
             "| --- | --- | --- | --- | --- | --- |"]
    for row in rows:
        cells = []
        for column, digits in (("hits", 1), ("expired", 1), ("kd_ratio", 2), ("win_rate", 2), ("mean_reward", 3)):
            cells.append(f"{number(float(row[column]), digits)} [{number(float(row[column + '_low']), digits)}, "
                         f"{number(float(row[column + '_high']), digits)}]")
        lines.append(f"| {row['opponent']} | " + " | ".join(cells) + " |")
    return lines


#: MPE simple_spread's critic comparison (``benchmarks/bench_mpe_critic.py``): variant -> heading
MPE_VARIANTS = {"ppo": "SB3 PPO", "ippo": "CoolmanPPO as IPPO (`ippo`)", "local": "local critic",
                "heat-paper": "heat critic, t = 1", "heat": "heat critic, t = 0.05 (the default)"}
#: the diagnostics at N = 6: variant -> label
MPE_DIAGNOSTICS = {"ppo": "SB3 PPO", "local": "local critic", "heat-paper": "heat critic, t = 1",
                   "heat": "heat critic, t = 0.05 (the default)",
                   "ppo-normreward": "SB3 PPO, rewards scaled (`ppo-normreward`; advantages in scaled units)",
                   "ppo-relu": "SB3 PPO, ReLU networks (`ppo-relu`)",
                   "local-relu": "local critic, ReLU networks (`local-relu`)",
                   "heat-nomix": "heat head without mixing (`heat-nomix`)"}
#: the remedies screened at N = 6: variant -> what changes
MPE_REMEDIES = {"local-relu": "local critic, ReLU networks", "ippo-relu": "`ippo` with ReLU networks",
                "ppo-relu": "SB3 PPO, ReLU networks",
                "local-relu-deep": "local critic, ReLU, a third 64-unit critic layer",
                "heat-nomix": "heat head, no mixing (t = 0.001, fixed)",
                "heat-nomix-relu": "heat head, no mixing, ReLU networks", "heat-relu": "heat (t = 1), ReLU networks",
                "heat-tau1": "heat (t = 1), no soft target", "heat-gate": "heat (t = 1) with the own-value gate",
                "heat-gate-relu": "heat (t = 1) with the own-value gate, ReLU networks",
                "heat-tanh": "heat (t = 1), sigma = tanh", "heat-linear": "heat (t = 1), sigma = identity",
                "heat-linear-t0.05": "heat (t = 0.05), sigma = identity",
                "heat-linear-relu": "heat (t = 1), sigma = identity, ReLU networks",
                "heat-linear-relu-t0.05": "heat (t = 0.05), sigma = identity, ReLU networks",
                "heat-lambda1": "heat (t = 1), GAE lambda = 1",
                "heat-nobootstrap": "heat (t = 1), time limits terminal (no bootstrap)",
                "ppo-normreward": "SB3 PPO, rewards scaled (VecNormalize)",
                "ppo-normreward-lambda1": "SB3 PPO, rewards scaled, lambda = 1",
                "ppo-normreward-nobootstrap": "SB3 PPO, rewards scaled, time limits terminal"}


def _mpe_runs(folders: Iterable[Path]) -> dict[tuple[int, str], list[dict[str, Any]]]:
    """The runs of ``bench_mpe_critic.py`` result folders, per (N, variant), sorted by seed."""
    groups: dict[tuple[int, str], list[dict[str, Any]]] = {}
    for folder in folders:
        if (folder / "runs.csv").is_file():
            for row in read_rows(folder / "runs.csv"):
                groups.setdefault((int(row["n_agents"]), row["variant"]), []).append(row)
    return {key: sorted(rows, key=lambda row: int(row["seed"])) for key, rows in groups.items()}


def mpe_comparison(folder: Path) -> list[str]:
    """Score per N and variant, mean [t 95% over seeds], the random team's beside; the seeds, self-weight, wall time."""
    runs = _mpe_runs([folder])
    if not runs:
        return []

    randoms = json.loads((folder / "random.json").read_text()) if (folder / "random.json").is_file() else {}
    sizes = sorted({n for n, _ in runs})
    lines = ["| N | " + " | ".join(MPE_VARIANTS.values()) + " | random |", "| --- |" + " --- |" * (len(MPE_VARIANTS) + 1)]
    for n in sizes:
        cells = [cell(values_of(runs[(n, variant)], "score"), 2, seeds=False) if (n, variant) in runs else ""
                 for variant in MPE_VARIANTS]
        lines.append(f"| {n} | " + " | ".join(cells) + f" | {number(randoms[str(n)], 2) if str(n) in randoms else ''} |")
    lines += ["", "| N | variant | seeds | score per seed | heat kernel's self-weight | wall time per run (s, median) |",
              "| --- | --- | --- | --- | --- | --- |"]
    for n in sizes:
        for variant, label in MPE_VARIANTS.items():
            members = runs.get((n, variant))
            if not members:
                continue
            weights = [float(row["heat_self_weight"]) for row in members if row.get("heat_self_weight") not in (None, "")]
            weights = [weight for weight in weights if np.isfinite(weight)]
            lines.append(f"| {n} | {label} | {len(members)} | "
                         + ", ".join(number(value, 1) for value in values_of(members, "score"))
                         + f" | {number(np.mean(weights), 2) if weights else ''} | "
                         f"{number(np.median(values_of(members, 'wall_s')), 1)} |")
    return lines


def mpe_diagnostics(folders: list[Path], n_agents: int = 6) -> list[str]:
    """The last fifth of each run, means over seeds at ``n_agents``: score, explained variance, advantages, entropy."""
    runs = _mpe_runs(folders)
    if not runs:
        return []
    lines = ["| variant | seeds | score | explained variance | advantage std | entropy | eta^2 own / teammate action |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for variant, label in MPE_DIAGNOSTICS.items():
        members = runs.get((n_agents, variant))
        if not members:
            continue

        def mean(column: str, digits: int, members: list[dict[str, Any]] = members) -> str:
            return number(float(np.mean(values_of(members, column))), digits)

        lines.append(f"| {label} | {len(members)} | {mean('score', 2)} | {mean('explained_variance', 2)} | "
                     f"{mean('advantage_std', 2)} | {mean('entropy', 2)} | "
                     f"{mean('eta2_own_action', 3)} / {mean('eta2_teammate_action', 3)} |")
    lines += ["", f"Per run at N = {n_agents}, explained variance against score:", "",
              "| variant | seed | score | explained variance |", "| --- | --- | --- | --- |"]
    for variant in ("heat", "heat-nomix"):
        for row in runs.get((n_agents, variant), []):
            lines.append(f"| {MPE_DIAGNOSTICS[variant]} | {row['seed']} | {number(float(row['score']), 1)} | "
                         f"{number(float(row['explained_variance']), 2)} |")
    return lines


def mpe_remedies(folder: Path, n_agents: int = 6) -> list[str]:
    """The screened remedies at ``n_agents``: each variant's seeds, their mean and the critic's explained variance."""
    runs = _mpe_runs([folder])
    if not runs:
        return []
    lines = ["| variant | what changes | score per seed | mean | explained var. |", "| --- | --- | --- | --- | --- |"]
    for variant, change in MPE_REMEDIES.items():
        members = runs.get((n_agents, variant))
        if not members:
            continue
        scores = values_of(members, "score")
        seeds = " / ".join(number(value, 1) for value in scores) + (f" (seed {members[0]['seed']} only)"
                                                                     if len(members) == 1 else "")
        lines.append(f"| `{variant}` | {change} | {seeds} | {number(float(np.mean(scores)), 1)} | "
                     f"{number(float(np.mean(values_of(members, 'explained_variance'))), 2)} |")
    return lines


def critic_study(folder: Path) -> list[str]:
    """The critic study's tables (``python -m sb3_coolman.campaign.critic_study``): its ``summary.md`` without the title."""
    path = folder / "summary.md"
    if not path.is_file():
        return []
    lines = path.read_text().splitlines()
    return lines[2:] if lines and lines[0].startswith("# ") else lines
