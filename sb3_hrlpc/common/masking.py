"""The one place for boolean action-mask helpers (``True`` = allowed), shared by MaskableQRDQN, HRLPC and the
shared-control code.

* :func:`as_mask_batch` checks a mask's shape and returns it as ``(B, A)``; :func:`check_masks_allow_an_action`
  is the empty-mask check every mask goes through.
* :func:`masked_argmax` / :func:`masked_max` (torch) and :func:`masked_argmax_np` / :func:`masked_max_np` (numpy)
  maximise over the allowed actions only (ties go to the lowest index, as ``argmax`` does).
* :func:`sample_allowed` draws one allowed action per row.
"""

from __future__ import annotations

import numpy as np
import torch as th
from gymnasium import spaces


def check_masks_allow_an_action(masks: np.ndarray, what: str = "Action mask") -> None:
    """Raise when a row of ``masks`` ``(B, A)`` allows no action.

    :param masks: boolean masks, one row per state
    :param what: how the message names the masks (``"Action mask"``)
    :raises ValueError: naming the first empty row and how many rows are empty
    """
    empty = ~np.asarray(masks, dtype=bool).any(axis=-1).reshape(-1)
    if empty.any():
        raise ValueError(
            f"{what} row {int(np.flatnonzero(empty)[0])} allows no action ({int(empty.sum())} of {len(empty)} "
            "rows): every state must allow at least one action."
        )


def as_mask_batch(action_masks: np.ndarray | th.Tensor, n_batch: int, n_actions: int) -> np.ndarray:
    """Check a boolean action mask (``True`` = allowed) and return it as a ``(n_batch, n_actions)`` array.

    :param action_masks: ``(n_actions,)`` for one observation, ``(n_batch, n_actions)`` for a batch (a flat
        ``(n_batch * n_actions,)`` array is accepted too, as in sb3-contrib's MaskablePPO)
    :param n_batch: the number of observations the mask is for
    :param n_actions: the size ``A`` of the discrete action space
    :raises ValueError: when the shape does not match, or a row allows no action
    """
    if isinstance(action_masks, th.Tensor):
        action_masks = action_masks.detach().cpu().numpy()
    masks = np.asarray(action_masks)
    if masks.size != n_batch * n_actions:
        raise ValueError(
            f"Action mask of shape {masks.shape} does not match {n_batch} observation(s) and the action "
            f"space Discrete({n_actions}): expected shape {(n_batch, n_actions)} "
            f"(or {(n_actions,)} for one observation)."
        )
    masks = masks.astype(bool).reshape(n_batch, n_actions)
    check_masks_allow_an_action(masks)
    return masks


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


def masked_argmax_np(values: np.ndarray, masks: np.ndarray) -> np.ndarray:
    """Numpy argmax over the last dimension among allowed actions (``masks`` True = allowed)."""
    return np.where(np.asarray(masks, dtype=bool), values, -np.inf).argmax(axis=-1)


def masked_max_np(values: np.ndarray, masks: np.ndarray, keepdims: bool = False) -> np.ndarray:
    """Numpy max over the last dimension among allowed actions (``masks`` True = allowed)."""
    return np.where(np.asarray(masks, dtype=bool), values, -np.inf).max(axis=-1, keepdims=keepdims)


def sample_allowed(
    masks: np.ndarray, rng: np.random.Generator | None = None, space: spaces.Discrete | None = None
) -> np.ndarray:
    """Draw one action per row of ``masks`` ``(B, A)``, uniformly among the allowed ones.

    Two sources of randomness, one of them given:

    * ``rng``: a numpy generator; the ``k``-th allowed action with ``k`` uniform in ``[0, count)``, all rows in
      one vectorised draw (HRLPC's own generator);
    * ``space``: the action space's generator through ``space.sample(mask=row)``, and ``space.sample()`` for a
      row that allows every action, so that with nothing masked the draws are SB3's own (MaskableQRDQN draws
      exactly what QRDQN draws).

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
