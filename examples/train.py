"""
Train an agent on the battle, RL Zoo-style.

    python examples/train.py --algo coolman_ppo --env battle-8v8
    python examples/train.py --algo ppo --env battle-8v8 -n 200000 --seed 1 --eval-freq 20000 --save-freq 50000
    python examples/train.py --algo coolman_ppo --env battle-8v8 --hyperparams learning_rate:1e-4 \\
        policy_kwargs:"dict(k_neighbors=3)" --env-kwargs opponent:scripted
    python examples/train.py --algo coolman_ppo --env battle-8v8 -i logs/coolman_ppo/battle-8v8_1/battle-8v8.zip -n 100000

Hyperparameters come from ``examples/hyperparams/<algo>.yml`` (keyed by env id) or from ``-conf FILE``; every
frequency (``-n``, ``--eval-freq``, ``--save-freq``) counts learner agent-steps (samples), and ``--eval-episodes``
counts battles. The run goes to ``<log folder>/<algo>/<env>_<run>/`` (see :mod:`sb3_coolman.zoo`).
"""

import argparse
import shutil
import sys
import time
from pathlib import Path
from typing import Any, Optional

import numpy as np

from sb3_coolman import zoo

HYPERPARAMS_DIR = Path(__file__).resolve().parent / "hyperparams"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algo", required=True, help=f"algorithm, one of {sorted(zoo.ALGOS)}")
    parser.add_argument("--env", default="battle-8v8", help=f"env id, one of {zoo.train_env_ids()} (default: battle-8v8)")
    parser.add_argument("-n", "--n-timesteps", type=int, default=-1, help="learner agent-steps to train (default: the file's)")
    parser.add_argument("--seed", type=int, default=-1, help="random seed (default: drawn at random, and recorded)")
    parser.add_argument("-f", "--log-folder", default=str(zoo.default_log_folder()), help="root log folder (default: logs)")
    parser.add_argument("--eval-freq", type=int, default=25_000, help="evaluate every N agent-steps (<= 0: never)")
    parser.add_argument("--eval-episodes", type=int, default=5, help="battles per evaluation")
    parser.add_argument("--eval-stochastic", action="store_true", help="sample actions during evaluation")
    parser.add_argument("--eval-respawn", action="store_true", help="evaluate with respawn (default: no respawn)")
    parser.add_argument("--save-freq", type=int, default=100_000, help="checkpoint every N agent-steps (<= 0: never)")
    parser.add_argument("--save-replay-buffer", action="store_true", help="also save the replay buffer (off-policy)")
    parser.add_argument("-tb", "--tensorboard-log", default="", help="TensorBoard log folder (default: none)")
    parser.add_argument("-conf", "--conf-file", default=None, help="hyperparameter file (YAML keyed by env id, or a module)")
    parser.add_argument(
        "-params", "--hyperparams", nargs="+", action=zoo.StoreDict, default={},
        help="override hyperparameters, key:value (e.g. learning_rate:1e-4 policy_kwargs:\"dict(k_neighbors=3)\")",
    )
    parser.add_argument(
        "--env-kwargs", nargs="+", action=zoo.StoreDict, default={},
        help="override battle arguments, key:value (e.g. opponent:scripted map_size:16 max_cycles:200)",
    )
    parser.add_argument("-i", "--trained-agent", default="", help="continue training this model zip (step count kept)")
    parser.add_argument("--device", default="auto", help="torch device (default: auto)")
    parser.add_argument("--num-threads", type=int, default=-1, help="PyTorch CPU threads (default: PyTorch's choice)")
    parser.add_argument("--verbose", type=int, default=1, help="0: quiet, 1: SB3's training logs")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    return parser


def make_envs(env_kwargs: dict[str, Any], n_envs: int, seed: int, log_path: Path, eval_respawn: bool, env_id: str = ""):
    """
    The training vec env (with a monitor CSV in the run folder) and the evaluation vec env (one battle copy).

    :param env_kwargs: battle keyword arguments.
    :param n_envs: battle copies for training.
    :param seed: the run's seed; the evaluation env gets a distant one so its battles differ from training's.
    :param log_path: the run folder (``monitor.csv`` goes there).
    :param eval_respawn: evaluate with respawn (default: without, as in the paper's test episodes).
    :param env_id: the env id; a PettingZoo env id (``zoo.PARALLEL_ENV_IDS``) builds ``make_parallel_vec_env`` envs.
    :return: ``(train_env, eval_env)``.
    """
    if env_id in zoo.PARALLEL_ENV_IDS:
        train_env = zoo.make_parallel_env_id(env_id, env_kwargs, n_envs, seed, monitor_filename=str(log_path))
        return train_env, zoo.make_parallel_env_id(env_id, env_kwargs, 1, seed + 10_000)

    from sb3_coolman.envs import BattleVecMonitor, make_battle_vec_env

    # the battle monitor: a unit's death (respawn) is not the end of its slot's episode
    train_env = BattleVecMonitor(make_battle_vec_env(n_envs=n_envs, seed=seed, monitor=False, **env_kwargs),
                                 filename=str(log_path))
    eval_kwargs = {**env_kwargs, "respawn": eval_respawn}
    # one battle copy: SB3's evaluate_policy then hands predict() exactly one team, which is what group models (DGN)
    # need, and its per-slot episode count is the number of battles
    eval_env = make_battle_vec_env(n_envs=1, seed=seed + 10_000, monitor=False, **eval_kwargs)
    eval_env = BattleVecMonitor(eval_env)
    return train_env, eval_env


def main(argv: Optional[list[str]] = None) -> Path:
    """
    :param argv: command-line arguments (default: ``sys.argv[1:]``).
    :return: the run folder.
    """
    parser = build_parser()
    return train(parser, parser.parse_args(argv))


def train(parser: argparse.ArgumentParser, args: argparse.Namespace) -> Path:
    """
    Run one training as the parsed command line asks (``examples/quickstart.py`` calls this with its own defaults).

    :param parser: the parser of :func:`build_parser` (bad arguments end in ``parser.error``).
    :param args: the parsed arguments.
    :return: the run folder.
    """
    if args.algo not in zoo.ALGOS:
        parser.error(f"unknown algorithm {args.algo!r}; choose one of {sorted(zoo.ALGOS)}")
    if args.env not in zoo.train_env_ids():
        parser.error(f"unknown env id {args.env!r}; choose one of {zoo.train_env_ids()}")
    if args.eval_episodes < 1:
        parser.error("--eval-episodes must be at least 1")
    algo_class = zoo.get_algo_class(args.algo)
    trained_agent = zoo.check_saved_model(args.trained_agent, args.algo) if args.trained_agent else None

    seed = args.seed if args.seed >= 0 else int(np.random.randint(2**31 - 1))
    raw_hyperparams, source = zoo.load_hyperparams(args.algo, args.env, HYPERPARAMS_DIR, args.conf_file)
    raw_hyperparams.update(args.hyperparams)
    algo_kwargs, settings = zoo.preprocess_hyperparams(raw_hyperparams, algo_class)
    flags = {"seed": "--seed", "verbose": "--verbose", "device": "--device", "tensorboard_log": "-tb"}
    set_twice = sorted(key for key in algo_kwargs if key in flags)
    if set_twice:
        parser.error(f"set {set_twice} with {[flags[key] for key in set_twice]}, not as hyperparameters")
    env_kwargs = {**zoo.get_env_kwargs(args.env), **settings["env_kwargs"], **args.env_kwargs}
    n_timesteps = args.n_timesteps if args.n_timesteps > 0 else settings["n_timesteps"]
    if n_timesteps is None or n_timesteps <= 0:
        parser.error(f"no n_timesteps in {source} for {args.env}: pass -n")

    log_path = zoo.new_run_folder(args.log_folder, args.algo, args.env)
    used_hyperparams = {**raw_hyperparams, "n_timesteps": n_timesteps, "n_envs": settings["n_envs"],
                        "policy": settings["policy"], "env_kwargs": env_kwargs}
    cli_args = {**vars(args), "seed": seed, "hyperparams_file": source, "trained_agent": str(trained_agent or "")}
    zoo.save_run_config(log_path, args.env, used_hyperparams, cli_args)
    print(f"Run folder: {log_path}  (hyperparameters from {source}, seed {seed})")

    try:
        train_env, eval_env = make_envs(env_kwargs, settings["n_envs"], seed, log_path, args.eval_respawn, args.env)
        n_slots = train_env.num_envs
        slots_per_episode = eval_env.num_envs  # one copy: the slots that one battle (episode) ends

        from stable_baselines3.common.callbacks import CheckpointCallback, EvalCallback
        from stable_baselines3.common.utils import set_random_seed

        set_random_seed(seed)
        if args.num_threads > 0:
            import torch as th

            th.set_num_threads(args.num_threads)
        callbacks = []
        if args.eval_freq > 0:
            callbacks.append(
                EvalCallback(
                    eval_env,
                    # evaluate_policy counts episodes per slot: one battle ends the episodes of all its slots
                    n_eval_episodes=args.eval_episodes * slots_per_episode,
                    eval_freq=zoo.agent_steps_to_calls(args.eval_freq, n_slots),
                    log_path=str(log_path),
                    best_model_save_path=str(log_path),
                    deterministic=not args.eval_stochastic,
                    verbose=args.verbose,
                )
            )
        if args.save_freq > 0:
            callbacks.append(
                CheckpointCallback(
                    save_freq=zoo.agent_steps_to_calls(args.save_freq, n_slots),
                    save_path=str(log_path),
                    name_prefix="rl_model",
                    save_replay_buffer=args.save_replay_buffer,
                    verbose=args.verbose,
                )
            )

        common = dict(seed=seed, tensorboard_log=args.tensorboard_log or None, verbose=args.verbose, device=args.device)
        if trained_agent is not None:
            # As RL Zoo: the stored policy_kwargs define the network; the other hyperparameters of the file apply
            load_kwargs = {key: value for key, value in algo_kwargs.items() if key != "policy_kwargs"}
            model = algo_class.load(trained_agent, env=train_env, **common, **load_kwargs)
            replay_buffer = trained_agent.parent / "replay_buffer.pkl"
            if hasattr(model, "load_replay_buffer") and replay_buffer.is_file():
                model.load_replay_buffer(replay_buffer)
            print(f"Continuing {trained_agent} from {model.num_timesteps} agent-steps")
        else:
            model = algo_class(settings["policy"], train_env, **common, **algo_kwargs)
    except BaseException:
        # the run failed before training started (a bad battle argument, a bad hyperparameter for the algorithm):
        # leave no half-made run folder behind
        shutil.rmtree(log_path, ignore_errors=True)
        raise

    start = time.time()
    try:
        model.learn(
            total_timesteps=n_timesteps,
            callback=callbacks,
            progress_bar=not args.no_progress,
            reset_num_timesteps=trained_agent is None,
            tb_log_name=log_path.name,
        )
    except KeyboardInterrupt:
        print("Interrupted: saving the model as it is")
    finally:
        train_env.close()
        eval_env.close()
    final_path = log_path / f"{args.env}.zip"
    model.save(final_path)
    if args.save_replay_buffer and hasattr(model, "save_replay_buffer"):
        model.save_replay_buffer(log_path / "replay_buffer.pkl")
    elapsed = time.time() - start
    print(f"Saved {final_path} after {model.num_timesteps} agent-steps ({elapsed:.0f} s)")
    return log_path


def cli(argv: Optional[list[str]] = None) -> int:
    """Run :func:`main`, turning bad-input errors into one clear line and a non-zero exit status."""
    return zoo.run_cli(main, argv, prog=Path(__file__).name)


if __name__ == "__main__":
    sys.exit(cli())
