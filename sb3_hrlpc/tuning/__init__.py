"""Optuna tuning of the shared-control arbitration thresholds alpha and beta (see ``docs/tuning.md``)."""

from sb3_hrlpc.tuning.objective import (
    SharedControlObjective,
    TradeOffObjective,
    crash_constraint,
    describe_decoder,
    shared_control_score,
)
from sb3_hrlpc.tuning.results import (
    DEFAULT_WIN_TOLERANCE,
    all_trials_score_the_same,
    pareto_front,
    pick_trade_off,
    plot_pareto_front,
    trial_counts,
)
from sb3_hrlpc.tuning.settings import StudySettings, TrialSettings
from sb3_hrlpc.tuning.storage import (
    DEFAULT_HEARTBEAT_INTERVAL,
    DEFAULT_STORAGE_FILE,
    default_storage_url,
    make_storage,
)
from sb3_hrlpc.tuning.study import (
    DEFAULT_STUDY_NAME,
    DEFAULT_TRADE_OFF_STUDY_NAME,
    PRUNERS,
    SAMPLERS,
    FlatStudyWarning,
    TuningInterrupted,
    best_shared_control,
    create_study,
    make_pruner,
    make_sampler,
    tune_alpha_beta,
    tune_copilot,
    tune_trade_off,
)

__all__ = [
    "DEFAULT_HEARTBEAT_INTERVAL",
    "DEFAULT_STORAGE_FILE",
    "DEFAULT_STUDY_NAME",
    "DEFAULT_TRADE_OFF_STUDY_NAME",
    "DEFAULT_WIN_TOLERANCE",
    "PRUNERS",
    "SAMPLERS",
    "FlatStudyWarning",
    "SharedControlObjective",
    "StudySettings",
    "TradeOffObjective",
    "TrialSettings",
    "TuningInterrupted",
    "all_trials_score_the_same",
    "best_shared_control",
    "crash_constraint",
    "create_study",
    "default_storage_url",
    "describe_decoder",
    "make_pruner",
    "make_sampler",
    "make_storage",
    "pareto_front",
    "pick_trade_off",
    "plot_pareto_front",
    "shared_control_score",
    "trial_counts",
    "tune_alpha_beta",
    "tune_copilot",
    "tune_trade_off",
]
