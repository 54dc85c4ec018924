"""HRLPC's learning maths: bootstrap masks and targets, the summed QR-DQN loss, the optimiser step, the TD error.

Shapes: ``L`` learning members, ``B`` sampled transitions, ``N`` quantiles, ``A`` actions.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch as th
from sb3_contrib.common.utils import quantile_huber_loss
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.type_aliases import ReplayBufferSamples

from sb3_hrlpc.common.masking import masked_argmax, masked_max
from sb3_hrlpc.constraints.base import PolicyConstraint
from sb3_hrlpc.hrlpc.policies import QuantileEnsemble


def bootstrap_masks(
    constraints: Sequence[PolicyConstraint], next_raw: np.ndarray, learners: np.ndarray, active: np.ndarray, mode: str
) -> np.ndarray:
    """``(L, B, A)`` bool: the actions each learning member ``k`` bootstraps over in each next observation ``s'``.

    :param constraints: ``C_k`` of every member
    :param next_raw: ``(B, obs_dim)`` raw next observations (VecNormalize undone)
    :param learners: the ``L`` learning members' indices
    :param active: the active members' indices
    :param mode: ``"constraint"``: ``C_k(s')``; ``"supported"``: ``C_k(s')`` and the union of the other active
        members' constraints, where that leaves an action (else ``C_k(s')``)
    """
    if mode == "constraint":
        return np.stack([constraints[k].mask(next_raw) for k in learners])
    every = {k: constraints[k].mask(next_raw) for k in np.union1d(active, learners)}
    rows = []
    for k in learners:
        own, others = every[k], [every[j] for j in active if j != k]
        if not others:
            rows.append(own)
            continue
        supported = own & np.logical_or.reduce(others)
        rows.append(np.where(supported.any(axis=1, keepdims=True), supported, own))
    return np.stack(rows)


def target_quantiles(
    data: ReplayBufferSamples,
    target_net: QuantileEnsemble,
    rows: th.Tensor | None,
    bootstrap_masks: th.Tensor,
    gamma: float,
    chooser_net: QuantileEnsemble | None = None,
) -> th.Tensor:
    """Bootstrap targets ``(L, B, N)``: ``r + gamma^n (1 - done) Z_target^k(s', a*)``, ``a*`` the masked argmax.

    :param data: the sampled transitions (an n-step buffer's ``discounts`` used where present)
    :param target_net: the target ensemble
    :param rows: the ``L`` learning members' indices, ``None`` = all members
    :param bootstrap_masks: ``(L, B, A)`` bool: the actions each learning member may bootstrap over in ``s'``
    :param gamma: the discount factor (without ``discounts``)
    :param chooser_net: the net whose mean quantiles choose ``a*`` (double-Q); ``None`` = the target net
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
    net: QuantileEnsemble,
    observations: th.Tensor,
    actions: th.Tensor,
    target: th.Tensor,
    rows: th.Tensor | None,
    conservative_weight: float = 0.0,
) -> th.Tensor:
    """The sum over the learning members of each one's QR-DQN ``quantile_huber_loss`` on one batch.

    :param net: the online ensemble
    :param observations: ``(B, obs_dim)`` sampled observations (as the network sees them)
    :param actions: ``(B, 1)`` the actions taken
    :param target: ``(L, B, N)`` the learning members' bootstrap targets
    :param rows: the ``L`` learning members' indices, ``None`` = all
    :param conservative_weight: ``w`` of CQL(H)'s ``w * (logsumexp_a Q^k(s, a) - Q^k(s, a_data))`` (0 = off)
    """
    current = net(observations)
    if rows is not None:
        current = current.index_select(0, rows)
    n_learn, b, n_q = target.shape
    act_index = actions.long().view(1, b, 1, 1).expand(n_learn, b, n_q, 1)
    taken = current.gather(dim=3, index=act_index).squeeze(3)  # (L, B, N)
    # (B, L, N): TQC's layout, L in place of n_critics, one target per member; the loss means over L, so times L
    loss = quantile_huber_loss(taken.transpose(0, 1), target.transpose(0, 1), sum_over_quantiles=True) * n_learn
    if conservative_weight > 0:
        q_all = current.mean(dim=2)  # (L, B, A)
        gap = th.logsumexp(q_all, dim=2) - taken.mean(dim=2)  # (L, B)
        loss = loss + conservative_weight * gap.mean(dim=1).sum()
    return loss


_COMPILED_MEMBER_LOSSES: Any = None


def compiled_member_losses() -> Any:
    """``torch.compile(member_losses)``, created once per process (new models reuse the compiled graphs)."""
    global _COMPILED_MEMBER_LOSSES
    if _COMPILED_MEMBER_LOSSES is None:
        _COMPILED_MEMBER_LOSSES = th.compile(member_losses)
    return _COMPILED_MEMBER_LOSSES


def optimizer_step(
    optimizer: th.optim.Optimizer,
    summed: th.Tensor,
    params: list[th.nn.Parameter],
    frozen: th.Tensor,
    max_grad_norm: float | None,
) -> th.Tensor:
    """One optimiser step on the summed loss; return the loss, detached.

    :param params: the ensemble's stacked parameters (row ``k`` = member ``k``)
    :param frozen: the non-learning members, whose rows of ``params`` are restored after the step
    :param max_grad_norm: :func:`clip_grad_per_member` first, unless ``None``
    """
    optimizer.zero_grad()
    summed.backward()
    if max_grad_norm is not None:
        clip_grad_per_member(params, max_grad_norm)
    saved = [p.data[frozen].clone() for p in params] if len(frozen) else []
    optimizer.step()
    for p, s in zip(params, saved, strict=False):
        p.data[frozen] = s
    return summed.detach()


def clip_grad_per_member(params: list[th.nn.Parameter], max_norm: float) -> None:
    """Scale each member's gradient (row ``k`` of every stacked parameter) to a norm of at most ``max_norm``."""
    params = [p for p in params if p.grad is not None]
    if not params:
        return
    sq = sum(p.grad.pow(2).flatten(1).sum(dim=1) for p in params)  # type: ignore[union-attr]
    scale = (max_norm / (sq.sqrt() + 1e-6)).clamp(max=1.0)  # type: ignore[union-attr]
    for p in params:
        p.grad.mul_(scale.view(-1, *([1] * (p.grad.ndim - 1))))  # type: ignore[union-attr]


def episode_td_error(
    net: QuantileEnsemble,
    k: int,
    episode: dict[str, np.ndarray],
    next_masks: np.ndarray,
    gamma: float,
    normalize_obs: Callable[[np.ndarray], np.ndarray] | None = None,
) -> tuple[float, float]:
    """``(mean |r + gamma (1 - terminated) max_{a' allowed} Q^k(s', a') - Q^k(s, a)|, mean |Q^k(s, a)|)`` of member
    ``k`` on one episode, from the online net's mean quantiles (in eval mode).

    :param episode: arrays ``obs``, ``next_obs`` (raw), ``actions``, ``rewards``, ``terminated`` (bool or 0/1)
    :param next_masks: ``(T, A)`` bool: the actions member ``k`` allows in each next observation
    :param normalize_obs: the network's input normalisation (VecNormalize), ``None`` = none
    """
    n, device = len(episode["obs"]), net.device
    net_in = np.concatenate([episode["obs"], episode["next_obs"]]).astype(np.float32)
    if normalize_obs is not None:
        net_in = normalize_obs(net_in)
    with th.no_grad():
        q = net.q_values(th.as_tensor(net_in, device=device))[k]
    q_sa = q[:n].gather(1, th.as_tensor(episode["actions"], device=device).long().view(-1, 1)).squeeze(1)
    next_v = masked_max(q[n:], th.as_tensor(next_masks, device=device))
    rewards = th.as_tensor(np.asarray(episode["rewards"], dtype=np.float32), device=device)
    not_done = 1.0 - th.as_tensor(np.asarray(episode["terminated"], dtype=np.float32), device=device)
    td = (rewards + gamma * not_done * next_v - q_sa).abs().mean().item()
    return td, q_sa.abs().mean().item()


def reward_scale(replay_buffer: ReplayBuffer | None) -> float:
    """``max r - min r`` over the one-step rewards in the replay buffer (1.0 while it is empty or they are equal)."""
    if replay_buffer is None or replay_buffer.size() == 0:
        return 1.0
    rewards = replay_buffer.rewards[: replay_buffer.size()]
    return float(rewards.max() - rewards.min()) or 1.0


def td_error_scale(kind: str, value_scale: float, replay_buffer: ReplayBuffer | None, return_scale: float) -> float:
    """What ``delta_tau^k`` is divided by, floored at 1e-8 (why the default: ``docs/results.md``).

    :param kind: ``"reward"`` (:func:`reward_scale`), ``"value"`` (``value_scale``) or ``"return"`` (``return_scale``)
    :param value_scale: the episode's mean ``|Q^k(s, a)|``
    :param replay_buffer: the shared replay buffer
    :param return_scale: the bandit's return scale ``high - low``
    """
    scale = reward_scale(replay_buffer) if kind == "reward" else value_scale if kind == "value" else return_scale
    return max(scale, 1e-8)


class LossMixin:
    """This module's functions as methods of HRLPC (its members, networks, buffer, bandit and settings)."""

    def bootstrap_masks(self, next_observations: th.Tensor, learners: np.ndarray) -> th.Tensor:
        """``(L, B, A)`` bool: :func:`~sb3_hrlpc.hrlpc.loss.bootstrap_masks` of the sampled next observations."""
        next_raw = self._raw(next_observations.cpu().numpy())
        active = np.flatnonzero(self.active_mask())
        masks = bootstrap_masks([m.constraint for m in self.members], next_raw, learners, active, self.bootstrap)
        return th.as_tensor(masks, device=self.device)

    def _target_quantiles(
        self, data: ReplayBufferSamples, learners: np.ndarray, masks: th.Tensor | None = None
    ) -> th.Tensor:
        """Bootstrap targets ``(L, B, N)`` (:func:`target_quantiles`; ``masks`` default to :meth:`bootstrap_masks`)."""
        if masks is None:
            masks = self.bootstrap_masks(data.next_observations, learners)
        rows = None if len(learners) == self.n_members else th.as_tensor(learners, device=self.device)
        chooser = self.quantile_net if self.double_q else None
        return target_quantiles(data, self.quantile_net_target, rows, masks, self.gamma, chooser)

    def _online_loss(
        self, observations: th.Tensor, actions: th.Tensor, target: th.Tensor, rows: th.Tensor | None
    ) -> th.Tensor:
        """The summed loss of the learning members on one batch (:func:`member_losses`), compiled while
        ``compile_loss``: a failed compile warns and turns it off for good (the eager loss gives the same values)."""
        args = (self.quantile_net, observations, actions, target, rows, self.conservative_weight)
        if self.compile_loss:
            try:
                return compiled_member_losses()(*args)
            except Exception as e:
                warnings.warn(f"torch.compile of the HRLPC loss failed ({e!r}); using the eager loss.")
                self.compile_loss = False
        return member_losses(*args)

    def episode_td_error(self, member: int | str, episode: dict[str, np.ndarray]) -> float:
        """``delta_tau^k`` of one episode: ``mean |r + gamma max_{a' in C_k(s')} Q^k(s', a') - Q^k(s, a)|`` / scale.

        :param member: the member ``k`` (index or name)
        :param episode: arrays ``obs``, ``next_obs`` (raw), ``actions``, ``rewards``, ``terminated``
        """
        return self._episode_td_error_terms(member, episode)[0]

    def reward_scale(self) -> float:
        """``max r - min r`` of the buffer's one-step rewards (1.0 while empty): ``td_error_scale="reward"``."""
        return reward_scale(self.replay_buffer)

    def _episode_td_error_terms(self, member: int | str, episode: dict[str, np.ndarray]) -> tuple[float, float, float]:
        """``(delta_tau^k, mean |delta|, mean |Q(s, a)|)`` of one episode (:func:`episode_td_error`)."""
        assert self.scheduler is not None
        k = self.member_index(member)
        normalize = None if self._vec_normalize_env is None else self._vec_normalize_env.normalize_obs
        self.policy.set_training_mode(False)  # after an update: BatchNorm must not learn from this forward pass
        # the paper's delta: over C_k(s') whatever ``bootstrap`` is, with the online net, one step
        next_masks = self.members[k].constraint.mask(episode["next_obs"])
        raw, value_scale = episode_td_error(self.quantile_net, k, episode, next_masks, self.gamma, normalize)
        scale = td_error_scale(self.td_error_scale, value_scale, self.replay_buffer, self.scheduler.scale)
        return float(raw / scale), raw, value_scale
