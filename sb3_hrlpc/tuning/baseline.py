"""Telling a tuned setting from noise: the baseline trial (the copilot's own setting), each trial's interval, the
best trial (score ties broken by fidelity) and a paired comparison of the two (:func:`compare_with_baseline`)."""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import optuna
from optuna.trial import FrozenTrial, TrialState

from sb3_hrlpc.shared_control.evaluation import wilson_interval

#: User attribute marking the baseline trial (``True``; a racing duplicate sets it ``False`` when it runs).
BASELINE_ATTR = "baseline"
#: Scores closer than this are equal; the higher fidelity then wins.
SCORE_TIE = 1e-9
#: Two-sided 95% normal quantile.
Z_95 = 1.959963984540054
#: Two-sided level of the sign-flip test.
LEVEL = 0.05
#: Episodes needed beyond this factor of those flown are not worth suggesting.
PRACTICAL_FACTOR = 50
#: States in which a baseline trial still counts.
_LIVE = (TrialState.WAITING, TrialState.RUNNING, TrialState.COMPLETE, TrialState.PRUNED)


class NoiseWarning(UserWarning):
    """The best trial is not distinguishably better than the baseline (the copilot's own alpha and beta)."""


def interval_attrs(
    win_rate: float, crash_rate: float, n_episodes: int, episode_scores: Sequence[float] | None, crash_weight: float
) -> dict[str, Any]:
    """A trial's uncertainty after ``n_episodes`` (all pilots): 95% Wilson intervals ``win_rate_ci_low/high`` and
    ``crash_rate_ci_low/high``, ``score_se`` (from ``episode_scores`` when given, else from the rates) and
    ``episode_scores``."""
    n = int(n_episodes)
    win_low, win_high = wilson_interval(win_rate * n, n)
    crash_low, crash_high = wilson_interval(crash_rate * n, n)
    if episode_scores is not None and len(episode_scores) == n:
        se = float(np.std(episode_scores, ddof=1) / math.sqrt(n)) if n > 1 else float("nan")
    else:
        score = win_rate - crash_weight * crash_rate
        variance = max(0.0, win_rate + crash_weight**2 * crash_rate - score**2)
        se = math.sqrt(variance / (n - 1)) if n > 1 else float("nan")  # the sample variance's n / (n - 1)
    attrs: dict[str, Any] = {
        "n_episodes": n,
        "win_rate_ci_low": win_low,
        "win_rate_ci_high": win_high,
        "crash_rate_ci_low": crash_low,
        "crash_rate_ci_high": crash_high,
        "score_se": se,
    }
    if episode_scores is not None:
        attrs["episode_scores"] = [float(s) for s in episode_scores]
    return attrs


def _live_baselines(trials: Sequence[FrozenTrial]) -> list[FrozenTrial]:
    return [t for t in trials if t.user_attrs.get(BASELINE_ATTR) is True and t.state in _LIVE]


def enqueue_baseline(study: optuna.Study, params: Mapping[str, float] | None) -> bool:
    """Enqueue the baseline trial at ``params`` unless the study has a live one (a racing duplicate gives up its
    mark in :func:`claim_baseline`).

    :param study: the study
    :param params: the copilot's own setting; ``None``: no baseline (outside the search ranges)
    :return: whether a baseline trial was enqueued
    """
    if params is None or _live_baselines(study.get_trials(deepcopy=False)):
        return False
    study.enqueue_trial(dict(params), user_attrs={BASELINE_ATTR: True})
    return True


def claim_baseline(trial: optuna.Trial) -> bool:
    """Whether ``trial`` is the baseline: marked and no earlier live one is (else its mark is set ``False``)."""
    if trial.user_attrs.get(BASELINE_ATTR) is not True:
        return False
    earlier = [t for t in _live_baselines(trial.study.get_trials(deepcopy=False)) if t.number < trial.number]
    if earlier:
        trial.set_user_attr(BASELINE_ATTR, False)
        return False
    return True


def baseline_trial(study: optuna.Study) -> FrozenTrial | None:
    """The study's earliest completed baseline trial, or ``None``."""
    done = [t for t in _live_baselines(study.get_trials(deepcopy=False)) if t.state == TrialState.COMPLETE]
    return min(done, key=lambda t: t.number) if done else None


def _fidelity(trial: FrozenTrial) -> float:
    value = float(trial.user_attrs.get("fidelity", float("nan")))
    return value if np.isfinite(value) else -math.inf


def _pick(trials: Sequence[FrozenTrial], sign: float) -> FrozenTrial:
    """Best score; ties (within :data:`SCORE_TIE`) go to the higher fidelity, then the earlier trial."""
    top = max(sign * t.value for t in trials)
    tied = [t for t in trials if sign * t.value >= top - SCORE_TIE]
    return max(tied, key=lambda t: (_fidelity(t), -t.number))


def ranked_trials(study: optuna.Study) -> list[FrozenTrial]:
    """A score study's completed trials, best first by :func:`best_score_trial`'s rule."""
    sign = 1.0 if study.direction == optuna.study.StudyDirection.MAXIMIZE else -1.0
    remaining = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    ranked = []
    while remaining:
        chosen = _pick(remaining, sign)
        ranked.append(chosen)
        remaining = [t for t in remaining if t.number != chosen.number]
    return ranked


def best_score_trial(study: optuna.Study) -> FrozenTrial:
    """A score study's best completed trial: best score, ties to the higher fidelity, then the earlier trial.

    :raises ValueError: when the study has no completed trial
    """
    completed = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    if not completed:
        raise ValueError(f"The study {study.study_name!r} has no completed trial; run some trials first.")
    sign = 1.0 if study.direction == optuna.study.StudyDirection.MAXIMIZE else -1.0
    return _pick(completed, sign)


@dataclasses.dataclass(frozen=True)
class BaselineComparison:
    """The best trial against the baseline (:func:`compare_with_baseline`).

    :param best: the best trial (:func:`best_score_trial`)
    :param baseline: the baseline trial (the copilot's own setting)
    :param difference: best score - baseline score
    :param standard_error: standard error of ``difference`` (paired when both know their episodes' scores)
    :param paired: whether the standard error and the sign-flip test are paired
    :param p_value: two-sided sign-flip p-value (``nan`` when not paired)
    :param episodes_per_pilot: episodes per pilot each trial flew
    :param distinguishable: whether the best is distinguishably better
    :param episodes_needed: episodes per pilot that would tell this difference from noise; ``None`` when
        distinguishable, the best is the baseline, or the scores are equal
    """

    best: FrozenTrial
    baseline: FrozenTrial
    difference: float
    standard_error: float
    paired: bool
    p_value: float
    episodes_per_pilot: int
    distinguishable: bool
    episodes_needed: int | None

    @property
    def best_is_baseline(self) -> bool:
        """Whether no trial beat the copilot's own setting."""
        return self.best.number == self.baseline.number

    @property
    def practical(self) -> bool:
        """Whether :attr:`episodes_needed` is at most :data:`PRACTICAL_FACTOR` times the episodes flown."""
        return self.episodes_needed is not None and self.episodes_needed <= PRACTICAL_FACTOR * self.episodes_per_pilot

    def message(self) -> str:
        """Why the best trial cannot be told from the baseline, and what would help."""
        best, base = self.best, self.baseline
        text = (
            f"The best trial {best.number} (score {best.value:.3f}) is not distinguishable from the copilot's own "
            f"setting, baseline trial {base.number} (score {base.value:.3f}): the difference "
            f"{self.difference:+.3f} is within noise ({'paired ' if self.paired else ''}standard error "
            f"{self.standard_error:.3f} over {self.episodes_per_pilot} episodes per pilot"
            + (f", sign-flip test p = {self.p_value:.2f}" if self.paired else "")
            + ")."
        )
        if self.practical:
            text += (
                f" About {self.episodes_needed} episodes per pilot (instead of {self.episodes_per_pilot}) would tell "
                "a difference of this size from noise."
            )
        elif self.episodes_needed is not None:
            text += (
                f" A difference this small would take about {self.episodes_needed} episodes per pilot to tell from "
                "noise: it makes no practical difference."
            )
        else:
            text += " Their scores are equal: more episodes would only show whether one wins more often."
        return text


def _sign_flip_p_value(differences: np.ndarray, draws: int = 4000) -> float:
    """Two-sided sign-flip p-value of the differences' sum (exact up to 14 non-zero ones, else seeded draws)."""
    nonzero = differences[differences != 0.0]
    if not len(nonzero):
        return 1.0
    observed = abs(nonzero.sum()) - 1e-12
    if len(nonzero) <= 14:
        signs = np.array(list(itertools.product((-1.0, 1.0), repeat=len(nonzero))))
        return float(np.mean(np.abs(signs @ nonzero) >= observed))
    rng = np.random.default_rng(0)
    hits = 0
    for start in range(0, draws, 500):
        signs = rng.choice((-1.0, 1.0), size=(min(500, draws - start), len(nonzero)))
        hits += int(np.sum(np.abs(signs @ nonzero) >= observed))
    return (hits + 1) / (draws + 1)


def compare_with_baseline(study: optuna.Study, z: float = Z_95) -> BaselineComparison | None:
    """Whether the best trial scores distinguishably higher than the baseline: ``d > z * se`` and, when paired
    episode by episode, a sign-flip test gives ``p < 0.05`` (method: docs/tuning.md).

    :param study: a score study (:func:`~sb3_hrlpc.tuning.tune_alpha_beta`)
    :param z: the normal quantile of the test
    :return: the comparison, or ``None`` without a completed baseline trial
    """
    baseline = baseline_trial(study)
    if baseline is None:
        return None
    best = best_score_trial(study)
    sign = 1.0 if study.direction == optuna.study.StudyDirection.MAXIMIZE else -1.0
    pilots = max(1, int(best.user_attrs.get("pilots_done", 1)))
    n = int(best.user_attrs.get("n_episodes", 0))
    per_pilot = max(1, n // pilots)
    if best.number == baseline.number:
        return BaselineComparison(best, baseline, 0.0, 0.0, False, float("nan"), per_pilot, False, None)
    d = sign * (best.value - baseline.value)
    ours, theirs = best.user_attrs.get("episode_scores"), baseline.user_attrs.get("episode_scores")
    paired = ours is not None and theirs is not None and len(ours) == len(theirs) >= 2
    p_value = float("nan")
    if paired:
        differences = sign * (np.asarray(ours, dtype=float) - np.asarray(theirs, dtype=float))
        se = float(np.std(differences, ddof=1) / math.sqrt(len(differences)))
        p_value = _sign_flip_p_value(differences)
    else:
        se = math.hypot(
            float(best.user_attrs.get("score_se", np.nan)), float(baseline.user_attrs.get("score_se", np.nan))
        )
    if d <= SCORE_TIE or not np.isfinite(se):
        return BaselineComparison(best, baseline, d, se, paired, p_value, per_pilot, False, None)
    distinguishable = d > z * se and (not paired or p_value < LEVEL)
    needed = None
    if not distinguishable:
        needed = max(per_pilot + 1, math.ceil(per_pilot * (z * se / d) ** 2))
        if paired:  # the sign-flip test needs at least 6 episodes that differ
            differ = max(1, int(np.count_nonzero(differences)))
            needed = max(needed, math.ceil(6 * per_pilot / differ))
    return BaselineComparison(best, baseline, d, se, paired, p_value, per_pilot, distinguishable, needed)


__all__ = [
    "BASELINE_ATTR",
    "SCORE_TIE",
    "BaselineComparison",
    "NoiseWarning",
    "baseline_trial",
    "best_score_trial",
    "claim_baseline",
    "compare_with_baseline",
    "enqueue_baseline",
    "interval_attrs",
    "ranked_trials",
]
