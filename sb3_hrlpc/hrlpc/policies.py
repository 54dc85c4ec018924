"""The HRLPC member ensemble: K quantile networks computed as one batched network with stacked weights."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, FlattenExtractor
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from torch import nn

from sb3_hrlpc.common.masking import masked_argmax_np, sample_allowed


class EnsembleLinear(nn.Module):
    """``K`` independent linear layers as one weight ``(K, in, out)`` and bias ``(K, 1, out)`` (``nn.Linear``'s init).

    :param n_members: ``K``
    :param in_features: input size
    :param out_features: output size
    """

    def __init__(self, n_members: int, in_features: int, out_features: int) -> None:
        super().__init__()
        self.n_members, self.in_features, self.out_features = n_members, in_features, out_features
        bound = 1.0 / math.sqrt(in_features) if in_features > 0 else 0.0
        self.weight = nn.Parameter(th.empty(n_members, in_features, out_features).uniform_(-bound, bound))
        self.bias = nn.Parameter(th.empty(n_members, 1, out_features).uniform_(-bound, bound))

    def forward(self, x: th.Tensor, members: th.Tensor | None = None) -> th.Tensor:
        """``(B, in)`` (shared) or ``(M, B, in)`` -> ``(M, B, out)`` for the ``members`` indices (default: all)."""
        weight, bias = self.weight, self.bias
        if members is not None:
            weight, bias = weight.index_select(0, members), bias.index_select(0, members)
        if x.ndim == 2:  # shared input: (B, in) @ (M, in, out) broadcasts to (M, B, out)
            return th.matmul(x, weight) + bias
        return th.baddbmm(bias, x, weight)

    def extra_repr(self) -> str:
        return f"n_members={self.n_members}, in_features={self.in_features}, out_features={self.out_features}"


class QuantileEnsemble(BasePolicy):
    """``K`` QR-DQN quantile networks evaluated together: ``obs (B, ...) -> quantiles (K, B, N, A)``.

    The features extractor is shared; every layer after it is an :class:`EnsembleLinear` (independent weights).

    :param observation_space: observation space
    :param action_space: ``Discrete(A)`` action space
    :param features_extractor: the (shared) features extractor
    :param features_dim: its output size
    :param n_members: ``K``, one member per constraint
    :param n_quantiles: ``N``, quantiles per action
    :param net_arch: hidden layer sizes of each member (default ``[128, 128]``, the paper's)
    :param activation_fn: activation between layers
    :param dueling: per-member dueling heads, ``Z(s, a) = V(s) + A(s, a) - mean_a A(s, a)`` per quantile
    :param normalize_images: whether to divide image observations by 255
    """

    action_space: spaces.Discrete

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Discrete,
        features_extractor: BaseFeaturesExtractor,
        features_dim: int,
        n_members: int = 1,
        n_quantiles: int = 25,
        net_arch: list[int] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        dueling: bool = False,
        normalize_images: bool = True,
    ) -> None:
        extractor = dict(features_extractor=features_extractor, normalize_images=normalize_images)
        super().__init__(observation_space, action_space, **extractor)
        self.net_arch = [128, 128] if net_arch is None else list(net_arch)
        self.activation_fn = activation_fn
        self.features_dim = features_dim
        self.n_members = int(n_members)
        self.n_quantiles = int(n_quantiles)
        self.dueling = bool(dueling)
        self.n_actions = int(action_space.n)
        sizes = [features_dim, *self.net_arch]
        self.hidden = nn.ModuleList(
            EnsembleLinear(self.n_members, i, o) for i, o in zip(sizes[:-1], sizes[1:], strict=False)
        )
        self.activation = activation_fn()
        last = sizes[-1]
        self.head = EnsembleLinear(self.n_members, last, self.n_actions * self.n_quantiles)
        self.value_head = EnsembleLinear(self.n_members, last, self.n_quantiles) if self.dueling else None

    def forward(self, obs: PyTorchObs, members: th.Tensor | None = None) -> th.Tensor:
        """Quantiles ``(K, B, N, A)`` of all members, or ``(M, B, N, A)`` of the ``members`` indices."""
        x = self.extract_features(obs, self.features_extractor)
        for layer in self.hidden:
            x = self.activation(layer(x, members))
        if x.ndim == 2:  # no hidden layer: broadcast the shared features to every member
            n = self.n_members if members is None else len(members)
            x = x.unsqueeze(0).expand(n, *x.shape)
        k, b = x.shape[0], x.shape[1]
        quantiles = self.head(x, members).view(k, b, self.n_quantiles, self.n_actions)
        if self.value_head is not None:
            value = self.value_head(x, members).view(k, b, self.n_quantiles, 1)
            quantiles = value + quantiles - quantiles.mean(dim=-1, keepdim=True)
        return quantiles

    def q_values(self, obs: PyTorchObs, members: th.Tensor | None = None) -> th.Tensor:
        """Mean over quantiles: ``(K, B, n_actions)`` (``(M, B, n_actions)`` for ``M`` given members)."""
        return self(obs, members).mean(dim=2)

    def _predict(self, observation: PyTorchObs, deterministic: bool = True) -> th.Tensor:
        # SB3's BasePolicy.predict: member 0's greedy unmasked action (HRLPC.predict handles members and masks)
        return self.q_values(observation)[0].argmax(dim=1).reshape(-1)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(net_arch=self.net_arch, features_dim=self.features_dim, n_members=self.n_members)
        data.update(n_quantiles=self.n_quantiles, activation_fn=self.activation_fn, dueling=self.dueling)
        data.update(features_extractor=self.features_extractor)
        return data


class HRLPCPolicy(BasePolicy):
    """Online and target :class:`QuantileEnsemble` of HRLPC's members, with one (element-wise) optimizer.

    ``n_members``, ``n_quantiles``, ``net_arch``, ``activation_fn``, ``dueling`` and ``normalize_images`` are passed to
    the ensembles; the other parameters are SB3's ``BasePolicy``'s (``lr_schedule``, the features extractor shared
    by the members, the optimizer, default Adam).
    """

    quantile_net: QuantileEnsemble
    quantile_net_target: QuantileEnsemble

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Discrete,
        lr_schedule: Schedule,
        n_members: int = 1,
        n_quantiles: int = 25,
        net_arch: list[int] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        dueling: bool = False,
        features_extractor_class: type[BaseFeaturesExtractor] = FlattenExtractor,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
    ) -> None:
        super().__init__(
            observation_space,
            action_space,
            features_extractor_class,
            features_extractor_kwargs,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            normalize_images=normalize_images,
        )
        self.n_members = int(n_members)
        self.n_quantiles = int(n_quantiles)
        self.net_arch = [128, 128] if net_arch is None else list(net_arch)
        self.activation_fn = activation_fn
        self.dueling = bool(dueling)
        self.net_args = dict(observation_space=self.observation_space, action_space=self.action_space)
        self.net_args.update(n_members=self.n_members, n_quantiles=self.n_quantiles, net_arch=self.net_arch)
        self.net_args.update(activation_fn=self.activation_fn, dueling=self.dueling, normalize_images=normalize_images)
        self._build(lr_schedule)

    def _build(self, lr_schedule: Schedule) -> None:
        self.quantile_net = self.make_quantile_net()
        self.quantile_net_target = self.make_quantile_net()
        self.quantile_net_target.load_state_dict(self.quantile_net.state_dict())
        self.quantile_net_target.set_training_mode(False)
        self.optimizer = self.optimizer_class(  # type: ignore[call-arg]
            self.quantile_net.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs
        )

    def make_quantile_net(self) -> QuantileEnsemble:
        net_args = self._update_features_extractor(self.net_args, features_extractor=None)
        return QuantileEnsemble(**net_args).to(self.device)

    def forward(self, obs: PyTorchObs, deterministic: bool = True) -> th.Tensor:
        return self._predict(obs, deterministic=deterministic)

    def _predict(self, obs: PyTorchObs, deterministic: bool = True) -> th.Tensor:
        return self.quantile_net._predict(obs, deterministic=deterministic)

    def set_training_mode(self, mode: bool) -> None:
        self.quantile_net.set_training_mode(mode)
        self.training = mode

    def member_q_values(self, obs: np.ndarray, members: np.ndarray) -> np.ndarray:
        """``(B, A)`` mean-quantile Q-values (eval mode) where row ``i`` is member ``members[i]``'s."""
        self.set_training_mode(False)
        unique, rows = np.unique(members, return_inverse=True)
        with th.inference_mode():
            obs_t = th.as_tensor(obs, dtype=th.float32, device=self.device)
            q = self.quantile_net.q_values(obs_t, th.as_tensor(unique, device=self.device)).cpu().numpy()
        return q[rows.reshape(-1), np.arange(len(obs))]

    def allowed_actions(
        self, obs: np.ndarray, members: np.ndarray, masks: np.ndarray, explore: np.ndarray, rng: np.random.Generator
    ) -> np.ndarray:
        """``(B,)`` actions: member ``members[i]``'s greedy allowed action, or where ``explore[i]`` a random allowed
        one from ``rng`` (``masks`` ``(B, A)``, True = allowed)."""
        actions = np.zeros(len(obs), dtype=np.int64)
        if not explore.all():
            actions = masked_argmax_np(self.member_q_values(obs, members), masks)
        if explore.any():
            actions[explore] = sample_allowed(masks[explore], rng)
        return actions

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(n_members=self.n_members, n_quantiles=self.n_quantiles, net_arch=self.net_arch)
        data.update(activation_fn=self.activation_fn, dueling=self.dueling, lr_schedule=self._dummy_schedule)
        data.update(optimizer_class=self.optimizer_class, optimizer_kwargs=self.optimizer_kwargs)
        data.update(features_extractor_class=self.features_extractor_class)
        data.update(features_extractor_kwargs=self.features_extractor_kwargs)
        return data


MlpPolicy = HRLPCPolicy
