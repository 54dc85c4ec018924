"""LunarLander with a landing pad drawn at random each episode (a subclass that rebuilds the terrain and reward)."""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.envs.box2d.lunar_lander import FPS, LEG_DOWN, SCALE, VIEWPORT_H, VIEWPORT_W, LunarLander

from sb3_hrlpc.common.layout import (
    DEFAULT_TARGET_RANGE,
    FIRE_LEFT,
    FIRE_MAIN,
    FIRE_RIGHT,
    MAX_EPISODE_STEPS,
    N_ACTIONS,
    OUTCOMES,
    PAD_HALF_WIDTH_OBS,
    TARGET_INDEX,
    TARGET_LIMIT,
)

try:
    from Box2D.b2 import edgeShape
except ImportError as e:  # pragma: no cover - gymnasium[box2d] brings it
    raise ImportError('Box2D is missing: pip install "gymnasium[box2d]"') from e

# World units (Box2D metres) of the viewport.
WORLD_W = VIEWPORT_W / SCALE  # 20.0
WORLD_H = VIEWPORT_H / SCALE  # 13.33
#: Half-width of the landing pad in world units: the standard pad spans two terrain chunks (4 units).
PAD_HALF_WIDTH = PAD_HALF_WIDTH_OBS * (WORLD_W / 2)
#: Height of the pad (and of the lander's reference y = 0), as in LunarLander.
PAD_Y = WORLD_H / 4

__all__ = ["OUTCOMES", "PAD_HALF_WIDTH", "PAD_Y", "LunarLanderTarget", "obs_to_world_x", "world_to_obs_x"]


def world_to_obs_x(x: float) -> float:
    """World x to observation units (index 0 and 8 of the observation)."""
    return (x - WORLD_W / 2) / (WORLD_W / 2)


def obs_to_world_x(x: float) -> float:
    """Observation x (index 0 or 8) to world units."""
    return x * (WORLD_W / 2) + WORLD_W / 2


class LunarLanderTarget(LunarLander):
    """LunarLander whose landing pad is at a random target, ``sb3_hrlpc/LunarLanderTarget-v0``.

    **Target**: at each ``reset`` the pad's centre (standard width, flat ground, flags) is drawn uniformly from
    ``target_range`` (observation units: -1 and +1 are the screen edges), or fixed by
    ``reset(options={"target_x": x})``; seeded by ``reset(seed=...)`` only.
    **Observation** (9 floats): LunarLander's 8 values and, at index 8, the target's x. **Actions**: ``Discrete(4)``:
    0 noop, 1 left engine, 2 main engine, 3 right engine.
    **Outcome** ``info["outcome"]``: ``"landed"`` (at rest, or both legs down for ``landed_steps`` steps, over the
    pad), ``"landed_off_target"``, ``"crashed"`` (body contact), ``"out_of_bounds"`` (``|x| >= 1``), ``"timeout"``
    (``max_episode_steps``); ``info["is_success"]`` only for ``"landed"``; ``info["target_x"]`` always.
    **Reward R_task**: the step's change of ``-100 |(x - x_target, y)| - 100 |(vx, vy)| - 100 |angle| + 10 per leg
    down``, minus fuel (main 0.3, side 0.03), minus ``danger_penalty`` for a dangerous action (no main engine while
    airborne, ``y < 0.5`` and ``vy < -0.5``, or the side engine that tilts further beyond 0.4 rad), plus +100 landed or
    ``off_target_reward`` off target; a crash or leaving the screen gives exactly -100.

    :param render_mode: ``None``, ``"human"`` or ``"rgb_array"``
    :param target_range: ``(low, high)`` range of the pad's centre, in observation units, within [-0.75, 0.75]
    :param landed_steps: consecutive steps with both legs down that count as a landing
    :param danger_penalty: penalty for a dangerous action (>= 0)
    :param off_target_reward: terminal reward for landing off the pad
    :param max_episode_steps: steps before the episode is truncated with outcome ``"timeout"``
    :param kwargs: passed to LunarLander (``gravity``, ``enable_wind``, ``wind_power``, ``turbulence_power``)
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": FPS}

    def __init__(
        self,
        render_mode: str | None = None,
        target_range: tuple[float, float] = DEFAULT_TARGET_RANGE,
        landed_steps: int = 20,
        danger_penalty: float = 0.3,
        off_target_reward: float = 0.0,
        max_episode_steps: int = MAX_EPISODE_STEPS,
        **kwargs: Any,
    ) -> None:
        if kwargs.pop("continuous", False):
            raise ValueError("LunarLanderTarget has discrete actions only; do not pass continuous=True.")
        low, high = float(target_range[0]), float(target_range[1])
        if not (-TARGET_LIMIT <= low <= high <= TARGET_LIMIT):
            raise ValueError(
                f"target_range must satisfy -{TARGET_LIMIT:.2f} <= low <= high <= {TARGET_LIMIT:.2f} (observation "
                f"units) so the pad fits on screen, got {target_range}."
            )
        if landed_steps < 1 or max_episode_steps < 1:
            raise ValueError("landed_steps and max_episode_steps must be >= 1.")
        if danger_penalty < 0:
            raise ValueError(f"danger_penalty must be >= 0, got {danger_penalty}.")
        super().__init__(render_mode=render_mode, continuous=False, **kwargs)
        self.target_range, self.landed_steps = (low, high), int(landed_steps)
        self.max_episode_steps = int(max_episode_steps)
        self.danger_penalty, self.off_target_reward = float(danger_penalty), float(off_target_reward)
        low_obs = np.concatenate([self.observation_space.low, [-1.0]]).astype(np.float32)
        high_obs = np.concatenate([self.observation_space.high, [1.0]]).astype(np.float32)
        self.observation_space = spaces.Box(low_obs, high_obs, dtype=np.float32)
        self.target_x = 0.0
        self._shaping: float | None = None
        self._legs_down_steps = self._steps = 0
        self._in_parent_reset = False

    def _build_terrain(self, target_world_x: float) -> None:
        """Replace the parent's terrain with random hills and a flat pad centred on ``target_world_x``."""
        self.world.DestroyBody(self.moon)
        chunks = 11
        chunk_x = np.linspace(0.0, WORLD_W, chunks)
        height = self.np_random.uniform(0, WORLD_H / 2, size=chunks + 1)
        x1, x2 = target_world_x - PAD_HALF_WIDTH, target_world_x + PAD_HALF_WIDTH
        spacing = WORLD_W / (chunks - 1)
        # Flatten the pad and one chunk either side, so that hills do not wall the pad in.
        near = (chunk_x >= x1 - spacing) & (chunk_x <= x2 + spacing)
        height[:chunks][near] = PAD_Y
        smooth = np.array([(height[i - 1] + height[i] + height[i + 1]) / 3 for i in range(chunks)])
        smooth[near] = PAD_Y
        points = [(float(x), float(y)) for x, y in zip(chunk_x, smooth) if x < x1 or x > x2]
        points += [(x1, PAD_Y), (x2, PAD_Y)]
        points.sort()

        self.moon = self.world.CreateStaticBody(shapes=edgeShape(vertices=[(0, 0), (WORLD_W, 0)]))
        self.moon.color1 = self.moon.color2 = (0.0, 0.0, 0.0)
        self.sky_polys = []
        for p1, p2 in zip(points[:-1], points[1:]):
            self.moon.CreateEdgeFixture(vertices=[p1, p2], density=0, friction=0.1)
            self.sky_polys.append([p1, p2, (p2[0], WORLD_H), (p1[0], WORLD_H)])
        self.helipad_x1, self.helipad_x2, self.helipad_y = x1, x2, PAD_Y

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        """Start an episode with a new target (see the class docstring)."""
        self._in_parent_reset = True
        try:
            super().reset(seed=seed)
        finally:
            self._in_parent_reset = False
        if options is not None and options.get("target_x") is not None:
            self.target_x = float(options["target_x"])
            if not -TARGET_LIMIT <= self.target_x <= TARGET_LIMIT:
                raise ValueError(
                    f"options['target_x'] must lie in [-{TARGET_LIMIT}, {TARGET_LIMIT}] so the pad fits on screen, "
                    f"got {self.target_x}."
                )
        else:
            self.target_x = float(self.np_random.uniform(*self.target_range))
        self._build_terrain(obs_to_world_x(self.target_x))
        self._legs_down_steps = self._steps = 0
        obs = self._observation()
        self._shaping = self._potential(obs)
        if self.render_mode == "human":
            self.render()
        return obs, {"target_x": self.target_x}

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict]:
        """Apply ``action`` for one physics step; see the class docstring for reward and outcome."""
        if self._in_parent_reset:  # LunarLander.reset takes one step of its own; let it through untouched
            return super().step(action)
        action = int(action)
        if not 0 <= action < N_ACTIONS:
            raise ValueError(f"Invalid action {action!r}: LunarLanderTarget takes an int in [0, {N_ACTIONS}).")
        before = self._observation() if self.danger_penalty > 0 else None
        # The parent's reward and termination are re-derived below, relative to the target and with the outcome.
        state, *_ = super().step(action)
        self._steps += 1
        obs = np.append(state, np.float32(self.target_x)).astype(np.float32)

        potential = self._potential(obs)
        reward = potential - self._shaping
        self._shaping = potential
        reward -= 0.3 if action == FIRE_MAIN else (0.03 if action in (FIRE_LEFT, FIRE_RIGHT) else 0.0)
        if before is not None and self.is_dangerous(before, action):
            reward -= self.danger_penalty

        both_legs = obs[6] > 0.5 and obs[7] > 0.5
        self._legs_down_steps = self._legs_down_steps + 1 if both_legs else 0
        outcome = None
        if self.game_over:
            outcome = "crashed"
        elif abs(obs[0]) >= 1.0:
            outcome = "out_of_bounds"
        elif not self.lander.awake or self._legs_down_steps >= self.landed_steps:
            on_pad = self.helipad_x1 <= self.lander.position.x <= self.helipad_x2
            outcome = "landed" if on_pad else "landed_off_target"
        terminated = outcome is not None
        truncated = not terminated and self._steps >= self.max_episode_steps
        outcome = "timeout" if truncated else outcome
        if outcome in ("crashed", "out_of_bounds"):
            reward = -100.0  # as in LunarLander: a crash is not softened by the shaping of the impact
        else:
            reward += {"landed": 100.0, "landed_off_target": self.off_target_reward}.get(outcome, 0.0)
        info: dict[str, Any] = {"target_x": self.target_x}
        if outcome is not None:
            info["outcome"], info["is_success"] = outcome, outcome == "landed"
        return obs, float(reward), terminated, truncated, info

    def _observation(self) -> np.ndarray:
        pos, vel, lander = self.lander.position, self.lander.linearVelocity, self.lander
        x, y = world_to_obs_x(pos.x), (pos.y - (self.helipad_y + LEG_DOWN / SCALE)) / (WORLD_H / 2)
        vx, vy = vel.x * (WORLD_W / 2) / FPS, vel.y * (WORLD_H / 2) / FPS
        legs = [1.0 if leg.ground_contact else 0.0 for leg in self.legs[:2]]
        state = [x, y, vx, vy, lander.angle, 20.0 * lander.angularVelocity / FPS, *legs, self.target_x]
        return np.array(state, dtype=np.float32)

    @staticmethod
    def _potential(obs: np.ndarray) -> float:
        return float(
            -100 * np.hypot(obs[0] - obs[TARGET_INDEX], obs[1])
            - 100 * np.hypot(obs[2], obs[3])
            - 100 * abs(obs[4])
            + 10 * obs[6]
            + 10 * obs[7]
        )

    @staticmethod
    def is_dangerous(obs: np.ndarray, action: int) -> bool:
        """Whether ``action`` in state ``obs`` is dangerous (see the class docstring)."""
        falling_fast_low = obs[1] < 0.5 and obs[3] < -0.5 and obs[6] < 0.5 and obs[7] < 0.5
        if falling_fast_low and action != FIRE_MAIN:
            return True
        # the left engine turns the lander counter-clockwise (angle grows), the right engine clockwise
        return (obs[4] > 0.4 and action == FIRE_LEFT) or (obs[4] < -0.4 and action == FIRE_RIGHT)
