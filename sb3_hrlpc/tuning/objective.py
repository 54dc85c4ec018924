"""The Optuna objective that tunes the arbitration thresholds alpha and beta of shared control."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import socket
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np
import optuna

from sb3_hrlpc.shared_control.config import CopilotConfig
from sb3_hrlpc.shared_control.evaluation import evaluate_shared_control, named_pilots
from sb3_hrlpc.shared_control.member_view import MemberView
from sb3_hrlpc.shared_control.policy import SharedControlPolicy
from sb3_hrlpc.tuning.baseline import claim_baseline, interval_attrs
from sb3_hrlpc.tuning.settings import TrialSettings

#: The study's user attribute that records the objective's set-up (:func:`check_study_config`).
CONFIG_ATTR = "objective"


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
    ``pilot_fidelities``, ``pilots_done``, ``worker`` (host:pid) and its uncertainty (``n_episodes``, the 95% Wilson
    intervals ``win_rate_ci_low`` / ``win_rate_ci_high`` and ``crash_rate_ci_low`` / ``crash_rate_ci_high``,
    ``score_se`` and ``episode_scores``; see :func:`~sb3_hrlpc.tuning.baseline.interval_attrs`) as user attributes.
    The baseline trial (user attribute ``baseline``, at :meth:`baseline_params`, which
    :func:`~sb3_hrlpc.tuning.tune_alpha_beta` enqueues first) is never pruned: the other trials are measured against
    its score.

    :param model: the trained agent (:class:`~sb3_hrlpc.HRLPC`, ``MaskableQRDQN`` or ``QRDQN``)
    :param pilots: the simulated humans: a mapping name -> pilot or a list of pilots with a ``name``
    :param copilot: the copilot's settings that every trial keeps (rule, member, Q-range floor, override action,
        cost budget, trust, decoder); its ``alpha`` and ``beta`` are what the trials search. Each trial gets a fresh
        decoder (:meth:`~sb3_hrlpc.shared_control.config.CopilotConfig.make_decoder`; ``None``: the decoder
        ``SharedControlPolicy`` uses by default, so a tuned study ships the decoder it tuned) and a fresh trust.
        ``None``: ``CopilotConfig()``
    :param trials: how trials fly and what they search (:class:`~sb3_hrlpc.tuning.TrialSettings`); ``None``: its
        defaults
    :param crash_weight: the cost of a crash in wins in the score (>= 0); 1 makes a crash count as much as a
        win, 0 scores the win rate alone
    """

    def __init__(
        self,
        model: Any,
        pilots: Mapping[str, Any] | Iterable[Any],
        copilot: CopilotConfig | None = None,
        trials: TrialSettings | None = None,
        crash_weight: float = 1.0,
    ) -> None:
        copilot = CopilotConfig() if copilot is None else copilot
        trials = TrialSettings() if trials is None else trials
        if not np.isfinite(crash_weight) or crash_weight < 0:
            raise ValueError(f"crash_weight must be a finite number >= 0 (a crash's cost in wins), got {crash_weight}.")
        self.model = model
        self.pilots = named_pilots(pilots)
        if not self.pilots:
            raise ValueError("No pilots given: pass a mapping name -> pilot or a list of pilots with a `name`.")
        self.trials = trials
        self.crash_weight = float(crash_weight)
        # resolve the member once (``None``: the best member now), so that every trial uses the same one
        self.copilot = dataclasses.replace(copilot, member=MemberView(model, copilot.member).member)
        #: returns a fresh intent decoder for each trial
        self.intent_factory = self.copilot.make_decoder
        #: the floor: a number (fixed) or a ``(low, high)`` range (tuned)
        self.min_q_range = copilot.min_q_range if trials.min_q_range is None else trials.min_q_range

    @property
    def tunes_beta(self) -> bool:
        """Whether ``beta`` is searched (not with Reddy's rule, which has none)."""
        return self.copilot.rule != "reddy"

    def sample(self, trial: optuna.Trial) -> dict[str, float]:
        """Sample the trial's thresholds: ``{"alpha": ..., "beta": ..., "min_q_range": ...}`` (``beta`` is 0, unused,
        for Reddy's rule; ``min_q_range`` is sampled only when given a range)."""
        alpha = trial.suggest_float("alpha", *self.trials.alpha_range)
        beta = trial.suggest_float("beta", *self.trials.beta_range) if self.tunes_beta else 0.0
        if isinstance(self.min_q_range, tuple):
            floor = trial.suggest_float("min_q_range", *self.min_q_range)
        else:
            floor = self.min_q_range
        return {"alpha": alpha, "beta": beta, "min_q_range": floor}

    def baseline_params(self) -> dict[str, float] | None:
        """The copilot's own setting as trial parameters (``alpha``, ``beta`` unless Reddy's rule, ``min_q_range``
        when it is tuned), or ``None`` when it lies outside the search ranges (then a study has no baseline)."""
        params = {"alpha": float(self.copilot.alpha)}
        ranges = {"alpha": self.trials.alpha_range}
        if self.tunes_beta:
            params["beta"], ranges["beta"] = float(self.copilot.beta), self.trials.beta_range
        if isinstance(self.min_q_range, tuple):
            params["min_q_range"], ranges["min_q_range"] = float(self.copilot.min_q_range), self.min_q_range
        if any(not low <= params[name] <= high for name, (low, high) in ranges.items()):
            return None
        return params

    def make_policy(self, params: Mapping[str, float]) -> SharedControlPolicy:
        """The shared-control policy with thresholds ``params``, a fresh intent decoder and a fresh trust."""
        settings = {"alpha": params["alpha"], "beta": params.get("beta", 0.0)}
        return dataclasses.replace(self.copilot, **settings, min_q_range=params.get("min_q_range", 0.0)).build(
            self.model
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
            "rule": self.copilot.rule,
            "member": self.copilot.member,
            "pilots": [name for name, _ in self.pilots],
            "n_episodes": self.trials.n_episodes,
            "seed": self.trials.seed,
            "crash_weight": self.crash_weight,
            "alpha_range": list(self.trials.alpha_range),
            "beta_range": list(self.trials.beta_range) if self.tunes_beta else None,
            "min_q_range": list(self.min_q_range) if isinstance(self.min_q_range, tuple) else self.min_q_range,
            "override_action": self.copilot.override_action,
            "cost_memory": self.copilot.cost_memory,
            "trust": self.copilot.trust_settings(),
            "env_kwargs": self.trials.env_kwargs,
            "intent": describe_decoder(self.intent_factory()),
        }
        if self.copilot.arbitration_actions != "all":  # recorded only when not the paper's, as studies before it
            config["arbitration_actions"] = self.copilot.arbitration_actions
        return json.loads(json.dumps(config, default=repr))

    def __call__(self, trial: optuna.Trial) -> float:
        """Evaluate one trial, pilot by pilot, reporting the running score and pruning when told to."""
        check_study_config(trial.study, self.study_config())
        policy = self.make_policy(self.sample(trial))
        trial.set_user_attr("worker", f"{socket.gethostname()}:{os.getpid()}")
        is_baseline = claim_baseline(trial)
        wins: dict[str, float] = {}
        crashes: dict[str, float] = {}
        fidelities: dict[str, float] = {}
        episode_scores: list[float] | None = []
        score = float("nan")
        for step, (name, pilot) in enumerate(self.pilots):
            results = evaluate_shared_control(
                policy,
                {name: pilot},
                self.trials.n_episodes,
                seed=self.trials.seed,
                modes=("shared",),
                n_envs=self.trials.n_envs,
                env_kwargs=self.trials.env_kwargs,
            )
            (row,) = results.rows
            wins[name], crashes[name] = float(row["win_rate"]), float(row["crash_rate"])
            fidelities[name] = float(row.get("fidelity", float("nan")))
            episode_scores = self._episode_scores(results, episode_scores)
            win_rate, crash_rate = float(np.mean(list(wins.values()))), float(np.mean(list(crashes.values())))
            score = shared_control_score(win_rate, crash_rate, self.crash_weight)
            n_done = self.trials.n_episodes * (step + 1)
            for key, value in interval_attrs(win_rate, crash_rate, n_done, episode_scores, self.crash_weight).items():
                trial.set_user_attr(key, value)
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
            if not is_baseline and trial.should_prune():
                raise optuna.TrialPruned(f"pruned after {step + 1}/{len(self.pilots)} pilots with score {score:.3f}")
        return score

    def _episode_scores(self, results: Any, so_far: list[float] | None) -> list[float] | None:
        """``so_far`` and the scores of ``results``' episodes (1 a win, ``-crash_weight`` a crash, else 0), or
        ``None`` when an evaluation gave rates only."""
        episodes = getattr(results, "episodes", None)
        if so_far is None or episodes is None:
            return None
        outcomes = [e.outcome for e in episodes if getattr(e, "mode", "shared") == "shared"]
        return so_far + [(o == "landed") - self.crash_weight * (o == "crashed") for o in outcomes]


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
    :class:`SharedControlObjective`'s (``score_se`` that of ``win_rate - crash_rate``, no ``episode_scores``).

    :param model: the trained agent
    :param pilots: the simulated humans
    :param max_crash_rate: the highest acceptable crash rate (mean over pilots) in [0, 1]; ``None``: minimise the
        crash rate as a third objective
    :param copilot: the copilot's fixed settings, as :class:`SharedControlObjective`'s
    :param trials: how trials fly and what they search, as :class:`SharedControlObjective`'s
    """

    #: The means over pilots that a trial records, and the user attribute of each one's per-pilot values.
    METRICS = {"win_rate": "pilot_win_rates", "fidelity": "pilot_fidelities", "crash_rate": "pilot_crash_rates"}

    def __init__(
        self,
        model: Any,
        pilots: Mapping[str, Any] | Iterable[Any],
        max_crash_rate: float | None = None,
        copilot: CopilotConfig | None = None,
        trials: TrialSettings | None = None,
    ) -> None:
        super().__init__(model, pilots, copilot, trials)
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
        claim_baseline(trial)
        results = evaluate_shared_control(
            policy,
            dict(self.pilots),
            self.trials.n_episodes,
            seed=self.trials.seed,
            modes=("shared",),
            n_envs=self.trials.n_envs,
            env_kwargs=self.trials.env_kwargs,
        )
        rows = {row["pilot"]: row for row in results.rows}
        per_pilot = {key: {name: float(rows[name][key]) for name, _ in self.pilots} for key in self.METRICS}
        means = {key: float(np.mean(list(values.values()))) for key, values in per_pilot.items()}
        for key, per_pilot_key in self.METRICS.items():
            trial.set_user_attr(key, means[key])
            trial.set_user_attr(per_pilot_key, per_pilot[key])
        trial.set_user_attr("pilots_done", len(self.pilots))
        n_episodes = self.trials.n_episodes * len(self.pilots)
        for key, value in interval_attrs(means["win_rate"], means["crash_rate"], n_episodes, None, 1.0).items():
            trial.set_user_attr(key, value)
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
