"""
What league training costs: CoolmanPPO's agent-steps/s against the DQN team alone and against a league (the six fixed
ladder opponents of ``DEFAULT_FIXED`` and a full pool of 8 snapshots, half of the battles each), side by side in one
run, interleaved, one torch thread. The target: the league at no less than 80% of the DQN team's rate.

    python benchmarks/bench_league.py               # writes benchmarks/results/bench_league.{md,json}

Settings: battle-8v8 (8 v 8, map 12, respawn battles of 500 steps), the battle-8v8 preset's CoolmanPPO but for the
rollout (``n_steps`` 64, so that each measurement spans several rollouts and snapshot draws); each repeat trains a
fresh model for ``--steps`` agent-steps; the median over repeats is reported.
"""

import argparse
import platform
import time
from typing import Any, Optional

import numpy as np
import torch as th
from _harness import interleaved, write_results

from sb3_coolman import CoolmanPPO
from sb3_coolman.common.precision import auto_cpu_precision, cpu_bf16_support, cpu_model_name
from sb3_coolman.envs import LEAGUES, League, LeagueCallback, make_battle_vec_env

BATTLE = dict(n_agents=8, n_opponents=8, map_size=12, max_cycles=500, respawn=True)
MODEL = dict(n_steps=64, batch_size=512, n_epochs=4, gamma=0.96, learning_rate=3e-4, ent_coef=0.01, tau=0.01,
             policy_kwargs=dict(k_neighbors=2, n_channels=3, position_channels=(7, 8)))


def rate(opponent: str, steps: int, seed: int, n_envs: int, drawn: dict[str, int]) -> float:
    """Agent-steps per second of one fresh training; ``drawn`` counts the league members that played (finished
    battles and the battles under way at the end)."""
    LEAGUES.clear()
    callback = None
    if opponent == "league":
        league = League(fixed_weight=0.5, max_snapshots=8)
    env = make_battle_vec_env(n_envs=n_envs, seed=seed, opponent=opponent, **BATTLE)
    model = CoolmanPPO("CnnPolicy", env, seed=seed, **MODEL)
    if opponent == "league":
        for snapshot in range(8):  # a full pool, as after the first 80 rollouts of a run
            league.add_snapshot(model, snapshot_id=str(snapshot))
        callback = LeagueCallback(league, snapshot_every=4)
    model.learn(min(4096, steps))  # warm-up: first-call costs out of the measurement
    start, before = time.perf_counter(), model.num_timesteps
    model.learn(steps, callback=callback, reset_num_timesteps=False)
    elapsed = time.perf_counter() - start
    if opponent == "league":
        for member, (battles, _, _) in league.results.items():
            drawn[member] = drawn.get(member, 0) + battles
        for battle_env in env.battle_envs:
            drawn[battle_env.opponent.member] = drawn.get(battle_env.opponent.member, 0) + 1
    env.close()
    return (model.num_timesteps - before) / elapsed


def main(argv: Optional[list[str]] = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=32_768, help="agent-steps per measurement")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--n-envs", type=int, default=4)
    parser.add_argument("--no-write", action="store_true", help="print only")
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    drawn: dict[str, int] = {}
    rates = interleaved(("dqn", "league"), args.repeats,
                        lambda opponent, repeat: rate(opponent, args.steps, seed=repeat, n_envs=args.n_envs, drawn=drawn))
    medians = {opponent: float(np.median(values)) for opponent, values in rates.items()}
    ratio = medians["league"] / medians["dqn"]
    result = dict(rates=rates, medians=medians, ratio=ratio, league_battles=drawn, steps=args.steps,
                  repeats=args.repeats, n_envs=args.n_envs,
                  cpu=cpu_model_name(), bf16=cpu_bf16_support(), precision=auto_cpu_precision(), torch=th.__version__,
                  python=platform.python_version(), threads=1)
    lines = [
        "# League training's cost (benchmarks/bench_league.py)", "",
        f"CoolmanPPO on battle-8v8 (respawn), {args.n_envs} copies, one torch thread, {args.steps:,} agent-steps per "
        f"measurement, median of {args.repeats}; CPU {result['cpu']} (bf16: {result['bf16']}, encoders in "
        f"{result['precision']}), torch {th.__version__}.", "",
        "| opponent | agent-steps/s per repeat | median |", "| --- | --- | --- |",
        *(f"| {o} | {', '.join(f'{v:.0f}' for v in rates[o])} | {medians[o]:.0f} |" for o in ("dqn", "league")), "",
        f"League / DQN team: **{ratio:.2f}** (target: at least 0.80).", "",
        "Battles the league's members played during the league measurements (finished or under way at the end): "
        + ", ".join(f"{member} {count}" for member, count in sorted(drawn.items())) + ".",
    ]
    print("\n".join(lines))
    if not args.no_write:
        write_results("bench_league", "\n".join(lines) + "\n", result, indent=1)
    return result


if __name__ == "__main__":
    main()
