"""A fifth outside pilot design: a perceptual pilot that keeps the pad at a constant bearing and brakes by tau.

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

Used only as a held-out test group for intent decoders and for the shared-control copilot: nothing is built,
trained or tuned on it, and it was written without reading the decoders or the copilot. Measure the group
flying alone with ``python benchmarks/outside_pilots_5.py --episodes 50``.
"""

from __future__ import annotations

import math
from collections import deque
from typing import NamedTuple

import numpy as np
from outside_pilots_3 import fly_alone

from sb3_hrlpc.common.layout import FIRE_LEFT, FIRE_MAIN, FIRE_RIGHT, NOOP
from sb3_hrlpc.pilots import LaggyPilot, NoisyPilot

#: Observation units to metres (x, y) and observation velocity units to m/s (vx, vy), angular velocity to rad/s.
X_METRES, Y_METRES, VX_MPS, VY_MPS, SPIN_RADPS = 10.0, 20.0 / 3.0, 5.0, 7.5, 2.5
GRAVITY = 10.0  # m/s^2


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
        return min(max(-math.atan2(push, GRAVITY), -limit), limit)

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


def main(argv: list[str] | None = None) -> None:
    """Fly the group alone and print its outcomes (``--episodes``, default 50; ``--seed``)."""
    fly_alone(held_out_pilots_5(), "The fifth outside pilot group flying alone.", argv, episodes=50)


if __name__ == "__main__":
    main()
