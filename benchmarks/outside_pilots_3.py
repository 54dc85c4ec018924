"""A third outside pilot design: a one-step model-predictive pilot with a Riccati cost-to-go.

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

Used only as a held-out test group for intent decoders; no decoder is built, trained or tuned on it. Measure the
group flying alone with ``python benchmarks/outside_pilots_3.py --episodes 30``.
"""

from __future__ import annotations

import argparse
from collections import Counter

import gymnasium as gym
import numpy as np

import sb3_hrlpc  # noqa: F401  (registers the env)
from sb3_hrlpc.envs import OUTCOMES
from sb3_hrlpc.pilots import LaggyPilot, NoisyPilot, run_episode

GRAVITY, MAIN_X, MAIN_Y, SIDE_SPIN, SIDE_PUSH = 0.0267, 0.068, 0.0456, 0.0404, 0.0099
X_RATE, Y_RATE, ANGLE_RATE, VY_PER_VX = 0.0099, 0.0231, 0.05, 2 / 3


class PlannerPilot:
    """One-step model-predictive pilot: imagines holding each action for a few steps, takes the cheapest outcome.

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


def fly_alone(pilots: list, description: str, argv: list[str] | None = None, episodes: int = 30) -> None:
    """The CLI of the outside pilot groups: each pilot flies ``--episodes`` seeded episodes alone; print the outcomes.

    :param pilots: the group
    :param description: the CLI's description
    :param argv: the arguments (default: ``sys.argv[1:]``)
    :param episodes: the default of ``--episodes``
    """
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--episodes", type=int, default=episodes, help="seeded episodes per pilot")
    parser.add_argument("--seed", type=int, default=0, help="episode k uses seed + k")
    args = parser.parse_args(argv)
    env = gym.make("sb3_hrlpc/LunarLanderTarget-v0")
    print(f"{'pilot':<20} {'win':>6} {'crash':>6}  outcomes ({args.episodes} episodes)")
    for pilot in pilots:
        outcomes = Counter(run_episode(pilot, env, seed=args.seed + k).outcome for k in range(args.episodes))
        counts = ", ".join(f"{o} {outcomes[o]}" for o in OUTCOMES if outcomes[o])
        win, crash = outcomes["landed"] / args.episodes, outcomes["crashed"] / args.episodes
        print(f"{pilot.name:<20} {win:6.2f} {crash:6.2f}  {counts}")
    env.close()


def main(argv: list[str] | None = None) -> None:
    fly_alone(held_out_pilots_3(), "The third outside pilot group flying alone.", argv)


if __name__ == "__main__":
    main()
