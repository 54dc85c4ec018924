"""Wrappers: the human feedback reward, the shared-autonomy world, constraint masks as ``action_masks()``."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import RecordConstructorArgs

from sb3_hrlpc.common.layout import OBS_DIM, STATE_DIM

if TYPE_CHECKING:
    from sb3_hrlpc.constraints.base import PolicyConstraint
    from sb3_hrlpc.pilots import Pilot

#: Offset added to an episode's seed to seed the pilot, so that the pilot's and the env's streams differ.
PILOT_SEED_OFFSET = 7919

__all__ = ["PILOT_SEED_OFFSET", "STATE_DIM", "ConstraintActionMask", "HumanFeedback", "SharedAutonomyEnv"]


class HumanFeedback(gym.Wrapper, RecordConstructorArgs):
    """Adds the human's verdict ``R_feedback`` at the end of each episode: ``R = R_task + R_feedback``.

    The last step gets ``+success_bonus`` when ``info["is_success"]``, else ``-failure_penalty``; its ``info`` holds
    ``feedback`` (0.0 once stopped), ``feedback_given`` (episodes so far) and ``feedback_active``. It records its
    constructor arguments, so ``gym.make(env.spec)`` rebuilds the wrapped env.

    :param env: an env whose final ``info`` has ``is_success`` (such as LunarLanderTarget)
    :param success_bonus: reward added for a success (>= 0)
    :param failure_penalty: magnitude of the penalty for a failure (>= 0)
    :param stop_after_successes: stop giving feedback after this many successes; ``None`` never stops
    :raises ValueError: for a negative magnitude or ``stop_after_successes < 1``
    """

    def __init__(
        self,
        env: gym.Env,
        success_bonus: float = 100.0,
        failure_penalty: float = 100.0,
        stop_after_successes: int | None = None,
    ) -> None:
        RecordConstructorArgs.__init__(
            self,
            success_bonus=success_bonus,
            failure_penalty=failure_penalty,
            stop_after_successes=stop_after_successes,
        )
        gym.Wrapper.__init__(self, env)
        if success_bonus < 0 or failure_penalty < 0:
            raise ValueError(
                f"success_bonus and failure_penalty are magnitudes and must be >= 0, got {success_bonus} and "
                f"{failure_penalty}."
            )
        if stop_after_successes is not None and stop_after_successes < 1:
            raise ValueError(f"stop_after_successes must be None or >= 1, got {stop_after_successes}.")
        self.success_bonus, self.failure_penalty = float(success_bonus), float(failure_penalty)
        self.stop_after_successes = stop_after_successes
        self.feedback_given = self.successes = 0

    @property
    def feedback_active(self) -> bool:
        """Whether the human still gives feedback."""
        return self.stop_after_successes is None or self.successes < self.stop_after_successes

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        if terminated or truncated:
            if "is_success" not in info:
                raise KeyError(
                    "HumanFeedback needs info['is_success'] at the end of an episode; wrap an env that reports it "
                    "(such as sb3_hrlpc/LunarLanderTarget-v0)."
                )
            success, active = bool(info["is_success"]), self.feedback_active
            feedback = (self.success_bonus if success else -self.failure_penalty) if active else 0.0
            self.feedback_given += int(active)
            self.successes += int(success)
            reward = float(reward) + feedback
            given, active = self.feedback_given, self.feedback_active
            info = {**info, "feedback": feedback, "feedback_given": given, "feedback_active": active}
        return obs, reward, terminated, truncated, info


class SharedAutonomyEnv(gym.Wrapper, RecordConstructorArgs):
    """The test-time world: a pilot who knows the target flies with an agent who does not.

    The pilot sees the full 9-float observation and proposes ``a_h``; the agent observes ``s* = [8 state values;
    one-hot(a_h)]`` and :meth:`step` applies the final (arbitrated) action. ``info`` holds ``pilot_action``,
    ``target_x`` and the env's ``outcome`` and ``is_success``; :attr:`full_observation` is for evaluation and intent
    decoders, not the agent. ``reset(seed=s)`` seeds the pilot with ``s + PILOT_SEED_OFFSET``, ``reset()`` from a
    child spawned from ``np_random`` (its stream untouched). The spec records the pilot itself (not a copy).

    :param env: a LunarLanderTarget (or a wrapper of it) with 9-float observations
    :param pilot: any object with ``reset(seed)`` and ``act(obs) -> int``
    """

    def __init__(self, env: gym.Env, pilot: Pilot) -> None:
        # not deep-copied: a pilot may hold a keyboard, a window or other live state
        RecordConstructorArgs.__init__(self, pilot=pilot, _disable_deepcopy=True)
        gym.Wrapper.__init__(self, env)
        if not isinstance(env.action_space, spaces.Discrete):
            raise TypeError(f"SharedAutonomyEnv needs a Discrete action space, got {env.action_space}.")
        if env.observation_space.shape != (OBS_DIM,):
            raise ValueError(
                f"SharedAutonomyEnv expects the full observation of shape ({OBS_DIM},) "
                f"(8 state values and the target's x), got {env.observation_space.shape}."
            )
        if not (callable(getattr(pilot, "act", None)) and callable(getattr(pilot, "reset", None))):
            made = " (a pilot by name: sb3_hrlpc.pilots.make_pilot(name))" if isinstance(pilot, str) else ""
            raise TypeError(
                f"SharedAutonomyEnv needs a pilot with reset(seed) and act(obs) -> int, got {pilot!r}{made}."
            )
        self.pilot = pilot
        self.n_actions = int(env.action_space.n)
        low = np.concatenate([env.observation_space.low[:STATE_DIM], np.zeros(self.n_actions)]).astype(np.float32)
        high = np.concatenate([env.observation_space.high[:STATE_DIM], np.ones(self.n_actions)]).astype(np.float32)
        self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self.full_observation: np.ndarray | None = None
        self.pilot_action = 0

    def _agent_observation(self, full_obs: np.ndarray) -> np.ndarray:
        self.full_observation = np.asarray(full_obs, dtype=np.float32)
        self.pilot_action = int(self.pilot.act(self.full_observation))
        if not 0 <= self.pilot_action < self.n_actions:
            raise ValueError(f"Pilot {getattr(self.pilot, 'name', self.pilot)!r} returned action {self.pilot_action}.")
        one_hot = np.eye(self.n_actions, dtype=np.float32)[self.pilot_action]
        return np.concatenate([self.full_observation[:STATE_DIM], one_hot])

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        full_obs, info = self.env.reset(seed=seed, options=options)
        # no seed: a child of the env's generator, repeatable once the env is seeded, its stream untouched
        pilot_seed = int(self.np_random.spawn(1)[0].integers(2**31 - 1)) if seed is None else seed + PILOT_SEED_OFFSET
        self.pilot.reset(seed=pilot_seed)
        obs = self._agent_observation(full_obs)
        return obs, {**info, "pilot_action": self.pilot_action}

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict]:
        full_obs, reward, terminated, truncated, info = self.env.step(action)
        obs = self._agent_observation(full_obs)
        return obs, reward, terminated, truncated, {**info, "pilot_action": self.pilot_action}


class ConstraintActionMask(gym.Wrapper):
    """Serves a :class:`~sb3_hrlpc.constraints.base.PolicyConstraint` as the env's ``action_masks()`` (sb3-contrib's
    convention, for MaskablePPO and :class:`~sb3_hrlpc.qrdqn_mask.MaskableQRDQN`).

    :param env: the env whose observations the constraint reads
    :param constraint: the policy constraint
    """

    def __init__(self, env: gym.Env, constraint: PolicyConstraint) -> None:
        super().__init__(env)
        if not isinstance(env.action_space, spaces.Discrete) or constraint.n_actions != env.action_space.n:
            raise ValueError(
                f"Constraint '{constraint.name}' has {constraint.n_actions} actions but the env's action space is "
                f"{env.action_space}."
            )
        self.constraint = constraint
        self._last_obs: np.ndarray | None = None

    def reset(self, **kwargs: Any) -> tuple[Any, dict]:
        obs, info = self.env.reset(**kwargs)
        self._last_obs = obs
        return obs, info

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._last_obs = obs
        return obs, reward, terminated, truncated, info

    def action_masks(self) -> np.ndarray:
        """The constraint's mask for the current observation."""
        if self._last_obs is None:
            raise RuntimeError("Call reset() before action_masks().")
        return self.constraint.mask(self._last_obs)
