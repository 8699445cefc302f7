"""
The objective of a tuning study: train CoolmanPPO on an env id for a budget of learner agent-steps, evaluating it
``n_evaluations`` times on the way; each evaluation goes to ``trial.report`` so that the pruner can stop a bad trial
early, and the last one is the trial's value. On the battle the score is the paper's mean reward, per agent and step,
averaged over evaluation battles against the configured opponent (:func:`sb3_coolman.evaluation.evaluate_battle`); on
a PettingZoo env id (:data:`sb3_coolman.zoo.PARALLEL_ENV_IDS`) it is the mean agent return per episode
(:func:`sb3_coolman.evaluation.evaluate`). A trial whose weights or evaluations stop being finite is
pruned (``optuna.TrialPruned``), with the reason in its user attribute ``diverged``, instead of crashing the worker.

The algorithm-specific part is one function with the signature of :data:`Trainer`, :func:`train_and_evaluate`:
it gets the trial's hyperparameters, the study's settings, a seed and a ``report`` callable, and returns the final
score. :class:`CoolmanObjective` does the Optuna side (sampling, reporting, pruning, divergence) around any such
function, so tuning another algorithm, or a cheap stand-in in process-level tests, changes only that function.
"""

import copy
import dataclasses
import functools
import math
import re
from collections.abc import Sequence
from typing import Any, Callable, Optional, Protocol

import optuna
from stable_baselines3.common.callbacks import BaseCallback

from sb3_coolman.tuning.samplers import (
    POLICY_KWARGS_PARAMS,
    check_include,
    max_n_steps_exponent,
    sample_coolman_params,
)
from sb3_coolman.zoo.algos import get_algo_class
from sb3_coolman.zoo.envs import PARALLEL_ENV_IDS, get_env_kwargs, make_parallel_env_id, parallel_env_fn, parallel_group_size
from sb3_coolman.zoo.hyperparams import SCHEDULE_KEYS, preprocess_hyperparams, to_yaml_value

#: The algorithm tuned by default (a key of :data:`sb3_coolman.zoo.ALGOS`).
DEFAULT_ALGO = "coolman_ppo"


class DivergenceError(RuntimeError):
    """Training diverged (non-finite weights, losses or evaluations); the objective turns it into a pruned trial."""


class Reporter(Protocol):
    """``report(evaluation_index, score, metrics)``: raises ``optuna.TrialPruned`` when the pruner says stop."""

    def __call__(self, evaluation_index: int, score: float, metrics: Optional[dict[str, float]] = None) -> None: ...


#: ``trainer(hyperparams, settings, report, seed) -> final score``; see :func:`train_and_evaluate`.
Trainer = Callable[[dict[str, Any], "ObjectiveSettings", Reporter, Optional[int]], float]


@dataclasses.dataclass
class ObjectiveSettings:
    """
    Everything a trial needs besides its sampled hyperparameters; fixed for a study (stored in the study, and checked
    when a study is resumed, because trials trained under different budgets are not comparable).

    :param env_id: the env id: the battle's (a key of :data:`sb3_coolman.zoo.ENV_IDS`) or a PettingZoo env's (a key
        of :data:`sb3_coolman.zoo.PARALLEL_ENV_IDS`).
    :param n_timesteps: training budget of one trial, in learner agent-steps (samples).
    :param n_evaluations: evaluations per trial, evenly spaced over the budget; the last one, on the final model, is
        the trial's value. Each is reported to the pruner.
    :param eval_episodes: battles (episodes) per evaluation.
    :param base_hyperparams: the RL Zoo entry the sampled values are merged into (raw, as in the YAML file: schedules
        as ``lin_<value>`` strings, ``policy_kwargs`` as a string or a dict).
    :param env_kwargs: keyword arguments over the env id's defaults (the battle's ``opponent``, ``max_cycles``, ...;
        a PettingZoo env factory's).
    :param include: optional search dimensions (see :data:`sb3_coolman.tuning.samplers.OPTIONAL_PARAMS`).
    :param algo: the algorithm (a key of :data:`sb3_coolman.zoo.ALGOS`).
    :param deterministic_eval: evaluate the greedy policy (the project's convention) rather than sampling.
    :param eval_respawn: evaluate in battles with respawn (Table 4's protocol: every battle lasts ``max_cycles``
        steps, so the mean reward counts a whole battle's fighting); ``False``: battles end at a wipe-out, where the
        corrected mean reward of teams that lose fast to the DQN team is close to 0 for every trial.
    :param seed: base seed; trial ``n`` trains with ``seed + n`` (a retried trial with its original number's seed).
    :param device: torch device for the model.
    :param verbose: SB3 verbosity of the trials' models.
    """

    env_id: str = "battle-8v8"
    n_timesteps: int = 100_000
    n_evaluations: int = 4
    eval_episodes: int = 5
    base_hyperparams: dict[str, Any] = dataclasses.field(default_factory=dict)
    env_kwargs: dict[str, Any] = dataclasses.field(default_factory=dict)
    include: Sequence[str] = ()
    algo: str = DEFAULT_ALGO
    deterministic_eval: bool = True
    eval_respawn: bool = True
    seed: Optional[int] = 0
    device: str = "auto"
    verbose: int = 0

    def __post_init__(self) -> None:
        self.include = check_include(self.include)
        if self.n_evaluations < 1:
            raise ValueError(f"n_evaluations must be at least 1, got {self.n_evaluations}.")
        if self.eval_episodes < 1:
            raise ValueError(f"eval_episodes must be at least 1, got {self.eval_episodes}.")
        if self.n_timesteps < self.n_evaluations:
            raise ValueError(f"n_timesteps ({self.n_timesteps}) must be at least n_evaluations ({self.n_evaluations}).")
        # fails early, with the list of known ids, on a typo
        get_env_kwargs(self.env_id)

    @property
    def battle_kwargs(self) -> dict[str, Any]:
        """
        The env's keyword arguments (the battle's, or a PettingZoo env factory's): the env id's, then the base
        entry's ``env_kwargs``, then ``env_kwargs``.
        """
        return {
            **get_env_kwargs(self.env_id),
            **dict(self.base_hyperparams.get("env_kwargs") or {}),
            **self.env_kwargs,
        }

    @property
    def is_battle(self) -> bool:
        """Whether the env id is the battle's (else a PettingZoo env's)."""
        return self.env_id not in PARALLEL_ENV_IDS

    @property
    def n_agents(self) -> int:
        """Learner team size (a PettingZoo env's critic group size, read from one copy of it)."""
        if self.is_battle:
            return int(self.battle_kwargs["n_agents"])
        return _parallel_group_size(self.env_id, tuple(sorted(self.battle_kwargs.items(), key=lambda item: item[0])))

    @property
    def n_envs(self) -> int:
        """Battle copies of the training vec env (the base entry's ``n_envs``, 1 when absent)."""
        return int(self.base_hyperparams.get("n_envs", 1))

    @property
    def evaluation_interval(self) -> int:
        """Learner agent-steps between two evaluations."""
        return self.n_timesteps // self.n_evaluations

    def max_n_steps(self) -> int:
        """The longest rollout (steps per copy) that fits between two evaluations."""
        return self.evaluation_interval // (self.n_envs * self.n_agents)

    def to_record(self) -> dict[str, Any]:
        """A JSON-safe record of the settings that make trials comparable (stored in the study's user attributes)."""
        record = {
            "algo": self.algo,
            "env_id": self.env_id,
            "n_timesteps": int(self.n_timesteps),
            "n_evaluations": int(self.n_evaluations),
            "eval_episodes": int(self.eval_episodes),
            "deterministic_eval": bool(self.deterministic_eval),
            "eval_respawn": bool(self.eval_respawn),
            "include": list(self.include),
            "base_hyperparams": to_yaml_value(self.base_hyperparams),
            "battle_kwargs": to_yaml_value(self.battle_kwargs),
        }
        return record


@functools.lru_cache(maxsize=8)
def _parallel_group_size(env_id: str, env_kwargs: tuple[tuple[str, Any], ...]) -> int:
    """:func:`sb3_coolman.zoo.envs.parallel_group_size`, once per env id and arguments (a property reads it often)."""
    return parallel_group_size(env_id, dict(env_kwargs))


def make_trial_env(settings: ObjectiveSettings, env_kwargs: dict[str, Any], n_envs: int, seed: Optional[int] = None) -> Any:
    """
    :param settings: the study's settings (its env id).
    :param env_kwargs: the env's keyword arguments (:attr:`ObjectiveSettings.battle_kwargs` and the entry's).
    :param n_envs: env copies.
    :param seed: seed of the first reset.
    :return: the training vec env of a trial: the battle's, or the PettingZoo env id's (without a monitor).
    """
    if settings.is_battle:
        from sb3_coolman.envs import make_battle_vec_env

        return make_battle_vec_env(n_envs=n_envs, seed=seed, **env_kwargs)
    return make_parallel_env_id(settings.env_id, env_kwargs, n_envs=n_envs, seed=seed, monitor=False)


def make_trial_evaluator(settings: ObjectiveSettings, env_kwargs: dict[str, Any],
                         seed: Optional[int]) -> Callable[[Any], dict[str, Any]]:
    """
    :param settings: the study's settings (env id, episodes, greedy or not, protocol).
    :param env_kwargs: the env's keyword arguments.
    :param seed: seed of the evaluation episodes (the same for every trial and evaluation).
    :return: ``evaluate(model) -> metrics`` with the score under ``mean_reward``: the battle's mean reward, or a
        PettingZoo env's mean agent return per episode.
    """
    from sb3_coolman.evaluation import evaluate, evaluate_battle

    if settings.is_battle:
        battle_kwargs = {key: value for key, value in env_kwargs.items() if key != "respawn"}
        return lambda model: evaluate_battle(model, n_episodes=settings.eval_episodes, respawn=settings.eval_respawn,
                                             deterministic=settings.deterministic_eval, seed=seed, return_episodes=False,
                                             **battle_kwargs)
    env_fn, vec_env_kwargs = parallel_env_fn(settings.env_id, env_kwargs)

    def evaluate_parallel(model: Any) -> dict[str, Any]:
        result = evaluate(model, env_fn, n_episodes=settings.eval_episodes, seed=seed,
                          deterministic=settings.deterministic_eval, **vec_env_kwargs)
        return dict(mean_reward=result["mean_return"], episode_length=result["episode_length"],
                    n_episodes=result["n_episodes"])

    return evaluate_parallel


# ----------------------------------------------------------------------------------------------------------------------
# Hyperparameters of a trial
# ----------------------------------------------------------------------------------------------------------------------

_POLICY_KWARGS_CALL = re.compile(r"^\s*dict\s*\((.*)\)\s*$", re.DOTALL)


def merge_policy_kwargs(base: Any, overrides: dict[str, Any]) -> str:
    """
    Merge sampled values into an RL Zoo ``policy_kwargs`` entry, keeping the base's other keywords as written (they
    may be expressions such as ``nn.ReLU`` that have no YAML form).

    :param base: ``None``, a dict, or a string ``"dict(k=v, ...)"``.
    :param overrides: the sampled keywords (plain numbers).
    :return: a string ``"dict(...)"`` that :func:`sb3_coolman.zoo.hyperparams.parse_policy_kwargs` reads back.
    """
    import ast

    parts: dict[str, str] = {}
    if isinstance(base, dict):
        parts = {key: repr(value) for key, value in base.items()}
    elif isinstance(base, str) and base.strip():
        tree = ast.parse(base.strip(), mode="eval").body
        if not (isinstance(tree, ast.Call) and isinstance(tree.func, ast.Name) and tree.func.id == "dict" and not tree.args):
            raise ValueError(f"policy_kwargs {base!r}: expected a keyword-only \"dict(key=value, ...)\" expression.")
        for keyword in tree.keywords:
            if keyword.arg is None:
                raise ValueError(f"policy_kwargs {base!r}: '**' unpacking is not supported, write the keywords out.")
            parts[keyword.arg] = ast.get_source_segment(base.strip(), keyword.value)
    elif base is not None and base != "":
        raise ValueError(f"policy_kwargs must be a dict or a \"dict(...)\" string, got {base!r}.")
    for key, value in overrides.items():
        parts[key] = repr(value)
    return "dict(" + ", ".join(f"{key}={value}" for key, value in parts.items()) + ")"


def _keep_schedule_form(base_value: Any, value: float) -> Any:
    """A sampled number in the base's form: ``lin_<value>`` when the base is a linear schedule, the number otherwise."""
    if isinstance(base_value, str) and base_value.startswith("lin_"):
        return f"lin_{value!r}"
    return value


def trial_entry(sampled: dict[str, Any], settings: ObjectiveSettings) -> dict[str, Any]:
    """
    The RL Zoo entry of a trial: the base entry with the sampled values merged in, in the file's raw form (what
    ``examples/train.py -conf`` reads, and what the best trial's YAML holds).

    - A sampled ``learning_rate``/``clip_range`` keeps the base's schedule form: with ``lin_3e-4`` in the base, the
      trial trains with ``lin_<sampled>`` (the search is then over the initial value of the same linear decay).
    - ``batch_size`` is lowered to the rollout size when a sampled ``n_steps`` makes the rollout smaller than it.

    :param sampled: the sampler's output (``policy_kwargs`` a dict).
    :param settings: the study's settings.
    :return: the entry (a new dict).
    """
    entry = copy.deepcopy(settings.base_hyperparams)
    sampled = dict(sampled)
    policy_overrides = dict(sampled.pop("policy_kwargs", {}) or {})
    for key in list(sampled):
        if key in POLICY_KWARGS_PARAMS:  # a custom sampler may return them at top level
            policy_overrides[key] = sampled.pop(key)
    for key, value in sampled.items():
        if key in SCHEDULE_KEYS:
            value = _keep_schedule_form(entry.get(key), value)
        entry[key] = value
    if policy_overrides:
        entry["policy_kwargs"] = merge_policy_kwargs(entry.get("policy_kwargs"), policy_overrides)
    rollout_size = int(entry.get("n_steps", 2048)) * settings.n_envs * settings.n_agents
    if "batch_size" in entry and int(entry["batch_size"]) > rollout_size:
        entry["batch_size"] = rollout_size
    return entry


def check_budget(entry: dict[str, Any], settings: ObjectiveSettings) -> None:
    """
    :param entry: a trial's entry.
    :param settings: the study's settings.
    :raises ValueError: when one rollout does not fit between two evaluations (evaluations would then be bunched at
        rollout ends and the pruner would compare unequal budgets).
    """
    n_steps = int(entry.get("n_steps", 2048))  # SB3's PPO default
    rollout_size = n_steps * settings.n_envs * settings.n_agents
    if rollout_size > settings.evaluation_interval:
        raise ValueError(
            f"One rollout is n_steps * n_envs * n_agents = {n_steps} * {settings.n_envs} * {settings.n_agents} = "
            f"{rollout_size} agent-steps, more than the {settings.evaluation_interval} between two evaluations "
            f"(n_timesteps {settings.n_timesteps} / n_evaluations {settings.n_evaluations}): raise --n-timesteps, "
            "lower --n-evaluations, or lower n_steps / n_envs with --hyperparams."
        )


def check_base_entry(settings: ObjectiveSettings) -> None:
    """
    Build the model of the base hyperparameters once, on the study's env, before any trial: a typo in a key or a
    value the algorithm refuses (``batch_size`` not a multiple of the team) is then an error of the command, not a
    failed trial 0 that the study records and keeps.

    :param settings: the study's settings.
    :raises ValueError: naming the bad hyperparameter and the fix.
    """
    entry = trial_entry({}, settings)
    algo_class = get_algo_class(settings.algo)
    algo_kwargs, zoo_settings = preprocess_hyperparams(entry, algo_class)
    env = make_trial_env(settings, {**settings.battle_kwargs, **zoo_settings["env_kwargs"]}, zoo_settings["n_envs"])
    try:
        algo_class(zoo_settings["policy"], env, device="cpu", **algo_kwargs)
    except TypeError as error:
        raise ValueError(f"the base hyperparameters (the conf file and -params) do not build {algo_class.__name__}: "
                         f"{error}; fix or remove that key") from None
    except ValueError as error:
        raise ValueError(f"the base hyperparameters (the conf file and -params) do not build {algo_class.__name__}: "
                         f"{error}") from None
    finally:
        env.close()


# ----------------------------------------------------------------------------------------------------------------------
# The real trainer: CoolmanPPO on the battle, evaluated with the project's metric
# ----------------------------------------------------------------------------------------------------------------------


def parameters_are_finite(model: Any) -> bool:
    """
    :param model: an SB3 model.
    :return: whether every parameter of its policy is finite.
    """
    import torch as th

    with th.no_grad():
        return all(bool(th.isfinite(parameter).all()) for parameter in model.policy.parameters())


class TrialEvalCallback(BaseCallback):
    """
    Evaluate the model after the first update past each of the ``n_evaluations - 1`` intermediate thresholds (the
    last evaluation is on the final model, after ``learn``), report to the trial, and raise :class:`DivergenceError`
    as soon as an update leaves non-finite weights.

    Evaluating at the start of a rollout, rather than in ``_on_step``, evaluates the model just updated, never one in
    the middle of collecting its own rollout.

    :param evaluate: plays the evaluation battles with the current model and returns the metrics.
    :param report: the trial's reporter (raises ``optuna.TrialPruned`` to stop).
    :param settings: the study's settings (budget and number of evaluations).
    """

    def __init__(self, evaluate: Callable[[], dict[str, float]], report: Reporter, settings: ObjectiveSettings) -> None:
        super().__init__(verbose=0)
        self.evaluate = evaluate
        self.report = report
        # num_timesteps counts agent-steps, as the thresholds do
        self.thresholds = [settings.evaluation_interval * (index + 1) for index in range(settings.n_evaluations - 1)]
        self.n_done = 0

    def _on_rollout_start(self) -> None:
        if not parameters_are_finite(self.model):
            raise DivergenceError(f"non-finite weights after an update, at {self.num_timesteps} agent-steps")
        while self.n_done < len(self.thresholds) and self.num_timesteps >= self.thresholds[self.n_done]:
            self.n_done += 1
            metrics = self.evaluate()
            self.report(self.n_done, metrics["mean_reward"], metrics)

    def _on_step(self) -> bool:
        return True


def _finite_metrics(result: dict[str, Any]) -> dict[str, float]:
    """The numeric entries of an evaluation result; raises DivergenceError when the mean reward is not finite."""
    if "mean_reward" not in result:
        raise KeyError(f"The evaluation result has no 'mean_reward' (keys: {sorted(result)}).")
    metrics = {}
    for key, value in result.items():
        try:
            value = float(value)
        except (TypeError, ValueError):
            continue  # intervals, per-episode lists and names stay out of the trial's attributes
        # JSON has no inf/nan (a K/D ratio without deaths is inf): keep such metrics as None
        metrics[key] = value if math.isfinite(value) or key == "mean_reward" else None
    if not math.isfinite(metrics["mean_reward"]):
        raise DivergenceError(f"non-finite mean reward {metrics['mean_reward']}")
    return metrics


def train_and_evaluate(
    entry: dict[str, Any],
    settings: ObjectiveSettings,
    report: Reporter,
    seed: Optional[int],
    callbacks: Sequence[Any] = (),
) -> float:
    """
    Train the configured algorithm (CoolmanPPO by default) on the study's env for ``settings.n_timesteps`` agent-steps
    and return its final score (:func:`make_trial_evaluator`: on the battle the paper's mean reward, per agent and
    step, averaged over ``settings.eval_episodes`` battles against the configured opponent, greedy, with respawn
    unless ``settings.eval_respawn`` is false; on a PettingZoo env the mean agent return per episode).

    :param entry: the trial's RL Zoo entry (see :func:`trial_entry`).
    :param settings: the study's settings.
    :param report: called after each evaluation; raises ``optuna.TrialPruned`` to stop the trial.
    :param seed: the trial's seed (model and training env). The evaluation battles are seeded with the study's
        ``settings.seed + 10_000`` in every trial and every evaluation: all trials are scored on the same battles,
        so that their differences come from the hyperparameters, not from the draw of battles.
    :param callbacks: extra SB3 callbacks for ``learn`` (tests use one to inject a divergence).
    :return: the final evaluation's mean reward.
    :raises DivergenceError: when the weights or an evaluation stop being finite.
    """
    algo_class = get_algo_class(settings.algo)
    algo_kwargs, zoo_settings = preprocess_hyperparams(entry, algo_class)
    env_kwargs = {**settings.battle_kwargs, **zoo_settings["env_kwargs"]}
    check_budget(entry, settings)
    eval_seed = None if settings.seed is None else int(settings.seed) + 10_000
    play = make_trial_evaluator(settings, env_kwargs, eval_seed)

    def evaluate(model: Any) -> dict[str, float]:
        return _finite_metrics(play(model))

    env = make_trial_env(settings, env_kwargs, zoo_settings["n_envs"], seed)
    try:
        model = algo_class(zoo_settings["policy"], env, seed=seed, device=settings.device, verbose=settings.verbose,
                           **algo_kwargs)
        eval_callback = TrialEvalCallback(lambda: evaluate(model), report, settings)
        try:
            model.learn(total_timesteps=settings.n_timesteps, callback=[eval_callback, *callbacks])
        except (optuna.TrialPruned, DivergenceError, KeyboardInterrupt):
            raise
        except Exception as error:
            # NaN weights typically surface as a ValueError from torch.distributions on the next forward pass:
            # that is a divergence of this trial's hyperparameters, not a bug; anything else is re-raised.
            if not parameters_are_finite(model):
                raise DivergenceError(f"non-finite weights ({type(error).__name__}: {error})") from error
            raise
        if not parameters_are_finite(model):
            raise DivergenceError(f"non-finite weights after the last update, at {model.num_timesteps} agent-steps")
        metrics = evaluate(model)
        report(settings.n_evaluations, metrics["mean_reward"], metrics)
        return metrics["mean_reward"]
    finally:
        env.close()


# ----------------------------------------------------------------------------------------------------------------------
# The Optuna side
# ----------------------------------------------------------------------------------------------------------------------


def trial_seed(trial: optuna.Trial, settings: ObjectiveSettings) -> Optional[int]:
    """
    :param trial: the trial.
    :param settings: the study's settings.
    :return: ``settings.seed + n`` where ``n`` is the trial's number, or that of the trial it retries (so a retried
        trial repeats the training it replaces); ``None`` when the study has no seed.
    """
    if settings.seed is None:
        return None
    original = None
    if isinstance(trial, optuna.Trial):
        # Optuna's Trial has no public view of the system attributes, where the retry callback records the original
        original = trial.storage.get_trial_system_attrs(trial._trial_id).get("failed_trial")
    number = trial.number if original is None else int(original)
    return int(settings.seed) + number


class CoolmanObjective:
    """
    ``objective(trial) -> score``: sample, merge into the base entry, train and evaluate through ``trainer``, report
    each evaluation to the trial, prune when the pruner says so or when training diverges.

    User attributes written per trial: ``hyperparams`` (the trial's RL Zoo entry), ``evaluations`` (metrics of each
    evaluation), ``diverged`` (the reason, for pruned diverged trials).

    :param settings: the study's settings.
    :param trainer: the training-and-evaluation function (default: :func:`train_and_evaluate`).
    :param sampler: ``sampler(trial, n_agents=..., include=..., max_n_steps=...) -> hyperparams``
        (default: :func:`~sb3_coolman.tuning.samplers.sample_coolman_params`).
    """

    def __init__(
        self,
        settings: ObjectiveSettings,
        trainer: Optional[Trainer] = None,
        sampler: Optional[Callable[..., dict[str, Any]]] = None,
    ) -> None:
        self.settings = settings
        self.trainer = trainer if trainer is not None else train_and_evaluate
        self.sampler = sampler if sampler is not None else sample_coolman_params
        # A budget that cannot hold one rollout per evaluation is a configuration error: say so before any trial.
        if "n_steps" in settings.include:
            max_n_steps_exponent(settings.max_n_steps())
        else:
            check_budget(settings.base_hyperparams, settings)

    def sample_entry(self, trial: optuna.Trial) -> dict[str, Any]:
        """
        :param trial: a trial (or ``optuna.trial.FixedTrial`` to rebuild a finished trial's entry).
        :return: the trial's RL Zoo entry.
        """
        max_n_steps = self.settings.max_n_steps() if "n_steps" in self.settings.include else None
        sampled = self.sampler(trial, n_agents=self.settings.n_agents, include=self.settings.include,
                               max_n_steps=max_n_steps)
        return trial_entry(sampled, self.settings)

    def __call__(self, trial: optuna.Trial) -> float:
        entry = self.sample_entry(trial)
        trial.set_user_attr("hyperparams", to_yaml_value(entry))
        evaluations: list[dict[str, float]] = []
        trial.set_user_attr("evaluations", evaluations)  # a retried trial inherits its original's attributes

        def report(evaluation_index: int, score: float, metrics: Optional[dict[str, float]] = None) -> None:
            score = float(score)
            if not math.isfinite(score):
                raise DivergenceError(f"non-finite score {score} at evaluation {evaluation_index}")
            trial.report(score, step=int(evaluation_index))
            evaluations.append({"evaluation": int(evaluation_index), **(metrics or {"mean_reward": score})})
            trial.set_user_attr("evaluations", evaluations)
            # The last evaluation is the trial's value: its budget is spent, so it completes rather than prunes.
            if evaluation_index < self.settings.n_evaluations and trial.should_prune():
                raise optuna.TrialPruned(f"pruned after evaluation {evaluation_index} (score {score:.4g})")

        try:
            score = float(self.trainer(entry, self.settings, report, trial_seed(trial, self.settings)))
        except DivergenceError as error:
            trial.set_user_attr("diverged", str(error))
            raise optuna.TrialPruned(f"diverged: {error}") from error
        if not math.isfinite(score):
            trial.set_user_attr("diverged", f"non-finite final score {score}")
            raise optuna.TrialPruned(f"diverged: non-finite final score {score}")
        return score
