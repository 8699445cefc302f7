"""
Pretrained battle teams shipped with the package, loaded offline: ``sb3_coolman.pretrained.load(name)``.

.. code-block:: python

    from sb3_coolman import pretrained
    from sb3_coolman.evaluation import evaluate_battle

    pretrained.names()                       # {"coolman-battle-8v8": "shipped", "dqn-battle-8v8": "shipped", ...}
    team = pretrained.load("dqn-battle-8v8")
    evaluate_battle(team, n_episodes=50, opponent="dqn", n_agents=8, n_opponents=8, map_size=12, max_cycles=500)

``load`` returns a :class:`PretrainedTeam`: a per-agent actor with SB3's ``predict(observation, state, episode_start,
deterministic)`` on a batch of one agent's observations ``(n, 13, 13, 9)``, which ``evaluate_battle``,
``examples/enjoy.py --pretrained NAME`` and ``examples/scale.py --models pretrained:NAME`` take as the learner (red)
team. The same CoolMAN actors play the blue team with ``opponent="coolman"`` (the 8-agent one;
``make_opponent("coolman", name="coolman-battle-14v14")`` for the other), mirrored into the red frame they were
trained in as the DQN opponent is (:mod:`sb3_coolman.envs.dqn_opponent`).

Two kinds of files live in ``sb3_coolman/envs/opponents/`` (package data), each a ``.pt`` of tensors only (read with
``torch.load(weights_only=True)``) and a ``.json`` spec beside it:

- ``"kind": "q_network"`` (format 1): the frozen DQN opponent's Q-network (GridCNN encoder and linear Q-head); the
  team acts greedily on it (``deterministic=False`` changes nothing: the frozen team has no exploration).
- ``"kind": "actor"`` (format 1): an actor-only export of a CoolmanPPO or PPO model, written by
  :func:`export_actor`: the actor's encoder (GridCNN), the policy layers of its MLP extractor and the action head,
  no critic, no target critic, no optimizer state (a CoolmanPPO zip is 27 MB, its actor about 3.6 MB). The spec
  holds the spaces, the architecture, the encoder's precision, and ``source`` (algorithm, env id, run, seed, agent
  steps, commit) and ``evaluation`` (the figures it was shipped with) as given to :func:`export_actor`.

Which names exist and where their files come from is :data:`PRETRAINED`. The CoolMAN actors are produced by the
paper's campaign (``python examples/campaign.py examples/campaigns/paper.yml``, see the README), then exported with
:func:`export_actor` from the chosen run's final model.
"""

import json
from pathlib import Path
from typing import Any, Optional, Union

import numpy as np
import torch as th
from gymnasium import spaces
from torch import nn

from sb3_coolman.provenance import git_commit

#: Folder of the shipped files (package data, beside the DQN opponent).
DATA_DIR = Path(__file__).resolve().parent / "envs" / "opponents"
#: Format versions of the actor export this module reads.
ACTOR_FORMAT_VERSIONS = (1, 2)
#: name -> ``files`` (base name of the .json/.pt in :data:`DATA_DIR`), ``kind`` and ``description``; an actor's spec
#: says which run it comes from (``source``).
PRETRAINED: dict[str, dict[str, str]] = {
    "coolman-battle-8v8": dict(
        files="coolman_battle_8v8", kind="actor",
        description="CoolMAN actor trained 8 v 8 on the 12 x 12 map with league training (examples/campaigns/league.yml)",
    ),
    "coolman-battle-8v8-vsdqn": dict(
        files="coolman_battle_8v8_vsdqn", kind="actor",
        description="CoolMAN actor trained 8 v 8 on the 12 x 12 map against the DQN team alone (Table 4; ladder v1's "
                    "'coolman')",
    ),
    "coolman-battle-14v14": dict(
        files="coolman_battle_14v14", kind="actor",
        description="CoolMAN actor trained 14 v 14 on the 21 x 21 map with K = 4 (Table 1)",
    ),
    "dqn-battle-8v8": dict(
        files="dqn_battle_8v8", kind="q_network",
        description="the frozen DQN team (the paper's opponent; docs/OPPONENT.md), greedy on its Q-network",
    ),
}


def _paths(name: str) -> tuple[Path, Path]:
    files = PRETRAINED[name]["files"]
    return DATA_DIR / f"{files}.json", DATA_DIR / f"{files}.pt"


def is_shipped(name: str) -> bool:
    """
    :param name: a key of :data:`PRETRAINED`.
    :return: whether its spec and weights are installed.
    """
    return all(path.is_file() for path in _paths(name))


def _missing_message(name: str) -> str:
    files = PRETRAINED[name]["files"]
    return f"missing: its files {files}.json/.pt are not installed (the package was installed without its data?)"


def names() -> dict[str, str]:
    """
    Every pretrained name with its status.

    :return: name -> ``"shipped"``, or a line saying that its files are missing (iterating over the dict gives the
        names).
    """
    return {name: "shipped" if is_shipped(name) else _missing_message(name) for name in PRETRAINED}


def _space_to_json(space: spaces.Box) -> dict[str, Any]:
    low, high = np.unique(space.low), np.unique(space.high)
    if len(low) != 1 or len(high) != 1:
        raise ValueError(f"Only Box spaces with one low and one high bound can be exported, got {space}.")
    return {"shape": list(space.shape), "low": float(low[0]), "high": float(high[0]), "dtype": str(space.dtype)}


def _space_from_json(data: dict[str, Any]) -> spaces.Box:
    return spaces.Box(low=data["low"], high=data["high"], shape=tuple(data["shape"]), dtype=np.dtype(data["dtype"]))


class ExportedActor(nn.Module):
    """
    The actor of an exported policy: encoder -> policy layers -> action head, with the module names of SB3's
    ``ActorCriticPolicy`` (``features_extractor``, ``policy_net``, ``action_net``, ``log_std``) so the state dicts carry
    over.

    Shapes:
        - observations: (batch, *obs_shape)
        - output: (batch, n_actions) logits (Discrete), or (batch, action_dim) Gaussian means (Box)

    :param observation_space: one agent's observation space.
    :param n_actions: number of discrete actions, or the Box action's dimension.
    :param features_extractor_kwargs: ``GridCNN`` keyword arguments (``{}`` for a flatten encoder).
    :param policy_layers: sizes of the hidden layers between the encoder and the action head.
    :param activation_fn: name of the activation of those layers (a class of ``torch.nn``).
    :param features_extractor: ``"GridCNN"`` or ``"FlattenExtractor"`` (SB3's, of ``MlpPolicy``).
    :param gaussian: whether the head is a diagonal Gaussian's mean (Box actions), with its ``log_std``.
    """

    def __init__(self, observation_space: spaces.Box, n_actions: int, features_extractor_kwargs: dict[str, Any],
                 policy_layers: list[int], activation_fn: str = "Tanh", features_extractor: str = "GridCNN",
                 gaussian: bool = False) -> None:
        super().__init__()
        from stable_baselines3.common.torch_layers import FlattenExtractor

        from sb3_coolman.common.torch_layers import GridCNN

        if features_extractor == "GridCNN":
            self.features_extractor = GridCNN(observation_space, **features_extractor_kwargs)
        elif features_extractor == "FlattenExtractor":
            self.features_extractor = FlattenExtractor(observation_space)
        else:
            raise ValueError(f"Unknown encoder {features_extractor!r} in an actor export; known: GridCNN, FlattenExtractor.")
        if gaussian:
            self.log_std = nn.Parameter(th.zeros(n_actions))
        layers: list[nn.Module] = []
        last_dim = self.features_extractor.features_dim
        for size in policy_layers:
            layers += [nn.Linear(last_dim, size), getattr(nn, activation_fn)()]
            last_dim = size
        self.policy_net = nn.Sequential(*layers)
        self.action_net = nn.Linear(last_dim, n_actions)

    def forward(self, observations: th.Tensor, encoder_dtype: Optional[th.dtype] = None) -> th.Tensor:
        from sb3_coolman.common.precision import encode, float32_region

        features = encode(self.features_extractor, observations, encoder_dtype)
        with float32_region(features.device):
            return self.action_net(self.policy_net(features))


class PretrainedTeam:
    """
    A shipped team as SB3's ``predict`` sees it: one shared network, one row per agent.

    :param name: its name (:data:`PRETRAINED`, or the path it was loaded from).
    :param network: ``observations -> (n, n_actions)`` scores (logits or Q-values).
    :param spec: the JSON spec.
    :param observation_space: one agent's observation space.
    :param action_space: the action space.
    :param greedy_only: the team has no stochastic policy (a Q-network): ``deterministic=False`` is greedy too.
    :param encoder_dtype: autocast dtype of the encoder (``None``: float32).
    :param device: torch device.
    """

    def __init__(self, name: str, network: nn.Module, spec: dict[str, Any], observation_space: spaces.Box,
                 action_space: spaces.Space, greedy_only: bool, encoder_dtype: Optional[th.dtype],
                 device: th.device) -> None:
        self.name = name
        self.network = network
        self.spec = spec
        self.observation_space = observation_space
        self.action_space = action_space
        self.greedy_only = greedy_only
        self.encoder_dtype = encoder_dtype
        self.device = device

    def scores(self, observations: np.ndarray) -> np.ndarray:
        """
        Shapes:
            - observations: (n, *obs_shape)
            - return: (n, n_actions) float32

        :param observations: one agent's observation per row.
        :return: the network's action scores.
        """
        expected = tuple(self.observation_space.shape)
        if observations.ndim != len(expected) + 1 or tuple(observations.shape[1:]) != expected:
            raise ValueError(f"{self.name} takes observations of shape (n, {', '.join(map(str, expected))}), "
                             f"got {observations.shape}.")
        with th.no_grad():
            tensor = th.as_tensor(np.ascontiguousarray(observations, dtype=np.float32), device=self.device)
            if isinstance(self.network, ExportedActor):
                return self.network(tensor, self.encoder_dtype).float().cpu().numpy()
            from sb3_coolman.common.precision import float32_region

            with float32_region(self.device):
                return self.network(tensor).float().cpu().numpy()

    def predict(self, observation: np.ndarray, state: Optional[tuple[np.ndarray, ...]] = None,
                episode_start: Optional[np.ndarray] = None, deterministic: bool = False
                ) -> tuple[np.ndarray, Optional[tuple[np.ndarray, ...]]]:
        """
        SB3's ``predict`` (the team has no recurrent state).

        :param observation: one observation ``obs_shape`` or a batch ``(n, *obs_shape)``.
        :param state: unused; returned as is.
        :param episode_start: unused.
        :param deterministic: the most likely action; else sampled from the actor's distribution (a Q-network team
            is greedy either way).
        :return: ``(n,)`` discrete actions or ``(n, action_dim)`` Box actions (one row's for one observation) and
            ``state``.
        """
        observation = np.asarray(observation)
        single = observation.ndim == len(self.observation_space.shape)
        batch = observation[None] if single else observation
        scores = self.scores(batch)
        if isinstance(self.action_space, spaces.Box):
            # (n, action_dim) Gaussian means; a sample adds the exported log-std's noise; both clipped to the space
            if not deterministic:
                std = self.network.log_std.detach().exp().cpu().numpy()
                scores = scores + std * np.random.standard_normal(scores.shape).astype(np.float32)
            actions = np.clip(scores, self.action_space.low, self.action_space.high).astype(np.float32)
            return (actions[0] if single else actions), state
        if deterministic or self.greedy_only:
            actions = scores.argmax(axis=1)
        else:
            logits = th.as_tensor(scores)
            actions = th.distributions.Categorical(logits=logits).sample().numpy()
        actions = actions.astype(np.int64)
        return (actions[0] if single else actions), state

    def __repr__(self) -> str:
        return f"PretrainedTeam({self.name!r})"


def read_spec(path: Union[str, Path]) -> dict[str, Any]:
    """
    :param path: a spec JSON (or its ``.pt``).
    :return: the spec, with ``_path`` set to the JSON's path.
    """
    path = Path(path).with_suffix(".json")
    if not path.is_file():
        raise FileNotFoundError(f"No pretrained spec at {path}.")
    spec = json.loads(path.read_text())
    spec["_path"] = str(path)
    return spec


def load_actor(path: Union[str, Path], device: Union[str, th.device] = "cpu", precision: Optional[str] = None,
               name: Optional[str] = None) -> PretrainedTeam:
    """
    Load an actor written by :func:`export_actor`.

    :param path: its JSON (or ``.pt``, or the base path without suffix).
    :param device: torch device.
    :param precision: the encoder's precision (``"fp32"``, ``"bf16"``, ``"auto"``); default: the one it was exported
        with (the precision its evaluation figures were measured in).
    :param name: the team's name (default: the path).
    :return: the team.
    """
    from sb3_coolman.common.precision import resolve_precision

    spec = read_spec(path)
    if spec.get("kind") != "actor" or spec.get("format_version") not in ACTOR_FORMAT_VERSIONS:
        raise ValueError(f"{spec['_path']} is not an actor export of a supported format (kind {spec.get('kind')!r}, "
                         f"format_version {spec.get('format_version')!r}; supported: {ACTOR_FORMAT_VERSIONS}).")
    architecture = spec["architecture"]
    if architecture["features_extractor"] not in ("GridCNN", "FlattenExtractor"):
        raise ValueError(f"{spec['_path']} describes a {architecture['features_extractor']} encoder; known: GridCNN, "
                         "FlattenExtractor.")
    observation_space = _space_from_json(spec["observation_space"])
    box = spec["action_space"].get("box")
    action_space = _space_from_json(box) if box is not None else spaces.Discrete(int(spec["action_space"]["n"]))
    n_outputs = int(action_space.shape[0]) if box is not None else int(action_space.n)
    network = ExportedActor(observation_space, n_outputs, architecture["features_extractor_kwargs"],
                            architecture["policy_layers"], architecture["activation_fn"],
                            architecture["features_extractor"], gaussian=box is not None)
    weights = Path(spec["_path"]).parent / spec["weights"]
    if not weights.is_file():
        raise FileNotFoundError(f"The actor's weights {weights} are missing.")
    device = th.device(device)
    network.load_state_dict(th.load(weights, map_location=device, weights_only=True), strict=True)
    network.to(device).eval().requires_grad_(False)
    encoder_dtype = resolve_precision(precision or spec.get("precision", "fp32"), device)
    return PretrainedTeam(name or str(path), network, spec, observation_space, action_space, False, encoder_dtype, device)


def load(name: str, device: Union[str, th.device] = "cpu") -> PretrainedTeam:
    """
    Load a shipped team by name (offline, from the installed package).

    :param name: a key of :data:`PRETRAINED` (``names()`` lists them with their status).
    :param device: torch device.
    :return: the team, with SB3's ``predict``.
    :raises ValueError: for an unknown name, or one whose files are not installed.
    """
    if name not in PRETRAINED:
        raise ValueError(f"Unknown pretrained team {name!r}; choose one of {sorted(PRETRAINED)}.")
    if not is_shipped(name):
        raise ValueError(f"The pretrained team {name!r} is {_missing_message(name)}.")
    json_path, _ = _paths(name)
    if PRETRAINED[name]["kind"] == "actor":
        return load_actor(json_path, device=device, name=name)
    return load_q_team(json_path, device=device, name=name)


def load_q_team(path: Union[str, Path], device: Union[str, th.device] = "cpu", name: Optional[str] = None
                ) -> PretrainedTeam:
    """
    Load a Q-network export (``sb3_coolman.train_opponent``'s) as a greedy learner (red) team, unmirrored: red is the
    side it was trained on.

    :param path: its JSON.
    :param device: torch device.
    :param name: the team's name (default: the path).
    :return: the team.
    """
    from sb3_coolman.envs.dqn_opponent import load_q_network, spec_spaces
    from sb3_coolman.envs.dqn_opponent import read_spec as read_q_spec

    spec = read_q_spec(path)
    observation_space, action_space = spec_spaces(spec)
    return PretrainedTeam(name or str(path), load_q_network(spec, device), spec, observation_space, action_space, True,
                          None, th.device(device))


#: How the scripts name a shipped team where they take a model path (``scale.py --models pretrained:dqn-battle-8v8``).
PREFIX = "pretrained:"


def trained_battle(team: PretrainedTeam) -> dict[str, int]:
    """
    The battle a shipped team was trained on.

    :param team: a loaded team.
    :return: ``n_agents`` and ``map_size`` (from its spec: the DQN's ``training.battle``, an actor's ``source.battle``
        or the env id of ``source.env``).
    """
    battle = team.spec.get("training", {}).get("battle") or team.spec.get("source", {}).get("battle")
    if not battle:
        from sb3_coolman.zoo.envs import ENV_IDS, get_env_kwargs

        env_id = team.spec.get("source", {}).get("env")
        battle = get_env_kwargs(env_id) if env_id in ENV_IDS else {}
    if "n_agents" not in battle:
        raise ValueError(f"{team.name}'s spec does not say which battle it was trained on (source.battle or source.env).")
    return {"n_agents": int(battle["n_agents"]), "map_size": int(battle.get("map_size", 12))}


def export_actor(model: Any, path: Union[str, Path], spec: Optional[dict[str, Any]] = None) -> Path:
    """
    Write the actor of a CoolmanPPO or PPO model (a GridCNN or ``MlpPolicy``'s flatten encoder; Discrete or 1-D Box
    actions) as ``<path>.pt`` (tensors only) and ``<path>.json``, each written beside and renamed over;
    :func:`load_actor` reads it back with the same greedy actions as ``model.predict(..., deterministic=True)``.

    :param model: the model (or its policy).
    :param path: base path of the two files (a ``.json``/``.pt`` suffix is dropped).
    :param spec: what to record about it: ``source`` (``algo``, ``env``, ``run``, ``seed``, ``agent_steps``;
        ``commit`` is filled in from the checkout when missing) and ``evaluation`` (its figures), kept as given.
    :return: the JSON's path.
    """
    policy = getattr(model, "policy", model)
    extractor = getattr(policy, "pi_features_extractor", None)
    from stable_baselines3.common.distributions import DiagGaussianDistribution
    from stable_baselines3.common.torch_layers import FlattenExtractor

    from sb3_coolman.common.files import replace_atomically, write_text_atomically
    from sb3_coolman.common.torch_layers import GridCNN

    if (not isinstance(extractor, (GridCNN, FlattenExtractor)) or not hasattr(policy, "action_net")
            or not hasattr(policy, "mlp_extractor")):
        raise ValueError(f"export_actor takes an actor-critic policy with a GridCNN or flatten encoder (CoolmanPPO, or "
                         f"PPO), got {type(policy).__name__}.")
    box = isinstance(policy.action_space, spaces.Box)
    if box and not (isinstance(policy.action_dist, DiagGaussianDistribution) and len(policy.action_space.shape) == 1
                    and not policy.squash_output):
        raise ValueError("export_actor takes Box actions from SB3's diagonal Gaussian (no gSDE, no squashing) on a 1-D "
                         f"space, got {type(policy.action_dist).__name__} on {policy.action_space}.")
    if not box and not isinstance(policy.action_space, spaces.Discrete):
        raise ValueError(f"export_actor takes Discrete or Box actions, got {policy.action_space}.")
    linear = [module for module in policy.mlp_extractor.policy_net if isinstance(module, nn.Linear)]
    activations = {type(module).__name__ for module in policy.mlp_extractor.policy_net if not isinstance(module, nn.Linear)}
    if len(activations) > 1:
        raise ValueError(f"export_actor expects one activation in the policy layers, got {sorted(activations)}.")
    features_extractor_kwargs = {} if isinstance(extractor, FlattenExtractor) else dict(
        features_dim=extractor.features_dim, channels_last=extractor.channels_last, precision=extractor.precision,
        conv_channels=[module.out_channels for module in extractor.cnn if isinstance(module, nn.Conv2d)],
        hidden_dim=extractor.linear[0].out_features,
    )
    path = Path(path)
    if path.suffix in (".json", ".pt"):
        path = path.with_suffix("")
    path.parent.mkdir(parents=True, exist_ok=True)
    state_dict = {f"features_extractor.{key}": value for key, value in extractor.state_dict().items()}
    state_dict.update({f"policy_net.{key}": value for key, value in policy.mlp_extractor.policy_net.state_dict().items()})
    state_dict.update({f"action_net.{key}": value for key, value in policy.action_net.state_dict().items()})
    if box:
        state_dict["log_std"] = policy.log_std
    weights = path.with_suffix(".pt")
    tensors = {key: value.detach().cpu().clone() for key, value in state_dict.items()}
    replace_atomically(weights, lambda partial: th.save(tensors, partial), partial_suffix=".pt")
    given = dict(spec or {})
    source = {"algo": type(model).__name__, **given.pop("source", {})}
    source.setdefault("commit", git_commit())
    data = {
        # format 1: GridCNN and Discrete actions (what every reader knows); 2: a flatten encoder or Box actions
        "format_version": 2 if box or isinstance(extractor, FlattenExtractor) else 1,
        "kind": "actor",
        "weights": weights.name,
        "observation_space": _space_to_json(policy.observation_space),
        "action_space": {"box": _space_to_json(policy.action_space)} if box else {"n": int(policy.action_space.n)},
        "architecture": {
            "features_extractor": type(extractor).__name__,
            "features_extractor_kwargs": features_extractor_kwargs,
            "policy_layers": [module.out_features for module in linear],
            "activation_fn": activations.pop() if activations else "Tanh",
        },
        # the encoder's autocast in `model.predict`: none (SB3's get_distribution calls BasePolicy.extract_features,
        # not CoolmanPPO's autocast override, so predict and evaluate_battle run the encoder in float32 whatever the
        # model's `precision`); a GridCNN's own precision (PPO's precision='auto') is in its kwargs
        "precision": "fp32",
        "n_parameters": int(sum(value.numel() for value in state_dict.values())),
        "source": source,
        "evaluation": given.pop("evaluation", {}),
        **given,
    }
    return write_text_atomically(path.with_suffix(".json"), json.dumps(data, indent=2) + "\n")


def make_coolman_opponent(name: str = "coolman-battle-8v8", mirror: bool = True, deterministic: bool = True,
                          device: Union[str, th.device] = "cpu") -> Any:
    """
    The factory behind ``opponent="coolman"``: a shipped CoolMAN actor as the blue team.

    :param name: which actor (a key of :data:`PRETRAINED`; default: the 8-agent one).
    :param mirror: mirror blue's observations into the red frame the actor was trained in, and its actions back (as
        the DQN opponent does, see :mod:`sb3_coolman.envs.dqn_opponent`).
    :param deterministic: greedy actions (default) or sampled ones.
    :param device: torch device.
    :return: the opponent (a :class:`~sb3_coolman.envs.team_opponent.TeamOpponent`).
    :raises ValueError: when the actor's files are not installed.
    """
    from sb3_coolman.envs.team_opponent import TeamOpponent

    return TeamOpponent(load(name, device=device), name, mirror=mirror, deterministic=deterministic)
