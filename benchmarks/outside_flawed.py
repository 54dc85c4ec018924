"""Flawed pilots of an outside design, vectorised: a constraint population built on no ``HeuristicPilot``.

:class:`VectorOutsideExpert` is :class:`benchmarks.outside_pilots.OutsideExpert` (Gymnasium's own LunarLander
heuristic steered to the target) written over a batch of observations, with the action scores the heuristic
compares (``action_preferences``), so constraints of acceptable actions can be built from it. Its parameters are
the heuristic's gains; :func:`outside_flawed_population` gives five pilots with one flaw each (aims wide, weak
brake, late: acts only on large corrections, over-tilts, timid), the outside counterpart of
:func:`sb3_hrlpc.pilots.flawed_pilot_population`. Flying alone, 20 seeded episodes each: the unflawed design lands
on target in 0.95 of them; aims wide 0.50, weak brake 0.35, late 0.25, over-tilts 0.35, timid 0.65.

They are evaluation material only: nothing in the project is built or tuned on them. They are not registered with
:func:`sb3_hrlpc.pilots.make_pilot`, so a constraint built from them works in memory (training, evaluation) but
cannot be written to a copilot file (``PilotConstraint.get_config`` refuses them by name).

Measure them flying alone (their intended policy on seeded episodes)::

    python -m benchmarks.outside_flawed --episodes 50
"""

from __future__ import annotations

import argparse
from collections import Counter

import gymnasium as gym
import numpy as np

import sb3_hrlpc  # noqa: F401  (registers the env)
from sb3_hrlpc.common.layout import TARGET_INDEX
from sb3_hrlpc.pilots import DeterministicPilot, run_episode


class VectorOutsideExpert(DeterministicPilot):
    """Gymnasium's LunarLander heuristic, aimed at the target, over a batch ``(B, 9)`` of observations.

    With ``dx = x - target - aim_offset``: the wanted angle is ``clip(angle_gain (0.5 dx + vx), +-angle_limit)``,
    ``angle_todo = 0.5 (wanted - angle) - spin`` and ``hover_todo = height_gain (0.55 |dx| - y) - brake_gain vy``
    (with a leg down: ``angle_todo = 0``, ``hover_todo = -brake_gain vy``). The scores of (noop, left, main, right)
    are ``(deadband, angle_todo, hover_todo, -angle_todo)`` and the intended action is their argmax: with the
    default gains that is Gymnasium's rule (main when ``hover_todo`` beats ``|angle_todo|`` and the dead band, else
    the side engine that turns toward the wanted angle past the dead band, else noop), ties aside.

    :param name: the pilot's name
    :param aim_offset: where it aims, relative to the target (0: on it)
    :param angle_gain: scales the wanted lean
    :param angle_limit: the largest lean it wants (radians)
    :param height_gain: how strongly being above the wanted height asks for the main engine
    :param brake_gain: how strongly falling asks for the main engine
    :param deadband: the score of noop: how large a correction must be before it acts
    """

    def __init__(
        self,
        name: str = "outside_expert_vec",
        aim_offset: float = 0.0,
        angle_gain: float = 1.0,
        angle_limit: float = 0.4,
        height_gain: float = 0.5,
        brake_gain: float = 0.5,
        deadband: float = 0.05,
    ) -> None:
        super().__init__(name)
        self.aim_offset, self.angle_gain, self.angle_limit = aim_offset, angle_gain, angle_limit
        self.height_gain, self.brake_gain, self.deadband = height_gain, brake_gain, deadband

    def _action_preferences(self, obs: np.ndarray) -> np.ndarray:
        x, y, vx, vy, angle, spin = (obs[:, i] for i in range(6))
        dx = x - obs[:, TARGET_INDEX] - self.aim_offset
        wanted = np.clip(self.angle_gain * (0.5 * dx + vx), -self.angle_limit, self.angle_limit)
        angle_todo = 0.5 * (wanted - angle) - spin
        hover_todo = self.height_gain * (0.55 * np.abs(dx) - y) - self.brake_gain * vy
        down = (obs[:, 6] > 0.5) | (obs[:, 7] > 0.5)
        angle_todo = np.where(down, 0.0, angle_todo)
        hover_todo = np.where(down, -self.brake_gain * vy, hover_todo)
        return np.stack([np.full(len(obs), self.deadband), angle_todo, hover_todo, -angle_todo], axis=1)

    def _intended_actions(self, obs: np.ndarray) -> np.ndarray:
        return self._action_preferences(obs).argmax(axis=1)


#: One flaw each, as changed gains of :class:`VectorOutsideExpert`.
OUTSIDE_FLAWS: dict[str, dict[str, float]] = {
    "outside_aims_wide": dict(aim_offset=0.3),
    "outside_weak_brake": dict(brake_gain=0.35),
    "outside_late": dict(deadband=0.15),
    "outside_over_tilts": dict(angle_gain=2.5, angle_limit=0.9),
    "outside_timid": dict(angle_limit=0.04),
}


def outside_flawed_population() -> list[VectorOutsideExpert]:
    """The five flawed pilots of the outside design (:data:`OUTSIDE_FLAWS`), vectorised, with preferences."""
    return [VectorOutsideExpert(name, **gains) for name, gains in OUTSIDE_FLAWS.items()]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=30, help="episodes per pilot (seeds 0, 1, ...)")
    args = parser.parse_args(argv)
    env = gym.make("sb3_hrlpc/LunarLanderTarget-v0")
    for pilot in [VectorOutsideExpert("outside_expert_vec"), *outside_flawed_population()]:
        outcomes = Counter(run_episode(pilot, env, seed=i).outcome for i in range(args.episodes))
        print(f"{pilot.name:22s} landed {outcomes['landed'] / args.episodes:.2f}  {dict(outcomes)}", flush=True)


if __name__ == "__main__":
    main()
