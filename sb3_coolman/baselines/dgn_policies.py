"""
Networks and policies of DGN (Jiang, Dun, Huang and Lu, "Graph Convolutional Reinforcement Learning", ICLR 2020).

The reference is the authors' code, https://github.com/PKU-RL/DGN (``Battle/multi_battle.py`` for the battle
architecture, ``routers_regularization.py`` for the temporal relation regularisation). Its TensorFlow graph is built
for a fixed number of agents; here the same computation is written for any group size, with the neighbourhood given
as an index tensor instead of the reference's one-hot (neighbourhood x n_agents) matrices (the two are the same
gather: ``one_hot @ features`` picks rows).

Per agent i with neighbourhood ``B_i`` = {i} and its k nearest live teammates (k = 3 in the reference's battle):

- ``e_i = encoder(o_i)``
- ``h^1_i = relation_1(e, B_i)``, ``h^2_i = relation_2(h^1, B_i)`` (each a multi-head dot-product attention of i
  over ``B_i``, :class:`RelationLayer`)
- ``Q(o, . )_i = W [e_i, h^1_i, h^2_i] + b``
"""

from typing import Any, Callable, NamedTuple, Optional, Sequence

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, FlattenExtractor, create_mlp
from stable_baselines3.common.type_aliases import Schedule
from torch import nn

from sb3_coolman.common.buffers import alive_slots
from sb3_coolman.common.precision import autocast, with_fast_adam
from sb3_coolman.common.torch_layers import GridCNN

PositionsFn = Callable[[np.ndarray], np.ndarray]


def battle_positions(observations: np.ndarray) -> np.ndarray:
    """
    Positions of agents read from their battle observations (the two minimap position channels).

    A thin indirection so that importing the baselines does not import the environment package.

    Shapes:
        - observations: (..., height, width, channels)
        - output: (..., 2)

    :param observations: battle observations, ``minimap_mode=True``.
    :return: one (x, y) position per observation.
    """
    from sb3_coolman.envs.battle import positions_from_observations

    return np.asarray(positions_from_observations(observations), dtype=np.float64)


def alive_mask(observations: np.ndarray) -> np.ndarray:
    """
    Which agents are alive: a dead slot's observation is all zeros, a live agent's never is (its own cell is marked).

    Shapes:
        - observations: (n_groups, n_agents, *obs_shape)
        - output: (n_groups, n_agents) bool

    :param observations: grouped observations.
    :return: the alive mask.
    """
    observations = np.asarray(observations)
    # (n_groups, n_agents, *obs_shape) -> (n_groups * n_agents, *obs_shape): one row per slot, the project's one rule
    slots = observations.reshape(-1, *observations.shape[2:])
    # (n_groups * n_agents,) -> (n_groups, n_agents)
    return alive_slots(slots).reshape(observations.shape[:2])


def nearest_neighbors(positions: np.ndarray, alive: np.ndarray, n_neighbors: int) -> np.ndarray:
    """
    Each agent's neighbourhood: itself first, then its ``n_neighbors`` nearest live teammates by Euclidean distance.

    As in the reference's ``Adjacency`` (sort by squared distance, ties broken by the lower slot index, the agent
    itself first at distance 0), except that dead teammates are never neighbours, and that missing neighbours
    (fewer live teammates than ``n_neighbors``, or a dead agent, whose neighbourhood is itself alone) are marked -1
    and masked out of the attention instead of being filled with other agents.

    Shapes:
        - positions: (n_groups, n_agents, n_dims)
        - alive: (n_groups, n_agents) bool
        - output: (n_groups, n_agents, min(n_neighbors + 1, n_agents)) int64; column 0 is the agent itself, -1 pads

    :param positions: the agents' positions.
    :param alive: which agents are alive.
    :param n_neighbors: number of teammates each agent attends to (k).
    :return: the neighbourhood indices (within the group).
    """
    n_agents = alive.shape[1]
    size = min(n_neighbors + 1, n_agents)
    positions = np.asarray(positions, dtype=np.float64)
    # (n_groups, n_agents, 1, n_dims) - (n_groups, 1, n_agents, n_dims) -> (n_groups, n_agents, n_agents)
    distances = np.sum((positions[:, :, None, :] - positions[:, None, :, :]) ** 2, axis=-1)
    # A dead teammate is never a neighbour; a dead agent has no neighbours but itself.
    candidate = alive[:, None, :] & alive[:, :, None]
    distances = np.where(candidate, distances, np.inf)
    # The agent itself always comes first (the reference relies on its distance 0; -1 also wins over a teammate
    # standing on the same cell, which a dead slot's stale position could do).
    diagonal = np.arange(n_agents)
    distances[:, diagonal, diagonal] = -1.0
    order = np.argsort(distances, axis=-1, kind="stable")[:, :, :size]
    chosen_distances = np.take_along_axis(distances, order, axis=-1)
    return np.where(np.isfinite(chosen_distances), order, -1).astype(np.int64)


def gather_neighbors(values: th.Tensor, neighbors: th.Tensor) -> th.Tensor:
    """
    Pick each agent's neighbours' rows (padding -1 picks the agent itself; such entries are masked by the caller).

    Memory is linear in the group size (a flat index into ``(n_groups * n_agents)`` rows), so it also serves
    groups of hundreds of agents.

    Shapes:
        - values: (n_groups, n_agents, *feature_shape)
        - neighbors: (n_groups, n_agents, n_slots) int64
        - output: (n_groups, n_agents, n_slots, *feature_shape)

    :param values: per-agent values.
    :param neighbors: neighbourhood indices within each group, -1 for padding.
    :return: the gathered values.
    """
    n_groups, n_agents = values.shape[:2]
    n_slots = neighbors.shape[-1]
    feature_shape = values.shape[2:]
    self_index = th.arange(n_agents, device=neighbors.device).view(1, n_agents, 1)
    safe = th.where(neighbors >= 0, neighbors, self_index)
    offsets = th.arange(n_groups, device=neighbors.device).view(n_groups, 1, 1) * n_agents
    # (n_groups, n_agents, *feature_shape) -> (n_groups * n_agents, *feature_shape)
    flat_values = values.reshape(n_groups * n_agents, *feature_shape)
    # (n_groups, n_agents, n_slots) -> (n_groups * n_agents * n_slots,)
    flat_index = (safe + offsets).reshape(-1)
    # (n_groups * n_agents * n_slots, *feature_shape) -> (n_groups, n_agents, n_slots, *feature_shape)
    return flat_values[flat_index].reshape(n_groups, n_agents, n_slots, *feature_shape)


def _log_softmax_last(logits: th.Tensor) -> th.Tensor:
    """
    ``log_softmax`` over the last axis from elementwise ops: torch's kernel is slow over an axis of a few entries
    (a neighbourhood's 4 slots: 0.77 against 0.45 ms forward + backward on (128, 8, 8, 4), one thread). The maximum is
    a constant shift (log-softmax does not depend on it), so it is taken without gradient.

    Shapes:
        - logits, output: (..., n_slots)
    """
    shifted = logits - logits.detach().amax(dim=-1, keepdim=True)
    return shifted - shifted.exp().sum(dim=-1, keepdim=True).log()


#: groups of up to this many agents attend through dense (n_agents x n_agents) products per head, larger ones
#: through gathered neighbourhoods (memory linear in the group size)
DENSE_ATTENTION_MAX_AGENTS = 64


class RelationLayer(nn.Module):
    """
    One DGN convolutional layer: multi-head dot-product attention of each agent over its neighbourhood.

    For agent i, head m and neighbourhood ``B_i`` (i itself and its k nearest teammates):

    .. math::

        q^m_i = \\mathrm{relu}(W_Q^m x_i),\\quad k^m_j = \\mathrm{relu}(W_K^m x_j),\\quad v^m_j = \\mathrm{relu}(W_V^m x_j)

        \\alpha^m_{ij} = \\mathrm{softmax}_{j \\in B_i}\\left(q^m_i \\cdot k^m_j / \\sqrt{d_k}\\right)

        h'_i = \\mathrm{relu}\\left(W_O \\left[\\sum_{j \\in B_i} \\alpha^m_{ij} v^m_j\\right]_{m=1}^{M} + b_O\\right)

    The ReLUs on q, k, v and on the output are the reference's (``Dense(dv * nv, activation="relu")`` and
    ``Dense(dout, activation="relu")`` in ``MultiHeadsAttModel``). The reference computes the attention of every
    member of i's local subgraph and keeps row i (its ``ve`` one-hot); only that row reaches the output, so only it
    is computed here.

    Shapes:
        - features: (n_groups, n_agents, in_dim)
        - neighbors: (n_groups, n_agents, n_slots) int64, column 0 the agent itself, -1 padding
        - output: (n_groups, n_agents, out_dim)
        - attention_log_probs: (n_groups, n_agents, n_heads, n_slots), ``finfo.min`` at padded slots

    :param in_dim: size of the input features.
    :param n_heads: number of attention heads M (reference: 8).
    :param head_dim: size of each head's query, key and value (reference: 16).
    :param out_dim: size of the output (reference: 128).

    Two ways to the same numbers: groups of up to ``DENSE_ATTENTION_MAX_AGENTS`` agents take every pair's ``q . k``
    with one batched matrix product and weight the values with another (the neighbourhood's attention scattered
    into an (N, N) matrix: 1.6x faster forward + backward than gathering at N = 8, about 13% of a DGN update);
    larger groups gather each agent's neighbours' keys and values (memory linear in N, for deployments to hundreds).
    """

    def __init__(self, in_dim: int, n_heads: int = 8, head_dim: int = 16, out_dim: int = 128) -> None:
        super().__init__()
        if min(in_dim, n_heads, head_dim, out_dim) < 1:
            raise ValueError(
                f"RelationLayer sizes must be positive, got in_dim={in_dim}, n_heads={n_heads}, "
                f"head_dim={head_dim}, out_dim={out_dim}."
            )
        self.in_dim = in_dim
        self.n_heads = n_heads
        self.head_dim = head_dim
        self.out_dim = out_dim
        self.query = nn.Linear(in_dim, n_heads * head_dim)
        self.key = nn.Linear(in_dim, n_heads * head_dim)
        self.value = nn.Linear(in_dim, n_heads * head_dim)
        self.output = nn.Linear(n_heads * head_dim, out_dim)

    def forward(self, features: th.Tensor, neighbors: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """
        :param features: per-agent input features.
        :param neighbors: neighbourhood indices.
        :return: the relation features and the log attention weights.
        """
        n_groups, n_agents, _ = features.shape
        # (n_groups, n_agents, n_heads * head_dim) -> (n_groups, n_agents, n_heads, head_dim)
        heads = (n_groups, n_agents, self.n_heads, self.head_dim)
        query = th.relu(self.query(features)).view(heads)
        key = th.relu(self.key(features)).view(heads)
        value = th.relu(self.value(features)).view(heads)
        if n_agents <= DENSE_ATTENTION_MAX_AGENTS:
            return self._dense_attention(query, key, value, neighbors)
        # (n_groups, n_agents, n_heads, head_dim) -> (n_groups, n_agents, n_slots, n_heads, head_dim)
        neighbor_key = gather_neighbors(key, neighbors)
        neighbor_value = gather_neighbors(value, neighbors)
        # q_i . k_j over head_dim: (n_groups, n_agents, 1, n_heads, head_dim) x (..., n_slots, n_heads, head_dim)
        # -> (n_groups, n_agents, n_slots, n_heads)
        logits = (query.unsqueeze(2) * neighbor_key).sum(-1) / np.sqrt(self.head_dim)
        # (n_groups, n_agents, n_slots, n_heads) -> (n_groups, n_agents, n_heads, n_slots)
        logits = logits.transpose(2, 3)
        # A finite fill value rather than -inf keeps 0 * log 0 terms of the relation KL finite; column 0 (the agent
        # itself) is always valid, so no row is fully masked.
        valid = (neighbors >= 0).unsqueeze(2)
        logits = logits.masked_fill(~valid, th.finfo(logits.dtype).min)
        log_probs = th.log_softmax(logits, dim=-1)
        # sum_j alpha_ij v_j: (n_groups, n_agents, n_heads, n_slots, 1) * (n_groups, n_agents, n_heads, n_slots, head_dim)
        # -> (n_groups, n_agents, n_heads, head_dim)
        attended = (log_probs.exp().unsqueeze(-1) * neighbor_value.transpose(2, 3)).sum(3)
        # (n_groups, n_agents, n_heads, head_dim) -> (n_groups, n_agents, n_heads * head_dim)
        attended = attended.reshape(n_groups, n_agents, self.n_heads * self.head_dim)
        return th.relu(self.output(attended)), log_probs

    def _dense_attention(
        self, query: th.Tensor, key: th.Tensor, value: th.Tensor, neighbors: th.Tensor
    ) -> tuple[th.Tensor, th.Tensor]:
        """
        :meth:`forward` for small groups: all pairs' logits by one matrix product, the neighbourhood's columns picked
        from them, and the values weighted by the attention scattered back into an (N, N) matrix.

        Shapes:
            - query, key, value: (n_groups, n_agents, n_heads, head_dim)
            - neighbors: (n_groups, n_agents, n_slots)
            - output: (n_groups, n_agents, out_dim) and log attention weights (n_groups, n_agents, n_heads, n_slots)
        """
        n_groups, n_agents, n_heads, _ = query.shape
        # (G, N, M, d) -> (G, M, N, d): heads become a batch axis of the (N, N) products
        query, key, value = (x.transpose(1, 2) for x in (query, key, value))
        # q_i . k_j of every pair: (G, M, N, d) @ (G, M, d, N) -> (G, M, N, N)
        pair_logits = query @ key.transpose(-1, -2) / np.sqrt(self.head_dim)
        # padding (-1) points at the agent itself; those slots are masked below
        self_index = th.arange(n_agents, device=neighbors.device).view(1, n_agents, 1)
        # (G, N, S) -> (G, 1, N, S) -> (G, M, N, S): the same neighbourhood in every head
        columns = th.where(neighbors >= 0, neighbors, self_index).unsqueeze(1).expand(-1, n_heads, -1, -1)
        logits = pair_logits.gather(-1, columns)
        # as the gathered path: a finite fill keeps the relation KL finite; column 0 (the agent) is always valid
        logits = logits.masked_fill(~(neighbors >= 0).unsqueeze(1), th.finfo(logits.dtype).min)
        log_probs = _log_softmax_last(logits)  # (G, M, N, S)
        # sum_j alpha_ij v_j: the weights back in their columns (a padded slot adds exp(min) = 0 to the agent's own),
        # (G, M, N, N) @ (G, M, N, d) -> (G, M, N, d) -> (G, N, M, d) -> (G, N, M * d)
        weights = th.zeros_like(pair_logits).scatter_add(-1, columns, log_probs.exp())
        attended = (weights @ value).transpose(1, 2).reshape(n_groups, n_agents, n_heads * self.head_dim)
        # (G, M, N, S) -> (G, N, M, S), the layout of the gathered path
        return th.relu(self.output(attended)), log_probs.transpose(1, 2)


class DGNOutput(NamedTuple):
    """
    What :class:`DGNQNetwork` returns.

    :param q_values: (n_groups, n_agents, n_actions)
    :param attention_log_probs: one (n_groups, n_agents, n_heads, n_slots) tensor per relation layer
    """

    q_values: th.Tensor
    attention_log_probs: tuple[th.Tensor, ...]


class DGNQNetwork(BasePolicy):
    """
    The DGN Q-network: shared encoder, relation layers over each agent's neighbourhood, Q-head on the concatenation
    of the encoder's output and every relation layer's output (reference ``Q_Net``: ``Dense(action_dim)`` on
    ``concat(feature, relation1, relation2)``, no activation).

    Shapes:
        - observations: (n_groups, n_agents, *obs_shape)
        - neighbors: (n_groups, n_agents, n_slots) int64
        - q_values: (n_groups, n_agents, n_actions)

    :param observation_space: one agent's observation space.
    :param action_space: one agent's (discrete) action space.
    :param features_extractor: the per-agent features extractor (GridCNN for the CnnPolicy).
    :param features_dim: its output size.
    :param encoder_arch: sizes of the dense layers after the features extractor (the reference's battle encoder is
        an MLP 512 -> 128 on the flattened view; the GridCNN already ends with 512 -> 128, so the CnnPolicy uses none).
    :param n_relation_layers: number of relation (graph convolution) layers (reference: 2).
    :param n_heads: attention heads per relation layer (reference: 8).
    :param head_dim: size of each head (reference: 16).
    :param relation_dim: output size of each relation layer (reference: 128).
    :param activation_fn: activation of the encoder's dense layers.
    :param normalize_images: whether to divide image observations by 255 (SB3 convention; battle observations are
        float and not images, so it has no effect there).
    """

    action_space: spaces.Discrete

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Discrete,
        features_extractor: BaseFeaturesExtractor,
        features_dim: int,
        encoder_arch: Sequence[int] = (),
        n_relation_layers: int = 2,
        n_heads: int = 8,
        head_dim: int = 16,
        relation_dim: int = 128,
        activation_fn: type[nn.Module] = nn.ReLU,
        normalize_images: bool = True,
    ) -> None:
        super().__init__(
            observation_space, action_space, features_extractor=features_extractor, normalize_images=normalize_images
        )
        if n_relation_layers < 1:
            raise ValueError(f"DGN needs at least one relation layer, got n_relation_layers={n_relation_layers}.")
        self.features_dim = features_dim
        self.encoder_arch = list(encoder_arch)
        self.n_relation_layers = n_relation_layers
        self.n_heads = n_heads
        self.head_dim = head_dim
        self.relation_dim = relation_dim
        self.activation_fn = activation_fn
        encoder_layers = create_mlp(features_dim, -1, self.encoder_arch, activation_fn)
        # create_mlp(output_dim=-1) ends with the last hidden layer and no activation after it; the reference's
        # encoder has a ReLU on its output too.
        if self.encoder_arch:
            encoder_layers.append(activation_fn())
        self.encoder = nn.Sequential(*encoder_layers)
        encoding_dim = self.encoder_arch[-1] if self.encoder_arch else features_dim
        self.encoding_dim = encoding_dim
        in_dims = [encoding_dim] + [relation_dim] * (n_relation_layers - 1)
        self.relations = nn.ModuleList(RelationLayer(in_dim, n_heads, head_dim, relation_dim) for in_dim in in_dims)
        self.q_head = nn.Linear(encoding_dim + n_relation_layers * relation_dim, int(action_space.n))
        #: autocast dtype of the encoder (None: float32); a run-time setting, not a parameter
        self.encoder_dtype: Optional[th.dtype] = None

    def forward(self, observations: th.Tensor, neighbors: th.Tensor) -> DGNOutput:  # type: ignore[override]
        """
        :param observations: grouped observations.
        :param neighbors: neighbourhood indices within each group.
        :return: Q-values of every agent and the attention of every relation layer.
        """
        n_groups, n_agents = observations.shape[:2]
        # (n_groups, n_agents, *obs_shape) -> (n_groups * n_agents, *obs_shape): the encoder is per agent
        flat_obs = observations.reshape(n_groups * n_agents, *observations.shape[2:])
        # CooLMAN: the per-agent encoder under the run's autocast; relation layers and the Q head stay float32
        with autocast(flat_obs.device, self.encoder_dtype):
            encoding = self.encoder(self.extract_features(flat_obs, self.features_extractor))
        encoding = encoding.float()
        # (n_groups * n_agents, encoding_dim) -> (n_groups, n_agents, encoding_dim)
        encoding = encoding.view(n_groups, n_agents, -1)
        hidden = encoding
        concatenated = [encoding]
        attentions = []
        for relation in self.relations:
            hidden, log_probs = relation(hidden, neighbors)
            concatenated.append(hidden)
            attentions.append(log_probs)
        # [(n_groups, n_agents, encoding_dim), (..., relation_dim) x n_layers] -> (n_groups, n_agents, total_dim)
        q_values = self.q_head(th.cat(concatenated, dim=-1))
        return DGNOutput(q_values, tuple(attentions))

    def _predict(self, observation: th.Tensor, deterministic: bool = True) -> th.Tensor:
        raise NotImplementedError("DGNQNetwork needs the neighbourhood: call DGNPolicy.predict on whole groups.")

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            dict(
                features_extractor=self.features_extractor,
                features_dim=self.features_dim,
                encoder_arch=self.encoder_arch,
                n_relation_layers=self.n_relation_layers,
                n_heads=self.n_heads,
                head_dim=self.head_dim,
                relation_dim=self.relation_dim,
                activation_fn=self.activation_fn,
            )
        )
        return data


class DGNPolicy(BasePolicy):
    """
    DGN policy: the Q-network, its target network (soft-updated by :class:`~sb3_coolman.baselines.DGN`) and the
    optimizer, plus the neighbourhood construction, so that ``predict`` works on raw group observations.

    Unlike SB3 policies, ``predict`` takes a whole group (DGN communicates at execution): observations of shape
    ``(n_agents, *obs_shape)`` (one group) or ``(n_groups, n_agents, *obs_shape)``; or flat
    ``(n_groups * n_agents, *obs_shape)`` in slot order with ``group_size=n_agents``.

    :param observation_space: one agent's observation space.
    :param action_space: one agent's discrete action space.
    :param lr_schedule: learning rate schedule.
    :param n_neighbors: teammates each agent attends to, nearest first (reference battle: 3).
    :param positions_fn: maps a batch of observations ``(batch, *obs_shape)`` to positions ``(batch, n_dims)`` for the nearest
        neighbours; ``None`` reads the battle's minimap position channels. Must be picklable (a module-level
        function) for ``save``.
    :param encoder_arch: dense layers after the features extractor (see :class:`DGNQNetwork`); ``None`` gives none
        for the GridCNN and the reference's (512, 128) otherwise.
    :param n_relation_layers: number of relation layers (reference: 2).
    :param n_heads: attention heads (reference: 8).
    :param head_dim: size of each head (reference: 16).
    :param relation_dim: output size of each relation layer (reference: 128).
    :param activation_fn: activation of the encoder's dense layers.
    :param features_extractor_class: per-agent features extractor.
    :param features_extractor_kwargs: its keyword arguments.
    :param normalize_images: whether to divide image observations by 255.
    :param optimizer_class: optimizer (reference: Adam).
    :param optimizer_kwargs: optimizer keyword arguments other than the learning rate.
    """

    q_net: DGNQNetwork
    q_net_target: DGNQNetwork

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Discrete,
        lr_schedule: Schedule,
        n_neighbors: int = 3,
        positions_fn: Optional[PositionsFn] = None,
        encoder_arch: Optional[Sequence[int]] = None,
        n_relation_layers: int = 2,
        n_heads: int = 8,
        head_dim: int = 16,
        relation_dim: int = 128,
        activation_fn: type[nn.Module] = nn.ReLU,
        features_extractor_class: type[BaseFeaturesExtractor] = GridCNN,
        features_extractor_kwargs: Optional[dict[str, Any]] = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: Optional[dict[str, Any]] = None,
    ) -> None:
        if not isinstance(action_space, spaces.Discrete):
            raise ValueError(f"DGN needs a Discrete action space (Q-learning), got {action_space}.")
        if n_neighbors < 0:
            raise ValueError(f"n_neighbors must be >= 0 (0 turns communication off), got {n_neighbors}.")
        super().__init__(
            observation_space,
            action_space,
            features_extractor_class,
            features_extractor_kwargs,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            normalize_images=normalize_images,
        )
        if encoder_arch is None:
            encoder_arch = [] if issubclass(features_extractor_class, GridCNN) else [512, 128]
        self.n_neighbors = n_neighbors
        self.positions_fn = positions_fn
        self.net_args = dict(
            observation_space=self.observation_space,
            action_space=self.action_space,
            encoder_arch=list(encoder_arch),
            n_relation_layers=n_relation_layers,
            n_heads=n_heads,
            head_dim=head_dim,
            relation_dim=relation_dim,
            activation_fn=activation_fn,
            normalize_images=normalize_images,
        )
        self._build(lr_schedule)

    def _build(self, lr_schedule: Schedule) -> None:
        """
        Create the Q-network, its target (a copy in evaluation mode, outside the optimizer) and the optimizer.

        :param lr_schedule: learning rate schedule; ``lr_schedule(1)`` is the initial learning rate.
        """
        self.q_net = self.make_q_net()
        self.q_net_target = self.make_q_net()
        self.q_net_target.load_state_dict(self.q_net.state_dict())
        self.q_net_target.set_training_mode(False)
        # fused (or multi-tensor) Adam unless the user chose otherwise; not saved into optimizer_kwargs
        optimizer_kwargs = with_fast_adam(self.optimizer_class, self.optimizer_kwargs, "cpu")
        self.optimizer = self.optimizer_class(  # type: ignore[call-arg]
            self.q_net.parameters(), lr=lr_schedule(1), **optimizer_kwargs
        )

    def set_precision(self, dtype: Optional[th.dtype]) -> None:
        """
        Run the encoders of the Q-network and its target under autocast to ``dtype`` (``None``: float32).

        :param dtype: ``None``, ``th.bfloat16`` or ``th.float16``.
        """
        self.q_net.encoder_dtype = dtype
        self.q_net_target.encoder_dtype = dtype

    def make_q_net(self) -> DGNQNetwork:
        """
        :return: a new Q-network with its own features extractor.
        """
        net_args = self._update_features_extractor(self.net_args, features_extractor=None)
        return DGNQNetwork(**net_args).to(self.device)

    def positions(self, observations: np.ndarray) -> np.ndarray:
        """
        Shapes:
            - observations: (n_groups, n_agents, *obs_shape)
            - output: (n_groups, n_agents, n_dims)

        :param observations: grouped observations.
        :return: the agents' positions, by ``positions_fn``.
        """
        positions_fn = self.positions_fn if self.positions_fn is not None else battle_positions
        n_groups, n_agents = observations.shape[:2]
        # (n_groups, n_agents, *obs_shape) -> (n_groups * n_agents, *obs_shape): positions_fn sees a flat batch
        positions = np.asarray(positions_fn(observations.reshape(n_groups * n_agents, *observations.shape[2:])))
        if positions.ndim != 2 or positions.shape[0] != n_groups * n_agents:
            raise ValueError(
                f"positions_fn must map a batch of {n_groups * n_agents} observations to ({n_groups * n_agents}, n_dims), "
                f"got {positions.shape}."
            )
        # (n_groups * n_agents, n_dims) -> (n_groups, n_agents, n_dims)
        return positions.reshape(n_groups, n_agents, -1)

    def compute_neighbors(self, observations: np.ndarray) -> np.ndarray:
        """
        Each agent's neighbourhood (itself and its ``n_neighbors`` nearest live teammates) from the observations.

        Shapes:
            - observations: (n_groups, n_agents, *obs_shape)
            - output: (n_groups, n_agents, min(n_neighbors + 1, n_agents)) int64, -1 padding

        :param observations: grouped observations.
        :return: the neighbourhood indices.
        """
        return nearest_neighbors(self.positions(observations), alive_mask(observations), self.n_neighbors)

    def group_observations(self, observation: np.ndarray, group_size: Optional[int] = None) -> np.ndarray:
        """
        Bring observations to the grouped layout, checking their shape.

        :param observation: ``(n_agents, *obs_shape)``, ``(n_groups, n_agents, *obs_shape)``, or with ``group_size``
            flat ``(n_groups * group_size, *obs_shape)`` in slot order.
        :param group_size: agents per group for flat input.
        :return: observations of shape (n_groups, n_agents, *obs_shape).
        """
        obs_shape = tuple(self.observation_space.shape)
        observation = np.asarray(observation, dtype=self.observation_space.dtype)
        n_obs_dims = len(obs_shape)
        if observation.shape[-n_obs_dims:] != obs_shape or observation.ndim not in (n_obs_dims + 1, n_obs_dims + 2):
            raise ValueError(
                f"DGN acts on whole groups: expected observations of shape (n_agents, *{obs_shape}) or "
                f"(n_groups, n_agents, *{obs_shape}), got {observation.shape}. A per-agent observation must be sent "
                "together with its teammates' (in slot order)."
            )
        if observation.ndim == n_obs_dims + 2:
            if group_size is not None and group_size != observation.shape[1]:
                raise ValueError(f"group_size={group_size} contradicts the grouped observations {observation.shape}.")
            return observation
        if group_size is None:
            # (n_agents, *obs_shape) -> (1, n_agents, *obs_shape): one group
            return observation[None]
        if group_size < 1 or observation.shape[0] % group_size != 0:
            raise ValueError(
                f"{observation.shape[0]} observations cannot be split into groups of group_size={group_size}."
            )
        # (n_groups * group_size, *obs_shape) -> (n_groups, group_size, *obs_shape): slot = group * group_size + agent
        return observation.reshape(-1, group_size, *obs_shape)

    def q_values(self, observations: np.ndarray, neighbors: Optional[np.ndarray] = None) -> th.Tensor:
        """
        Q-values of grouped observations (no gradient).

        Shapes:
            - observations: (n_groups, n_agents, *obs_shape)
            - neighbors: (n_groups, n_agents, n_slots)
            - output: (n_groups, n_agents, n_actions)

        :param observations: grouped observations.
        :param neighbors: their neighbourhoods; computed from the observations when ``None``.
        :return: the online network's Q-values.
        """
        if neighbors is None:
            neighbors = self.compute_neighbors(observations)
        with th.no_grad():
            obs_tensor = th.as_tensor(observations, device=self.device)
            neighbor_tensor = th.as_tensor(neighbors, device=self.device)
            return self.q_net(obs_tensor, neighbor_tensor).q_values

    def forward(self, obs: th.Tensor, deterministic: bool = True) -> th.Tensor:  # type: ignore[override]
        """
        Greedy actions of grouped observations (tensor in, tensor out).

        :param obs: grouped observations (n_groups, n_agents, *obs_shape).
        :param deterministic: unused (a Q-network is greedy; exploration lives in the algorithm).
        :return: actions (n_groups, n_agents).
        """
        return self._predict(obs, deterministic)

    def _predict(self, observation: th.Tensor, deterministic: bool = True) -> th.Tensor:  # type: ignore[override]
        observations = observation.cpu().numpy()
        return self.q_values(observations).argmax(dim=-1)

    def predict(  # type: ignore[override]
        self,
        observation: np.ndarray,
        state: Optional[tuple[np.ndarray, ...]] = None,
        episode_start: Optional[np.ndarray] = None,
        deterministic: bool = False,
        group_size: Optional[int] = None,
    ) -> tuple[np.ndarray, Optional[tuple[np.ndarray, ...]]]:
        """
        Greedy actions of whole groups.

        :param observation: one group ``(n_agents, *obs_shape)``, several ``(n_groups, n_agents, *obs_shape)``, or
            flat slot-ordered ``(n_groups * group_size, *obs_shape)`` with ``group_size``.
        :param state: unused (no recurrence); returned as is.
        :param episode_start: unused.
        :param deterministic: unused (greedy).
        :param group_size: agents per group for flat input.
        :return: actions with the observation's leading shape, and ``state``.
        """
        self.set_training_mode(False)
        observation = np.asarray(observation)
        groups = self.group_observations(observation, group_size)
        actions = self.q_values(groups).argmax(dim=-1).cpu().numpy()
        n_obs_dims = len(self.observation_space.shape)
        # (n_groups, n_agents) -> the observation's leading shape
        return actions.reshape(observation.shape[:-n_obs_dims]), state

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            dict(
                n_neighbors=self.n_neighbors,
                positions_fn=self.positions_fn,
                encoder_arch=self.net_args["encoder_arch"],
                n_relation_layers=self.net_args["n_relation_layers"],
                n_heads=self.net_args["n_heads"],
                head_dim=self.net_args["head_dim"],
                relation_dim=self.net_args["relation_dim"],
                activation_fn=self.net_args["activation_fn"],
                lr_schedule=self._dummy_schedule,  # not needed to load the policy alone
                optimizer_class=self.optimizer_class,
                optimizer_kwargs=self.optimizer_kwargs,
                features_extractor_class=self.features_extractor_class,
                features_extractor_kwargs=self.features_extractor_kwargs,
            )
        )
        return data

    def set_training_mode(self, mode: bool) -> None:
        """
        :param mode: training (True) or evaluation mode (affects batch norm / dropout only).
        """
        self.q_net.set_training_mode(mode)
        self.training = mode


CnnPolicy = DGNPolicy


class MlpPolicy(DGNPolicy):
    """
    DGN policy with the reference's battle encoder: the observation flattened, then an MLP 512 -> 128.

    :param observation_space: one agent's observation space.
    :param action_space: one agent's discrete action space.
    :param lr_schedule: learning rate schedule.
    :param n_neighbors: teammates each agent attends to (reference battle: 3).
    :param positions_fn: observations -> positions; ``None`` reads the battle's position channels.
    :param encoder_arch: dense layers of the encoder (reference: (512, 128)).
    :param n_relation_layers: number of relation layers (reference: 2).
    :param n_heads: attention heads (reference: 8).
    :param head_dim: size of each head (reference: 16).
    :param relation_dim: output size of each relation layer (reference: 128).
    :param activation_fn: activation of the encoder's dense layers.
    :param features_extractor_class: features extractor (flattening by default).
    :param features_extractor_kwargs: its keyword arguments.
    :param normalize_images: whether to divide image observations by 255.
    :param optimizer_class: optimizer (reference: Adam).
    :param optimizer_kwargs: optimizer keyword arguments other than the learning rate.
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Discrete,
        lr_schedule: Schedule,
        n_neighbors: int = 3,
        positions_fn: Optional[PositionsFn] = None,
        encoder_arch: Optional[Sequence[int]] = (512, 128),
        n_relation_layers: int = 2,
        n_heads: int = 8,
        head_dim: int = 16,
        relation_dim: int = 128,
        activation_fn: type[nn.Module] = nn.ReLU,
        features_extractor_class: type[BaseFeaturesExtractor] = FlattenExtractor,
        features_extractor_kwargs: Optional[dict[str, Any]] = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: Optional[dict[str, Any]] = None,
    ) -> None:
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            n_neighbors=n_neighbors,
            positions_fn=positions_fn,
            encoder_arch=encoder_arch,
            n_relation_layers=n_relation_layers,
            n_heads=n_heads,
            head_dim=head_dim,
            relation_dim=relation_dim,
            activation_fn=activation_fn,
            features_extractor_class=features_extractor_class,
            features_extractor_kwargs=features_extractor_kwargs,
            normalize_images=normalize_images,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
        )
