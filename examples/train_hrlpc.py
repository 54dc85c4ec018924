"""Train HRLPC on the target lander with the paper's constraint family and the human feedback reward.

The members are ``pilot_constraint_family(pilot_population())``: Unconstrained, one constraint per pilot of the
10-pilot population and a few unions (15 members); the reward is ``R_task + R_feedback``
(:class:`~sb3_hrlpc.envs.HumanFeedback`). The member table is printed at the end. Example::

    python examples/train_hrlpc.py --timesteps 200000 --out hrlpc_lander --tensorboard-log runs

Load the model back with ``HRLPC.load("hrlpc_lander")``. ``--quick`` is a smoke run of a few minutes: the first
four pilots only (9 members) and 20k env steps unless ``--timesteps`` says otherwise.
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import torch as th

import sb3_hrlpc  # noqa: F401  (registers sb3_hrlpc/LunarLanderTarget-v0)
from sb3_hrlpc.constraints import pilot_constraint_family
from sb3_hrlpc.envs import HumanFeedback
from sb3_hrlpc.hrlpc import HRLPC
from sb3_hrlpc.pilots import pilot_population


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--timesteps", type=int, default=None, help="env steps of training (200k; 20k with --quick)")
    parser.add_argument("--learning-starts", type=int, default=5_000, help="random allowed-action steps first")
    parser.add_argument("--success-bonus", type=float, default=100.0, help="R_feedback for a landing at the target")
    parser.add_argument("--failure-penalty", type=float, default=100.0, help="R_feedback magnitude otherwise")
    parser.add_argument("--stop-feedback-after", type=int, default=None, help="successes after which feedback stops")
    parser.add_argument("--ucb-c", type=float, default=1.0, help="UCB exploration coefficient c")
    parser.add_argument("--stable-episodes", type=int, default=40, help="T_n")
    parser.add_argument("--stability-threshold", type=float, default=0.0125, help="T_l")
    parser.add_argument("--quick", action="store_true", help="a smoke run: the first four pilots, 20k steps")
    parser.add_argument("--seed", type=int, default=0, help="random seed")
    parser.add_argument("--tensorboard-log", default=None, help="TensorBoard folder")
    parser.add_argument("--out", default=None, help="where to save the model (.zip)")
    parser.add_argument("--verbose", type=int, default=1, help="0 silent, 1 eliminations and SB3 logs")
    args = parser.parse_args(argv)
    if args.timesteps is None:
        args.timesteps = 20_000 if args.quick else 200_000
    th.set_num_threads(1)

    env = HumanFeedback(
        gym.make("sb3_hrlpc/LunarLanderTarget-v0"),
        success_bonus=args.success_bonus,
        failure_penalty=args.failure_penalty,
        stop_after_successes=args.stop_feedback_after,
    )
    pilots = pilot_population()
    constraints = pilot_constraint_family(pilots[:4] if args.quick else pilots)
    model = HRLPC(
        "MlpPolicy",
        env,
        constraints,
        learning_starts=args.learning_starts,
        ucb_c=args.ucb_c,
        stable_episodes=args.stable_episodes,
        stability_threshold=args.stability_threshold,
        tensorboard_log=args.tensorboard_log,
        verbose=args.verbose,
        seed=args.seed,
    )
    model.learn(args.timesteps, log_interval=10, progress_bar=args.verbose > 0)
    print(model.members_table())
    best = model.best_member()
    print(
        f"\nbest member: {best.name} (mean return {best.mean_return:.1f} over {best.n_episodes} episodes); "
        f"successes {model.n_successes}, crashes {model.n_crashes}, feedback given {model.n_feedback_given}, "
        f"episodes {model.n_finished_episodes}"
    )
    if args.out:
        model.save(args.out)
        print(f"saved to {args.out}.zip")


if __name__ == "__main__":
    main()
