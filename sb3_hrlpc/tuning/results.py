"""Reading a finished study: its trial counts, whether it tuned anything, and a trade-off study's Pareto front, pick
and plot."""

from __future__ import annotations

import pathlib
from typing import Any

import numpy as np
import optuna
import pandas as pd
from optuna.trial import FrozenTrial, TrialState

from sb3_hrlpc.tuning.baseline import BASELINE_ATTR, best_score_trial, ranked_trials
from sb3_hrlpc.tuning.objective import CONFIG_ATTR

#: How much win rate the trade-off rule gives up for fidelity (see :func:`pick_trade_off`).
DEFAULT_WIN_TOLERANCE = 0.05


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


def best_trial(study: optuna.Study, win_tolerance: float = DEFAULT_WIN_TOLERANCE) -> FrozenTrial:
    """The study's best trial, the one every part of the tuning uses (the tuned copilot, ``hrlpc tune``'s summary,
    the ``best`` and ``rank`` columns of :func:`trials_frame`).

    For a score study: the best score; among trials whose scores are equal (within
    :data:`~sb3_hrlpc.tuning.baseline.SCORE_TIE`), the higher mean fidelity, then the earlier trial (Optuna's
    ``study.best_trial`` takes the earlier one whatever its fidelity). For a trade-off study: :func:`pick_trade_off`.

    :param study: a study of :func:`~sb3_hrlpc.tuning.tune_alpha_beta` or :func:`~sb3_hrlpc.tuning.tune_trade_off`
    :param win_tolerance: a trade-off study's tolerance (see :func:`pick_trade_off`)
    :raises ValueError: when the study has no completed (for a trade-off study: feasible) trial
    """
    return pick_trade_off(study, win_tolerance) if _is_trade_off(study) else best_score_trial(study)


#: The interval columns of :func:`trials_frame`, from the trials' user attributes.
INTERVAL_COLUMNS = (
    "n_episodes",
    "win_rate_ci_low",
    "win_rate_ci_high",
    "crash_rate_ci_low",
    "crash_rate_ci_high",
    "score_se",
)


def trials_frame(study: optuna.Study, win_tolerance: float = DEFAULT_WIN_TOLERANCE) -> pd.DataFrame:
    """Every trial of the study as a row (``hrlpc tune``'s ``trials.csv``), in trial order.

    Optuna's columns (``number``, ``value`` or ``values_*``, ``params_*``, ``user_attrs_*``: ``user_attrs_win_rate``,
    ``user_attrs_crash_rate``, ``user_attrs_fidelity``, ...), then ``state``, ``baseline`` (the trial at the
    copilot's own setting), ``best`` (:func:`best_trial`), ``rank`` (1 for the best completed trial of a score study,
    by the same rule, 2 for the best of the rest, ...; empty otherwise) and the numbers of
    :data:`INTERVAL_COLUMNS`: each trial's ``n_episodes`` (all pilots), the 95% Wilson intervals of its win rate
    (``win_rate_ci_low`` <= ``user_attrs_win_rate`` <= ``win_rate_ci_high``) and crash rate, and ``score_se``, the
    standard error of its score (empty where a trial has not recorded them). These columns are not repeated as
    ``user_attrs_*``, nor are the episodes' scores.

    :param study: the study
    :param win_tolerance: a trade-off study's tolerance of :func:`pick_trade_off`, for ``best``
    """
    trials = study.get_trials(deepcopy=False)
    value = "values" if _is_trade_off(study) else "value"
    frame = study.trials_dataframe(attrs=("number", value, "params", "user_attrs"))
    repeated = [f"user_attrs_{name}" for name in (*INTERVAL_COLUMNS, BASELINE_ATTR, "episode_scores")]
    frame = frame.drop(columns=repeated, errors="ignore")
    frame["state"] = [t.state.name for t in trials]
    frame["baseline"] = [t.user_attrs.get(BASELINE_ATTR) is True for t in trials]
    try:
        best = best_trial(study, win_tolerance).number
    except ValueError:  # no completed (feasible) trial
        best = None
    frame["best"] = [t.number == best for t in trials]
    ranks = {} if _is_trade_off(study) else {t.number: i + 1 for i, t in enumerate(ranked_trials(study))}
    frame["rank"] = pd.array([ranks.get(t.number) for t in trials], dtype="Int64")
    for column in INTERVAL_COLUMNS:
        frame[column] = [float(t.user_attrs.get(column, np.nan)) for t in trials]
    frame["n_episodes"] = pd.array([None if np.isnan(n) else int(n) for n in frame["n_episodes"]], dtype="Int64")
    return frame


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
