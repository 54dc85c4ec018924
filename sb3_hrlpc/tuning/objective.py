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

#: The study's user attribute that records the objective's set-up.
CONFIG_ATTR = "objective"


def shared_control_score(win_rate: float, crash_rate: float, crash_weight: float) -> float:
    """The tuning score ``win_rate - crash_weight * crash_rate`` (mean rates over pilots; a crash costs
    ``crash_weight`` wins)."""
    return float(win_rate) - float(crash_weight) * float(crash_rate)


def check_study_config(study: optuna.Study, config: dict[str, Any]) -> None:
    """Record the objective's set-up in the study, or check it against the recorded one (called at each trial).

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
    """Optuna objective: the shared-control score with sampled thresholds ``alpha`` and ``beta`` (``alpha`` alone
    with Reddy's rule), ``mean win_rate - crash_weight * mean crash_rate`` over the pilots.

    Pilots fly in turn on the same seeds in every trial; the running score is reported after each pilot for the
    pruner (the baseline trial is never pruned). Rates, fidelity, per-pilot values and intervals
    (:func:`~sb3_hrlpc.tuning.baseline.interval_attrs`) are stored as user attributes (list: docs/tuning.md).

    :param model: the trained agent (:class:`~sb3_hrlpc.HRLPC`, ``MaskableQRDQN`` or ``QRDQN``)
    :param pilots: the simulated humans: a mapping name -> pilot or a list of pilots with a ``name``
    :param copilot: the settings every trial keeps (its ``alpha`` and ``beta`` are searched); each trial gets a
        fresh decoder and trust; ``None``: ``CopilotConfig()``
    :param trials: how trials fly and what they search; ``None``: :class:`~sb3_hrlpc.tuning.TrialSettings` defaults
    :param crash_weight: a crash's cost in wins (finite, >= 0)
    :raises ValueError: for a bad ``crash_weight`` or no pilots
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
        # resolve the member once, so that every trial uses the same one
        self.copilot = dataclasses.replace(copilot, member=MemberView(model, copilot.member).member)
        self.intent_factory = self.copilot.make_decoder
        # a number (fixed) or a (low, high) range (tuned)
        self.min_q_range = copilot.min_q_range if trials.min_q_range is None else trials.min_q_range

    @property
    def tunes_beta(self) -> bool:
        """Whether ``beta`` is searched (not with Reddy's rule)."""
        return self.copilot.rule != "reddy"

    def sample(self, trial: optuna.Trial) -> dict[str, float]:
        """The trial's ``{"alpha", "beta", "min_q_range"}`` (``beta`` 0 for Reddy; the floor sampled if a range)."""
        alpha = trial.suggest_float("alpha", *self.trials.alpha_range)
        beta = trial.suggest_float("beta", *self.trials.beta_range) if self.tunes_beta else 0.0
        if isinstance(self.min_q_range, tuple):
            floor = trial.suggest_float("min_q_range", *self.min_q_range)
        else:
            floor = self.min_q_range
        return {"alpha": alpha, "beta": beta, "min_q_range": floor}

    def baseline_params(self) -> dict[str, float] | None:
        """The copilot's own setting as trial parameters, or ``None`` when outside the search ranges."""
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
        """The policy with thresholds ``params``, a fresh decoder and a fresh trust."""
        settings = {"alpha": params["alpha"], "beta": params.get("beta", 0.0)}
        return dataclasses.replace(self.copilot, **settings, min_q_range=params.get("min_q_range", 0.0)).build(
            self.model
        )

    def study_config(self) -> dict[str, Any]:
        """:meth:`config`, computed once (a decoder factory may build new weights at each call)."""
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

    def _start(self, trial: optuna.Trial) -> SharedControlPolicy:
        """Check the study's set-up, sample the trial's policy and record its worker."""
        check_study_config(trial.study, self.study_config())
        policy = self.make_policy(self.sample(trial))
        trial.set_user_attr("worker", f"{socket.gethostname()}:{os.getpid()}")
        return policy

    def _evaluate(self, policy: SharedControlPolicy, pilots: Mapping[str, Any]) -> Any:
        return evaluate_shared_control(
            policy,
            pilots,
            self.trials.n_episodes,
            seed=self.trials.seed,
            modes=("shared",),
            n_envs=self.trials.n_envs,
            env_kwargs=self.trials.env_kwargs,
        )

    def __call__(self, trial: optuna.Trial) -> float:
        """Evaluate one trial, pilot by pilot, reporting the running score and pruning when told to."""
        policy = self._start(trial)
        is_baseline = claim_baseline(trial)
        wins: dict[str, float] = {}
        crashes: dict[str, float] = {}
        fidelities: dict[str, float] = {}
        episode_scores: list[float] | None = []
        score = float("nan")
        for step, (name, pilot) in enumerate(self.pilots):
            results = self._evaluate(policy, {name: pilot})
            (row,) = results.rows
            wins[name], crashes[name] = float(row["win_rate"]), float(row["crash_rate"])
            fidelities[name] = float(row.get("fidelity", float("nan")))
            episode_scores = self._episode_scores(results, episode_scores)
            win_rate, crash_rate = float(np.mean(list(wins.values()))), float(np.mean(list(crashes.values())))
            score = shared_control_score(win_rate, crash_rate, self.crash_weight)
            n_done = self.trials.n_episodes * (step + 1)
            attrs = interval_attrs(win_rate, crash_rate, n_done, episode_scores, self.crash_weight)
            attrs.update(win_rate=win_rate, crash_rate=crash_rate, fidelity=float(np.mean(list(fidelities.values()))))
            attrs.update(pilot_win_rates=wins, pilot_crash_rates=crashes, pilot_fidelities=fidelities)
            for key, value in {**attrs, "pilots_done": step + 1}.items():
                trial.set_user_attr(key, value)
            trial.report(score, step)
            if not is_baseline and trial.should_prune():
                raise optuna.TrialPruned(f"pruned after {step + 1}/{len(self.pilots)} pilots with score {score:.3f}")
        return score

    def _episode_scores(self, results: Any, so_far: list[float] | None) -> list[float] | None:
        """``so_far`` plus the episodes' scores (1 win, ``-crash_weight`` crash, else 0), or ``None`` (rates only)."""
        episodes = getattr(results, "episodes", None)
        if so_far is None or episodes is None:
            return None
        outcomes = [e.outcome for e in episodes if getattr(e, "mode", "shared") == "shared"]
        return so_far + [(o == "landed") - self.crash_weight * (o == "crashed") for o in outcomes]


#: The user attribute of a trade-off trial that holds its constraint values (``<= 0``: feasible).
CONSTRAINT_ATTR = "constraint"
#: Whether trials record their own constraints (``Trial.set_constraint``, optuna >= 5).
TRIALS_TAKE_CONSTRAINTS = hasattr(optuna.trial.Trial, "set_constraint")


class TradeOffObjective(SharedControlObjective):
    """Multi-objective Optuna objective: maximise mean win rate and fidelity; the crash rate is a constraint
    (``constraint`` attribute ``[crash_rate - max_crash_rate]``) or a third objective, minimised. Never pruned.

    :param model: the trained agent
    :param pilots: the simulated humans
    :param max_crash_rate: highest acceptable mean crash rate in [0, 1]; ``None``: a third objective
    :param copilot: the copilot's fixed settings, as :class:`SharedControlObjective`'s
    :param trials: how trials fly and what they search, as :class:`SharedControlObjective`'s
    :raises ValueError: for a ``max_crash_rate`` outside [0, 1]
    """

    #: The means a trial records -> the user attribute of their per-pilot values.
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
        """The returned values: ``win_rate``, ``fidelity`` and, without a crash limit, ``crash_rate``."""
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
        policy = self._start(trial)
        claim_baseline(trial)
        results = self._evaluate(policy, dict(self.pilots))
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
    """Optuna ``constraints_func`` of a trade-off study (optuna < 5): the ``constraint`` attribute, else infeasible."""
    return trial.user_attrs.get(CONSTRAINT_ATTR, [1.0])


def describe_decoder(decoder: Any) -> dict[str, Any]:
    """A JSON description of an intent decoder, equal for equal decoders: class, configuration, weights digest.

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
