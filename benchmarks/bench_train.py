"""
Training throughput of every learner of the comparison, in float32 and on the fast path, side by side in one run.

Rows (the battle: ``make_battle_vec_env``, 8 v 8, map 12, ``n_envs`` 4 = 32 slots, seed 0, against the shipped
frozen DQN team, which every run of the reproduction trains against; ``--opponent random`` for the battle alone):

1. ``CoolmanPPO("CnnPolicy")``: GridCNN actor, the critic's own GridCNN, the heat-diffused critic, the target critic;
2. SB3 ``PPO`` with ``GridCNN`` and separate actor/critic encoders (the like-for-like reference);
3. SB3 ``PPO`` with ``GridCNN`` and one shared encoder;
4. ``DGN("CnnPolicy")`` with its reference replay ratio (one 128-group update per stored joint transition);
5. ``BattleDQN`` (SB3's DQN) with ``GridCNN``, the battle-8v8 preset's replay ratio.

Columns (modes): ``fp32, 1 thread`` (the baseline, the code as the speed issue found it: ``precision="fp32"``,
GridCNN without autocast, Adam as SB3 builds it, the opponent team asked copy by copy, ``batch_opponents=False``,
DGN's relation layers gathering keys and values),
``fast, 1 thread`` (the defaults: ``precision="auto"``, which is bfloat16 autocast of the encoders on a CPU with
native bfloat16 such as the AMX one the speed issue was measured on, float32 on others, fused Adam, the rollout
changes, one opponent forward pass for all copies, DGN's dense attention for small groups; SB3's PPO/DQN get the
encoder's part through ``GridCNN(precision="auto")``), and ``fast, 2 threads``. Every timed run builds a fresh env
and model, warms it up (not timed), then times ``learn``; runs are interleaved and the order rotates every round so
that machine noise hits all alike; medians are reported, and ratios are medians of per-round ratios.

Also measured: the encoder's own cost (GridCNN forward and forward + backward on 1,024 observations, fp32 and bf16
on one thread, the fast path's precision on two), from which the bound on CoolmanPPO's throughput follows (see the
report; the two-thread times say how far two cores speed up the encoder itself), and a small MLP env (PettingZoo
MPE ``simple_spread``, N = 3, 8 copies) where the group critic's small ops, not encoders, are the cost: CoolmanPPO
against SB3 PPO with the same networks, batch and one thread. Usage::

    python benchmarks/bench_train.py                   # writes benchmarks/results/bench_train.{md,json}
    python benchmarks/bench_train.py --opponent random     # the battle alone: bench_train_random_opponent.{md,json}
    python benchmarks/bench_train.py --repeats 1 --no-write

A CPU with AMX writes the plain names; one with AVX-512 BF16 alone adds ``_avx512_bf16``, one without native
bfloat16 ``_no_native_bf16`` (e.g. ``bench_train_no_native_bf16.md``), so that each kind of CPU keeps its results.
"""

import argparse
import contextlib
import os
import platform
import statistics
import sys
import time
from typing import Any, Callable, Dict, Iterator, List

import torch as th
from _harness import commit, load_average, median_ms, write_results

N_AGENTS, N_OPPONENTS, MAP_SIZE, N_ENVS = 8, 8, 12, 4
N_SLOTS = N_ENVS * N_AGENTS
CONFIGS = ["CoolmanPPO", "PPO separate encoders", "PPO shared encoder", "DGN", "DQN"]
MODES = {"fp32, 1 thread": ("fp32", 1), "fast, 1 thread": ("auto", 1), "fast, 2 threads": ("auto", 2)}
#: the opponent team of the battle rows (``--opponent``)
OPPONENT_DEFAULT = "dqn"
OPPONENT = OPPONENT_DEFAULT
#: PPO-style hyperparameters of the battle rows (batch and epochs as the battle-8v8 presets; shorter rollouts)
N_STEPS, BATCH_SIZE, N_EPOCHS = 64, 512, 4


def battle_env(seed: int, batch_opponents: bool = True) -> Any:
    from sb3_coolman.envs import make_battle_vec_env

    return make_battle_vec_env(n_envs=N_ENVS, seed=seed, n_agents=N_AGENTS, n_opponents=N_OPPONENTS, map_size=MAP_SIZE,
                               opponent=OPPONENT, batch_opponents=batch_opponents)


def make_model(name: str, precision: str, seed: int) -> Any:
    """
    A fresh model of configuration ``name`` on a fresh battle.

    :param name: one of ``CONFIGS``.
    :param precision: ``"fp32"`` (baseline) or ``"auto"`` (the fast path).
    :param seed: seed of the env and the model.
    :return: the model.
    """
    from stable_baselines3 import PPO

    from sb3_coolman.baselines import DGN, BattleDQN
    from sb3_coolman.common.precision import fast_adam_kwargs
    from sb3_coolman.common.torch_layers import GridCNN
    from sb3_coolman.coolman import CoolmanPPO

    fast = precision != "fp32"
    env = battle_env(seed, batch_opponents=fast)
    # the baseline is Adam as SB3 builds it (a loop over tensors); the fast path is the project's default (fused), which
    # the SB3 learners get as ppo.yml/dqn.yml give it to them (optimizer_kwargs=fast_adam_kwargs())
    baseline_adam = dict(optimizer_kwargs=fast_adam_kwargs("cpu") if fast else dict(foreach=False, fused=False))
    on_policy = dict(n_steps=N_STEPS, batch_size=BATCH_SIZE, n_epochs=N_EPOCHS, seed=seed, device="cpu")
    grid = dict(features_extractor_class=GridCNN, features_extractor_kwargs=dict(precision=precision))
    if name == "CoolmanPPO":
        return CoolmanPPO("CnnPolicy", env, precision=precision, policy_kwargs=baseline_adam, **on_policy)
    if name.startswith("PPO"):
        share = name == "PPO shared encoder"
        return PPO("MlpPolicy", env, policy_kwargs=dict(**grid, share_features_extractor=share, **baseline_adam), **on_policy)
    if name == "DGN":
        # the battle-8v8 preset: reference replay ratio (store and train every third step, one update per stored group)
        return DGN("CnnPolicy", env, precision=precision, learning_starts=0, buffer_size=20_000, seed=seed, device="cpu",
                   policy_kwargs=baseline_adam)
    # the battle-8v8 preset's DQN: batch 256, a gradient step every 4 env calls
    return BattleDQN("MlpPolicy", env, learning_starts=0, buffer_size=20_000, batch_size=256, train_freq=4,
                     learning_rate=1e-4, gamma=0.96, policy_kwargs=dict(**grid, **baseline_adam), seed=seed, device="cpu")


@contextlib.contextmanager
def code_as_found(baseline: bool) -> Iterator[None]:
    """
    For the baseline column, the code paths the speed issue found that are not arguments of the learners: DGN's
    relation layers gathering every neighbour's keys and values (now dense attention for small groups).

    :param baseline: switch to those paths for the duration (``False``: the code as it is).
    """
    from sb3_coolman.baselines import dgn_policies

    dense_limit = dgn_policies.DENSE_ATTENTION_MAX_AGENTS
    if baseline:
        dgn_policies.DENSE_ATTENTION_MAX_AGENTS = 0
    try:
        yield
    finally:
        dgn_policies.DENSE_ATTENTION_MAX_AGENTS = dense_limit


def timed_learn(model: Any, warmup: int, total: int) -> Dict[str, float]:
    """
    ``model.learn(warmup)`` (not timed: first-call costs, replay buffers filling), then time ``learn(total)``.

    :return: wall-clock seconds, this process's CPU seconds, agent-steps per wall-clock second and per CPU second.
    """
    model.learn(warmup)
    start, cpu_start = time.perf_counter(), time.process_time()
    model.learn(total, reset_num_timesteps=False)
    seconds, cpu_seconds = time.perf_counter() - start, time.process_time() - cpu_start
    return dict(seconds=seconds, cpu_seconds=cpu_seconds, agent_steps_per_s=total / seconds,
                agent_steps_per_cpu_s=total / cpu_seconds)


def steps_of(name: str, rollouts: int) -> tuple[int, int]:
    """(warm-up, timed) agent-steps of a configuration: whole rollouts for PPO, multiples of 3 env calls off-policy."""
    if name == "DQN":
        # 8 x DGN's window: DQN's 24 x rollouts env calls took under a second, too short to time on a shared machine
        return 24 * N_SLOTS, rollouts * 8 * 24 * N_SLOTS
    if name == "DGN":
        return 24 * N_SLOTS, rollouts * 24 * N_SLOTS
    return N_STEPS * N_SLOTS, rollouts * N_STEPS * N_SLOTS


def run_battle(args: argparse.Namespace, log: Callable[[str], None]) -> Dict[str, Dict[str, List[Dict[str, float]]]]:
    runs = {name: {mode: [] for mode in MODES} for name in CONFIGS}
    cells = [(name, mode) for name in CONFIGS for mode in MODES]
    for repeat in range(args.repeats):
        shift = repeat % len(cells)
        for name, mode in cells[shift:] + cells[:shift]:
            precision, threads = MODES[mode]
            th.set_num_threads(threads)
            with code_as_found(precision == "fp32"):
                model = make_model(name, precision, args.seed)
                warmup, total = steps_of(name, args.rollouts)
                result = timed_learn(model, warmup, total)
            model.env.close()
            runs[name][mode].append(result)
            log(f"round {repeat + 1}/{args.repeats} {name} [{mode}]: {result['agent_steps_per_s']:.0f} agent-steps/s")
    th.set_num_threads(1)
    return runs


def encoder_costs(repeats: int = 7) -> Dict[str, float]:
    """
    Wall-clock milliseconds of GridCNN on 1,024 battle observations: forward and forward + backward, fp32 and bf16 on
    one thread, and the fast path's precision (``precision.auto_cpu_precision``) on two threads (how far the encoder itself
    scales on this machine's two cores). Where bfloat16 is only emulated (no AMX or AVX-512 BF16) it is timed with
    fewer repeats: it is there to show why ``"auto"`` keeps float32.
    """
    from gymnasium import spaces

    from sb3_coolman.common.precision import auto_cpu_precision
    from sb3_coolman.common.torch_layers import GridCNN

    space = spaces.Box(0.0, 2.0, shape=(13, 13, 9))
    observations = th.rand(1024, 13, 13, 9)
    fast = auto_cpu_precision()
    costs: Dict[str, Any] = {"fast_precision": fast}
    for precision, threads in (("fp32", 1), ("bf16", 1), (fast, 2)):
        th.set_num_threads(threads)
        encoder = GridCNN(space, precision=precision)
        suffix = "" if threads == 1 else f"_{threads}_threads"
        def forward(encoder: Any = encoder) -> None:
            with th.no_grad():
                encoder(observations)

        def forward_backward(encoder: Any = encoder) -> None:
            encoder(observations).sum().backward()

        emulated = precision != fast and precision == "bf16"
        for kind, call in (("forward", forward), ("forward_backward", forward_backward)):
            costs[f"{precision}_{kind}{suffix}_ms"] = median_ms(call, repeats=3 if emulated else repeats,
                                                                warmup=1 if emulated else 2)
    th.set_num_threads(1)
    return costs


def mpe_env(n_copies: int = 8) -> Any:
    """MPE simple_spread (N = 3, 25 steps, discrete actions) as SuperSuit's SB3 vec env of 3 * n_copies slots."""
    import supersuit as ss

    try:
        from mpe2 import simple_spread_v4 as simple_spread
    except ImportError:  # older PettingZoo ships MPE itself
        from pettingzoo.mpe import simple_spread_v3 as simple_spread
    env = simple_spread.parallel_env(N=3, max_cycles=25, continuous_actions=False)
    return ss.concat_vec_envs_v1(ss.pettingzoo_env_to_vec_env_v1(env), n_copies, num_cpus=0, base_class="stable_baselines3")


def run_mpe(args: argparse.Namespace, log: Callable[[str], None]) -> Dict[str, List[Dict[str, float]]]:
    """CoolmanPPO against SB3 PPO on simple_spread: the same MLP networks (64, 64), batch and epochs, one thread."""
    from stable_baselines3 import PPO

    from sb3_coolman.coolman import CoolmanPPO

    th.set_num_threads(1)
    hyper = dict(n_steps=128, batch_size=384, n_epochs=4, device="cpu")
    runs: Dict[str, List[Dict[str, float]]] = {"CoolmanPPO": [], "PPO": []}
    order = list(runs)
    for repeat in range(args.mpe_repeats):
        for name in order[repeat % 2 :] + order[: repeat % 2]:
            env = mpe_env()
            if name == "CoolmanPPO":
                model = CoolmanPPO("MlpPolicy", env, n_agents=3, **hyper)
            else:
                model = PPO("MlpPolicy", env, **hyper)
            result = timed_learn(model, 128 * env.num_envs, args.mpe_rollouts * 128 * env.num_envs)
            runs[name].append(result)
            log(f"round {repeat + 1}/{args.mpe_repeats} simple_spread {name}: {result['agent_steps_per_s']:.0f} agent-steps/s")
    return runs


def median_ratio(first: List[Dict[str, float]], second: List[Dict[str, float]], key: str = "agent_steps_per_s") -> float:
    return statistics.median(a[key] / b[key] for a, b in zip(first, second))


def summarise(battle: Dict[str, Any], mpe: Dict[str, Any], costs: Dict[str, float]) -> Dict[str, Any]:
    median = {name: {mode: statistics.median(r["agent_steps_per_s"] for r in runs) for mode, runs in modes.items()}
              for name, modes in battle.items()}
    speedup = {name: {mode: median_ratio(modes[mode], modes["fp32, 1 thread"]) for mode in MODES}
               for name, modes in battle.items()}
    coolman_over_separate = {mode: median_ratio(battle["CoolmanPPO"][mode], battle["PPO separate encoders"][mode])
                             for mode in MODES}
    # the encoders' floor: per agent-step, n_epochs fwd+bwd of 2 encoders (actor, critic) in training, plus one forward
    # of each in the rollout (actor per step, target critic batched afterwards); the fast path's costs on one core
    # (results of runs before fast_precision was recorded were all bf16, on a CPU with AMX)
    fast = costs.get("fast_precision", "bf16")
    core_ms_per_step = (N_EPOCHS * 2 * costs[f"{fast}_forward_backward_ms"] + 2 * costs[f"{fast}_forward_ms"]) / 1024
    bound_two_cores = 2 * 1000 / core_ms_per_step
    bound_one_core = 1000 / core_ms_per_step
    # the same floor with the encoders' own two-thread times: what two cores give the encoder here, not twice one
    two_thread_ms_per_step = (N_EPOCHS * 2 * costs.get(f"{fast}_forward_backward_2_threads_ms", float("nan"))
                              + 2 * costs.get(f"{fast}_forward_2_threads_ms", float("nan"))) / 1024
    bound_two_threads = 1000 / two_thread_ms_per_step
    return dict(
        median_agent_steps_per_s=median,
        speedup_over_fp32_one_thread=speedup,
        coolman_over_ppo_separate=coolman_over_separate,
        encoder_costs_ms=costs,
        core_ms_per_agent_step=core_ms_per_step,
        bound_agent_steps_per_s=dict(one_core=bound_one_core, two_cores=bound_two_cores,
                                     two_threads_measured=bound_two_threads),
        share_of_bound=dict(one_thread=median["CoolmanPPO"]["fast, 1 thread"] / bound_one_core,
                            two_threads=median["CoolmanPPO"]["fast, 2 threads"] / bound_two_cores,
                            two_threads_measured=median["CoolmanPPO"]["fast, 2 threads"] / bound_two_threads),
        mpe_median=({name: statistics.median(r["agent_steps_per_s"] for r in runs) for name, runs in mpe.items()}
                    if mpe else {}),
        mpe_coolman_over_ppo=median_ratio(mpe["CoolmanPPO"], mpe["PPO"]) if mpe else None,
        mpe_round_ratios=([a["agent_steps_per_s"] / b["agent_steps_per_s"] for a, b in zip(mpe["CoolmanPPO"], mpe["PPO"])]
                          if mpe else []),
    )


GOALS = {"CoolmanPPO": 4.0, "DGN": 4.0, "DQN": 3.0}
PRECISION_NAMES = {"fp32": "float32", "bf16": "bfloat16"}


def two_thread_lines(costs: Dict[str, float], bound: Dict[str, float], share: Dict[str, float]) -> List[str]:
    """The bound with the encoder's own two-thread times (absent from results of runs before it was measured)."""
    fast = costs.get("fast_precision", "bf16")
    if f"{fast}_forward_backward_2_threads_ms" not in costs:
        return []
    scaling = costs[f"{fast}_forward_backward_ms"] / costs[f"{fast}_forward_backward_2_threads_ms"]
    return [
        f"The encoder itself on two threads: {PRECISION_NAMES[fast]} forward + backward "
        f"{costs[f'{fast}_forward_backward_2_threads_ms']:.0f} ms, a {scaling:.2f}x speed-up over one thread"
        + (" (two cores do not double it here)" if scaling < 1.8 else "") + ", forward "
        f"{costs[f'{fast}_forward_2_threads_ms']:.0f} ms. With those times the encoders cap two threads at "
        f"{bound['two_threads_measured']:,.0f} agent-steps/s; CoolmanPPO with two threads reaches "
        f"{share['two_threads_measured']:.0%} of that.",
        "",
    ]


def goal_against_bound_lines(median: Dict[str, Dict[str, float]], bound: Dict[str, float]) -> List[str]:
    """Whether CoolmanPPO's speed-up goal fits under the encoders' two-core bound at all on this machine."""
    baseline = median["CoolmanPPO"]["fp32, 1 thread"]
    ceiling = bound["two_cores"] / baseline
    if ceiling >= GOALS["CoolmanPPO"]:
        return []
    return [
        f"Here the goal is out of reach whatever the code does: {GOALS['CoolmanPPO']:.0f}x the float32 one-thread "
        f"figure would be {GOALS['CoolmanPPO'] * baseline:,.0f} agent-steps/s, and the encoders alone cap two cores "
        f"at {bound['two_cores']:,.0f} ({ceiling:.2f}x). Only fewer multiply-adds per agent-step (the "
        "hyperparameters below) or faster arithmetic (native bfloat16, a GPU) move it.",
        "",
    ]


def markdown(results: Dict[str, Any]) -> str:
    machine, summary = results["machine"], results["summary"]
    median, speedup = summary["median_agent_steps_per_s"], summary["speedup_over_fp32_one_thread"]
    lines = [
        "# Training throughput: float32 against the fast path",
        "",
        f"Command: `{results['command']}` ({results['settings']['repeats']} interleaved rounds, order rotated, medians; "
        f"{machine['cpu_count']} CPUs ({machine.get('cpu_model', 'model not recorded')}, {machine['cpu_flags']}), "
        f"Python {machine['python']}, torch {machine['torch']}, "
        f"stable-baselines3 {machine['stable_baselines3']}; load average {machine['load_start'][0]:.1f} at the start, "
        f"{machine['load_end'][0]:.1f} at the end; commit {results['commit']}).",
        "",
        f"Battle: `make_battle_vec_env(n_envs={N_ENVS}, n_agents={N_AGENTS}, n_opponents={N_OPPONENTS}, map_size={MAP_SIZE})`"
        f", opponent `{results['settings'].get('opponent', 'random')}` (the baseline asks it copy by copy, the fast path "
        f"once per step for all copies). PPO rows: n_steps {N_STEPS}, batch {BATCH_SIZE}, {N_EPOCHS} epochs, "
        f"{results['settings']['rollouts']} timed rollouts after one warm-up rollout. DGN: the reference replay ratio "
        "(every third step stored, one 128-group update per stored joint transition; the baseline's relation layers "
        "gather the neighbours' keys and values, the fast path's use dense attention); DQN: batch 256 every 4 env calls "
        "(the battle-8v8 preset); DGN times 24 x rollouts env calls, DQN 8 times as many, after 24 warm-up calls. "
        "Agent-steps per wall-clock second.",
        "",
        "| learner | " + " | ".join(MODES) + " | speed-up, fast 1 thread | speed-up, fast 2 threads | goal |",
        "| --- |" + " ---: |" * (len(MODES) + 3),
    ]
    for name in CONFIGS:
        goal = GOALS.get(name)
        cells = [f"{median[name][mode]:,.0f}" for mode in MODES]
        best = max(speedup[name]["fast, 1 thread"], speedup[name]["fast, 2 threads"])
        verdict = "" if goal is None else f">= {goal:.0f}x: {'met' if best >= goal else 'not met'} ({best:.2f}x)"
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {speedup[name]['fast, 1 thread']:.2f}x | "
                     f"{speedup[name]['fast, 2 threads']:.2f}x | {verdict} |")
    ratio = summary["coolman_over_ppo_separate"]
    costs = summary["encoder_costs_ms"]
    bound = summary["bound_agent_steps_per_s"]
    share = summary["share_of_bound"]
    lines += [
        "",
        "Speed-ups are medians of per-round ratios against the same learner's `fp32, 1 thread` run of that round.",
        "",
        "CoolmanPPO / PPO with separate encoders, same mode (goal >= 0.9 under the same precision): "
        + ", ".join(f"{mode}: **{value:.2f}**" for mode, value in ratio.items()) + ".",
        "",
        "## The bound",
        "",
        f"GridCNN (Table 3's encoder) on 1,024 observations, one thread: float32 forward {costs['fp32_forward_ms']:.0f} ms, "
        f"forward + backward {costs['fp32_forward_backward_ms']:.0f} ms; bfloat16 forward {costs['bf16_forward_ms']:.0f} ms, "
        f"forward + backward {costs['bf16_forward_backward_ms']:.0f} ms"
        + ("" if costs.get("fast_precision", "bf16") == "bf16" else
           " (emulated: this CPU has no native bfloat16, so `precision=\"auto\"` keeps float32 and so does the bound)")
        + f". Per agent-step CoolmanPPO runs {N_EPOCHS} epochs of "
        f"forward + backward through two encoders (actor and critic) and one forward of each in the rollout, in "
        f"{PRECISION_NAMES[costs.get('fast_precision', 'bf16')]}: "
        f"{summary['core_ms_per_agent_step']:.2f} core-ms, so the encoders alone cap it at {bound['one_core']:,.0f} "
        f"agent-steps/s on one core and {bound['two_cores']:,.0f} on two. Measured: {share['one_thread']:.0%} of the "
        f"one-core bound with one thread, {share['two_threads']:.0%} of the two-core bound with two (goal 80%). The "
        "rest is the battle and the opponent, the heat critic, the losses and Adam, and, with two threads, the "
        "battle's single-threaded share and the threads' synchronisation on small ops.",
        "",
        *two_thread_lines(costs, bound, share),
        *goal_against_bound_lines(median, bound),
        "What moves the bound: it is proportional to `n_epochs` (4 here, SB3's default 10 would cut it by 2.4x) and to "
        "the number of encoders: `share_features_extractor=True` (one encoder for actor and critic) halves the "
        "encoder work, at the cost of value gradients steering the actor's features.",
        "",
    ]
    if summary["mpe_coolman_over_ppo"] is not None:
        mpe = summary["mpe_median"]
        value = summary["mpe_coolman_over_ppo"]
        settings = results["settings"]
        # results written before the simple_spread rows had their own settings timed 4 rollouts, as many rounds
        mpe_rollouts, mpe_repeats = settings.get("mpe_rollouts", 4), settings.get("mpe_repeats", settings["repeats"])
        round_ratios = summary.get("mpe_round_ratios") or []
        spread = f" (per round {min(round_ratios):.2f} to {max(round_ratios):.2f})" if round_ratios else ""
        lines += [
            "## A small MLP env: MPE simple_spread (N = 3)",
            "",
            f"8 copies (24 slots), n_steps 128, batch 384, 4 epochs, MLP (64, 64) actor and critic, one thread, "
            f"{mpe_repeats} interleaved rounds of {mpe_rollouts} timed rollouts after one warm-up: CoolmanPPO "
            f"{mpe['CoolmanPPO']:,.0f} agent-steps/s, SB3 PPO {mpe['PPO']:,.0f}; ratio **{value:.2f}**{spread} "
            f"(goal >= 0.8: {'met' if value >= 0.8 else 'not met'}).",
            "",
        ]
    lines += [
        "## Threads",
        "",
        "Two threads speed up one training alone on an idle machine (the `fast, 2 threads` column), but two trainings "
        "at a time with one thread each do more work in all, and on a busy machine two intra-op threads stall each "
        "other's small ops (the heat critic at N = 1000 was measured at 160 ms with one thread and 1-3 s with two "
        "while other work ran). `examples/train.py` and `tuning/tune.py` therefore default to one thread "
        "(`--num-threads 0`: all cores).",
        "",
    ]
    return "\n".join(lines)


def cpu_flags() -> str:
    from sb3_coolman.common.precision import cpu_has_native_bf16

    return "native bfloat16" if cpu_has_native_bf16() else "no native bfloat16"


def main(argv: List[str] = None) -> Dict[str, Any]:
    global OPPONENT
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rollouts", type=int, default=2, help="timed rollouts per run")
    parser.add_argument("--repeats", type=int, default=3, help="timed runs per cell (median reported)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-mpe", action="store_true", help="skip the simple_spread rows")
    # a simple_spread rollout takes about a second: with 4 timed, the per-round CoolmanPPO/PPO ratios of two runs on
    # this shared machine ranged from 0.68 to 0.99, so these rows time longer runs and more rounds than the battle's
    parser.add_argument("--mpe-rollouts", type=int, default=16, help="timed simple_spread rollouts per run")
    parser.add_argument("--mpe-repeats", type=int, default=5, help="simple_spread runs per learner (median reported)")
    parser.add_argument("--no-write", action="store_true", help="print only, do not write benchmarks/results")
    parser.add_argument("--opponent", default=OPPONENT, choices=["dqn", "random", "scripted"],
                        help="the battle's opponent team (default: the frozen DQN team the reproduction trains against)")
    args = parser.parse_args(argv)
    OPPONENT = args.opponent

    import stable_baselines3

    from sb3_coolman.common.precision import cpu_model_name

    load_start = load_average()
    costs = encoder_costs()
    battle = run_battle(args, print)
    mpe = {} if args.no_mpe else run_mpe(args, print)
    load_end = load_average()
    results = dict(
        command="python benchmarks/bench_train.py" + ("" if not argv else " " + " ".join(argv)),
        commit=commit(),
        machine=dict(platform=platform.platform(), cpu_count=os.cpu_count(), cpu_model=cpu_model_name(), cpu_flags=cpu_flags(),
                     python=platform.python_version(), torch=th.__version__,
                     stable_baselines3=stable_baselines3.__version__, load_start=load_start, load_end=load_end),
        settings=dict(rollouts=args.rollouts, repeats=args.repeats, seed=args.seed, opponent=args.opponent,
                      mpe_rollouts=args.mpe_rollouts, mpe_repeats=args.mpe_repeats),
        runs=dict(battle=battle, mpe=mpe),
        summary=summarise(battle, mpe, costs),
    )
    report = markdown(results)
    print(report)
    if not args.no_write:
        # the default opponent's results under the plain name, another opponent's beside them; other kinds of CPU
        # beside those of the CPU with AMX the speed issue was measured on
        from sb3_coolman.common.precision import cpu_bf16_support

        stem = "bench_train" if args.opponent == OPPONENT_DEFAULT else f"bench_train_{args.opponent}_opponent"
        stem += {"amx": "", "avx512_bf16": "_avx512_bf16", "none": "_no_native_bf16"}[cpu_bf16_support()]
        write_results(stem, report, results)
    return results


if __name__ == "__main__":
    main(sys.argv[1:])
