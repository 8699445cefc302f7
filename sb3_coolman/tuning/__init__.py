"""
Optuna tuning of CoolmanPPO: the neighbourhood size K, the clip range and the learning rate (and optionally the
number of heat channels, the diffusion time, ``n_steps`` and ``ent_coef``).

The paper picks K "through trial and error"; this package makes that a resumable, prunable, distributable study. The
command line is ``tuning/tune.py`` in the repository; the pieces are here:

- :func:`sample_coolman_params`: the search space (RL Zoo's ``sample_x_params(trial)`` convention);
- :class:`CoolmanObjective` and :func:`train_and_evaluate`: train on the battle for a budget, report evenly spaced
  evaluations to the pruner, prune diverged trials;
- :func:`make_storage`: the embedded SQLite file or PostgreSQL, both with Optuna's heartbeats and retries of dead
  workers' trials;
- :func:`run_study` and :func:`write_summary`: create or resume a study, run trials in it (per worker, up to a
  study-wide cap), write the trials table, the importance plot and the best trial as an RL Zoo YAML entry;
  :func:`mirror_study`: the same, with a consistent copy of the embedded storage, into a second folder (the
  repository's) from which a new machine continues the study.
"""

from sb3_coolman.tuning.objective import CoolmanObjective, DivergenceError, ObjectiveSettings, train_and_evaluate, trial_entry
from sb3_coolman.tuning.samplers import CORE_PARAMS, OPTIONAL_PARAMS, SEARCH_SPACES, sample_coolman_params
from sb3_coolman.tuning.storage import make_storage
from sb3_coolman.tuning.study import (
    StudyConfig,
    create_or_load_study,
    default_study_name,
    mirror_study,
    run_study,
    write_summary,
)

__all__ = [
    "CORE_PARAMS", "OPTIONAL_PARAMS", "SEARCH_SPACES", "CoolmanObjective", "DivergenceError", "ObjectiveSettings",
    "StudyConfig", "create_or_load_study", "default_study_name", "make_storage", "mirror_study", "run_study",
    "sample_coolman_params", "train_and_evaluate", "trial_entry", "write_summary",
]
