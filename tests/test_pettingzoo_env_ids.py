"""The PettingZoo env ids of the scripts (PARALLEL_ENV_IDS): their vec envs, YAML entries and examples/train.py runs."""

from pathlib import Path

import numpy as np
import pytest
import yaml

from sb3_coolman import zoo
from sb3_coolman.zoo.envs import PARALLEL_ENV_IDS, make_parallel_env_id, train_env_ids
from sb3_coolman.zoo.hyperparams import read_hyperparams_file

pytest.importorskip("mpe2", reason="simple-spread-n3 needs mpe2 (pip install 'sb3_coolman[mpe]')")

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def load_train_script():
    from sb3_coolman import train

    return train


def test_env_ids_build_the_layouts_they_promise():
    spread = make_parallel_env_id("simple-spread-n3", n_envs=2, seed=0)
    assert spread.num_envs == 6 and spread.n_agents == 3 and spread.n_groups == 1 and spread.position_channels == (2, 3)
    battle = make_parallel_env_id("battle-v4-selfplay", n_envs=1, seed=0)
    # self-play: both teams learn with one policy, one critic group per team
    assert battle.num_envs == 12 and battle.n_agents == 6 and battle.n_groups == 2 and battle.position_channels == (7, 8)
    assert zoo.get_env_kwargs("battle-v4-selfplay")["minimap_mode"] is True
    assert make_parallel_env_id("simple-spread-n6", n_envs=1, seed=0).n_agents == 6
    # the predators learn (one group of 8), the 16 prey move at random and get no slots
    pursuit = make_parallel_env_id("adversarial-pursuit-n8", n_envs=1, seed=0)
    assert pursuit.num_envs == 8 and pursuit.n_agents == 8 and pursuit.n_groups == 1 and pursuit.position_channels == (7, 8)
    assert set(PARALLEL_ENV_IDS) <= set(train_env_ids()) and set(zoo.ENV_IDS) <= set(train_env_ids())
    with pytest.raises(ValueError, match="Unknown env id"):
        zoo.get_env_kwargs("simple-tag")


@pytest.mark.parametrize("algo", ["coolman_ppo", "ppo"])
def test_yaml_entries_are_valid(algo):
    data = read_hyperparams_file(EXAMPLES / "hyperparams" / f"{algo}.yml")
    for env_id in PARALLEL_ENV_IDS:
        algo_kwargs, settings = zoo.preprocess_hyperparams(data[env_id], zoo.get_algo_class(algo))
        vec_env = make_parallel_env_id(env_id, n_envs=settings["n_envs"], monitor=False)
        assert algo_kwargs["batch_size"] % vec_env.n_agents == 0
        assert (algo_kwargs["n_steps"] * vec_env.num_envs) % algo_kwargs["batch_size"] == 0


@pytest.mark.filterwarnings("ignore:You have specified a mini-batch size")
@pytest.mark.parametrize("algo", ["coolman_ppo", "ppo"])
@pytest.mark.parametrize("env_id", ["simple-spread-n3", "battle-v4-selfplay"])
def test_train_script_runs_on_pettingzoo_env_ids(tmp_path, algo, env_id):
    train = load_train_script()
    folder = train.main([
        "--algo", algo, "--env", env_id, "-n", "96", "--seed", "1", "-f", str(tmp_path), "--eval-freq", "48",
        "--eval-episodes", "1", "--save-freq", "-1", "--num-threads", "1", "--no-progress", "--verbose", "0",
        "--env-kwargs", "max_cycles:8", "--hyperparams", "n_envs:1", "n_steps:4", "n_epochs:1",
        "batch_size:6" if env_id == "simple-spread-n3" else "batch_size:12",
    ])
    assert zoo.get_algo_class(algo).load(folder / f"{env_id}.zip", device="cpu").num_timesteps >= 96
    entry = yaml.safe_load((folder / env_id / "config.yml").read_text())[env_id]
    assert entry["env_kwargs"]["max_cycles"] == 8
    monitor = zoo.read_monitor_csv(folder / "monitor.csv")
    assert set(monitor["l"]) == {8.0}
    # one evaluation episode: all slots of the one evaluation copy
    n_slots = 3 if env_id == "simple-spread-n3" else 12
    assert np.load(folder / "evaluations.npz")["results"].shape[1] == n_slots
