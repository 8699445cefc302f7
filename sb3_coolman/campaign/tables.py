"""
The tables of measured numbers in the README and the docs, written from the committed results, with the paper's
figures beside ours.

    python -m sb3_coolman.campaign.tables                  # <campaign results>/table4.md and table1.md
    python -m sb3_coolman.campaign.tables --docs docs/RESULTS.md --readme README.md   # and those documents' blocks
    python -m sb3_coolman.campaign.tables --all            # every generated block of the project's documents
    python -m sb3_coolman.campaign.tables --all --check    # writes nothing; exit 1, naming each block that differs
    python -m sb3_coolman.campaign.tables --campaign-results docs/results/campaign/smoke

A generated block of a document lies between ``<!-- name -->`` (or ``<!-- name: a note -->``) and
``<!-- /name -->``; the text around it is the document's own. ``--all`` refreshes, under ``--root`` (default: the
working directory), the blocks of :data:`PROJECT_BLOCKS`: README.md's results table, docs/RESULTS.md's Table 4,
comparisons, Table 1 and tuning trials, docs/results/200k.md's tables, docs/OPPONENT.md's ladder table and
docs/results/mpe_critic.md's tables (from ``benchmarks/results/mpe_critic*``) and docs/results/critics.md's (from the
critic study's ``docs/results/critics/summary.md``).

Table 4: every figure is a mean over the entry's finished seeds with Student's t 95% interval over seeds
(:func:`sb3_coolman.evaluation.t_interval`, not cut to the quantity's range, as the campaign's ``summary.md``; none
for one seed), the seeds' own values after it. Hits and deaths are per battle, as in ``summary.md``; the paper's
Table 4 gives totals over its 50 test episodes and is shown in its own units. Entries without a finished run are
listed as pending.

Table 1: one row per deployed model (``scale`` entries of the campaign), one column per team size: the mean reward
with its per-battle 95% interval, the map, and the critic's explained variance on that team; the paper's Table 1
after it.
"""

import argparse
import sys
from collections.abc import Iterable
from pathlib import Path
from typing import Any, Callable, Optional

import numpy as np

from sb3_coolman.campaign.study_tables import (
    critic_study,
    groups_200k,
    ladder_team,
    mpe_comparison,
    mpe_diagnostics,
    mpe_remedies,
    runs_200k,
    tuning_trials,
)
from sb3_coolman.campaign.table_cells import by_entry, cell, number, p_value, read_rows, shown_path, values_of, welch
from sb3_coolman.common.files import write_text_atomically
from sb3_coolman.zoo.cli import run_cli

#: Table 4's columns: campaign entry -> heading
COLUMNS = {"coolman": "CoolMAN (preset)", "coolman_tuned": "CoolMAN (tuned)", "dgn": "DGN", "dqn": "DQN",
           "ppo": "independent PPO"}
#: the same comparison without the death rule (``death_ends_return: false``: a death does not end the unit's return)
NODEATH_COLUMNS = {"coolman_nodeath": "CoolMAN (preset)", "dgn_nodeath": "DGN", "dqn_nodeath": "DQN",
                   "ppo_nodeath": "independent PPO"}
#: the paper's Table 4 (50 test episodes of 500 steps; no seeds, no intervals)
PAPER = {"coolman": dict(hits_total=412, expired_total=2, mean_reward=1.14),
         "dgn": dict(hits_total=289, expired_total=3, mean_reward=0.76),
         "dqn": dict(hits_total=4, expired_total=381, mean_reward=-0.015)}
PAPER_COLUMNS = {"coolman": "CooLMAN", "dgn": "DGN", "dqn": "DQN"}
#: the paper's rows in its own units (totals over its 50 test episodes)
PAPER_ROWS = [("Mean reward (paper's)", "mean_reward"), ("Hit (total, 50 episodes)", "hits_total"),
              ("Expired (total, 50 episodes)", "expired_total")]
#: which of our entries are trained as the paper reads respawn (a death does not end the unit's return), and the
#: paper's entry beside them
PAPER_BESIDE = {"coolman_nodeath": "coolman", "dgn_nodeath": "dgn", "dqn_nodeath": "dqn"}
#: rows: (label, column of runs.csv, digits)
ROWS = [("Mean reward (paper's)", "mean_reward", 3), ("Hits per battle", "hits", 1), ("Deaths per battle", "expired", 1),
        ("K/D (hits / deaths)", "kd_ratio", 2), ("Win rate", "win_rate", 2), ("Survivors at the end", "survivors", 2),
        ("Battle length (steps)", "episode_length", 0)]
#: the docs' Table 4: (entry, label) per group of rows, in order (entries of the campaign not named here follow)
DOC_TABLE4 = [("**A death ends the unit's return** (the death rule)",
               [("coolman", "CoolMAN (preset, K = 2)"), ("coolman_tuned", "CoolMAN (tuned preset)"),
                ("ppo", "independent PPO"), ("dqn", "DQN"), ("dgn", "DGN"), ("coolman_k3", "CoolMAN, K = 3"),
                ("coolman_k4", "CoolMAN, K = 4"), ("coolman_14v14_k4", "CoolMAN 14 v 14, K = 4 (on 14 v 14)")]),
              ("**A death does not end it** (the paper's reading of respawn)",
               [("coolman_nodeath", "CoolMAN (preset, K = 2)"), ("ppo_nodeath", "independent PPO"),
                ("dqn_nodeath", "DQN"), ("dgn_nodeath", "DGN")])]
#: Welch's t-tests of the docs' comparisons block: pairs of entries, compared on their seeds' mean rewards
COMPARISONS = [("coolman_nodeath", "ppo_nodeath"), ("coolman_nodeath", "dqn_nodeath"), ("coolman_nodeath", "dgn_nodeath"),
               ("ppo_nodeath", "dgn_nodeath"), ("dqn_nodeath", "dgn_nodeath"), ("coolman", "ppo"), ("coolman", "dqn"),
               ("coolman", "dgn"), ("dqn", "dgn"), ("coolman", "coolman_tuned"), ("coolman", "coolman_k3"),
               ("coolman", "coolman_k4"), ("coolman", "coolman_nodeath")]
#: one-way ANOVA of the comparisons block: Figure 3b's entries (K = 2, 3, 4)
ANOVA = ("coolman", "coolman_k3", "coolman_k4")


def table(rows: list[dict[str, Any]], respawn: bool, columns: dict[str, str] = COLUMNS) -> list[str]:
    """Table 4 of the entries ``columns`` (entry -> heading) under one protocol."""
    groups = by_entry(rows, respawn)
    entries = [entry for entry in columns if entry in groups]
    pending = [columns[entry] for entry in columns if entry not in groups]
    if not entries:
        return [f"No run finished yet ({', '.join(pending)})."]
    lines = ["| Stats | " + " | ".join(f"{columns[e]}, {len(groups[e])} seed(s)" for e in entries) + " |",
             "| --- |" + " --- |" * len(entries)]
    for label, column, digits in ROWS:
        lines.append(f"| {label} | " + " | ".join(cell(values_of(groups[e], column), digits) for e in entries) + " |")
    seeds = {e: " ".join(row["seed"] for row in groups[e]) for e in entries}
    lines.append("| Seeds | " + " | ".join(seeds[e] for e in entries) + " |")
    if pending:
        lines += ["", f"Not finished yet: {', '.join(pending)}."]
    return lines


def paper_table() -> list[str]:
    lines = ["| Stats | " + " | ".join(PAPER_COLUMNS[entry] for entry in PAPER) + " |", "| --- |" + " --- |" * len(PAPER)]
    for label, column in PAPER_ROWS:
        lines.append(f"| {label} | " + " | ".join(f"{PAPER[entry][column]:,}" for entry in PAPER) + " |")
    return lines


def paper_sentence() -> str:
    counts = ", ".join(f"{PAPER_COLUMNS[entry]} {PAPER[entry]['hits_total']} and {PAPER[entry]['expired_total']}"
                       for entry in PAPER)
    return f"The paper's hits and deaths in its 50 test episodes (totals, one run each): {counts}."


def doc_table4(rows: list[dict[str, Any]]) -> list[str]:
    """
    The docs' Table 4: one row per entry (grouped by the death rule), both protocols side by side, the paper's mean
    reward beside the entries trained as it reads respawn.
    """
    with_respawn, without = by_entry(rows, True), by_entry(rows, False)
    if not with_respawn:
        return []
    groups = [(title, [(entry, label) for entry, label in members if entry in with_respawn])
              for title, members in DOC_TABLE4]
    named = {entry for _, members in DOC_TABLE4 for entry, _ in members}
    others = [(entry, members[0].get("entry_label") or entry) for entry, members in with_respawn.items()
              if entry not in named]
    if others:
        groups.append(("Other entries", others))
    lines = ["| entry | seeds | mean reward, with respawn [95% over seeds] (each seed) | hits / deaths per battle | "
             "K/D | without respawn: mean reward | win rate | the paper |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for title, members in groups:
        if not members:
            continue
        lines.append(f"| {title} | | | | | | | |")
        for entry, label in members:
            fights = with_respawn[entry]
            ends = without.get(entry, [])
            hits = np.mean(values_of(fights, "hits"))
            deaths = np.mean(values_of(fights, "expired"))
            paper = PAPER[PAPER_BESIDE[entry]]["mean_reward"] if entry in PAPER_BESIDE else ""
            cells = [label, str(len(fights)), cell(values_of(fights, "mean_reward"), 3),
                     f"{number(hits, 1)} / {number(deaths, 1)}", number(np.mean(values_of(fights, "kd_ratio")), 2),
                     cell(values_of(ends, "mean_reward"), 3, seeds=False) if ends else "",
                     number(np.mean(values_of(ends, "win_rate")), 2) if ends else "", str(paper)]
            lines.append("| " + " | ".join(cells) + " |")
    return [*lines, "", paper_sentence()]


def comparisons(rows: list[dict[str, Any]]) -> list[str]:
    """Welch's t-tests of :data:`COMPARISONS` over the seeds' mean rewards, both protocols, and Figure 3b's ANOVA."""
    from scipy import stats

    protocols = {True: by_entry(rows, True), False: by_entry(rows, False)}
    labels = dict(item for _, members in DOC_TABLE4 for item in members)
    lines = ["| comparison (seeds) | with respawn: mean rewards | Welch's p | without respawn: mean rewards | Welch's p |",
             "| --- | --- | --- | --- | --- |"]
    for first, second in COMPARISONS:
        if first not in protocols[True] or second not in protocols[True]:
            continue
        cells = []
        for respawn in (True, False):
            a, b = (values_of(protocols[respawn].get(entry, []), "mean_reward") for entry in (first, second))
            p = welch(a, b)
            cells += [f"{number(np.mean(a), 3)} / {number(np.mean(b), 3)}" if a and b else "",
                      p_value(p) if np.isfinite(p) else ""]
        rules = [("no death rule" if entry.endswith("_nodeath") else "death rule") for entry in (first, second)]
        names = [f"{labels.get(entry, entry)} ({len(protocols[True][entry])})" for entry in (first, second)]
        if rules[0] == rules[1]:
            name = f"{rules[0]}: {names[0]} against {names[1]}"
        else:
            name = f"{names[0]}, {rules[0]}, against {names[1]}, {rules[1]}"
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    if all(entry in protocols[True] for entry in ANOVA):
        groups = [values_of(protocols[True][entry], "mean_reward") for entry in ANOVA]
        result = stats.f_oneway(*groups)
        names = ", ".join(labels.get(entry, entry) for entry in ANOVA)
        runs = sum(len(group) for group in groups)
        lines += ["", f"One-way ANOVA over the runs' mean rewards with respawn of {names} ({runs} runs): "
                      f"F = {result.statistic:.2f}, p = {p_value(result.pvalue)}."]
    return lines


#: the paper's Table 1: trained on (agents, map, K at test) -> mean reward per test team size (None: did not fit)
PAPER_TABLE1_SIZES = (8, 14, 20, 50, 100)
PAPER_TABLE1 = [("8 agents (N = 2)", 12, 2, (1.21, 1.03, 1.10, None, None)),
                ("", "", 3, (1.08, 1.06, 1.12, None, None)),
                ("", "", 4, (1.07, 1.08, 1.14, None, None)),
                ("14 agents (N = 4)", 21, 2, (None, 0.95, 0.90, 0.83, 0.74)),
                ("", "", 3, (None, 0.93, 0.87, 0.82, 0.73)),
                ("", "", 4, (None, 0.95, 0.84, 0.80, 0.74))]


def scale_cell(row: dict[str, Any], full: bool = True) -> str:
    """
    Mean reward [per-battle 95%] (map, critic EV) of one deployment (``full``), or the mean reward alone; ``-`` where
    the team did not fit.
    """
    if not row["map_size"]:
        return "-"
    if not full:
        return number(float(row["mean_reward"]), 3)
    text = (f"{number(float(row['mean_reward']), 3)} [{number(float(row['mean_reward_low']), 3)}, "
            f"{number(float(row['mean_reward_high']), 3)}] (map {row['map_size']}")
    explained_variance = float(row["explained_variance"]) if row.get("explained_variance") not in (None, "") else np.nan
    return text + (f", EV {explained_variance:.2f})" if np.isfinite(explained_variance) else ")")


def paper_table1() -> list[str]:
    lines = ["The paper's Table 1 (mean reward; its N is the neighbourhood size; - where the team did not fit the "
             "training map):", "",
             "| Trained on | Map | N | " + " | ".join(f"{size} agents" for size in PAPER_TABLE1_SIZES) + " |",
             "| --- | --- | --- |" + " --- |" * len(PAPER_TABLE1_SIZES)]
    for trained, map_size, neighbours, values in PAPER_TABLE1:
        cells = ["-" if value is None else f"{value:.2f}" for value in values]
        lines.append(f"| {trained} | {map_size} | {neighbours} | " + " | ".join(cells) + " |")
    return lines


def scale_rows(folder: Path) -> list[dict[str, Any]]:
    """Every deployment row of the campaign's ``scale_*.csv`` files, with its job (the scale entry's name)."""
    return [dict(row, job=path.stem[len("scale_"):]) for path in sorted(folder.glob("scale_*.csv")) for row in read_rows(path)]


def table1(folder: Path, full: bool = True) -> list[str]:
    """
    Our Table 1 from the campaign's ``scale_*.csv`` files (empty when there is none), then the paper's; ``full``:
    each cell with its interval, map and explained variance, else the mean reward alone and the map rule per row.
    """
    rows = scale_rows(folder)
    if not rows:
        return []
    sizes = sorted({int(row["team_size"]) for row in rows})
    models = sorted(dict.fromkeys((row["job"], row["label"]) for row in rows),
                    key=lambda model: (int(next(r for r in rows if (r["job"], r["label"]) == model)["trained_agents"]),
                                       model[0]))
    lines = ["| Model (campaign entry) | Trained on | " + ("" if full else "Maps | ")
             + " | ".join(f"{size} agents" for size in sizes) + " |",
             "| --- | --- |" + ("" if full else " --- |") + " --- |" * len(sizes)]
    for job, label in models:
        members = {int(row["team_size"]): row for row in rows if row["job"] == job and row["label"] == label}
        first = next(iter(members.values()))
        protocol = "with respawn" if first["respawn"] == "True" else "without respawn"
        agents = first["trained_agents"]
        trained = f"{agents} v {agents}, map {first['trained_map_size']}" + (
            f", K = {first['k_neighbors']}" if first["k_neighbors"] not in ("", "None") else ""
        )
        cells = [scale_cell(members[size], full) if size in members else "" for size in sizes]
        if full:
            model = f"{label} (`{job}`, {protocol}, {first['n_episodes']} battles)"
            lines.append(f"| {model} | {trained} | " + " | ".join(cells) + " |")
        else:
            maps = "the training map" if job.endswith("_fixed_map") else "grow with the team"
            lines.append(f"| {label} (`{job}`) | {trained} | {maps} | " + " | ".join(cells) + " |")
    return [*lines, "", *paper_table1()]


def readme_table(folder: Path) -> list[str]:
    """
    The README's short table: each entry's mean reward over seeds under both protocols, from ``summary.csv``, the
    paper's beside the entries trained as it reads respawn.
    """
    if not (folder / "summary.csv").is_file():
        return []
    cells: dict[str, dict[str, str]] = {}
    labels, seeds = {}, {}
    for row in read_rows(folder / "summary.csv"):
        if row["metric"] != "mean_reward":
            continue
        values = [float(value) for value in row["values"].split()]
        labels[row["entry"]], seeds[row["entry"]] = row["label"], row["seeds"]
        cells.setdefault(row["entry"], {})[row["respawn"]] = cell(values, 3, seeds=False)
    lines = ["| entry | seeds | with respawn | without respawn | the paper |", "| --- | --- | --- | --- | --- |"]
    for entry in cells:
        protocols = cells[entry]
        paper = PAPER[PAPER_BESIDE[entry]]["mean_reward"] if entry in PAPER_BESIDE else ""
        lines.append(f"| {labels[entry]} | {seeds[entry]} | {protocols.get('True', '')} | {protocols.get('False', '')} "
                     f"| {paper} |")
    return lines


def table4_document(rows: list[dict[str, Any]], shown: Path) -> list[str]:
    """``table4.md``: Table 4 under both protocols, both rules, the paper's after it; ``shown``: the results folder
    as the text names it."""
    lines = ["# Table 4, measured", "",
             f"From `{shown / 'runs.csv'}` "
             "(`python -m sb3_coolman.campaign.tables`): each final model, greedy, 50 test battles per protocol "
             "against the DQN team; mean [Student's t 95% over seeds, not cut to the quantity's range] (the seeds' "
             "values). Hits and deaths are per battle.", "",
             "## With respawn (every battle lasts 500 steps; the protocol the paper's counts imply)", "",
             *table(rows, True), "", "## Without respawn (a battle ends when a team is wiped out)", "",
             *table(rows, False), "", "## The paper's Table 4 (one run each, 50 test episodes, totals)", "",
             *paper_table(), ""]
    if any(row["entry"] in NODEATH_COLUMNS for row in rows):
        lines += ["## Without the death rule (`death_ends_return: false`), with respawn", "",
                  *table(rows, True, NODEATH_COLUMNS), "",
                  "## Without the death rule, without respawn", "", *table(rows, False, NODEATH_COLUMNS), ""]
    return lines


def table1_document(shown: Path, scale_lines: list[str]) -> list[str]:
    return ["# Table 1, measured", "",
            f"From `{shown}/scale_*.csv` (`python -m sb3_coolman.campaign.tables`; "
            "`sb3_coolman.scale` through the campaign's `scale` entries): each model's "
            "decentralised actor, greedy, against the DQN team, on maps that keep the "
            "training density of units (entries `*_fixed_map`: on the training map, "
            "'-' where the team does not fit it); mean reward [per-battle 95%] (map, "
            "the critic's explained variance on that team).", "", *scale_lines, ""]


#: the project's generated blocks (``--all``): (document under --root, block, what writes it from the root)
PROJECT_BLOCKS: list[tuple[str, str, Callable[[Path], list[str]]]] = [
    ("README.md", "campaign table", lambda root: readme_table(root / "docs/results/campaign/paper")),
    ("docs/RESULTS.md", "table4", lambda root: doc_table4(_runs(root / "docs/results/campaign/paper"))),
    ("docs/RESULTS.md", "comparisons", lambda root: comparisons(_runs(root / "docs/results/campaign/paper"))),
    ("docs/RESULTS.md", "table1", lambda root: table1(root / "docs/results/campaign/paper", full=False)),
    ("docs/RESULTS.md", "tuning", lambda root: tuning_trials(root / "docs/results/campaign/paper")),
    ("docs/results/200k.md", "200k runs", lambda root: runs_200k(root / "docs/results/200k")),
    ("docs/results/200k.md", "200k groups", lambda root: groups_200k(root / "docs/results/200k")),
    ("docs/OPPONENT.md", "dqn ladder",
     lambda root: ladder_team(root / "docs/results/ladder/shipped_v1.csv", "dqn-battle-8v8")),
    ("docs/results/mpe_critic.md", "mpe comparison", lambda root: mpe_comparison(root / "benchmarks/results/mpe_critic")),
    ("docs/results/mpe_critic.md", "mpe diagnostics",
     lambda root: mpe_diagnostics([root / "benchmarks/results/mpe_critic",
                                   root / "benchmarks/results/mpe_critic_diagnostics"])),
    ("docs/results/mpe_critic.md", "mpe remedies", lambda root: mpe_remedies(root / "benchmarks/results/mpe_critic_screen")),
    ("docs/results/critics.md", "critic study", lambda root: critic_study(root / "docs/results/critics")),
]


def _runs(folder: Path) -> list[dict[str, Any]]:
    return read_rows(folder / "runs.csv") if (folder / "runs.csv").is_file() else []


def find_block(text: str, name: str) -> Optional[tuple[int, int]]:
    """:return: (end of the opening marker, start of the closing one) of the block ``name``, ``None`` without it."""
    # the opening marker is "<!-- name -->" or "<!-- name: a note -->" (not "<!-- name2 ...")
    starts = [index for index in (text.find(f"<!-- {name} -->"), text.find(f"<!-- {name}:")) if index >= 0]
    if not starts:
        return None
    opening_end = text.index("-->", min(starts)) + len("-->")
    end = text.find(f"<!-- /{name} -->", opening_end)
    return None if end < 0 else (opening_end, end)


def with_block(text: str, name: str, body: list[str]) -> Optional[str]:
    """:return: ``text`` with the block ``name`` holding ``body``, ``None`` when ``text`` has no such block."""
    where = find_block(text, name)
    if where is None:
        return None
    return text[:where[0]] + "\n" + "\n".join(body).strip("\n") + "\n" + text[where[1]:]


def refresh_block(document: Path, name: str, body: list[str]) -> bool:
    """
    Replace what lies between ``<!-- name ... -->`` and ``<!-- /name -->`` in ``document`` with ``body``.

    :return: whether the document has the block (it is left as it is when not).
    """
    text = with_block(document.read_text(), name, body)
    if text is None:
        return False
    if text != document.read_text():
        write_text_atomically(document, text)
    return True


class Outputs:
    """What one call writes (or, with ``check``, compares): whole files and documents' blocks."""

    def __init__(self, check: bool) -> None:
        self.check = check
        self.differing: list[str] = []
        self.status = 0

    def file(self, path: Path, lines: list[str]) -> None:
        text = "\n".join(lines)
        if self.check:
            if not path.is_file() or path.read_text() != text:
                self.differing.append(f"{path}")
        else:
            write_text_atomically(path, text)
            print(f"Wrote {path}")

    def blocks(self, document: Path, items: Iterable[tuple[str, list[str], bool]]) -> None:
        """``items``: (block, body, required); a required block the document lacks is an error."""
        original = text = document.read_text()
        for name, body, required in items:
            if not body:
                where = find_block(text, name)
                if self.check and where and text[where[0]:where[1]].strip():
                    self.differing.append(f"{document} <!-- {name} --> (the results it is written from are missing)")
                elif not self.check:
                    print(f"{document}: the {name} block is left as it is (nothing to put there yet)")
                continue
            refreshed = with_block(text, name, body)
            if refreshed is None:
                if required:
                    print(f"{document} has no <!-- {name} --> ... <!-- /{name} --> block: not refreshed")
                    self.status = 1
                continue
            if refreshed != text and self.check:
                self.differing.append(f"{document} <!-- {name} -->")
            elif not self.check:
                print(f"Refreshed the {name} block of {document}")
            text = refreshed
        if text != original and not self.check:
            write_text_atomically(document, text)


def main(argv: list[str] = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--campaign-results", default=None,
                        help="default: docs/results/campaign/paper (under --root with --all)")
    parser.add_argument("--output", default=None, help="default: <campaign results>/table4.md")
    parser.add_argument("--docs", default=None,
                        help="also refresh the <!-- table4 -->, <!-- table1 --> (and, where the file has them, "
                             "<!-- comparisons --> and <!-- tuning -->) blocks of this file (docs/RESULTS.md)")
    parser.add_argument("--readme", default=None,
                        help="also refresh the <!-- campaign table --> block of this file (README.md)")
    parser.add_argument("--all", action="store_true",
                        help="every generated block of the project's documents under --root (and the campaign's tables)")
    parser.add_argument("--root", default=".", help="with --all: the repository's root (default: the working directory)")
    parser.add_argument("--check", action="store_true",
                        help="write nothing; exit 1 and name each file or block that differs from what would be written")
    args = parser.parse_args(argv)
    root = Path(args.root)
    if args.all:
        if args.docs or args.readme or args.campaign_results or args.output:
            parser.error("--all names its own documents and results: leave out --docs, --readme, --campaign-results "
                         "and --output")
        missing = sorted({document for document, _, _ in PROJECT_BLOCKS if not (root / document).is_file()})
        if missing:
            parser.error(f"{', '.join(missing)} not found under --root {root} (run from the repository's root)")
    for document in (args.docs, args.readme):
        if document and not Path(document).is_file():
            parser.error(f"{document} does not exist (--docs / --readme name a markdown file with the blocks to refresh)")
    folder = root / "docs" / "results" / "campaign" / "paper" if args.all else Path(
        args.campaign_results or Path("docs") / "results" / "campaign" / "paper")
    if not (folder / "runs.csv").is_file():
        print(f"{folder / 'runs.csv'} does not exist: no run of the campaign has been evaluated yet.")
        return 1
    rows = read_rows(folder / "runs.csv")
    outputs = Outputs(args.check)
    output = Path(args.output) if args.output else folder / "table4.md"
    # the results folder as the tables name it: relative to the root (--all) or to the working directory
    shown = folder.relative_to(root) if args.all else shown_path(folder)
    outputs.file(output, table4_document(rows, shown))
    scale_lines = table1(folder)
    if scale_lines:
        outputs.file(output.with_name("table1.md"), table1_document(shown, scale_lines))
    if args.docs:
        outputs.blocks(Path(args.docs), [("table4", doc_table4(rows), True), ("table1", table1(folder, full=False), True),
                                         ("comparisons", comparisons(rows), False), ("tuning", tuning_trials(folder), False)])
    if args.readme:
        outputs.blocks(Path(args.readme), [("campaign table", readme_table(folder), True)])
    if args.all:
        documents: dict[str, list[tuple[str, list[str], bool]]] = {}
        for document, name, write in PROJECT_BLOCKS:
            documents.setdefault(document, []).append((name, write(root), True))
        for document, items in documents.items():
            outputs.blocks(root / document, items)
    if outputs.differing:
        for name in outputs.differing:
            print(f"differs from what `python -m sb3_coolman.campaign.tables` would write (run it without --check): {name}")
        return 1
    if args.check and not outputs.status:
        print("Every generated table is up to date.")
    return outputs.status


def cli(argv: Optional[list[str]] = None) -> int:
    """Run :func:`main`, turning bad-input errors into one clear line and exit status 2."""
    status = {"code": 0}

    def run(arguments: Optional[list[str]]) -> None:
        status["code"] = main(arguments)

    return run_cli(run, argv, prog="sb3_coolman.campaign.tables") or status["code"]


if __name__ == "__main__":
    sys.exit(cli())
