"""A copilot's settings in one place: what a copilot file stores, the ``hrlpc`` commands set and tuning holds fixed."""

from __future__ import annotations

import copy
import dataclasses
import os
import pathlib
from collections.abc import Callable
from typing import Any

import numpy as np

from sb3_hrlpc.shared_control.arbitration import (
    ARBITRATION_RULES,
    check_cost_memory,
    check_min_q_range,
    check_thresholds,
)
from sb3_hrlpc.shared_control.trust import OutcomeTrust, check_trust

#: The decoders :attr:`CopilotConfig.decoder` names (``hrlpc ... --decoder NAME``).
DECODER_NAMES = ("bayes", "gain-tolerant", "adaptive", "prior")
_DECODER_CHOICES = (
    "give 'bayes', 'gain-tolerant', 'adaptive', 'prior' or a decoder file written by `hrlpc train-decoder`, "
    "`hrlpc calibrate` or `hrlpc play --save-decoder` (.decoder.zip)"
)


def _first_line(error: BaseException) -> str:
    text = error.args[0] if isinstance(error, KeyError) and error.args else error  # KeyError's str() adds quotes
    lines = str(text).strip().splitlines()
    return lines[0] if lines else type(error).__name__


def decoder_from_spec(spec: str | os.PathLike) -> Any:
    """A fresh intent decoder from its name (:data:`DECODER_NAMES`) or the path of a saved decoder.

    ``bayes``: ``default_intent_decoder()``; ``gain-tolerant``: ``gain_tolerant_intent_decoder()``; ``adaptive``:
    ``AdaptiveIntentDecoder()``; ``prior``: ``PriorMeanDecoder()``; a path: ``IntentDecoder.load``.

    :raises ValueError: for a folder, a missing file or a file that is not a saved decoder
    """
    from sb3_hrlpc.shared_control import intent
    from sb3_hrlpc.shared_control.decoder_file import DecoderFileError

    builders = {
        "bayes": intent.default_intent_decoder,
        "gain-tolerant": intent.gain_tolerant_intent_decoder,
        "adaptive": intent.AdaptiveIntentDecoder,
        "prior": intent.PriorMeanDecoder,
    }
    if spec in builders:
        return builders[spec]()
    path = pathlib.Path(spec)
    if path.is_dir():
        raise ValueError(f"decoder {str(spec)!r} is a folder; {_DECODER_CHOICES}.")
    if not path.exists():
        raise ValueError(f"decoder {str(spec)!r}: no such file; {_DECODER_CHOICES}.")
    try:
        return intent.IntentDecoder.load(path)
    except DecoderFileError as e:  # it says what the file is and what to do
        reason = _first_line(e)
        reason = "it" + reason[len(str(path)) :] if reason.startswith(str(path)) else reason
        raise ValueError(f"decoder {str(spec)!r} is not a saved intent decoder: {reason}") from None
    except Exception as e:  # a damaged or foreign file, an unregistered class, ...: all mean "not a decoder file"
        raise ValueError(
            f"decoder {str(spec)!r} is not a saved intent decoder ({_first_line(e)}); {_DECODER_CHOICES}."
        ) from None


#: The settings a config and its copilot hold under the same name, as they are.
_POLICY_SETTINGS = tuple("alpha beta rule min_q_range override_action cost_memory member arbitration_actions".split())


@dataclasses.dataclass(frozen=True)
class CopilotConfig:
    """The settings of a :class:`~sb3_hrlpc.SharedControlPolicy` apart from its model, checked when made.

    What a copilot file stores (:meth:`from_file`), ``hrlpc`` commands change and tuning holds fixed. The defaults
    are those ``hrlpc`` gives a newly trained model; change one with ``dataclasses.replace(config, alpha=0.5)``.
    ``alpha``, ``beta`` (in [0, 1]), ``rule``, ``min_q_range`` (``m``), ``override_action``, ``cost_memory``
    (``lambda``), ``member`` and ``arbitration_actions`` are those of :class:`~sb3_hrlpc.SharedControlPolicy`.

    :param trust: an :class:`~sb3_hrlpc.shared_control.OutcomeTrust` whose settings each copilot gets afresh
    :param decoder: a name of :data:`DECODER_NAMES`, a decoder file's path, a decoder (each copilot gets a copy) or
        a function returning one; ``None``: ``"bayes"``
    :param remember_pilots: the (Bayesian) decoder learns from each outcome which kind of pilot flies
    :param similarity: ``rho`` (A x A rows); ``None``: the LunarLander default
    """

    alpha: float = 0.6
    beta: float = 0.6
    rule: str = "hrlpc"
    min_q_range: float = 0.0
    override_action: str = "member"
    cost_memory: float | None = None
    trust: OutcomeTrust | None = None
    decoder: str | os.PathLike | Callable[[], Any] | Any | None = None
    remember_pilots: bool = False
    member: int | str | None = None
    arbitration_actions: str = "all"
    similarity: tuple[tuple[float, ...], ...] | None = None

    def __post_init__(self) -> None:
        from sb3_hrlpc.shared_control.member_view import check_arbitration_actions, check_override_action

        if self.rule not in ARBITRATION_RULES:
            raise ValueError(f"Unknown arbitration rule {self.rule!r}; choose from {sorted(ARBITRATION_RULES)}.")
        alpha, beta = check_thresholds(self.alpha, self.beta, self.rule)
        check_trust(self.trust, self.rule)
        check_arbitration_actions(self.arbitration_actions)
        checked = {
            "alpha": alpha,
            "beta": beta,
            "min_q_range": check_min_q_range(self.min_q_range),
            "override_action": check_override_action(self.override_action),
            "cost_memory": check_cost_memory(self.cost_memory),
            "remember_pilots": bool(self.remember_pilots),
        }
        if self.similarity is not None:
            checked["similarity"] = tuple(tuple(row) for row in np.asarray(self.similarity, dtype=float).tolist())
        for name, value in checked.items():
            object.__setattr__(self, name, value)

    def make_decoder(self) -> Any:
        """A fresh intent decoder of :attr:`decoder` (remembering pilots with :attr:`remember_pilots`).

        :raises ValueError: for a decoder file that cannot be read
        :raises TypeError: with :attr:`remember_pilots`, for a decoder that is not Bayesian
        """
        from sb3_hrlpc.shared_control.intent import default_intent_decoder, remembering_pilots

        spec = self.decoder
        if spec is None:
            decoder = default_intent_decoder()
        elif isinstance(spec, (str, os.PathLike)):
            decoder = decoder_from_spec(spec)
        elif callable(getattr(spec, "step", None)) and not isinstance(spec, type):
            decoder = copy.deepcopy(spec)
        elif callable(spec):
            decoder = spec()
        else:
            raise TypeError(f"decoder must be a name, a path, an intent decoder or a function, got {spec!r}.")
        return remembering_pilots(decoder) if self.remember_pilots else decoder

    def make_trust(self) -> OutcomeTrust | None:
        """A fresh :class:`~sb3_hrlpc.shared_control.OutcomeTrust` with :attr:`trust`'s settings, or ``None``."""
        return None if self.trust is None else OutcomeTrust.from_dict(self.trust.to_dict())

    def build(self, model: Any, intent: Any | None = None) -> Any:
        """The :class:`~sb3_hrlpc.SharedControlPolicy` of these settings on ``model`` (a trained model or a loaded
        copilot's ``copilot.model``), with ``intent`` as it is (``None``: :meth:`make_decoder`)."""
        from sb3_hrlpc.shared_control.policy import SharedControlPolicy

        return SharedControlPolicy(
            model,
            intent=self.make_decoder() if intent is None else intent,
            similarity=None if self.similarity is None else np.asarray(self.similarity, dtype=float),
            trust=self.make_trust(),
            **{name: getattr(self, name) for name in _POLICY_SETTINGS},
        )

    @classmethod
    def from_policy(cls, policy: Any) -> CopilotConfig:
        """The settings of an existing copilot (its decoder is copied by :meth:`make_decoder`, not shared)."""
        settings = {name: getattr(policy, name) for name in _POLICY_SETTINGS}
        return cls(trust=policy.trust, decoder=policy.intent, similarity=policy.similarity, **settings)

    @classmethod
    def from_file(cls, path: str | os.PathLike | None = None) -> CopilotConfig:
        """The settings stored in a copilot file; ``None``: the shipped copilot's.

        :raises FileNotFoundError: when the file does not exist (or this installation ships no copilot)
        :raises ValueError: when it is not a readable copilot file
        """
        from sb3_hrlpc.shared_control.policy import SharedControlPolicy

        policy = SharedControlPolicy.pretrained() if path is None else SharedControlPolicy.load(path)
        return cls.from_policy(policy)

    def trust_settings(self) -> dict[str, Any] | None:
        """:attr:`trust`'s settings as plain values (``OutcomeTrust.to_dict``), or ``None``."""
        return None if self.trust is None else self.trust.to_dict()


__all__ = ["DECODER_NAMES", "CopilotConfig", "decoder_from_spec"]
