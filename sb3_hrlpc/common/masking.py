"""Small helpers for boolean action masks (True = allowed), shared by MaskableQRDQN and HRLPC."""

from __future__ import annotations

import numpy as np
import torch as th


def masked_fill_disallowed(values: th.Tensor, mask: th.Tensor, fill: float = -float("inf")) -> th.Tensor:
    """Return ``values`` with disallowed entries (``mask == False``) replaced by ``fill``.

    ``mask`` broadcasts against ``values`` over the last (action) dimension.
    """
    return values.masked_fill(~mask.bool(), fill)


def masked_argmax(values: th.Tensor, mask: th.Tensor) -> th.Tensor:
    """Argmax over the last dimension among allowed actions only."""
    return masked_fill_disallowed(values, mask).argmax(dim=-1)


def masked_max(values: th.Tensor, mask: th.Tensor) -> th.Tensor:
    """Max over the last dimension among allowed actions only."""
    return masked_fill_disallowed(values, mask).max(dim=-1).values


def sample_allowed(masks: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Draw one allowed action uniformly per row of ``masks`` ``(B, A)``.

    :raises ValueError: when a row allows no action
    """
    masks = np.asarray(masks, dtype=bool)
    if masks.ndim == 1:
        masks = masks[None]
    counts = masks.sum(axis=1)
    if np.any(counts == 0):
        raise ValueError(f"Action mask row {int(np.flatnonzero(counts == 0)[0])} allows no action.")
    # pick the k-th allowed action with k uniform in [0, count)
    k = (rng.random(len(masks)) * counts).astype(np.int64)
    cum = np.cumsum(masks, axis=1)
    return (cum > k[:, None]).argmax(axis=1)


def masked_argmax_np(values: np.ndarray, masks: np.ndarray) -> np.ndarray:
    """Numpy argmax over the last dimension among allowed actions (``masks`` True = allowed)."""
    return np.where(np.asarray(masks, dtype=bool), values, -np.inf).argmax(axis=-1)
