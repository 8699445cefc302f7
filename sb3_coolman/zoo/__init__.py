"""
RL Zoo-style experiment plumbing for the battle and PettingZoo envs. The commands (``python -m sb3_coolman.train``,
``.enjoy``, ``.evaluate``, ``.scale``, ``.plot_curves``, ``.tune``) are thin command lines over it, and follow
`RL Baselines3 Zoo <https://github.com/DLR-RM/rl-baselines3-zoo>`_'s conventions so that its users feel at home. One
module per concern:

- :mod:`sb3_coolman.zoo.envs`: the env-id registries (``ENV_IDS``, ``PARALLEL_ENV_IDS``) and the conversion of
  frequencies from learner agent-steps to vec-env calls;
- :mod:`sb3_coolman.zoo.hyperparams`: hyperparameter files (one YAML per algorithm keyed by env id, or a Python module
  with a ``hyperparams`` dict), schedules, ``policy_kwargs`` expressions;
- :mod:`sb3_coolman.zoo.algos`: the algorithm registry (``ALGOS``) and saved models (which algorithm saved a zip,
  checked loading, a zip's step count);
- :mod:`sb3_coolman.zoo.runs`: run folders ``<log folder>/<algo>/<env id>_<run>/`` and what they hold (settings,
  checkpoints, ``monitor.csv``);
- :mod:`sb3_coolman.zoo.callbacks`: the callbacks of a run that may be interrupted and resumed in its own folder;
- :mod:`sb3_coolman.zoo.cli`: command-line helpers (``key:value`` arguments, picking a model, errors, signals).

The names a user calls are also available here (``from sb3_coolman import zoo; zoo.load_hyperparams``); the others
are imported from their module.
"""

from sb3_coolman.zoo.algos import ALGOS, get_algo_class, load_model, model_steps
from sb3_coolman.zoo.callbacks import RunCheckpointCallback, RunEvalCallback
from sb3_coolman.zoo.cli import RunInterrupted, StoreDict, run_cli
from sb3_coolman.zoo.envs import ENV_IDS, get_env_kwargs
from sb3_coolman.zoo.hyperparams import load_hyperparams, preprocess_hyperparams
from sb3_coolman.zoo.runs import find_model_in_run, is_run_folder, latest_model_in_run, read_monitor_csv, read_run_config

__all__ = [
    "ALGOS", "ENV_IDS", "RunCheckpointCallback", "RunEvalCallback", "RunInterrupted", "StoreDict", "find_model_in_run",
    "get_algo_class", "get_env_kwargs", "is_run_folder", "latest_model_in_run", "load_hyperparams", "load_model",
    "model_steps", "preprocess_hyperparams", "read_monitor_csv", "read_run_config", "run_cli",
]
