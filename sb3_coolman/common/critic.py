"""The heat-diffused critic of CooLMAN (paper eqs. 5-18 and 23)."""

import math
import numbers
from typing import Optional, Sequence, Type, Union

import torch as th
from torch import nn

from sb3_coolman.common.heat import (
    MAX_SERIES_TIME,
    _check_k,
    _ego_heat_rows_nodes_first,
    _heat_kernel_unchecked,
    _top_k_unchecked,
    nearest_candidates,
)

#: Initial diffusion time of every channel: the kernel starts close to the identity (an agent's own weight 0.97 among 3
#: to 8 agents) and learns how far to diffuse. At t = 1 it starts at half its own weight, and on MPE simple_spread that
#: cost 3 points of return at N = 3 against SB3's PPO; t = 0.05 reached PPO's return there
#: (benchmarks/results/mpe_critic/summary.md). The paper gives no value.
DEFAULT_DIFFUSION_TIME = 0.05

#: Learned diffusion times are capped here: beyond it e^-t underflows in the kernel's series, and the kernel has long
#: since collapsed onto the Laplacian's null space (its spectrum lies in [0, 2]), so nothing is lost.
_MAX_LOG_DIFFUSION_TIME = math.log(MAX_SERIES_TIME)


def _masked_softmax(logits: th.Tensor, allowed: th.Tensor, dim: int = -1) -> th.Tensor:
    """
    Softmax over the allowed entries of axis ``dim``; rows with nothing allowed are all zero (never NaN).

    Shapes:
        - logits: any, the softmax runs along ``dim``
        - allowed: bool, broadcastable to logits
        - output: the shape of logits

    :param logits: attention logits.
    :param allowed: which entries take part in each row's softmax.
    :param dim: the axis of the candidates.
    :return: the attention rows.
    """
    has_any = allowed.any(dim=dim, keepdim=True)
    # an all-masked row would be softmax(-inf, ..., -inf) = NaN: fill it with finite logits instead, then zero it
    fill = th.where(has_any, -math.inf, 0.0).to(logits.dtype)
    probabilities = th.softmax(th.where(allowed, logits, fill), dim=dim)
    return probabilities * has_any.to(logits.dtype)


class _ContiguousGradient(th.autograd.Function):
    """
    Identity whose backward makes the gradient contiguous.

    Placed after a batched matmul whose output is then permuted: without it the permuted gradient reaches
    ``bmm``'s backward with no unit stride, and torch falls back to a loop over the thousands of small matrices
    (30 times slower at N = 1000).
    """

    @staticmethod
    def forward(ctx, tensor: th.Tensor) -> th.Tensor:
        return tensor.view_as(tensor)

    @staticmethod
    def backward(ctx, gradient: th.Tensor) -> th.Tensor:
        return gradient.contiguous()


def _contiguous_gradient(tensor: th.Tensor) -> th.Tensor:
    return _ContiguousGradient.apply(tensor)


def _is_real(value) -> bool:
    """A real number (numpy scalars included), not a bool."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def _check_positive_int(value: int, name: str, allow_zero: bool = False) -> int:
    low = 0 if allow_zero else 1
    # numbers.Integral also admits numpy integers; bool is refused
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < low:
        kind = "non-negative" if allow_zero else "positive"
        raise ValueError(f"{name} must be a {kind} int, got {value!r}.")
    return int(value)


class LocalCritic(nn.Module):
    r"""
    Each agent's own value, :math:`V_i = w^T e_i + b`, with no information from its teammates: the value head of
    parameter-shared independent PPO (SB3's ``value_net`` on the critic's latent), behind the same interface as
    :class:`HeatDiffusedCritic`, so that CoolmanPPO with ``critic="local"`` differs from SB3's PPO only where
    CoolmanPPO itself does (the target critic, whole-group minibatches).

    Shapes:
        - embeddings: (B, N, features_dim)
        - mask: (B, N) bool or None (all live); positions: ignored
        - output: values (B, N); 0 for dead agents

    :param features_dim: size of the agents' embeddings e_i.
    """

    def __init__(self, features_dim: int) -> None:
        super().__init__()
        self.features_dim = _check_positive_int(features_dim, "features_dim")
        self.value_head = nn.Linear(self.features_dim, 1)

    def reset_parameters(self) -> None:
        """Re-initialise the value head (as ``nn.Linear`` does)."""
        self.value_head.reset_parameters()

    def forward(
        self, embeddings: th.Tensor, mask: Optional[th.Tensor] = None, positions: Optional[th.Tensor] = None
    ) -> th.Tensor:
        """
        :param embeddings: the agents' encoded observations, (B, N, features_dim).
        :param mask: which agents are live, (B, N) bool (``None``: all).
        :param positions: unused (the local critic has no neighbours).
        :return: the value V_i of each agent, (B, N).
        """
        if not isinstance(embeddings, th.Tensor) or embeddings.dim() != 3 or embeddings.shape[-1] != self.features_dim:
            shape = tuple(embeddings.shape) if isinstance(embeddings, th.Tensor) else type(embeddings).__name__
            raise ValueError(f"embeddings must be a tensor of shape (B, N, {self.features_dim}), got {shape}.")
        # (B, N, F) -> (B, N, 1) -> (B, N)
        values = self.value_head(embeddings).squeeze(-1)
        return values if mask is None else th.where(mask, values, th.zeros_like(values))


class HeatDiffusedCritic(nn.Module):
    r"""
    The heat-diffused critic: per-agent values of a group of agents that exchange information through the heat
    kernel of an attention graph (CooLMAN paper, eqs. 5-18 and 23).

    For every channel :math:`m = 1..M` (Table 3: M = 3), with agent embeddings :math:`e_i` (eq. 5, from the
    encoder):

    1. attention over the candidate neighbours :math:`\mathcal{N}_i` (eqs. 8-9):
       :math:`\alpha_{ij} = \mathrm{softmax}_{j \in \mathcal{N}_i}((e_i W_e^m)(e_j W_c^m)^T / \sqrt{d})`,
    2. the symmetrised normalized Laplacian of that graph, :math:`A_s = (A + A^T)/2`,
       :math:`L = I - D^{-1/2} A_s D^{-1/2}` (eq. 6; the row-stochastic softmax matrix is not symmetric and its
       eigenvalues can be complex, so eq. 12 does not exist for it as written),
    3. the heat kernel :math:`H^m = \exp(-t_m L)` (eq. 11) with the channel's own diffusion time :math:`t_m`
       (learned through :math:`\log t_m` when ``learn_diffusion_time``), never by ``eigh`` (NaN gradients with
       repeated eigenvalues),
    4. eq. 23: keep :math:`H^m_{ii}` and the K largest :math:`H^m_{ij}` of each row (K = ``k_neighbors``),
    5. :math:`g_i^m = \sum_j H^m_{ij} (e_j W_q^m)` (eqs. 14, 17),

    then :math:`h_i = \sigma(W_p [g_i^1 \oplus \dots \oplus g_i^M] + b)` (eqs. 15-16) and the linear value
    :math:`V_i = G(e_i, h_i)` (eq. 18).

    ``t`` is a diffusion time, not the environment's step index, and the attention logits are divided by
    :math:`\sqrt{d}` of the W_e, W_c projections (scaled dot-product attention, as in DGN) where the paper divides
    by the hidden state's dimension (``attention_temperature=128.0``, the ``battle-8v8-paper`` preset's): why, in
    docs/DEVIATIONS.md.

    Candidate neighbours: with at most ``max_dense_agents`` agents, all live teammates (dense path, one N x N
    kernel per channel and group, by the series of :func:`~sb3_coolman.common.heat.heat_kernel` with
    ``method="series"``: exact to float precision, and 3-5 times faster than ``matrix_exp`` with its backward).
    Above it, a path linear in N: the ``n_candidates`` nearest live teammates by position, and for each agent the
    heat kernel of its ego-subgraph (itself and its candidates), of which only its own row is needed (a short
    non-negative series, :func:`~sb3_coolman.common.heat.ego_heat_rows`).
    Each node of an ego-subgraph attends within that subgraph, so an agent's value never depends on agents
    outside its candidates, and with ``n_candidates >= N - 1`` the scalable path equals the dense one. Ties in
    distance (common on grids) are broken by the neighbour search (``torch.topk`` or a k-d tree, see
    :func:`~sb3_coolman.common.heat.nearest_candidates`), so that path is permutation-equivariant only up to those
    ties.

    Computed in an equivalent order, for speed: :math:`\sum_j H_{ij} (e_j W_q^m) = (\sum_j H_{ij} e_j) W_q^m`, so
    the heat weighting works on the raw embeddings whatever M is, and when it is cheaper :math:`W_q^m` and
    :math:`W_p` are multiplied together first (both linear). The parameters are the paper's.

    Dead (masked) agents neither send nor receive: they are out of every softmax, have no edges, are never kept
    by eq. 23, and their values are returned as 0 (never NaN); leave them out of the losses.

    Shapes:
        - embeddings: (B, N, features_dim), one group of N agents per row of the batch
        - mask: (B, N) bool, True for live agents (``None``: all live)
        - positions: (B, N, 2), needed only by the scalable path (N > max_dense_agents)
        - output: values (B, N)

    :param features_dim: size of the agents' embeddings e_i (Table 3: 128).
    :param n_channels: number of heat channels M (Table 3: 3).
    :param k_neighbors: neighbourhood size K of eq. 23 (Table 2: 2).
    :param diffusion_time: initial diffusion time t of every channel, or one per channel (a sequence of M).
    :param learn_diffusion_time: learn each channel's t (through log t) or keep it fixed (a buffer).
    :param max_dense_agents: largest N handled by the dense path; above it the scalable path is used.
    :param n_candidates: candidate neighbours per agent on the scalable path (nearest live teammates).
    :param attention_dim: size of the query/key projections W_e, W_c of each channel. The paper does not give it;
        16 is DGN's size per attention head (DGN is the model CooLMAN builds on). It sets most of the scalable
        path's cost, since the queries and keys of every node of every ego-subgraph are gathered: at N = 1000,
        16 instead of 32 cut the forward + backward CPU time by about a quarter (benchmarks/bench_heat.py).
    :param message_dim: size of the projection W_q of eq. 14 (``None``: features_dim).
    :param hidden_dim: size of h_i, the output of W_p (``None``: features_dim).
    :param attention_temperature: divisor of the attention logits (``None``: sqrt(attention_dim)).
    :param activation_fn: the nonlinearity sigma of eqs. 15-16.
    """

    def __init__(
        self,
        features_dim: int,
        n_channels: int = 3,
        k_neighbors: int = 2,
        diffusion_time: Union[float, Sequence[float]] = DEFAULT_DIFFUSION_TIME,
        learn_diffusion_time: bool = True,
        max_dense_agents: int = 32,
        n_candidates: int = 8,
        attention_dim: int = 16,
        message_dim: Optional[int] = None,
        hidden_dim: Optional[int] = None,
        attention_temperature: Optional[float] = None,
        activation_fn: Type[nn.Module] = nn.ReLU,
        own_value_gate: bool = False,
    ) -> None:
        super().__init__()
        self.features_dim = _check_positive_int(features_dim, "features_dim")
        self.own_value_gate = bool(own_value_gate)
        self.n_channels = _check_positive_int(n_channels, "n_channels")
        self.k_neighbors = k_neighbors
        self.max_dense_agents = _check_positive_int(max_dense_agents, "max_dense_agents", allow_zero=True)
        self.n_candidates = _check_positive_int(n_candidates, "n_candidates")
        self.attention_dim = _check_positive_int(attention_dim, "attention_dim")
        self.message_dim = _check_positive_int(features_dim if message_dim is None else message_dim, "message_dim")
        self.hidden_dim = _check_positive_int(features_dim if hidden_dim is None else hidden_dim, "hidden_dim")
        if attention_temperature is None:
            attention_temperature = math.sqrt(self.attention_dim)
        if not (_is_real(attention_temperature) and 0 < attention_temperature < math.inf):
            raise ValueError(f"attention_temperature must be a positive number, got {attention_temperature!r}.")
        self.attention_temperature = float(attention_temperature)

        try:
            times = [diffusion_time] * self.n_channels if _is_real(diffusion_time) else list(diffusion_time)
        except TypeError:
            times = []
        if len(times) != self.n_channels or not all(_is_real(t) and 0 < t <= MAX_SERIES_TIME for t in times):
            raise ValueError(
                f"diffusion_time must be a positive number (at most {MAX_SERIES_TIME:g}) or a sequence of {n_channels} "
                f"such numbers (one per channel), got {diffusion_time!r}."
            )
        self._initial_diffusion_times = tuple(float(t) for t in times)
        self.learn_diffusion_time = learn_diffusion_time
        log_times = th.log(th.tensor(self._initial_diffusion_times))
        if learn_diffusion_time:
            self.log_diffusion_time = nn.Parameter(log_times)
        else:
            self.register_buffer("log_diffusion_time", log_times)

        # Per-channel W_e (queries), W_c (keys) and W_q (messages) of eqs. 8 and 14, without bias as in the paper,
        # stacked (M, F, d) so that one broadcast matmul applies every channel's own weights
        channels, features = self.n_channels, self.features_dim
        self.query_weight = nn.Parameter(th.empty(channels, features, self.attention_dim))
        self.key_weight = nn.Parameter(th.empty(channels, features, self.attention_dim))
        self.message_weight = nn.Parameter(th.empty(channels, features, self.message_dim))
        # W_p, b of eqs. 15-16 on the concatenated channels, then the linear G of eq. 18
        self.aggregate = nn.Linear(channels * self.message_dim, self.hidden_dim)
        self.activation = activation_fn()
        self.value_head = nn.Linear(features + self.hidden_dim, 1)
        if self.own_value_gate:
            # V_i = w^T e_i + b + g G(e_i, h_i), the gate g starting at 0: the critic starts as the local critic
            self.own_value_head = nn.Linear(features, 1)
            self.mixing_gate = nn.Parameter(th.zeros(()))
        self._last_attention_entropy: Optional[th.Tensor] = None
        self.reset_parameters()

    @property
    def k_neighbors(self) -> int:
        """Neighbourhood size K of eq. 23 (a positive int; may be changed after construction, e.g. by tuning)."""
        return self._k_neighbors

    @k_neighbors.setter
    def k_neighbors(self, value: int) -> None:
        self._k_neighbors = _check_k(value)

    @property
    def diffusion_times(self) -> th.Tensor:
        """The current diffusion time of each channel, detached: (n_channels,)."""
        return self._diffusion_time().detach()

    def _diffusion_time(self) -> th.Tensor:
        """
        The diffusion time of each channel, (n_channels,), differentiable through ``log t``. Capped at
        ``MAX_SERIES_TIME`` so that a learned time that drifts upwards never stops training.
        """
        return self.log_diffusion_time.clamp(max=_MAX_LOG_DIFFUSION_TIME).exp()

    @property
    def last_attention_entropy(self) -> Optional[float]:
        """
        Mean entropy (nats) of the attention rows (eq. 9) over live agents with at least one candidate and over
        channels, from the latest forward; ``None`` before the first forward, 0.0 if no row had a candidate.
        Low values mean each agent attends to a single teammate; log(number of candidates) means uniform.
        """
        if self._last_attention_entropy is None:
            return None
        return float(self._last_attention_entropy)

    def reset_parameters(self) -> None:
        """Re-initialise all weights (as ``nn.Linear`` does) and the diffusion times to their initial values."""
        bound = 1.0 / math.sqrt(self.features_dim)
        for weight in (self.query_weight, self.key_weight, self.message_weight):
            nn.init.uniform_(weight, -bound, bound)
        self.aggregate.reset_parameters()
        self.value_head.reset_parameters()
        if self.own_value_gate:
            self.own_value_head.reset_parameters()
            with th.no_grad():
                self.mixing_gate.zero_()
        with th.no_grad():
            self.log_diffusion_time.copy_(th.log(th.tensor(self._initial_diffusion_times)))
        self._last_attention_entropy = None

    def extra_repr(self) -> str:
        return (
            f"features_dim={self.features_dim}, n_channels={self.n_channels}, k_neighbors={self.k_neighbors}, "
            f"learn_diffusion_time={self.learn_diffusion_time}, max_dense_agents={self.max_dense_agents}, "
            f"n_candidates={self.n_candidates}"
        )

    def _check_inputs(self, embeddings: th.Tensor, mask: Optional[th.Tensor], positions: Optional[th.Tensor]) -> th.Tensor:
        """Validate the forward's arguments; return the live mask (B, N) bool."""
        if not isinstance(embeddings, th.Tensor) or embeddings.dim() != 3 or embeddings.shape[-1] != self.features_dim:
            shape = tuple(embeddings.shape) if isinstance(embeddings, th.Tensor) else type(embeddings).__name__
            raise ValueError(
                f"embeddings must be a tensor of shape (B, N, {self.features_dim}) (one group of N agents per batch "
                f"row), got {shape}; regroup flat (B * N, F) features with .view(B, N, F)."
            )
        if not embeddings.is_floating_point():
            raise ValueError(f"embeddings must be floating point, got {embeddings.dtype}.")
        group_shape = embeddings.shape[:2]
        if mask is None:
            mask = th.ones(group_shape, dtype=th.bool, device=embeddings.device)
        elif not isinstance(mask, th.Tensor) or mask.dtype != th.bool or mask.shape != group_shape:
            description = f"{mask.dtype} {tuple(mask.shape)}" if isinstance(mask, th.Tensor) else type(mask).__name__
            raise ValueError(
                f"mask must be a bool tensor of shape {tuple(group_shape)} (True = live agent), got {description}."
            )
        if positions is not None and (
            not isinstance(positions, th.Tensor) or positions.dim() != 3 or positions.shape[:2] != group_shape
        ):
            shape = tuple(positions.shape) if isinstance(positions, th.Tensor) else type(positions).__name__
            raise ValueError(f"positions must be a tensor of shape ({group_shape[0]}, {group_shape[1]}, 2), got {shape}.")
        return mask.to(embeddings.device)

    def _project(self, embeddings: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """
        Queries ``e_i W_e^m`` and keys ``e_i W_c^m`` of every channel (eq. 8), channel-first.

        Shapes:
            - embeddings: (B, N, F)
            - output: queries and keys, each (M, B * N, attention_dim), contiguous
        """
        # (B, N, F) -> (B * N, F) @ (M, F, da) -> (M, B * N, da): one matmul per channel, broadcast over channels
        flat_embeddings = embeddings.reshape(-1, self.features_dim)
        return flat_embeddings @ self.query_weight, flat_embeddings @ self.key_weight

    def kernel(self, embeddings: th.Tensor, mask: Optional[th.Tensor] = None) -> th.Tensor:
        """
        The kept heat kernel of every group and channel (eqs. 8-13 and 23, the dense path), for inspection: the
        weights :math:`H^m_{ij}` that the forward pools embeddings with.

        Shapes:
            - embeddings: (B, N, features_dim); mask: (B, N) bool or None (all live)
            - output: (B, M, N, N); rows and columns of dead agents are 0

        :param embeddings: the agents' encoded observations.
        :param mask: which agents are live.
        :return: the kernel after eq. 23.
        """
        mask = self._check_inputs(embeddings, mask, None)
        queries, keys = self._project(embeddings)
        return self._dense_kernel(queries, keys, mask, *embeddings.shape[:2])

    def _dense_kernel(self, queries: th.Tensor, keys: th.Tensor, mask: th.Tensor, batch_size: int, n_agents: int) -> th.Tensor:
        """
        Shapes:
            - queries, keys: (M, B * N, da) from :meth:`_project`; mask: (B, N)
            - output: (B, M, N, N), the kept kernel
        """
        # (M, B * N, da) -> (M, B, N, da) -> (B, M, N, da): channels become a batch axis of the (N, N) graphs
        queries, keys = (
            x.view(self.n_channels, batch_size, n_agents, self.attention_dim).transpose(0, 1) for x in (queries, keys)
        )
        logits = queries @ keys.transpose(-1, -2) / self.attention_temperature  # (B, M, N, N)
        eye = th.eye(n_agents, dtype=th.bool, device=mask.device)
        # j is a candidate of i if both are live and j != i: (B, 1, N, 1) & (B, 1, 1, N) & (N, N) -> (B, 1, N, N)
        candidate = mask[:, None, :, None] & mask[:, None, None, :] & ~eye
        attention = _masked_softmax(logits, candidate)
        self._record_entropy(attention, candidate)
        # (B, N) -> (B, 1, N), the same live nodes in every channel
        channel_mask = mask[:, None, :]
        # (M,) -> (M, 1, 1): one diffusion time per channel, broadcast over (B, M, N, N)
        time = self._diffusion_time()[:, None, None]
        # no mask needed: the masked softmax already gave dead agents zero rows and columns (no edges)
        kernel = _heat_kernel_unchecked(attention, time, None)
        return _top_k_unchecked(kernel, self.k_neighbors, channel_mask)

    def _aggregate_dense(self, embeddings: th.Tensor, queries: th.Tensor, keys: th.Tensor, mask: th.Tensor) -> th.Tensor:
        """
        Dense path: all live teammates are candidates; one heat kernel per group and channel.

        Shapes:
            - embeddings: (B, N, F); queries, keys: (M, B * N, da) from :meth:`_project`; mask: (B, N)
            - output: (B * N, M, F), the heat-weighted sums of embeddings sum_j H^m_ij e_j, agent-major
        """
        batch_size, n_agents, n_features = embeddings.shape
        kernel = self._dense_kernel(queries, keys, mask, batch_size, n_agents)
        # sum_j H^m_ij e_j as one matmul per group with the channels' rows stacked agent-major, so that the result is
        # already (B * N, M, F): (B, M, N, N) -> (B, N, M, N), a copy of the small kernel -> (B, N * M, N);
        # (B, N * M, N) @ (B, N, F) -> (B, N * M, F) -> (B * N, M, F). A (B, M, N, N) @ (B, 1, N, F) broadcast
        # instead runs B * M tiny matmuls and needs a transposed copy of its (large) output
        stacked_kernel = kernel.transpose(1, 2).reshape(batch_size, n_agents * self.n_channels, n_agents)
        pooled = stacked_kernel @ embeddings
        return pooled.view(batch_size * n_agents, self.n_channels, n_features)

    def _aggregate_scalable(
        self, embeddings: th.Tensor, queries: th.Tensor, keys: th.Tensor, mask: th.Tensor, positions: th.Tensor
    ) -> th.Tensor:
        """
        Scalable path: each agent's ego-subgraph of itself and its nearest live candidates; only its own row.

        The graph computations run nodes-first, (S, S, M, B * N), so that every operation works on long contiguous
        vectors instead of thousands of 9 x 9 matrices (about 3 times faster at N = 1000); queries and keys are
        gathered channel-first, so that no permuted copy of them is needed. Only the embeddings of the neighbours
        that eq. 23 keeps are gathered for the weighted sum.

        Shapes:
            - embeddings: (B, N, F); queries, keys: (M, B * N, da) from :meth:`_project`; mask: (B, N);
              positions: (B, N, 2)
            - output: (B * N, M, F), the heat-weighted sums of embeddings sum_s H^m_is e_s over the ego-subgraph,
              agent-major
        """
        batch_size, n_agents, n_features = embeddings.shape
        n_channels = self.n_channels
        n_groups = batch_size * n_agents  # one ego-subgraph per agent of every group
        candidates, valid = nearest_candidates(positions, self.n_candidates, mask)  # (B, N, C)
        own = th.arange(n_agents, device=mask.device)
        # ego-subgraph nodes, the ego first: (B, N, 1) ++ (B, N, C) -> (B, N, S) with S = C + 1
        nodes = th.cat([own[None, :, None].expand(batch_size, n_agents, 1), candidates], dim=-1)
        n_nodes = nodes.shape[-1]
        # rows of the flattened (B * N, ...) tensors: agent j of group b is row b * N + j; (B, N, S) -> (B * N, S)
        flat_nodes = (nodes + (th.arange(batch_size, device=mask.device) * n_agents)[:, None, None]).view(n_groups, n_nodes)
        # which nodes are live: (B, N, 1) ++ (B, N, C) -> (B * N, S) -> (S, B * N)
        node_live = th.cat([mask[:, :, None], valid], dim=-1).view(n_groups, n_nodes).T
        # the nodes' queries and keys, subgraph by subgraph; index_select (backward: index_add) is much faster than
        # advanced indexing (backward: index_put): (M, B * N, da) -> (M, B * N * S, da) -> (M * B * N, S, da)
        node_queries, node_keys = (
            x.index_select(1, flat_nodes.view(-1)).view(n_channels * n_groups, n_nodes, self.attention_dim)
            for x in (queries, keys)
        )
        # logits between the nodes of each subgraph and channel: (M * B * N, S, da) @ (M * B * N, da, S)
        logits = _contiguous_gradient(node_queries @ node_keys.transpose(1, 2) / self.attention_temperature)
        # (M * B * N, S, S) -> (S, S, M * B * N), a copy -> (S, S, M, B * N)
        logits = logits.permute(1, 2, 0).contiguous().view(n_nodes, n_nodes, n_channels, n_groups)
        eye = th.eye(n_nodes, dtype=th.bool, device=mask.device)
        # (S, 1, B * N) & (1, S, B * N) & (S, S, 1) -> (S, S, B * N) -> (S, S, 1, B * N), the same in every channel
        candidate = (node_live[:, None] & node_live[None, :] & ~eye[:, :, None])[:, :, None]
        attention = _masked_softmax(logits, candidate, dim=1)
        # the ego's own attention row (row 0) is the one the dense path has for that agent
        self._record_entropy(attention[0], candidate[0], dim=0)
        # (M,) -> (M, 1): one diffusion time per channel, broadcast over (M, B * N)
        time = self._diffusion_time()[:, None]
        # no mask needed: the masked softmax already gave dead or padding nodes zero rows and columns (no edges)
        rows = _ego_heat_rows_nodes_first(attention, time, None)  # (S, M, B * N)

        # eq. 23 on the ego rows: keep the ego (node 0, live egos only) and the K largest of its live candidates
        n_keep = min(self.k_neighbors, n_nodes - 1)
        # (S, B * N) -> (S, 1, B * N), the same live nodes in every channel
        channel_live = node_live[:, None]
        candidate_rows = rows[1:]
        # candidate node live and ego live: (C, 1, B * N) & (1, 1, B * N) -> (C, 1, B * N)
        candidate_live = channel_live[1:] & channel_live[:1]
        # global row of each node: (B * N, S) -> (S, B * N) -> (S, M, B * N)
        node_rows = flat_nodes.T[:, None].expand(-1, n_channels, -1)
        if n_keep < n_nodes - 1:
            scores = candidate_rows.detach().masked_fill(~candidate_live, -math.inf)
            kept = scores.topk(n_keep, dim=0)  # (K, M, B * N)
            kept_weights = candidate_rows.gather(0, kept.indices) * th.isfinite(kept.values).to(rows.dtype)
            kept_rows = node_rows[1:].gather(0, kept.indices)
        else:
            kept_weights = candidate_rows * candidate_live.to(rows.dtype)  # (C, M, B * N)
            kept_rows = node_rows[1:]
        # one bag per agent and channel, agent-major: the ego and its kept neighbours,
        # (1 + K, M, B * N) -> (B * N, M, 1 + K), a copy of the small index and weight tensors -> (B * N * M, 1 + K)
        bag_size = 1 + kept_rows.shape[0]

        def agent_major_bags(ego: th.Tensor, kept: th.Tensor) -> th.Tensor:
            return th.cat([ego, kept]).permute(2, 1, 0).reshape(n_groups * n_channels, bag_size)

        bag_rows = agent_major_bags(node_rows[:1], kept_rows)
        bag_weights = agent_major_bags(rows[:1] * channel_live[:1].to(rows.dtype), kept_weights)
        # sum_s H^m_is e_s over each bag, fused (a gather, a multiply and a sum were twice as slow):
        # (B * N * M, 1 + K) bags of rows of (B * N, F) -> (B * N * M, F)
        pooled = nn.functional.embedding_bag(
            bag_rows, embeddings.reshape(n_groups, n_features), per_sample_weights=bag_weights, mode="sum"
        )
        # (B * N * M, F) -> (B * N, M, F)
        return pooled.view(n_groups, n_channels, n_features)

    def _hidden_pre_activation(self, pooled: th.Tensor, fold_messages: Optional[bool] = None) -> th.Tensor:
        """
        Eqs. 14-17 after the heat weighting: ``W_p [g^1 ... g^M] + b`` with ``g_i^m = sum_j H^m_ij (e_j W_q^m)``.

        ``sum_j H_ij (e_j W_q)`` is computed as ``(sum_j H_ij e_j) W_q`` (so the heat weighting works on the raw
        embeddings, F numbers per agent whatever M is), and when it is cheaper for the number of rows, ``W_q`` and
        ``W_p`` are folded into one (M F, H) matrix first (both linear, so the result is the same up to rounding):
        then the rows' channels side by side, (R, M F), take a single matmul instead of a product per channel summed
        over channels (with the agent-major aggregation, the critic's forward + backward on 64 groups of 8 agents,
        F = 128, went from 10.6 to 9.4 ms on one AVX2 core).

        Shapes:
            - pooled: (R, M, F), R rows (agents of all groups), agent-major as the aggregation paths return it
            - output: (R, hidden_dim)

        :param pooled: the heat-weighted sums of embeddings of every channel.
        :param fold_messages: fold W_q into W_p (True), apply them one after the other (False), or choose by cost.
        """
        n_rows = pooled.shape[0]
        channels, features, messages, hidden = self.n_channels, self.features_dim, self.message_dim, self.hidden_dim
        if fold_messages is None:
            # multiply-adds of each order: fold once (M F dq H) then rows x (M F H); or rows x (M F dq + M dq H)
            fold_messages = channels * features * messages * hidden + n_rows * channels * features * hidden < (
                n_rows * channels * messages * (features + hidden)
            )
        if fold_messages:
            # W_p is (H, M dq) -> (H, M, dq) -> (M, dq, H): the block of each channel;
            # (M, F, dq) @ (M, dq, H) -> (M, F, H) -> (M F, H), channel-major as the rows' (R, M, F) -> (R, M F)
            aggregate_blocks = self.aggregate.weight.view(hidden, channels, messages).permute(1, 2, 0)
            folded = (self.message_weight @ aggregate_blocks).view(channels * features, hidden)
            return th.addmm(self.aggregate.bias, pooled.reshape(n_rows, channels * features), folded)
        # g^m = pooled^m W_q^m: (R, M, F) -> (M, R, F) @ (M, F, dq) -> (M, R, dq) -> (R, M, dq) -> (R, M dq), the
        # channels' messages concatenated as W_p expects them (eq. 16)
        messages_per_channel = (pooled.transpose(0, 1) @ self.message_weight).transpose(0, 1)
        return self.aggregate(messages_per_channel.reshape(n_rows, channels * messages))

    def _record_entropy(self, attention: th.Tensor, allowed: th.Tensor, dim: int = -1) -> None:
        """
        Keep the mean entropy of the attention rows (along ``dim``) that have a candidate, over rows and channels
        (detached; no host sync until :attr:`last_attention_entropy` is read).

        :param attention: attention rows, probabilities along ``dim``.
        :param allowed: the candidates of each row, broadcastable to ``attention``.
        :param dim: the axis of the candidates.
        """
        with th.no_grad():
            # -sum p log p, with 0 log 0 = 0
            entropy = -th.special.xlogy(attention, attention).sum(dim=dim)
            has_candidate = allowed.any(dim=dim).expand(entropy.shape).to(entropy.dtype)
            self._last_attention_entropy = (entropy * has_candidate).sum() / has_candidate.sum().clamp_min(1.0)

    def forward(
        self, embeddings: th.Tensor, mask: Optional[th.Tensor] = None, positions: Optional[th.Tensor] = None
    ) -> th.Tensor:
        """
        Values of every agent of every group.

        Shapes:
            - embeddings: (B, N, features_dim)
            - mask: (B, N) bool or None (all live)
            - positions: (B, N, 2) or None; required when N > max_dense_agents, ignored otherwise
            - output: (B, N); 0 for dead agents

        :param embeddings: the agents' encoded observations e_i, grouped by battle copy and step.
        :param mask: which agents are live.
        :param positions: the agents' coordinates, for the candidate neighbours of the scalable path.
        :return: the value V_i of each agent.
        """
        mask = self._check_inputs(embeddings, mask, positions)
        queries, keys = self._project(embeddings)
        n_agents = embeddings.shape[1]
        if n_agents <= self.max_dense_agents:
            pooled = self._aggregate_dense(embeddings, queries, keys, mask)
        else:
            if positions is None:
                raise ValueError(
                    f"HeatDiffusedCritic got N = {n_agents} agents, more than max_dense_agents = "
                    f"{self.max_dense_agents}: the scalable path picks candidate neighbours by position, so pass "
                    "positions (B, N, 2), or raise max_dense_agents to use the dense path (quadratic in N)."
                )
            pooled = self._aggregate_scalable(embeddings, queries, keys, mask, positions.to(embeddings.device))
        # (B * N, hidden) -> (B, N, hidden)
        hidden = self.activation(self._hidden_pre_activation(pooled)).view(*embeddings.shape[:2], self.hidden_dim)
        # V_i = G(e_i, h_i): (B, N, F + hidden) -> (B, N, 1) -> (B, N)
        values = self.value_head(th.cat([embeddings, hidden], dim=-1)).squeeze(-1)
        if self.own_value_gate:
            # (B, N, F) -> (B, N, 1) -> (B, N)
            values = self.own_value_head(embeddings).squeeze(-1) + self.mixing_gate * values
        return th.where(mask, values, th.zeros_like(values))
