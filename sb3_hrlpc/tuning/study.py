"""Optuna studies that tune alpha and beta, as RL Baselines3 Zoo does (TPE, median pruner, shared storages)."""

from __future__ import annotations

import contextlib
import dataclasses
import pathlib
import warnings
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any

import numpy as np
import optuna
from optuna.pruners import BasePruner, MedianPruner, NopPruner, SuccessiveHalvingPruner
from optuna.samplers import BaseSampler, RandomSampler, TPESampler
from optuna.storages import BaseStorage
from optuna.trial import FrozenTrial, TrialState

from sb3_hrlpc.shared_control.config import CopilotConfig
from sb3_hrlpc.shared_control.intent import default_intent_decoder
from sb3_hrlpc.shared_control.policy import SharedControlPolicy
from sb3_hrlpc.shared_control.trust import OutcomeTrust
from sb3_hrlpc.tuning.baseline import NoiseWarning, compare_with_baseline, enqueue_baseline
from sb3_hrlpc.tuning.objective import (
    CONFIG_ATTR,
    TRIALS_TAKE_CONSTRAINTS,
    SharedControlObjective,
    TradeOffObjective,
    check_study_config,
    crash_constraint,
    describe_decoder,
)
from sb3_hrlpc.tuning.results import DEFAULT_WIN_TOLERANCE, all_trials_score_the_same, best_trial
from sb3_hrlpc.tuning.settings import StudySettings, TrialSettings
from sb3_hrlpc.tuning.storage import DEFAULT_HEARTBEAT_INTERVAL, make_storage

#: Default names of the score study and of the win-rate / fidelity trade-off study.
DEFAULT_STUDY_NAME = "hrlpc_alpha_beta"
DEFAULT_TRADE_OFF_STUDY_NAME = "hrlpc_trade_off"
SAMPLERS = ("tpe", "random")
PRUNERS = ("median", "halving", "none")


class FlatStudyWarning(UserWarning):
    """Every completed trial of a study scored the same: its "best" thresholds are an arbitrary draw."""


class TuningInterrupted(KeyboardInterrupt):
    """Ctrl-C stopped a study (a :class:`KeyboardInterrupt` that carries what finished).

    :param study: the study with every trial finished before the interruption
    :param tuned: the copilot of the finished trials (set by :func:`tune_copilot`), else ``None``
    """

    def __init__(self, study: optuna.Study, tuned: SharedControlPolicy | None = None) -> None:
        complete = sum(t.state == TrialState.COMPLETE for t in study.get_trials(deepcopy=False))
        super().__init__(f"tuning of the study {study.study_name!r} interrupted after {complete} completed trials")
        self.study = study
        self.tuned = tuned


def make_sampler(
    sampler: str | BaseSampler = "tpe",
    seed: int | None = 0,
    n_startup_trials: int = 10,
    constraints_func: Callable[[FrozenTrial], Sequence[float]] | None = None,
) -> BaseSampler:
    """The Optuna sampler named ``sampler``.

    :param sampler: ``"tpe"`` (multivariate, constant liar), ``"random"``, or a sampler (returned as it is)
    :param seed: the sampler's seed (``None``: unseeded); one per worker of a distributed study
    :param n_startup_trials: random trials before TPE starts modelling
    :param constraints_func: TPE's constraints (``<= 0``: feasible), e.g. :func:`~sb3_hrlpc.tuning.crash_constraint`
    :raises ValueError: for an unknown name
    """
    if isinstance(sampler, BaseSampler):
        return sampler
    if sampler == "tpe":
        return TPESampler(
            n_startup_trials=n_startup_trials,
            multivariate=True,
            constant_liar=True,
            seed=seed,
            constraints_func=constraints_func,
        )
    if sampler == "random":
        return RandomSampler(seed=seed)
    raise ValueError(f"Unknown sampler {sampler!r}: choose from {SAMPLERS} or pass an optuna sampler.")


def make_pruner(pruner: str | BasePruner = "median", n_startup_trials: int = 5) -> BasePruner:
    """The Optuna pruner named ``pruner``.

    :param pruner: ``"median"``, ``"halving"`` (successive halving), ``"none"``, or a pruner (returned as it is)
    :param n_startup_trials: trials that run to the end before the median pruner starts pruning
    :raises ValueError: for an unknown name
    """
    if isinstance(pruner, BasePruner):
        return pruner
    if pruner == "median":
        return MedianPruner(n_startup_trials=n_startup_trials, n_warmup_steps=0)
    if pruner == "halving":
        return SuccessiveHalvingPruner()
    if pruner == "none":
        return NopPruner()
    raise ValueError(f"Unknown pruner {pruner!r}: choose from {PRUNERS} or pass an optuna pruner.")


def create_study(
    study_name: str = DEFAULT_STUDY_NAME,
    storage: str | pathlib.Path | BaseStorage | None = None,
    sampler: str | BaseSampler = "tpe",
    pruner: str | BasePruner = "median",
    seed: int | None = 0,
    load_if_exists: bool = True,
    folder: str | pathlib.Path | None = None,
    directions: Sequence[str] = ("maximize",),
    constraints_func: Callable[[FrozenTrial], Sequence[float]] | None = None,
    heartbeat_interval: int | None = DEFAULT_HEARTBEAT_INTERVAL,
    grace_period: int | None = None,
) -> optuna.Study:
    """Create or join (workers sharing ``study_name`` and ``storage``) a study of the shared-control score.

    :param study_name: the study's name in the storage
    :param storage: what :func:`~sb3_hrlpc.tuning.make_storage` opens
    :param sampler: ``"tpe"``, ``"random"`` or an Optuna sampler (:func:`make_sampler`)
    :param pruner: ``"median"``, ``"halving"``, ``"none"`` or an Optuna pruner (:func:`make_pruner`)
    :param seed: the sampler's seed
    :param load_if_exists: join the study if one of that name exists, instead of failing
    :param folder: folder of the default SQLite file
    :param directions: one per objective value (``TradeOffObjective.directions`` for the trade-off)
    :param constraints_func: the sampler's constraints (:func:`make_sampler`)
    :param heartbeat_interval: seconds between a running trial's heartbeats (database storages); ``None``: none
    :param grace_period: seconds without a heartbeat before a trial is failed; ``None``: twice the interval
    :return: the study
    :raises ValueError: for a storage that cannot be opened, or an existing study with other directions
    """
    if not isinstance(study_name, str) or not study_name:
        raise ValueError(f"study_name must be a non-empty string, got {study_name!r}.")
    directions = list(directions)
    try:
        study = optuna.create_study(
            study_name=study_name,
            storage=make_storage(
                storage, folder=folder, heartbeat_interval=heartbeat_interval, grace_period=grace_period
            ),
            sampler=make_sampler(sampler, seed=seed, constraints_func=constraints_func),
            pruner=make_pruner(pruner),
            directions=directions,
            load_if_exists=load_if_exists,
        )
    except optuna.exceptions.DuplicatedStudyError:
        raise ValueError(
            f"A study named {study_name!r} already exists in this storage. Pass load_if_exists=True to join it, or "
            "choose another study name."
        ) from None
    existing = [d.name.lower() for d in study.directions]
    if existing != directions:
        raise ValueError(
            f"The existing study {study_name!r} optimises {existing}, this run {directions} (a score study and a "
            "trade-off study cannot share a name). Choose another study name."
        )
    return study


def _optimize(
    objective: SharedControlObjective, n_trials: int, settings: StudySettings | None, default_name: str
) -> optuna.Study:
    """Create or join the study, check that it scores as ``objective`` does, run the trials, flag a flat study."""
    settings = StudySettings() if settings is None else settings
    if int(n_trials) < 1:
        raise ValueError(f"n_trials must be >= 1, got {n_trials}.")
    if settings.total_trials is not None and int(settings.total_trials) < 1:
        raise ValueError(f"total_trials must be None or >= 1, got {settings.total_trials}.")
    trade_off = isinstance(objective, TradeOffObjective)
    limited = trade_off and objective.max_crash_rate is not None
    constraints_func = crash_constraint if limited and not TRIALS_TAKE_CONSTRAINTS else None
    seed, sampler = objective.trials.seed, settings.sampler
    study = create_study(
        default_name if settings.name is None else settings.name,
        storage=settings.storage,
        sampler=sampler,
        pruner="none" if trade_off else settings.pruner,
        seed=seed if settings.sampler_seed is None else settings.sampler_seed,
        folder=settings.folder,
        directions=objective.directions if trade_off else ("maximize",),
        constraints_func=constraints_func,
        heartbeat_interval=settings.heartbeat_interval,
        grace_period=settings.grace_period,
    )
    check_study_config(study, objective.study_config())
    if settings.sampler_seed is None and study.trials and not isinstance(sampler, BaseSampler):
        # the same command run again: a sampler seeded as the first run's would draw the first run's points again
        study.sampler = make_sampler(sampler, seed=seed + len(study.trials), constraints_func=constraints_func)
    enqueue_baseline(study, objective.baseline_params())  # after the reseed: the first run keeps its seed
    callbacks = []
    if settings.total_trials is not None:
        states = (TrialState.COMPLETE, TrialState.PRUNED)
        callbacks.append(optuna.study.MaxTrialsCallback(int(settings.total_trials), states=states))
    try:
        study.optimize(
            objective,
            n_trials=int(n_trials),
            timeout=settings.timeout,
            n_jobs=settings.n_jobs,
            callbacks=callbacks,
            show_progress_bar=settings.progress_bar,
        )
    except KeyboardInterrupt as interrupt:  # Ctrl-C: hand the finished trials on
        if isinstance(interrupt, TuningInterrupted):
            raise
        raise TuningInterrupted(study) from interrupt
    if all_trials_score_the_same(study):
        warnings.warn(
            f"Every completed trial of the study {study.study_name!r} scored the same ({study.trials[0].values}): "
            "alpha and beta make no difference with these pilots and episodes, so the best trial is an arbitrary "
            "draw, not a tuned setting. Use more episodes, or a copilot whose member disagrees with the pilots.",
            FlatStudyWarning,
            stacklevel=3,
        )
    elif not trade_off:
        comparison = compare_with_baseline(study)
        if comparison is not None and not comparison.best_is_baseline and not comparison.distinguishable:
            keeps = " tune_copilot (and hrlpc tune) keep the copilot's own alpha and beta."
            warnings.warn(comparison.message() + keeps, NoiseWarning, stacklevel=3)
    return study


def tune_alpha_beta(
    model: Any,
    pilots: Mapping[str, Any] | Iterable[Any],
    n_trials: int,
    copilot: CopilotConfig | None = None,
    trials: TrialSettings | None = None,
    study: StudySettings | None = None,
    crash_weight: float = 1.0,
) -> optuna.Study:
    """Tune the arbitration thresholds ``alpha`` and ``beta`` with Optuna (:class:`SharedControlObjective`).

    Workers with the same storage and study name share the study and must score alike. A new study's first trial
    is the baseline at the copilot's own setting. A :class:`FlatStudyWarning` says when every trial scored the same,
    a :class:`NoiseWarning` when the best is not distinguishable from the baseline (docs/tuning.md).

    :param model: the trained agent (:class:`~sb3_hrlpc.HRLPC`, ``MaskableQRDQN`` or ``QRDQN``)
    :param pilots: the simulated humans (mapping name -> pilot or pilots with a ``name``)
    :param n_trials: trials this call runs (>= 1)
    :param copilot: the settings every trial keeps; ``None``: ``CopilotConfig()``
    :param trials: episodes, seed and search ranges (:class:`TrialSettings`)
    :param study: name, storage, sampler, pruner and this worker's limits (:class:`StudySettings`)
    :param crash_weight: a crash's cost in wins: score = mean win rate - crash_weight * mean crash rate
    :return: the study; ``best_trial(study).params`` holds the best ``alpha`` and ``beta``
    :raises ValueError: for bad settings, a storage that cannot be opened, or a study tuned with another set-up
    """
    objective = SharedControlObjective(model, pilots, copilot, trials, crash_weight=crash_weight)
    return _optimize(objective, n_trials, study, DEFAULT_STUDY_NAME)


def tune_trade_off(
    model: Any,
    pilots: Mapping[str, Any] | Iterable[Any],
    n_trials: int,
    max_crash_rate: float | None = None,
    copilot: CopilotConfig | None = None,
    trials: TrialSettings | None = None,
    study: StudySettings | None = None,
) -> optuna.Study:
    """Tune ``alpha`` and ``beta`` for win rate against fidelity (multi-objective, :class:`TradeOffObjective`);
    other arguments as :func:`tune_alpha_beta`'s, default study name ``"hrlpc_trade_off"``.

    :param max_crash_rate: highest acceptable mean crash rate in [0, 1]; ``None``: minimise it as an objective
    :return: the study (maximize win rate, maximize fidelity[, minimize crash rate])
    """
    objective = TradeOffObjective(model, pilots, max_crash_rate, copilot, trials)
    return _optimize(objective, n_trials, study, DEFAULT_TRADE_OFF_STUDY_NAME)


def best_shared_control(
    study: optuna.Study,
    model: Any,
    intent: Any | None = None,
    member: int | str | None = None,
    similarity: np.ndarray | None = None,
    rule: str | None = None,
    win_tolerance: float = DEFAULT_WIN_TOLERANCE,
) -> SharedControlPolicy:
    """The shared-control policy at the study's :func:`best_trial`, with the copilot settings the study recorded
    (no comparison with the baseline: :func:`tune_copilot` does that).

    :param study: a study run by :func:`tune_alpha_beta` or :func:`tune_trade_off`
    :param model: the agent that was tuned
    :param intent: the intent decoder; ``None``: the default decoder, which must be the one the study tuned
    :param member: the assisting HRLPC member; ``None``: the one the study tuned
    :param similarity: the action similarity ``rho``; ``None``: the LunarLander default
    :param rule: the arbitration rule; ``None``: the one the study tuned
    :param win_tolerance: a trade-off study's tolerance (see :func:`pick_trade_off`)
    :raises ValueError: when the study has no completed trial, or ``intent=None`` but it tuned another decoder
    """
    states = [trial.state for trial in study.get_trials(deepcopy=False)]
    if TrialState.COMPLETE not in states:
        counts = ", ".join(f"{states.count(s)} {s.name.lower()}" for s in TrialState if states.count(s)) or "none"
        raise ValueError(
            f"The study {study.study_name!r} has no completed trial (trials: {counts}); run tune_alpha_beta first."
        )
    config = study.user_attrs.get(CONFIG_ATTR, {})
    params = best_trial(study, win_tolerance).params
    tuned = config.get("intent")
    if intent is None:
        intent = default_intent_decoder()
        if tuned is not None and describe_decoder(intent) != tuned:
            raise ValueError(
                f"The study {study.study_name!r} tuned the intent decoder {tuned.get('class')}, set up unlike the "
                "default decoder; pass that decoder as intent=... so the copilot ships the decoder it was tuned with."
            )
    elif tuned is not None and describe_decoder(intent) != tuned:
        warnings.warn(
            f"The intent decoder given ({type(intent).__name__}) is not the one the study {study.study_name!r} tuned "
            f"({tuned.get('class')}): its best alpha and beta may not suit it.",
            stacklevel=2,
        )
    fixed_floor = config.get("min_q_range", 0.0)  # a list when it was tuned: then it is in the params
    settings = CopilotConfig(
        alpha=params["alpha"],
        beta=params.get("beta", 0.0),
        rule=rule or config.get("rule", "hrlpc"),
        min_q_range=params.get("min_q_range", 0.0 if isinstance(fixed_floor, list) else fixed_floor),
        override_action=config.get("override_action", "best"),
        cost_memory=config.get("cost_memory"),
        trust=None if config.get("trust") is None else OutcomeTrust.from_dict(config["trust"]),
        member=config.get("member") if member is None else member,
        arbitration_actions=config.get("arbitration_actions", "all"),
        similarity=similarity,
    )
    return settings.build(model, intent=intent)


def tune_copilot(
    copilot: SharedControlPolicy,
    pilots: Mapping[str, Any] | Iterable[Any],
    n_trials: int,
    trade_off: bool = False,
    rule: str | None = None,
    crash_weight: float = 1.0,
    max_crash_rate: float | None = None,
    win_tolerance: float = DEFAULT_WIN_TOLERANCE,
    trials: TrialSettings | None = None,
    study: StudySettings | None = None,
) -> tuple[optuna.Study, SharedControlPolicy]:
    """Tune the ``alpha`` and ``beta`` of a shared-control policy, keeping its other settings (``hrlpc tune``).

    The copilot's own setting is kept when all trials scored the same or (score studies) the best is the baseline
    or within noise of it; without a completed baseline the best trial is shipped.

    :param copilot: the policy whose thresholds are tuned (left unchanged)
    :param pilots: the simulated humans
    :param n_trials: trials this call runs
    :param trade_off: tune the win-rate / fidelity trade-off (:func:`tune_trade_off`) instead of the score
        (:func:`tune_alpha_beta`)
    :param rule: the arbitration rule to tune; ``None``: the copilot's
    :param crash_weight: without ``trade_off``, the cost of a crash in wins in the score
    :param max_crash_rate: with ``trade_off``, the highest acceptable crash rate (``None``: a third objective)
    :param win_tolerance: with ``trade_off``, the tolerance of :func:`pick_trade_off`
    :param trials: how trials fly and what they search (:class:`TrialSettings`)
    :param study: where the study lives and how this worker runs it (:class:`StudySettings`)
    :return: the study and a new policy with the chosen alpha and beta
    :raises TuningInterrupted: on Ctrl-C, with the study and, when a trial completed, the finished trials' copilot
    """
    settings = CopilotConfig.from_policy(copilot)
    if rule is not None:
        settings = dataclasses.replace(settings, rule=rule)
    try:
        if trade_off:
            result = tune_trade_off(copilot.model, pilots, n_trials, max_crash_rate, settings, trials, study)
        else:
            result = tune_alpha_beta(copilot.model, pilots, n_trials, settings, trials, study, crash_weight)
    except TuningInterrupted as interrupt:
        completed = any(t.state == TrialState.COMPLETE for t in interrupt.study.get_trials(deepcopy=False))
        if completed and not all_trials_score_the_same(interrupt.study):
            with contextlib.suppress(ValueError):  # no trial the rule can pick (none meets a crash limit): no copilot
                interrupt.tuned = best_shared_control(
                    interrupt.study,
                    copilot.model,
                    intent=settings.make_decoder(),
                    similarity=copilot.similarity,
                    win_tolerance=win_tolerance,
                )
        raise
    intent = settings.make_decoder()
    comparison = None if trade_off else compare_with_baseline(result)
    if all_trials_score_the_same(result) or (comparison is not None and not comparison.distinguishable):
        return result, settings.build(copilot.model, intent=intent)
    tuned = best_shared_control(
        result, copilot.model, intent=intent, similarity=copilot.similarity, win_tolerance=win_tolerance
    )
    return result, tuned
