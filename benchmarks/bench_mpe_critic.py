"""
CoolmanPPO's critics against SB3's PPO on MPE simple_spread, with the diagnostics that tell why they differ.

Every run: ``simple_spread_v4`` (discrete actions, 25-step episodes) through ``make_parallel_vec_env``, 8 copies,
``n_steps=128``, ``batch_size = 128 * N``, 10 epochs, lr 3e-4 (the ``simple-spread-n3`` presets), one torch thread.
Score: the mean per-agent episode return of the training episodes that end in the last fifth of the budget.
A uniformly random team gives the floor.

Diagnostics, per rollout: the raw advantages' standard deviation per agent; how much of the variance of agent i's
advantage its own action explains and how much a teammate's action explains (the correlation ratio eta^2 over the
five discrete actions); after each update the policy entropy, the explained variance, the value loss and, for the
heat critic, the diffusion times and the kernel's self-weight (the mean of H_ii over the rows of the kept kernel,
normalised to sum 1).

.. code-block:: bash

    python benchmarks/bench_mpe_critic.py --n-agents 3 6 --seeds 0 1 2 3 4 --jobs 2 \\
        --variants ppo heat heat-paper local ippo --out benchmarks/results/mpe_critic

Runs already in ``--out``/runs are kept (the script resumes); ``--summary-only`` rewrites the tables alone.
"""

import argparse
import copy
import json
import math
import multiprocessing
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any, Optional

import numpy as np
from _harness import cpu_flags
from stable_baselines3.common.vec_env import VecEnvWrapper

from sb3_coolman.common.files import write_text_atomically

#: Each variant: the algorithm and its keyword arguments beyond the shared settings (``T1``: the paper's reading of the
#: kernel, diffusion time 1, where a screening variant was measured with it).
#:
#: - the table: ``ppo`` (SB3's PPO), ``ippo`` (CoolmanPPO configured as SB3's PPO: each agent's own value, the target
#:   copied at every step, SB3's sample shuffling), ``local`` (each agent's own value with CoolmanPPO's soft target and
#:   whole-group minibatches), ``heat-paper`` (the heat critic at diffusion time 1), ``heat`` (CoolmanPPO's default);
#: - diagnostics: ``ppo-normreward`` (SB3's PPO whose critic can fit: rewards scaled by VecNormalize), ``ppo-relu`` and
#:   ``local-relu`` (ReLU networks, whose critics fit too), ``heat-nomix`` (the heat critic's value head without
#:   mixing: a fixed diffusion time of 0.001);
#: - the remedies screened at N = 6 (2 seeds each; the rest of the names say what changes).
T1 = dict(diffusion_time=1.0)
VARIANTS: dict[str, dict[str, Any]] = {
    "ppo": dict(algo="ppo"),
    "ippo": dict(
        algo="coolman_ppo", tau=1.0, policy_kwargs=dict(critic="local"), rollout_buffer_kwargs=dict(whole_groups=False)
    ),
    "local": dict(algo="coolman_ppo", policy_kwargs=dict(critic="local")),
    "heat-paper": dict(algo="coolman_ppo", policy_kwargs=T1),
    "heat": dict(algo="coolman_ppo"),
    "ppo-normreward": dict(algo="ppo", normalize_reward=True),
    "ppo-relu": dict(algo="ppo", policy_kwargs=dict(activation_fn="relu")),
    "local-relu": dict(algo="coolman_ppo", policy_kwargs=dict(critic="local", activation_fn="relu")),
    "heat-nomix": dict(algo="coolman_ppo", policy_kwargs=dict(diffusion_time=1e-3, learn_diffusion_time=False)),
    # screened remedies and probes
    "local-tau1": dict(algo="coolman_ppo", tau=1.0, policy_kwargs=dict(critic="local")),
    "ippo-relu": dict(
        algo="coolman_ppo", tau=1.0, policy_kwargs=dict(critic="local", activation_fn="relu"),
        rollout_buffer_kwargs=dict(whole_groups=False),
    ),
    "local-relu-deep": dict(
        algo="coolman_ppo",
        policy_kwargs=dict(critic="local", activation_fn="relu", net_arch=dict(pi=[64, 64], vf=[64, 64, 64])),
    ),
    "heat-tau1": dict(algo="coolman_ppo", tau=1.0, policy_kwargs=T1),
    "heat-relu": dict(algo="coolman_ppo", policy_kwargs=dict(activation_fn="relu", **T1)),
    "heat-nomix-relu": dict(
        algo="coolman_ppo", policy_kwargs=dict(diffusion_time=1e-3, learn_diffusion_time=False, activation_fn="relu")
    ),
    "heat-gate": dict(algo="coolman_ppo", policy_kwargs=dict(critic_kwargs=dict(own_value_gate=True), **T1)),
    "heat-gate-relu": dict(
        algo="coolman_ppo", policy_kwargs=dict(activation_fn="relu", critic_kwargs=dict(own_value_gate=True), **T1)
    ),
    "heat-tanh": dict(algo="coolman_ppo", policy_kwargs=dict(critic_kwargs=dict(activation_fn="tanh"), **T1)),
    "heat-linear": dict(algo="coolman_ppo", policy_kwargs=dict(critic_kwargs=dict(activation_fn="identity"), **T1)),
    "heat-linear-t0.05": dict(
        algo="coolman_ppo", policy_kwargs=dict(diffusion_time=0.05, critic_kwargs=dict(activation_fn="identity"))
    ),
    "heat-linear-relu": dict(
        algo="coolman_ppo",
        policy_kwargs=dict(activation_fn="relu", critic_kwargs=dict(activation_fn="identity"), **T1),
    ),
    "heat-linear-relu-t0.05": dict(
        algo="coolman_ppo",
        policy_kwargs=dict(activation_fn="relu", diffusion_time=0.05, critic_kwargs=dict(activation_fn="identity")),
    ),
    "heat-lambda1": dict(algo="coolman_ppo", gae_lambda=1.0, policy_kwargs=T1),
    "heat-nobootstrap": dict(algo="coolman_ppo", truncation_is_terminal=True, policy_kwargs=T1),
    "ppo-normreward-lambda1": dict(algo="ppo", normalize_reward=True, gae_lambda=1.0),
    "ppo-normreward-nobootstrap": dict(algo="ppo", normalize_reward=True, truncation_is_terminal=True),
}

N_COPIES = 8
N_STEPS = 128


def make_env(n_agents: int, seed: int, continuous: bool = False):
    from mpe2 import simple_spread_v4

    from sb3_coolman.envs import make_parallel_vec_env

    def env_fn():
        return simple_spread_v4.parallel_env(N=n_agents, max_cycles=25, continuous_actions=continuous)

    return make_parallel_vec_env(env_fn, n_envs=N_COPIES, seed=seed)


class TruncationIsTerminal(VecEnvWrapper):
    """Time limits read as terminal: no bootstrap, so the critic estimates the 25-step return-to-go."""

    def reset(self):
        return self.venv.reset()

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        for info in infos:
            info.pop("TimeLimit.truncated", None)
        return obs, rewards, dones, infos


def correlation_ratio(values: np.ndarray, categories: np.ndarray) -> float:
    """
    eta^2: the share of the variance of ``values`` explained by the mean within each category.

    Shapes:
        - values, categories: (n,)
    """
    total = values.var()
    if total <= 0:
        return 0.0
    means = np.zeros(int(categories.max()) + 1)
    counts = np.bincount(categories, minlength=len(means))
    np.add.at(means, categories, values)
    means = means / np.maximum(counts, 1)
    return float(((means[categories] - values.mean()) ** 2).mean() / total)


def advantage_diagnostics(advantages: np.ndarray, actions: np.ndarray, n_agents: int) -> dict[str, float]:
    """
    Shapes:
        - advantages: (n_steps, n_slots); actions: (n_steps, n_slots), slot = copy * n_agents + agent
    """
    n_steps, n_slots = advantages.shape
    # (n_steps, n_slots) -> (n_steps, n_copies, n_agents) -> (n_steps * n_copies, n_agents): one row per group
    grouped_adv = advantages.reshape(n_steps, n_slots // n_agents, n_agents).reshape(-1, n_agents)
    grouped_act = actions.reshape(n_steps, n_slots // n_agents, n_agents).reshape(-1, n_agents).astype(int)
    own = [correlation_ratio(grouped_adv[:, i], grouped_act[:, i]) for i in range(n_agents)]
    mates = [
        correlation_ratio(grouped_adv[:, i], grouped_act[:, j]) for i in range(n_agents) for j in range(n_agents) if j != i
    ]
    return dict(
        advantage_std=float(grouped_adv.std(axis=0).mean()),
        eta2_own_action=float(np.mean(own)),
        eta2_teammate_action=float(np.mean(mates)) if mates else 0.0,
    )


def heat_self_weight(model, observations: np.ndarray) -> Optional[float]:
    """Mean normalised self-weight H_ii / sum_j H_ij of the online critic's kept kernel on one rollout step batch."""
    import torch as th
    from stable_baselines3.common.preprocessing import preprocess_obs

    heat = getattr(model.policy, "heat_critic", None)
    if heat is None:
        return None
    with th.no_grad():
        obs = th.as_tensor(observations, dtype=th.float32)
        critic = model.policy.critic
        features = critic.features_extractor(preprocess_obs(obs, model.policy.observation_space))
        latent = critic.latent_net(features)
        embeddings = latent.view(-1, model.n_agents, latent.shape[-1])
        kernel = heat.kernel(embeddings)  # (B, M, N, N)
        diagonal = kernel.diagonal(dim1=-2, dim2=-1)
        return float((diagonal / kernel.sum(-1).clamp_min(1e-12)).mean())


def run_one(task: dict[str, Any]) -> dict[str, Any]:
    """Train one (variant, N, seed) and return its record."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import torch as th
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback

    from sb3_coolman import CoolmanPPO

    th.set_num_threads(1)
    variant, n_agents, seed, budget = task["variant"], task["n_agents"], task["seed"], task["budget"]
    spec = copy.deepcopy(VARIANTS[variant])
    algo = spec.pop("algo")
    activations = dict(relu=th.nn.ReLU, tanh=th.nn.Tanh, identity=th.nn.Identity)
    policy_kwargs = spec.get("policy_kwargs", {})
    for options in (policy_kwargs, policy_kwargs.get("critic_kwargs", {})):
        if isinstance(options.get("activation_fn"), str):
            options["activation_fn"] = activations[options["activation_fn"]]
    continuous = task.get("continuous", False)
    env = make_env(n_agents, seed, continuous)
    if spec.pop("truncation_is_terminal", False):
        env = TruncationIsTerminal(env)
    if spec.pop("normalize_reward", False):
        from stable_baselines3.common.vec_env import VecNormalize

        # rewards scaled by the running std of the discounted return (the monitor inside still records raw returns)
        env = VecNormalize(env, norm_obs=False, norm_reward=True, gamma=0.99)
    common = dict(n_steps=N_STEPS, batch_size=128 * n_agents, n_epochs=10, learning_rate=3e-4, gamma=0.99,
                  gae_lambda=0.95, clip_range=0.2, ent_coef=0.0, vf_coef=0.5, max_grad_norm=0.5, seed=seed, verbose=0)
    model = (PPO if algo == "ppo" else CoolmanPPO)("MlpPolicy", env, **{**common, **spec})

    episodes: list[tuple[int, float]] = []
    rollouts: list[dict[str, float]] = []
    updates: list[dict[str, float]] = []

    class Recorder(BaseCallback):
        def _on_step(self) -> bool:
            for info in self.locals["infos"]:
                if "episode" in info:
                    episodes.append((self.num_timesteps, float(info["episode"]["r"])))
            return True

        def _on_rollout_end(self) -> None:
            buffer = self.model.rollout_buffer
            if continuous:  # eta^2 needs action categories: the advantage spread alone
                record = dict(advantage_std=float(buffer.advantages.std(axis=0).mean()), eta2_own_action=math.nan,
                              eta2_teammate_action=math.nan)
            else:
                record = advantage_diagnostics(buffer.advantages, buffer.actions.reshape(buffer.advantages.shape),
                                               n_agents)
            record["agent_steps"] = self.num_timesteps
            weight = heat_self_weight(self.model, buffer.observations[0])
            if weight is not None:
                record["heat_self_weight"] = weight
            rollouts.append(record)

    original_train = model.train

    def train_and_record() -> None:
        original_train()
        figures = model.logger.name_to_value
        keep = {key.split("/", 1)[1]: float(value) for key, value in figures.items()
                if key.startswith("train/") and isinstance(value, (int, float, np.floating))}
        keep["agent_steps"] = model.num_timesteps
        updates.append(keep)

    model.train = train_and_record  # type: ignore[method-assign]
    start = time.perf_counter()
    model.learn(budget, callback=Recorder())
    wall = time.perf_counter() - start
    steps = np.array([s for s, _ in episodes])
    returns = np.array([r for _, r in episodes])
    last_fifth = (steps > 0.8 * budget) & (steps <= budget)
    return dict(variant=variant, n_agents=n_agents, seed=seed, budget=budget, wall_s=wall, continuous=continuous,
                agent_steps_per_s=model.num_timesteps / wall,
                score=float(returns[last_fifth].mean()), n_episodes_scored=int(last_fifth.sum()),
                curve=[[int(s), float(r)] for s, r in zip(*binned_curve(steps, returns, budget))],
                rollouts=rollouts, updates=updates)


def binned_curve(steps: np.ndarray, returns: np.ndarray, budget: int, n_bins: int = 20):
    edges = np.linspace(0, budget, n_bins + 1)
    centres, means = [], []
    for low, high in zip(edges[:-1], edges[1:]):
        inside = (steps > low) & (steps <= high)
        if inside.any():
            centres.append(high)
            means.append(returns[inside].mean())
    return centres, means


def random_score(n_agents: int, agent_steps: int = 48_000, seed: int = 123, continuous: bool = False) -> float:
    """Mean per-agent episode return of a uniformly random team."""
    env = make_env(n_agents, seed, continuous)
    env.action_space.seed(seed)
    returns = []
    env.reset()
    for _ in range(agent_steps // env.num_envs):
        actions = np.array([env.action_space.sample() for _ in range(env.num_envs)])
        _, _, _, infos = env.step(actions)
        returns += [float(info["episode"]["r"]) for info in infos if "episode" in info]
    env.close()
    return float(np.mean(returns))


def t_interval(values: list[float]) -> tuple[float, float, float]:
    """Mean and Student's t 95% interval of the mean."""
    from sb3_coolman.evaluation import t_interval as interval

    return (float(np.mean(values)), *interval(values))


def tail_mean(records: list[dict[str, float]], key: str) -> float:
    """Mean of ``key`` over the records of the last fifth of a run."""
    values = [r[key] for r in records[-max(1, len(records) // 5):] if key in r]
    return float(np.mean(values)) if values else math.nan


def summarise(out: Path, n_agents_list: list[int], variants: list[str]) -> str:
    records = [json.loads(p.read_text()) for p in sorted((out / "runs").glob("*.json"))]
    randoms = json.loads((out / "random.json").read_text()) if (out / "random.json").exists() else {}
    lines = ["| N | variant | seeds | score per seed | mean [95% CI] | entropy | explained var. | adv. std | "
             "eta2 own / mate | self-weight | wall s | agent-steps/s |", "| " + " | ".join(["---"] * 12) + " |"]
    for n_agents in n_agents_list:
        if str(n_agents) in randoms:
            lines.append(f"| {n_agents} | random | | | {randoms[str(n_agents)]:.2f} | | | | | | | |")
        for variant in variants:
            runs = sorted((r for r in records if r["n_agents"] == n_agents and r["variant"] == variant),
                          key=lambda r: r["seed"])
            if not runs:
                continue
            mean, low, high = t_interval([r["score"] for r in runs])
            entropy = np.mean([-tail_mean(r["updates"], "entropy_loss") for r in runs])
            explained = np.mean([tail_mean(r["updates"], "explained_variance") for r in runs])
            adv_std = np.mean([tail_mean(r["rollouts"], "advantage_std") for r in runs])
            own = np.mean([tail_mean(r["rollouts"], "eta2_own_action") for r in runs])
            mate = np.mean([tail_mean(r["rollouts"], "eta2_teammate_action") for r in runs])
            weight = [tail_mean(r["rollouts"], "heat_self_weight") for r in runs]
            weight_text = f"{np.mean(weight):.2f}" if not any(math.isnan(w) for w in weight) else ""
            per_seed = ", ".join(f"{r['score']:.1f}" for r in runs)
            lines.append(
                f"| {n_agents} | {variant} | {len(runs)} | {per_seed} | {mean:.2f} [{low:.2f}, {high:.2f}] | "
                f"{entropy:.2f} | {explained:.2f} | {adv_std:.3f} | {own:.3f} / {mate:.3f} | {weight_text} | "
                f"{np.median([r['wall_s'] for r in runs]):.0f} | "
                f"{np.median([r.get('agent_steps_per_s', r['budget'] / r['wall_s']) for r in runs]):.0f} |"
            )
    return "\n".join(lines) + "\n"


def runs_csv(out: Path) -> str:
    """One row per run: its score and the diagnostics of its last fifth (the per-run JSONs keep the curves)."""
    columns = ["n_agents", "variant", "seed", "budget", "score", "wall_s", "entropy", "explained_variance",
               "advantage_std", "eta2_own_action", "eta2_teammate_action", "heat_self_weight"]
    rows = [",".join(columns)]
    for path in sorted((out / "runs").glob("*.json")):
        record = json.loads(path.read_text())
        values = [record["n_agents"], record["variant"], record["seed"], record["budget"], f"{record['score']:.4f}",
                  f"{record['wall_s']:.1f}", f"{-tail_mean(record['updates'], 'entropy_loss'):.4f}",
                  f"{tail_mean(record['updates'], 'explained_variance'):.4f}"]
        values += [f"{tail_mean(record['rollouts'], key):.4f}" for key in columns[8:]]
        rows.append(",".join(str(value) for value in values))
    return "\n".join(rows) + "\n"


def main(argv: Optional[list[str]] = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--n-agents", type=int, nargs="+", default=[3, 6])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--variants", nargs="+", default=["ppo", "heat", "local", "ippo"], choices=sorted(VARIANTS))
    parser.add_argument("--budget", type=int, default=200_000, help="learner agent-steps per run")
    parser.add_argument("--jobs", type=int, default=2, help="trainings at a time (one torch thread each)")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/mpe_critic"))
    parser.add_argument("--continuous", action="store_true",
                        help="simple_spread with Box actions (SB3's diagonal Gaussian actor) instead of Discrete")
    parser.add_argument("--summary-only", action="store_true")
    args = parser.parse_args(argv)
    (args.out / "runs").mkdir(parents=True, exist_ok=True)
    if not args.summary_only:
        random_path = args.out / "random.json"
        randoms = json.loads(random_path.read_text()) if random_path.exists() else {}
        for n_agents in args.n_agents:
            if str(n_agents) not in randoms:
                randoms[str(n_agents)] = random_score(n_agents, continuous=args.continuous)
        write_text_atomically(random_path, json.dumps(randoms, indent=1))
        tasks = [dict(variant=v, n_agents=n, seed=s, budget=args.budget, continuous=args.continuous)
                 for s in args.seeds for n in args.n_agents for v in args.variants
                 if not (args.out / "runs" / f"n{n}_{v}_s{s}.json").exists()]
        with multiprocessing.get_context("spawn").Pool(args.jobs, maxtasksperchild=1) as pool:
            for record in pool.imap_unordered(run_one, tasks):
                name = f"n{record['n_agents']}_{record['variant']}_s{record['seed']}.json"
                write_text_atomically(args.out / "runs" / name, json.dumps(record))
                print(f"{name}: {record['score']:.2f} in {record['wall_s']:.0f} s", flush=True)
    import torch as th

    from sb3_coolman.common.precision import cpu_model_name

    table = summarise(args.out, args.n_agents, args.variants)
    flags = cpu_flags()
    # the command that produces the runs (a --summary-only pass only redraws their tables)
    command = [word for word in (sys.argv[1:] if argv is None else argv) if word != "--summary-only"]
    kind = "Box actions" if args.continuous else "Discrete actions"
    header = (f"# MPE simple_spread ({kind}): critics against SB3's PPO\n\n`python benchmarks/bench_mpe_critic.py "
              f"{' '.join(command)}`\n\nBudget {args.budget:,} agent-steps; "
              f"torch {th.__version__}, Python {platform.python_version()}, CPU {cpu_model_name()} with "
              f"{', '.join(flags)}, "
              f"{args.jobs} trainings at a time, one torch thread each.\n\n")
    write_text_atomically(args.out / "summary.md", header + table)
    write_text_atomically(args.out / "runs.csv", runs_csv(args.out))
    print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
