"""Boolean action-mask helpers (``True`` = allowed) shared by MaskableQRDQN, HRLPC and shared control.

The maxima run over the allowed actions only (ties to the lowest index, as ``argmax``).
"""

from __future__ import annotations

import numpy as np
import torch as th
from gymnasium import spaces


def check_masks_allow_an_action(masks: np.ndarray, what: str = "Action mask") -> None:
    """Raise a :class:`ValueError` naming the first row of ``masks`` ``(B, A)`` that allows no action.

    :param what: how the message names the masks
    """
    empty = ~np.asarray(masks, dtype=bool).any(axis=-1).reshape(-1)
    if empty.any():
        raise ValueError(
            f"{what} row {int(np.flatnonzero(empty)[0])} allows no action ({int(empty.sum())} of {len(empty)} "
            "rows): every state must allow at least one action."
        )


def as_mask_batch(action_masks: np.ndarray | th.Tensor, n_batch: int, n_actions: int) -> np.ndarray:
    """Check a boolean action mask and return it as a ``(n_batch, n_actions)`` array.

    :param action_masks: ``(n_actions,)``, ``(n_batch, n_actions)`` or flat ``(n_batch * n_actions,)`` (MaskablePPO)
    :param n_batch: the number of observations the mask is for
    :param n_actions: ``A``, the size of the discrete action space
    :raises ValueError: when the shape does not match, or a row allows no action
    """
    if isinstance(action_masks, th.Tensor):
        action_masks = action_masks.detach().cpu().numpy()
    masks = np.asarray(action_masks)
    if masks.size != n_batch * n_actions:
        raise ValueError(
            f"Action mask of shape {masks.shape} does not match {n_batch} observation(s) and the action space "
            f"Discrete({n_actions}): expected shape {(n_batch, n_actions)} (or {(n_actions,)} for one observation)."
        )
    masks = masks.astype(bool).reshape(n_batch, n_actions)
    check_masks_allow_an_action(masks)
    return masks


def masked_argmax(values: th.Tensor, mask: th.Tensor) -> th.Tensor:
    """Argmax over the last dimension among allowed actions (``mask`` broadcasts against ``values``)."""
    return values.masked_fill(~mask.bool(), -float("inf")).argmax(dim=-1)


def masked_max(values: th.Tensor, mask: th.Tensor) -> th.Tensor:
    """Max over the last dimension among allowed actions."""
    return values.masked_fill(~mask.bool(), -float("inf")).max(dim=-1).values


def masked_argmax_np(values: np.ndarray, masks: np.ndarray) -> np.ndarray:
    """Numpy argmax over the last dimension among allowed actions."""
    return np.where(np.asarray(masks, dtype=bool), values, -np.inf).argmax(axis=-1)


def masked_max_np(values: np.ndarray, masks: np.ndarray, keepdims: bool = False) -> np.ndarray:
    """Numpy max over the last dimension among allowed actions."""
    return np.where(np.asarray(masks, dtype=bool), values, -np.inf).max(axis=-1, keepdims=keepdims)


def sample_allowed(
    masks: np.ndarray, rng: np.random.Generator | None = None, space: spaces.Discrete | None = None
) -> np.ndarray:
    """Draw one action per row of ``masks`` ``(B, A)``, uniformly among the allowed ones.

    :param rng: a numpy generator: one vectorised draw for all rows (HRLPC)
    :param space: the action space's own generator, ``space.sample()`` for full rows, so that unmasked draws are
        SB3's (MaskableQRDQN)
    :raises ValueError: when a row allows no action, or not exactly one of ``rng`` and ``space`` is given
    """
    masks = np.asarray(masks, dtype=bool)
    if masks.ndim == 1:
        masks = masks[None]
    check_masks_allow_an_action(masks)
    if (rng is None) == (space is None):
        raise ValueError("sample_allowed needs exactly one of rng= (a numpy Generator) or space= (a Discrete space).")
    if space is not None:
        return np.array([space.sample() if row.all() else space.sample(mask=row.astype(np.int8)) for row in masks])
    counts = masks.sum(axis=1)
    k = (rng.random(len(masks)) * counts).astype(np.int64)  # type: ignore[union-attr]
    return (np.cumsum(masks, axis=1) > k[:, None]).argmax(axis=1)
