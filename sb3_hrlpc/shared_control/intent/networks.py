"""What the learned decoders share: their small network, and saving a decoder's network with its weights."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch as th
from torch import nn


class NormalisedMLP(nn.Module):
    """``(features - mean) / std`` -> two tanh hidden layers -> ``n_outputs`` linear outputs (logits).

    The standardisation statistics are buffers (saved with the weights); training code sets them from its data.

    :param n_features: input size
    :param hidden_size: units of each hidden layer
    :param n_outputs: output size
    """

    def __init__(self, n_features: int, hidden_size: int, n_outputs: int) -> None:
        super().__init__()
        self.register_buffer("feature_mean", th.zeros(n_features))
        self.register_buffer("feature_std", th.ones(n_features))
        self.net = nn.Sequential(
            nn.Linear(n_features, hidden_size),
            nn.Tanh(),
            nn.Linear(hidden_size, hidden_size),
            nn.Tanh(),
            nn.Linear(hidden_size, n_outputs),
        )

    def forward(self, features: th.Tensor) -> th.Tensor:
        return self.net((features - self.feature_mean) / self.feature_std)


class NetworkWeights:
    """Saving (the state dict) of a decoder whose learned part is ``self.network``; mix in before ``IntentDecoder``."""

    network: nn.Module

    def _weights(self) -> dict[str, Any]:
        return {name: tensor.detach().cpu() for name, tensor in self.network.state_dict().items()}

    @classmethod
    def _from_config(cls, config: dict[str, Any], weights: Mapping[str, Any]) -> Any:
        decoder = cls(**config)
        decoder.network.load_state_dict(dict(weights))
        return decoder


__all__ = ["NetworkWeights", "NormalisedMLP"]
