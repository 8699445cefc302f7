"""
Table 4 of the CooLMAN paper in its own layout, from a campaign's evaluations (``runs.csv``, written by
``examples/campaign.py``), with the paper's figures beside ours; for docs/RESULTS.md.

    python scripts/results_campaign_tables.py                      # docs/results/campaign/paper/table4.md
    python scripts/results_campaign_tables.py --campaign-results docs/results/campaign/smoke

Every figure is a mean over the entry's finished seeds with Student's t 95% interval over seeds (none for one seed),
the seeds' own values after it. Hit and Expired are totals over the 50 test battles (the paper's counts), the other
rows per battle. Entries without a finished run are listed as pending.
"""

import argparse
import csv
import sys
from pathlib import Path
from typing import Any

import numpy as np

REPO_ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO_ROOT))

from sb3_coolman.evaluation import t_interval  # noqa: E402

#: Table 4's columns: campaign entry -> heading
COLUMNS = {"coolman": "CoolMAN (preset)", "coolman_tuned": "CoolMAN (tuned)", "dgn": "DGN", "dqn": "DQN",
           "ppo": "independent PPO"}
#: the paper's Table 4 (50 test episodes of 500 steps; no seeds, no intervals)
PAPER = {"coolman": dict(hits_total=412, expired_total=2, mean_reward=1.14),
         "dgn": dict(hits_total=289, expired_total=3, mean_reward=0.76),
         "dqn": dict(hits_total=4, expired_total=381, mean_reward=-0.015)}
PAPER_COLUMNS = {"coolman": "CooLMAN", "dgn": "DGN", "dqn": "DQN"}
#: rows: (label, column of runs.csv, digits, the range of the quantity, which cuts the intervals over seeds)
ROWS = [("Mean reward (paper's)", "mean_reward", 3, (-np.inf, np.inf)),
        ("Hit (total, 50 battles)", "hits_total", 0, (0, np.inf)),
        ("Expired (total, 50 battles)", "expired_total", 0, (0, np.inf)),
        ("K/D (hits / expired)", "kd_ratio", 2, (0, np.inf)), ("Win rate", "win_rate", 2, (0, 1)),
        ("Survivors at the end", "survivors", 2, (0, "n_agents")),
        ("Battle length (steps)", "episode_length", 0, (0, "max_cycles"))]


def read_rows(path: Path) -> list[dict[str, Any]]:
    with open(path, newline="") as file:
        return list(csv.DictReader(file))


def cell(values: list[float], digits: int, bounds: tuple[float, float]) -> str:
    """Mean [t 95% over seeds, cut to the quantity's range] (seed values), or the one value."""
    mean = float(np.mean(values))
    if len(values) == 1:
        return f"{mean:,.{digits}f} (1 seed)"
    low, high = np.clip(t_interval(values, 0.95), *bounds)
    seeds = ", ".join(f"{value:,.{digits}f}" for value in values)
    return f"{mean:,.{digits}f} [{low:,.{digits}f}, {high:,.{digits}f}] ({seeds})"


def table(rows: list[dict[str, Any]], respawn: bool) -> list[str]:
    by_entry: dict[str, list[dict[str, Any]]] = {}
    for row in rows:
        if row["respawn"] == str(respawn):
            by_entry.setdefault(row["entry"], []).append(row)
    entries = [entry for entry in COLUMNS if entry in by_entry]
    pending = [COLUMNS[entry] for entry in COLUMNS if entry not in by_entry]
    lines = ["| Stats | " + " | ".join(f"{COLUMNS[e]}, {len(by_entry[e])} seed(s)" for e in entries) + " |",
             "| --- |" + " --- |" * len(entries)]
    for label, column, digits, bounds in ROWS:
        cells = []
        for entry in entries:
            members = sorted(by_entry[entry], key=lambda row: int(row["seed"]))
            # a bound named by a column (the team size, the battle length) is read from the runs' rows
            limits = tuple(max(float(row.get(bound, np.inf)) for row in members) if isinstance(bound, str) else bound
                           for bound in bounds)
            cells.append(cell([float(row[column]) for row in members], digits, limits))
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    seeds = {e: " ".join(str(seed) for seed in sorted(int(row["seed"]) for row in by_entry[e])) for e in entries}
    lines.append("| Seeds | " + " | ".join(seeds[e] for e in entries) + " |")
    if pending:
        lines += ["", f"Not finished yet: {', '.join(pending)}."]
    return lines


def paper_table() -> list[str]:
    lines = ["| Stats | " + " | ".join(PAPER_COLUMNS[entry] for entry in PAPER) + " |", "| --- |" + " --- |" * len(PAPER)]
    for label, column, _, _ in ROWS[:3]:
        lines.append(f"| {label} | " + " | ".join(f"{PAPER[entry][column]:,}" for entry in PAPER) + " |")
    return lines


def main(argv: list[str] = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--campaign-results", default=str(REPO_ROOT / "docs" / "results" / "campaign" / "paper"))
    parser.add_argument("--output", default=None, help="default: <campaign results>/table4.md")
    args = parser.parse_args(argv)
    folder = Path(args.campaign_results)
    if not (folder / "runs.csv").is_file():
        print(f"{folder / 'runs.csv'} does not exist: no run of the campaign has been evaluated yet.")
        return 1
    rows = read_rows(folder / "runs.csv")
    lines = ["# Table 4, measured", "",
             f"From `{(folder / 'runs.csv').relative_to(REPO_ROOT) if folder.is_relative_to(REPO_ROOT) else folder}` "
             "(`python scripts/results_campaign_tables.py`): each final model, greedy, 50 test battles per protocol "
             "against the DQN team; mean [Student's t 95% over seeds] (the seeds' values).", "",
             "## With respawn (every battle lasts 500 steps; the protocol the paper's counts imply)", "",
             *table(rows, True), "", "## Without respawn (a battle ends when a team is wiped out)", "",
             *table(rows, False), "", "## The paper's Table 4 (one run each, 50 test episodes)", "", *paper_table(), ""]
    output = Path(args.output) if args.output else folder / "table4.md"
    output.write_text("\n".join(lines))
    print(f"Wrote {output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
