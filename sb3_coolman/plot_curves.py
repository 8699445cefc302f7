"""
Learning curves from the training logs: the mean and the 95% band over seeds (runs), as PNG.

    python -m sb3_coolman.plot_curves -f logs --env battle-8v8 --by algo      # Figure 3a: algorithms side by side
    python -m sb3_coolman.plot_curves -f logs --env battle-8v8 --by k         # Figure 3b: CoolMAN with different K
    python -m sb3_coolman.plot_curves --runs logs/coolman_ppo/battle-8v8_1 logs/coolman_ppo/battle-8v8_2 -o k2.png

Every seed of a group (its algorithm with ``--by algo``; its ``k_neighbors`` with ``--by k``, CoolmanPPO runs only) is
one curve: run folders with the same seed (a run continued from another's model with ``-i``) are stitched into one
curve over their step ranges (a run resumed with ``--resume`` is one folder already). A run folder with nothing to
plot yet (no ``monitor.csv`` row, no ``evaluations.npz``) is skipped with a warning. The y axis is the paper's mean
reward (footnote 2: a battle's total learner reward / (number of agents x time steps)):

- ``--source monitor`` (default): the training episodes of ``monitor.csv``; each row is one agent's episode, and
  ``r / l`` averaged over a battle's agents is that battle's mean reward. Rows are smoothed over ``--window``
  battles.
- ``--source eval``: the evaluations of ``evaluations.npz`` (battles without respawn by default, see train.py).

The x axis is learner agent-steps, or battles (episodes: agent episodes / n_agents, the paper's Figure 3 axis).
Seeds are put on a common x grid (linear interpolation, up to the shortest run); the band is Student's t 95%
interval of the mean over seeds (no band for a single seed).
"""

import argparse
import sys
from pathlib import Path
from typing import Any, Optional

import numpy as np

from sb3_coolman.zoo.algos import ALGOS, model_steps
from sb3_coolman.zoo.cli import run_cli
from sb3_coolman.zoo.envs import ENV_IDS, PARALLEL_ENV_IDS, get_env_kwargs, parallel_group_size
from sb3_coolman.zoo.hyperparams import parse_policy_kwargs
from sb3_coolman.zoo.runs import default_log_folder, read_monitor_csv, read_run_config


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("-f", "--log-folder", default=str(default_log_folder()), help="root log folder (default: logs)")
    parser.add_argument("--env", default="battle-8v8", help="env id of the runs")
    parser.add_argument("--algos", nargs="+", default=None, help=f"algorithms (default: all of {sorted(ALGOS)})")
    parser.add_argument("--runs", nargs="+", default=None, help="run folders to plot (instead of -f/--env/--algos)")
    parser.add_argument("--labels", nargs="+", default=None,
                        help="group label of each of --runs (runs with the same label are one group's seeds), instead of "
                             "--by (e.g. two presets of one algorithm)")
    parser.add_argument("--by", choices=("algo", "k"), default="algo", help="group runs by algorithm or by CoolMAN's K")
    parser.add_argument("--source", choices=("monitor", "eval"), default="monitor", help="training episodes or evaluations")
    parser.add_argument("--x-axis", choices=("steps", "episodes"), default="steps", help="agent-steps or battles")
    parser.add_argument("--window", type=int, default=20, help="battles in the smoothing window (monitor source)")
    parser.add_argument("--n-points", type=int, default=200, help="points of the common x grid")
    parser.add_argument("--title", default=None, help="plot title")
    parser.add_argument("-o", "--output", default=None, help="PNG path (default: <log folder>/curves_<env>_<by>.png)")
    return parser


def find_runs(log_folder: Path, env_id: str, algos: Optional[list[str]]) -> list[Path]:
    """The run folders ``<log folder>/<algo>/<env id>_<n>`` (sorted)."""
    runs = []
    for algo in algos or sorted(ALGOS):
        folder = log_folder / algo
        if folder.is_dir():
            prefix = f"{env_id}_"
            runs += sorted(
                child for child in folder.iterdir()
                if child.is_dir() and child.name.startswith(prefix) and child.name[len(prefix):].isdigit()
            )
    return runs


def run_info(run: Path) -> dict[str, Any]:
    """The algorithm, n_agents and K of a run, from its ``args.yml`` / ``config.yml``."""
    config = read_run_config(run)
    algo = config.get("algo", run.parent.name)
    env_id = config.get("env")
    env_kwargs = get_env_kwargs(env_id) if env_id in ENV_IDS else {}
    env_kwargs.update(config.get("env_kwargs", {}))
    k_neighbors = None
    if algo == "coolman_ppo":
        k_neighbors = parse_policy_kwargs(config.get("hyperparams", {}).get("policy_kwargs")).get("k_neighbors", 2)
    if env_id in PARALLEL_ENV_IDS:
        # a PettingZoo env id: its critic group size, read from one copy of the env it trained on
        env_kwargs["n_agents"] = parallel_group_size(env_id, {**get_env_kwargs(env_id), **config.get("env_kwargs", {})})
    if "n_agents" not in env_kwargs:
        raise ValueError(f"{run}: no config.yml/args.yml saying how many agents the battle had (was it written by train.py?).")
    return dict(algo=algo, n_agents=int(env_kwargs["n_agents"]), k_neighbors=k_neighbors, seed=config.get("seed"),
                trained_agent=config.get("trained_agent") or None)


def start_steps(run: Path, info: dict[str, Any]) -> int:
    """
    The step count a run started from: 0, or the ``num_timesteps`` of the model it was continued from with ``-i``
    (only needed for monitors written before the ``agent_steps`` column).

    :param run: the run folder.
    :param info: its :func:`run_info`.
    :return: agent-steps.
    """
    if not info["trained_agent"]:
        return 0
    steps = model_steps(info["trained_agent"])
    if steps is None:
        print(f"WARNING: {run} continued {info['trained_agent']}, which is gone: its curve starts at 0", file=sys.stderr)
    return steps or 0


def stitch(segments: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """
    One curve from the curves of runs of one seed (a run and its continuations): ordered by their first x, each
    segment's points from the next segment's start on are replaced by the next segment's.

    Shapes:
        - return: x (n,), y (n,)

    :param segments: (x, y) of each run.
    :return: the stitched x and y.
    """
    segments = sorted(segments, key=lambda segment: segment[0][0])
    xs, ys = [], []
    for index, (x, y) in enumerate(segments):
        end = segments[index + 1][0][0] if index + 1 < len(segments) else np.inf
        keep = x < end
        xs.append(x[keep])
        ys.append(y[keep])
    return np.concatenate(xs), np.concatenate(ys)


def smooth(values: np.ndarray, window: int) -> np.ndarray:
    """Trailing moving average over ``window`` values (shorter at the start)."""
    cumulative = np.cumsum(np.insert(values, 0, 0.0))
    counts = np.minimum(np.arange(1, len(values) + 1), window)
    return (cumulative[1:] - cumulative[np.arange(1, len(values) + 1) - counts]) / counts


def load_curve(run: Path, source: str, x_axis: str, window: int) -> tuple[np.ndarray, np.ndarray]:
    """
    One run's learning curve.

    Shapes:
        - return: x (n_points,), y (n_points,)

    :param run: the run folder.
    :param source: ``"monitor"`` or ``"eval"``.
    :param x_axis: ``"steps"`` (learner agent-steps) or ``"episodes"`` (battles).
    :param window: smoothing window in battles (monitor source).
    :return: x and the mean reward.
    """
    info = run_info(run)
    n_agents = info["n_agents"]
    if source == "monitor":
        path = run / "monitor.csv"
        if not path.is_file():
            raise FileNotFoundError(f"No monitor.csv in {run}.")
        columns = read_monitor_csv(path)
        returns, lengths = np.asarray(columns.get("r", [])), np.asarray(columns.get("l", []))
        if len(returns) == 0:
            raise ValueError(f"{path} has no finished episode yet.")
        # one row per agent episode: r / l is its reward per step; the battle's mean reward is the mean over agents
        y = smooth(returns / np.maximum(lengths, 1), window * n_agents)
        steps = np.asarray(columns.get("agent_steps", []), dtype=np.float64)
        if len(steps) != len(returns) or not np.all(np.isfinite(steps)):
            # a monitor without the run's step count (older train.py): the agent-steps of the finished episodes
            steps = start_steps(run, info) + np.cumsum(lengths)
        if x_axis == "steps":
            return steps.astype(np.float64), y
        # battles: agent episodes / n_agents, counted from the run's start when it continued another's model
        first = start_steps(run, info) / (n_agents * read_run_config(run).get("env_kwargs", {}).get("max_cycles", 500))
        return first + np.arange(1, len(returns) + 1) / n_agents, y
    path = run / "evaluations.npz"
    if not path.is_file():
        raise FileNotFoundError(f"No evaluations.npz in {run} (train with --eval-freq > 0).")
    data = np.load(path)
    if len(data["timesteps"]) == 0:
        raise ValueError(f"{path} holds no evaluation yet.")
    # (n_evaluations, n_eval_episodes * n_agents) per-agent returns and lengths -> (n_evaluations,)
    y = (data["results"] / np.maximum(data["ep_lengths"], 1)).mean(axis=1)
    x = data["timesteps"].astype(np.float64)
    if x_axis == "episodes":
        # training battles so far: agent-steps / (n_agents * battle length); the length of training battles is
        # max_cycles (they respawn), recorded in the run's config
        max_cycles = read_run_config(run).get("env_kwargs", {}).get("max_cycles", 500)
        x = x / (n_agents * max_cycles)
    return x, y


def aggregate(curves: list[tuple[np.ndarray, np.ndarray]], n_points: int) -> tuple[np.ndarray, ...]:
    """
    Mean and Student's t 95% band over seeds, on a common grid up to the shortest run.

    Shapes:
        - return: grid, mean, low, high, each (n_points,) (low = high = mean for one seed)

    :param curves: (x, y) of each seed.
    :param n_points: grid size.
    :return: the grid, the mean, the band.
    """
    from sb3_coolman.evaluation import t_interval

    start = max(curve[0][0] for curve in curves)
    end = min(curve[0][-1] for curve in curves)
    grid = np.linspace(start, end, n_points) if end > start else np.array([end])
    # (n_seeds, n_points)
    values = np.stack([np.interp(grid, x, y) for x, y in curves])
    mean = values.mean(axis=0)
    if len(curves) < 2:
        return grid, mean, mean, mean
    low, high = t_interval(values)
    return grid, mean, low, high


def main(argv: Optional[list[str]] = None) -> Path:
    """
    :param argv: command-line arguments (default: ``sys.argv[1:]``).
    :return: the PNG path.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    parser = build_parser()
    args = parser.parse_args(argv)
    if args.algos:
        unknown = sorted(set(args.algos) - set(ALGOS))
        if unknown:
            parser.error(f"unknown algorithms {unknown}; choose among {sorted(ALGOS)}")
    if args.window < 1 or args.n_points < 2:
        parser.error("--window must be at least 1 and --n-points at least 2")
    runs = [Path(run) for run in args.runs] if args.runs else find_runs(Path(args.log_folder), args.env, args.algos)
    if args.labels is not None and (args.runs is None or len(args.labels) != len(args.runs)):
        parser.error(f"--labels needs --runs and one label per run folder ({len(args.runs or [])}), got {len(args.labels)}")
    labels = dict(zip(map(str, runs), args.labels)) if args.labels else {}
    missing = [str(run) for run in runs if not run.is_dir()]
    if missing:
        raise FileNotFoundError(f"No run folder {missing}.")
    if not runs:
        raise FileNotFoundError(f"No run of {args.env} under {args.log_folder} (train with sb3_coolman.train first).")

    # group -> seed -> the curves of that seed's run folders (a run and its continuations)
    seeds: dict[str, dict[Any, list[tuple[np.ndarray, np.ndarray]]]] = {}
    for run in runs:
        try:
            info = run_info(run)
            if args.by == "k" and info["algo"] != "coolman_ppo" and str(run) not in labels:
                continue
            curve = load_curve(run, args.source, args.x_axis, args.window)
        except (ValueError, FileNotFoundError) as error:
            print(f"WARNING: skipped {run}: {error}", file=sys.stderr)
            continue
        group = labels.get(str(run)) or (f"CoolMAN K={info['k_neighbors']}" if args.by == "k" else info["algo"])
        seed = info["seed"] if info["seed"] is not None else str(run)
        seeds.setdefault(group, {}).setdefault(seed, []).append(curve)
    if not seeds:
        what = "CoolmanPPO run" if args.by == "k" else "run"
        raise ValueError(f"No {what} with a curve to plot among {[str(run) for run in runs]}.")
    groups = {group: [stitch(segments) for segments in by_seed.values()] for group, by_seed in seeds.items()}

    fig, axis = plt.subplots(figsize=(7, 4.5))
    for group, curves in sorted(groups.items()):
        grid, mean, low, high = aggregate(curves, args.n_points)
        line = axis.plot(grid, mean, marker="o" if len(grid) < 2 else None,
                         label=f"{group} ({len(curves)} seed{'s' if len(curves) > 1 else ''})")[0]
        if len(curves) > 1:
            axis.fill_between(grid, low, high, color=line.get_color(), alpha=0.2)
    axis.set_xlabel("learner agent-steps" if args.x_axis == "steps" else "episodes (battles)")
    axis.set_ylabel("mean reward (per agent and step)")
    source = "training episodes" if args.source == "monitor" else "evaluation battles"
    axis.set_title(args.title or f"{args.env}: {source}, mean and 95% band over seeds")
    axis.grid(alpha=0.3)
    axis.legend(fontsize="small")
    fig.tight_layout()
    output = Path(args.output) if args.output else Path(args.log_folder) / f"curves_{args.env}_{args.by}.png"
    output.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(output, dpi=120)
    plt.close(fig)
    n_folders = sum(len(segments) for by_seed in seeds.values() for segments in by_seed.values())
    print(f"Curves of {sum(len(curves) for curves in groups.values())} seeds ({n_folders} runs) in {len(groups)} groups: "
          f"{output}")
    return output


def cli(argv: Optional[list[str]] = None) -> int:
    """Run :func:`main`, turning bad-input errors into one clear line and a non-zero exit status."""
    return run_cli(main, argv, prog="sb3_coolman.plot_curves")


if __name__ == "__main__":
    sys.exit(cli())
