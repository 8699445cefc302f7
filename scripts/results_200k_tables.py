"""
Tables of the 200k comparison (scripts/results_200k.sh) for docs/RESULTS.md: Table 4 under both protocols, the
death ablation and the precision check, from each run's evaluation.csv; the combined CSV and the runs' small outputs
(config, monitor CSV, evaluations, wall time) are copied into docs/results/200k/.

    python scripts/results_200k_tables.py [--runs ~/coolman_runs/200k] [--out docs/results/200k]
"""

import argparse
import csv
import math
import shutil
from pathlib import Path
from typing import Any, Optional

import numpy as np
from scipy import stats

from sb3_coolman.zoo.runs import SETTINGS_FILES, run_settings_folder

#: (label in the tables, run names) of every group, in the order of the tables
GROUPS = {
    "CoolMAN": ["coolman_s0", "coolman_s1"],
    "CoolMAN, deaths do not end returns": ["coolman_nodeath_s0", "coolman_nodeath_s1"],
    "CoolMAN, float32": ["coolman_fp32_s0", "coolman_fp32_s1"],
    "independent PPO": ["ppo_s0", "ppo_s1"],
    "DQN": ["dqn_s0", "dqn_s1"],
    "DGN": ["dgn_s0", "dgn_s1"],
}
ROWS = (
    ("mean_reward", "Mean reward (paper, over 8 x 500 per battle)", 3),
    ("hits_total", "Hit (total, 50 battles)", 0),
    ("expired_total", "Expired (total, 50 battles)", 0),
    ("hits", "Hit per battle", 2),
    ("expired", "Expired per battle", 2),
    ("survivors", "Survivors at the end", 2),
    ("kd_ratio", "Kill/death ratio", 2),
    ("win_rate", "Win rate", 2),
    ("episode_length", "Battle length", 1),
    ("mean_reward_per_live_agent_step", "Reward per live agent-step (secondary)", 3),
)


def read_rows(runs: Path) -> dict[tuple[str, bool], dict[str, Any]]:
    """``(run name, respawn) -> row`` of every evaluation.csv."""
    rows = {}
    for path in sorted(runs.glob("*/evaluation.csv")):
        with open(path) as file:
            for row in csv.DictReader(file):
                rows[(path.parent.name, row["respawn"] == "True")] = row
    return rows


def cell(row: Optional[dict[str, Any]], key: str, digits: int) -> str:
    if row is None:
        return "-"
    value = float(row[key])
    if key.endswith("_total"):
        return f"{value:.0f}"
    low, high = row.get(f"{key}_low"), row.get(f"{key}_high")
    text = "inf" if math.isinf(value) else f"{value:.{digits}f}"
    if low in (None, "") or math.isnan(float(low)):
        return text
    return f"{text} [{float(low):.{digits}f}, {float(high):.{digits}f}]"


def table(rows: dict, names: list[str], respawn: bool) -> str:
    lines = ["| Stats (mean [95% CI over 50 battles]) | " + " | ".join(names) + " |", "|" + " --- |" * (len(names) + 1)]
    for key, label, digits in ROWS:
        lines.append(f"| {label} | " + " | ".join(cell(rows.get((name, respawn)), key, digits) for name in names) + " |")
    return "\n".join(lines)


def over_seeds(rows: dict, names: list[str], respawn: bool) -> str:
    values = [float(rows[(name, respawn)]["mean_reward"]) for name in names if (name, respawn) in rows]
    if len(values) < 2:
        return f"{values[0]:.3f} (1 seed)" if values else "-"
    mean = float(np.mean(values))
    low, high = stats.t.interval(0.95, len(values) - 1, loc=mean, scale=stats.sem(values))
    return f"{mean:.3f} [{low:.3f}, {high:.3f}] ({len(values)} seeds)"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", default=str(Path.home() / "coolman_runs" / "200k"))
    parser.add_argument("--out", default=str(Path(__file__).resolve().parents[1] / "docs" / "results" / "200k"))
    args = parser.parse_args()
    runs, out = Path(args.runs).expanduser(), Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = read_rows(runs)
    names = sorted({name for name, _ in rows})
    # the small outputs of every run (never the models)
    for name in names:
        for source in (runs / name).glob("*/battle-8v8_*"):
            target = out / name
            target.mkdir(parents=True, exist_ok=True)
            for small in ("monitor.csv", "evaluations.npz"):
                if (source / small).is_file():
                    shutil.copy2(source / small, target / small)
            for small in SETTINGS_FILES:  # in <run>/battle-8v8/, or at the top of older runs
                if (run_settings_folder(source) / small).is_file():
                    shutil.copy2(run_settings_folder(source) / small, target / small)
        for small in ("evaluation.csv", "wall_seconds"):
            if (runs / name / small).is_file():
                shutil.copy2(runs / name / small, out / name / small)
    with open(out / "evaluation_all.csv", "w", newline="") as file:
        fields = list(next(iter(rows.values())).keys()) if rows else []
        writer = csv.DictWriter(file, fieldnames=fields)
        writer.writeheader()
        for key in sorted(rows):
            writer.writerow(rows[key])
    seed0 = [name for name in ("coolman_s0", "dgn_s0", "dqn_s0", "ppo_s0") if any(n == name for n, _ in rows)]
    print("## Table 4, seed 0, with respawn\n")
    print(table(rows, seed0, True))
    print("\n## Table 4, seed 0, without respawn\n")
    print(table(rows, seed0, False))
    print("\n## Mean reward over seeds (mean [95% t interval over seeds])\n")
    print("| group | with respawn | without respawn |\n| --- | --- | --- |")
    for label, group in GROUPS.items():
        print(f"| {label} | {over_seeds(rows, group, True)} | {over_seeds(rows, group, False)} |")
    print("\n## Every run\n")
    for respawn in (True, False):
        print(f"\n### {'with' if respawn else 'without'} respawn\n")
        print(table(rows, names, respawn))
    for name in names:
        wall = runs / name / "wall_seconds"
        if wall.is_file():
            print(f"- {name}: trained in {wall.read_text().strip()} s")


if __name__ == "__main__":
    main()
