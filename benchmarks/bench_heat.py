"""
Benchmark of the heat-diffused critic: forward and forward + backward time of ``HeatDiffusedCritic``.

Sizes B x N = 64 x 8, 64 x 32 (dense path), 64 x 100, 1 x 100 and 1 x 1000 (scalable path, above
``max_dense_agents = 32``), F = 128, M = 3, default critic arguments. Each time is the median over ``--repeats``
timed calls after warm-up calls; "fwd" runs under ``torch.no_grad()``, "fwd+bwd" is a forward with autograd plus
``values.sum().backward()``. Positions are uniform in a square of side sqrt(N) (density 1, as on a crowded grid).

The scaling goals are checked and printed: 1 x 1000 forward + backward at most 25 ms, and going from N = 100
to N = 1000 at B = 1 costs at most 12 times as much.

The machine is shared (2 cores), so wall-clock medians depend on what else runs: the whole measurement is
repeated ``--rounds`` times and the lowest median of each size is reported (the least disturbed round), with the
load average. As a reference that other processes disturb much less, the forward + backward is also timed as CPU
time of the only thread (``time.thread_time`` with ``torch.set_num_threads(1)``).

Usage::

    python benchmarks/bench_heat.py                  # prints a table, writes benchmarks/results/bench_heat.{md,json}
    python benchmarks/bench_heat.py --no-write --repeats 20
"""

import argparse
import math
import os
import platform
import time

import torch as th
from _harness import RESULTS, commit, load_average, median_ms, write_results

from sb3_coolman.common.critic import HeatDiffusedCritic

SIZES = ((64, 8), (64, 32), (64, 100), (1, 100), (1, 1000))
GOAL_MS_1000 = 25.0
GOAL_RATIO = 12.0


def make_calls(batch_size: int, n_agents: int, features_dim: int, n_channels: int) -> tuple:
    """A critic and its inputs for one B x N size; returns (forward, forward_backward, path)."""
    generator = th.Generator().manual_seed(batch_size * 10_000 + n_agents)
    critic = HeatDiffusedCritic(features_dim, n_channels=n_channels)
    embeddings = th.randn(batch_size, n_agents, features_dim, generator=generator).relu().requires_grad_(True)
    positions = th.rand(batch_size, n_agents, 2, generator=generator) * n_agents**0.5
    mask = th.ones(batch_size, n_agents, dtype=th.bool)

    def forward() -> None:
        with th.no_grad():
            critic(embeddings, mask, positions)

    def forward_backward() -> None:
        critic.zero_grad(set_to_none=True)
        embeddings.grad = None
        critic(embeddings, mask, positions).sum().backward()

    return forward, forward_backward, "dense" if n_agents <= critic.max_dense_agents else "scalable"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--threads", type=int, default=2, help="torch.set_num_threads (default 2)")
    parser.add_argument("--repeats", type=int, default=50, help="timed calls per measurement (median reported)")
    parser.add_argument("--rounds", type=int, default=3, help="repeat everything; the lowest median is reported")
    parser.add_argument("--warmup", type=int, default=5, help="untimed calls before timing")
    parser.add_argument("--features-dim", type=int, default=128)
    parser.add_argument("--n-channels", type=int, default=3)
    parser.add_argument("--no-write", action="store_true", help="print only, do not write benchmarks/results/")
    args = parser.parse_args()

    th.manual_seed(0)
    load_before = load_average()
    calls = {size: make_calls(*size, args.features_dim, args.n_channels) for size in SIZES}
    rows = []
    for size, (_, forward_backward, path) in calls.items():
        th.set_num_threads(1)
        cpu_ms = median_ms(forward_backward, args.repeats, args.warmup, clock=time.thread_time)
        rows.append({"batch_size": size[0], "n_agents": size[1], "path": path, "forward_ms": math.inf,
                     "forward_backward_ms": math.inf, "forward_backward_cpu_ms_1_thread": cpu_ms})
    th.set_num_threads(args.threads)
    for _ in range(args.rounds):
        for row, (forward, backward, _) in zip(rows, calls.values()):
            row["forward_ms"] = min(row["forward_ms"], median_ms(forward, args.repeats, args.warmup))
            row["forward_backward_ms"] = min(row["forward_backward_ms"], median_ms(backward, args.repeats, args.warmup))
    load_after = load_average()

    by_size = {(row["batch_size"], row["n_agents"]): row for row in rows}
    time_1000 = by_size[(1, 1000)]["forward_backward_ms"]
    ratio = time_1000 / by_size[(1, 100)]["forward_backward_ms"]
    cpu_1000 = by_size[(1, 1000)]["forward_backward_cpu_ms_1_thread"]
    cpu_ratio = cpu_1000 / by_size[(1, 100)]["forward_backward_cpu_ms_1_thread"]
    goals = {
        f"1x1000 fwd+bwd <= 25 ms ({args.threads} threads, wall)": {"value": round(time_1000, 2),
                                                                     "passed": time_1000 <= GOAL_MS_1000},
        f"fwd+bwd ratio 1x1000 / 1x100 <= 12 ({args.threads} threads, wall)": {"value": round(ratio, 2),
                                                                               "passed": ratio <= GOAL_RATIO},
        "fwd+bwd ratio 1x1000 / 1x100 <= 12 (1 thread, CPU time)": {"value": round(cpu_ratio, 2),
                                                                    "passed": cpu_ratio <= GOAL_RATIO},
    }
    environment = {
        "commit": commit("sb3_coolman/common", "benchmarks/bench_heat.py"), "torch": th.__version__,
        "threads": args.threads, "cpu_count": os.cpu_count(), "machine": platform.machine(),
        "python": platform.python_version(),
        "load_average_1min_before_after": [round(load_before[0], 2), round(load_after[0], 2)],
        "features_dim": args.features_dim, "n_channels": args.n_channels, "repeats": args.repeats,
        "rounds": args.rounds, "warmup": args.warmup,
    }

    lines = [
        "# bench_heat: HeatDiffusedCritic forward and forward+backward",
        "",
        f"Command: `python benchmarks/bench_heat.py --threads {args.threads} --repeats {args.repeats} "
        f"--rounds {args.rounds}` (torch {th.__version__} CPU, `torch.set_num_threads({args.threads})`, "
        f"{os.cpu_count()} cores shared with other work; 1-min load average {load_before[0]:.2f} before, "
        f"{load_after[0]:.2f} after).",
        f"Commit {environment['commit']}. F = {args.features_dim}, M = {args.n_channels}, default critic arguments "
        "(k_neighbors = 2, max_dense_agents = 32, n_candidates = 8, attention_dim = 16, message_dim = hidden_dim = F). "
        "Wall time: the lowest over the rounds of the median of "
        f"{args.repeats} timed calls, in ms. CPU time: median thread CPU time with 1 torch thread.",
        "",
        f"| B x N | path | fwd (ms, {args.threads} threads) | fwd+bwd (ms, {args.threads} threads) | "
        "fwd+bwd CPU time (ms, 1 thread) |",
        "| --- | --- | --- | --- | --- |",
    ]
    lines += [f"| {row['batch_size']} x {row['n_agents']} | {row['path']} | {row['forward_ms']:.2f} | "
              f"{row['forward_backward_ms']:.2f} | {row['forward_backward_cpu_ms_1_thread']:.2f} |" for row in rows]
    lines += ["", "Scaling goals:", ""]
    lines += [f"- {name}: {goal['value']} -> {'PASS' if goal['passed'] else 'FAIL'}" for name, goal in goals.items()]
    report = "\n".join(lines) + "\n"
    print(report)
    if not args.no_write:
        write_results("bench_heat", report, {"environment": environment, "results": rows, "goals": goals})
        print(f"written to {RESULTS / 'bench_heat.md'} and {RESULTS / 'bench_heat.json'}")


if __name__ == "__main__":
    main()
