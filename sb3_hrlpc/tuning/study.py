"""Optuna studies that tune alpha and beta, in the style of RL Baselines3 Zoo (TPE sampler, median pruner, storages
shared by several workers)."""

from __future__ import annotations

import copy
import pathlib
import warnings
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any

import numpy as np
import optuna
from optuna.pruners import BasePruner, MedianPruner, NopPruner, SuccessiveHalvingPruner
from optuna.samplers import BaseSampler, RandomSampler, TPESampler
from optuna.storages import BaseStorage
from optuna.trial import TrialState

from sb3_hrlpc.shared_control.intent import default_intent_decoder
from sb3_hrlpc.shared_control.policy import SharedControlPolicy
from sb3_hrlpc.tuning.objective import SharedControlObjective, describe_decoder
from sb3_hrlpc.tuning.storage import make_storage

#: Default name of the study that tunes alpha and beta.
DEFAULT_STUDY_NAME = "hrlpc_alpha_beta"
#: Study user attribute holding the objective's set-up (see :meth:`SharedControlObjective.config`).
CONFIG_ATTR = "objective"

SAMPLERS = ("tpe", "random")
PRUNERS = ("median", "halving", "none")


def make_sampler(sampler: str | BaseSampler = "tpe", seed: int | None = 0, n_startup_trials: int = 10) -> BaseSampler:
    """The Optuna sampler named ``sampler``.

    :param sampler: ``"tpe"`` (multivariate TPE with the constant-liar heuristic, so that parallel workers do not
        all try the same point), ``"random"``, or a sampler object (returned as it is)
    :param seed: the sampler's seed (``None``: unseeded); give each worker of a distributed study its own
    :param n_startup_trials: random trials before TPE starts modelling (as RL Zoo's ``--n-startup-trials``)
    """
    if isinstance(sampler, BaseSampler):
        return sampler
    if sampler == "tpe":
        return TPESampler(n_startup_trials=n_startup_trials, multivariate=True, constant_liar=True, seed=seed)
    if sampler == "random":
        return RandomSampler(seed=seed)
    raise ValueError(f"Unknown sampler {sampler!r}: choose from {SAMPLERS} or pass an optuna sampler.")


def make_pruner(pruner: str | BasePruner = "median", n_startup_trials: int = 5) -> BasePruner:
    """The Optuna pruner named ``pruner``.

    :param pruner: ``"median"`` (stop a trial whose running score is below the median of earlier trials at the same
        pilot), ``"halving"`` (successive halving), ``"none"``, or a pruner object (returned as it is)
    :param n_startup_trials: trials that run to the end before the median pruner starts pruning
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
) -> optuna.Study:
    """Create (or join) a study that maximises the shared-control score.

    With ``load_if_exists=True`` (the default) several processes that call this with the same ``study_name`` and
    ``storage`` share one study: each one's trials are visible to the others' samplers (RL Zoo's distributed
    search).

    :param study_name: the study's name in the storage
    :param storage: ``None`` (SQLite file ``hrlpc_tuning.db`` in ``folder`` or the working directory), a ``.log``
        journal file, a ``.db`` SQLite file, ``"memory"``, a database URL (``sqlite:///``, ``postgresql://``,
        ``mysql://``) or an Optuna storage; see :func:`~sb3_hrlpc.tuning.storage.make_storage`
    :param sampler: ``"tpe"``, ``"random"`` or an Optuna sampler (see :func:`make_sampler`)
    :param pruner: ``"median"``, ``"halving"``, ``"none"`` or an Optuna pruner (see :func:`make_pruner`)
    :param seed: the sampler's seed
    :param load_if_exists: join the study if one of that name exists, instead of failing
    :param folder: folder of the default SQLite file
    :return: the study (direction: maximize)
    :raises ValueError: for a storage that cannot be opened, or an existing study that is not maximising
    """
    if not isinstance(study_name, str) or not study_name:
        raise ValueError(f"study_name must be a non-empty string, got {study_name!r}.")
    try:
        study = optuna.create_study(
            study_name=study_name,
            storage=make_storage(storage, folder=folder),
            sampler=make_sampler(sampler, seed=seed),
            pruner=make_pruner(pruner),
            direction="maximize",
            load_if_exists=load_if_exists,
        )
    except optuna.exceptions.DuplicatedStudyError:
        raise ValueError(
            f"A study named {study_name!r} already exists in this storage. Pass load_if_exists=True to join it, or "
            "choose another study name."
        ) from None
    if study.direction != optuna.study.StudyDirection.MAXIMIZE:
        raise ValueError(
            f"The existing study {study_name!r} minimises; the shared-control score is maximised. Choose another "
            "study name."
        )
    return study


def _check_config(study: optuna.Study, config: dict[str, Any]) -> None:
    """Make sure every worker of a study scores trials the same way (same pilots, seeds, episodes, weights)."""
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


def tune_alpha_beta(
    model: Any,
    pilots: Mapping[str, Any] | Iterable[Any],
    n_trials: int,
    study_name: str = DEFAULT_STUDY_NAME,
    storage: str | pathlib.Path | BaseStorage | None = None,
    n_episodes: int = 10,
    seed: int = 0,
    n_jobs: int = 1,
    progress_bar: bool = False,
    intent_factory: Callable[[], Any] | None = None,
    member: int | str | None = None,
    crash_weight: float = 1.0,
    rule: str = "hrlpc",
    alpha_range: Sequence[float] = (0.0, 1.0),
    beta_range: Sequence[float] = (0.0, 1.0),
    similarity: np.ndarray | None = None,
    sampler: str | BaseSampler = "tpe",
    pruner: str | BasePruner = "median",
    sampler_seed: int | None = None,
    total_trials: int | None = None,
    timeout: float | None = None,
    n_envs: int = 16,
    env_kwargs: dict[str, Any] | None = None,
    folder: str | pathlib.Path | None = None,
) -> optuna.Study:
    """Tune the arbitration thresholds alpha and beta of shared control with Optuna.

    Runs ``n_trials`` trials of :class:`~sb3_hrlpc.tuning.SharedControlObjective` in the study ``study_name``
    (created, or joined when it exists). Several processes, on one machine or many, that run this with the same
    ``storage`` and ``study_name`` cooperate: each adds its trials to the one study. They must score alike (the
    same pilots, ``n_episodes``, ``seed``, ``crash_weight``, ``rule``, ranges and member): a worker whose set-up
    differs from the study's gets a :class:`ValueError`. Give each worker its own ``sampler_seed``.

    :param model: the trained agent (:class:`~sb3_hrlpc.HRLPC`, ``MaskableQRDQN`` or ``QRDQN``)
    :param pilots: the simulated humans (mapping name -> pilot or pilots with a ``name``), e.g.
        :func:`~sb3_hrlpc.pilots.volunteer_population`
    :param n_trials: trials this call runs (each worker runs its own ``n_trials``)
    :param study_name: the study's name in the storage
    :param storage: where the study lives (see :func:`create_study`); ``None``: ``hrlpc_tuning.db`` (SQLite)
    :param n_episodes: shared-control episodes per pilot and trial
    :param seed: seed of the first evaluation episode (the same for every trial: paired comparisons)
    :param n_jobs: trials run in parallel threads of this process (Optuna's ``n_jobs``)
    :param progress_bar: show Optuna's progress bar
    :param intent_factory: returns a fresh intent decoder for each trial; ``None``:
        :func:`~sb3_hrlpc.shared_control.intent.default_intent_decoder` (as ``SharedControlPolicy``)
    :param member: which HRLPC member assists; ``None``: the best active member
    :param crash_weight: cost of a crash in wins: score = mean win rate - crash_weight * mean crash rate
    :param rule: ``"hrlpc"`` (alpha and beta) or ``"reddy"`` (alpha alone)
    :param alpha_range: search range of alpha, the tolerance for suboptimal human actions
    :param beta_range: search range of beta, the tolerance for dangerous human actions
    :param similarity: the action similarity ``rho``; ``None``: the LunarLander default
    :param sampler: ``"tpe"``, ``"random"`` or an Optuna sampler
    :param pruner: ``"median"``, ``"halving"``, ``"none"`` or an Optuna pruner
    :param sampler_seed: the sampler's seed; ``None``: ``seed``
    :param total_trials: stop once the study holds this many finished (complete or pruned) trials from all workers
    :param timeout: stop starting trials after this many seconds
    :param n_envs: environments stepped together in each evaluation
    :param env_kwargs: keyword arguments of :class:`~sb3_hrlpc.envs.LunarLanderTarget`
    :param folder: folder of the default SQLite file
    :return: the study; ``study.best_params`` holds the best ``alpha`` and ``beta``
    """
    if int(n_trials) < 1:
        raise ValueError(f"n_trials must be >= 1, got {n_trials}.")
    objective = SharedControlObjective(
        model,
        pilots,
        n_episodes=n_episodes,
        seed=seed,
        intent_factory=intent_factory,
        member=member,
        crash_weight=crash_weight,
        alpha_range=alpha_range,
        beta_range=beta_range,
        rule=rule,
        similarity=similarity,
        n_envs=n_envs,
        env_kwargs=env_kwargs,
    )
    study = create_study(
        study_name,
        storage=storage,
        sampler=sampler,
        pruner=pruner,
        seed=seed if sampler_seed is None else sampler_seed,
        folder=folder,
    )
    _check_config(study, objective.config())
    callbacks = []
    if total_trials is not None:
        states = (TrialState.COMPLETE, TrialState.PRUNED)
        callbacks.append(optuna.study.MaxTrialsCallback(int(total_trials), states=states))
    study.optimize(
        objective,
        n_trials=int(n_trials),
        timeout=timeout,
        n_jobs=n_jobs,
        callbacks=callbacks,
        show_progress_bar=progress_bar,
    )
    return study


def best_shared_control(
    study: optuna.Study,
    model: Any,
    intent: Any | None = None,
    member: int | str | None = None,
    similarity: np.ndarray | None = None,
    rule: str | None = None,
) -> SharedControlPolicy:
    """The shared-control policy with the study's best alpha and beta.

    The policy gets the intent decoder that the study tuned: ``intent=None`` builds
    :func:`~sb3_hrlpc.shared_control.intent.default_intent_decoder`, the objective's default, and the study's record
    of its decoder (:func:`~sb3_hrlpc.tuning.objective.describe_decoder`) is checked against it.

    :param study: a study run by :func:`tune_alpha_beta`
    :param model: the agent that was tuned
    :param intent: the intent decoder; ``None``: the default decoder, which must be the one the study tuned (a study
        tuned with another ``intent_factory`` needs that decoder here)
    :param member: the assisting HRLPC member; ``None``: the one the study tuned
    :param similarity: the action similarity ``rho``; ``None``: the LunarLander default
    :param rule: the arbitration rule; ``None``: the one the study tuned
    :raises ValueError: when the study has no completed trial
    """
    states = [trial.state for trial in study.get_trials(deepcopy=False)]
    if TrialState.COMPLETE not in states:
        counts = ", ".join(f"{states.count(s)} {s.name.lower()}" for s in TrialState if states.count(s)) or "none"
        raise ValueError(
            f"The study {study.study_name!r} has no completed trial (trials: {counts}); run tune_alpha_beta first."
        )
    config = study.user_attrs.get(CONFIG_ATTR, {})
    params = study.best_params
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
    return SharedControlPolicy(
        model,
        alpha=params["alpha"],
        beta=params.get("beta", 0.0),
        intent=intent,
        similarity=similarity,
        member=config.get("member") if member is None else member,
        rule=rule or config.get("rule", "hrlpc"),
    )


def tune_copilot(
    copilot: SharedControlPolicy,
    pilots: Mapping[str, Any] | Iterable[Any],
    n_trials: int,
    **kwargs: Any,
) -> tuple[optuna.Study, SharedControlPolicy]:
    """Tune the alpha and beta of an existing shared-control policy, keeping its model, member, decoder and rule.

    This is what ``hrlpc tune`` does with a saved copilot.

    :param copilot: the policy whose thresholds are tuned (left unchanged)
    :param pilots: the simulated humans
    :param n_trials: trials this call runs
    :param kwargs: further keyword arguments of :func:`tune_alpha_beta` (``storage``, ``study_name``, ...)
    :return: the study and a new policy with the best alpha and beta
    """
    kwargs.setdefault("rule", copilot.rule)
    kwargs.setdefault("member", copilot.member)
    kwargs.setdefault("similarity", copilot.similarity)
    kwargs.setdefault("intent_factory", lambda: copy.deepcopy(copilot.intent))
    study = tune_alpha_beta(copilot.model, pilots, n_trials, **kwargs)
    tuned = best_shared_control(
        study, copilot.model, intent=copy.deepcopy(copilot.intent), similarity=kwargs["similarity"]
    )
    return study, tuned
