"""
The frozen DQN opponent shipped with the package: ``BattleEnv(opponent="dqn")``.

The CooLMAN paper evaluates against an "enemy army pre-trained using DQN". MAgent's pretrained battle models are
gone, so the project trains its own (``python -m sb3_coolman.train_opponent``; how, and how strong it is:
``docs/OPPONENT.md``) and ships only the Q-network's weights (``opponents/dqn_battle_8v8.pt``: the GridCNN encoder and
the linear Q-head, no target network, no optimizer state) with a JSON of its spaces and architecture
(``opponents/dqn_battle_8v8.json``).
Nothing is loaded at import: the weights are read (offline, from the installed package) when an opponent is built.

The network was trained as the red (left) team. As the blue team it starts on the right half, so by default every
blue observation is mirrored left-right into the red frame (view columns reversed, the x position channel
reflected, the minimap columns remapped) and the chosen action mirrored back: the opponent then sees exactly the
observations it was trained on, in the mirrored battle (checked in ``tests/test_dqn_opponent.py``).

``sb3_coolman.envs`` registers :func:`make_dqn_opponent` as ``"dqn"`` in
:data:`~sb3_coolman.envs.opponents.OPPONENT_REGISTRY`.
"""

import copy
import functools
import json
import math
import weakref
from pathlib import Path
from typing import Any, List, Optional, Sequence, Union

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.torch_layers import create_mlp
from torch import nn

from sb3_coolman.common.precision import PRECISIONS, float32_region, precision_name, resolve_precision
from sb3_coolman.common.torch_layers import GridCNN
from sb3_coolman.envs.battle import POSITION_CHANNELS
from sb3_coolman.envs.opponents import ATTACK_ACTION_BASE, ATTACK_OFFSETS, MOVE_OFFSETS, Opponent, OpponentInputs

#: Folder of the shipped checkpoint (package data).
CHECKPOINT_DIR = Path(__file__).resolve().parent / "opponents"
#: Base name of the shipped checkpoint's files.
CHECKPOINT_NAME = "dqn_battle_8v8"
#: The observation's minimap channels (own team, enemy team): a whole-map density image scaled onto the view.
MINIMAP_CHANNELS = (3, 6)
#: Index of the x position channel (x / map_size).
X_POSITION_CHANNEL = POSITION_CHANNELS[0]
SUPPORTED_FORMAT_VERSIONS = (1,)


def _mirrored_action_table() -> np.ndarray:
    """
    :return: (21,) action -> the action with dx negated (the left-right mirror image).
    """
    table = np.arange(len(MOVE_OFFSETS) + len(ATTACK_OFFSETS), dtype=np.int64)
    for offsets, base in ((MOVE_OFFSETS, 0), (ATTACK_OFFSETS, ATTACK_ACTION_BASE)):
        index_of = {(int(dx), int(dy)): base + i for i, (dx, dy) in enumerate(offsets)}
        for i, (dx, dy) in enumerate(offsets):
            table[base + i] = index_of[(-int(dx), int(dy))]
    return table


#: action -> its left-right mirror image
MIRRORED_ACTION = _mirrored_action_table()


def minimap_column_permutation(map_size: int, view_width: int) -> np.ndarray:
    """
    Where each minimap column goes under the left-right mirror of the map.

    The engine draws the whole map onto the view's grid with ``column = x // scale``, ``scale = ceil(map_size /
    view_width)`` (measured on magent2 0.3.4 for maps 12, 20 and 30); the mirror ``x -> map_size - 1 - x`` then maps
    column ``c`` to ``n_columns - 1 - c`` exactly when ``scale`` divides ``map_size`` (maps up to 13, and 14-26 even,
    ...), and to the column of the mirrored centre of ``c`` otherwise.

    :param map_size: side of the map.
    :param view_width: width of the observation (13).
    :return: (view_width,) source column of every destination column, -1 where no source column exists.
    """
    scale = max(1, math.ceil(map_size / view_width))
    n_columns = math.ceil(map_size / scale)
    source = np.full(view_width, -1, dtype=np.int64)
    for column in range(min(n_columns, view_width)):
        centre = column * scale + (scale - 1) / 2
        mirrored = int(np.clip((map_size - 1 - centre) // scale, 0, min(n_columns, view_width) - 1))
        source[mirrored] = column
    return source


def mirror_observations(observations: np.ndarray, map_size: int) -> np.ndarray:
    """
    The left-right mirror image of battle observations (what a unit at ``map_size - 1 - x`` would see in the
    mirrored battle).

    Shapes:
        - observations: (n, 13, 13, 9) float32, channels last, view row = y, view column = x
        - return: (n, 13, 13, 9)

    :param observations: the units' observations.
    :param map_size: side of the map.
    :return: the mirrored observations.
    """
    source_columns, channels, empty_columns = _mirror_gather(map_size, observations.shape[2], observations.shape[3])
    # one gather (n, rows=y, cols=x, channels) -> (n, y, mirrored x, channels): the local view channels' columns are
    # reversed; the minimap is in map coordinates, not centred on the unit, so its columns are remapped instead
    mirrored = observations[:, :, source_columns, channels]
    for channel in MINIMAP_CHANNELS:
        mirrored[:, :, empty_columns, channel] = 0.0
    # x / map_size -> (map_size - 1 - x) / map_size
    mirrored[..., X_POSITION_CHANNEL] = (map_size - 1) / map_size - observations[..., X_POSITION_CHANNEL]
    return mirrored


@functools.lru_cache(maxsize=64)
def _mirror_gather(map_size: int, view_width: int, n_channels: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    The indices of :func:`mirror_observations`' gather.

    Shapes:
        - source columns, channels: (view_width, n_channels) int, the source column and channel of every
          destination column and channel
        - empty columns: (view_width,) bool, destination columns of the minimap that no source column maps to

    :param map_size: side of the map.
    :param view_width: width of the observation.
    :param n_channels: channels of the observation.
    :return: source columns, channels, empty minimap columns.
    """
    source_columns = np.repeat((view_width - 1 - np.arange(view_width))[:, None], n_channels, axis=1)
    minimap_source = minimap_column_permutation(map_size, view_width)
    for channel in MINIMAP_CHANNELS:
        source_columns[:, channel] = np.maximum(minimap_source, 0)
    channels = np.repeat(np.arange(n_channels)[None, :], view_width, axis=0)
    return source_columns, channels, minimap_source < 0


class FrozenQNetwork(nn.Module):
    """
    The shipped Q-network, with the same module names as SB3's ``QNetwork`` (so its ``state_dict`` loads as is).

    Shapes:
        - observations: (batch, 13, 13, 9)
        - output: (batch, n_actions)

    :param observation_space: one unit's observation space.
    :param n_actions: number of actions.
    :param features_extractor_kwargs: ``GridCNN`` keyword arguments.
    :param net_arch: hidden layers of the Q-head (``[]``: linear).
    """

    def __init__(
        self, observation_space: spaces.Box, n_actions: int, features_extractor_kwargs: dict[str, Any], net_arch: list[int]
    ) -> None:
        super().__init__()
        self.features_extractor = GridCNN(observation_space, **features_extractor_kwargs)
        self.q_net = nn.Sequential(*create_mlp(self.features_extractor.features_dim, n_actions, list(net_arch)))

    def forward(self, observations: th.Tensor) -> th.Tensor:
        return self.q_net(self.features_extractor(observations))


def read_spec(path: Optional[Union[str, Path]] = None) -> dict[str, Any]:
    """
    Read and check the checkpoint's JSON.

    :param path: the JSON (default: the shipped one).
    :return: the spec.
    """
    # absolute: a pickled opponent (a vec env's copy, a subprocess) reloads its network from this path
    path = (Path(path) if path is not None else CHECKPOINT_DIR / f"{CHECKPOINT_NAME}.json").resolve()
    if not path.is_file():
        raise ValueError(
            f"The DQN opponent's spec {path} is missing: the package was installed without its data, or the opponent "
            "has not been exported yet (python -m sb3_coolman.train_opponent). Use opponent='random' or 'scripted'."
        )
    spec = json.loads(path.read_text())
    if spec.get("format_version") not in SUPPORTED_FORMAT_VERSIONS:
        raise ValueError(f"{path} has format_version {spec.get('format_version')!r}; supported: {SUPPORTED_FORMAT_VERSIONS}.")
    if spec["architecture"]["features_extractor"] != "GridCNN":
        raise ValueError(f"{path} describes a {spec['architecture']['features_extractor']} encoder; only GridCNN is known.")
    spec["_path"] = str(path)
    return spec


def spec_spaces(spec: dict[str, Any]) -> tuple[spaces.Box, spaces.Discrete]:
    """
    :param spec: a checkpoint spec.
    :return: the observation and action spaces the network was trained on.
    """
    observation = spec["observation_space"]
    observation_space = spaces.Box(
        low=observation["low"],
        high=observation["high"],
        shape=tuple(observation["shape"]),
        dtype=np.dtype(observation["dtype"]),
    )
    return observation_space, spaces.Discrete(int(spec["action_space"]["n"]))


#: (weights file, its mtime and size, device, architecture) -> the loaded network, while some opponent holds it
_LOADED_NETWORKS: "weakref.WeakValueDictionary[tuple, FrozenQNetwork]" = weakref.WeakValueDictionary()


def load_q_network(spec: dict[str, Any], device: Union[str, th.device] = "cpu") -> FrozenQNetwork:
    """
    The network of ``spec`` with its weights (tensors only: ``torch.load(weights_only=True)``), loaded once per
    process and device: every opponent built from the same, unchanged file shares it (the battle copies of a vec env
    then act in one batch, see :meth:`DQNOpponent.act_batch`). It is frozen: do not train it in place.

    :param spec: a checkpoint spec from :func:`read_spec`.
    :param device: torch device.
    :return: the network, in evaluation mode, without gradients.
    """
    weights_path = (Path(spec["_path"]).parent / spec["weights"]).resolve()
    if not weights_path.is_file():
        raise ValueError(f"The DQN opponent's weights {weights_path} are missing (the package data was not installed?).")
    stat = weights_path.stat()
    architecture = json.dumps(spec["architecture"], sort_keys=True)
    key = (str(weights_path), stat.st_mtime_ns, stat.st_size, str(th.device(device)), architecture)
    network = _LOADED_NETWORKS.get(key)
    if network is None:
        network = _load_q_network(spec, weights_path, device)
        _LOADED_NETWORKS[key] = network
    return network


def _load_q_network(spec: dict[str, Any], weights_path: Path, device: Union[str, th.device]) -> FrozenQNetwork:
    """
    :param spec: a checkpoint spec.
    :param weights_path: its weights file.
    :param device: torch device.
    :return: a new network with the file's weights.
    """
    observation_space, action_space = spec_spaces(spec)
    architecture = spec["architecture"]
    network = FrozenQNetwork(observation_space, int(action_space.n), architecture["features_extractor_kwargs"],
                             architecture["net_arch"])
    state_dict = th.load(weights_path, map_location=device, weights_only=True)
    network.load_state_dict(state_dict, strict=True)
    network.to(device).eval()
    for parameter in network.parameters():
        parameter.requires_grad_(False)
    return network


#: a loaded network -> its encoder with weights cast to a lower precision, per dtype (frozen, so cast once)
_LOW_PRECISION_ENCODERS: "weakref.WeakKeyDictionary[FrozenQNetwork, dict[th.dtype, GridCNN]]" = weakref.WeakKeyDictionary()


def low_precision_encoder(network: FrozenQNetwork, dtype: th.dtype) -> GridCNN:
    """
    A copy of a frozen network's encoder with its weights stored in ``dtype``, made once per network and dtype and
    shared by every opponent on that network: the computation of ``torch.autocast(dtype)`` without casting the
    weights at every call (the cast cost as much as the forward itself on 32 units).

    :param network: a network from :func:`load_q_network`.
    :param dtype: ``th.bfloat16`` or ``th.float16``.
    :return: the encoder copy; it takes observations of ``dtype`` and returns features of ``dtype``.
    """
    encoders = _LOW_PRECISION_ENCODERS.setdefault(network, {})
    if dtype not in encoders:
        encoder = copy.deepcopy(network.features_extractor).to(dtype)
        encoder.precision = "fp32"  # its weights are of dtype already: no autocast around it
        encoders[dtype] = encoder
    return encoders[dtype]


class DQNOpponent(Opponent):
    """
    The frozen DQN team: every unit acts greedily on the shared Q-network (parameter sharing).

    :param path: the checkpoint's JSON (default: the one shipped in the package).
    :param mirror: mirror blue's observations into the red frame the network was trained in, and its actions back
        (default; see the module docstring). ``False`` feeds the raw blue observations.
    :param device: torch device.
    :param precision: the encoder's arithmetic: ``"fp32"`` (default: the team's greedy actions then do not depend on
        the machine, and every result of the project was measured so), or, opted in, ``"auto"`` / ``"bf16"``
        (bfloat16 where :func:`~sb3_coolman.common.precision.resolve_precision` says so; ``"fp16"`` on CUDA) with the
        encoder's weights cast once. The Q-head stays float32. Low precision can change the argmax where two
        actions' Q-values are within rounding of each other, so the team plays slightly differently: keep one setting
        within a comparison. Measured on this project's AMX CPU, one thread: 32 units 1.84 -> 0.94 ms per call, 256
        units 10.1 -> 3.0 ms; 98.3% of the greedy actions on 2,400 observations of a battle were the same. Pass it
        as an instance: ``BattleEnv(opponent=DQNOpponent(precision="auto"))`` or
        ``make_battle_vec_env(opponent=make_opponent("dqn", precision="auto"))``.
    """

    def __init__(
        self,
        path: Optional[Union[str, Path]] = None,
        mirror: bool = True,
        device: Union[str, th.device] = "cpu",
        precision: str = "fp32",
    ):
        super().__init__()
        if precision not in PRECISIONS:
            raise ValueError(f"DQNOpponent precision must be one of {PRECISIONS}, got {precision!r}.")
        self.spec = read_spec(path)
        self.observation_space, self.action_space = spec_spaces(self.spec)
        self.mirror = bool(mirror)
        self.device = th.device(device)
        self.precision = precision
        #: the encoder's dtype (None: float32), resolved for the device once
        self.encoder_dtype = resolve_precision(precision, self.device)
        self.q_network = load_q_network(self.spec, self.device)

    def __getstate__(self) -> dict[str, Any]:
        # a copy (a vec env's battle copies, subprocesses) reloads the network through load_q_network, so copies in
        # one process share it instead of carrying their own weights
        state = self.__dict__.copy()
        del state["q_network"]
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        # opponents pickled before the precision option played in float32
        state = {"precision": "fp32", "encoder_dtype": None, **state}
        self.__dict__.update(state)
        self.q_network = load_q_network(self.spec, self.device)

    def check_spaces(self, observation_space: spaces.Space, action_space: spaces.Space) -> None:
        if (
            not isinstance(observation_space, spaces.Box)
            or tuple(observation_space.shape) != tuple(self.observation_space.shape)
            or action_space != self.action_space
        ):
            raise ValueError(
                f"The DQN opponent was trained on observations of shape {tuple(self.observation_space.shape)} and "
                f"{self.action_space} actions (battle with minimap_mode, 21 actions); the opponent units here have "
                f"{observation_space} and {action_space}. Use 'random'/'scripted', or train an opponent for this battle."
            )

    def q_values(self, observations: np.ndarray) -> np.ndarray:
        """
        Shapes:
            - observations: (n, 13, 13, 9)
            - return: (n, 21)

        :param observations: observations, in the frame the network sees (already mirrored if need be).
        :return: the Q-values.
        """
        # the opponent's own precision (float32 by default), also inside a learner's rollout autocast: the frozen
        # team's greedy actions must not depend on the learner's precision
        with th.no_grad(), float32_region(self.device):
            tensor = th.as_tensor(np.ascontiguousarray(observations, dtype=np.float32), device=self.device)
            if self.encoder_dtype is None:
                return self.q_network(tensor).cpu().numpy()
            features = low_precision_encoder(self.q_network, self.encoder_dtype)(tensor.to(self.encoder_dtype))
            return self.q_network.q_net(features.float()).cpu().numpy()

    def act(self, inputs: OpponentInputs) -> np.ndarray:
        """
        Greedy actions of the live units.

        Shapes:
            - inputs.observations: (n_units, 13, 13, 9)
            - return: (n_units,) int64

        :param inputs: the opponent team's inputs (only the observations are read).
        :return: one action per unit.
        """
        if inputs.n_units == 0:
            return np.zeros(0, dtype=np.int64)
        return self._battle_actions(self.q_values(self._network_observations(inputs)))

    @classmethod
    def act_batch(cls, opponents: Sequence[Opponent], inputs: Sequence[OpponentInputs]) -> List[np.ndarray]:
        """
        The greedy actions of several teams in one forward pass, when they share one Q-network (every ``"dqn"``
        opponent built from the same file in a process does, see :func:`load_q_network`): one call on 32 units
        instead of four on 8 (2.9 ms against 8.6 ms on one core, fp32). The same actions as :meth:`act`, up to
        float rounding at exact ties. Teams on different networks or devices are asked in turn.

        Shapes:
            - inputs[i].observations: (n_i, 13, 13, 9)
            - return[i]: (n_i,) int64

        :param opponents: the teams' opponents.
        :param inputs: each team's inputs.
        :return: each team's actions.
        """
        first = opponents[0]
        # only teams that act as DQNOpponent.act does (a subclass with its own act, e.g. exploring, is asked in turn)
        if any(
            type(o).act is not DQNOpponent.act or o.q_network is not first.q_network or o.encoder_dtype != first.encoder_dtype
            for o in opponents
        ):
            return super().act_batch(opponents, inputs)
        # teams on one map in one frame (a vec env's copies) are also mirrored in one go
        mirror_together = first.mirror and all(o.mirror and o.map_size == first.map_size for o in opponents)
        observations = [
            o._network_observations(team_inputs, mirror=not mirror_together) for o, team_inputs in zip(opponents, inputs)
        ]
        # (sum n_i, 13, 13, 9) all teams' units, team after team
        batch = np.concatenate(observations)
        if mirror_together and len(batch):
            batch = first._mirrored(batch)
        # (sum n_i, 21) Q-values -> one (n_i, 21) block per team
        q_values = first.q_values(batch) if len(batch) else None
        ends = np.cumsum([len(v) for v in observations])
        return [
            o._battle_actions(q_values[end - len(v) : end]) if len(v) else np.zeros(0, dtype=np.int64)
            for o, v, end in zip(opponents, observations, ends)
        ]

    def _network_observations(self, inputs: OpponentInputs, mirror: bool = True) -> np.ndarray:
        """
        Shapes:
            - return: (inputs.n_units, 13, 13, 9) float32, mirrored into the red frame when ``mirror`` and
              ``self.mirror``

        :param inputs: the team's inputs.
        :param mirror: apply the opponent's mirror here (``False``: the caller mirrors).
        :return: the observations as the network takes them.
        """
        if inputs.n_units == 0:
            return np.zeros((0, *self.observation_space.shape), dtype=np.float32)
        observations = np.asarray(inputs.observations)
        expected = tuple(self.observation_space.shape)
        if observations.ndim != len(expected) + 1 or tuple(observations.shape[1:]) != expected:
            raise ValueError(
                f"The DQN opponent takes observations of shape (n, {', '.join(map(str, expected))}), got {observations.shape}."
            )
        return self._mirrored(observations) if mirror and self.mirror else observations

    def _mirrored(self, observations: np.ndarray) -> np.ndarray:
        """
        :param observations: (n, 13, 13, 9) blue observations.
        :return: them in the red frame the network was trained in.
        """
        if self.map_size is None:
            raise ValueError("DQNOpponent.reset(rng, map_size) must be called before act() when mirror=True.")
        return mirror_observations(observations, self.map_size)

    def _battle_actions(self, q_values: np.ndarray) -> np.ndarray:
        """
        :param q_values: (n, 21) Q-values of the network's (possibly mirrored) observations.
        :return: (n,) int64 greedy actions in the battle's frame.
        """
        actions = q_values.argmax(axis=1).astype(np.int64)
        return MIRRORED_ACTION[actions] if self.mirror else actions

    def __repr__(self) -> str:
        precision = "" if self.encoder_dtype is None else f", precision={precision_name(self.encoder_dtype)}"
        return f"DQNOpponent({Path(self.spec['_path']).name}, mirror={self.mirror}{precision})"


def make_dqn_opponent(**kwargs: Any) -> DQNOpponent:
    """
    The factory behind ``opponent="dqn"`` (``make_opponent("dqn", **kwargs)``).

    :param kwargs: :class:`DQNOpponent` arguments (``path``, ``mirror``, ``device``, ``precision``).
    :return: the frozen DQN team.
    """
    return DQNOpponent(**kwargs)
