"""
Heat-kernel maths of the CooLMAN critic (paper eqs. 6-13 and 23), as pure, differentiable torch functions.

The paper's graph is a softmax attention matrix: row-stochastic and, with separate query and key weights, not
symmetric, so its Laplacian has no real eigendecomposition (eq. 12). These functions symmetrise the adjacency,
``A_s = (A + A^T) / 2``, and use the normalized Laplacian ``L = I - D^-1/2 A_s D^-1/2`` (eq. 6 and the note
after eq. 9), which is symmetric positive semi-definite with its spectrum in [0, 2]. The heat kernel
``H = expm(-t L)`` (eq. 11) is then symmetric and element-wise non-negative.

``t`` is a *diffusion time* (a hyperparameter, or learned), not the environment's step index: with the step index
the kernel would collapse onto the Laplacian's null space within a few dozen steps.

``torch.linalg.eigh`` is never used: its backward is NaN or inf whenever eigenvalues repeat, which dead agents
(no edges) and identical agents produce all the time. :func:`heat_kernel` offers ``torch.linalg.matrix_exp``
(the reference) and a truncated Taylor series ``e^-t sum_k t^k/k! S'^k`` in the non-negative normalized adjacency
``S' = I - L`` (no cancellation, error bounded by a Poisson tail, see :func:`heat_series_terms`), which the
critic uses; :func:`ego_heat_rows` computes only one row of each kernel by the same series, for the critic's
scalable path. :func:`nearest_candidates` picks those ego-subgraphs from positions.

Dead (masked) or isolated agents have a zero row and column in ``L`` and therefore keep their heat:
``H_ii = 1`` and ``H_ij = 0`` for ``j != i``. Nothing here divides by a zero degree, so no inf or NaN appears,
in values or in gradients.
"""

import math
import numbers
from typing import Optional, Union

import numpy as np
import torch as th

TimeLike = Union[float, th.Tensor]


def _check_square(adjacency: th.Tensor, name: str = "adjacency") -> None:
    if not isinstance(adjacency, th.Tensor) or adjacency.dim() < 2 or adjacency.shape[-1] != adjacency.shape[-2]:
        shape = tuple(adjacency.shape) if isinstance(adjacency, th.Tensor) else type(adjacency).__name__
        raise ValueError(f"{name} must be a tensor of shape (..., N, N), got {shape}.")
    if not adjacency.is_floating_point():
        raise ValueError(f"{name} must be a floating point tensor, got {adjacency.dtype}; pass adjacency.float().")


def _check_mask(mask: Optional[th.Tensor], node_shape: th.Size) -> Optional[th.Tensor]:
    """Check that ``mask`` is a bool tensor broadcastable to ``node_shape`` (..., N); return it broadcast."""
    if mask is None:
        return None
    if not isinstance(mask, th.Tensor) or mask.dtype != th.bool:
        dtype = mask.dtype if isinstance(mask, th.Tensor) else type(mask).__name__
        raise ValueError(f"mask must be a bool tensor (True = live agent), got {dtype}; pass mask.bool().")
    try:
        return mask.expand(node_shape)
    except RuntimeError as error:
        raise ValueError(
            f"mask of shape {tuple(mask.shape)} does not broadcast to the nodes' shape {tuple(node_shape)} (..., N)."
        ) from error


def _time_tensor(t: TimeLike, batch_shape: th.Size, like: th.Tensor, check: bool = True) -> th.Tensor:
    """
    Turn a diffusion time (float or tensor broadcastable to ``batch_shape``) into a tensor of shape
    ``batch_shape + (1, 1)`` on ``like``'s device and dtype.
    """
    t = th.as_tensor(t, dtype=like.dtype, device=like.device)
    if check:
        if bool((t < 0).any()) or not bool(th.isfinite(t).all()):
            raise ValueError("The diffusion time t must be finite and non-negative.")
        try:
            t = t.expand(batch_shape)
        except RuntimeError as error:
            raise ValueError(
                f"The diffusion time of shape {tuple(t.shape)} does not broadcast to the adjacency's batch shape "
                f"{tuple(batch_shape)} (everything but the last two axes)."
            ) from error
    # (*batch_shape) -> (*batch_shape, 1, 1) to scale each (N, N) matrix
    return t[..., None, None]


def _symmetric_normalized_adjacency(adjacency: th.Tensor, mask: Optional[th.Tensor] = None) -> tuple[th.Tensor, th.Tensor]:
    """
    ``S = D^-1/2 A_s D^-1/2`` with ``A_s = (A + A^T) / 2`` restricted to live nodes, and which nodes have edges.

    Shapes:
        - adjacency: (..., N, N), non-negative
        - mask: (..., N) bool or None
        - output: S (..., N, N) and connected (..., N) bool

    :param adjacency: non-negative weights; need not be symmetric.
    :param mask: live nodes; a dead node loses all its edges.
    :return: the normalized adjacency and the mask of nodes with a positive degree.
    """
    symmetric = 0.5 * (adjacency + adjacency.transpose(-1, -2))
    if mask is not None:
        # live_i * live_j: (..., N, 1) * (..., 1, N) -> (..., N, N)
        symmetric = symmetric * (mask[..., :, None] & mask[..., None, :]).to(symmetric.dtype)
    degree = symmetric.sum(dim=-1)
    connected = degree > 0
    # rsqrt only of positive degrees: a where() after rsqrt(0) = inf would still send NaN into the backward
    safe_degree = th.where(connected, degree, th.ones_like(degree))
    inv_sqrt_degree = safe_degree.rsqrt() * connected.to(degree.dtype)
    # d_i^-1/2 A_ij d_j^-1/2: (..., N, 1) * (..., N, N) * (..., 1, N)
    normalized = inv_sqrt_degree[..., :, None] * symmetric * inv_sqrt_degree[..., None, :]
    return normalized, connected


def normalized_laplacian(adjacency: th.Tensor, mask: Optional[th.Tensor] = None) -> th.Tensor:
    """
    Normalized Laplacian of the symmetrised graph: ``L = I - D^-1/2 A_s D^-1/2`` with ``A_s = (A + A^T) / 2``.

    Masked (dead) nodes have no edges. A node without edges (isolated or masked) gets a zero row and column
    (``L_ii = 0`` instead of the textbook 1), so that ``expm(-t L)`` leaves its heat where it is (``H_ii = 1``);
    no degree is ever inverted when it is zero.

    Shapes:
        - adjacency: (..., N, N), e.g. (B, N, N) or (B, M, N, N)
        - mask: (..., N) bool (broadcastable), True for live nodes
        - output: (..., N, N), symmetric, eigenvalues in [0, 2]

    :param adjacency: non-negative edge weights (a softmax attention matrix in the critic); need not be symmetric.
    :param mask: which nodes are live; ``None`` means all.
    :return: the normalized Laplacian.
    """
    _check_square(adjacency)
    if bool((adjacency < 0).any()):
        raise ValueError("adjacency must be non-negative (edge weights), e.g. a softmax attention matrix.")
    mask = _check_mask(mask, adjacency.shape[:-1])
    normalized, connected = _symmetric_normalized_adjacency(adjacency, mask)
    return th.diag_embed(connected.to(normalized.dtype)) - normalized


def heat_kernel(adjacency: th.Tensor, t: TimeLike, mask: Optional[th.Tensor] = None, method: str = "expm") -> th.Tensor:
    """
    Heat kernel ``H = expm(-t L)`` of the normalized Laplacian of :func:`normalized_laplacian` (eq. 11).

    Two methods, both with finite gradients on graphs with repeated eigenvalues (unlike the eigendecomposition of
    eq. 12): "expm", ``torch.linalg.matrix_exp`` (scaling and squaring), exact to the dtype's precision; and
    "series", the truncated Taylor series ``e^-t sum_k t^k/k! S'^k`` of :func:`ego_heat_rows` in matrix form,
    exact to the dtype's machine epsilon (the Poisson tail of :func:`heat_series_terms`) and, for the critic's
    small groups, 3-5 times faster forward + backward (measured at 64 x 32 with 3 channels).
    ``H`` is symmetric and non-negative; a dead or isolated node keeps its heat (``H_ii = 1``, zero elsewhere in
    its row and column); ``t -> 0`` gives the identity.

    Shapes:
        - adjacency: (..., N, N)
        - t: float, or a tensor broadcastable to adjacency.shape[:-2] (e.g. (B,) per batch, or (M,) per channel
          for an adjacency of shape (B, M, N, N))
        - mask: (..., N) bool or None
        - output: (..., N, N)

    :param adjacency: non-negative edge weights; need not be symmetric.
    :param t: diffusion time, non-negative.
    :param mask: which nodes are live; ``None`` means all.
    :param method: "expm" or "series".
    :return: the heat kernel.
    """
    if method not in ("expm", "series"):
        raise ValueError(f"method must be 'expm' or 'series', got {method!r}.")
    _check_square(adjacency)
    if bool((adjacency < 0).any()):
        raise ValueError("adjacency must be non-negative (edge weights), e.g. a softmax attention matrix.")
    mask = _check_mask(mask, adjacency.shape[:-1])
    time = _time_tensor(t, adjacency.shape[:-2], adjacency)
    if method == "series":
        return _heat_kernel_unchecked(adjacency, time, mask)
    normalized, connected = _symmetric_normalized_adjacency(adjacency, mask)
    laplacian = th.diag_embed(connected.to(normalized.dtype)) - normalized
    return th.linalg.matrix_exp(-time * laplacian)


def _series_block_size(n_terms: int) -> int:
    """
    Block size s of the Paterson-Stockmeyer evaluation of a polynomial with ``n_terms`` terms that needs the fewest
    matrix products: the powers S^2 .. S^(s-1) for the blocks (s - 2 products), S^s when there is more than one
    block (one more), then one product per further block of Horner's rule in S^s.
    """

    def n_products(block: int) -> int:
        n_blocks = -(-n_terms // block)
        powers = max(block - 2, 0) + (1 if n_blocks > 1 else 0)
        return powers + n_blocks - 1

    return min(range(1, n_terms + 1), key=lambda block: (n_products(block), block))


def _heat_kernel_unchecked(
    adjacency: th.Tensor, time: th.Tensor, mask: Optional[th.Tensor], tolerance: Optional[float] = None
) -> th.Tensor:
    """
    :func:`heat_kernel` by the series, without input checks, for the critic.

    The polynomial ``sum_{k<K} c_k S'^k`` is evaluated by Paterson-Stockmeyer: blocks of s terms in the powers
    ``S'^0 .. S'^(s-1)`` (element-wise, no products), combined by Horner's rule in ``S'^s``. About ``2 sqrt(K)``
    matrix products instead of ``K - 2`` (5 instead of 8 at t = 1 in float32, K = 10), which for the critic's many tiny
    (N, N) matrices is most of the kernel's cost, forward and backward. Every coefficient and power is
    non-negative, so the reordered sum has no cancellation either.

    Shapes:
        - adjacency: (..., N, N); time: broadcastable to (..., 1, 1); mask: (..., N) or None
        - output: (..., N, N)
    """
    if tolerance is None:
        tolerance = th.finfo(adjacency.dtype).eps
    n_terms = heat_series_terms(float(time.detach().max()), tolerance)
    normalized, connected = _symmetric_normalized_adjacency(adjacency, mask)
    # isolated/masked nodes: L row = 0 <=> S' row = e_i, so e^-t expm(t S') keeps their heat (in place: the
    # product that made `normalized` saved its inputs, not its output)
    normalized.diagonal(dim1=-2, dim2=-1).add_((~connected).to(adjacency.dtype))
    # the coefficients e^-t t^k / k!, all non-negative (no cancellation), computed in float64 so that e^-t cannot
    # underflow (float32 would at t = 88), then cast at once: (K, *time.shape)
    time = time.to(th.float64)
    # c_k = e^-t prod_{j <= k} t / j as one cumulative product (a loop of tiny ops, forward and backward, cost as much
    # as the series itself on the critic's 3 x 3 graphs): (K, 1, ..., 1) orders against (1, *time.shape) times
    orders = th.arange(1, n_terms, dtype=th.float64, device=time.device).view(-1, *([1] * time.dim()))
    ratios = th.cat([th.ones_like(time)[None], time[None] / orders])
    coefficients = (th.cumprod(ratios, dim=0) * th.exp(-time)[None]).to(adjacency.dtype)
    identity = th.eye(adjacency.shape[-1], dtype=adjacency.dtype, device=adjacency.device)
    block_size = _series_block_size(n_terms)
    # S'^1 .. S'^(s-1) for the blocks, S'^s for Horner's rule (only with more than one block)
    powers = [normalized]
    for _ in range(2, block_size + (1 if n_terms > block_size else 0)):
        powers.append(powers[-1] @ normalized)

    def block(start: int) -> th.Tensor:
        # sum_{i < s} c_(start + i) S'^i, the identity term added last (slightly faster than starting the sum with it)
        n_block_terms = min(block_size, n_terms - start)
        if n_block_terms == 1:
            return coefficients[start] * identity
        total = coefficients[start + 1] * powers[0]
        for offset in range(2, n_block_terms):
            total = th.addcmul(total, coefficients[start + offset], powers[offset - 1])
        return total + coefficients[start] * identity

    starts = range(0, n_terms, block_size)
    kernel = block(starts[-1])
    for start in reversed(starts[:-1]):
        # B_j + S'^s (B_(j+1) + S'^s (...)): polynomials in S' commute
        kernel = block(start) + powers[block_size - 1] @ kernel
    if kernel.shape != adjacency.shape:  # t = 0: only the identity term, not yet broadcast
        kernel = kernel.expand(adjacency.shape).contiguous()
    return kernel


def _check_k(k: int) -> int:
    # numbers.Integral also admits numpy integers (e.g. from a config or a sampler); bool is refused
    if isinstance(k, bool) or not isinstance(k, numbers.Integral) or k < 1:
        raise ValueError(f"The number of neighbours k must be a positive int, got {k!r}.")
    return int(k)


def top_k_neighbors(kernel: th.Tensor, k: int, mask: Optional[th.Tensor] = None) -> th.Tensor:
    """
    Eq. 23: keep, in each row of the heat kernel, the diagonal (the agent itself) and the ``k`` largest
    off-diagonal entries among live agents; zero everything else.

    A row with fewer than ``k`` live neighbours keeps all of them. Rows of dead agents are zeroed entirely (a
    dead agent receives nothing), and columns of dead agents are never kept (it sends nothing). The selection is
    piecewise constant: gradients flow through the kept entries only, and ties are broken by ``torch.topk``.

    Shapes:
        - kernel: (..., N, N)
        - mask: (..., N) bool or None
        - output: (..., N, N), at most k + 1 non-zeros per row

    :param kernel: the heat kernel (or any non-negative affinity).
    :param k: the neighbourhood size K (Table 2: 2), a positive int.
    :param mask: which agents are live; ``None`` means all.
    :return: the sparsified kernel, same shape, dtype and device.
    """
    _check_square(kernel, "kernel")
    _check_k(k)
    mask = _check_mask(mask, kernel.shape[:-1])
    return _top_k_unchecked(kernel, k, mask)


def _top_k_unchecked(kernel: th.Tensor, k: int, mask: Optional[th.Tensor]) -> th.Tensor:
    n_agents = kernel.shape[-1]
    eye = th.eye(n_agents, dtype=th.bool, device=kernel.device)
    neighbour = ~eye if mask is None else (mask[..., :, None] & mask[..., None, :] & ~eye)
    keep = _largest_neighbours(kernel, neighbour.expand(kernel.shape), k)
    keep = keep | eye if mask is None else keep | (eye & mask[..., :, None])
    return kernel * keep.to(kernel.dtype)


def _largest_neighbours(values: th.Tensor, neighbour: th.Tensor, k: int) -> th.Tensor:
    """
    Shapes:
        - values, neighbour: (..., S)
        - return: (..., S) bool

    :param values: the scores of each row (not differentiated through).
    :param neighbour: which entries of a row may be kept (the ego itself never is).
    :param k: how many to keep per row.
    :return: the mask of the ``k`` largest neighbour entries of each row (all of them when a row has fewer).
    """
    n_keep = min(k, values.shape[-1] - 1)
    if n_keep >= values.shape[-1] - 1:
        return neighbour
    scores = values.detach().masked_fill(~neighbour, -math.inf)
    top_indices = scores.topk(n_keep, dim=-1).indices
    # a row with fewer than k live neighbours has picked -inf (non-neighbour) entries too: drop them
    return th.zeros_like(neighbour).scatter_(-1, top_indices, True) & neighbour


MAX_SERIES_TIME = 700.0
"""Largest diffusion time the series accept (e^-700 is near the smallest normal float64)."""


def heat_series_terms(t_max: float, tolerance: float, max_terms: int = 1000) -> int:
    """
    Number of Taylor terms K such that ``e^-t sum_{k<K} t^k/k! S^k`` is within ``tolerance`` of ``expm(-t L)``.

    With ``L = I - S`` and ``||S||_2 <= 1`` (S is the symmetric normalized adjacency), the truncation error in the
    spectral norm is at most ``P(Poisson(t) >= K)``, the Poisson tail, which this function bounds from the pmf.

    :param t_max: the largest diffusion time in use.
    :param tolerance: the error allowed (e.g. the dtype's machine epsilon).
    :param max_terms: refuse diffusion times that need more terms than this.
    :return: the number of terms K (at least 1).
    """
    if not (t_max >= 0 and math.isfinite(t_max)):
        raise ValueError(f"The diffusion time must be finite and non-negative, got {t_max}.")
    if t_max > MAX_SERIES_TIME:
        raise ValueError(
            f"The diffusion time {t_max} is above {MAX_SERIES_TIME}, where e^-t underflows even in float64; the kernel "
            "has long converged to its stationary projection there: use a smaller t, or heat_kernel(method='expm')."
        )
    # pmf p_k = e^-t t^k / k!; for K > t the tail sum_{k>=K} p_k <= p_K / (1 - t / (K + 1))
    log_pmf = -t_max
    for n_terms in range(1, max_terms + 1):
        # log p_K for K = n_terms
        log_pmf += math.log(t_max) - math.log(n_terms) if t_max > 0 else -math.inf
        if n_terms + 1 > t_max:
            ratio = t_max / (n_terms + 1)
            if log_pmf - math.log1p(-ratio) < math.log(tolerance):
                return n_terms
    raise ValueError(f"The diffusion time {t_max} needs more than {max_terms} series terms; use a smaller t.")


def ego_heat_rows(
    adjacency: th.Tensor,
    t: TimeLike,
    mask: Optional[th.Tensor] = None,
    tolerance: Optional[float] = None,
    check: bool = True,
) -> th.Tensor:
    """
    Row 0 of the heat kernel of many small graphs (ego-subgraphs, the ego agent at index 0), by a series.

    For each graph, ``e_0^T expm(-t L) = e^-t sum_k t^k/k! S'^k e_0`` (``L`` symmetric), where ``S'`` is the
    normalized adjacency plus 1 on the diagonal of isolated or masked nodes (their Laplacian row is zero). ``S'``
    is non-negative with spectral norm at most 1, so every term is non-negative (no cancellation) and the
    truncation error is the Poisson tail of :func:`heat_series_terms`. Costs O(K S^2) per graph (K matrix-vector
    products) instead of the O(S^3) matrix exponential and its heavier backward; agrees with :func:`heat_kernel`'s
    row 0 to ``tolerance``.

    Shapes:
        - adjacency: (..., S, S), the ego at index 0
        - t: float, or a tensor broadcastable to adjacency.shape[:-2]
        - mask: (..., S) bool or None
        - output: (..., S)

    :param adjacency: non-negative edge weights of each ego-subgraph; need not be symmetric.
    :param t: diffusion time, non-negative.
    :param mask: which nodes of each subgraph are live (padding slots False); ``None`` means all.
    :param tolerance: truncation error allowed; ``None`` uses the dtype's machine epsilon.
    :param check: validate the inputs (costs host syncs); the critic turns it off.
    :return: the ego rows of the heat kernels.
    """
    if check:
        _check_square(adjacency)
        if bool((adjacency < 0).any()):
            raise ValueError("adjacency must be non-negative (edge weights), e.g. a softmax attention matrix.")
        mask = _check_mask(mask, adjacency.shape[:-1])
    time = _time_tensor(t, adjacency.shape[:-2], adjacency, check=check)[..., 0, 0]
    n_batch = adjacency.dim() - 2
    if mask is not None:
        # broadcast to (..., S) then (..., S) -> (S, ...), a view
        mask = mask.expand(adjacency.shape[:-1]).permute(n_batch, *range(n_batch))
    # (..., S, S) -> (S, S, ...): nodes first, see _ego_heat_rows_nodes_first
    adjacency = adjacency.permute(n_batch, n_batch + 1, *range(n_batch))
    rows = _ego_heat_rows_nodes_first(adjacency, time, mask, tolerance)
    # (S, ...) -> (..., S)
    return rows.permute(*range(1, n_batch + 1), 0)


def _ego_heat_rows_nodes_first(
    adjacency: th.Tensor, time: th.Tensor, mask: Optional[th.Tensor], tolerance: Optional[float] = None
) -> th.Tensor:
    """
    :func:`ego_heat_rows` in a nodes-first layout, without input checks.

    With the (many) graphs on the last axes, every operation runs on long contiguous vectors; with them first and
    the 9 x 9 matrices last, reductions over rows of 9 numbers were 3-5 times slower (measured at N = 1000).

    Shapes:
        - adjacency: (S, S, *batch)
        - time: broadcastable to batch
        - mask: (S, *batch) bool, broadcastable, or None
        - output: (S, *batch)
    """
    if tolerance is None:
        tolerance = th.finfo(adjacency.dtype).eps
    n_terms = heat_series_terms(float(time.detach().max()), tolerance)
    symmetric = 0.5 * (adjacency + adjacency.transpose(0, 1))
    if mask is not None:
        # live_a * live_c: (S, 1, ...) * (1, S, ...) -> (S, S, ...)
        symmetric = symmetric * (mask[:, None] & mask[None, :]).to(symmetric.dtype)
    degree = symmetric.sum(dim=1)  # (S, *batch)
    connected = degree > 0
    # rsqrt only of positive degrees (see _symmetric_normalized_adjacency)
    inv_sqrt_degree = th.where(connected, degree, th.ones_like(degree)).rsqrt() * connected.to(degree.dtype)
    # d_a^-1/2 A_ac d_c^-1/2: (S, 1, ...) * (S, S, ...) * (1, S, ...)
    normalized = inv_sqrt_degree[:, None] * symmetric * inv_sqrt_degree[None, :]
    # isolated/masked nodes: L row = 0 <=> S' row = e_a, so exp(-t) exp(t S') keeps their heat. In place on the
    # diagonal (S, S, ...) -> (..., S): its inputs, not its output, are what the product above saved for backward
    normalized.diagonal(dim1=0, dim2=1).add_((~connected).to(adjacency.dtype).movedim(0, -1))
    # order 0: e^-t e_0. The coefficients e^-t t^k / k! are tiny tensors, computed in float64 so that e^-t
    # cannot underflow (float32 would at t = 88)
    time = time.to(th.float64)
    coefficient = th.exp(-time)
    row = th.zeros(adjacency.shape[1:], dtype=adjacency.dtype, device=adjacency.device)
    row[0] = 1.0
    row = coefficient.to(adjacency.dtype) * row
    if n_terms == 1:
        return row
    # order 1: power = S' e_0 is column 0 of S', which is also its row 0 (S' is symmetric): (S, *batch)
    power = normalized[:, 0]
    coefficient = coefficient * time
    row = th.addcmul(row, coefficient.to(adjacency.dtype), power)
    for order in range(2, n_terms):
        # (S, S, ...) * (1, S, ...) summed over c -> (S, ...)
        power = (normalized * power[None]).sum(dim=1)
        coefficient = coefficient * time / order
        row = th.addcmul(row, coefficient.to(adjacency.dtype), power)
    return row


KDTREE_MIN_AGENTS = 256
"""Groups of at least this many agents on the CPU use a k-d tree (O(N log N)) for :func:`nearest_candidates`."""


def nearest_candidates(
    positions: th.Tensor, n_candidates: int, mask: Optional[th.Tensor] = None, method: str = "auto"
) -> tuple[th.Tensor, th.Tensor]:
    """
    The ``n_candidates`` nearest live teammates of every agent (Euclidean distance of positions), itself excluded.

    Used by the critic's scalable path to bound each agent's neighbourhood. Not differentiable (indices only).
    Two exact methods: "brute" computes all pairwise distances (in chunks of rows, so memory stays
    O(chunk x N)) and takes ``torch.topk``: O(N^2) but fast for small groups and on GPUs; "kdtree" uses
    ``scipy.spatial.cKDTree``, O(N log N), on the CPU. "auto" takes the k-d tree for CPU groups of at least
    ``KDTREE_MIN_AGENTS`` agents. Ties in distance (common on grids) are broken differently by the two methods:
    arbitrary, but deterministic for a given agent order.

    Shapes:
        - positions: (B, N, D), usually D = 2
        - mask: (B, N) bool or None
        - output: indices (B, N, C) int64 and valid (B, N, C) bool, with C = min(n_candidates, N - 1); invalid
          slots (fewer live teammates than C, or a dead agent) hold the agent's own index.

    :param positions: agent coordinates.
    :param n_candidates: how many teammates to return per agent, a positive int.
    :param mask: which agents are live; dead agents are never candidates and get no candidates.
    :param method: "auto", "brute" or "kdtree".
    :return: candidate indices, nearest first, and which of them are real.
    """
    if not isinstance(positions, th.Tensor) or positions.dim() != 3:
        shape = tuple(positions.shape) if isinstance(positions, th.Tensor) else type(positions).__name__
        raise ValueError(f"positions must be a tensor of shape (B, N, 2), got {shape}.")
    if isinstance(n_candidates, bool) or not isinstance(n_candidates, numbers.Integral) or n_candidates < 1:
        raise ValueError(f"n_candidates must be a positive int, got {n_candidates!r}.")
    n_candidates = int(n_candidates)
    if method not in ("auto", "brute", "kdtree"):
        raise ValueError(f"method must be 'auto', 'brute' or 'kdtree', got {method!r}.")
    batch_size, n_agents, _ = positions.shape
    mask = _check_mask(mask, positions.shape[:-1])
    n_slots = min(n_candidates, n_agents - 1)
    device = positions.device
    if n_slots < 1:
        empty = th.zeros(batch_size, n_agents, 0, dtype=th.long, device=device)
        return empty, th.zeros(batch_size, n_agents, 0, dtype=th.bool, device=device)
    if method == "auto":
        method = "kdtree" if device.type == "cpu" and n_agents >= KDTREE_MIN_AGENTS else "brute"
    if method == "kdtree":
        return _nearest_kdtree(positions, n_slots, mask)
    return _nearest_brute(positions, n_slots, mask)


def _nearest_brute(positions: th.Tensor, n_slots: int, mask: Optional[th.Tensor]) -> tuple[th.Tensor, th.Tensor]:
    """:func:`nearest_candidates` by all pairwise distances and ``torch.topk``."""
    batch_size, n_agents, _ = positions.shape
    own_index = th.arange(n_agents, device=positions.device)
    points = positions.detach().to(th.float64 if positions.dtype == th.float64 else th.float32)
    chunk = max(1, 2**24 // max(1, batch_size * n_agents))
    indices, valid = [], []
    for start in range(0, n_agents, chunk):
        stop = min(start + chunk, n_agents)
        rows = own_index[start:stop]
        # (B, c, D) x (B, N, D) -> (B, c, N) distances (cdist uses a matmul: 5x faster than broadcasting at N = 1000)
        distance = th.cdist(points[:, start:stop], points)
        # an agent is not its own candidate: entry (r, start + r) of this chunk
        distance[:, rows - start, rows] = math.inf
        if mask is not None:
            # dead teammates are never candidates: (B, 1, N)
            distance.masked_fill_(~mask[:, None, :], math.inf)
        nearest = distance.topk(n_slots, dim=-1, largest=False)
        is_valid = th.isfinite(nearest.values)
        if mask is not None:
            # dead agents get no candidates: (B, c, C) & (B, c, 1)
            is_valid &= mask[:, start:stop, None]
        # invalid slots point at the agent itself so that gathers stay in range
        indices.append(th.where(is_valid, nearest.indices, rows[:, None]))
        valid.append(is_valid)
    return th.cat(indices, dim=1), th.cat(valid, dim=1)


def _nearest_kdtree(positions: th.Tensor, n_slots: int, mask: Optional[th.Tensor]) -> tuple[th.Tensor, th.Tensor]:
    """:func:`nearest_candidates` with one ``scipy.spatial.cKDTree`` per group (CPU)."""
    from scipy.spatial import cKDTree

    batch_size, n_agents, _ = positions.shape
    points = positions.detach().cpu().double().numpy()
    live = np.ones((batch_size, n_agents), dtype=bool) if mask is None else mask.detach().cpu().numpy()
    # invalid slots point at the agent itself: (N,) -> (B, N, C)
    indices = np.broadcast_to(np.arange(n_agents)[None, :, None], (batch_size, n_agents, n_slots)).copy()
    valid = np.zeros((batch_size, n_agents, n_slots), dtype=bool)
    for group in range(batch_size):
        live_agents = np.flatnonzero(live[group])
        n_query = min(n_slots + 1, live_agents.size)  # the agent itself is among its nearest points
        if n_query < 2:
            continue
        live_points = points[group, live_agents]
        _, nearest = cKDTree(live_points).query(live_points, k=n_query)
        # drop the agent itself; with duplicated positions it may be missing from its own list: drop the farthest
        is_self = nearest == np.arange(live_agents.size)[:, None]
        is_self[~is_self.any(axis=1), -1] = True
        # (live, n_query) -> (live, n_query - 1), order (nearest first) kept; indices into live_agents -> agents
        neighbours = live_agents[nearest[~is_self].reshape(live_agents.size, n_query - 1)]
        indices[group, live_agents, : n_query - 1] = neighbours
        valid[group, live_agents, : n_query - 1] = True
    device = positions.device
    return th.from_numpy(indices).to(device), th.from_numpy(valid).to(device)


def top_k_ego_rows(rows: th.Tensor, k: int, mask: Optional[th.Tensor] = None) -> th.Tensor:
    """
    Eq. 23 on ego rows: keep entry 0 (the ego agent itself) and the ``k`` largest of entries 1.. among live nodes.

    The row-wise counterpart of :func:`top_k_neighbors` for the output of :func:`ego_heat_rows`. A dead ego's row
    is zeroed entirely.

    Shapes:
        - rows: (..., S), the ego at index 0
        - mask: (..., S) bool or None
        - output: (..., S), at most k + 1 non-zeros

    :param rows: heat-kernel rows of ego-subgraphs.
    :param k: the neighbourhood size K, a positive int.
    :param mask: which nodes of each subgraph are live; ``None`` means all.
    :return: the sparsified rows.
    """
    _check_k(k)
    n_nodes = rows.shape[-1]
    is_ego = th.zeros(n_nodes, dtype=th.bool, device=rows.device)
    is_ego[0] = True
    if mask is None:
        neighbour = ~is_ego.expand(rows.shape)
        ego_live = is_ego
    else:
        mask = _check_mask(mask, rows.shape)
        # neighbours count only when the ego is live: (..., S) & (..., 1)
        neighbour = mask & ~is_ego & mask[..., :1]
        ego_live = is_ego & mask[..., :1]
    return rows * (_largest_neighbours(rows, neighbour, k) | ego_live).to(rows.dtype)
