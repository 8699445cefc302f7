"""
The README and the docs: their tables of measured numbers are the ones ``python -m sb3_coolman.campaign.tables`` writes
from the committed results, the figures their text quotes are in those tables, and the project's files state facts
about the software, not how it was made.
"""

import re
from pathlib import Path

import pytest

from sb3_coolman.campaign import tables

REPO_ROOT = Path(__file__).resolve().parent.parent

#: where the check for process words looks: (folder or file, file name patterns)
SCANNED = [("README.md", None), ("docs", "*.md"), ("docs/results", "*.md"), ("examples", "**/*"), ("tuning", "**/*"),
           ("scripts", "**/*"), ("tests", "**/*"), ("sb3_coolman", "**/*"), ("pyproject.toml", None)]
#: words that tell how the work was done rather than what the software does
PROCESS_WORDS = {
    "session": re.compile(r"\bsessions?\b", re.IGNORECASE),
    "sitting": re.compile(r"\bsittings?\b", re.IGNORECASE),
    "kept on this machine": re.compile(r"kept on this machine", re.IGNORECASE),
    "by hand": re.compile(r"\bby hand\b", re.IGNORECASE),
    "by mistake": re.compile(r"\bby mistake\b", re.IGNORECASE),
    "issue number": re.compile(r"\bissue\s*#\s*\d+", re.IGNORECASE),
    "clock time": re.compile(r"(?<![\d:.\[])(?:[01]\d|2[0-3]):[0-5]\d(?![\d:\]])"),
    "CPU model": re.compile(r"\b(?:EPYC|Xeon|Ryzen|Threadripper|Opteron|Core\(TM\)|Sapphire Rapids|Ice Lake)\b",
                            re.IGNORECASE),
    "machine name": re.compile(r"\bvm\b"),
}
#: (file, word, the text around the hit): technical terms that only look like process words
ALLOWED = [
    # this file's own patterns
    ("tests/test_docs.py", None, None),
]
TEXT_SUFFIXES = {".py", ".md", ".yml", ".yaml", ".sh", ".txt", ".toml", ".cfg", ".rst", ".sbatch", ".json", ".ini", ""}


def scanned_files() -> list[Path]:
    files = []
    for where, pattern in SCANNED:
        path = REPO_ROOT / where
        candidates = [path] if pattern is None else sorted(path.glob(pattern))
        files += [file for file in candidates if file.is_file() and file.suffix in TEXT_SUFFIXES
                  and "__pycache__" not in file.parts and "_build" not in file.parts]
    return files


def allowed(relative: str, word: str, line: str) -> bool:
    return any(path == relative and (name is None or (name == word and context in line))
               for path, name, context in ALLOWED)


def test_no_process_words_in_the_project_files():
    hits = []
    for file in scanned_files():
        relative = file.relative_to(REPO_ROOT).as_posix()
        for number, line in enumerate(file.read_text(errors="replace").splitlines(), 1):
            for word, pattern in PROCESS_WORDS.items():
                if pattern.search(line) and not allowed(relative, word, line):
                    hits.append(f"{relative}:{number}: {word}: {line.strip()[:120]}")
    assert not hits, "state facts about the software, not how it was made:\n" + "\n".join(hits)


def test_the_process_word_patterns_find_what_they_are_for():
    lines = {"session": "in this session we ran", "clock time": "launched 07:38, stopped at 08:26",
             "CPU model": "on an AMD EPYC 9B14", "by mistake": "left running by mistake",
             "issue number": "see issue #12", "machine name": "worker_host vm"}
    for word, line in lines.items():
        assert PROCESS_WORDS[word].search(line), word
    for line in ("x[:, 10:20]", "x[10:20, 0]", "--slurm-time 24:00:00", "ratio 3:2", "lr 3e-4, 0.2:0.5"):
        assert not PROCESS_WORDS["clock time"].search(line), line


def test_every_generated_table_is_what_the_script_writes_from_the_committed_results(capsys):
    status = tables.main(["--all", "--check", "--root", str(REPO_ROOT)])
    assert status == 0, capsys.readouterr().out


def test_the_check_names_a_block_that_differs(tmp_path, capsys):
    root = tmp_path / "repo"
    for document, _, _ in tables.PROJECT_BLOCKS:
        (root / document).parent.mkdir(parents=True, exist_ok=True)
        (root / document).write_text((REPO_ROOT / document).read_text())
    for folder in ("docs/results/campaign/paper", "docs/results/200k", "docs/results/ladder", "benchmarks/results"):
        for source in [*(REPO_ROOT / folder).rglob("*.csv"), *(REPO_ROOT / folder).glob("mpe_critic*/random.json")]:
            target = root / source.relative_to(REPO_ROOT)
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(source.read_bytes())
    for name in ("campaign/paper/table4.md", "campaign/paper/table1.md", "critics/summary.md"):
        (root / "docs/results" / name).parent.mkdir(parents=True, exist_ok=True)
        (root / "docs/results" / name).write_text((REPO_ROOT / "docs/results" / name).read_text())
    assert tables.main(["--all", "--check", "--root", str(root)]) == 0
    readme = root / "README.md"
    text = readme.read_text()
    first_figure = re.search(r"\d\.\d{3}", text[text.index("<!-- campaign table"):]).group()
    readme.write_text(text.replace(first_figure, "9.999", 1))
    capsys.readouterr()
    assert tables.main(["--all", "--check", "--root", str(root)]) == 1
    out = capsys.readouterr().out
    assert "README.md <!-- campaign table -->" in out and "RESULTS.md" not in out
    assert "9.999" in readme.read_text()  # --check writes nothing
    assert tables.main(["--all", "--root", str(root)]) == 0
    assert tables.main(["--all", "--check", "--root", str(root)]) == 0
    # a block whose results are gone is named too
    (root / "docs/results/200k/evaluation_all.csv").unlink()
    capsys.readouterr()
    assert tables.main(["--all", "--check", "--root", str(root)]) == 1
    assert "200k.md <!-- 200k runs --> (the results it is written from are missing)" in capsys.readouterr().out


def outside_blocks(text: str) -> tuple[str, str]:
    """:return: (the text outside generated blocks and code fences, the generated blocks' text)."""
    blocks = []

    def keep(match: re.Match) -> str:
        blocks.append(match.group(0))
        return ""

    prose = re.sub(r"<!-- ([\w -]+?)(?::[^>]*)? -->.*?<!-- /\1 -->", keep, text, flags=re.DOTALL)
    prose = re.sub(r"```.*?```", "", prose, flags=re.DOTALL)
    return prose, "\n".join(blocks)


#: numbers with three decimals that are settings or worked examples, not measurements: DGN's exploration decay and the
#: metric's example of a battle's own length as the divisor (docs/DEVIATIONS.md, "Evaluation")
SETUP_CONSTANTS = {"0.996", "0.155", "0.062"}


@pytest.mark.parametrize("document", ["README.md", "docs/RESULTS.md", "docs/results/200k.md", "docs/OPPONENT.md",
                                      "docs/results/mpe_critic.md", "docs/results/critics.md"])
def test_the_figures_a_page_quotes_are_in_its_generated_tables(document):
    """Every measured figure with three decimals (mean rewards) and every p-value in a page's text is one of its
    generated tables' cells; the README quotes none outside its generated table."""
    prose, blocks = outside_blocks((REPO_ROOT / document).read_text())
    assert blocks, f"{document} has no generated block"
    cells = set(re.findall(r"-?\d+\.\d+", blocks))
    figures = set(re.findall(r"(?<![\w.])-?\d\.\d{3}\b", prose)) - SETUP_CONSTANTS
    if document == "README.md":
        assert not figures, f"README.md quotes {sorted(figures)} outside its generated table"
    missing = sorted(figure for figure in figures if figure not in cells)
    assert not missing, f"{document} quotes {missing}, which none of its generated tables holds"
    p_values = set(re.findall(r"\bp = (\d\.\d+)", prose))
    missing = sorted(p for p in p_values if p not in cells)
    assert not missing, f"{document} quotes p = {missing}, which its comparisons table does not hold"


def test_the_readme_is_short_and_has_what_a_newcomer_looks_for():
    text = (REPO_ROOT / "README.md").read_text()
    assert len(text) <= 12_000
    headings = re.findall(r"^## (.+)$", text, flags=re.MULTILINE)
    for heading in ("Install", "Quick start", "The API in ten lines", "Commands", "Results at a glance", "Tests",
                    "Citing", "License"):
        assert heading in headings, heading
    # install, quick start and the API come before any measurement
    assert headings.index("The API in ten lines") < headings.index("Results at a glance")
    assert "bash scripts/train_quickstart.sh" in text and "bash scripts/test.sh" in text and "pip install ." in text
    assert len((REPO_ROOT / "docs" / "RESULTS.md").read_text()) <= 20_000


def test_the_readme_names_every_extra_of_pyproject():
    tomllib = pytest.importorskip("tomllib")
    extras = tomllib.loads((REPO_ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    table = (REPO_ROOT / "README.md").read_text()
    for extra in extras:
        assert f"| `{extra}` |" in table, extra


def test_relative_links_of_the_docs_point_at_files():
    broken = []
    for document in [REPO_ROOT / "README.md", *sorted((REPO_ROOT / "docs").glob("*.md")),
                     *sorted((REPO_ROOT / "docs" / "results").glob("*.md"))]:
        for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", document.read_text()):
            if "://" in target:
                continue
            if not (document.parent / target).exists():
                broken.append(f"{document.relative_to(REPO_ROOT)}: {target}")
    assert not broken, "\n".join(broken)


def test_every_module_is_in_the_api_reference():
    pages = "\n".join(path.read_text() for path in (REPO_ROOT / "docs" / "api").glob("*.rst"))
    documented = set(re.findall(r"^\.\. automodule:: (\S+)", pages, flags=re.MULTILINE))
    modules = set()
    for path in (REPO_ROOT / "sb3_coolman").rglob("*.py"):
        if path.name in ("__main__.py", "version.py") or "__pycache__" in path.parts:
            continue
        name = ".".join(path.relative_to(REPO_ROOT).with_suffix("").parts)
        modules.add(name[: -len(".__init__")] if name.endswith(".__init__") else name)
    assert not sorted(modules - documented), f"add to a page of docs/api: {sorted(modules - documented)}"
    assert not sorted(documented - modules), f"gone from the package: {sorted(documented - modules)}"


@pytest.mark.parametrize("document", ["docs/DEVIATIONS.md", "docs/USAGE.md"])
def test_the_results_other_pages_quote_are_in_the_results_tables(document):
    """Pages without tables of their own quote mean rewards from RESULTS.md's generated tables."""
    _, blocks = outside_blocks((REPO_ROOT / "docs" / "RESULTS.md").read_text())
    cells = set(re.findall(r"-?\d+\.\d+", blocks))
    prose, _ = outside_blocks((REPO_ROOT / document).read_text())
    figures = set(re.findall(r"(?<![\w.])-?\d\.\d{3}\b", prose)) - SETUP_CONSTANTS
    missing = sorted(figure for figure in figures if figure not in cells)
    assert not missing, f"{document} quotes {missing}, which RESULTS.md's generated tables do not hold"
