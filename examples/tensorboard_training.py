"""Train HRLPC briefly with TensorBoard logging, then list the scalars it wrote.

``tensorboard_log=DIR`` works as in Stable-Baselines3: the run's events go to ``DIR/HRLPC_1`` (``_2`` for the next
run, ...). Besides SB3's own scalars (``rollout/ep_rew_mean``, ``time/fps``, ``train/loss``, ...) HRLPC writes, per
member, ``members/<name>/mean_return``, ``ucb``, ``episodes``, ``td_error`` and ``active``, and the run's totals
``hrlpc/episodes``, ``successes``, ``crashes``, ``feedback_given`` and ``active_members``. Example::

    python examples/tensorboard_training.py --timesteps 20000 --logdir runs
    tensorboard --logdir runs

The script prints the ``tensorboard`` command and reads the event file back with TensorBoard's
``EventAccumulator`` to show each scalar's tag and how many points it holds.
"""

from __future__ import annotations

import argparse
import pathlib

import gymnasium as gym
import torch as th
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

import sb3_hrlpc  # noqa: F401  (registers sb3_hrlpc/LunarLanderTarget-v0)
from sb3_hrlpc import HRLPC
from sb3_hrlpc.constraints import graded_constraint_family
from sb3_hrlpc.envs import HumanFeedback
from sb3_hrlpc.pilots import pilot_population


def read_scalars(run_dir: str | pathlib.Path) -> dict[str, int]:
    """Read a TensorBoard run folder back.

    :param run_dir: the folder holding the run's event file (``DIR/HRLPC_1``)
    :return: each scalar tag with the number of points written for it
    """
    events = EventAccumulator(str(run_dir), size_guidance={"scalars": 0})  # 0: keep every point
    events.Reload()
    return {tag: len(events.Scalars(tag)) for tag in sorted(events.Tags()["scalars"])}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--timesteps", type=int, default=20_000, help="env steps of training")
    parser.add_argument("--learning-starts", type=int, default=1_000, help="random allowed-action steps first")
    parser.add_argument("--pilots", type=int, default=5, help="the first N pilots of pilot_population() (1-10)")
    parser.add_argument("--logdir", default="runs", help="TensorBoard folder (tensorboard_log)")
    parser.add_argument("--seed", type=int, default=0, help="random seed")
    args = parser.parse_args(argv)
    th.set_num_threads(1)

    env = HumanFeedback(gym.make("sb3_hrlpc/LunarLanderTarget-v0"))
    model = HRLPC(
        "MlpPolicy",
        env,
        graded_constraint_family(pilot_population()[: args.pilots]),
        learning_starts=args.learning_starts,
        min_explore_share=0.5,
        bootstrap="supported",
        conservative_weight=1.0,
        compile_loss=False,  # a short run: no torch.compile warm-up
        gradient_steps=8,  # 8 gradient steps after each episode
        tensorboard_log=args.logdir,
        seed=args.seed,
    )
    model.learn(args.timesteps, log_interval=1, tb_log_name="HRLPC")
    run_dir = pathlib.Path(model.logger.get_dir())
    print(f"events written to {run_dir}; watch them with:\n\n    tensorboard --logdir {args.logdir}\n")
    for tag, n_points in read_scalars(run_dir).items():
        print(f"{tag:<45} {n_points:>4} points")


if __name__ == "__main__":
    main()
