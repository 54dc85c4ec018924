"""The outside pilot designs: pilots of other designs than the project's own, held out from every decoder and copilot.

The project's decoders and copilot are built, trained and tuned on the pilots of ``sb3_hrlpc.pilots``
(``HeuristicPilot`` and the populations built on it). The designs here are evaluation only: each was written
without reading the decoders or the copilot, and nothing is built, trained or tuned on any of them. Each design
comes with laggy and noisy variants (the literature's surrogates); ``benchmarks/pilot_groups.py`` names the groups.

- ``held_out``: :class:`OutsideExpert`, Gymnasium's own LunarLander heuristic steered to the target (the same
  cascaded structure as ``HeuristicPilot``, with other gains);
- ``held_out_2``: :class:`GlideSlopePilot`, square-root braking profile, predictive bang-bang attitude loop and a
  descent-speed schedule;
- ``held_out_3``: :class:`PlannerPilot`, a one-step model-predictive pilot with a Riccati cost-to-go;
- ``held_out_4``: :class:`PhasePilot`, a phase-based pilot with a finite state machine, hysteresis and pulsed
  engines;
- ``held_out_5``: :class:`GazePilot`, a perceptual pilot that keeps the pad at a constant bearing and brakes by tau.

Measure a group flying alone (seeded episodes, outcomes printed)::

    python -m benchmarks.outside_pilots held_out_3 --episodes 30
    python -m benchmarks.outside_pilots held_out_4 --episodes 50
    python -m benchmarks.outside_pilots held_out_5 --episodes 50
"""

from __future__ import annotations

import argparse
import math
import types
from collections import Counter, deque
from typing import NamedTuple

import gymnasium as gym
import numpy as np
from gymnasium.envs.box2d.lunar_lander import heuristic

import sb3_hrlpc  # noqa: F401  (registers the env)
from sb3_hrlpc.common.layout import FIRE_LEFT, FIRE_MAIN, FIRE_RIGHT, NOOP, STATE_DIM, TARGET_INDEX
from sb3_hrlpc.envs import OUTCOMES
from sb3_hrlpc.pilots import LaggyPilot, NoisyPilot, run_episode

_DISCRETE_LANDER = types.SimpleNamespace(unwrapped=types.SimpleNamespace(continuous=False))

#: PlannerPilot's model of the lander (observation units per step); X_RATE, Y_RATE and ANGLE_RATE also PhasePilot's:
#: observation units moved per step per unit of velocity (x and y), and angle per step per unit of spin.
GRAVITY, MAIN_X, MAIN_Y, SIDE_SPIN, SIDE_PUSH = 0.0267, 0.068, 0.0456, 0.0404, 0.0099
X_RATE, Y_RATE, ANGLE_RATE, VY_PER_VX = 0.0099, 0.0231, 0.05, 2 / 3
LEFT, MAIN, RIGHT = FIRE_LEFT, FIRE_MAIN, FIRE_RIGHT  # PhasePilot's names of actions 1, 2, 3
#: The phases, in the order they are flown.
PHASES = ("arrest", "translate", "descend", "flare", "down")
#: Attitude taps: a train starts when the predicted error exceeds TRIM_ON and stops below TRIM_OFF (radians).
TRIM_ON, TRIM_OFF = 0.04, 0.015
#: A main pulse starts only with a predicted attitude error below START_GATE; one under way is cut above TILT_CUT.
START_GATE, TILT_CUT = 0.08, 0.15
#: Falling this much faster than tolerated (and faster than HOLD_SINK), the main engine is held down, not pulsed,
#: as long as the lander is within HOLD_ANGLE of upright.
HOLD_EXCESS, HOLD_SINK, HOLD_ANGLE = 0.25, 0.3, 0.4
#: ... and so is it below LOW_Y when falling more than LOW_EXCESS faster than tolerated.
LOW_EXCESS, LOW_Y = 0.08, 0.3
#: Observation units to metres (x, y) and observation velocity units to m/s (vx, vy), angular velocity to rad/s.
X_METRES, Y_METRES, VX_MPS, VY_MPS, SPIN_RADPS = 10.0, 20.0 / 3.0, 5.0, 7.5, 2.5
GRAVITY_MPS2 = 10.0  # GazePilot's gravity, m/s^2


class OutsideExpert:
    """Gymnasium's LunarLander heuristic flying to the target: an expert of another design than ``HeuristicPilot``.

    Gymnasium's heuristic lands at x = 0; it is given the state with x measured from the target instead.
    Deterministic (``reset`` ignores its seed).
    """

    def __init__(self, name: str = "outside_expert") -> None:
        self.name = name

    def reset(self, seed: int | None = None) -> None:
        pass

    def act(self, obs: np.ndarray) -> int:
        state = np.array(obs[:STATE_DIM], dtype=np.float64)
        state[0] -= obs[TARGET_INDEX]
        return int(heuristic(_DISCRETE_LANDER, state))


def held_out_pilots() -> list:
    """The outside expert and its laggy and noisy surrogates (the literature's settings)."""
    return [
        OutsideExpert("outside_expert"),
        LaggyPilot(OutsideExpert(), 0.85, name="outside_laggy_0.85"),
        LaggyPilot(OutsideExpert(), 0.8, name="outside_laggy_0.80"),
        NoisyPilot(OutsideExpert(), 0.3, name="outside_noisy_0.30"),
        NoisyPilot(OutsideExpert(), 0.15, name="outside_noisy_0.15"),
    ]


class GlideSlopePilot:
    """A second outside design, written for the intent benchmark only (no decoder is built, trained or tuned on it).

    Horizontal: the wanted speed toward the target follows a square-root braking profile,
    ``v* = sign(e) min(sqrt(2 accel |e|), max_speed)`` with ``e = target - x``; the wanted lean is
    ``clip(-lean_gain (v* - vx), +-max_lean)``. Attitude: bang-bang on the angle predicted ``lead`` seconds ahead
    (``angle + lead * angular velocity``) with a dead band. Vertical: a descent-speed schedule
    ``vy* = -(sink_base + sink_per_height * y)``, three times slower while farther than ``far`` from the target.
    Priorities: a large attitude error first, then the main engine when falling faster than the schedule, then a
    small attitude error, else noop. With a leg down: brake a fast fall, else noop. Deterministic.
    """

    def __init__(
        self,
        name: str = "glide_slope",
        accel: float = 0.25,
        max_speed: float = 0.35,
        lean_gain: float = 2.0,
        max_lean: float = 0.3,
        lead: float = 0.6,
        deadband: float = 0.06,
        sink_base: float = 0.08,
        sink_per_height: float = 0.35,
        far: float = 0.25,
    ) -> None:
        self.name = name
        self.accel, self.max_speed, self.lean_gain, self.max_lean = accel, max_speed, lean_gain, max_lean
        self.lead, self.deadband, self.sink_base, self.sink_per_height, self.far = (
            lead, deadband, sink_base, sink_per_height, far,
        )  # fmt: skip

    def reset(self, seed: int | None = None) -> None:
        pass

    def act(self, obs: np.ndarray) -> int:
        x, y, vx, vy, angle, spin, left, right, target = (float(v) for v in obs[:9])
        if left > 0.5 or right > 0.5:
            return 2 if vy < -0.15 else 0
        error = target - x
        wanted_speed = np.sign(error) * min(np.sqrt(2 * self.accel * abs(error)), self.max_speed)
        lean = float(np.clip(-self.lean_gain * (wanted_speed - vx), -self.max_lean, self.max_lean))
        attitude_error = angle + self.lead * spin - lean
        wanted_sink = -(self.sink_base + self.sink_per_height * max(y, 0.0))
        if abs(error) > self.far:
            wanted_sink *= 0.3
        if abs(attitude_error) > 2.5 * self.deadband:
            return 3 if attitude_error > 0 else 1
        if vy < wanted_sink:
            return 2
        if attitude_error > self.deadband:
            return 3
        if attitude_error < -self.deadband:
            return 1
        return 0


def held_out_pilots_2() -> list:
    """The second outside design and its laggy and noisy variants."""
    return [
        GlideSlopePilot("glide_slope"),
        LaggyPilot(GlideSlopePilot(), 0.8, name="glide_laggy_0.80"),
        NoisyPilot(GlideSlopePilot(), 0.15, name="glide_noisy_0.15"),
        NoisyPilot(GlideSlopePilot(), 0.3, name="glide_noisy_0.30"),
    ]


class PlannerPilot:
    """One-step model-predictive pilot: imagines holding each action for a few steps, takes the cheapest outcome.

    A third outside pilot design: a one-step model-predictive pilot with a Riccati cost-to-go.

    ``PlannerPilot`` neither tracks a cascade of set points (``HeuristicPilot``, Gymnasium's heuristic) nor follows
    priority rules (``GlideSlopePilot``): it has no wanted speed or wanted lean. At every step it *imagines* holding
    each of the 4 actions for ``lookahead`` steps through a crude model of the lander, scores the 4 imagined end
    states with one cost function, and takes the action of the cheapest. The model was fitted by hand to logged
    transitions (observation units per step): gravity lowers ``vy`` by 0.0267; the main engine adds 0.068 to ``vx``
    (0.0456 to ``vy``, whose unit is larger) along the body's up axis; a side engine changes the angular velocity by
    0.0404 and pushes along the body's x axis by 0.0099; x moves by 0.0099 ``vx``, y by 0.0231 ``vy`` and the angle
    by 0.05 angular velocity. No contact, no dispersion, no legs.

    The cost of an end state is the sum of

    - a lateral cost-to-go ``s' P s`` on ``s = (clip(x - target, +-reach), vx, angle, angular velocity)``, where
      ``P`` solves the discrete Riccati equation of the same model linearised about a hover (the lean pushes the
      lander sideways at the main engine's hovering duty cycle, the side engines are the input), so that the cost
      already accounts for the slow attitude dynamics the short look-ahead cannot see;
    - ``vertical * (vy - vy*)^2``, with the wanted vertical speed ``vy*`` a climb back to ``hold * |x - target|``
      while too low for the distance still to fly, else a sink at ``sink + sink_per_height * y``.

    Which engine fires is decided by this comparison alone: the main engine wins when braking the fall (or pushing
    along the present lean) lowers the cost more than turning does. With a leg down it only brakes a fast fall.

    Deterministic (``reset`` ignores its seed; ties go to the lowest action).

    :param name: the pilot's name
    :param lookahead: steps each action is imagined held for
    :param reach: largest horizontal distance the lateral cost-to-go sees (beyond it, it saturates)
    :param weights: lateral stage costs of (x, vx, angle, angular velocity) for the cost-to-go
    :param effort: lateral stage cost of a side-engine step for the cost-to-go
    :param vertical: weight of the squared error between vertical speed and the wanted one
    :param hold: wanted height per unit of horizontal distance to the target
    :param sink: wanted sink speed at the ground (observation units)
    :param sink_per_height: extra wanted sink speed per unit of height
    """

    def __init__(
        self,
        name: str = "planner",
        lookahead: int = 3,
        reach: float = 0.3,
        weights: tuple[float, float, float, float] = (1.0, 0.3, 0.3, 0.05),
        effort: float = 0.05,
        vertical: float = 30.0,
        hold: float = 0.9,
        sink: float = 0.06,
        sink_per_height: float = 0.35,
    ) -> None:
        self.name = name
        self.lookahead, self.reach, self.vertical = lookahead, reach, vertical
        self.hold, self.sink, self.sink_per_height = hold, sink, sink_per_height
        self.cost_to_go = _riccati(np.diag(weights), effort)
        self._actions = np.arange(4)

    def reset(self, seed: int | None = None) -> None:
        pass

    def act(self, obs: np.ndarray) -> int:
        x, y, vx, vy, angle, spin, left, right, target = (float(v) for v in obs[:9])
        if left > 0.5 or right > 0.5:
            return 2 if vy < -0.12 else 0
        x, y, vx, vy, angle, spin = (np.full(4, v) for v in (x - target, y, vx, vy, angle, spin))
        main = self._actions == 2
        # Action 1 (left engine) turns counter-clockwise (angle up) and pushes toward -x; action 3 the mirror.
        side = (self._actions == 1).astype(float) - (self._actions == 3)
        for _ in range(self.lookahead):
            spin = spin + SIDE_SPIN * side
            angle = angle + ANGLE_RATE * spin
            sin, cos = np.sin(angle), np.cos(angle)
            vx = vx - MAIN_X * sin * main - SIDE_PUSH * cos * side
            vy = vy - GRAVITY + MAIN_Y * cos * main - VY_PER_VX * SIDE_PUSH * sin * side
            x, y = x + X_RATE * vx, y + Y_RATE * vy
        lateral = np.stack([np.clip(x, -self.reach, self.reach), vx, angle, spin])
        cost = np.einsum("in,ij,jn->n", lateral, self.cost_to_go, lateral)
        height = np.maximum(y, 0.0)
        climb = self.hold * np.abs(x) - height
        wanted = np.where(climb > 0, np.minimum(0.5 * climb, 0.1), -(self.sink + self.sink_per_height * height))
        cost += self.vertical * (vy - wanted) ** 2
        return int(np.argmin(cost))


def _riccati(q: np.ndarray, effort: float, iterations: int = 3000) -> np.ndarray:
    """Cost-to-go matrix of the linearised lateral chain (x, vx, angle, spin) driven by the side engines."""
    hover = MAIN_X * GRAVITY / MAIN_Y  # mean sideways push per radian of lean while hovering
    a = np.array([[1, X_RATE, 0, 0], [0, 1, -hover, 0], [0, 0, 1, ANGLE_RATE], [0, 0, 0, 1.0]])
    b = np.array([[0.0], [-SIDE_PUSH], [0.0], [SIDE_SPIN]])
    p = q.copy()
    for _ in range(iterations):
        gain = np.linalg.solve(effort + b.T @ p @ b, b.T @ p @ a)
        p = q + a.T @ p @ (a - b @ gain)
    return p


def held_out_pilots_3() -> list:
    """The third outside design and its laggy and noisy variants."""
    return [
        PlannerPilot("planner"),
        LaggyPilot(PlannerPilot(), 0.8, name="planner_laggy_0.80"),
        NoisyPilot(PlannerPilot(), 0.15, name="planner_noisy_0.15"),
        NoisyPilot(PlannerPilot(), 0.3, name="planner_noisy_0.30"),
    ]


class PhasePilot:
    """Phase-based pilot: a finite state machine with hysteresis that fires its engines in pulses.

    A fourth outside pilot design: a phase-based pilot with a finite state machine, hysteresis and pulsed engines.

    ``PhasePilot`` flies the way a student pilot is taught a checklist, one phase at a time, and presses the keys in
    short taps rather than holding them. It has no continuous feedback law, no glide slope and no model: each phase
    has a few rules of thumb, the phase changes on thresholds with hysteresis (the threshold to enter a phase is
    stricter than the one to leave it), and every engine command is a *pulse*: fire for ``n`` steps, then coast for
    at least ``m`` steps before the same engine may fire again.

    Phases, in order (a phase can go back to an earlier one only where written):

    1. ``arrest``: forget the target and stop the drift the launch gave the lander: lean against ``vx`` until it is
       small (at most 60 steps), while braking the fall toward the approach height.
    2. ``translate``: fly sideways at a fixed approach height ``approach_y`` (quirk: it crosses to the target level
       at that height, never on a slope; only a target it is already over is descended to from higher up). Laterally
       a small sub-machine with only three lean settings, ``-lean``, 0, ``+lean``: *go* (lean toward the target)
       until the cruise speed, *coast* upright, *brake* (lean away) once the horizontal time-to-target falls below
       ``brake_steps``. The brake is called late on purpose: the pilot prefers to overshoot a little and come back,
       so most approaches pass over the target. It leaves for ``descend`` when within the entry dead band
       (``dead_band_in``) and slow. Vertically it pulses the main engine whenever it would reach ``approach_y`` in
       fewer than ``impact_steps`` steps (never sinking faster than 0.35) and hovers there; if it sinks more than
       ``low_band`` below it, it stops going anywhere and climbs back, leaning only against a drift.
    3. ``descend``: upright, sinking with main-engine pulses timed by the time to impact ``y / sink``: a pulse starts
       whenever the lander would hit the ground in fewer than ``impact_steps`` steps at its present speed (a tau rule,
       so the sink slows in proportion to the height), never slower than ``min_sink``. Inside the dead band it ignores
       the target and only kills its drift; outside it creeps back with a tiny lean (``creep_lean``); the sink is also
       capped at 0.4 when the descent starts high. If it drifts out past the exit dead band (``dead_band_out``) while
       still high, it goes back to ``translate``.
    4. ``flare``: below ``flare_y``, engine pulses may run back to back and the sink is held slow and level.
    5. ``down``: a leg touched: hands off (no lean, no creep): the main engine fires again only on a hard fall and
       the side engines only when the lander tips beyond 0.25 rad.

    Attitude is held by tapping the side engines: a predicted attitude error (angle plus a lead on the spin) beyond a
    dead band starts a train of taps whose width grows with the error (1 to 3 steps), with one coasting step between
    taps; the train stops when the predicted error is back inside a smaller band. The main engine is pulsed too: a
    pulse lasts 2 steps when the sink is barely too fast and up to 8 when it is much too fast, then the engine coasts
    ``main_rest`` steps. Only one key is pressed at a time: a running main pulse wins over the side engines unless the
    attitude error grows too large, a new pulse waits until the attitude is nearly right, and attitude taps are
    squeezed into the main engine's coasting steps. The one exception to pulsing: falling far too fast, or too fast
    close to the ground, it holds the main engine down (when not tilted beyond 0.4 rad).

    Its taps and pulses are what the mistake wrappers damage most: under ``LaggyPilot`` a one-step tap becomes a burn
    of several steps, so its laggy variant crashes much more often than the laggy ``HeuristicPilot`` does.

    Deterministic given ``reset(seed)`` (the seed is not used; ``reset`` clears the phase and the pulse counters).

    Angles follow the env: a positive angle is a lean to the left (the
    main engine then pushes toward -x); the left engine (action 1) turns the lander counter-clockwise, the right
    engine (action 3) clockwise.

    :param name: the pilot's name
    :param approach_y: height at which it flies sideways to the target
    :param lean: the one lean angle (radians) it uses to move sideways
    :param creep_lean: the small lean used to creep back while descending
    :param cruise: horizontal cruise speed (observation units)
    :param brake_steps: start braking when the target is fewer than this many steps away at the present speed
    :param dead_band_in: horizontal distance to the target within which it starts the descent
    :param dead_band_out: horizontal distance beyond which a high descent is abandoned for a new approach
    :param impact_steps: fire the main engine when the time to impact is shorter than this (steps)
    :param min_sink: slowest sink it bothers to brake (observation units)
    :param flare_y: height of the final flare
    :param main_rest: coasting steps after each main-engine pulse (none in the flare)
    :param lead: steps ahead the attitude error is predicted from the spin
    :param low_band: how far below ``approach_y`` it may sink in ``translate`` before it climbs back
    """

    def __init__(
        self,
        name: str = "phase",
        approach_y: float = 0.55,
        lean: float = 0.14,
        creep_lean: float = 0.05,
        cruise: float = 0.35,
        brake_steps: float = 32.0,
        dead_band_in: float = 0.06,
        dead_band_out: float = 0.14,
        impact_steps: float = 60.0,
        min_sink: float = 0.12,
        flare_y: float = 0.08,
        main_rest: int = 1,
        lead: float = 15.0,
        low_band: float = 0.15,
    ) -> None:
        self.name = name
        self.approach_y, self.lean, self.creep_lean, self.cruise = approach_y, lean, creep_lean, cruise
        self.brake_steps, self.dead_band_in, self.dead_band_out = brake_steps, dead_band_in, dead_band_out
        self.impact_steps, self.min_sink, self.flare_y = impact_steps, min_sink, flare_y
        self.main_rest_steps, self.lead, self.low_band = int(main_rest), float(lead), float(low_band)
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        """Start a new episode in the ``arrest`` phase with no pulse under way (``seed`` is unused)."""
        self.phase = "arrest"
        self.lateral = "go"  # the translate sub-machine: go, coast or brake
        self.t = 0
        self.main_left = 0  # steps left in the running main pulse
        self.main_rest = 0  # coasting steps left before the main engine may fire again
        self.side_left = 0  # steps left in the running side tap
        self.side_rest = 0
        self.side_key = NOOP
        self.trimming = False  # an attitude correction (a train of taps) is under way

    # ------------------------------------------------------------------ phases
    def _update_phase(self, dx: float, y: float, vx: float, legs: bool) -> None:
        """Move the state machine on (``dx``: target minus lander x; ``legs``: a leg touches the ground)."""
        if legs:
            self.phase = "down"
            return
        if self.phase == "down":  # bounced: treat it as a flare
            self.phase = "flare"
        if self.phase == "arrest" and (abs(vx) < 0.08 or self.t > 60):
            self.phase, self.lateral = "translate", "go"
        if self.phase == "translate" and abs(dx) < self.dead_band_in and abs(vx) < 0.1:
            self.phase = "descend"
        if self.phase == "descend" and abs(dx) > self.dead_band_out and y > 0.25:
            self.phase, self.lateral = "translate", "go"
        if self.phase in ("descend", "translate") and y < self.flare_y:
            self.phase = "flare"

    def _wanted_lean(self, dx: float, y: float, vx: float) -> float:
        """The lean (radians) the phase asks for; positive is a lean to the left."""
        if self.phase == "arrest":
            return float(np.sign(vx)) * self.lean  # lean against the drift
        if self.phase == "translate" and y < self.approach_y - self.low_band:
            # lost too much height: climb back before moving on, only checking the drift
            if abs(vx) < 0.05:
                return 0.0
            return float(np.sign(vx)) * (self.lean if abs(vx) > 0.2 else self.creep_lean)
        if self.phase == "translate":
            toward = 1.0 if dx > 0 else -1.0
            speed = vx * toward  # > 0 when moving toward the target
            steps_to_target = abs(dx) / (X_RATE * max(speed, 1e-3))
            if self.lateral == "go" and speed > self.cruise:
                self.lateral = "coast"
            elif self.lateral == "coast" and speed < 0.6 * self.cruise:
                self.lateral = "go"
            if self.lateral != "brake" and speed > 0.05 and steps_to_target < self.brake_steps:
                self.lateral = "brake"
            elif self.lateral == "brake" and speed < 0.03:
                self.lateral = "go"  # stopped (or overshot): head for the target again
            if self.lateral == "go":
                return -toward * self.lean
            if self.lateral == "brake":
                return toward * self.lean
            return 0.0
        # descend, flare, down: upright, except a small lean to kill drift or creep back to the pad
        if self.phase == "descend" and abs(dx) > self.dead_band_in:
            toward = 1.0 if dx > 0 else -1.0
            speed = vx * toward
            if speed < 0.08:
                return -toward * self.creep_lean
            if speed > 0.16:
                return toward * self.creep_lean
            return 0.0
        if abs(vx) > 0.05:
            return float(np.sign(vx)) * self.creep_lean
        return 0.0

    def _allowed_sink(self, y: float) -> float:
        """The fastest sink (observation units, > 0 down) the phase tolerates; negative asks for a climb."""
        if self.phase in ("arrest", "translate"):
            above = y - self.approach_y
            if above <= -self.low_band:
                return -0.1  # climb back to the approach height
            if above <= 0.0:
                return -0.03
            return min(max(0.05, above / (Y_RATE * self.impact_steps)), 0.35)
        if self.phase == "descend":
            # a sink that reaches the ground in ``impact_steps`` at the present height: slower as it gets lower
            return min(max(self.min_sink, y / (Y_RATE * self.impact_steps)), 0.4)
        if self.phase == "flare":
            return 0.08
        return 0.3  # down: only a bounce or a hard fall

    # ------------------------------------------------------------------ keys
    def _attitude_tap(self, angle: float, spin: float, wanted: float) -> int:
        """The side key of the attitude tap train (NOOP when none is due)."""
        if self.side_left > 0:
            self.side_left -= 1
            if self.side_left == 0:
                self.side_rest = 1
            return self.side_key
        if self.side_rest > 0:
            self.side_rest -= 1
            return NOOP
        error = angle - wanted + self.lead * ANGLE_RATE * spin  # the error predicted ``lead`` steps ahead
        if not self.trimming and abs(error) > TRIM_ON:
            self.trimming = True
        elif self.trimming and abs(error) < TRIM_OFF:
            self.trimming = False
        if not self.trimming:
            return NOOP
        self.side_key = RIGHT if error > 0 else LEFT  # the right engine turns clockwise (angle down)
        self.side_left = 1 + (0 if abs(error) < 0.08 else (1 if abs(error) < 0.16 else 2))
        return self._attitude_tap(angle, spin, wanted)

    def act(self, obs: np.ndarray) -> int:
        """Return the action for one observation ``(9,)``."""
        x, y, vx, vy, angle, spin, left, right, target = (float(v) for v in obs[:9])
        dx = target - x
        self._update_phase(dx, y, vx, left > 0.5 or right > 0.5)
        self.t += 1
        wanted = self._wanted_lean(dx, y, vx)
        excess = -vy - self._allowed_sink(y)  # > 0: falling faster than the phase tolerates
        error = abs(angle - wanted + self.lead * ANGLE_RATE * spin)
        if self.phase == "down":  # on the ground: engine cut, hands off unless it tips or bounces hard
            if -vy > 0.3:
                return MAIN
            return self._attitude_tap(angle, spin, 0.0) if abs(angle) > 0.25 or self.side_left > 0 else NOOP
        if self.main_left > 0 and error < TILT_CUT:
            return self._main_step()
        self.main_left = 0
        resting = self.main_rest > 0
        if resting:
            self.main_rest -= 1
        low_and_fast = excess > LOW_EXCESS and y < LOW_Y
        if abs(angle) < HOLD_ANGLE and (low_and_fast or excess > HOLD_EXCESS and -vy > HOLD_SINK):
            return MAIN  # falling far too fast, or too fast near the ground: hold the key down
        if excess > 0 and not resting and self.side_left == 0 and error < START_GATE:
            # a pulse whose width grows with the excess sink: 2 steps when barely too fast, up to 8
            self.main_left = min(2 + int(excess / 0.03), 8)
            return self._main_step()
        return self._attitude_tap(angle, spin, wanted)

    def _main_step(self) -> int:
        """One step of the running main pulse."""
        self.main_left -= 1
        if self.main_left == 0:  # the pulse ends: coast before the next one (not in the flare)
            self.main_rest = 0 if self.phase == "flare" else self.main_rest_steps
        return MAIN


def held_out_pilots_4() -> list:
    """The fourth outside design and its laggy and noisy variants."""
    return [
        PhasePilot("phase"),
        LaggyPilot(PhasePilot(), 0.8, name="phase_laggy_0.80"),
        NoisyPilot(PhasePilot(), 0.15, name="phase_noisy_0.15"),
        NoisyPilot(PhasePilot(), 0.3, name="phase_noisy_0.30"),
    ]


class Percept(NamedTuple):
    """What the pilot perceives of one observation (metres, seconds, radians).

    :param height: height above the pad (m, at least 0.05)
    :param sink: sink speed (m/s, > 0 when descending)
    :param bearing: angle between the vertical and the line of sight down to the pad (> 0: the pad is to the left)
    :param bearing_rate: how fast the bearing changes (rad/s)
    :param sight: length of the line of sight (m)
    :param closing: speed along the line of sight toward the pad (m/s, at least the pilot's ``min_closing``)
    :param lean: the lean anticipated ``anticipation`` s ahead from the angle and spin seen (rad, > 0 to the left)
    :param braking: the deceleration (m/s^2) that would hold the time to contact's rate at ``-tau_dot``
    :param touching: whether a leg touches the ground
    """

    height: float
    sink: float
    bearing: float
    bearing_rate: float
    sight: float
    closing: float
    lean: float
    braking: float
    touching: bool


class GazePilot:
    """Perceptual pilot: constant-bearing diagonal approach by proportional navigation, tau-dot braking.

    A fifth outside pilot design: a perceptual pilot that keeps the pad at a constant bearing and brakes by tau.

    ``GazePilot`` acts on what a person looking out of the window perceives, not on the raw state. It converts the
    observation to metres and seconds (``x`` and ``y`` to distances from the pad, velocities to m/s; anywhere
    within ``aim_tolerance`` = 1 m of the pad's centre counts as "there", the pad being 4 m wide) and then to a few
    perceptual variables (:class:`Percept`):

    - the *bearing* ``beta`` of the pad: the angle between the vertical and the line of sight from the lander down
      to the pad, and its rate ``beta'`` (how fast the pad slides across the field of view);
    - the *closing speed* along that line of sight;
    - the vertical *time to contact* ``tau = height / sink speed``, and the deceleration that would hold its rate
      at ``tau' = -tau_dot`` (Lee's tau-dot strategy: ``(1 - tau_dot) * sink^2 / (height + touchdown)``);
    - the lean it *anticipates* ``anticipation`` seconds ahead: ``angle + spin * anticipation``.

    There is no wanted position, wanted speed or wanted height, and no model of the lander: the approach is a straight
    diagonal toward the pad (constant bearing, the interception strategy of pilots, fielders and birds), slowly
    steepening (the bearing is wanted to shrink with time constant ``settle``), steered two ways at once:

    - **Lean (side engines): proportional navigation.** The wanted acceleration across the line of sight is
      ``-navigation * closing speed * (beta' + beta / settle)``, plus a pull toward a steeper line of sight when
      ``|beta|`` exceeds ``max_bearing``. Its horizontal part becomes a wanted lean (``atan(push / g)``, within
      ``max_lean``, less below ``level_height``: it levels off near the ground), and a side engine taps whenever the
      anticipated lean is off it by more than ``deadband``.
    - **Main engine: tau and bearing.** It brakes when the tau-dot deceleration exceeds ``comfort`` m/s^2 (so the
      sink speed falls like the square root of the height, to a touchdown speed set by aiming ``touchdown`` metres
      below the pad), or, while sinking, when the pad slides away from the vertical (or toward it more slowly than
      ``settle`` asks) faster than ``bearing_drift`` rad/s, or while the line of sight is shallower than
      ``max_bearing``. So it stops sinking until its sideways motion has caught up with the line of sight; leaning
      while braking is what moves it sideways.

    Only one engine fires per step: an attitude error beyond ``override`` wins over braking unless the fall is
    urgent (tau-dot deceleration beyond ``urgent * comfort``), braking wins over a smaller error. Once a leg touches,
    it stops steering and only brakes a fall faster than 1.5 m/s.

    Quirks, by design: it reacts to the observation of ``delay`` = 3 steps ago (a reaction time, from a small buffer
    emptied in ``reset``); it flies diagonally at the pad from the first step instead of moving over it first, so
    its horizontal and vertical speeds fall together; it hovers, leaning, while the pad is far off to one side or
    slides away; it uses the side engines far more than the other designs (about a quarter of its steps), in taps
    as its anticipated lean crosses the dead band; and its steering fades near the ground, where the bearing is
    ill-defined. It is deterministic: no random numbers, and ``reset`` (whose seed it ignores) clears its memory.

    :param name: the pilot's name
    :param delay: reaction time in steps: it acts on the observation of ``delay`` steps ago (0: the present)
    :param navigation: proportional-navigation constant (sideways acceleration per closing speed and bearing rate)
    :param settle: time (s) in which it wants the bearing to shrink toward the vertical (it wants to be over the
        pad a little before it touches down)
    :param max_bearing: shallowest comfortable line of sight, from the vertical (rad); beyond it, it steepens it
    :param steepen: sideways acceleration (m/s^2) per radian of bearing beyond ``max_bearing``
    :param max_lean: largest lean it wants (rad), allowed in full above ``level_height``
    :param level_height: height (m) below which it allows proportionally less lean (it levels off near the ground)
    :param anticipation: how far ahead (s) it anticipates its lean from the spin it sees
    :param deadband: attitude error (rad) it tolerates before tapping a side engine
    :param override: attitude error (rad) beyond which a tap wins over braking (unless the fall is urgent)
    :param tau_dot: the rate of change of the vertical time to contact it holds while braking (0 < tau_dot < 1)
    :param comfort: the deceleration (m/s^2) of the tau-dot rule above which it brakes
    :param urgent: multiple of ``comfort`` beyond which braking wins over any tap
    :param touchdown: how far (m) below the pad it aims its time to contact (sets the touchdown speed)
    :param bearing_drift: how fast (rad/s) the pad may slide away from the vertical before it brakes for it
    :param min_closing: smallest closing speed (m/s) its navigation assumes (so it steers from the first step)
    """

    def __init__(
        self,
        name: str = "gaze",
        delay: int = 3,
        navigation: float = 2.0,
        settle: float = 4.0,
        max_bearing: float = 0.6,
        steepen: float = 4.0,
        max_lean: float = 0.35,
        level_height: float = 3.0,
        anticipation: float = 0.5,
        deadband: float = 0.07,
        override: float = 0.25,
        tau_dot: float = 0.5,
        comfort: float = 1.2,
        urgent: float = 3.0,
        touchdown: float = 0.6,
        bearing_drift: float = 0.05,
        min_closing: float = 3.0,
        aim_tolerance: float = 1.0,
    ) -> None:
        if delay < 0:
            raise ValueError(f"delay must be >= 0, got {delay}.")
        if not 0.0 < tau_dot < 1.0:
            raise ValueError(f"tau_dot must lie in (0, 1), got {tau_dot}.")
        self.name = name
        self.delay = int(delay)
        self.navigation, self.settle, self.max_bearing, self.steepen = navigation, settle, max_bearing, steepen
        self.max_lean, self.level_height, self.anticipation = max_lean, level_height, anticipation
        self.deadband, self.override = deadband, override
        self.tau_dot, self.comfort, self.urgent, self.touchdown = tau_dot, comfort, urgent, touchdown
        self.bearing_drift, self.min_closing, self.aim_tolerance = bearing_drift, min_closing, aim_tolerance
        self._seen: deque[np.ndarray] = deque(maxlen=self.delay + 1)

    def reset(self, seed: int | None = None) -> None:
        """Forget what it saw in the last episode (the pilot draws no random numbers, so ``seed`` is unused)."""
        self._seen.clear()

    def act(self, obs: np.ndarray) -> int:
        """Return the action for what it perceived ``delay`` steps ago (the first observation until then)."""
        obs = np.asarray(obs, dtype=np.float64)
        if not self._seen:
            self._seen.extend([obs] * (self.delay + 1))
        else:
            self._seen.append(obs)
        return self.decide(self.perceive(self._seen[0]))

    def perceive(self, obs: np.ndarray) -> Percept:
        """The perceptual variables of one observation (no memory, no delay)."""
        x, y, vx, vy, angle, spin, left, right, target = (float(v) for v in obs[:9])
        dx, height, speed_x, speed_y = (x - target) * X_METRES, max(y * Y_METRES, 0.05), vx * VX_MPS, vy * VY_MPS
        dx = math.copysign(max(abs(dx) - self.aim_tolerance, 0.0), dx)  # it looks at the nearest "good enough" spot
        sight = math.hypot(dx, height)
        sink = -speed_y
        return Percept(
            height=height,
            sink=sink,
            bearing=math.atan2(dx, height),
            bearing_rate=(speed_x * height - dx * speed_y) / sight**2,
            sight=sight,
            closing=max(-(dx * speed_x + height * speed_y) / sight, self.min_closing),
            lean=angle + spin * SPIN_RADPS * self.anticipation,
            braking=(1.0 - self.tau_dot) * max(sink, 0.0) ** 2 / (height + self.touchdown),
            touching=left > 0.5 or right > 0.5,
        )

    def wanted_lean(self, p: Percept) -> float:
        """The lean (rad, > 0 to the left) that gives the sideways acceleration proportional navigation asks for."""
        side = 1.0 if p.bearing >= 0 else -1.0
        # Null the bearing rate's departure from a slow settling toward the vertical (constant bearing if settle
        # were infinite); the acceleration is across the line of sight, its horizontal part is what a lean gives.
        rate_error = p.bearing_rate + p.bearing / self.settle
        push = -self.navigation * p.closing * rate_error * p.height / p.sight
        push -= side * self.steepen * max(abs(p.bearing) - self.max_bearing, 0.0)
        limit = self.max_lean * min(p.height / self.level_height, 1.0)
        return min(max(-math.atan2(push, GRAVITY_MPS2), -limit), limit)

    def wants_brake(self, p: Percept) -> bool:
        """Whether it fires the main engine: tau-dot braking, or the pad sliding away from the vertical."""
        # > 0: the pad slides away from the vertical, or toward it more slowly than ``settle`` asks for
        drift = (1.0 if p.bearing >= 0 else -1.0) * p.bearing_rate + abs(p.bearing) / self.settle
        shallow = abs(p.bearing) > self.max_bearing
        return p.braking > self.comfort or (p.sink > 0.3 and (drift > self.bearing_drift or shallow))

    def decide(self, p: Percept) -> int:
        """The action for one percept: a side-engine tap, the main engine, or nothing."""
        if p.touching:
            return FIRE_MAIN if p.sink > 1.5 else NOOP
        lean_error = p.lean - self.wanted_lean(p)  # > 0: leans too far left, the right engine turns it back
        brake = self.wants_brake(p)
        urgent = p.braking > self.urgent * self.comfort
        if (abs(lean_error) > self.override and not urgent) or (not brake and abs(lean_error) > self.deadband):
            return FIRE_RIGHT if lean_error > 0 else FIRE_LEFT
        return FIRE_MAIN if brake else NOOP


def held_out_pilots_5() -> list:
    """The fifth outside design and its laggy and noisy variants."""
    return [
        GazePilot("gaze"),
        LaggyPilot(GazePilot(), 0.8, name="gaze_laggy_0.80"),
        NoisyPilot(GazePilot(), 0.15, name="gaze_noisy_0.15"),
        NoisyPilot(GazePilot(), 0.3, name="gaze_noisy_0.30"),
    ]


#: The groups, by name (``benchmarks/pilot_groups.py`` offers them beside the project's own), and the number of
#: episodes each is measured with by default.
GROUPS = {
    "held_out": (held_out_pilots, 30),
    "held_out_2": (held_out_pilots_2, 30),
    "held_out_3": (held_out_pilots_3, 30),
    "held_out_4": (held_out_pilots_4, 50),
    "held_out_5": (held_out_pilots_5, 50),
}


def fly_alone(pilots: list, episodes: int = 30, seed: int = 0) -> None:
    """Each pilot flies ``episodes`` seeded episodes alone; print its win and crash rates and its outcomes.

    :param pilots: the group
    :param episodes: seeded episodes per pilot
    :param seed: episode k is reset with ``seed + k``
    """
    env = gym.make("sb3_hrlpc/LunarLanderTarget-v0")
    print(f"{'pilot':<20} {'win':>6} {'crash':>6}  outcomes ({episodes} episodes)")
    for pilot in pilots:
        outcomes = Counter(run_episode(pilot, env, seed=seed + k).outcome for k in range(episodes))
        counts = ", ".join(f"{o} {outcomes[o]}" for o in OUTCOMES if outcomes[o])
        win, crash = outcomes["landed"] / episodes, outcomes["crashed"] / episodes
        print(f"{pilot.name:<20} {win:6.2f} {crash:6.2f}  {counts}")
    env.close()


def main(argv: list[str] | None = None) -> None:
    """Fly one outside group alone and print its outcomes."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("group", choices=list(GROUPS), help="the outside group to fly")
    parser.add_argument(
        "--episodes", type=int, default=None, help="seeded episodes per pilot (default: 30, 50 for held_out_4 and _5)"
    )
    parser.add_argument("--seed", type=int, default=0, help="episode k uses seed + k")
    args = parser.parse_args(argv)
    build, episodes = GROUPS[args.group]
    fly_alone(build(), episodes if args.episodes is None else args.episodes, args.seed)


if __name__ == "__main__":
    main()
