"""Optuna tuning of the shared-control arbitration thresholds alpha and beta (see ``docs/tuning.md``)."""

from sb3_hrlpc.tuning.objective import SharedControlObjective, describe_decoder, shared_control_score
from sb3_hrlpc.tuning.storage import DEFAULT_STORAGE_FILE, default_storage_url, make_storage
from sb3_hrlpc.tuning.study import (
    DEFAULT_STUDY_NAME,
    PRUNERS,
    SAMPLERS,
    best_shared_control,
    create_study,
    make_pruner,
    make_sampler,
    tune_alpha_beta,
    tune_copilot,
)

__all__ = [
    "DEFAULT_STORAGE_FILE",
    "DEFAULT_STUDY_NAME",
    "PRUNERS",
    "SAMPLERS",
    "SharedControlObjective",
    "best_shared_control",
    "create_study",
    "default_storage_url",
    "describe_decoder",
    "make_pruner",
    "make_sampler",
    "make_storage",
    "shared_control_score",
    "tune_alpha_beta",
    "tune_copilot",
]
