"""Train the HRLPC model behind the copilot (and the shared-control benchmarks) with the final method.

HRLPC over ``graded_constraint_family`` of the first five pilots of ``pilot_population()`` (the expert, noisy,
wobbly, aims-left and aims-right pilots: each pilot's acceptable actions, their unions, the safety rules and
``Unconstrained``), the bandit's exploration floor, bootstrap over supported actions and the conservative-Q
term; then every member flies ``--episodes`` greedy episodes. Saves the SB3 model under ``--out`` and writes
``train_copilot.md`` with the command, the members table and each member's greedy rates.

    python -m benchmarks.train_copilot --timesteps 80000 --seed 0
"""

from __future__ import annotations

import argparse
import pathlib
import shlex
import sys
import time

import gymnasium as gym
import numpy as np
import pandas as pd
import torch as th
from stable_baselines3.common.env_util import make_vec_env

import sb3_hrlpc  # noqa: F401
from benchmarks.learning import evaluate_greedy
from benchmarks.settings import N_QUANTILES, NET_ARCH, PEER_KWARGS
from sb3_hrlpc import HRLPC
from sb3_hrlpc.common.reporting import markdown_table
from sb3_hrlpc.constraints import graded_constraint_family
from sb3_hrlpc.envs import HumanFeedback
from sb3_hrlpc.pilots import pilot_population


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--timesteps", type=int, default=80_000, help="env steps (default: 80000)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--pilots", type=int, default=5, help="how many of pilot_population() build constraints")
    parser.add_argument("--episodes", type=int, default=30, help="greedy episodes per member (default: 30)")
    parser.add_argument("--min-explore-share", type=float, default=0.5)
    parser.add_argument("--bootstrap", default="supported", choices=["constraint", "supported"])
    parser.add_argument("--conservative-weight", type=float, default=1.0)
    parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path(__file__).parent / "results")
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    command = "python -m benchmarks.train_copilot " + shlex.join(sys.argv[1:] if argv is None else argv)
    env = make_vec_env(lambda: HumanFeedback(gym.make("sb3_hrlpc/LunarLanderTarget-v0")), n_envs=1, seed=args.seed)
    model = HRLPC(
        "MlpPolicy",
        env,
        graded_constraint_family(pilot_population()[: args.pilots]),
        n_quantiles=N_QUANTILES,
        policy_kwargs=dict(net_arch=NET_ARCH),
        min_explore_share=args.min_explore_share,
        bootstrap=args.bootstrap,
        conservative_weight=args.conservative_weight,
        tensorboard_log=str(args.out / "models" / "tensorboard"),
        verbose=1,
        **{**PEER_KWARGS, "seed": args.seed, "buffer_size": 300_000},
    )
    started = time.perf_counter()
    model.learn(args.timesteps, tb_log_name="copilot")
    train_s = time.perf_counter() - started
    (args.out / "models").mkdir(parents=True, exist_ok=True)
    path = args.out / "models" / "copilot_hrlpc.zip"
    model.save(path)
    allowed = model.mean_allowed_actions()
    rows = []
    for m in model.members:
        episodes = evaluate_greedy(model, args.episodes, 800_000, member=m.index)
        outcomes = np.array([e["outcome"] for e in episodes])
        rows.append(
            dict(
                member=m.name,
                allowed=float(allowed[m.index]),
                active=m.active,
                episodes=m.n_episodes,
                mean_return=m.mean_return,
                greedy_success=float(np.mean(outcomes == "landed")),
                greedy_crash=float(np.mean(outcomes == "crashed")),
                greedy_timeout=float(np.mean(outcomes == "timeout")),
                eliminated_at=m.eliminated_at_timestep or "",
            )
        )
    frame = pd.DataFrame(rows)
    text = "\n".join(
        [
            "# The copilot's HRLPC model",
            "",
            f"Command: `{command}`",
            "",
            f"{model.num_timesteps} env steps in {train_s:.0f} s (one thread); saved to `{path}` (not committed: "
            "`benchmarks/results/models/` is ignored). Greedy rates: each member flies the same "
            f"{args.episodes} seeded episodes (seeds 800000 + j) of the plain env; success = `landed`.",
            "",
            markdown_table(frame, index=False),
            "",
            "```",
            model.members_table(),
            "```",
        ]
    )
    (args.out / "train_copilot.md").write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
