"""The copilot's trust in its pilot, learned from how the pilot's episodes end.

The arbitration judges the human one step at a time, but some pilots' mistakes only show over many steps (a pilot
who reacts late crashes by many cheap mistakes); the outcome of their episodes tells them apart. Per environment
(one person each), :class:`OutcomeTrust` is:

- **trusting** (at the start): the copilot's own settings; with ``relax_budget``, a *proven* pilot (last episode
  landed on the target) is flown without the copilot's cost budget;
- **cautious** after an episode that did not land on the target: ``a_h`` is honoured only in ``Omega_beta_c``
  (floor ``m_c``, budget ``lambda_c`` if given), and an override executes the member's own greedy action;
- trusting again after ``patience`` landings in a row while cautious (``None``: never);
- with ``probation`` ``k``: after ``k`` cautious episodes the next is a trusted *trial*; a failed trial doubles the
  wait (only a trusted episode tells a skilled pilot's rare failure from a weak pilot's habit).

A copilot never told an outcome (SB3's ``evaluate_policy``) flies as without a trust::

    policy = SharedControlPolicy(model, alpha=0.6, beta=0.6, trust=OutcomeTrust(beta=0.9))
    policy.observe_outcome(info["outcome"])        # after each episode (env 0), or env=i for env i

Measured: ``experiments/results/trust.md``, ``experiments/results/trust_signal.md``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from sb3_hrlpc.common.layout import OUTCOMES
from sb3_hrlpc.shared_control.arbitration import _check_fraction, check_cost_memory, check_min_q_range

#: The outcome that counts as a success (landed on the target; ``sb3_hrlpc.envs.OUTCOMES``).
SUCCESS = "landed"


def check_outcome(outcome: Any) -> str:
    """``outcome`` if it is one of the env's outcomes (``info["outcome"]`` at an episode's end), else a ValueError."""
    if not isinstance(outcome, str) or outcome not in OUTCOMES:
        raise ValueError(
            f"outcome must be one of {OUTCOMES}, the env's info['outcome'] at an episode's end, got {outcome!r} "
            "(info['is_success'] is not enough: a landing beside the pad and a crash teach different things)."
        )
    return outcome


def check_trust(trust: Any, rule: Any) -> Any:
    """Return ``trust`` if it is ``None`` or an :class:`OutcomeTrust` under the ``"hrlpc"`` rule; raise otherwise."""
    if trust is not None and not isinstance(trust, OutcomeTrust):
        raise TypeError(f"trust must be an OutcomeTrust or None, got {trust!r}.")
    if trust is not None and rule != "hrlpc":
        raise ValueError(
            f"trust needs the 'hrlpc' rule (its cautious beta is HRLPC's beta), got rule={rule!r}: use "
            "rule='hrlpc', or go without a trust (trust=None)."
        )
    return trust


#: The settings :meth:`OutcomeTrust.to_dict` stores, in this order.
_SETTINGS = ("beta", "min_q_range", "patience", "cost_memory", "relax_budget", "probation")


def _count_or_none(value: Any, name: str, meaning: str, none: str) -> int | None:
    if value is not None and (isinstance(value, bool) or int(value) != value or value < 1):
        raise ValueError(f"{name} must be a positive integer ({meaning}) or None ({none}), got {value!r}.")
    return None if value is None else int(value)


class OutcomeTrust:
    """Trusting or cautious, per environment, from the outcomes of the pilot's episodes (module docstring).

    :param beta: ``beta_c`` in [0, 1], the copilot's ``beta`` while cautious
    :param min_q_range: ``m_c`` >= 0, the Q-range floor while cautious (0: the paper's rule)
    :param patience: landed episodes in a row after which a cautious copilot trusts again; ``None``: never
    :param cost_memory: ``lambda_c`` in [0, 1), the cost budget's memory while cautious; ``None``: no budget
    :param relax_budget: fly a proven pilot without the copilot's own cost budget (``docs/results.md``)
    :param probation: cautious episodes before a trusted trial (doubled after each failed one); ``None``: no trials
    :param n_envs: number of environments (one pilot each) tracked from the start
    """

    def __init__(
        self,
        beta: float = 0.9,
        min_q_range: float = 0.0,
        patience: int | None = None,
        cost_memory: float | None = None,
        relax_budget: bool = False,
        probation: int | None = None,
        n_envs: int = 1,
    ) -> None:
        self.beta = _check_fraction(beta, "beta", "the cautious copilot's tolerance for dangerous human actions")
        self.min_q_range = check_min_q_range(min_q_range)
        self.patience = _count_or_none(patience, "patience", "episodes", "never trust again")
        self.probation = _count_or_none(probation, "probation", "cautious episodes before a trusted trial", "no trials")
        self.cost_memory = check_cost_memory(cost_memory)
        if not isinstance(relax_budget, (bool, np.bool_)):
            raise ValueError(f"relax_budget must be True or False, got {relax_budget!r}.")
        self.relax_budget = bool(relax_budget)
        self.reset(n_envs)

    def reset(self, n_envs: int = 1) -> None:
        """Trust every pilot again, for ``n_envs`` environments (a new person, or a new evaluation)."""
        if int(n_envs) < 1:
            raise ValueError(f"n_envs must be >= 1, got {n_envs}.")
        #: ``(n_envs,)`` True where the copilot is cautious
        self.cautious = np.zeros(int(n_envs), dtype=bool)
        #: ``(n_envs,)`` True where the pilot's last episode landed on the target and the copilot trusts it
        self.proven = np.zeros(int(n_envs), dtype=bool)
        self._landed_in_a_row = np.zeros(int(n_envs), dtype=np.int64)
        #: ``(n_envs,)`` True where the next (trusted) episode is a trial after a probation
        self.on_trial = np.zeros(int(n_envs), dtype=bool)
        self._cautious_episodes = np.zeros(int(n_envs), dtype=np.int64)
        self._wait = np.full(int(n_envs), self.probation or 0, dtype=np.int64)

    def rows(self, n: int) -> np.ndarray:
        """Which of ``n`` environments are flown cautiously (a new number of environments starts them trusting)."""
        if len(self.cautious) != n:
            self.reset(n)
        return self.cautious

    def unbudgeted_rows(self, n: int) -> np.ndarray:
        """Which of ``n`` environments are flown without the copilot's own budget (proven, with ``relax_budget``)."""
        self.rows(n)
        return self.proven & ~self.cautious if self.relax_budget else np.zeros(n, dtype=bool)

    def observe(self, outcome: str, env: int = 0) -> bool:
        """Record how an episode of environment ``env`` ended (``info["outcome"]``); return whether now cautious."""
        if not 0 <= int(env) < len(self.cautious):
            raise IndexError(f"env {env} is outside the {len(self.cautious)} environments the trust tracks.")
        check_outcome(outcome)
        if not self.cautious[env]:  # a trusted episode (a trial where on_trial)
            if outcome != SUCCESS:
                self.cautious[env], self.proven[env] = True, False
                self._landed_in_a_row[env] = self._cautious_episodes[env] = 0
                if self.on_trial[env]:
                    self._wait[env] *= 2
            else:
                self.proven[env] = True
            self.on_trial[env] = False
            return bool(self.cautious[env])
        self._cautious_episodes[env] += 1
        self._landed_in_a_row[env] = self._landed_in_a_row[env] + 1 if outcome == SUCCESS else 0
        if self.patience is not None and self._landed_in_a_row[env] >= self.patience:
            self.cautious[env], self.proven[env], self._landed_in_a_row[env] = False, True, 0
        elif self.probation is not None and self._cautious_episodes[env] >= self._wait[env]:
            self.cautious[env], self.on_trial[env] = False, True
        return bool(self.cautious[env])

    def to_dict(self) -> dict[str, Any]:
        """The settings (not the per-pilot state) as plain JSON values."""
        return {name: getattr(self, name) for name in _SETTINGS}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> OutcomeTrust:
        """Rebuild from :meth:`to_dict`'s output."""
        return cls(
            beta=data["beta"],
            min_q_range=data["min_q_range"],
            patience=data["patience"],
            cost_memory=data.get("cost_memory"),  # settings written before the cautious budget: none
            relax_budget=data.get("relax_budget", False),  # and before the relaxed budget: kept
            probation=data.get("probation"),  # and before trials: none
        )

    def __repr__(self) -> str:
        return (
            f"OutcomeTrust(beta={self.beta}, min_q_range={self.min_q_range:g}, patience={self.patience}, "
            f"cost_memory={self.cost_memory}, relax_budget={self.relax_budget}, probation={self.probation})"
        )


__all__ = ["OutcomeTrust", "SUCCESS", "check_outcome", "check_trust"]
