"""The Optuna objective that tunes the arbitration thresholds alpha and beta of shared control."""

from __future__ import annotations

import hashlib
import json
import numbers
import os
import socket
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any

import numpy as np
import optuna

from sb3_hrlpc.shared_control.arbitration import ARBITRATION_RULES, check_cost_memory, check_min_q_range
from sb3_hrlpc.shared_control.evaluation import evaluate_shared_control, named_pilots
from sb3_hrlpc.shared_control.intent import default_intent_decoder
from sb3_hrlpc.shared_control.policy import MemberView, SharedControlPolicy, check_override_action
from sb3_hrlpc.shared_control.trust import OutcomeTrust

#: The study's user attribute that records the objective's set-up (:func:`check_study_config`).
CONFIG_ATTR = "objective"


def _check_range(value: Sequence[float], name: str) -> tuple[float, float]:
    try:
        low, high = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a pair (low, high), got {value!r}.") from None
    if not 0.0 <= low <= high <= 1.0:
        raise ValueError(f"{name} must satisfy 0 <= low <= high <= 1 (thresholds are fractions), got {value!r}.")
    return low, high


def _check_floor_range(value: Sequence[float]) -> tuple[float, float]:
    try:
        low, high = (check_min_q_range(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(
            f"min_q_range must be a number >= 0 (fixed) or a (low, high) pair of them (tuned), got {value!r}."
        ) from None
    if low > high:
        raise ValueError(f"min_q_range range must have low <= high, got {value!r}.")
    return low, high


def shared_control_score(win_rate: float, crash_rate: float, crash_weight: float) -> float:
    """The tuning score: ``win_rate - crash_weight * crash_rate`` (higher is better).

    :param win_rate: fraction of episodes that landed on the target (mean over pilots)
    :param crash_rate: fraction of episodes that crashed (mean over pilots)
    :param crash_weight: how much a crash costs, in wins
    """
    return float(win_rate) - float(crash_weight) * float(crash_rate)


def check_study_config(study: optuna.Study, config: dict[str, Any]) -> None:
    """Record the objective's set-up in the study, or check that it is the one recorded there.

    Every worker of a study must score trials the same way (same pilots, seeds, episodes, weights), and
    :func:`~sb3_hrlpc.tuning.best_shared_control` builds the copilot from this record (rule, member, floor, trust).
    The objectives call it at each trial, so a study run with plain ``study.optimize(objective)`` has it too.

    :raises ValueError: when the study records another set-up
    """
    existing = study.user_attrs.get(CONFIG_ATTR)
    if existing is None:
        study.set_user_attr(CONFIG_ATTR, config)
        return
    different = sorted(k for k in set(existing) | set(config) if existing.get(k) != config.get(k))
    if different:
        details = "; ".join(f"{k}: study has {existing.get(k)!r}, this run {config.get(k)!r}" for k in different)
        raise ValueError(
            f"The study {study.study_name!r} was tuned with another set-up, so its scores are not comparable with this "
            f"run's ({details}). Use the same settings, or another study name."
        )


class SharedControlObjective:
    """Optuna objective: shared control's score with sampled arbitration thresholds alpha and beta.

    A trial samples ``alpha`` in ``alpha_range`` and ``beta`` in ``beta_range`` (``trial.suggest_float``; with
    ``rule="reddy"`` only ``alpha``, as Reddy's rule has no ``beta``), builds a
    :class:`~sb3_hrlpc.SharedControlPolicy` on ``model`` and flies ``n_episodes`` shared-control episodes with each
    pilot in turn (:func:`~sb3_hrlpc.shared_control.evaluation.evaluate_shared_control`, mode ``"shared"``). The
    score is::

        score = mean over pilots of win_rate - crash_weight * mean over pilots of crash_rate

    After each pilot the score over the pilots so far is reported (``trial.report(score, step)``, step = pilots
    done - 1) and the trial stops early when the pruner says so. Every trial flies the same episodes (episode ``j``
    of every pilot has seed ``seed + j``, pilots in the same order), so trials are paired comparisons and the
    pruner compares like with like at each step. Each trial stores ``win_rate``, ``crash_rate``, ``fidelity`` (the
    share of steps that execute the human's own action), ``pilot_win_rates``, ``pilot_crash_rates``,
    ``pilot_fidelities``, ``pilots_done`` and ``worker`` (host:pid) as user attributes.

    :param model: the trained agent (:class:`~sb3_hrlpc.HRLPC`, ``MaskableQRDQN`` or ``QRDQN``)
    :param pilots: the simulated humans: a mapping name -> pilot or a list of pilots with a ``name``
    :param n_episodes: shared-control episodes per pilot and trial
    :param seed: seed of the first episode (the same for every trial)
    :param intent_factory: returns a fresh intent decoder for each trial; ``None``:
        :func:`~sb3_hrlpc.shared_control.intent.default_intent_decoder`, the decoder ``SharedControlPolicy`` uses by
        default (one definition for both, so a tuned study ships the decoder it tuned)
    :param member: which HRLPC member assists (index or name); ``None``: the best active member
    :param crash_weight: the cost of a crash in wins in the score (>= 0); 1 makes a crash count as much as a
        win, 0 scores the win rate alone
    :param alpha_range: ``(low, high)`` search range of ``alpha``, the tolerance for suboptimal human actions
    :param beta_range: ``(low, high)`` search range of ``beta``, the tolerance for dangerous human actions
    :param rule: ``"hrlpc"`` (the paper's arbitration, tunes alpha and beta) or ``"reddy"`` (tunes alpha alone)
    :param similarity: the action similarity ``rho`` (A x A); ``None``: the LunarLander default
    :param min_q_range: the arbitration's Q-range floor ``m`` (return units, see
        :mod:`sb3_hrlpc.shared_control.arbitration`): a number fixes it (0: the paper's rule), a ``(low, high)`` pair
        tunes it as the trial parameter ``"min_q_range"``
    :param override_action: what the copilot executes when it overrides (``SharedControlPolicy``), fixed
    :param cost_memory: the cost budget's ``lambda`` (``SharedControlPolicy``; ``None``: none), fixed
    :param trust: an :class:`~sb3_hrlpc.shared_control.OutcomeTrust` whose settings every trial's copilot gets
        (a fresh one per trial; ``None``: none), fixed
    :param n_envs: environments stepped together in the evaluation
    :param env_kwargs: keyword arguments of :class:`~sb3_hrlpc.envs.LunarLanderTarget` (e.g. ``max_episode_steps``)
    """

    def __init__(
        self,
        model: Any,
        pilots: Mapping[str, Any] | Iterable[Any],
        n_episodes: int = 10,
        seed: int = 0,
        intent_factory: Callable[[], Any] | None = None,
        member: int | str | None = None,
        crash_weight: float = 1.0,
        alpha_range: Sequence[float] = (0.0, 1.0),
        beta_range: Sequence[float] = (0.0, 1.0),
        rule: str = "hrlpc",
        similarity: np.ndarray | None = None,
        n_envs: int = 16,
        env_kwargs: dict[str, Any] | None = None,
        min_q_range: float | Sequence[float] = 0.0,
        override_action: str = "best",
        cost_memory: float | None = None,
        trust: OutcomeTrust | None = None,
    ) -> None:
        if int(n_episodes) < 1:
            raise ValueError(f"n_episodes must be >= 1, got {n_episodes}.")
        if not np.isfinite(crash_weight) or crash_weight < 0:
            raise ValueError(f"crash_weight must be a finite number >= 0 (a crash's cost in wins), got {crash_weight}.")
        if rule not in ARBITRATION_RULES:
            raise ValueError(f"Unknown arbitration rule {rule!r}; choose from {sorted(ARBITRATION_RULES)}.")
        self.model = model
        self.pilots = named_pilots(pilots)
        if not self.pilots:
            raise ValueError("No pilots given: pass a mapping name -> pilot or a list of pilots with a `name`.")
        self.n_episodes = int(n_episodes)
        self.seed = int(seed)
        self.intent_factory = intent_factory or default_intent_decoder
        self.crash_weight = float(crash_weight)
        self.alpha_range = _check_range(alpha_range, "alpha_range")
        self.beta_range = _check_range(beta_range, "beta_range")
        self.rule = rule
        self.similarity = similarity
        if isinstance(min_q_range, numbers.Real):
            self.min_q_range: float | tuple[float, float] = check_min_q_range(min_q_range)
        else:
            low, high = _check_floor_range(min_q_range)
            self.min_q_range = (low, high)
        self.override_action = check_override_action(override_action)
        self.cost_memory = check_cost_memory(cost_memory)
        if trust is not None and not isinstance(trust, OutcomeTrust):
            raise TypeError(f"trust must be an OutcomeTrust or None, got {trust!r}.")
        if trust is not None and rule != "hrlpc":  # every trial's copilot would refuse it: say so before the first
            raise ValueError(
                f"trust needs the 'hrlpc' rule (its cautious beta is HRLPC's beta), got rule={rule!r}: tune with "
                "rule='hrlpc', or without a trust (trust=None)."
            )
        #: the trust's settings (every trial's copilot gets a fresh trust with them), or None
        self.trust = None if trust is None else trust.to_dict()
        self.n_envs = int(n_envs)
        self.env_kwargs = dict(env_kwargs or {})
        # resolve the member once (``None``: the best member now), so that every trial uses the same one
        self.member = MemberView(model, member).member

    @property
    def tunes_beta(self) -> bool:
        """Whether ``beta`` is searched (not with Reddy's rule, which has none)."""
        return self.rule != "reddy"

    def sample(self, trial: optuna.Trial) -> dict[str, float]:
        """Sample the trial's thresholds: ``{"alpha": ..., "beta": ..., "min_q_range": ...}`` (``beta`` is 0, unused,
        for Reddy's rule; ``min_q_range`` is sampled only when given a range)."""
        alpha = trial.suggest_float("alpha", *self.alpha_range)
        beta = trial.suggest_float("beta", *self.beta_range) if self.tunes_beta else 0.0
        if isinstance(self.min_q_range, tuple):
            floor = trial.suggest_float("min_q_range", *self.min_q_range)
        else:
            floor = self.min_q_range
        return {"alpha": alpha, "beta": beta, "min_q_range": floor}

    def make_policy(self, params: Mapping[str, float]) -> SharedControlPolicy:
        """The shared-control policy with thresholds ``params`` and a fresh intent decoder."""
        return SharedControlPolicy(
            self.model,
            alpha=params["alpha"],
            beta=params.get("beta", 0.0),
            intent=self.intent_factory(),
            similarity=self.similarity,
            member=self.member,
            rule=self.rule,
            min_q_range=params.get("min_q_range", 0.0),
            override_action=self.override_action,
            cost_memory=self.cost_memory,
            trust=None if self.trust is None else OutcomeTrust.from_dict(self.trust),
        )

    def study_config(self) -> dict[str, Any]:
        """:meth:`config`, computed once: a decoder factory may build a freshly initialised network at each call,
        whose weights (part of the record) differ every time."""
        if getattr(self, "_study_config", None) is None:
            self._study_config = self.config()
        return self._study_config

    def config(self) -> dict[str, Any]:
        """What must agree between workers of one study for their scores to be comparable (JSON-ready)."""
        config = {
            "rule": self.rule,
            "member": self.member,
            "pilots": [name for name, _ in self.pilots],
            "n_episodes": self.n_episodes,
            "seed": self.seed,
            "crash_weight": self.crash_weight,
            "alpha_range": list(self.alpha_range),
            "beta_range": list(self.beta_range) if self.tunes_beta else None,
            "min_q_range": list(self.min_q_range) if isinstance(self.min_q_range, tuple) else self.min_q_range,
            "override_action": self.override_action,
            "cost_memory": self.cost_memory,
            "trust": self.trust,
            "env_kwargs": self.env_kwargs,
            "intent": describe_decoder(self.intent_factory()),
        }
        return json.loads(json.dumps(config, default=repr))

    def __call__(self, trial: optuna.Trial) -> float:
        """Evaluate one trial, pilot by pilot, reporting the running score and pruning when told to."""
        check_study_config(trial.study, self.study_config())
        policy = self.make_policy(self.sample(trial))
        trial.set_user_attr("worker", f"{socket.gethostname()}:{os.getpid()}")
        wins: dict[str, float] = {}
        crashes: dict[str, float] = {}
        fidelities: dict[str, float] = {}
        score = float("nan")
        for step, (name, pilot) in enumerate(self.pilots):
            results = evaluate_shared_control(
                policy,
                {name: pilot},
                self.n_episodes,
                seed=self.seed,
                modes=("shared",),
                n_envs=self.n_envs,
                env_kwargs=self.env_kwargs,
            )
            (row,) = results.rows
            wins[name], crashes[name] = float(row["win_rate"]), float(row["crash_rate"])
            fidelities[name] = float(row.get("fidelity", float("nan")))
            win_rate, crash_rate = float(np.mean(list(wins.values()))), float(np.mean(list(crashes.values())))
            score = shared_control_score(win_rate, crash_rate, self.crash_weight)
            for key, value in (
                ("win_rate", win_rate),
                ("crash_rate", crash_rate),
                ("fidelity", float(np.mean(list(fidelities.values())))),
                ("pilot_win_rates", wins),
                ("pilot_crash_rates", crashes),
                ("pilot_fidelities", fidelities),
                ("pilots_done", step + 1),
            ):
                trial.set_user_attr(key, value)
            trial.report(score, step)
            if trial.should_prune():
                raise optuna.TrialPruned(f"pruned after {step + 1}/{len(self.pilots)} pilots with score {score:.3f}")
        return score


#: The user attribute of a trade-off trial that holds its constraint values (``<= 0``: feasible).
CONSTRAINT_ATTR = "constraint"
#: Whether trials record their own constraints (``Trial.set_constraint``, optuna >= 5, which deprecates the
#: samplers' ``constraints_func``).
TRIALS_TAKE_CONSTRAINTS = hasattr(optuna.trial.Trial, "set_constraint")


class TradeOffObjective(SharedControlObjective):
    """Multi-objective Optuna objective: shared control's win rate and fidelity, with crashes as a constraint or a
    third objective.

    A trial samples alpha and beta as :class:`SharedControlObjective` does and flies ``n_episodes`` shared-control
    episodes with every pilot (the same paired seeds in every trial). It returns the means over pilots of

    - ``win_rate`` (maximised): episodes that landed on the target;
    - ``fidelity`` (maximised): the share of steps on which the human's own action was executed;
    - ``crash_rate`` (minimised), the third objective when ``max_crash_rate`` is ``None``. With a
      ``max_crash_rate``, the crash rate is a constraint instead: a trial whose crash rate exceeds it is infeasible
      (its user attribute ``constraint`` is ``[crash_rate - max_crash_rate]``, positive when violated, which
      Optuna's samplers read through :func:`crash_constraint`).

    Multi-objective trials cannot be pruned, so every trial flies all pilots. User attributes as
    :class:`SharedControlObjective`'s.

    :param model: the trained agent
    :param pilots: the simulated humans
    :param max_crash_rate: the highest acceptable crash rate (mean over pilots) in [0, 1]; ``None``: minimise the
        crash rate as a third objective
    :param kwargs: the other arguments of :class:`SharedControlObjective` (``crash_weight`` is unused)
    """

    #: The means over pilots that a trial records, and the user attribute of each one's per-pilot values.
    METRICS = {"win_rate": "pilot_win_rates", "fidelity": "pilot_fidelities", "crash_rate": "pilot_crash_rates"}

    def __init__(
        self, model: Any, pilots: Mapping[str, Any] | Iterable[Any], max_crash_rate: float | None = None, **kwargs: Any
    ) -> None:
        super().__init__(model, pilots, **kwargs)
        if max_crash_rate is not None and not 0.0 <= float(max_crash_rate) <= 1.0:
            raise ValueError(f"max_crash_rate must be None or a rate in [0, 1], got {max_crash_rate}.")
        self.max_crash_rate = None if max_crash_rate is None else float(max_crash_rate)

    @property
    def objective_names(self) -> tuple[str, ...]:
        """The returned values, in order: ``("win_rate", "fidelity")`` and ``"crash_rate"`` without a crash limit."""
        return ("win_rate", "fidelity") if self.max_crash_rate is not None else ("win_rate", "fidelity", "crash_rate")

    @property
    def directions(self) -> list[str]:
        """Optuna's directions of :attr:`objective_names`."""
        return ["minimize" if name == "crash_rate" else "maximize" for name in self.objective_names]

    def config(self) -> dict[str, Any]:
        config = super().config()
        config.pop("crash_weight")
        return {**config, "objectives": list(self.objective_names), "max_crash_rate": self.max_crash_rate}

    def __call__(self, trial: optuna.Trial) -> tuple[float, ...]:  # type: ignore[override]
        """Evaluate one trial with every pilot and return its objective values."""
        check_study_config(trial.study, self.study_config())
        policy = self.make_policy(self.sample(trial))
        trial.set_user_attr("worker", f"{socket.gethostname()}:{os.getpid()}")
        results = evaluate_shared_control(
            policy,
            dict(self.pilots),
            self.n_episodes,
            seed=self.seed,
            modes=("shared",),
            n_envs=self.n_envs,
            env_kwargs=self.env_kwargs,
        )
        rows = {row["pilot"]: row for row in results.rows}
        per_pilot = {key: {name: float(rows[name][key]) for name, _ in self.pilots} for key in self.METRICS}
        means = {key: float(np.mean(list(values.values()))) for key, values in per_pilot.items()}
        for key, per_pilot_key in self.METRICS.items():
            trial.set_user_attr(key, means[key])
            trial.set_user_attr(per_pilot_key, per_pilot[key])
        trial.set_user_attr("pilots_done", len(self.pilots))
        if self.max_crash_rate is not None:
            excess = means["crash_rate"] - self.max_crash_rate
            trial.set_user_attr(CONSTRAINT_ATTR, [excess])
            if TRIALS_TAKE_CONSTRAINTS:  # optuna >= 5: samplers read it from the trial; earlier: crash_constraint
                trial.set_constraint("crash_rate", excess)
        return tuple(means[name] for name in self.objective_names)


def crash_constraint(trial: optuna.trial.FrozenTrial) -> Sequence[float]:
    """Optuna ``constraints_func`` of a trade-off study (before optuna 5, whose trials take their constraint through
    ``Trial.set_constraint``): the trial's ``constraint`` attribute (``<= 0``: feasible).

    A trial that failed before recording it counts as infeasible.
    """
    return trial.user_attrs.get(CONSTRAINT_ATTR, [1.0])


def describe_decoder(decoder: Any) -> dict[str, Any]:
    """A JSON description of an intent decoder that is equal for equal decoders: its class, its configuration
    (pilot models by name) and a digest of its weights (an LSTM decoder's trained parameters).

    The study records it, so :func:`~sb3_hrlpc.tuning.best_shared_control` can check that the decoder it ships is
    the one that was tuned.

    :param decoder: an :class:`~sb3_hrlpc.shared_control.intent.IntentDecoder` or any object with ``step``
    """
    if not hasattr(decoder, "to_dict"):
        return {"class": type(decoder).__name__}
    data = decoder.to_dict()
    config = json.loads(json.dumps(data["config"], default=lambda o: getattr(o, "name", type(o).__name__)))
    digest = hashlib.sha256()
    for name, tensor in sorted(data.get("weights", {}).items()):
        digest.update(name.encode())
        digest.update(np.ascontiguousarray(tensor.detach().cpu().numpy() if hasattr(tensor, "detach") else tensor))
    weights = digest.hexdigest()[:16] if data.get("weights") else None
    return {"class": data["class"], "config": config, "weights": weights}
