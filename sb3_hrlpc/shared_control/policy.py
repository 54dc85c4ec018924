"""The shared-control policy: infer the target from the human's actions, then arbitrate with the agent's Q-values."""

from __future__ import annotations

import importlib.resources
import pathlib
from typing import Any, NamedTuple

import numpy as np
from gymnasium import spaces

from sb3_hrlpc.common.layout import STATE_DIM
from sb3_hrlpc.common.masking import masked_argmax_np
from sb3_hrlpc.constraints.base import PolicyConstraint
from sb3_hrlpc.shared_control.arbitration import (
    CostBudget,
    check_cost_memory,
    check_min_q_range,
    check_thresholds,
    get_arbitration_rule,
)
from sb3_hrlpc.shared_control.intent import default_intent_decoder
from sb3_hrlpc.shared_control.intent.base import UnknownDecoderClassError
from sb3_hrlpc.shared_control.member_view import (
    MemberView,
    arbitration_constraint,
    check_intent_decoder,
    check_override_action,
)
from sb3_hrlpc.shared_control.similarity import lunar_lander_similarity
from sb3_hrlpc.shared_control.trust import OutcomeTrust, check_outcome, check_trust

#: Where the shipped copilot lies inside the package.
PRETRAINED_COPILOT = "data/copilot.zip"


def pretrained_copilot_path() -> pathlib.Path | None:
    """The path of the copilot shipped in the package, or ``None`` when this installation has none."""
    resource = importlib.resources.files("sb3_hrlpc").joinpath(PRETRAINED_COPILOT)
    return pathlib.Path(str(resource)) if resource.is_file() else None


#: The paper's exact arbitration (eq. 5-6) as keyword arguments of :class:`SharedControlPolicy`: ``Omega`` over all
#: actions, an override executes ``a*``, no Q-range floor, no cost budget.
PAPER_ARBITRATION: dict[str, Any] = {
    "arbitration_actions": "all",
    "override_action": "best",
    "min_q_range": 0.0,
    "cost_memory": None,
}


class CopilotState(NamedTuple):
    """``predict``'s state with a cost budget: the decoder's state and ``C_{t-1}`` per env, shape ``(B,)``."""

    decoder: Any
    spent: np.ndarray


class SharedControlPolicy:
    """Shared control at test time: the human flies, the agent assists (the paper's Section "Testing").

    Per step: the intent decoder estimates the target from the history of ``s* = [state; one-hot(a_h)]``
    (:class:`~sb3_hrlpc.envs.SharedAutonomyEnv` observations), the member's Q-values on ``[state; estimate]`` are
    arbitrated with ``a_h`` (:mod:`~sb3_hrlpc.shared_control.arbitration`). ``predict`` has SB3's signature (the
    decoder's state travels in ``state``), so ``evaluate_policy`` runs it unchanged.

    The defaults are the arbitration measured best for a model you trained (alpha 0.6, beta 0.6, an override
    executes the member's own greedy action; ``experiments/results/default_arbitration.md``). The paper's exact rule
    (eq. 6: an override executes ``a*`` over all actions, no floor, no budget) is
    ``SharedControlPolicy(model, alpha, beta, **PAPER_ARBITRATION)``
    (:data:`PAPER_ARBITRATION`).

    :param model: a trained :class:`~sb3_hrlpc.HRLPC` (or ``MaskableQRDQN``/``QRDQN``) on the 9-float observation
    :param alpha: ``alpha`` in [0, 1], the tolerance for suboptimal human actions (``Omega_alpha``)
    :param beta: ``beta`` in [0, 1], the tolerance for dangerous human actions (``Omega_beta``)
    :param intent: an intent decoder (``initial_state``/``step``); ``None``: ``default_intent_decoder()``
    :param similarity: ``rho`` (A x A); ``None``: :func:`~.similarity.lunar_lander_similarity`
    :param member: the assisting HRLPC member (index or name); ``None``: the best active member at construction
    :param rule: ``"hrlpc"`` or ``"reddy"`` (Reddy's alpha, ``beta`` ignored)
    :param arbitration_actions: what the ``Omega`` sets run over (:data:`~.member_view.ARBITRATION_ACTIONS`)
    :param min_q_range: ``m`` >= 0, the Q-range floor in return units; 0 is the paper's rule
    :param override_action: executed on an override (:data:`~.member_view.OVERRIDE_ACTIONS`): ``"member"`` (the
        default: the member's greedy action over ``C_k(s)``) or ``"best"`` (the paper's ``a*``)
    :param cost_memory: ``lambda`` in [0, 1) of a :class:`~.arbitration.CostBudget`; ``None``: no budget. With a
        budget (or the trust's), ``predict``'s ``state`` is a :class:`CopilotState`
    :param trust: an :class:`~.trust.OutcomeTrust` fed by :meth:`observe_outcome` (``"hrlpc"`` rule only);
        ``None``: every episode alike
    """

    def __init__(
        self,
        model: Any,
        alpha: float = 0.6,
        beta: float = 0.6,
        intent: Any | None = None,
        similarity: np.ndarray | None = None,
        member: int | str | None = None,
        rule: str = "hrlpc",
        arbitration_actions: str = "all",
        min_q_range: float = 0.0,
        override_action: str = "member",
        cost_memory: float | None = None,
        trust: OutcomeTrust | None = None,
    ) -> None:
        if intent is not None:  # before the model: a decoder passed wrongly says so whatever the model
            check_intent_decoder(intent)
        self.override_action = check_override_action(override_action)
        self.arbitration_actions = arbitration_actions
        self.min_q_range = check_min_q_range(min_q_range)
        self.cost_memory = check_cost_memory(cost_memory)
        self.budget = None if self.cost_memory is None else CostBudget(self.cost_memory)
        self._rule = get_arbitration_rule(rule)
        self.rule = rule
        self.alpha, self.beta = check_thresholds(alpha, beta, rule)
        self.trust = check_trust(trust, rule)
        #: the cost budget of the cautious rows (the trust's ``cost_memory``), or None
        self.cautious_budget = None if trust is None or trust.cost_memory is None else CostBudget(trust.cost_memory)
        self.model = model
        self.view = MemberView(model, member)
        #: the constraint whose actions the Omega sets run over (``arbitration_actions``)
        self.arbitration_constraint = arbitration_constraint(model, self.view.constraint, arbitration_actions)
        self.n_actions = int(model.action_space.n)
        self.similarity = lunar_lander_similarity() if similarity is None else np.asarray(similarity, dtype=float)
        if self.similarity.shape != (self.n_actions, self.n_actions):
            raise ValueError(
                f"similarity (rho) must be a {self.n_actions} x {self.n_actions} matrix, one row and column per action "
                f"of the model, got shape {self.similarity.shape}."
            )
        self.intent = default_intent_decoder() if intent is None else check_intent_decoder(intent)
        decoder_actions = getattr(self.intent, "n_actions", self.n_actions)
        if decoder_actions != self.n_actions:
            raise ValueError(
                f"The intent decoder reads a one-hot of {decoder_actions} pilot actions, the model has "
                f"{self.n_actions} actions: build the decoder with n_actions={self.n_actions}."
            )
        #: diagnostics of the latest :meth:`predict` per env: the rule's info, ``cautious``, ``unbudgeted``,
        #: ``target_estimate``, ``human_actions`` and, with a cost budget, ``spent``
        self.last_info: dict[str, np.ndarray] = {}
        #: for :meth:`observe_outcome`: the decoder's state and the lander's x after the last ``predict``
        self._last_decoder_state: Any = None
        self._last_x: np.ndarray | None = None
        #: per environment, the current episode's steps and those on which the human's own action was executed
        self._steps, self._human_steps = np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)

    @property
    def member(self) -> int | str | None:
        """The assisting member's name (HRLPC) or ``None``."""
        return self.view.member

    @property
    def constraint(self) -> PolicyConstraint:
        """The assisting member's policy constraint, honoured at test time too."""
        return self.view.constraint

    def _check_observation(self, observation: np.ndarray) -> tuple[np.ndarray, bool]:
        observation = np.asarray(observation, dtype=np.float32)
        single = observation.ndim == 1
        batch = observation[None] if single else observation
        expected = STATE_DIM + self.n_actions
        if batch.ndim != 2 or batch.shape[1] != expected:
            raise ValueError(
                f"SharedControlPolicy expects SharedAutonomyEnv observations of shape ({expected},) or (B, {expected}) "
                f"(8 state values and a one-hot of the human's action), got {observation.shape}. Wrap the env in "
                "sb3_hrlpc.envs.SharedAutonomyEnv(env, pilot)."
            )
        return batch, single

    def predict(
        self,
        observation: np.ndarray,
        state: Any | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        """Arbitrated actions for a batch of ``SharedAutonomyEnv`` observations.

        :param observation: ``(B, 8 + A)`` or ``(8 + A,)`` observations ``s*``
        :param state: what the previous call returned (``None`` starts fresh)
        :param episode_start: ``(B,)`` True where an episode starts (the decoder forgets its history there)
        :param deterministic: kept for SB3 compatibility; arbitration is deterministic
        :return: the actions (``(B,)``, or a scalar-shaped array for one observation) and the new state
        """
        batch, single = self._check_observation(observation)
        n = len(batch)
        if state is None:
            state = self.initial_state(n)
            episode_start = np.ones(n, dtype=bool)
        episode_start = np.zeros(n, dtype=bool) if episode_start is None else np.asarray(episode_start, dtype=bool)
        if self._tracks_budget and not isinstance(state, CopilotState):
            raise TypeError(
                f"This copilot has a cost budget (cost_memory={self.cost_memory}, trust={self.trust}): pass the state "
                f"its predict returned (a CopilotState) or None, not {type(state).__name__}."
            )
        decoder_state, spent = (state.decoder, state.spent) if self._tracks_budget else (state, None)
        target, decoder_state = self.intent.step(batch, decoder_state, episode_start)
        self._last_decoder_state, self._last_x = decoder_state, batch[:, 0].copy()
        human = batch[:, STATE_DIM:].argmax(axis=1)
        agent_obs = np.concatenate([batch[:, :STATE_DIM], np.asarray(target, dtype=np.float32)[:, None]], axis=1)
        q_values = self.view.q_values(agent_obs)
        allowed = self.arbitration_constraint.mask(agent_obs)
        spent = None if spent is None else np.where(episode_start, 0.0, spent)
        cautious = np.zeros(n, dtype=bool) if self.trust is None else self.trust.rows(n).copy()
        unbudgeted = np.zeros(n, dtype=bool) if self.trust is None else self.trust.unbudgeted_rows(n).copy()
        own = None  # the member's greedy action, computed only where an override may execute it
        if self.override_action == "member" or cautious.any():
            own = masked_argmax_np(q_values, self.constraint.mask(agent_obs))
        actions, info = np.empty(n, dtype=np.int64), {}
        next_spent = None if spent is None else np.zeros(n)
        # one rule call per mode: trusted rows with the copilot's budget, proven rows without it, cautious rows
        modes = (
            (~cautious & ~unbudgeted, self.budget, False),
            (unbudgeted, None, False),
            (cautious, self.cautious_budget, True),
        )
        for mask, budget, flag in modes:
            rows = np.flatnonzero(mask)
            if not len(rows):
                continue
            row_spent = None if budget is None else spent[rows]
            part, part_info = self._arbitrate(rows, q_values, human, allowed, own, row_spent, cautious=flag)
            actions[rows] = part
            for key, value in part_info.items():
                info.setdefault(key, np.zeros((n, *value.shape[1:]), dtype=value.dtype))[rows] = value
            if budget is not None:
                q_rows = np.where(allowed[rows], q_values[rows], 0.0)
                next_spent[rows] = budget.spend(row_spent, q_rows, part_info["best_actions"], part)
        info["cautious"], info["unbudgeted"] = cautious, unbudgeted
        if len(self._steps) != n:
            self._steps, self._human_steps = np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int64)
        self._steps = np.where(episode_start, 0, self._steps) + 1
        self._human_steps = np.where(episode_start, 0, self._human_steps) + (actions == human)
        extra = {} if spent is None else {"spent": spent}
        self.last_info = {**info, **extra, "target_estimate": np.asarray(target), "human_actions": human}
        if spent is None:
            return (actions[0] if single else actions), decoder_state
        return (actions[0] if single else actions), CopilotState(decoder_state, next_spent)

    @property
    def _tracks_budget(self) -> bool:
        """Whether ``predict``'s state carries a spent budget (the copilot's own, or its cautious rows')."""
        return self.budget is not None or self.cautious_budget is not None

    def _arbitrate(
        self,
        rows: np.ndarray,
        q_values: np.ndarray,
        human: np.ndarray,
        allowed: np.ndarray,
        own: np.ndarray | None,
        spent: np.ndarray | None,
        cautious: bool,
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """The rule on ``rows`` with the copilot's settings (``cautious``: its trust's)."""
        if cautious:
            beta, floor, override = self.trust.beta, self.trust.min_q_range, "member"
        else:
            beta, floor, override = self.beta, self.min_q_range, self.override_action
        kwargs = {"similarity": self.similarity, "allowed": allowed[rows], "return_info": True, "min_q_range": floor}
        if spent is not None:
            kwargs["spent"] = spent
        actions, info = self._rule(q_values[rows], human[rows], self.alpha, beta, **kwargs)
        actions = np.asarray(actions, dtype=np.int64)
        if override == "member":
            actions = np.where(info["overridden"], own[rows], actions)
            # the member's own action can be the human's: then the human's action was executed after all
            kept = actions == human[rows]
            info = {**info, "kept": kept, "overridden": info["overridden"] & ~kept}
        return actions, info

    def observe_outcome(self, outcome: str, env: int = 0) -> bool:
        """Tell the copilot how the episode of environment ``env`` just ended (``info["outcome"]``).

        The :attr:`trust` observes it, and a decoder with ``observe_outcome(state, env, outcome, landing_x,
        human_share)`` is called with its state after the last step, the lander's x and the share of steps that
        executed ``a_h``.

        :param outcome: one of :data:`sb3_hrlpc.envs.OUTCOMES`
        :param env: the environment's index
        :return: whether the copilot now flies environment ``env`` cautiously
        :raises ValueError: for anything but one of the env's outcomes
        """
        check_outcome(outcome)
        if self._last_x is not None and not 0 <= env < len(self._last_x):
            raise IndexError(f"env {env} is outside the {len(self._last_x)} environments of the latest predict.")
        remember = getattr(self.intent, "observe_outcome", None)
        if remember is not None and self._last_decoder_state is not None:
            share = self._human_steps[env] / self._steps[env] if env < len(self._steps) and self._steps[env] else np.nan
            remember(self._last_decoder_state, env, outcome, float(self._last_x[env]), human_share=float(share))
        return False if self.trust is None else self.trust.observe(outcome, env)

    @property
    def learns_from_outcomes(self) -> bool:
        """Whether :meth:`observe_outcome` changes anything: a trust, or a decoder that remembers pilots."""
        return self.trust is not None or bool(getattr(self.intent, "remember_pilots", False))

    def reset_pilots(self, n_envs: int = 1) -> None:
        """Forget what was learned from outcomes about the pilots of ``n_envs`` environments (new people)."""
        if self.trust is not None:
            self.trust.reset(n_envs)
        if hasattr(self.intent, "forget_pilots"):
            self.intent.forget_pilots(n_envs)

    def initial_state(self, n_envs: int) -> Any:
        """The state ``predict`` starts ``n_envs`` episodes from (a :class:`CopilotState` with a budget)."""
        decoder_state = self.intent.initial_state(n_envs)
        return CopilotState(decoder_state, np.zeros(n_envs)) if self._tracks_budget else decoder_state

    def save(self, path: str | pathlib.Path) -> pathlib.Path:
        """Save the copilot (atomically) in the safe format of :mod:`~sb3_hrlpc.shared_control.copilot_file`.

        :param path: the file to write (conventionally ``*.zip``)
        :return: the path written
        :raises CopilotFileError: when a part cannot be saved without pickle
        """
        from sb3_hrlpc.shared_control import copilot_file, member_network
        from sb3_hrlpc.version import __version__

        check_thresholds(self.alpha, self.beta, self.rule)  # set after construction: never write a file load refuses
        network = member_network.member_network(self.model, self.view.member)
        tensors = member_network.network_tensors(network)
        settings = ("alpha", "beta", "rule", "min_q_range", "override_action", "cost_memory")
        config = {
            "sb3_hrlpc_version": __version__,
            **{name: getattr(self, name) for name in settings},
            "trust": None if self.trust is None else self.trust.to_dict(),
            "member": self.constraint.name,
            "constraint": copilot_file.constraint_to_json(self.constraint),
            "arbitration_actions": self.arbitration_actions,
            "arbitration_constraint": copilot_file.constraint_to_json(self.arbitration_constraint),
            "decoder": copilot_file.decoder_to_json(self.intent, tensors),
            "similarity": np.asarray(self.similarity, dtype=float).tolist(),
            "observation_space": copilot_file.space_to_json(self.model.observation_space),
            "action_space": {"n": self.n_actions},
            "network": network.architecture(),
        }
        return copilot_file.write_copilot(path, config, tensors)

    @classmethod
    def load(cls, path: str | pathlib.Path, device: str = "auto", **overrides: Any) -> SharedControlPolicy:
        """Load a copilot saved by :meth:`save` (nothing unpickled or imported); keyword arguments of the
        constructor other than ``model`` and ``arbitration_actions`` override the saved values.

        :param path: the copilot file
        :param device: unused (the network runs on the CPU); kept for SB3's signature
        :raises FileNotFoundError: when the file does not exist
        :raises CopilotFileError: (a ``ValueError``) when it is not a copilot file, is damaged or is a pickle
        """
        from sb3_hrlpc.shared_control import copilot_file, member_network

        if "arbitration_actions" in overrides:
            raise TypeError(
                "arbitration_actions cannot be changed on load: the file holds only the assisting member, not the "
                "constraints the Omega sets would run over. Build the copilot from the trained model instead: "
                "SharedControlPolicy(model, alpha, beta, arbitration_actions=...)."
            )
        config, tensors = copilot_file.read_copilot(path)
        try:
            network = member_network.network_from_json(config["network"], tensors)
            constraint = copilot_file.constraint_from_json(config["constraint"])
            observation_space = copilot_file.space_from_json(config["observation_space"])
            action_space = spaces.Discrete(int(config["action_space"]["n"]))
            model = member_network.AssistingMember(network, constraint, observation_space, action_space)
            kwargs: dict[str, Any] = {
                "alpha": float(config["alpha"]),
                "beta": float(config["beta"]),
                "similarity": np.asarray(config["similarity"], dtype=float),
                "rule": str(config["rule"]),
                "min_q_range": float(config.get("min_q_range", 0.0)),  # files before the floor: the paper's rule
                # files before these options: the paper's override action, no cost budget
                "override_action": str(config.get("override_action", "best")),
                "cost_memory": config.get("cost_memory"),
                "trust": None if config.get("trust") is None else OutcomeTrust.from_dict(config["trust"]),
            }
            if "intent" not in overrides:
                kwargs["intent"] = copilot_file.decoder_from_json(config["decoder"], tensors)
        except copilot_file.CopilotFileError as e:
            raise copilot_file.CopilotFileError(f"{path}: {e}") from e
        except UnknownDecoderClassError as e:  # not damaged: the user's decoder module is not imported yet
            raise copilot_file.CopilotFileError(
                f"{path}: its intent decoder is a {e.name}, a class this process has not defined. Decoders register "
                "themselves when their class is defined: import the module that defines it before loading, or pass "
                "intent=... to SharedControlPolicy.load."
            ) from None
        except (KeyError, TypeError, ValueError) as e:
            raise copilot_file.CopilotFileError(
                f"{path} is a damaged copilot file: its configuration is incomplete or wrong ({type(e).__name__}: "
                f"{e}); save it again with SharedControlPolicy.save()."
            ) from e
        kwargs.update(overrides)
        policy = cls(model, **kwargs)
        if "arbitration_constraint" in config:  # "supported" needs the union of members the file does not hold
            policy.arbitration_actions = str(config["arbitration_actions"])
            policy.arbitration_constraint = copilot_file.constraint_from_json(config["arbitration_constraint"])
        return policy

    @classmethod
    def pretrained(cls, **overrides: Any) -> SharedControlPolicy:
        """The copilot shipped with sb3_hrlpc (``sb3_hrlpc/data/copilot.zip``; how it was made:
        ``sb3_hrlpc/data/README.md``); ``overrides`` as for :meth:`load`.

        :raises FileNotFoundError: when this installation holds no shipped copilot
        """
        path = pretrained_copilot_path()
        if path is None:
            raise FileNotFoundError(
                "This installation of sb3_hrlpc ships no pretrained copilot (sb3_hrlpc/data/copilot.zip is missing). "
                "Train one (hrlpc train, then SharedControlPolicy(model, alpha, beta).save(path)) and load it with "
                "SharedControlPolicy.load(path), or reinstall sb3_hrlpc from a release that includes it."
            )
        return cls.load(path, **overrides)

    def __repr__(self) -> str:
        return (
            f"SharedControlPolicy(member={self.member!r}, alpha={self.alpha}, beta={self.beta}, rule={self.rule!r}, "
            f"min_q_range={self.min_q_range:g}, override_action={self.override_action!r}, "
            f"cost_memory={self.cost_memory}, "
            + ("" if self.trust is None else f"trust={self.trust!r}, ")
            + f"intent={type(self.intent).__name__})"
        )
