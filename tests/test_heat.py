"""Tests of the heat-kernel maths (sb3_coolman.common.heat) against scipy and on the degenerate graphs of MARL."""

import functools
import math

import numpy as np
import pytest
import scipy.linalg
import torch as th

from sb3_coolman.common import heat as heat_module
from sb3_coolman.common.heat import (
    ego_heat_rows,
    heat_kernel,
    heat_series_terms,
    nearest_candidates,
    normalized_laplacian,
    top_k_ego_rows,
    top_k_neighbors,
)


def random_adjacency(*shape: int, seed: int = 0, dtype: th.dtype = th.float64) -> th.Tensor:
    generator = th.Generator().manual_seed(seed)
    return th.rand(*shape, generator=generator, dtype=dtype)


def reference_laplacian(adjacency: np.ndarray, live: np.ndarray) -> np.ndarray:
    """The documented definition, written independently in numpy (float64)."""
    symmetric = 0.5 * (adjacency + adjacency.T) * np.outer(live, live)
    degree = symmetric.sum(axis=1)
    inv_sqrt = np.where(degree > 0, 1.0 / np.sqrt(np.where(degree > 0, degree, 1.0)), 0.0)
    return np.diag((degree > 0).astype(float)) - inv_sqrt[:, None] * symmetric * inv_sqrt[None, :]


def degenerate_adjacencies(n_agents: int = 6) -> dict:
    """Adjacencies of the degenerate cases: identical agents, two identical disconnected groups, isolated nodes."""
    uniform = (th.ones(n_agents, n_agents, dtype=th.float64) - th.eye(n_agents, dtype=th.float64)) / (n_agents - 1)
    half = n_agents // 2
    block = th.ones(half, half, dtype=th.float64) - th.eye(half, dtype=th.float64)
    two_groups = th.block_diag(block, block) / (half - 1)
    return {
        "identical agents": (uniform, None),
        "two identical groups": (two_groups, None),
        "all zero": (th.zeros(n_agents, n_agents, dtype=th.float64), None),
        "one live agent": (uniform, th.arange(n_agents) == 2),
        "no live agent": (uniform, th.zeros(n_agents, dtype=th.bool)),
    }


class TestLaplacian:
    def test_matches_reference_with_mask(self):
        adjacency = random_adjacency(4, 7, 7)
        mask = th.tensor([[True] * 7, [True, False] * 3 + [True], [False] * 6 + [True], [False] * 7])
        laplacian = normalized_laplacian(adjacency, mask)
        for b in range(4):
            expected = reference_laplacian(adjacency[b].numpy(), mask[b].numpy())
            np.testing.assert_allclose(laplacian[b].numpy(), expected, atol=1e-14)

    def test_symmetric_psd_spectrum_in_0_2(self):
        laplacian = normalized_laplacian(random_adjacency(8, 9, 9, seed=1))
        assert th.allclose(laplacian, laplacian.transpose(-1, -2), atol=1e-14)
        # eigvalsh only to test; it is never used in a gradient path
        eigenvalues = th.linalg.eigvalsh(laplacian)
        assert eigenvalues.min() > -1e-12 and eigenvalues.max() < 2 + 1e-12

    def test_dead_and_isolated_nodes_have_zero_rows(self):
        adjacency = random_adjacency(1, 5, 5)
        adjacency[0, 3, :] = 0.0
        adjacency[0, :, 3] = 0.0  # node 3 isolated
        mask = th.tensor([[True, False, True, True, True]])  # node 1 dead
        laplacian = normalized_laplacian(adjacency, mask)
        for node in (1, 3):
            assert th.all(laplacian[0, node] == 0) and th.all(laplacian[0, :, node] == 0)
        assert th.isfinite(laplacian).all()


class TestHeatKernel:
    @pytest.mark.parametrize("t", [0.1, 1.0, 3.0])
    def test_matches_scipy_expm_float64(self, t):
        adjacency = random_adjacency(5, 6, 6, seed=2)
        mask = th.rand(5, 6, generator=th.Generator().manual_seed(3)) > 0.3
        kernel = heat_kernel(adjacency, t, mask)
        for b in range(5):
            expected = scipy.linalg.expm(-t * reference_laplacian(adjacency[b].numpy(), mask[b].numpy()))
            np.testing.assert_allclose(kernel[b].numpy(), expected, atol=1e-12)

    @pytest.mark.parametrize("t", [0.0, 0.2, 1.0, 6.0])
    def test_series_matches_expm(self, t):
        adjacency = random_adjacency(4, 2, 7, 7, seed=20)
        mask = th.rand(4, 2, 7, generator=th.Generator().manual_seed(21)) > 0.3
        expected = heat_kernel(adjacency, t, mask)
        series = heat_kernel(adjacency, t, mask, method="series")
        assert series.shape == expected.shape
        assert th.allclose(series, expected, atol=1e-13)
        float_series = heat_kernel(adjacency.float(), t, mask, method="series")
        assert th.allclose(float_series.double(), expected, atol=2e-6)
        times = th.tensor([0.3, 2.0], dtype=th.float64)  # per channel of a (B, M, N, N) adjacency
        assert th.allclose(heat_kernel(adjacency, times, method="series"), heat_kernel(adjacency, times), atol=1e-13)

    @pytest.mark.parametrize("n_terms", [*range(1, 22), 36, 60])
    def test_series_evaluation_sums_every_term_once(self, n_terms, monkeypatch):
        # Paterson-Stockmeyer reorders the sum: with the number of terms forced, it equals the polynomial summed
        # term by term, for every block layout (one block, a shorter last block, many blocks)
        adjacency = random_adjacency(3, 2, 5, 5, seed=23)
        mask = th.rand(3, 2, 5, generator=th.Generator().manual_seed(24)) > 0.25
        times = th.tensor([0.7, 3.0], dtype=th.float64)[:, None, None]  # per channel
        monkeypatch.setattr(heat_module, "heat_series_terms", lambda t_max, tolerance: n_terms)
        kernel = heat_module._heat_kernel_unchecked(adjacency, times, mask)
        expected = np.zeros(kernel.shape)
        for b in range(3):
            for m in range(2):
                live = mask[b, m].numpy()
                shifted = np.eye(5) - reference_laplacian(adjacency[b, m].numpy(), live)  # S' = I - L
                t = float(times[m])
                expected[b, m] = sum(
                    math.exp(-t) * t**k / math.factorial(k) * np.linalg.matrix_power(shifted, k) for k in range(n_terms)
                )
        np.testing.assert_allclose(kernel.numpy(), expected, rtol=1e-12, atol=1e-14)

    def test_float32_precision(self):
        adjacency = random_adjacency(3, 8, 8, seed=4)
        kernel = heat_kernel(adjacency.float(), 1.5)
        expected = np.stack([scipy.linalg.expm(-1.5 * reference_laplacian(a, np.ones(8))) for a in adjacency.numpy()])
        np.testing.assert_allclose(kernel.numpy(), expected, atol=2e-6)

    def test_time_per_batch_and_per_channel(self):
        adjacency = random_adjacency(2, 3, 5, 5, seed=5)  # (B, M, N, N)
        times = th.tensor([0.5, 1.0, 2.0], dtype=th.float64)
        kernel = heat_kernel(adjacency, times)
        for m, t in enumerate(times.tolist()):
            assert th.allclose(kernel[:, m], heat_kernel(adjacency[:, m], t), atol=1e-14)
        per_batch = heat_kernel(adjacency[:, 0], th.tensor([0.5, 2.0], dtype=th.float64))
        assert th.allclose(per_batch[1], heat_kernel(adjacency[1:2, 0], 2.0)[0], atol=1e-14)

    def test_symmetric_and_non_negative(self):
        kernel = heat_kernel(random_adjacency(6, 10, 10, seed=6), 2.0)
        assert th.allclose(kernel, kernel.transpose(-1, -2), atol=1e-13)
        assert kernel.min() > -1e-14

    def test_identity_as_time_goes_to_zero(self):
        adjacency = random_adjacency(3, 6, 6, seed=7)
        identity = th.eye(6, dtype=th.float64).expand(3, 6, 6)
        assert th.equal(heat_kernel(adjacency, 0.0), identity)
        errors = [float((heat_kernel(adjacency, t) - identity).abs().max()) for t in (1e-1, 1e-3, 1e-6)]
        assert errors[0] > errors[1] > errors[2] and errors[2] < 1e-5

    def test_masked_node_keeps_its_heat(self):
        mask = th.tensor([[True, True, False, True]])
        kernel = heat_kernel(random_adjacency(1, 4, 4, seed=8), 1.0, mask)
        assert kernel[0, 2, 2] == 1.0
        assert th.all(kernel[0, 2, [0, 1, 3]] == 0) and th.all(kernel[0, [0, 1, 3], 2] == 0)

    @pytest.mark.parametrize("case", list(degenerate_adjacencies()))
    def test_finite_gradients_and_gradcheck_on_degenerate_graphs(self, case):
        adjacency, mask = degenerate_adjacencies()[case]
        adjacency = adjacency[None].clone().requires_grad_(True)
        time = th.tensor(0.8, dtype=th.float64, requires_grad=True)
        mask = None if mask is None else mask[None]
        weights = th.randn(1, 6, 6, dtype=th.float64, generator=th.Generator().manual_seed(9))
        (heat_kernel(adjacency, time, mask) * weights).sum().backward()
        assert th.isfinite(adjacency.grad).all() and th.isfinite(time.grad).all()
        # finite differences must not push zero weights negative: perturb log-weights, A = A_0 * exp(x) at x = 0
        base = adjacency.detach()
        log_weights = th.zeros_like(base, requires_grad=True)
        for method in ("expm", "series"):
            function = functools.partial(lambda x, t, method: heat_kernel(base * x.exp(), t, mask, method), method=method)
            assert th.autograd.gradcheck(function, (log_weights, time))


class TestTopK:
    def test_counts_and_largest_entries(self):
        kernel = heat_kernel(random_adjacency(4, 7, 7, seed=10), 1.0)
        kept = top_k_neighbors(kernel, 2)
        assert th.all((kept != 0).sum(-1) == 3)
        assert th.all(th.diagonal(kept, dim1=-2, dim2=-1) == th.diagonal(kernel, dim1=-2, dim2=-1))
        off_diagonal = kernel.masked_fill(th.eye(7, dtype=th.bool), -1.0)
        third_largest = off_diagonal.sort(dim=-1, descending=True).values[..., 2:3]
        kept_off = kept.masked_fill(th.eye(7, dtype=th.bool), 0.0)
        # every kept neighbour beats every dropped one
        assert th.all((kept_off == 0) | (kept_off > third_largest))

    def test_masks(self):
        kernel = heat_kernel(random_adjacency(1, 6, 6, seed=11), 1.0)
        mask = th.tensor([[True, False, True, False, False, True]])  # 3 live agents
        kept = top_k_neighbors(kernel, 5, mask)
        live = mask[0]
        assert th.all(kept[0, ~live] == 0) and th.all(kept[0][:, ~live] == 0)
        assert th.all((kept[0, live] != 0).sum(-1) == 3)  # itself + the 2 live neighbours (k >= live neighbours)
        assert th.equal(kept[0][live][:, live], kernel[0][live][:, live])

    def test_k_at_least_neighbours_keeps_everything(self):
        kernel = heat_kernel(random_adjacency(2, 5, 5, seed=12), 1.0)
        assert th.equal(top_k_neighbors(kernel, 4), kernel)
        assert th.equal(top_k_neighbors(kernel, 100), kernel)

    def test_ego_rows_match_dense_top_k(self):
        kernel = heat_kernel(random_adjacency(3, 6, 6, seed=13), 1.0)
        mask = th.tensor([[True] * 6, [True, True, False, True, False, True], [True] + [False] * 5])
        dense = top_k_neighbors(kernel, 2, mask)
        rows = top_k_ego_rows(kernel[:, 0], 2, mask)
        assert th.equal(rows, dense[:, 0])


class TestEgoRows:
    @pytest.mark.parametrize("t", [0.0, 0.3, 1.0, 4.0])
    def test_series_matches_matrix_exp(self, t):
        adjacency = random_adjacency(20, 9, 9, seed=14)
        mask = th.rand(20, 9, generator=th.Generator().manual_seed(15)) > 0.25
        expected = heat_kernel(adjacency, t, mask)[..., 0, :]
        assert th.allclose(ego_heat_rows(adjacency, t, mask), expected, atol=1e-14)
        float_rows = ego_heat_rows(adjacency.float(), t, mask)
        assert th.allclose(float_rows.double(), expected, atol=1e-6)

    def test_series_terms_bound_the_error(self):
        # the Poisson tail bounds the truncation error in the spectral norm
        for t in (0.5, 1.0, 5.0, 20.0):
            n_terms = heat_series_terms(t, 1e-10)
            tail = 1.0 - sum(math.exp(-t) * t**k / math.factorial(k) for k in range(n_terms))
            assert tail < 1e-10
            assert heat_series_terms(t, 1e-4) < n_terms
        assert heat_series_terms(0.0, 1e-16) == 1
        with pytest.raises(ValueError, match="smaller t"):
            heat_series_terms(5000.0, 1e-16)
        with pytest.raises(ValueError, match="smaller t"):
            heat_series_terms(50.0, 1e-16, max_terms=20)

    def test_long_times_do_not_underflow_in_float32(self):
        # e^-100 underflows in float32: the coefficients are computed in float64
        adjacency = random_adjacency(2, 6, 6, seed=22)
        expected = heat_kernel(adjacency, 100.0)
        assert th.allclose(heat_kernel(adjacency.float(), 100.0, method="series").double(), expected, atol=1e-5)
        assert th.allclose(ego_heat_rows(adjacency.float(), 100.0).double(), expected[..., 0, :], atol=1e-5)

    @pytest.mark.parametrize("case", list(degenerate_adjacencies(5)))
    def test_gradcheck_on_degenerate_graphs(self, case):
        adjacency, mask = degenerate_adjacencies(5)[case]
        time = th.tensor([0.7], dtype=th.float64, requires_grad=True)
        mask = None if mask is None else mask[None]
        base = adjacency[None]
        log_weights = th.zeros_like(base, requires_grad=True)
        ego_heat_rows(base * log_weights.exp(), time, mask).sum().backward()
        assert th.isfinite(log_weights.grad).all() and th.isfinite(time.grad).all()
        # perturb log-weights (A = A_0 exp(x)) so that finite differences keep the weights non-negative
        assert th.autograd.gradcheck(lambda x, t: ego_heat_rows(base * x.exp(), t, mask), (log_weights, time))


class TestNearestCandidates:
    def test_matches_brute_force(self):
        generator = th.Generator().manual_seed(16)
        positions = th.rand(3, 40, 2, generator=generator) * 10
        mask = th.rand(3, 40, generator=generator) > 0.2
        indices, valid = nearest_candidates(positions, 6, mask)
        assert indices.shape == valid.shape == (3, 40, 6)
        for b in range(3):
            live = np.flatnonzero(mask[b].numpy())
            for i in range(40):
                if not mask[b, i]:
                    assert not valid[b, i].any() and th.all(indices[b, i] == i)
                    continue
                others = live[live != i]
                distance = np.linalg.norm(positions[b, others].numpy() - positions[b, i].numpy(), axis=1)
                expected = others[np.argsort(distance)[:6]]
                assert valid[b, i].all()
                assert indices[b, i].tolist() == expected.tolist()

    def test_kdtree_equals_brute_force(self):
        generator = th.Generator().manual_seed(17)
        positions = th.rand(2, 300, 2, generator=generator) * 17
        mask = th.rand(2, 300, generator=generator) > 0.1
        mask[1, 5:] = False  # a group with 5 live agents: fewer than n_candidates
        brute = nearest_candidates(positions, 8, mask, method="brute")
        kdtree = nearest_candidates(positions, 8, mask, method="kdtree")
        assert th.equal(brute[1], kdtree[1])
        assert th.equal(brute[0], kdtree[0])
        assert th.equal(nearest_candidates(positions, 8, mask)[0], kdtree[0])  # auto: k-d tree at N >= 256 on CPU
        # on a grid with duplicated cells, ties may be broken differently, but the distances are the same
        grid = th.randint(0, 6, (1, 300, 2), generator=generator).float()
        distances = []
        for method in ("brute", "kdtree"):
            indices, valid = nearest_candidates(grid, 8, method=method)
            assert valid.all() and not (indices == th.arange(300)[None, :, None]).any()
            distances.append((grid[0, indices[0]] - grid[0, :, None]).norm(dim=-1))
        assert th.allclose(distances[0], distances[1])

    def test_fewer_live_teammates_than_candidates(self):
        positions = th.rand(1, 10, 2)
        mask = th.zeros(1, 10, dtype=th.bool)
        mask[0, [1, 4, 7]] = True
        indices, valid = nearest_candidates(positions, 8, mask)
        assert indices.shape == (1, 10, 8)
        assert th.all(valid[0, [1, 4, 7]].sum(-1) == 2)
        assert th.all(valid[0, [1, 4, 7], :2]) and not valid[0, :, 2:].any()
        assert set(indices[0, 4, :2].tolist()) == {1, 7}
        single = nearest_candidates(th.rand(2, 1, 2), 8)
        assert single[0].shape == (2, 1, 0)


class TestBadArguments:
    def test_messages(self):
        adjacency = random_adjacency(2, 4, 4)
        with pytest.raises(ValueError, match=r"\(\.\.\., N, N\)"):
            heat_kernel(th.rand(2, 4, 3), 1.0)
        with pytest.raises(ValueError, match="non-negative"):
            normalized_laplacian(adjacency - 0.5)
        with pytest.raises(ValueError, match="floating point"):
            heat_kernel(th.ones(2, 4, 4, dtype=th.long), 1.0)
        with pytest.raises(ValueError, match="bool"):
            heat_kernel(adjacency, 1.0, th.ones(2, 4))
        with pytest.raises(ValueError, match="does not broadcast"):
            heat_kernel(adjacency, 1.0, th.ones(3, 4, dtype=th.bool))
        with pytest.raises(ValueError, match="non-negative"):
            heat_kernel(adjacency, -1.0)
        with pytest.raises(ValueError, match="series"):
            heat_kernel(adjacency, 1.0, method="pade")
        with pytest.raises(ValueError, match="does not broadcast"):
            heat_kernel(adjacency, th.ones(3, dtype=th.float64))
        for k in (0, -1, 1.5, True):
            with pytest.raises(ValueError, match="positive int"):
                top_k_neighbors(adjacency, k)
        with pytest.raises(ValueError, match=r"\(B, N, 2\)"):
            nearest_candidates(th.rand(4, 2), 3)
        with pytest.raises(ValueError, match="positive int"):
            nearest_candidates(th.rand(1, 4, 2), 0)
        with pytest.raises(ValueError, match="kdtree"):
            nearest_candidates(th.rand(1, 4, 2), 2, method="ball")
