"""The copilot's trust in its pilot, learned from how the pilot's episodes end.

The arbitration judges the human one step at a time. Some pilots' mistakes only show over many steps: a pilot who
reacts late keeps proposing actions that each cost little, and crashes (``docs/results.md``, the late pilot). No
setting of the thresholds serves both kinds of pilot: the tolerance a skilled pilot needs lets the late pilot's
mistakes through, and the caution the late pilot needs overrides the skilled pilot on most steps. What separates
them is the outcome of their episodes, which the copilot sees at every episode's end (it is also HRLPC's human
feedback signal during training).

:class:`OutcomeTrust` keeps, per environment (one person flies in each), whether the copilot trusts its pilot:

- **trusting** (every pilot starts so): the copilot arbitrates with its own settings; with ``relax_budget``, a pilot
  whose last episode landed on the target (a *proven* pilot) is flown without the copilot's cost budget, and a pilot
  the copilot has heard nothing about yet keeps it;
- **cautious**: after an episode that did not end landed on the target, the copilot listens to the human only when
  ``a_h`` is in ``Omega_beta_c`` measured over the raw Q-range (floor ``m_c``, 0 by default: the paper's rule), with
  a cost budget of memory ``lambda_c`` if one is given, and, when it overrides, executes the assisting member's own
  greedy action (``override_action="member"``);
- after ``patience`` landed episodes in a row while cautious it trusts again (``None``: it stays cautious);
- with ``probation`` ``k``, after ``k`` cautious episodes the next episode is a trusted *trial*: if it lands, the
  copilot trusts the pilot again; if not, it is cautious once more and waits twice as many episodes before the next
  trial. While cautious, the landings are mostly the copilot's doing (it flies wherever the human's action is not
  the best), and the human's proposals pass the trusting arbitration on 0.89-0.98 of the steps for weak and skilled
  pilots alike (``experiments/results/trust_signal.md``), so only a trusted episode tells a skilled pilot's rare
  failure from a weak pilot's habit; the doubling keeps the weak pilot's trials rare.

A copilot that is never told an outcome (SB3's ``evaluate_policy`` does not tell it) flies every pilot with its own
settings, as it would without a trust.

    trust = OutcomeTrust(beta=0.9, patience=None)
    policy = SharedControlPolicy(model, alpha=0.6, beta=0.6, trust=trust)
    ... fly an episode with policy.predict ...
    policy.observe_outcome(info["outcome"])        # after each episode (env 0), or env=i for env i

Measured in ``experiments/trust.py`` (``experiments/results/trust.md``).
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


class OutcomeTrust:
    """Trusting or cautious, per environment, from the outcomes of the pilot's episodes (module docstring).

    :param beta: ``beta_c`` in [0, 1], the copilot's ``beta`` while cautious (the human is listened to only when
        ``a_h`` is in ``Omega_beta_c``)
    :param min_q_range: ``m_c`` >= 0, the Q-range floor while cautious (0: the paper's rule)
    :param patience: landed episodes in a row after which a cautious copilot trusts again; ``None``: never
    :param probation: cautious episodes after which the next episode is a trusted trial (the wait doubles after
        each failed trial); ``None``: no trials
    :param cost_memory: ``lambda_c`` in [0, 1), the cost budget's memory while cautious
        (:class:`~sb3_hrlpc.shared_control.arbitration.CostBudget`); ``None``: no budget while cautious
    :param relax_budget: fly a proven pilot (its last episode landed) without the copilot's own cost budget. The
        budget reads a skilled pilot of another style as repeated cheap mistakes (``docs/results.md``, pilots of
        other designs); a landing is the evidence that the pilot does not need it. False: every trusted pilot keeps it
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
        if patience is not None and (isinstance(patience, bool) or int(patience) != patience or patience < 1):
            raise ValueError(
                f"patience must be a positive integer (episodes) or None (never trust again), got {patience!r}."
            )
        self.patience = None if patience is None else int(patience)
        if probation is not None and (isinstance(probation, bool) or int(probation) != probation or probation < 1):
            raise ValueError(
                f"probation must be a positive integer (cautious episodes before a trusted trial) or None (no "
                f"trials), got {probation!r}."
            )
        self.probation = None if probation is None else int(probation)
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
        """Which of ``n`` environments are flown without the copilot's own cost budget (``relax_budget``: the
        proven pilots; none otherwise)."""
        self.rows(n)
        return self.proven & ~self.cautious if self.relax_budget else np.zeros(n, dtype=bool)

    def observe(self, outcome: str, env: int = 0) -> bool:
        """Record how an episode of environment ``env`` ended; return whether the copilot is cautious now.

        :param outcome: the env's ``info["outcome"]`` (``"landed"`` is a success, anything else a failure)
        :param env: the environment's index
        """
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
        return {
            "beta": self.beta,
            "min_q_range": self.min_q_range,
            "patience": self.patience,
            "cost_memory": self.cost_memory,
            "relax_budget": self.relax_budget,
            "probation": self.probation,
        }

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


__all__ = ["OutcomeTrust", "SUCCESS", "check_outcome"]
