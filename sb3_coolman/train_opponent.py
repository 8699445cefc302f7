"""
Train the frozen DQN opponent that ``opponent="dqn"`` loads (the paper's "enemy army pre-trained using DQN").

A parameter-shared SB3 ``DQN`` team (every learner slot shares one Q-network, the project's ``GridCNN`` encoder and
a linear Q-head) plays battle 8 v 8 on map 12: first against ``"random"``, then against ``"scripted"``. It
checkpoints as it goes (``rl_model_<steps>_steps.zip``), resumes from the latest checkpoint when run again with the
same ``--log-dir``, and at the end exports the Q-network's weights (``.pt``, no target network, no optimizer) and a
JSON of its spaces and architecture into the package (``sb3_coolman/envs/opponents/``).

    # the shipped network (docs/OPPONENT.md): the first command stopped after its 400k checkpoint, then the second,
    # which resumes from it in the same --log-dir and plays "scripted" from there on
    python -m sb3_coolman.train_opponent --total-steps 2000000 --seed 0
    python -m sb3_coolman.train_opponent --total-steps 2000000 --random-fraction 0.2 --seed 0
    # re-export the latest checkpoint (and evaluate it), or export somewhere else
    python -m sb3_coolman.train_opponent --export-only --log-dir logs/opponent/dqn_battle_8v8_seed0 --export-dir /tmp/opp

After the export the exported network plays as the learner team (``--evaluate-episodes`` battles per matchup,
default 50) against "random" and "scripted", without and with respawn, and against itself as the mirrored "dqn"
opponent; the results go to ``evaluation.json`` in the run folder.

All step counts are learner agent-steps (samples): one env call of ``n_envs`` battles of 8 learners is
``8 * n_envs`` steps.
"""

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any, Optional

import numpy as np
import torch as th
from stable_baselines3 import DQN
from stable_baselines3.common.callbacks import BaseCallback

from sb3_coolman.common.files import replace_atomically, save_model_atomically, write_text_atomically
from sb3_coolman.envs.dqn_opponent import CHECKPOINT_DIR, CHECKPOINT_NAME
from sb3_coolman.provenance import git_commit
from sb3_coolman.zoo.cli import run_cli, unwritable_folder
from sb3_coolman.zoo.runs import default_log_folder, list_checkpoints, save_checkpoint

#: The battle the opponent is trained for (paper Table 2 / Table 1: 8 v 8 on a 12 x 12 map, 500 steps).
BATTLE_KWARGS: dict[str, Any] = dict(n_agents=8, n_opponents=8, map_size=12, max_cycles=500, respawn=True)
#: The evaluation's matchups: (opponent, respawn).
MATCHUPS = (("random", False), ("scripted", False), ("random", True), ("scripted", True), ("dqn", True))


def dqn_kwargs(args: argparse.Namespace) -> dict[str, Any]:
    """
    :param args: the command line.
    :return: the DQN constructor arguments of the run (recorded in the run's ``config.json``).
    """
    from sb3_coolman.common.torch_layers import GridCNN

    return dict(
        learning_rate=args.learning_rate, buffer_size=args.buffer_size, learning_starts=args.learning_starts,
        batch_size=args.batch_size, gamma=args.gamma, train_freq=args.train_freq, gradient_steps=1,
        target_update_interval=args.target_update_interval, exploration_fraction=args.exploration_fraction,
        exploration_initial_eps=1.0, exploration_final_eps=args.final_eps, max_grad_norm=10,
        policy_kwargs=dict(features_extractor_class=GridCNN, net_arch=[]),
    )


class PhaseCheckpoint(BaseCallback):
    """
    Save a checkpoint every ``save_freq`` agent-steps (:func:`~sb3_coolman.zoo.runs.save_checkpoint`, keeping the
    last ``keep``) and print a progress line with the recent battles' hits, deaths and team reward.

    :param folder: the run folder.
    :param save_freq: agent-steps between checkpoints.
    :param keep: checkpoints kept on disk.
    :param phase: the phase's name, for the progress lines.
    """

    def __init__(self, folder: Path, save_freq: int, keep: int, phase: str) -> None:
        super().__init__()
        self.folder, self.save_freq, self.keep, self.phase = folder, save_freq, keep, phase
        self._next_save = 0
        self._battles: list[dict[str, Any]] = []
        self._start = time.time()
        self._start_steps = 0

    def _on_training_start(self) -> None:
        self._next_save = (self.num_timesteps // self.save_freq + 1) * self.save_freq
        self._start, self._start_steps = time.time(), self.num_timesteps

    def _on_step(self) -> bool:
        n_agents = self.training_env.n_agents
        self._battles += [info["battle"] for slot, info in enumerate(self.locals["infos"])
                          if slot % n_agents == 0 and "battle" in info]
        if self.num_timesteps >= self._next_save:
            self._next_save += self.save_freq
            self.save()
        return True

    def save(self) -> Path:
        """
        :return: the checkpoint written now.
        """
        path = save_checkpoint(self.model, self.folder, keep=self.keep)
        recent = self._battles[-20:]
        speed = (self.num_timesteps - self._start_steps) / max(time.time() - self._start, 1e-9)
        summary = "no battle finished yet"
        if recent:
            hits = np.mean([battle["hits"] for battle in recent])
            expired = np.mean([battle["expired"] for battle in recent])
            reward = np.mean([battle["team_reward"] / (battle["n_agents"] * battle["length"]) for battle in recent])
            wins = np.mean([battle["winner"] == "red" for battle in recent])
            summary = (f"last {len(recent)} battles: hits {hits:.1f} expired {expired:.1f} mean reward {reward:.4f} "
                       f"wins {wins:.2f}")
        print(f"[{time.strftime('%H:%M:%S')}] {self.phase}: {self.num_timesteps} steps ({speed:.0f}/s), "
              f"eps {self.model.exploration_rate:.3f}; {summary} -> {path.name}", flush=True)
        return path


def export_q_network(model: DQN, export_dir: Path, metadata: dict[str, Any]) -> tuple[Path, Path]:
    """
    Write the Q-network's weights and a JSON describing how to rebuild it (what ``opponent="dqn"`` loads), each
    atomically.

    :param model: the trained DQN.
    :param export_dir: destination folder.
    :param metadata: training facts to record in the JSON.
    :return: the weights path and the JSON path.
    """
    export_dir.mkdir(parents=True, exist_ok=True)
    q_net = model.policy.q_net
    state_dict = {key: value.detach().cpu().clone() for key, value in q_net.state_dict().items()}
    weights_path = replace_atomically(export_dir / f"{CHECKPOINT_NAME}.pt", lambda partial: th.save(state_dict, partial))
    extractor, observation_space = q_net.features_extractor, model.observation_space
    spec = dict(
        format_version=1,
        weights=weights_path.name,
        observation_space=dict(shape=list(observation_space.shape), low=float(np.min(observation_space.low)),
                               high=float(np.max(observation_space.high)), dtype=str(observation_space.dtype)),
        action_space=dict(n=int(model.action_space.n)),
        architecture=dict(
            features_extractor="GridCNN",
            features_extractor_kwargs=dict(
                features_dim=int(extractor.features_dim),
                conv_channels=[int(layer.out_channels) for layer in extractor.cnn if isinstance(layer, th.nn.Conv2d)],
                hidden_dim=int(extractor.linear[0].out_features),
                channels_last=bool(extractor.channels_last),
            ),
            net_arch=list(q_net.net_arch),
        ),
        n_parameters=int(sum(value.numel() for value in state_dict.values())),
        training=metadata,
    )
    json_path = write_text_atomically(export_dir / f"{CHECKPOINT_NAME}.json", json.dumps(spec, indent=2) + "\n")
    return weights_path, json_path


def evaluate_export(spec_path: Path, n_episodes: int, seed: int, report_path: Path) -> dict[str, Any]:
    """
    Evaluate the exported network as the 8 v 8 learner team (:func:`~sb3_coolman.pretrained.load_q_team`) against
    :data:`MATCHUPS`: "random" and "scripted" without respawn (the evaluation setting) and with it (the training
    setting), and itself as the mirrored "dqn" opponent.

    :param spec_path: the exported JSON.
    :param n_episodes: battles per matchup.
    :param seed: evaluation seed.
    :param report_path: where to write the JSON report.
    :return: the report.
    """
    from sb3_coolman.envs.dqn_opponent import DQNOpponent
    from sb3_coolman.evaluation import evaluate_battle, format_results
    from sb3_coolman.pretrained import load_q_team

    team = load_q_team(spec_path)
    battle = {key: value for key, value in BATTLE_KWARGS.items() if key != "respawn"}
    report: dict[str, Any] = {}
    for opponent_name, respawn in MATCHUPS:
        opponent = DQNOpponent(path=spec_path, mirror=True) if opponent_name == "dqn" else opponent_name
        results = evaluate_battle(team, n_episodes=n_episodes, respawn=respawn, seed=seed, opponent=opponent, **battle)
        results["opponent"] = opponent_name
        print(format_results(results), flush=True)
        key = f"vs_{opponent_name}_{'respawn' if respawn else 'no_respawn'}"
        report[key] = {name: value for name, value in results.items() if name != "episodes"}
    write_text_atomically(report_path, json.dumps(report, indent=2, default=float) + "\n")
    return report


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sb3_coolman.train_opponent", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--total-steps", type=int, default=2_000_000, help="learner agent-steps in all (default: 2M)")
    parser.add_argument(
        "--random-fraction", type=float, default=0.4, help="fraction of the steps against 'random' before 'scripted'"
    )
    parser.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    parser.add_argument("--n-envs", type=int, default=4, help="battle copies (default: 4, i.e. 32 slots)")
    parser.add_argument("--learning-rate", type=float, default=1e-4)
    parser.add_argument("--buffer-size", type=int, default=100_000, help="replay capacity in agent-steps")
    parser.add_argument("--learning-starts", type=int, default=10_000, help="agent-steps of random play first")
    parser.add_argument("--batch-size", type=int, default=128)
    parser.add_argument("--gamma", type=float, default=0.96, help="discount (paper Table 3: 0.96)")
    parser.add_argument("--train-freq", type=int, default=2, help="env calls between gradient steps")
    parser.add_argument("--target-update-interval", type=int, default=10_000, help="agent-steps between target copies")
    parser.add_argument("--exploration-fraction", type=float, default=0.2)
    parser.add_argument("--final-eps", type=float, default=0.05)
    parser.add_argument("--save-freq", type=int, default=50_000, help="agent-steps between checkpoints")
    parser.add_argument("--keep", type=int, default=3, help="checkpoints kept")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default: 1, the machine is shared)")
    parser.add_argument("--log-dir", default="", help="run folder (default: logs/opponent/dqn_battle_8v8_seed<seed>)")
    parser.add_argument("--export-dir", default=str(CHECKPOINT_DIR), help="where the weights and JSON go")
    parser.add_argument("--export-only", action="store_true", help="export the latest checkpoint and stop")
    parser.add_argument("--evaluate-episodes", type=int, default=50, help="battles per evaluation matchup (0: none)")
    parser.add_argument("--verbose", type=int, default=0)
    return parser


def train(args: argparse.Namespace, log_dir: Path, checkpoints: list[tuple[int, Path]]) -> DQN:
    """
    Train (or resume) the two phases: against "random" up to ``random_fraction`` of the steps, then "scripted".

    :param args: the command line.
    :param log_dir: the run folder (checkpoints).
    :param checkpoints: the run's existing checkpoints, oldest first (resume from the last one).
    :return: the trained model.
    """
    from sb3_coolman.envs import make_battle_vec_env

    phases = [("random", round(args.total_steps * args.random_fraction)), ("scripted", args.total_steps)]
    model: Optional[DQN] = None
    for phase_index, (opponent, phase_end) in enumerate(phases):
        env = make_battle_vec_env(n_envs=args.n_envs, seed=args.seed + 1000 * phase_index, opponent=opponent, **BATTLE_KWARGS)
        if model is None and checkpoints:
            steps, path = checkpoints[-1]
            print(f"Resuming from {path} ({steps} steps)", flush=True)
            model = DQN.load(path, env=env, device="cpu")
            # The replay buffer is not checkpointed (about 1.2 GB): refill it before learning again.
            model.learning_starts = model.num_timesteps + args.learning_starts
        elif model is None:
            model = DQN("MlpPolicy", env, seed=args.seed, verbose=args.verbose, device="cpu", **dqn_kwargs(args))
        else:
            model.set_env(env)
        remaining = phase_end - model.num_timesteps
        if remaining > 0:
            print(f"Phase vs {opponent!r}: {model.num_timesteps} -> {phase_end} agent-steps", flush=True)
            # With reset_num_timesteps=False, SB3 measures progress from step 0 to phase_end, so epsilon decays within
            # the first phase (exploration_fraction of it) and stays at its floor against "scripted".
            model.learn(remaining, callback=PhaseCheckpoint(log_dir, args.save_freq, args.keep, f"vs {opponent}"),
                        reset_num_timesteps=False, log_interval=10_000)
            save_checkpoint(model, log_dir, keep=args.keep)
        env.close()
    assert model is not None
    return model


def main(argv: Optional[list[str]] = None) -> Path:
    """
    :param argv: command-line arguments (default: ``sys.argv[1:]``).
    :return: the exported JSON.
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    if not 0.0 <= args.random_fraction <= 1.0:
        parser.error(f"--random-fraction must be in [0, 1], got {args.random_fraction}")
    for flag, folder in (("--log-dir", args.log_dir), ("--export-dir", args.export_dir)):
        folder_error = unwritable_folder(folder, flag)
        if folder_error:
            parser.error(folder_error)
    th.set_num_threads(args.threads)
    log_dir = Path(args.log_dir or default_log_folder() / "opponent" / f"dqn_battle_8v8_seed{args.seed}")
    log_dir.mkdir(parents=True, exist_ok=True)
    command = ["python", "-m", "sb3_coolman.train_opponent", *(argv if argv is not None else sys.argv[1:])]
    config = dict(command=" ".join(command), total_steps=args.total_steps, random_fraction=args.random_fraction,
                  seed=args.seed, n_envs=args.n_envs, battle=BATTLE_KWARGS,
                  dqn={k: v for k, v in dqn_kwargs(args).items() if k != "policy_kwargs"},
                  policy_kwargs="dict(features_extractor_class=GridCNN, net_arch=[])", commit=git_commit())
    config_path = log_dir / "config.json"
    # a run folder with no rl_model_<steps>_steps.zip may hold checkpoints named dqn_<steps>_steps.zip: resumed as well
    checkpoints = list_checkpoints(log_dir) or sorted(
        (int(path.name.split("_")[1]), path) for path in log_dir.glob("dqn_*_steps.zip") if path.name.split("_")[1].isdigit())
    if args.export_only:
        if not checkpoints:
            raise ValueError(f"No checkpoint in {log_dir} to export; train first (without --export-only).")
        if config_path.is_file():  # the training run's own record, not this export's command line
            config = json.loads(config_path.read_text())
        model = DQN.load(checkpoints[-1][1], device="cpu")
    else:
        write_text_atomically(config_path, json.dumps(config, indent=2) + "\n")
        model = train(args, log_dir, checkpoints)
        save_model_atomically(model, log_dir / "dqn_final.zip")
    random_steps = round(config["total_steps"] * config["random_fraction"])
    metadata = dict(
        command=config["command"], seed=config["seed"], agent_steps=int(model.num_timesteps),
        phases=[dict(opponent="random", until_agent_steps=random_steps),
                dict(opponent="scripted", until_agent_steps=config["total_steps"])],
        battle=BATTLE_KWARGS, dqn=config["dqn"], commit=config.get("commit"),
    )
    weights_path, json_path = export_q_network(model, Path(args.export_dir), metadata)
    print(f"Exported {weights_path} ({weights_path.stat().st_size / 1e6:.2f} MB) and {json_path}", flush=True)
    if args.evaluate_episodes > 0:
        evaluate_export(json_path, args.evaluate_episodes, seed=12345, report_path=log_dir / "evaluation.json")
    return json_path


def cli(argv: Optional[list[str]] = None) -> int:
    """Run :func:`main`, turning bad-input errors into one clear line and a non-zero exit status."""
    return run_cli(main, argv, prog="sb3_coolman.train_opponent")


if __name__ == "__main__":
    sys.exit(cli())
