"""A constraint learned from recorded flights: the actions a classifier ``p(a | s)`` of the pilot's actions rates
most probable. Its config is plain JSON (weights: base64 safetensors), nothing pickled.
"""

from __future__ import annotations

import base64
import hashlib
import json
import os
import pathlib
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch as th
from torch import nn

from sb3_hrlpc.constraints.base import PolicyConstraint, Unconstrained
from sb3_hrlpc.constraints.registry import register_constraint
from sb3_hrlpc.pilots.base import N_ACTIONS, OBS_DIM

CONFIG_TYPE = "DemonstrationConstraint"
_WEIGHTS_ENCODING = "safetensors+base64"


def encode_tensors(tensors: dict[str, th.Tensor]) -> str:
    """Tensors as a base64 string of a safetensors buffer (JSON-safe, pickle-free)."""
    from safetensors.torch import save

    return base64.b64encode(save({k: v.detach().cpu().contiguous() for k, v in tensors.items()})).decode("ascii")


def decode_tensors(text: str) -> dict[str, th.Tensor]:
    """The inverse of :func:`encode_tensors` (a ValueError for anything else)."""
    from safetensors.torch import load

    try:
        return load(base64.b64decode(text.encode("ascii"), validate=True))
    except Exception as e:
        raise ValueError(f"The weights are not a base64 safetensors buffer ({type(e).__name__}: {e}).") from e


class ActionClassifier(nn.Module):
    """``p(a | s)``: standardise the observation, then an MLP to ``n_actions`` logits.

    :param obs_mean: ``(obs_dim,)`` mean of the training observations
    :param obs_std: ``(obs_dim,)`` their standard deviation (floored at 1e-3)
    :param hidden_sizes: sizes of the hidden layers (ReLU between them)
    :param n_actions: the number of actions ``A``
    """

    def __init__(
        self,
        obs_mean: np.ndarray | th.Tensor,
        obs_std: np.ndarray | th.Tensor,
        hidden_sizes: Sequence[int] = (64, 64),
        n_actions: int = N_ACTIONS,
    ) -> None:
        super().__init__()
        self.hidden_sizes = [int(h) for h in hidden_sizes]
        self.n_actions = int(n_actions)
        mean = th.as_tensor(np.asarray(obs_mean), dtype=th.float32).reshape(-1)
        self.register_buffer("obs_mean", mean)
        self.register_buffer("obs_std", th.as_tensor(np.asarray(obs_std), dtype=th.float32).reshape(-1).clamp_min(1e-3))
        sizes = [len(mean), *self.hidden_sizes]
        layers = [layer for i, o in zip(sizes[:-1], sizes[1:], strict=True) for layer in (nn.Linear(i, o), nn.ReLU())]
        self.net = nn.Sequential(*layers, nn.Linear(sizes[-1], self.n_actions))

    def forward(self, obs: th.Tensor) -> th.Tensor:
        """Logits ``(B, A)`` for observations ``(B, obs_dim)``."""
        return self.net((obs - self.obs_mean) / self.obs_std)


def fit_action_classifier(
    observations: np.ndarray,
    actions: np.ndarray,
    hidden_sizes: Sequence[int] = (64, 64),
    n_actions: int = N_ACTIONS,
    gradient_steps: int = 1500,
    batch_size: int = 256,
    learning_rate: float = 3e-3,
    weight_decay: float = 1e-4,
    seed: int = 0,
) -> ActionClassifier:
    """Fit :class:`ActionClassifier` with cross-entropy on ``(observation, action)`` pairs (Adam, minibatches).

    :param observations: ``(N, obs_dim)`` states
    :param actions: ``(N,)`` the actions taken there, in ``[0, n_actions)``
    :param gradient_steps: Adam updates
    :param weight_decay: L2 penalty (keeps rare actions' probabilities off 0 and 1)
    :param seed: seeds the initialisation and the minibatches
    :raises ValueError: for mismatched or empty arrays, or actions out of range
    """
    observations = np.asarray(observations, dtype=np.float32)
    actions = np.asarray(actions, dtype=np.int64).reshape(-1)
    if observations.ndim != 2 or len(observations) != len(actions) or len(actions) == 0:
        raise ValueError(
            f"Need N >= 1 observations (N, obs_dim) and N actions, got {observations.shape} and {actions.shape}."
        )
    if actions.min() < 0 or actions.max() >= n_actions:
        raise ValueError(f"Actions must lie in [0, {n_actions}), got {np.unique(actions)}.")
    generator = th.Generator().manual_seed(int(seed))
    with th.random.fork_rng(devices=[]):
        th.manual_seed(int(seed))
        model = ActionClassifier(observations.mean(axis=0), observations.std(axis=0), hidden_sizes, n_actions)
    obs_t, act_t = th.as_tensor(observations), th.as_tensor(actions)
    optimizer = th.optim.Adam(model.parameters(), lr=learning_rate, weight_decay=weight_decay)
    model.train()
    for _ in range(int(gradient_steps)):
        rows = th.randint(len(obs_t), (min(batch_size, len(obs_t)),), generator=generator)
        loss = nn.functional.cross_entropy(model(obs_t[rows]), act_t[rows])
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    model.eval()
    return model


@register_constraint
class DemonstrationConstraint(PolicyConstraint):
    """``C(s)``: the actions the demonstrating pilot would plausibly take in ``s`` (the most probable always).

    On one classifier a larger ``top_k`` or a lower ``threshold`` is declared looser.

    :param classifier: the fitted ``p(a | s)`` (:class:`ActionClassifier`)
    :param top_k: allow the ``k`` most probable actions, ``1 <= k <= A``
    :param threshold: allow the actions of probability at least this, in ``(0, 1]``
    :param name: the constraint's name; default ``"demo(<source>,top<k>)"`` or ``"demo(<source>,p>=<t>)"``
    :param source: where the flights came from (for example the pilot's name)
    :raises ValueError: unless exactly one of ``top_k`` and ``threshold`` is given, in range
    """

    def __init__(
        self,
        classifier: ActionClassifier,
        top_k: int | None = None,
        threshold: float | None = None,
        name: str | None = None,
        source: str = "flights",
    ) -> None:
        if (top_k is None) == (threshold is None):
            raise ValueError(
                "Give exactly one of top_k (allow the k most probable actions) and threshold (allow the actions "
                f"with p(a|s) >= threshold), got top_k={top_k!r}, threshold={threshold!r}."
            )
        n_actions = classifier.n_actions
        if top_k is not None and (int(top_k) != top_k or not 1 <= top_k <= n_actions):
            raise ValueError(f"top_k must be an integer in [1, {n_actions}], got {top_k!r}.")
        if threshold is not None and not 0.0 < float(threshold) <= 1.0:
            raise ValueError(f"threshold must lie in (0, 1], got {threshold!r}.")
        self.top_k = None if top_k is None else int(top_k)
        self.threshold = None if threshold is None else float(threshold)
        self.source = str(source)
        allowance = f"top{self.top_k}" if self.top_k is not None else f"p>={self.threshold:g}"
        super().__init__(name if name is not None else f"demo({self.source},{allowance})", n_actions)
        self.classifier = classifier.eval()
        self.classifier_id = _fingerprint(classifier)
        self.obs_dim = len(classifier.obs_mean)

    @classmethod
    def from_flights(
        cls,
        flights: Any,
        top_k: int | None = None,
        threshold: float | None = None,
        name: str | None = None,
        source: str | None = None,
        hidden_sizes: Sequence[int] = (64, 64),
        gradient_steps: int = 1500,
        seed: int = 0,
    ) -> DemonstrationConstraint:
        """Learn the constraint from :class:`~sb3_hrlpc.demonstrations.Flight` objects or flight files.

        :param flights: flights, or one or more flight files (``hrlpc play --record``)
        :param top_k: allow the ``k`` most probable actions (with no ``threshold`` either: 2)
        :param threshold: allow the actions of probability at least this
        :param source: where the flights came from; default: the pilots' names joined by ``+``
        :param hidden_sizes: the classifier's hidden layers
        :param gradient_steps: Adam updates of the fit
        :param seed: seeds the fit
        :raises ValueError: for flights with no steps or observations of another size
        """
        from sb3_hrlpc.demonstrations import Flight, flight_arrays, read_flights

        if isinstance(flights, (str, os.PathLike)) or (
            isinstance(flights, Sequence) and flights and not isinstance(flights[0], Flight)
        ):
            flights = read_flights(flights)
        flights = list(flights)
        observations, actions = flight_arrays(flights)
        if len(actions) == 0:
            raise ValueError(
                "No recorded steps to learn from: the flights are empty. Record some with `hrlpc play --record "
                "FILE` or sb3_hrlpc.demonstrations.record_flights(pilot, n)."
            )
        if observations.shape[1] != OBS_DIM:
            raise ValueError(f"Flights hold {observations.shape[1]}-float observations, expected {OBS_DIM}.")
        source = "+".join(dict.fromkeys(f.pilot for f in flights)) if source is None else source
        top_k = 2 if top_k is None and threshold is None else top_k
        classifier = fit_action_classifier(
            observations, actions, hidden_sizes=hidden_sizes, gradient_steps=gradient_steps, seed=seed
        )
        return cls(classifier, top_k=top_k, threshold=threshold, name=name, source=source)

    def with_allowance(
        self, top_k: int | None = None, threshold: float | None = None, name: str | None = None
    ) -> DemonstrationConstraint:
        """A constraint on the same classifier with another allowance."""
        return type(self)(self.classifier, top_k=top_k, threshold=threshold, name=name, source=self.source)

    def action_preferences(self, obs: np.ndarray) -> np.ndarray:
        """``p(a | s)``: the classifier's probabilities, ``(A,)`` for one observation or ``(B, A)`` for a batch."""
        obs = np.asarray(obs, dtype=np.float32)
        single = obs.ndim == 1
        batch = obs[None] if single else obs
        if batch.ndim != 2 or batch.shape[1] != self.classifier.obs_mean.shape[0]:
            raise ValueError(
                f"Constraint '{self.name}' expects observations of shape ({OBS_DIM},) or (B, {OBS_DIM}), "
                f"got {obs.shape}."
            )
        with th.no_grad():
            probs = th.softmax(self.classifier(th.as_tensor(batch)), dim=1).numpy()
        return probs[0] if single else probs

    def _batch_mask(self, observations: np.ndarray) -> np.ndarray:
        probs = self.action_preferences(observations)
        rows = np.arange(len(probs))
        if self.top_k is not None:
            order = np.argsort(-probs, axis=1, kind="stable")[:, : self.top_k]
            masks = np.zeros(probs.shape, dtype=bool)
            masks[rows[:, None], order] = True
            return masks
        masks = probs >= self.threshold
        masks[rows, probs.argmax(axis=1)] = True
        return masks

    def declared_looser_than(self, other: PolicyConstraint) -> bool | None:
        if not isinstance(other, DemonstrationConstraint) or other.classifier_id != self.classifier_id:
            return False if isinstance(other, Unconstrained) else None
        if self.top_k is not None and other.top_k is not None:
            return self.top_k > other.top_k
        if self.threshold is not None and other.threshold is not None:
            return self.threshold < other.threshold
        return None

    def get_config(self) -> dict[str, Any]:
        """Everything needed to rebuild the constraint, as plain JSON (weights: base64 safetensors)."""
        return {
            "type": CONFIG_TYPE,
            "name": self.name,
            "source": self.source,
            "top_k": self.top_k,
            "threshold": self.threshold,
            "n_actions": self.n_actions,
            "hidden_sizes": self.classifier.hidden_sizes,
            "obs_dim": int(self.classifier.obs_mean.shape[0]),
            "weights_encoding": _WEIGHTS_ENCODING,
            "weights": encode_tensors(self.classifier.state_dict()),
        }

    @classmethod
    def from_config(cls, config: dict[str, Any]) -> DemonstrationConstraint:
        """Rebuild a constraint from :meth:`get_config`'s output (a ValueError when it is not one or does not fit)."""
        if not isinstance(config, dict) or config.get("type") != CONFIG_TYPE:
            raise ValueError(f"Not a {CONFIG_TYPE!r} constraint config: {str(config)[:200]}")
        if config.get("weights_encoding") != _WEIGHTS_ENCODING:
            raise ValueError(
                f"Unknown weights encoding {config.get('weights_encoding')!r}, expected {_WEIGHTS_ENCODING}."
            )
        try:
            dim, n_actions = int(config["obs_dim"]), int(config["n_actions"])
            classifier = ActionClassifier(np.zeros(dim), np.ones(dim), config["hidden_sizes"], n_actions)
            classifier.load_state_dict(decode_tensors(config["weights"]))
        except (KeyError, TypeError, RuntimeError) as e:
            raise ValueError(f"A demonstration constraint config that does not fit its weights ({e}).") from e
        allowance = {key: config.get(key) for key in ("top_k", "threshold", "name")}
        return cls(classifier, **allowance, source=config.get("source", "flights"))

    def save(self, path: str | os.PathLike) -> pathlib.Path:
        """Write :meth:`get_config` to a JSON file."""
        path = pathlib.Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.get_config()), encoding="utf-8")
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> DemonstrationConstraint:
        """Read a constraint written by :meth:`save` (plain JSON, nothing is unpickled)."""
        try:
            config = json.loads(pathlib.Path(path).read_text(encoding="utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as e:
            raise ValueError(f"{path} is not a saved DemonstrationConstraint (not JSON: {e}).") from e
        return cls.from_config(config)

    def __repr__(self) -> str:
        allowance = f"top_k={self.top_k}" if self.top_k is not None else f"threshold={self.threshold}"
        return f"DemonstrationConstraint(name={self.name!r}, {allowance}, source={self.source!r})"


def _fingerprint(classifier: nn.Module) -> str:
    digest = hashlib.sha256()
    for key, value in sorted(classifier.state_dict().items()):
        digest.update(key.encode())
        digest.update(value.detach().cpu().numpy().tobytes())
    return digest.hexdigest()[:16]


def demonstration_constraints(
    flights: Any, top_ks: Sequence[int] = (1, 2), source: str | None = None, seed: int = 0
) -> list[DemonstrationConstraint]:
    """A small hierarchy learned from one set of flights: one classifier, one constraint per ``top_k``.

    :param flights: flights, or one or more flight files
    :param top_ks: the allowances, each in ``[1, A]``, distinct
    :param source: where the flights came from (default: the pilots' names)
    :param seed: seeds the fit
    """
    if not top_ks or len(set(top_ks)) != len(top_ks):
        raise ValueError(f"top_ks must be distinct integers in [1, {N_ACTIONS}], got {list(top_ks)}.")
    first = DemonstrationConstraint.from_flights(flights, top_k=top_ks[0], source=source, seed=seed)
    return [first, *(first.with_allowance(top_k=k) for k in top_ks[1:])]
