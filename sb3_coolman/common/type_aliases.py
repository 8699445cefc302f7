"""Typed batches exchanged between the grouped rollout buffer and CoolmanPPO."""

from typing import NamedTuple

import torch as th


class GroupedRolloutBufferSamples(NamedTuple):
    """
    One minibatch of whole (step, env copy) groups, as yielded by
    :meth:`sb3_coolman.common.buffers.GroupedRolloutBuffer.get`.

    Rows are in slot order inside each group and groups follow one another: row ``g * n_agents + a`` is agent ``a``
    of the ``g``-th group of the minibatch, so ``x.view(n_groups, n_agents, ...)`` recovers the groups.

    Shapes (``n_rows = n_groups * n_agents``):
        - observations: (n_rows, *obs_shape)
        - actions: (n_rows, action_dim)
        - old_values, old_log_prob, advantages, returns, alive_mask, old_online_values: (n_rows,)

    :param observations: each agent's own observation.
    :param actions: the action taken (float, as in SB3's ``RolloutBufferSamples``).
    :param old_values: the target critic's value at collection time, ``V_phi(o_t)``.
    :param old_log_prob: log-probability of the action under the policy that collected it.
    :param advantages: ``A^GAE`` computed with the target critic's values (eq. 21).
    :param returns: the critic's regression target ``A^GAE + V_phi(o_t)`` (eq. 20, see docs/DEVIATIONS.md).
    :param alive_mask: 1.0 where the slot holds a live agent (its observation is not all zeros), else 0.0.
        Dead slots are left out of both losses.
    :param old_online_values: the online critic's value at collection time (what ``clip_range_vf`` clips around;
        zeros unless the update computed them).
    """

    observations: th.Tensor
    actions: th.Tensor
    old_values: th.Tensor
    old_log_prob: th.Tensor
    advantages: th.Tensor
    returns: th.Tensor
    alive_mask: th.Tensor
    old_online_values: th.Tensor
