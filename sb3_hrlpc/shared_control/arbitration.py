"""Arbitration between the human's action and the agent's Q-values (the paper's eqs. 5 and 6), batched numpy.

For one state ``s`` with human action ``a_h``::

    a*  = argmax_{a allowed} Q(s, a)          a' = argmin_{a allowed} Q(s, a)
    Omega_x = { a allowed : Q(s, a) - Q(s, a') >= x * (Q(s, a*) - Q(s, a')) }

    pi(s) = argmax_{a in Omega_alpha} rho(a, a_h)   if a_h in Omega_beta
            a*                                       otherwise

``Omega_0`` is every allowed action, ``Omega_1`` the allowed actions of maximal Q. ``beta``: whether the human's
action is honoured at all; ``alpha``: how far from optimal the action taken may be; ``rho``: which of those is
closest to ``a_h``.

**Q-range floor** ``min_q_range`` (``m``, return units; 0 is the paper's rule): the fractions apply to
``max(Q(a*) - Q(a'), m)``, so a human action costing at most ``(1 - beta) m`` is always honoured.
**Cost budget** (:class:`CostBudget`, off by default): the recent costs of the executed actions (``spent``) are
taken off the tolerance. Reddy et al.'s (2018) baseline: :func:`reddy_arbitrate`. Measured: ``docs/results.md``.
"""

from __future__ import annotations

import numbers
from collections.abc import Callable
from typing import Any

import numpy as np

from sb3_hrlpc.common.masking import masked_argmax_np

#: Relative tolerance of the ``Omega_x`` test (``>= (x - tol) * gap``): thresholds met exactly count despite rounding.
RELATIVE_TOLERANCE = 1e-9

ArbitrationRule = Callable[..., Any]


def _check_fraction(value: Any, name: str, meaning: str) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name} must be a real number in [0, 1] ({meaning}), got {value!r}.")
    value = float(value)
    if not 0.0 <= value <= 1.0:  # also False for NaN
        raise ValueError(
            f"{name} must be in [0, 1] ({meaning}), got {value!r}. "
            f"Pass 0 for the most tolerant setting and 1 for the strictest."
        )
    return value


def check_thresholds(alpha: Any, beta: Any, rule: str | ArbitrationRule = "hrlpc") -> tuple[float, float]:
    """Validate the thresholds of ``rule`` (a name of :data:`ARBITRATION_RULES` or a callable, checked as
    ``"hrlpc"``) and return ``(alpha, beta)`` as floats; ``"reddy"`` ignores ``beta`` (any number).

    :raises ValueError: when a threshold is not a real number in [0, 1]
    """
    if rule == "reddy":
        alpha = _check_fraction(alpha, "alpha", "Reddy's tolerance for suboptimal human actions")
        if isinstance(beta, bool) or not isinstance(beta, numbers.Real):
            raise ValueError(f"beta must be a real number (the reddy rule ignores it), got {beta!r}.")
        return alpha, float(beta)
    return (
        _check_fraction(alpha, "alpha", "the tolerance for suboptimal actions"),
        _check_fraction(beta, "beta", "the tolerance for dangerous human actions"),
    )


def _prepare(q_values: Any, human_actions: Any, allowed: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """Validate the inputs; return ``q (B, A) float64, human (B,) int64, allowed (B, A) bool, single``."""
    q = np.asarray(q_values)
    if q.dtype == bool or not (np.issubdtype(q.dtype, np.floating) or np.issubdtype(q.dtype, np.integer)):
        raise ValueError(f"q_values must be a real (float or int) array, got dtype {q.dtype}.")
    single = q.ndim == 1
    if single:
        q = q[None]
    if q.ndim != 2:
        raise ValueError(
            f"q_values must have shape (batch_size, n_actions) or (n_actions,), got shape {q.shape}. "
            "Pass one row of Q-values per state."
        )
    batch_size, n_actions = q.shape
    if n_actions == 0:
        raise ValueError("q_values has no action column (shape (B, 0)): there is nothing to choose from.")
    q = q.astype(np.float64)

    human = np.asarray(human_actions)
    expected_shape = () if single else (batch_size,)
    if human.shape != expected_shape:
        what = "a scalar" if single else f"shape ({batch_size},), one action per row of q_values"
        raise ValueError(f"human_actions must be {what}, got shape {human.shape}.")
    if human.dtype == bool:
        raise ValueError("human_actions must hold integer action indices, got booleans.")
    if not np.issubdtype(human.dtype, np.integer):
        if not np.issubdtype(human.dtype, np.floating) or not np.all(np.isfinite(human) & (human == np.round(human))):
            raise ValueError(f"human_actions must hold integer action indices, got {human!r}.")
    human = human.astype(np.int64).reshape(batch_size)
    bad = (human < 0) | (human >= n_actions)
    if np.any(bad):
        row = int(np.flatnonzero(bad)[0])
        raise ValueError(f"human action {int(human[row])} (row {row}) is out of range: actions are 0..{n_actions - 1}.")

    if allowed is None:
        mask = np.ones((batch_size, n_actions), dtype=bool)
    else:
        mask = np.asarray(allowed)
        if single and mask.ndim == 1:
            mask = mask[None]
        if mask.shape != (batch_size, n_actions):
            raise ValueError(
                f"allowed must have the shape of q_values {q.shape[1:] if single else q.shape}, "
                f"got {np.asarray(allowed).shape}."
            )
        if mask.dtype != bool:
            if not np.issubdtype(mask.dtype, np.integer) or not np.all((mask == 0) | (mask == 1)):
                raise ValueError(f"allowed must be a boolean mask (True = allowed), got dtype {mask.dtype}.")
            mask = mask.astype(bool)
        empty = ~mask.any(axis=1)
        if np.any(empty):
            row = int(np.flatnonzero(empty)[0])
            raise ValueError(
                f"allowed row {row} allows no action: every state needs at least one allowed action "
                "(an empty constraint mask is a bug in the constraint, fix it there)."
            )

    if np.any(np.isnan(q[mask])):
        row = int(np.flatnonzero(np.isnan(np.where(mask, q, 0.0)).any(axis=1))[0])
        raise ValueError(f"q_values row {row} contains NaN for an allowed action: {q[row]}.")
    if not np.all(np.isfinite(q[mask])):
        row = int(np.flatnonzero((~np.isfinite(np.where(mask, q, 0.0))).any(axis=1))[0])
        raise ValueError(
            f"q_values row {row} is infinite for an allowed action: {q[row]}. "
            "Mark actions you want excluded in `allowed` instead of setting their Q to -inf."
        )
    return q, human, mask, single


def _prepare_similarity(similarity: Any, n_actions: int) -> np.ndarray:
    """``rho`` as a checked ``(A, A)`` float array (identity for ``None``)."""
    if similarity is None:
        return np.eye(n_actions)
    rho = np.asarray(similarity, dtype=np.float64)
    if rho.shape != (n_actions, n_actions):
        raise ValueError(
            f"similarity must be an (n_actions, n_actions) = ({n_actions}, {n_actions}) matrix "
            f"rho[a, a_h], got shape {rho.shape}."
        )
    if not np.all(np.isfinite(rho)):
        raise ValueError(f"similarity must be finite, got {rho}.")
    return rho


def check_min_q_range(value: Any) -> float:
    """Validate the Q-range floor ``min_q_range`` (a finite number >= 0, in return units) and return it."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not np.isfinite(value) or value < 0:
        raise ValueError(
            f"min_q_range must be a finite number >= 0 (in return units; 0 is the paper's rule), got {value!r}."
        )
    return float(value)


def _check_spent(value: Any, n_rows: int) -> float | np.ndarray:
    """Validate ``spent`` (``C_{t-1}``): a number for every row, or one per row."""
    spent = np.asarray(value, dtype=float)
    if spent.shape not in ((), (n_rows,)):
        raise ValueError(f"spent must be a number or one value per row, shape ({n_rows},), got {spent.shape}.")
    if not np.all(np.isfinite(spent)) or np.any(spent < 0):
        raise ValueError(f"spent must be finite and >= 0 (return units), got {value!r}.")
    return spent if spent.ndim else float(spent)


def check_cost_memory(value: Any) -> float | None:
    """Validate the cost budget's memory ``lambda`` (``None``: no budget, or a number in [0, 1)) and return it."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not 0 <= value < 1:
        raise ValueError(
            f"cost_memory must be None (no cost budget) or a number in [0, 1) (the discount of past costs), got "
            f"{value!r}."
        )
    return float(value)


class CostBudget:
    """A budget of tolerated cost spent by the executed actions, so that cheap mistakes that repeat are overridden.

    ``C_t = lambda C_{t-1} + Q(s_t, a*) - Q(s_t, a_t)``; the rules honour ``a_h`` only when it costs at most
    ``tolerance - C_{t-1}`` (their ``spent`` argument).

    :param memory: ``lambda`` in [0, 1), how much of the past costs still counts each step (0.5: about two steps)
    """

    def __init__(self, memory: float) -> None:
        self.memory = check_cost_memory(memory)
        if self.memory is None:
            raise ValueError("cost_memory must be a number in [0, 1) for a CostBudget; None means no budget.")

    def spend(self, spent: np.ndarray, q_values: np.ndarray, best: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """``C_t`` per row from ``spent`` (``C_{t-1}``, ``(B,)``), the Q-values used ``(B, A)``, ``best`` (``a*``)
        and the executed ``actions``."""
        rows = np.arange(len(q_values))
        cost = np.maximum(0.0, q_values[rows, best] - q_values[rows, actions])
        return self.memory * np.asarray(spent, dtype=float) + cost


class _Omegas:
    """What both rules share for a batch: ``a*`` and the ``Omega_x`` test."""

    def __init__(self, q: np.ndarray, allowed: np.ndarray, min_q_range: float = 0.0) -> None:
        self.q = np.where(allowed, q, 0.0)  # disallowed entries may hold anything; never read below
        self.allowed = allowed
        rows = np.arange(len(q))
        self.best = masked_argmax_np(self.q, allowed)  # a*, lowest index among ties
        best_q = self.q[rows, self.best]
        worst_q = np.where(allowed, self.q, np.inf).min(axis=1)  # Q(s, a')
        self.gap = best_q - worst_q
        if not np.all(np.isfinite(self.gap)):
            raise ValueError("The range of q_values overflows float64; rescale the Q-values.")
        # the floor: below a range of m, measure from a virtual worst action m below a* (exactly Q(a') otherwise)
        floored = self.gap < min_q_range
        worst_q = np.where(floored, best_q - min_q_range, worst_q)
        self.gap = np.where(floored, min_q_range, self.gap)
        self.advantage = self.q - worst_q[:, None]  # Q(s, a) - Q(s, a')

    def omega(self, x: float, spent: float | np.ndarray = 0.0) -> np.ndarray:
        """Boolean ``(B, A)`` membership of ``Omega_x``, its tolerance reduced by ``spent`` (optimal actions stay)."""
        threshold = np.minimum((x - RELATIVE_TOLERANCE) * self.gap + spent, (1 - RELATIVE_TOLERANCE) * self.gap)
        return self.allowed & (self.advantage >= threshold[:, None])


def _finish(actions: np.ndarray, info: dict[str, np.ndarray], single: bool, return_info: bool) -> Any:
    if single:
        actions = int(actions[0])
        info = {key: (value[0].item() if value[0].ndim == 0 else value[0]) for key, value in info.items()}
    return (actions, info) if return_info else actions


def arbitrate(
    q_values: Any,
    human_actions: Any,
    alpha: float,
    beta: float,
    similarity: Any = None,
    allowed: Any = None,
    return_info: bool = False,
    min_q_range: float = 0.0,
    spent: float | np.ndarray = 0.0,
) -> Any:
    """Combine the human's actions with the agent's Q-values by the HRLPC rule (module docstring).

    ``a*`` and ``a'`` take the lowest index among ties; ``argmax rho`` ties go to the highest Q, then the lowest
    index. A disallowed action, the human's included, is never returned.

    :param q_values: ``Q(s, a)``, shape ``(B, A)`` (``(A,)`` for one state); disallowed entries are ignored
    :param human_actions: ``a_h`` per row, integers of shape ``(B,)`` (a scalar for one state)
    :param alpha: ``alpha`` in [0, 1], the tolerance for suboptimal actions (0: any allowed, 1: optimal only)
    :param beta: ``beta`` in [0, 1], the tolerance for dangerous human actions (0: always listen, 1: only to optimal)
    :param similarity: ``rho``, ``(A, A)`` with ``similarity[a, a_h]``; ``None``: the identity
    :param allowed: ``(B, A)`` bool mask, True = allowed (at least one per row); ``None``: all allowed
    :param return_info: also return per-row diagnostics: exactly one of ``kept`` (``a_h`` executed), ``replaced``
        (a more similar near-optimal action) and ``overridden`` (``a*``), plus ``best_actions`` (``a*``),
        ``omega_alpha`` and ``omega_beta`` (``(B, A)`` bool)
    :param min_q_range: ``m`` >= 0, the Q-range floor in return units; 0 is the paper's rule
    :param spent: ``C_{t-1}`` >= 0 of a :class:`CostBudget` (a number or one per row); 0 is the paper's rule
    :return: int64 actions ``(B,)`` (an ``int`` for one state), and the info dict with ``return_info``
    :raises ValueError: on thresholds outside [0, 1], mismatching shapes, out-of-range human actions, an empty
        ``allowed`` row, or NaN / infinite Q-values of allowed actions
    """
    alpha, beta = check_thresholds(alpha, beta)
    min_q_range = check_min_q_range(min_q_range)
    q, human, mask, single = _prepare(q_values, human_actions, allowed)
    spent = _check_spent(spent, len(q))
    rho = _prepare_similarity(similarity, q.shape[1])

    omegas = _Omegas(q, mask, min_q_range)
    omega_alpha = omegas.omega(alpha)
    omega_beta = omegas.omega(beta, spent)
    rows = np.arange(len(q))

    # argmax over Omega_alpha of rho(a, a_h), ties by the highest Q, then the lowest index
    scores = rho[:, human].T  # (B, A): scores[b, a] = rho(a, a_h[b])
    candidates = omega_alpha & (scores == np.where(omega_alpha, scores, -np.inf).max(axis=1, keepdims=True))
    candidates &= omegas.q == np.where(candidates, omegas.q, -np.inf).max(axis=1, keepdims=True)
    most_similar = candidates.argmax(axis=1)

    listened = omega_beta[rows, human]
    actions = np.where(listened, most_similar, omegas.best).astype(np.int64)
    kept = actions == human
    info = {
        "kept": kept,
        "replaced": listened & ~kept,
        "overridden": ~listened,
        "best_actions": omegas.best.astype(np.int64),
        "omega_alpha": omega_alpha,
        "omega_beta": omega_beta,
    }
    return _finish(actions, info, single, return_info)


def reddy_arbitrate(
    q_values: Any,
    human_actions: Any,
    alpha: float,
    allowed: Any = None,
    return_info: bool = False,
    min_q_range: float = 0.0,
    spent: float | np.ndarray = 0.0,
) -> Any:
    """The baseline of Reddy, Dragan and Levine (2018): keep ``a_h`` when it is in ``Omega_{1 - alpha}``, else ``a*``.

    Equals :func:`arbitrate` with the identity similarity whenever ``max(alpha_h, beta_h) = 1 - alpha``. The other
    parameters, the return value and the errors are those of :func:`arbitrate`.

    :param alpha: Reddy's alpha in [0, 1] (0 keeps only optimal human actions, 1 every allowed one)
    :param return_info: also return :func:`arbitrate`'s diagnostics (``replaced`` always False, both omegas
        ``Omega_{1 - alpha}``)
    """
    alpha = _check_fraction(alpha, "alpha", "Reddy's tolerance for suboptimal human actions")
    min_q_range = check_min_q_range(min_q_range)
    q, human, mask, single = _prepare(q_values, human_actions, allowed)
    spent = _check_spent(spent, len(q))
    omegas = _Omegas(q, mask, min_q_range)
    omega = omegas.omega(1.0 - alpha, spent)
    listened = omega[np.arange(len(q)), human]
    actions = np.where(listened, human, omegas.best).astype(np.int64)
    info = {
        "kept": listened.copy(),
        "replaced": np.zeros_like(listened),
        "overridden": ~listened,
        "best_actions": omegas.best.astype(np.int64),
        "omega_alpha": omega,
        "omega_beta": omega.copy(),
    }
    return _finish(actions, info, single, return_info)


def _reddy_rule(
    q_values: Any,
    human_actions: Any,
    alpha: float,
    beta: float | None = None,
    similarity: Any = None,
    allowed: Any = None,
    return_info: bool = False,
    min_q_range: float = 0.0,
    spent: float | np.ndarray = 0.0,
) -> Any:
    """:func:`reddy_arbitrate` under the common signature (``beta`` and ``similarity`` ignored)."""
    return reddy_arbitrate(
        q_values, human_actions, alpha, allowed=allowed, return_info=return_info, min_q_range=min_q_range, spent=spent
    )


#: Arbitration rules by name, all with :func:`arbitrate`'s signature (``"reddy"`` ignores beta and similarity).
ARBITRATION_RULES: dict[str, ArbitrationRule] = {"hrlpc": arbitrate, "reddy": _reddy_rule}


def get_arbitration_rule(rule: str | ArbitrationRule) -> ArbitrationRule:
    """The arbitration function for ``rule``: a name in :data:`ARBITRATION_RULES`, or a callable returned as is.

    :raises ValueError: when the name is unknown
    """
    if callable(rule):
        return rule
    try:
        return ARBITRATION_RULES[rule]
    except (KeyError, TypeError):
        raise ValueError(
            f"Unknown arbitration rule {rule!r}: choose one of {sorted(ARBITRATION_RULES)} or pass a callable."
        ) from None
