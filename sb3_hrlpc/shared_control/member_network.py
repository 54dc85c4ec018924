"""The assisting member's quantile network, standalone: what a copilot file stores of the trained model.

:func:`member_network` copies it out of a trained HRLPC (or QR-DQN) model; :class:`AssistingMember` is the
stand-in model a loaded copilot acts with (file format: :mod:`sb3_hrlpc.shared_control.copilot_file`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from torch import nn

from sb3_hrlpc.constraints.base import PolicyConstraint
from sb3_hrlpc.shared_control.copilot_file import CopilotFileError

ACTIVATIONS: dict[str, type[nn.Module]] = {
    "relu": nn.ReLU,
    "tanh": nn.Tanh,
    "elu": nn.ELU,
    "leaky_relu": nn.LeakyReLU,
    "silu": nn.SiLU,
    "gelu": nn.GELU,
    "sigmoid": nn.Sigmoid,
}


class QuantileMLP(nn.Module):
    """One member's QR-DQN quantile network, standalone: ``obs (B, obs_dim) -> quantiles (B, N, A)``.

    :param sizes: ``[obs_dim, hidden_1, ..., hidden_L]``
    :param n_actions: A
    :param n_quantiles: N
    :param activation: a key of :data:`ACTIVATIONS`
    :param dueling: a dueling head (``V + A - mean_a A`` per quantile)
    :raises CopilotFileError: for an unknown activation
    """

    def __init__(
        self, sizes: list[int], n_actions: int, n_quantiles: int, activation: str = "relu", dueling: bool = False
    ) -> None:
        super().__init__()
        if activation not in ACTIVATIONS:
            raise CopilotFileError(f"Unknown activation {activation!r}; known: {sorted(ACTIVATIONS)}.")
        self.sizes, self.n_actions, self.n_quantiles = [int(s) for s in sizes], int(n_actions), int(n_quantiles)
        self.activation_name, self.dueling = activation, bool(dueling)
        self.activation = ACTIVATIONS[activation]()
        self.hidden = nn.ModuleList(_Affine(i, o) for i, o in zip(self.sizes[:-1], self.sizes[1:], strict=True))
        self.head = _Affine(self.sizes[-1], self.n_actions * self.n_quantiles)
        self.value_head = _Affine(self.sizes[-1], self.n_quantiles) if self.dueling else None

    def forward(self, obs: th.Tensor) -> th.Tensor:
        x = obs.reshape(len(obs), -1)
        for layer in self.hidden:
            x = self.activation(layer(x))
        quantiles = self.head(x).view(len(x), self.n_quantiles, self.n_actions)
        if self.value_head is not None:
            value = self.value_head(x).view(len(x), self.n_quantiles, 1)
            quantiles = value + quantiles - quantiles.mean(dim=-1, keepdim=True)
        return quantiles

    def architecture(self) -> dict[str, Any]:
        """The JSON description of the network (``network`` in ``copilot.json``)."""
        return {
            "sizes": self.sizes,
            "activation": self.activation_name,
            "n_quantiles": self.n_quantiles,
            "n_actions": self.n_actions,
            "dueling": self.dueling,
        }


class _Affine(nn.Module):
    """``x @ weight + bias`` with ``weight (in, out)``, as HRLPC's stacked layers store a member's slice."""

    def __init__(self, in_features: int, out_features: int) -> None:
        super().__init__()
        self.weight = nn.Parameter(th.zeros(in_features, out_features))
        self.bias = nn.Parameter(th.zeros(out_features))

    def forward(self, x: th.Tensor) -> th.Tensor:
        return x @ self.weight + self.bias


def _activation_name(activation_fn: Any) -> str:
    for name, cls in ACTIVATIONS.items():
        if activation_fn is cls or isinstance(activation_fn, cls):
            return name
    raise CopilotFileError(
        f"Activation {activation_fn!r} cannot be saved in a copilot file; use one of {sorted(ACTIVATIONS)}."
    )


def _check_flatten(policy_net: Any) -> None:
    from stable_baselines3.common.torch_layers import FlattenExtractor

    if not isinstance(policy_net.features_extractor, FlattenExtractor):
        raise CopilotFileError(
            "Only MlpPolicy copilots (FlattenExtractor) can be saved, got "
            f"{type(policy_net.features_extractor).__name__}."
        )


def member_network(model: Any, member: int | str | None) -> QuantileMLP:
    """Copy the assisting member's quantile network out of a trained model.

    :param model: an :class:`~sb3_hrlpc.HRLPC`, a loaded :class:`AssistingMember`, or an sb3-contrib QR-DQN
        (``MaskableQRDQN``/``QRDQN``) with an ``MlpPolicy``
    :param member: the HRLPC member (index or name); ``None`` for the other models
    :raises CopilotFileError: for another model, a non-MLP policy or an activation that cannot be saved
    """
    if isinstance(model, AssistingMember):
        return model.network
    if hasattr(model, "members") and hasattr(model, "quantile_net"):  # HRLPC: slice k of the stacked layers
        ensemble = model.quantile_net
        _check_flatten(ensemble)
        k = model.member_index(member)
        sizes, activation = [ensemble.features_dim, *ensemble.net_arch], _activation_name(ensemble.activation_fn)
        net = QuantileMLP(sizes, ensemble.n_actions, ensemble.n_quantiles, activation, ensemble.dueling)
        layers = [*zip(net.hidden, ensemble.hidden, strict=True), (net.head, ensemble.head)]
        if ensemble.value_head is not None:
            layers.append((net.value_head, ensemble.value_head))
        with th.no_grad():
            for mine, theirs in layers:
                mine.weight.copy_(theirs.weight[k])
                mine.bias.copy_(theirs.bias[k, 0])
        return net
    policy = getattr(model, "policy", None)
    quantile_net = getattr(policy, "quantile_net", None)
    if quantile_net is None or not isinstance(getattr(quantile_net, "quantile_net", None), nn.Sequential):
        raise CopilotFileError(
            f"Cannot save a copilot of a {type(model).__name__}: expected HRLPC or an sb3-contrib QR-DQN model."
        )
    _check_flatten(quantile_net)
    linears = [m for m in quantile_net.quantile_net if isinstance(m, nn.Linear)]
    sizes = [linears[0].in_features, *(layer.out_features for layer in linears[:-1])]
    net = QuantileMLP(
        sizes, int(model.action_space.n), quantile_net.n_quantiles, _activation_name(quantile_net.activation_fn)
    )
    with th.no_grad():
        for mine, theirs in zip([*net.hidden, net.head], linears, strict=True):
            mine.weight.copy_(theirs.weight.T)
            mine.bias.copy_(theirs.bias)
    return net


class AssistingMember:
    """What a loaded copilot acts with: one member's network and constraint, behind the part of
    :class:`~sb3_hrlpc.HRLPC`'s interface that shared control uses.

    :param network: the member's quantile network
    :param constraint: the member's policy constraint ``C_k``
    :param observation_space: the 9-float observation space the network was trained on
    :param action_space: ``Discrete(A)``
    """

    def __init__(
        self,
        network: QuantileMLP,
        constraint: PolicyConstraint,
        observation_space: spaces.Box,
        action_space: spaces.Discrete,
    ) -> None:
        from sb3_hrlpc.hrlpc.members import MemberRecord

        self.network = network.eval()
        self.observation_space, self.action_space = observation_space, action_space
        self.members = [MemberRecord(index=0, constraint=constraint)]
        self.n_members = 1

    def member_index(self, member: int | str | None = None) -> int:
        """0 for ``None``, ``0`` or the member's name; anything else is an error."""
        name = self.members[0].name
        if member is None or (isinstance(member, (int, np.integer)) and int(member) == 0) or member == name:
            return 0
        raise KeyError(f"No member {member!r}: this copilot holds the single member {name!r}.")

    def best_member(self) -> Any:
        """The single member."""
        return self.members[0]

    def q_values(self, observation: np.ndarray, member: int | str | None = None) -> np.ndarray:
        """Mean-over-quantiles Q-values ``(B, A)`` of the member."""
        self.member_index(member)
        obs = np.asarray(observation, dtype=np.float32)
        obs = obs[None] if obs.ndim == 1 else obs
        with th.no_grad():
            return self.network(th.as_tensor(obs)).mean(dim=1).numpy()

    def __repr__(self) -> str:
        return f"AssistingMember(member={self.members[0].name!r}, network={self.network.architecture()})"


def network_from_json(architecture: dict[str, Any], tensors: dict[str, th.Tensor]) -> QuantileMLP:
    """Rebuild the member's network and load its ``q.`` tensors (shapes are checked)."""
    try:
        net = QuantileMLP(
            list(architecture["sizes"]),
            int(architecture["n_actions"]),
            int(architecture["n_quantiles"]),
            str(architecture.get("activation", "relu")),
            bool(architecture.get("dueling", False)),
        )
        state = {k[len("q.") :]: v for k, v in tensors.items() if k.startswith("q.")}
        net.load_state_dict(state)
    except (KeyError, TypeError, RuntimeError) as e:
        raise CopilotFileError(f"The copilot's network does not match its weights ({e}).") from e
    return net


def network_tensors(net: QuantileMLP) -> dict[str, th.Tensor]:
    """The network's tensors, keyed ``q.<name>``."""
    return {f"q.{k}": v for k, v in net.state_dict().items()}


__all__ = ["AssistingMember", "QuantileMLP", "member_network", "network_from_json", "network_tensors"]
