"""Reading a study: trial counts, whether it tuned anything, the trials table, a trade-off study's Pareto front,
pick and plot."""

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
    """Trials per state: ``{"complete", "pruned", "fail", "running", "waiting"}`` -> count."""
    states = [trial.state for trial in study.get_trials(deepcopy=False)]
    order = (TrialState.COMPLETE, TrialState.PRUNED, TrialState.FAIL, TrialState.RUNNING, TrialState.WAITING)
    return {state.name.lower(): states.count(state) for state in order}


def _completed(study: optuna.Study) -> list[FrozenTrial]:
    return study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))


def all_trials_score_the_same(study: optuna.Study) -> bool:
    """Whether the completed trials tried at least two settings and all scored the same (the "best" is arbitrary)."""
    completed = _completed(study)
    values = {tuple(trial.values) for trial in completed}
    points = {tuple(sorted(trial.params.items())) for trial in completed}
    return len(points) >= 2 and len(values) == 1


def _is_trade_off(study: optuna.Study) -> bool:
    return len(study.directions) > 1


def best_trial(study: optuna.Study, win_tolerance: float = DEFAULT_WIN_TOLERANCE) -> FrozenTrial:
    """The study's best trial, used everywhere in the tuning: for a score study the best score with ties to the
    higher fidelity, then the earlier trial (unlike Optuna's ``best_trial``); for a trade-off study
    :func:`pick_trade_off`.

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
    """Every trial as a row, in trial order (``hrlpc tune``'s ``trials.csv``): Optuna's columns, then ``state``,
    ``baseline``, ``best`` (:func:`best_trial`), ``rank`` (score studies) and :data:`INTERVAL_COLUMNS`.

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
    """A trade-off study's completed trials as rows, with whether each meets the crash limit."""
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
    """A trade-off study's Pareto front: the feasible completed trials no other feasible trial dominates.

    :return: columns ``number``, ``alpha``, ``beta``, ``win_rate``, ``fidelity``, ``crash_rate``, best win rate first
    :raises ValueError: for a single-objective study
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
    """A trade-off study's pick: among feasible trials, the highest fidelity within ``win_tolerance`` of the best
    win rate (ties: higher win rate, lower crash rate, earlier trial).

    :param study: a study run by :func:`tune_trade_off`
    :param win_tolerance: win rate that may be given up for fidelity, in [0, 1]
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
    """Draw a trade-off study as a PNG: win rate against fidelity, the Pareto front and the picked trial.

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

    def xy(points: list[dict[str, Any]]) -> tuple[list[float], list[float]]:
        return [r["win_rate"] for r in points], [r["fidelity"] for r in points]

    if feasible:
        crashes = [r["crash_rate"] for r in feasible]
        vmax = max(0.01, max(r["crash_rate"] for r in rows))
        points = ax.scatter(*xy(feasible), c=crashes, cmap="viridis_r", vmin=0.0, vmax=vmax, s=30, label="trials")
        fig.colorbar(points, ax=ax, label="crash rate")
    if infeasible:
        ax.scatter(*xy(infeasible), marker="x", color="grey", label="crash rate above the limit")
    if len(front):
        line = front.sort_values("win_rate")
        ax.plot(line["win_rate"], line["fidelity"], "-o", color="tab:red", mfc="none", label="Pareto front")
        picked = pick_trade_off(study, win_tolerance)
        best_win = max(r["win_rate"] for r in feasible)
        ax.axvspan(best_win - win_tolerance, best_win, color="tab:red", alpha=0.08, label=f"within {win_tolerance}")
        star = dict(
            marker="*", s=250, color="gold", edgecolor="black", zorder=5, label=f"picked: trial {picked.number}"
        )
        ax.scatter(*xy([picked.user_attrs]), **star)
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
