"""What a pilot is, the base classes of deterministic pilots and of mistake wrappers, and pilot rollouts.

Every pilot sees the full 9-float :class:`~sb3_hrlpc.envs.LunarLanderTarget` observation (the target included).
Pilots with a deterministic core also expose a vectorised, pure-numpy ``intended_action(obs)`` (constraints call it
on batches at every gradient step).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from sb3_hrlpc.common.layout import FIRE_LEFT, FIRE_MAIN, FIRE_RIGHT, N_ACTIONS, NOOP, OBS_DIM, TARGET_INDEX  # noqa: F401


@runtime_checkable
class Pilot(Protocol):
    """Anything that flies the lander: ``reset`` at the start of an episode, then ``act`` (an action in 0-3, maybe
    random from the generator seeded in ``reset``) on the full 9-float observation at every step."""

    name: str

    def reset(self, seed: int | None = None) -> None:
        """Start a new episode; ``seed`` seeds the pilot's own random generator (``None``: fresh entropy)."""

    def act(self, obs: np.ndarray) -> int:
        """Return the action for observation ``obs`` of shape ``(9,)``."""


@runtime_checkable
class KnowledgePilot(Protocol):
    """A pilot with a pure, vectorised ``intended_action`` (``(9,) -> np.int64``, ``(B, 9) -> (B,)``): what it means
    to do, mistakes aside; such a pilot can build a constraint."""

    name: str

    def intended_action(self, obs: np.ndarray) -> np.ndarray | np.integer:
        """Return the deterministic action(s) for ``obs`` of shape ``(9,)`` or ``(B, 9)``."""


@runtime_checkable
class PreferencePilot(KnowledgePilot, Protocol):
    """A knowledge pilot that also rates every action, ``(9,) -> (A,)``, ``(B, 9) -> (B, A)``; argmax: the intended."""

    def action_preferences(self, obs: np.ndarray) -> np.ndarray:
        """Return the pilot's scores of every action for ``obs`` of shape ``(9,)`` or ``(B, 9)``."""


def refuse_a_name(pilot: Any) -> None:
    """Raise a TypeError when ``pilot`` is a pilot's name where the pilot itself is needed (what to do included)."""
    if isinstance(pilot, str):
        raise TypeError(f"{pilot!r} is a pilot's name; pass the pilot itself: sb3_hrlpc.pilots.make_pilot(name).")


def break_ties_toward(scores: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """Raise each tied score of ``actions`` by one float step (``np.nextafter``) so ``argmax(scores) == actions``.

    :param scores: ``(B, n_actions)`` float scores (modified in place and returned)
    :param actions: ``(B,)`` the actions that must be the argmax
    """
    rows = np.arange(len(scores))
    chosen = scores[rows, actions]
    others = scores.copy()
    others[rows, actions] = -np.inf
    best_other = others.max(axis=1)
    tied = chosen == best_other
    scores[rows[tied], actions[tied]] = np.nextafter(best_other[tied], np.inf)
    return scores


def as_observation_batch(obs: np.ndarray) -> tuple[np.ndarray, bool]:
    """``obs`` (``(9,)`` or ``(B, 9)``) as a float ``(B, 9)`` batch and whether it was one; a ValueError otherwise."""
    array = np.asarray(obs, dtype=np.float64)
    single = array.ndim == 1
    batch = array[None, :] if single else array
    if batch.ndim != 2 or batch.shape[1] != OBS_DIM:
        raise ValueError(
            f"A pilot needs the full LunarLanderTarget observation of shape ({OBS_DIM},) or (B, {OBS_DIM}) "
            f"(8 state values and the target's x), got shape {array.shape}."
        )
    return batch, single


class DeterministicPilot(ABC):
    """Base class of pilots that act by a deterministic, vectorised rule (subclasses: :meth:`_intended_actions`).

    :param name: the pilot's name (unique within a population)
    """

    def __init__(self, name: str) -> None:
        self.name = name

    def reset(self, seed: int | None = None) -> None:  # noqa: B027 (deliberately empty, not abstract)
        """Nothing to reset: the pilot is deterministic and has no memory."""

    def act(self, obs: np.ndarray) -> int:
        """Return the intended action for one observation ``(9,)``."""
        return int(self.intended_action(obs))

    def intended_action(self, obs: np.ndarray) -> np.ndarray | np.integer:
        """Return the intended action: ``np.int64`` for ``(9,)``, ``int64`` array ``(B,)`` for ``(B, 9)``."""
        batch, single = as_observation_batch(obs)
        actions = self._intended_actions(batch).astype(np.int64, copy=False)
        return actions[0] if single else actions

    @abstractmethod
    def _intended_actions(self, obs: np.ndarray) -> np.ndarray:
        """Return the integer actions ``(B,)`` for a float batch ``obs`` of shape ``(B, 9)``."""

    def action_preferences(self, obs: np.ndarray) -> np.ndarray:
        """Return the scores of the actions, ``(9,) -> (4,)``, ``(B, 9) -> (B, 4)``; argmax is the intended action."""
        batch, single = as_observation_batch(obs)
        scores = np.array(self._action_preferences(batch), dtype=np.float64)
        scores = break_ties_toward(scores, self._intended_actions(batch).astype(np.int64, copy=False))
        return scores[0] if single else scores

    def _action_preferences(self, obs: np.ndarray) -> np.ndarray:
        """Scores ``(B, 4)``: by default 1 for the intended action, 0 for the others."""
        scores = np.zeros((len(obs), N_ACTIONS), dtype=np.float64)
        scores[np.arange(len(obs)), self._intended_actions(obs)] = 1.0
        return scores

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r})"


def spawn_seeds(seed: int | None, n: int) -> list[int | None]:
    """Derive ``n`` independent integer seeds from ``seed`` (all ``None`` when ``seed`` is ``None``)."""
    if seed is None:
        return [None] * n
    return [int(child.generate_state(1)[0]) for child in np.random.SeedSequence(seed).spawn(n)]


class PilotWrapper:
    """Base class of mistake models: a pilot that wraps another one and changes what it does.

    It owns a generator seeded in :meth:`reset`; it exposes the inner pilot's ``intended_action`` and
    ``action_preferences`` (on :meth:`_transform_obs`'s observation) only where the inner pilot has them.

    :param pilot: the pilot to wrap (any :class:`Pilot`)
    :param name: the wrapper's name; default ``"<kind>(<inner name>)"``
    """

    kind = "wrapper"

    def __init__(self, pilot: Pilot, name: str | None = None) -> None:
        if not isinstance(pilot, Pilot):
            raise TypeError(
                f"{type(self).__name__} wraps a pilot (an object with name, reset(seed) and act(obs)), got {pilot!r}."
            )
        self.pilot = pilot
        self.name = name if name is not None else f"{self.kind}({pilot.name})"
        self.rng = np.random.default_rng()
        if hasattr(pilot, "intended_action"):
            # an instance attribute, so the protocols see it only when the inner pilot has one
            self.intended_action = self._intended_action
        if hasattr(pilot, "action_preferences"):
            self.action_preferences = self._action_preferences

    def reset(self, seed: int | None = None) -> None:
        """Reseed the wrapper's generator, reset the inner pilot (an independent seed) and the wrapper's memory."""
        own, inner = spawn_seeds(seed, 2)
        self.rng = np.random.default_rng(own)
        self.pilot.reset(seed=inner)
        self._reset_state()

    def _reset_state(self) -> None:
        """Forget the episode (subclasses with memory)."""

    def act(self, obs: np.ndarray) -> int:
        """Return the inner pilot's action (subclasses add their mistakes)."""
        return int(self.pilot.act(self._transform_obs(np.asarray(obs))))

    def _transform_obs(self, obs: np.ndarray) -> np.ndarray:
        """What the inner pilot is shown; the identity by default."""
        return obs

    def _intended_action(self, obs: np.ndarray) -> np.ndarray | np.integer:
        """The inner pilot's deterministic intended action(s) on the transformed observation(s)."""
        return self.pilot.intended_action(self._transform_obs(np.asarray(obs)))

    def _action_preferences(self, obs: np.ndarray) -> np.ndarray:
        """The inner pilot's action scores on the transformed observation(s) (see :class:`PreferencePilot`)."""
        return self.pilot.action_preferences(self._transform_obs(np.asarray(obs)))

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.pilot!r}, name={self.name!r})"


@dataclass(frozen=True)
class EpisodeResult:
    """What happened in one pilot episode.

    :param outcome: ``info["outcome"]`` at the end, or ``"quit"`` when the pilot asked to stop
    :param steps: number of steps taken
    :param episode_return: sum of the env's rewards (R_task)
    :param actions: the actions taken, in order
    """

    outcome: str
    steps: int
    episode_return: float
    actions: tuple[int, ...]

    @property
    def is_success(self) -> bool:
        """Whether the lander landed on the target."""
        return self.outcome == "landed"


def run_episode(pilot: Pilot, env: Any, seed: int | None = None, options: dict | None = None) -> EpisodeResult:
    """Let ``pilot`` fly one episode of ``env`` (a LunarLanderTarget, possibly wrapped) alone.

    :param pilot: the pilot
    :param env: a gymnasium env with the 9-float LunarLanderTarget observation
    :param seed: seeds the env and (an independent stream derived from it) the pilot
    :param options: passed to ``env.reset`` (e.g. ``{"target_x": 0.3}``)
    :return: outcome, length, return and actions; ``"quit"`` when the pilot sets ``quit_requested``
    """
    obs, info = env.reset(seed=seed, options=options)
    pilot.reset(seed=spawn_seeds(seed, 1)[0])
    total, actions = 0.0, []
    while True:
        action = int(pilot.act(obs))
        if getattr(pilot, "quit_requested", False):  # a person closed the window or pressed ESC
            return EpisodeResult(outcome="quit", steps=len(actions), episode_return=total, actions=tuple(actions))
        actions.append(action)
        obs, reward, terminated, truncated, info = env.step(action)
        total += float(reward)
        if terminated or truncated:
            break
    outcome = info.get("outcome", "timeout" if truncated else "unknown")
    return EpisodeResult(outcome=outcome, steps=len(actions), episode_return=total, actions=tuple(actions))


def named_pilots(pilots: Mapping[str, Any] | Iterable[Any]) -> list[tuple[str, Any]]:
    """The pilots as ``(name, pilot)`` pairs, in order (how evaluation and rollouts name pilots).

    :param pilots: a mapping name -> pilot, or pilots that each have a ``name``
    :return: the ``(name, pilot)`` pairs (names as ``str``)
    :raises ValueError: when there is no pilot, or a pilot of a sequence has no ``name``
    :raises TypeError: when a pilot lacks ``reset(seed)`` or ``act(obs)``
    """
    if isinstance(pilots, str) or hasattr(pilots, "act"):
        raise TypeError(
            f"pilots must be a list of pilots (or a mapping name -> pilot), got {pilots!r}; for one pilot pass "
            "[pilot], and for a pilot by name [sb3_hrlpc.pilots.make_pilot(name)]."
        )
    if isinstance(pilots, Mapping):
        named = [(str(name), pilot) for name, pilot in pilots.items()]
    else:
        named = []
        for pilot in pilots:
            refuse_a_name(pilot)
            if not hasattr(pilot, "name"):
                raise ValueError(f"Pilot {pilot!r} has no `name`; pass a mapping name -> pilot instead.")
            named.append((str(pilot.name), pilot))
    if not named:
        raise ValueError("No pilots given: pass a mapping name -> pilot or a list of pilots with a `name`.")
    for name, pilot in named:
        if not (callable(getattr(pilot, "act", None)) and callable(getattr(pilot, "reset", None))):
            raise TypeError(f"Pilot {name!r} must have reset(seed) and act(obs) -> int, got {pilot!r}.")
    return named
