"""The part of a trained model that a copilot uses (one member's Q-values and constraint), the actions its
arbitration weighs, and the checks of a copilot's parts."""

from __future__ import annotations

import os
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces

from sb3_hrlpc.common.layout import OBS_DIM
from sb3_hrlpc.constraints.base import PolicyConstraint, Unconstrained
from sb3_hrlpc.constraints.combine import UnionConstraint

#: What the ``Omega`` sets (and ``a*``, ``a'``) run over: the member's ``C_k(s)``, the union of the active members'
#: constraints, or every action (the paper's eqs. 5-6; why it is the default: ``docs/results.md``).
ARBITRATION_ACTIONS = ("constraint", "supported", "all")


def check_arbitration_actions(value: Any) -> str:
    """Validate ``arbitration_actions`` (one of :data:`ARBITRATION_ACTIONS`) and return it."""
    if value not in ARBITRATION_ACTIONS:
        raise ValueError(f"arbitration_actions must be one of {ARBITRATION_ACTIONS}, got {value!r}.")
    return value


def arbitration_constraint(model: Any, member_constraint: PolicyConstraint, over: str) -> PolicyConstraint:
    """The constraint whose actions the arbitration weighs.

    :param model: the trained model (an HRLPC model's active members make the ``"supported"`` union)
    :param member_constraint: the assisting member's constraint ``C_k``
    :param over: one of :data:`ARBITRATION_ACTIONS`
    :raises ValueError: for anything else
    """
    if check_arbitration_actions(over) == "all":
        return Unconstrained(member_constraint.n_actions)
    if over == "supported" and hasattr(model, "members"):
        active = [m.constraint for m in model.members if m.active]
        if any(isinstance(c, Unconstrained) for c in active):
            return Unconstrained(member_constraint.n_actions)
        return active[0] if len(active) == 1 else UnionConstraint(active, name="active members")
    return member_constraint


class MemberView:
    """One member's Q-values and constraint, of an :class:`~sb3_hrlpc.HRLPC` or an sb3-contrib QR-DQN model (Q-values:
    the mean over quantiles).

    :param model: the trained model
    :param member: the HRLPC member (index or name; ``None``: the best active member, unknown: the model's
        ``KeyError`` / ``IndexError``); must be ``None`` for other models
    :raises TypeError: for something that is not such a model (a copilot included)
    :raises ValueError: for a model of other spaces, or a member of a non-HRLPC model
    """

    def __init__(self, model: Any, member: int | str | None) -> None:
        if isinstance(getattr(model, "view", None), MemberView):  # a SharedControlPolicy
            raise TypeError(
                "Got a copilot (SharedControlPolicy) where its trained model is needed: pass copilot.model, or, to "
                "tune a copilot, sb3_hrlpc.tuning.tune_copilot(copilot, ...)."
            )
        is_hrlpc = hasattr(model, "members") and hasattr(model, "q_values")
        is_qrdqn = hasattr(getattr(model, "policy", None), "quantile_net") and hasattr(model, "action_space")
        if not (is_hrlpc or is_qrdqn):
            raise TypeError(wrong_model_message(model))
        check_model_spaces(model)
        self.model = model
        if is_hrlpc:
            record = model.members[model.member_index(member)]
            self.member: int | str | None = record.name
            self.constraint: PolicyConstraint = record.constraint
        else:
            if member is not None:
                raise ValueError(
                    f"member={member!r} is only meaningful for an HRLPC model, got {type(model).__name__}."
                )
            self.member = None
            self.constraint = getattr(model, "constraint", None) or Unconstrained(int(model.action_space.n))

    def q_values(self, observations: np.ndarray) -> np.ndarray:
        """The member's Q-values ``(B, A)``."""
        if hasattr(self.model, "members"):
            return np.asarray(self.model.q_values(observations, member=self.member))
        policy = self.model.policy
        with th.no_grad():
            obs_tensor, _ = policy.obs_to_tensor(observations)
            return policy.quantile_net(obs_tensor).mean(dim=1).cpu().numpy()


def wrong_model_message(model: Any) -> str:
    """What to say when ``model`` is not a trained model a copilot can use."""
    if isinstance(model, (str, os.PathLike)):
        hint = " (a path: load it first, HRLPC.load(path))"
    elif callable(getattr(model, "step", None)) and callable(getattr(model, "reset", None)):
        hint = " (an environment: pass the model trained on it, for example HRLPC('MlpPolicy', env, ...).learn(...))"
    else:
        hint = ""
    return (
        f"model must be a trained HRLPC, MaskableQRDQN or QRDQN model (for example HRLPC.load(path)), got "
        f"{type(model).__name__}{hint}."
    )


def check_model_spaces(model: Any) -> None:
    """Refuse a model that does not act on :class:`~sb3_hrlpc.envs.LunarLanderTarget`'s ``OBS_DIM`` floats with
    ``Discrete`` actions (the copilot rebuilds that observation from the decoded target).

    :raises ValueError: naming the model's spaces and what to train instead
    """
    space = getattr(model, "observation_space", None)  # every SB3 model has one; a stand-in may not
    shape = None if space is None else space.shape
    if not isinstance(getattr(model, "action_space", None), spaces.Discrete) or shape not in (None, (OBS_DIM,)):
        raise ValueError(
            f"The copilot's model must act on sb3_hrlpc/LunarLanderTarget-v0's observation ({OBS_DIM} floats: the "
            f"8 state values and the target's x) with Discrete actions; this {type(model).__name__} has observations "
            f"of shape {shape} and actions {getattr(model, 'action_space', None)}. Train it on "
            "gym.make('sb3_hrlpc/LunarLanderTarget-v0') (hrlpc train, or the README's example)."
        )


def check_intent_decoder(intent: Any) -> Any:
    """Return ``intent`` if it has ``initial_state`` and ``step``; raise a ``TypeError`` otherwise."""
    if callable(getattr(intent, "initial_state", None)) and callable(getattr(intent, "step", None)):
        return intent
    hint = "Pass an IntentDecoder (for example default_intent_decoder()), or None for the default."
    if isinstance(intent, tuple) and intent and callable(getattr(intent[0], "step", None)):
        hint = "calibrate_intent_decoder returns (decoder, history): pass its first element."
    what = type(intent).__name__
    raise TypeError(f"intent must be an intent decoder with initial_state and step, got {what}. {hint}")


#: What :class:`SharedControlPolicy` executes when it overrides the human (``override_action``).
OVERRIDE_ACTIONS = ("best", "member")


def check_override_action(value: Any) -> str:
    """Validate ``override_action`` (one of :data:`OVERRIDE_ACTIONS`) and return it."""
    if value not in OVERRIDE_ACTIONS:
        raise ValueError(f"override_action must be one of {OVERRIDE_ACTIONS}, got {value!r}.")
    return value
