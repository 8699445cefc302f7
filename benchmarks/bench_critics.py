"""
What each group critic costs: CoolmanPPO's training agent-steps/s with every critic of ``CRITICS`` beside SB3's PPO,
on the 3-agent cooperative toy env (``TeammateBitsVecEnv``, 8 copies, ``n_steps`` 128, ``batch_size`` 384, 10
epochs, ``MlpPolicy``), where the env costs almost nothing and the algorithm is all that is timed. Side by side in one
process, interleaved, one torch thread; each repeat trains a fresh model (after a warm-up rollout), and the median
over repeats is reported with its ratio to SB3's PPO. ``ippo`` is CoolmanPPO set up as SB3's PPO (``critic="local"``,
``tau=1.0``, SB3's sample shuffling).

    python benchmarks/bench_critics.py               # writes benchmarks/results/bench_critics.{md,json}
"""

import argparse
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any, Optional

import numpy as np
import torch as th
from _harness import RESULTS, cpu_flags, interleaved, load_average, write_results
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecMonitor

from sb3_coolman import CoolmanPPO
from sb3_coolman.common.precision import cpu_model_name
from sb3_coolman.envs.cooperative import TeammateBitsVecEnv

SETTINGS = dict(n_steps=128, batch_size=384, n_epochs=10, verbose=0)
#: variant -> (algorithm, its keyword arguments beyond SETTINGS)
VARIANTS: dict[str, tuple[type, dict[str, Any]]] = {
    "ppo": (PPO, {}),
    "ippo": (CoolmanPPO, dict(tau=1.0, policy_kwargs=dict(critic="local"), rollout_buffer_kwargs=dict(whole_groups=False))),
    "local": (CoolmanPPO, dict(policy_kwargs=dict(critic="local"))),
    "heat": (CoolmanPPO, {}),
    "mean": (CoolmanPPO, dict(policy_kwargs=dict(critic="mean"))),
    "concat": (CoolmanPPO, dict(policy_kwargs=dict(critic="concat"))),
    "attention": (CoolmanPPO, dict(policy_kwargs=dict(critic="attention"))),
}


def rate(variant: str, steps: int, seed: int) -> float:
    """Agent-steps per second of one fresh training of ``steps`` agent-steps, after one warm-up rollout."""
    algo, kwargs = VARIANTS[variant]
    model = algo("MlpPolicy", VecMonitor(TeammateBitsVecEnv(8, 3, seed=seed)), seed=seed, **SETTINGS, **kwargs)
    rollout = SETTINGS["n_steps"] * model.env.num_envs
    model.learn(rollout)
    start = time.perf_counter()
    model.learn(steps, reset_num_timesteps=False)
    return steps / (time.perf_counter() - start)


def main(argv: Optional[list[str]] = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=6 * 3072, help="agent-steps per repeat (a rollout is 3,072)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    parser.add_argument("--out", type=Path, default=RESULTS / "bench_critics")
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    rates = interleaved(args.variants, args.repeats, lambda variant, repeat: rate(variant, args.steps, seed=repeat))
    medians = {variant: float(np.median(values)) for variant, values in rates.items()}
    baseline = medians.get("ppo")
    flags, load = cpu_flags(), load_average()
    machine = dict(cpu=cpu_model_name(), cpu_flags=flags, cpu_count=os.cpu_count(), torch=th.__version__,
                   python=platform.python_version(), torch_threads=1, load_average_1min=round(load[0], 2) if load else None)
    record = dict(settings=SETTINGS, env="TeammateBitsVecEnv(8 copies, 3 agents)", steps=args.steps,
                  repeats=args.repeats, rates=rates, medians=medians, machine=machine)
    lines = ["# What each group critic costs", "",
             f"`python benchmarks/bench_critics.py --steps {args.steps} --repeats {args.repeats}`", "",
             f"CPU {machine['cpu']} with {', '.join(flags)} ({machine['cpu_count']} cores, load average "
             f"{machine['load_average_1min']} when it ended); torch {th.__version__}; one torch thread; "
             f"{args.steps:,} agent-steps per repeat after a warm-up rollout; the median of {args.repeats} "
             "interleaved repeats.", "",
             "| variant | agent-steps/s (median) | per repeat | ratio to SB3 PPO |", "| --- | --- | --- | --- |"]
    for variant in args.variants:
        ratio = f"{medians[variant] / baseline:.2f}" if baseline else ""
        per_repeat = ", ".join(f"{value:.0f}" for value in rates[variant])
        lines.append(f"| {variant} | {medians[variant]:.0f} | {per_repeat} | {ratio} |")
    write_results(args.out.stem, "\n".join(lines) + "\n", record, folder=args.out.parent, indent=1)
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
