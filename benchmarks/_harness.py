"""
What the benchmarks share: the repository on ``sys.path`` (they run as ``python benchmarks/bench_X.py``), timing
(:func:`median_ms`, :func:`interleaved`), the machine's facts (:func:`cpu_flags`, :func:`load_average`,
:func:`commit`) and the results' files (:func:`write_results`).
"""

import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable, Iterable

BENCHMARKS = Path(__file__).resolve().parent
RESULTS = BENCHMARKS / "results"
if str(BENCHMARKS.parent) not in sys.path:
    sys.path.insert(0, str(BENCHMARKS.parent))


def median_ms(
    function: Callable[[], None], repeats: int, warmup: int, clock: Callable[[], float] = time.perf_counter
) -> float:
    """
    :param function: what to time.
    :param repeats: timed calls.
    :param warmup: untimed calls first.
    :param clock: the clock (``time.thread_time`` for the CPU time of the calling thread).
    :return: the median time of one call in milliseconds.
    """
    for _ in range(warmup):
        function()
    times = []
    for _ in range(repeats):
        start = clock()
        function()
        times.append(clock() - start)
    return statistics.median(times) * 1e3


def interleaved(names: Iterable[str], repeats: int, measure: Callable[[str, int], float]) -> dict[str, list[float]]:
    """
    Measure every name once per repeat, in turn, so that a busy spell of the shared machine hits all of them alike.

    :param names: what to measure.
    :param repeats: rounds.
    :param measure: ``(name, repeat) -> agent-steps/s``.
    :return: name -> its rates, one per repeat.
    """
    rates: dict[str, list[float]] = {name: [] for name in names}
    for repeat in range(repeats):
        for name in rates:
            rates[name].append(measure(name, repeat))
            print(f"repeat {repeat} {name}: {rates[name][-1]:.0f} agent-steps/s", flush=True)
    return rates


def cpu_flags() -> list[str]:
    """:return: which of the vector and bfloat16 instruction sets that matter to torch the CPU has (Linux only)."""
    if not os.path.exists("/proc/cpuinfo"):
        return []
    with open("/proc/cpuinfo") as cpuinfo:
        return sorted({flag for line in cpuinfo if line.startswith("flags") for flag in line.split()
                       if flag in ("avx2", "avx512f", "avx512_bf16", "amx_bf16")})


def load_average() -> list[float]:
    """:return: the 1, 5 and 15 minute load averages (empty where the platform has none)."""
    return list(os.getloadavg()) if hasattr(os, "getloadavg") else []


def commit(*watched: str) -> str:
    """
    :param watched: paths (relative to the repository) whose uncommitted changes add ``"+changes"``.
    :return: the checkout's short commit hash, ``"unknown"`` outside git.
    """
    def git(*arguments: str) -> str:
        result = subprocess.run(["git", *arguments], cwd=BENCHMARKS.parent, capture_output=True, text=True)
        return result.stdout.strip() if result.returncode == 0 else ""

    try:
        short = git("rev-parse", "--short", "HEAD")
        dirty = bool(watched) and bool(git("status", "--porcelain", "--", *watched))
    except OSError:
        return "unknown"
    return (short + ("+changes" if dirty else "")) if short else "unknown"


def write_results(stem: str, report: str, record: dict[str, Any], folder: Path = RESULTS, indent: int = 2) -> None:
    """
    Write ``<folder>/<stem>.md`` (the report as it is) and ``<stem>.json`` (the record), each atomically.

    :param stem: the files' name without suffix.
    :param report: the Markdown report.
    :param record: what the JSON holds.
    :param folder: where (made when missing).
    :param indent: the JSON's indent.
    """
    from sb3_coolman.common.files import write_text_atomically

    folder.mkdir(parents=True, exist_ok=True)
    write_text_atomically(folder / f"{stem}.md", report)
    write_text_atomically(folder / f"{stem}.json", json.dumps(record, indent=indent) + "\n")
