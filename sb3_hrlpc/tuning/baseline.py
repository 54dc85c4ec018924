"""Telling a tuned setting from noise: the baseline trial at the copilot's own setting, each trial's interval, the
best trial (score ties broken by fidelity) and whether it is distinguishable from the baseline.

Every trial of a study flies the same seeded episodes, so two trials are a paired comparison, episode by episode.
The best trial replaces the copilot's own setting only when its score is distinguishably higher than the baseline's
(:func:`compare_with_baseline`); otherwise a :class:`NoiseWarning` says so and the copilot keeps its own setting.
"""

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

#: The user attribute that marks the baseline trial, the one at the copilot's own setting (``True``). A second
#: baseline enqueued by a worker racing another one gives its mark up (``False``) when it runs.
BASELINE_ATTR = "baseline"
#: Scores closer than this are equal (round-off of means over episodes); the higher fidelity then wins.
SCORE_TIE = 1e-9
#: The two-sided 95% quantile of the standard normal distribution.
Z_95 = 1.959963984540054
#: The two-sided level of :func:`compare_with_baseline`'s sign-flip test.
LEVEL = 0.05
#: More episodes than this many times those flown are not worth suggesting (:attr:`BaselineComparison.practical`).
PRACTICAL_FACTOR = 50
#: States in which a baseline trial still counts (a failed one is retried, or replaced by the next run).
_LIVE = (TrialState.WAITING, TrialState.RUNNING, TrialState.COMPLETE, TrialState.PRUNED)


class NoiseWarning(UserWarning):
    """The best trial's score is not distinguishably higher than the baseline's (the copilot's own alpha and beta):
    with these episodes the tuned setting cannot be told from the copilot's own, which it keeps."""


# ------------------------------------------------------------------------------------- a trial's own interval
def interval_attrs(
    win_rate: float, crash_rate: float, n_episodes: int, episode_scores: Sequence[float] | None, crash_weight: float
) -> dict[str, Any]:
    """The user attributes that give a trial's uncertainty, from the episodes it has flown so far.

    - ``n_episodes``: episodes flown (all pilots together);
    - ``win_rate_ci_low`` / ``win_rate_ci_high`` and ``crash_rate_ci_low`` / ``crash_rate_ci_high``: the 95% **Wilson
      score interval** of the rate over those episodes (every pilot flies the same number of episodes, so the mean
      over pilots is the rate over all episodes);
    - ``score_se``: the standard error of the score, from the episodes' scores (sample standard deviation over
      ``sqrt(n)``), or when they are not known from the rates (a win scores 1, a crash ``-crash_weight``); ``nan``
      for a single episode;
    - ``episode_scores``: each episode's score, pilot by pilot in seed order (when known), for paired comparisons.

    :param win_rate: the mean over pilots of the win rate
    :param crash_rate: the mean over pilots of the crash rate
    :param n_episodes: episodes flown, all pilots together
    :param episode_scores: each episode's score, or ``None`` when the evaluation gave rates only
    :param crash_weight: the cost of a crash in wins
    """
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


# ------------------------------------------------------------------------------------- the baseline trial
def _live_baselines(trials: Sequence[FrozenTrial]) -> list[FrozenTrial]:
    return [t for t in trials if t.user_attrs.get(BASELINE_ATTR) is True and t.state in _LIVE]


def enqueue_baseline(study: optuna.Study, params: Mapping[str, float] | None) -> bool:
    """Enqueue the baseline trial at ``params`` (the copilot's own setting), unless the study already has one.

    Workers that share a storage each call this before their trials; the study's trials are read first, so a worker
    that joins a study finds the baseline another one enqueued (waiting, running or done) and adds none. Two workers
    that start at the same instant may both enqueue one: the later trial then gives up its mark when it runs
    (:func:`claim_baseline`), so the study has one baseline either way.

    :param study: the study
    :param params: the baseline's parameters; ``None``: no baseline (the copilot's own setting is outside the
        search ranges)
    :return: whether a baseline trial was enqueued
    """
    if params is None or _live_baselines(study.get_trials(deepcopy=False)):
        return False
    study.enqueue_trial(dict(params), user_attrs={BASELINE_ATTR: True})
    return True


def claim_baseline(trial: optuna.Trial) -> bool:
    """Whether ``trial`` is the study's baseline: marked as one and no earlier live trial is (else its mark is
    dropped, set to ``False``: a duplicate enqueued by a worker racing another one). Called by the objective."""
    if trial.user_attrs.get(BASELINE_ATTR) is not True:
        return False
    earlier = [t for t in _live_baselines(trial.study.get_trials(deepcopy=False)) if t.number < trial.number]
    if earlier:
        trial.set_user_attr(BASELINE_ATTR, False)
        return False
    return True


def baseline_trial(study: optuna.Study) -> FrozenTrial | None:
    """The study's completed baseline trial (the earliest marked one), or ``None`` when it has none (yet)."""
    done = [t for t in _live_baselines(study.get_trials(deepcopy=False)) if t.state == TrialState.COMPLETE]
    return min(done, key=lambda t: t.number) if done else None


# ------------------------------------------------------------------------------------- the best trial
def _fidelity(trial: FrozenTrial) -> float:
    value = float(trial.user_attrs.get("fidelity", float("nan")))
    return value if np.isfinite(value) else -math.inf


def _pick(trials: Sequence[FrozenTrial], sign: float) -> FrozenTrial:
    """The best score; among scores within :data:`SCORE_TIE` of it, the higher fidelity, then the earlier trial."""
    top = max(sign * t.value for t in trials)
    tied = [t for t in trials if sign * t.value >= top - SCORE_TIE]
    return max(tied, key=lambda t: (_fidelity(t), -t.number))


def ranked_trials(study: optuna.Study) -> list[FrozenTrial]:
    """The completed trials of a single-objective study, best first by the rule of :func:`best_score_trial` (the
    second is the best of the rest, and so on)."""
    sign = 1.0 if study.direction == optuna.study.StudyDirection.MAXIMIZE else -1.0
    remaining = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    ranked = []
    while remaining:
        chosen = _pick(remaining, sign)
        ranked.append(chosen)
        remaining = [t for t in remaining if t.number != chosen.number]
    return ranked


def best_score_trial(study: optuna.Study) -> FrozenTrial:
    """The best completed trial of a single-objective study: the best score; among trials whose scores are equal
    (within :data:`SCORE_TIE`), the higher mean fidelity, then the earlier trial. Optuna's ``study.best_trial`` takes
    the earlier trial whatever its fidelity.

    :raises ValueError: when the study has no completed trial
    """
    completed = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    if not completed:
        raise ValueError(f"The study {study.study_name!r} has no completed trial; run some trials first.")
    sign = 1.0 if study.direction == optuna.study.StudyDirection.MAXIMIZE else -1.0
    return _pick(completed, sign)


# ------------------------------------------------------------------------------------- best against baseline
@dataclasses.dataclass(frozen=True)
class BaselineComparison:
    """The best trial against the baseline (see :func:`compare_with_baseline`).

    :param best: the best trial (:func:`best_score_trial`)
    :param baseline: the baseline trial, at the copilot's own setting
    :param difference: best score - baseline score
    :param standard_error: the standard error of ``difference``: paired (over the episodes both flew) when both
        trials know their episodes' scores, else of two independent means
    :param paired: whether ``standard_error`` (and the sign-flip test) is paired
    :param p_value: the paired sign-flip test's two-sided p-value (``nan`` when not paired)
    :param episodes_per_pilot: episodes per pilot that each trial flew
    :param distinguishable: whether the best is distinguishably better than the baseline
    :param episodes_needed: episodes per pilot with which a difference of this size would be distinguishable (a
        normal approximation); ``None`` when distinguishable, when the best is the baseline, or when the scores are
        equal (no number of episodes would separate them)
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
        """Whether :attr:`episodes_needed` is at most :data:`PRACTICAL_FACTOR` times the episodes flown (a
        difference that needs more makes no practical difference)."""
        return self.episodes_needed is not None and self.episodes_needed <= PRACTICAL_FACTOR * self.episodes_per_pilot

    def message(self) -> str:
        """Why the best trial cannot be told from the baseline, and what would help (one paragraph)."""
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
    """Two-sided p-value of the paired differences' sum under random signs (exact up to 14 non-zero differences,
    else ``draws`` seeded random sign patterns)."""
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
    """Whether the best trial's score is distinguishably higher than the baseline's.

    With the episodes' scores of both trials (the objective stores them), the comparison is paired, episode by
    episode: ``d`` is the mean of the differences and ``se`` their standard error; without them (rates only), ``se``
    is that of two independent means (each trial's ``score_se``). The best is **distinguishable** when ``d > z *
    se`` (95% with the default ``z``) and, when paired, a sign-flip test of the differences gives ``p < 0.05``: the
    second guards small samples, where a few episodes that all moved the same way give a standard error near 0.
    Scores equal within :data:`SCORE_TIE` (the best won on fidelity) are not distinguishable. ``episodes_needed`` is
    ``ceil(n * (z * se / d) ** 2)`` episodes per pilot (``se`` shrinks as ``1 / sqrt(n)``).

    :param study: a single-objective study (:func:`~sb3_hrlpc.tuning.tune_alpha_beta`)
    :param z: the normal quantile of the test
    :return: the comparison, or ``None`` when the study has no completed baseline trial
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
