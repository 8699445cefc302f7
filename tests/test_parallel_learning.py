"""
Slow learning test on a PettingZoo env: CoolmanPPO against SB3's PPO on MPE simple_spread (N = 3) at an equal
budget, both with the ``simple-spread-n3`` entries of ``examples/hyperparams/`` (identical but for the critic), through
:func:`sb3_coolman.envs.make_parallel_vec_env`. Run with ``pytest -m slow tests/test_parallel_learning.py -s``;
docs/RESULTS.md has the numbers measured with it.
"""

from pathlib import Path

import numpy as np
import pytest
import torch as th

from sb3_coolman import zoo

pytest.importorskip("mpe2", reason="simple_spread needs mpe2 (pip install 'sb3_coolman[mpe]')")

HYPERPARAMS = Path(__file__).resolve().parents[1] / "examples" / "hyperparams"
ENV_ID = "simple-spread-n3"
#: agent-steps per training (8 copies x 3 agents, 25-step episodes): 30-70 s each on one core
BUDGET = 100_000
SEEDS = (0, 1)
#: the score: mean episode reward (per agent) of the training episodes of the last fifth of the budget
LAST_FRACTION = 0.2
#: a uniformly random team's score (measured over 960 episodes, docs/RESULTS.md)
RANDOM_SCORE = -27.0


def train_and_score(algo: str, seed: int, budget: int = BUDGET) -> float:
    """
    Train ``algo`` with its YAML entry for ``budget`` agent-steps and score it.

    :param algo: ``coolman_ppo`` or ``ppo``.
    :param seed: the seed (of the model and the env).
    :param budget: agent-steps.
    :return: the mean per-agent episode reward of the episodes that ended in the last ``LAST_FRACTION`` of training.
    """
    th.set_num_threads(1)
    raw, _ = zoo.load_hyperparams(algo, ENV_ID, HYPERPARAMS)
    algo_class = zoo.get_algo_class(algo)
    algo_kwargs, settings = zoo.preprocess_hyperparams(raw, algo_class)
    env = zoo.make_parallel_env_id(ENV_ID, n_envs=settings["n_envs"], seed=seed)
    model = algo_class(settings["policy"], env, seed=seed, **algo_kwargs)
    returns, ends = [], []

    def record(locals_, _globals) -> bool:
        for info in locals_["infos"]:
            if "episode" in info:
                returns.append(info["episode"]["r"])
                ends.append(model.num_timesteps)
        return True

    from stable_baselines3.common.callbacks import CallbackList, ConvertCallback

    model.learn(budget, callback=CallbackList([ConvertCallback(record)]))
    returns, ends = np.asarray(returns), np.asarray(ends)
    return float(returns[ends > (1 - LAST_FRACTION) * model.num_timesteps].mean())


@pytest.fixture(scope="module")
def scores() -> dict:
    """Both algorithms, both seeds, one budget: trained once for the tests of this module."""
    result = {algo: [train_and_score(algo, seed) for seed in SEEDS] for algo in ("coolman_ppo", "ppo")}
    print(f"\nsimple_spread N=3, {BUDGET} agent-steps, seeds {SEEDS}, mean episode reward of the last fifth: {result}")
    return result


@pytest.mark.slow
@pytest.mark.timeout(1200)
def test_ppo_learns_simple_spread_through_make_parallel_vec_env(scores):
    # the vec env path (slots, time limits that bootstrap, seeding) is sound: SB3's PPO learns on it. A uniformly random
    # team scores -27.0 (+-0.3) per agent and episode (docs/RESULTS.md)
    assert min(scores["ppo"]) > RANDOM_SCORE + 3.0, scores


@pytest.mark.slow
@pytest.mark.timeout(1200)
@pytest.mark.xfail(
    reason="measured (docs/RESULTS.md, 5 seeds): with the same untuned settings SB3's PPO is ahead of CoolmanPPO on "
    "simple_spread from 100k to 200k agent-steps, and CoolmanPPO's seeds spread widely (seed 1 is near random at 100k); "
    "kept to show when that changes",
    strict=False,
)
def test_coolman_beats_ppo_on_simple_spread(scores):
    assert np.mean(scores["coolman_ppo"]) > np.mean(scores["ppo"]), scores
