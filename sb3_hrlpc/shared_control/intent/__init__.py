"""Intent decoders: estimate the hidden landing target from the history of shared-autonomy observations.

:mod:`.base` (the API, :class:`PriorMeanDecoder`), :mod:`.lstm` (the paper's LSTM and its trainer),
:mod:`.bayesian` (Bayesian inference with pilot models; the default decoder), :mod:`.calibrated` (a pilot's own
model learned with the target shown), :mod:`.adaptive` (learned from landings in shared control), :mod:`.data`
(rollouts, error metrics).
"""

from sb3_hrlpc.common.layout import DEFAULT_TARGET_RANGE, N_ACTIONS, STATE_DIM
from sb3_hrlpc.shared_control.intent.adaptive import AdaptiveIntentDecoder
from sb3_hrlpc.shared_control.intent.base import FORMAT_VERSION, DecoderState, IntentDecoder, PriorMeanDecoder
from sb3_hrlpc.shared_control.intent.bayesian import (
    BayesianIntentDecoder,
    default_intent_decoder,
    gain_tolerant_intent_decoder,
    remembering_pilots,
)
from sb3_hrlpc.shared_control.intent.calibrated import CalibratedIntentDecoder, calibrate_intent_decoder
from sb3_hrlpc.shared_control.intent.data import IntentDataset, collect_pilot_rollouts, mean_target_error, target_errors
from sb3_hrlpc.shared_control.intent.lstm import LSTMIntentDecoder, TrainingHistory, train_lstm_decoder

__all__ = [
    "DEFAULT_TARGET_RANGE",
    "FORMAT_VERSION",
    "N_ACTIONS",
    "STATE_DIM",
    "AdaptiveIntentDecoder",
    "BayesianIntentDecoder",
    "CalibratedIntentDecoder",
    "DecoderState",
    "IntentDataset",
    "IntentDecoder",
    "LSTMIntentDecoder",
    "PriorMeanDecoder",
    "TrainingHistory",
    "calibrate_intent_decoder",
    "collect_pilot_rollouts",
    "default_intent_decoder",
    "gain_tolerant_intent_decoder",
    "mean_target_error",
    "remembering_pilots",
    "target_errors",
    "train_lstm_decoder",
]
