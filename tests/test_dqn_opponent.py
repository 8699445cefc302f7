"""Tests of the frozen DQN opponent: the shipped checkpoint, offline loading, installs, mirroring, bad specs."""

import copy
import json
import pickle
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch as th
from conftest import import_script
from gymnasium import spaces

from sb3_coolman import pretrained, train_opponent
from sb3_coolman.envs import BattleEnv, OpponentInputs, make_battle_vec_env, make_opponent
from sb3_coolman.envs.battle import OBSERVATION_SHAPE, POSITION_CHANNELS
from sb3_coolman.envs.dqn_opponent import (
    CHECKPOINT_DIR,
    CHECKPOINT_NAME,
    MIRRORED_ACTION,
    DQNOpponent,
    mirror_observations,
)
from sb3_coolman.envs.opponents import ATTACK_ACTION_BASE, ATTACK_OFFSETS, MOVE_OFFSETS
from sb3_coolman.zoo.runs import list_checkpoints

REPO_ROOT = Path(__file__).resolve().parent.parent
SHIPPED_WEIGHTS = CHECKPOINT_DIR / f"{CHECKPOINT_NAME}.pt"
SHIPPED_SPEC = CHECKPOINT_DIR / f"{CHECKPOINT_NAME}.json"
OBSERVATION_SPACE = spaces.Box(0.0, 2.0, shape=OBSERVATION_SHAPE, dtype=np.float32)


# ---------------------------------------------------------------------------------------------------------------------
# The shipped checkpoint
# ---------------------------------------------------------------------------------------------------------------------


def test_shipped_checkpoint_is_the_q_network_only_and_small():
    assert SHIPPED_WEIGHTS.is_file() and SHIPPED_SPEC.is_file()
    assert SHIPPED_WEIGHTS.stat().st_size < 5 * 1024 * 1024
    spec = json.loads(SHIPPED_SPEC.read_text())
    assert tuple(spec["observation_space"]["shape"]) == OBSERVATION_SHAPE and spec["action_space"]["n"] == 21
    state_dict = th.load(SHIPPED_WEIGHTS, map_location="cpu", weights_only=True)
    # the Q-network alone: no target network, no optimizer state
    assert all(key.startswith(("features_extractor.", "q_net.")) for key in state_dict)
    assert sum(value.numel() for value in state_dict.values()) == spec["n_parameters"]
    assert spec["training"]["agent_steps"] > 0 and "command" in spec["training"]


def test_dqn_opponent_loads_offline_and_plays(monkeypatch):
    def refuse(*args, **kwargs):
        raise OSError("network access during the test")

    monkeypatch.setattr(socket.socket, "connect", refuse)
    monkeypatch.setattr(socket, "create_connection", refuse)
    opponent = make_opponent("dqn", OBSERVATION_SPACE, spaces.Discrete(21))
    assert isinstance(opponent, DQNOpponent) and opponent.mirror
    env = BattleEnv(n_agents=4, n_opponents=4, map_size=10, max_cycles=5, opponent="dqn", seed=0)
    env.reset()
    for _ in range(5):
        env.step({agent: 6 for agent in env.agents})
    assert env.last_battle is not None and env.last_battle["length"] == 5


def test_importing_the_env_package_does_not_load_the_opponent():
    # "dqn" and "coolman" are registered by reference: their modules are imported, no weights are read until a team is built
    code = ("import torch; loads = []; load = torch.load; "
            "torch.load = lambda *args, **kwargs: loads.append(args) or load(*args, **kwargs); "
            "import sb3_coolman.envs; print(len(loads))")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=REPO_ROOT)
    assert result.stdout.strip() == "0"


def test_non_editable_install_finds_the_checkpoint(tmp_path):
    # a wheel built from the package sources (as `pip install .` on a fresh clone does), installed into a target
    # folder, offline, then imported from outside the repository
    source = tmp_path / "source"
    source.mkdir()
    for name in ("pyproject.toml", "setup.cfg", "README.md"):
        if (REPO_ROOT / name).is_file():
            shutil.copy(REPO_ROOT / name, source / name)
    shutil.copytree(REPO_ROOT / "sb3_coolman", source / "sb3_coolman", ignore=shutil.ignore_patterns("__pycache__"))
    target = tmp_path / "site"
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-deps", "--no-build-isolation", "--no-index", "--quiet",
         "--target", str(target), str(source)],
        check=True, capture_output=True, text=True,
    )
    code = (
        "import sb3_coolman, json; from sb3_coolman.envs import make_opponent; opponent = make_opponent('dqn'); "
        "print(json.dumps([sb3_coolman.__file__, opponent.spec['_path']]))"
    )
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=tmp_path,
        env={"PYTHONPATH": str(target), "PATH": "/usr/bin:/bin"},
    )
    package_file, spec_path = json.loads(result.stdout.strip().splitlines()[-1])
    assert Path(package_file).is_relative_to(target) and Path(spec_path).is_relative_to(target)


# ---------------------------------------------------------------------------------------------------------------------
# Bad specs
# ---------------------------------------------------------------------------------------------------------------------


def test_wrong_observation_shape_is_refused_clearly():
    minimap_off = spaces.Box(0.0, 2.0, shape=(13, 13, 5), dtype=np.float32)
    with pytest.raises(ValueError, match="trained on observations of shape"):
        make_opponent("dqn", minimap_off, spaces.Discrete(21))
    with pytest.raises(ValueError, match="trained on observations of shape"):
        make_opponent("dqn", OBSERVATION_SPACE, spaces.Discrete(9))
    opponent = make_opponent("dqn")
    opponent.reset(np.random.default_rng(0), 12)
    wrong = OpponentInputs.from_arrays(np.zeros((2, 11, 11, 9), np.float32), np.zeros((2, 2)), np.zeros((1, 2)))
    with pytest.raises(ValueError, match="observations of shape"):
        opponent.act(wrong)
    with pytest.raises(ValueError, match="missing"):
        DQNOpponent(path=CHECKPOINT_DIR / "no_such_checkpoint.json")


# ---------------------------------------------------------------------------------------------------------------------
# Export and mirroring
# ---------------------------------------------------------------------------------------------------------------------


def test_export_round_trip_gives_the_models_greedy_actions(tmp_path):
    from stable_baselines3 import DQN

    from sb3_coolman.common.torch_layers import GridCNN

    th.manual_seed(0)
    env = make_battle_vec_env(n_envs=1, seed=0, n_agents=3, n_opponents=3, map_size=10, max_cycles=10)
    model = DQN("MlpPolicy", env, buffer_size=1_000, device="cpu", seed=0,
                policy_kwargs=dict(features_extractor_class=GridCNN, net_arch=[]))
    weights, spec_path = train_opponent.export_q_network(model, tmp_path, metadata=dict(agent_steps=0))
    assert weights.stat().st_size < 5 * 1024 * 1024
    observations = env.reset()
    inputs = OpponentInputs.from_arrays(observations, np.zeros((3, 2)), np.zeros((3, 2)))
    plain = DQNOpponent(path=spec_path, mirror=False)
    expected, _ = model.predict(observations, deterministic=True)
    np.testing.assert_array_equal(plain.act(inputs), expected)
    mirrored = DQNOpponent(path=spec_path, mirror=True)
    mirrored.reset(np.random.default_rng(0), 10)
    expected_mirrored, _ = model.predict(mirror_observations(observations, 10), deterministic=True)
    np.testing.assert_array_equal(mirrored.act(inputs), MIRRORED_ACTION[expected_mirrored])


def test_mirrored_actions_negate_dx():
    np.testing.assert_array_equal(MIRRORED_ACTION[MIRRORED_ACTION], np.arange(21))
    for action, (dx, dy) in enumerate(MOVE_OFFSETS):
        np.testing.assert_array_equal(MOVE_OFFSETS[MIRRORED_ACTION[action]], (-dx, dy))
    for index, (dx, dy) in enumerate(ATTACK_OFFSETS):
        np.testing.assert_array_equal(ATTACK_OFFSETS[MIRRORED_ACTION[ATTACK_ACTION_BASE + index] - ATTACK_ACTION_BASE],
                                      (-dx, dy))


def engine_observations(env: BattleEnv, handle) -> np.ndarray:
    """Observations as the battle builds them: the engine's 7 view channels, then its two position features."""
    view, features = env.engine.get_observation(handle)
    tiled = np.broadcast_to(features[:, None, None, -len(POSITION_CHANNELS):], (*view.shape[:3], len(POSITION_CHANNELS)))
    return np.concatenate([view, tiled], axis=-1)


@pytest.mark.parametrize("map_size", [12, 20])
def test_mirrored_blue_view_is_the_red_view_of_the_mirrored_battle(map_size):
    n_units = 6
    env = BattleEnv(n_agents=n_units, n_opponents=n_units, map_size=map_size, seed=0)
    env.reset()
    red, blue = env.handles
    rng = np.random.default_rng(map_size)
    cells = [(x, y) for x in range(1, map_size - 1) for y in range(1, map_size - 1)]
    chosen = [cells[i] for i in rng.choice(len(cells), size=2 * n_units, replace=False)]
    red_cells, blue_cells = chosen[:n_units], chosen[n_units:]

    def mirror(cells):
        return [(map_size - 1 - x, y) for x, y in cells]

    def place(red_cells, blue_cells):
        env.engine.reset()
        env.engine.add_agents(red, method="custom", pos=[[x, y, 0] for x, y in red_cells])
        env.engine.add_agents(blue, method="custom", pos=[[x, y, 0] for x, y in blue_cells])

    place(red_cells, blue_cells)
    blue_views = mirror_observations(engine_observations(env, blue), map_size)
    blue_positions = env.engine.get_pos(blue)
    place(mirror(blue_cells), mirror(red_cells))
    red_views = engine_observations(env, red)
    red_index = {tuple(cell): k for k, cell in enumerate(env.engine.get_pos(red).tolist())}
    for k, (x, y) in enumerate(blue_positions.tolist()):
        np.testing.assert_allclose(blue_views[k], red_views[red_index[(map_size - 1 - x, y)]], atol=1e-6)


@pytest.mark.slow
def test_self_play_of_the_shipped_network_is_symmetric():
    # With mirroring, the same network on both sides plays a mirror-symmetric game: kills and deaths balance.
    # (Without mirroring, blue sees positions it never saw in training and loses clearly.)
    from sb3_coolman.evaluation import evaluate_battle

    results = evaluate_battle(pretrained.load("dqn-battle-8v8"), n_episodes=4, respawn=True, opponent="dqn", max_cycles=200)
    total = results["hits"] + results["expired"]
    assert total > 0 and abs(results["hits"] - results["expired"]) / total < 0.25, results


def test_train_opponent_checkpoints_resumes_and_exports(tmp_path, capsys):
    common = ["--learning-starts", "64", "--buffer-size", "2000", "--batch-size", "16", "--save-freq", "128",
              "--random-fraction", "0.5", "--log-dir", str(tmp_path / "run"), "--export-dir", str(tmp_path / "export"),
              "--evaluate-episodes", "0"]
    assert train_opponent.cli(["--total-steps", "256", *common]) == 0
    assert list_checkpoints(tmp_path / "run")[-1][0] == 256
    # run again with a larger budget: it resumes from the 256-step checkpoint instead of starting over
    assert train_opponent.main(["--total-steps", "384", *common]) == tmp_path / "export" / f"{CHECKPOINT_NAME}.json"
    assert "Resuming from" in capsys.readouterr().out
    spec = json.loads((tmp_path / "export" / f"{CHECKPOINT_NAME}.json").read_text())
    assert spec["training"]["agent_steps"] == 384
    assert [phase["opponent"] for phase in spec["training"]["phases"]] == ["random", "scripted"]
    opponent = DQNOpponent(path=tmp_path / "export" / f"{CHECKPOINT_NAME}.json")
    opponent.reset(np.random.default_rng(0), 12)
    inputs = OpponentInputs.from_arrays(np.zeros((2, *OBSERVATION_SHAPE), np.float32), np.zeros((2, 2)), np.zeros((1, 2)))
    assert opponent.act(inputs).shape == (2,)


# ---------------------------------------------------------------------------------------------------------------------
# One forward pass for all battle copies
# ---------------------------------------------------------------------------------------------------------------------


def _rollout(batch_opponents: bool, n_steps: int = 150, **battle_kwargs):
    venv = make_battle_vec_env(n_envs=3, seed=11, opponent="dqn", batch_opponents=batch_opponents, **battle_kwargs)
    rng = np.random.default_rng(5)
    record = [venv.reset()]
    for _ in range(n_steps):
        observations, rewards, dones, infos = venv.step(rng.integers(0, 21, venv.num_envs))
        record += [observations, rewards, dones, [info.get("battle") for info in infos]]
    venv.close()
    return record


@pytest.mark.parametrize("respawn", [True, False])
def test_batched_opponent_plays_the_same_battles_as_one_call_per_copy(respawn):
    # without respawn, battles end at different steps and copies field different numbers of units (some none)
    battle_kwargs = dict(n_agents=4, n_opponents=4, map_size=10, max_cycles=40, respawn=respawn)
    batched, per_copy = _rollout(True, **battle_kwargs), _rollout(False, **battle_kwargs)
    assert len(batched) == len(per_copy)
    for a, b in zip(batched, per_copy):
        if isinstance(a, np.ndarray):
            np.testing.assert_array_equal(a, b)
        else:
            assert a == b


def test_act_batch_matches_act_team_by_team_and_falls_back_on_other_networks():
    rng = np.random.default_rng(0)
    opponents = [make_opponent("dqn", OBSERVATION_SPACE, spaces.Discrete(21)) for _ in range(3)]
    for opponent, map_size in zip(opponents, (12, 12, 20)):
        opponent.reset(np.random.default_rng(0), map_size)
    # one network for every opponent from the shipped file; a pickled copy (a vec env's battle copy) shares it too
    assert opponents[0].q_network is opponents[1].q_network is opponents[2].q_network
    pickled = pickle.loads(pickle.dumps(opponents[0]))
    assert pickled.q_network is opponents[0].q_network and pickled.map_size == 12
    inputs = [
        OpponentInputs.from_arrays(
            rng.uniform(0, 1, (n, *OBSERVATION_SHAPE)).astype(np.float32), np.zeros((n, 2), int), np.zeros((1, 2), int)
        )
        for n in (5, 0, 8)
    ]
    expected = [opponent.act(team_inputs) for opponent, team_inputs in zip(opponents, inputs)]
    batched = DQNOpponent.act_batch(opponents, inputs)  # two maps: mirrored team by team
    assert [a.shape for a in batched] == [(5,), (0,), (8,)]
    for a, b in zip(batched, expected):
        np.testing.assert_array_equal(a, b)
    opponents[2].reset(np.random.default_rng(0), 12)  # one map: mirrored in one go
    expected[2] = opponents[2].act(inputs[2])
    for a, b in zip(DQNOpponent.act_batch(opponents, inputs), expected):
        np.testing.assert_array_equal(a, b)
    # a team on its own network is asked on its own: same actions, no mixing of weights
    other = DQNOpponent.__new__(DQNOpponent)
    other.__dict__.update(opponents[2].__dict__)
    other.q_network = copy.deepcopy(opponents[2].q_network)
    with th.no_grad():
        for parameter in other.q_network.parameters():
            parameter.mul_(-1.0)
    mixed = DQNOpponent.act_batch([opponents[0], other], [inputs[0], inputs[2]])
    np.testing.assert_array_equal(mixed[0], expected[0])
    np.testing.assert_array_equal(mixed[1], other.act(inputs[2]))
    assert not np.array_equal(mixed[1], expected[2])


def test_a_subclass_with_its_own_act_is_asked_in_turn():
    class AlwaysStay(DQNOpponent):
        def act(self, inputs):
            return np.full(inputs.n_units, 6, dtype=np.int64)

    opponents = [AlwaysStay(), make_opponent("dqn", OBSERVATION_SPACE, spaces.Discrete(21))]
    for opponent in opponents:
        opponent.reset(np.random.default_rng(0), 12)
    observations = np.random.default_rng(1).uniform(0, 1, (4, *OBSERVATION_SHAPE)).astype(np.float32)
    inputs = [OpponentInputs.from_arrays(observations, np.zeros((4, 2), int), np.zeros((1, 2), int))] * 2
    stay, greedy = DQNOpponent.act_batch(opponents, inputs)
    np.testing.assert_array_equal(stay, np.full(4, 6))
    np.testing.assert_array_equal(greedy, opponents[1].act(inputs[1]))


def test_given_opponent_actions_are_checked_used_once_and_dropped_at_reset():
    env = BattleEnv(n_agents=2, n_opponents=2, map_size=8, max_cycles=10, opponent="dqn", seed=0)
    with pytest.raises(RuntimeError, match="reset"):
        env.opponent_inputs()
    env.reset()
    assert env.opponent_inputs().n_units == 2
    env.set_opponent_actions(np.array([0, 1, 2]))
    with pytest.raises(ValueError, match=r"set_opponent_actions got int64 actions of shape \(3,\), expected \(2,\)"):
        env.step({agent: 6 for agent in env.agents})
    env.reset()
    env.set_opponent_actions(np.array([0, 25]))
    with pytest.raises(ValueError, match=r"set_opponent_actions got actions outside \[0, 21\)"):
        env.step({agent: 6 for agent in env.agents})
    env.reset()
    env.set_opponent_actions(np.array([0, 1]))
    env.reset()  # a reset drops actions given for the battle before it
    env.step({agent: 6 for agent in env.agents})
    assert env._given_opponent_actions is None


# ---------------------------------------------------------------------------------------------------------------------
# Opted-in low precision
# ---------------------------------------------------------------------------------------------------------------------


def _battle_observations(n_steps: int = 60) -> np.ndarray:
    """The blue team's observations of a short battle against the DQN team (what the opponent really sees), as
    ``benchmarks/bench_opponent.py`` measures the agreement on."""
    return import_script("benchmarks", "bench_opponent").battle_observations(n_steps)


def test_low_precision_opponent_is_autocast_with_weights_cast_once_and_float32_stays_the_default():
    default = DQNOpponent()
    assert default.precision == "fp32" and default.encoder_dtype is None and "precision" not in repr(default)
    low = make_opponent("dqn", OBSERVATION_SPACE, spaces.Discrete(21), precision="bf16")
    assert low.encoder_dtype == th.bfloat16 and "precision=bf16" in repr(low)
    assert low.q_network is default.q_network  # the float32 weights are shared; only the encoder has a bf16 copy
    observations = _battle_observations()
    assert len(observations) > 200
    # the same arithmetic as autocast of the encoder (weights and inputs rounded to bf16), with a float32 head
    network = default.q_network
    with th.no_grad(), th.autocast("cpu", dtype=th.bfloat16):
        features = network.features_extractor(th.as_tensor(observations))
    reference = network.q_net(features.float()).numpy()
    q_low = low.q_values(observations)
    np.testing.assert_allclose(q_low, reference, rtol=0, atol=1e-5)
    # and close to float32: what changes is the rounding; greedy actions agree except at near ties
    q_full = default.q_values(observations)
    scale = float(np.abs(q_full).max())
    assert np.abs(q_low - q_full).max() < 0.05 * scale
    assert np.mean(q_low.argmax(1) == q_full.argmax(1)) > 0.9
    assert low.encoder_dtype is pickle.loads(pickle.dumps(low)).encoder_dtype
    # a batch of teams of both precisions asks each team with its own
    low.reset(np.random.default_rng(0), 12)
    default.reset(np.random.default_rng(0), 12)
    inputs = OpponentInputs.from_arrays(observations[:8], np.zeros((8, 2), int), np.zeros((1, 2), int))
    mixed = DQNOpponent.act_batch([default, low], [inputs, inputs])
    np.testing.assert_array_equal(mixed[0], default.act(inputs))
    np.testing.assert_array_equal(mixed[1], low.act(inputs))


def test_an_opponent_pickled_before_the_precision_option_plays_in_float32():
    state = DQNOpponent().__getstate__()
    del state["precision"], state["encoder_dtype"]
    old = DQNOpponent.__new__(DQNOpponent)
    old.__setstate__(state)
    assert old.precision == "fp32" and old.encoder_dtype is None


def test_bad_opponent_precision_is_refused_clearly():
    with pytest.raises(ValueError, match=r"DQNOpponent precision must be one of .*'fp32'.*got 'half'"):
        DQNOpponent(precision="half")
    with pytest.raises(ValueError, match="needs a CUDA device"):
        DQNOpponent(precision="fp16")
