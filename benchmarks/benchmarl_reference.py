"""BenchMARL's MAPPO and IPPO on MPE simple_spread: an outside reference for the critic study.

The study (``docs/results/mpe_critic.md``, ``examples/campaigns/critics/spread-n3.yml``) trains CoolmanPPO's critics and
SB3's PPO on ``mpe2.simple_spread_v4`` (discrete actions, 25-step episodes); this script trains BenchMARL's MAPPO
(centralised critic on the global state) and IPPO (each agent's critic on its own observation) on the same env with
the same budget and, where BenchMARL lets one set them, the same settings, and writes the greedy evaluation curve of
each run.

It does not run in sb3_coolman's own virtualenv: BenchMARL brings torchrl and tensordict, and is kept out of the
project's dependencies. Make a separate venv (torch's plain CPU build is enough; BenchMARL 1.5.2 resolves with
torchrl 0.11.1, tensordict 0.11.0 and torchvision 0.28.0 beside torch 2.13.0+cpu):

.. code-block:: bash

    python3 -m venv /tmp/benchmarl_venv
    /tmp/benchmarl_venv/bin/pip install "torch==2.13.0+cpu"
    /tmp/benchmarl_venv/bin/pip install "torch==2.13.0+cpu" "benchmarl==1.5.2" mpe2 "pettingzoo>=1.25"
    OMP_NUM_THREADS=1 /tmp/benchmarl_venv/bin/python benchmarks/benchmarl_reference.py \
        --tasks simple_spread_n3 simple_spread_n6 --algorithms mappo ippo --seeds 0 1 2 3 4

Written against BenchMARL 1.5.2, torchrl 0.11.1, tensordict 0.11.0, torch 2.13.0+cpu, pettingzoo 1.28.0, mpe2 1.2.0.

Why a task of its own: BenchMARL's ``PettingZooTask.SIMPLE_SPREAD`` (``simple_spread_v3``, ``max_cycles=100``) builds
its env through torchrl's ``PettingZooEnv``, which looks the task up in ``pettingzoo.utils.all_modules`` and, when that
does not import (here: the Atari dependency ``multi_agent_ale_py`` is missing), in ``pettingzoo.mpe``. PettingZoo 1.28
left MPE out of the first and replaced the second by a module that raises ``ImportError: MPE has been moved into its
own package: MPE2. Install with `pip install mpe2`. ...``; torchrl 0.11.1 catches only ``ModuleNotFoundError`` there,
so the stock task fails on creation with that error (with the Atari dependency installed it would fail with torchrl's
``RuntimeError: Specified task not in available environments``). :class:`Mpe2SimpleSpread` is a BenchMARL task class
(a subclass of its ``PettingZooClass``) that wraps ``mpe2.simple_spread_v4.parallel_env`` in torchrl's
``PettingZooWrapper`` instead; the rest (groups, specs, the global state for MAPPO's critic) is BenchMARL's.

Frames. BenchMARL counts frames as the collector does: elements of the collected batch, whose dimensions are
(environment copies, time); the agents sit inside each frame, in the group's own dimension. So one frame is one step
of the whole env, that is N agent-steps, and ``max_n_frames`` = agent-steps / N. The study's rollout of 8 copies x 128
steps (3,072 agent-steps at N = 3, 6,144 at N = 6) is ``on_policy_collected_frames_per_batch`` = 1,024 frames from
``on_policy_n_envs_per_worker`` = 8; its minibatch of 384 (N = 3) or 768 (N = 6) agent-steps, 128 whole groups, is
``on_policy_minibatch_size`` = 128 frames; its 10 epochs are ``on_policy_n_minibatch_iters`` = 10 (each pass draws
1,024 / 128 = 8 minibatches without replacement). The budget is rounded up to whole rollouts as SB3 does: 200k
agent-steps at N = 3 are 66 rollouts (67,584 frames, 202,752 agent-steps), 1M at N = 6 are 163 rollouts (166,912
frames, 1,001,472 agent-steps).

The same as the study: ``mpe2.simple_spread_v4`` with ``max_cycles=25``, ``local_ratio=0.5``, discrete actions;
one policy shared by the agents (``share_policy_params``); lr 3e-4, gamma 0.99, GAE lambda 0.95, clip 0.2, no
entropy bonus, 10 epochs, the rollout and minibatch sizes above; tanh MLPs of two 64-unit layers for the actor and
the critic (SB3's ``MlpPolicy``); Adam's eps 1e-5 (SB3's); gradient-norm clipping at 0.5; critic loss squared error
with coefficient 0.5; no value clipping; GAE over the whole rollout; time limits bootstrapped (torchrl's GAE cuts the
trace at ``done`` and drops the next value only where ``terminated``; mpe2's episodes all end truncated); evaluation
by 20 greedy episodes (the policy's mode) about every 10k agent-steps, scored by the mean over agents and episodes of
the agent's episode return. BenchMARL's own defaults, all overridden here: lr 5e-5, lambda 0.9, 256 x 256 MLPs, Adam
eps 1e-6, clipping at 5, critic coefficient 1, rollouts of 6,000 frames from 10 copies, 45 passes over minibatches of
400 frames, 10 evaluation episodes every 120,000 frames.

Settings that differ from the study:

- MAPPO's critic is BenchMARL's with ``share_param_critic=True`` (its default): one MLP on the global state
  (mpe2's ``state()``, every agent's observation concatenated) whose single output is every agent's value, while each
  agent's advantage uses its own reward (``local_ratio=0.5``: half of it is the agent's own collision penalty).
  IPPO's critic is an MLP on the agent's own observation, shared by the agents. Neither has CoolmanPPO's soft target
  (``tau``) or graph critics.
- Advantages are not normalised: BenchMARL's MAPPO and IPPO build torchrl's ``ClipPPOLoss`` with
  ``normalize_advantage=False``; SB3's PPO and CoolmanPPO normalise them per minibatch. ``--normalize-advantage``
  turns torchrl's per-minibatch normalisation on (a change to BenchMARL's algorithm, off by default).
- Actor and critic have an Adam optimiser each, and each is clipped to a gradient norm of 0.5 on its own
  (CoolmanPPO clips them separately too; SB3's PPO clips the joint gradient).
- Initialisation is PyTorch's default, not SB3's orthogonal one (gains sqrt(2), 0.01 for the policy head, 1 for the
  value head).
- Evaluation points: BenchMARL evaluates after the first rollout and then whenever the frames collected are a
  multiple of ``evaluation_interval``, which must be a multiple of the rollout: the nearest whole number of rollouts
  to ``--eval-every`` agent-steps. At N = 3 that is every 3 rollouts (9,216 agent-steps; after rollouts 1, 3, 6, ...,
  66, the last at the end of the budget), at N = 6 every 2 rollouts (12,288 agent-steps; after rollouts 1, 2, 4, ...,
  162, the last at 995,328 of the 1,001,472 agent-steps), against every 10k agent-steps in the study. BenchMARL does
  not evaluate before training.
- Environment copies: BenchMARL's PettingZoo tasks give every copy the experiment's seed, so all copies would draw
  the same start states; here the envs of the training factory get consecutive seeds from the experiment's (seed,
  seed + 1, ...; ``SerialEnv`` makes one more than its 8 copies, for its specs) and the evaluation env seed + 10,000.
- Each run also records the mean agent return of the training episodes that end in each rollout (the study's
  ``mpe_critic.md`` score is that mean over the last fifth of the budget; ``train_last_fifth`` in the JSON).

Output: one JSON per run, ``<out>/<task>_<algorithm>_seed<seed>.json``, and ``<out>/evaluations.csv`` with one row per
evaluation point of every run in the folder (task, algorithm, seed, agent_steps, frames, eval_mean_agent_return),
rewritten after each run. Files are written atomically.
"""

from __future__ import annotations

import argparse
import csv
import io
import itertools
import json
import math
import os
import platform
import tempfile
import time
from pathlib import Path
from typing import Any, Callable, Optional

import torch
from torch import nn

try:
    from benchmarl.environments.pettingzoo.common import PettingZooClass
    from benchmarl.experiment.callback import Callback
    from torchrl.envs import PettingZooWrapper
except ImportError as _error:  # importable without BenchMARL (the project's own venv); running it needs the separate venv
    _BENCHMARL_IMPORT_ERROR: Optional[ImportError] = _error
    PettingZooClass = Callback = object
else:
    _BENCHMARL_IMPORT_ERROR = None

#: Task name -> number of agents (and landmarks) of ``mpe2.simple_spread_v4``
TASKS = {"simple_spread_n3": 3, "simple_spread_n6": 6}
#: The study's budget per task, in agent-steps
DEFAULT_AGENT_STEPS = {"simple_spread_n3": 200_000, "simple_spread_n6": 1_000_000}
ALGORITHMS = ("mappo", "ippo")
#: The study's vec env: 8 copies x 128 steps per rollout, minibatches of 128 whole groups, 10 epochs
N_ENVS = 8
N_STEPS = 128
MINIBATCH_GROUPS = 128
N_EPOCHS = 10
MAX_CYCLES = 25
EVAL_SEED_OFFSET = 10_000


def atomic_write_text(path: Path, text: str) -> None:
    """
    Write a text file atomically: to a temporary file in the same folder, then ``os.replace``.

    :param path: the file to write
    :param text: its content
    :return: None
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "w", newline="") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        if tmp.exists():
            tmp.unlink()
        raise


class Mpe2SimpleSpread(PettingZooClass):
    """
    BenchMARL's PettingZoo task class around ``mpe2.simple_spread_v4`` (discrete actions only).

    Its config holds ``simple_spread_v4.parallel_env``'s arguments (``N``, ``max_cycles``, ``local_ratio``).
    """

    def get_env_fun(self, num_envs: int, continuous_actions: bool, seed: Optional[int], device) -> Callable:
        """
        Return a factory of torchrl envs; the k-th env it makes (from 0) is seeded with ``seed + k``.

        :param num_envs: ignored (the env is not vectorized: BenchMARL wraps it in a ``SerialEnv``)
        :param continuous_actions: must be False
        :param seed: the experiment's seed
        :param device: torchrl device of the env
        :return: a callable without arguments that makes a ``PettingZooWrapper``
        """
        from mpe2 import simple_spread_v4

        if continuous_actions:
            raise ValueError("this task is configured with discrete actions only")
        config = dict(self.config)
        counter = itertools.count()

        def make_env():
            """
            Make one copy of the env.

            :return: torchrl's ``PettingZooWrapper`` around a fresh ``simple_spread_v4.parallel_env``
            """
            env_seed = None if seed is None else seed + next(counter)
            env = simple_spread_v4.parallel_env(continuous_actions=False, **config)
            return PettingZooWrapper(env=env, return_state=True, categorical_actions=True, seed=env_seed, device=device)

        return make_env

    def supports_continuous_actions(self) -> bool:
        """
        Whether the task offers continuous actions.

        :return: False
        """
        return False

    def supports_discrete_actions(self) -> bool:
        """
        Whether the task offers discrete actions.

        :return: True
        """
        return True

    def has_state(self) -> bool:
        """
        Whether the env returns a global state (mpe2's ``state()``), the input of MAPPO's critic.

        :return: True
        """
        return True

    def has_render(self, env) -> bool:
        """
        Whether evaluations are rendered.

        :param env: the torchrl env
        :return: False
        """
        return False


class Recorder(Callback):
    """A BenchMARL callback: the mean agent return per episode at each evaluation, and the training episodes'."""

    def __init__(self, group: str, n_agents: int):
        """
        Start with empty records.

        :param group: the agents' group name in the env's tensordicts
        :param n_agents: number of agents (agent-steps per frame)
        """
        super().__init__()
        self.group = group
        self.n_agents = n_agents
        self.evaluations: list[dict[str, Any]] = []
        self.training: list[dict[str, Any]] = []
        self.collected_frames = 0

    def on_batch_collected(self, batch) -> None:
        """
        Record the mean agent return of the training episodes that end in this rollout.

        :param batch: the collected rollout, batch dims (copies, time)
        :return: None
        """
        self.collected_frames += batch.numel()
        done = batch.get(("next", "done")).squeeze(-1)
        returns = batch.get(("next", self.group, "episode_reward")).squeeze(-1).mean(-1)[done]
        self.training.append(
            dict(
                frames=self.collected_frames,
                agent_steps=self.collected_frames * self.n_agents,
                episodes=int(returns.numel()),
                mean_agent_return=float(returns.mean()) if returns.numel() else None,
            )
        )

    def on_evaluation_end(self, rollouts) -> None:
        """
        Record the mean over episodes of the mean over agents of each agent's episode return.

        :param rollouts: the evaluation episodes (BenchMARL's logger has cut each at its first done)
        :return: None
        """
        returns = [float(r.get(("next", self.group, "reward")).sum(0).mean()) for r in rollouts]
        lengths = [int(r.batch_size[0]) for r in rollouts]
        frames = int(self.experiment.total_frames)
        self.evaluations.append(
            dict(
                frames=frames,
                agent_steps=frames * self.n_agents,
                mean_agent_return=sum(returns) / len(returns),
                episode_returns=returns,
                episode_lengths=lengths,
            )
        )


def budget(n_agent_steps: int, n_agents: int) -> tuple[int, int]:
    """
    Convert a budget in agent-steps into BenchMARL's frames, rounded up to whole rollouts (as SB3 rounds).

    :param n_agent_steps: the budget in agent-steps
    :param n_agents: agents per frame
    :return: (number of rollouts, max_n_frames)
    """
    frames_per_rollout = N_ENVS * N_STEPS
    n_rollouts = max(1, math.ceil(n_agent_steps / (n_agents * frames_per_rollout)))
    return n_rollouts, n_rollouts * frames_per_rollout


def build_experiment(
    task_name: str,
    algorithm: str,
    seed: int,
    n_agent_steps: int,
    eval_every: int,
    eval_episodes: int,
    log_folder: Path,
    normalize_advantage: bool = False,
):
    """
    Configure a BenchMARL experiment with the study's settings.

    :param task_name: a key of :data:`TASKS`
    :param algorithm: ``mappo`` or ``ippo``
    :param seed: the experiment's seed
    :param n_agent_steps: budget in agent-steps
    :param eval_every: evaluate about every this many agent-steps (rounded to whole rollouts)
    :param eval_episodes: greedy episodes per evaluation
    :param log_folder: folder for BenchMARL's own CSV logs
    :param normalize_advantage: turn on torchrl's per-minibatch advantage normalisation (off in BenchMARL)
    :return: (the experiment, its recorder callback, a dict of the frame settings)
    """
    from benchmarl.algorithms import IppoConfig, MappoConfig
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models.mlp import MlpConfig

    n_agents = TASKS[task_name]
    n_rollouts, max_n_frames = budget(n_agent_steps, n_agents)
    frames_per_rollout = N_ENVS * N_STEPS
    eval_rollouts = max(1, round(eval_every / (n_agents * frames_per_rollout)))

    config = ExperimentConfig.get_from_yaml()
    config.sampling_device = config.train_device = config.buffer_device = "cpu"
    config.share_policy_params = True
    config.prefer_continuous_actions = False
    config.gamma = 0.99
    config.lr = 3e-4
    config.adam_eps = 1e-5
    config.clip_grad_norm = True
    config.clip_grad_val = 0.5
    config.max_n_iters = None
    config.max_n_frames = max_n_frames
    config.on_policy_collected_frames_per_batch = frames_per_rollout
    config.on_policy_n_envs_per_worker = N_ENVS
    config.on_policy_n_minibatch_iters = N_EPOCHS
    config.on_policy_minibatch_size = MINIBATCH_GROUPS
    config.evaluation = True
    config.render = False
    config.evaluation_interval = eval_rollouts * frames_per_rollout
    config.evaluation_episodes = eval_episodes
    config.evaluation_deterministic_actions = True
    config.evaluation_static = False
    config.loggers = ["csv"]
    config.create_json = False
    config.save_folder = str(log_folder)
    config.checkpoint_interval = 0
    config.checkpoint_at_end = False

    algo_config = {"mappo": MappoConfig, "ippo": IppoConfig}[algorithm].get_from_yaml()
    algo_config.share_param_critic = True
    algo_config.clip_epsilon = 0.2
    algo_config.entropy_coef = 0.0
    algo_config.critic_coef = 0.5
    algo_config.loss_critic_type = "l2"
    algo_config.lmbda = 0.95
    algo_config.minibatch_advantage = False

    model_config = MlpConfig(num_cells=[64, 64], layer_class=nn.Linear, activation_class=nn.Tanh)
    critic_model_config = MlpConfig(num_cells=[64, 64], layer_class=nn.Linear, activation_class=nn.Tanh)

    task = Mpe2SimpleSpread(name=task_name, config=dict(N=n_agents, max_cycles=MAX_CYCLES, local_ratio=0.5))
    recorder = Recorder("agent", n_agents)
    experiment = Experiment(
        task=task,
        algorithm_config=algo_config,
        model_config=model_config,
        critic_model_config=critic_model_config,
        seed=seed,
        config=config,
        callbacks=[recorder],
    )
    # the evaluation env: seeds apart from the training copies (get_env_fun was called for it with the same seed)
    experiment.test_env.set_seed(seed + EVAL_SEED_OFFSET)
    if list(experiment.group_map) != ["agent"]:
        raise RuntimeError(f"unexpected agent groups {experiment.group_map}")
    if normalize_advantage:
        for loss in experiment.losses.values():
            loss.normalize_advantage = True
    frames = dict(
        n_agents=n_agents,
        n_rollouts=n_rollouts,
        max_n_frames=max_n_frames,
        frames_per_rollout=frames_per_rollout,
        agent_steps_per_rollout=frames_per_rollout * n_agents,
        minibatch_frames=MINIBATCH_GROUPS,
        minibatch_agent_steps=MINIBATCH_GROUPS * n_agents,
        evaluation_interval_frames=config.evaluation_interval,
        evaluation_interval_agent_steps=config.evaluation_interval * n_agents,
    )
    return experiment, recorder, frames


def run_one(
    task_name: str,
    algorithm: str,
    seed: int,
    n_agent_steps: int,
    out: Path,
    eval_every: int = 10_000,
    eval_episodes: int = 20,
    normalize_advantage: bool = False,
    keep_logs: bool = False,
) -> dict[str, Any]:
    """
    Train one BenchMARL run and write its JSON into ``out``.

    :param task_name: a key of :data:`TASKS`
    :param algorithm: ``mappo`` or ``ippo``
    :param seed: the experiment's seed
    :param n_agent_steps: budget in agent-steps
    :param out: output folder
    :param eval_every: evaluate about every this many agent-steps
    :param eval_episodes: greedy episodes per evaluation
    :param normalize_advantage: turn on per-minibatch advantage normalisation
    :param keep_logs: keep BenchMARL's own CSV logs under ``out/benchmarl_logs``
    :return: the run's record (as written to its JSON)
    """
    import benchmarl
    import mpe2
    import pettingzoo
    import tensordict
    import torchrl

    out.mkdir(parents=True, exist_ok=True)
    run_name = f"{task_name}_{algorithm}_seed{seed}"
    if keep_logs:
        log_folder = out / "benchmarl_logs" / run_name
        log_folder.mkdir(parents=True, exist_ok=True)
        tmp_logs = None
    else:
        tmp_logs = tempfile.TemporaryDirectory(prefix="benchmarl_logs_")
        log_folder = Path(tmp_logs.name)
    try:
        start = time.perf_counter()
        experiment, recorder, frames = build_experiment(
            task_name, algorithm, seed, n_agent_steps, eval_every, eval_episodes, log_folder, normalize_advantage
        )
        experiment.run()
        wall = time.perf_counter() - start
    finally:
        if tmp_logs is not None:
            tmp_logs.cleanup()

    total_frames = int(experiment.total_frames)
    n_agents = frames["n_agents"]
    last_fifth = [t for t in recorder.training if t["agent_steps"] > 0.8 * total_frames * n_agents and t["episodes"]]
    weights = sum(t["episodes"] for t in last_fifth)
    train_last_fifth = sum(t["mean_agent_return"] * t["episodes"] for t in last_fifth) / weights if weights else None
    record = dict(
        task=task_name,
        env="mpe2.simple_spread_v4",
        env_kwargs=dict(N=n_agents, max_cycles=MAX_CYCLES, local_ratio=0.5, continuous_actions=False),
        algorithm=algorithm,
        seed=seed,
        n_agent_steps_requested=n_agent_steps,
        agent_steps=total_frames * n_agents,
        frames=total_frames,
        settings=dict(
            frames,
            n_envs=N_ENVS,
            n_steps=N_STEPS,
            n_epochs=N_EPOCHS,
            lr=3e-4,
            gamma=0.99,
            gae_lambda=0.95,
            clip=0.2,
            entropy_coef=0.0,
            critic_coef=0.5,
            max_grad_norm=0.5,
            adam_eps=1e-5,
            net_arch=[64, 64],
            activation="tanh",
            normalize_advantage=normalize_advantage,
            eval_episodes=eval_episodes,
            eval_deterministic=True,
        ),
        evaluations=recorder.evaluations,
        training=recorder.training,
        final_eval_mean_agent_return=recorder.evaluations[-1]["mean_agent_return"] if recorder.evaluations else None,
        train_last_fifth=train_last_fifth,
        wall_time_s=wall,
        versions=dict(
            benchmarl=benchmarl.__version__,
            torchrl=torchrl.__version__,
            tensordict=tensordict.__version__,
            torch=torch.__version__,
            pettingzoo=pettingzoo.__version__,
            mpe2=getattr(mpe2, "__version__", "unknown"),
            python=platform.python_version(),
        ),
        cpu=cpu_name(),
        torch_threads=torch.get_num_threads(),
    )
    atomic_write_text(out / f"{run_name}.json", json.dumps(record, indent=1) + "\n")
    write_evaluations_csv(out)
    return record


def cpu_name() -> str:
    """
    The CPU's model name, from ``/proc/cpuinfo`` where there is one.

    :return: the model name, or the machine type
    """
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def write_evaluations_csv(out: Path) -> Path:
    """
    Rewrite ``out/evaluations.csv``: one row per evaluation point of every run JSON in ``out``.

    :param out: the output folder
    :return: the CSV's path
    """
    fields = ["task", "algorithm", "seed", "agent_steps", "frames", "eval_mean_agent_return", "eval_episodes"]
    rows = []
    for path in sorted(out.glob("*_seed*.json")):
        with open(path) as f:
            record = json.load(f)
        for point in record.get("evaluations", []):
            rows.append(
                dict(
                    task=record["task"],
                    algorithm=record["algorithm"],
                    seed=record["seed"],
                    agent_steps=point["agent_steps"],
                    frames=point["frames"],
                    eval_mean_agent_return=f"{point['mean_agent_return']:.4f}",
                    eval_episodes=len(point["episode_returns"]),
                )
            )
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=fields, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    path = out / "evaluations.csv"
    atomic_write_text(path, buffer.getvalue())
    return path


def parse_args(argv: Optional[list[str]] = None) -> argparse.Namespace:
    """
    Parse the command line.

    :param argv: arguments (default: ``sys.argv[1:]``)
    :return: the parsed arguments
    """
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--tasks", nargs="+", choices=sorted(TASKS), default=["simple_spread_n3"])
    parser.add_argument("--algorithms", nargs="+", choices=ALGORITHMS, default=list(ALGORITHMS))
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    parser.add_argument(
        "--n-agent-steps",
        type=int,
        default=None,
        help="budget per run in agent-steps (default: the study's, 200k at N = 3 and 1M at N = 6)",
    )
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/benchmarl"))
    parser.add_argument("--eval-every", type=int, default=10_000, help="agent-steps between evaluations (rounded)")
    parser.add_argument("--eval-episodes", type=int, default=20)
    parser.add_argument("--normalize-advantage", action="store_true", help="per-minibatch advantage normalisation")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--keep-logs", action="store_true", help="keep BenchMARL's CSV logs under OUT/benchmarl_logs")
    return parser.parse_args(argv)


def main(argv: Optional[list[str]] = None) -> None:
    """
    Run every (task, algorithm, seed) and print one line per run.

    :param argv: command-line arguments (default: ``sys.argv[1:]``)
    :return: None
    """
    args = parse_args(argv)
    if _BENCHMARL_IMPORT_ERROR is not None:
        raise SystemExit(f"BenchMARL does not import ({_BENCHMARL_IMPORT_ERROR}); make its venv as the module docstring says")
    torch.set_num_threads(args.threads)
    for task_name in args.tasks:
        n_agent_steps = args.n_agent_steps if args.n_agent_steps is not None else DEFAULT_AGENT_STEPS[task_name]
        for algorithm in args.algorithms:
            for seed in args.seeds:
                record = run_one(
                    task_name,
                    algorithm,
                    seed,
                    n_agent_steps,
                    args.out,
                    eval_every=args.eval_every,
                    eval_episodes=args.eval_episodes,
                    normalize_advantage=args.normalize_advantage,
                    keep_logs=args.keep_logs,
                )
                curve = ", ".join(f"{e['agent_steps']}: {e['mean_agent_return']:.2f}" for e in record["evaluations"])
                train = record["train_last_fifth"]
                print(
                    f"{task_name} {algorithm} seed {seed}: {record['agent_steps']} agent-steps "
                    f"({record['frames']} frames) in {record['wall_time_s']:.1f} s; greedy eval {curve}; "
                    f"training episodes, last fifth: {'n/a' if train is None else f'{train:.2f}'}",
                    flush=True,
                )


if __name__ == "__main__":
    main()
