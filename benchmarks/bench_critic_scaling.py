"""
What each group critic costs as the group grows: the forward + backward time of every critic of ``CRITICS`` on one
minibatch of a fixed number of agent rows (``--rows``, split into groups of N), for N = 8 ... 1000, one torch thread,
the CPU time of the timing thread (``time.thread_time``, so that other processes on a shared machine count less), the
median over ``--repeats`` calls. The heat critic takes its dense path up to ``max_dense_agents`` (32) and its
scalable path (each agent's ego-graph of ``n_candidates`` nearest teammates, by position) above; ``concat`` joins all N
latents and refuses groups above its ``max_agents`` (32); ``attention`` attends over all N.

    python benchmarks/bench_critic_scaling.py            # writes benchmarks/results/bench_critic_scaling.{md,json}
"""

import argparse
import platform
import time
from typing import Any, Optional

import torch as th
from _harness import cpu_flags, load_average, median_ms, write_results

from sb3_coolman.common.critic import HeatDiffusedCritic, LocalCritic
from sb3_coolman.common.group_critics import AttentionCritic, ConcatCritic, MeanFieldCritic
from sb3_coolman.common.precision import cpu_model_name

CRITICS = ("local", "mean", "concat", "attention", "heat")


def build(name: str, features_dim: int, n_agents: int) -> th.nn.Module:
    """
    :param name: a key of :data:`CRITICS`.
    :param features_dim: the latent size.
    :param n_agents: the group size.
    :return: the critic as CoolmanPPO builds it by default (heat: K = 3, M = 3 channels).
    """
    if name == "local":
        return LocalCritic(features_dim)
    if name == "mean":
        return MeanFieldCritic(features_dim)
    if name == "concat":
        return ConcatCritic(features_dim, n_agents)
    if name == "attention":
        return AttentionCritic(features_dim)
    return HeatDiffusedCritic(features_dim, n_channels=3, k_neighbors=3)


def time_critic(name: str, n_agents: int, rows: int, features_dim: int, repeats: int) -> Optional[float]:
    """
    :param name: the critic.
    :param n_agents: the group size N.
    :param rows: agent rows of the minibatch (``rows // N`` groups of N).
    :param features_dim: the latent size.
    :param repeats: timed calls.
    :return: the median forward + backward time in ms, ``None`` when the critic refuses groups of N.
    """
    try:
        critic = build(name, features_dim, n_agents)
    except ValueError:
        return None
    n_groups = max(1, rows // n_agents)
    generator = th.Generator().manual_seed(0)
    # (B, N, F) latents as the encoder gives them, one group per row of B
    embeddings = th.randn(n_groups, n_agents, features_dim, generator=generator, requires_grad=True)
    # (B, N): a tenth of the agents dead, as a battle's groups have some
    mask = th.rand(n_groups, n_agents, generator=generator) > 0.1
    # (B, N, 2): positions on a map whose density does not change with N
    positions = th.rand(n_groups, n_agents, 2, generator=generator) * (n_agents**0.5) * 4

    def step() -> None:
        critic.zero_grad(set_to_none=True)
        embeddings.grad = None
        critic(embeddings, mask, positions).sum().backward()

    return median_ms(step, repeats=repeats, warmup=3, clock=time.thread_time)


def main(argv: Optional[list[str]] = None) -> int:
    """
    :param argv: command-line arguments.
    :return: the exit status.
    """
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=int, nargs="+", default=[8, 32, 128, 512, 1000], help="group sizes N")
    parser.add_argument("--rows", type=int, default=4096, help="agent rows per minibatch (default: 4096)")
    parser.add_argument("--features-dim", type=int, default=64, help="latent size (default: 64)")
    parser.add_argument("--repeats", type=int, default=9, help="timed calls per critic and size (default: 9)")
    parser.add_argument("--no-write", action="store_true", help="print only")
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    results: dict[str, dict[int, Any]] = {name: {} for name in CRITICS}
    for n_agents in args.sizes:
        for name in CRITICS:
            results[name][n_agents] = time_critic(name, n_agents, args.rows, args.features_dim, args.repeats)
            shown = "refused" if results[name][n_agents] is None else f"{results[name][n_agents]:.2f} ms"
            print(f"N = {n_agents} {name}: {shown}", flush=True)
    load = load_average()
    command = "python benchmarks/bench_critic_scaling.py" + ("" if argv is None else " " + " ".join(argv))
    lines = ["# Each group critic's forward + backward as the group grows", "", f"`{command}`", "",
             f"CPU {cpu_model_name() or platform.processor() or 'unknown'} with {', '.join(cpu_flags()) or 'no listed'} "
             f"vector extensions ({th.get_num_threads()} torch thread, load average "
             f"{load[0]:.2f} when it ended); torch {th.__version__}; {args.rows} agent rows per minibatch (groups of N), "
             f"latent size {args.features_dim}, a tenth of the agents dead; the median CPU time of {args.repeats} calls.",
             "", "| critic | " + " | ".join(f"N = {n}" for n in args.sizes) + " |", "| --- |" + " --- |" * len(args.sizes)]
    for name in CRITICS:
        cells = ["refused" if results[name][n] is None else f"{results[name][n]:.1f} ms" for n in args.sizes]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    # the mean-field critic has the value MLP of the others and the cheapest mixing (the local critic is a linear head)
    lines += ["", "Ratio to the mean-field critic (the same value MLP, the cheapest mixing):", "",
              "| critic | " + " | ".join(f"N = {n}" for n in args.sizes) + " |", "| --- |" + " --- |" * len(args.sizes)]
    for name in ("concat", "attention", "heat"):
        cells = ["" if results[name][n] is None else f"{results[name][n] / results['mean'][n]:.1f}x" for n in args.sizes]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    report = "\n".join(lines) + "\n"
    print(report)
    if not args.no_write:
        write_results("bench_critic_scaling", report, dict(
            command=command, cpu=cpu_model_name(), cpu_flags=cpu_flags(), torch=th.__version__, load_average=load,
            rows=args.rows, features_dim=args.features_dim, repeats=args.repeats,
            ms={name: {str(n): value for n, value in by_size.items()} for name, by_size in results.items()}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
