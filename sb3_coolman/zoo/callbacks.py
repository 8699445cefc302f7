"""
The callbacks and wrappers of a run that may be interrupted and resumed in its own folder: checkpoints, evaluations
and the monitor continued from the run's step count, the TensorBoard purge of points logged after a checkpoint, and
the stop at the next step on a signal.
"""

import os
from pathlib import Path
from typing import Any, Union

from stable_baselines3.common.callbacks import BaseCallback, EvalCallback
from stable_baselines3.common.vec_env import VecEnvWrapper

from sb3_coolman.common.files import save_model_atomically
from sb3_coolman.zoo.cli import SignalStop
from sb3_coolman.zoo.runs import DEFAULT_KEEP_CHECKPOINTS, save_checkpoint, truncate_monitor


class StopOnSignalCallback(BaseCallback):
    """
    Stops ``learn`` at the next environment step once a :class:`SignalStop` has received a signal.

    :param stop: the signal handler.
    """

    def __init__(self, stop: SignalStop) -> None:
        super().__init__()
        self.stop = stop

    def _on_step(self) -> bool:
        return self.stop.requested is None


class RunCheckpointCallback(BaseCallback):
    """
    SB3's ``CheckpointCallback`` for a run folder: saves ``rl_model_<agent-steps>_steps.zip`` every ``save_freq`` env
    calls, atomically (a kill during the save cannot leave a truncated checkpoint for ``--resume`` to trip on), and
    keeps only the ``keep`` latest.

    :param save_freq: env calls between two checkpoints.
    :param save_path: the run folder.
    :param save_replay_buffer: also save the replay buffer (off-policy algorithms).
    :param keep: checkpoints to keep (0 or less: all).
    :param verbose: 2 prints each save.
    """

    def __init__(self, save_freq: int, save_path: Union[str, Path], save_replay_buffer: bool = False,
                 keep: int = DEFAULT_KEEP_CHECKPOINTS, verbose: int = 0) -> None:
        super().__init__(verbose)
        self.save_freq = save_freq
        self.save_path = Path(save_path)
        self.save_replay_buffer = save_replay_buffer
        self.keep = keep

    def _init_callback(self) -> None:
        # count env calls from the run's start, so that a resumed run keeps the same checkpoint grid
        self.n_calls = self.model.num_timesteps // self.model.get_env().num_envs

    def _on_step(self) -> bool:
        if self.n_calls % self.save_freq == 0:
            path = save_checkpoint(self.model, self.save_path, self.save_replay_buffer, self.keep)
            if self.verbose >= 2:
                print(f"Saving model checkpoint to {path}")
        return True


class SaveBestCallback(BaseCallback):
    """``callback_on_new_best`` of an ``EvalCallback``: saves ``best_model.zip`` atomically. :param path: the zip."""

    def __init__(self, path: Union[str, Path]) -> None:
        super().__init__()
        self.path = Path(path)

    def _on_step(self) -> bool:
        save_model_atomically(self.model, self.path)
        return True


class AgentStepsInfo(VecEnvWrapper):
    """
    Puts the run's step count (learner agent-steps, ``num_timesteps`` after this step) in every info as
    ``agent_steps``, so that a ``VecMonitor`` with ``info_keywords=("agent_steps",)`` writes it in each row of
    ``monitor.csv``: the column that lets a resumed run cut the rows logged after its checkpoint.

    :param venv: the vec env (below the ``VecMonitor``).
    :param start_steps: the run's step count at the start (the checkpoint's, when resuming).
    """

    def __init__(self, venv: Any, start_steps: int = 0) -> None:
        super().__init__(venv)
        self.agent_steps = int(start_steps)

    def reset(self) -> Any:
        return self.venv.reset()

    def step_wait(self) -> Any:
        obs, rewards, dones, infos = self.venv.step_wait()
        self.agent_steps += self.num_envs
        for info in infos:
            info["agent_steps"] = self.agent_steps
        return obs, rewards, dones, infos


def make_run_monitor(venv: Any, folder: Union[str, Path], start_steps: int = 0) -> Any:
    """
    The training env's ``VecMonitor`` for a run folder, with the ``agent_steps`` column (see :class:`AgentStepsInfo`).
    When ``start_steps > 0`` and the folder has a ``monitor.csv`` (a resumed run), the file is cut back to
    ``start_steps`` and continued: rows are appended and ``t`` goes on from the last row kept.

    :param venv: the training vec env.
    :param folder: the run folder.
    :param start_steps: the run's step count at the start.
    :return: the monitored vec env.
    """
    import time

    from stable_baselines3.common.monitor import ResultsWriter

    from sb3_coolman.envs.vec_env import BattleVecMonitor

    path = Path(folder) / "monitor.csv"
    resume = start_steps > 0 and path.is_file()
    last_t = truncate_monitor(path, start_steps)[1] if resume else 0.0
    # the battle monitor: a unit's death (respawn) is not the end of its slot's episode
    monitor = BattleVecMonitor(AgentStepsInfo(venv, start_steps), info_keywords=("agent_steps",))
    monitor.t_start = time.time() - last_t
    # VecMonitor always overwrites its file: its ResultsWriter, made here, can append
    monitor.results_writer = ResultsWriter(str(path), header={"t_start": monitor.t_start, "env_id": "None"},
                                           extra_keys=("agent_steps",), override_existing=not resume)
    return monitor


class RunEvalCallback(EvalCallback):
    """
    SB3's ``EvalCallback`` for a run folder that may be resumed: ``evaluations.npz`` is continued (the evaluations up
    to ``start_steps`` are read back, those after it dropped, and new ones appended) instead of overwritten, the best
    mean reward so far is restored (a resumed run does not replace ``best_model.zip`` by a worse model), and both files
    are written atomically.

    :param eval_env: the evaluation env.
    :param log_path: the run folder (``evaluations.npz`` and ``best_model.zip`` go there).
    :param start_steps: the run's step count at the start (0 for a new run).
    :param kwargs: SB3's ``EvalCallback`` arguments (``n_eval_episodes``, ``eval_freq``, ``deterministic``, ...).
    """

    def __init__(self, eval_env: Any, log_path: Union[str, Path], start_steps: int = 0, **kwargs: Any) -> None:
        import numpy as np

        folder = Path(log_path)
        super().__init__(eval_env, log_path=str(folder), best_model_save_path=None,
                         callback_on_new_best=SaveBestCallback(folder / "best_model.zip"), **kwargs)
        self.npz_path = folder / "evaluations.npz"
        # np.savez appends ".npz": SB3 writes to the temporary name, _on_step renames it into place
        self.log_path = str(folder / ".evaluations.tmp")
        if start_steps > 0 and self.npz_path.is_file():
            try:
                with np.load(self.npz_path) as data:
                    keep = data["timesteps"] <= start_steps
                    self.evaluations_timesteps = [int(step) for step in data["timesteps"][keep]]
                    self.evaluations_results = [list(row) for row in data["results"][keep]]
                    self.evaluations_length = [list(row) for row in data["ep_lengths"][keep]]
                    if "successes" in data:
                        self.evaluations_successes = [list(row) for row in data["successes"][keep]]
            except Exception as error:  # a file damaged by a kill in an older version: start the history again
                print(f"WARNING: cannot read {self.npz_path} ({error}); its evaluations are not continued")
            if self.evaluations_results:
                self.best_mean_reward = float(max(np.mean(row) for row in self.evaluations_results))

    def _init_callback(self) -> None:
        super()._init_callback()
        # count env calls from the run's start, so that a resumed run keeps the same evaluation grid
        self.n_calls = self.model.num_timesteps // self.model.get_env().num_envs

    def _on_step(self) -> bool:
        continue_training = super()._on_step()
        temporary = Path(self.log_path + ".npz")
        if temporary.is_file():
            os.replace(temporary, self.npz_path)
        return continue_training


class TensorBoardPurge(BaseCallback):
    """
    For a resumed run: at the start of training, reopen the TensorBoard writer with ``purge_step`` so that TensorBoard
    hides the points logged after the checkpoint (after a ``kill -9``) and the curve goes on without a zigzag; the
    points up to the checkpoint's step count stay (the continuation logs its first point after it). With
    ``start_steps=0`` (a new run in a TensorBoard folder that a deleted run of the same number wrote), it hides that
    run's points.

    :param start_steps: the checkpoint's step count.
    """

    def __init__(self, start_steps: int) -> None:
        super().__init__()
        self.start_steps = int(start_steps)

    def _on_training_start(self) -> None:
        from stable_baselines3.common.logger import TensorBoardOutputFormat

        for output in self.model.logger.output_formats:
            if isinstance(output, TensorBoardOutputFormat):
                from torch.utils.tensorboard import SummaryWriter

                log_dir = output.writer.log_dir
                output.writer.close()
                output.writer = SummaryWriter(log_dir=log_dir, purge_step=self.start_steps + 1)

    def _on_step(self) -> bool:
        return True
