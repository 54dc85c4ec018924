"""A tuning study's settings: how trials fly (:class:`TrialSettings`, shared by all workers) and where the study
lives and how one worker runs it (:class:`StudySettings`)."""

from __future__ import annotations

import dataclasses
import pathlib
from collections.abc import Mapping, Sequence
from typing import Any

from sb3_hrlpc.shared_control.arbitration import check_min_q_range
from sb3_hrlpc.tuning.storage import DEFAULT_HEARTBEAT_INTERVAL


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
        raise ValueError(f"min_q_range must be None or a (low, high) pair of numbers >= 0, got {value!r}.") from None
    if low > high:
        raise ValueError(f"min_q_range range must have low <= high, got {value!r}.")
    return low, high


@dataclasses.dataclass(frozen=True)
class TrialSettings:
    """How every trial flies and what it searches; all workers of a study must agree (the study records it).

    :param n_episodes: shared-control episodes per pilot and trial
    :param seed: seed of episode 0; episode ``j`` has seed ``seed + j`` in every trial (paired comparisons)
    :param alpha_range: ``(low, high)`` range of ``alpha`` (tolerance for suboptimal human actions), in [0, 1]
    :param beta_range: ``(low, high)`` range of ``beta`` (tolerance for dangerous ones), in [0, 1]; unused by Reddy
    :param min_q_range: ``(low, high)`` range of the Q-range floor ``m``; ``None``: the copilot's floor, fixed
    :param n_envs: environments stepped together in each evaluation
    :param env_kwargs: keyword arguments of :class:`~sb3_hrlpc.envs.LunarLanderTarget`
    :raises ValueError: for a range outside [0, 1] or ``n_episodes < 1``
    """

    n_episodes: int = 10
    seed: int = 0
    alpha_range: tuple[float, float] = (0.0, 1.0)
    beta_range: tuple[float, float] = (0.0, 1.0)
    min_q_range: tuple[float, float] | None = None
    n_envs: int = 16
    env_kwargs: Mapping[str, Any] | None = None

    def __post_init__(self) -> None:
        if int(self.n_episodes) < 1:
            raise ValueError(f"n_episodes must be >= 1, got {self.n_episodes}.")
        checked = {
            "n_episodes": int(self.n_episodes),
            "seed": int(self.seed),
            "alpha_range": _check_range(self.alpha_range, "alpha_range"),
            "beta_range": _check_range(self.beta_range, "beta_range"),
            "min_q_range": None if self.min_q_range is None else _check_floor_range(self.min_q_range),
            "n_envs": int(self.n_envs),
            "env_kwargs": dict(self.env_kwargs or {}),
        }
        for name, value in checked.items():
            object.__setattr__(self, name, value)


@dataclasses.dataclass(frozen=True)
class StudySettings:
    """Where a study lives and how this worker runs its trials (each worker may choose its own).

    :param name: study name; ``None``: ``"hrlpc_alpha_beta"`` (``"hrlpc_trade_off"`` for a trade-off study)
    :param storage: what :func:`~sb3_hrlpc.tuning.make_storage` opens; ``None``: ``hrlpc_tuning.db`` in ``folder``
    :param folder: folder of the default SQLite file
    :param sampler: ``"tpe"``, ``"random"`` or an Optuna sampler
    :param pruner: ``"median"``, ``"halving"``, ``"none"`` or an Optuna pruner (trade-off trials are never pruned)
    :param sampler_seed: one per worker; ``None``: ``seed`` + trials already in the study (a rerun draws new points)
    :param n_jobs: trials in parallel threads of this process
    :param total_trials: stop once the study holds this many complete or pruned trials (all workers)
    :param timeout: stop starting trials after this many seconds
    :param heartbeat_interval: seconds between a running trial's heartbeats (database storages); ``None``: none
    :param grace_period: seconds without a heartbeat before a trial counts as dead; ``None``: twice the interval
    :param progress_bar: show Optuna's progress bar
    """

    name: str | None = None
    storage: Any = None
    folder: str | pathlib.Path | None = None
    sampler: Any = "tpe"
    pruner: Any = "median"
    sampler_seed: int | None = None
    n_jobs: int = 1
    total_trials: int | None = None
    timeout: float | None = None
    heartbeat_interval: int | None = DEFAULT_HEARTBEAT_INTERVAL
    grace_period: int | None = None
    progress_bar: bool = False


__all__ = ["StudySettings", "TrialSettings"]
