"""
DGN's relation layers: dense attention (two batched matrix products per head) against gathered neighbourhoods (each
agent's neighbours' keys and values gathered, then multiplied and summed), side by side in one run.

Both give the same numbers (``tests/test_dgn.py::test_dense_and_gathered_relation_attention_agree``);
``DENSE_ATTENTION_MAX_AGENTS`` picks the dense path for groups of up to 64 agents. Measured:

1. one ``RelationLayer`` (in 128, 8 heads of 16, out 128) on 128 groups of 8 agents with 4 neighbourhood slots, one
   thread: forward, and forward + backward;
2. DGN end to end, the ``bench_train.py`` DGN row's setting (battle 8 v 8 against the DQN team, the reference replay
   ratio, ``precision="auto"``, one thread), the two paths interleaved and the order alternated every round.

    python benchmarks/bench_dgn_attention.py          # writes benchmarks/results/bench_dgn_attention.{md,json}
    python benchmarks/bench_dgn_attention.py --rounds 6

The machine is shared: run it with nothing else on the cores (the campaign's trainings paused) and read the
medians and the median of per-round ratios.
"""

import argparse
import statistics
from typing import Any, Callable, Dict, List

import bench_train
import numpy as np
import torch as th
from _harness import commit, median_ms, write_results

from sb3_coolman.baselines import dgn_policies
from sb3_coolman.baselines.dgn_policies import RelationLayer, nearest_neighbors

PATHS = {"dense": dgn_policies.DENSE_ATTENTION_MAX_AGENTS, "gathered": 0}


def layer_costs() -> Dict[str, Dict[str, float]]:
    """Milliseconds of one relation layer on 128 groups of 8 agents, both paths."""
    th.manual_seed(0)
    layer = RelationLayer(128)
    features = th.rand(128, 8, 128, requires_grad=True)
    alive = np.random.default_rng(0).random((128, 8)) > 0.1
    neighbors = th.as_tensor(nearest_neighbors(np.random.default_rng(1).normal(size=(128, 8, 2)), alive, 3))

    def forward_backward() -> None:
        output, log_probs = layer(features, neighbors)
        (output.sum() + log_probs.clamp(min=-50).sum()).backward()

    costs = {}
    for name, limit in PATHS.items():
        dgn_policies.DENSE_ATTENTION_MAX_AGENTS = limit
        with th.no_grad():
            forward = median_ms(lambda: layer(features, neighbors), repeats=30, warmup=5)
        costs[name] = dict(forward_ms=forward, forward_backward_ms=median_ms(forward_backward, repeats=30, warmup=5))
    dgn_policies.DENSE_ATTENTION_MAX_AGENTS = PATHS["dense"]
    return costs


def end_to_end(rounds: int, log: Callable[[str], None]) -> Dict[str, List[float]]:
    """DGN agent-steps per second with each path, interleaved (the order alternates every round)."""
    runs: Dict[str, List[float]] = {name: [] for name in PATHS}
    for round_index in range(rounds):
        order = list(PATHS) if round_index % 2 == 0 else list(reversed(PATHS))
        for name in order:
            dgn_policies.DENSE_ATTENTION_MAX_AGENTS = PATHS[name]
            model = bench_train.make_model("DGN", "auto", 0)
            warmup, total = bench_train.steps_of("DGN", 2)
            result = bench_train.timed_learn(model, warmup, total)
            model.env.close()
            runs[name].append(result["agent_steps_per_s"])
            log(f"round {round_index + 1}/{rounds} {name}: {result['agent_steps_per_s']:.0f} agent-steps/s")
    dgn_policies.DENSE_ATTENTION_MAX_AGENTS = PATHS["dense"]
    return runs


def markdown(results: Dict[str, Any]) -> str:
    layer, runs = results["layer_ms"], results["end_to_end_agent_steps_per_s"]
    medians = {name: statistics.median(values) for name, values in runs.items()}
    lines = [
        "# DGN's relation layers: dense attention against gathered neighbourhoods",
        "",
        f"Command: `{results['command']}` (one thread; torch {results['torch']}; commit {results['commit']}).",
        "",
        "One relation layer, 128 groups of 8 agents, 4 slots, 8 heads of 16 (milliseconds, medians):",
        "",
        "| path | forward | forward + backward |",
        "| --- | ---: | ---: |",
        *(f"| {name} | {costs['forward_ms']:.2f} | {costs['forward_backward_ms']:.2f} |" for name, costs in layer.items()),
        "",
        f"DGN end to end (`bench_train.py`'s DGN row, fast path, one thread; {len(runs['dense'])} interleaved rounds), "
        "agent-steps per second:",
        "",
        "| path | runs | median |",
        "| --- | --- | ---: |",
        *(f"| {name} | {', '.join(f'{v:.0f}' for v in values)} | {medians[name]:.0f} |" for name, values in runs.items()),
        "",
        f"Median of per-round ratios dense / gathered: **{results['median_ratio']:.2f}x**.",
        "",
    ]
    return "\n".join(lines)


def main(argv: List[str] = None) -> Dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rounds", type=int, default=4, help="interleaved end-to-end rounds (default 4)")
    parser.add_argument("--no-write", action="store_true", help="print only")
    args = parser.parse_args(argv)
    if args.rounds < 1:
        parser.error("--rounds must be at least 1")
    th.set_num_threads(1)
    layer = layer_costs()
    runs = end_to_end(args.rounds, lambda line: print(line, flush=True))
    results = dict(
        command="python benchmarks/bench_dgn_attention.py" + (f" --rounds {args.rounds}" if args.rounds != 4 else ""),
        torch=th.__version__, commit=commit(),
        layer_ms=layer, end_to_end_agent_steps_per_s=runs,
        median_ratio=statistics.median(a / b for a, b in zip(runs["dense"], runs["gathered"])),
    )
    text = markdown(results)
    print(text)
    if not args.no_write:
        write_results("bench_dgn_attention", text, results)
    return results


if __name__ == "__main__":
    main()
