"""A fourth outside pilot design: a phase-based pilot with a finite state machine, hysteresis and pulsed engines.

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

Used only as a held-out test group for intent decoders; it was written without reading any decoder, and no decoder
is built, trained or tuned on it. Measure the group flying alone with
``python benchmarks/outside_pilots_4.py --episodes 50``.
"""

from __future__ import annotations

import numpy as np
from outside_pilots_3 import fly_alone  # benchmarks/outside_pilots_3.py: the groups' one CLI

from sb3_hrlpc.pilots import LaggyPilot, NoisyPilot

NOOP, LEFT, MAIN, RIGHT = 0, 1, 2, 3
#: Observation units moved per step per unit of velocity (x and y), and angle per step per unit of spin.
X_RATE, Y_RATE, ANGLE_RATE = 0.0099, 0.0231, 0.05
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


class PhasePilot:
    """Phase-based pilot: a finite state machine with hysteresis that fires its engines in pulses.

    See the module docstring for the phases. Angles follow the env: a positive angle is a lean to the left (the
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


def main(argv: list[str] | None = None) -> None:
    fly_alone(held_out_pilots_4(), "The fourth outside pilot group flying alone.", argv, episodes=50)


if __name__ == "__main__":
    main()
