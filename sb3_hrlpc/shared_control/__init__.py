"""Shared control at test time: intent inference, arbitration, the shared-control policy and its evaluation.

The names a user needs are here; the rest is importable from its module (``arbitration``, ``evaluation``,
``intent``, ``policy``, ``trust``, ``similarity``, ``play``, ``copilot_file``).
"""

from sb3_hrlpc.shared_control.arbitration import arbitrate
from sb3_hrlpc.shared_control.evaluation import EvaluationResults, evaluate_shared_control
from sb3_hrlpc.shared_control.intent import (
    AdaptiveIntentDecoder,
    BayesianIntentDecoder,
    CalibratedIntentDecoder,
    IntentDecoder,
    LSTMIntentDecoder,
    default_intent_decoder,
    train_lstm_decoder,
)
from sb3_hrlpc.shared_control.policy import PAPER_ARBITRATION, SharedControlPolicy
from sb3_hrlpc.shared_control.similarity import lunar_lander_similarity
from sb3_hrlpc.shared_control.trust import OutcomeTrust

__all__ = [
    "AdaptiveIntentDecoder",
    "BayesianIntentDecoder",
    "CalibratedIntentDecoder",
    "EvaluationResults",
    "IntentDecoder",
    "LSTMIntentDecoder",
    "OutcomeTrust",
    "PAPER_ARBITRATION",
    "SharedControlPolicy",
    "arbitrate",
    "default_intent_decoder",
    "evaluate_shared_control",
    "lunar_lander_similarity",
    "train_lstm_decoder",
]
