"""Fly the copilot shipped with the package beside a simulated pilot, in a plain Gymnasium loop.

No training: ``SharedControlPolicy.pretrained()`` loads ``sb3_hrlpc/data/copilot.zip`` (JSON and safetensors, nothing
unpickled). The pilot sees the target; the copilot sees the lander's state and the pilot's action, decodes where the
pilot is heading and overrides the pilot's dangerous actions. After each episode the copilot is told the outcome,
from which it learns whom to trust. Example::

    python examples/fly_copilot.py --pilot volunteer_11_late_noisy --episodes 5

Each episode prints its outcome, its return and the fidelity (the share of steps on which the pilot's own action
flew). ``--table`` then runs ``evaluate_shared_control`` for the same pilot: alone, the agent alone and shared.
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np

import sb3_hrlpc  # noqa: F401  (registers sb3_hrlpc/LunarLanderTarget-v0)
from sb3_hrlpc import SharedControlPolicy
from sb3_hrlpc.envs import SharedAutonomyEnv
from sb3_hrlpc.pilots import make_pilot
from sb3_hrlpc.shared_control import evaluate_shared_control


def fly(copilot: SharedControlPolicy, env: SharedAutonomyEnv, seed: int) -> tuple[str, float, float]:
    """Fly one episode with the copilot and tell it the outcome.

    :param copilot: the shared-control policy
    :param env: the test-time world (the pilot inside it proposes an action each step)
    :param seed: the episode's seed (its target, terrain and the pilot's randomness)
    :return: the outcome, the episode's return and its fidelity
    """
    obs, _ = env.reset(seed=seed)
    state, episode_start = None, np.array([True])
    total, own_actions, steps, done = 0.0, 0, 0, False
    while not done:
        action, state = copilot.predict(obs, state=state, episode_start=episode_start)
        episode_start = np.array([False])
        own_actions += int(action) == int(np.argmax(obs[8:]))  # the pilot's proposal is the one-hot after the state
        obs, reward, terminated, truncated, info = env.step(int(action))
        total, steps, done = total + float(reward), steps + 1, terminated or truncated
    copilot.observe_outcome(info["outcome"])  # the copilot learns whom to trust from the outcome
    return info["outcome"], total, own_actions / steps


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pilot", default="volunteer_11_late_noisy", help="a simulated pilot's name (make_pilot)")
    parser.add_argument("--episodes", type=int, default=5, help="episodes to fly, in order")
    parser.add_argument("--seed", type=int, default=0, help="episode j has seed seed + j")
    parser.add_argument("--max-steps", type=int, default=1000, help="episode time limit (1000 in the benchmarks)")
    parser.add_argument("--table", action="store_true", help="also print evaluate_shared_control's table")
    args = parser.parse_args(argv)

    copilot = SharedControlPolicy.pretrained()
    env = SharedAutonomyEnv(
        gym.make("sb3_hrlpc/LunarLanderTarget-v0", max_episode_steps=args.max_steps), make_pilot(args.pilot)
    )
    for j in range(args.episodes):
        outcome, total, fidelity = fly(copilot, env, args.seed + j)
        print(f"episode {j}: {outcome:<18} return {total:8.1f}  fidelity {fidelity:.2f}")
    if args.table:
        pilot = make_pilot(args.pilot)
        results = evaluate_shared_control(
            SharedControlPolicy.pretrained(),
            {args.pilot: pilot},
            n_episodes=args.episodes,
            seed=args.seed,
            env_kwargs={"max_episode_steps": args.max_steps},
        )
        print(results)


if __name__ == "__main__":
    main()
