"""Intent decoders: estimate the hidden landing target from the history of shared-autonomy observations.

- :mod:`~sb3_hrlpc.shared_control.intent.base`: the decoder API (:class:`IntentDecoder`: batched recurrent
  ``step``, ``decode_episodes``, the class registry, saving) and :class:`PriorMeanDecoder`, always the centre of
  the target range (a floor for benchmarks);
- :mod:`~sb3_hrlpc.shared_control.intent.lstm`: :class:`LSTMIntentDecoder`, the paper's LSTM over the ``s*``
  history, and :func:`train_lstm_decoder`, which trains it on rollouts of a pilot population
  (``examples/train_intent_decoder.py``);
- :mod:`~sb3_hrlpc.shared_control.intent.bayesian`: :class:`BayesianIntentDecoder`, recursive Bayesian inference
  over a grid of candidate targets with a model of how pilots act; :func:`default_intent_decoder`, the one
  definition of the decoder that shared control uses by default; :func:`gain_tolerant_intent_decoder`, the
  default's models plus random gain variants of the expert (for pilots tuned otherwise); and
  :func:`remembering_pilots`, a copy of a decoder that remembers each environment's pilot;
- :mod:`~sb3_hrlpc.shared_control.intent.calibrated`: :class:`CalibratedIntentDecoder`, Bayesian inference with one
  pilot's own action model learned from a calibration session with the target shown, beside the default
  decoder's pilot models in one posterior, and :func:`calibrate_intent_decoder` (no model of the pilot's design);
- :mod:`~sb3_hrlpc.shared_control.intent.adaptive`: :class:`AdaptiveIntentDecoder`, the default decoder that learns
  each pilot's action model from their landings in shared control (no target shown, no calibration session);
- :mod:`~sb3_hrlpc.shared_control.intent.data`: :class:`IntentDataset`, :func:`collect_pilot_rollouts` and the
  error metrics :func:`target_errors`, :func:`mean_target_error`.
"""

from sb3_hrlpc.common.layout import DEFAULT_TARGET_RANGE, N_ACTIONS, STATE_DIM
from sb3_hrlpc.shared_control.intent.adaptive import AdaptiveIntentDecoder
from sb3_hrlpc.shared_control.intent.base import (
    FORMAT_VERSION,
    DecoderState,
    IntentDecoder,
    PriorMeanDecoder,
)
from sb3_hrlpc.shared_control.intent.bayesian import (
    BayesianIntentDecoder,
    default_intent_decoder,
    gain_tolerant_intent_decoder,
    remembering_pilots,
)
from sb3_hrlpc.shared_control.intent.calibrated import CalibratedIntentDecoder, calibrate_intent_decoder
from sb3_hrlpc.shared_control.intent.data import (
    IntentDataset,
    collect_pilot_rollouts,
    mean_target_error,
    target_errors,
)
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
