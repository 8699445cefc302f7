"""
Throughput of the battle environment, random actions.

1. ``BattleEnv`` (12 v 12, 20 x 20 map, random opponent; also with an opponent that reads its observations, and
   the scripted opponent) against the stock
   ``magent2.environments.battle_v4.parallel_env(map_size=20)`` (whose own generator places 12 per team), side by
   side in one run: agent-steps/s with both teams counted (24 agents per env step). The stock env is run with its
   defaults (``minimap_mode=False``: 5-channel observations) and, as a like-for-like row, with ``minimap_mode=True``
   (the 9-channel observation BattleEnv always returns). Goal: BattleEnv at no less than 0.8 of the stock env.
2. ``make_battle_vec_env`` (8 v 8, map 12, random opponent): learner agent-steps/s (vec slots stepped per second)
   for ``n_envs`` 1, 2, 4.

Repeats are interleaved (stock, ours, stock, ours, ...) so that machine noise hits both alike; the medians are
reported. Usage::

    python benchmarks/bench_env.py                        # writes benchmarks/results/bench_env.{md,json}
    python benchmarks/bench_env.py --repeats 3 --steps 500 --no-write
"""

import argparse
import os
import platform
import statistics
import sys
import time
from typing import Callable, Dict, List

import numpy as np
from _harness import RESULTS, load_average, write_results

OURS = "BattleEnv 12v12 (random opponent)"
STOCK_DEFAULT = "stock battle_v4 (minimap_mode=False, default)"
STOCK_MINIMAP = "stock battle_v4 (minimap_mode=True)"
OURS_OBSERVING = "BattleEnv 12v12 (random opponent that reads its observations)"


def _observing_random_opponent():
    """A random opponent that makes the engine compute its team's observations, as the stock env always does."""
    from sb3_coolman.envs import RandomOpponent

    class ObservingRandomOpponent(RandomOpponent):
        def act(self, inputs):
            assert inputs.observations.shape == (inputs.n_units, 13, 13, 9)
            return super().act(inputs)

    return ObservingRandomOpponent()


def time_parallel_env(make_env: Callable, n_steps: int, seed: int, learner_prefix: str = "") -> float:
    """
    Agent-steps/s (every agent of both teams counted) of a PettingZoo parallel env under random actions.

    :param make_env: builds the env.
    :param n_steps: env steps to time (episodes are reset as needed, resets included in the time).
    :param seed: seed of the env and of the action generator.
    :param learner_prefix: count only agents whose name starts with this as env agents, and add the env's
        ``n_opponents`` inner agents (for BattleEnv); empty for the stock env (all agents are env agents).
    :return: agent-steps per second.
    """
    env = make_env()
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    agent_steps = 0
    start = time.perf_counter()
    for _ in range(n_steps):
        if not env.agents:
            env.reset()
        agents = env.agents
        actions = dict(zip(agents, rng.integers(0, 21, size=len(agents)).tolist()))
        if learner_prefix:
            # the opponent team acts inside BattleEnv: count its live units too
            agent_steps += env.n_opponents_alive
        env.step(actions)
        agent_steps += len(agents)
    elapsed = time.perf_counter() - start
    env.close()
    return agent_steps / elapsed


def time_vec_env(n_envs: int, n_steps: int, seed: int) -> float:
    """
    Learner agent-steps/s of ``make_battle_vec_env`` (8 v 8, map 12) under random actions.

    :param n_envs: battle copies.
    :param n_steps: vec env steps to time.
    :param seed: seed.
    :return: learner agent-steps (vec slots) per second.
    """
    from sb3_coolman.envs import make_battle_vec_env

    vec_env = make_battle_vec_env(n_envs=n_envs, seed=seed, n_agents=8, n_opponents=8, map_size=12, max_cycles=500)
    rng = np.random.default_rng(seed)
    vec_env.reset()
    actions = rng.integers(0, 21, size=(n_steps, vec_env.num_envs))
    start = time.perf_counter()
    for step in range(n_steps):
        vec_env.step(actions[step])
    elapsed = time.perf_counter() - start
    vec_env.close()
    return n_steps * vec_env.num_envs / elapsed


def main(argv: List[str] = None) -> Dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=3000, help="env steps per timed run")
    parser.add_argument("--vec-steps", type=int, default=1000, help="vec env steps per timed run")
    parser.add_argument("--repeats", type=int, default=7, help="timed runs per configuration (median reported)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-write", action="store_true", help="print only, do not write benchmarks/results")
    args = parser.parse_args(argv)
    if min(args.steps, args.vec_steps, args.repeats) < 1:
        parser.error("--steps, --vec-steps and --repeats must be positive")

    import torch

    torch.set_num_threads(1)
    load_at_start = load_average()
    from magent2.environments import battle_v4

    from sb3_coolman.envs import BattleEnv

    battle_kwargs = dict(n_agents=12, n_opponents=12, map_size=20, max_cycles=500)
    candidates = {
        STOCK_DEFAULT: (lambda: battle_v4.parallel_env(map_size=20, max_cycles=500), ""),
        STOCK_MINIMAP: (lambda: battle_v4.parallel_env(map_size=20, max_cycles=500, minimap_mode=True), ""),
        OURS: (lambda: BattleEnv(**battle_kwargs, opponent="random"), "red"),
        OURS_OBSERVING: (lambda: BattleEnv(**battle_kwargs, opponent=_observing_random_opponent()), "red"),
        "BattleEnv 12v12 (scripted opponent)": (lambda: BattleEnv(**battle_kwargs, opponent="scripted"), "red"),
    }
    # the stock generator must place 12 per team, or the comparison is not like for like
    stock = battle_v4.parallel_env(map_size=20)
    stock.reset(seed=args.seed)
    n_stock_agents = len(stock.agents)
    stock.close()
    if n_stock_agents != 24:
        raise RuntimeError(f"The stock battle_v4 placed {n_stock_agents} agents on a 20 x 20 map, expected 24.")

    env_runs: Dict[str, List[float]] = {name: [] for name in candidates}
    for repeat in range(args.repeats):
        for name, (make_env, prefix) in candidates.items():
            env_runs[name].append(time_parallel_env(make_env, args.steps, args.seed + repeat, prefix))
        print(f"repeat {repeat + 1}/{args.repeats}: " + ", ".join(f"{v[-1]:,.0f}" for v in env_runs.values()), flush=True)
    env_medians = {name: statistics.median(runs) for name, runs in env_runs.items()}
    ratio_default = env_medians[OURS] / env_medians[STOCK_DEFAULT]
    ratio_minimap = env_medians[OURS_OBSERVING] / env_medians[STOCK_MINIMAP]

    vec_runs: Dict[int, List[float]] = {n_envs: [] for n_envs in (1, 2, 4)}
    for repeat in range(args.repeats):
        for n_envs in vec_runs:
            vec_runs[n_envs].append(time_vec_env(n_envs, args.vec_steps, args.seed + repeat))
    vec_medians = {n_envs: statistics.median(runs) for n_envs, runs in vec_runs.items()}

    command = " ".join(["python benchmarks/bench_env.py", *(argv or [])])
    results = {
        "command": command,
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor() or platform.machine(),
            "cpu_count": os.cpu_count(),
            "python": sys.version.split()[0],
            "torch_threads": torch.get_num_threads(),
            "load_average_1_5_15_min_at_start": load_at_start,
            "load_average_1_5_15_min_at_end": load_average(),
        },
        "settings": vars(args),
        "env_agent_steps_per_s": {"median": env_medians, "runs": env_runs},
        "ratio_vs_stock_default": ratio_default,
        "ratio_vs_stock_minimap": ratio_minimap,
        "goal_ratio": 0.8,
        "vec_env_learner_agent_steps_per_s": {
            "median": {str(k): v for k, v in vec_medians.items()},
            "runs": {str(k): v for k, v in vec_runs.items()},
        },
    }
    lines = [
        "# Battle environment throughput",
        "",
        f"Command: `{command}` ({args.repeats} interleaved repeats, medians; random actions; "
        f"{results['machine']['cpu_count']} CPUs, {results['machine']['processor']}, Python {results['machine']['python']}; "
        f"load average {load_at_start[0]:.1f} at the start, {results['machine']['load_average_1_5_15_min_at_end'][0]:.1f} "
        "at the end: other jobs shared the CPUs, so absolute numbers are low and noisy, the interleaved ratio less so).",
        "",
        f"## 12 v 12 on a 20 x 20 map, both teams' agent-steps/s ({args.steps} env steps per run)",
        "",
        "| env | agent-steps/s (median) | runs |",
        "| --- | ---: | --- |",
    ]
    for name, median in env_medians.items():
        runs = ", ".join(f"{v:,.0f}" for v in env_runs[name])
        lines.append(f"| {name} | {median:,.0f} | {runs} |")
    lines += [
        "",
        f"BattleEnv (random opponent) / stock (default): **{ratio_default:.2f}** "
        f"(goal >= 0.8: {'met' if ratio_default >= 0.8 else 'NOT met'}).",
        "",
        "BattleEnv builds only what is read: the learners' observations every step, the opponent team's only when its "
        "controller reads them (the random opponent does not; the scripted one reads positions only). The stock env "
        "builds both teams' observations every step. Like for like (both teams' 9-channel observations built every "
        f"step): BattleEnv with an opponent that reads its observations / stock with minimap_mode=True: "
        f"**{ratio_minimap:.2f}**.",
        "",
        f"## make_battle_vec_env, 8 v 8 on a 12 x 12 map, learner agent-steps/s ({args.vec_steps} vec steps per run)",
        "",
        "| n_envs | slots | learner agent-steps/s (median) | runs |",
        "| ---: | ---: | ---: | --- |",
    ]
    for n_envs, median in vec_medians.items():
        runs = ", ".join(f"{v:,.0f}" for v in vec_runs[n_envs])
        lines.append(f"| {n_envs} | {8 * n_envs} | {median:,.0f} | {runs} |")
    report = "\n".join(lines) + "\n"
    print(report)
    if not args.no_write:
        write_results("bench_env", report, results)
        print(f"wrote {RESULTS / 'bench_env.md'} and {RESULTS / 'bench_env.json'}")
    return results


if __name__ == "__main__":
    main(sys.argv[1:])
