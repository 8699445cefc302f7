"""Tests of HeatDiffusedCritic: masks, equivariance, degenerate graphs, dense vs scalable path, locality, API."""

import copy
import math

import numpy as np
import pytest
import scipy.linalg
import torch as th
from torch.func import functional_call

from sb3_coolman.common.critic import HeatDiffusedCritic
from sb3_coolman.common.heat import nearest_candidates

FEATURES = 8


def make_critic(seed: int = 0, dtype: th.dtype = th.float64, **kwargs) -> HeatDiffusedCritic:
    th.manual_seed(seed)
    kwargs.setdefault("attention_dim", 4)
    kwargs.setdefault("message_dim", 6)
    kwargs.setdefault("hidden_dim", 5)
    return HeatDiffusedCritic(FEATURES, **kwargs).to(dtype)


def make_inputs(batch_size: int, n_agents: int, seed: int = 1, dtype: th.dtype = th.float64):
    generator = th.Generator().manual_seed(seed)
    embeddings = th.randn(batch_size, n_agents, FEATURES, generator=generator, dtype=dtype)
    # continuous positions: no ties in distance, so the candidate sets are unique
    positions = th.rand(batch_size, n_agents, 2, generator=generator, dtype=dtype) * n_agents**0.5
    return embeddings, positions


def degenerate_groups(n_agents: int = 6) -> dict:
    """(embeddings (1, N, F), mask or None) for the graphs whose Laplacians have repeated eigenvalues."""
    generator = th.Generator().manual_seed(2)
    one = th.randn(1, 1, FEATURES, generator=generator, dtype=th.float64)
    half = n_agents // 2
    pair = th.randn(1, 2, FEATURES, generator=generator, dtype=th.float64)
    mask_one = th.zeros(1, n_agents, dtype=th.bool)
    mask_one[0, 1] = True
    return {
        "identical": (one.expand(1, n_agents, FEATURES).clone(), None),
        "all zero": (th.zeros(1, n_agents, FEATURES, dtype=th.float64), None),
        "two identical groups": (pair.repeat_interleave(half, dim=1), None),
        "one live agent": (th.randn(1, n_agents, FEATURES, generator=generator, dtype=th.float64), mask_one),
        "no live agent": (
            th.randn(1, n_agents, FEATURES, generator=generator, dtype=th.float64),
            th.zeros(1, n_agents, dtype=th.bool),
        ),
    }


def two_clusters(n_agents: int = 6) -> th.Tensor:
    """Positions of two far-apart clusters, for the scalable path with n_candidates = half - 1."""
    half = n_agents // 2
    offsets = th.tensor([[0.0, 0.0]] * half + [[100.0, 0.0]] * half, dtype=th.float64)
    jitter = th.rand(n_agents, 2, generator=th.Generator().manual_seed(3), dtype=th.float64)
    return (offsets + jitter)[None]


def reference_values(critic: HeatDiffusedCritic, embeddings: th.Tensor, mask: th.Tensor) -> np.ndarray:
    """Eqs. 8-9, 6, 11, 23, 14-18 written out agent by agent and channel by channel in numpy (float64, scipy's expm)."""
    weights = {name: param.detach().numpy() for name, param in critic.named_parameters()}
    times = critic.diffusion_times.numpy()
    e, live = embeddings.numpy(), mask.numpy()
    n_groups, n_agents, _ = e.shape
    values = np.zeros((n_groups, n_agents))
    for b in range(n_groups):
        messages = []
        for m in range(critic.n_channels):
            logits = (e[b] @ weights["query_weight"][m]) @ (e[b] @ weights["key_weight"][m]).T
            logits = logits / critic.attention_temperature
            attention = np.zeros((n_agents, n_agents))
            for i in range(n_agents):
                candidates = [j for j in range(n_agents) if j != i and live[b, i] and live[b, j]]
                if candidates:
                    exp = np.exp(logits[i, candidates] - logits[i, candidates].max())
                    attention[i, candidates] = exp / exp.sum()
            symmetric = 0.5 * (attention + attention.T) * np.outer(live[b], live[b])
            degree = symmetric.sum(axis=1)
            inv_sqrt = np.where(degree > 0, 1.0 / np.sqrt(np.where(degree > 0, degree, 1.0)), 0.0)
            laplacian = np.diag((degree > 0).astype(float)) - inv_sqrt[:, None] * symmetric * inv_sqrt[None, :]
            kernel = scipy.linalg.expm(-times[m] * laplacian)
            kept = np.zeros_like(kernel)
            for i in np.flatnonzero(live[b]):
                neighbours = [j for j in range(n_agents) if j != i and live[b, j]]
                top = sorted(neighbours, key=lambda j: -kernel[i, j])[: critic.k_neighbors]
                kept[i, [i, *top]] = kernel[i, [i, *top]]
            messages.append(kept @ (e[b] @ weights["message_weight"][m]))  # g^m, (N, dq)
        hidden = np.maximum(np.concatenate(messages, axis=1) @ weights["aggregate.weight"].T + weights["aggregate.bias"], 0)
        value = np.concatenate([e[b], hidden], axis=1) @ weights["value_head.weight"].T + weights["value_head.bias"]
        values[b] = np.where(live[b], value[:, 0], 0.0)
    return values


class TestForward:
    def test_shapes_and_dead_values(self):
        critic = make_critic()
        embeddings, _ = make_inputs(4, 7)
        mask = th.rand(4, 7, generator=th.Generator().manual_seed(4)) > 0.3
        values = critic(embeddings, mask)
        assert values.shape == (4, 7) and values.dtype == th.float64
        assert th.all(values[~mask] == 0) and th.isfinite(values).all()
        assert th.all(values[mask] != 0)

    @pytest.mark.parametrize("max_dense_agents", [32, 0])
    def test_matches_the_equations_written_out(self, max_dense_agents):
        # both paths (the scalable one with every teammate a candidate) against a plain per-agent, per-channel loop
        critic = make_critic(k_neighbors=2, diffusion_time=(0.5, 1.0, 2.5), max_dense_agents=max_dense_agents,
                             n_candidates=5)
        embeddings, positions = make_inputs(3, 6)
        mask = th.rand(3, 6, generator=th.Generator().manual_seed(5)) > 0.3
        values = critic(embeddings, mask, positions)
        np.testing.assert_allclose(values.detach().numpy(), reference_values(critic, embeddings, mask), atol=1e-12)

    def test_dead_agents_neither_send_nor_receive(self):
        critic = make_critic(k_neighbors=3)
        embeddings, positions = make_inputs(2, 6)
        mask = th.tensor([[True, False, True, True, False, True]] * 2)
        changed = embeddings.clone()
        changed[:, [1, 4]] = th.randn(2, 2, FEATURES, dtype=th.float64) * 100
        for max_dense in (32, 0):  # dense path, then scalable path
            critic.max_dense_agents = max_dense
            base = critic(embeddings, mask, positions)
            assert th.equal(critic(changed, mask, positions), base)
            # the same group without the dead agents gives the same values
            live = th.tensor([0, 2, 3, 5])
            alone = critic(embeddings[:, live], None, positions[:, live])
            assert th.allclose(alone, base[:, live], atol=1e-12)
            embeddings_grad = embeddings.clone().requires_grad_(True)
            critic(embeddings_grad, mask, positions).sum().backward()
            assert th.all(embeddings_grad.grad[:, [1, 4]] == 0)

    @pytest.mark.parametrize("max_dense_agents", [32, 0])
    def test_permutation_equivariance(self, max_dense_agents):
        critic = make_critic(max_dense_agents=max_dense_agents, n_candidates=4)
        embeddings, positions = make_inputs(3, 9)
        mask = th.rand(3, 9, generator=th.Generator().manual_seed(5)) > 0.2
        permutation = th.randperm(9, generator=th.Generator().manual_seed(6))
        values = critic(embeddings, mask, positions)
        permuted = critic(embeddings[:, permutation], mask[:, permutation], positions[:, permutation])
        assert th.allclose(permuted, values[:, permutation], atol=1e-12)

    def test_channels_and_neighbours_matter(self):
        """The heat layer is used: other teammates change an agent's value, and K changes it."""
        critic = make_critic(k_neighbors=1)
        embeddings, _ = make_inputs(1, 5)
        values = critic(embeddings)
        changed = embeddings.clone()
        changed[0, 1:] += 1.0
        assert not th.allclose(critic(changed)[0, 0], values[0, 0])
        critic.k_neighbors = 4
        assert not th.allclose(critic(embeddings), values)

    def test_float32_and_single_agent(self):
        critic = make_critic(dtype=th.float32)
        embeddings, positions = make_inputs(2, 1, dtype=th.float32)
        values = critic(embeddings)
        assert values.dtype == th.float32 and th.isfinite(values).all()
        critic.max_dense_agents = 0
        assert th.allclose(critic(embeddings, None, positions), values)

    @pytest.mark.parametrize("max_dense_agents", [32, 0])
    def test_empty_batches(self, max_dense_agents):
        critic = make_critic(max_dense_agents=max_dense_agents)
        for batch_size, n_agents in ((0, 5), (2, 0)):
            embeddings, positions = make_inputs(batch_size, n_agents)
            assert critic(embeddings, None, positions).shape == (batch_size, n_agents)

    @pytest.mark.skipif(not th.cuda.is_available(), reason="needs CUDA")
    def test_cuda_matches_cpu(self):
        critic = make_critic(dtype=th.float32, n_candidates=3)
        embeddings, positions = make_inputs(2, 40, dtype=th.float32)
        mask = th.rand(2, 40, generator=th.Generator().manual_seed(7)) > 0.2
        for max_dense in (64, 32):
            critic.max_dense_agents = max_dense
            expected = critic(embeddings, mask, positions)
            on_gpu = critic.cuda()(embeddings.cuda(), mask.cuda(), positions.cuda())
            assert th.allclose(on_gpu.cpu(), expected, atol=1e-4)
            critic.cpu()


class TestGradients:
    @pytest.mark.parametrize("max_dense_agents", [32, 0])
    @pytest.mark.parametrize("case", list(degenerate_groups()))
    def test_finite_gradients_and_gradcheck_on_degenerate_graphs(self, case, max_dense_agents):
        # k >= live neighbours: top-K's selection is piecewise constant, ties would flip it under finite differences
        n_candidates = 2 if case == "two identical groups" else 8
        critic = make_critic(
            k_neighbors=5,
            max_dense_agents=max_dense_agents,
            n_candidates=n_candidates,
            n_channels=2,
            attention_dim=2,
            message_dim=3,
            hidden_dim=3,
        )
        embeddings, mask = degenerate_groups()[case]
        positions = two_clusters() if case == "two identical groups" else make_inputs(1, 6)[1]
        if max_dense_agents == 0 and case == "two identical groups":
            # the two clusters are disconnected: each agent's candidates are its own cluster
            candidates, _ = nearest_candidates(positions, n_candidates)
            assert th.all((candidates < 3) == (th.arange(6) < 3)[None, :, None])
        parameters = dict(critic.named_parameters())
        names = list(parameters)

        def values(embeddings, *parameter_values):
            return functional_call(critic, dict(zip(names, parameter_values)), (embeddings, mask, positions))

        inputs = (
            embeddings.clone().requires_grad_(True),
            *(p.detach().clone().requires_grad_(True) for p in parameters.values()),
        )
        values(*inputs).sum().backward()
        assert all(th.isfinite(x.grad).all() for x in inputs)
        if case != "no live agent":
            assert inputs[0].grad.abs().sum() > 0
            assert (
                parameters["log_diffusion_time"] is not None and inputs[names.index("log_diffusion_time") + 1].grad is not None
            )
        # fast mode: checks random directions of the full Jacobian (every parameter and the embeddings)
        assert th.autograd.gradcheck(values, inputs, fast_mode=True)

    def test_learned_diffusion_time_gets_a_gradient(self):
        critic = make_critic()
        embeddings, _ = make_inputs(2, 5)
        critic(embeddings).square().sum().backward()
        assert th.isfinite(critic.log_diffusion_time.grad).all() and th.all(critic.log_diffusion_time.grad != 0)
        fixed = make_critic(learn_diffusion_time=False, diffusion_time=(0.5, 1.0, 2.0))
        assert "log_diffusion_time" not in dict(fixed.named_parameters())
        assert "log_diffusion_time" in fixed.state_dict()
        assert th.allclose(fixed.diffusion_times, th.tensor([0.5, 1.0, 2.0], dtype=th.float64))


class TestScalablePath:
    @pytest.mark.parametrize("k_neighbors", [1, 2, 7])
    def test_equals_dense_path_with_all_candidates(self, k_neighbors):
        dense = make_critic(k_neighbors=k_neighbors, max_dense_agents=32)
        scalable = make_critic(k_neighbors=k_neighbors, max_dense_agents=0, n_candidates=7)
        scalable.load_state_dict(dense.state_dict())
        embeddings, positions = make_inputs(3, 8)
        mask = th.rand(3, 8, generator=th.Generator().manual_seed(8)) > 0.25
        embeddings_dense = embeddings.clone().requires_grad_(True)
        embeddings_scalable = embeddings.clone().requires_grad_(True)
        values_dense = dense(embeddings_dense, mask, positions)
        values_scalable = scalable(embeddings_scalable, mask, positions)
        assert th.allclose(values_dense, values_scalable, atol=1e-12)
        assert math.isclose(dense.last_attention_entropy, scalable.last_attention_entropy, rel_tol=1e-12)
        values_dense.square().sum().backward()
        values_scalable.square().sum().backward()
        assert th.allclose(embeddings_dense.grad, embeddings_scalable.grad, atol=1e-12)
        for (name, p_dense), p_scalable in zip(dense.named_parameters(), scalable.parameters()):
            assert th.allclose(p_dense.grad, p_scalable.grad, atol=1e-12), name

    def test_selected_automatically_above_max_dense_agents(self):
        critic = make_critic(max_dense_agents=5, n_candidates=2)
        embeddings, positions = make_inputs(1, 6)
        with pytest.raises(ValueError, match="pass positions"):
            critic(embeddings)
        critic(embeddings, None, positions)
        critic.max_dense_agents = 6
        critic(embeddings)  # dense again, positions not needed

    def test_locality(self):
        """An agent's value never depends on agents outside its candidates (nor on its candidates' candidates)."""
        critic = make_critic(max_dense_agents=0, n_candidates=3, k_neighbors=2)
        embeddings, positions = make_inputs(1, 30, seed=9)
        mask = th.ones(1, 30, dtype=th.bool)
        mask[0, 5] = False
        candidates, valid = nearest_candidates(positions, 3, mask)
        values = critic(embeddings, mask, positions)
        for outsider in (0, 11, 29):
            changed = embeddings.clone()
            changed[0, outsider] += 10.0
            new_values = critic(changed, mask, positions)
            depends = (candidates[0] == outsider).any(-1) & valid[0].any(-1)
            depends[outsider] = True
            assert th.equal(new_values[0, ~depends], values[0, ~depends])
            assert not th.allclose(new_values[0, depends], values[0, depends])

    def test_ties_on_a_grid_stay_finite(self):
        critic = make_critic(max_dense_agents=0, n_candidates=4)
        grid = th.stack(th.meshgrid(th.arange(5.0), th.arange(5.0), indexing="ij"), -1).reshape(1, 25, 2).double()
        embeddings = th.zeros(1, 25, FEATURES, dtype=th.float64, requires_grad=True)
        critic(embeddings, None, grid).sum().backward()
        assert th.isfinite(embeddings.grad).all()


class TestApi:
    def test_attention_entropy(self):
        critic = make_critic()
        assert critic.last_attention_entropy is None
        embeddings = th.ones(2, 5, FEATURES, dtype=th.float64)  # identical agents: uniform attention
        critic(embeddings)
        assert math.isclose(critic.last_attention_entropy, math.log(4), rel_tol=1e-12)
        mask = th.tensor([[True, True, False, False, False], [True] * 5])
        critic(embeddings, mask)
        # rows: 2 with one candidate (entropy 0), 5 with four candidates (log 4), over live agents
        assert math.isclose(critic.last_attention_entropy, 5 * math.log(4) / 7, rel_tol=1e-12)
        critic(embeddings, th.zeros(2, 5, dtype=th.bool))
        assert critic.last_attention_entropy == 0.0
        assert isinstance(critic.last_attention_entropy, float)

    def test_diffusion_times_and_reset(self):
        critic = make_critic(diffusion_time=0.5)
        assert th.allclose(critic.diffusion_times, th.full((3,), 0.5, dtype=th.float64))
        assert not critic.diffusion_times.requires_grad
        before = copy.deepcopy(critic.state_dict())
        with th.no_grad():
            critic.log_diffusion_time.add_(1.0)
            critic.query_weight.mul_(3.0)
        assert th.allclose(critic.diffusion_times, th.full((3,), 0.5 * math.e, dtype=th.float64))
        critic.reset_parameters()
        assert th.allclose(critic.diffusion_times, th.full((3,), 0.5, dtype=th.float64))
        assert not th.equal(critic.query_weight, before["query_weight"])  # fresh random weights
        assert critic.last_attention_entropy is None

    def test_folding_w_q_into_w_p_is_exact(self):
        critic = make_critic()
        pooled = th.randn(12, 3, FEATURES, dtype=th.float64)  # (rows, M, F)
        folded = critic._hidden_pre_activation(pooled, fold_messages=True)
        assert th.allclose(folded, critic._hidden_pre_activation(pooled, fold_messages=False), atol=1e-12)
        # the paper's form: W_p applied to the channels' messages concatenated (eq. 16)
        concatenated = th.cat([pooled[:, m] @ critic.message_weight[m] for m in range(3)], dim=-1)
        assert th.allclose(folded, critic.aggregate(concatenated), atol=1e-12)

    def test_deepcopy_and_state_dict(self):
        critic = make_critic()
        embeddings, _ = make_inputs(2, 4)
        values = critic(embeddings)
        target = copy.deepcopy(critic)
        assert th.equal(target(embeddings), values)
        other = make_critic(seed=5)
        other.load_state_dict(critic.state_dict())
        assert th.equal(other(embeddings), values)

    def test_bad_constructor_arguments(self):
        for kwargs, match in [
            (dict(features_dim=0), "features_dim"),
            (dict(n_channels=0), "n_channels"),
            (dict(k_neighbors=0), "positive int"),
            (dict(k_neighbors=2.0), "positive int"),
            (dict(k_neighbors=True), "positive int"),
            (dict(diffusion_time=0.0), "diffusion_time"),
            (dict(diffusion_time=-1.0), "diffusion_time"),
            (dict(diffusion_time=(1.0, 2.0)), "one per"),
            (dict(n_candidates=0), "n_candidates"),
            (dict(max_dense_agents=-1), "max_dense_agents"),
            (dict(attention_temperature=0.0), "attention_temperature"),
            (dict(diffusion_time=None), "diffusion_time"),
            (dict(message_dim=0), "message_dim"),
            (dict(hidden_dim=-2), "hidden_dim"),
        ]:
            arguments = dict(features_dim=FEATURES, **kwargs) if "features_dim" not in kwargs else kwargs
            with pytest.raises(ValueError, match=match):
                HeatDiffusedCritic(**arguments)
        critic = make_critic()
        with pytest.raises(ValueError, match="positive int"):
            critic.k_neighbors = 0
        assert critic.k_neighbors == 2
        # numpy scalars, as configs and samplers produce them, are accepted and stored as Python numbers
        numpy_critic = HeatDiffusedCritic(
            np.int64(FEATURES), n_channels=np.int32(2), k_neighbors=np.int64(3), diffusion_time=np.float32(0.5)
        )
        assert type(numpy_critic.k_neighbors) is int and numpy_critic.k_neighbors == 3
        assert th.allclose(numpy_critic.diffusion_times, th.full((2,), 0.5))

    def test_bad_forward_arguments(self):
        critic = make_critic(max_dense_agents=3)
        embeddings, positions = make_inputs(2, 4)
        with pytest.raises(ValueError, match=r"\(B, N, 8\)"):
            critic(embeddings.view(8, FEATURES))
        with pytest.raises(ValueError, match=r"\(B, N, 8\)"):
            critic(embeddings[..., :5])
        with pytest.raises(ValueError, match="bool"):
            critic(embeddings, th.ones(2, 4), positions)
        with pytest.raises(ValueError, match=r"\(2, 4\)"):
            critic(embeddings, th.ones(2, 3, dtype=th.bool), positions)
        with pytest.raises(ValueError, match="positions"):
            critic(embeddings, None, positions[:, :3])
        with pytest.raises(ValueError, match="max_dense_agents"):
            critic(embeddings)


def test_learned_diffusion_time_that_drifts_past_the_series_limit_is_capped_not_fatal():
    from sb3_coolman.common.heat import MAX_SERIES_TIME

    critic = HeatDiffusedCritic(features_dim=6, n_channels=2, k_neighbors=2)
    with th.no_grad():
        critic.log_diffusion_time.fill_(10.0)  # t = e^10 = 22026, far beyond the series' limit
    embeddings = th.randn(3, 5, 6, requires_grad=True)
    values = critic(embeddings)
    values.sum().backward()
    assert th.isfinite(values).all() and th.isfinite(embeddings.grad).all()
    assert th.allclose(critic.diffusion_times, th.full((2,), MAX_SERIES_TIME, dtype=th.float32))


def test_initial_diffusion_time_beyond_the_series_limit_is_refused():
    with pytest.raises(ValueError, match="at most 700"):
        HeatDiffusedCritic(features_dim=6, diffusion_time=1000.0)
