"""CoolmanPPO's update rules: the online-critic value clip, K on both critics, per-network clipping, the actor-only KL
stop, and mixed precision (values and log-probabilities against float32, save/load across precisions)."""

import copy

import numpy as np
import pytest
import torch as th

from sb3_coolman.common.precision import cpu_has_native_bf16, fast_adam_kwargs, resolve_precision
from sb3_coolman.coolman import CoolmanPPO
from sb3_coolman.envs import make_battle_vec_env
from sb3_coolman.envs.cooperative import TeammateBitsVecEnv

TOY = dict(n_steps=16, batch_size=24, n_epochs=2, learning_rate=1e-3, seed=0, device="cpu")


def toy_env(seed: int = 0) -> TeammateBitsVecEnv:
    return TeammateBitsVecEnv(n_envs=4, n_agents=3, seed=seed)


def battle(seed: int = 0):
    return make_battle_vec_env(n_envs=1, seed=seed, n_agents=4, n_opponents=4, map_size=10, max_cycles=16)


def collect(model: CoolmanPPO) -> None:
    """One rollout into the model's buffer, as learn() does before train()."""
    _, callback = model._setup_learn(10_000, None)
    model.collect_rollouts(model.env, callback, model.rollout_buffer, n_rollout_steps=model.n_steps)


def critic_parameters(model: CoolmanPPO) -> list[th.Tensor]:
    return [param.detach().clone() for param in model.policy.critic_parameters()]


def actor_parameters(model: CoolmanPPO) -> list[th.Tensor]:
    return [param.detach().clone() for param in model.policy.actor_parameters()]


def changed(before: list[th.Tensor], after: list[th.Tensor]) -> bool:
    return any(not th.equal(first, second) for first, second in zip(before, after))


# -- clip_range_vf ------------------------------------------------------------------------------------------------------
def test_value_clip_is_around_the_online_critic_so_a_lagging_target_does_not_zero_the_gradient():
    model = CoolmanPPO("MlpPolicy", toy_env(), clip_range_vf=0.01, tau=0.01, **{**TOY, "n_epochs": 1})
    collect(model)
    # a target critic far from the online one: its old_values differ by much more than the clip range
    with th.no_grad():
        model.policy.target_critic.head.value_head.bias.add_(100.0)
    model.rollout_buffer.values += 100.0
    model.rollout_buffer.returns += 100.0
    model._store_online_values()
    buffer = model.rollout_buffer
    # the stored values are the online critic's, group by group
    observations = th.as_tensor(buffer.observations[3])
    expected = model.policy.predict_online_values(observations).detach().numpy().reshape(-1)
    np.testing.assert_allclose(buffer.online_values[3], expected, rtol=1e-5, atol=1e-6)
    before = critic_parameters(model)
    # train() recomputes the online values itself; the value loss has a gradient although |V - V_phi| >> 0.01
    model.ent_coef = 0.0
    model.train()
    assert changed(before, critic_parameters(model))
    assert model.logger.name_to_value["train/value_loss"] > 0


def test_value_clip_limits_the_online_values_around_their_collection_values():
    model = CoolmanPPO("MlpPolicy", toy_env(), clip_range_vf=0.05, **TOY)
    collect(model)
    model._store_online_values()
    for batch in model.rollout_buffer.get(model.batch_size):
        moved = batch.old_online_values + 1.0
        loss = model._value_loss(moved, batch, batch.alive_mask > 0.5, 0.05)
        clipped = batch.old_online_values + 0.05
        assert loss.item() == pytest.approx(((batch.returns - clipped) ** 2)[batch.alive_mask > 0.5].mean().item(), rel=1e-5)
        break


# -- K --------------------------------------------------------------------------------------------------------------
def test_k_set_on_the_policy_reaches_both_critics_and_survives_save_load(tmp_path):
    model = CoolmanPPO("MlpPolicy", toy_env(), policy_kwargs=dict(k_neighbors=1), **TOY)
    model.policy.k_neighbors = 2
    assert model.policy.critic.head.k_neighbors == 2
    assert model.policy.target_critic.head.k_neighbors == 2
    path = tmp_path / "k.zip"
    model.save(path)
    loaded = CoolmanPPO.load(path, env=toy_env(), device="cpu")
    assert loaded.policy.k_neighbors == 2
    assert loaded.policy.target_critic.head.k_neighbors == 2
    assert loaded.policy._get_constructor_parameters()["k_neighbors"] == 2
    with pytest.raises(ValueError, match="positive int"):
        model.policy.k_neighbors = 0


# -- gradient clipping ----------------------------------------------------------------------------------------------
def test_actor_and_critic_gradients_are_clipped_separately():
    model = CoolmanPPO("MlpPolicy", toy_env(), **TOY)
    policy = model.policy
    actor, critic = policy.actor_parameters(), policy.critic_parameters()
    assert actor and critic and not ({id(p) for p in actor} & {id(p) for p in critic})
    # a tiny actor gradient and a huge critic gradient
    for param in actor:
        param.grad = th.full_like(param, 1e-4)
    for param in critic:
        param.grad = th.full_like(param, 1e3)
    actor_norm_before = th.norm(th.stack([p.grad.norm() for p in actor])).item()
    policy.clip_gradients(0.5)
    actor_norm = th.norm(th.stack([p.grad.norm() for p in actor])).item()
    critic_norm = th.norm(th.stack([p.grad.norm() for p in critic])).item()
    # one global clip would have shrunk the actor's gradient to almost nothing
    assert actor_norm == pytest.approx(actor_norm_before, rel=1e-6)
    assert critic_norm == pytest.approx(0.5, rel=1e-4)


def test_parameter_groups_are_the_optimizer_s_and_follow_copies():
    model = CoolmanPPO("MlpPolicy", toy_env(), **TOY)
    policy = model.policy
    optimized = [param for group in policy.optimizer.param_groups for param in group["params"]]
    actor, critic = policy.actor_parameters(), policy.critic_parameters()
    # the optimizer trains exactly the actor and the critic, each parameter once; the target critic is not trained
    assert sorted(map(id, actor + critic)) == sorted(map(id, optimized))
    target_ids = {id(param) for param in policy.target_critic.parameters()}
    assert target_ids and not target_ids & set(map(id, optimized))
    # the cached lists stay the module's own parameters after a state_dict load and in a deep copy
    policy.load_state_dict(copy.deepcopy(policy.state_dict()))
    assert [id(p) for p in policy.critic_parameters()] == [id(p) for p in policy.critic.parameters()]
    duplicate = copy.deepcopy(policy)
    assert [id(p) for p in duplicate.critic_parameters()] == [id(p) for p in duplicate.critic.parameters()]
    assert not set(map(id, duplicate.actor_parameters())) & set(map(id, actor))
    # the target update of the copy moves the copy's target towards the copy's critic, not the original's
    with th.no_grad():
        for param in duplicate.critic.parameters():
            param.add_(1.0)
    before = [param.clone() for param in policy.target_critic.parameters()]
    duplicate.update_target_critic(1.0)
    assert all(th.equal(a, b) for a, b in zip(duplicate.target_critic.parameters(), duplicate.critic.parameters()))
    assert all(th.equal(a, b) for a, b in zip(policy.target_critic.parameters(), before))


# -- target_kl ------------------------------------------------------------------------------------------------------
def test_target_kl_stops_the_actor_but_the_critic_finishes_its_epochs():
    model = CoolmanPPO("MlpPolicy", toy_env(), target_kl=1e-12, learning_rate=1e-2, n_epochs=3,
                       **{key: value for key, value in TOY.items() if key not in ("n_epochs", "learning_rate")})
    collect(model)
    actor_before, critic_before = actor_parameters(model), critic_parameters(model)
    steps_before = model._n_gradient_steps
    actor_after_each_step, evaluate_calls = [], []
    gradient_step, evaluate_actions = model._gradient_step, model.policy.evaluate_actions

    def recording_step(loss):
        gradient_step(loss)
        actor_after_each_step.append(actor_parameters(model))

    def recording_evaluate(*args):
        evaluate_calls.append(1)
        return evaluate_actions(*args)

    model._gradient_step = recording_step
    model.policy.evaluate_actions = recording_evaluate
    model.train()
    # the first minibatch has ratio 1 (KL 0) and steps the actor; the second exceeds the limit and stops it
    assert len(evaluate_calls) == 2
    assert changed(actor_before, actor_after_each_step[0])
    assert all(not changed(actor_after_each_step[0], later) for later in actor_after_each_step[1:])
    # the critic goes on for every minibatch of every epoch
    assert changed(critic_before, critic_parameters(model))
    minibatches_per_epoch = model.n_steps * model.env.num_envs // model.batch_size
    assert model._n_gradient_steps - steps_before == 3 * minibatches_per_epoch
    assert model.logger.name_to_value["train/actor_stopped_by_kl"] == 1.0


# -- precision --------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("flags, support", [("fpu avx2 amx_bf16 avx512_bf16", "amx"), ("avx2 avx512_bf16", "avx512_bf16"),
                                            ("fma avx avx2", "none")])
def test_cpu_bf16_support_reads_the_cpu_flags(monkeypatch, flags, support):
    import io

    from sb3_coolman.common import precision

    cpuinfo = f"processor\t: 0\nmodel name\t: Some CPU\nflags\t\t: {flags}\n"
    monkeypatch.setattr(precision, "open", lambda *args, **kwargs: io.StringIO(cpuinfo), raising=False)
    precision._cpuinfo_lines.cache_clear()
    try:
        assert precision.cpu_bf16_support() == support
        assert precision.cpu_has_native_bf16() is (support != "none")
        summary = precision.machine_summary()
        assert summary["cpu"] == "Some CPU" and summary["auto_precision_cpu"] == ("fp32" if support == "none" else "bf16")
    finally:
        monkeypatch.undo()
        precision._cpuinfo_lines.cache_clear()


def test_resolve_precision():
    assert resolve_precision("fp32", "cpu") is None
    assert resolve_precision("bf16", "cpu") is th.bfloat16
    assert resolve_precision("auto", "cpu") is (th.bfloat16 if cpu_has_native_bf16() else None)
    with pytest.raises(ValueError, match="CUDA"):
        resolve_precision("fp16", "cpu")
    with pytest.raises(ValueError, match="precision"):
        resolve_precision("half", "cpu")
    with pytest.raises(ValueError, match="precision"):
        CoolmanPPO("MlpPolicy", toy_env(), precision="fp8", **TOY)
    assert set(fast_adam_kwargs("cpu")) & {"fused", "foreach"}


def test_fast_path_matches_float32_on_fixed_weights():
    """bf16 autocast of the encoders: values within 0.05 and log-probabilities within 0.05 nats of float32 (bf16 has
    8 significant bits; the heads, the heat kernel and the softmax stay float32)."""
    env = battle()
    model = CoolmanPPO("CnnPolicy", env, n_steps=8, batch_size=16, precision="fp32", seed=0, device="cpu")
    observations = th.as_tensor(np.stack([env.reset() for _ in range(2)]).reshape(-1, *env.observation_space.shape))
    actions = th.arange(len(observations)) % 21
    with th.no_grad():
        values32, log_prob32, _ = model.policy.evaluate_actions(observations, actions)
        target32 = model.policy.predict_values(observations)
        model.policy.set_precision(th.bfloat16)
        values16, log_prob16, _ = model.policy.evaluate_actions(observations, actions)
        target16 = model.policy.predict_values(observations)
        distribution16 = model.policy.get_distribution(observations)
        distribution32 = CoolmanPPO("CnnPolicy", env, n_steps=8, batch_size=16, precision="fp32", seed=0,
                                    device="cpu").policy.get_distribution(observations)
    assert values16.dtype == th.float32 and log_prob16.dtype == th.float32
    assert th.allclose(values16, values32, atol=0.05), (values16 - values32).abs().max()
    assert th.allclose(target16, target32, atol=0.05)
    assert th.allclose(log_prob16, log_prob32, atol=0.05), (log_prob16 - log_prob32).abs().max()
    # deployment (predict, get_distribution) is float32 whatever the training precision
    assert th.equal(distribution16.log_prob(actions), distribution32.log_prob(actions))
    # not trivially equal: autocast did run
    assert not th.equal(values16, values32)


def test_a_model_trained_in_bf16_loads_in_fp32_and_back(tmp_path):
    env = battle()
    model = CoolmanPPO("CnnPolicy", env, n_steps=8, batch_size=16, n_epochs=1, precision="bf16", seed=0, device="cpu")
    model.learn(2 * 8 * env.num_envs)
    assert all(param.dtype == th.float32 for param in model.policy.parameters())
    path = tmp_path / "bf16.zip"
    model.save(path)
    as_fp32 = CoolmanPPO.load(path, env=battle(), precision="fp32", device="cpu")
    assert as_fp32.policy.encoder_dtype is None and as_fp32.precision == "fp32"
    again = CoolmanPPO.load(path, env=battle(), device="cpu")
    assert again.precision == "bf16" and again.policy.encoder_dtype is th.bfloat16
    observations = battle().reset()
    actions_fp32, _ = as_fp32.predict(observations, deterministic=True)
    assert actions_fp32.shape == (env.num_envs,)
    as_fp32.learn(8 * env.num_envs, reset_num_timesteps=False)


@pytest.mark.skipif(not th.cuda.is_available(), reason="needs a CUDA GPU")
@pytest.mark.parametrize("precision", ["auto", "fp16", "fp32"])
def test_fast_path_trains_on_cuda(tmp_path, precision):
    from sb3_coolman.baselines import DGN

    env = battle()
    model = CoolmanPPO("CnnPolicy", env, n_steps=8, batch_size=16, n_epochs=1, precision=precision, seed=0, device="cuda")
    model.learn(2 * 8 * env.num_envs)
    assert model.policy.encoder_dtype == resolve_precision(precision, "cuda")
    assert (model._grad_scaler is not None) == (model.policy.encoder_dtype == th.float16)
    model.save(tmp_path / "cuda.zip")
    on_cpu = CoolmanPPO.load(tmp_path / "cuda.zip", env=battle(), device="cpu", precision="fp32")
    on_cpu.learn(8 * env.num_envs, reset_num_timesteps=False)
    if precision != "fp16":
        dgn = DGN("CnnPolicy", battle(), learning_starts=0, buffer_size=500, batch_size=4, precision=precision, seed=0,
                  device="cuda")
        dgn.learn(12 * env.num_envs)
