"""The paper's intent decoder: an LSTM over the ``s*`` history, and its trainer on pilot rollouts."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch as th
from torch import nn
from tqdm.auto import tqdm

from sb3_hrlpc.common.layout import DEFAULT_TARGET_RANGE, N_ACTIONS, STATE_DIM
from sb3_hrlpc.pilots import pilot_population
from sb3_hrlpc.shared_control.intent.base import DecoderState, IntentDecoder
from sb3_hrlpc.shared_control.intent.data import IntentDataset, collect_pilot_rollouts
from sb3_hrlpc.shared_control.intent.networks import NetworkWeights


class _LSTMNetwork(nn.Module):
    """LSTM over ``s*`` followed by a linear head squashed into the target range."""

    def __init__(self, input_dim: int, hidden_size: int, num_layers: int, target_range: tuple[float, float]) -> None:
        super().__init__()
        self.lstm = nn.LSTM(input_dim, hidden_size, num_layers=num_layers, batch_first=True)
        self.head = nn.Linear(hidden_size, 1)
        low, high = target_range
        self.register_buffer("centre", th.tensor(0.5 * (low + high)), persistent=False)
        self.register_buffer("half_width", th.tensor(0.5 * (high - low)), persistent=False)

    def forward(
        self, x: th.Tensor, hidden: tuple[th.Tensor, th.Tensor] | None = None
    ) -> tuple[th.Tensor, tuple[th.Tensor, th.Tensor]]:
        out, hidden = self.lstm(x, hidden)
        estimate = self.centre + self.half_width * th.tanh(self.head(out).squeeze(-1))
        return estimate, hidden


class LSTMIntentDecoder(NetworkWeights, IntentDecoder):
    """The paper's decoder: an LSTM over the ``s*`` history regressing ``centre + half_width * tanh(linear(h_t))``.

    Train it with :func:`train_lstm_decoder`. State: ``(h, c)``, each ``(B, num_layers, hidden_size)``.

    :param n_actions: number of discrete actions A (inputs have ``8 + A`` values)
    :param target_range: ``(low, high)`` range of the target's x (observation units)
    :param hidden_size: LSTM hidden units
    :param num_layers: stacked LSTM layers
    :param device: torch device of the network
    """

    def __init__(
        self,
        n_actions: int = N_ACTIONS,
        target_range: Sequence[float] = DEFAULT_TARGET_RANGE,
        hidden_size: int = 64,
        num_layers: int = 1,
        device: str | th.device = "cpu",
    ) -> None:
        super().__init__(n_actions, target_range)
        if int(hidden_size) < 1 or int(num_layers) < 1:
            raise ValueError(f"hidden_size and num_layers must be >= 1, got {hidden_size} and {num_layers}.")
        self.hidden_size = int(hidden_size)
        self.num_layers = int(num_layers)
        self.device = th.device(device)
        self.network = _LSTMNetwork(self.obs_dim, self.hidden_size, self.num_layers, self.target_range).to(self.device)
        self.network.eval()

    def _initial_rows(self, n: int) -> DecoderState:
        zeros = np.zeros((n, self.num_layers, self.hidden_size), dtype=np.float32)
        return zeros, zeros.copy()

    def _step(self, obs: np.ndarray, state: DecoderState) -> tuple[np.ndarray, DecoderState]:
        h, c = (th.as_tensor(part, device=self.device).transpose(0, 1).contiguous() for part in state)
        with th.no_grad():
            estimate, (h, c) = self.network(th.as_tensor(obs, device=self.device)[:, None, :], (h, c))
        new_state = tuple(part.transpose(0, 1).cpu().numpy().copy() for part in (h, c))
        return estimate[:, 0].cpu().numpy(), new_state

    def predict_sequences(self, observations: th.Tensor) -> th.Tensor:
        """Differentiable estimates for whole sequences ``(N, T, 8 + A) -> (N, T)`` (used in training)."""
        return self.network(observations)[0]

    def _config(self) -> dict[str, Any]:
        return {**super()._config(), "hidden_size": self.hidden_size, "num_layers": self.num_layers}


@dataclass
class TrainingHistory:
    """What happened while training an LSTM decoder (errors in observation units).

    :param initial_held_out_error: mean absolute target error on held-out episodes before training
    :param train_mse: mean squared error on training episodes, per epoch
    :param held_out_error: mean absolute target error on held-out episodes after each epoch
    :param n_train: training episodes
    :param n_held_out: held-out episodes
    """

    initial_held_out_error: float
    train_mse: list[float] = field(default_factory=list)
    held_out_error: list[float] = field(default_factory=list)
    n_train: int = 0
    n_held_out: int = 0

    @property
    def final_held_out_error(self) -> float:
        """Held-out error after the last epoch."""
        return self.held_out_error[-1] if self.held_out_error else self.initial_held_out_error


def _sequence_error(decoder: LSTMIntentDecoder, observations: th.Tensor, targets: th.Tensor, mask: th.Tensor) -> float:
    with th.no_grad():
        errors = (decoder.predict_sequences(observations) - targets[:, None]).abs()
    return float((errors * mask).sum() / mask.sum())


def _held_out_count(n_total: int, held_out_fraction: float) -> int:
    """Held-out episodes of ``n_total`` (>= 1 for a fraction > 0); a ValueError when none is left to train on."""
    n_held_out = int(round(held_out_fraction * n_total))
    if held_out_fraction > 0:
        n_held_out = max(1, n_held_out)
    if n_total - n_held_out < 1:
        raise ValueError(
            f"Too few episodes ({n_total}) to hold out {held_out_fraction:.0%} and still train; give at least "
            f"{n_held_out + 1}."
        )
    return n_held_out


def train_lstm_decoder(
    pilots: Sequence[Any] | Mapping[str, Any] | None = None,
    n_episodes: int = 300,
    seed: int = 0,
    epochs: int = 40,
    hidden_size: int = 64,
    num_layers: int = 1,
    max_steps: int = 300,
    batch_size: int = 16,
    learning_rate: float = 3e-3,
    held_out_fraction: float = 0.2,
    env_kwargs: dict[str, Any] | None = None,
    dataset: IntentDataset | None = None,
    device: str | th.device = "cpu",
    progress_bar: bool = True,
) -> tuple[LSTMIntentDecoder, TrainingHistory]:
    """Train the paper's LSTM intent decoder on rollouts of a pilot population (:func:`collect_pilot_rollouts`):
    Adam on the mean squared target error over valid steps; held-out episodes measure the mean absolute error.

    :param pilots: the pilots that fly the rollouts (list or mapping name -> pilot); default
        ``pilot_population()``
    :param n_episodes: number of rollout episodes (ignored when ``dataset`` is given)
    :param seed: seeds the rollouts (episode i uses ``seed + i``), the split, the weights and the batches
    :param epochs: passes over the training episodes
    :param hidden_size: LSTM hidden units
    :param num_layers: stacked LSTM layers
    :param max_steps: episodes are truncated (and padded) to this many steps
    :param batch_size: episodes per gradient step
    :param learning_rate: Adam's learning rate
    :param held_out_fraction: fraction of episodes held out, in [0, 1) (at least one episode when > 0)
    :param env_kwargs: keyword arguments of :class:`~sb3_hrlpc.envs.LunarLanderTarget` (``target_range``: the output's)
    :param dataset: pre-collected episodes to train on instead of new rollouts
    :param device: torch device
    :param progress_bar: show tqdm progress bars (rollouts and epochs)
    :return: ``(decoder, history)``
    """
    if not 0.0 <= held_out_fraction < 1.0:
        raise ValueError(f"held_out_fraction must be in [0, 1), got {held_out_fraction}.")
    if epochs < 0 or batch_size < 1:
        raise ValueError(f"epochs must be >= 0 and batch_size >= 1, got {epochs} and {batch_size}.")
    env_kwargs = dict(env_kwargs or {})
    target_range = env_kwargs.get("target_range", DEFAULT_TARGET_RANGE)
    if dataset is None:
        _held_out_count(int(n_episodes), held_out_fraction)  # too few to split: say so before flying them
        if pilots is None:
            pilots = pilot_population()
        dataset = collect_pilot_rollouts(
            pilots, n_episodes, seed=seed, max_steps=max_steps, env_kwargs=env_kwargs, progress_bar=progress_bar
        )
    n_total = len(dataset)
    n_held_out = _held_out_count(n_total, held_out_fraction)

    rng = np.random.default_rng(seed)
    order = rng.permutation(n_total)
    held_out, train = order[:n_held_out], order[n_held_out:]
    th.manual_seed(seed)
    decoder = LSTMIntentDecoder(
        n_actions=dataset.observations.shape[2] - STATE_DIM,
        target_range=target_range,
        hidden_size=hidden_size,
        num_layers=num_layers,
        device=device,
    )

    def tensors(index: np.ndarray) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        part = dataset.subset(index)
        return (
            th.as_tensor(part.observations, device=decoder.device),
            th.as_tensor(part.targets, dtype=th.float32, device=decoder.device),
            th.as_tensor(part.mask, dtype=th.float32, device=decoder.device),
        )

    train_obs, train_targets, train_mask = tensors(train)
    held_obs, held_targets, held_mask = tensors(held_out)
    evaluate = n_held_out > 0
    history = TrainingHistory(
        initial_held_out_error=_sequence_error(decoder, held_obs, held_targets, held_mask)
        if evaluate
        else float("nan"),
        n_train=len(train),
        n_held_out=n_held_out,
    )
    optimizer = th.optim.Adam(decoder.network.parameters(), lr=learning_rate)
    decoder.network.train()
    bar = tqdm(range(epochs), desc="training LSTM decoder", disable=not progress_bar, unit="epoch")
    for _ in bar:
        permutation = th.as_tensor(rng.permutation(len(train)), device=decoder.device)
        total, weight = 0.0, 0.0
        for start in range(0, len(train), batch_size):
            batch = permutation[start : start + batch_size]
            mask = train_mask[batch]
            squared = (decoder.predict_sequences(train_obs[batch]) - train_targets[batch, None]) ** 2
            loss = (squared * mask).sum() / mask.sum()
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            total += loss.item() * float(mask.sum())
            weight += float(mask.sum())
        history.train_mse.append(total / weight)
        if evaluate:
            decoder.network.eval()
            history.held_out_error.append(_sequence_error(decoder, held_obs, held_targets, held_mask))
            decoder.network.train()
            bar.set_postfix(train_mse=f"{history.train_mse[-1]:.4f}", held_out_mae=f"{history.held_out_error[-1]:.3f}")
    decoder.network.eval()
    return decoder, history


__all__ = ["LSTMIntentDecoder", "TrainingHistory", "train_lstm_decoder"]
