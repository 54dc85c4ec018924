"""HRLPC's learning maths: the members' bootstrap targets, their summed QR-DQN loss, per-member gradient
clipping and one episode's TD error (as sb3-contrib keeps ``quantile_huber_loss`` apart from its algorithms).

Shapes: ``L`` learning members, ``B`` sampled transitions, ``N`` quantiles, ``A`` actions.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from sb3_contrib.common.utils import quantile_huber_loss
from stable_baselines3.common.type_aliases import ReplayBufferSamples

from sb3_hrlpc.common.masking import masked_argmax, masked_max
from sb3_hrlpc.hrlpc.policies import QuantileEnsemble


def target_quantiles(
    data: ReplayBufferSamples,
    target_net: QuantileEnsemble,
    rows: th.Tensor | None,
    bootstrap_masks: th.Tensor,
    gamma: float,
    chooser_net: QuantileEnsemble | None = None,
) -> th.Tensor:
    """Bootstrap targets ``(L, B, N)``: ``r + gamma^n (1 - done) Z_target^k(s', a*)`` for each learning member.

    ``a* = argmax`` over the actions ``bootstrap_masks`` allows of the mean quantile of the target net (of
    ``chooser_net``, the online net, for double-Q).

    :param data: the sampled transitions (``discounts`` of an n-step buffer used where present)
    :param target_net: the target ensemble
    :param rows: the ``L`` learning members' indices, ``None`` = all members
    :param bootstrap_masks: ``(L, B, A)`` bool: the actions each learning member may bootstrap over in ``s'``
    :param gamma: the discount factor (used when the buffer gives no ``discounts``)
    :param chooser_net: the net that chooses ``a*`` (double-Q); ``None`` = the target net
    """
    discounts: Any = data.discounts if data.discounts is not None else gamma
    b = data.observations.shape[0]
    with th.no_grad():
        next_quantiles = target_net(data.next_observations)
        if rows is not None:
            next_quantiles = next_quantiles[rows]
        chooser = next_quantiles
        if chooser_net is not None:
            chooser = chooser_net(data.next_observations)
            chooser = chooser if rows is None else chooser[rows]
        next_actions = masked_argmax(chooser.mean(dim=2), bootstrap_masks)  # (L, B)
        index = next_actions[:, :, None, None].expand(len(bootstrap_masks), b, next_quantiles.shape[2], 1)
        next_quantiles = next_quantiles.gather(dim=3, index=index).squeeze(3)  # (L, B, N)
        if isinstance(discounts, th.Tensor):
            discounts = discounts.view(1, b, 1)
        return data.rewards.view(1, b, 1) + (1 - data.dones.view(1, b, 1)) * discounts * next_quantiles


def member_losses(
    net: QuantileEnsemble, observations: th.Tensor, actions: th.Tensor, target: th.Tensor, rows: th.Tensor | None
) -> th.Tensor:
    """The sum over the learning members of each member's QR-DQN loss on one batch.

    :param net: the online ensemble
    :param observations: ``(B, obs_dim)`` sampled observations (as the network sees them)
    :param actions: ``(B, 1)`` the actions taken
    :param target: ``(L, B, N)`` the learning members' bootstrap targets
    :param rows: the ``L`` learning members' indices, ``None`` = all
    :return: sb3-contrib's ``quantile_huber_loss`` of ``Z^k(s, a)`` against the targets, summed over members
    """
    current = net(observations)
    if rows is not None:
        current = current.index_select(0, rows)
    n_learn, b, n_q = target.shape
    act_index = actions.long().view(1, b, 1, 1).expand(n_learn, b, n_q, 1)
    current = current.gather(dim=3, index=act_index).squeeze(3)  # (L, B, N)
    # sb3-contrib's loss on (B, L, N) means over members: times L gives the sum of per-member losses
    return quantile_huber_loss(current.transpose(0, 1), target.transpose(0, 1), sum_over_quantiles=True) * n_learn


_COMPILED_MEMBER_LOSSES: Any = None


def compiled_member_losses() -> Any:
    """``torch.compile(member_losses)``, created once per process: the network is an argument, so new models of
    the same architecture reuse the compiled graphs instead of compiling again."""
    global _COMPILED_MEMBER_LOSSES
    if _COMPILED_MEMBER_LOSSES is None:
        _COMPILED_MEMBER_LOSSES = th.compile(member_losses)
    return _COMPILED_MEMBER_LOSSES


def clip_grad_per_member(params: list[th.nn.Parameter], max_norm: float) -> None:
    """Scale each member's gradient (row ``k`` of every stacked parameter) to a norm of at most ``max_norm``."""
    params = [p for p in params if p.grad is not None]
    if not params:
        return
    sq = sum(p.grad.pow(2).flatten(1).sum(dim=1) for p in params)  # type: ignore[union-attr]
    scale = (max_norm / (sq.sqrt() + 1e-6)).clamp(max=1.0)  # type: ignore[union-attr]
    for p in params:
        p.grad.mul_(scale.view(-1, *([1] * (p.grad.ndim - 1))))  # type: ignore[union-attr]


def mean_abs_td_error(
    q: th.Tensor, next_q: th.Tensor, episode: dict[str, np.ndarray], next_masks: th.Tensor, gamma: float
) -> float:
    """``mean |r + gamma (1 - terminated) max_{a' allowed in s'} Q(s', a') - Q(s, a)|`` over one episode.

    :param q: ``(T, A)`` the member's mean-quantile Q-values of the episode's observations
    :param next_q: ``(T, A)`` the same of its next observations
    :param episode: arrays ``actions``, ``rewards``, ``terminated`` ``(T,)``
    :param next_masks: ``(T, A)`` bool: the actions the member allows in each next observation
    :param gamma: the discount factor
    """
    device = q.device
    actions = th.as_tensor(episode["actions"], device=device).long().view(-1, 1)
    q_sa = q.gather(1, actions).squeeze(1)
    next_v = masked_max(next_q, next_masks)
    rewards = th.as_tensor(episode["rewards"], device=device)
    not_done = 1.0 - th.as_tensor(episode["terminated"], device=device)
    return (rewards + gamma * not_done * next_v - q_sa).abs().mean().item()
