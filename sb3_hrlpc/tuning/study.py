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
import pandas as pd
from optuna.pruners import BasePruner, MedianPruner, NopPruner, SuccessiveHalvingPruner
from optuna.samplers import BaseSampler, RandomSampler, TPESampler
from optuna.storages import BaseStorage
from optuna.trial import FrozenTrial, TrialState

from sb3_hrlpc.shared_control.intent import default_intent_decoder
from sb3_hrlpc.shared_control.policy import SharedControlPolicy
from sb3_hrlpc.shared_control.trust import OutcomeTrust
from sb3_hrlpc.tuning.objective import (
    CONFIG_ATTR,
    TRIALS_TAKE_CONSTRAINTS,
    SharedControlObjective,
    TradeOffObjective,
    check_study_config,
    crash_constraint,
    describe_decoder,
)
from sb3_hrlpc.tuning.storage import DEFAULT_HEARTBEAT_INTERVAL, make_storage

#: Default name of the study that tunes alpha and beta.
DEFAULT_STUDY_NAME = "hrlpc_alpha_beta"
#: Default name of the multi-objective study of the win-rate / fidelity trade-off.
DEFAULT_TRADE_OFF_STUDY_NAME = "hrlpc_trade_off"
#: How much win rate the trade-off rule gives up for fidelity (see :func:`pick_trade_off`).
DEFAULT_WIN_TOLERANCE = 0.05
#: Study user attribute holding the objective's set-up (see :meth:`SharedControlObjective.config`).

SAMPLERS = ("tpe", "random")
PRUNERS = ("median", "halving", "none")


class FlatStudyWarning(UserWarning):
    """Every completed trial of a study scored the same: its "best" thresholds are an arbitrary draw."""


def make_sampler(
    sampler: str | BaseSampler = "tpe",
    seed: int | None = 0,
    n_startup_trials: int = 10,
    constraints_func: Callable[[FrozenTrial], Sequence[float]] | None = None,
) -> BaseSampler:
    """The Optuna sampler named ``sampler``.

    :param sampler: ``"tpe"`` (multivariate TPE with the constant-liar heuristic, so that parallel workers do not
        all try the same point; single- or multi-objective), ``"random"``, or a sampler object (returned as it is)
    :param seed: the sampler's seed (``None``: unseeded); give each worker of a distributed study its own
    :param n_startup_trials: random trials before TPE starts modelling (as RL Zoo's ``--n-startup-trials``)
    :param constraints_func: TPE's constraints (values ``<= 0`` are feasible), e.g.
        :func:`~sb3_hrlpc.tuning.objective.crash_constraint`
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
    directions: Sequence[str] = ("maximize",),
    constraints_func: Callable[[FrozenTrial], Sequence[float]] | None = None,
    heartbeat_interval: int | None = DEFAULT_HEARTBEAT_INTERVAL,
    grace_period: int | None = None,
) -> optuna.Study:
    """Create (or join) a study that maximises the shared-control score (or, with ``directions``, several values).

    With ``load_if_exists=True`` (the default) several processes that call this with the same ``study_name`` and
    ``storage`` share one study: each one's trials are visible to the others' samplers (RL Zoo's distributed
    search).

    :param study_name: the study's name in the storage
    :param storage: ``None`` (SQLite file ``hrlpc_tuning.db`` in ``folder`` or the working directory), a ``.log``
        journal file, a ``.db`` SQLite file, ``"memory"``, a database URL (``sqlite:///``,
        ``postgresql+psycopg2://``, ``mysql://``) or an Optuna storage; see
        :func:`~sb3_hrlpc.tuning.storage.make_storage`
    :param sampler: ``"tpe"``, ``"random"`` or an Optuna sampler (see :func:`make_sampler`)
    :param pruner: ``"median"``, ``"halving"``, ``"none"`` or an Optuna pruner (see :func:`make_pruner`)
    :param seed: the sampler's seed
    :param load_if_exists: join the study if one of that name exists, instead of failing
    :param folder: folder of the default SQLite file
    :param directions: one direction per objective value: ``("maximize",)`` for the score,
        ``TradeOffObjective.directions`` for the trade-off
    :param constraints_func: the sampler's constraints (see :func:`make_sampler`)
    :param heartbeat_interval: seconds between heartbeats of a running trial in a database storage, so that a dead
        worker's trial is failed and retried (see :func:`~sb3_hrlpc.tuning.storage.make_storage`); ``None``: none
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
    objective: SharedControlObjective,
    n_trials: int,
    study_name: str,
    storage: str | pathlib.Path | BaseStorage | None,
    sampler: str | BaseSampler,
    pruner: str | BasePruner,
    seed: int,
    sampler_seed: int | None,
    total_trials: int | None,
    timeout: float | None,
    n_jobs: int,
    progress_bar: bool,
    folder: str | pathlib.Path | None,
    heartbeat_interval: int | None,
    grace_period: int | None,
) -> optuna.Study:
    """Create or join the study, check that it scores as ``objective`` does, run the trials, flag a flat study."""
    if int(n_trials) < 1:
        raise ValueError(f"n_trials must be >= 1, got {n_trials}.")
    if total_trials is not None and int(total_trials) < 1:
        raise ValueError(f"total_trials must be None or >= 1, got {total_trials}.")
    trade_off = isinstance(objective, TradeOffObjective)
    limited = trade_off and objective.max_crash_rate is not None
    constraints_func = crash_constraint if limited and not TRIALS_TAKE_CONSTRAINTS else None
    study = create_study(
        study_name,
        storage=storage,
        sampler=sampler,
        pruner=pruner,
        seed=seed if sampler_seed is None else sampler_seed,
        folder=folder,
        directions=objective.directions if trade_off else ("maximize",),
        constraints_func=constraints_func,
        heartbeat_interval=heartbeat_interval,
        grace_period=grace_period,
    )
    check_study_config(study, objective.study_config())
    if sampler_seed is None and seed is not None and study.trials and not isinstance(sampler, BaseSampler):
        # the same command run again: a sampler seeded as the first run's would draw the first run's points again
        study.sampler = make_sampler(sampler, seed=seed + len(study.trials), constraints_func=constraints_func)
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
    if all_trials_score_the_same(study):
        warnings.warn(
            f"Every completed trial of the study {study.study_name!r} scored the same ({study.trials[0].values}): "
            "alpha and beta make no difference with these pilots and episodes, so the best trial is an arbitrary "
            "draw, not a tuned setting. Use more episodes, or a copilot whose member disagrees with the pilots.",
            FlatStudyWarning,
            stacklevel=3,
        )
    return study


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
    heartbeat_interval: int | None = DEFAULT_HEARTBEAT_INTERVAL,
    grace_period: int | None = None,
    min_q_range: float | Sequence[float] = 0.0,
    override_action: str = "best",
    cost_memory: float | None = None,
    trust: OutcomeTrust | None = None,
) -> optuna.Study:
    """Tune the arbitration thresholds alpha and beta of shared control with Optuna.

    Runs ``n_trials`` trials of :class:`~sb3_hrlpc.tuning.SharedControlObjective` in the study ``study_name``
    (created, or joined when it exists). Several processes, on one machine or many, that run this with the same
    ``storage`` and ``study_name`` cooperate: each adds its trials to the one study. They must score alike (the
    same pilots, ``n_episodes``, ``seed``, ``crash_weight``, ``rule``, ranges, member and decoder): a worker whose
    set-up differs from the study's gets a :class:`ValueError`. Give each worker its own ``sampler_seed``. In a
    database storage a worker that dies mid-trial (killed, its machine lost) leaves no trial RUNNING for ever: its
    heartbeat stops, and the trial is failed and retried (see :func:`~sb3_hrlpc.tuning.storage.make_storage`).

    When every completed trial scored the same, a :class:`FlatStudyWarning` says that the thresholds make no
    difference (:func:`all_trials_score_the_same` tells afterwards).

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
    :param sampler_seed: the sampler's seed; ``None``: ``seed`` plus the number of trials the study already holds,
        so that running the same tuning again draws new points
    :param total_trials: stop once the study holds this many finished (complete or pruned) trials from all workers
    :param timeout: stop starting trials after this many seconds
    :param n_envs: environments stepped together in each evaluation
    :param env_kwargs: keyword arguments of :class:`~sb3_hrlpc.envs.LunarLanderTarget`
    :param folder: folder of the default SQLite file
    :param heartbeat_interval: seconds between heartbeats of a running trial (database storages); ``None``: none
    :param grace_period: seconds without a heartbeat before a trial counts as dead; ``None``: twice the interval
    :param min_q_range: the arbitration's Q-range floor ``m``: a number fixes it (0: the paper's rule), a
        ``(low, high)`` pair tunes it too
    :param override_action: what the copilot executes when it overrides (``SharedControlPolicy``), fixed
    :param cost_memory: the cost budget's ``lambda`` (``SharedControlPolicy``; ``None``: none), fixed
    :param trust: an :class:`~sb3_hrlpc.shared_control.OutcomeTrust` every trial's copilot gets (``None``: none), fixed
    :return: the study; ``study.best_params`` holds the best ``alpha`` and ``beta`` (and ``min_q_range`` if tuned)
    """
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
        min_q_range=min_q_range,
        override_action=override_action,
        cost_memory=cost_memory,
        trust=trust,
    )
    return _optimize(
        objective,
        n_trials,
        study_name,
        storage,
        sampler,
        pruner,
        seed,
        sampler_seed,
        total_trials,
        timeout,
        n_jobs,
        progress_bar,
        folder,
        heartbeat_interval,
        grace_period,
    )


def tune_trade_off(
    model: Any,
    pilots: Mapping[str, Any] | Iterable[Any],
    n_trials: int,
    max_crash_rate: float | None = None,
    study_name: str = DEFAULT_TRADE_OFF_STUDY_NAME,
    storage: str | pathlib.Path | BaseStorage | None = None,
    n_episodes: int = 10,
    seed: int = 0,
    n_jobs: int = 1,
    progress_bar: bool = False,
    intent_factory: Callable[[], Any] | None = None,
    member: int | str | None = None,
    rule: str = "hrlpc",
    alpha_range: Sequence[float] = (0.0, 1.0),
    beta_range: Sequence[float] = (0.0, 1.0),
    similarity: np.ndarray | None = None,
    sampler: str | BaseSampler = "tpe",
    sampler_seed: int | None = None,
    total_trials: int | None = None,
    timeout: float | None = None,
    n_envs: int = 16,
    env_kwargs: dict[str, Any] | None = None,
    folder: str | pathlib.Path | None = None,
    heartbeat_interval: int | None = DEFAULT_HEARTBEAT_INTERVAL,
    grace_period: int | None = None,
    min_q_range: float | Sequence[float] = 0.0,
    override_action: str = "best",
    cost_memory: float | None = None,
    trust: OutcomeTrust | None = None,
) -> optuna.Study:
    """Tune alpha and beta for the trade-off people care about: win rate against fidelity (multi-objective).

    A multi-objective study (:class:`~sb3_hrlpc.tuning.objective.TradeOffObjective`) maximises the win rate and the
    fidelity, the share of steps on which the human's own action is executed; crashes are a constraint (a trial
    whose mean crash rate exceeds ``max_crash_rate`` is infeasible) or, with ``max_crash_rate=None``, a third
    objective to minimise. Trials are not pruned. :func:`pareto_front` lists the non-dominated trials,
    :func:`plot_pareto_front` draws them, :func:`pick_trade_off` picks one by the stated rule (the highest fidelity
    within ``win_tolerance`` of the best win rate) and :func:`best_shared_control` builds that copilot.

    The other arguments are :func:`tune_alpha_beta`'s (workers share a study the same way); the default study name
    is ``"hrlpc_trade_off"``.

    :param max_crash_rate: the highest acceptable mean crash rate in [0, 1]; ``None``: minimise it as an objective
    :return: the study (directions: maximize win rate, maximize fidelity[, minimize crash rate])
    """
    objective = TradeOffObjective(
        model,
        pilots,
        max_crash_rate=max_crash_rate,
        n_episodes=n_episodes,
        seed=seed,
        intent_factory=intent_factory,
        member=member,
        alpha_range=alpha_range,
        beta_range=beta_range,
        rule=rule,
        similarity=similarity,
        n_envs=n_envs,
        env_kwargs=env_kwargs,
        min_q_range=min_q_range,
        override_action=override_action,
        cost_memory=cost_memory,
        trust=trust,
    )
    return _optimize(
        objective,
        n_trials,
        study_name,
        storage,
        sampler,
        "none",
        seed,
        sampler_seed,
        total_trials,
        timeout,
        n_jobs,
        progress_bar,
        folder,
        heartbeat_interval,
        grace_period,
    )


# ---------------------------------------------------------------------------- reading a study
def trial_counts(study: optuna.Study) -> dict[str, int]:
    """How many trials of the study are in each state: ``{"complete": .., "pruned": .., "fail": .., "running": ..,
    "waiting": ..}`` (a failed trial whose worker died is retried as a new, waiting trial)."""
    states = [trial.state for trial in study.get_trials(deepcopy=False)]
    order = (TrialState.COMPLETE, TrialState.PRUNED, TrialState.FAIL, TrialState.RUNNING, TrialState.WAITING)
    return {state.name.lower(): states.count(state) for state in order}


def _completed(study: optuna.Study) -> list[FrozenTrial]:
    return study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))


def all_trials_score_the_same(study: optuna.Study) -> bool:
    """Whether the study's completed trials tried at least two different settings and all scored the same (every
    objective value equal).

    Then its "best" thresholds are an arbitrary draw: alpha and beta make no difference with these pilots and
    episodes (a copilot whose member never disagrees with them, too few episodes to see a difference).
    """
    completed = _completed(study)
    values = {tuple(trial.values) for trial in completed}
    points = {tuple(sorted(trial.params.items())) for trial in completed}
    return len(points) >= 2 and len(values) == 1


def _is_trade_off(study: optuna.Study) -> bool:
    return len(study.directions) > 1


def _trade_off_rows(study: optuna.Study) -> list[dict[str, Any]]:
    """The completed trials of a trade-off study as rows, with whether each meets the crash limit."""
    limit = study.user_attrs.get(CONFIG_ATTR, {}).get("max_crash_rate")
    rows = []
    for trial in _completed(study):
        attrs = trial.user_attrs
        rows.append(
            {
                "number": trial.number,
                "alpha": trial.params["alpha"],
                "beta": trial.params.get("beta", 0.0),
                "win_rate": float(attrs["win_rate"]),
                "fidelity": float(attrs["fidelity"]),
                "crash_rate": float(attrs["crash_rate"]),
                "feasible": limit is None or float(attrs["crash_rate"]) <= limit,
            }
        )
    return rows


def _require_trade_off(study: optuna.Study) -> None:
    if not _is_trade_off(study):
        raise ValueError(
            f"The study {study.study_name!r} has one objective (the score); the Pareto front belongs to a trade-off "
            "study (tune_trade_off, hrlpc tune --trade-off)."
        )


def pareto_front(study: optuna.Study) -> pd.DataFrame:
    """The trade-off study's Pareto front: the feasible completed trials that no other feasible trial dominates.

    A trial dominates another when it is at least as good in every objective (higher win rate and fidelity; lower
    crash rate when the crash rate is an objective) and better in one. Infeasible trials (crash rate above the
    study's ``max_crash_rate``) are left out.

    :return: columns ``number``, ``alpha``, ``beta``, ``win_rate``, ``fidelity``, ``crash_rate``, best win rate first
    """
    _require_trade_off(study)
    objectives = study.user_attrs.get(CONFIG_ATTR, {}).get("objectives", ["win_rate", "fidelity", "crash_rate"])
    sign = {"win_rate": 1.0, "fidelity": 1.0, "crash_rate": -1.0}
    rows = [r for r in _trade_off_rows(study) if r["feasible"]]
    points = np.array([[sign[k] * r[k] for k in objectives] for r in rows]).reshape(len(rows), len(objectives))
    front = [
        row
        for i, row in enumerate(rows)
        if not any(np.all(points[j] >= points[i]) and np.any(points[j] > points[i]) for j in range(len(rows)))
    ]
    columns = ["number", "alpha", "beta", "win_rate", "fidelity", "crash_rate"]
    frame = pd.DataFrame(front, columns=columns + ["feasible"])[columns]
    return frame.sort_values(["win_rate", "fidelity"], ascending=False, ignore_index=True)


def pick_trade_off(study: optuna.Study, win_tolerance: float = DEFAULT_WIN_TOLERANCE) -> FrozenTrial:
    """Pick one trial of a trade-off study by a stated rule: **the highest fidelity within ``win_tolerance`` of the
    best win rate**.

    Among the feasible completed trials (crash rate within the study's limit, if it has one), let ``W`` be the best
    win rate; of the trials with win rate ``>= W - win_tolerance``, take the one with the highest fidelity; ties go
    to the higher win rate, then the lower crash rate, then the earlier trial. The pick is on the Pareto front.

    :param study: a study run by :func:`tune_trade_off`
    :param win_tolerance: how much win rate (a fraction, in [0, 1]) may be given up for fidelity; 0 takes the
        most faithful of the best-winning trials
    :raises ValueError: for a single-objective study, or one without a feasible completed trial
    """
    _require_trade_off(study)
    if not 0.0 <= float(win_tolerance) <= 1.0:
        raise ValueError(f"win_tolerance must be a fraction in [0, 1], got {win_tolerance}.")
    rows = [r for r in _trade_off_rows(study) if r["feasible"]]
    if not rows:
        counts = ", ".join(f"{n} {state}" for state, n in trial_counts(study).items() if n) or "none"
        raise ValueError(
            f"The study {study.study_name!r} has no completed trial within its crash limit (trials: {counts}); run "
            "more trials, or allow a higher max_crash_rate."
        )
    best_win = max(r["win_rate"] for r in rows)
    close = [r for r in rows if r["win_rate"] >= best_win - float(win_tolerance) - 1e-12]
    chosen = max(close, key=lambda r: (r["fidelity"], r["win_rate"], -r["crash_rate"], -r["number"]))
    return study.trials[chosen["number"]]


def plot_pareto_front(
    study: optuna.Study, path: str | pathlib.Path, win_tolerance: float = DEFAULT_WIN_TOLERANCE
) -> pathlib.Path:
    """Draw a trade-off study as a PNG: every trial's win rate against its fidelity (coloured by crash rate), the
    Pareto front joined by a line, the band within ``win_tolerance`` of the best win rate and the picked trial.

    :param study: a study run by :func:`tune_trade_off`
    :param path: the PNG file to write
    :param win_tolerance: the tolerance of :func:`pick_trade_off`
    :return: the path
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    _require_trade_off(study)
    rows = _trade_off_rows(study)
    front = pareto_front(study)
    fig, ax = plt.subplots(figsize=(7, 5))
    feasible = [r for r in rows if r["feasible"]]
    infeasible = [r for r in rows if not r["feasible"]]
    if feasible:
        points = ax.scatter(
            [r["win_rate"] for r in feasible],
            [r["fidelity"] for r in feasible],
            c=[r["crash_rate"] for r in feasible],
            cmap="viridis_r",
            vmin=0.0,
            vmax=max(0.01, max(r["crash_rate"] for r in rows)),
            s=30,
            label="trials",
        )
        fig.colorbar(points, ax=ax, label="crash rate")
    if infeasible:
        ax.scatter(
            [r["win_rate"] for r in infeasible],
            [r["fidelity"] for r in infeasible],
            marker="x",
            color="grey",
            label="crash rate above the limit",
        )
    if len(front):
        line = front.sort_values("win_rate")
        ax.plot(line["win_rate"], line["fidelity"], "-o", color="tab:red", mfc="none", label="Pareto front")
        picked = pick_trade_off(study, win_tolerance)
        best_win = max(r["win_rate"] for r in feasible)
        ax.axvspan(best_win - win_tolerance, best_win, color="tab:red", alpha=0.08, label=f"within {win_tolerance}")
        ax.scatter(
            [picked.user_attrs["win_rate"]],
            [picked.user_attrs["fidelity"]],
            marker="*",
            s=250,
            color="gold",
            edgecolor="black",
            zorder=5,
            label=f"picked: trial {picked.number}",
        )
    ax.set_xlabel("win rate (mean over pilots)")
    ax.set_ylabel("fidelity (share of steps with the human's own action)")
    ax.set_title(f"{study.study_name}: {len(rows)} trials, {len(front)} on the Pareto front")
    ax.set_xlim(-0.05, 1.05)
    ax.set_ylim(-0.05, 1.05)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower left", fontsize=8)
    fig.tight_layout()
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def best_shared_control(
    study: optuna.Study,
    model: Any,
    intent: Any | None = None,
    member: int | str | None = None,
    similarity: np.ndarray | None = None,
    rule: str | None = None,
    win_tolerance: float = DEFAULT_WIN_TOLERANCE,
) -> SharedControlPolicy:
    """The shared-control policy with the study's best alpha and beta.

    For a score study (:func:`tune_alpha_beta`) the best trial's; for a trade-off study (:func:`tune_trade_off`) the
    trial that :func:`pick_trade_off` picks (the highest fidelity within ``win_tolerance`` of the best win rate).

    The policy gets the intent decoder that the study tuned: ``intent=None`` builds
    :func:`~sb3_hrlpc.shared_control.intent.default_intent_decoder`, the objective's default, and the study's record
    of its decoder (:func:`~sb3_hrlpc.tuning.objective.describe_decoder`) is checked against it.

    :param study: a study run by :func:`tune_alpha_beta` or :func:`tune_trade_off`
    :param model: the agent that was tuned
    :param intent: the intent decoder; ``None``: the default decoder, which must be the one the study tuned (a study
        tuned with another ``intent_factory`` needs that decoder here)
    :param member: the assisting HRLPC member; ``None``: the one the study tuned
    :param similarity: the action similarity ``rho``; ``None``: the LunarLander default
    :param rule: the arbitration rule; ``None``: the one the study tuned
    :param win_tolerance: a trade-off study's tolerance (see :func:`pick_trade_off`)
    :raises ValueError: when the study has no completed trial
    """
    states = [trial.state for trial in study.get_trials(deepcopy=False)]
    if TrialState.COMPLETE not in states:
        counts = ", ".join(f"{states.count(s)} {s.name.lower()}" for s in TrialState if states.count(s)) or "none"
        raise ValueError(
            f"The study {study.study_name!r} has no completed trial (trials: {counts}); run tune_alpha_beta first."
        )
    config = study.user_attrs.get(CONFIG_ATTR, {})
    params = pick_trade_off(study, win_tolerance).params if _is_trade_off(study) else study.best_params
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
    return SharedControlPolicy(
        model,
        alpha=params["alpha"],
        beta=params.get("beta", 0.0),
        intent=intent,
        similarity=similarity,
        member=config.get("member") if member is None else member,
        rule=rule or config.get("rule", "hrlpc"),
        min_q_range=params.get("min_q_range", 0.0 if isinstance(fixed_floor, list) else fixed_floor),
        override_action=config.get("override_action", "best"),
        cost_memory=config.get("cost_memory"),
        trust=None if config.get("trust") is None else OutcomeTrust.from_dict(config["trust"]),
    )


def tune_copilot(
    copilot: SharedControlPolicy,
    pilots: Mapping[str, Any] | Iterable[Any],
    n_trials: int,
    trade_off: bool = False,
    win_tolerance: float = DEFAULT_WIN_TOLERANCE,
    **kwargs: Any,
) -> tuple[optuna.Study, SharedControlPolicy]:
    """Tune the alpha and beta of an existing shared-control policy, keeping its model, member, decoder, rule,
    override action, cost budget, trust and Q-range floor (unless ``min_q_range=(low, high)`` asks to tune it too).

    This is what ``hrlpc tune`` does with a saved copilot. When every trial scored the same
    (:func:`all_trials_score_the_same`), nothing was learnt: the returned policy keeps the copilot's own alpha and
    beta (and a :class:`FlatStudyWarning` says so).

    :param copilot: the policy whose thresholds are tuned (left unchanged)
    :param pilots: the simulated humans
    :param n_trials: trials this call runs
    :param trade_off: tune the win-rate / fidelity trade-off (:func:`tune_trade_off`) instead of the score
        (:func:`tune_alpha_beta`)
    :param win_tolerance: with ``trade_off``, the tolerance of :func:`pick_trade_off`
    :param kwargs: further keyword arguments of :func:`tune_alpha_beta` or :func:`tune_trade_off` (``storage``,
        ``study_name``, ``max_crash_rate``, ...)
    :return: the study and a new policy with the chosen alpha and beta
    """
    kwargs.setdefault("rule", copilot.rule)
    kwargs.setdefault("member", copilot.member)
    kwargs.setdefault("similarity", copilot.similarity)
    kwargs.setdefault("intent_factory", lambda: copy.deepcopy(copilot.intent))
    kwargs.setdefault("min_q_range", copilot.min_q_range)
    kwargs.setdefault("override_action", copilot.override_action)
    kwargs.setdefault("cost_memory", copilot.cost_memory)
    kwargs.setdefault("trust", copilot.trust)
    study = (tune_trade_off if trade_off else tune_alpha_beta)(copilot.model, pilots, n_trials, **kwargs)
    intent = copy.deepcopy(copilot.intent)
    if all_trials_score_the_same(study):
        tuned = SharedControlPolicy(
            copilot.model,
            alpha=copilot.alpha,
            beta=copilot.beta,
            intent=intent,
            similarity=kwargs["similarity"],
            member=kwargs["member"],
            rule=kwargs["rule"],
            min_q_range=copilot.min_q_range,
            override_action=copilot.override_action,
            cost_memory=copilot.cost_memory,
            trust=copilot.trust,
        )
        return study, tuned
    tuned = best_shared_control(
        study, copilot.model, intent=intent, similarity=kwargs["similarity"], win_tolerance=win_tolerance
    )
    return study, tuned
