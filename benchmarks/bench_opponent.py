"""
The frozen DQN team's forward pass: float32 (the default) against its opt-in bfloat16 encoder
(``DQNOpponent(precision="auto")``, weights cast once), and how often the two pick the same greedy action.

Observations are the blue team's own in battles against the DQN team (8 v 8, map 12, random red actions), so that
the agreement is measured where the team plays, not on noise. One thread.

    python benchmarks/bench_opponent.py        # writes benchmarks/results/bench_opponent.{md,json}
"""

import argparse
from typing import Any, Dict, List

import numpy as np
import torch as th
from _harness import commit, median_ms, write_results

from sb3_coolman.envs import BattleEnv
from sb3_coolman.envs.dqn_opponent import DQNOpponent

BATCHES = (8, 32, 256, 1024)


def battle_observations(n_steps: int, seed: int = 3) -> np.ndarray:
    """The opponent team's observations over ``n_steps`` steps of battles (reset when one ends)."""
    env = BattleEnv(n_agents=8, n_opponents=8, map_size=12, opponent="dqn", seed=seed)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    seen = []
    for _ in range(n_steps):
        seen.append(env.opponent_inputs().observations)
        env.step({agent: int(rng.integers(0, 21)) for agent in env.agents})
        if not env.agents:
            env.reset()
    env.close()
    return np.concatenate([observations for observations in seen if len(observations)])


def main(argv: List[str] = None) -> Dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=300, help="battle steps whose observations are compared")
    parser.add_argument("--no-write", action="store_true", help="print only")
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    full, low = DQNOpponent(), DQNOpponent(precision="auto")
    observations = battle_observations(args.steps)
    q_full, q_low = full.q_values(observations), low.q_values(observations)
    timings = {}
    for batch in BATCHES:
        rows = observations[np.arange(batch) % len(observations)]
        timings[batch] = dict(fp32_ms=median_ms(lambda rows=rows: full.q_values(rows), repeats=40, warmup=8),
                              low_ms=median_ms(lambda rows=rows: low.q_values(rows), repeats=40, warmup=8))
    results = dict(
        command="python benchmarks/bench_opponent.py" + (f" --steps {args.steps}" if args.steps != 300 else ""),
        torch=th.__version__, commit=commit(),
        low_precision=repr(low), n_observations=len(observations),
        greedy_agreement=float(np.mean(q_full.argmax(1) == q_low.argmax(1))),
        max_abs_q_difference=float(np.abs(q_full - q_low).max()), max_abs_q=float(np.abs(q_full).max()),
        timings_ms=timings,
    )
    lines = [
        "# The frozen DQN team: float32 against its opt-in bfloat16 encoder",
        "",
        f"Command: `{results['command']}` (one thread; torch {results['torch']}; commit {results['commit']}). "
        f"Low precision: `{results['low_precision']}`.",
        "",
        "| units per call | float32 (ms) | bfloat16 encoder (ms) | speed-up |",
        "| ---: | ---: | ---: | ---: |",
        *(f"| {batch} | {t['fp32_ms']:.2f} | {t['low_ms']:.2f} | {t['fp32_ms'] / t['low_ms']:.2f}x |"
          for batch, t in timings.items()),
        "",
        f"On {results['n_observations']:,} observations of battles against it: the same greedy action for "
        f"**{results['greedy_agreement']:.1%}** of them; largest Q-value difference {results['max_abs_q_difference']:.3f} "
        f"(Q-values up to {results['max_abs_q']:.1f}).",
        "",
    ]
    text = "\n".join(lines)
    print(text)
    if not args.no_write:
        write_results("bench_opponent", text, results)
    return results


if __name__ == "__main__":
    main()
