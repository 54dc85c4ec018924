"""Shared control at test time: intent inference, arbitration, the shared-control policy and its evaluation."""

from sb3_hrlpc.shared_control.arbitration import (
    ARBITRATION_RULES,
    CostBudget,
    arbitrate,
    check_thresholds,
    get_arbitration_rule,
    reddy_arbitrate,
)
from sb3_hrlpc.shared_control.evaluation import EvaluationResults, evaluate_shared_control
from sb3_hrlpc.shared_control.intent import (
    BayesianIntentDecoder,
    CalibratedIntentDecoder,
    IntentDataset,
    IntentDecoder,
    LSTMIntentDecoder,
    PriorMeanDecoder,
    QValueIntentDecoder,
    TrainingHistory,
    collect_pilot_rollouts,
    default_intent_decoder,
    mean_target_error,
    target_errors,
    train_lstm_decoder,
)
from sb3_hrlpc.shared_control.policy import SharedControlPolicy
from sb3_hrlpc.shared_control.similarity import lunar_lander_similarity
from sb3_hrlpc.shared_control.trust import OutcomeTrust

__all__ = [
    "ARBITRATION_RULES",
    "BayesianIntentDecoder",
    "CalibratedIntentDecoder",
    "CostBudget",
    "EvaluationResults",
    "IntentDataset",
    "IntentDecoder",
    "LSTMIntentDecoder",
    "OutcomeTrust",
    "PriorMeanDecoder",
    "QValueIntentDecoder",
    "SharedControlPolicy",
    "TrainingHistory",
    "collect_pilot_rollouts",
    "default_intent_decoder",
    "evaluate_shared_control",
    "mean_target_error",
    "target_errors",
    "train_lstm_decoder",
    "arbitrate",
    "check_thresholds",
    "get_arbitration_rule",
    "lunar_lander_similarity",
    "reddy_arbitrate",
]
